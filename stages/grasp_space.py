"""The planner's search space: GraspIt's axis-angle wrist space and the eigengrasp amplitudes (paper, section V).

6 + N variables, plus F + H optional ones (:class:`GraspSpace`):

- Tx, Ty, Tz: the palm body's origin relative to the object's bounding-box centre, metres,
  GraspIt's ranges and jumps ((-0.25, 0.25), (-0.25, 0.25), (-0.25, 0.35); jump 0.15);
- theta (0, pi, jump pi/5), phi (-pi, pi, jump pi/2, circular), alpha (0, pi, jump pi/2): the
  palm's rotation in the object frame, by alpha about the axis of polar angle theta and
  azimuth phi;
- the N eigengrasp amplitudes of the hand (``dof = origin + E^T a``, clamped to the DOF
  limits): each ranges over the amplitudes that move some DOF within its limits, with jump a
  quarter of the range (GraspIt's (-4, 4) with jump 2);
- optionally the F DOF that drive only the functional finger, as variables of their own (range
  their limits, jump a quarter of it) instead of following the eigengrasps, and likewise the H DOF
  of chosen holding fingers (``plan.free_fingers``, e.g. the Shadow hand's thumb).

Distances between states are GraspIt's (:func:`state_distance`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from stages.annealing import SearchVariables
from stages.hand_model import HandModel
from stages.kinematics import axis_angle_matrix

#: GraspIt's axis-angle position space: (min, max, jump), metres and radians, and circularity.
TRANSLATION_SPACE = ((-0.25, 0.25, 0.15), (-0.25, 0.25, 0.15), (-0.25, 0.35, 0.15))
ROTATION_SPACE = ((0.0, math.pi, math.pi / 5), (-math.pi, math.pi, math.pi / 2), (0.0, math.pi, math.pi / 2))
ROTATION_CIRCULAR = (False, True, False)
#: Posture variables jump a quarter of their range (GraspIt's eigengrasp (-4, 4) with jump 2).
POSTURE_JUMP_FRACTION = 0.25


def rotation_from_axis_angle(theta: torch.Tensor, phi: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """Rotations (..., 3, 3) by ``alpha`` about the unit axis of polar angle ``theta`` and azimuth ``phi``."""
    st = torch.sin(theta)
    axis = torch.stack([st * torch.cos(phi), st * torch.sin(phi), torch.cos(theta)], dim=-1)
    return axis_angle_matrix(axis, alpha)


def axis_angle_from_rotation(R: np.ndarray) -> np.ndarray:
    """(theta, phi, alpha) (..., 3) of rotations ``R`` (..., 3, 3): alpha in [0, pi], theta in [0, pi]."""
    shape = R.shape[:-2]
    rotvec = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec()
    alpha = np.linalg.norm(rotvec, axis=-1)
    axis = np.where(alpha[:, None] > 1e-12, rotvec / np.maximum(alpha, 1e-12)[:, None], [0.0, 0.0, 1.0])
    theta = np.arccos(np.clip(axis[:, 2], -1.0, 1.0))
    phi = np.arctan2(axis[:, 1], axis[:, 0])
    return np.stack([theta, phi, alpha], axis=-1).reshape(*shape, 3)


def _quaternion(theta: torch.Tensor, phi: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    st, h = torch.sin(theta), 0.5 * alpha
    axis = torch.stack([st * torch.cos(phi), st * torch.sin(phi), torch.cos(theta)], dim=-1)
    return torch.cat([torch.cos(h).unsqueeze(-1), torch.sin(h).unsqueeze(-1) * axis], dim=-1)


def state_distance(a: torch.Tensor, b: torch.Tensor, object_radius: float) -> torch.Tensor:
    """GraspIt's state distance ``max(|dt| / object radius, 0.5 |d angle| / pi)`` of states (..., D), broadcast."""
    dt = torch.linalg.norm(a[..., :3] - b[..., :3], dim=-1) / object_radius
    qa, qb = _quaternion(a[..., 3], a[..., 4], a[..., 5]), _quaternion(b[..., 3], b[..., 4], b[..., 5])
    angle = 2.0 * torch.arccos(torch.clamp((qa * qb).sum(-1).abs(), max=1.0))
    return torch.maximum(dt, 0.5 * angle / math.pi)


def eigen_ranges(hand: HandModel) -> tuple[torch.Tensor, torch.Tensor]:
    """Amplitude ranges (n_eigen,) each: the amplitudes over which some DOF of the eigengrasp moves within its limits.

    Beyond them every DOF of the eigengrasp is clamped at a limit and the amplitude changes nothing.
    """
    E, o = hand.eigen_basis, hand.eigen_origin
    lo_a = (hand.a_lower - o) / torch.where(E.abs() > 1e-12, E, torch.nan)
    hi_a = (hand.a_upper - o) / torch.where(E.abs() > 1e-12, E, torch.nan)
    lo = torch.minimum(lo_a, hi_a).nan_to_num(nan=math.inf).amin(dim=1)
    hi = torch.maximum(lo_a, hi_a).nan_to_num(nan=-math.inf).amax(dim=1)
    return lo, hi


