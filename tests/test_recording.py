"""Rerun recordings (pipeline/recording.py), read back with rerun.chunk.RrdReader (rerun-sdk 0.41)."""

from __future__ import annotations

import dataclasses
from collections import defaultdict
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pyarrow as pa
import pytest
import trimesh
from grasp_standins import standin_grasps
from rerun.chunk import RrdReader
from synthetic import synthetic_results

from pipeline.config import compose
from pipeline.contact_report import grasp_contacts, grasp_joint_values
from pipeline.figures import (
    BLUE_HIGH,
    BLUE_LOW,
    color_scale,
    finger_bodies,
    grasp_caption,
    heatmap_face_groups,
)
from pipeline.heatmap_surface import heatmap_surface
from pipeline.posed_hand import hand_joint_values, posed_hand_geoms
from pipeline.recording import (
    GRASP_TIMELINE,
    MAX_GRASPS,
    TRACE_TIMELINE,
    energy_entity,
    grasp_order,
    placement_order,
    record_heatmap,
)
from stages.artifacts import ApproachSamples, Heatmap, ReachMap
from stages.hand_model import HandModel
from stages.object_model import ObjectModel

Case = tuple[ObjectModel, ApproachSamples, HandModel, ReachMap, Heatmap]


@pytest.fixture(scope="module", params=["shadow", "barrett"])
def case(request: pytest.FixtureRequest, scan: tuple[ObjectModel, ApproachSamples]) -> Case:
    obj, samples = scan
    hand = HandModel.load(compose([f"+hand={request.param}"])["hand"]["metadata"])
    reach, heatmap = synthetic_results(obj, hand, samples, seed=2)
    return obj, samples, hand, reach, heatmap


def read(path: Path) -> dict[str, pa.Table]:
    """Entity path -> all its rows (chunks concatenated; columns a chunk lacks are null) of the file's recording."""
    reader = RrdReader(path)
    assert len(reader.recordings()) == 1
    batches: dict[str, list[pa.RecordBatch]] = defaultdict(list)
    for chunk in reader.stream().to_chunks():
        batches[chunk.entity_path].append(chunk.to_record_batch())
    return {
        entity: pa.concat_tables([pa.Table.from_batches([x]) for x in b], promote_options="default")
        for entity, b in batches.items()
    }


def row_at(table: pa.Table, column: str, point: int, timeline: str = "point") -> Any:
    """The value of ``column`` in the row logged at ``point`` on ``timeline``."""
    index = table.column(timeline).to_pylist().index(point)
    return table.column(column)[index].as_py()


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def unpack_rgba(packed: list[int]) -> np.ndarray:
    """(n, 4) uint8 of rerun's packed 0xRRGGBBAA colours."""
    v = np.asarray(packed, dtype=np.uint32)
    return np.stack([(v >> 24) & 255, (v >> 16) & 255, (v >> 8) & 255, v & 255], axis=1).astype(np.int64)


def test_recording_holds_object_points_and_placements(case: Case, tmp_path: Path) -> None:
    obj, samples, hand, reach, heatmap = case
    path = record_heatmap(tmp_path / "run" / "heatmap.rrd", obj, samples, reach, heatmap, hand)
    assert path == tmp_path / "run" / "heatmap.rrd"
    assert sorted(p.name for p in path.parent.iterdir()) == ["heatmap.rrd"], "wrote something else"
    assert path.read_bytes()[:4] == b"RRF2" and path.stat().st_size > 10_000
    tables = read(path)
    for entity in (
        "/object/heatmap",
        "/object/refined",
        "/object/functional_point",
        "/object/function_direction",
        "/points",
        "/normals",
        "/summary/reach",
        "/summary/cluster",
        "/placement/palm",
        "/placement/palm/hand/capsules",
        "/placement/point",
        "/placement/info",
    ):
        assert entity in tables, f"{entity} missing; have {sorted(tables)}"
    assert tables["/summary/reach"].column("TextLog:text")[0].as_py() == [reach.summary()]

    # One placement per reachable point (fewer than 200 here), on timeline steps 0..n-1.
    n = int(reach.reachable.sum())
    assert 0 < n < 200
    for entity in ("/placement/palm", "/placement/palm/hand/capsules", "/placement/point"):
        assert sorted(tables[entity].column("point").to_pylist()) == list(range(n)), entity

    # The approach points: all N, unreachable ones grey.
    positions = np.array(tables["/points"].column("Points3D:positions")[0].as_py())
    assert np.allclose(positions, samples.points, atol=1e-6)
    colors = unpack_rgba(tables["/points"].column("Points3D:colors")[0].as_py())
    grey = (colors[:, 0] == colors[:, 1]) & (colors[:, 1] == colors[:, 2])
    assert np.array_equal(grey, ~reach.reachable)

    # The heatmap mesh is the subdivided display surface, in the blue scale of its scores.
    surface = heatmap_surface(obj.mesh, samples, heatmap)
    mesh = tables["/object/heatmap"]
    positions = np.array(mesh.column("Mesh3D:vertex_positions")[0].as_py())
    assert len(positions) == len(surface.vertices) >= len(obj.mesh.vertices)
    assert np.allclose(positions, surface.vertices, atol=1e-6)
    got = unpack_rgba(mesh.column("Mesh3D:vertex_colors")[0].as_py())[:, :3]
    want = np.round(255 * color_scale(surface.score, BLUE_LOW, BLUE_HIGH)).astype(np.int64)
    assert np.array_equal(got, want)
    red = unpack_rgba(tables["/object/refined"].column("Mesh3D:vertex_colors")[0].as_py())
    inside = surface.refined > 0
    assert inside.any() and np.all(red[inside, 0] > red[inside, 2] + 60)
    assert np.all(red[~inside, 0] == red[~inside, 2])


