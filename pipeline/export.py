"""Export a store snapshot as a dataset, or one grasp as a posed scene.

    python -m pipeline.export dataset --out datasets/v1 [--store outputs/store] [--tag v1 | --snapshot ID]
    python -m pipeline.export grasp --plan-key KEY [--row N] --out grasp.glb|grasp.xml [--store ...] [--tag ...]

The dataset folder holds:

- ``grasps.parquet``: one row per planned grasp of every plan result in the snapshot, joined with
  its simulation verdicts where the snapshot has them (columns: :data:`COLUMNS`);
- ``heatmaps.parquet``: one row per approach point of every heatmap (cluster result) in the
  snapshot, joined with its reach result: position, normal, reachability and why not, scores,
  the refined region, the best palm placement and functional-finger joints (columns:
  :data:`HEATMAP_COLUMNS`); a grasp's ``heatmap_key`` names the heatmap its planner used;
- ``contacts.parquet``: one row per contact of every grasp in ``grasps.parquet`` (the link, its finger
  and role, the surface point, the push direction, the gap), recomputed from the stored grasp with
  the plan stage's own rule and its ``contact_distance`` (:mod:`pipeline.contact_report`; columns:
  :data:`CONTACT_COLUMNS`);
- ``heatmaps/<heatmap key>.ply``: each heatmap on its object's surface, subdivided to the approach
  points' spacing (:func:`pipeline.heatmap_surface.heatmap_surface`): vertex colours as in the
  figures (blue scale the full heatmap, red the selected region) and vertex properties ``score``
  and ``refined``;
- ``objects/<name>/``: each object's mesh (``mesh.stl``, metres, object frame) and spec
  (``spec.json``: functional faces, point, direction, finger, mass, friction, content hash);
- ``hands/<name>/``: each hand's model and metadata files, and ``joint_order.json``;
- ``README.md``: the dataset card (what, how it was made, licences, column meanings).

It is written to a temporary folder beside ``--out`` and renamed into place at the end, so a
failure leaves nothing half-written. Objects are rebuilt from the shipped specs by name and
must match the stored content hash (a run with overridden object parameters cannot be
exported from the name alone: the export says so).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import trimesh

from pipeline.config import available_options, compose
from pipeline.contact_report import grasp_contacts
from pipeline.heatmap_surface import heatmap_surface
from pipeline.store import ArtifactStore, StoreError
from stages.artifacts import REACH_OUTCOMES, ApproachSamples, Grasps, Heatmap, ReachMap, SimResults
from stages.errors import UserInputError
from stages.hand_model import HandModel
from stages.object_model import ObjectModel, load_object
from stages.plan import PlanParams

EXIT_USER_ERROR = 2

#: Column -> meaning (units), in table order; the dataset card lists them.
COLUMNS: dict[str, str] = {
    "object": "object name (objects/<object>/)",
    "hand": "hand name (hands/<hand>/)",
    "functional_finger": "the hand's finger that actuates the functional part",
    "attempt": "planner attempt (seed) the grasp came from",
    "rank": "position within its attempt's best list (0: the attempt's result)",
    "palm_position": "palm body origin in the object frame, [x, y, z] metres",
    "palm_quat_wxyz": "palm body orientation in the object frame, unit quaternion [w, x, y, z]",
    "joints": "joint values, radians, in the hand's joint order (hands/<hand>/joint_order.json)",
    "dofs": "actuated DOF values (hands/<hand>/joint_order.json: dofs)",
    "eigen": "eigengrasp amplitudes (hands/<hand>/joint_order.json: eigengrasps)",
    "energy": "hybrid energy alpha E_c + beta E_f + gamma E_p after closing (GraspIt mm units)",
    "energy_contact": "contact energy E_c",
    "energy_functional": "functional energy E_f",
    "energy_palm": "palm energy E_p",
    "energy_planned": "hybrid energy of the annealed state before the fingers closed",
    "weight_alpha": "contact energy weight",
    "weight_beta": "functional energy weight",
    "weight_gamma": "palm energy weight",
    "functional_distance_m": "functional pad to the functional part, metres",
    "functional_angle_rad": "functional pad normal to the function direction, radians",
    "penetration_m": "deepest hand-object penetration, metres (<= 0: none)",
    "contact_count": "links (palm included) with a collision sphere within plan.contact_distance of the surface",
    "epsilon": "Ferrari-Canny epsilon of all contacts",
    "volume": "wrench-hull volume of all contacts",
    "epsilon_holding": "epsilon without the functional finger's contacts",
    "volume_holding": "volume without the functional finger's contacts",
    "functional_ok": "functional pad on the functional part, facing the function direction",
    "force_closure": "epsilon_holding > 0",
    "success": "a functional grasp: functional_ok, penetration within the limit, force closure",
    "sim_passed": "simulation: lift, press and disturbance passed (null: not simulated)",
    "sim_rejected": "simulation: rejected for initial penetration",
    "sim_lift_ok": "simulation: the object followed a 10 cm lift",
    "sim_press_ok": "simulation: the functional finger pressed the functional part with the required force",
    "sim_disturb_ok": "simulation: the object stayed in hand under the disturbance in all six directions",
    "sim_lift_deviation_m": "simulation: largest in-hand deviation during the lift, metres",
    "sim_press_force_n": "simulation: largest push along the function direction, newtons",
    "sim_disturb_deviation_max_m": "simulation: largest in-hand deviation over the six disturbances, metres",
    "sim_collapse_force_n": "simulation: force at which the object left the hand (the ramp's end when held), N",
    "sim_collapse_held": "simulation: the object held to the ramp's end",
    "snapshot": "store snapshot the row was exported from",
    "plan_key": "cache key of the plan result",
    "simulate_key": "cache key of the simulation result (null: not simulated)",
    "heatmap_key": "cache key of the heatmap the planner used (heatmaps.parquet)",
}

#: Column -> meaning (units) of heatmaps.parquet, in table order; the dataset card lists them.
HEATMAP_COLUMNS: dict[str, str] = {
    "object": "object name (objects/<object>/)",
    "hand": "hand name (hands/<hand>/)",
    "functional_finger": "the finger whose reachability the heatmap grades",
    "point": "approach point index (the sample stage's order)",
    "position": "approach point on the surface, [x, y, z] metres, object frame",
    "normal": "outward unit surface normal there, [x, y, z]",
    "reachable": "some trial put the pad on the functional part, facing t, within joint limits, without penetration",
    "outcome": "the point's best trial: no_ik, joint_limits, orientation, off_part, penetration or reachable",
    "trials": "palm placements tried at the point",
    "score_m2_per_rad2": "weighted directional manipulability of the best reachable trial, m^2/rad^2 (0: unreachable)",
    "score": "the heatmap: score / the 99th percentile over the points, clipped to [0, 1]",
    "score_refined": "the refined heatmap: score inside the selected cluster, 0 elsewhere",
    "cluster": "HDBSCAN label (-1: noise or unreachable)",
    "in_region": "the point lies in the selected cluster (the planner's palm region)",
    "palm_position": "palm body origin of the best trial, [x, y, z] metres, object frame",
    "palm_quat_wxyz": "palm body orientation of the best trial, unit quaternion [w, x, y, z]",
    "finger_joint_names": "the functional finger's chain joints, palm to fingertip",
    "finger_joints": "their values in the best trial, radians",
    "pad_offset_m": "where along the pad's axis it touches, metres (the hand's grasp.yaml pad)",
    "meeting_point": "where the pad meets the functional part in the best trial, [x, y, z] metres",
    "position_error_m": "pad to meeting point in the best trial, metres",
    "angle_error_rad": "pad normal to the function direction in the best trial, radians",
    "snapshot": "store snapshot the row was exported from",
    "heatmap_key": "cache key of the cluster result (the heatmap)",
    "reach_key": "cache key of the reach result",
}


#: Column -> meaning (units) of contacts.parquet, in table order; the dataset card lists them.
CONTACT_COLUMNS: dict[str, str] = {
    "plan_key": "cache key of the grasp's plan result (with attempt and rank: its row in grasps.parquet)",
    "attempt": "the grasp's planner attempt",
    "rank": "the grasp's position within its attempt",
    "link": "hand body touching (a link of hands/<hand>/)",
    "finger": "its finger (null: the palm)",
    "role": "palm, holding (another finger) or functional (the functional finger)",
    "point": "surface point touched, [x, y, z] metres, object frame (from the SDF grid: within half its spacing, "
             "up to about two spacings at concave edges)",
    "push": "unit direction the contact pushes the object (the inward surface normal), object frame",
    "gap_m": "the collision sphere's distance to the surface minus its radius, metres (negative: penetrating)",
    "sphere": "index of that collision sphere (the hand model's sphere order)",
}


def contact_rows(plan_key: str, grasps: Grasps, hand: HandModel, samples: ApproachSamples,
                 contact_distance: float) -> list[dict]:
    """The contacts table rows of one plan result (``contact_distance``: its plan's, metres)."""
    rows = []
    for i in range(len(grasps.energy)):
        for c in grasp_contacts(hand, samples, grasps, i, contact_distance):
            rows.append({
                "plan_key": plan_key, "attempt": int(grasps.attempt[i]), "rank": int(grasps.rank[i]),
                "link": c.link, "finger": c.finger, "role": c.role, "point": c.point.astype(np.float64).tolist(),
                "push": c.push.astype(np.float64).tolist(), "gap_m": c.gap, "sphere": c.sphere,
            })
    return rows


def _quat_wxyz(R: np.ndarray) -> list[float]:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).reshape(9))
    return q.tolist()


