"""The plan stage (stages/plan.py): its config, planning a test object, the traced evaluation, errors.

The test object is a box whose top face carries a button, planned from its own heatmap
(:mod:`plan_cases`); its grasps are re-checked against the SDF grid and hand model
independently of the planner's own batched path. The search space, the evaluation of states
and the finishing have test modules of their own (test_grasp_space.py,
test_state_evaluation.py, test_grasp_finishing.py).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from conftest import hand_of, run
from plan_cases import BOX_PLAN

from pipeline.config import compose
from pipeline.store import ArtifactStore
from stages import plan, state_evaluation
from stages.artifacts import Grasps, Heatmap
from stages.errors import ConfigError, StageInputError
from stages.grasp_energy import EnergyWeights, PalmEnergyParams
from stages.kinematics import MATMUL_BATCH
from stages.object_geometry import SDFGrid
from stages.tracing import TracedBatch


def default_plan_cfg() -> dict[str, Any]:
    return dict(compose(["+object=drill", "+hand=shadow"])["plan"])


# --- config ---------------------------------------------------------------------------------------


def test_config_group_parses_and_paper_setting() -> None:
    p = plan.PlanParams.from_config(default_plan_cfg())
    assert p.weights is None and p.seed_from_reach
    paper = plan.PlanParams.from_config({**default_plan_cfg(), "steps": 70000, "chains": 1})
    assert paper.schedule.stride == 1.0 and paper.schedule.legal_steps == 40000
    assert p.schedule.k_end == paper.schedule.k_end  # the default spans the paper's temperatures


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"weights": {"alpha": 0.5, "beta": 0.6, "gamma": -0.1}}, "plan.weights.gamma = -0.1"),
        ({"weights": {"alpha": 0.5, "beta": 0.2, "gamma": 0.1}}, "sum to 0.8"),
        ({"steps": 0}, "plan.steps = 0"),
        ({"chains": 1.5}, "plan.chains = 1.5"),
        ({"rank": "best"}, "plan.rank = 'best'"),
        ({"seed_from_reach": "yes"}, "plan.seed_from_reach = 'yes'"),
        ({"free_fingers": "th"}, "plan.free_fingers = 'th'"),
        ({"temperature": 3}, "unknown key 'temperature'"),
    ],
)
def test_bad_config_values(change: dict[str, Any], needle: str) -> None:
    with pytest.raises(ConfigError, match=needle.replace(".", r"\.").replace("(", r"\(")):
        plan.PlanParams.from_config({**default_plan_cfg(), **change})


def test_hand_weights_are_the_papers() -> None:
    p = plan.PlanParams.from_config(default_plan_cfg())
    assert p.energy_weights(hand_of("shadow")) == EnergyWeights(0.75, 0.2, 0.05)
    assert p.energy_weights(hand_of("barrett")) == EnergyWeights(0.6, 0.35, 0.05)


def test_free_fingers_default_to_the_hands() -> None:
    p = plan.PlanParams.from_config(default_plan_cfg())
    shadow, barrett = hand_of("shadow"), hand_of("barrett")
    assert p.free_fingers is None
    assert plan.free_holding_fingers(p, shadow, "ff") == ["th"]  # the Shadow grasp.yaml's free thumb
    assert plan.free_holding_fingers(p, shadow, "th") == []  # the functional thumb is free anyway
    assert plan.free_holding_fingers(p, barrett, "f1") == []  # GraspIt's space
    graspit = plan.PlanParams.from_config({**default_plan_cfg(), "free_fingers": []})
    assert plan.free_holding_fingers(graspit, shadow, "ff") == []
    assert plan.free_holding_fingers(dataclasses.replace(p, free_fingers=("thumb",)), shadow, "ff") == ["th"]
    assert plan.free_holding_fingers(dataclasses.replace(p, free_fingers=("f3",)), barrett, "f1") == ["f3"]


# --- planning the test object ----------------------------------------------------------------------


def test_planner_finds_a_functional_grasp_in_every_attempt(box_planned: Grasps, box_case: dict[str, Any]) -> None:
    g = box_planned
    assert g.attempt_success.tolist() == [True] * 5, g.summary()
    first = np.nonzero(g.rank == 0)[0]
    assert sorted(g.attempt[first].tolist()) == list(range(5))
    # Re-check each attempt's grasp independently of the planner's metrics: the pad on the button
    # facing down, no sphere deeper than 2 mm, contacts on the box.
    hand, samples = box_case["hand"], box_case["samples"]
    grid = SDFGrid(samples.sdf_values, samples.sdf_origin, samples.sdf_spacing)
    q, T = torch.as_tensor(g.joints[first]), torch.as_tensor(g.T_object_palm[first])
    pads = hand.pads(q, T)
    f = hand.finger_index("ff")
    assert (pads.normal[:, f, 2] < -math.cos(math.radians(30))).all()
    d_top = (pads.position[:, f, 2] - 0.07).abs()  # the pad centre over the top face
    assert (d_top < 0.012).all()
    depth = (hand.sphere_radius - grid(hand.spheres(q, T))[0]).amax(-1)
    assert (depth <= 0.002 + 1e-6).all()
    assert np.allclose(depth.numpy(), g.penetration[first], atol=1e-9)
    assert (g.contact_count[first] >= 3).all() and (g.epsilon_holding[first] > 0).all()
    assert "functional grasp in 5/5 attempts" in g.summary()


def test_grasp_energies_are_recomputed_from_the_stored_state(box_planned: Grasps, box_case: dict[str, Any]) -> None:
    c = box_case
    weights = EnergyWeights(0.75, 0.2, 0.05)
    energy = state_evaluation.GraspEnergy(c["hand"], c["samples"], c["heatmap"].point_refined, "ff", weights, PalmEnergyParams(),
                                          self_collision=True)
    terms = energy(torch.as_tensor(box_planned.joints), torch.as_tensor(box_planned.T_object_palm))
    assert np.allclose(terms.energy.numpy(), box_planned.energy, atol=1e-9)
    assert np.allclose(terms.contact.numpy(), box_planned.energy_contact, atol=1e-9)
    assert np.allclose(terms.functional.numpy(), box_planned.energy_functional, atol=1e-9)
    assert np.allclose(terms.palm.numpy(), box_planned.energy_palm, atol=1e-9)
    assert np.allclose(
        box_planned.energy, 0.75 * box_planned.energy_contact + 0.2 * box_planned.energy_functional + 0.05 * box_planned.energy_palm
    )


def test_planner_says_so_when_no_grasp_is_functional(box_case: dict[str, Any]) -> None:
    c = box_case
    strict = dataclasses.replace(BOX_PLAN, attempts=1, extra_attempts=0, functional_distance=1e-6, refine_functional=False)
    g = plan.run(strict, c["samples"], c["reach"], c["heatmap"], c["obj"], c["hand"], c["finger"], seed=1)
    assert not g.functional_ok.any() and not g.success.any() and not g.attempt_success.any()
    assert g.attempts == 1 and "NO functional grasp found in 1 attempt(s)" in g.summary()

    # A failed first attempt brings the extra attempts; the first attempt's grasps stay what they were.
    more = plan.run(dataclasses.replace(strict, extra_attempts=2), c["samples"], c["reach"], c["heatmap"], c["obj"],
                    c["hand"], c["finger"], seed=1)
    assert more.attempts == 3 and len(more.attempt_success) == 3 and not more.attempt_success.any()
    assert more.trace_energy.shape[:2] == (3, strict.chains) and len(more.trace_round) == more.trace_energy.shape[2]
    assert sorted(set(more.attempt.tolist())) == [0, 1, 2] and "NO functional grasp found in 3 attempt(s)" in more.summary()
    first = more.attempt == 0
    assert np.array_equal(more.joints[first], g.joints) and np.array_equal(more.energy[first], g.energy)
    assert np.array_equal(more.T_object_palm[first], g.T_object_palm)


def assert_same_grasps(a: Grasps, b: Grasps) -> None:
    """Every field of two planner results equal bit for bit (NaN equal to NaN), timings aside."""
    for field in dataclasses.fields(Grasps):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if field.name.startswith("seconds"):
            continue
        if isinstance(x, np.ndarray):
            assert x.shape == y.shape and np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), field.name
        else:
            assert x == y, field.name


def traced_evaluators(monkeypatch: pytest.MonkeyPatch) -> list[TracedBatch[Any]]:
    """The planner's traced state evaluators, as it makes them (one per stage run)."""
    made: list[TracedBatch[Any]] = []

    class Recorded(TracedBatch):  # type: ignore[type-arg]
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(plan, "TracedBatch", Recorded)
    return made


