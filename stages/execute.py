"""The execute stage: a planned functional grasp executed on a robot, phase by phase (the paper's section VI-C).

The paper's real-robot evaluation grasps the tool with the holding fingers, lifts it
and pulls the trigger (or presses the button) with the functional finger.
:func:`plan_execution` turns one grasp into that sequence of phases, in the robot's
world frame (the tool's pose comes from the robot's ``object_pose`` topic):

1. ``pregrasp``: a free-space move of the palm to the pre-grasp pose,
   ``pre_grasp_offset`` back along the palm's approach axis from the grasp pose,
   while the hand opens (closing DOF ``open_margin`` open of the plan);
2. ``approach``: a straight line from the pre-grasp pose to the grasp pose (``approach_motion``
   ``linear``), or a free-space move (``free``: the arm's planner finds the path; the twin,
   which has none, turns contacts off for it, as the simulate stage's approach does);
3. ``preshape``: the functional finger to its planned configuration (on the part);
4. ``close``: the holding fingers to the plan plus ``squeeze`` (they stop on the tool:
   position servos turn the remaining error into grip force);
5. ``lift``: the palm ``lift_height`` straight up (world +z);
6. ``actuate``: the functional finger's own DOF move so that its pad would travel
   ``press_travel`` along the function direction t (pseudo-inverse of the pad
   Jacobian over those DOF, as the simulate stage's press), and beyond that by the
   setpoint offset at which the hand's position servos (gains from its MJCF) push the
   blocked pad along t with ``PRESS_FORCE_MARGIN`` x ``press_force`` (:func:`press_offset`):
   a 2 cm travel alone asks the Shadow Hand's 0.5-1 N m/rad servos for about 1 N;
7. ``release``: the hand opens.

:func:`execute` sends each phase (hand and palm trajectories, rest-to-rest
minimum-jerk segments timed within the planner's nominal speeds), waits for the
server's acknowledgements and for the robot's state to reach the phase goal within
the phase's duration plus ``goal_margin`` (joints within ``joint_tolerance``, or, for
joints expected to stop on contact, at rest; the palm within ``wrist_tolerance`` and
``wrist_angle_tolerance``), records every state sample, and on any rejection,
timeout, lost link (no state for ``link_timeout``) or robot hold engages the e-stop
and reports. With a twin, the lift and press are judged from its diagnostics (tool
lifted by at least half of ``lift_height`` and still touching the hand; at least
``press_force`` N on the functional part along t during ``actuate``, from the twin's
``press_force_peak_n``: the largest push since its previous status sample, so no peak
falls between samples).

:func:`run` is the stage: it picks the grasp (:func:`choose_grasp`: with the simulate stage's
results, one that passed there, and of those one whose straight approach clears the tool:
:func:`approach_margin` tries the palm's approach axis and directions tilted from it, and
narrower open hands, against the exact mesh distance, since the simulate stage's approach
runs with contacts off and a hand that hits the tool on the way knocks it over), connects (or starts a twin on
loopback with fresh credentials), plans and executes, and returns an
:class:`ExecutionResult`. Lengths metres, angles radians, times seconds, forces newtons.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any, ClassVar, Protocol, runtime_checkable

import mujoco
import numpy as np
import torch

from stages.errors import StageInputError
from stages.hand_model import HandModel
from stages.object_geometry import signed_distance
from stages.object_model import ObjectModel
from stages.params import get_float, get_int, reject_unknown
from stages.simulate import closing_signs, own_dofs

#: Phase names, in order.
PHASES: tuple[str, ...] = ("pregrasp", "approach", "preshape", "close", "lift", "actuate", "release")
#: Outcomes: every phase reached its goal and the twin saw the lift and the press (or no twin judged them);
#: every phase reached its goal but the lift or the press failed; a phase failed and the robot was stopped.
OUTCOMES: tuple[str, ...] = ("succeeded", "failed", "aborted")
#: The twin's status value judged for the press: the largest push along t since its previous status sample, N.
PRESS_KEY = "press_force_peak_n"
#: Shortest trajectory, s.
MIN_DURATION = 0.1
#: Fractions of ``open_margin`` tried, widest first, for a pre-grasp hand that clears the tool.
OPEN_MARGIN_FRACTIONS: tuple[float, ...] = (1.0, 0.6, 0.3)
#: Deepest penetration of the hand's collision spheres into the tool allowed on the way to the grasp, m
#: (the plan's own grasps may penetrate up to 2 mm).
APPROACH_CLEARANCE = 0.002
#: Poses checked along the approach (pre-grasp to grasp) and along the preshape.
APPROACH_SAMPLES = 6
#: Approach directions tried after the palm's own approach axis: tilted from it by these angles (degrees), at
#: APPROACH_AZIMUTHS azimuths each; the least tilted one whose approach clears the tool is taken.
APPROACH_TILTS_DEG: tuple[float, ...] = (30.0, 60.0, 90.0)
APPROACH_AZIMUTHS = 8
#: Smallest gap between collision geoms of different fingers in the open hand and the preshape, m: the twin and a
#: real hand keep finger-finger contacts on, and straightened fingers at the plan's spreads may cross.
FINGER_CLEARANCE = 0.001
#: Fractions of the way from the plan's to the rest spread tried (first first) for the holding fingers' non-closing
#: DOF (abduction, thumb rotation) in the open hand and the preshape, until their fingers clear each other.
SPREAD_BLENDS: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)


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
    """Parameters of the execute stage (config group ``execute``), see the module docstring.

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