def _simulations(store: ArtifactStore, snapshot: str) -> dict[str, tuple[str, SimResults]]:
    """Plan key -> (simulate key, result) for the snapshot's simulation results."""
    out: dict[str, tuple[str, SimResults]] = {}
    for key in store.keys("simulate", snapshot=snapshot):
        plan_key = store.provenance("simulate", key, snapshot=snapshot).get("inputs", {}).get("plan")
        if plan_key:
            out[plan_key] = (key, store.read(SimResults, key, snapshot=snapshot))
    return out


def heatmap_rows(
    heatmap_key: str, reach_key: str, heatmap: Heatmap, reach: ReachMap, samples: ApproachSamples, snapshot: str
) -> list[dict]:
    """The heatmaps.parquet rows of one cluster result (N approach points)."""
    n = len(heatmap.point_score)
    if not len(reach.reachable) == len(samples.points) == n:
        raise UserInputError(
            f"heatmap {heatmap_key} has {n} points but its reach result {reach_key} {len(reach.reachable)} and its "
            f"samples {len(samples.points)}: the store is inconsistent"
        )
    rows = []
    for i in range(n):
        T = reach.T_object_palm[i]
        row = {
            "object": heatmap.object_name,
            "hand": heatmap.hand_name,
            "functional_finger": heatmap.finger,
            "point": i,
            "position": samples.points[i].astype(np.float64).tolist(),
            "normal": samples.normals[i].astype(np.float64).tolist(),
            "reachable": bool(reach.reachable[i]),
            "outcome": REACH_OUTCOMES[int(reach.outcome[i])],
            "trials": int(reach.trials),
            "score_m2_per_rad2": float(reach.score[i]),
            "score": float(heatmap.point_score[i]),
            "score_refined": float(heatmap.point_refined[i]),
            "cluster": int(heatmap.labels[i]),
            "in_region": bool(heatmap.region[i]),
            "palm_position": T[:3, 3].astype(np.float64).tolist(),
            "palm_quat_wxyz": _quat_wxyz(T[:3, :3]),
            "finger_joint_names": list(reach.joint_names),
            "finger_joints": reach.finger_joints[i].astype(np.float64).tolist(),
            "pad_offset_m": float(reach.pad_offset[i]),
            "meeting_point": reach.meeting_point[i].astype(np.float64).tolist(),
            "position_error_m": float(reach.position_error[i]),
            "angle_error_rad": float(reach.angle_error[i]),
            "snapshot": snapshot,
            "heatmap_key": heatmap_key,
            "reach_key": reach_key,
        }
        rows.append(row)
    return rows


