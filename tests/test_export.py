"""Dataset export and posed-scene export, read back with pandas, trimesh and MuJoCo.

One small pipeline run (remote, Shadow hand: sample -> ... -> simulate) fills a store; the
export is read back and a grasp's hand pose is rebuilt from the table alone (hand model from the
exported folder, joints and palm pose from the row) and compared with the stored artifact's
forward kinematics.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pandas as pd
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree

from pipeline.config import PROJECT_ROOT, compose
from pipeline.export import COLUMNS, CONTACT_COLUMNS, HEATMAP_COLUMNS, main
from pipeline.runner import run_pipeline
from pipeline.store import ArtifactStore
from stages.artifacts import Grasps
from stages.hand_model import HandModel

SMALL = ["sample.points=200", "sample.surface_samples=6000", "plan.steps=400", "plan.chains=16"]


def export_cli(store: Path, out: Path, *args: str) -> subprocess.CompletedProcess[str]:
    """``python -m pipeline.export dataset`` as a user runs it, in a fresh process."""
    return subprocess.run(
        [sys.executable, "-m", "pipeline.export", "dataset", "--store", str(store), "--out", str(out), *args],
        cwd=PROJECT_ROOT, capture_output=True, text=True, timeout=120,
    )


@pytest.fixture(scope="module")
def filled(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Grasps, str]:
    root = tmp_path_factory.mktemp("export")
    store = root / "store"
    cfg = compose(["+object=remote", "+hand=shadow", f"store.path={store}", *SMALL])
    result = run_pipeline(cfg, show_progress=False, log=lambda line: None)
    plan_key = next(o.key for o in result.outcomes if o.name == "plan")
    return store, result.artifacts["plan"], plan_key


def test_dataset_round_trip_rebuilds_the_hand_pose(filled, tmp_path: Path) -> None:
    store, grasps, plan_key = filled
    out = tmp_path / "dataset"
    assert main(["dataset", "--store", str(store), "--out", str(out)]) == 0
    table = pd.read_parquet(out / "grasps.parquet")
    assert list(table.columns) == list(COLUMNS)
    assert len(table) == len(grasps.energy) and set(table["plan_key"]) == {plan_key}
    assert table["simulate_key"].notna().all() and table["sim_passed"].notna().all()
    card = (out / "README.md").read_text()
    assert all(f"`{c}`" in card for c in COLUMNS) and "CC BY 4.0" in card

    # Rebuild from the export alone: the hand folder, its joint order, the row's joints and palm pose.
    hand = HandModel.load(out / "hands" / grasps.hand_name / "grasp.yaml")
    order = json.loads((out / "hands" / grasps.hand_name / "joint_order.json").read_text())
    assert order["joints"] == hand.joint_names
    original = HandModel.load(compose(["+hand=shadow"])["hand"]["metadata"])
    for i, row in table.iterrows():
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, np.asarray(row["palm_quat_wxyz"], dtype=np.float64))
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R.reshape(3, 3), row["palm_position"]
        pads = hand.pads(torch.tensor(np.asarray(row["joints"])), T_world_palm=torch.tensor(T)).position
        expected = original.pads(torch.tensor(grasps.joints[i]), T_world_palm=torch.tensor(grasps.T_object_palm[i]))
        np.testing.assert_allclose(pads.numpy(), expected.position.numpy(), atol=1e-9)
        assert row["energy"] == pytest.approx(float(grasps.energy[i]))
        assert row["functional_ok"] == bool(grasps.functional_ok[i])

    # The object's mesh and spec: the functional point lies on the exported mesh.
    mesh = trimesh.load(out / "objects" / "remote" / "mesh.stl")
    spec = json.loads((out / "objects" / "remote" / "spec.json").read_text())
    _, dist, _ = trimesh.proximity.closest_point(mesh, np.asarray([spec["functional_point"]]))
    assert dist[0] < 2e-3


def test_contacts_table_rebuilds_from_the_exported_hand_and_mesh(filled, tmp_path: Path) -> None:
    """Each exported contact lies where the exported hand, posed by its grasp's row, meets the exported mesh
    (trimesh's exact closest points, not the SDF grid the export read)."""
    store, grasps, plan_key = filled
    out = tmp_path / "dataset"
    assert main(["dataset", "--store", str(store), "--out", str(out)]) == 0
    table, contacts = pd.read_parquet(out / "grasps.parquet"), pd.read_parquet(out / "contacts.parquet")
    assert list(contacts.columns) == list(CONTACT_COLUMNS)
    card = (out / "README.md").read_text()
    assert "contacts.parquet" in card and all(f"`{c}`" in card for c in CONTACT_COLUMNS)
    hand = HandModel.load(out / "hands" / grasps.hand_name / "grasp.yaml")
    mesh = trimesh.load(out / "objects" / "remote" / "mesh.stl")
    errors: list[np.ndarray] = []
    for _, row in table.iterrows():
        mine = contacts[(contacts["plan_key"] == row["plan_key"]) & (contacts["attempt"] == row["attempt"])
                        & (contacts["rank"] == row["rank"])]
        assert mine["link"].nunique() == row["contact_count"]
        if mine.empty:
            continue
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, np.asarray(row["palm_quat_wxyz"], dtype=np.float64))
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R.reshape(3, 3), row["palm_position"]
        centers = hand.spheres(torch.tensor(np.asarray(row["joints"])), torch.tensor(T)).numpy()[mine["sphere"]]
        closest, dist, _ = trimesh.proximity.closest_point(mesh, centers)
        radius = hand.sphere_radius.numpy()[mine["sphere"]]
        points, gaps = np.stack(mine["point"].to_numpy()), mine["gap_m"].to_numpy()
        # Nearly all within half the 2.5 mm SDF grid spacing; at concave edges (among the remote's buttons) the grid's
        # blurred gradient moves the nearest point by up to about two spacings.
        error = np.linalg.norm(points - closest, axis=1)
        errors.append(error)
        assert error.max() < 5e-3
        outside = ~mesh.contains(centers) & (dist > 1e-3)
        assert np.abs(gaps - (dist - radius))[outside].max(initial=0.0) < 0.5e-3
        bodies = [hand.tree.body_names[int(hand.sphere_body[int(s)])] for s in mine["sphere"]]
        assert bodies == mine["link"].tolist()
        assert ((mine["role"] == "palm") == (mine["link"] == hand.tree.body_names[hand.palm_body])).all()
    assert len(contacts) >= 5 and set(contacts["role"]) <= {"palm", "holding", "functional"}
    assert np.mean(np.concatenate(errors) < 1.25e-3) >= 0.9