def test_placement_geoms_match_mujoco(case: Case, tmp_path: Path) -> None:
    """Palm pose and capsules read back from the file put each capsule where MuJoCo's kinematics does."""
    obj, samples, hand, reach, heatmap = case
    tables = read(record_heatmap(tmp_path / "h.rrd", obj, samples, reach, heatmap, hand))
    order = placement_order(reach)
    assert np.all(np.diff(reach.score_normalised[order]) <= 0), "placements by descending score"
    for k in (0, len(order) - 1):
        i = int(order[k])
        T = np.eye(4)
        (T[:3, 3],) = row_at(tables["/placement/palm"], "Transform3D:translation", k)
        (mat,) = row_at(tables["/placement/palm"], "Transform3D:mat3x3", k)
        T[:3, :3] = np.reshape(mat, (3, 3)).T
        assert np.allclose(T, reach.T_object_palm[i], atol=1e-5), "palm pose (rerun mat3x3 is column-major)"
        caps = tables["/placement/palm/hand/capsules"]
        starts = np.array(row_at(caps, "Capsules3D:translations", k))
        quats = np.array(row_at(caps, "Capsules3D:quaternions", k))
        lengths = np.array(row_at(caps, "Capsules3D:lengths", k))
        names = row_at(caps, "Capsules3D:labels", k)
        truth = {g.name: g for g in posed_hand_geoms(hand, hand_joint_values(hand, reach, i), reach.T_object_palm[i])}
        for start, quat, length, name in zip(starts, quats, lengths, names, strict=True):
            R = quat_xyzw_to_matrix(quat)
            center = T[:3, :3] @ (start + R[:, 2] * length / 2) + T[:3, 3]
            axis = T[:3, :3] @ R[:, 2]
            g = truth[name]
            assert np.allclose(center, g.T[:3, 3], atol=1e-5), name
            assert np.allclose(axis, g.T[:3, 2], atol=1e-5), name
            assert length == pytest.approx(2 * g.size[1], abs=1e-6)


def test_placements_are_limited_and_recordings_are_separate(
    scan: tuple[ObjectModel, ApproachSamples], tmp_path: Path
) -> None:
    obj, samples = scan
    hand = HandModel.load(compose(["+hand=barrett"])["hand"]["metadata"])
    reach, heatmap = synthetic_results(obj, hand, samples, reachable_fraction=0.9, seed=3)
    assert reach.reachable.sum() > 200
    a = record_heatmap(tmp_path / "a.rrd", obj, samples, reach, heatmap, hand)
    b = record_heatmap(tmp_path / "b.rrd", obj, samples, reach, heatmap, hand, max_placements=7)
    ta, tb = read(a), read(b)
    assert sorted(ta["/placement/palm"].column("point").to_pylist()) == list(range(200))
    assert sorted(tb["/placement/palm"].column("point").to_pylist()) == list(range(7))
    assert "/placement/palm/hand/cylinders" in ta and "/placement/palm/hand/boxes" in ta  # Barrett's palm
    assert RrdReader(a).recordings()[0].recording_id != RrdReader(b).recordings()[0].recording_id


def test_mismatched_inputs_are_rejected(case: Case, tmp_path: Path) -> None:
    obj, samples, hand, reach, heatmap = case
    bad = dataclasses.replace(heatmap, point_score=heatmap.point_score[:-1])
    with pytest.raises(ValueError, match="point_score"):
        record_heatmap(tmp_path / "x.rrd", obj, samples, reach, bad, hand)
    assert not (tmp_path / "x.rrd").exists()


# ----------------------------------------------------------------------------------------------
# Plan results: annealing traces and the best grasps