@dataclass(frozen=True)
class _StoredHeatmap:
    """A cluster result read from the store, with its cache key and the approach samples it grades."""

    key: str
    heatmap: Heatmap
    samples: ApproachSamples


def heatmap_ply(obj: ObjectModel, samples: ApproachSamples, heatmap: Heatmap) -> bytes:
    """The heatmap on the object's subdivided surface as binary PLY: colours and ``score`` / ``refined``."""
    from pipeline.figures import BLUE_HIGH, BLUE_LOW, RED_HIGH, RED_LOW, color_scale  # the figures' palette

    surface = heatmap_surface(obj.mesh, samples, heatmap)
    rgb = color_scale(surface.score, BLUE_LOW, BLUE_HIGH)
    inside = surface.refined > 0
    rgb[inside] = color_scale(surface.refined[inside], RED_LOW, RED_HIGH)
    mesh = trimesh.Trimesh(surface.vertices, surface.faces, process=False)
    mesh.visual.vertex_colors = np.column_stack([np.round(255 * rgb), np.full(len(rgb), 255)]).astype(np.uint8)
    mesh.vertex_attributes["score"] = surface.score.astype(np.float64)
    mesh.vertex_attributes["refined"] = surface.refined.astype(np.float64)
    return mesh.export(file_type="ply")


