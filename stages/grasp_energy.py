"""The planner's energies (paper, section V): contact, functional and palm, and their blend.

Units and scaling: every term is in *millimetre equivalents*, GraspIt's units,
so that the annealer's temperatures (9.3 falling to 0.55 in energy units, see
:mod:`stages.annealing`) mean the same as in GraspIt and the three terms are
comparable before weighting:

- **Contact energy** E_c (GraspIt's ``contactEnergy``): the mean over the holding
  contacts (palm and the fingers other than the functional one) of

      e_i = |p_i| [mm] + 50 (1 - n_i . u_i),

  where c_i is the virtual contact's position, n_i its outward hand normal,
  o_i the closest object point, p_i = o_i - c_i and u_i the unit direction from
  the contact to the surface. GraspIt takes u_i = p_i / |p_i|, undefined for a
  contact on the surface; here u_i = normalise(p_i - delta nu_i) with nu_i the
  object's outward normal at o_i and delta = ``ALIGN_OFFSET`` (5 mm). For a contact
  outside the object p_i is anti-parallel to nu_i and u_i = p_i / |p_i| exactly
  (GraspIt's term); on the surface, and less than delta inside it, u_i = -nu_i (the
  contact should face the surface). So e_i = 0 for a contact on the surface facing
  it, e_i = h for one h mm off the surface facing it, and tilting the contact by
  theta adds 50 (1 - cos theta). Closest points and normals come from the object's
  signed distance: o = x - d grad(d) / |grad(d)|, nu = grad(d) / |grad(d)|.
- **Functional energy** E_f: the same mean over the functional finger's contacts on
  its pad link (the distal link and the pad), with o_i the nearest point of the
  object's *functional part* (dense surface samples of the part, with their
  outward normals) instead of the whole surface. Far from the part u_i is GraspIt's
  direction to the part (within delta / |p_i| radians), on it the pad must face it.
- **Palm energy** E_p (the paper's Algorithm 2): the heatmap point nearest to the
  palm's contact point (the centre of the palmar face) gives a distance d [mm] and
  its refined heatmap score s in [0, 1]; E_p = d - g s when s > omega, else
  ``MAX_ENERGY``. The paper writes the score gain g as gamma, the same letter as the
  blend weight; here it is ``score_gain`` in mm per unit score (a palm on a
  full-score point is worth ``score_gain`` mm of distance).
- **Hybrid energy** E = alpha E_c + beta E_f + gamma E_p with alpha + beta + gamma = 1
  (the paper's per-hand weights are the defaults).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import torch

from stages.errors import ConfigError

#: GraspIt's weight of the alignment term (its ``d * 100 / 2``), mm equivalents.
ALIGN_WEIGHT = 50.0
#: Offset of the surface point along its inward normal that defines the direction u, metres.
ALIGN_OFFSET = 0.005
#: Metres to GraspIt's millimetres.
MM = 1000.0

#: A signed distance: points (..., 3) -> distance (...) and gradient (..., 3), metres.
SignedDistance = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


def _unit(v: torch.Tensor) -> torch.Tensor:
    return v / torch.linalg.norm(v, dim=-1, keepdim=True).clamp_min(1e-12)


def nearest(points: torch.Tensor, cloud: torch.Tensor) -> torch.Tensor:
    """Index (...,) of the point of ``cloud`` (P, 3) nearest to each of ``points`` (..., 3).

    Squared distances by one matrix product, ``|x|^2 - 2 x . p + |p|^2`` (the |x|^2 term does
    not change the argmin and is left out).
    """
    cloud = cloud.to(points.dtype)
    flat = points.reshape(-1, 3)
    d2 = (cloud * cloud).sum(-1) - 2.0 * flat @ cloud.T
    return d2.argmin(dim=-1).reshape(points.shape[:-1])


def contact_terms(
    position: torch.Tensor, normal: torch.Tensor, closest: torch.Tensor, surface_normal: torch.Tensor
) -> torch.Tensor:
    """Per-contact energies e_i (...,) in mm equivalents (see the module docstring).

    Args:
        position: contact positions c_i (..., 3), metres.
        normal: outward unit hand normals n_i (..., 3).
        closest: the closest object (or functional part) points o_i (..., 3), metres.
        surface_normal: outward unit object normals nu_i at o_i (..., 3).
    """
    p = closest - position
    u = _unit(p - ALIGN_OFFSET * surface_normal)
    return MM * torch.linalg.norm(p, dim=-1) + ALIGN_WEIGHT * (1.0 - (normal * u).sum(-1))


def surface_contact_terms(position: torch.Tensor, normal: torch.Tensor, sdf: SignedDistance) -> torch.Tensor:
    """Per-contact energies (...,) against the whole object surface given by its signed distance ``sdf``."""
    d, grad = sdf(position)
    nu = _unit(grad)
    return contact_terms(position, normal, position - d.unsqueeze(-1) * nu, nu)


def contact_energy(
    position: torch.Tensor, normal: torch.Tensor, sdf: SignedDistance, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """GraspIt's contact energy (B,): the mean per-contact energy over the contacts in ``mask``.

    Args:
        position: virtual contact positions (B, C, 3), metres, object frame.
        normal: their outward hand normals (B, C, 3).
        sdf: the object's signed distance with gradient.
        mask: (C,) bool, the contacts that count (default all).
    """
    if mask is not None:
        position, normal = position[..., mask, :], normal[..., mask, :]
    return surface_contact_terms(position, normal, sdf).mean(-1)


def functional_energy(
    position: torch.Tensor, normal: torch.Tensor, part_points: torch.Tensor, part_normals: torch.Tensor
) -> torch.Tensor:
    """Functional energy (B,): the contact energy of the functional contacts against the functional part.

    Args:
        position: the functional finger's contact positions (B, C_f, 3), metres.
        normal: their outward hand normals (B, C_f, 3).
        part_points: dense samples of the functional part's surface (P, 3), metres.
        part_normals: their outward unit normals (P, 3).
    """
    idx = nearest(position, part_points)
    closest = part_points.to(position.dtype)[idx]
    nu = part_normals.to(position.dtype)[idx]
    return contact_terms(position, normal, closest, nu).mean(-1)


@dataclass(frozen=True)
class PalmEnergyParams:
    """Parameters of the palm energy (paper, Algorithm 2).

    Attributes:
        omega: score threshold; a palm nearest to a heatmap point scoring at most omega gets max_energy.
        max_energy: the energy of an unsuitable palm placement, mm equivalents.
        score_gain: mm equivalents per unit heatmap score (the paper's gamma inside Algorithm 2).
    """

    omega: float = 0.1
    max_energy: float = 1000.0
    score_gain: float = 10.0


def palm_energy(
    palm_point: torch.Tensor, heat_points: torch.Tensor, heat_scores: torch.Tensor, params: PalmEnergyParams
) -> torch.Tensor:
    """Palm energy (B,) of the paper's Algorithm 2.

    Args:
        palm_point: the palm's contact point (B, 3), metres, object frame.
        heat_points: the heatmap's points (N, 3) (the approach points), metres.
        heat_scores: their refined heatmap scores (N,) in [0, 1] (0 outside the selected region).
        params: omega, max_energy, score_gain.

    Returns:
        ``distance [mm] - score_gain * score`` to the nearest heatmap point where its score
        exceeds omega, ``max_energy`` elsewhere.
    """
    idx = nearest(palm_point, heat_points)
    dist = torch.linalg.norm(palm_point - heat_points.to(palm_point.dtype)[idx], dim=-1)
    score = heat_scores.to(palm_point.dtype)[idx]
    inside = MM * dist - params.score_gain * score
    return torch.where(score > params.omega, inside, torch.full_like(inside, params.max_energy))


@dataclass(frozen=True)
class EnergyWeights:
    """Blend weights of the hybrid energy: alpha (contact), beta (functional), gamma (palm); sum 1."""

    alpha: float
    beta: float
    gamma: float

    @classmethod
    def from_mapping(cls, weights: Mapping[str, Any], where: str) -> EnergyWeights:
        """Validated weights from ``{alpha, beta, gamma}``; ``where`` names the source in errors.

        Raises:
            ConfigError: a weight missing, not a number, negative, or the three not summing to 1.
        """
        if not isinstance(weights, Mapping):
            raise ConfigError(f"{where} = {weights!r}: expected a mapping {{alpha, beta, gamma}}")
        unknown = sorted(set(weights) - {"alpha", "beta", "gamma"})
        if unknown:
            raise ConfigError(f"{where}: unknown weight {unknown[0]!r}: expected alpha, beta and gamma")
        values = {}
        for name in ("alpha", "beta", "gamma"):
            v = weights.get(name)
            if isinstance(v, bool) or not isinstance(v, int | float) or v != v:
                raise ConfigError(f"{where}.{name} = {v!r}: expected a number in [0, 1]")
            if v < 0:
                raise ConfigError(f"{where}.{name} = {v!r}: expected a non-negative weight")
            values[name] = float(v)
        total = sum(values.values())
        if abs(total - 1.0) > 1e-6:
            raise ConfigError(
                f"{where} = {values}: the weights sum to {total:.6g}: expected alpha + beta + gamma = 1"
            )
        return cls(**values)


def hybrid_energy(
    e_contact: torch.Tensor, e_functional: torch.Tensor, e_palm: torch.Tensor, weights: EnergyWeights
) -> torch.Tensor:
    """E = alpha E_c + beta E_f + gamma E_p (the paper's hybrid energy), mm equivalents."""
    return weights.alpha * e_contact + weights.beta * e_functional + weights.gamma * e_palm
