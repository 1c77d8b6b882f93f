"""The sample stage: evenly spread approach points with outward normals, reproducible by seed."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pipeline.config import compose
from stages.errors import ConfigError
from stages.object_geometry import signed_distance
from stages.object_model import load_object
from stages.sample import SampleParams, run

PARAMS = SampleParams(points=300, surface_samples=8000, sdf_spacing=0.004, sdf_margin=0.02)


@pytest.fixture(scope="module", params=["drill", "ycb_spray"])
def obj(request: pytest.FixtureRequest):
    return load_object(compose([f"+object={request.param}"])["object"])


def test_points_on_surface_with_outward_normals(obj) -> None:
    out = run(PARAMS, obj, seed=0)
    assert out.points.shape == (300, 3) and out.normals.shape == (300, 3)
    _, dist, _ = trimesh.proximity.closest_point(obj.mesh, out.points)
    assert np.max(dist) < 1e-6
    np.testing.assert_allclose(np.linalg.norm(out.normals, axis=1), 1.0, atol=1e-9)
    # A step of 2 mm along the normal leaves the object (exact signed distance).
    assert np.mean(signed_distance(obj.mesh, out.points + 2e-3 * out.normals) > 0) > 0.97
    # The SDF grid agrees with the exact distance at the grid nodes it stores.
    i, j, k = (np.array(out.sdf_values.shape) // 2).tolist()
    node = out.sdf_origin + out.sdf_spacing * np.array([i, j, k])
    assert out.sdf_values[i, j, k] == pytest.approx(signed_distance(obj.mesh, node[None])[0], abs=1e-6)
    assert out.object_hash == obj.content_hash()


def test_points_spread_evenly(obj) -> None:
    out = run(PARAMS, obj, seed=0)
    spacing = np.sqrt(obj.mesh.area / len(out.points))
    dense = out.surface_points
    nearest = np.min(np.linalg.norm(dense[:, None] - out.points[None], axis=2), axis=1)
    # Every surface sample is within about one spacing of an approach point ...
    assert np.max(nearest) < 1.3 * spacing
    # ... and approach points do not cluster: nearest-neighbour gaps stay near the spacing.
    d = np.linalg.norm(out.points[:, None] - out.points[None], axis=2) + np.eye(len(out.points))
    assert np.min(d.min(1)) > 0.25 * spacing


def test_reproducible_by_seed(obj) -> None:
    a = run(PARAMS, obj, seed=7)
    b = run(PARAMS, obj, seed=7)
    c = run(PARAMS, obj, seed=8)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.sdf_values, b.sdf_values)
    assert not np.array_equal(a.points, c.points)


@pytest.mark.parametrize(
    ("override", "needle"),
    [
        ({"points": 0}, "sample.points"),
        ({"points": 1.5}, "sample.points"),
        ({"surface_samples": 10}, "sample.surface_samples"),
        ({"sdf_spacing": -1.0}, "sample.sdf_spacing"),
        ({"typo": 1}, "typo"),
    ],
)
def test_bad_params(override: dict, needle: str) -> None:
    cfg = {"points": 500, "surface_samples": 20000, "sdf_spacing": 0.0025, "sdf_margin": 0.03, **override}
    with pytest.raises(ConfigError, match=needle):
        SampleParams.from_config(cfg)