def _heatmaps(store: ArtifactStore, snapshot: str) -> tuple[list[dict], set[tuple[str, str]], list[_StoredHeatmap]]:
    """heatmaps.parquet rows of every cluster result in the snapshot, their objects' (name, content hash)
    pairs and the heatmaps with their samples."""
    rows: list[dict] = []
    object_hashes: set[tuple[str, str]] = set()
    stored: list[_StoredHeatmap] = []
    for key in store.keys("cluster", snapshot=snapshot):
        inputs = store.provenance("cluster", key, snapshot=snapshot).get("inputs", {})
        reach_key, sample_key = inputs.get("reach"), inputs.get("sample")
        if reach_key is None or sample_key is None:
            raise UserInputError(f"heatmap {key} does not name its reach and sample results: the store is inconsistent")
        samples = store.read(ApproachSamples, sample_key, snapshot=snapshot)
        reach = store.read(ReachMap, reach_key, snapshot=snapshot)
        heatmap = store.read(Heatmap, key, snapshot=snapshot)
        rows += heatmap_rows(key, reach_key, heatmap, reach, samples, snapshot)
        object_hashes.add((samples.object_name, samples.object_hash))
        stored.append(_StoredHeatmap(key, heatmap, samples))
    return rows, object_hashes, stored


def grasp_rows(
    plan_key: str, grasps: Grasps, sim: tuple[str, SimResults] | None, snapshot: str, heatmap_key: str | None = None
) -> list[dict]:
    """The table rows of one plan result (``heatmap_key``: the cluster result its planner used)."""
    rows = []
    for i in range(len(grasps.energy)):
        T = grasps.T_object_palm[i]
        row: dict[str, Any] = {
            "object": grasps.object_name,
            "hand": grasps.hand_name,
            "functional_finger": grasps.finger,
            "attempt": int(grasps.attempt[i]),
            "rank": int(grasps.rank[i]),
            "palm_position": T[:3, 3].astype(np.float64).tolist(),
            "palm_quat_wxyz": _quat_wxyz(T[:3, :3]),
            "joints": grasps.joints[i].astype(np.float64).tolist(),
            "dofs": grasps.dofs[i].astype(np.float64).tolist(),
            "eigen": grasps.eigen[i].astype(np.float64).tolist(),
            "weight_alpha": float(grasps.weights["alpha"]),
            "weight_beta": float(grasps.weights["beta"]),
            "weight_gamma": float(grasps.weights["gamma"]),
        }
        for col in ("energy", "energy_contact", "energy_functional", "energy_palm", "energy_planned",
                    "epsilon", "volume", "epsilon_holding", "volume_holding"):
            row[col] = float(getattr(grasps, col)[i])
        row["functional_distance_m"] = float(grasps.functional_distance[i])
        row["functional_angle_rad"] = float(grasps.functional_angle[i])
        row["penetration_m"] = float(grasps.penetration[i])
        row["contact_count"] = int(grasps.contact_count[i])
        for col in ("functional_ok", "force_closure", "success"):
            row[col] = bool(getattr(grasps, col)[i])
        sim_key, res = sim if sim is not None else (None, None)
        if res is not None and len(res.passed) == len(grasps.energy):
            row.update({
                "sim_passed": bool(res.passed[i]),
                "sim_rejected": bool(res.rejected[i]),
                "sim_lift_ok": bool(res.lift_ok[i]),
                "sim_press_ok": bool(res.press_ok[i]),
                "sim_disturb_ok": bool(res.disturb_ok[i]),
                "sim_lift_deviation_m": float(res.lift_deviation[i]),
                "sim_press_force_n": float(res.press_force[i]),
                "sim_disturb_deviation_max_m": float(np.nanmax(res.disturb_deviation[i]))
                if np.isfinite(res.disturb_deviation[i]).any() else float("nan"),
                "sim_collapse_force_n": float(res.collapse_force[i]),
                "sim_collapse_held": bool(res.collapse_held[i]),
            })
        else:
            sim_key = None
        row.update({"snapshot": snapshot, "plan_key": plan_key, "simulate_key": sim_key, "heatmap_key": heatmap_key})
        rows.append({c: row.get(c) for c in COLUMNS})
    return rows


