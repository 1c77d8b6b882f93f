"""Ferrari-Canny grasp quality: the epsilon (L1) and volume metrics of GraspIt.

Each contact pushes on the object with a unit normal force plus friction inside
a Coulomb cone of coefficient ``mu``, linearised by ``edges`` edge forces
``n + mu (cos(theta_k) t1 + sin(theta_k) t2)``, ``theta_k = 2 pi k / edges``
(every edge has normal component 1, as in GraspIt). The wrench of a force ``f``
at a contact ``p`` is ``(f, (p - c) x f / r)`` with ``c`` the object's centre
and ``r`` its radius (so forces and torques are comparable, and the metric does
not depend on the object's scale). The L1 grasp wrench space is the convex hull
of all contacts' edge wrenches (total normal force at most 1):

- epsilon: radius of the largest ball centred on the origin inside that hull,
  i.e. the smallest wrench, over all directions, that the grasp can resist with
  unit total normal force; 0 without force closure (origin not strictly inside);
- volume: the hull's 6-D volume (0 when the hull is not full-dimensional).

Frictionless contacts (``mu = 0``) give one wrench each. Hulls are computed with
qhull (:class:`scipy.spatial.ConvexHull`), one grasp at a time. When only epsilon is
wanted (``volume=False``), grasps whose origin is provably not strictly inside the hull
(:func:`origin_outside_hull`: a separating direction, or an infeasible LP) get 0 without
a hull: qhull in 6-D takes 10-40 ms per grasp, the test about a tenth of that.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, QhullError

#: An origin closer than this to the hull's boundary (in wrench units) is "on" it: no force closure.
_INSIDE_TOL = 1e-10


def tangent_frames(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (N, 3) each, orthogonal to unit ``normals`` (N, 3) and to each other.

    ``t1`` is ``n`` crossed with the coordinate axis least aligned with ``n`` (a deterministic
    choice; the linearised cone's orientation about ``n`` follows from it), ``t2 = n x t1``.
    """
    axis = np.eye(3)[np.argmin(np.abs(normals), axis=1)]
    t1 = np.cross(normals, axis)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(normals, t1)


def contact_wrenches(
    points: np.ndarray, normals: np.ndarray, friction: float, center: np.ndarray, radius: float, edges: int
) -> np.ndarray:
    """Edge wrenches (N * E, 6) of contacts at ``points`` (N, 3) m pushing along unit ``normals`` (N, 3).

    E = ``edges`` with friction, 1 without. Forces have unit normal component; torques are about
    ``center`` (3,) divided by ``radius`` m, so wrenches are dimensionless.
    """
    if friction > 0:
        t1, t2 = tangent_frames(normals)
        theta = 2.0 * np.pi * np.arange(edges) / edges
        forces = normals[:, None, :] + friction * (
            np.cos(theta)[None, :, None] * t1[:, None, :] + np.sin(theta)[None, :, None] * t2[:, None, :]
        )  # (N, E, 3)
    else:
        forces = normals[:, None, :]
    arms = np.broadcast_to((points - center)[:, None, :], forces.shape)
    torques = np.cross(arms, forces) / radius
    return np.concatenate([forces, torques], axis=-1).reshape(-1, 6)


def origin_outside_hull(wrenches: np.ndarray) -> bool:
    """True when the origin is provably not strictly inside the convex hull of ``wrenches`` (M, 6).

    A cheap test first: some direction d among the 12 coordinate axes and minus the mean wrench
    has ``w . d <= 0`` for every wrench (all on one side of a hyperplane through the origin). Then
    an exact one: the origin lies in the hull iff some convex combination of the wrenches is
    the origin, a feasibility LP (HiGHS). False means "inside or on the boundary": the caller
    computes the hull, which tells the two apart.
    """
    if len(wrenches) < 7 or np.linalg.matrix_rank(wrenches) < 6:
        return True
    # Unit directions: an origin strictly inside has max_w w . d >= epsilon > _INSIDE_TOL for every one.
    mean = wrenches.mean(axis=0)
    directions = np.concatenate([np.eye(6), -np.eye(6), -mean[None] / max(float(np.linalg.norm(mean)), 1e-300)])
    if np.any((wrenches @ directions.T).max(axis=0) <= _INSIDE_TOL):
        return True
    A_eq = np.vstack([wrenches.T, np.ones((1, len(wrenches)))])  # sum lambda_i w_i = 0, sum lambda_i = 1
    b_eq = np.zeros(7)
    b_eq[6] = 1.0
    res = linprog(np.zeros(len(wrenches)), A_eq=A_eq, b_eq=b_eq, bounds=(0.0, None), method="highs")
    return res.status == 2  # infeasible: the origin is not in the hull at all


