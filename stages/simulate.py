"""The simulate stage: every planned grasp checked dynamically in MuJoCo (the paper's Table II in simulation).

Paper, section VI-C: a functional grasp is good when the hand lifts the tool
steadily with the holding fingers while the functional finger presses the
functional part, and it resists a 4 N disturbance; the force that breaks the
grasp (ramped to 30 N) measures its strength. :func:`run` builds the scene
(:mod:`stages.sim_scene`), prepares each grasp from the hand model (open and
closed actuator targets, squeeze direction, press direction) and runs the
protocol of :mod:`stages.sim_protocol`, in one process or a pool of workers.
Results are a :class:`stages.artifacts.SimResults`; :func:`table_ii_markdown`
and :func:`table_ii_csv` print the paper's Table II rows.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import mujoco
import numpy as np
import torch
import trimesh

from stages.artifacts import SimResults
from stages.errors import ConfigError, HandSpecError, StageInputError
from stages.hand_model import HandModel
from stages.object_model import ObjectModel
from stages.params import get_float, get_int, reject_unknown
from stages.reach import resolve_functional_finger
from stages.sim_protocol import (
    DIRECTION_NAMES,
    FunctionalRegion,
    GraspOutcome,
    GraspPlan,
    Observer,
    ProtocolSettings,
    Rollout,
    simulate_plans,
)
from stages.sim_scene import DecompositionSettings, SceneSpec, SimScene, convex_decomposition

#: Surface samples that label the functional part for contact tests (plus as many on the part itself).
REGION_SAMPLES = 20000
#: A DOF closes the hand when its contacts move along their outward normals by at least this share of
#: their motion (abduction and spread DOF move contacts sideways and get no squeeze).
CLOSING_RATIO = 0.3


@dataclass(frozen=True)
class SimulateParams:
    """Parameters of the simulate stage (config group ``simulate``).

    Attributes:
        timestep: MuJoCo timestep, s.
        approach_time, close_time, settle_time: grasp phases, s.
        pre_grasp_offset: start of the approach, m back along the approach axis.
        open_margin: how far the closing DOF start opened from the planned configuration, rad.
        squeeze: closing margin beyond the planned configuration of the holding fingers' DOF whose links
            touch the object, rad (position servos turn it into force up to their limits).
        squeeze_distance: m, a link within this distance of the object at the planned configuration touches it.
        lift_height (m), lift_time (s): the lift.
        max_deviation (m), max_angle_deg (deg): in-hand deviation limits of the lift and disturbance.
        press_force: N along t on the functional part for the press to pass.
        press_travel (m), press_time (s): the press's pad travel along t and its duration.
        press_max_deviation: m, the object's allowed in-hand motion during the press.
        region_tolerance: m, how far a contact may lie from the functional part's surface samples.
        disturb_force (N), disturb_time (s): each of the six disturbances.
        collapse_max_force (N), collapse_time (s): the collapse ramp.
        max_penetration: m, deeper initial hand-object penetration rejects the grasp.
        decomposition_threshold, max_hulls, max_hull_vertices: CoACD settings.
        seed: seed of the decomposition and of the region samples.
        workers: processes (1: in this process).
    """

    timestep: float = 0.002
    approach_time: float = 0.15
    pre_grasp_offset: float = 0.05
    close_time: float = 0.25
    settle_time: float = 0.2
    open_margin: float = 0.3
    squeeze: float = 0.4
    squeeze_distance: float = 0.005
    lift_height: float = 0.1
    lift_time: float = 1.0
    max_deviation: float = 0.02
    max_angle_deg: float = 15.0
    press_force: float = 1.0
    press_travel: float = 0.02
    press_time: float = 0.25
    press_max_deviation: float = 0.01
    region_tolerance: float = 0.005
    disturb_force: float = 4.0
    disturb_time: float = 0.2
    collapse_max_force: float = 30.0
    collapse_time: float = 0.5
    max_penetration: float = 0.005
    decomposition_threshold: float = 0.03
    max_hulls: int = 16
    max_hull_vertices: int = 256
    seed: int = 0
    workers: int = 1

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> SimulateParams:
        """Validated parameters from the ``simulate`` config mapping (every key required)."""
        p = "simulate"
        floats = {
            "timestep": (1e-4, 0.01),
            "approach_time": (0.0, 10.0),
            "pre_grasp_offset": (0.0, 0.5),
            "close_time": (0.01, 10.0),
            "settle_time": (0.0, 10.0),
            "open_margin": (0.0, 3.2),
            "squeeze": (0.0, 2.0),
            "squeeze_distance": (0.0, 0.05),
            "lift_height": (0.0, 1.0),
            "lift_time": (0.01, 10.0),
            "max_deviation": (1e-4, 1.0),
            "max_angle_deg": (0.1, 180.0),
            "press_force": (0.0, 100.0),
            "press_travel": (0.0, 0.1),
            "press_time": (0.01, 10.0),
            "press_max_deviation": (1e-4, 1.0),
            "region_tolerance": (0.0, 0.05),
            "disturb_force": (0.0, 1000.0),
            "disturb_time": (0.01, 10.0),
            "collapse_max_force": (0.0, 1000.0),
            "collapse_time": (0.01, 10.0),
            "max_penetration": (0.0, 0.1),
            "decomposition_threshold": (0.01, 1.0),
        }
        ints = {"max_hulls": -1, "max_hull_vertices": 4, "seed": 0, "workers": 1}
        reject_unknown(cfg, set(floats) | set(ints), p)
        values: dict[str, Any] = {k: get_float(cfg, k, p, lo, hi) for k, (lo, hi) in floats.items()}
        values.update({k: get_int(cfg, k, p, minimum=lo) for k, lo in ints.items()})
        if values["max_hulls"] == 0:
            raise ConfigError("simulate.max_hulls = 0: expected -1 (no limit) or a positive integer")
        return cls(**values)

    def protocol(self) -> ProtocolSettings:
        """The protocol's settings."""
        return ProtocolSettings(
            approach_time=self.approach_time,
            pre_grasp_offset=self.pre_grasp_offset,
            close_time=self.close_time,
            settle_time=self.settle_time,
            lift_height=self.lift_height,
            lift_time=self.lift_time,
            max_deviation=self.max_deviation,
            max_angle=float(np.deg2rad(self.max_angle_deg)),
            press_force=self.press_force,
            press_travel=self.press_travel,
            press_time=self.press_time,
            press_max_deviation=self.press_max_deviation,
            disturb_force=self.disturb_force,
            disturb_time=self.disturb_time,
            collapse_max_force=self.collapse_max_force,
            collapse_time=self.collapse_time,
            max_penetration=self.max_penetration,
        )

    def decomposition(self) -> DecompositionSettings:
        """The convex decomposition's settings."""
        return DecompositionSettings(
            threshold=self.decomposition_threshold,
            max_hulls=self.max_hulls,
            max_hull_vertices=self.max_hull_vertices,
            seed=self.seed,
        )


