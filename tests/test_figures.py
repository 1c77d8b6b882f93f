"""Offscreen heatmap figures (pipeline/figures.py) on a real scan and both hands, with stand-in results.

The reach and cluster stages are not needed: :func:`synthetic.synthetic_results` (tests/synthetic.py)
builds plausible ReachMap/Heatmap instances for the object's approach points.
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest
from PIL import Image
from synthetic import synthetic_results

from pipeline import figures
from pipeline.config import compose
from pipeline.figures import (
    HEATMAP_BINS,
    REFINED_BINS,
    best_point,
    hand_joint_values,
    heatmap_face_groups,
    posed_hand_geoms,
    render_heatmap,
)
from stages.artifacts import ApproachSamples, Heatmap, ReachMap
from stages.hand_model import HandModel
from stages.object_model import ObjectModel

#: Rows above this fraction of the height hold the title and legend; below are the views.
LEGEND_FRACTION = 0.15


@pytest.fixture(scope="module", params=["shadow", "barrett"])
def hand(request: pytest.FixtureRequest) -> HandModel:
    return HandModel.load(compose([f"+hand={request.param}"])["hand"]["metadata"])


@pytest.fixture(scope="module")
def shadow() -> HandModel:
    return HandModel.load(compose(["+hand=shadow"])["hand"]["metadata"])


def ramp(obj: ObjectModel) -> np.ndarray:
    """A heatmap over the vertices running 0..1 along the object's x axis (deep blue on one end)."""
    x = np.asarray(obj.mesh.vertices)[:, 0]
    return (x - x.min()) / (x.max() - x.min())


def no_region(heatmap: Heatmap) -> Heatmap:
    """The heatmap without a selected region (refined scores all 0)."""
    return dataclasses.replace(
        heatmap,
        point_refined=np.zeros_like(heatmap.point_refined),
        vertex_refined=np.zeros_like(heatmap.vertex_refined),
        region=np.zeros_like(heatmap.region),
    )


def load_rgb(path: Path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB")).astype(np.int32)


def views(img: np.ndarray) -> np.ndarray:
    return img[int(LEGEND_FRACTION * img.shape[0]) :]


def red_pixels(img: np.ndarray) -> int:
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.sum((r > g + 70) & (r > b + 70)))


def blue_pixels(img: np.ndarray) -> int:
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.sum((b > r + 60) & (b > g + 30)))


def grey_pixels(img: np.ndarray) -> int:
    """Neutral mid-grey pixels (the translucent hand over the white background)."""
    spread = img.max(axis=2) - img.min(axis=2)
    mean = img.mean(axis=2)
    return int(np.sum((spread < 8) & (mean > 90) & (mean < 235)))


def results(obj: ObjectModel, hand: HandModel, samples: ApproachSamples) -> tuple[ReachMap, Heatmap]:
    reach, heatmap = synthetic_results(obj, hand, samples, seed=1)
    return reach, dataclasses.replace(heatmap, vertex_score=ramp(obj))


def test_heatmap_figure_shows_heatmap_region_and_hand(
    scan: tuple[ObjectModel, ApproachSamples], hand: HandModel, tmp_path: Path
) -> None:
    obj, samples = scan
    reach, heatmap = results(obj, hand, samples)
    assert heatmap.region.any()
    start = time.perf_counter()
    path = render_heatmap(obj, heatmap, tmp_path / "sub" / "heatmap.png", samples=samples, reach=reach, hand=hand)
    elapsed = time.perf_counter() - start
    assert path == tmp_path / "sub" / "heatmap.png" and path.is_file()
    assert Image.open(path).size == (1200, 600)
    img = load_rgb(path)
    assert img.std() > 20, "the figure is blank"
    view = views(img)
    n = view.shape[0] * view.shape[1]
    assert red_pixels(view) > 0.002 * n, "the selected region is not drawn in red"
    assert blue_pixels(view) > 0.02 * n, "the heatmap is not drawn in blue"
    assert elapsed < 10.0, f"rendering took {elapsed:.1f} s"
    # Both views show the object: neither half is background only.
    half = view.shape[1] // 2
    assert view[:, :half].std() > 15 and view[:, half:].std() > 15


