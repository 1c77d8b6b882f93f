"""Weighted directional manipulability of a finger (paper, section IV-B).

The score grades how easily the fingertip moves along the task direction t:
eigen-decompose J_w J_w^T = V diag(lambda) V^T and sum the eigenvalues weighted
by the alignment of their eigenvectors with t,

    score = sum_i |t . v_i| lambda_i,

(the paper writes t^T v_i; eigenvectors have arbitrary sign, so the absolute
value is used). J_w = J W^(-1/2) is the linear Jacobian weighted by Chan and
Dubey's joint-limit measure, W = diag(1 + |dH/dq_i|) with
H(q) = sum_i (qmax_i - qmin_i)^2 / [4 (qmax_i - q_i)(q_i - qmin_i)], applied
always (a static score) so configurations near a limit score low.

J is taken with respect to the finger's actuated DOF (couplings applied, in
m/rad), because coupled joints cannot move independently; for an uncoupled
finger this is the joint Jacobian. Scores are in m^2/rad^2.
"""

from __future__ import annotations

import torch

#: Floor on (qmax - q)(q - qmin), rad^2, so that a configuration exactly at a limit gets a finite weight.
_MIN_MARGIN = 1e-9


def joint_limit_gradient(q: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor) -> torch.Tensor:
    """dH/dq_i of Chan and Dubey's joint-limit measure, (..., n); 0 for unlimited joints.

    Args:
        q: joint (or DOF) values (..., n).
        lower, upper: limits (n,); infinite entries mean unlimited.
    """
    span = upper - lower
    finite = torch.isfinite(span)
    lo = torch.where(finite, lower, torch.zeros_like(lower))
    hi = torch.where(finite, upper, torch.ones_like(upper))
    rng = hi - lo
    num = rng**2 * (2 * q - hi - lo)
    den = 4 * ((hi - q) ** 2).clamp_min(_MIN_MARGIN) * ((q - lo) ** 2).clamp_min(_MIN_MARGIN)
    return torch.where(finite, num / den, torch.zeros_like(q))


def joint_limit_weights(q: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor) -> torch.Tensor:
    """Chan-Dubey weights w_i = 1 + |dH/dq_i|, (..., n); 1 at mid-range, growing toward a limit."""
    return 1.0 + joint_limit_gradient(q, lower, upper).abs()


def directional_manipulability(
    J: torch.Tensor,
    t: torch.Tensor,
    q: torch.Tensor | None = None,
    lower: torch.Tensor | None = None,
    upper: torch.Tensor | None = None,
) -> torch.Tensor:
    """Weighted directional manipulability sum_i |t . v_i| lambda_i.

    Args:
        J: linear Jacobians (..., 3, n), m/rad.
        t: unit task directions (..., 3) in the same frame as J.
        q, lower, upper: DOF values (..., n) and limits (n,) for the joint-limit
            weighting; without them J is used unweighted.

    Returns:
        Scores (...,), m^2/rad^2.
    """
    if q is not None:
        assert lower is not None and upper is not None
        w = joint_limit_weights(q, lower, upper)
        J = J / torch.sqrt(w).unsqueeze(-2)
    M = J @ J.transpose(-1, -2)
    lam, V = torch.linalg.eigh(M)
    align = torch.abs(torch.einsum("...i,...ik->...k", t.to(V.dtype), V))
    return torch.sum(align * lam.clamp_min(0.0), dim=-1)