@dataclass(frozen=True)
class GraspInput:
    """One grasp to simulate.

    Attributes:
        T_object_palm: (4, 4) palm body pose in the object frame, metres.
        joints: (n_joints,) joint values in ``HandModel.joint_names`` order, radians.
    """

    T_object_palm: np.ndarray
    joints: np.ndarray


@runtime_checkable
class GraspSet(Protocol):
    """What the simulate stage reads of the planner's grasps artifact (G grasps)."""

    T_object_palm: np.ndarray  # (G, 4, 4) palm body pose, object frame
    joints: np.ndarray  # (G, n_joints), HandModel.joint_names order
    finger: str
    object_name: str
    object_hash: str
    hand_name: str


# ----------------------------------------------------------------------------------------------
# Preparing grasps


def _grasp_arrays(
    grasps: Sequence[GraspInput] | GraspSet, obj: ObjectModel, hand: HandModel, finger: str
) -> tuple[np.ndarray, np.ndarray]:
    """Validated (G, 4, 4) palm poses and (G, n_joints) joints."""
    if isinstance(grasps, GraspSet):
        if grasps.object_hash != obj.content_hash():
            raise StageInputError(
                f"the grasps were planned for object {grasps.object_name!r} (hash {grasps.object_hash[:12]}), "
                f"not for object {obj.name!r} (hash {obj.content_hash()[:12]})"
            )
        if grasps.hand_name != hand.name:
            raise StageInputError(f"the grasps were planned for hand {grasps.hand_name!r}, not for hand {hand.name!r}")
        if grasps.finger != finger:
            raise StageInputError(
                f"the grasps were planned with functional finger {grasps.finger!r}, not {finger!r}"
            )
        names = getattr(grasps, "joint_names", None)
        if names is not None and list(names) != list(hand.joint_names):
            raise StageInputError(
                f"the grasps' joints are {list(names)}: expected hand {hand.name!r}'s {list(hand.joint_names)}"
            )
        T = np.asarray(grasps.T_object_palm, dtype=np.float64)
        q = np.asarray(grasps.joints, dtype=np.float64)
    else:
        grasps = list(grasps)
        if not grasps:
            raise StageInputError("no grasps to simulate: expected at least one")
        T = np.stack([np.asarray(g.T_object_palm, dtype=np.float64) for g in grasps])
        try:
            q = np.stack([np.asarray(g.joints, dtype=np.float64) for g in grasps])
        except ValueError:
            raise StageInputError(f"grasp joints have differing lengths: expected {hand.n_joints} each") from None
    if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) == 0:
        raise StageInputError(f"grasp palm poses have shape {T.shape}: expected (G, 4, 4) with G >= 1")
    if q.shape != (len(T), hand.n_joints):
        raise StageInputError(f"grasp joints have shape {q.shape}: expected ({len(T)}, {hand.n_joints})")
    if not (np.all(np.isfinite(T)) and np.all(np.isfinite(q))):
        raise StageInputError("grasp palm poses or joints contain NaN or inf")
    R = T[:, :3, :3]
    if np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max() > 1e-5 or np.any(np.linalg.det(R) < 0):
        raise StageInputError("a grasp palm pose's rotation is not orthonormal: expected a rigid transform")
    return T, q


