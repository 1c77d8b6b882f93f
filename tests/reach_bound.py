"""An independent bound on the reach stage: approach points no configuration of the finger can serve.

For a palm placed on an approach point (its contact point at p + standoff n, its approach axis
along -n, its roll about that axis free), the functional pad at finger configuration q and pad
offset s sits at height h, radius rho and azimuth theta about the axis, and its normal m at
elevation and azimuth psi; the target x and direction t have their own (h, rho, theta) and t its
elevation and azimuth. Rolling the palm turns the target and t together, so for one q the
position error and the pad-to-t angle are functions of one variable, the azimuth difference
delta = theta_pad - theta_x:

    |pad - x|^2 = (h_p - h_x)^2 + rho_p^2 + rho_x^2 - 2 rho_p rho_x cos(delta)
    cos(m, t)   = m_a t_a + |m_perp| |t_perp| cos(delta + d0),  d0 = (psi_m - theta_p) - (psi_t - theta_x)

The position tolerance allows |delta| up to some delta_max, and the best angle over that range is
closed form. Checking every node of a dense grid over the finger's DOF (within limits) and the pad
offset, with the tolerances widened by how far the pad (position and normal) can move within half a
grid step, is therefore exact in the roll and sound overall: a point found impossible here cannot be
reached by any configuration, roll or pad offset. The meeting point's disc (``meeting_radius``
around the functional point, perpendicular to t) is covered by widening the position tolerance by its
radius or, tighter, by a grid of meeting points with its covering radius; collisions and the off-part
test are ignored, so "possible" is only necessary for reachable.

Nothing here calls the stage's IK: it is forward kinematics on a grid plus the closed form above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from stages.reach import FingerChain, ReachEnvelope, ReachParams, disc_basis

#: Safety factor on the grid's half-step motion (a difference over a step underestimates the
#: largest derivative inside it).
SLACK_MARGIN = 1.25
#: Most grid nodes (DOF x pad offset) one bound evaluates.
MAX_NODES = 2_000_000


@dataclass(frozen=True)
class ReachBound:
    """Per approach point: could any configuration serve it (position and angle only)?

    Attributes:
        possible: (N,) bool; False proves the point unreachable at any roll, configuration and pad offset.
        position_slack: metres added to the position tolerance for the grid's resolution.
        angle_slack: radians added to the angle tolerance for the grid's resolution.
    """

    possible: np.ndarray
    position_slack: float
    angle_slack: float


def _azimuth_basis(axis: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Two unit vectors (..., 3) completing ``axis`` (..., 3) to a right-handed frame (the stage's disc basis)."""
    basis = disc_basis(axis.reshape(-1, 3))
    return basis[..., 0].reshape(axis.shape), basis[..., 1].reshape(axis.shape)


def disc_cover(direction: torch.Tensor, radius: float, spacing: float) -> tuple[torch.Tensor, float]:
    """Meeting-point offsets (K, 3) in the disc of ``radius`` perpendicular to ``direction`` (3,), metres,
    such that every point of the disc lies within the returned covering radius of one of them.

    A triangular lattice of ``spacing`` covers the plane within spacing / sqrt(3); its nodes near the
    disc are projected onto it, which moves no node farther from any disc point (the disc is convex).
    """
    u1, u2 = _azimuth_basis(direction)
    cover = spacing / math.sqrt(3.0)
    k = math.ceil(radius / spacing) + 2
    i, j = (z.reshape(-1).to(direction.dtype) for z in torch.meshgrid(torch.arange(-2 * k, 2 * k + 1),
                                                                        torch.arange(-2 * k, 2 * k + 1), indexing="ij"))
    x, y = spacing * (i + 0.5 * j), spacing * (math.sqrt(3.0) / 2.0) * j
    r = torch.sqrt(x**2 + y**2)
    keep = r <= radius + cover
    scale = torch.where(r > radius, radius / r.clamp_min(1e-12), torch.ones_like(r))[keep]
    return (scale * x[keep]).unsqueeze(-1) * u1 + (scale * y[keep]).unsqueeze(-1) * u2, cover


