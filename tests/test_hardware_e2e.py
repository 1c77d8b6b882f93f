"""Grasps executed end to end on the MuJoCo twin: the execute stage starts a twin server process,
connects over Zenoh on loopback, and runs every phase (stages/execution_plan.py, stages/execute.py,
hardware/).

Most grasps here are frozen, so that these tests do not depend on the planner; the last test runs the planner's
own grasps (the spray and the drill with the Barrett, the drill with the Shadow Hand Lite) through plan, simulate
and execute. The frozen ones:

- the drill's grasps with the Shadow Hand Lite (:data:`GRASPS`): palm poses and joints found once by wrapping the
  hand round the grip's axis at a given azimuth, height and sideways shift, moving the palm toward the axis until
  it is 2 mm off the surface and closing every finger by GraspIt's auto-grasp
  (:func:`stages.autograsp.close_fingers`), with the parameters picked by a search over that family (the plan
  stage's drill grasps hold the rear housing, and few pass the simulate stage's lift);
- the spray's grasps with the Barrett: two of the plan stage's own grasps (default config), frozen;
- :func:`cylinder_grasp`: a power grasp of a cylinder lying under the palm, whose functional part
  is the patch under the functional finger's pad (the tool is built around the grasp).

Each test asserts that every phase reached its goal and reads the twin's verdicts (lift, press). The cylinder's
execution is also written as a rerun recording (pipeline/execution_views.py) and read back.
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
from conftest import run as run_pipeline_in_process

from hardware.robot import compose_robot
from pipeline.config import compose
from stages import execute, execution_plan
from stages.artifacts import ExecutionResult, SimResults
from stages.autograsp import close_fingers
from stages.hand_model import HandModel
from stages.object_geometry import SDFGrid
from stages.object_model import ObjectModel, load_object
from stages.reach import resolve_functional_finger
from stages.simulate import GraspInput, SimulateParams, closing_signs
from stages.simulate import run as run_simulate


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


def cylinder_grasp(
    hand: HandModel, finger: str, radius: float, shift: float, rest: str, directory: Path, length: float = 0.2
) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """A power grasp of a cylinder (axis along the object's x) under the palm (module docstring).

    Returns the object spec (a mesh file in ``directory``; functional part = the 4 cm patch under the
    functional finger's pad, pressed along the pad's normal), T_object_palm (4, 4) and the joints (n,).

    The cylinder is rubbery (friction 1.2). At 0.8 it spun 99-158 degrees in the hand when the twin's fixture let
    go in 3 of 40 executions on 2026-12-21, and once its patch left the pad (pressed 0.00 N, lifted 5.2 cm); at
    1.2 none of 40 turned more than 6.2 degrees during the lift. Its mesh has rings every centimetre, so that the
    box's faces form one patch: with trimesh's full-length side triangles the press went uncounted (0.00 N) in
    4 of 8 executions later that day, the pad on the cylinder but its contact on a triangle outside the part.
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
    # Rings every centimetre (docstring): trimesh's cylinder has side triangles the whole length long, of which
    # the box would select every other one (those whose centroid falls in it).
    z = np.linspace(-length / 2, length / 2, round(length / 0.01) + 1)
    profile = np.vstack([[0.0, -length / 2], np.column_stack([np.full_like(z, radius), z]), [0.0, length / 2]])
    mesh = trimesh.creation.revolve(profile, sections=64)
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
        "friction": 1.2,
    }
    return spec, T, q