def closing_signs(hand: HandModel, q: np.ndarray, eps: float = 1e-4) -> np.ndarray:
    """Per DOF (n_dof,): +1 / -1 if increasing / decreasing it closes the hand at joints ``q``, else 0.

    Derived from the virtual contacts: a DOF closes the hand when its contacts move along their outward
    (palmar) normals, by at least :data:`CLOSING_RATIO` of their motion.
    """
    t = lambda a: torch.as_tensor(a, dtype=hand.dtype, device=hand.device)  # noqa: E731
    a0 = hand.dofs_from_joints(t(q))
    a = a0.unsqueeze(0) + eps * torch.eye(hand.n_dof, dtype=hand.dtype, device=hand.device)
    qs = hand.joints_from_dofs(torch.cat([a0.unsqueeze(0), a]))
    c = hand.contacts(qs)
    pos, nrm = c.position.detach().cpu().numpy(), c.normal.detach().cpu().numpy()
    motion = (pos[1:] - pos[0]) / eps  # (n_dof, K, 3)
    along = np.einsum("dkx,kx->d", motion, nrm[0])
    total = np.linalg.norm(motion, axis=2).sum(1)
    ratio = np.where(total > 1e-9, along / np.maximum(total, 1e-12), 0.0)
    return np.where(ratio >= CLOSING_RATIO, 1.0, np.where(ratio <= -CLOSING_RATIO, -1.0, 0.0))


def check_actuation(scene: SimScene, hand: HandModel) -> None:
    """Every actuated DOF has an actuator; every joint a DOF drives is actuated or tied by an equality.

    Raises:
        HandSpecError: naming the DOF or joints that nothing drives.
    """
    C = hand.coupling.detach().cpu().numpy()
    drive = scene.actuator_length @ C  # (nu, n_dof)
    missing = [hand.dof_names[d] for d in range(hand.n_dof) if not np.any(np.abs(drive[:, d]) > 1e-9)]
    if missing:
        raise HandSpecError(
            f"hand {hand.name!r}: DOF {missing} have no actuator in {hand.meta.model_path.name}: expected a "
            "position actuator driving each actuated DOF of grasp.yaml"
        )
    m = scene.model
    tied = set()
    for e in range(m.neq):
        if int(m.eq_type[e]) == int(mujoco.mjtEq.mjEQ_JOINT):
            tied |= {int(m.eq_obj1id[e]), int(m.eq_obj2id[e])}
    jnt_of_qpos = {int(m.jnt_qposadr[j]): j for j in range(m.njnt)}
    loose = [
        hand.joint_names[k]
        for k in range(hand.n_joints)
        if np.any(C[k]) and not np.any(scene.actuator_length[:, k]) and jnt_of_qpos[int(scene.hand_qpos[k])] not in tied
    ]
    if loose:
        raise HandSpecError(
            f"hand {hand.name!r}: joints {loose} are coupled in grasp.yaml but neither actuated nor tied by a joint "
            f"equality in {hand.meta.model_path.name}"
        )