def _object_for(name: str, object_hash: str) -> ObjectModel:
    if name not in available_options("object"):
        raise UserInputError(f"object {name!r} of a stored result has no spec in conf/object/: cannot export its mesh")
    obj = load_object(compose([f"+object={name}"])["object"])
    if obj.content_hash() != object_hash:
        raise UserInputError(
            f"object {name!r} in the store was made from another spec than conf/object/{name}.yaml "
            f"(content hash {object_hash[:12]} vs {obj.content_hash()[:12]}): export from a store of shipped specs"
        )
    return obj


def _add_object(objects: dict[str, ObjectModel], name: str, object_hash: str) -> None:
    """Rebuild the object ``name`` into ``objects`` once; every later result of that name must match its hash."""
    if name not in objects:
        objects[name] = _object_for(name, object_hash)
    elif objects[name].content_hash() != object_hash:
        _object_for(name, object_hash)  # raises: this result was made from another spec


def _hand_for(name: str) -> HandModel:
    for option in available_options("hand"):
        metadata = compose([f"+hand={option}"])["hand"]["metadata"]
        hand = HandModel.load(metadata)
        if hand.name == name:
            return hand
    raise UserInputError(f"hand {name!r} of a stored result has no config in conf/hand/: cannot export it")


def resolve_snapshot(store: ArtifactStore, tag: str | None, snapshot: str | None) -> str:
    """The snapshot id to export: a tag's, a given id (checked), or the branch tip."""
    if not store.exists():
        raise UserInputError(f"store {str(store.path)!r} does not exist: run the pipeline first")
    if tag and snapshot:
        raise UserInputError("give --tag or --snapshot, not both")
    if tag:
        tags = sorted(store.repo.list_tags())
        if tag not in tags:
            raise UserInputError(f"store {str(store.path)!r} has no tag {tag!r}: expected one of {tags}")
        return store.repo.lookup_tag(tag)
    if snapshot:
        known = [s for s, _ in store.history()]
        if snapshot not in known:
            raise UserInputError(f"store {str(store.path)!r} has no snapshot {snapshot!r} on its branch")
        return snapshot
    return store.tip()


