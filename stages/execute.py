"""The execute stage: a planned functional grasp executed on a robot, phase by phase (the paper's section VI-C).

:func:`stages.execution_plan.plan_execution` turns the grasp into its phases (pre-grasp, approach,
preshape, close, lift, actuate the functional part, release) in the robot's world frame.
:func:`execute` sends each phase (hand and palm trajectories), waits for the server's acknowledgements and
for the robot's state to reach the phase goal within the phase's duration plus ``goal_margin`` (joints
within ``joint_tolerance``, or, for joints expected to stop on contact, at rest; the palm within
``wrist_tolerance`` and ``wrist_angle_tolerance``), records every state sample (:class:`Recorder`), and on
any rejection, timeout, lost link (no state for ``link_timeout``) or robot hold engages the e-stop and
reports. With a twin, the lift and press are judged from its diagnostics (tool lifted by at least half of
``lift_height`` and still touching the hand; at least ``press_force`` N on the functional part along t
during ``actuate``, from the twin's ``press_force_peak_n``: the largest push since its previous status
sample, so no peak falls between samples).

:func:`run` is the stage: it picks the grasp (:func:`choose_grasp`: with the simulate stage's
results, one that passed there, and of those one whose straight approach clears the tool:
:func:`stages.execution_plan.approach_margin`), connects (or starts a twin on loopback with fresh
credentials), plans and executes, and returns a :class:`stages.artifacts.ExecutionResult`. Lengths
metres, angles radians, times seconds, forces newtons.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from stages.artifacts import ExecutionResult
from stages.errors import StageInputError
from stages.execution_plan import (
    PHASES,
    Approach,
    ExecutionPlan,
    Phase,
    approach_directions,
    approach_margin,
    plan_execution,
    rotation_angle,
)
from stages.hand_model import HandModel
from stages.object_model import ObjectModel
from stages.params import get_float, get_int, reject_unknown

#: The twin's status value judged for the press: the largest push along t since its previous status sample, N.
PRESS_KEY = "press_force_peak_n"


@runtime_checkable
class GraspSet(Protocol):
    """What the execute stage reads of the planner's grasps artifact (G grasps)."""

    T_object_palm: np.ndarray  # (G, 4, 4) palm body pose, object frame, metres
    joints: np.ndarray  # (G, n_joints), HandModel.joint_names order, radians
    finger: str
    object_name: str
    object_hash: str
    hand_name: str