def touching_dofs(
    rollout: Rollout, hand: HandModel, T_object_palm: np.ndarray, q: np.ndarray, distance: float
) -> np.ndarray:
    """(n_dof,) bool: the DOF moves a link that lies within ``distance`` (m) of the object at the planned pose.

    Uses MuJoCo's collision shapes of the scene (contacts within a temporary margin on the object's geoms).
    """
    scene, model = rollout.scene, rollout.model
    geoms = sorted(scene.object_geoms)
    saved = model.geom_margin[geoms].copy()
    model.geom_margin[geoms] = distance
    try:
        rollout.reset(np.asarray(T_object_palm), np.asarray(q), np.zeros(model.nu))
        bodies = set()
        for i in range(rollout.data.ncon):
            c = rollout.data.contact[i]
            for g, other in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
                if g in scene.hand_geoms and other in scene.object_geoms and c.dist < distance:
                    bodies.add(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[g])))
    finally:
        model.geom_margin[geoms] = saved
    moves = hand.tree.moves.detach().cpu().numpy()  # (n_bodies, n_joints)
    rows = [hand.tree.body_names.index(b) for b in bodies if b in hand.tree.body_names]
    touched_joints = moves[rows].any(0) if rows else np.zeros(hand.n_joints, dtype=bool)
    C = hand.coupling.detach().cpu().numpy()
    return np.array([bool(np.any(touched_joints & (C[:, d] != 0))) for d in range(hand.n_dof)])


def prepare_grasp(
    hand: HandModel,
    rollout: Rollout,
    finger: str,
    T_object_palm: np.ndarray,
    q: np.ndarray,
    function_direction: np.ndarray,
    params: SimulateParams,
) -> GraspPlan:
    """A grasp's actuator targets and press direction (world = object frame).

    Closing DOF (:func:`closing_signs`) start ``open_margin`` open; holding DOF that touch the object
    (:func:`touching_dofs`) close ``squeeze`` beyond the plan; the functional finger's own DOF
    (:meth:`HandModel.own_dofs`) close to the plan. The press counts contacts of the links those own DOF move
    (pad and the phalanges proximal to it: the planner's functional energy counts the same links).

    Args:
        hand: the hand. rollout: a rollout of its scene (for the contact query). finger: the functional finger.
        T_object_palm: (4, 4) planned palm pose. q: (n_joints,) planned joints, radians.
        function_direction: (3,) unit t, object frame. params: the stage parameters.
    """
    t = lambda a: torch.as_tensor(a, dtype=hand.dtype, device=hand.device)  # noqa: E731
    scene = rollout.scene
    C = hand.coupling.detach().cpu().numpy()
    offset = hand.joint_offset.detach().cpu().numpy()
    lo, hi = hand.a_lower.detach().cpu().numpy(), hand.a_upper.detach().cpu().numpy()
    a = hand.dofs_from_joints(t(q)).detach().cpu().numpy()
    sign = closing_signs(hand, q)
    hold = np.ones(hand.n_dof, dtype=bool)
    own = hand.own_dofs(finger)
    hold[own] = False
    touch = touching_dofs(rollout, hand, T_object_palm, q, params.squeeze_distance)
    a_close = a + np.where(hold & touch, params.squeeze * sign, 0.0)
    a_open = np.clip(a - params.open_margin * sign, lo, hi)
    L = scene.actuator_length
    q_of = lambda dofs: offset + C @ dofs  # noqa: E731

    # Press: pseudo-inverse of the pad's Jacobian over the finger's own DOF, per metre along t.
    chain = hand.finger_joints[finger]
    J_chain = hand.finger_jacobian(t(q), finger, t(T_object_palm)).detach().cpu().numpy()  # (3, len(chain))
    J = J_chain @ C[chain][:, own]
    da = np.linalg.pinv(J) @ function_direction
    ctrl_press = L @ (C[:, own] @ da)

    moves = hand.tree.moves.detach().cpu().numpy()  # (n_bodies, n_joints)
    own_joints = np.any(C[:, own] != 0, axis=1)
    links = [hand.tree.body_names[b] for b in range(1, len(hand.tree.body_names)) if moves[b, own_joints].any()]
    approach = T_object_palm[:3, :3] @ hand.palm_approach.detach().cpu().numpy()
    return GraspPlan(
        T_world_palm=np.asarray(T_object_palm, dtype=np.float64),
        approach=approach / np.linalg.norm(approach),
        q_planned=np.asarray(q, dtype=np.float64),
        q_open=q_of(a_open),
        ctrl_open=L @ q_of(a_open),
        ctrl_close=L @ q_of(a_close),
        ctrl_press=ctrl_press,
        function_direction=np.asarray(function_direction, dtype=np.float64),
        finger_geoms=tuple(sorted(scene.body_geoms(links))),
    )


