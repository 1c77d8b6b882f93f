"""Offscreen heatmap figures (pipeline/figures.py) on a real scan and both hands, with stand-in results.

The reach and cluster stages are not needed: :func:`synthetic.synthetic_results` (tests/synthetic.py)
builds plausible ReachMap/Heatmap instances for the object's approach points.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest
from conftest import random_artifact
from grasp_standins import standin_grasps
from PIL import Image
from synthetic import synthetic_results

from pipeline import figures
from pipeline.config import compose
from pipeline.contact_report import GraspContact, grasp_contacts, grasp_joint_values
from pipeline.figures import (
    HEATMAP_BINS,
    REFINED_BINS,
    finger_bodies,
    grasp_caption,
    grasp_views,
    heatmap_face_groups,
    project,
    render_grasp,
    render_heatmap,
)
from pipeline.posed_hand import posed_hand_geoms
from stages.artifacts import ApproachSamples, Grasps, Heatmap, ReachMap, SimResults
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
    """Stand-in results whose full heatmap ramps along x, on the vertices and on the approach points."""
    reach, heatmap = synthetic_results(obj, hand, samples, seed=1)
    x = np.asarray(samples.points)[:, 0]
    return reach, dataclasses.replace(heatmap, vertex_score=ramp(obj), point_score=(x - x.min()) / np.ptp(x))


def test_heatmap_figure_shows_heatmap_region_and_hand(
    scan: tuple[ObjectModel, ApproachSamples], hand: HandModel, tmp_path: Path
) -> None:
    obj, samples = scan
    reach, heatmap = results(obj, hand, samples)
    assert heatmap.region.any()
    path = render_heatmap(obj, heatmap, tmp_path / "sub" / "heatmap.png", samples=samples, reach=reach, hand=hand)
    assert path == tmp_path / "sub" / "heatmap.png" and path.is_file()
    assert Image.open(path).size == (1200, 600)
    img = load_rgb(path)
    assert img.std() > 20, "the figure is blank"
    view = views(img)
    n = view.shape[0] * view.shape[1]
    assert red_pixels(view) > 0.002 * n, "the selected region is not drawn in red"
    assert blue_pixels(view) > 0.02 * n, "the heatmap is not drawn in blue"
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


# ----------------------------------------------------------------------------------------------
# The grasp figure


def orange_pixels(img: np.ndarray) -> int:
    """Pixels of the functional finger's orange (red over green over blue, both steps large)."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.sum((r > g + 45) & (g > b + 45)))


def grasp_case(obj: ObjectModel, hand: HandModel, samples: ApproachSamples) -> tuple[Heatmap, Grasps]:
    reach, heatmap = results(obj, hand, samples)
    return heatmap, standin_grasps(obj, hand, reach)


def test_grasp_figure_draws_the_heatmap_from_the_approach_points(
    scan: tuple[ObjectModel, ApproachSamples], shadow: HandModel, tmp_path: Path
) -> None:
    """With ``samples`` the grasp figure colours the subdivided surface from the points: red where the region's
    points are even when the per-vertex arrays say nothing (zeroed here), none without a region."""
    obj, samples = scan
    heatmap, grasps = grasp_case(obj, shadow, samples)
    assert heatmap.region.any()
    points_only = dataclasses.replace(heatmap, vertex_refined=np.zeros_like(heatmap.vertex_refined))
    kwargs = {"samples": samples, "n_views": 1, "width": 400, "height": 300, "show_hand": False}
    with_region = load_rgb(render_grasp(obj, shadow, grasps, tmp_path / "region.png", heatmap=points_only, **kwargs))
    # The check can fail: from the vertex arrays alone the same heatmap has no red.
    kwargs_vertices = {k: v for k, v in kwargs.items() if k != "samples"}
    vertices = load_rgb(render_grasp(obj, shadow, grasps, tmp_path / "vertices.png", heatmap=points_only,
                                     **kwargs_vertices))
    assert red_pixels(vertices[56:]) == 0
    without = load_rgb(render_grasp(obj, shadow, grasps, tmp_path / "none.png", heatmap=no_region(heatmap), **kwargs))
    assert red_pixels(with_region[56:]) > 0 and red_pixels(without[56:]) == 0
    assert blue_pixels(without[56:]) > 0.01 * without[56:, :, 0].size


