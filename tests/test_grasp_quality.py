"""Ferrari-Canny epsilon and volume against a hand-derived case, a brute-force reference and invariances."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from scipy.optimize import linprog
from scipy.spatial.transform import Rotation

from stages.artifacts import format_epsilon
from stages.grasp_quality import contact_wrenches, epsilon_volume, origin_outside_hull


def quality(points, normals, friction, center=(0.0, 0.0, 0.0), radius=0.05, edges=8, valid=None):
    """(epsilon, volume) of one grasp given as numpy arrays."""
    p = torch.as_tensor(np.asarray(points, dtype=float))[None]
    n = torch.as_tensor(np.asarray(normals, dtype=float))[None]
    v = torch.ones(p.shape[:2], dtype=torch.bool) if valid is None else torch.as_tensor(valid)[None]
    eps, vol = epsilon_volume(p, n, v, friction, torch.as_tensor(center, dtype=torch.float64), radius, edges)
    return float(eps[0]), float(vol[0])


def brute_force_epsilon(wrenches: np.ndarray) -> float:
    """Epsilon by vertex enumeration of the polar polytope, without qhull.

    For a polytope P = conv(W) with the origin inside, its polar P* = {y : y . w <= 1 for all w in W}
    is bounded and the inscribed-ball radius of P is 1 / max_{y in P*} |y|. The maximum of |y| sits at
    a vertex of P*; every vertex solves y . w = 1 on 6 affinely independent wrenches and satisfies all
    the other constraints. So: try every 6-subset, keep feasible solutions, take the longest.
    """
    if not origin_strictly_inside(wrenches):
        return 0.0
    subsets = np.array(list(itertools.combinations(range(len(wrenches)), 6)))
    A = wrenches[subsets]  # (S, 6, 6)
    regular = np.abs(np.linalg.det(A)) > 1e-9
    y = np.linalg.solve(A[regular], np.ones((int(regular.sum()), 6, 1)))[..., 0]
    feasible = (y @ wrenches.T <= 1 + 1e-9).all(axis=1)
    return 1.0 / float(np.linalg.norm(y[feasible], axis=1).max())


def origin_strictly_inside(wrenches: np.ndarray) -> bool:
    """Whether the origin is interior to conv(wrenches), by an LP (no qhull).

    Interior = the wrenches span R^6 and 0 = sum l_i w_i with sum l_i = 1 and every l_i > 0;
    the LP maximises the smallest weight t.
    """
    m = len(wrenches)
    if m < 7 or np.linalg.matrix_rank(wrenches) < 6:
        return False
    # Variables (l_1..l_m, t); maximise t subject to l_i >= t, sum l = 1, W^T l = 0.
    c = np.zeros(m + 1)
    c[-1] = -1.0
    A_ub = np.hstack([-np.eye(m), np.ones((m, 1))])
    A_eq = np.vstack([np.hstack([wrenches.T, np.zeros((6, 1))]), np.append(np.ones(m), 0.0)])
    b_eq = np.append(np.zeros(6), 1.0)
    res = linprog(c, A_ub=A_ub, b_ub=np.zeros(m), A_eq=A_eq, b_eq=b_eq, bounds=[(0, None)] * m + [(None, None)])
    return bool(res.status == 0 and -res.fun > 1e-9)


def equator_grasp(count: int, radius: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """``count`` contacts evenly around a sphere's equator, pushing toward the centre."""
    a = 2 * np.pi * np.arange(count) / count
    p = radius * np.stack([np.cos(a), np.sin(a), np.zeros(count)], axis=1)
    return p, -p / radius