def export_dataset(
    store: ArtifactStore, snapshot: str, out: Path
) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """Write the dataset of ``snapshot`` to ``out`` (atomically); returns the grasp, heatmap and contact tables."""
    if out.exists():
        raise UserInputError(f"--out {str(out)!r} exists: choose a new folder")
    plan_keys = store.keys("plan", snapshot=snapshot)
    if not plan_keys and not store.keys("cluster", snapshot=snapshot):
        raise UserInputError(f"snapshot {snapshot} of store {str(store.path)!r} holds no heatmaps or plan results: "
                             "run the cluster or plan stage")
    sims = _simulations(store, snapshot)
    rows: list[dict] = []
    contacts: list[dict] = []
    objects: dict[str, ObjectModel] = {}
    hands: dict[str, HandModel] = {}
    for key in plan_keys:
        grasps = store.read(Grasps, key, snapshot=snapshot)
        _add_object(objects, grasps.object_name, grasps.object_hash)
        if grasps.hand_name not in hands:
            hands[grasps.hand_name] = _hand_for(grasps.hand_name)
        provenance = store.provenance("plan", key, snapshot=snapshot)
        inputs = provenance.get("inputs", {})
        rows += grasp_rows(key, grasps, sims.get(key), snapshot, inputs.get("cluster"))
        samples = store.read(ApproachSamples, inputs["sample"], snapshot=snapshot)
        # The plan's own contact distance (a result stored by older code may lack the key: the default then).
        contact_distance = float(provenance["config"]["plan"].get("contact_distance", PlanParams().contact_distance))
        contacts += contact_rows(key, grasps, hands[grasps.hand_name], samples, contact_distance)
    table = pd.DataFrame(rows, columns=list(COLUMNS))
    contact_table = pd.DataFrame(contacts, columns=list(CONTACT_COLUMNS))
    # Every heatmap in the snapshot, the ones no grasp was planned from too (their objects and hands go
    # into the folder as well, so each row can be rebuilt).
    heat_rows, heat_objects, stored_heatmaps = _heatmaps(store, snapshot)
    for name in {row["hand"] for row in heat_rows} - set(hands):
        hands[name] = _hand_for(name)
    for name, object_hash in sorted(heat_objects):
        _add_object(objects, name, object_hash)
    heat_table = pd.DataFrame(heat_rows, columns=list(HEATMAP_COLUMNS))

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        table.to_parquet(tmp / "grasps.parquet", index=False)
        heat_table.to_parquet(tmp / "heatmaps.parquet", index=False)
        contact_table.to_parquet(tmp / "contacts.parquet", index=False)
        if stored_heatmaps:
            (tmp / "heatmaps").mkdir()
        for h in stored_heatmaps:
            ply = heatmap_ply(objects[h.heatmap.object_name], h.samples, h.heatmap)
            (tmp / "heatmaps" / f"{h.key}.ply").write_bytes(ply)
        for name, obj in objects.items():
            d = tmp / "objects" / name
            d.mkdir(parents=True)
            (d / "mesh.stl").write_bytes(obj.mesh.export(file_type="stl"))
            spec = {
                "name": obj.name, "source": obj.source, "content_hash": obj.content_hash(),
                "functional_faces": obj.functional_faces.tolist(),
                "functional_point": obj.functional_point.tolist(),
                "function_direction": obj.function_direction.tolist(),
                "functional_finger": obj.functional_finger, "mass": obj.mass, "friction": obj.friction,
                "spec": obj.spec,
            }
            (d / "spec.json").write_text(json.dumps(spec, indent=1, default=str) + "\n")
        for name, hand in hands.items():
            d = tmp / "hands" / name
            shutil.copytree(hand.meta.path.parent, d)
            order = {"joints": hand.joint_names, "dofs": hand.dof_names,
                     "eigengrasps": [f"eigen{k}" for k in range(len(hand.eigen_basis))]}
            (d / "joint_order.json").write_text(json.dumps(order, indent=1) + "\n")
        (tmp / "README.md").write_text(dataset_card(table, heat_table, store, snapshot, objects, hands))
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return table, heat_table, contact_table


def dataset_card(
    table: pd.DataFrame,
    heat_table: pd.DataFrame,
    store: ArtifactStore,
    snapshot: str,
    objects: dict[str, ObjectModel],
    hands: dict[str, HandModel],
) -> str:
    """The dataset card (Markdown)."""
    simulated = int(table["simulate_key"].notna().sum())
    lines = [
        "# Functional grasp dataset",
        "",
        "Functional grasps of tools (the fingertip of a functional finger on the tool's trigger or button) planned",
        "by funcgrasp: approach heatmaps from the functional finger's reachability and weighted directional",
        "manipulability, then eigengrasp simulated annealing on contact, functional and palm energies",
        "(Aburub et al., *Functional Eigen-Grasping Using Approach Heatmaps*), checked in MuJoCo simulation.",
        "",
        f"- Store `{store.path}`, snapshot `{snapshot}`.",
        f"- {len(table)} grasps ({int(table['success'].sum())} functional grasps by the planner's own checks, "
        f"{simulated} simulated) of {len(objects)} object(s) with {len(hands)} hand(s); "
        f"{heat_table['heatmap_key'].nunique()} approach heatmap(s) over {len(heat_table)} approach points "
        f"({int(heat_table['reachable'].sum())} reachable).",
        "- Rebuild a heatmap's palm placement: `palm_position` / `palm_quat_wxyz` place the palm body, "
        "`finger_joints` (named",
        "  by `finger_joint_names`) pose the functional finger; the hand's other joints are not part of it.",
        "- Frames and units: object frame, metres, radians; quaternions [w, x, y, z].",
        "- Rebuild a grasp: set `joints` (in `hands/<hand>/joint_order.json` order) on the hand model in",
        "  `hands/<hand>/`, and place its palm body at `palm_position` / `palm_quat_wxyz` in the object frame.",
        "",
        "## Contents",
        "",
        "| path | what |",
        "|---|---|",
        "| `grasps.parquet` | one row per grasp (columns below) |",
        "| `heatmaps.parquet` | one row per approach point of each heatmap (columns below) |",
        "| `contacts.parquet` | one row per contact of each grasp: link, role, point, push direction (columns below) |",
        "| `heatmaps/<heatmap_key>.ply` | the heatmap on the object's surface subdivided to the approach points' "
        "spacing: vertex colours (blue scale: the heatmap; red: the selected region) and vertex properties "
        "`score` and `refined` (> 0 inside the region) |",
    ]
    lines += [f"| `objects/{n}/` | mesh (`mesh.stl`) and spec (`spec.json`); source `{o.source}` |"
              for n, o in objects.items()]
    lines += [f"| `hands/{n}/` | model, `grasp.yaml` metadata, README with sources, `joint_order.json` |"
              for n in hands]
    lines += [
        "",
        "## Licences",
        "",
        "- Planned data and generated meshes: Apache-2.0 (as the code).",
        "- YCB meshes (objects whose source starts with `ycb`): CC BY 4.0, the YCB Object and Model Set.",
        "- Hand models: see each `hands/<name>/README.md` (authored from public numbers).",
        "",
        "## Columns of grasps.parquet",
        "",
        "| column | meaning |",
        "|---|---|",
    ]
    lines += [f"| `{c}` | {m} |" for c, m in COLUMNS.items()]
    lines += ["", "## Columns of heatmaps.parquet", "", "| column | meaning |", "|---|---|"]
    lines += [f"| `{c}` | {m} |" for c, m in HEATMAP_COLUMNS.items()]
    lines += ["", "## Columns of contacts.parquet", "", "| column | meaning |", "|---|---|"]
    lines += [f"| `{c}` | {m} |" for c, m in CONTACT_COLUMNS.items()]
    return "\n".join(lines) + "\n"


