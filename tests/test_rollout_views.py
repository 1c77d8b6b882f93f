"""Views of one simulated rollout (pipeline/rollout_views.py): captured frames, rerun recording, GIF.

The grasp is the Barrett power grasp of a horizontal bar of tests/test_simulate.py, found from the hand's
geometry alone (rebuilt here with that module's helpers). The checks are physical where they can be: the
lifted bar ends 10 cm above where it started, in the hand; an opened hand drops it; the GIF's object pixels
rise with the lift.
"""

from __future__ import annotations

import dataclasses
import os
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import torch
from PIL import Image
from rerun.chunk import RrdReader
from test_simulate import FLEXIONS, HANDS, R_CYL, _cylinder_gap, _spheres, cylinder

from pipeline.rollout_views import (
    RolloutFrames,
    capture_rollout,
    grasp_to_show,
    render_rollout_gif,
    write_rollout_recording,
)
from stages.hand_model import HandModel
from stages.object_model import ObjectModel
from stages.simulate import GraspInput, SimulateParams, run

EVERY = 10


@dataclasses.dataclass(frozen=True)
class Grasp:
    T_object_palm: np.ndarray  # (4, 4)
    joints: np.ndarray  # (n_joints,)
    f1_contact: np.ndarray  # (3,)


@pytest.fixture(scope="module")
def barrett() -> HandModel:
    return HandModel.load(HANDS / "barrett" / "grasp.yaml")


@pytest.fixture(scope="module")
def power_grasp(barrett: HandModel) -> Grasp:
    """Palm down over the bar at the lowest height where its fixed parts clear it by 1 mm; each finger closed to
    its first contact (the construction of tests/test_simulate.py's ``power_grasp``)."""
    hand = barrett
    flex = [hand.dof_names.index(n) for n in FLEXIONS]
    a0 = np.zeros(hand.n_dof)
    a_bent = a0.copy()
    a_bent[flex] = 0.5
    fixed = np.abs(_spheres(hand, a_bent, np.eye(4)) - _spheres(hand, a0, np.eye(4))).sum(-1) < 1e-12
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    lo, hi = 0.0, 0.2
    for _ in range(40):
        T[2, 3] = 0.5 * (lo + hi)
        if _cylinder_gap(hand, _spheres(hand, a0, T))[fixed].min() < 0.001:
            lo = T[2, 3]
        else:
            hi = T[2, 3]
    T[2, 3] = hi
    a = a0.copy()
    grid = np.linspace(0.0, float(hand.a_upper[flex[0]]), 1000)
    f1_contact = np.zeros(3)
    for d in flex:
        A = np.tile(a0, (len(grid), 1))
        A[:, d] = grid
        S = _spheres(hand, A, T)
        moved = np.abs(S[-1] - S[0]).sum(-1) > 1e-9
        gap = _cylinder_gap(hand, S)[:, moved]
        k = int(np.argmax(gap.min(1) <= 0.0))
        assert gap[k].min() <= 0.0
        a[d] = grid[k]
        if hand.dof_names[d] == "f1":
            c = S[k, np.nonzero(moved)[0][np.argmin(gap[k])]]
            f1_contact = np.array([c[0], *(R_CYL * c[1:] / np.linalg.norm(c[1:]))])
    return Grasp(T, hand.joints_from_dofs(torch.as_tensor(a)).numpy(), f1_contact)


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("rollout_cache")


@pytest.fixture(scope="module")
def bar(cache: Path, power_grasp: Grasp) -> ObjectModel:
    return cylinder(cache, power_grasp.f1_contact, band=power_grasp.f1_contact[0])


@pytest.fixture(scope="module")
def frames(bar: ObjectModel, barrett: HandModel, power_grasp: Grasp, cache: Path) -> RolloutFrames:
    return capture_rollout(SimulateParams(), power_grasp, bar, barrett, None, cache, every=EVERY)


def read(path: Path) -> dict[str, pa.Table]:
    """Entity path -> its temporal rows ("<entity>" ) and static rows ("<entity>:static") in the file's recording."""
    reader = RrdReader(path)
    assert len(reader.recordings()) == 1
    batches: dict[str, list[pa.RecordBatch]] = defaultdict(list)
    for chunk in reader.stream().to_chunks():
        batches[chunk.entity_path + (":static" if chunk.is_static else "")].append(chunk.to_record_batch())
    return {entity: pa.Table.from_batches(b) for entity, b in batches.items()}