def cube_grasp(half: float, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """12 contacts on a cube of half-size ``half``: two per face at the face centre +-``offset``.

    Faces +-x are offset along y, faces +-y along z, faces +-z along x; normals push inward.
    """
    pts, nrm = [], []
    for axis, along in ((0, 1), (1, 2), (2, 0)):
        for side in (1.0, -1.0):
            for s in (1.0, -1.0):
                p = np.zeros(3)
                p[axis] = side * half
                p[along] = s * offset
                n = np.zeros(3)
                n[axis] = -side
                pts.append(p)
                nrm.append(n)
    return np.array(pts), np.array(nrm)


@pytest.mark.parametrize(("offset", "radius"), [(0.02, 0.05), (0.02, 0.01)])
def test_frictionless_cube_matches_the_hand_derivation(offset: float, radius: float) -> None:
    """12 frictionless contacts on a cube (see :func:`cube_grasp`): epsilon min(1, s)/sqrt(3), s = offset/radius.

    Derivation. A contact at p = (h, +-a, 0) pushing along -x has wrench (-e_x, (p x -e_x)/r) =
    (-e_x, +-s e_z); its opposite face gives (+e_x, -+s e_z). So the faces +-x give the 4 points
    (+-1, +-s) in the plane of coordinates (f_x, tau_z), and likewise +-y in (f_y, tau_x) and +-z in
    (f_z, tau_y): three rectangles R = [-1, 1] x [-s, s] in three orthogonal planes. Their hull is the
    free sum R + R + R, whose support function is h(u) = max_k (|u_k1| + s |u_k2|) with u_k the part of
    u in plane k. Since |a| + s|b| >= min(1, s) |(a, b)| and max_k |u_k| >= 1/sqrt(3) for a unit u,
    h(u) >= min(1, s)/sqrt(3), with equality at u with |u_k| = 1/sqrt(3) along each plane's shorter
    axis. Volume of a free sum of two polytopes of dimensions p and q: p! q!/(p+q)! vol vol, so here
    (2! 2! 2!/6!) (4 s)^3 = 512 s^3/720.
    """
    points, normals = cube_grasp(0.05, offset)
    s = offset / radius
    eps, vol = quality(points, normals, 0.0, radius=radius)
    assert eps == pytest.approx(min(1.0, s) / math.sqrt(3), rel=1e-9)
    assert vol == pytest.approx(512 * s**3 / 720, rel=1e-9)


def test_symmetric_three_finger_sphere_grasp_matches_brute_force() -> None:
    points, normals = equator_grasp(3)
    eps, vol = quality(points, normals, 0.5)
    assert eps > 0.01 and vol > 0
    reference = brute_force_epsilon(contact_wrenches(points, normals, 0.5, np.zeros(3), 0.05, 8))
    assert eps == pytest.approx(reference, rel=1e-9)


def test_random_grasps_match_brute_force() -> None:
    rng = np.random.default_rng(4)
    outcomes = []
    for _ in range(6):
        u = rng.normal(size=(3, 3))
        points = 0.04 * u / np.linalg.norm(u, axis=1, keepdims=True)
        normals = -points / 0.04 + 0.3 * rng.normal(size=(3, 3))
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        eps, _ = quality(points, normals, 0.8, radius=0.04, edges=6)
        w = contact_wrenches(points, normals, 0.8, np.zeros(3), 0.04, 6)
        reference = brute_force_epsilon(w)
        outcomes.append(reference > 0)
        assert eps == pytest.approx(reference, rel=1e-8, abs=1e-12)
    assert any(outcomes) and not all(outcomes)  # both force-closure and open grasps were tried


def test_two_frictionless_antipodal_contacts_have_no_force_closure() -> None:
    points = np.array([[0.05, 0.0, 0.0], [-0.05, 0.0, 0.0]])
    assert quality(points, -points / 0.05, 0.0) == (0.0, 0.0)


def test_no_contacts_or_flat_hull_gives_zero() -> None:
    assert quality(np.zeros((0, 3)), np.zeros((0, 3)), 0.5) == (0.0, 0.0)
    # Six frictionless contacts on the face centres: no torques, wrenches span 3 of 6 dimensions.
    p = np.concatenate([0.05 * np.eye(3), -0.05 * np.eye(3)])
    assert quality(p, -p / 0.05, 0.0) == (0.0, 0.0)


def test_invariant_to_scale_translation_and_frictionless_rotation() -> None:
    points, normals = cube_grasp(0.05, 0.02)
    base = quality(points, normals, 0.0, radius=0.05)
    # Scaling the grasp with the object radius, or moving it with the centre, keeps every wrench.
    scaled = quality(3 * points, normals, 0.0, radius=0.15)
    shift = np.array([0.3, -0.2, 0.1])
    moved = quality(points + shift, normals, 0.0, center=shift, radius=0.05)
    R = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    rotated = quality(points @ R.T, normals @ R.T, 0.0, radius=0.05)
    for value in (scaled, moved, rotated):
        assert value == pytest.approx(base, rel=1e-9)


def test_frictional_rotation_changes_only_the_cone_linearisation() -> None:
    """Rotating a frictional grasp turns each linearised cone about its normal (the tangent frame is
    fixed by the coordinate axes), so epsilon may change only within the linearisation error: the
    8-edge polygon lies between the true cone and a cone shrunk by cos(pi/8)."""
    points, normals = equator_grasp(3)
    base, _ = quality(points, normals, 0.5)
    R = Rotation.from_rotvec([0.4, 0.9, -0.2]).as_matrix()
    rotated, _ = quality(points @ R.T, normals @ R.T, 0.5)
    assert rotated == pytest.approx(base, rel=1 - math.cos(math.pi / 8))
    # With more edges both converge to the true cone's value (error bound 1 - cos(pi/32) < 5e-3).
    fine = [quality(p, n, 0.5, edges=32)[0] for p, n in ((points, normals), (points @ R.T, normals @ R.T))]
    assert fine[0] == pytest.approx(fine[1], rel=1 - math.cos(math.pi / 32))
    assert abs(fine[0] - fine[1]) < abs(rotated - base)


def test_adding_a_contact_never_decreases_quality() -> None:
    rng = np.random.default_rng(0)
    for _ in range(10):
        u = rng.normal(size=(5, 3))
        points = 0.05 * u / np.linalg.norm(u, axis=1, keepdims=True)
        normals = -points / 0.05
        eps, vol = quality(points[:4], normals[:4], 0.3)
        eps5, vol5 = quality(points, normals, 0.3)
        assert eps5 >= eps - 1e-12 and vol5 >= vol - 1e-12


def test_invalid_contacts_are_ignored_and_batches_are_independent() -> None:
    p3, n3 = equator_grasp(3)
    p4, n4 = equator_grasp(4)
    junk_p = np.array([[0.05, 0.05, 0.05], [0.0, 0.0, 0.05]])
    junk_n = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    # Grasp 0: three valid contacts plus two invalid junk ones; grasp 1: four valid on its own.
    points = torch.as_tensor(np.stack([np.concatenate([p3, junk_p]), np.concatenate([p4, junk_p[:1]])]))
    normals = torch.as_tensor(np.stack([np.concatenate([n3, junk_n]), np.concatenate([n4, junk_n[:1]])]))
    valid = torch.tensor([[True, True, True, False, False], [True, True, True, True, False]])
    center = torch.zeros(2, 3, dtype=torch.float64)
    eps, vol = epsilon_volume(points, normals, valid, 0.5, center, 0.05)
    assert eps.dtype == torch.float64 and eps.shape == (2,)
    assert (float(eps[0]), float(vol[0])) == pytest.approx(quality(p3, n3, 0.5))
    assert (float(eps[1]), float(vol[1])) == pytest.approx(quality(p4, n4, 0.5))
    assert float(eps[1]) > float(eps[0])  # a fourth contact around the equator helps
    eps32, _ = epsilon_volume(points.float(), normals.float(), valid, 0.5, center, 0.05)
    assert eps32.dtype == torch.float32


def test_bad_arguments_say_what_was_expected() -> None:
    p, n = equator_grasp(3)
    args = (torch.as_tensor(p)[None], torch.as_tensor(n)[None], torch.ones(1, 3, dtype=torch.bool))
    with pytest.raises(ValueError, match="object_radius"):
        epsilon_volume(*args, 0.5, torch.zeros(3), 0.0)
    with pytest.raises(ValueError, match="edges"):
        epsilon_volume(*args, 0.5, torch.zeros(3), 0.05, edges=2)
    with pytest.raises(ValueError, match="valid"):
        epsilon_volume(args[0], args[1], torch.ones(1, 2, dtype=torch.bool), 0.5, torch.zeros(3), 0.05)


def test_epsilon_only_path_skips_hulls_but_not_force_closure() -> None:
    """``volume=False`` (the planner's holding retries): the same epsilon for closed and open grasps.

    :func:`origin_outside_hull` may only say "outside" where the interior LP of this file (its own
    formulation: the largest smallest weight) finds the origin not strictly inside; random hand-like
    grasps of 3-6 frictional contacts on a sphere give both kinds.
    """
    rng = np.random.default_rng(11)
    B, C = 60, 6
    u = rng.normal(size=(B, C, 3))
    points = 0.05 * u / np.linalg.norm(u, axis=-1, keepdims=True)
    # Contacts bunched toward one side in half the grasps, so that many lack closure.
    points[: B // 2, :, 0] = np.abs(points[: B // 2, :, 0])
    normals = -points / 0.05 + 0.4 * rng.normal(size=(B, C, 3))
    valid = rng.random((B, C)) < 0.7
    valid[:, :3] = True
    t = lambda a: torch.as_tensor(a)  # noqa: E731
    eps, vol = epsilon_volume(t(points), t(normals), t(valid), 0.3, torch.zeros(3, dtype=torch.float64), 0.05)
    eps_only, vol_only = epsilon_volume(t(points), t(normals), t(valid), 0.3, torch.zeros(3, dtype=torch.float64),
                                        0.05, volume=False)
    assert torch.equal(eps, eps_only)
    assert torch.isnan(vol_only).all() and (vol > 0).any()
    closed = eps > 0
    assert 5 <= int(closed.sum()) <= B - 5
    said_outside = np.zeros(B, dtype=bool)
    for b in range(B):
        n = normals[b, valid[b]] / np.linalg.norm(normals[b, valid[b]], axis=1, keepdims=True)
        w = contact_wrenches(points[b, valid[b]], n, 0.3, np.zeros(3), 0.05, 8)
        said_outside[b] = origin_outside_hull(w)
        assert not (said_outside[b] and origin_strictly_inside(w))
    # A closed grasp is never called outside, and the test settles the open ones without a hull.
    assert not said_outside[closed.numpy()].any()
    assert said_outside[~closed.numpy()].mean() > 0.9


def test_a_weak_closure_is_not_displayed_as_zero() -> None:
    assert format_epsilon(0.0) == "0.000"
    assert format_epsilon(4.2e-4) == "4.2e-04"  # positive: force closure, however weak
    assert format_epsilon(0.0494) == "0.049"
