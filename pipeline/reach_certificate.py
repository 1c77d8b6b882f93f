"""``python -m pipeline.reach_certificate``: which approach points the functional finger can or cannot serve.

An independent check of the reach stage (``stages/reach.py``) for every shipped object x hand (or
those given): per pair, how many of the sample stage's approach points no finger configuration can
serve (a proof), how many a configuration provably serves (a witness), how many stay undecided,
and what the stage's best trial ended as at the served ones. It tells whether a thin heatmap is
the hand's geometry or the solver, and whether more ``reach.trials`` can help::

    python -m pipeline.reach_certificate --objects drill --hands shadow
    python -m pipeline.reach_certificate --every 5 --out outputs/reach_certificate   # a subsample of points

It writes ``reach_certificate.md`` and ``.csv`` into ``--out`` and nothing into the store (sample
and reach run through its cache). Any further arguments are config overrides for every pair.

How it decides.

For a palm placed on an approach point (its contact point at p + standoff n, its approach axis
along -n, its roll about that axis free), the functional pad at finger configuration a and pad
offset s sits at height h, radius rho and azimuth theta about the axis, and its normal m at
elevation and azimuth psi; the target x (the functional point moved by a meeting offset o in the
disc perpendicular to t) and the direction t have their own. Rolling the palm turns the target and
t together, so for one (a, s, o) the position error and the pad-to-t angle are functions of one
variable, the azimuth difference delta = theta_pad - theta_x:

    |pad - x|^2 = (h_p - h_x)^2 + rho_p^2 + rho_x^2 - 2 rho_p rho_x cos(delta)
    cos(m, t)   = m_a t_a + |m_perp| |t_perp| cos(delta + d0),  d0 = (psi_m - theta_p) - (psi_t - theta_x)

The position tolerance allows |delta| up to some delta_max, and the best angle over that range is
closed form: the roll is solved exactly.

The rest of the search space, a box over the finger's DOF (their limits), the pad offset and the
meeting offset, is searched by branch and bound. Within a box of half-widths w around its centre c,
the pad moves no farther from its position at c than sum_d w_d sum_i |C_id| r_i + w_s + |w_o|, and
its normal turns by at most sum_d w_d sum_i |C_id| (C the coupling from DOF to the chain's hinges).
Hinge i moves the pad at most at the pad's distance from its anchor; r_i bounds that distance over
the box: its value at c plus how far the hinges after i and the pad offset can change it, and at
most L_i, the chain's anchor-to-anchor lengths summed to the pad (each fixed in one rigid frame, so
the same in every configuration; the triangle inequality). So:

* a box whose centre misses the tolerances widened by those radii holds no configuration that
  meets them: it is dropped (a proof);
* a box whose centre meets the tolerances themselves is a witness: a configuration, pad offset,
  meeting point (inside the disc) and roll that serve the point;
* any other box is split in two along the dimension that contributes most to its radii.

A point is **impossible** when no box is left, **possible** when a witness is found, and
**undecided** when the round or box budget runs out first. Collisions and the off-part test are
ignored, so "possible" is only necessary for the stage's "reachable"; "impossible" is a proof that
no configuration, roll, pad offset or meeting point meets the position and angle tolerances.

Nothing here calls the stage's IK: it is forward kinematics at box centres plus the closed form above.
"""

from __future__ import annotations

import csv
import math
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pipeline.cli_args import OneLineParser, output_folder, positive
from pipeline.config import PROJECT_ROOT, compose
from pipeline.consistency import HANDS, check_overrides_once, chosen_objects
from stages.artifacts import REACH_OUTCOMES, ApproachSamples, ReachMap
from stages.errors import UserInputError
from stages.hand_model import HandModel
from stages.object_geometry import SDFGrid
from stages.object_model import load_object
from stages.reach import (
    FingerChain,
    ReachEnvelope,
    ReachParams,
    disc_basis,
    on_functional_part,
    penetration_depth,
    resolve_functional_finger,
)