# ----------------------------------------------------------------------------------------------
# The plan


@dataclass(frozen=True)
class Phase:
    """One phase: what the hand and the palm do.

    Attributes:
        name: one of :data:`PHASES`.
        q: (n,) hand joint target, rad (HandModel order), or None: the hand keeps its setpoint.
        hand_time: s to reach ``q``.
        T_world_palm: (4, 4) palm target in the robot's world frame, or None: the palm keeps its setpoint.
        wrist_time: s to reach it. motion: ``linear`` (straight line) or ``free`` (free-space transit).
        contact: (n,) bool, joints that may stop on the tool short of ``q`` (at rest counts as reached).
    """

    name: str
    q: np.ndarray | None
    hand_time: float
    T_world_palm: np.ndarray | None
    wrist_time: float
    motion: str = "linear"
    contact: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    @property
    def duration(self) -> float:
        hand = self.hand_time if self.q is not None else 0.0
        return max(hand, self.wrist_time if self.T_world_palm is not None else 0.0)


@dataclass(frozen=True)
class ExecutionPlan:
    """The phases of one grasp, in the robot's world frame.

    Attributes:
        phases: in order. T_world_object: (4, 4) the tool's pose the plan was made for.
        T_world_grasp: (4, 4) the planned palm pose. t_world: (3,) unit function direction.
        q_grasp: (n,) the planned joints. joint_names: (n).
    """

    phases: tuple[Phase, ...]
    T_world_object: np.ndarray
    T_world_grasp: np.ndarray
    t_world: np.ndarray
    q_grasp: np.ndarray
    joint_names: tuple[str, ...]


def _segment_time(distance: np.ndarray | float, speed: float, acceleration: float) -> float:
    """Shortest rest-to-rest minimum-jerk duration (s) over the largest |distance| (hardware.trajectory's peaks)."""
    from hardware.trajectory import segment_duration

    d = float(np.max(np.abs(distance))) if np.size(distance) else 0.0
    return max(MIN_DURATION, segment_duration(d, speed, acceleration))


def _rotation_angle(A: np.ndarray, B: np.ndarray) -> float:
    R = A[:3, :3].T @ B[:3, :3]
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def _wrist_time(A: np.ndarray, B: np.ndarray, p: ExecuteParams) -> float:
    d = float(np.linalg.norm(B[:3, 3] - A[:3, 3]))
    return max(
        _segment_time(d, p.wrist_speed, p.wrist_acceleration),
        _segment_time(_rotation_angle(A, B), p.wrist_angular_speed, p.wrist_angular_acceleration),
    )


#: The press is commanded to push with this multiple of ``press_force`` once the pad is on the part.
PRESS_FORCE_MARGIN = 3.0


