"""The contact report of a planned grasp (pipeline/contact_report.py).

References: closed-form cones of push directions; the Ferrari-Canny epsilon of stages/grasp_quality.py
(qhull over the linearised friction cones), which must be 0 wherever the report says the holding
contacts are one-sided; and for a planned grasp the exact mesh distance (trimesh's closest points),
not the SDF grid the report reads.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from conftest import random_artifact, run

from pipeline.config import compose
from pipeline.contact_report import (
    VERDICTS,
    GraspContact,
    contact_summary,
    grasp_contacts,
    holding_cone,
    one_sided,
    palm_offset,
    verdict,
)
from pipeline.runner import RunResult
from stages.artifacts import Grasps
from stages.grasp_quality import epsilon_volume
from stages.hand_model import HandModel
from stages.object_model import load_object
from stages.plan import PlanParams

f64 = torch.float64


def contact(push: np.ndarray, role: str = "holding", point: np.ndarray | None = None) -> GraspContact:
    push = np.asarray(push, dtype=np.float64) / np.linalg.norm(push)
    return GraspContact("link", None if role == "palm" else "f", role, -push if point is None else point, push, 0.0, 0)


def cone_of(half_angle_deg: float, n: int, axis: np.ndarray) -> list[np.ndarray]:
    """``n`` unit vectors at ``half_angle_deg`` from ``axis``, evenly around it."""
    axis = axis / np.linalg.norm(axis)
    t1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(axis, t1)
    a = math.radians(half_angle_deg)
    return [math.cos(a) * axis + math.sin(a) * (math.cos(p) * t1 + math.sin(p) * t2)
            for p in np.linspace(0, 2 * math.pi, n, endpoint=False)]


def test_holding_cone_is_the_narrowest_cone_of_the_pushes() -> None:
    axis = np.array([0.3, -0.5, 0.8])
    contacts = [contact(v) for v in cone_of(30.0, 6, axis)]
    cone = holding_cone([*contacts, contact(np.array([1.0, 0.0, 0.0]), role="functional")])  # not holding
    assert cone is not None
    assert np.degrees(np.arccos(cone[0] @ axis / np.linalg.norm(axis))) < 0.1 and abs(cone[1] - 30.0) < 0.1
    # atan(0.7) = 35 degrees: 30 + 35 < 90, one-sided; atan(2) = 63 degrees: 93 > 90, not provably.
    assert one_sided(contacts, 0.7) and not one_sided(contacts, 2.0)
    # Opposite pushes (a pinch) fit in no cone narrower than 90 degrees.
    assert holding_cone([contact(np.array([0, 0, 1.0])), contact(np.array([0, 0, -1.0]))]) is None
    assert holding_cone([contact(np.array([0, 0, 1.0]), role="functional")]) is None
    line = contact_summary(contacts, 0.7)
    assert "palm does not touch" in line and "within 30 deg" in line and "one-sided at friction 0.7" in line
    # A palm off the object is said how far off and which way it faces the holding pushes.
    against = contact_summary(contacts, 0.7, (0.0251, -axis / np.linalg.norm(axis)))
    assert against.startswith("palm does not touch (25.1 mm off; facing against the holding pushes)")
    assert "facing along" in contact_summary(contacts, 0.7, (0.01, axis / np.linalg.norm(axis)))


def test_one_sided_contacts_have_no_force_closure() -> None:
    """Wherever the report says one-sided, the epsilon metric (qhull over the friction cones) is 0."""
    rng = np.random.default_rng(1)
    friction, verdicts = 0.7, []
    for _ in range(60):
        axis = rng.normal(size=3)
        pushes = [v for v in cone_of(rng.uniform(5.0, 80.0), int(rng.integers(3, 7)), axis)]
        pushes = [p + rng.normal(0, 0.05, 3) for p in pushes]
        if rng.uniform() < 0.3:  # some with an opposing contact
            pushes.append(-axis + rng.normal(0, 0.2, 3))
        contacts = [contact(p, point=-p / np.linalg.norm(p) * 0.05) for p in pushes]  # on a 5 cm ball, pushing in
        points = torch.as_tensor(np.array([c.point for c in contacts]))[None]
        normals = torch.as_tensor(np.array([c.push for c in contacts]))[None]
        eps, _ = epsilon_volume(points, normals, torch.ones(1, len(contacts), dtype=torch.bool), friction,
                                torch.zeros(3, dtype=f64), 0.05)
        verdicts.append((one_sided(contacts, friction), float(eps[0])))
    assert all(eps == 0.0 for sided, eps in verdicts if sided)
    # Both kinds occur, so the check above is not empty and the metric does see closure here.
    assert sum(s for s, _ in verdicts) >= 10 and any(eps > 0 for s, eps in verdicts if not s)


def test_verdict_names_the_first_failed_check() -> None:
    g = 5
    grasps = dataclasses.replace(
        random_artifact(Grasps, rows=g),
        success=np.array([True, False, False, False, False]),
        functional_ok=np.array([True, False, True, True, True]),
        force_closure=np.array([True, True, True, False, False]),
    )
    one_way = [contact(v) for v in cone_of(30.0, 4, np.array([0.0, 0.0, 1.0]))]
    pinch = [contact(np.array([0, 0, 1.0]), role="palm"), contact(np.array([0, 0.1, -1.0]))]
    assert verdict(grasps, 0, one_way, 0.7) == "functional grasp"
    assert verdict(grasps, 1, one_way, 0.7) == "pad off the part"
    assert verdict(grasps, 2, one_way, 0.7) == "penetration"  # pad on the part, closure, still not functional
    assert verdict(grasps, 3, one_way, 0.7) == "holding one-sided, palm off"
    assert verdict(grasps, 4, pinch, 0.7) == "holding closure missing, palm on"
    assert {verdict(grasps, i, c, 0.7) for i, c in ((3, one_way), (4, pinch))} <= set(VERDICTS)


@pytest.fixture(scope="module")
def planned(tmp_path_factory: pytest.TempPathFactory) -> tuple[RunResult, list[str], Path]:
    root = tmp_path_factory.mktemp("contact_report")
    result, lines = run(["+object=remote_slim", "+hand=shadow", "sample.points=300", "reach.trials=16",
                         "stages=[plan]", f"store.path={root / 'store'}", "outputs.recording=false"],
                        run_dir=root / "run")
    return result, lines, root / "run"


def test_contacts_of_a_planned_grasp_match_the_exact_mesh(planned: tuple[RunResult, list[str], Path]) -> None:
    result, _, _ = planned
    grasps, samples = result.artifacts["plan"], result.artifacts["sample"]
    obj = load_object(compose(["+object=remote_slim"])["object"])
    hand = HandModel.load(compose(["+hand=shadow"])["hand"]["metadata"])
    distance = PlanParams().contact_distance
    mesh = trimesh.Trimesh(obj.mesh.vertices, obj.mesh.faces)
    checked, errors = 0, []
    for row in range(len(grasps.energy)):
        contacts = grasp_contacts(hand, samples, grasps, row, distance)
        # The report finds the links the plan stage counted.
        assert len({c.link for c in contacts}) == grasps.contact_count[row]
        if not contacts:
            continue
        q = torch.as_tensor(grasps.joints[row])[None]  # the planner's joints are in the hand's order
        centers = hand.spheres(q, torch.as_tensor(grasps.T_object_palm[row])[None])[0].numpy()
        index = [c.sphere for c in contacts]
        closest, dist, _ = trimesh.proximity.closest_point(mesh, centers[index])
        outside = ~mesh.contains(centers[index])
        radius = hand.sphere_radius.numpy()[index]
        for k, c in enumerate(contacts):
            # Nearly all within half the SDF grid's 2.5 mm spacing of the exact nearest point (measured: 0.2 mm
            # median, 0.9 mm at most); at concave edges the grid's blurred gradient can move it by about two.
            error = float(np.linalg.norm(c.point - closest[k]))
            errors.append(error)
            assert error < 5e-3, (c, closest[k])
            if outside[k] and dist[k] > 1e-3 and error < 1.25e-3:
                assert c.push @ (closest[k] - centers[index][k]) / dist[k] > 0.99
                assert abs(c.gap - (dist[k] - radius[k])) < 0.5e-3
            assert c.gap <= distance + 1e-9
            body = hand.sphere_body[c.sphere]
            assert (c.role == "palm") == (int(body) == hand.palm_body)
            assert (c.role == "functional") == (c.finger == grasps.finger)
            checked += 1
    assert checked >= 5 and np.mean(np.array(errors) < 1.25e-3) >= 0.9


def test_palm_offset_matches_the_exact_mesh(planned: tuple[RunResult, list[str], Path]) -> None:
    result, _, _ = planned
    grasps, samples = result.artifacts["plan"], result.artifacts["sample"]
    obj = load_object(compose(["+object=remote_slim"])["object"])
    hand = HandModel.load(compose(["+hand=shadow"])["hand"]["metadata"])
    mesh = trimesh.Trimesh(obj.mesh.vertices, obj.mesh.faces)
    palm = (hand.sphere_body == hand.palm_body).numpy()
    for row in range(len(grasps.energy)):
        gap, approach = palm_offset(hand, samples, grasps, row)
        T = grasps.T_object_palm[row]
        centers = hand.spheres(torch.as_tensor(grasps.joints[row])[None], torch.as_tensor(T)[None])[0].numpy()[palm]
        _, dist, _ = trimesh.proximity.closest_point(mesh, centers)
        if (~mesh.contains(centers)).all():
            assert abs(gap - float((dist - hand.sphere_radius.numpy()[palm]).min())) < 1e-3
        assert np.allclose(approach, T[:3, :3] @ hand.palm_approach.numpy())


def test_the_run_summary_lists_the_contacts(planned: tuple[RunResult, list[str], Path]) -> None:
    result, lines, run_dir = planned
    grasps = result.artifacts["plan"]
    report = result.contacts
    assert report is not None and report.shown == grasps.best_index()
    assert [a for a, _, _ in report.attempts] == list(range(grasps.attempts))
    printed = next(line for line in lines if line.startswith("contacts of grasp"))
    assert printed == f"contacts of grasp {report.shown}: {report.summary(report.shown, report.contacts)}"
    md = (run_dir / "summary.md").read_text()
    assert f"## Contacts of grasp {report.shown} (the shown grasp)" in md and "## Each attempt's result" in md
    for link in {c.link for c in report.contacts}:
        assert f"| {link} |" in md
    record = json.loads((run_dir / "summary.json").read_text())["contacts"]
    assert record["shown_grasp"] == report.shown and len(record["contacts"]) == len(report.contacts)
    assert [c["sphere"] for c in record["contacts"]] == [c.sphere for c in report.contacts]
    assert record["friction"] == load_object(compose(["+object=remote_slim"])["object"]).friction