@dataclass(frozen=True)
class ExecuteParams:
    """Parameters of the execute stage (config group ``execute``): the phases (:mod:`stages.execution_plan`), their
    goals and the link (the module docstring).

    Attributes:
        grasp: row of the grasps to execute (None: the planner's best, ``best_index()`` or row 0).
        start_twin: start a MuJoCo twin server on loopback with fresh credentials instead of connecting
            to the configured robot.
        twin_overrides: overrides of the twin server's config (conf/hardware/robot.yaml), e.g. ``safety.watchdog=0.3``.
        approach_motion: ``linear`` or ``free`` (see the module docstring).
        pre_grasp_offset (m), open_margin (rad), squeeze (rad), lift_height (m), press_travel (m): the phases.
        joint_speed (rad/s), joint_acceleration (rad/s^2), wrist_speed (m/s), wrist_angular_speed (rad/s),
            wrist_acceleration (m/s^2), wrist_angular_acceleration (rad/s^2): nominal peaks the planner times
            trajectories with (the server enforces its own limits).
        joint_tolerance (rad), wrist_tolerance (m), wrist_angle_tolerance (rad), settle_speed (rad/s): goals.
        ack_timeout, goal_margin, link_timeout: s.
        heartbeat_period: s between heartbeats.
        press_force: N on the functional part along t for the press to count (twin).
    """

    grasp: int | None = None
    start_twin: bool = True
    twin_overrides: tuple[str, ...] = ()
    approach_motion: str = "linear"
    pre_grasp_offset: float = 0.05
    open_margin: float = 1.0
    squeeze: float = 0.4
    lift_height: float = 0.1
    press_travel: float = 0.02
    joint_speed: float = 1.5
    joint_acceleration: float = 15.0
    wrist_speed: float = 0.25
    wrist_angular_speed: float = 1.0
    wrist_acceleration: float = 1.0
    wrist_angular_acceleration: float = 6.0
    joint_tolerance: float = 0.05
    wrist_tolerance: float = 0.01
    wrist_angle_tolerance: float = 0.05
    settle_speed: float = 0.1
    ack_timeout: float = 1.0
    goal_margin: float = 1.5
    link_timeout: float = 0.5
    heartbeat_period: float = 0.05
    press_force: float = 1.0

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> ExecuteParams:
        """Validated parameters from the ``execute`` mapping (every key required).

        Raises:
            ConfigError: a value missing, of the wrong type or out of range (one line).
        """
        from stages.errors import ConfigError

        p = "execute"
        floats = {
            "pre_grasp_offset": (0.0, 0.5),
            "open_margin": (0.0, 3.2),
            "squeeze": (0.0, 2.0),
            "lift_height": (0.0, 1.0),
            "press_travel": (0.0, 0.1),
            "joint_speed": (1e-3, 100.0),
            "joint_acceleration": (1e-3, 1e4),
            "wrist_speed": (1e-4, 10.0),
            "wrist_angular_speed": (1e-4, 100.0),
            "wrist_acceleration": (1e-4, 1e3),
            "wrist_angular_acceleration": (1e-4, 1e4),
            "joint_tolerance": (1e-4, 1.0),
            "wrist_tolerance": (1e-5, 0.5),
            "wrist_angle_tolerance": (1e-5, 1.0),
            "settle_speed": (1e-4, 10.0),
            "ack_timeout": (0.01, 60.0),
            "goal_margin": (0.0, 60.0),
            "link_timeout": (0.01, 60.0),
            "heartbeat_period": (0.005, 10.0),
            "press_force": (0.0, 1000.0),
        }
        reject_unknown(cfg, set(floats) | {"grasp", "start_twin", "twin_overrides", "approach_motion"}, p)
        values: dict[str, Any] = {k: get_float(cfg, k, p, lo, hi) for k, (lo, hi) in floats.items()}
        grasp = cfg.get("grasp")
        values["grasp"] = None if grasp is None else get_int(cfg, "grasp", p, minimum=0)
        start = cfg.get("start_twin")
        if not isinstance(start, bool):
            raise ConfigError(f"{p}.start_twin = {start!r}: expected true or false")
        values["start_twin"] = start
        over = cfg.get("twin_overrides")
        if not isinstance(over, Sequence) or isinstance(over, str) or not all(isinstance(o, str) for o in over):
            raise ConfigError(f"{p}.twin_overrides = {over!r}: expected a list of key=value strings")
        values["twin_overrides"] = tuple(over)
        motion = cfg.get("approach_motion")
        if motion not in ("linear", "free"):
            raise ConfigError(f"{p}.approach_motion = {motion!r}: expected 'linear' or 'free'")
        values["approach_motion"] = motion
        return cls(**values)


class Recorder:
    """Collects state samples and commands during an execution (the client's callback; Zenoh's threads)."""

    def __init__(self, t0: float) -> None:
        self.t0 = t0
        self.phase = -1
        self.states: list[tuple[float, np.ndarray, np.ndarray, int]] = []
        self.wrist: list[tuple[float, np.ndarray]] = []
        self.objects: list[tuple[float, np.ndarray]] = []
        self.commands: list[tuple[float, str, int, int]] = []
        self.acks: dict[tuple[str, int], Any] = {}
        self.status_during: list[tuple[int, Any]] = []

    def __call__(self, kind: str, sample: Any) -> None:
        if kind == "joint_states":
            self.states.append((sample.received - self.t0, sample.q, sample.qd, self.phase))
        elif kind == "wrist_pose":
            self.wrist.append((sample.received - self.t0, sample.T))
        elif kind == "object_pose":
            self.objects.append((sample.received - self.t0, sample.T))
        elif kind == "status":
            self.status_during.append((self.phase, sample))
        elif kind == "ack" and sample.seq is not None:
            self.acks[(sample.topic, sample.seq)] = sample