def servo_stiffness(hand: HandModel) -> np.ndarray:
    """(n_dof, n_dof) stiffness of the hand's position servos in DOF space, N m/rad (or N/m for a prismatic DOF).

    From the hand model's own MJCF actuators (gain kp, joint or fixed-tendon transmission ``L``): a setpoint
    ``da`` beyond where a blocked finger stands makes generalised DOF forces ``C^T L^T diag(kp) L C da``.
    """
    from stages.sim_scene import _actuator_length_matrix

    model = hand.mj_model
    adr = np.array([model.jnt_qposadr[mujoco_joint(model, n)] for n in hand.joint_names])
    L = _actuator_length_matrix(model, adr, hand.meta.model_path.name)
    C = hand.coupling.detach().cpu().numpy()
    kp = np.asarray(model.actuator_gainprm[:, 0], dtype=np.float64)
    LC = L @ C
    return LC.T @ (kp[:, None] * LC)


def mujoco_joint(model: Any, name: str) -> int:
    """Joint id of ``name`` in a MuJoCo model."""
    import mujoco

    return int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name))


def press_offset(
    hand: HandModel, J: np.ndarray, own: list[int], t_world: np.ndarray, params: ExecuteParams
) -> np.ndarray:
    """(len(own),) DOF offset of the functional finger's own DOF that makes its position servos push the pad along
    ``t_world`` with ``PRESS_FORCE_MARGIN * press_force`` N once it is blocked on the part (rad).

    The servos' generalised force for a pad force F is ``J^T F`` (``J`` (3, len(own)): pad velocity per own DOF);
    dividing by their stiffness (:func:`servo_stiffness`) gives the setpoint beyond the blocked pose. Without it a
    2 cm travel into a rigid trigger asks the Shadow Hand's 0.5-1 N m/rad servos for about 1 N.
    """
    K = servo_stiffness(hand)[np.ix_(own, own)]
    return np.linalg.pinv(K) @ (J.T @ (PRESS_FORCE_MARGIN * params.press_force * t_world))


@cache
def _finger_geom_pairs(hand: HandModel) -> tuple[tuple[int, int], ...]:
    """Pairs of the hand's MJCF geoms on different fingers that MuJoCo's collision filter lets touch."""
    m = hand.mj_model
    finger_of_body = np.full(m.nbody, -1)
    finger_of_body[: hand.tree.n_bodies] = hand.body_fingers().detach().cpu().numpy()
    on_finger = [g for g in range(m.ngeom) if finger_of_body[m.geom_bodyid[g]] >= 0]
    return tuple(
        (g1, g2)
        for i, g1 in enumerate(on_finger)
        for g2 in on_finger[i + 1 :]
        if finger_of_body[m.geom_bodyid[g1]] != finger_of_body[m.geom_bodyid[g2]]
        and (m.geom_contype[g1] & m.geom_conaffinity[g2] or m.geom_contype[g2] & m.geom_conaffinity[g1])
    )


def finger_clearance(hand: HandModel, q: np.ndarray) -> float:
    """Smallest distance (m; negative: they overlap) between collision geoms of different fingers at joints ``q``
    (n,), by MuJoCo's geom distance on the hand's own model (the twin's geometry; pairs farther than 5 cm count as
    5 cm)."""
    m = hand.mj_model
    d = mujoco.MjData(m)
    for name, value in zip(hand.joint_names, np.asarray(q, dtype=np.float64), strict=True):
        d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]] = value
    mujoco.mj_kinematics(m, d)
    distmax = 0.05
    return float(min((mujoco.mj_geomDistance(m, d, g1, g2, distmax, None) for g1, g2 in _finger_geom_pairs(hand)),
                     default=distmax))