def seconds(table: pa.Table) -> np.ndarray:
    """The ``sim_time`` column (durations) in seconds."""
    return table.column("sim_time").cast(pa.int64()).to_numpy() / 1e9


# ----------------------------------------------------------------------------------------------
# Capture


def test_the_captured_bar_is_lifted_10_cm_in_the_hand(frames: RolloutFrames, bar: ObjectModel) -> None:
    params = SimulateParams()
    assert frames.outcome.passed
    names = [s.name for s in frames.spans]
    assert names == ["approach", "close", "settle", "lift", "press", "release",
                     "disturb+x", "disturb-x", "disturb+y", "disturb-y", "disturb+z", "disturb-z", "collapse"]
    # Every EVERY-th step, on one increasing clock; the phases tile the steps.
    assert len(frames) == frames.n_steps // EVERY
    assert np.allclose(frames.time, EVERY * params.timestep * np.arange(1, len(frames) + 1))
    assert [s.first_step for s in frames.spans[1:]] == [s.stop_step for s in frames.spans[:-1]]
    assert frames.spans[-1].stop_step == frames.n_steps
    lift = frames.span("lift")
    assert lift.stop_step - lift.first_step == round(params.lift_time / params.timestep)
    assert all(frames.phase[i] == "lift" for i in range(lift.first_frame, lift.stop_frame))
    # The six disturbances restart from one state: MuJoCo's clock jumps back, the frames' time does not.
    assert np.any(np.diff(frames.state_time) < 0) and np.all(np.diff(frames.time) > 0)

    # The bar starts held at the origin and ends the lift 10 cm higher, where the palm went too.
    start, end = 0, lift.stop_frame - 1
    assert np.linalg.norm(frames.object_pos[start]) < 1e-4
    rise = frames.object_pos[end] - frames.object_pos[start]
    assert rise[2] == pytest.approx(params.lift_height, abs=0.005)
    assert np.linalg.norm(rise[:2]) < 0.005
    palm_rise = frames.palm_pos[end] - frames.palm_pos[frames.span("settle").stop_frame - 1]
    assert palm_rise == pytest.approx([0.0, 0.0, params.lift_height], abs=1e-3)
    # In-hand deviation: unknown before gravity comes on, then millimetres, within the protocol's own figure.
    assert np.all(np.isnan(frames.deviation[: frames.span("settle").first_frame]))
    lifted = frames.deviation[lift.first_frame : lift.stop_frame]
    assert np.all(np.isfinite(lifted)) and lifted.max() < 0.005
    assert lifted.max() <= frames.outcome.lift_deviation + 1e-12


def test_the_capture_is_the_stages_rollout(
    frames: RolloutFrames, bar: ObjectModel, barrett: HandModel, power_grasp: Grasp, cache: Path
) -> None:
    deep = power_grasp.T_object_palm.copy()
    deep[2, 3] -= 0.015  # rejected: the palm 1.4 cm into the bar
    grasps = [
        GraspInput(deep, power_grasp.joints),
        GraspInput(power_grasp.T_object_palm, np.zeros(barrett.n_joints)),  # drops the bar
        GraspInput(power_grasp.T_object_palm, power_grasp.joints),
    ]
    res = run(SimulateParams(), grasps, bar, barrett, None, cache)
    assert res.rejected.tolist() == [True, False, False] and res.passed.tolist() == [False, False, True]
    o = frames.outcome
    assert res.lift_deviation[2] == o.lift_deviation and res.press_force[2] == o.press_force
    assert np.array_equal(res.disturb_deviation[2], o.disturb_deviation)
    assert res.collapse_force[2] == o.collapse_force
    # Which rollout to show: the first that passed, else the first simulated, else none.
    assert grasp_to_show(res) == 2
    assert grasp_to_show(dataclasses.replace(res, passed=np.zeros(3, dtype=bool))) == 1
    assert grasp_to_show(dataclasses.replace(res, passed=np.zeros(3, dtype=bool), rejected=np.ones(3, dtype=bool))) is None
    # A preferred grasp (the figure's) comes first in its group, and only there.
    assert grasp_to_show(res, preferred=1) == 2  # it did not pass, grasp 2 did
    assert grasp_to_show(dataclasses.replace(res, passed=np.array([False, True, True])), preferred=2) == 2
    assert grasp_to_show(dataclasses.replace(res, passed=np.zeros(3, dtype=bool)), preferred=2) == 2
    assert grasp_to_show(dataclasses.replace(res, passed=np.zeros(3, dtype=bool)), preferred=0) == 1  # 0 was rejected


