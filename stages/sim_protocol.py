"""The per-grasp simulation protocol: close, lift, functional press, 4 N disturbance, collapse force.

The paper's real-robot evaluation (section VI-C, Table II) plus the six-direction
test of peers (DexGraspBench), run in the scene of :mod:`stages.sim_scene`
(world frame = the object frame at the start; gravity along -z):

0. **Penetration check** (before simulating): the hand at the planned palm pose and
   joints; the deepest hand-object contact of the MuJoCo collision shapes must be
   under ``max_penetration``, or the grasp is rejected and not simulated.
1. **Grasp.** The hand starts open (the closing DOF opened by ``open_margin`` from
   the planned configuration) at ``pre_grasp_offset`` back along the approach
   axis and moves to the planned palm pose (``approach_time``, minimum-jerk) with
   contacts off: the approach path is the arm planner's concern, not the grasp's.
   Contacts come on and the fingers close (``close_time``, a linear ramp of the
   actuator targets) to the planned configuration plus a squeeze margin on the
   holding fingers that touch the object, the functional finger resting at its
   planned configuration on the functional part, while the object is held in
   place (a weld to the world stands for the support it rests on). The object
   is released into the hand for half of ``settle_time`` without gravity; then
   its in-hand pose (centre of mass and orientation in the palm frame) becomes
   the lift's reference and gravity comes on for the other half.
2. **Lift** the wrist ``lift_height`` (10 cm) along +z in ``lift_time`` (1 s,
   minimum-jerk): passes if the in-hand deviation stays under ``max_deviation``
   (2 cm) and ``max_angle`` (15 deg) throughout.
3. **Functional press.** The functional finger's own DOF targets move so that its
   pad would travel ``press_travel`` along the function direction t
   (pseudo-inverse of the pad Jacobian over those DOF) in ``press_time``: passes
   once the finger's contacts on the functional part region (those of its pad and
   of the other links its own DOF move) push the object along t
   with at least ``press_force`` (1 N) while the object has moved under
   ``press_max_deviation`` (1 cm) in the hand. The finger then returns to rest.
4. **Disturbance.** From the same settled state, in turn, a force of
   ``disturb_force`` (4 N) on the object's centre of mass along +x, -x, +y, -y, +z,
   -z (world, ``xfrc_applied``) for ``disturb_time``; each direction records the
   largest in-hand deviation; the grasp holds if the object stays in hand (under
   ``max_deviation`` and ``max_angle``) in all six.
5. **Collapse force.** From that state again, a force along the weakest direction
   (largest deviation in step 4) ramped linearly from 0 to ``collapse_max_force``
   (30 N) over ``collapse_time``; the force at which the object leaves the hand is
   recorded (``collapse_max_force`` and ``collapse_held`` if it never does).

A grasp passes when steps 2-4 pass. The rollout is deterministic: MuJoCo is, and
every grasp starts from a reset state. Lengths metres, angles radians, forces
newtons, times seconds.
"""

from __future__ import annotations

import multiprocessing
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import mujoco
import numpy as np
from scipy.spatial import cKDTree

from stages.sim_scene import GRAVITY, SceneSpec, SimScene

#: Disturbance directions in the world frame, in the order tested.
DIRECTION_NAMES: tuple[str, ...] = ("+x", "-x", "+y", "-y", "+z", "-z")
DIRECTIONS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)
#: Interval between deviation and contact checks, seconds (targets and forces update every step).
CHECK_INTERVAL = 0.01

#: An observer of a rollout, called after every step with the phase name (for tests and recordings).
Observer = Callable[[str, mujoco.MjData], None]