def preshape_joints(hand: HandModel, q: np.ndarray, finger: str, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """The open hand of the pre-grasp and approach, and the preshape, for the grasp's joints ``q`` (n,).

    Returns ``q_open`` (n,): every closing DOF ``margin`` rad open of the plan (clamped to its limits), and
    ``q_pre`` (n,): the holding fingers so, the functional finger as planned. The holding fingers' non-closing DOF
    (spreads) stay as planned unless their straightened fingers would cross: then they move toward the rest
    spread (0, clamped), by the first of :data:`SPREAD_BLENDS` that leaves :data:`FINGER_CLEARANCE` between the
    fingers in both (:func:`finger_clearance`; the plan's spreads when none does).
    """
    C = hand.coupling.detach().cpu().numpy()
    offset = hand.joint_offset.detach().cpu().numpy()
    lo, hi = hand.a_lower.detach().cpu().numpy(), hand.a_upper.detach().cpu().numpy()
    q = np.asarray(q, dtype=np.float64)
    a = hand.dofs_from_joints(torch.as_tensor(q, dtype=hand.dtype, device=hand.device)).detach().cpu().numpy()
    sign = closing_signs(hand, q)
    holding = np.ones(hand.n_dof, dtype=bool)
    holding[own_dofs(hand, finger)] = False
    q_of = lambda dofs: offset + C @ np.clip(dofs, lo, hi)  # noqa: E731 - within the joint limits by construction
    spread = holding & (sign == 0)
    rest = np.clip(np.zeros(hand.n_dof), lo, hi)
    first: tuple[np.ndarray, np.ndarray] | None = None
    for blend in SPREAD_BLENDS if spread.any() else (0.0,):
        b = np.where(spread, a + blend * (rest - a), a)
        q_open, q_pre = q_of(b - margin * sign), q_of(b - np.where(holding, margin * sign, 0.0))
        first = first or (q_open, q_pre)
        if min(finger_clearance(hand, q_open), finger_clearance(hand, q_pre)) >= FINGER_CLEARANCE:
            return q_open, q_pre
    return first


def approach_directions(hand: HandModel, T_object_palm: np.ndarray) -> np.ndarray:
    """Unit directions (D, 3), object frame, the hand may move along onto the grasp: the palm's approach axis
    first, then tilted from it by :data:`APPROACH_TILTS_DEG` at :data:`APPROACH_AZIMUTHS` azimuths each."""
    T = np.asarray(T_object_palm, dtype=np.float64)
    a = T[:3, :3] @ hand.palm_approach.detach().cpu().numpy()
    a /= np.linalg.norm(a)
    e = np.eye(3)[int(np.argmin(np.abs(a)))]
    u = np.cross(a, e)
    u /= np.linalg.norm(u)
    v = np.cross(a, u)
    out = [a]
    for tilt in np.radians(APPROACH_TILTS_DEG):
        for phi in 2 * np.pi * np.arange(APPROACH_AZIMUTHS) / APPROACH_AZIMUTHS:
            out.append(np.cos(tilt) * a + np.sin(tilt) * (np.cos(phi) * u + np.sin(phi) * v))
    return np.asarray(out)


def approach_penetration(
    hand: HandModel, obj: ObjectModel, T_object_palm: np.ndarray, q: np.ndarray, finger: str, margin: float,
    pre_grasp_offset: float, direction: np.ndarray | None = None,
    preshape: tuple[np.ndarray, np.ndarray] | None = None,
) -> float:
    """Deepest penetration (m; <= 0: clear) of the hand's collision spheres into the tool on the way to a grasp.

    Checked at :data:`APPROACH_SAMPLES` poses of the approach (the open hand, ``margin`` rad open of the
    grasp's joints ``q`` (n,), from the pre-grasp pose ``pre_grasp_offset`` m back along ``direction`` (3,)
    (object frame; None: the palm's approach axis) to the grasp pose ``T_object_palm`` (4, 4)) and of the
    preshape at the grasp pose (the functional finger from open to planned), against the exact mesh distance.
    The twin and a real hand keep contacts on there, so a hand that collides on the way knocks the tool before
    it closes. ``preshape``: :func:`preshape_joints` of these arguments, if the caller has it.
    """
    q_open, q_pre = preshape_joints(hand, q, finger, margin) if preshape is None else preshape
    T = np.asarray(T_object_palm, dtype=np.float64)
    approach = approach_directions(hand, T)[0] if direction is None else np.asarray(direction, dtype=np.float64)
    s = np.linspace(0.0, 1.0, APPROACH_SAMPLES)
    poses = np.repeat(T[None], 2 * APPROACH_SAMPLES, axis=0)
    poses[:APPROACH_SAMPLES, :3, 3] -= ((1.0 - s) * pre_grasp_offset)[:, None] * approach
    joints = np.concatenate([np.repeat(q_open[None], APPROACH_SAMPLES, 0), q_open + s[:, None] * (q_pre - q_open)])
    t = lambda x: torch.as_tensor(x, dtype=hand.dtype, device=hand.device)  # noqa: E731
    centers = hand.spheres(t(joints), T_world_palm=t(poses)).detach().cpu().numpy()  # (P, S, 3)
    depth = hand.sphere_radius.detach().cpu().numpy() - signed_distance(obj.mesh, centers.reshape(-1, 3)).reshape(
        centers.shape[:2])
    return float(depth.max())


@dataclass(frozen=True)
class Approach:
    """How the hand reaches a grasp: ``margin`` (rad) open of the plan, along ``direction`` (3,), object frame
    (None: no direction tried clears the tool); ``depth``: the approach's deepest penetration, m."""

    margin: float
    direction: np.ndarray | None
    depth: float


def approach_margin(
    hand: HandModel, obj: ObjectModel, T_object_palm: np.ndarray, q: np.ndarray, finger: str, params: ExecuteParams
) -> Approach:
    """The first approach, by direction (:func:`approach_directions`, least tilted first) and then the widest of
    :data:`OPEN_MARGIN_FRACTIONS` x ``params.open_margin``, whose penetration (:func:`approach_penetration`) is
    at most :data:`APPROACH_CLEARANCE`; else the configured margin along the palm's axis, direction None."""
    first = None
    shapes: dict[float, tuple[np.ndarray, np.ndarray]] = {}  # the open hand per margin, the same for every direction
    for direction in approach_directions(hand, T_object_palm):
        for fraction in OPEN_MARGIN_FRACTIONS:
            margin = fraction * params.open_margin
            if margin not in shapes:
                shapes[margin] = preshape_joints(hand, q, finger, margin)
            depth = approach_penetration(hand, obj, T_object_palm, q, finger, margin, params.pre_grasp_offset,
                                         direction, shapes[margin])
            first = depth if first is None else first
            if depth <= APPROACH_CLEARANCE:
                return Approach(margin, direction, depth)
    return Approach(params.open_margin, None, float(first))


def plan_execution(
    hand: HandModel,
    T_object_palm: np.ndarray,
    q: np.ndarray,
    finger: str,
    function_direction: np.ndarray,
    T_world_object: np.ndarray,
    T_world_palm_now: np.ndarray,
    q_now: np.ndarray,
    params: ExecuteParams,
    approach_object: np.ndarray | None = None,
) -> ExecutionPlan:
    """The phases (module docstring) of the grasp (``T_object_palm`` (4, 4), joints ``q`` (n,)).

    Args:
        hand: the hand. finger: the functional finger. function_direction: (3,) unit t, object frame.
        T_world_object: (4, 4) the tool's pose in the robot's world frame.
        T_world_palm_now, q_now: the robot's current palm pose (4, 4) and joints (n,) (the first phase's start).
        params: the stage parameters.
        approach_object: (3,) the direction the hand moves along onto the grasp, object frame
            (:func:`approach_margin`); None: the palm's approach axis.
    """
    C = hand.coupling.detach().cpu().numpy()
    offset = hand.joint_offset.detach().cpu().numpy()
    lo, hi = hand.a_lower.detach().cpu().numpy(), hand.a_upper.detach().cpu().numpy()
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=hand.dtype, device=hand.device)  # noqa: E731
    q = np.asarray(q, dtype=np.float64)
    a = hand.dofs_from_joints(t(q)).detach().cpu().numpy()
    sign = closing_signs(hand, q)
    own = own_dofs(hand, finger)
    holding = np.ones(hand.n_dof, dtype=bool)
    holding[own] = False
    q_of = lambda dofs: offset + C @ np.clip(dofs, lo, hi)  # noqa: E731 - within the joint limits by construction

    q_open, q_pre = preshape_joints(hand, q, finger, params.open_margin)
    a_close = a + np.where(holding, params.squeeze * sign, 0.0)
    q_close = q_of(a_close)
    # Press: the pad's travel along t per unit of the finger's own DOF (pseudo-inverse of its Jacobian).
    T_world_object = np.asarray(T_world_object, dtype=np.float64)
    t_world = T_world_object[:3, :3] @ np.asarray(function_direction, dtype=np.float64)
    T_world_grasp = T_world_object @ np.asarray(T_object_palm, dtype=np.float64)
    chain = hand.finger_joints[finger]
    J_chain = hand.finger_jacobian(t(q), finger, t(T_world_grasp)).detach().cpu().numpy()
    J = J_chain @ C[chain][:, own]
    a_press = a_close.copy()
    a_press[own] += params.press_travel * (np.linalg.pinv(J) @ t_world) + press_offset(hand, J, own, t_world, params)
    q_press = q_of(a_press)

    if approach_object is None:
        approach = T_world_grasp[:3, :3] @ hand.palm_approach.detach().cpu().numpy()
    else:
        approach = T_world_object[:3, :3] @ np.asarray(approach_object, dtype=np.float64)
    approach /= np.linalg.norm(approach)
    T_pre = T_world_grasp.copy()
    T_pre[:3, 3] -= params.pre_grasp_offset * approach
    T_lift = T_world_grasp.copy()
    T_lift[2, 3] += params.lift_height

    touching = np.any(C[:, holding] != 0, axis=1)  # the holding fingers' joints: any may stop on the tool
    pressing = np.any(C[:, own] != 0, axis=1)
    none = np.zeros(hand.n_joints, dtype=bool)
    jp = params

    def hand_time(q0: np.ndarray, q1: np.ndarray) -> float:
        return _segment_time(np.asarray(q1) - np.asarray(q0), jp.joint_speed, jp.joint_acceleration)

    q_now = np.asarray(q_now, dtype=np.float64)
    phases = (
        Phase("pregrasp", q_open, hand_time(q_now, q_open), T_pre, _wrist_time(T_world_palm_now, T_pre, jp), "free",
              none),
        Phase("approach", None, 0.0, T_world_grasp, _wrist_time(T_pre, T_world_grasp, jp), jp.approach_motion, none),
        Phase("preshape", q_pre, hand_time(q_open, q_pre), None, 0.0, "linear", touching | pressing),
        Phase("close", q_close, hand_time(q_pre, q_close), None, 0.0, "linear", touching | pressing),
        Phase("lift", None, 0.0, T_lift, _wrist_time(T_world_grasp, T_lift, jp), "linear", touching | pressing),
        Phase("actuate", q_press, hand_time(q_close, q_press), None, 0.0, "linear", touching | pressing),
        Phase("release", q_open, hand_time(q_press, q_open), None, 0.0, "linear", none),
    )
    return ExecutionPlan(
        phases=phases,
        T_world_object=T_world_object,
        T_world_grasp=T_world_grasp,
        t_world=t_world,
        q_grasp=q,
        joint_names=tuple(hand.joint_names),
    )