def test_no_region_gives_no_red(scan: tuple[ObjectModel, ApproachSamples], shadow: HandModel, tmp_path: Path) -> None:
    obj, samples = scan
    reach, heatmap = results(obj, shadow, samples)
    empty = no_region(heatmap)
    img = load_rgb(render_heatmap(obj, empty, tmp_path / "empty.png", samples=samples, reach=reach, hand=shadow))
    assert red_pixels(img) == 0, "red drawn although no region is selected"
    assert blue_pixels(views(img)) > 0.02 * views(img)[..., 0].size
    # The same heatmap with its region does draw red: the check above can fail.
    img = load_rgb(render_heatmap(obj, heatmap, tmp_path / "full.png", samples=samples))
    assert red_pixels(views(img)) > 0


def test_hand_is_drawn_and_size_is_honoured(
    scan: tuple[ObjectModel, ApproachSamples], shadow: HandModel, tmp_path: Path
) -> None:
    obj, samples = scan
    reach, heatmap = results(obj, shadow, samples)
    bare = render_heatmap(obj, heatmap, tmp_path / "bare.png", width=800, height=400)
    posed = render_heatmap(obj, heatmap, tmp_path / "hand.png", reach=reach, hand=shadow, width=800, height=400)
    assert Image.open(bare).size == (800, 400) and Image.open(posed).size == (800, 400)
    a, b = views(load_rgb(bare)), views(load_rgb(posed))
    assert grey_pixels(b) > grey_pixels(a) + 0.01 * a[..., 0].size, "the hand is not drawn"