def test_recording_holds_annealing_traces_and_best_grasps(case: Case, tmp_path: Path) -> None:
    obj, samples, hand, reach, heatmap = case
    grasps = standin_grasps(obj, hand, reach, attempts=2, chains=5, seed=4)
    path = record_heatmap(tmp_path / "plan.rrd", obj, samples, reach, heatmap, hand, grasps=grasps)
    tables = read(path)

    # Each chain's energy series equals trace_energy over the rounds it had a legal state.
    trace, rounds = grasps.trace_energy, grasps.trace_round
    assert np.isnan(trace).any() and np.isfinite(trace).any()
    for a in range(trace.shape[0]):
        for c in range(trace.shape[1]):
            table = tables["/" + energy_entity(a, c)]
            assert energy_entity(a, c) == f"plan/attempt_{a}/chain_{c}/energy"
            values = table.column("Scalars:scalars").to_pylist()
            rows = [k for k, v in enumerate(values) if v is not None]
            got_rounds = np.array([table.column(TRACE_TIMELINE)[k].as_py() for k in rows])
            got = np.array([values[k][0] for k in rows])
            ok = np.isfinite(trace[a, c])
            assert np.array_equal(got_rounds, rounds[ok]), (a, c)
            assert np.array_equal(got, trace[a, c, ok].astype(np.float64)), (a, c)
            names = [v for v in table.column("SeriesLines:names").to_pylist() if v is not None]
            assert names == [[f"attempt {a} chain {c}"]]
    assert "/plan/attempt_2/chain_0/energy" not in tables and "/plan/attempt_0/chain_5/energy" not in tables

    # The best grasps on the timeline 'grasp', the shown grasp first, posed as the plan says.
    order = grasp_order(grasps)
    n = len(grasps.energy)
    assert order[0] == grasps.best_index() and sorted(order.tolist()) == list(range(n)) and n <= MAX_GRASPS
    palm = tables["/grasp/palm"]
    assert sorted(palm.column(GRASP_TIMELINE).to_pylist()) == list(range(n))
    bodies = finger_bodies(hand, grasps.finger)
    for k in (0, n - 1):
        i = int(order[k])
        T = np.eye(4)
        (T[:3, 3],) = row_at(palm, "Transform3D:translation", k, GRASP_TIMELINE)
        (mat,) = row_at(palm, "Transform3D:mat3x3", k, GRASP_TIMELINE)
        T[:3, :3] = np.reshape(mat, (3, 3)).T
        assert np.allclose(T, grasps.T_object_palm[i], atol=1e-5)
        truth = posed_hand_geoms(hand, grasp_joint_values(hand, grasps, i), grasps.T_object_palm[i])
        finger = {g.name: g for g in truth if g.body in bodies}
        caps = tables["/grasp/palm/finger/capsules"]
        starts = np.array(row_at(caps, "Capsules3D:translations", k, GRASP_TIMELINE))
        quats = np.array(row_at(caps, "Capsules3D:quaternions", k, GRASP_TIMELINE))
        lengths = np.array(row_at(caps, "Capsules3D:lengths", k, GRASP_TIMELINE))
        names = row_at(caps, "Capsules3D:labels", k, GRASP_TIMELINE)
        assert sorted(names) == sorted(nm for nm, g in finger.items() if g.type == mujoco.mjtGeom.mjGEOM_CAPSULE)
        for start, quat, length, name in zip(starts, quats, lengths, names, strict=True):
            centre = T[:3, :3] @ (start + quat_xyzw_to_matrix(quat)[:, 2] * length / 2) + T[:3, 3]
            assert np.allclose(centre, finger[name].T[:3, 3], atol=1e-5), name
        info = row_at(tables["/grasp/info"], "TextLog:text", k, GRASP_TIMELINE)
        assert info == ["; ".join(grasp_caption(obj, hand, grasps, i))]
    assert tables["/summary/plan"].column("TextLog:text")[0].as_py() == [grasps.summary()]

    # The combined object mesh has the figures' colours: the selected region's faces red.
    mesh = tables["/object/combined"]
    colors = unpack_rgba(mesh.column("Mesh3D:vertex_colors")[0].as_py())[::3]
    surface = heatmap_surface(obj.mesh, samples, heatmap)
    for group in heatmap_face_groups(surface.faces, surface.score, surface.refined):
        want = np.round(255 * np.asarray(group.rgba[:3])).astype(np.int64)
        assert np.all(colors[group.faces, :3] == want)