#: Boxes per DOF range at the start (the pad and meeting offsets start as one box each).
START_SPLITS = 4


@dataclass(frozen=True)
class ReachCertificate:
    """Per approach point: proven out of reach, served by a witness, or undecided.

    Attributes:
        impossible: (N,) bool; True proves no configuration, roll, pad offset or meeting point meets the
            position and angle tolerances from this palm placement (collisions ignored).
        possible: (N,) bool; True: a witness meets them (collisions and the off-part test ignored).
        dofs: (N, F) the witness's finger DOF (NaN where none). pad_offset: (N,) metres along the pad axis.
        meeting_offset: (N, 3) metres, object frame, the witness's meeting point minus the functional point.
        roll: (N,) radians about the approach axis, the witness's palm roll (:func:`palm_rotation`).
        rounds: branch-and-bound rounds run.
    """

    impossible: np.ndarray
    possible: np.ndarray
    dofs: np.ndarray
    pad_offset: np.ndarray
    meeting_offset: np.ndarray
    roll: np.ndarray
    rounds: int

    @property
    def undecided(self) -> np.ndarray:
        """(N,) bool: neither proven impossible nor served (the budget ran out)."""
        return ~(self.impossible | self.possible)


@dataclass(frozen=True)
class _RollGeometry:
    """Roll-invariant coordinates of (box centre, approach point) pairs, each (B,): the pad's height above the
    meeting point's along the approach axis, the radii of both about it, the azimuth offset d0, and the
    elevations of the pad normal (m) and of t along the axis and perpendicular to it."""

    dh: torch.Tensor
    rho_p: torch.Tensor
    rho_x: torch.Tensor
    d0: torch.Tensor
    m_a: torch.Tensor
    m_perp: torch.Tensor
    t_a: torch.Tensor
    t_perp: torch.Tensor

    def meets(self, tol_p: torch.Tensor, tol_a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B,) bool: some roll puts the pad within ``tol_p`` metres of the meeting point and within ``tol_a``
        radians of t; and the largest azimuth difference delta_max (B,) the position allows, radians."""
        num = self.dh**2 + self.rho_p**2 + self.rho_x**2 - tol_p**2
        den = 2.0 * self.rho_p * self.rho_x
        # cos(delta_max): at most 1 where the position can be met; any delta where num <= -den.
        cos_max = torch.where(den > 1e-12, num / den.clamp_min(1e-12), torch.where(num <= 0, -1.0, 2.0))
        delta_max = torch.arccos(cos_max.clamp(-1.0, 1.0))
        left = (self.d0.abs() - delta_max).clamp_min(0.0)  # the normal's azimuth still off t's at the best roll
        cos_angle = self.m_a * self.t_a + self.m_perp * self.t_perp * torch.cos(left)
        return (cos_max <= 1.0) & (cos_angle >= torch.cos(tol_a.clamp(max=math.pi))), delta_max


def _azimuth_basis(axis: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Two unit vectors (..., 3) completing ``axis`` (..., 3) to a right-handed frame (the stage's disc basis)."""
    basis = disc_basis(axis.reshape(-1, 3))
    return basis[..., 0].reshape(axis.shape), basis[..., 1].reshape(axis.shape)


def palm_rotation(hand_approach: torch.Tensor, normal: torch.Tensor, roll: torch.Tensor) -> torch.Tensor:
    """Object-from-palm rotations (N, 3, 3): the palm's approach axis (3,) onto -``normal`` (N, 3), the palm's
    azimuth basis onto the object's (both :func:`_azimuth_basis`), then ``roll`` (N,) radians about the axis."""
    u1, u2 = _azimuth_basis(hand_approach)
    a_obj = -normal / torch.linalg.norm(normal, dim=-1, keepdim=True)
    b1, b2 = _azimuth_basis(a_obj)
    c, s = torch.cos(roll).unsqueeze(-1), torch.sin(roll).unsqueeze(-1)
    r1, r2 = c * b1 + s * b2, c * b2 - s * b1  # where u1 and u2 go
    return r1.unsqueeze(-1) * u1 + r2.unsqueeze(-1) * u2 + a_obj.unsqueeze(-1) * hand_approach