def test_rendering_leaves_the_environment_alone(
    scan: tuple[ObjectModel, ApproachSamples], tmp_path: Path
) -> None:
    """Child processes (the CLI) must not inherit MUJOCO_GL=egl: PyOpenGL would log to their stdout."""
    obj, samples = scan
    before = {key: os.environ.get(key) for key in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    heatmap = Heatmap(
        point_score=np.zeros(len(samples.points)),
        point_refined=np.zeros(len(samples.points)),
        labels=np.full(len(samples.points), -1, dtype=np.int32),
        region=np.zeros(len(samples.points), dtype=bool),
        vertex_score=ramp(obj),
        vertex_refined=np.zeros(len(obj.mesh.vertices)),
        selected=-1,
        cluster_sizes=[],
        cluster_mean_scores=[],
        clustered=False,
        object_name=obj.name,
        hand_name="none",
        finger="ff",
    )
    render_heatmap(obj, heatmap, tmp_path / "env.png", width=300, height=200)
    assert {key: os.environ.get(key) for key in before} == before
    assert figures._ENV_BEFORE["MUJOCO_GL"] == os.environ.get("MUJOCO_GL")


def test_face_groups_partition_the_mesh(scan: tuple[ObjectModel, ApproachSamples], shadow: HandModel) -> None:
    obj, samples = scan
    _, heatmap = results(obj, shadow, samples)
    faces = np.asarray(obj.mesh.faces)
    groups = heatmap_face_groups(faces, heatmap.vertex_score, heatmap.vertex_refined)
    ids = np.concatenate([g.faces for g in groups])
    assert np.array_equal(np.sort(ids), np.arange(len(faces))), "every face in exactly one group"
    assert len(groups) <= HEATMAP_BINS + REFINED_BINS
    red = np.concatenate([g.faces for g in groups if g.refined])
    expected = np.nonzero(heatmap.vertex_refined[faces].mean(axis=1) > 0)[0]
    assert np.array_equal(np.sort(red), expected)
    blue = [g for g in groups if not g.refined]
    # Deeper blue (less red) for higher scores, in bin order.
    assert [g.rgba[0] for g in blue] == sorted((g.rgba[0] for g in blue), reverse=True)
    assert all(g.rgba[2] > g.rgba[0] for g in blue) and all(g.rgba[0] > g.rgba[2] for g in groups if g.refined)


def test_tiny_colour_bin_still_renders(scan: tuple[ObjectModel, ApproachSamples], tmp_path: Path) -> None:
    """A bin of one triangle (3 vertices) needs padding: MuJoCo meshes need 4 vertices."""
    obj, samples = scan
    faces = np.asarray(obj.mesh.faces)
    refined = np.zeros(len(obj.mesh.vertices))
    refined[faces[0]] = 1.0  # face 0 alone has mean 1 (top red bin); its neighbours fall in lower bins
    heatmap = Heatmap(
        point_score=np.zeros(len(samples.points)),
        point_refined=np.zeros(len(samples.points)),
        labels=np.full(len(samples.points), -1, dtype=np.int32),
        region=np.zeros(len(samples.points), dtype=bool),
        vertex_score=ramp(obj),
        vertex_refined=refined,
        selected=-1,
        cluster_sizes=[],
        cluster_mean_scores=[],
        clustered=False,
        object_name=obj.name,
        hand_name="none",
        finger="ff",
    )
    groups = heatmap_face_groups(faces, heatmap.vertex_score, heatmap.vertex_refined)
    assert any(g.refined and len(g.faces) == 1 for g in groups)
    path = render_heatmap(obj, heatmap, tmp_path / "tiny.png", width=400, height=300)
    assert Image.open(path).size == (400, 300)


def test_mismatched_heatmap_is_rejected(scan: tuple[ObjectModel, ApproachSamples], shadow: HandModel) -> None:
    obj, samples = scan
    _, heatmap = results(obj, shadow, samples)
    bad = dataclasses.replace(heatmap, vertex_score=heatmap.vertex_score[:-1])
    with pytest.raises(ValueError, match="vertex_score"):
        render_heatmap(obj, bad, "unused.png")


def test_posed_geoms_follow_palm_and_joints(
    scan: tuple[ObjectModel, ApproachSamples], hand: HandModel
) -> None:
    obj, samples = scan
    reach, heatmap = results(obj, hand, samples)
    i = best_point(heatmap, reach)
    assert i is not None and heatmap.point_refined[i] == heatmap.point_refined.max() > 0
    q = hand_joint_values(hand, reach, i)
    chain = [hand.joint_names.index(n) for n in reach.joint_names]
    assert np.allclose(q[chain], reach.finger_joints[i])
    lo, hi = hand.q_lower.numpy(), hand.q_upper.numpy()
    assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)

    T = np.asarray(reach.T_object_palm[i])
    local = posed_hand_geoms(hand, q, np.eye(4))
    placed = posed_hand_geoms(hand, q, T)
    assert len(local) == len(placed) > 0
    for a, b in zip(local, placed, strict=True):
        assert np.allclose(T @ a.T, b.T)
    # The palm body's own geoms sit where the model puts them (palm = model root at the origin).
    model = hand.mj_model
    palm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, hand.meta.palm.body)
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == palm:
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
            (geom,) = [x for x in local if x.name == name]
            assert np.allclose(geom.T[:3, 3], model.geom_pos[g])
    # Moving the functional finger moves its geoms and nothing else.
    q2 = q.copy()
    q2[chain[-1]] = lo[chain[-1]] if abs(q[chain[-1]] - lo[chain[-1]]) > 0.2 else hi[chain[-1]]
    moved = [not np.allclose(a.T, b.T) for a, b in zip(local, posed_hand_geoms(hand, q2, np.eye(4)), strict=True)]
    assert 0 < sum(moved) < len(moved)
    # The stand-in placement puts the palm's contact point on the approach point, facing it.
    contact = T[:3, :3] @ hand.palm_point.numpy() + T[:3, 3]
    n = samples.normals[i] / np.linalg.norm(samples.normals[i])
    assert np.allclose(contact, samples.points[i] + hand.meta.palm.standoff * n, atol=1e-9)
    assert np.allclose(T[:3, :3] @ hand.palm_approach.numpy(), -n, atol=1e-9)
