"""Query geometry against closed forms: SDF grid, its gradient, surface samples and normals."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from stages.object_geometry import (
    SDFGrid,
    compute_sdf_grid,
    farthest_point_indices,
    sample_surface,
    sdf_grid_spec,
    signed_distance,
)

RADIUS = 0.05


@pytest.fixture(scope="module")
def sphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=5, radius=RADIUS)


@pytest.fixture(scope="module")
def sphere_grid(sphere: trimesh.Trimesh) -> SDFGrid:
    spec = sdf_grid_spec(sphere, spacing=0.002, margin=0.02)
    return SDFGrid(compute_sdf_grid(sphere, spec), spec.origin, spec.spacing)


def test_exact_signed_distance_of_a_sphere(sphere: trimesh.Trimesh) -> None:
    x = np.random.default_rng(0).uniform(-0.08, 0.08, size=(2000, 3))
    # Icosphere level 5 deviates from the true sphere by under 0.1 mm.
    np.testing.assert_allclose(signed_distance(sphere, x), np.linalg.norm(x, axis=1) - RADIUS, atol=1e-4)


def test_grid_distance_and_gradient_match_the_closed_form(sphere_grid: SDFGrid) -> None:
    rng = np.random.default_rng(1)
    dirs = rng.normal(size=(3000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    r = rng.uniform(RADIUS - 0.02, RADIUS + 0.02, size=(3000, 1))
    x = torch.tensor(dirs * r)
    d, g = sphere_grid(x)
    truth = torch.linalg.norm(x, dim=1) - RADIUS
    # Trilinear interpolation of a distance field: error of order spacing^2 * curvature.
    assert torch.max(torch.abs(d - truth)) < 5e-4
    cos = torch.sum(g * torch.tensor(dirs), dim=1) / torch.linalg.norm(g, dim=1)
    assert torch.min(cos) > np.cos(np.radians(5))
    # Closest points land on the sphere.
    cp = sphere_grid.closest_points(x)
    assert torch.max(torch.abs(torch.linalg.norm(cp, dim=1) - RADIUS)) < 5e-4


def test_grid_gradient_is_the_interpolants_derivative(sphere_grid: SDFGrid) -> None:
    x = torch.tensor(np.random.default_rng(2).uniform(-0.06, 0.06, size=(500, 3)))
    _, g = sphere_grid(x)
    eps = 1e-7
    fd = torch.stack(
        [(sphere_grid(x + eps * e)[0] - sphere_grid(x - eps * e)[0]) / (2 * eps) for e in torch.eye(3, dtype=x.dtype)],
        dim=1,
    )
    torch.testing.assert_close(g, fd, atol=1e-5, rtol=1e-5)


def test_grid_interpolation_matches_scipys_trilinear_interpolant() -> None:
    """Inside the grid the distance is the trilinear interpolant of the grid values: scipy's
    RegularGridInterpolator on an anisotropic grid of random values (every corner of a cell matters,
    cells at the grid's last index included)."""
    from scipy.interpolate import RegularGridInterpolator

    rng = np.random.default_rng(3)
    shape, spacing, origin = (7, 5, 9), 0.01, np.array([-0.02, 0.03, 0.1])
    values = rng.normal(size=shape)
    grid = SDFGrid(values, origin, spacing)
    axes = [origin[i] + spacing * np.arange(shape[i]) for i in range(3)]
    x = origin + rng.uniform(0.0, 1.0, size=(4000, 3)) * spacing * (np.array(shape) - 1)
    x[:10] = origin + spacing * (np.array(shape) - 1)  # the far corner, on the last grid point
    d, _ = grid(torch.tensor(x))
    np.testing.assert_allclose(d.numpy(), RegularGridInterpolator(axes, values)(x), rtol=0, atol=1e-12)


def test_outside_the_grid_distance_keeps_growing(sphere_grid: SDFGrid) -> None:
    x = torch.tensor([[0.5, 0.0, 0.0], [0.0, -0.3, 0.2]], dtype=torch.float64)
    d, g = sphere_grid(x)
    truth = torch.linalg.norm(x, dim=1) - RADIUS
    # The nearest grid value plus the distance to it bounds the truth from above.
    assert torch.all(d >= truth - 1e-3) and torch.all(d <= truth + 0.05)
    assert torch.all(torch.sum(g * x, dim=1) > 0)


def test_box_sdf_inside_and_outside() -> None:
    box = trimesh.creation.box(extents=[0.1, 0.06, 0.04])
    spec = sdf_grid_spec(box, 0.002, 0.01)
    grid = SDFGrid(compute_sdf_grid(box, spec), spec.origin, spec.spacing)
    x = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.03], [0.06, 0.0, 0.0]], dtype=torch.float64)
    d, _ = grid(x)
    torch.testing.assert_close(d, torch.tensor([-0.02, 0.01, 0.01], dtype=torch.float64), atol=1e-4, rtol=0)


def test_open_scan_keeps_the_right_sign_and_outward_normals() -> None:
    """A box with its top removed, like a scan with a hole."""
    box = trimesh.creation.box(extents=[0.1, 0.1, 0.1])
    keep = box.face_normals[:, 2] < 0.5
    scan = trimesh.Trimesh(box.vertices, box.faces[keep], process=False)
    assert not scan.is_watertight
    d = signed_distance(scan, np.array([[0, 0, 0], [0, 0, -0.08], [0.08, 0, 0]]))
    assert d[0] < 0 < d[1] and d[2] > 0
    samples = sample_surface(scan, 2000, np.zeros(0, dtype=np.int64), seed=0)
    # Outward normals point away from the centre on every side.
    assert np.all(np.sum(samples.normals * samples.points, axis=1) > 0)


def test_surface_samples_and_functional_flags(sphere: trimesh.Trimesh) -> None:
    top = np.nonzero(sphere.triangles_center[:, 2] > 0.04)[0]
    s = sample_surface(sphere, 5000, top, seed=3)
    np.testing.assert_allclose(np.linalg.norm(s.points, axis=1), RADIUS, atol=1e-4)
    np.testing.assert_allclose(np.sum(s.normals * s.points / RADIUS, axis=1), 1.0, atol=2e-3)
    assert np.all(s.points[s.functional, 2] > 0.039)
    # Area-uniform: the cap z > h holds a fraction (R - h) / 2R of the samples (Archimedes).
    frac = np.mean(s.points[:, 2] > 0.02)
    assert frac == pytest.approx((RADIUS - 0.02) / (2 * RADIUS), abs=0.02)


def test_farthest_points_cover_better_than_random(sphere: trimesh.Trimesh) -> None:
    pts = sample_surface(sphere, 20000, np.zeros(0, dtype=np.int64), seed=0).points
    n = 200
    fps = pts[farthest_point_indices(pts, n, seed=0)]
    rnd = pts[np.random.default_rng(0).choice(len(pts), n, replace=False)]

    def covering_radius(sub: np.ndarray) -> float:
        return float(np.max(np.min(np.linalg.norm(pts[:, None] - sub[None], axis=2), axis=1)))

    spacing = np.sqrt(4 * np.pi * RADIUS**2 / n)
    # Optimal hexagonal covering has radius 0.62 * spacing; farthest-point is a 2-approximation.
    assert covering_radius(fps) < 1.25 * spacing
    assert covering_radius(fps) < 0.7 * covering_radius(rnd)