@dataclass(frozen=True)
class ChainRates:
    """Bounds on how fast the pad moves (m/rad) and its normal turns (rad/rad) per finger DOF.

    Attributes:
        length: (C,) per chain hinge, the most the pad can be from its anchor: the anchor-to-anchor lengths
            to the pad summed (each fixed in one rigid frame, the same in every configuration).
        after: (C, C) bool, hinge k lies between hinge i and the pad ([i, k]).
        coupling: (C, F) |DOF-to-hinge coupling|.
        position: (F,) the pad's rate bound over every configuration. turn: (F,) the normal's.
    """

    length: torch.Tensor
    after: torch.Tensor
    coupling: torch.Tensor
    position: torch.Tensor
    turn: torch.Tensor

    def local(self, pad_to_anchor: torch.Tensor, half_dofs: torch.Tensor, half_pad: torch.Tensor) -> torch.Tensor:
        """(B, F) the pad's rate bound within boxes: ``pad_to_anchor`` (B, C) metres from each hinge's anchor to
        the pad at the box centre, ``half_dofs`` (B, F) and ``half_pad`` (B,) the box's half-widths.

        Hinge i turns the pad at most at its distance from the anchor, which only the hinges after it and the
        pad offset change, each by at most its half-range times its length to the pad."""
        half_hinges = half_dofs @ self.coupling.T  # (B, C)
        spread = (half_hinges * self.length) @ self.after.to(self.length.dtype).T  # (B, C)
        reach = torch.minimum(pad_to_anchor + spread + half_pad.unsqueeze(-1), self.length)
        return reach @ self.coupling


def witness_poses(hand: HandModel, cert: ReachCertificate, points: np.ndarray, normals: np.ndarray) -> torch.Tensor:
    """Palm poses (W, 4, 4), object frame, of the witnesses (``cert.possible``) at approach points (N, 3) with
    outward normals (N, 3): the palm's contact point at p + standoff n, its approach axis along -n, the
    witness's roll."""
    ok = np.nonzero(cert.possible)[0]
    n = torch.as_tensor(normals[ok], dtype=hand.dtype)
    n = n / torch.linalg.norm(n, dim=-1, keepdim=True)
    R = palm_rotation(hand.palm_approach, n, torch.as_tensor(cert.roll[ok], dtype=hand.dtype))
    T = torch.eye(4, dtype=hand.dtype).repeat(len(ok), 1, 1)
    T[:, :3, :3] = R
    T[:, :3, 3] = torch.as_tensor(points[ok], dtype=hand.dtype) + hand.meta.palm.standoff * n - R @ hand.palm_point
    return T


def witness_solutions(chain: FingerChain, cert: ReachCertificate, samples: ApproachSamples, rows: np.ndarray,
                      functional_point: np.ndarray, params: ReachParams) -> np.ndarray:
    """(N,) bool per certified point (``rows`` of ``samples``): its witness is a solution by the reach
    stage's own tests, its palm and finger within the penetration tolerance and its meeting point on the
    functional part."""
    hand = chain.hand
    ok = np.nonzero(cert.possible)[0]
    out = np.zeros(len(rows), dtype=bool)
    if len(ok) == 0:
        return out
    T = witness_poses(hand, cert, samples.points[rows], samples.normals[rows])
    sdf = SDFGrid(samples.sdf_values, samples.sdf_origin, samples.sdf_spacing, dtype=hand.dtype)
    dofs = torch.as_tensor(cert.dofs[ok], dtype=hand.dtype)
    free = penetration_depth(chain, dofs, T, sdf) <= params.penetration_tolerance
    meet = torch.as_tensor(functional_point + cert.meeting_offset[ok], dtype=hand.dtype)
    free &= on_functional_part(meet, samples, sdf, params.position_tolerance)
    out[ok] = free.cpu().numpy()
    return out