def test_recording_holds_each_grasps_contacts(case: Case, tmp_path: Path) -> None:
    """With the contact distance, each grasp on the timeline carries its contacts: arrows whose tips lie on
    the object's exact surface, pushing into it, labelled by the link that touches."""
    obj, samples, hand, reach, heatmap = case
    grasps = standin_grasps(obj, hand, reach, attempts=2, chains=5, seed=4)
    tables = read(record_heatmap(tmp_path / "c.rrd", obj, samples, reach, heatmap, hand, grasps=grasps,
                                 contact_distance=0.002))
    arrows = tables["/grasp/contacts"]
    order = grasp_order(grasps)
    mesh = trimesh.Trimesh(obj.mesh.vertices, obj.mesh.faces)
    logged = 0
    for k, i in enumerate(order):
        want = grasp_contacts(hand, samples, grasps, int(i), 0.002)
        origins = np.array(row_at(arrows, "Arrows3D:origins", k, GRASP_TIMELINE) or []).reshape(-1, 3)
        vectors = np.array(row_at(arrows, "Arrows3D:vectors", k, GRASP_TIMELINE) or []).reshape(-1, 3)
        assert len(origins) == len(want)
        if not len(want):
            continue
        assert row_at(arrows, "Arrows3D:labels", k, GRASP_TIMELINE) == [c.link for c in want]
        tips = origins + vectors
        _, dist, _ = trimesh.proximity.closest_point(mesh, tips)
        assert np.median(dist) < 1.25e-3  # the scan's SDF grid here is 1 cm: points within about its spacing
        assert dist.max() < 2e-2
        # Each arrow points into the object: a step back along it leaves the surface outward.
        assert (~mesh.contains(tips - 0.5 * vectors)).mean() > 0.9
        logged += len(want)
    assert logged > 0
    # Without the contact distance, no contacts.
    assert "/grasp/contacts" not in read(record_heatmap(tmp_path / "n.rrd", obj, samples, reach, heatmap, hand,
                                                        grasps=grasps))


def test_grasp_order_and_limit(case: Case, tmp_path: Path) -> None:
    obj, samples, hand, reach, heatmap = case
    grasps = standin_grasps(obj, hand, reach, attempts=3, best_k=4, seed=5)
    order = grasp_order(grasps)
    ok = grasps.success[order]
    assert ok[0] and not ok[1:].any() and np.all(np.diff(grasps.energy[order][1:]) >= 0)
    assert grasp_order(grasps, 3).tolist() == order[:3].tolist()
    tables = read(record_heatmap(tmp_path / "few.rrd", obj, samples, reach, heatmap, hand, grasps=grasps,
                                 max_grasps=3))
    assert sorted(tables["/grasp/palm"].column(GRASP_TIMELINE).to_pylist()) == [0, 1, 2]


def test_mismatched_grasps_are_rejected(case: Case, tmp_path: Path) -> None:
    obj, samples, hand, reach, heatmap = case
    grasps = standin_grasps(obj, hand, reach)
    with pytest.raises(ValueError, match="grasps are of"):
        record_heatmap(tmp_path / "x.rrd", obj, samples, reach, heatmap, hand,
                       grasps=dataclasses.replace(grasps, hand_name="other"))
    with pytest.raises(ValueError, match="trace_energy"):
        record_heatmap(tmp_path / "x.rrd", obj, samples, reach, heatmap, hand,
                       grasps=dataclasses.replace(grasps, trace_energy=grasps.trace_energy[..., :-1]))
    assert not (tmp_path / "x.rrd").exists()


def test_run_views_write_the_grasp_figure_and_plan_recording(case: Case, tmp_path: Path) -> None:
    """pipeline.runner.write_views with a plan result; a view that fails is reported, the others still written."""
    from pipeline.runner import write_views

    obj, samples, hand, reach, heatmap = case
    grasps = standin_grasps(obj, hand, reach)
    artifacts = {"sample": samples, "reach": reach, "cluster": heatmap, "plan": grasps}
    run_dir = tmp_path / "run"
    lines = write_views({}, run_dir, obj, hand, artifacts)
    grasp_png = run_dir / f"grasp_{obj.name}_{hand.name}.png"
    rrd = run_dir / f"heatmap_{obj.name}_{hand.name}.rrd"
    assert f"grasp figure {grasp_png} (grasp {grasps.best_index()})" in lines
    assert grasp_png.is_file() and (run_dir / f"heatmap_{obj.name}_{hand.name}.png").is_file()
    assert "/" + energy_entity(0, 0) in read(rrd) and not any(line.startswith("warning") for line in lines)

    bad = {**artifacts, "plan": dataclasses.replace(grasps, hand_name="other")}
    lines = write_views({}, tmp_path / "bad", obj, hand, bad)
    assert any(line.startswith("warning: grasp figure not rendered: ValueError") for line in lines), lines
    assert any(line.startswith("warning: recording not written: ValueError") for line in lines), lines
    assert (tmp_path / "bad" / f"heatmap_{obj.name}_{hand.name}.png").is_file()
    assert write_views({"figures": False, "recording": False}, tmp_path / "off", obj, hand, artifacts) == []