def _reached(client: Any, phase: Phase, p: ExecuteParams) -> bool:
    js, wp = client.joint_state, client.wrist_pose
    if phase.q is not None:
        if js is None:
            return False
        err = np.abs(js.q - phase.q)
        at_rest = np.abs(js.qd) <= p.settle_speed
        ok = (err <= p.joint_tolerance) | (phase.contact & at_rest)
        if not (ok.all() and at_rest.all()):
            return False
    if phase.T_world_palm is not None:
        if wp is None:
            return False
        if np.linalg.norm(wp.T[:3, 3] - phase.T_world_palm[:3, 3]) > p.wrist_tolerance:
            return False
        if rotation_angle(wp.T, phase.T_world_palm) > p.wrist_angle_tolerance:
            return False
    return True


def _goal_error(client: Any, phase: Phase, names: Sequence[str], p: ExecuteParams) -> str:
    """What keeps the robot from the phase goal, one line."""
    out = []
    js, wp = client.joint_state, client.wrist_pose
    if phase.q is not None and js is not None:
        err = np.abs(js.q - phase.q)
        blocked = phase.contact & (np.abs(js.qd) <= p.settle_speed)
        err = np.where(blocked, 0.0, err)
        j = int(np.argmax(err))
        if err[j] > p.joint_tolerance:
            out.append(f"{names[j]} {err[j]:.3f} rad from its target")
        k = int(np.argmax(np.abs(js.qd)))
        if abs(js.qd[k]) > p.settle_speed:
            out.append(f"{names[k]} still moving at {js.qd[k]:.2f} rad/s")
    if phase.T_world_palm is not None and wp is not None:
        d = float(np.linalg.norm(wp.T[:3, 3] - phase.T_world_palm[:3, 3]))
        ang = rotation_angle(wp.T, phase.T_world_palm)
        if d > p.wrist_tolerance or ang > p.wrist_angle_tolerance:
            out.append(f"palm {1000 * d:.1f} mm / {np.degrees(ang):.1f} deg from its target")
    return "; ".join(out) or "the server has not finished the trajectory"


def _channels_done(client: Any, seqs: dict[str, int]) -> bool:
    s = client.status
    if s is None:
        return False
    for channel, seq in seqs.items():
        if s.number(f"{channel}_seq", -1) < seq or s.values.get(f"{channel}_active") != "false":
            return False
    return True