def chain_rates(chain: FingerChain) -> ChainRates:
    """The :class:`ChainRates` of the functional finger's chain."""
    hand = chain.hand
    tree = hand.tree
    if not all(tree.is_hinge[j] for j in chain.joints):
        raise ValueError(f"finger {chain.finger!r}: the certificate handles hinge chains only")
    order = [j for b in tree.ancestors(chain.pad_body) for j in tree.body_joints[b] if j in chain.joints]
    R, p, axes = tree.forward_body(chain.joint_values(0.5 * (chain.lower + chain.upper)), chain.pad_body)
    anchors = [axes[j][1] for j in order]
    ends = [p + R @ (chain.pad_point + s * chain.pad_axis) for s in (chain.span_lo, chain.span_hi)]
    to_pad = max(float(torch.linalg.norm(e - anchors[-1])) for e in ends)
    reach_of = {order[-1]: to_pad}
    for k in range(len(order) - 2, -1, -1):
        reach_of[order[k]] = reach_of[order[k + 1]] + float(torch.linalg.norm(anchors[k + 1] - anchors[k]))
    length = torch.tensor([reach_of[j] for j in chain.joints], dtype=hand.dtype)
    rank = {j: order.index(j) for j in chain.joints}
    after = torch.tensor([[rank[k] > rank[i] for k in chain.joints] for i in chain.joints])
    C = chain.coupling.abs()  # (C, F)
    return ChainRates(length, after, C, (C * length.unsqueeze(-1)).sum(0), C.sum(0))


