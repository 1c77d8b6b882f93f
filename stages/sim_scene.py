"""The MuJoCo scene of the simulation checks: a hand on a mocap-driven wrist and a free object.

The scene is built programmatically (``mujoco.MjSpec``) from the hand's own MJCF
(or URDF) and the object:

- **Hand.** The model file named by the hand's grasp metadata, unchanged, with a
  free joint added to its root body and a weld equality tying that body to a
  mocap body (``wrist_target``): moving the mocap body drives the wrist through a
  stiff spring, so contact forces act on the hand but the arm is infinitely
  strong. Hand bodies are gravity-compensated (the arm carries them). The
  fingers are driven by the MJCF's own position actuators; every actuated DOF of
  the metadata must have one, force-limited, with joint or fixed-tendon
  transmission (:class:`HandSpecError` otherwise). Couplings are the MJCF's:
  the Barrett's outer = inner / 3 and shared spread are joint equalities; the
  Shadow's J0 actuator drives the J1 + J2 tendon and an equality keeps J1 = J2.
  Force limits are the MJCF's and are documented in each hand folder's README:
  Barrett +-1.8 N m per flexion (about the 15 N fingertip force of the BH-280
  at its 0.12 m lever, ../shared/REFERENCE.md section 4) and +-2 N m spread;
  Shadow Hand Lite +-1 N m per finger joint, +-3 / +-2 N m on THJ5 / THJ4 (the
  MuJoCo Menagerie Shadow E-series values; 1 N m at the 0.07-0.1 m lever of a
  closed finger is 10-14 N at the tip).
- **Object.** A free body (``object``) whose collision shape is a convex
  decomposition of the mesh (CoACD, cached per object content hash and
  decomposition settings), with the spec's mass spread uniformly over the
  parts' volume (inertia from the parts). The object's geoms have priority over
  the hand's, so the object spec's friction governs hand-object contacts.
  During the approach and the closing the object is held in place by a weld to
  the world (``object_hold``, standing for its support), which the protocol then
  releases.

World frame: the object frame at the start of a rollout (gravity along -z of
the object frame). Fixed solver settings (:data:`SOLVER`): implicit-fast
integration, Newton solver, elliptic friction cones with impratio 10 (the
hands' own setting, which reduces creep under friction), timestep from the
parameters (default 2 ms, below half of the contacts' 5 ms time constant).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from scipy.spatial import ConvexHull, QhullError

from stages.errors import HandSpecError, StageInputError
from stages.object_model import ObjectModel

#: Solver settings of every scene (fixed, so results do not depend on the hand's MJCF options).
SOLVER: dict[str, object] = {
    "integrator": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "solver": mujoco.mjtSolver.mjSOL_NEWTON,
    "cone": mujoco.mjtCone.mjCONE_ELLIPTIC,
    "impratio": 10.0,
    "iterations": 30,
    "ls_iterations": 10,
    "tolerance": 1e-8,
}
#: Object contact parameters: time constant 5 ms (critically damped), MuJoCo's default impedance,
#: torsional and rolling friction as in the hands' MJCFs (sliding friction is the object spec's).
OBJECT_SOLREF = (0.005, 1.0)
OBJECT_SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)
OBJECT_CONDIM = 4
TORSIONAL_FRICTION = 0.005
ROLLING_FRICTION = 0.0001
#: Weld time constants (s): wrist to its mocap target, object to the world while held.
WRIST_SOLREF = (0.01, 1.0)
HOLD_SOLREF = (0.01, 1.0)
#: Smallest convex part kept (m^3): smaller ones are numerical debris of the decomposition.
MIN_PART_VOLUME = 1e-9
#: A decomposition whose parts are all thinner than this (m) comes from a sheet, not a solid
#: (CoACD thickens an open or flat surface into a slab about 1 mm thick).
MIN_SOLID_WIDTH = 0.002
GRAVITY = np.array([0.0, 0.0, -9.81])
#: Weld data (mjNEQDATA entries): anchor 0, relative pose identity (pos, quat), torque scale 1, rest 0.
_WELD_IDENTITY = np.zeros(mujoco.mjNEQDATA)
_WELD_IDENTITY[6] = 1.0
_WELD_IDENTITY[10] = 1.0


# ----------------------------------------------------------------------------------------------
# Convex decomposition


@dataclass(frozen=True)
class DecompositionSettings:
    """CoACD settings (they enter the cache key).

    Attributes:
        threshold: CoACD concavity threshold (fraction of the normalised mesh size); smaller is finer.
        max_hulls: most convex parts (-1: no limit).
        max_hull_vertices: vertices per part after CoACD's decimation (CoACD's default 256 keeps a cylinder's
            volume within 0.4 %; 128 cuts 3 %, 64 18 %; MuJoCo's collision cost barely changes).
        seed: CoACD's random seed.
    """

    threshold: float = 0.03
    max_hulls: int = 16
    max_hull_vertices: int = 256
    seed: int = 0


def decomposition_key(obj: ObjectModel, settings: DecompositionSettings) -> str:
    """Cache key of an object's decomposition: its content hash, the settings and the CoACD version."""
    from importlib.metadata import version

    payload = json.dumps(
        {"object": obj.content_hash(), "settings": vars(settings), "coacd": version("coacd")}, sort_keys=True
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:24]


