"""A robot hand for grasp planning: kinematics, couplings, eigengrasps, contacts.

:class:`HandModel` joins a hand's MJCF/URDF (compiled by MuJoCo) with its grasp
metadata (:mod:`stages.hand_metadata`) and answers, batched in torch over any
leading batch shape, everything the stages ask of a hand: forward kinematics of
every link, fingertip pad poses, the linear Jacobian of any finger chain, the
map from actuated DOF and eigengrasp amplitudes to joints, and world positions
and normals of virtual contacts and collision spheres.

Frames: ``T_world_palm`` (..., 4, 4) is the pose of the palm body in the
caller's world (usually the object frame); without it, poses are in the
model's own world frame. Units: metres and radians.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import torch

from stages.errors import HandSpecError
from stages.hand_metadata import HandMetadata, load_hand_metadata
from stages.hand_primitives import derive_contacts, derive_spheres
from stages.kinematics import BodyPoses, KinematicTree

#: Finger-against-finger checks use every SELF_COLLISION_STRIDE-th collision sphere of each finger link.
SELF_COLLISION_STRIDE = 2


def load_mujoco_model(path: Path) -> mujoco.MjModel:
    """Compile an MJCF or URDF file with MuJoCo, with a one-line error on failure."""
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise HandSpecError(f"hand model {str(path)!r} does not compile in MuJoCo: {first}") from None


@dataclass(frozen=True)
class WorldPoints:
    """Points with normals in the world: ``position`` (..., k, 3) m and ``normal`` (..., k, 3)."""

    position: torch.Tensor
    normal: torch.Tensor


class HandModel:
    """A hand's kinematics and grasp metadata, batched in torch.

    Attributes:
        name: the hand's name.
        joint_names: joints in MuJoCo order (n_joints).
        dof_names: actuated DOF (n_dof).
        finger_names: fingers from the metadata.
        q_lower, q_upper: joint limits (n_joints,).
        a_lower, a_upper: DOF limits (n_dof,) implied by the joint limits.
        coupling: (n_joints, n_dof); ``q = joint_offset + coupling @ a``.
        pad_body, pad_point, pad_normal, pad_axis, pad_span: per finger (n_fingers,): the pad's
            body, centre point, outward normal, segment axis (tip-body frame) and span (n_fingers, 2),
            metres along the axis (the pad is ``point + s * axis``, s in span).
        eigen_origin: (n_dof,); eigen_basis: (n_eigen, n_dof), unit rows.
        contact_body/point/normal, contact_finger: virtual contacts (n_contacts,);
            contact_finger is the finger index or -1 for the palm and other links.
        sphere_body/center/radius: collision spheres (n_spheres,).
    """

    def __init__(
        self,
        meta: HandMetadata,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float64,
    ) -> None:
        self.meta = meta
        self.name = meta.name
        self.device = torch.device(device)
        self.dtype = dtype
        self.mj_model = load_mujoco_model(meta.model_path)
        self.tree = KinematicTree(self.mj_model, device=self.device, dtype=dtype)
        tree = self.tree
        self.joint_names = list(tree.joint_names)
        body_index = {n: i for i, n in enumerate(tree.body_names) if i > 0}
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=dtype, device=self.device)  # noqa: E731

        # Limits: unlimited joints get +-pi (hinge) so the samplers stay bounded.
        rng = self.mj_model.jnt_range.copy()
        for j in range(len(rng)):
            if not self.mj_model.jnt_limited[j]:
                rng[j] = (-np.pi, np.pi)
        self.q_lower, self.q_upper = t(rng[:, 0]), t(rng[:, 1])

        # Couplings.
        if meta.dofs is None:
            self.dof_names = list(self.joint_names)
            coupling = np.eye(len(self.joint_names))
        else:
            self.dof_names = list(meta.dofs)
            coupling = np.zeros((len(self.joint_names), len(self.dof_names)))
            for d, (_, weights) in enumerate(meta.dofs.items()):
                for joint, coef in weights.items():
                    coupling[tree.joint_index(joint), d] = coef
        offset = np.zeros(len(self.joint_names))
        for joint, value in meta.joint_offsets.items():
            offset[tree.joint_index(joint)] = value
        undriven = [
            n for j, n in enumerate(self.joint_names)
            if not coupling[j].any() and n not in meta.joint_offsets
        ]
        if undriven:
            raise HandSpecError(
                f"{meta.path.name}: joints {undriven} are driven by no DOF: add them to dofs or joint_offsets"
            )
        self.coupling, self.joint_offset = t(coupling), t(offset)
        a_lo = np.full(len(self.dof_names), -np.inf)
        a_hi = np.full(len(self.dof_names), np.inf)
        for j in range(len(self.joint_names)):
            for d in range(len(self.dof_names)):
                c = coupling[j, d]
                if c == 0:
                    continue
                lo, hi = sorted(((rng[j, 0] - offset[j]) / c, (rng[j, 1] - offset[j]) / c))
                a_lo[d], a_hi[d] = max(a_lo[d], lo), min(a_hi[d], hi)
        bad = [self.dof_names[d] for d in range(len(a_lo)) if not a_lo[d] <= a_hi[d]]
        if bad:
            raise HandSpecError(f"{meta.path.name}: DOF {bad} cannot keep all their joints within limits")
        self.a_lower, self.a_upper = t(a_lo), t(a_hi)
        self._coupling_pinv = torch.linalg.pinv(self.coupling)

        # Eigengrasps over DOF.
        dof_index = {n: i for i, n in enumerate(self.dof_names)}

        def dof_vector(weights: dict[str, float], key: str) -> np.ndarray:
            v = np.zeros(len(self.dof_names))
            for n, w in weights.items():
                if n not in dof_index:
                    raise HandSpecError(f"{meta.path.name}: {key}: unknown DOF {n!r}: expected one of {self.dof_names}")
                v[dof_index[n]] = w
            return v

        if meta.eigen_basis is None:
            self.eigen_names = list(self.dof_names)
            basis = np.eye(len(self.dof_names))
            origin = 0.5 * (a_lo + a_hi)
        else:
            self.eigen_names = list(meta.eigen_basis)
            basis = np.stack([dof_vector(w, f"eigengrasps.basis.{k}") for k, w in meta.eigen_basis.items()])
            norms = np.linalg.norm(basis, axis=1)
            if np.any(norms < 1e-9):
                raise HandSpecError(f"{meta.path.name}: eigengrasps.basis has a zero vector")
            basis = basis / norms[:, None]
            origin = dof_vector(meta.eigen_origin or {}, "eigengrasps.origin")
        self.eigen_basis, self.eigen_origin = t(basis), t(origin)
        self._eigen_pinv = torch.linalg.pinv(self.eigen_basis)

        # Palm and fingers.
        self.palm_body = body_index.get(meta.palm.body, -1)
        if self.palm_body < 0:
            raise HandSpecError(
                f"{meta.path.name}: palm.body {meta.palm.body!r} is not a body: expected one of {list(body_index)}"
            )
        if bool(tree.moves[self.palm_body].any()):
            raise HandSpecError(
                f"{meta.path.name}: palm.body {meta.palm.body!r} moves with joints: expected it fixed to the root"
            )
        poses0 = tree.forward(torch.zeros(tree.n_joints, dtype=dtype, device=self.device))
        T_model_palm = poses0.homogeneous()[self.palm_body]
        self._T_palm_model = torch.linalg.inv(T_model_palm)
        self.palm_point, self.palm_approach = t(meta.palm.point), t(meta.palm.approach)

        self.finger_names = list(meta.fingers)
        self.finger_joints: dict[str, list[int]] = {}
        pad_body, pad_point, pad_normal, pad_axis, pad_span = [], [], [], [], []
        for name, spec in meta.fingers.items():
            joints = [tree.joint_index(j) for j in spec.joints]
            if spec.pad.body not in body_index:
                raise HandSpecError(f"{meta.path.name}: fingers.{name}.pad.body {spec.pad.body!r} is not a body")
            b = body_index[spec.pad.body]
            moving = set(torch.nonzero(tree.moves[b]).flatten().tolist())
            if not set(joints) <= moving:
                raise HandSpecError(
                    f"{meta.path.name}: fingers.{name}: joints {spec.joints} do not all move "
                    f"the pad body {spec.pad.body!r}"
                )
            self.finger_joints[name] = joints
            pad_body.append(b)
            pad_point.append(spec.pad.point)
            pad_normal.append(spec.pad.normal)
            pad_axis.append(spec.pad.axis)
            pad_span.append(spec.pad.span)
        self.pad_body = torch.as_tensor(pad_body, dtype=torch.long, device=self.device)
        self.pad_point, self.pad_normal = t(pad_point), t(pad_normal)
        self.pad_axis, self.pad_span = t(pad_axis), t(np.asarray(pad_span, dtype=np.float64).reshape(-1, 2))

        # Virtual contacts: derived ones plus every fingertip pad.
        derived = derive_contacts(self.mj_model, meta.contacts, body_index)
        body = np.concatenate([derived.body, np.asarray(pad_body)])
        self.contact_body = torch.as_tensor(body, dtype=torch.long, device=self.device)
        self.contact_point = t(np.concatenate([derived.point, np.asarray(pad_point)]))
        self.contact_normal = t(np.concatenate([derived.normal, np.asarray(pad_normal)]))
        self.contact_finger = self.body_fingers()[torch.as_tensor(body, dtype=torch.long, device=self.device)]
        self.contact_is_pad = torch.zeros(len(body), dtype=torch.bool, device=self.device)
        self.contact_is_pad[len(derived.body):] = True

        spheres = derive_spheres(self.mj_model, meta.spheres, body_index)
        self.sphere_body = torch.as_tensor(spheres.body, dtype=torch.long, device=self.device)
        self.sphere_center, self.sphere_radius = t(spheres.center), t(spheres.radius)

    @classmethod
    def load(
        cls, metadata_path: str | Path, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float64
    ) -> HandModel:
        """Load a hand from its grasp metadata YAML (which names the MJCF/URDF)."""
        return cls(load_hand_metadata(metadata_path), device=device, dtype=dtype)

    # --- sizes and hashing -------------------------------------------------------------
    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_dof(self) -> int:
        return len(self.dof_names)

    def asset_hashes(self) -> dict[str, str]:
        """SHA-256 of the files that define this hand (metadata and model)."""
        return {
            p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in (self.meta.path, self.meta.model_path)
        }

    # --- couplings and eigengrasps -----------------------------------------------------------
    def joints_from_dofs(self, a: torch.Tensor) -> torch.Tensor:
        """Joint values (..., n_joints) of actuated DOF values ``a`` (..., n_dof)."""
        return self.joint_offset + a.to(self.dtype) @ self.coupling.T

    def dofs_from_joints(self, q: torch.Tensor) -> torch.Tensor:
        """Least-squares DOF values (..., n_dof) of joint values ``q`` (..., n_joints)."""
        return (q.to(self.dtype) - self.joint_offset) @ self._coupling_pinv.T

    def dofs_from_eigen(self, e: torch.Tensor) -> torch.Tensor:
        """DOF values (..., n_dof) of eigengrasp amplitudes ``e`` (..., n_eigen), clamped to limits."""
        a = self.eigen_origin + e.to(self.dtype) @ self.eigen_basis
        return torch.clamp(a, self.a_lower, self.a_upper)

    def eigen_from_dofs(self, a: torch.Tensor) -> torch.Tensor:
        """Amplitudes (..., n_eigen) whose unclamped image is the projection of ``a`` on the basis."""
        return (a.to(self.dtype) - self.eigen_origin) @ self._eigen_pinv

    def clamp_joints(self, q: torch.Tensor) -> torch.Tensor:
        """``q`` (..., n_joints) clamped to the joint limits."""
        return torch.clamp(q.to(self.dtype), self.q_lower, self.q_upper)

    # --- kinematics ---------------------------------------------------------------------
    def forward(self, q: torch.Tensor, T_world_palm: torch.Tensor | None = None) -> BodyPoses:
        """World poses of every body at joint values ``q`` (..., n_joints)."""
        T_world_model = None
        if T_world_palm is not None:
            T_world_model = T_world_palm.to(self.dtype) @ self._T_palm_model
        return self.tree.forward(q, T_world_model)

    def pad_poses(self, q: torch.Tensor, T_world_palm: torch.Tensor | None = None) -> torch.Tensor:
        """Fingertip pad frames (..., n_fingers, 4, 4): the tip body's rotation at the pad point."""
        poses = self.forward(q, T_world_palm)
        T = poses.homogeneous()[..., self.pad_body, :, :].clone()
        T[..., :3, 3] = poses.transform_points(self.pad_body, self.pad_point)
        return T

    def pads(self, q: torch.Tensor, T_world_palm: torch.Tensor | None = None) -> WorldPoints:
        """Pad points and outward pad normals, (..., n_fingers, 3) each."""
        poses = self.forward(q, T_world_palm)
        return WorldPoints(
            poses.transform_points(self.pad_body, self.pad_point),
            poses.rotate_vectors(self.pad_body, self.pad_normal),
        )

    def finger_index(self, finger: str) -> int:
        """Index of ``finger`` in :attr:`finger_names`."""
        if finger not in self.finger_names:
            raise HandSpecError(f"hand {self.name!r} has no finger {finger!r}: expected one of {self.finger_names}")
        return self.finger_names.index(finger)

    def finger_jacobian(
        self, q: torch.Tensor, finger: str, T_world_palm: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Linear Jacobian of a finger's pad point w.r.t. its chain joints, (..., 3, n_chain).

        Columns follow the metadata's joint order for the finger (palm outward).
        """
        f = self.finger_index(finger)
        poses = self.forward(q, T_world_palm)
        body = int(self.pad_body[f])
        pad = poses.transform_points(self.pad_body[f : f + 1], self.pad_point[f : f + 1])[..., 0, :]
        return self.tree.point_jacobian(poses, body, pad, self.finger_joints[finger])

    def palm_frame(self, T_world_palm: torch.Tensor | None = None) -> WorldPoints:
        """Palm contact point and outward approach axis in the world, (..., 1, 3) each."""
        if T_world_palm is None:
            T_world_palm = torch.eye(4, dtype=self.dtype, device=self.device)
        T = T_world_palm.to(self.dtype)
        R, p = T[..., :3, :3], T[..., :3, 3]
        return WorldPoints(
            (p + (R @ self.palm_point.unsqueeze(-1)).squeeze(-1)).unsqueeze(-2),
            (R @ self.palm_approach.unsqueeze(-1)).squeeze(-1).unsqueeze(-2),
        )

    def contacts(self, q: torch.Tensor, T_world_palm: torch.Tensor | None = None) -> WorldPoints:
        """Virtual contacts' world positions and outward normals, (..., n_contacts, 3) each."""
        poses = self.forward(q, T_world_palm)
        return WorldPoints(
            poses.transform_points(self.contact_body, self.contact_point),
            poses.rotate_vectors(self.contact_body, self.contact_normal),
        )

    def spheres(self, q: torch.Tensor, T_world_palm: torch.Tensor | None = None) -> torch.Tensor:
        """Collision sphere centres in the world, (..., n_spheres, 3); radii are :attr:`sphere_radius`."""
        poses = self.forward(q, T_world_palm)
        return poses.transform_points(self.sphere_body, self.sphere_center)

    def body_fingers(self) -> torch.Tensor:
        """Finger index (n_bodies,) of each body: the finger whose joints move it (-1: the palm and the root)."""
        finger_of_body = torch.full((self.tree.n_bodies,), -1, dtype=torch.long, device=self.device)
        for f, name in enumerate(self.finger_names):
            finger_of_body[self.tree.moves[:, self.finger_joints[name]].any(dim=1)] = f
        return finger_of_body

    def own_dofs(self, finger: str) -> list[int]:
        """Indices of the DOF that drive joints of ``finger`` only (shared DOF such as the Barrett spread excluded)."""
        chain = set(self.finger_joints[finger])
        out = []
        for d in range(self.n_dof):
            driven = set(torch.nonzero(self.coupling[:, d]).flatten().tolist())
            if driven and driven <= chain:
                out.append(d)
        return out

    def sphere_fingers(self) -> torch.Tensor:
        """Finger index (n_spheres,) of each collision sphere: the finger whose joints move its body (-1: palm)."""
        return self.body_fingers()[self.sphere_body]

    def self_collision_spheres(self) -> torch.Tensor:
        """Indices (S,) of the spheres checked finger against finger: every :data:`SELF_COLLISION_STRIDE`-th of
        each finger link's (a link's spheres overlap heavily)."""
        finger_of_sphere = self.sphere_fingers()
        keep = []
        for b in torch.unique(self.sphere_body[finger_of_sphere >= 0]).tolist():
            on_body = torch.nonzero((self.sphere_body == b) & (finger_of_sphere >= 0)).flatten()
            keep.append(on_body[::SELF_COLLISION_STRIDE])
        return torch.cat(keep) if keep else torch.zeros(0, dtype=torch.long, device=self.device)