@dataclass(frozen=True)
class GraspSpace:
    """The planner's variables and their map to hand states.

    Attributes:
        hand: the hand (its dtype and device are the space's).
        center: (3,) object bounding-box centre, metres: the origin of Tx, Ty, Tz.
        finger_dofs: DOF indices set by the free functional-finger variables (empty when off).
        variables: the D = 6 + N (+ F + H) search variables.
        free_holding_dofs: DOF indices of the free holding fingers' variables, after the functional finger's
            (empty by default: GraspIt's eigengrasp space).
    """

    hand: HandModel
    center: torch.Tensor
    finger_dofs: list[int]
    variables: SearchVariables
    free_holding_dofs: list[int] = field(default_factory=list)

    @classmethod
    def build(
        cls, hand: HandModel, center: np.ndarray, finger: str, free_finger: bool, free_fingers: Sequence[str] = ()
    ) -> GraspSpace:
        """The space about ``center`` (3,) m: the wrist, the eigengrasp amplitudes, with ``free_finger`` the own DOF
        of the functional finger ``finger``, and the own DOF of the holding fingers ``free_fingers`` (names)."""
        dt, dev = hand.dtype, hand.device
        names = ["Tx", "Ty", "Tz", "theta", "phi", "alpha"]
        lo = [s[0] for s in TRANSLATION_SPACE] + [s[0] for s in ROTATION_SPACE]
        hi = [s[1] for s in TRANSLATION_SPACE] + [s[1] for s in ROTATION_SPACE]
        jump = [s[2] for s in TRANSLATION_SPACE] + [s[2] for s in ROTATION_SPACE]
        circ = [False, False, False, *ROTATION_CIRCULAR]
        e_lo, e_hi = eigen_ranges(hand)
        for k, name in enumerate(hand.eigen_names):
            names.append(f"eigen:{name}")
            lo.append(float(e_lo[k]))
            hi.append(float(e_hi[k]))
            jump.append(POSTURE_JUMP_FRACTION * float(e_hi[k] - e_lo[k]))
            circ.append(False)
        dofs = hand.own_dofs(finger) if free_finger else []
        holding = [d for f in free_fingers if f != finger for d in hand.own_dofs(f) if d not in dofs]
        for d in dofs + holding:
            names.append(f"dof:{hand.dof_names[d]}")
            lo.append(float(hand.a_lower[d]))
            hi.append(float(hand.a_upper[d]))
            jump.append(POSTURE_JUMP_FRACTION * float(hand.a_upper[d] - hand.a_lower[d]))
            circ.append(False)
        t = lambda v: torch.tensor(v, dtype=dt, device=dev)  # noqa: E731
        variables = SearchVariables(tuple(names), t(lo), t(hi), t(jump), torch.tensor(circ, device=dev))
        return cls(hand, t(np.asarray(center, dtype=np.float64)), dofs, variables, holding)

    @property
    def n_eigen(self) -> int:
        return len(self.hand.eigen_names)

    @property
    def free_dofs(self) -> list[int]:
        """DOF indices of the variables after the amplitudes: the functional finger's, then the holding fingers'."""
        return self.finger_dofs + self.free_holding_dofs

    def with_hand(self, hand: HandModel) -> GraspSpace:
        """The same space over another copy of the hand (e.g. another dtype)."""
        v = self.variables
        conv = lambda x: x.to(dtype=hand.dtype, device=hand.device)  # noqa: E731
        variables = SearchVariables(v.names, conv(v.lower), conv(v.upper), conv(v.jump), v.circular.to(hand.device))
        return GraspSpace(hand, conv(self.center), self.finger_dofs, variables, self.free_holding_dofs)

    def decode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """States (B, D) -> palm poses T_object_palm (B, 4, 4), DOF (B, n_dof) and joints (B, n_joints)."""
        hand = self.hand
        x = x.to(hand.dtype)
        B = x.shape[0]
        T = torch.zeros(B, 4, 4, dtype=hand.dtype, device=hand.device)
        T[:, :3, :3] = rotation_from_axis_angle(x[:, 3], x[:, 4], x[:, 5])
        T[:, :3, 3] = x[:, :3] + self.center
        T[:, 3, 3] = 1.0
        a = hand.dofs_from_eigen(x[:, 6 : 6 + self.n_eigen])
        free = self.free_dofs
        if free:
            a = a.clone()
            a[:, free] = x[:, 6 + self.n_eigen :]
        q = hand.clamp_joints(hand.joints_from_dofs(a))
        return T, a, q

    def encode(self, T_object_palm: np.ndarray, dofs: np.ndarray) -> torch.Tensor:
        """States (B, D) of palm poses (B, 4, 4) and DOF values (B, n_dof), clamped into the ranges."""
        hand, v = self.hand, self.variables
        trans = T_object_palm[:, :3, 3] - self.center.cpu().numpy()
        rot = axis_angle_from_rotation(T_object_palm[:, :3, :3])
        a = torch.as_tensor(dofs, dtype=hand.dtype, device=hand.device)
        # Amplitudes: least squares over the DOF the eigengrasps drive (not the free fingers').
        free = self.free_dofs
        rest = [d for d in range(hand.n_dof) if d not in free]
        E = hand.eigen_basis[:, rest]
        e = (a[:, rest] - hand.eigen_origin[rest]) @ torch.linalg.pinv(E)
        parts = [torch.as_tensor(np.concatenate([trans, rot], axis=1), dtype=hand.dtype, device=hand.device), e]
        if free:
            parts.append(a[:, free])
        x = torch.cat(parts, dim=1)
        return torch.maximum(torch.minimum(x, v.upper), v.lower)
