"""The reach stage: functional reachability and the approach heatmap (paper, Algorithm 1).

For every approach point p (outward normal n) and every trial, the palm is
placed on p: its contact point at p + standoff * n, its outward normal along -n,
and a roll about n drawn per trial (stratified over the circle). The functional
finger's chain (palm to fingertip pad) must then put the pad on the object's
functional meeting point, with the pad's outward normal along the function
direction t (so the pad presses along t), within joint limits. All points x
trials are solved at once by damped least squares on the shared torch
kinematics core, in the palm frame, over the finger's actuated DOF (couplings
applied), clamped to their limits after every step:

    delta_a = P e_pos + N (J_rot N)^+ (n x t - J_rot P e_pos),
    P = J_pos^T (J_pos J_pos^T + damping^2 I)^-1,  N = I - P J_pos,

a task-priority scheme: the pad position first, the pad normal in what is left.
Besides the finger's DOF the variables are where the pad touches (the pad is a
segment along the palmar side of the tip link, ``pad.span`` in the hand's
metadata: a finger pulls a trigger with any part of its distal pad) and where
on the functional part it meets (a disc of ``reach.meeting_radius`` around the
functional point, perpendicular to t; the meeting point must stay on the
functional part's surface). Offsets in metres enter the steps scaled by
OFFSET_SCALE so that they do not take the whole step from the joints. The
palm's roll about its approach axis is a variable too: trials whose pad ended
within three position tolerances of the point at their sampled roll get a
second phase that refines the roll as well; the better of the two solutions is
kept. Points whose target lies beyond the finger's reach at every roll
(:class:`ReachEnvelope`, a roll-invariant test against sampled pad positions)
skip the solver: their trials keep their start and count as no IK. A trial
is *reachable* when the pad is within the position tolerance of the meeting
point, its normal within the angle tolerance of t, the meeting point on the
functional part, and no collision sphere of the palm or the functional finger
penetrates the object (SDF grid) deeper than the penetration tolerance.
Failed trials are classified (REACH_OUTCOMES) by how far they got: no IK
solution, only with joints at a limit, wrong pad orientation, meeting point
off the functional part, or penetration.

Each reachable trial is scored by the weighted directional manipulability
(:mod:`stages.manipulability`); a point keeps its best trial. Scores are
normalised by their 99th percentile (clipped to [0, 1]) and interpolated onto
the mesh vertices by inverse-distance weighting of the nearest approach points.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from scipy.ndimage import distance_transform_edt
from scipy.spatial import cKDTree

from stages.artifacts import REACH_OUTCOMES, ApproachSamples, ReachMap
from stages.errors import StageInputError
from stages.hand_model import HandModel
from stages.manipulability import directional_manipulability
from stages.object_geometry import SDFGrid
from stages.object_model import ObjectModel
from stages.params import get_float, get_int, reject_unknown

NO_IK, JOINT_LIMITS, ORIENTATION, OFF_PART, PENETRATION, REACHABLE = range(len(REACH_OUTCOMES))
#: Length (metres) that scales the pad and meeting offsets against the joint angles in the least-squares
#: steps, about a finger link: unscaled, a 1 m/m column would take most of every step from the joints.
OFFSET_SCALE = 0.05
#: Trials whose pad ends within this many position tolerances of the point get the roll phase.
ROLL_PHASE_RADIUS = 3.0
#: The reach envelope (:class:`ReachEnvelope`): finger configurations sampled, cell size (m) of its
#: (height, radius) grid, and the slack (m) added to the tolerances before a point counts as beyond it
#: (sampling gaps and the cell rounding stay below it: tests/test_reach.py).
ENVELOPE_SAMPLES = 100_000
ENVELOPE_CELL = 0.002
ENVELOPE_SLACK = 0.008
#: Below this many trials the IK costs less than building the envelope: every trial is solved.
ENVELOPE_MIN_TRIALS = 8192


def _scatter(base: torch.Tensor, mask: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """``base`` with the rows selected by ``mask`` replaced by ``values``."""
    out = base.clone()
    out[mask] = values
    return out


@dataclass(frozen=True)
class ReachParams:
    """Parameters of the reach stage (config group ``reach``).

    Attributes:
        trials: palm rolls (IK restarts) per approach point (paper: 5).
        iterations: damped least-squares iterations at the sampled palm roll.
        roll_iterations: further iterations that also refine the palm roll, for trials that
            ended near the point.
        prune_after: after this many iterations, trials whose pad is farther than
            ``prune_distance`` from the point stop (0: never); they almost never converge.
        prune_distance: metres.
        position_tolerance: pad to meeting point, metres.
        angle_tolerance_deg: pad normal to t, degrees.
        meeting_radius: the meeting point may move this far (metres) from the functional point in
            the plane perpendicular to t, staying on the functional part; 0 pins it to the point.
        penetration_tolerance: allowed collision-sphere depth, metres.
        orientation_weight: weight of the secondary pad-normal task, m/rad (its damping is
            damping / weight); 0 ignores the normal while solving.
        damping: damping of the position step, metres (> 0: it keeps the step's matrices invertible at
            singular configurations).
        max_step: largest DOF change per iteration, radians.
        batch_size: trials solved per tensor batch (memory bound).
        neighbours: approach points averaged per mesh vertex.
    """

    trials: int = 64
    iterations: int = 20
    roll_iterations: int = 15
    prune_after: int = 8
    prune_distance: float = 0.05
    position_tolerance: float = 0.003
    angle_tolerance_deg: float = 25.0
    meeting_radius: float = 0.01
    penetration_tolerance: float = 0.002
    orientation_weight: float = 0.001
    damping: float = 0.003
    max_step: float = 0.3
    batch_size: int = 65536
    neighbours: int = 6

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> ReachParams:
        names = set(cls.__dataclass_fields__)
        reject_unknown(cfg, names, "reach")
        return cls(
            trials=get_int(cfg, "trials", "reach", minimum=1),
            iterations=get_int(cfg, "iterations", "reach", minimum=1),
            roll_iterations=get_int(cfg, "roll_iterations", "reach", minimum=0),
            prune_after=get_int(cfg, "prune_after", "reach", minimum=0),
            prune_distance=get_float(cfg, "prune_distance", "reach", minimum=0.0, maximum=1.0, strict=True),
            position_tolerance=get_float(cfg, "position_tolerance", "reach", minimum=0.0, maximum=0.05, strict=True),
            angle_tolerance_deg=get_float(cfg, "angle_tolerance_deg", "reach", minimum=0.0, maximum=180.0, strict=True),
            meeting_radius=get_float(cfg, "meeting_radius", "reach", minimum=0.0, maximum=0.05),
            penetration_tolerance=get_float(cfg, "penetration_tolerance", "reach", minimum=0.0, maximum=0.05),
            orientation_weight=get_float(cfg, "orientation_weight", "reach", minimum=0.0, maximum=1.0),
            damping=get_float(cfg, "damping", "reach", minimum=0.0, maximum=1.0, strict=True),
            max_step=get_float(cfg, "max_step", "reach", minimum=0.0, maximum=math.pi, strict=True),
            batch_size=get_int(cfg, "batch_size", "reach", minimum=1),
            neighbours=get_int(cfg, "neighbours", "reach", minimum=1),
        )


def resolve_functional_finger(hand: HandModel, obj: ObjectModel, override: str | None = None) -> str:
    """The hand's finger for the object's functional role (or an explicit finger name).

    Raises:
        StageInputError: the role or finger does not exist on the hand or cannot be functional.
    """
    wanted = override or obj.functional_finger
    finger = hand.meta.roles.get(wanted, wanted)
    if finger not in hand.finger_names:
        choices = sorted(set(hand.meta.roles) | set(hand.meta.functional_fingers))
        raise StageInputError(
            f"functional finger {wanted!r} is not a role or finger of hand {hand.name!r}: expected one of {choices}"
        )
    if finger not in hand.meta.functional_fingers:
        raise StageInputError(
            f"finger {finger!r} of hand {hand.name!r} cannot be functional: "
            f"expected one of {list(hand.meta.functional_fingers)}"
        )
    return finger


class FingerChain:
    """The functional finger as an IK problem: its DOF, chain joints, pad and collision spheres."""

    def __init__(self, hand: HandModel, finger: str) -> None:
        self.hand = hand
        self.finger = finger
        f = hand.finger_index(finger)
        self.joints = hand.finger_joints[finger]
        coupling = hand.coupling[self.joints]  # (C, n_dof)
        self.dofs = [int(d) for d in torch.nonzero(coupling.abs().sum(0) > 0).flatten()]
        self.coupling = coupling[:, self.dofs]  # (C, F)
        self.offset = hand.joint_offset[self.joints]
        self.lower, self.upper = hand.a_lower[self.dofs], hand.a_upper[self.dofs]
        self.pad_body = int(hand.pad_body[f])
        self.pad_point, self.pad_normal = hand.pad_point[f], hand.pad_normal[f]
        self.pad_axis = hand.pad_axis[f]
        self.span_lo, self.span_hi = float(hand.pad_span[f, 0]), float(hand.pad_span[f, 1])
        # Joints off the chain stay at 0 clamped into their range.
        self.q_rest = hand.clamp_joints(torch.zeros(hand.n_joints, dtype=hand.dtype, device=hand.device))
        path = set(hand.tree.ancestors(self.pad_body)) | {hand.palm_body}
        self.sphere_mask = torch.tensor([int(b) in path for b in hand.sphere_body], device=hand.device)
        self.hinge = torch.tensor([hand.tree.is_hinge[j] for j in self.joints], device=hand.device)

    @property
    def dof_names(self) -> list[str]:
        return [self.hand.dof_names[d] for d in self.dofs]

    @property
    def joint_names(self) -> list[str]:
        return [self.hand.joint_names[j] for j in self.joints]

    def joint_values(self, a: torch.Tensor) -> torch.Tensor:
        """Full joint vectors (..., n_joints) with the chain set from finger DOF ``a`` (..., F)."""
        q = self.q_rest.expand(*a.shape[:-1], -1).clone()
        q[..., self.joints] = self.offset + a @ self.coupling.T
        return q

    def pad(self, a: torch.Tensor, s: torch.Tensor | None = None) -> PadState:
        """The pad's contact at offset ``s`` (..., metres along the pad axis; None: the centre), palm frame.

        Jacobians are over the finger's DOF ``a`` (..., F).
        """
        q = self.joint_values(a)
        R, p, axes = self.hand.tree.forward_body(q, self.pad_body)
        local = self.pad_point if s is None else self.pad_point + s.unsqueeze(-1) * self.pad_axis
        pad = p + (R @ local.unsqueeze(-1)).squeeze(-1)
        normal = (R @ self.pad_normal.unsqueeze(-1)).squeeze(-1)
        ax = torch.stack([axes[j][0] for j in self.joints], dim=-1)  # (..., 3, C)
        anchor = torch.stack([axes[j][1] for j in self.joints], dim=-1)
        lin = torch.where(self.hinge, torch.linalg.cross(ax, pad.unsqueeze(-1) - anchor, dim=-2), ax)
        rot = torch.where(self.hinge, ax, torch.zeros_like(ax))
        axis = (R @ self.pad_axis.unsqueeze(-1)).squeeze(-1)
        return PadState(pad, normal, axis, lin @ self.coupling, rot @ self.coupling)


class ReachEnvelope:
    """Where the functional pad can be, in coordinates a palm placement's roll does not change.

    A placement puts the palm's contact point c on the approach point and its approach axis a
    along -n; the roll about that axis through c is free (sampled, then refined). The target's
    height h = (x - c) . a and radius rho = |(x - c) - h a| about the axis are therefore the
    same for every roll: a point whose (h, rho) is farther from every pad position the finger can
    take than the position tolerance plus the meeting radius cannot be reached at any roll, and
    its trials need no IK. The pad positions come from ``samples`` finger configurations and pad
    offsets drawn uniformly (fixed seed: the envelope is the hand's), marked on a grid of ``cell``
    metres; the distance to them is the grid's Euclidean distance transform.
    """

    def __init__(self, chain: FingerChain, samples: int = ENVELOPE_SAMPLES, cell: float = ENVELOPE_CELL,
                 pad_cells: int = 64) -> None:
        hand = chain.hand
        gen = torch.Generator().manual_seed(0)
        F = len(chain.dofs)
        u = torch.rand(samples, F + 1, generator=gen, dtype=hand.dtype).to(hand.device)
        a = chain.lower + (chain.upper - chain.lower) * u[:, :F]
        s = chain.span_lo + (chain.span_hi - chain.span_lo) * u[:, F]
        R, p, _ = hand.tree.forward_body(chain.joint_values(a), chain.pad_body)  # the pad without Jacobians
        local = chain.pad_point + s.unsqueeze(-1) * chain.pad_axis
        h, rho = self.coordinates(hand, p + (R @ local.unsqueeze(-1)).squeeze(-1))
        self.cell, self.pad_cells = cell, pad_cells
        self.h0 = float(h.min()) - pad_cells * cell
        i = ((h.cpu().numpy() - self.h0) / cell).round().astype(np.int64)
        j = (rho.cpu().numpy() / cell).round().astype(np.int64)
        occupied = np.zeros((int(i.max()) + pad_cells + 1, int(j.max()) + pad_cells + 1), dtype=bool)
        occupied[i, j] = True
        #: (Nh, Nrho) metres from each cell to the nearest occupied one.
        self.grid = torch.as_tensor(distance_transform_edt(~occupied) * cell, dtype=hand.dtype, device=hand.device)

    @staticmethod
    def coordinates(hand: HandModel, x_palm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Height (...,) along the palm's approach axis and radius (...,) about it of palm-frame points, m."""
        v = x_palm - hand.palm_point
        h = v @ hand.palm_approach
        return h, torch.linalg.norm(v - h.unsqueeze(-1) * hand.palm_approach, dim=-1)

    def distance(self, h: torch.Tensor, rho: torch.Tensor) -> torch.Tensor:
        """Distance (...,) in the (h, rho) plane from targets to the nearest pad cell, m (inf beyond the grid,
        which reaches ``pad_cells`` cells past the pad positions)."""
        i = ((h - self.h0) / self.cell).round().long()
        j = (rho / self.cell).round().long()
        inside = (i >= 0) & (i < self.grid.shape[0]) & (j < self.grid.shape[1])
        d = self.grid[i.clamp(0, self.grid.shape[0] - 1), j.clamp(max=self.grid.shape[1] - 1)]
        return torch.where(inside, d, torch.full_like(d, math.inf))


@dataclass(frozen=True)
class PadState:
    """A pad contact in the palm frame (batch shape ...).

    Attributes:
        position: (..., 3) metres. normal: (..., 3) outward unit normal. axis: (..., 3) the pad segment's axis.
        J_pos, J_rot: (..., 3, F) linear and angular Jacobians over the finger's DOF (m/rad, rad/rad).
    """

    position: torch.Tensor
    normal: torch.Tensor
    axis: torch.Tensor
    J_pos: torch.Tensor
    J_rot: torch.Tensor


def palm_placements(
    hand: HandModel, points: np.ndarray, normals: np.ndarray, trials: int, generator: torch.Generator
) -> torch.Tensor:
    """Palm body poses T_object_palm (N, trials, 4, 4) on each approach point, rolls stratified over the circle.

    The palm's contact point sits at p + standoff * n and its outward normal along -n.
    """
    dt, dev = hand.dtype, hand.device
    p = torch.as_tensor(points, dtype=dt, device=dev)
    n = torch.as_tensor(normals, dtype=dt, device=dev)
    n = n / torch.linalg.norm(n, dim=-1, keepdim=True)
    a_palm = hand.palm_approach
    # A palm-frame axis perpendicular to the approach axis.
    e = torch.eye(3, dtype=dt, device=dev)[int(torch.argmin(torch.abs(a_palm)))]
    u_palm = e - (e @ a_palm) * a_palm
    u_palm = u_palm / torch.linalg.norm(u_palm)
    B_palm = torch.stack([a_palm, u_palm, torch.linalg.cross(a_palm, u_palm, dim=-1)], dim=-1)  # (3, 3)
    # Object-frame targets: a' = -n, u' = a perpendicular of n rolled by theta about n.
    ref = torch.where(
        (torch.abs(n[:, 0]) < 0.9).unsqueeze(-1),
        torch.tensor([1.0, 0.0, 0.0], dtype=dt, device=dev).expand_as(n),
        torch.tensor([0.0, 1.0, 0.0], dtype=dt, device=dev).expand_as(n),
    )
    b1 = ref - (ref * n).sum(-1, keepdim=True) * n
    b1 = b1 / torch.linalg.norm(b1, dim=-1, keepdim=True)
    b2 = torch.linalg.cross(n, b1, dim=-1)
    jitter = torch.rand(len(points), trials, generator=generator, dtype=dt).to(dev)
    theta = 2 * math.pi * (torch.arange(trials, dtype=dt, device=dev) + jitter) / trials  # (N, K)
    u = torch.cos(theta).unsqueeze(-1) * b1.unsqueeze(1) + torch.sin(theta).unsqueeze(-1) * b2.unsqueeze(1)
    a = (-n).unsqueeze(1).expand_as(u)
    B_obj = torch.stack([a, u, torch.linalg.cross(a, u, dim=-1)], dim=-1)  # (N, K, 3, 3)
    R = B_obj @ B_palm.T
    contact = p + hand.meta.palm.standoff * n
    t = contact.unsqueeze(1) - (R @ hand.palm_point.unsqueeze(-1)).squeeze(-1)
    T = torch.zeros(len(points), trials, 4, 4, dtype=dt, device=dev)
    T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = R, t, 1.0
    return T


@dataclass(frozen=True)
class IKResult:
    """Solutions of a batch of pad-placement problems (all tensors share the batch shape B).

    Attributes:
        dofs: (B, F) finger DOF values, radians.
        pad_offset: (B,) contact offset along the pad axis, metres.
        meeting_offset: (B, 2) metres, the meeting point's offset from the target in the disc
            perpendicular to the direction (basis :func:`disc_basis` of the unrolled direction).
        roll: (B,) palm roll correction about the approach axis, radians.
        position_error: (B,) metres. angle_error: (B,) radians.
        at_limit: (B,) some DOF within 1e-4 rad of a limit.
    """

    dofs: torch.Tensor
    pad_offset: torch.Tensor
    meeting_offset: torch.Tensor
    roll: torch.Tensor
    position_error: torch.Tensor
    angle_error: torch.Tensor
    at_limit: torch.Tensor


def roll_about_approach(chain: FingerChain, phi: torch.Tensor) -> torch.Tensor:
    """Palm-frame transforms G (..., 4, 4) turning the palm by ``phi`` about its approach axis.

    The axis passes through the palm's contact point, which therefore stays put.
    """
    hand = chain.hand
    a, c = hand.palm_approach, hand.palm_point
    K = torch.zeros(3, 3, dtype=a.dtype, device=a.device)
    K[0, 1], K[0, 2], K[1, 0], K[1, 2], K[2, 0], K[2, 1] = -a[2], a[1], a[2], -a[0], -a[1], a[0]
    s, co = torch.sin(phi)[..., None, None], torch.cos(phi)[..., None, None]
    R = torch.eye(3, dtype=a.dtype, device=a.device) + s * K + (1 - co) * (K @ K)
    G = torch.zeros(*phi.shape, 4, 4, dtype=a.dtype, device=a.device)
    G[..., :3, :3] = R
    G[..., :3, 3] = c - (R @ c.unsqueeze(-1)).squeeze(-1)
    G[..., 3, 3] = 1.0
    return G


def disc_basis(direction: torch.Tensor) -> torch.Tensor:
    """Two unit vectors (B, 3, 2) spanning the plane perpendicular to ``direction`` (B, 3)."""
    ref = torch.zeros_like(direction)
    ref[:, 0] = 1.0
    ref = torch.where((direction[:, :1].abs() > 0.9), torch.roll(ref, 1, dims=-1), ref)
    e1 = torch.nn.functional.normalize(torch.linalg.cross(direction, ref, dim=-1), dim=-1)
    return torch.stack([e1, torch.linalg.cross(direction, e1, dim=-1)], dim=-1)


def solve_pad_ik(
    chain: FingerChain,
    target_palm: torch.Tensor,
    direction_palm: torch.Tensor,
    a0: torch.Tensor,
    params: ReachParams,
    refine_roll: bool = True,
    s0: torch.Tensor | None = None,
    m0: torch.Tensor | None = None,
    errors: bool = True,
) -> IKResult:
    """Task-priority damped least squares: pad on ``target_palm``, facing ``direction_palm`` (B, 3), from ``a0`` (B, F).

    The variables are the finger's DOF, the contact's offset along the pad (when the pad
    is a segment), the meeting point's offset in the disc of radius
    ``params.meeting_radius`` perpendicular to the direction (when positive), and with
    ``refine_roll`` the palm's roll about its approach axis through its contact point
    (turning the palm by phi is turning the target by -phi in the palm frame). The
    returned roll composes as ``T_object_palm @ roll_about_approach(chain, roll)``. ``s0`` (B,)
    and ``m0`` (B, 2) start the pad and meeting offsets (default 0). With ``errors`` False (and no
    ``refine_roll``, which compares errors) the final pose is not evaluated: position and angle errors
    are NaN and ``at_limit`` False, for callers that keep only the variables (the planner's tracker).
    """
    # F from the chain, not from a0's shape: a traced caller (stages.tracing) would otherwise record it as a size.
    B, F = a0.shape[0], len(chain.dofs)
    dt, dev = a0.dtype, a0.device
    slide = chain.span_hi > chain.span_lo
    disc = params.meeting_radius > 0
    lam2 = params.damping**2
    eye3 = torch.eye(3, dtype=dt, device=dev)
    lo, hi = chain.lower, chain.upper
    axis, c = chain.hand.palm_approach, chain.hand.palm_point
    basis = disc_basis(direction_palm)  # (B, 3, 2): meeting offsets, palm frame
    angle_tol = math.radians(params.angle_tolerance_deg)

    a = a0.clone()
    s = torch.zeros(B, dtype=dt, device=dev) if s0 is None else s0.clone()  # pad offset
    m = torch.zeros(B, 2, dtype=dt, device=dev) if m0 is None else m0.clone()  # meeting offset in the disc
    phi = torch.zeros(B, dtype=dt, device=dev)

    def placed(m: torch.Tensor, phi: torch.Tensor, rolled: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Meeting point, direction and disc basis in the rolled palm frame."""
        meet = target_palm + (basis @ m.unsqueeze(-1)).squeeze(-1)
        if not rolled:
            return meet, direction_palm, basis
        G_inv = roll_about_approach(chain, -phi)  # the inverse of turning by phi about the same axis
        Rg = G_inv[:, :3, :3]
        meet = (Rg @ meet.unsqueeze(-1)).squeeze(-1) + G_inv[:, :3, 3]
        return meet, (Rg @ direction_palm.unsqueeze(-1)).squeeze(-1), Rg @ basis

    def evaluate(rolled: bool) -> IKResult:
        tgt, dirn, _ = placed(m, phi, rolled)
        state = chain.pad(a, s)
        cos = (state.normal * dirn).sum(-1).clamp(-1.0, 1.0)
        at_limit = ((a - lo) < 1e-4).any(-1) | ((hi - a) < 1e-4).any(-1)
        return IKResult(a, s, m, phi, torch.linalg.norm(tgt - state.position, dim=-1), torch.arccos(cos), at_limit)

    first: IKResult | None = None
    for it in range(params.iterations + (params.roll_iterations if refine_roll else 0)):
        if refine_roll and it == params.iterations:
            first = evaluate(False)
        # Phase 1 at the sampled roll; phase 2 refines the roll from there (a cold start
        # with a free roll drifts into fewer basins).
        roll_now = refine_roll and it >= params.iterations
        tgt, dirn, basis_now = placed(m, phi, roll_now)
        state = chain.pad(a, s)
        # Columns: finger DOF, pad offset, meeting offsets, roll; J_pos is d(pad - meeting).
        cols_pos, cols_rot = [state.J_pos], [state.J_rot]
        zero = torch.zeros(B, 3, 1, dtype=dt, device=dev)
        if slide:
            cols_pos.append(OFFSET_SCALE * state.axis.unsqueeze(-1))
            cols_rot.append(zero)
        if disc:
            cols_pos.append(-OFFSET_SCALE * basis_now)
            cols_rot.append(zero.expand(-1, -1, 2))
        if roll_now:
            # Rolling the palm by +phi moves the target by -phi about the axis: as if the pad moved by +phi.
            cols_pos.append(torch.linalg.cross(axis.expand_as(tgt), tgt - c, dim=-1).unsqueeze(-1))
            cols_rot.append(axis.expand_as(tgt).unsqueeze(-1))
        J_pos, J_rot = torch.cat(cols_pos, -1), torch.cat(cols_rot, -1)
        n_var = F + int(slide) + 2 * int(disc) + int(roll_now)  # J_pos's columns, counted without reading its shape
        e_pos = tgt - state.position
        e_rot = torch.linalg.cross(state.normal, dirn, dim=-1)
        # Rotations about the pad normal do not change it: drop that component.
        J_rot = J_rot - state.normal.unsqueeze(-1) * (state.normal.unsqueeze(-2) @ J_rot)
        # Primary task: pad position, damped pseudo-inverse.
        P = J_pos.transpose(-1, -2) @ torch.linalg.inv(J_pos @ J_pos.transpose(-1, -2) + lam2 * eye3)
        step = (P @ e_pos.unsqueeze(-1)).squeeze(-1)
        # Secondary task in the position task's null space N = I - P J_pos: turn the pad normal toward t
        # (skipped when three or fewer variables leave no null space). N is never formed: J_rot N =
        # J_rot - (J_rot P) J_pos and N v = v - P (J_pos v) cost 3 x 3 products instead of n x n ones.
        if params.orientation_weight > 0 and n_var > 3:
            JrN = J_rot - (J_rot @ P) @ J_pos
            rest = e_rot - (J_rot @ step.unsqueeze(-1)).squeeze(-1)
            inner = JrN @ JrN.transpose(-1, -2) + (lam2 / params.orientation_weight**2) * eye3
            step2 = JrN.transpose(-1, -2) @ torch.linalg.solve(inner, rest.unsqueeze(-1))
            step = step + (step2 - P @ (J_pos @ step2)).squeeze(-1)
        step = step.clamp(-params.max_step, params.max_step)
        a = torch.maximum(torch.minimum(a + step[:, :F], hi), lo)
        k = F
        if slide:
            s = (s + OFFSET_SCALE * step[:, k]).clamp(chain.span_lo, chain.span_hi)
            k += 1
        if disc:
            m = m + OFFSET_SCALE * step[:, k : k + 2]
            m = m * params.meeting_radius / torch.linalg.norm(m, dim=-1, keepdim=True).clamp_min(params.meeting_radius)
            k += 2
        if roll_now:
            phi = torch.remainder(phi + step[:, k] + math.pi, 2 * math.pi) - math.pi
    if not errors and not refine_roll:
        nan = torch.full((B,), math.nan, dtype=dt, device=dev)
        return IKResult(a, s, m, phi, nan, nan, torch.zeros(B, dtype=torch.bool, device=dev))
    last = evaluate(refine_roll)
    if first is None:
        return last

    # Keep, per trial, the better of the fixed-roll and the refined-roll solution.
    def rank(r: IKResult) -> torch.Tensor:
        pos_ok = r.position_error <= params.position_tolerance
        return 2.0 * (pos_ok & (r.angle_error <= angle_tol)) + pos_ok - r.position_error

    take = rank(last) >= rank(first)
    picked = {}
    for field in dataclasses.fields(IKResult):
        x, y = getattr(last, field.name), getattr(first, field.name)
        picked[field.name] = torch.where(take.reshape(-1, *([1] * (x.dim() - 1))), x, y)
    return IKResult(**picked)


def _first_phase(
    chain: FingerChain, target: torch.Tensor, direction: torch.Tensor, a0: torch.Tensor, params: ReachParams
) -> IKResult:
    """The fixed-roll iterations, stopping early the trials still far from the point after ``prune_after``.

    The solver's state is its variables, so continuing a trial from its result equals not stopping.
    """
    if not 0 < params.prune_after < params.iterations:
        return solve_pad_ik(chain, target, direction, a0, params, refine_roll=False)
    res = solve_pad_ik(chain, target, direction, a0, dataclasses.replace(params, iterations=params.prune_after),
                       refine_roll=False)
    go_on = res.position_error <= params.prune_distance
    if not bool(go_on.any()):
        return res
    rest = solve_pad_ik(
        chain, target[go_on], direction[go_on], res.dofs[go_on],
        dataclasses.replace(params, iterations=params.iterations - params.prune_after), refine_roll=False,
        s0=res.pad_offset[go_on], m0=res.meeting_offset[go_on],
    )
    return IKResult(**{f.name: _scatter(getattr(res, f.name), go_on, getattr(rest, f.name))
                       for f in dataclasses.fields(IKResult)})


def penetration_depth(chain: FingerChain, a: torch.Tensor, T_object_palm: torch.Tensor, sdf: SDFGrid) -> torch.Tensor:
    """Deepest penetration (B,) of the palm's and the functional finger's collision spheres, metres (<= 0: free)."""
    hand = chain.hand
    centers = hand.spheres(chain.joint_values(a), T_world_palm=T_object_palm)[..., chain.sphere_mask, :]
    d, _ = sdf(centers)
    return (hand.sphere_radius[chain.sphere_mask] - d).amax(dim=-1)


def on_functional_part(points: torch.Tensor, samples: ApproachSamples, sdf: SDFGrid, tolerance: float) -> torch.Tensor:
    """Whether points (B, 3) lie on the functional part (B,): on the surface within ``tolerance`` (metres)
    and nearest to a surface sample of the part."""
    x = points.detach().cpu().numpy()
    _, idx = cKDTree(samples.surface_points).query(x)
    d, _ = sdf(points)
    return (d.abs() <= tolerance) & torch.as_tensor(samples.surface_functional[idx], device=points.device)


def interpolate_to_vertices(vertices: np.ndarray, points: np.ndarray, values: np.ndarray, k: int) -> np.ndarray:
    """Inverse-square-distance average (V,) of ``values`` (N,) at the ``k`` approach points nearest each vertex."""
    k = min(k, len(points))
    dist, idx = cKDTree(points).query(vertices, k=k)
    if k == 1:
        dist, idx = dist[:, None], idx[:, None]
    w = 1.0 / np.maximum(dist, 1e-6) ** 2
    return (w * values[idx]).sum(1) / w.sum(1)


@torch.inference_mode()  # no gradients are taken: skip autograd's per-operation bookkeeping
def run(
    params: ReachParams,
    samples: ApproachSamples,
    obj: ObjectModel,
    hand: HandModel,
    finger: str,
    seed: int,
    progress: Callable[[float, str], None] | None = None,
) -> ReachMap:
    """Functional reachability and score of every approach point.

    Args:
        params: stage parameters.
        samples: approach points and the object's SDF grid (sample stage).
        obj: the object (functional point and direction).
        hand: the hand (its device and dtype are used for all tensors).
        finger: the functional finger (see :func:`resolve_functional_finger`).
        seed: random seed of rolls and IK starts.
        progress: optional callback (fraction done, what).

    Raises:
        StageInputError: no approach point is reachable (the functional point is out of the finger's reach).
    """
    if samples.object_hash != obj.content_hash():
        raise StageInputError(f"approach samples are of another object ({samples.object_name!r}): rerun sample")
    report = progress or (lambda fraction, what: None)
    dt, dev = hand.dtype, hand.device
    gen = torch.Generator().manual_seed(int(seed))
    chain = FingerChain(hand, finger)
    sdf = SDFGrid(samples.sdf_values, samples.sdf_origin, samples.sdf_spacing, device=dev, dtype=dt)
    N, K, F = len(samples.points), params.trials, len(chain.dofs)
    T = palm_placements(hand, samples.points, samples.normals, K, gen).reshape(N * K, 4, 4)
    R, p = T[:, :3, :3], T[:, :3, 3]
    f = torch.as_tensor(obj.functional_point, dtype=dt, device=dev)
    t = torch.as_tensor(obj.function_direction, dtype=dt, device=dev)
    target = (R.transpose(-1, -2) @ (f - p).unsqueeze(-1)).squeeze(-1)
    direction = t @ R  # R^T t for every placement, (N * K, 3)
    a0 = chain.lower + (chain.upper - chain.lower) * torch.rand(N * K, F, generator=gen, dtype=dt).to(dev)
    # Points beyond the finger's reach at any roll skip the IK (their trials stay at the start and count
    # as no IK): the reachable points and their scores are those of solving every trial.
    if N * K >= ENVELOPE_MIN_TRIALS:
        margin = params.position_tolerance + params.meeting_radius + ENVELOPE_SLACK
        beyond = ReachEnvelope(chain).distance(*ReachEnvelope.coordinates(hand, target)) > margin
    else:
        beyond = torch.zeros(N * K, dtype=torch.bool, device=dev)

    outcome = torch.empty(N * K, dtype=torch.long, device=dev)
    score = torch.zeros(N * K, dtype=dt, device=dev)
    dofs = torch.empty(N * K, F, dtype=dt, device=dev)
    pos_err = torch.empty(N * K, dtype=dt, device=dev)
    ang_err = torch.empty(N * K, dtype=dt, device=dev)
    depth = torch.empty(N * K, dtype=dt, device=dev)
    offset = torch.empty(N * K, dtype=dt, device=dev)
    meeting = torch.empty(N * K, 3, dtype=dt, device=dev)
    angle_tol = math.radians(params.angle_tolerance_deg)
    for start in range(0, N * K, params.batch_size):
        sl = slice(start, min(start + params.batch_size, N * K))
        report(start / (N * K), "IK")
        out = beyond[sl]
        res = _first_phase(chain, target[sl][~out], direction[sl][~out], a0[sl][~out], params)
        if bool(out.any()):  # trials beyond reach keep their start
            start = solve_pad_ik(chain, target[sl][out], direction[sl][out], a0[sl][out],
                                 dataclasses.replace(params, iterations=0), refine_roll=False)
            res = IKResult(**{f.name: torch.empty((len(out), *getattr(res, f.name).shape[1:]),
                                                  dtype=getattr(res, f.name).dtype, device=dev)
                              .index_put_((out,), getattr(start, f.name)).index_put_((~out,), getattr(res, f.name))
                              for f in dataclasses.fields(IKResult)})
        # The roll phase only for trials already near the point: it refines, it does not search.
        near = (res.position_error <= ROLL_PHASE_RADIUS * params.position_tolerance) & ~out
        if params.roll_iterations and bool(near.any()):
            fine = solve_pad_ik(
                chain, target[sl][near], direction[sl][near], res.dofs[near],
                dataclasses.replace(params, iterations=0), refine_roll=True,
                s0=res.pad_offset[near], m0=res.meeting_offset[near],
            )
            res = IKResult(**{
                f.name: _scatter(getattr(res, f.name), near, getattr(fine, f.name))
                for f in dataclasses.fields(IKResult)
            })
        # The meeting point in the object frame (rolling the palm does not move it there).
        meet_palm = target[sl] + (disc_basis(direction[sl]) @ res.meeting_offset.unsqueeze(-1)).squeeze(-1)
        meeting[sl] = (T[sl, :3, :3] @ meet_palm.unsqueeze(-1)).squeeze(-1) + T[sl, :3, 3]
        G = roll_about_approach(chain, res.roll)
        T[sl] = T[sl] @ G
        direction[sl] = (G[:, :3, :3].transpose(-1, -2) @ direction[sl].unsqueeze(-1)).squeeze(-1)
        pos_ok = res.position_error <= params.position_tolerance
        ang_ok = res.angle_error <= angle_tol
        on_part = pos_ok & ang_ok
        if params.meeting_radius > 0 and bool(on_part.any()):
            on_part[on_part.clone()] = on_functional_part(meeting[sl][on_part], samples, sdf, params.position_tolerance)
        # Collision checks only where the pad already meets the part (the expensive part of a trial).
        pen = torch.full_like(res.position_error, float("nan"))
        cand = on_part
        if bool(cand.any()):
            pen[cand] = penetration_depth(chain, res.dofs[cand], T[sl][cand], sdf)
        free = pen <= params.penetration_tolerance
        code = torch.where(res.at_limit, JOINT_LIMITS, NO_IK)
        code = torch.where(pos_ok, ORIENTATION, code)
        code = torch.where(pos_ok & ang_ok, OFF_PART, code)
        code = torch.where(cand, PENETRATION, code)
        code = torch.where(cand & free, REACHABLE, code)
        outcome[sl], dofs[sl], depth[sl], offset[sl] = code, res.dofs, pen, res.pad_offset
        pos_err[sl], ang_err[sl] = res.position_error, res.angle_error
        ok = code == REACHABLE
        if bool(ok.any()):
            J_pos = chain.pad(res.dofs[ok], res.pad_offset[ok]).J_pos
            score[sl][ok] = directional_manipulability(J_pos, direction[sl][ok], res.dofs[ok], chain.lower, chain.upper)
    report(0.95, "scores")

    outcome, score = outcome.reshape(N, K), score.reshape(N, K)
    # Best trial per point: highest outcome, then highest score, then smallest position error.
    rank = outcome.to(dt) * 1e6 + score * 1e3 - pos_err.reshape(N, K)
    best = torch.argmax(rank, dim=1)
    rows = torch.arange(N, device=dev)
    flat = rows * K + best
    point_outcome = outcome[rows, best]
    reachable = point_outcome == REACHABLE
    if not bool(reachable.any()):
        counts = torch.bincount(outcome.flatten(), minlength=len(REACH_OUTCOMES)).tolist()
        why = ", ".join(f"{n} {c}" for n, c in zip(REACH_OUTCOMES[:-1], counts[:-1], strict=True) if c)
        raise StageInputError(
            f"finger {finger!r} of {hand.name!r} reaches the functional point of {obj.name!r} from no palm "
            f"placement: reachable fraction 0 of {N} points x {K} trials ({why}); check the functional point "
            "and finger (python -m pipeline.reach_certificate tells whether any configuration can serve a point, "
            "and so whether raising reach.trials can help)"
        )
    point_score = torch.where(reachable, score[rows, best], torch.zeros_like(score[rows, best])).cpu().numpy()
    p99 = float(np.quantile(point_score[reachable.cpu().numpy()], 0.99))
    normalised = np.clip(point_score / max(p99, 1e-12), 0.0, 1.0)
    vertex = interpolate_to_vertices(np.asarray(obj.mesh.vertices), samples.points, normalised, params.neighbours)
    best_dofs = dofs[flat]
    counts = torch.stack([(outcome == c).sum(1) for c in range(len(REACH_OUTCOMES))], dim=1)
    report(1.0, "done")
    return ReachMap(
        reachable=reachable.cpu().numpy(),
        outcome=point_outcome.to(torch.int8).cpu().numpy(),
        outcome_counts=counts.to(torch.int32).cpu().numpy(),
        score=point_score,
        score_normalised=normalised,
        vertex_score=vertex,
        T_object_palm=T[flat].cpu().numpy(),
        finger_dofs=best_dofs.cpu().numpy(),
        finger_joints=(chain.offset + best_dofs @ chain.coupling.T).cpu().numpy(),
        position_error=pos_err[flat].cpu().numpy(),
        angle_error=ang_err[flat].cpu().numpy(),
        penetration=depth[flat].cpu().numpy(),
        pad_offset=offset[flat].cpu().numpy(),
        meeting_point=meeting[flat].cpu().numpy(),
        finger=finger,
        dof_names=chain.dof_names,
        joint_names=chain.joint_names,
        trials=K,
        p99=p99,
        reachable_fraction=float(reachable.float().mean()),
        object_name=obj.name,
        hand_name=hand.name,
    )