def certify_reach(
    chain: FingerChain,
    params: ReachParams,
    points: np.ndarray,
    normals: np.ndarray,
    target: np.ndarray,
    direction: np.ndarray,
    max_rounds: int = 60,
    max_boxes: int = 400_000,
    chunk: int = 25,
) -> ReachCertificate:
    """Which approach points (N, 3) with outward normals (N, 3) the finger can or cannot serve.

    Args:
        chain: the functional finger.
        params: the reach stage's tolerances (position, angle, meeting radius).
        points, normals: approach points and outward normals, metres, object frame.
        target, direction: the functional point (3,) and the function direction t (3,), object frame.
        max_rounds: most splitting rounds. max_boxes: most live boxes of one chunk of points (beyond it, the
            points with the most boxes are given up as undecided). chunk: approach points searched together.
    """
    hand = chain.hand
    dt = hand.dtype
    F = len(chain.dofs)
    tol_p = params.position_tolerance
    tol_a = math.radians(params.angle_tolerance_deg)
    radius = params.meeting_radius
    rates = chain_rates(chain)

    # Search dimensions: F DOF, the pad offset, the two meeting offsets (disc basis of t).
    lo = torch.cat([chain.lower.to(dt), torch.tensor([chain.span_lo, -radius, -radius], dtype=dt)])
    hi = torch.cat([chain.upper.to(dt), torch.tensor([chain.span_hi, radius, radius], dtype=dt)])
    ones = torch.ones(3, dtype=dt)
    weight_a = torch.cat([rates.turn, torch.zeros(3, dtype=dt)])  # radians per unit of each dimension

    a_palm = hand.palm_approach
    u1, u2 = _azimuth_basis(a_palm)
    t = torch.as_tensor(direction, dtype=dt)
    t = t / torch.linalg.norm(t)
    e = disc_basis(t.unsqueeze(0))[0]  # (3, 2) the meeting disc's axes
    centre = torch.as_tensor(target, dtype=dt)

    n_all = torch.as_tensor(normals, dtype=dt)
    n_all = n_all / torch.linalg.norm(n_all, dim=-1, keepdim=True)
    contact_all = torch.as_tensor(points, dtype=dt) + hand.meta.palm.standoff * n_all

    N = len(points)
    impossible = np.zeros(N, dtype=bool)
    possible = np.zeros(N, dtype=bool)
    w_dofs = np.full((N, F), np.nan)
    w_pad = np.full(N, np.nan)
    w_meet = np.full((N, 3), np.nan)
    w_roll = np.full(N, np.nan)

    # The starting boxes: START_SPLITS per DOF range.
    edges = [torch.linspace(float(lo[d]), float(hi[d]), START_SPLITS + 1, dtype=dt) for d in range(F)]
    corner = torch.meshgrid(*[torch.arange(START_SPLITS)] * F, indexing="ij")
    idx = torch.stack([c.reshape(-1) for c in corner], -1)  # (S, F)
    start_lo = torch.stack([edges[d][idx[:, d]] for d in range(F)], -1)
    start_hi = torch.stack([edges[d][idx[:, d] + 1] for d in range(F)], -1)
    start_lo = torch.cat([start_lo, lo[F:].expand(len(idx), 3)], -1)
    start_hi = torch.cat([start_hi, hi[F:].expand(len(idx), 3)], -1)

    rounds_run = 0
    for first in range(0, N, chunk):
        rows = torch.arange(first, min(first + chunk, N))
        owner = rows.repeat_interleave(len(idx))  # (B,) approach point of each box
        box_lo = start_lo.repeat(len(rows), 1)
        box_hi = start_hi.repeat(len(rows), 1)
        open_point = torch.zeros(N, dtype=torch.bool)
        open_point[rows] = True
        for rnd in range(max_rounds + 1):
            rounds_run = max(rounds_run, rnd)
            if len(owner) == 0:
                break
            mid = 0.5 * (box_lo + box_hi)
            half = 0.5 * (box_hi - box_lo)
            a, s, o = mid[:, :F], mid[:, F], mid[:, F + 1 :]
            # Meeting offsets: boxes wholly outside the disc hold none.
            nearest = (o.abs() - half[:, F + 1 :]).clamp_min(0.0)
            inside_disc = (nearest**2).sum(-1) <= radius**2 + 1e-18
            R, p, axes = hand.tree.forward_body(chain.joint_values(a), chain.pad_body)
            pos = p + (R @ (chain.pad_point + s.unsqueeze(-1) * chain.pad_axis).unsqueeze(-1)).squeeze(-1)
            anchors = torch.stack([axes[j][1] for j in chain.joints], dim=-2)  # (B, C, 3)
            rate = rates.local(torch.linalg.norm(pos.unsqueeze(-2) - anchors, dim=-1), half[:, :F], half[:, F])
            weight_p = torch.cat([rate, ones.expand(len(rate), 3)], -1)  # (B, F + 3) metres per unit
            r_p = (half[:, :F] * rate).sum(-1) + half[:, F] + torch.linalg.norm(half[:, F + 1 :], dim=-1)
            r_a = (half[:, :F] * weight_a[:F]).sum(-1)
            m = (R @ chain.pad_normal).reshape(-1, 3)
            h_p, rho_p = ReachEnvelope.coordinates(hand, pos)
            v = pos - hand.palm_point
            theta_p = torch.atan2(v @ u2, v @ u1)
            m_a = m @ a_palm
            m_perp = torch.sqrt((1.0 - m_a**2).clamp_min(0.0))
            psi_m = torch.atan2(m @ u2, m @ u1)

            n = n_all[owner]
            a_obj = -n
            b1, b2 = _azimuth_basis(a_obj)
            x = centre + o @ e.T - contact_all[owner]  # the meeting point from the palm contact point
            h_x = (x * a_obj).sum(-1)
            x_perp = x - h_x.unsqueeze(-1) * a_obj
            rho_x = torch.linalg.norm(x_perp, dim=-1)
            theta_x = torch.atan2((x_perp * b2).sum(-1), (x_perp * b1).sum(-1))
            t_a = a_obj @ t
            t_perp = torch.sqrt((1.0 - t_a**2).clamp_min(0.0))
            psi_t = torch.atan2(b2 @ t, b1 @ t)
            d0 = torch.remainder((psi_m - theta_p) - (psi_t - theta_x) + math.pi, 2 * math.pi) - math.pi

            geo = _RollGeometry(h_p - h_x, rho_p, rho_x, d0, m_a, m_perp, t_a, t_perp)
            alive, _ = geo.meets(tol_p + r_p, tol_a + r_a)
            alive &= inside_disc
            # A witness: the centre itself, inside the disc, meets the tolerances (a margin for rounding).
            exact_disc = (o**2).sum(-1) <= radius**2
            witness, delta_max = geo.meets(torch.full_like(r_p, tol_p * (1 - 1e-9)),
                                           torch.full_like(r_a, tol_a * (1 - 1e-9)))
            witness &= exact_disc
            if bool(witness.any()):
                found = torch.nonzero(witness).flatten()
                first_of = {}
                for k, i in zip(found.tolist(), owner[found].tolist(), strict=True):
                    first_of.setdefault(i, k)
                for i, k in first_of.items():
                    possible[i] = True
                    delta = float(torch.clamp(-d0[k], -delta_max[k], delta_max[k]))
                    w_dofs[i], w_pad[i] = a[k].numpy(), float(s[k])
                    w_meet[i] = (e @ o[k]).numpy()
                    w_roll[i] = delta + float(theta_x[k]) - float(theta_p[k])
                    open_point[i] = False
            alive &= open_point[owner]
            # Points with no box left are proven out of reach.
            still = torch.zeros(N, dtype=torch.bool)
            still[owner[alive]] = True
            done = open_point & ~still
            impossible[done.numpy()] = True
            open_point &= still
            owner, box_lo, box_hi = owner[alive], box_lo[alive], box_hi[alive]
            half, weight_p = half[alive], weight_p[alive]
            if 2 * len(owner) > max_boxes:
                # Over budget: give up the points with the most boxes (undecided) so the others go on.
                counts = torch.bincount(owner, minlength=N)
                order = torch.argsort(counts, descending=True)
                total, give_up = len(owner), torch.zeros(N, dtype=torch.bool)
                for i in order.tolist():
                    if 2 * total <= max_boxes:
                        break
                    give_up[i], total = True, total - int(counts[i])
                open_point &= ~give_up
                keep = ~give_up[owner]
                owner, box_lo, box_hi, half, weight_p = (x[keep] for x in (owner, box_lo, box_hi, half, weight_p))
            if len(owner) == 0 or rnd == max_rounds:
                break
            # Split each box in two along the dimension that widens its tolerances the most.
            share = half * (weight_p / tol_p + weight_a / max(tol_a, 1e-12))
            d = share.argmax(-1)
            cut = (box_lo + box_hi).gather(1, d.unsqueeze(-1)).squeeze(-1) * 0.5
            lo_a, hi_a = box_lo.clone(), box_hi.clone()
            hi_a[torch.arange(len(d)), d] = cut
            lo_b, hi_b = box_lo.clone(), box_hi.clone()
            lo_b[torch.arange(len(d)), d] = cut
            owner = torch.cat([owner, owner])
            box_lo, box_hi = torch.cat([lo_a, lo_b]), torch.cat([hi_a, hi_b])
    return ReachCertificate(impossible, possible, w_dofs, w_pad, w_meet, w_roll, rounds_run)