def test_heatmaps_table_rebuilds_the_functional_reach(filled, tmp_path: Path) -> None:
    """Each reachable approach point's palm placement and finger joints, rebuilt from the exported hand
    folder alone, put the pad on the exported functional part facing t; the points lie on the mesh."""
    store, grasps, plan_key = filled
    out = tmp_path / "dataset"
    assert main(["dataset", "--store", str(store), "--out", str(out)]) == 0
    heat = pd.read_parquet(out / "heatmaps.parquet")
    assert list(heat.columns) == list(HEATMAP_COLUMNS)
    (heatmap_key,) = set(heat["heatmap_key"])
    assert set(pd.read_parquet(out / "grasps.parquet")["heatmap_key"]) == {heatmap_key}
    assert len(heat) == 200 and list(heat["point"]) == list(range(200))
    card = (out / "README.md").read_text()
    assert all(f"`{c}`" in card for c in HEATMAP_COLUMNS) and "heatmaps.parquet" in card

    # Scores and region as the heatmap defines them.
    assert heat["score"].between(0.0, 1.0).all() and (heat["score_refined"] <= heat["score"]).all()
    assert (heat["reachable"] == (heat["outcome"] == "reachable")).all()
    assert (heat.loc[~heat["reachable"], ["score", "score_m2_per_rad2"]] == 0.0).all().all()
    assert heat["in_region"].any() and (heat.loc[heat["in_region"], "reachable"]).all()
    assert (heat.loc[~heat["in_region"], "score_refined"] == 0.0).all()

    # Approach points on the exported mesh, normals along its faces'.
    mesh = trimesh.load(out / "objects" / "remote" / "mesh.stl")
    points, normals = np.stack(heat["position"]), np.stack(heat["normal"])
    _, dist, tri = trimesh.proximity.closest_point(mesh, points)
    assert dist.max() < 1e-5
    assert np.median((mesh.face_normals[tri] * normals).sum(-1)) > 0.99

    # The heatmap surface: on the mesh, its region where the region's points are.
    ply = trimesh.load(out / "heatmaps" / f"{heatmap_key}.ply", process=False)
    props = ply.metadata["_ply_raw"]["vertex"]["data"]
    score, refined = np.asarray(props["score"]).ravel(), np.asarray(props["refined"]).ravel()
    assert len(ply.faces) > len(mesh.faces) and score.shape == refined.shape == (len(ply.vertices),)
    assert trimesh.proximity.closest_point(mesh, ply.vertices[:: max(1, len(ply.vertices) // 2000)])[1].max() < 1e-5
    nearest = cKDTree(ply.vertices).query(points)[1]
    region = heat["in_region"].to_numpy()
    assert (refined[nearest[region]] > 0).mean() >= 0.8
    far = cKDTree(points[region]).query(points)[0] > 0.03  # points 3 cm from every region point
    assert far.any() and (refined[nearest[far]] == 0).all()
    red = refined > 0
    assert (ply.visual.vertex_colors[red, 0] > ply.visual.vertex_colors[red, 2]).all()  # red inside, blue outside
    assert (ply.visual.vertex_colors[~red, 2] > ply.visual.vertex_colors[~red, 0]).all()

    # The reach, from the exported files only.
    spec = json.loads((out / "objects" / "remote" / "spec.json").read_text())
    hand = HandModel.load(out / "hands" / grasps.hand_name / "grasp.yaml")
    reach_cfg = compose(["+object=remote", "+hand=shadow"])["reach"]
    f = hand.finger_index(heat["functional_finger"].iloc[0])
    reachable = heat[heat["reachable"]]
    assert len(reachable) >= 5
    for _, row in reachable.iterrows():
        q = torch.zeros(len(hand.joint_names), dtype=torch.float64)
        for name, value in zip(row["finger_joint_names"], row["finger_joints"], strict=True):
            q[hand.joint_names.index(name)] = float(value)
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, np.asarray(row["palm_quat_wxyz"], dtype=np.float64))
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R.reshape(3, 3), row["palm_position"]
        poses = hand.forward(q, torch.tensor(T))
        body = hand.pad_body[f : f + 1]
        pad = poses.transform_points(body, (hand.pad_point[f] + row["pad_offset_m"] * hand.pad_axis[f])[None])[0]
        normal = poses.rotate_vectors(body, hand.pad_normal[f : f + 1])[0]
        meeting = np.asarray(row["meeting_point"])
        assert np.linalg.norm(pad.numpy() - meeting) <= reach_cfg["position_tolerance"] + 1e-6
        assert np.linalg.norm(meeting - spec["functional_point"]) <= reach_cfg["meeting_radius"] + 1e-6
        angle = np.degrees(np.arccos(np.clip(normal.numpy() @ np.asarray(spec["function_direction"]), -1, 1)))
        assert angle <= reach_cfg["angle_tolerance_deg"] + 1e-6


def test_posed_scene_glb_and_mjcf(filled, tmp_path: Path) -> None:
    store, grasps, plan_key = filled
    i = grasps.best_index()
    assert main(["grasp", "--store", str(store), "--plan-key", plan_key, "--out", str(tmp_path / "g.glb")]) == 0
    scene = trimesh.load(tmp_path / "g.glb")
    assert "object_remote" in scene.geometry and sum(k.startswith("hand_") for k in scene.geometry) >= 10
    assert main(["grasp", "--store", str(store), "--plan-key", plan_key, "--out", str(tmp_path / "g.xml")]) == 0
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "g.xml"))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_kinematics(model, data)
    # The MJCF's keyframe puts the hand where the planner did: compare the palm body's pose (to the
    # precision of MJCF text, about 7 significant digits).
    hand = HandModel.load(compose(["+hand=shadow"])["hand"]["metadata"])
    palm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"hand_{hand.meta.palm.body}")
    np.testing.assert_allclose(data.xpos[palm], grasps.T_object_palm[i][:3, 3], atol=1e-6)
    np.testing.assert_allclose(data.xmat[palm].reshape(3, 3), grasps.T_object_palm[i][:3, :3], atol=1e-6)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--tag", "nope"], "has no tag 'nope'"),
        (["--snapshot", "ABCDEFGHIJKLMNOPQRST"], "has no snapshot 'ABCDEFGHIJKLMNOPQRST'"),
    ],
)
def test_missing_snapshot_or_tag_is_one_line_and_writes_nothing(filled, tmp_path: Path, args, needle) -> None:
    store, _, _ = filled
    before = [s for s, _ in ArtifactStore(store).history()]
    out = tmp_path / "dataset"
    proc = export_cli(store, out, *args)
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: ") and needle in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not out.exists() and not any(tmp_path.iterdir())
    assert [s for s, _ in ArtifactStore(store).history()] == before