def execute(
    plan: ExecutionPlan, client: Any, params: ExecuteParams, recorder: Recorder, log: Callable[[str], None]
) -> tuple[list[str], list[str], np.ndarray, np.ndarray, str]:
    """Send the phases of ``plan`` through ``client`` (a connected :class:`hardware.client.RobotClient` with an
    open session), waiting for each to reach its goal (module docstring).

    Returns:
        (phase status, phase reason, phase start (P,) s, phase seconds (P,), abort reason or "").
    """
    from hardware.link import LinkError

    n = len(plan.phases)
    status, reasons = ["skipped"] * n, [""] * n
    start, seconds = np.full(n, np.nan), np.full(n, np.nan)
    abort = ""
    for i, ph in enumerate(plan.phases):
        recorder.phase = i
        t_phase = time.monotonic()
        start[i] = t_phase - recorder.t0
        code, why = "ok", ""
        try:
            seqs: dict[str, int] = {}
            if ph.q is not None:
                seqs["hand"] = client.send_hand(ph.q[None], np.array([ph.hand_time]), ph.name)
                recorder.commands.append((time.monotonic() - recorder.t0, "hand/joint_trajectory", seqs["hand"], i))
            if ph.T_world_palm is not None:
                seqs["wrist"] = client.send_wrist(ph.T_world_palm[None], np.array([ph.wrist_time]), ph.name, ph.motion)
                recorder.commands.append((time.monotonic() - recorder.t0, "wrist/trajectory", seqs["wrist"], i))
            for channel, seq in seqs.items():
                topic = "hand/joint_trajectory" if channel == "hand" else "wrist/trajectory"
                ack = client.wait_ack(topic, seq, params.ack_timeout)
                if not ack.accepted:
                    code, why = "rejected", f"{topic} rejected ({ack.code}): {ack.reason}"
                    break
            if code == "ok":
                deadline = t_phase + ph.duration + params.goal_margin

                def settled(ph: Phase = ph, seqs: dict[str, int] = seqs) -> bool:
                    s = client.status
                    lost = client.link_age() > params.link_timeout
                    held = s is not None and s.mode in ("hold", "estop")
                    return lost or held or (_channels_done(client, seqs) and _reached(client, ph, params))

                client.wait(settled, max(0.0, deadline - time.monotonic()))
                s = client.status
                if client.link_age() > params.link_timeout:
                    code = "link_lost"
                    why = f"no state from the robot for {client.link_age():.2f} s (limit {params.link_timeout:g} s)"
                elif s is not None and s.mode in ("hold", "estop"):
                    code, why = "hold", f"the robot stopped: {s.message}"
                elif not (_channels_done(client, seqs) and _reached(client, ph, params)):
                    code = "timeout"
                    why = (
                        f"goal not reached within {ph.duration + params.goal_margin:.2f} s: "
                        f"{_goal_error(client, ph, plan.joint_names, params)}"
                    )
        except LinkError as exc:
            code, why = "error", str(exc)
        seconds[i] = time.monotonic() - t_phase
        status[i], reasons[i] = code, why
        log(f"  phase {ph.name:<9} {code:<9} {seconds[i]:5.2f} s" + (f"  {why}" if why else ""))
        if code != "ok":
            abort = f"phase {ph.name}: {why}"
            try:
                client.estop()  # stop all motion at once; the operator clears it
            except Exception as exc:  # the link may be gone: say so, the robot's watchdog holds it anyway
                log(f"  e-stop could not be sent ({type(exc).__name__}); the robot's watchdog holds it")
            break
    recorder.phase = -1
    return status, reasons, start, seconds, abort


def _judge(recorder: Recorder, params: ExecuteParams) -> tuple[bool | None, bool | None, float, float]:
    """Lift and press verdicts from the twin's status values during the lift and actuate phases."""
    i_lift, i_act = PHASES.index("lift"), PHASES.index("actuate")
    lift_samples = [s for k, s in recorder.status_during if k == i_lift and "object_lift_m" in s.values]
    act_samples = [s for k, s in recorder.status_during if k == i_act and "press_force_n" in s.values]
    if not lift_samples and not act_samples:
        return None, None, float("nan"), float("nan")
    lift = lift_samples[-1].number("object_lift_m") if lift_samples else float("nan")
    touching = lift_samples[-1].number("hand_object_bodies", 0) if lift_samples else 0
    lifted = bool(lift >= 0.5 * params.lift_height and touching >= 2) if lift_samples else False
    force = max((s.number(PRESS_KEY, s.number("press_force_n", 0.0)) for s in act_samples), default=float("nan"))
    pressed = bool(force >= params.press_force) if act_samples else False
    return lifted, pressed, float(lift), float(force)


#: Preference tiers of :func:`choose_grasp` with the simulate stage's results (names for the log).
SIM_TIERS: tuple[str, ...] = ("passed the simulate stage", "passed its lift and press", "simulated")