def run_on_twin(
    hand_cfg: dict[str, Any], obj_cfg: dict[str, Any], T: np.ndarray, q: np.ndarray, cache: Path,
    sim: SimResults | None = None, twin: tuple[str, ...] = (), **params: Any
) -> ExecutionResult:
    """Execute the grasp ``T`` (4, 4), ``q`` (n,), or the rows ``T`` (G, 4, 4), ``q`` (G, n) with the simulate
    stage's results ``sim`` of them, on a twin the execute stage starts (``twin``: more of its overrides);
    prints the phases."""
    hand = HandModel.load(hand_cfg["metadata"])
    obj = load_object(obj_cfg)
    finger = resolve_functional_finger(hand, obj, None)
    T, q = np.asarray(T).reshape(-1, 4, 4), np.asarray(q).reshape(-1, hand.n_joints)
    grasps = PlanLike(T, q, finger, obj.name, obj.content_hash(), hand.name)
    lines: list[str] = []
    t0 = time.monotonic()
    # Nominal speeds near the twin's limits (conf/hardware/robot.yaml) keep the tests short.
    fast = {"joint_speed": 2.8, "joint_acceleration": 28.0, "wrist_speed": 0.29, "wrist_acceleration": 1.9}
    params = {**fast, **params}
    result = execute.run(
        execute.ExecuteParams(twin_overrides=(f"twin.cache_dir={cache}", *twin), **params),
        compose_robot([])["hardware"],
        grasps, obj, hand, hand_cfg, obj_cfg, log=lines.append, sim=sim,
    )
    print(f"\n{obj.name} x {hand.name}: {time.monotonic() - t0:.1f} s\n" + "\n".join(lines) + "\n  " + result.summary())
    return result


def check_execution(result: ExecutionResult) -> None:
    """Every phase reached its goal and the log is complete and consistent."""
    assert result.phase_status == ["ok"] * len(execution_plan.PHASES), result.summary()
    assert result.command_accepted.all() and len(result.command_seq) == 8  # hand 5, wrist 3
    assert len(result.state_time) > 100 and np.all(np.diff(result.state_time) >= 0)
    assert set(np.unique(result.state_phase)) >= set(range(len(execution_plan.PHASES)))
    assert len(result.log_lines()) == len(result.command_seq) + len(result.state_time)


@pytest.fixture(scope="module")
def cache(request: pytest.FixtureRequest) -> Path:
    """Convex decompositions, kept between test sessions in pytest's cache (keyed by content and CoACD version)."""
    return Path(request.config.cache.mkdir("funcgrasp_coacd"))