# ----------------------------------------------------------------------------------------------
# CLI


@dataclass(frozen=True)
class PairCertificate:
    """One object x hand: the certificate of its (every ``every``-th) approach points against the stage.

    Attributes:
        object, hand, finger: config names and the functional finger.
        points: approach points certified. impossible, possible, undecided: their counts.
        solutions: possible points whose witness passes the stage's collision and part tests.
        reachable: of them, the stage's reachable points (None: the stage found none at all and stopped).
        missed: solutions at points the stage calls unreachable (None without a stage result).
        outcomes: the stage's best-trial outcome counts at the possible points ({} without a stage result).
        seconds: the certificate's wall time. note: why a pair has no certificate ('' otherwise).
    """

    object: str
    hand: str
    finger: str = ""
    points: int = 0
    impossible: int = 0
    possible: int = 0
    undecided: int = 0
    solutions: int = 0
    reachable: int | None = None
    missed: int | None = None
    outcomes: dict[str, int] | None = None
    seconds: float = 0.0
    note: str = ""


def certify_pair(obj_name: str, hand_name: str, every: int, overrides: Sequence[str],
                 max_rounds: int = 60, max_boxes: int = 400_000) -> PairCertificate:
    """Sample and reach (through the cache) one pair, then certify every ``every``-th approach point."""
    from pipeline.runner import run_pipeline

    args = [f"+object={obj_name}", f"+hand={hand_name}", *overrides]

    def run(stages: str) -> dict:
        cfg = compose([*args, f"stages=[{stages}]"])
        return run_pipeline(cfg, run_dir=None, show_progress=False, log=lambda line: None).artifacts

    cfg = compose(args)
    obj = load_object(cfg["object"])
    hand = HandModel.load(cfg["hand"]["metadata"])
    try:
        finger = resolve_functional_finger(hand, obj)
    except UserInputError as exc:
        return PairCertificate(obj_name, hand_name, note=str(exc).splitlines()[0])
    samples: ApproachSamples
    reach_map: ReachMap | None
    try:
        artifacts = run("sample,reach")
        samples, reach_map = artifacts["sample"], artifacts["reach"]
    except UserInputError:  # no reachable placement: the stage stops; the certificate says whether any exists
        samples, reach_map = run("sample")["sample"], None
    keep = np.arange(0, len(samples.points), every)
    t0 = time.perf_counter()
    chain, params = FingerChain(hand, finger), ReachParams.from_config(cfg["reach"])
    cert = certify_reach(chain, params, samples.points[keep], samples.normals[keep], obj.functional_point,
                         obj.function_direction, max_rounds=max_rounds, max_boxes=max_boxes)
    solved = witness_solutions(chain, cert, samples, keep, obj.functional_point, params)
    seconds = time.perf_counter() - t0
    reachable = missed = outcomes = None
    if reach_map is not None:
        reached = reach_map.reachable[keep]
        reachable, missed = int(reached.sum()), int((solved & ~reached).sum())
        counts = np.bincount(reach_map.outcome[keep][cert.possible], minlength=len(REACH_OUTCOMES))
        outcomes = {name: int(c) for name, c in zip(REACH_OUTCOMES, counts, strict=True) if c}
    return PairCertificate(obj_name, hand_name, finger, len(keep), int(cert.impossible.sum()),
                           int(cert.possible.sum()), int(cert.undecided.sum()), int(solved.sum()), reachable,
                           missed, outcomes, seconds)


