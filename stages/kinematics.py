"""Batched forward kinematics and point Jacobians of a kinematic tree, in torch.

This is the one kinematics core that IK, manipulability and planning share. The
tree is read from a compiled MuJoCo model (so any MJCF, or URDF through
MuJoCo's URDF importer, works) and follows MuJoCo's semantics exactly: a body's
frame is its parent's frame composed with the body's fixed offset
(``body_pos``, ``body_quat``), then each of its joints in order; a hinge turns
about ``jnt_axis`` through the anchor ``jnt_pos`` (body frame), a slide moves
along ``jnt_axis``. Joint values are radians (hinge) or metres (slide).

Every function accepts any leading batch shape ``(...)``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from stages.errors import HandSpecError

#: Batches of up to this many states turn their hinges by 3 x 3 products (:meth:`KinematicTree._joint_rotations`),
#: larger ones by turning two columns per axis-aligned hinge: the measured crossover on the project's 2-core
#: CPU machines lies at about 512 states (equal times there; Shadow Hand Lite, float32 and float64).
MATMUL_BATCH = 512


def quat_to_matrix_np(quat_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion (w, x, y, z)."""
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat_wxyz, dtype=np.float64))
    return mat.reshape(3, 3)


def axis_angle_matrix(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues rotation about unit ``axis`` (3,) or (..., 3) by ``angle`` (...,) -> (..., 3, 3), broadcast."""
    x, y, z = axis.unbind(-1)
    c, s = torch.cos(angle), torch.sin(angle)
    v = 1.0 - c
    rows = (
        (c + x * x * v, x * y * v - z * s, x * z * v + y * s),
        (y * x * v + z * s, c + y * y * v, y * z * v - x * s),
        (z * x * v - y * s, z * y * v + x * s, c + z * z * v),
    )
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


@dataclass(frozen=True)
class BodyPoses:
    """World poses of every body of a tree.

    Attributes:
        R: rotations, (..., n_bodies, 3, 3).
        p: origins, (..., n_bodies, 3), metres.
        joint_axes: world joint axes, (..., n_joints, 3).
        joint_anchors: world joint anchors, (..., n_joints, 3), metres.
    """

    R: torch.Tensor
    p: torch.Tensor
    joint_axes: torch.Tensor
    joint_anchors: torch.Tensor

    def transform_points(self, body: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """World positions (..., k, 3) of body-frame ``points`` (k, 3) on bodies ``body`` (k,)."""
        R = self.R.index_select(-3, body)  # faster than advanced indexing and einsum on small batches
        return (R @ points.unsqueeze(-1)).squeeze(-1) + self.p.index_select(-2, body)

    def rotate_vectors(self, body: torch.Tensor, vectors: torch.Tensor) -> torch.Tensor:
        """World directions (..., k, 3) of body-frame ``vectors`` (k, 3) on bodies ``body`` (k,)."""
        return (self.R.index_select(-3, body) @ vectors.unsqueeze(-1)).squeeze(-1)

    def homogeneous(self) -> torch.Tensor:
        """All body poses as homogeneous matrices, (..., n_bodies, 4, 4)."""
        T = torch.zeros(*self.R.shape[:-2], 4, 4, dtype=self.R.dtype, device=self.R.device)
        T[..., :3, :3] = self.R
        T[..., :3, 3] = self.p
        T[..., 3, 3] = 1.0
        return T


class KinematicTree:
    """A tree of rigid bodies with hinge and slide joints, batched in torch.

    Body 0 is MuJoCo's world body; the tree's root bodies hang from it with
    their fixed offsets, so poses are in the model's world frame unless a
    ``T_world_root`` is given to :meth:`forward`.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float64,
    ) -> None:
        self.device = torch.device(device)
        self.dtype = dtype
        self.body_names: list[str] = [model.body(i).name for i in range(model.nbody)]
        self.joint_names: list[str] = [model.joint(j).name for j in range(model.njnt)]
        for j in range(model.njnt):
            jtype = int(model.jnt_type[j])
            if jtype not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                raise HandSpecError(
                    f"joint {self.joint_names[j]!r} is of MuJoCo type {jtype}: "
                    "expected hinge or slide joints only (a hand's root must be fixed)"
                )
        self.parent: list[int] = [int(x) for x in model.body_parentid]
        self.n_bodies = model.nbody
        self.n_joints = model.njnt
        self.is_hinge = [
            int(model.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_HINGE) for j in range(model.njnt)
        ]
        # Joints of each body in MuJoCo order.
        self.body_joints: list[list[int]] = [[] for _ in range(model.nbody)]
        for j in range(model.njnt):
            self.body_joints[int(model.jnt_bodyid[j])].append(j)
        self.joint_body = torch.tensor(model.jnt_bodyid, dtype=torch.long, device=self.device)
        self.joint_qpos = [int(model.jnt_qposadr[j]) for j in range(model.njnt)]
        # The tree's joint order is MuJoCo's joint order, with one qpos per joint.
        assert self.joint_qpos == list(range(model.njnt)), "hinge/slide joints have one qpos"

        as_t = lambda a: torch.as_tensor(np.asarray(a), dtype=dtype, device=self.device)  # noqa: E731
        self.R_parent_body = as_t([quat_to_matrix_np(q) for q in model.body_quat])
        self.p_parent_body = as_t(model.body_pos)
        self.joint_axis = as_t(model.jnt_axis)
        self.joint_pos = as_t(model.jnt_pos)
        self.joint_range = as_t(model.jnt_range)
        self.joint_limited = torch.as_tensor(model.jnt_limited.astype(bool), device=self.device)
        # Rodrigues terms of every joint axis, so a joint rotation is I + sin K + (1 - cos) K^2.
        K = torch.zeros(model.njnt, 3, 3, dtype=dtype, device=self.device)
        ax = self.joint_axis
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -ax[:, 2], ax[:, 1], -ax[:, 0]
        K = K - K.transpose(-1, -2)
        self._K, self._K2 = K, K @ K
        self._eye = torch.eye(3, dtype=dtype, device=self.device)
        # Hinges about a coordinate axis (+-e_k, most hand joints) turn two columns of R instead of a
        # 3 x 3 product: (k, i, i2, sign) with (k, i, i2) cyclic, else None.
        self._axis_cols: list[tuple[int, int, int, float] | None] = []
        for axis in np.asarray(model.jnt_axis, dtype=np.float64):
            k = int(np.argmax(np.abs(axis)))
            aligned = abs(abs(axis[k]) - 1.0) < 1e-12 and np.count_nonzero(axis) == 1
            self._axis_cols.append((k, (k + 1) % 3, (k + 2) % 3, float(np.sign(axis[k]))) if aligned else None)
        self._has_offset = [bool(np.any(model.body_pos[b] != 0)) for b in range(model.nbody)]
        self._has_rotation = [bool(np.any(model.body_quat[b] != (1, 0, 0, 0))) for b in range(model.nbody)]
        self._has_anchor = [bool(np.any(model.jnt_pos[j] != 0)) for j in range(model.njnt)]
        # MuJoCo measures joint motion from the reference configuration qpos0 (`ref`).
        self.qpos0 = as_t(model.qpos0)
        # Ancestor mask: joint j moves body b (b is j's body or a descendant of it).
        moves = np.zeros((model.nbody, model.njnt), dtype=bool)
        for b in range(model.nbody):
            a = b
            while a > 0:
                for j in self.body_joints[a]:
                    moves[b, j] = True
                a = self.parent[a]
        self.moves = torch.as_tensor(moves, device=self.device)
        self._hinge_index: dict[tuple[int, ...], tuple[list[int], torch.Tensor]] = {}

    def body_index(self, name: str) -> int:
        """Index of the body called ``name``."""
        try:
            return self.body_names.index(name)
        except ValueError:
            raise HandSpecError(
                f"unknown body {name!r}: expected one of {self.body_names[1:]}"
            ) from None

    def joint_index(self, name: str) -> int:
        """Index of the joint called ``name``."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise HandSpecError(f"unknown joint {name!r}: expected one of {self.joint_names}") from None

    def forward(self, q: torch.Tensor, T_world_root: torch.Tensor | None = None) -> BodyPoses:
        """World poses of all bodies.

        Args:
            q: joint values, (..., n_joints), radians or metres.
            T_world_root: optional pose (..., 4, 4) of the model's world frame in
                the caller's world frame (e.g. a wrist placement).

        Returns:
            The :class:`BodyPoses` of all ``n_bodies`` bodies (body 0 is the frame itself).
        """
        q = q.to(dtype=self.dtype, device=self.device) - self.qpos0
        batch = q.shape[:-1]
        R0, p0 = self._root_frame(batch, T_world_root)
        Rs: list[torch.Tensor] = [R0]
        ps: list[torch.Tensor] = [p0]
        joints: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
        turns = self._joint_rotations(q, range(self.n_joints))
        for b in range(1, self.n_bodies):
            R, p = self._advance(Rs[self.parent[b]], ps[self.parent[b]], b, q, joints, turns)
            Rs.append(R)
            ps.append(p)
        if self.n_joints:
            joint_axes = torch.stack([joints[j][0] for j in range(self.n_joints)], dim=-2)
            joint_anchors = torch.stack([joints[j][1] for j in range(self.n_joints)], dim=-2)
        else:
            joint_axes = torch.zeros(*batch, 0, 3, dtype=self.dtype, device=self.device)
            joint_anchors = joint_axes
        return BodyPoses(torch.stack(Rs, dim=-3), torch.stack(ps, dim=-2), joint_axes, joint_anchors)

    def _root_frame(
        self, batch: torch.Size, T_world_root: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Rotation (..., 3, 3) and origin (..., 3) of the model's world frame."""
        if T_world_root is None:
            R = torch.eye(3, dtype=self.dtype, device=self.device).expand(*batch, 3, 3)
            return R, torch.zeros(*batch, 3, dtype=self.dtype, device=self.device)
        T_world_root = T_world_root.to(dtype=self.dtype, device=self.device)
        return T_world_root[..., :3, :3].expand(*batch, 3, 3), T_world_root[..., :3, 3].expand(*batch, 3)

    def _joint_rotations(self, q: torch.Tensor, joints: Iterable[int]) -> dict[int, torch.Tensor] | None:
        """Each hinge's rotation (..., 3, 3) among ``joints``, all in one batched Rodrigues step, or None.

        Small batches are bound by per-operation overhead: one ``I + sin K + (1 - cos) K^2`` over all the
        joints, then one product per joint, costs a few operations where turning two columns of R per
        joint costs a dozen (Shadow forward kinematics of 72 states 1.8x faster). Beyond
        ``MATMUL_BATCH`` states the 3 x 3 products cost more than the column turns (None: those).
        """
        if q.shape[:-1].numel() > MATMUL_BATCH:
            return None
        key = tuple(joints)
        if key not in self._hinge_index:  # one index per joint set (the whole tree, a body's path)
            hinges = [j for j in key if self.is_hinge[j]]
            self._hinge_index[key] = (hinges, torch.as_tensor(hinges, dtype=torch.long, device=self.device))
        hinges, idx = self._hinge_index[key]
        if not hinges:
            return {}
        angle = q.index_select(-1, idx)[..., None, None]
        R = self._eye + torch.sin(angle) * self._K[idx] + (1 - torch.cos(angle)) * self._K2[idx]
        return {j: R[..., k, :, :] for k, j in enumerate(hinges)}

    def _advance(
        self,
        R: torch.Tensor,
        p: torch.Tensor,
        b: int,
        q: torch.Tensor,
        joints: dict[int, tuple[torch.Tensor, torch.Tensor]],
        turns: dict[int, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Pose of body ``b`` from its parent's pose (R, p): fixed offset, then its joints in order.

        ``q`` is measured from qpos0; each joint's world axis and anchor go into ``joints``. ``turns``:
        the hinges' rotations from :meth:`_joint_rotations` (None: turned here from ``q``).
        """
        # Zero offsets and identity rotations (most bodies and joint anchors) skip their products.
        if self._has_offset[b]:
            p = p + R @ self.p_parent_body[b]
        if self._has_rotation[b]:
            R = R @ self.R_parent_body[b]
        for j in self.body_joints[b]:
            axis_w = R @ self.joint_axis[j]
            anchor_w = p + R @ self.joint_pos[j] if self._has_anchor[j] else p
            joints[j] = (axis_w, anchor_w)
            if self.is_hinge[j]:
                # Rotation about the joint axis through the anchor.
                cols = self._axis_cols[j]
                if turns is not None:
                    R = R @ turns[j]
                elif cols is None:
                    angle = q[..., j, None, None]
                    R = R @ (self._eye + torch.sin(angle) * self._K[j] + (1 - torch.cos(angle)) * self._K2[j])
                else:
                    # R @ Rot(sign e_k, angle): columns i and i2 turn in their plane, column k stays.
                    k, i, i2, sign = cols
                    angle = q[..., j, None]
                    c, s = torch.cos(angle), sign * torch.sin(angle)
                    ci, cj = R[..., :, i], R[..., :, i2]
                    out = [R[..., :, 0], R[..., :, 1], R[..., :, 2]]
                    out[i], out[i2] = c * ci + s * cj, c * cj - s * ci
                    R = torch.stack(out, dim=-1)
                p = anchor_w - R @ self.joint_pos[j] if self._has_anchor[j] else anchor_w
            else:
                p = p + axis_w * q[..., j : j + 1]
        return R, p

    def ancestors(self, body: int) -> list[int]:
        """Bodies from the tree's root down to ``body`` (world body 0 excluded)."""
        path = []
        b = body
        while b > 0:
            path.append(b)
            b = self.parent[b]
        return path[::-1]

    def forward_body(
        self, q: torch.Tensor, body: int, T_world_root: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, dict[int, tuple[torch.Tensor, torch.Tensor]]]:
        """Pose of one body, computing only its ancestors (the fast path for IK).

        Args:
            q: joint values, (..., n_joints).
            body: the body index.
            T_world_root: optional pose (..., 4, 4) of the model's world frame.

        Returns:
            R (..., 3, 3), p (..., 3) of ``body``, and for every joint on its path
            the world axis and anchor, (..., 3) each, keyed by joint index.
        """
        q = q.to(dtype=self.dtype, device=self.device) - self.qpos0
        R, p = self._root_frame(q.shape[:-1], T_world_root)
        joints: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
        path = self.ancestors(body)
        turns = self._joint_rotations(q, [j for b in path for j in self.body_joints[b]])
        for b in path:
            R, p = self._advance(R, p, b, q, joints, turns)
        return R, p, joints

    def point_jacobian(
        self,
        poses: BodyPoses,
        body: int,
        point_world: torch.Tensor,
        joints: list[int] | None = None,
    ) -> torch.Tensor:
        """Linear Jacobian of a point fixed on ``body``.

        Args:
            poses: result of :meth:`forward`.
            body: index of the body carrying the point.
            point_world: the point's world position, (..., 3), metres.
            joints: columns to return (default: all joints, MuJoCo order).

        Returns:
            d point / d q, (..., 3, len(joints)); zero columns for joints that do not move the body.
        """
        cols = list(range(self.n_joints)) if joints is None else joints
        idx = torch.as_tensor(cols, dtype=torch.long, device=self.device)
        axes = poses.joint_axes[..., idx, :]
        anchors = poses.joint_anchors[..., idx, :]
        hinge = torch.as_tensor([self.is_hinge[j] for j in cols], device=self.device)
        lin = torch.where(
            hinge.unsqueeze(-1),
            torch.linalg.cross(axes, point_world.unsqueeze(-2) - anchors, dim=-1),
            axes,
        )
        lin = lin * self.moves[body, idx].unsqueeze(-1).to(lin.dtype)
        return lin.transpose(-1, -2)
