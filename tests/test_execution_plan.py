"""The execute stage's approach check: which straight approach onto a grasp clears the tool (stages/execution_plan.py).

References: closed-form angles for the approach directions; the exact mesh distance (libigl, independent of the
hand's SDF grid) of a box whose position relative to the palm is known.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from pipeline.config import compose
from stages import execute, execution_plan
from stages.hand_model import HandModel
from stages.object_geometry import signed_distance
from stages.object_model import ObjectModel, load_object

GAP = 0.01  # m between the palm's contact point and the box face at the grasp


@pytest.fixture(scope="module")
def barrett() -> HandModel:
    return HandModel.load(compose(["+object=spray", "+hand=barrett"])["hand"]["metadata"])


def box_below_palm(hand: HandModel, directory: Path, gap: float = GAP) -> tuple[ObjectModel, np.ndarray, np.ndarray]:
    """A 20 x 20 x 30 cm block whose top face lies ``gap`` (m) under the palm's contact point (palm facing down, -z).

    Deeper than the hand is long, so that moving the hand up only takes every sphere farther from the block.

    Returns the tool, T_object_palm (4, 4) and the joints (n,), every joint at 0 clamped to its limits.
    """
    a = hand.palm_approach.numpy()
    # A rotation taking the palm's approach axis to -z.
    target = np.array([0.0, 0.0, -1.0])
    v, c = np.cross(a, target), float(a @ target)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    R = np.eye(3) + K + K @ K / (1.0 + c) if c > -1 + 1e-9 else np.diag([1.0, -1.0, -1.0])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ hand.palm_point.numpy() + np.array([0.0, 0.0, gap])  # contact point at (0, 0, gap)
    mesh = trimesh.creation.box(extents=[0.2, 0.2, 0.3])
    mesh.apply_translation([0.0, 0.0, -0.15])  # top face at z = 0
    path = directory / "block.stl"
    mesh.export(path)
    obj = load_object({
        "name": "block",
        "mesh": {"source": "file", "path": str(path), "scale": 1.0},
        "functional_part": {"box": {"center": [0.0, 0.0, 0.0], "half_extents": [0.11, 0.11, 0.005]}},
        "function_direction": [0.0, 0.0, -1.0],
        "functional_point": [0.05, 0.05, 0.0],
        "functional_finger": "index",
        "mass": 0.3,
        "friction": 0.8,
    })
    q = hand.clamp_joints(torch.zeros(hand.n_joints, dtype=hand.dtype)).numpy()
    return obj, T, q


def test_approach_directions_are_the_palm_axis_then_tilted_from_it(barrett: HandModel) -> None:
    rng = np.random.default_rng(0)
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    T = np.eye(4)
    T[:3, :3] = R * np.sign(np.linalg.det(R))
    d = execution_plan.approach_directions(barrett, T)
    a = T[:3, :3] @ barrett.palm_approach.numpy()
    assert d.shape == (1 + len(execution_plan.APPROACH_TILTS_DEG) * execution_plan.APPROACH_AZIMUTHS, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(d[0], a, atol=1e-12)
    tilts = np.degrees(np.arccos(np.clip(d[1:] @ a, -1.0, 1.0))).reshape(len(execution_plan.APPROACH_TILTS_DEG), -1)
    np.testing.assert_allclose(tilts, np.repeat(np.array(execution_plan.APPROACH_TILTS_DEG)[:, None], tilts.shape[1], 1),
                               atol=1e-9)


def test_approach_penetration_against_the_exact_distance(barrett: HandModel, tmp_path: Path) -> None:
    obj, T, q = box_below_palm(barrett, tmp_path)
    finger = "f1"
    # At the grasp itself (no offset, no opening) the check is the exact distance of the spheres at that pose.
    centers = barrett.spheres(torch.as_tensor(q), torch.as_tensor(T)).numpy()
    at_grasp = float((barrett.sphere_radius.numpy() - signed_distance(obj.mesh, centers)).max())
    assert execution_plan.approach_penetration(barrett, obj, T, q, finger, 0.0, 0.0) == pytest.approx(at_grasp, abs=1e-9)
    # Coming down onto the block along the palm's axis moves the hand away from it on the way: no deeper than at
    # the grasp. Coming up through the block (the opposite direction, pre-grasp 5 cm below the grasp) starts the
    # palm 4 cm under the top face: it goes in by about 4 cm minus the gap.
    down = execution_plan.approach_penetration(barrett, obj, T, q, finger, 0.0, 0.05)
    assert down == pytest.approx(at_grasp, abs=1e-9)
    up = execution_plan.approach_penetration(barrett, obj, T, q, finger, 0.0, 0.05, direction=np.array([0.0, 0.0, 1.0]))
    assert up > 0.04 - GAP - 0.005


def test_approach_margin_takes_the_least_tilted_clear_direction(barrett: HandModel, tmp_path: Path) -> None:
    params = execute.ExecuteParams()
    # 25 cm above the block the whole open hand (fingers 18 cm long at most) is clear: the palm's own axis and
    # the widest margin are taken.
    obj, T, q = box_below_palm(barrett, tmp_path, gap=0.25)
    assert execution_plan.approach_penetration(barrett, obj, T, q, "f1", params.open_margin, params.pre_grasp_offset) < 0
    way = execution_plan.approach_margin(barrett, obj, T, q, "f1", params)
    assert way.direction is not None and way.margin == params.open_margin and way.depth < 0
    np.testing.assert_allclose(way.direction, execution_plan.approach_directions(barrett, T)[0], atol=1e-12)
    # A grasp with the palm inside the block clears along no direction: the stage says so (direction None), at the
    # configured margin.
    obj, T_in, q = box_below_palm(barrett, tmp_path, gap=-0.02)
    stuck = execution_plan.approach_margin(barrett, obj, T_in, q, "f1", params)
    assert stuck.direction is None and stuck.margin == params.open_margin and stuck.depth > 0.01
