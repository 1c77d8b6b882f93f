"""Grasps executed end to end on the MuJoCo twin: the execute stage starts a twin server process,
connects over Zenoh on loopback, and runs every phase (stages/execute.py, hardware/).

The planner's grasps are not used (the plan stage does not yet find functional grasps that the
simulation confirms), so these tests build their grasps themselves, deterministically:

- :func:`wrap_grasp`: the hand wrapped around a vertical axis of the tool (the drill's grip,
  the spray's neck) at a given azimuth, height and sideways shift; the palm moved toward the axis
  until it is 2 mm off the surface (collision spheres against the tool's signed distance grid),
  then every finger closed onto the tool by GraspIt's auto-grasp (:func:`stages.autograsp.close_fingers`).
  The parameters per tool were picked by a search over that family (the functional finger's pad in
  front of the functional part, facing t) and the twin's verdict.
- :func:`cylinder_grasp`: a power grasp of a cylinder lying under the palm, whose functional part
  is the patch under the functional finger's pad (the tool is built around the grasp).

Each test asserts that every phase reached its goal and reads the twin's verdicts (lift, press).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import trimesh

from hardware.robot import compose_robot
from pipeline.config import compose
from stages import execute
from stages.autograsp import close_fingers
from stages.hand_model import HandModel
from stages.object_geometry import SDFGrid
from stages.object_model import ObjectModel, load_object
from stages.reach import resolve_functional_finger
from stages.sample import SampleParams
from stages.sample import run as run_sample
from stages.simulate import closing_signs


@dataclass(frozen=True)
class PlanLike:
    """A grasps artifact as the plan stage's (the fields the execute stage reads), G = 1."""

    T_object_palm: np.ndarray
    joints: np.ndarray
    finger: str
    object_name: str
    object_hash: str
    hand_name: str


def open_hand(hand: HandModel, rest: str) -> tuple[torch.Tensor, np.ndarray]:
    """Joints (n,) of the open hand: closing DOF at their opening limit, the others at ``rest`` (the eigengrasp
    origin, or 0), and the closing signs (n_dof,)."""
    lo, hi = hand.a_lower.numpy(), hand.a_upper.numpy()
    a_rest = np.clip(hand.eigen_origin.numpy() if rest == "origin" else np.zeros(hand.n_dof), lo, hi)
    sign = closing_signs(hand, hand.joints_from_dofs(torch.as_tensor(a_rest)).numpy())
    a_open = np.where(sign > 0, lo, np.where(sign < 0, hi, a_rest))
    return hand.joints_from_dofs(torch.as_tensor(a_open)), sign


def palm_rotation(hand: HandModel, axis: np.ndarray, approach: np.ndarray) -> np.ndarray:
    """(3, 3) palm orientation in the object frame: palm x along ``axis``, the approach axis along ``approach``."""
    a_p = hand.palm_approach.numpy()
    x_p = np.array([1.0, 0.0, 0.0])
    B_p = np.stack([x_p, a_p, np.cross(a_p, x_p)], 1)
    B_o = np.stack([axis, approach, np.cross(approach, axis)], 1)
    return B_o @ B_p.T


def wrap_grasp(
    hand: HandModel, obj: ObjectModel, center: tuple[float, float], azimuth_deg: float, up: int, height: float,
    shift: float, rest: str,
) -> tuple[np.ndarray, np.ndarray]:
    """The hand wrapped around the vertical axis through ``center`` (x, y), metres (module docstring).

    The palm's x axis is vertical (``up`` = +1 or -1), its approach axis points at the axis from azimuth
    ``azimuth_deg``; ``height`` (m) is the palm point's height, ``shift`` (m) moves it sideways. Returns
    T_object_palm (4, 4) and the joints (n,) after closing.
    """
    samples = run_sample(SampleParams(points=50, surface_samples=2000, sdf_spacing=0.004), obj, seed=0)
    sdf = SDFGrid(samples.sdf_values, samples.sdf_origin, samples.sdf_spacing)
    phi = np.radians(azimuth_deg)
    radial = np.array([np.cos(phi), np.sin(phi), 0.0])
    axis, approach = np.array([0.0, 0.0, float(up)]), -radial
    R = palm_rotation(hand, axis, approach)
    q_open, _ = open_hand(hand, rest)
    p_axis = np.array([center[0], center[1], height]) + shift * np.cross(approach, axis)
    palm = ~hand.tree.moves[hand.sphere_body].any(dim=-1)
    T = np.eye(4)
    T[:3, :3] = R
    best = None
    for d in np.linspace(0.15, 0.0, 151):  # the closest palm placement 2 mm off the surface, nothing penetrating
        T[:3, 3] = p_axis - d * approach - R @ hand.palm_point.numpy()
        dist, _ = sdf(hand.spheres(q_open, torch.as_tensor(T)))
        gap = dist - hand.sphere_radius
        if gap[palm].min() > 0.002 and gap.min() > -0.001:
            best = d
    assert best is not None, "no collision-free palm placement"
    T[:3, 3] = p_axis - best * approach - R @ hand.palm_point.numpy()
    res = close_fingers(hand, q_open[None], torch.as_tensor(T)[None], sdf)
    return T, res.q[0].numpy()