def reach_bound(
    chain: FingerChain,
    params: ReachParams,
    points: np.ndarray,
    normals: np.ndarray,
    target: np.ndarray,
    direction: np.ndarray,
    steps: int = 41,
    pad_steps: int = 9,
    chunk: int = 4,
    disc_spacing: float | None = None,
) -> ReachBound:
    """Which approach points (N, 3) with outward normals (N, 3) some finger configuration could serve.

    Args:
        chain: the functional finger.
        params: the reach stage's tolerances (position, angle, meeting radius).
        points, normals: approach points and outward normals, metres, object frame.
        target, direction: the functional point (3,) and the function direction t (3,), object frame.
        steps: grid nodes per finger DOF (limits included). pad_steps: along the pad segment.
        chunk: approach points per tensor batch.
        disc_spacing: metres; None: the meeting disc is its centre with the disc's radius added to the
            position tolerance; else also a triangular grid of meeting points this far apart covering the
            disc, with the grid's covering radius added instead (tighter).
    """
    hand = chain.hand
    dt = hand.dtype
    F = len(chain.dofs)
    axes = [torch.linspace(float(lo), float(hi), steps, dtype=dt) for lo, hi in zip(chain.lower, chain.upper, strict=True)]
    n_pad = pad_steps if chain.span_hi > chain.span_lo else 1
    axes.append(torch.linspace(chain.span_lo, chain.span_hi, n_pad, dtype=dt))
    nodes = math.prod(len(ax) for ax in axes)
    if nodes > MAX_NODES:
        raise ValueError(f"steps={steps}, pad_steps={pad_steps}: {nodes} grid nodes over {F} DOF, expected at most {MAX_NODES}")
    grid = torch.meshgrid(*axes, indexing="ij")
    shape = grid[0].shape
    # The pad by forward kinematics alone (no Jacobians).
    R, p, _ = hand.tree.forward_body(chain.joint_values(torch.stack(grid[:F], -1).reshape(-1, F)), chain.pad_body)
    local = chain.pad_point + grid[F].reshape(-1, 1) * chain.pad_axis
    pos = (p + (R @ local.unsqueeze(-1)).squeeze(-1)).reshape(*shape, 3)
    nrm = (R @ chain.pad_normal).reshape(*shape, 3)

    slack_p = slack_a = 0.0
    for d in range(F + 1):
        if shape[d] < 2:
            continue
        slack_p += 0.5 * float(torch.linalg.norm(torch.diff(pos, dim=d), dim=-1).max())
        n0, n1 = nrm.narrow(d, 0, shape[d] - 1), nrm.narrow(d, 1, shape[d] - 1)
        slack_a += 0.5 * float(torch.arccos((n0 * n1).sum(-1).clamp(-1.0, 1.0)).max())
    slack_p *= SLACK_MARGIN
    slack_a *= SLACK_MARGIN

    # The pad's roll-invariant coordinates about the palm's approach axis (palm frame).
    a_palm = hand.palm_approach
    u1, u2 = _azimuth_basis(a_palm)
    h_p, rho_p = (z.reshape(-1) for z in ReachEnvelope.coordinates(hand, pos))
    v = pos.reshape(-1, 3) - hand.palm_point
    theta_p = torch.atan2(v @ u2, v @ u1)
    m = nrm.reshape(-1, 3)
    m_a = m @ a_palm
    m_perp = torch.sqrt((1.0 - m_a**2).clamp_min(0.0))
    psi_m = torch.atan2(m @ u2, m @ u1)

    n = torch.as_tensor(normals, dtype=dt)
    n = n / torch.linalg.norm(n, dim=-1, keepdim=True)
    a_obj = -n
    contact = torch.as_tensor(points, dtype=dt) + hand.meta.palm.standoff * n
    b1, b2 = _azimuth_basis(a_obj)
    t = torch.as_tensor(direction, dtype=dt).expand_as(n)
    t_a = (t * a_obj).sum(-1)
    t_perp = torch.sqrt((1.0 - t_a**2).clamp_min(0.0))
    psi_t = torch.atan2((t * b2).sum(-1), (t * b1).sum(-1))
    cos_tol = math.cos(min(math.radians(params.angle_tolerance_deg) + slack_a, math.pi))

    def served(x_target: torch.Tensor, tol_p: float, rows: np.ndarray) -> np.ndarray:
        """(len(rows),) bool: some grid node puts the pad within ``tol_p`` metres of ``x_target`` (3,),
        object frame, and within the angle tolerance of t, at some roll, from the approach points ``rows``."""
        x = x_target - contact[rows]  # the target from each palm contact point
        h_x = (x * a_obj[rows]).sum(-1)
        x_perp = x - h_x.unsqueeze(-1) * a_obj[rows]
        rho_x = torch.linalg.norm(x_perp, dim=-1)
        theta_x = torch.atan2((x_perp * b2[rows]).sum(-1), (x_perp * b1[rows]).sum(-1))
        ta, tp, pt = t_a[rows], t_perp[rows], psi_t[rows]
        out = np.zeros(len(rows), dtype=bool)
        for i in range(0, len(rows), chunk):
            sl = slice(i, i + chunk)
            hx, rx = h_x[sl, None], rho_x[sl, None]
            num = (h_p - hx) ** 2 + rho_p**2 + rx**2 - tol_p**2
            den = 2.0 * rho_p * rx
            # cos(delta_max): at most 1 where the position can be met; any delta where num <= -den.
            cos_max = torch.where(den > 1e-12, num / den.clamp_min(1e-12), torch.where(num <= 0, -1.0, 2.0))
            delta_max = torch.arccos(cos_max.clamp(-1.0, 1.0))
            d0 = torch.remainder((psi_m - theta_p) - (pt[sl, None] - theta_x[sl, None]) + math.pi, 2 * math.pi) - math.pi
            left = (d0.abs() - delta_max).clamp_min(0.0)  # the normal's azimuth still off t's at the best roll
            cos_angle = m_a * ta[sl, None] + m_perp * tp[sl, None] * torch.cos(left)
            out[sl] = ((cos_max <= 1.0) & (cos_angle >= cos_tol)).any(-1).numpy()
        return out

    # The meeting disc as its centre with its radius added to the position tolerance; then, where that
    # passes, as meeting points covering the disc with their covering radius added instead.
    centre = torch.as_tensor(target, dtype=dt)
    every = np.arange(len(points))
    possible = served(centre, params.position_tolerance + params.meeting_radius + slack_p, every)
    if disc_spacing is not None and params.meeting_radius > 0 and possible.any():
        offsets, cover = disc_cover(torch.as_tensor(direction, dtype=dt), params.meeting_radius, disc_spacing)
        rows = every[possible]
        covered = np.zeros(len(rows), dtype=bool)
        for offset in offsets:
            open_rows = ~covered
            covered[open_rows] = served(centre + offset, params.position_tolerance + cover + slack_p, rows[open_rows])
        possible[rows] = covered
    return ReachBound(possible, slack_p, slack_a)