def _outcome_text(row: PairCertificate) -> str:
    if row.outcomes is None:
        return "the stage reaches no point (it stops with an error)"
    return ", ".join(f"{name} {count}" for name, count in row.outcomes.items()) or "-"


def markdown(rows: Sequence[PairCertificate], every: int, overrides: Sequence[str]) -> list[str]:
    """The certificate table, with what its columns mean."""
    command = " ".join(["python -m pipeline.reach_certificate", *([f"--every {every}"] if every > 1 else []),
                        *overrides])
    lines = [
        "# Reach certificate", "",
        f"`{command}`: per object and hand, the approach points "
        f"({'all' if every == 1 else f'every {every}th'} of the sample stage's) "
        "that no configuration of the functional finger, palm roll, pad offset or meeting point can serve "
        "within the reach tolerances (impossible: a proof, collisions ignored), those a configuration "
        "serves (possible: a witness, collisions and the off-part test ignored), those whose witness is a "
        "solution (no penetration, meeting point on the part: the stage's own tests), those left undecided, "
        "the stage's reachable points, the solutions at points the stage calls unreachable (missed), and the "
        "stage's best-trial outcome at the possible points. One witness per point is checked, so solutions and "
        "missed are lower bounds. s: the "
        f"certificate's seconds (measured {time.strftime('%Y-%m-%d')} on {platform.node()}, "
        f"{os.cpu_count()} CPUs).", "",
        "| object | hand | finger | points | impossible | possible | solutions | undecided | stage reachable "
        "| missed | stage's best trial at the possible points | s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r.note:
            lines.append(f"| {r.object} | {r.hand} | - | - | - | - | - | - | - | - | {r.note} | - |")
            continue
        reach = "0" if r.reachable is None else str(r.reachable)
        missed = "-" if r.missed is None else str(r.missed)
        lines.append(f"| {r.object} | {r.hand} | {r.finger} | {r.points} | {r.impossible} | {r.possible} | "
                     f"{r.solutions} | {r.undecided} | {reach} | {missed} | {_outcome_text(r)} | {r.seconds:.1f} |")
    return lines


def write_csv(rows: Sequence[PairCertificate], path: Path) -> None:
    """One row per pair; outcomes as ``outcome_<name>`` columns (empty without a stage result)."""
    fields = ["object", "hand", "finger", "points", "impossible", "possible", "solutions", "undecided", "reachable",
              "missed", *(f"outcome_{n}" for n in REACH_OUTCOMES), "seconds", "note"]
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for r in rows:
            row = {k: getattr(r, k) for k in ("object", "hand", "finger", "points", "impossible", "possible",
                                              "solutions", "undecided", "reachable", "missed", "note")}
            row["seconds"] = round(r.seconds, 2)
            for n in REACH_OUTCOMES:
                row[f"outcome_{n}"] = "" if r.outcomes is None else r.outcomes.get(n, 0)
            w.writerow(row)


def main(argv: Sequence[str] | None = None) -> int:
    parser = OneLineParser(prog="python -m pipeline.reach_certificate", description=__doc__.splitlines()[0])
    parser.add_argument("--objects", nargs="+", default=None, help="objects (default: every shipped object)")
    parser.add_argument("--hands", nargs="+", default=list(HANDS), help="hands (default: shadow barrett)")
    parser.add_argument("--every", type=positive(int), default=1, help="certify every N-th approach point")
    parser.add_argument("--max-rounds", type=positive(int), default=60, help="branch-and-bound splitting rounds")
    parser.add_argument("--max-boxes", type=positive(int), default=400_000,
                        help="most live boxes per batch of points (beyond it the points with the most are undecided)")
    parser.add_argument("--out", type=Path, default=PROJECT_ROOT / "outputs" / "reach_certificate",
                        help="output folder")
    parser.add_argument("overrides", nargs="*", help="config overrides for every pair (key=value)")
    args = parser.parse_args(argv)
    objects = chosen_objects(parser, args.objects, args.hands)
    for override in args.overrides:
        if override.startswith("-"):
            parser.error(f"{override!r} given as a config override: expected key=value")
    try:
        check_overrides_once(objects, args.hands, 1, args.overrides, stages=("sample", "reach"))
    except UserInputError as exc:
        parser.error(str(exc).splitlines()[0])
    output_folder(parser, args.out, "--out")
    rows = []
    for obj in objects:
        for hand in args.hands:
            row = certify_pair(obj, hand, args.every, args.overrides, args.max_rounds, args.max_boxes)
            rows.append(row)
            print(f"{obj:12s} {hand:8s} " + (row.note or (
                f"{row.impossible} impossible, {row.possible} possible ({row.solutions} solutions), {row.undecided} "
                f"undecided of {row.points}; stage reachable {row.reachable if row.reachable is not None else 0}, "
                f"missed {'-' if row.missed is None else row.missed} ({row.seconds:.1f} s)")),
                flush=True)
    text = "\n".join(markdown(rows, args.every, args.overrides)) + "\n"
    (args.out / "reach_certificate.md").write_text(text)
    write_csv(rows, args.out / "reach_certificate.csv")
    print(text)
    print(f"wrote {args.out / 'reach_certificate.md'}, {args.out / 'reach_certificate.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