def test_grasp_figure_draws_the_posed_hand_where_it_is(
    scan: tuple[ObjectModel, ApproachSamples], hand: HandModel, tmp_path: Path
) -> None:
    obj, samples = scan
    heatmap, grasps = grasp_case(obj, hand, samples)
    width, height = 900, 400
    posed = render_grasp(obj, hand, grasps, tmp_path / "sub" / "grasp.png", heatmap=heatmap, width=width, height=height)
    bare = render_grasp(obj, hand, grasps, tmp_path / "bare.png", heatmap=heatmap, width=width, height=height,
                        show_hand=False)
    assert posed == tmp_path / "sub" / "grasp.png"
    assert Image.open(posed).size == (width, height) and Image.open(bare).size == (width, height)
    a, b = load_rgb(posed), load_rgb(bare)
    assert a.std() > 20 and b.std() > 20, "blank figure"
    band = max(56, height // 6)
    assert a[:band].std() > 10, "no caption"
    assert np.array_equal(a[:band], b[:band]), "the caption does not depend on drawing the hand"
    assert blue_pixels(b[band:]) > 0.005 * b[band:, :, 0].size, "the heatmap is not drawn"
    assert orange_pixels(a[band:]) > 50 and orange_pixels(b[band:]) == 0, "the functional finger is not drawn"

    # Where the pixels changed, the hand is: the changed pixels' centre lies among the projected geoms.
    i = grasps.best_index()
    geoms = posed_hand_geoms(hand, grasp_joint_values(hand, grasps, i), grasps.T_object_palm[i])
    bodies = finger_bodies(hand, grasps.finger)
    view_w, view_h = width // 3, height - band
    views = grasp_views(obj, geoms, [g.body in bodies for g in geoms], 3, view_w / view_h)
    centres = np.array([g.T[:3, 3] for g in geoms])
    hits: list[float] = []
    for k, view in enumerate(views[:2]):  # the whole-hand views (the close-up crops the hand)
        crop = slice(band, height), slice(k * view_w, (k + 1) * view_w)
        changed = np.abs(a[crop] - b[crop]).max(axis=2) > 30
        assert changed.mean() > 0.01, f"view {k}: the hand is not drawn"
        rows, cols = np.nonzero(changed)
        uv = project(view, centres, view_w, view_h)
        lo, hi = uv.min(axis=0) - 0.1 * view_w, uv.max(axis=0) + 0.1 * view_w
        assert lo[0] <= cols.mean() <= hi[0] and lo[1] <= rows.mean() <= hi[1], f"view {k}: hand drawn elsewhere"
        # Nearly every geom centre projects onto changed pixels (the rest are hidden behind the object).
        c, r = np.round(uv).astype(int).T
        inside = (c >= 0) & (c < view_w) & (r >= 0) & (r < view_h)
        hit = [changed[max(0, y - 2) : y + 3, max(0, x - 2) : x + 3].any() for x, y in zip(c[inside], r[inside], strict=True)]
        hits.append(float(np.mean(hit)))
    assert np.mean(hits) > 0.75 and min(hits) > 0.5, f"share of geom centres on the drawn hand: {hits}"

    # Another grasp (another placement) draws another hand.
    other = load_rgb(render_grasp(obj, hand, grasps, tmp_path / "other.png", heatmap=heatmap, index=0,
                                  width=width, height=height))
    assert (np.abs(other[band:] - a[band:]).max(axis=2) > 30).mean() > 0.005


def magenta_pixels(img: np.ndarray) -> int:
    """Pixels of the contact marks' magenta (:data:`pipeline.figures.CONTACT_RGBA`, shaded)."""
    r, g, b = img[..., 0].astype(int), img[..., 1].astype(int), img[..., 2].astype(int)
    return int(np.sum((r > g + 60) & (b > g + 40) & (g < 60)))


def test_grasp_figure_marks_the_contacts_the_object_does_not_hide(
    scan: tuple[ObjectModel, ApproachSamples], shadow: HandModel, tmp_path: Path
) -> None:
    obj, samples = scan
    heatmap, grasps = grasp_case(obj, shadow, samples)
    i = grasps.best_index()
    contacts = grasp_contacts(shadow, samples, grasps, i, 0.002)
    assert contacts, "the stand-in grasp's palm sits on the surface: it touches"
    width, height = 500, 400
    band = max(56, height // 6)
    kwargs = {"heatmap": heatmap, "samples": samples, "n_views": 1, "width": width, "height": height}
    marked = load_rgb(render_grasp(obj, shadow, grasps, tmp_path / "marked.png", contacts=contacts, **kwargs))
    plain = load_rgb(render_grasp(obj, shadow, grasps, tmp_path / "plain.png", **kwargs))
    assert magenta_pixels(plain[band:]) == 0 and magenta_pixels(marked[band:]) > 30
    # The marks show through the hand (the links that touch lie over them) but not through the object: a
    # contact on the vertex nearest the camera shows, one on the farthest does not.
    geoms = posed_hand_geoms(shadow, grasp_joint_values(shadow, grasps, i), grasps.T_object_palm[i])
    bodies = finger_bodies(shadow, grasps.finger)
    view = grasp_views(obj, geoms, [g.body in bodies for g in geoms], 1, width / (height - band))[0]
    depth = (obj.mesh.vertices - view.position) @ -view.R[:, 2]
    for k, visible in ((int(np.argmin(depth)), True), (int(np.argmax(depth)), False)):
        v, n = obj.mesh.vertices[k], obj.mesh.vertex_normals[k]
        mark = GraspContact("palm", None, "palm", v, -n, 0.0, 0)
        img = load_rgb(render_grasp(obj, shadow, grasps, tmp_path / f"v{k}.png", contacts=[mark], **kwargs))
        assert (magenta_pixels(img[band:]) > 5) == visible, f"vertex {k}: visible {visible}"


def test_grasp_caption_reports_metrics_and_verdicts(
    scan: tuple[ObjectModel, ApproachSamples], shadow: HandModel
) -> None:
    obj, samples = scan
    _, grasps = grasp_case(obj, shadow, samples)
    i = grasps.best_index()
    assert i == 3 and grasps.success[i]
    title, metrics, verdict = grasp_caption(obj, shadow, grasps, i)
    assert obj.name in title and shadow.name in title and f"functional finger {grasps.finger}" in title
    assert "attempt 1, rank 0" in title
    assert f"E {grasps.energy[i]:.2f} = 0.75/0.20/0.05" in metrics
    assert f"contact {grasps.energy_contact[i]:.2f}" in metrics and f"palm {grasps.energy_palm[i]:.2f}" in metrics
    assert "pad 2.0 mm / 11 deg" in metrics and "penetration 0.8 mm" in metrics
    assert "epsilon 0.120 (holding 0.080)" in metrics
    assert verdict.startswith("FUNCTIONAL GRASP") and "functional grasp in 1/2 attempt(s)" in verdict
    off = grasp_caption(obj, shadow, grasps, 0)[2]
    assert off.startswith("NOT a functional grasp") and "pad off the part" in off and "force closure" in off
    no_closure = grasp_caption(obj, shadow, grasps, 2)[2]
    assert "pad off" not in no_closure and "without force closure" in no_closure
    # With simulation results, the simulation's verdict of the same row.
    g = len(grasps.energy)
    sim = dataclasses.replace(
        random_artifact(SimResults), passed=np.arange(g) == i, rejected=np.arange(g) == 0,
        lift_ok=np.ones(g, bool), press_ok=np.arange(g) != 2, disturb_ok=np.arange(g) == i,
    )
    assert grasp_caption(obj, shadow, grasps, i, sim)[2].endswith(
        "simulation: passed (lift ok, press ok, disturb ok)")
    assert grasp_caption(obj, shadow, grasps, 2, sim)[2].endswith(
        "simulation: failed (lift ok, press failed, disturb failed)")
    assert grasp_caption(obj, shadow, grasps, 0, sim)[2].endswith("simulation: rejected (initial penetration)")


def test_render_grasp_rejects_bad_input(
    scan: tuple[ObjectModel, ApproachSamples], shadow: HandModel, tmp_path: Path
) -> None:
    obj, samples = scan
    heatmap, grasps = grasp_case(obj, shadow, samples)
    barrett = HandModel.load(compose(["+hand=barrett"])["hand"]["metadata"])
    out = tmp_path / "x.png"
    with pytest.raises(ValueError, match="hand"):
        render_grasp(obj, barrett, grasps, out)
    with pytest.raises(ValueError, match="index 99"):
        render_grasp(obj, shadow, grasps, out, index=99)
    with pytest.raises(ValueError, match="vertex_score"):
        render_grasp(obj, shadow, grasps, out, heatmap=dataclasses.replace(heatmap, vertex_score=ramp(obj)[:-1]))
    with pytest.raises(ValueError, match="object"):
        render_grasp(obj, shadow, dataclasses.replace(grasps, object_name="other"), out)
    assert not out.exists()
    # Without a heatmap the object is drawn plain (no red region; the orange hand left out), with one view.
    img = load_rgb(render_grasp(obj, shadow, grasps, out, n_views=1, width=400, height=300, show_hand=False))
    assert Image.open(out).size == (400, 300) and red_pixels(img[56:]) == 0 and img.std() > 20


def test_finger_bodies_are_what_the_finger_moves(hand: HandModel) -> None:
    lo, hi = hand.q_lower.numpy(), hand.q_upper.numpy()
    q0 = np.clip(np.zeros(hand.n_joints), lo, hi)
    base = posed_hand_geoms(hand, q0, np.eye(4))
    for finger, spec in hand.meta.fingers.items():
        bodies = finger_bodies(hand, finger)
        q = q0.copy()
        for name in spec.joints:
            j = hand.joint_names.index(name)
            q[j] = lo[j] + 0.7 * (hi[j] - lo[j]) if abs(q0[j] - hi[j]) > 0.1 else lo[j]
        moved = {g.name for g, m in zip(base, posed_hand_geoms(hand, q, np.eye(4)), strict=True)
                 if not np.allclose(g.T, m.T)}
        assert moved and moved == {g.name for g in base if g.body in bodies}, finger
    with pytest.raises(ValueError, match="not a finger"):
        finger_bodies(hand, "sixth")


def test_grasp_joints_are_matched_by_name(scan: tuple[ObjectModel, ApproachSamples], shadow: HandModel) -> None:
    obj, samples = scan
    _, grasps = grasp_case(obj, shadow, samples)
    perm = np.random.default_rng(0).permutation(shadow.n_joints)
    shuffled = dataclasses.replace(
        grasps, joints=grasps.joints[:, perm], joint_names=[grasps.joint_names[k] for k in perm]
    )
    for i in range(len(grasps.energy)):
        assert np.array_equal(grasp_joint_values(shadow, shuffled, i), grasps.joints[i])
    with pytest.raises(ValueError, match="not the joints"):
        grasp_joint_values(shadow, dataclasses.replace(grasps, joint_names=["a"] * shadow.n_joints), 0)