def test_an_opened_hand_drops_the_bar_and_the_rollout_stops(
    bar: ObjectModel, barrett: HandModel, power_grasp: Grasp, cache: Path
) -> None:
    opened = GraspInput(power_grasp.T_object_palm, np.zeros(barrett.n_joints))
    dropped = capture_rollout(SimulateParams(), opened, bar, barrett, None, cache, every=5)
    assert not dropped.outcome.lift_ok
    assert [s.name for s in dropped.spans][-1] == "lift"
    with pytest.raises(KeyError, match="no phase 'press'"):
        dropped.span("press")
    # The bar fell away from the palm: it hangs further below the palm than the planned grasp holds it.
    gap = dropped.palm_pos[-1, 2] - dropped.object_pos[-1, 2]
    assert gap > dropped.plan.T_world_palm[2, 3] + SimulateParams().max_deviation
    assert dropped.deviation[-1] > SimulateParams().max_deviation


def test_a_rejected_grasp_has_no_frames_to_show(
    bar: ObjectModel, barrett: HandModel, power_grasp: Grasp, cache: Path, tmp_path: Path
) -> None:
    T = power_grasp.T_object_palm.copy()
    T[2, 3] -= 0.015  # the palm 1.4 cm into the bar
    rejected = capture_rollout(SimulateParams(), GraspInput(T, power_grasp.joints), bar, barrett, None, cache)
    assert rejected.outcome.rejected and len(rejected) == 0 and rejected.n_steps == 0
    with pytest.raises(ValueError, match="no frames to show: rejected"):
        write_rollout_recording(tmp_path / "r.rrd", rejected, bar, barrett)
    with pytest.raises(ValueError, match="no frames to show"):
        render_rollout_gif(tmp_path / "r.gif", rejected)
    with pytest.raises(ValueError, match="every = 0"):
        capture_rollout(SimulateParams(), power_grasp, bar, barrett, None, cache, every=0)


# ----------------------------------------------------------------------------------------------
# Recording