def wrench_hull_quality(wrenches: np.ndarray) -> tuple[float, float]:
    """(epsilon, volume) of the convex hull of ``wrenches`` (M, 6); (0, 0) for a degenerate hull.

    Epsilon is the distance from the origin to the nearest facet hyperplane when the origin is
    strictly inside, else 0; the volume is returned whether or not the origin is inside.
    """
    if len(wrenches) < 7:  # a 6-D hull needs 7 affinely independent points
        return 0.0, 0.0
    try:
        hull = ConvexHull(wrenches)
    except QhullError:  # all wrenches in a lower-dimensional flat (e.g. no torque about some axis)
        return 0.0, 0.0
    # qhull's facet equations: unit outward normal a and offset b, with a . x + b <= 0 inside.
    margin = float(-hull.equations[:, -1].max())
    return (margin if margin > _INSIDE_TOL else 0.0), float(hull.volume)


def epsilon_volume(
    contact_points: torch.Tensor,
    contact_normals: torch.Tensor,
    valid: torch.Tensor,
    friction: float,
    object_center: torch.Tensor,
    object_radius: float,
    edges: int = 8,
    volume: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Ferrari-Canny epsilon (L1) and wrench-hull volume of each grasp in a batch.

    Args:
        contact_points: contact positions, (B, C, 3), metres.
        contact_normals: normals, (B, C, 3), pointing into the object (the direction the hand pushes);
            normalised here, so they need not be exactly unit.
        valid: (B, C) bool; contacts marked False are ignored.
        friction: Coulomb friction coefficient mu >= 0 (0: frictionless point contacts).
        object_center: torque reference point, (3,) or (B, 3), metres.
        object_radius: torque scale, metres (> 0); torques are divided by it.
        edges: edges of each linearised friction cone (>= 3; unused when ``friction`` is 0).
        volume: False: only epsilon is wanted; grasps :func:`origin_outside_hull` proves without
            force closure skip the hull (same epsilon), and every returned volume is NaN.

    Returns:
        epsilon (B,) and volume (B,), dimensionless, on the input's device and dtype; epsilon is 0
        for grasps without force closure (fewer than 7 wrenches, a flat hull, or the origin not
        strictly inside), volume is 0 for degenerate hulls.
    """
    if contact_points.ndim != 3 or contact_points.shape[-1] != 3:
        raise ValueError(f"contact_points: expected shape (B, C, 3), got {tuple(contact_points.shape)}")
    if contact_normals.shape != contact_points.shape:
        raise ValueError(
            f"contact_normals: expected shape {tuple(contact_points.shape)}, got {tuple(contact_normals.shape)}"
        )
    if valid.shape != contact_points.shape[:2]:
        raise ValueError(f"valid: expected shape {tuple(contact_points.shape[:2])}, got {tuple(valid.shape)}")
    if not friction >= 0:
        raise ValueError(f"friction: expected a coefficient >= 0, got {friction}")
    if not object_radius > 0:
        raise ValueError(f"object_radius: expected a length > 0 m, got {object_radius}")
    if edges < 3:
        raise ValueError(f"edges: expected at least 3 friction cone edges, got {edges}")
    B = contact_points.shape[0]
    centers = object_center.detach().to("cpu", torch.float64).numpy()
    centers = np.broadcast_to(centers, (B, 3))
    points = contact_points.detach().to("cpu", torch.float64).numpy()
    normals = contact_normals.detach().to("cpu", torch.float64).numpy()
    mask = valid.detach().to("cpu").numpy().astype(bool)
    eps, vol = np.zeros(B), np.zeros(B)
    for b in range(B):
        n = normals[b, mask[b]]
        norms = np.linalg.norm(n, axis=1, keepdims=True)
        if np.any(norms < 1e-9):
            raise ValueError(f"contact_normals: grasp {b} has a zero normal on a valid contact")
        w = contact_wrenches(points[b, mask[b]], n / norms, friction, centers[b], object_radius, edges)
        if not volume and origin_outside_hull(w):
            continue
        eps[b], vol[b] = wrench_hull_quality(w)
    if not volume:
        vol[:] = np.nan
    out = dict(dtype=contact_points.dtype, device=contact_points.device)
    return torch.as_tensor(eps, **out), torch.as_tensor(vol, **out)