def convex_decomposition(
    obj: ObjectModel, settings: DecompositionSettings, cache_dir: Path | None = None
) -> list[np.ndarray]:
    """Convex parts of the object's mesh, each as its hull vertices (V_k, 3), metres, object frame.

    Computed with CoACD (seconds to a minute for a scan) and cached under ``cache_dir`` as
    ``coacd_<key>.npz``, keyed by :func:`decomposition_key`; nothing is downloaded.

    Raises:
        StageInputError: CoACD fails or leaves no part with volume.
    """
    key = decomposition_key(obj, settings)
    path = None if cache_dir is None else Path(cache_dir) / f"coacd_{key}.npz"
    if path is not None and path.is_file():
        with np.load(path) as z:
            return np.split(z["vertices"], z["offsets"][1:-1])
    import coacd

    coacd.set_log_level("error")
    mesh = coacd.Mesh(np.asarray(obj.mesh.vertices, dtype=np.float64), np.asarray(obj.mesh.faces, dtype=np.int64))
    try:
        raw = coacd.run_coacd(
            mesh,
            threshold=settings.threshold,
            max_convex_hull=settings.max_hulls,
            decimate=True,
            max_ch_vertex=settings.max_hull_vertices,
            seed=settings.seed,
        )
    except Exception as exc:  # CoACD raises RuntimeError and others from its C++ core
        raise StageInputError(f"object {obj.name!r}: the mesh cannot be decomposed into convex parts: {exc}") from None
    parts, widest = [], 0.0
    for vertices, _ in raw:
        v = np.asarray(vertices, dtype=np.float64)
        try:
            hull = ConvexHull(v)
        except (QhullError, ValueError):
            continue  # flat or degenerate part
        if hull.volume >= MIN_PART_VOLUME:
            parts.append(v[hull.vertices])
            widest = max(widest, _hull_width(hull))
    if widest < MIN_SOLID_WIDTH:
        raise StageInputError(
            f"object {obj.name!r}: the mesh cannot be decomposed into convex parts: CoACD's parts are at most "
            f"{widest * 1000:.1f} mm thick (expected a solid; is the mesh a flat or open sheet?)"
        )
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        offsets = np.cumsum([0] + [len(p) for p in parts])
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz")
        os.close(fd)
        np.savez(tmp, vertices=np.concatenate(parts), offsets=offsets)
        os.replace(tmp, path)  # atomic, so a parallel reader never sees half a file
    return parts


def _hull_width(hull: ConvexHull) -> float:
    """Twice the distance (m) from the hull's vertex centroid to its nearest facet plane (a thickness)."""
    c = hull.points[hull.vertices].mean(0)
    return float(2.0 * np.min(-(hull.equations[:, :3] @ c + hull.equations[:, 3])))