def test_the_recording_moves_the_bar_and_the_hand_on_sim_time(
    frames: RolloutFrames, bar: ObjectModel, barrett: HandModel, tmp_path: Path
) -> None:
    path = write_rollout_recording(tmp_path / "run" / "rollout.rrd", frames, bar, barrett)
    assert path == tmp_path / "run" / "rollout.rrd"
    assert sorted(p.name for p in path.parent.iterdir()) == ["rollout.rrd"]
    assert path.read_bytes()[:4] == b"RRF2" and path.stat().st_size > 50_000
    tables = read(path)
    for entity in (
        "/world/object",
        "/world/object/mesh:static",
        "/world/object/functional_point:static",
        "/world/hand/palm",
        "/world/hand/palm:static",
        "/world/hand/palm/cylinders",
        "/world/hand/f1_inner",
        "/world/hand/f1_inner/capsules",
        "/phase",
        "/in_hand/deviation_mm",
        "/in_hand/angle_deg",
        "/summary:static",
    ):
        assert entity in tables, f"{entity} missing; have {sorted(tables)}"

    # One time point per frame for every moving entity, at the frames' times.
    for entity in ("/world/object", "/world/hand/palm", "/world/hand/f3_outer"):
        assert np.allclose(seconds(tables[entity]), frames.time, atol=1e-9), entity
    obj = tables["/world/object"]
    assert np.allclose(np.array(obj.column("Transform3D:translation").to_pylist())[:, 0], frames.object_pos, atol=1e-6)
    q = np.array(obj.column("Transform3D:quaternion").to_pylist())[:, 0]  # x, y, z, w
    assert np.allclose(q, np.roll(frames.object_quat, -1, axis=1), atol=1e-6)
    # The palm body's pose from mj_kinematics agrees with the frames' (from the free joint and the palm offset),
    # and rises 10 cm over the lift.
    palm = np.array(tables["/world/hand/palm"].column("Transform3D:translation").to_pylist())[:, 0]
    assert np.allclose(palm, frames.palm_pos, atol=1e-6)
    palm_q = np.array(tables["/world/hand/palm"].column("Transform3D:quaternion").to_pylist())[:, 0]
    same = np.abs(np.sum(palm_q * np.roll(frames.palm_quat, -1, axis=1), axis=1))
    assert np.allclose(same, 1.0, atol=1e-6)
    lift = frames.span("lift")
    assert palm[lift.stop_frame - 1, 2] - palm[lift.first_frame - 1, 2] == pytest.approx(0.1, abs=1e-3)
    mesh = tables["/world/object/mesh:static"]
    assert len(mesh.column("Mesh3D:vertex_positions")[0].as_py()) == len(bar.mesh.vertices)
    assert len(tables["/world/hand/f1_inner/capsules"]) == 1  # geoms once, in the body frame

    # A text line at each phase's start; the deviation wherever it is defined.
    phase = tables["/phase"]
    assert np.allclose(seconds(phase), [s.start for s in frames.spans], atol=1e-9)
    texts = [t[0] for t in phase.column("TextLog:text").to_pylist()]
    assert [t.split(":")[0] for t in texts] == [s.name for s in frames.spans]
    dev = tables["/in_hand/deviation_mm"]
    known = np.isfinite(frames.deviation)
    assert np.allclose(seconds(dev), frames.time[known], atol=1e-9)
    assert np.allclose(np.array(dev.column("Scalars:scalars").to_pylist())[:, 0], 1000 * frames.deviation[known])
    summary = tables["/summary:static"].column("TextLog:text")[0].as_py()[0]
    assert "PASSED" in summary and "collapse" in summary


def test_the_recording_refuses_frames_of_another_object(
    frames: RolloutFrames, bar: ObjectModel, barrett: HandModel, cache: Path, tmp_path: Path
) -> None:
    other = cylinder(cache, np.array([0.06, 0.0, -R_CYL]), band=0.06, name="bar_elsewhere")
    with pytest.raises(ValueError, match="not of object 'bar_elsewhere'"):
        write_rollout_recording(tmp_path / "r.rrd", frames, other, barrett)
    assert not (tmp_path / "r.rrd").exists()


# ----------------------------------------------------------------------------------------------
# GIF


def orange_centroid_row(image: np.ndarray) -> float:
    """Mean row of the bar's (orange-brown) pixels of an RGB image."""
    rgb = image.astype(np.int64)
    mask = (rgb[..., 0] > 60) & (rgb[..., 0] - rgb[..., 2] > 40)
    assert mask.sum() > 50, "the bar is not in view"
    return float(np.nonzero(mask)[0].mean())


def test_the_gif_has_a_frame_per_captured_step_and_shows_the_lift(
    frames: RolloutFrames, tmp_path: Path
) -> None:
    before = {key: os.environ.get(key) for key in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    path = render_rollout_gif(tmp_path / "gif" / "rollout.gif", frames, width=200, height=150, fps=15)
    assert {key: os.environ.get(key) for key in before} == before
    with Image.open(path) as gif:
        assert gif.format == "GIF" and gif.size == (200, 150)
        assert gif.n_frames == len(frames)
        assert gif.info["duration"] in (60, 70)  # 1000 / 15 ms in GIF's hundredths of a second
        images = []
        for k in range(gif.n_frames):
            gif.seek(k)
            images.append(np.asarray(gif.convert("RGB")))
    lift = frames.span("lift")
    first, lifted = images[lift.first_frame], images[lift.stop_frame - 1]
    assert np.abs(first.astype(np.int64) - lifted).mean() > 1.0
    # The bar rises in the image with the lift (image rows grow downward).
    assert orange_centroid_row(lifted) < orange_centroid_row(first) - 5