def choose_grasp(
    grasps: GraspSet, index: int | None, sim: Any = None, approachable: Callable[[int], bool] | None = None
) -> tuple[int, str]:
    """The row to execute and why (one phrase).

    ``index`` if given. Otherwise, with the simulate stage's results ``sim`` of the same grasps
    (:class:`stages.artifacts.SimResults`), the first tier of :data:`SIM_TIERS` that has rows: those that passed
    every check, else those whose lift and functional press passed, else every row not rejected; within the tier,
    the lowest energy (``grasps.energy`` when the artifact has it) or the first row. With ``approachable`` (row
    -> whether the hand reaches it without hitting the tool, :func:`approach_margin`), the rows it refuses are
    passed over, tier by tier; when it refuses every row of every tier, the choice without it, saying so.
    Without ``sim``: the planner's best (``best_index()`` when the artifact has it), else row 0.

    Raises:
        StageInputError: ``index`` out of range, no grasps, or ``sim`` of other grasps.
    """
    G = len(np.asarray(grasps.T_object_palm))
    if G == 0:
        raise StageInputError("no grasps to execute: the plan stage returned none")
    if index is not None:
        if not 0 <= index < G:
            raise StageInputError(f"execute.grasp = {index}: expected a row in 0..{G - 1}")
        return index, f"row {index} as asked (execute.grasp)"
    if sim is not None:
        passed = np.asarray(sim.passed, dtype=bool)
        if len(passed) != G or sim.object_hash != grasps.object_hash or sim.hand_name != grasps.hand_name:
            raise StageInputError(
                f"the simulate results are of {len(passed)} grasps of {sim.object_name!r} x {sim.hand_name!r}, not of "
                f"these {G} of {grasps.object_name!r} x {grasps.hand_name!r}: rerun stages=[simulate]"
            )
        tiers = (
            passed,
            np.asarray(sim.lift_ok, dtype=bool) & np.asarray(sim.press_ok, dtype=bool),
            ~np.asarray(sim.rejected, dtype=bool),
        )
        energy = np.asarray(getattr(grasps, "energy", np.zeros(G)), dtype=np.float64)
        first: tuple[int, str] | None = None
        for name, rows in zip(SIM_TIERS, tiers, strict=True):
            if not rows.any():
                continue
            idx = np.nonzero(rows)[0]
            idx = idx[np.argsort(energy[idx], kind="stable")]
            why = f"{name}: {int(rows.sum())} of {G}"
            first = first or (int(idx[0]), why)
            if approachable is None:
                return first
            for g in idx:
                if approachable(int(g)):
                    return int(g), f"{why}, its approach clears the tool"
        if first is None:
            raise StageInputError(f"none of the {G} grasps could be simulated (all rejected): nothing to execute")
        return first[0], f"{first[1]}; no simulated grasp's approach clears the tool"
    best = getattr(grasps, "best_index", None)
    return (int(best()), "the planner's best") if callable(best) else (0, "row 0")


