"""The heatmap's display surface (pipeline/heatmap_surface.py) on a thin box, against its geometry."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh
from conftest import random_artifact

from pipeline.heatmap_surface import FACE_BUDGET, bisect_longest_edges, heatmap_surface, mesh_surface
from stages.artifacts import ApproachSamples, Heatmap
from stages.reach import interpolate_to_vertices

#: A slab 120 x 60 x 4 mm: its top and bottom faces are 4 mm apart, less than the point spacing.
EXTENTS = (0.12, 0.06, 0.004)


@pytest.fixture(scope="module")
def slab() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=EXTENTS)


def grid_points(z: float, normal_z: float, spacing: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    xs = np.arange(-0.055, 0.0551, spacing)
    ys = np.arange(-0.025, 0.0251, spacing)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    p = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], axis=1)
    n = np.tile([0.0, 0.0, normal_z], (len(p), 1))
    return p, n


def inputs(score_top: float, score_bottom: float, region_top_x_below: float | None = None
           ) -> tuple[ApproachSamples, Heatmap, np.ndarray]:
    """Approach points on the slab's top and bottom faces with constant scores; optionally the
    top points with x below a bound form the selected region."""
    top, n_top = grid_points(EXTENTS[2] / 2, 1.0)
    bottom, n_bottom = grid_points(-EXTENTS[2] / 2, -1.0)
    points, normals = np.vstack([top, bottom]), np.vstack([n_top, n_bottom])
    score = np.r_[np.full(len(top), score_top), np.full(len(bottom), score_bottom)]
    region = np.zeros(len(points), dtype=bool)
    if region_top_x_below is not None:
        region[: len(top)] = top[:, 0] < region_top_x_below
    samples = dataclasses.replace(random_artifact(ApproachSamples), points=points, normals=normals)
    heatmap = dataclasses.replace(
        random_artifact(Heatmap), point_score=score, point_refined=np.where(region, score, 0.0), region=region,
    )
    return samples, heatmap, points


def test_subdivision_keeps_the_surface_and_bounds_the_edges(slab: trimesh.Trimesh) -> None:
    samples, heatmap, _ = inputs(1.0, 0.0)
    surface = heatmap_surface(slab, samples, heatmap, max_edge=0.005)
    edges = surface.vertices[surface.faces[:, [1, 2, 0]]] - surface.vertices[surface.faces]
    assert np.linalg.norm(edges, axis=-1).max() <= 0.005 + 1e-12
    assert len(surface.faces) > 50 * len(slab.faces)
    # Every new vertex lies on the box's surface: on one of its six planes, inside the others.
    half = np.asarray(EXTENTS) / 2
    on_plane = np.isclose(np.abs(surface.vertices), half, atol=1e-9).any(axis=1)
    assert on_plane.all() and (np.abs(surface.vertices) <= half + 1e-9).all()
    assert np.isclose(trimesh.Trimesh(surface.vertices, surface.faces).area, slab.area)


def test_each_side_of_a_thin_slab_takes_its_own_points(slab: trimesh.Trimesh) -> None:
    """Top points score 1, bottom points 0, 4 mm apart: the top face is 1 and the bottom 0 throughout."""
    samples, heatmap, points = inputs(1.0, 0.0)
    surface = heatmap_surface(slab, samples, heatmap, max_edge=0.005)
    top = surface.vertices[:, 2] > EXTENTS[2] / 2 - 1e-9
    bottom = surface.vertices[:, 2] < -EXTENTS[2] / 2 + 1e-9
    interior_top = top & (np.abs(surface.vertices[:, 0]) < 0.05) & (np.abs(surface.vertices[:, 1]) < 0.02)
    assert np.allclose(surface.score[interior_top], 1.0)
    facing_down = bottom & (surface.normals[:, 2] < -0.5)  # the bottom face's own vertices, not the sides'
    assert facing_down.sum() > 100 and np.allclose(surface.score[facing_down], 0.0)
    # The check can fail: distance alone (the stage's vertex interpolation) mixes the two sides.
    mixed = interpolate_to_vertices(surface.vertices[interior_top], points, heatmap.point_score, 8)
    assert mixed.min() < 0.75


def test_the_region_is_drawn_where_its_points_are(slab: trimesh.Trimesh) -> None:
    samples, heatmap, _ = inputs(0.8, 0.2, region_top_x_below=0.0)
    surface = heatmap_surface(slab, samples, heatmap, max_edge=0.004)
    top = surface.vertices[:, 2] > EXTENTS[2] / 2 - 1e-9
    x = surface.vertices[:, 0]
    spacing = 0.01
    assert (surface.refined[top & (x < -spacing)] > 0).all()
    assert (surface.refined[top & (x > spacing)] == 0).all()
    assert np.allclose(surface.refined[top & (x < -spacing)], 0.8)  # the region's own scores, undiluted
    assert (surface.refined[surface.vertices[:, 2] < -EXTENTS[2] / 2 + 1e-9] == 0).all()
    assert (surface.score >= 0).all() and (surface.score <= 1).all()


def test_bad_inputs_name_the_value(slab: trimesh.Trimesh) -> None:
    samples, heatmap, _ = inputs(1.0, 0.0)
    with pytest.raises(ValueError, match="point_score"):
        heatmap_surface(slab, samples, dataclasses.replace(heatmap, point_score=heatmap.point_score[:-1]))
    with pytest.raises(ValueError, match="max_edge"):
        heatmap_surface(slab, samples, heatmap, max_edge=0.0)
    bad = dataclasses.replace(heatmap, vertex_score=np.zeros(3), vertex_refined=np.zeros(len(slab.vertices)))
    with pytest.raises(ValueError, match="vertex_score"):
        mesh_surface(slab, bad)


def test_longest_edge_bisection_cuts_a_sliver_into_a_row() -> None:
    """A 100 mm x 1 mm sliver: halving the edge length triples the pieces, where splitting every edge
    (trimesh's subdivide_to_size, the reference) quadruples them; same area, plane and orientation."""
    V = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.05, 0.001, 0.0]])
    F = np.array([[0, 1, 2]])
    counts = {}
    for edge in (0.005, 0.0025):
        v, f = bisect_longest_edges(V, F, edge)
        assert np.linalg.norm(v[f[:, [1, 2, 0]]] - v[f], axis=-1).max() <= edge + 1e-12
        counts[edge] = len(f)
        every = trimesh.remesh.subdivide_to_size(V, F, edge, max_iter=30)[1]
        assert len(f) < len(every) / 3
    assert counts[0.0025] / counts[0.005] <= 3.0, counts
    v, f = bisect_longest_edges(V, F, 0.005)
    area = 0.5 * np.linalg.norm(np.cross(v[f][:, 1] - v[f][:, 0], v[f][:, 2] - v[f][:, 0]), axis=1)
    assert np.isclose(area.sum(), 0.5 * 0.1 * 0.001) and np.allclose(v[:, 2], 0.0)
    # Orientation kept: every piece's normal points the way the sliver's does (+z).
    assert (np.cross(v[f][:, 1] - v[f][:, 0], v[f][:, 2] - v[f][:, 0])[:, 2] > 0).all()


def test_the_default_surface_stays_within_its_face_budget() -> None:
    """A can of 4,000 side strips 0.05 mm wide: the default edge grows until the surface fits."""
    can = trimesh.creation.cylinder(radius=0.03, height=0.17, sections=4000)
    points, face_ids = trimesh.sample.sample_surface_even(can, 500, seed=0)
    samples = dataclasses.replace(random_artifact(ApproachSamples), points=np.asarray(points),
                                  normals=np.asarray(can.face_normals[face_ids]))
    n = len(points)
    heatmap = dataclasses.replace(random_artifact(Heatmap), point_score=np.linspace(0, 1, n),
                                  point_refined=np.zeros(n), region=np.zeros(n, dtype=bool))
    surface = heatmap_surface(can, samples, heatmap)
    assert len(can.faces) < len(surface.faces) <= FACE_BUDGET
    assert np.isclose(trimesh.Trimesh(surface.vertices, surface.faces, process=False).area, can.area)