def export_grasp(store: ArtifactStore, snapshot: str, plan_key: str, row: int | None, out: Path) -> Path:
    """Write one grasp as a posed scene: ``.glb`` (glTF) or ``.xml`` (MJCF, with the object mesh beside it)."""
    from pipeline.scene_export import write_glb, write_mjcf

    if out.suffix not in (".glb", ".xml"):
        raise UserInputError(f"--out {str(out)!r}: expected a .glb (glTF) or .xml (MJCF) file name")
    if plan_key not in store.keys("plan", snapshot=snapshot):
        raise UserInputError(f"snapshot {snapshot} has no plan result {plan_key!r}: expected one of "
                             f"{store.keys('plan', snapshot=snapshot)}")
    grasps = store.read(Grasps, plan_key, snapshot=snapshot)
    i = grasps.best_index() if row is None else row
    if not 0 <= i < len(grasps.energy):
        raise UserInputError(f"--row {row}: expected 0..{len(grasps.energy) - 1}")
    obj = _object_for(grasps.object_name, grasps.object_hash)
    hand = _hand_for(grasps.hand_name)
    write = write_glb if out.suffix == ".glb" else write_mjcf
    return write(out, obj, hand, grasps.joints[i], grasps.T_object_palm[i])


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipeline.export", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    for name in ("dataset", "grasp"):
        p = sub.add_parser(name)
        p.add_argument("--store", type=Path, default=Path("outputs/store"))
        p.add_argument("--tag", default=None)
        p.add_argument("--snapshot", default=None)
        p.add_argument("--out", type=Path, required=True)
        if name == "grasp":
            p.add_argument("--plan-key", required=True)
            p.add_argument("--row", type=int, default=None, help="grasp row (default: the best grasp)")
    args = parser.parse_args(argv)
    try:
        store = ArtifactStore(args.store, create=False)
        snapshot = resolve_snapshot(store, args.tag, args.snapshot)
        if args.what == "dataset":
            table, heat_table, contact_table = export_dataset(store, snapshot, args.out)
            print(f"wrote {args.out}: {len(table)} grasps ({len(contact_table)} contacts) and "
                  f"{heat_table['heatmap_key'].nunique()} heatmaps ({len(heat_table)} approach points) "
                  f"from snapshot {snapshot}")
        else:
            path = export_grasp(store, snapshot, args.plan_key, args.row, args.out)
            print(f"wrote {path}")
    except (UserInputError, StoreError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except OSError as exc:  # --out where nothing can be written
        print(f"error: --out {str(args.out)!r}: cannot write there ({exc.strerror or type(exc).__name__})",
              file=sys.stderr)
        return EXIT_USER_ERROR
    return 0


if __name__ == "__main__":
    sys.exit(main())