@dataclass(frozen=True)
class ProtocolSettings:
    """Durations, magnitudes and pass thresholds of the protocol (see the module docstring).

    Times in seconds, lengths metres, angles radians, forces newtons.
    """

    approach_time: float = 0.15
    pre_grasp_offset: float = 0.05
    close_time: float = 0.25
    settle_time: float = 0.2
    lift_height: float = 0.1
    lift_time: float = 1.0
    max_deviation: float = 0.02
    max_angle: float = np.deg2rad(15.0)
    press_force: float = 1.0
    press_travel: float = 0.02
    press_time: float = 0.25
    press_max_deviation: float = 0.01
    disturb_force: float = 4.0
    disturb_time: float = 0.2
    collapse_max_force: float = 30.0
    collapse_time: float = 0.5
    max_penetration: float = 0.005


@dataclass(frozen=True)
class FunctionalRegion:
    """The functional part as labelled surface samples, for "is this contact on the part?".

    Attributes:
        points: (M, 3) surface samples, metres, object frame.
        functional: (M,) bool, the sample lies on a functional face.
        tolerance: a contact counts when its nearest sample is functional and within this distance, metres
            (the convex decomposition deviates from the mesh by up to a few millimetres).
    """

    points: np.ndarray
    functional: np.ndarray
    tolerance: float

    @cached_property
    def _tree(self) -> cKDTree:
        return cKDTree(self.points)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(k,) bool: points (k, 3), object frame, lie on the functional part."""
        dist, idx = self._tree.query(np.atleast_2d(points))
        return (dist <= self.tolerance) & self.functional[idx]


@dataclass(frozen=True)
class GraspPlan:
    """One grasp prepared for simulation (all in the scene's world frame = object frame).

    Attributes:
        T_world_palm: (4, 4) planned palm body pose.
        approach: (3,) unit outward palm normal in the world (the hand moves along it onto the object).
        q_planned: (n_joints,) planned joints (HandModel order), for the penetration check.
        q_open: (n_joints,) the open hand the rollout starts from.
        ctrl_open, ctrl_close: (nu,) actuator targets open and closed (planned plus squeeze; the functional
            finger at its planned configuration).
        ctrl_press: (nu,) change of the actuator targets per metre of pad travel along t.
        function_direction: (3,) unit t, world.
        finger_geoms: geom ids of the functional finger's links moved by its own DOF (pad body included).
    """

    T_world_palm: np.ndarray
    approach: np.ndarray
    q_planned: np.ndarray
    q_open: np.ndarray
    ctrl_open: np.ndarray
    ctrl_close: np.ndarray
    ctrl_press: np.ndarray
    function_direction: np.ndarray
    finger_geoms: tuple[int, ...]


@dataclass
class GraspOutcome:
    """Each step's outcome and figures for one grasp (NaN where a step did not run).

    Attributes:
        rejected: deep initial penetration, not simulated. initial_penetration: metres.
        lift_ok, lift_deviation (m), lift_angle (rad): step 2, largest in-hand deviation.
        press_ok, press_force (N, the largest push along t on the part seen; the press stops at the first
            check at or above the required force), press_deviation (m): step 3.
        disturb_ok; disturb_deviation (6,) m and disturb_angle (6,) rad per direction: step 4.
        weakest: index into DIRECTION_NAMES of the collapse direction (-1: not run).
        collapse_force: N at which the object left the hand; collapse_held: it never did up to the maximum.
    """

    rejected: bool = False
    initial_penetration: float = float("nan")
    lift_ok: bool = False
    lift_deviation: float = float("nan")
    lift_angle: float = float("nan")
    press_ok: bool = False
    press_force: float = float("nan")
    press_deviation: float = float("nan")
    disturb_ok: bool = False
    disturb_deviation: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    disturb_angle: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    weakest: int = -1
    collapse_force: float = float("nan")
    collapse_held: bool = False

    @property
    def passed(self) -> bool:
        """Steps 2-4 passed."""
        return (not self.rejected) and self.lift_ok and self.press_ok and self.disturb_ok


@dataclass(frozen=True)
class PushResult:
    """A force applied to the object: largest in-hand deviation, and whether it left the hand.

    Attributes:
        max_deviation: metres. max_angle: radians. slipped: the limits were exceeded.
        slip_force: N, magnitude of the force during the step after which they were (NaN if not slipped).
    """

    max_deviation: float
    max_angle: float
    slipped: bool
    slip_force: float


def constant_force(force: np.ndarray) -> Callable[[float], np.ndarray]:
    """The force schedule t -> ``force`` (3,) N."""
    f = np.asarray(force, dtype=np.float64).copy()
    return lambda _t: f


def ramp_force(direction: np.ndarray, max_force: float, duration: float) -> Callable[[float], np.ndarray]:
    """The force schedule t -> ``max_force`` t / ``duration`` along unit ``direction`` (3,), N."""
    u = np.asarray(direction, dtype=np.float64).copy()
    rate = max_force / duration
    return lambda t: (rate * t) * u


def min_jerk(s: float) -> float:
    """Minimum-jerk profile on [0, 1]: 10 s^3 - 15 s^4 + 6 s^5."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


class Rollout:
    """A scene's MuJoCo data and the primitives the protocol is made of."""

    def __init__(self, scene: SimScene, observer: Observer | None = None) -> None:
        self.scene = scene
        self.model = scene.model
        self.data = mujoco.MjData(scene.model)
        self.observer = observer
        self.dt = float(scene.model.opt.timestep)
        self.check_steps = max(1, round(CHECK_INTERVAL / self.dt))
        self._T_palm_root = np.linalg.inv(scene.T_root_palm)
        self._force = np.zeros(6)
        self._object_com = scene.model.body_ipos[scene.object_body].copy()
        self._q_root_palm = np.empty(4)
        mujoco.mju_mat2Quat(self._q_root_palm, scene.T_root_palm[:3, :3].flatten())

    # --- state -----------------------------------------------------------------------------
    def reset(self, T_world_palm: np.ndarray, q: np.ndarray, ctrl: np.ndarray, hold: bool = True) -> None:
        """Hand at palm pose ``T_world_palm`` (4, 4) and joints ``q``, object at the origin, at rest."""
        m, d, s = self.model, self.data, self.scene
        mujoco.mj_resetData(m, d)
        T_root = T_world_palm @ self._T_palm_root
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, T_root[:3, :3].flatten())
        d.qpos[s.root_qpos] = np.concatenate([T_root[:3, 3], quat])
        d.qpos[s.hand_qpos] = q
        d.qpos[s.object_qpos] = [0, 0, 0, 1, 0, 0, 0]
        d.mocap_pos[s.mocap] = T_root[:3, 3]
        d.mocap_quat[s.mocap] = quat
        d.ctrl[:] = ctrl
        d.eq_active[s.object_hold] = hold
        self.gravity(False)
        self.contacts(True)
        mujoco.mj_forward(m, d)

    def gravity(self, on: bool) -> None:
        """Gravity on (-z, 9.81 m/s^2) or off; hand bodies are gravity-compensated either way."""
        self.model.opt.gravity[:] = GRAVITY if on else 0.0

    def contacts(self, on: bool) -> None:
        """Enable or disable all contacts."""
        bit = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        flags = int(self.model.opt.disableflags)
        self.model.opt.disableflags = flags & ~bit if on else flags | bit

    def set_wrist(self, T_world_palm: np.ndarray) -> None:
        """Move the wrist's mocap target so that the palm goes to ``T_world_palm`` (4, 4)."""
        T_root = T_world_palm @ self._T_palm_root
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, T_root[:3, :3].flatten())
        self.data.mocap_pos[self.scene.mocap] = T_root[:3, 3]
        self.data.mocap_quat[self.scene.mocap] = quat

    def set_force(self, force: np.ndarray) -> None:
        """External force (3,) N on the object's centre of mass, world frame (``xfrc_applied``)."""
        self._force[:3] = force
        self.data.xfrc_applied[self.scene.object_body] = self._force

    def step(self, phase: str) -> None:
        mujoco.mj_step(self.model, self.data)
        if self.observer is not None:
            self.observer(phase, self.data)

    def get_state(self) -> np.ndarray:
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, state, spec)
        return state

    def set_state(self, state: np.ndarray) -> None:
        mujoco.mj_setState(self.model, self.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(self.model, self.data)

    # --- measurements ----------------------------------------------------------------------
    def in_hand(self) -> tuple[np.ndarray, np.ndarray]:
        """The object's centre of mass (3,) and orientation (unit quaternion (4,), w first) in the palm frame.

        From the free joints' qpos (after ``mj_step`` the body poses in ``data`` are the previous step's);
        MuJoCo's quaternion routines keep this cheap enough to run after every step.
        """
        d, s = self.data, self.scene
        q_root, q_obj = d.qpos[s.root_qpos], d.qpos[s.object_qpos]
        q_palm, q_inv, q_rel = np.empty(4), np.empty(4), np.empty(4)
        mujoco.mju_mulQuat(q_palm, q_root[3:], self._q_root_palm)
        mujoco.mju_negQuat(q_inv, q_palm)
        mujoco.mju_mulQuat(q_rel, q_inv, q_obj[3:])
        p_palm, com = np.empty(3), np.empty(3)
        mujoco.mju_rotVecQuat(p_palm, s.T_root_palm[:3, 3], q_root[3:])
        mujoco.mju_rotVecQuat(com, self._object_com, q_obj[3:])
        p = np.empty(3)
        mujoco.mju_rotVecQuat(p, q_obj[:3] + com - q_root[:3] - p_palm, q_inv)
        return p, q_rel

    def deviation(self, ref: tuple[np.ndarray, np.ndarray]) -> tuple[float, float]:
        """In-hand deviation from ``ref`` (:meth:`in_hand`): distance (m) and rotation angle (rad)."""
        p, q = self.in_hand()
        dot = min(abs(float(q @ ref[1])), 1.0)
        return float(np.linalg.norm(p - ref[0])), 2.0 * float(np.arccos(dot))

    def hand_object_penetration(self) -> float:
        """Deepest hand-object penetration (m, >= 0) among the current contacts."""
        d, s = self.data, self.scene
        depth = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            if (c.geom1 in s.hand_geoms and c.geom2 in s.object_geoms) or (
                c.geom2 in s.hand_geoms and c.geom1 in s.object_geoms
            ):
                depth = max(depth, -float(c.dist))
        return depth

    def press_force(self, geoms: tuple[int, ...], region: FunctionalRegion, t_object: np.ndarray) -> float:
        """Force (N) that contacts of ``geoms`` on the functional region exert on the object along t.

        ``t_object`` (3,) is t in the object frame; contact positions are tested in the object frame.
        """
        d, s = self.data, self.scene
        R_obj = d.xmat[s.object_body].reshape(3, 3)
        p_obj = d.xpos[s.object_body]
        t_world = R_obj @ t_object
        f6 = np.zeros(6)
        total = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            if c.geom1 in geoms and c.geom2 in s.object_geoms:
                sign = 1.0  # the force in the contact frame is geom1's on geom2
            elif c.geom2 in geoms and c.geom1 in s.object_geoms:
                sign = -1.0
            else:
                continue
            if not region.contains(R_obj.T @ (c.pos - p_obj))[0]:
                continue
            mujoco.mj_contactForce(self.model, d, i, f6)
            total += sign * float(t_world @ (c.frame.reshape(3, 3).T @ f6[:3]))
        return total

    # --- primitives ------------------------------------------------------------------------
    def push(
        self,
        force: Callable[[float], np.ndarray],
        duration: float,
        max_deviation: float,
        max_angle: float,
        phase: str,
    ) -> PushResult:
        """Apply ``force(t)`` (3,) N, world, to the object for ``duration`` s; stop once it leaves the hand.

        The force is set before every step at the step's start time t (0 at the first step) and the
        deviation from the in-hand pose at the start is checked after every step.
        """
        ref = self.in_hand()
        worst_d = worst_a = 0.0
        for k in range(round(duration / self.dt)):
            f = force(k * self.dt)
            self.set_force(f)
            self.step(phase)
            dev, ang = self.deviation(ref)
            worst_d, worst_a = max(worst_d, dev), max(worst_a, ang)
            if dev > max_deviation or ang > max_angle:
                self.set_force(np.zeros(3))
                return PushResult(worst_d, worst_a, True, float(np.linalg.norm(f)))
        self.set_force(np.zeros(3))
        return PushResult(worst_d, worst_a, False, float("nan"))


def simulate_grasp(
    rollout: Rollout, plan: GraspPlan, region: FunctionalRegion, settings: ProtocolSettings
) -> GraspOutcome:
    """Run the protocol (module docstring) for one grasp; the rollout's data is reset first."""
    out = GraspOutcome()
    st = settings
    dt = rollout.dt

    # 0. Penetration at the planned configuration, before any simulation.
    rollout.reset(plan.T_world_palm, plan.q_planned, plan.ctrl_close)
    out.initial_penetration = rollout.hand_object_penetration()
    if out.initial_penetration > st.max_penetration:
        out.rejected = True
        return out

    # 1. Approach (contacts off: the arm's path is not this check's business), close on the held object,
    # release it into the hand, settle.
    T_pre = plan.T_world_palm.copy()
    T_pre[:3, 3] -= st.pre_grasp_offset * plan.approach
    rollout.reset(T_pre, plan.q_open, plan.ctrl_open, hold=True)
    rollout.contacts(False)
    T = T_pre.copy()
    n = round(st.approach_time / dt)
    for k in range(n):
        T[:3, 3] = T_pre[:3, 3] + min_jerk((k + 1) / n) * (plan.T_world_palm[:3, 3] - T_pre[:3, 3])
        rollout.set_wrist(T)
        rollout.step("approach")
    rollout.set_wrist(plan.T_world_palm)
    rollout.contacts(True)
    n = round(st.close_time / dt)
    for k in range(n):
        s = (k + 1) / n
        rollout.data.ctrl[:] = (1.0 - s) * plan.ctrl_open + s * plan.ctrl_close
        rollout.step("close")
    rollout.data.eq_active[rollout.scene.object_hold] = False
    n = round(st.settle_time / dt)
    for _ in range(n // 2):
        rollout.step("settle")
    ref = rollout.in_hand()
    rollout.gravity(True)
    for _ in range(n - n // 2):
        rollout.step("settle")

    # 2. Lift (deviations from the in-hand pose when gravity came on, so a grasp that sags counts).
    T0 = plan.T_world_palm.copy()
    n = round(st.lift_time / dt)
    worst_d = worst_a = 0.0
    out.lift_ok = True
    for k in range(n):
        T[:3, 3] = T0[:3, 3] + np.array([0.0, 0.0, st.lift_height * min_jerk((k + 1) / n)])
        rollout.set_wrist(T)
        rollout.step("lift")
        if (k + 1) % rollout.check_steps == 0 or k == n - 1:
            dev, ang = rollout.deviation(ref)
            worst_d, worst_a = max(worst_d, dev), max(worst_a, ang)
            if dev > st.max_deviation or ang > st.max_angle:
                out.lift_ok = False
                break
    out.lift_deviation, out.lift_angle = worst_d, worst_a
    if not out.lift_ok:
        return out

    # 3. Functional press.
    t_object = plan.function_direction  # world = object frame at the start
    press_ref = rollout.in_hand()
    n = round(st.press_time / dt)
    best = 0.0
    worst_d = 0.0
    for k in range(n):
        rollout.data.ctrl[:] = plan.ctrl_close + st.press_travel * (k + 1) / n * plan.ctrl_press
        rollout.step("press")
        if (k + 1) % rollout.check_steps == 0 or k == n - 1:
            dev, _ = rollout.deviation(press_ref)
            worst_d = max(worst_d, dev)
            if worst_d > st.press_max_deviation:
                break
            best = max(best, rollout.press_force(plan.finger_geoms, region, t_object))
            if best >= st.press_force:
                out.press_ok = True
                break
    out.press_force, out.press_deviation = best, worst_d
    rollout.data.ctrl[:] = plan.ctrl_close
    for _ in range(round(st.settle_time / 2 / dt)):
        rollout.step("release")

    # 4. Disturbance in six directions, each from the same settled state.
    state = rollout.get_state()
    slipped = np.zeros(6, dtype=bool)
    for i, direction in enumerate(DIRECTIONS):
        rollout.set_state(state)
        r = rollout.push(
            constant_force(st.disturb_force * direction),
            st.disturb_time,
            st.max_deviation,
            st.max_angle,
            f"disturb{DIRECTION_NAMES[i]}",
        )
        out.disturb_deviation[i], out.disturb_angle[i], slipped[i] = r.max_deviation, r.max_angle, r.slipped
    out.disturb_ok = not bool(slipped.any())

    # 5. Collapse force along the weakest direction (a slipped direction counts as weakest).
    score = np.where(slipped, np.inf, out.disturb_deviation)
    out.weakest = int(np.argmax(score))
    rollout.set_state(state)
    ramp = ramp_force(DIRECTIONS[out.weakest], st.collapse_max_force, st.collapse_time)
    r = rollout.push(ramp, st.collapse_time, st.max_deviation, st.max_angle, "collapse")
    out.collapse_held = not r.slipped
    out.collapse_force = st.collapse_max_force if out.collapse_held else r.slip_force
    return out


# ----------------------------------------------------------------------------------------------
# Running many grasps


#: The worker process's rollout, region and settings (set once by the pool's initializer).
_WORKER: dict[str, Any] = {}


def _init_worker(spec: SceneSpec, region: FunctionalRegion, settings: ProtocolSettings) -> None:
    _WORKER["rollout"] = Rollout(spec.build())
    _WORKER["region"] = region
    _WORKER["settings"] = settings


def _run_one(plan: GraspPlan) -> GraspOutcome:
    return simulate_grasp(_WORKER["rollout"], plan, _WORKER["region"], _WORKER["settings"])


def simulate_plans(
    spec: SceneSpec,
    plans: Sequence[GraspPlan],
    region: FunctionalRegion,
    settings: ProtocolSettings,
    workers: int = 1,
    progress: Callable[[float, str], None] | None = None,
    observer: Observer | None = None,
) -> list[GraspOutcome]:
    """Outcomes of ``plans`` in order; ``workers`` > 1 runs them in a pool of worker processes.

    Each grasp starts from a reset state, so the outcome does not depend on the worker count.
    ``observer`` (every step of every grasp, e.g. to record rollouts) needs ``workers`` = 1.
    """
    n = len(plans)
    if observer is not None and workers > 1:
        raise ValueError("an observer sees the rollouts of this process only: run with workers=1")
    out = []
    if workers <= 1 or n <= 1:
        rollout = Rollout(spec.build(), observer)
        for i, plan in enumerate(plans):
            out.append(simulate_grasp(rollout, plan, region, settings))
            if progress is not None:
                progress((i + 1) / n, f"grasp {i + 1}/{n}")
        return out
    # Fork on Linux: workers start in milliseconds instead of re-importing the caller's modules (seconds under
    # spawn). They run only MuJoCo, NumPy and SciPy code, none of the parent's threaded libraries (torch).
    ctx = multiprocessing.get_context("fork" if sys.platform == "linux" else "spawn")
    with ctx.Pool(min(workers, n), initializer=_init_worker, initargs=(spec, region, settings)) as pool:
        for i, outcome in enumerate(pool.imap(_run_one, plans, chunksize=1)):
            out.append(outcome)
            if progress is not None:
                progress((i + 1) / n, f"grasp {i + 1}/{n}")
        return out