def test_planner_runs_in_inference_mode_and_traced_with_the_same_grasps_as_plain_python(
    box_case: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    # The stage runs in torch's inference mode and replays its state evaluation from TorchScript traces for
    # speed (its rounds are bound by per-operation overhead); neither may change a single bit of what it plans.
    c = box_case
    short = dataclasses.replace(BOX_PLAN, attempts=1, extra_attempts=0, steps=120)
    inputs = (c["samples"], c["reach"], c["heatmap"], c["obj"], c["hand"], c["finger"])
    made = traced_evaluators(monkeypatch)
    modes: list[bool] = []
    fast = plan.run(short, *inputs, seed=3, progress=lambda fraction, what: modes.append(torch.is_inference_mode_enabled()))
    assert modes and all(modes)
    assert not torch.is_inference_mode_enabled()
    assert len(made) == 1 and list(made[0].traces) == [False]  # 24 chains x 3 candidates: one trace
    with plan.single_thread():
        slow = plan._run(short, *inputs, seed=3, progress=None, traced=False)
    assert_same_grasps(fast, slow)


def test_traces_of_both_kinematics_paths_plan_the_same_grasps(
    box_case: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    # Forward kinematics turns hinges one way for batches up to MATMUL_BATCH states and another beyond: with
    # 200 chains of 3 candidates the rounds start above it and end below it, so both traces are replayed.
    c = box_case
    wide = dataclasses.replace(BOX_PLAN, attempts=1, extra_attempts=0, steps=30, chains=200, finish_k=5)
    assert wide.chains * wide.candidates > MATMUL_BATCH
    inputs = (c["samples"], c["reach"], c["heatmap"], c["obj"], c["hand"], c["finger"])
    made = traced_evaluators(monkeypatch)
    traced = plan.run(wide, *inputs, seed=1)
    assert len(made) == 1 and set(made[0].traces) == {False, True}
    assert_same_grasps(traced, plan.run(wide, *inputs, seed=1, traced=False))


def test_extra_attempts_run_only_after_a_failed_first_batch(box_case: dict[str, Any]) -> None:
    c = box_case
    once = dataclasses.replace(BOX_PLAN, attempts=1, extra_attempts=4)
    g = plan.run(once, c["samples"], c["reach"], c["heatmap"], c["obj"], c["hand"], c["finger"], seed=0)
    assert g.attempt_success.all() and g.attempts == 1 and set(g.attempt.tolist()) == {0}


def test_empty_refined_heatmap_names_the_stage(box_case: dict[str, Any]) -> None:
    c = box_case
    empty: Heatmap = dataclasses.replace(c["heatmap"], point_refined=np.zeros_like(c["heatmap"].point_refined),
                                         region=np.zeros_like(c["heatmap"].region))
    with pytest.raises(StageInputError, match=r"refined heatmap .* has no reachable point .* rerun stages=\[cluster\]"):
        plan.run(BOX_PLAN, c["samples"], c["reach"], empty, c["obj"], c["hand"], c["finger"], seed=0)
    other = dataclasses.replace(c["heatmap"], finger="mf")
    with pytest.raises(StageInputError, match=r"rerun stages=\[cluster\]"):
        plan.run(BOX_PLAN, c["samples"], c["reach"], other, c["obj"], c["hand"], c["finger"], seed=0)


# --- through the pipeline ------------------------------------------------------------------------------


def box_overrides(mesh: Path, store: Path, *extra: str) -> list[str]:
    return [
        "+object=custom", "+hand=shadow", f"object.mesh.path='{mesh}'",
        "object.functional_part={box:{center:[0,0,0.07],half_extents:[0.008,0.008,0.003]}}",
        "object.function_direction=[0,0,-1]", "object.functional_point=[0,0,0.07]",
        "sample.points=300", "sample.surface_samples=8000", "sample.sdf_spacing=0.003", "reach.trials=32",
        "plan.attempts=1", "plan.chains=8", "plan.steps=140", "plan.finish_k=5", f"store.path={store}", *extra,
    ]


def test_pipeline_plans_caches_and_stores_grasps(box_case: dict[str, Any], tmp_path: Path) -> None:
    store = tmp_path / "store"
    result, lines = run(box_overrides(box_case["path"], store, "stages=[plan]"))
    assert result.status() == {"sample": "computed", "reach": "computed", "cluster": "computed", "plan": "computed"}
    g = result.artifacts["plan"]
    assert isinstance(g, Grasps) and g.joint_names == box_case["hand"].joint_names
    assert any(line.lstrip().startswith("plan") and "attempt(s) x 8 chains" in line for line in lines)
    again, _ = run(box_overrides(box_case["path"], store, "stages=[plan]"))
    assert again.status()["plan"] == "cached"
    back = ArtifactStore(store).read(Grasps, again.outcomes[-1].key)
    assert np.array_equal(back.joints, g.joints) and back.summary() == g.summary()
    changed, _ = run(box_overrides(box_case["path"], store, "stages=[plan]", "plan.omega=0.2"))
    assert changed.status() == {"sample": "cached", "reach": "cached", "cluster": "cached", "plan": "computed"}


@pytest.mark.parametrize(
    ("extra", "error", "needle"),
    [
        (["plan.weights={alpha:0.9,beta:0.2,gamma:0.1}"], ConfigError, "sum to 1.2"),
        (["plan.weights={alpha:1.1,beta:-0.2,gamma:0.1}"], ConfigError, "plan.weights.beta = -0.2"),
        (["functional_finger=pinky"], StageInputError, "functional finger 'pinky' is not a role or finger"),
        (["plan.free_fingers=[th,pinky]"], ConfigError, "plan.free_fingers: 'pinky' is not a finger or role"),
    ],
)
def test_bad_input_writes_nothing(
    extra: list[str], error: type, needle: str, box_case: dict[str, Any], tmp_path: Path
) -> None:
    store = tmp_path / "store"
    with pytest.raises(error, match=needle.replace(".", r"\.")):
        run(box_overrides(box_case["path"], store, *extra))
    assert not store.exists() or ArtifactStore(store).keys("sample") == []
