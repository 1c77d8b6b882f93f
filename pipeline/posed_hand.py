"""A hand posed in the object frame: its MJCF geoms at a palm pose and joint values.

:func:`posed_hand_geoms` poses the hand's own MuJoCo model (``mj_kinematics``) and returns each
geom at its object-frame pose, with its size, colour and, for mesh geoms, its mesh: what the
figures (:mod:`pipeline.figures`), the rerun recordings (:mod:`pipeline.recording`,
:mod:`pipeline.rollout_views`) and the posed-scene export (:mod:`pipeline.scene_export`) draw.
Frames: the object frame, metres; ``T_object_palm`` is the pose of the hand's palm body (the
MJCF root body) in it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from stages.artifacts import ReachMap
from stages.hand_model import HandModel


@dataclass(frozen=True)
class PosedGeom:
    """A hand geom at its pose in the object frame.

    Attributes:
        name: the geom's name (or ``geom<id>``).
        type: a :class:`mujoco.mjtGeom` value (sphere, capsule, box, cylinder, ellipsoid, mesh).
        size: MuJoCo's geom size (3,), metres (radius, half-length, half-extents...).
        T: (4, 4) pose of the geom frame in the object frame (capsules and cylinders along its z).
        rgba: the model's colour.
        vertices, faces: the mesh in the geom frame (mesh geoms only), metres.
        body: the MuJoCo body id of the geom in the hand's model (-1: unknown).
    """

    name: str
    type: int
    size: np.ndarray
    T: np.ndarray
    rgba: np.ndarray
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    body: int = -1

    def bounding_radius(self) -> float:
        """Radius (m) of a sphere about the geom origin that holds the geom."""
        s = self.size
        if self.type == mujoco.mjtGeom.mjGEOM_CAPSULE:
            return float(s[0] + s[1])
        if self.type == mujoco.mjtGeom.mjGEOM_CYLINDER:
            return float(math.hypot(s[0], s[1]))
        if self.type in (mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_ELLIPSOID):
            return float(np.linalg.norm(s))
        if self.type == mujoco.mjtGeom.mjGEOM_MESH and self.vertices is not None:
            return float(np.linalg.norm(self.vertices, axis=1).max())
        return float(s[0])


def hand_joint_values(hand: HandModel, reach: ReachMap, index: int) -> np.ndarray:
    """Hand joint values (n_joints,), radians, of approach point ``index`` of ``reach``.

    The functional finger's chain joints (``reach.joint_names``) take ``reach.finger_joints[index]``;
    every other joint stays at 0 clamped into its range.
    """
    lo = hand.q_lower.detach().cpu().numpy()
    hi = hand.q_upper.detach().cpu().numpy()
    q = np.clip(np.zeros(hand.n_joints), lo, hi)
    for name, value in zip(reach.joint_names, np.asarray(reach.finger_joints[index]), strict=True):
        q[hand.joint_names.index(name)] = float(value)
    return q


def posed_hand_geoms(
    hand: HandModel, q: np.ndarray, T_object_palm: np.ndarray, collision_only: bool = True
) -> list[PosedGeom]:
    """The hand's geoms posed at joint values ``q`` with the palm body at ``T_object_palm``.

    Args:
        hand: the hand.
        q: (n_joints,) joint values in :attr:`HandModel.joint_names` order, radians.
        T_object_palm: (4, 4) palm body pose in the object frame, metres.
        collision_only: keep only geoms that collide (contype or conaffinity non-zero).

    Returns:
        Sphere, capsule, box, cylinder, ellipsoid and mesh geoms (planes and others are left out).
    """
    model = hand.mj_model
    data = mujoco.MjData(model)
    for j, name in enumerate(hand.joint_names):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        data.qpos[model.jnt_qposadr[jid]] = float(q[j])
    mujoco.mj_kinematics(model, data)
    palm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, hand.meta.palm.body)
    T_model_palm = np.eye(4)
    T_model_palm[:3, :3] = data.xmat[palm].reshape(3, 3)
    T_model_palm[:3, 3] = data.xpos[palm]
    T_object_model = np.asarray(T_object_palm, dtype=np.float64) @ np.linalg.inv(T_model_palm)
    kinds = {
        mujoco.mjtGeom.mjGEOM_SPHERE,
        mujoco.mjtGeom.mjGEOM_CAPSULE,
        mujoco.mjtGeom.mjGEOM_BOX,
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        mujoco.mjtGeom.mjGEOM_ELLIPSOID,
        mujoco.mjtGeom.mjGEOM_MESH,
    }
    out: list[PosedGeom] = []
    for g in range(model.ngeom):
        gtype = int(model.geom_type[g])
        if gtype not in kinds:
            continue
        if collision_only and not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        T = np.eye(4)
        T[:3, :3] = data.geom_xmat[g].reshape(3, 3)
        T[:3, 3] = data.geom_xpos[g]
        vertices = faces = None
        if gtype == mujoco.mjtGeom.mjGEOM_MESH:
            m = int(model.geom_dataid[g])
            va, vn = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
            fa, fn = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
            vertices = np.array(model.mesh_vert[va : va + vn], dtype=np.float64)
            faces = np.array(model.mesh_face[fa : fa + fn], dtype=np.int64)
        out.append(
            PosedGeom(
                name=mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}",
                type=gtype,
                size=np.array(model.geom_size[g], dtype=np.float64),
                T=T_object_model @ T,
                rgba=np.array(model.geom_rgba[g], dtype=np.float64),
                vertices=vertices,
                faces=faces,
                body=int(model.geom_bodyid[g]),
            )
        )
    return out