# ----------------------------------------------------------------------------------------------
# The result


@dataclass(frozen=True)
class ExecutionResult:
    """Output of the execute stage: what was sent, what the robot did, and the outcome.

    P phases (planned), S joint-state samples, C commands. Times are seconds from the start of the execution
    (this process's monotonic clock).

    Attributes:
        outcome: one of :data:`OUTCOMES`. reason: one line (empty when succeeded).
        phases: phase names (P). phase_status: per phase "ok", "rejected", "timeout", "link_lost", "hold",
            "error" or "skipped". phase_reason: one line each. phase_start, phase_seconds: (P,) s.
        lifted, pressed: the twin's verdicts (None: no twin diagnostics to judge by).
        lift_height: m the tool rose (twin; NaN otherwise). press_force: N, largest push along t during actuate.
        state_time: (S,) s. state_q, state_qd: (S, n) rad, rad/s. state_phase: (S,) int phase index (-1 before).
        wrist_time: (W,) s; wrist_pose: (W, 4, 4) palm poses, robot world frame.
        command_time: (C,) s. command_seq: (C,) int. command_phase: (C,) int. command_accepted: (C,) bool.
        command_topics, command_reasons: (C) strings.
        grasp_index: the row executed. joint_names: (n). robot: the server's description (driver, hand, object).
        hand_name, object_name, object_hash, finger: what was executed.
        object_time: (O,) s; object_pose: (O, 4, 4) the tool's pose (``object_pose`` topic), robot world frame.
        twin_time: (K,) s of the status samples with twin figures; twin_lift: (K,) m the tool's lift;
            twin_press: (K,) N, the largest push on the functional part along t since the previous status sample;
            twin_dropped: (K,) s of simulated time the twin has dropped so far, having fallen more than its
            ``max_lag`` behind the wall clock (a loaded machine: the motion it simulates is then not the one
            commanded, and its verdicts are less trustworthy).
    """

    STAGE: ClassVar[str] = "execute"
    SCHEMA_VERSION: ClassVar[int] = 2

    outcome: str
    reason: str
    phases: list[str]
    phase_status: list[str]
    phase_reason: list[str]
    phase_start: np.ndarray
    phase_seconds: np.ndarray
    lifted: bool | None
    pressed: bool | None
    lift_height: float
    press_force: float
    state_time: np.ndarray
    state_q: np.ndarray
    state_qd: np.ndarray
    state_phase: np.ndarray
    wrist_time: np.ndarray
    wrist_pose: np.ndarray
    command_time: np.ndarray
    command_seq: np.ndarray
    command_phase: np.ndarray
    command_accepted: np.ndarray
    command_topics: list[str]
    command_reasons: list[str]
    grasp_index: int
    joint_names: list[str]
    robot: dict[str, Any]
    hand_name: str
    object_name: str
    object_hash: str
    finger: str
    object_time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    object_pose: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    twin_time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    twin_lift: np.ndarray = field(default_factory=lambda: np.zeros(0))
    twin_press: np.ndarray = field(default_factory=lambda: np.zeros(0))
    twin_dropped: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def summary(self) -> str:
        """One line: outcome, the phases' results, lift and press, and the twin's dropped time if any."""
        done = [f"{n} {s}" for n, s in zip(self.phases, self.phase_status, strict=True) if s != "skipped"]
        verdict = ""
        if self.lifted is not None:
            verdict = (
                f"; lifted {'yes' if self.lifted else 'no'} ({100 * self.lift_height:.1f} cm), pressed "
                f"{'yes' if self.pressed else 'no'} ({self.press_force:.2f} N)"
            )
        dropped = self.dropped_during_phases()
        if dropped > 0:
            verdict += f"; the twin fell behind the wall clock and dropped {dropped:.2f} s of simulated time"
        why = f" ({self.reason})" if self.reason else ""
        return f"{self.outcome}{why}: grasp {self.grasp_index}, " + ", ".join(done) + verdict

    def dropped_during_phases(self) -> float:
        """Seconds of simulated time the twin dropped from the first phase's start on (0 without a twin): what
        it drops while starting up, before any command, changes no motion."""
        if len(self.twin_dropped) == 0 or not np.isfinite(self.phase_start[0]):
            return 0.0
        before = self.twin_dropped[self.twin_time <= self.phase_start[0]]
        return float(self.twin_dropped[-1] - (before[-1] if len(before) else 0.0))

    def log_lines(self) -> list[str]:
        """The command and state log as JSON lines (commands, then joint states; times s from the start)."""
        out = []
        for i in range(len(self.command_seq)):
            out.append(json.dumps({
                "t": round(float(self.command_time[i]), 6), "kind": "command", "topic": self.command_topics[i],
                "seq": int(self.command_seq[i]), "phase": self.phases[int(self.command_phase[i])],
                "accepted": bool(self.command_accepted[i]), "reason": self.command_reasons[i],
            }))
        for i in range(len(self.state_time)):
            k = int(self.state_phase[i])
            out.append(json.dumps({
                "t": round(float(self.state_time[i]), 6), "kind": "joint_states",
                "phase": self.phases[k] if k >= 0 else "", "q": np.round(self.state_q[i], 6).tolist(),
                "qd": np.round(self.state_qd[i], 6).tolist(),
            }))
        return out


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


# ----------------------------------------------------------------------------------------------
# Execution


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
        if _rotation_angle(wp.T, phase.T_world_palm) > p.wrist_angle_tolerance:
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
        ang = _rotation_angle(wp.T, phase.T_world_palm)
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
