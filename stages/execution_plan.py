"""How a planned grasp becomes a robot's motion: the execute stage's phases, timed, in the robot's world frame.

The paper's real-robot evaluation (section VI-C) grasps the tool with the holding fingers, lifts it and
pulls the trigger (or presses the button) with the functional finger. :func:`plan_execution` turns one
grasp into that sequence of phases (the tool's pose comes from the robot's ``object_pose`` topic):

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

Each phase is a rest-to-rest minimum-jerk segment timed within the planner's nominal speeds
(:class:`stages.execute.ExecuteParams`). :func:`approach_margin` finds an approach whose open hand clears
the tool (the palm's approach axis or directions tilted from it, and narrower open hands, against the
exact mesh distance), since the simulate stage's approach runs with contacts off and a hand that hits the
tool on the way knocks it over. Sending the phases is :mod:`stages.execute`'s. Lengths metres, angles
radians, times seconds, forces newtons.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np
import torch

from stages.hand_model import HandModel
from stages.object_geometry import signed_distance
from stages.object_model import ObjectModel
from stages.simulate import closing_signs

if TYPE_CHECKING:
    from stages.execute import ExecuteParams

#: Phase names, in order.
PHASES: tuple[str, ...] = ("pregrasp", "approach", "preshape", "close", "lift", "actuate", "release")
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


def rotation_angle(A: np.ndarray, B: np.ndarray) -> float:
    """Angle (rad) of the rotation between the poses (4, 4) ``A`` and ``B``."""
    R = A[:3, :3].T @ B[:3, :3]
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def _wrist_time(A: np.ndarray, B: np.ndarray, p: ExecuteParams) -> float:
    d = float(np.linalg.norm(B[:3, 3] - A[:3, 3]))
    return max(
        _segment_time(d, p.wrist_speed, p.wrist_acceleration),
        _segment_time(rotation_angle(A, B), p.wrist_angular_speed, p.wrist_angular_acceleration),
    )


#: The press is commanded to push with this multiple of ``press_force`` once the pad is on the part.
PRESS_FORCE_MARGIN = 3.0


def servo_stiffness(hand: HandModel) -> np.ndarray:
    """(n_dof, n_dof) stiffness of the hand's position servos in DOF space, N m/rad (or N/m for a prismatic DOF).

    From the hand model's own MJCF actuators (gain kp, joint or fixed-tendon transmission ``L``): a setpoint
    ``da`` beyond where a blocked finger stands makes generalised DOF forces ``C^T L^T diag(kp) L C da``.
    """
    from stages.sim_scene import actuator_length_matrix

    model = hand.mj_model
    adr = np.array([model.jnt_qposadr[mujoco_joint(model, n)] for n in hand.joint_names])
    L = actuator_length_matrix(model, adr, hand.meta.model_path.name)
    C = hand.coupling.detach().cpu().numpy()
    kp = np.asarray(model.actuator_gainprm[:, 0], dtype=np.float64)
    LC = L @ C
    return LC.T @ (kp[:, None] * LC)


def mujoco_joint(model: Any, name: str) -> int:
    """Joint id of ``name`` in a MuJoCo model."""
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
    holding[hand.own_dofs(finger)] = False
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
    own = hand.own_dofs(finger)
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

