"""How the planner evaluates hand states on one object: legality, hybrid energy, the functional finger on the part.

Legality (GraspIt: collision-free): every collision sphere of the hand penetrates the
object's signed distance grid by at most a tolerance, and no two spheres of different
fingers overlap by more than it (self-collision; the palm against its own fingers is left
to the joint limits) (:class:`Collider`). Energy (:mod:`stages.grasp_energy`):
E = alpha E_c + beta E_f + gamma E_p over the holding contacts (palm and the non-functional
fingers), the functional finger's pad-link contacts against the functional part, and the
palm against the refined heatmap (:class:`GraspEnergy`). :class:`FunctionalTracker` moves
the free functional-finger variables by a few pad-IK iterations so the pad stays on the
part while the palm moves; :func:`state_evaluator` puts the three together for the annealer.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from stages.artifacts import ApproachSamples
from stages.grasp_energy import (
    EnergyWeights,
    PalmEnergyParams,
    contact_energy,
    functional_energy,
    hybrid_energy,
    palm_energy,
)
from stages.grasp_space import GraspSpace
from stages.hand_model import HandModel
from stages.kinematics import BodyPoses
from stages.object_geometry import SDFGrid
from stages.object_model import ObjectModel
from stages.reach import FingerChain, ReachParams, solve_pad_ik


class Collider:
    """Collision spheres against the object's SDF grid and against other fingers' spheres.

    The grid is sampled with ``grid_sample`` (trilinear, the same interpolant as
    :class:`stages.object_geometry.SDFGrid` inside the grid; outside it, the border value,
    which is at least the grid margin, so no collision is ever reported there wrongly).
    """

    def __init__(self, hand: HandModel, samples: ApproachSamples, self_collision: bool) -> None:
        dt, dev = hand.dtype, hand.device
        values = torch.as_tensor(np.asarray(samples.sdf_values), dtype=dt, device=dev)
        self.grid = values.permute(2, 1, 0).contiguous()[None, None]  # (1, 1, z, y, x)
        self.origin = torch.as_tensor(samples.sdf_origin, dtype=dt, device=dev)
        self.extent = float(samples.sdf_spacing) * (torch.as_tensor(values.shape, dtype=dt, device=dev) - 1)
        self.radius = hand.sphere_radius
        finger_of_sphere = hand.sphere_fingers()
        self.finger_of_sphere = finger_of_sphere
        self.finger_spheres = hand.self_collision_spheres()
        # Finger against finger in blocks: each finger's self-collision spheres (padded to one count by
        # repeating its last, which leaves every maximum), and each pair of fingers once.
        fs = finger_of_sphere[self.finger_spheres]
        groups = [self.finger_spheres[fs == f] for f in torch.unique(fs).tolist()]
        self.pairs = None
        if self_collision and len(groups) > 1:
            n = max(len(g) for g in groups)
            self.blocks = torch.stack([torch.cat([g, g[-1:].expand(n - len(g))]) for g in groups])  # (F, n)
            self.pairs = torch.triu_indices(len(groups), len(groups), offset=1, device=dev)  # (2, P)
            r = self.radius[self.blocks]
            self.radius_sum = r[self.pairs[0]].unsqueeze(-1) + r[self.pairs[1]].unsqueeze(-2)  # (P, n, n)
            s = self.blocks.flatten()
            self.block_body, self.block_center = hand.sphere_body[s], hand.sphere_center[s]
        self.hand = hand

    def distance(self, x: torch.Tensor) -> torch.Tensor:
        """Signed distance (...,) of points (..., 3), metres (no gradient)."""
        shape = x.shape[:-1]
        u = (x.reshape(-1, 3) - self.origin) / self.extent * 2.0 - 1.0
        d = F.grid_sample(self.grid, u.view(1, 1, 1, -1, 3), mode="bilinear", padding_mode="border", align_corners=True)
        return d.reshape(shape)

    def penetration(self, poses: BodyPoses) -> torch.Tensor:
        """Deepest sphere penetration into the object (B,), metres (<= 0: free)."""
        centers = poses.transform_points(self.hand.sphere_body, self.hand.sphere_center)
        return (self.radius - self.distance(centers)).amax(dim=-1)

    def self_overlap(self, poses: BodyPoses) -> torch.Tensor:
        """Deepest overlap (B,) of spheres of different fingers, metres (<= 0: free); 0 when off."""
        B = poses.p.shape[0]
        if self.pairs is None:
            return torch.zeros(B, dtype=poses.p.dtype, device=poses.p.device)
        F, n = self.blocks.shape
        c = poses.transform_points(self.block_body, self.block_center).view(B, F, n, 3)
        a, b = c[:, self.pairs[0]].reshape(-1, n, 3), c[:, self.pairs[1]].reshape(-1, n, 3)
        d = torch.cdist(a, b).view(B, -1, n, n)
        return (self.radius_sum - d).amax(dim=(-3, -2, -1))


@dataclass(frozen=True)
class EnergyTerms:
    """Energies of a batch of hand states (B,) each, mm equivalents, and legality."""

    energy: torch.Tensor
    contact: torch.Tensor
    functional: torch.Tensor
    palm: torch.Tensor
    penetration: torch.Tensor
    self_overlap: torch.Tensor


class GraspEnergy:
    """The hybrid energy and legality of hand states (joints q and palm poses T) on one object."""

    def __init__(
        self,
        hand: HandModel,
        samples: ApproachSamples,
        heat_scores: np.ndarray,
        finger: str,
        weights: EnergyWeights,
        palm: PalmEnergyParams,
        self_collision: bool,
    ) -> None:
        dt, dev = hand.dtype, hand.device
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=dt, device=dev)  # noqa: E731
        self.hand, self.weights, self.palm = hand, weights, palm
        self.sdf = SDFGrid(samples.sdf_values, samples.sdf_origin, samples.sdf_spacing, device=dev, dtype=dt)
        self.collider = Collider(hand, samples, self_collision)
        f = hand.finger_index(finger)
        self.holding = hand.contact_finger != f
        self.functional = hand.contact_body == hand.pad_body[f]
        self.holding_spheres = self.collider.finger_of_sphere != f
        part = np.asarray(samples.surface_functional, dtype=bool)
        self.part_points, self.part_normals = t(samples.surface_points[part]), t(samples.surface_normals[part])
        self.heat_points, self.heat_scores = t(samples.points), t(heat_scores)

    def __call__(self, q: torch.Tensor, T_object_palm: torch.Tensor) -> EnergyTerms:
        hand = self.hand
        poses = hand.forward(q, T_object_palm)
        pos = poses.transform_points(hand.contact_body, hand.contact_point)
        nrm = poses.rotate_vectors(hand.contact_body, hand.contact_normal)
        ec = contact_energy(pos, nrm, self.sdf, self.holding)
        ef = functional_energy(pos[:, self.functional], nrm[:, self.functional], self.part_points, self.part_normals)
        palm_point = hand.palm_frame(T_object_palm).position[:, 0]
        ep = palm_energy(palm_point, self.heat_points, self.heat_scores, self.palm)
        return EnergyTerms(
            energy=hybrid_energy(ec, ef, ep, self.weights),
            contact=ec,
            functional=ef,
            palm=ep,
            penetration=self.collider.penetration(poses),
            self_overlap=self.collider.self_overlap(poses),
        )


class FunctionalTracker:
    """Holds the functional finger on the functional part while the annealer moves the palm.

    Each candidate's free functional-finger DOF get ``iterations`` steps of the reach stage's pad
    IK (:func:`stages.reach.solve_pad_ik`, default parameters, the palm fixed) from their current
    values toward the functional point, the pad normal toward t; the candidate's finger variables
    are replaced by the result (clamped into their ranges), so the chain moves with its finger on
    the part wherever the palm allows it.
    """

    def __init__(self, space: GraspSpace, finger: str, obj: ObjectModel, iterations: int) -> None:
        hand = space.hand
        self.space = space
        self.chain = FingerChain(hand, finger)
        # Only the free DOF are moved by the tracker; the chain's other DOF (a shared spread) follow
        # the eigengrasps.
        self.cols = [self.chain.dofs.index(d) for d in space.finger_dofs]
        self.params = dataclasses.replace(ReachParams(), iterations=iterations, roll_iterations=0)
        self.point = torch.as_tensor(obj.functional_point, dtype=hand.dtype, device=hand.device)
        self.direction = torch.as_tensor(obj.function_direction, dtype=hand.dtype, device=hand.device)
        self.first = 6 + space.n_eigen

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        T, a, _ = self.space.decode(x)
        R, p = T[:, :3, :3], T[:, :3, 3]
        target = (R.transpose(-1, -2) @ (self.point - p).unsqueeze(-1)).squeeze(-1)
        a0 = a[:, self.chain.dofs]
        res = solve_pad_ik(self.chain, target, self.direction @ R, a0, self.params, refine_roll=False, errors=False)
        v = self.space.variables
        out = x.clone()
        free = res.dofs[:, self.cols].to(x.dtype)
        cols = slice(self.first, self.first + len(self.cols))  # the free holding fingers' variables follow
        out[:, cols] = torch.maximum(torch.minimum(free, v.upper[cols]), v.lower[cols])
        return out


def state_evaluator(
    space: GraspSpace, energy: GraspEnergy, tolerance: float, tracker: FunctionalTracker | None = None
) -> Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """The annealer's evaluation of states (M, D): (legal (M,), hybrid energy (M,), the states evaluated).

    A state is legal when no collision sphere penetrates the object and no two fingers overlap
    by more than ``tolerance`` metres; with a ``tracker`` the states are first projected (the
    functional finger onto the part).
    """

    def evaluate(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if tracker is not None:
            x = tracker(x)
        T, _, q = space.decode(x)
        terms = energy(q, T)
        legal = (terms.penetration <= tolerance) & (terms.self_overlap <= tolerance)
        return legal, terms.energy, x

    return evaluate