def parts_inertia(parts: Sequence[np.ndarray], mass: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass (3,) m and inertia about it (3, 3) kg m^2 of ``mass`` spread uniformly over the parts.

    Each part is its convex hull; overlaps between parts (small for CoACD's cuts) count twice.
    """
    import trimesh

    hulls = [trimesh.Trimesh(p).convex_hull for p in parts]
    volumes = np.array([h.volume for h in hulls])
    density = mass / volumes.sum()
    coms = np.array([h.center_mass for h in hulls])
    com = (volumes[:, None] * coms).sum(0) / volumes.sum()
    inertia = np.zeros((3, 3))
    for h, vol, c in zip(hulls, volumes, coms, strict=True):
        m = density * vol
        d = c - com
        # trimesh's moment_inertia is at the part's centre of mass for unit density.
        inertia += density * h.moment_inertia + m * (d @ d * np.eye(3) - np.outer(d, d))
    return com, inertia


# ----------------------------------------------------------------------------------------------
# Scene


#: Collision bit of the optional table: it pairs with the object's geoms only (the hand's keep bit 1).
TABLE_BIT = 2


@dataclass(frozen=True)
class SceneSpec:
    """Everything needed to build a scene, picklable (worker processes rebuild from it).

    Attributes:
        hand_model_path: the hand's MJCF or URDF.
        joint_names: the hand's joints (HandModel order).
        palm_body: the palm body's name.
        parts: convex parts' vertices (V_k, 3), metres, object frame.
        mass: object mass, kg. friction: object sliding friction coefficient.
        timestep: seconds.
        table_z: height (m, world frame) of a horizontal table that only the object collides with (it catches
            a dropped tool; the hand passes through it), or None for none (the simulate stage's free space).
    """

    hand_model_path: Path
    joint_names: tuple[str, ...]
    palm_body: str
    parts: tuple[np.ndarray, ...]
    mass: float
    friction: float
    timestep: float = 0.002
    table_z: float | None = None

    def build(self) -> SimScene:
        """Compile the scene."""
        return build_scene(self)


@dataclass
class SimScene:
    """A compiled scene and the indices the protocol needs.

    Attributes:
        spec: what it was built from.
        model: the MuJoCo model (gravity is toggled by the protocol).
        hand_qpos, hand_dof: qpos / dof addresses (n_joints,) of the hand joints, HandModel order.
        root_qpos, root_dof: the hand root's free joint, 7 qpos and 6 dof addresses.
        object_qpos, object_dof: the object's free joint addresses (7,), (6,).
        object_body, palm_body, mocap: body ids; mocap is the wrist target's mocap index.
        wrist_weld, object_hold: equality ids.
        hand_geoms, object_geoms: geom id sets.
        T_root_palm: (4, 4) the palm body's pose in the hand root body's frame.
        actuator_length: (nu, n_joints) actuator length per hand joint value (transmissions are linear).
    """

    spec: SceneSpec
    model: mujoco.MjModel
    hand_qpos: np.ndarray
    hand_dof: np.ndarray
    root_qpos: np.ndarray
    root_dof: np.ndarray
    object_qpos: np.ndarray
    object_dof: np.ndarray
    object_body: int
    palm_body: int
    mocap: int
    wrist_weld: int
    object_hold: int
    hand_geoms: frozenset[int]
    object_geoms: frozenset[int]
    T_root_palm: np.ndarray
    actuator_length: np.ndarray

    def body_geoms(self, body_names: Sequence[str]) -> frozenset[int]:
        """Geom ids (collision geoms) of the named bodies."""
        ids = set()
        for name in body_names:
            b = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
            if b < 0:
                raise HandSpecError(f"scene: body {name!r} is not in the hand model")
            ids |= {g for g in range(self.model.ngeom) if self.model.geom_bodyid[g] == b}
        return frozenset(ids & self.hand_geoms)


def _hand_spec(path: Path) -> mujoco.MjSpec:
    try:
        return mujoco.MjSpec.from_file(str(path))
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise HandSpecError(f"hand model {str(path)!r} does not compile in MuJoCo: {first}") from None


def _descendants(body: mujoco.MjsBody) -> list[mujoco.MjsBody]:
    out = [body]
    for child in body.bodies:
        out.extend(_descendants(child))
    return out


def build_scene(scene: SceneSpec) -> SimScene:
    """Build the scene of :class:`SceneSpec` (see the module docstring for its contents).

    Raises:
        HandSpecError: the hand model has no single root body, or its actuators do not drive its joints
            with force-limited position servos through joint or fixed-tendon transmissions.
    """
    path = Path(scene.hand_model_path)
    spec = _hand_spec(path)
    roots = list(spec.worldbody.bodies)
    if len(roots) != 1:
        raise HandSpecError(
            f"hand model {path.name}: expected one root body under worldbody, found {[b.name for b in roots]}"
        )
    root = roots[0]
    root_name = root.name or "hand_root"
    root.name = root_name
    for b in _descendants(root):
        b.gravcomp = 1.0  # the arm carries the hand
    if list(root.joints):
        raise HandSpecError(f"hand model {path.name}: root body {root_name!r} has joints: expected a fixed root")
    root.add_freejoint(name="hand_root_free")

    opt = spec.option
    opt.timestep = scene.timestep
    opt.gravity = GRAVITY
    for key, value in SOLVER.items():
        setattr(opt, key, value)

    spec.worldbody.add_body(name="wrist_target", mocap=True)
    spec.add_equality(
        name="wrist_weld",
        type=mujoco.mjtEq.mjEQ_WELD,
        objtype=mujoco.mjtObj.mjOBJ_BODY,
        name1="wrist_target",
        name2=root_name,
        data=_WELD_IDENTITY,
        solref=WRIST_SOLREF,
    )

    body = spec.worldbody.add_body(name="object")
    body.add_freejoint(name="object_free")
    com, inertia = parts_inertia(scene.parts, scene.mass)
    evals, evecs = np.linalg.eigh(inertia)
    if np.linalg.det(evecs) < 0:
        evecs[:, 0] *= -1
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, evecs.flatten())
    body.explicitinertial = True
    body.mass = scene.mass
    body.ipos = com
    body.iquat = quat
    body.inertia = np.maximum(evals, 1e-12)
    for k, part in enumerate(scene.parts):
        spec.add_mesh(name=f"object_part{k}", uservert=np.asarray(part, dtype=np.float64).flatten().tolist())
        g = body.add_geom(
            name=f"object_part{k}",
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=f"object_part{k}",
            friction=[scene.friction, TORSIONAL_FRICTION, ROLLING_FRICTION],
            condim=OBJECT_CONDIM,
            solref=OBJECT_SOLREF,
            solimp=OBJECT_SOLIMP,
            priority=1,
            rgba=[0.85, 0.55, 0.2, 1.0],
        )
        g.mass = 0.0  # inertia is explicit
        g.group = 0
        if scene.table_z is not None:
            g.conaffinity = 1 | TABLE_BIT  # the table's contacts (below) pair with the object only
    if scene.table_z is not None:
        spec.worldbody.add_geom(
            name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 1.0], pos=[0.0, 0.0, scene.table_z],
            contype=TABLE_BIT, conaffinity=0, friction=[scene.friction, TORSIONAL_FRICTION, ROLLING_FRICTION],
            rgba=[0.6, 0.6, 0.6, 0.3],
        )
    spec.add_equality(
        name="object_hold",
        type=mujoco.mjtEq.mjEQ_WELD,
        objtype=mujoco.mjtObj.mjOBJ_BODY,
        name1="object",
        name2="world",
        data=_WELD_IDENTITY,
        solref=HOLD_SOLREF,
    )
    try:
        model = spec.compile()
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise HandSpecError(f"simulation scene of {path.name} does not compile: {first}") from None
    return _index_scene(scene, model, root_name, path.name)


def _index_scene(scene: SceneSpec, model: mujoco.MjModel, root_name: str, file_name: str) -> SimScene:
    def jid(name: str) -> int:
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if j < 0:
            raise HandSpecError(f"hand model {file_name}: joint {name!r} of the hand metadata is not in the model")
        return j

    joints = [jid(n) for n in scene.joint_names]
    hand_qpos = np.array([model.jnt_qposadr[j] for j in joints])
    hand_dof = np.array([model.jnt_dofadr[j] for j in joints])
    root_j, obj_j = jid("hand_root_free"), jid("object_free")
    root_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, root_name)
    palm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, scene.palm_body)
    if palm < 0:
        raise HandSpecError(f"hand model {file_name}: palm body {scene.palm_body!r} is not in the model")
    obj_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    hand_bodies = {b for b in range(model.nbody) if _is_under(model, b, root_body)}
    hand_geoms = frozenset(g for g in range(model.ngeom) if model.geom_bodyid[g] in hand_bodies)
    object_geoms = frozenset(g for g in range(model.ngeom) if model.geom_bodyid[g] == obj_body)

    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    T_world_root = _pose(data, root_body)
    T_root_palm = np.linalg.inv(T_world_root) @ _pose(data, palm)
    actuator_length = actuator_length_matrix(model, hand_qpos, file_name)
    return SimScene(
        spec=scene,
        model=model,
        hand_qpos=hand_qpos,
        hand_dof=hand_dof,
        root_qpos=np.arange(model.jnt_qposadr[root_j], model.jnt_qposadr[root_j] + 7),
        root_dof=np.arange(model.jnt_dofadr[root_j], model.jnt_dofadr[root_j] + 6),
        object_qpos=np.arange(model.jnt_qposadr[obj_j], model.jnt_qposadr[obj_j] + 7),
        object_dof=np.arange(model.jnt_dofadr[obj_j], model.jnt_dofadr[obj_j] + 6),
        object_body=obj_body,
        palm_body=palm,
        mocap=int(model.body_mocapid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "wrist_target")]),
        wrist_weld=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, "wrist_weld"),
        object_hold=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, "object_hold"),
        hand_geoms=hand_geoms,
        object_geoms=object_geoms,
        T_root_palm=T_root_palm,
        actuator_length=actuator_length,
    )


def _is_under(model: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body > 0:
        if body == ancestor:
            return True
        body = int(model.body_parentid[body])
    return False


def _pose(data: mujoco.MjData, body: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = data.xmat[body].reshape(3, 3)
    T[:3, 3] = data.xpos[body]
    return T


def actuator_length_matrix(model: mujoco.MjModel, hand_qpos: np.ndarray, file_name: str) -> np.ndarray:
    """(nu, n_joints): actuator lengths are linear in the hand joints for joint and fixed-tendon transmissions."""
    if model.nu == 0:
        raise HandSpecError(f"hand model {file_name} has no actuators: expected position actuators for its DOF")
    joint_trn = (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT))
    for u in range(model.nu):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, u) or f"#{u}"
        trn = int(model.actuator_trntype[u])
        fixed_tendon = trn == int(mujoco.mjtTrn.mjTRN_TENDON) and all(
            int(model.wrap_type[model.tendon_adr[model.actuator_trnid[u, 0]] + k]) == int(mujoco.mjtWrap.mjWRAP_JOINT)
            for k in range(model.tendon_num[model.actuator_trnid[u, 0]])
        )
        if trn not in joint_trn and not fixed_tendon:
            raise HandSpecError(
                f"hand model {file_name}: actuator {name!r} has a {mujoco.mjtTrn(trn).name} transmission: "
                "expected a joint or a fixed tendon"
            )
        kp, bias = model.actuator_gainprm[u, 0], model.actuator_biasprm[u, :3]
        if not (int(model.actuator_biastype[u]) == int(mujoco.mjtBias.mjBIAS_AFFINE) and kp > 0 and bias[1] == -kp):
            raise HandSpecError(f"hand model {file_name}: actuator {name!r} is not a position actuator (kp > 0)")
        if not model.actuator_forcelimited[u]:
            raise HandSpecError(
                f"hand model {file_name}: actuator {name!r} has no force limit: expected forcerange set to the "
                "hand's real joint torque"
            )
    data = mujoco.MjData(model)
    out = np.zeros((model.nu, len(hand_qpos)))
    for k, adr in enumerate(hand_qpos):
        data.qpos[:] = model.qpos0
        data.qpos[hand_qpos] = 0.0
        data.qpos[adr] = 1.0
        mujoco.mj_fwdPosition(model, data)
        out[:, k] = data.actuator_length
    return out