def run(
    params: ExecuteParams,
    link_cfg: Mapping[str, Any],
    grasps: GraspSet,
    obj: ObjectModel,
    hand: HandModel,
    hand_cfg: Mapping[str, Any],
    object_cfg: Mapping[str, Any],
    finger: str | None = None,
    log: Callable[[str], None] = print,
    sim: Any = None,
) -> ExecutionResult:
    """Execute one of ``grasps`` on the robot of ``link_cfg`` (the ``hardware`` config), or on a twin.

    Args:
        params: stage parameters. link_cfg: the ``hardware`` mapping.
        grasps: the planner's grasps (checked against ``obj``, ``hand`` and ``finger``).
        obj, hand: the tool and the hand. hand_cfg, object_cfg: their config subtrees (for the twin server).
        finger: functional finger (role or name); default the object's role.
        log: where phase lines go.
        sim: the simulate stage's results of the same grasps (:class:`stages.artifacts.SimResults`), or None;
            with them the grasp executed is one that passed the simulation (:func:`choose_grasp`).

    Raises:
        StageInputError: grasps of another object, hand or finger, a bad row, or simulate results of other grasps.
        LinkError: the robot is not reachable, refuses the credentials, or does not answer.
    """
    from hardware.client import RobotClient
    from hardware.launch import RobotProcess, ephemeral_credentials, free_port, twin_spec
    from hardware.link import LinkError, LinkSettings, read_secret
    from stages.reach import resolve_functional_finger

    finger = resolve_functional_finger(hand, obj, finger)
    if grasps.object_hash != obj.content_hash() or grasps.hand_name != hand.name or grasps.finger != finger:
        raise StageInputError(
            f"the grasps are for {grasps.object_name!r} x {grasps.hand_name!r} finger {grasps.finger!r}, not "
            f"{obj.name!r} x {hand.name!r} finger {finger!r}: rerun stages=[plan]"
        )
    approaches: dict[int, Approach] = {}

    def approach_of(g: int) -> Approach:
        if g not in approaches:
            approaches[g] = approach_margin(hand, obj, np.asarray(grasps.T_object_palm, dtype=np.float64)[g],
                                            np.asarray(grasps.joints, dtype=np.float64)[g], finger, params)
        return approaches[g]

    g, why = choose_grasp(grasps, params.grasp, sim, approachable=lambda g: approach_of(g).direction is not None)
    T_object_palm = np.asarray(grasps.T_object_palm, dtype=np.float64)[g]
    q_grasp = np.asarray(grasps.joints, dtype=np.float64)[g]
    # A straight approach whose open hand clears the tool (else the palm's axis at the configured margin, and
    # the log says how deep that goes into the tool).
    way = approach_of(g)
    if way.direction is None:
        log(f"  grasp {g}: every approach tried goes into the tool (along the palm's axis {1000 * way.depth:.1f} mm)")
    else:
        tilt = np.degrees(np.arccos(np.clip(way.direction @ approach_directions(hand, T_object_palm)[0], -1, 1)))
        log(f"  grasp {g}: approach {tilt:.0f} deg off the palm's axis, the hand {way.margin:.2f} rad open of the plan")
    params = dataclasses.replace(params, open_margin=way.margin)
    link = LinkSettings.from_config(link_cfg)
    server = None
    with tempfile.TemporaryDirectory(prefix="funcgrasp_twin_") as tmp:
        if params.start_twin:
            creds = ephemeral_credentials(Path(tmp), [link.planner_user])
            link = LinkSettings.from_config({
                **link.to_config(), "endpoint": f"tcp/127.0.0.1:{free_port()}", "allow_network": False,
                "credentials": str(creds["credentials"]), "planner_secret": str(creds[link.planner_user]),
            })
            spec = twin_spec(link.to_config(), hand_cfg, object_cfg, params.twin_overrides, finger)
            log(f"  starting a MuJoCo twin on {link.endpoint}")
            server = RobotProcess.start(spec, spec_dir=Path(tmp))
        if link.planner_secret is None:
            raise LinkError("hardware.planner_secret = null: give the file with the planner's user:password")
        user, password = read_secret(link.planner_secret)
        t0 = time.monotonic()
        recorder = Recorder(t0)
        client = RobotClient(link, user, password, params.heartbeat_period, on_sample=recorder)
        try:
            client.connect()
            desc = client.open_session()
            if desc["limits"]["joint_names"] != list(hand.joint_names):
                raise LinkError(
                    f"the robot's joints {desc['limits']['joint_names'][:4]}... are not hand {hand.name!r}'s joints"
                )
            if desc.get("object_hash") not in (None, obj.content_hash()):
                raise LinkError(
                    f"the robot's twin simulates object {desc.get('object')!r}, not {obj.name!r} (another content hash)"
                )
            def have_state() -> bool:
                return None not in (client.joint_state, client.wrist_pose, client.object_pose)

            if not client.wait(have_state, link.connect_timeout):
                raise LinkError(
                    f"no joint_states, wrist/pose and object_pose from the robot within {link.connect_timeout:g} s "
                    "(a real robot needs a perception node publishing the tool's pose on object_pose)"
                )
            plan = plan_execution(
                hand, T_object_palm, q_grasp, finger, obj.function_direction, client.object_pose.T,
                client.wrist_pose.T, client.joint_state.q, params, approach_object=way.direction,
            )
            log(f"  executing grasp {g} ({why}) on {desc.get('driver', '?')} ({link.endpoint}, prefix {link.prefix})")
            status, reasons, start, seconds, abort = execute(plan, client, params, recorder, log)
            robot = {k: desc.get(k) for k in ("driver", "hand", "object", "finger")}
        finally:
            client.close()
            if server is not None:
                server.stop()
    lifted, pressed, lift, force = _judge(recorder, params)
    if abort:
        outcome, reason = "aborted", abort
    elif lifted is False or pressed is False:
        outcome = "failed"
        failures = (("the tool was not lifted", lifted is False), ("the part was not pressed", pressed is False))
        reason = "; ".join(w for w, bad in failures if bad)
    else:
        outcome, reason = "succeeded", ""
    return _result(recorder, plan, status, reasons, start, seconds, outcome, reason, lifted, pressed, lift, force,
                   g, robot, hand, obj, finger)