def test_an_out_path_inside_a_file_is_one_line(filled, tmp_path: Path) -> None:
    store, _, _ = filled
    (tmp_path / "file").write_text("")
    proc = export_cli(store, tmp_path / "file" / "dataset")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert proc.stderr.startswith("error: --out ") and "cannot write there" in proc.stderr


def test_heatmap_only_snapshot_exports_and_sample_only_is_refused(tmp_path: Path) -> None:
    """A store of the heatmap stages alone exports its heatmaps (no grasps); one without heatmaps or plans
    is refused in one line, writing nothing."""
    store = tmp_path / "store"
    run_pipeline(compose(["+object=remote", "+hand=shadow", f"store.path={store}", "stages=[sample]", *SMALL]),
                 show_progress=False, log=lambda line: None)
    out = tmp_path / "dataset"
    proc = export_cli(store, out)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "holds no heatmaps or plan results" in proc.stderr and not out.exists()

    run_pipeline(compose(["+object=remote", "+hand=shadow", f"store.path={store}", "stages=[cluster]", *SMALL]),
                 show_progress=False, log=lambda line: None)
    assert main(["dataset", "--store", str(store), "--out", str(out)]) == 0
    assert len(pd.read_parquet(out / "grasps.parquet")) == 0
    heat = pd.read_parquet(out / "heatmaps.parquet")
    assert len(heat) == 200 and set(heat["hand"]) == {"shadow_lite"} and heat["reachable"].any()
    assert (out / "objects" / "remote" / "mesh.stl").exists() and (out / "hands" / "shadow_lite" / "grasp.yaml").exists()
    assert len(list((out / "heatmaps").glob("*.ply"))) == 1


def test_a_heatmap_of_an_overridden_object_is_refused(filled, tmp_path: Path) -> None:
    """A heatmap of the remote made with other parameters than conf/object/remote.yaml, in a store whose
    shipped remote has grasps, stops the export in one line (it would otherwise be paired with the shipped mesh)."""
    store, _, _ = filled
    copy = tmp_path / "store"
    shutil.copytree(store, copy)
    run_pipeline(compose(["+object=remote", "+hand=shadow", f"store.path={copy}", "stages=[cluster]",
                          "object.mesh.params.thickness=0.03", *SMALL]), show_progress=False, log=lambda line: None)
    out = tmp_path / "dataset"
    proc = export_cli(copy, out)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "made from another spec than conf/object/remote.yaml" in proc.stderr and not out.exists()