@pytest.fixture(scope="module")
def cylinder_run(cache: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[ExecutionResult, HandModel,
                                                                                ObjectModel]:
    """A Shadow Hand Lite power grasp of a 5 cm cylinder executed on the twin (the index finger's patch is the
    functional part): the result, the hand and the tool."""
    hand_name, finger, radius, shift, rest = "shadow", "ff", 0.025, 0.02, "origin"
    hand_cfg = compose([f"+hand={hand_name}"])["hand"]
    hand = HandModel.load(hand_cfg["metadata"])
    spec, T, q = cylinder_grasp(hand, finger, radius, shift, rest, tmp_path_factory.mktemp("cylinder"))
    return run_on_twin(hand_cfg, spec, T, q, cache), hand, load_object(spec)


def test_cylinder_power_grasp_is_lifted_and_pressed(
    cylinder_run: tuple[ExecutionResult, HandModel, ObjectModel],
) -> None:
    """Every phase reaches its goal, the twin sees the tool lifted and the patch pressed."""
    result = cylinder_run[0]
    check_execution(result)
    assert result.outcome == "succeeded", result.summary()
    assert result.lifted and result.lift_height > 0.05
    assert result.pressed and result.press_force >= 1.0
    # The logged tool poses: at rest on the fixture before the lift, 10 cm higher (the lift) by its end.
    i_lift = execution_plan.PHASES.index("lift")
    t_lift = result.phase_start[i_lift]
    before = result.object_pose[result.object_time < t_lift]
    after = result.object_pose[result.object_time > t_lift + result.phase_seconds[i_lift]]
    assert len(before) > 10 and np.abs(before[:, :3, 3] - before[0, :3, 3]).max() < 0.002
    assert after[0, 2, 3] - before[0, 2, 3] == pytest.approx(0.1, abs=0.02)
    # The press verdict is the largest of the twin's press figures logged during actuate.
    i_act = execution_plan.PHASES.index("actuate")
    t0, t1 = result.phase_start[i_act], result.phase_start[i_act + 1]
    during = (result.twin_time >= t0) & (result.twin_time < t1)
    assert during.sum() >= 2 and result.twin_press[during].max() == pytest.approx(result.press_force, abs=1e-9)
    # The simulated time the twin dropped, by each status sample: never negative, never taken back.
    assert len(result.twin_dropped) == len(result.twin_time) and result.twin_dropped[0] >= 0
    assert np.all(np.diff(result.twin_dropped) >= 0)
    assert 0 <= result.dropped_during_phases() <= result.twin_dropped[-1]
    assert ("dropped" in result.summary()) == (result.dropped_during_phases() > 0)


def test_a_twin_that_falls_behind_the_wall_clock_says_so(cache: Path, tmp_path: Path) -> None:
    """A twin allowed to lag only 1 ms behind the wall clock, less than its 2 ms physics step, can hardly step at
    all and drops nearly all the time: the result counts it and its summary says so, whatever became of the
    grasp (the motion stalls, so the first phase times out)."""
    hand_cfg = compose(["+hand=shadow"])["hand"]
    hand = HandModel.load(hand_cfg["metadata"])
    spec, T, q = cylinder_grasp(hand, "ff", 0.025, 0.02, "origin", tmp_path)
    result = run_on_twin(hand_cfg, spec, T, q, cache, twin=("twin.max_lag=0.001",))
    span = result.twin_time[-1] - result.phase_start[0]  # wall seconds from the first phase to the last sample
    assert result.dropped_during_phases() > 0.5 * span > 0.5
    assert f"dropped {result.dropped_during_phases():.2f} s of simulated time" in result.summary()


def read_rrd(path: Path) -> dict[str, Any]:
    """Entity path -> its rows as a pyarrow table ("<entity>:static" for static rows)."""
    from collections import defaultdict

    import pyarrow as pa
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    assert len(reader.recordings()) == 1
    batches: dict[str, list[Any]] = defaultdict(list)
    for chunk in reader.stream().to_chunks():
        batches[chunk.entity_path + (":static" if chunk.is_static else "")].append(chunk.to_record_batch())
    return {entity: pa.Table.from_batches(b) for entity, b in batches.items()}


def test_execution_recording_holds_joints_phases_wrist_and_posed_hand(
    cylinder_run: tuple[ExecutionResult, HandModel, ObjectModel], tmp_path: Path,
) -> None:
    """The .rrd of the cylinder execution read back: every joint's series, the phases with their status, the palm's
    path and poses, and the hand bodies posed where the hand model's own kinematics puts them."""
    import pyarrow as pa
    import rerun as rr

    from pipeline.execution_views import TIMELINE, joint_entity, write_execution_recording

    result, hand, obj = cylinder_run
    path = write_execution_recording(tmp_path / "rec" / "execution.rrd", result, hand, obj)
    tables = read_rrd(path)

    def seconds(table: pa.Table) -> np.ndarray:
        return table.column(TIMELINE).cast(pa.int64()).to_numpy() / 1e9

    def column(table: pa.Table, name: str) -> np.ndarray:
        return np.array(table.column(name).to_pylist(), dtype=np.float64).reshape(table.num_rows, -1)

    # Joint series: one entity per joint, every state sample at its time.
    for j, name in enumerate(result.joint_names):
        table = tables["/" + joint_entity(name)]
        order = np.argsort(seconds(table), kind="stable")
        assert np.allclose(seconds(table)[order], result.state_time, atol=1e-9)
        assert np.allclose(column(table, "Scalars:scalars")[order, 0], result.state_q[:, j])
    # Phases: one line each at its start, with its status.
    phases = tables["/phase"]
    texts = phases.column("TextLog:text").to_pylist()
    assert [t[0].split(":")[0] for t in texts] == list(execution_plan.PHASES)
    assert all(": ok in " in t[0] for t in texts)
    assert np.allclose(np.sort(seconds(phases)), result.phase_start, atol=1e-9)
    assert tables["/commands"].num_rows == len(result.command_seq)
    # The wrist: its path (static) and its poses.
    path_rows = tables["/world/wrist/path:static"]
    strip = np.array(path_rows.column("LineStrips3D:strips").to_pylist()[0][0], dtype=np.float64)
    assert np.allclose(strip, result.wrist_pose[:, :3, 3], atol=1e-6)
    # The palm body of the posed hand sits at the wrist's pose nearest in time; a fingertip where HandModel's
    # forward kinematics (torch, independent of MuJoCo's) puts it.
    palm = tables["/world/hand/" + rr.escape_entity_path_part(hand.meta.palm.body)]
    k = np.argsort(seconds(palm), kind="stable")
    t_palm, p_palm = seconds(palm)[k], column(palm, "Transform3D:translation")[k]
    near = np.abs(result.wrist_time[None, :] - result.state_time[:, None]).argmin(1)
    assert np.allclose(t_palm, result.state_time, atol=1e-9)
    assert np.allclose(p_palm, result.wrist_pose[near, :3, 3], atol=1e-6)
    tip_body = hand.tree.body_names[int(hand.pad_body[hand.finger_index(result.finger)])]
    tip = tables["/world/hand/" + rr.escape_entity_path_part(tip_body)]
    k = np.argsort(seconds(tip), kind="stable")
    p_tip = column(tip, "Transform3D:translation")[k]
    b = hand.tree.body_names.index(tip_body)
    for i in (0, len(result.state_time) // 2, len(result.state_time) - 1):
        poses = hand.forward(torch.as_tensor(result.state_q[i]), torch.as_tensor(result.wrist_pose[near[i]]))
        expected = poses.transform_points(torch.tensor([b]), torch.zeros(1, 3, dtype=hand.dtype))[0].numpy()
        assert np.allclose(p_tip[i], expected, atol=1e-6)
    assert any(e.startswith(f"/world/hand/{rr.escape_entity_path_part(tip_body)}/") for e in tables)
    # The tool: its mesh (static) and its poses; the twin's figures; the summary.
    assert "/world/object/mesh:static" in tables
    assert tables["/world/object"].num_rows == len(result.object_time) > 10
    assert tables["/twin/press_force_n"].num_rows == tables["/twin/dropped_time_s"].num_rows == len(result.twin_time)
    assert result.outcome in tables["/summary:static"].column("TextLog:text").to_pylist()[0][0]
    # Another hand's result is refused in one line.
    barrett = HandModel.load(compose(["+hand=barrett"])["hand"]["metadata"])
    with pytest.raises(ValueError, match="not of hand 'barrett'"):
        write_execution_recording(tmp_path / "x.rrd", result, barrett, obj)


#: The grasps of the paper's objects, G = 2 rows each: T_object_palm (G, 4, 4) and the joints (G, n). Row 0 is a grasp
#: the twin lifts but whose functional finger is not on the trigger, row 1 one the simulate stage passes (lift, press,
#: disturbance); the execute stage must pick row 1. Frozen from the hand wrapped round a vertical axis (module
#: docstring; palm x axis up, the approach axis pointing at the axis from the azimuth, the palm point at the height
#: moved sideways by the shift, the fingers opened from the eigengrasp origin or zero and closed by
#: ``close_fingers``), the parameters found by a search (grip axis centre x in -0.15..-0.09 m, azimuth 250..290 deg,
#: palm height 0.115..0.15 m, shift -0.02..0.02 m, rest origin or zero) for row 1 with the functional finger's pad
#: within 4 mm of the functional part and facing t (cosine > 0.5), then the simulate stage's lift and press
#: (SimulateParams() defaults). Object frame, metres and radians, HandModel joint order.
GRASPS: dict[str, tuple[np.ndarray, np.ndarray]] = {
    # The drill (1.03 kg) with the Shadow Hand Lite. Row 0: grip axis (-0.15, 0) m, azimuth 270 deg, height 0.141 m,
    # shift 0.01 m, rest origin: the index pad ends 19 mm off the trigger; simulate: lift ok (0.53 cm), press 0 N.
    # Row 1: (-0.12, 0) m, 270 deg, 0.135 m, -0.01 m, origin: the index pad 3.9 mm from the trigger's face, facing t
    # (cosine 0.95); simulate: lift ok (0.37 cm), press 4.14 N, passed. Of the search's simulate passes (all at
    # 0.135 m, 260-270 deg) this one pressed most reliably on the twin: 4.7-8.0 N in 18 of 19 executions (one 0 N);
    # the 260 deg ones pressed 0 N in a third to two thirds of theirs.
    "drill_shadow": (
        np.array([
            [[0.0, -1.8369701987210297e-16, 1.0, -0.19],
             [0.0, -1.0, -1.8369701987210297e-16, -0.03849999999999999],
             [1.0, 0.0, 0.0, 0.13699999999999998],
             [0.0, 0.0, 0.0, 1.0]],
            [[0.0, -1.8369701987210297e-16, 1.0, -0.18],
             [0.0, -1.0, -1.8369701987210297e-16, -0.05049999999999999],
             [1.0, 0.0, 0.0, 0.131],
             [0.0, 0.0, 0.0, 1.0]],
        ]),
        np.array([
            [0.0, 0.11344677734375008, 0.18772338867187507, 0.18772338867187507, 0.0, 0.32208691406250023,
             0.2920434570312501, 0.2920434570312501, 0.0, 0.5380000000000004, 0.40000000000000024,
             0.40000000000000024, -1.047, 0.6, -0.2979999999999996, 0.13800000000000007],
            [0.0, 0.48800000000000043, 0.3750000000000002, 0.3750000000000002, 0.0, 0.6080000000000004,
             0.4350000000000003, 0.4350000000000003, 0.0, 0.8980000000000006, 0.5800000000000004,
             0.5800000000000004, -1.047, 0.6, -0.4279999999999997, 0.008000000000000063],
        ]),
    ),
    # The tall spray with the Barrett: rows 2 and 0 of the plan stage's grasps (default config, seed 0; the plan's
    # rank 0 is a functional grasp, pad 0.3 mm / 5 deg from the trigger, holding epsilon 0.023). Simulate
    # (SimulateParams()): row 0 drops the spray (lift 6.8 cm), row 1 lifts (0.33 cm) and presses (6.9 N).
    "spray_barrett": (
        np.array([
            [[-0.5418115992990342, -0.7235827031984697, 0.42763098870055927, -0.044845983386039734],
             [-0.6037193360559744, 0.6890234482159848, 0.40096090966662506, -0.019230108708143234],
             [-0.5847761572919642, -0.04092382485239188, -0.8101617655890053, 0.2950159013271332],
             [0.0, 0.0, 0.0, 1.0]],
            [[0.05611828818297806, -0.3338346943533429, 0.9409596880724606, -0.044776801019907],
             [-0.056848869187416384, 0.9398475316607938, 0.336830555774302, -0.0068968115374445915],
             [-0.9968043658629934, -0.07239484841563837, 0.0337645097602867, 0.22526049613952637],
             [0.0, 0.0, 0.0, 1.0]],
        ]),
        np.array([
            [2.703625087738037, 0.97890704870224, 0.32630202326506375, 2.703625087738037, 1.1444648772982782,
             0.38148791094446693, 1.079464877298278, 0.3598212659444669],
            [2.876462106704712, 1.5170072317123413, 0.5056685715683699, 2.876462106704712, 1.4021871297216189,
             0.4673952425114964, 1.4121871297216189, 0.4707285725114964],
        ]),
    ),
}
#: Execute parameters per case (the stage's defaults).
EXECUTE: dict[str, dict[str, Any]] = {"drill_shadow": {}, "spray_barrett": {}}
#: Executions per case until one is judged lifted and pressed. The twin runs in real time on a shared machine, so
#: its contacts differ from run to run; the drill's grasp holds the 1.03 kg tool with the index pad 3.9 mm from the
#: trigger, and its press missed (0 N, the drill lifted 9.9 cm instead of 9.2) in 2 of 22 runs measured, and in one
#: CI run the drill slipped from the hand after a 7.6 cm lift. A robot operator retries such an execution; every try
#: must still run every phase and pick the same grasp, and the successful one must lift and press.
TRIES = 3


@pytest.mark.parametrize("case", ["drill_shadow", "spray_barrett"])
def test_drill_and_spray_are_lifted_and_pressed_with_the_grasp_the_simulation_passed(case: str, cache: Path) -> None:
    """The paper's objects: the 1.03 kg drill with the Shadow Hand Lite, the tall spray with the Barrett. Two grasps
    each go through the simulate stage; the execute stage picks the one whose lift and press passed there, and on the
    twin the tool is lifted and the trigger pressed with at least the configured force along t."""
    obj_name, hand_name = case.split("_")
    cfg = compose([f"+object={obj_name}", f"+hand={hand_name}"])
    hand, obj = HandModel.load(cfg["hand"]["metadata"]), load_object(cfg["object"])
    T, q = GRASPS[case]
    sim = run_simulate(SimulateParams(), [GraspInput(T[g], q[g]) for g in range(len(T))], obj, hand, None, cache)
    print(f"\nsimulate: lift {sim.lift_ok.tolist()} ({np.round(100 * sim.lift_deviation, 2).tolist()} cm), press "
          f"{sim.press_ok.tolist()} ({np.round(sim.press_force, 2).tolist()} N), passed {sim.passed.tolist()}")
    assert sim.lift_ok[1] and sim.press_ok[1]
    assert not (sim.lift_ok[0] and sim.press_ok[0])  # the earlier grasp: its finger is not on the trigger
    params = execute.ExecuteParams()
    tries = []
    for _ in range(TRIES):
        result = run_on_twin(cfg["hand"], cfg["object"], T, q, cache, sim=sim, **EXECUTE[case])
        check_execution(result)
        assert result.grasp_index == 1
        assert result.outcome == ("succeeded" if result.pressed and result.lifted else "failed")
        tries.append(result)
        if result.outcome == "succeeded":
            break
    assert result.lifted and result.lift_height > 0.05, [r.summary() for r in tries]
    assert result.pressed and result.press_force >= params.press_force, [r.summary() for r in tries]
    assert result.outcome == "succeeded"


#: The planner's own grasps (see the test): object and hand, each run at the default config; the grasp the stage
#: picks must have passed every simulate check. The drill with the Shadow Hand Lite is not among them: whether any of
#: its planned grasps lifts in the simulate stage depends on the CPU's float rounding, which the annealing amplifies.
#: On the machine of 2026-12-14 one of the 25 grasps of seed 0 at plan.attempts=5 lifted and pressed (grasp 20); on a
#: machine of 2026-12-20 none of the grasps of seeds 0-5 at plan.attempts=5 (with the 4 extra attempts of seeds 2, 4
#: and 5, whose first 5 found no functional grasp) both lifted and pressed, one of seed 5 lifted, and the stage fell
#: back to a grasp that had failed its lift there. The frozen grasps above cover the Shadow Hand Lite's drill.
PLANNED: dict[str, tuple[str, str]] = {
    "spray_barrett": ("spray", "barrett"),
    "drill_barrett": ("drill", "barrett"),
}


@pytest.mark.parametrize("case", list(PLANNED))
def test_the_planners_own_grasp_is_lifted_and_pressed(case: str, cache: Path, tmp_path: Path) -> None:
    """``python -m pipeline +object=<spray|drill> +hand=barrett stages=[execute]`` at the default config: the plan
    stage's grasps, the simulate stage's verdicts, and on the twin the grasp the stage picks (one that passed
    simulation, approached without hitting the tool) lifts the tool and pulls its trigger (up
    to TRIES executions of the same plan: the twin runs in real time). Measured: the spray lifted 9.9 cm and pressed
    10.9-11.1 N in 2 of 2 runs, the 1.03 kg drill 9.2-9.3 cm and 8.5 N in 3 of 3."""
    obj_name, hand_name = PLANNED[case]
    (tmp_path / "coacd").symlink_to(cache, target_is_directory=True)  # the stage's decompositions, beside the store
    args = [f"+object={obj_name}", f"+hand={hand_name}", "stages=[execute]", f"store.path={tmp_path / 'store'}",
            "outputs.figures=false", "outputs.recording=false", "outputs.animation=false"]
    tries = []
    for i in range(TRIES):
        result, _ = run_pipeline_in_process(args, tmp_path / f"run{i}")
        done, sim = result.artifacts["execute"], result.artifacts["simulate"]
        tries.append(done.summary())
        chosen = done.grasp_index
        assert sim.passed[chosen], done.summary()  # lift, press and the 4 N disturbances
        if done.outcome == "succeeded":
            break
    assert done.outcome == "succeeded" and done.lifted and done.pressed, tries
    check_execution(done)
    assert done.lift_height > 0.05 and done.press_force >= execute.ExecuteParams().press_force