def _result(
    rec: Recorder, plan: ExecutionPlan, status: list[str], reasons: list[str], start: np.ndarray,
    seconds: np.ndarray, outcome: str, reason: str, lifted: bool | None, pressed: bool | None, lift: float,
    force: float, g: int, robot: dict[str, Any], hand: HandModel, obj: ObjectModel, finger: str,
) -> ExecutionResult:
    n = len(plan.joint_names)
    states = rec.states
    acks = [rec.acks.get((c[1], c[2])) for c in rec.commands]
    twin = [s for _, s in rec.status_during if "object_lift_m" in s.values]
    return ExecutionResult(
        outcome=outcome,
        reason=reason,
        phases=[p.name for p in plan.phases],
        phase_status=status,
        phase_reason=reasons,
        phase_start=start,
        phase_seconds=seconds,
        lifted=lifted,
        pressed=pressed,
        lift_height=lift,
        press_force=force,
        state_time=np.array([s[0] for s in states], dtype=np.float64),
        state_q=np.array([s[1] for s in states], dtype=np.float64).reshape(-1, n),
        state_qd=np.array([s[2] for s in states], dtype=np.float64).reshape(-1, n),
        state_phase=np.array([s[3] for s in states], dtype=np.int32),
        wrist_time=np.array([w[0] for w in rec.wrist], dtype=np.float64),
        wrist_pose=np.array([w[1] for w in rec.wrist], dtype=np.float64).reshape(-1, 4, 4),
        command_time=np.array([c[0] for c in rec.commands], dtype=np.float64),
        command_seq=np.array([c[2] for c in rec.commands], dtype=np.int64),
        command_phase=np.array([c[3] for c in rec.commands], dtype=np.int32),
        command_accepted=np.array([a is not None and a.accepted for a in acks], dtype=bool),
        command_topics=[c[1] for c in rec.commands],
        command_reasons=["no reply" if a is None else ("" if a.accepted else f"{a.code}: {a.reason}") for a in acks],
        grasp_index=g,
        joint_names=list(plan.joint_names),
        robot=robot,
        hand_name=hand.name,
        object_name=obj.name,
        object_hash=obj.content_hash(),
        finger=finger,
        object_time=np.array([o[0] for o in rec.objects], dtype=np.float64),
        object_pose=np.array([o[1] for o in rec.objects], dtype=np.float64).reshape(-1, 4, 4),
        twin_time=np.array([s.received - rec.t0 for s in twin], dtype=np.float64),
        twin_lift=np.array([s.number("object_lift_m") for s in twin], dtype=np.float64),
        twin_press=np.array([s.number(PRESS_KEY, s.number("press_force_n")) for s in twin], dtype=np.float64),
        twin_dropped=np.array([s.number("dropped_time_s", 0.0) for s in twin], dtype=np.float64),
    )