def functional_region(obj: ObjectModel, tolerance: float, seed: int) -> FunctionalRegion:
    """The object's surface samples labelled by whether they lie on the functional part."""
    mesh = obj.mesh
    points, faces = trimesh.sample.sample_surface(mesh, REGION_SAMPLES, seed=seed)
    part = mesh.submesh([obj.functional_faces], append=True)
    part_points, _ = trimesh.sample.sample_surface(part, REGION_SAMPLES // 10, seed=seed)
    is_part = np.zeros(len(mesh.faces), dtype=bool)
    is_part[obj.functional_faces] = True
    return FunctionalRegion(
        points=np.concatenate([np.asarray(points), np.asarray(part_points)]),
        functional=np.concatenate([is_part[faces], np.ones(len(part_points), dtype=bool)]),
        tolerance=tolerance,
    )


# ----------------------------------------------------------------------------------------------
# Running


def scene_spec(params: SimulateParams, obj: ObjectModel, hand: HandModel, cache_dir: Path | None) -> SceneSpec:
    """The simulation scene of ``obj`` (its convex decomposition, cached under ``cache_dir``) and ``hand``."""
    parts = convex_decomposition(obj, params.decomposition(), cache_dir)
    return SceneSpec(
        hand_model_path=hand.meta.model_path,
        joint_names=tuple(hand.joint_names),
        palm_body=hand.meta.palm.body,
        parts=tuple(parts),
        mass=obj.mass,
        friction=obj.friction,
        timestep=params.timestep,
    )


def run(
    params: SimulateParams,
    grasps: Sequence[GraspInput] | GraspSet,
    obj: ObjectModel,
    hand: HandModel,
    finger: str | None = None,
    cache_dir: Path | None = None,
    progress: Callable[[float, str], None] | None = None,
    observer: Observer | None = None,
) -> SimResults:
    """Simulate every grasp with the protocol of :mod:`stages.sim_protocol`.

    Args:
        params: stage parameters.
        grasps: the planner's grasps artifact (checked against ``obj``, ``hand`` and ``finger``) or a
            sequence of :class:`GraspInput`.
        obj: the object. hand: the hand.
        finger: functional finger (role or name); default the grasps artifact's, else the object's role.
        cache_dir: where convex decompositions are cached (None: computed every time).
        progress: optional callback (fraction done, message).
        observer: optional callback after every simulation step (phase, MjData), e.g. to record rollouts;
            needs ``params.workers`` = 1.

    Raises:
        StageInputError: grasps from another object or hand, bad shapes, or a mesh that cannot be decomposed.
        HandSpecError: the hand MJCF lacks force-limited position actuators for its DOF.
    """
    planned_with = grasps.finger if isinstance(grasps, GraspSet) else None
    finger = resolve_functional_finger(hand, obj, finger if finger is not None else planned_with)
    T, Q = _grasp_arrays(grasps, obj, hand, finger)
    spec = scene_spec(params, obj, hand, cache_dir)
    scene = spec.build()
    check_actuation(scene, hand)
    rollout = Rollout(scene)
    t = np.asarray(obj.function_direction, dtype=np.float64)
    plans = [prepare_grasp(hand, rollout, finger, T[g], Q[g], t, params) for g in range(len(T))]
    region = functional_region(obj, params.region_tolerance, params.seed)
    outcomes = simulate_plans(spec, plans, region, params.protocol(), params.workers, progress, observer)
    return results_from_outcomes(outcomes, params, obj, hand, finger)


def results_from_outcomes(
    outcomes: Sequence[GraspOutcome], params: SimulateParams, obj: ObjectModel, hand: HandModel, finger: str
) -> SimResults:
    """The stage artifact of per-grasp outcomes."""
    col = lambda name, dtype=np.float64: np.array([getattr(o, name) for o in outcomes], dtype=dtype)  # noqa: E731
    return SimResults(
        passed=np.array([o.passed for o in outcomes], dtype=bool),
        rejected=col("rejected", bool),
        initial_penetration=col("initial_penetration"),
        lift_ok=col("lift_ok", bool),
        lift_deviation=col("lift_deviation"),
        lift_angle=col("lift_angle"),
        press_ok=col("press_ok", bool),
        press_force=col("press_force"),
        press_deviation=col("press_deviation"),
        disturb_ok=col("disturb_ok", bool),
        disturb_deviation=np.stack([o.disturb_deviation for o in outcomes]).astype(np.float64),
        disturb_angle=np.stack([o.disturb_angle for o in outcomes]).astype(np.float64),
        weakest_direction=col("weakest", np.int8),
        collapse_force=col("collapse_force"),
        collapse_held=col("collapse_held", bool),
        directions=list(DIRECTION_NAMES),
        finger=finger,
        object_name=obj.name,
        object_hash=obj.content_hash(),
        hand_name=hand.name,
        object_mass=float(obj.mass),
        required_press_force=params.press_force,
        disturb_force=params.disturb_force,
        collapse_max_force=params.collapse_max_force,
    )


# ----------------------------------------------------------------------------------------------
# Table II

#: The paper's real-robot Table II (Shadow Hand Lite), objects a-f: weight g, successes, trials,
#: deviation mean, std (cm), collapse force mean, std (N).
PAPER_TABLE_II: dict[str, tuple[int, int, int, float, float, float, float]] = {
    "a": (361, 30, 30, 0.67, 0.32, 6.02, 0.51),
    "b": (133, 30, 30, 0.61, 0.38, 23.54, 5.0),
    "c": (243, 30, 30, 0.89, 0.49, 20.76, 4.1),
    "d": (1033, 30, 30, 1.2, 0.93, 9.69, 2.4),
    "e": (148, 30, 30, 0.79, 0.43, 4.88, 0.87),
    "f": (349, 16, 30, 0.52, 0.21, 4.7, 2.3),
}

#: The hand of the paper's real-robot Table II: its numbers stand beside this hand's rows only.
PAPER_TABLE_II_HAND = "shadow_lite"

_HEADER = ("object", "hand", "success / trials", "object deviation (cm)", "grasp collapse force (N)")
_PAPER_HEADER = (
    "paper object",
    "paper success / trials",
    "paper object deviation (cm)",
    "paper grasp collapse force (N)",
)
_CSV_FIELDS = (
    "object", "hand", "successes", "trials", "deviation_mean_cm", "deviation_std_cm", "collapse_mean_n",
    "collapse_std_n", "collapse_held",
)
_PAPER_CSV_FIELDS = (
    "paper_object", "paper_weight_g", "paper_successes", "paper_trials", "paper_deviation_mean_cm",
    "paper_deviation_std_cm", "paper_collapse_mean_n", "paper_collapse_std_n",
)


@dataclass(frozen=True)
class NotSimulated:
    """An object-hand pair of a Table II without simulation results: its row is dashes and ``reason``."""

    object_name: str
    hand_name: str
    reason: str


def _pm(mean: float, std: float, digits: int) -> str:
    return "-" if not np.isfinite(mean) else f"{mean:.{digits}f} ± {std:.{digits}f}"


def _paper_row(entry: SimResults | NotSimulated, letters: Mapping[str, str]) -> dict[str, Any] | None:
    """The paper's real-robot figures for ``entry``'s object (None: no counterpart, or not the paper's hand)."""
    letter = letters.get(entry.object_name)
    if letter is None or letter not in PAPER_TABLE_II or entry.hand_name != PAPER_TABLE_II_HAND:
        return None
    weight, ok, trials, dm, ds, fm, fs = PAPER_TABLE_II[letter]
    return {
        "paper_object": letter, "paper_weight_g": weight, "paper_successes": ok, "paper_trials": trials,
        "paper_deviation_mean_cm": dm, "paper_deviation_std_cm": ds, "paper_collapse_mean_n": fm,
        "paper_collapse_std_n": fs,
    }


def table_ii_markdown(
    results: Sequence[SimResults | NotSimulated], paper_letters: Mapping[str, str] | None = None
) -> str:
    """The paper's Table II, one row per object-hand result, as a Markdown table.

    Success / trials counts the grasps that pass steps 2-4 of the protocol among those simulated; the object
    deviation (cm, under the 4 N disturbance, over the passing grasps' six directions) and the collapse force
    (N) are mean ± std over the passing grasps (:meth:`stages.artifacts.SimResults.table_ii_row`).

    Args:
        results: one entry per object-hand; a :class:`NotSimulated` entry gives a row of dashes and a note.
        paper_letters: object name -> the paper's object letter (a-f); when given, the paper's real-robot
            figures (:data:`PAPER_TABLE_II`, Shadow Hand Lite) stand beside the rows of
            :data:`PAPER_TABLE_II_HAND` whose object has a letter, "-" elsewhere.
    """
    header = list(_HEADER) + (list(_PAPER_HEADER) if paper_letters is not None else [])
    notes = any(isinstance(r, NotSimulated) for r in results)
    if notes:
        header.append("note")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in results:
        if isinstance(r, NotSimulated):
            cells = [r.object_name, r.hand_name, "-", "-", "-"]
        else:
            row = r.table_ii_row()
            force = _pm(row["collapse_mean_n"], row["collapse_std_n"], 1)
            if row["collapse_held"]:
                force += f" ({row['collapse_held']} held to {r.collapse_max_force:g})"
            cells = [
                str(row["object"]),
                str(row["hand"]),
                f"{row['successes']}/{row['trials']}",
                _pm(row["deviation_mean_cm"], row["deviation_std_cm"], 2),
                force,
            ]
        if paper_letters is not None:
            paper = _paper_row(r, paper_letters)
            if paper is None:
                cells += ["-"] * len(_PAPER_HEADER)
            else:
                cells += [
                    f"{paper['paper_object']} ({paper['paper_weight_g']} g)",
                    f"{paper['paper_successes']}/{paper['paper_trials']}",
                    _pm(paper["paper_deviation_mean_cm"], paper["paper_deviation_std_cm"], 2),
                    _pm(paper["paper_collapse_mean_n"], paper["paper_collapse_std_n"], 2),
                ]
        if notes:
            cells.append(r.reason if isinstance(r, NotSimulated) else "")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def table_ii_csv(results: Sequence[SimResults | NotSimulated], paper_letters: Mapping[str, str] | None = None) -> str:
    """The paper's Table II as CSV (deviation cm, forces N; as :func:`table_ii_markdown`, empty cells for
    missing figures), with the paper's real-robot figures and a note column when ``paper_letters`` is given."""
    import csv
    import io

    fields = list(_CSV_FIELDS) + (list(_PAPER_CSV_FIELDS) + ["note"] if paper_letters is not None else [])
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n", restval="")
    writer.writeheader()
    for r in results:
        if isinstance(r, NotSimulated):
            row: dict[str, Any] = {"object": r.object_name, "hand": r.hand_name}
        else:
            row = {k: ("" if isinstance(v, float) and not np.isfinite(v) else v) for k, v in r.table_ii_row().items()}
        if paper_letters is not None:
            row.update(_paper_row(r, paper_letters) or {})
            row["note"] = r.reason if isinstance(r, NotSimulated) else ""
        writer.writerow(row)
    return buf.getvalue()