def cylinder_grasp(
    hand: HandModel, finger: str, radius: float, shift: float, rest: str, directory: Path, length: float = 0.2
) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """A power grasp of a cylinder (axis along the object's x) under the palm (module docstring).

    Returns the object spec (a mesh file in ``directory``; functional part = the 4 cm patch under the
    functional finger's pad, pressed along the pad's normal), T_object_palm (4, 4) and the joints (n,).
    """
    R = palm_rotation(hand, np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, -1.0]))
    a_p = hand.palm_approach.numpy()
    c_palm = hand.palm_point.numpy() + (radius + 0.002) * a_p + shift * np.cross(a_p, [1.0, 0.0, 0.0])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ c_palm
    spacing, margin = 0.002, 0.03
    origin = -np.array([length / 2 + margin, radius + margin, radius + margin])
    axes = [origin[k] + spacing * np.arange(int(np.ceil(-2 * origin[k] / spacing)) + 1) for k in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    radial, axial = np.hypot(Y, Z) - radius, np.abs(X) - length / 2
    outside = np.hypot(np.maximum(radial, 0.0), np.maximum(axial, 0.0))
    sdf = SDFGrid(np.where((radial > 0) | (axial > 0), outside, np.maximum(radial, axial)), origin, spacing)
    q_open, _ = open_hand(hand, rest)
    q = close_fingers(hand, q_open[None], torch.as_tensor(T)[None], sdf).q[0].numpy()
    f = hand.finger_index(finger)
    pad = hand.pads(torch.as_tensor(q), torch.as_tensor(T)).position[f].numpy()
    point = np.array([pad[0], *(pad[1:] * radius / np.linalg.norm(pad[1:]))])  # the surface point under the pad
    t = -np.array([0.0, *point[1:]]) / radius  # pressed into the surface
    mesh = trimesh.creation.cylinder(radius, length, sections=64)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    path = directory / f"cylinder_{hand.name}.stl"
    mesh.export(path)
    spec = {
        "name": f"cylinder_{hand.name}",
        "mesh": {"source": "file", "path": str(path), "scale": 1.0},
        "functional_part": {"box": {"center": point.tolist(), "half_extents": [0.02, 0.02, 0.02]}},
        "function_direction": t.tolist(),
        "functional_point": point.tolist(),
        "functional_finger": "index",
        "mass": 0.3,
        "friction": 0.8,
    }
    return spec, T, q


def run_on_twin(
    hand_cfg: dict[str, Any], obj_cfg: dict[str, Any], T: np.ndarray, q: np.ndarray, cache: Path, **params: Any
) -> execute.ExecutionResult:
    hand = HandModel.load(hand_cfg["metadata"])
    obj = load_object(obj_cfg)
    finger = resolve_functional_finger(hand, obj, None)
    grasps = PlanLike(T[None], q[None], finger, obj.name, obj.content_hash(), hand.name)
    lines: list[str] = []
    t0 = time.monotonic()
    # Nominal speeds near the twin's limits (conf/hardware/robot.yaml) keep the tests short.
    fast = {"joint_speed": 2.8, "joint_acceleration": 28.0, "wrist_speed": 0.29, "wrist_acceleration": 1.9}
    params = {**fast, **params}
    result = execute.run(execute.ExecuteParams(twin_overrides=(f"twin.cache_dir={cache}",), **params), compose_robot([])["hardware"], grasps, obj, hand, hand_cfg, obj_cfg, log=lines.append)
    print(f"\n{obj.name} x {hand.name}: {time.monotonic() - t0:.1f} s\n" + "\n".join(lines) + "\n  " + result.summary())
    return result


def check_execution(result: execute.ExecutionResult) -> None:
    """Every phase reached its goal and the log is complete and consistent."""
    assert result.phase_status == ["ok"] * len(execute.PHASES), result.summary()
    assert result.command_accepted.all() and len(result.command_seq) == 8  # hand 5, wrist 3
    assert len(result.state_time) > 100 and np.all(np.diff(result.state_time) >= 0)
    assert set(np.unique(result.state_phase)) >= set(range(len(execute.PHASES)))
    assert len(result.log_lines()) == len(result.command_seq) + len(result.state_time)


@pytest.fixture(scope="module")
def cache(request: pytest.FixtureRequest) -> Path:
    """Convex decompositions, kept between test sessions in pytest's cache (keyed by content and CoACD version)."""
    return Path(request.config.cache.mkdir("funcgrasp_coacd"))


def test_cylinder_power_grasp_is_lifted_and_pressed(cache: Path, tmp_path: Path) -> None:
    """A Shadow Hand Lite power grasp of a 5 cm cylinder (the index finger's patch is the functional part): every
    phase reaches its goal, the twin sees the tool lifted and the patch pressed."""
    hand_name, finger, radius, shift, rest, params = "shadow", "ff", 0.025, 0.02, "origin", {}
    hand_cfg = compose([f"+hand={hand_name}"])["hand"]
    hand = HandModel.load(hand_cfg["metadata"])
    spec, T, q = cylinder_grasp(hand, finger, radius, shift, rest, tmp_path)
    result = run_on_twin(hand_cfg, spec, T, q, cache, **params)
    check_execution(result)
    assert result.outcome == "succeeded", result.summary()
    assert result.lifted and result.lift_height > 0.05
    assert result.pressed and result.press_force >= 1.0


#: A grasp of the tall trigger spray with the Barrett from the reach stage (its palm placement and f1 configuration
#: for approach point 0 of ``reach.angle_tolerance_deg=60``, 32 trials) closed by auto-grasp; frozen here because
#: the reach stage takes about 15 s. Object frame, metres and radians, HandModel joint order.
SPRAY_BARRETT_T = np.array([
    [0.18899905266730893, 0.2939479620669657, 0.9369492802108007, -0.03895230878172192],
    [0.5067241005362597, 0.7881019221035158, -0.3494653721221353, 0.011214288724554052],
    [-0.8411361625959132, 0.5408234055340262, 0.0, 0.24026506155919114],
    [0.0, 0.0, 0.0, 1.0],
])
SPRAY_BARRETT_Q = np.array([1.2535525996822536, 0.25334624351505053, 0.08444866338960233, 0.0, 0.17, 0.05666661,
                            0.25645263671875007, 0.08548412675537112])


@pytest.mark.parametrize("case", ["drill_shadow", "spray_barrett"])
def test_drill_and_spray_run_every_phase_and_the_twin_judges_lift_and_press(case: str, cache: Path) -> None:
    """The paper's objects: the 1.03 kg drill with the Shadow Hand Lite (a wrap of its grip), the tall spray with the
    Barrett. Both are lifted; the press is judged and reported (with these grasps the functional finger does not stay
    on the trigger once the tool is lifted: see the printed verdicts)."""
    obj_name, hand_name = case.split("_")
    cfg = compose([f"+object={obj_name}", f"+hand={hand_name}"])
    if case == "drill_shadow":
        hand, obj = HandModel.load(cfg["hand"]["metadata"]), load_object(cfg["object"])
        T, q = wrap_grasp(hand, obj, center=(-0.09, 0.0), azimuth_deg=270.0, up=1, height=0.131, shift=-0.02,
                          rest="origin")
    else:
        T, q = SPRAY_BARRETT_T, SPRAY_BARRETT_Q
    result = run_on_twin(cfg["hand"], cfg["object"], T, q, cache)
    check_execution(result)
    assert result.lifted and result.lift_height > 0.05, result.summary()
    assert result.pressed is not None and np.isfinite(result.press_force)
    assert result.outcome == ("succeeded" if result.pressed else "failed")
