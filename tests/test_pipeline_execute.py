"""The execute stage inside the pipeline: plan -> simulate -> execute on a MuJoCo twin over Zenoh (loopback).

Checks what a user of ``python -m pipeline ... stages=[execute]`` relies on: execute runs only when asked
for, is never taken from the cache (each run is a new record in the store), executes the grasp that passed
simulation, and leaves its command/state log in the run folder and the store. The robot side is a real
server process (hardware.robot) on 127.0.0.1 with scouting off, started and stopped by the stage.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_artifacts_equal, run

from hardware.launch import ephemeral_credentials, free_port
from hardware.link import LinkError
from hardware.robot import READY
from pipeline.config import compose
from pipeline.runner import EXECUTION_LOG, requested_stages
from pipeline.stage_graph import STAGES
from pipeline.store import ArtifactStore
from stages import execute, execution_plan
from stages.artifacts import ExecutionResult
from stages.errors import ConfigError
from stages.hand_model import HandModel
from stages.object_model import load_object

#: Small upstream settings: the slim remote with the Shadow thumb reaches at these.
ARGS = ("+object=remote_slim", "+hand=shadow", "sample.points=300", "reach.trials=16")


def test_default_stages_leave_out_execute() -> None:
    assert requested_stages({"stages": None}) == ["sample", "reach", "cluster", "plan", "simulate"]
    assert requested_stages({"stages": ["execute"]}) == [
        "sample", "reach", "cluster", "plan", "simulate", "execute"
    ]
    assert not STAGES["execute"].cached and all(s.cached for n, s in STAGES.items() if n != "execute")


def test_config_defaults_are_the_stage_defaults() -> None:
    """conf/config.yaml's execute section and ExecuteParams' defaults cannot drift apart."""
    assert execute.ExecuteParams.from_config(compose(list(ARGS))["execute"]) == execute.ExecuteParams()


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list, list[Path]]:
    """Two runs with stages=[execute] into one store: the second finds everything upstream cached."""
    root = tmp_path_factory.mktemp("execute_pipeline")
    store = root / "store"
    results, dirs = [], []
    for i in range(2):
        run_dir = root / f"run{i}"
        result, lines = run([*ARGS, "stages=[execute]", f"store.path={store}", "outputs.figures=false",
                             "outputs.animation=false"], run_dir=run_dir)
        print("\n".join(lines))
        results.append(result)
        dirs.append(run_dir)
    return store, results, dirs


def test_execute_runs_every_time_and_each_run_is_a_record(runs: tuple[Path, list, list[Path]]) -> None:
    store_path, results, _ = runs
    first, second = results
    assert first.status()["execute"] == "computed" and second.status()["execute"] == "computed"
    assert {s for s, v in second.status().items() if v == "cached"} == {"sample", "reach", "cluster", "plan", "simulate"}
    keys = [r.outcomes[-1].key for r in results]
    assert keys[0] != keys[1] and keys[0].split("_")[0] == keys[1].split("_")[0]  # same inputs, two records
    store = ArtifactStore(store_path)
    assert sorted(store.keys("execute")) == sorted(keys)
    for result, key in zip(results, keys, strict=True):
        assert_artifacts_equal(store.read(ExecutionResult, key), result.artifacts["execute"])
        assert store.provenance("execute", key)["inputs"]["simulate"] == result.outcomes[-2].key


def test_execute_runs_the_grasp_that_passed_simulation(runs: tuple[Path, list, list[Path]]) -> None:
    _, results, _ = runs
    sim, done = results[0].artifacts["simulate"], results[0].artifacts["execute"]
    grasps = results[0].artifacts["plan"]
    energy = grasps.energy
    # The lowest-energy grasp of the best tier the simulation offers (passed, else lift and press, else simulated)
    # among those whose approach clears the tool; none clearing: the tier's lowest-energy grasp.
    cfg = compose(list(ARGS))
    hand, obj = HandModel.load(cfg["hand"]["metadata"]), load_object(cfg["object"])

    def clears(g: int) -> bool:
        way = execution_plan.approach_margin(hand, obj, grasps.T_object_palm[g], grasps.joints[g], "th", execute.ExecuteParams())
        return way.direction is not None

    tiers = [np.flatnonzero(t) for t in (sim.passed, sim.lift_ok & sim.press_ok, ~sim.rejected) if t.any()]
    tiers = [rows[np.argsort(energy[rows], kind="stable")] for rows in tiers]
    expected = next((g for rows in tiers for g in rows if clears(int(g))), tiers[0][0])
    assert done.grasp_index == expected
    assert done.hand_name == "shadow_lite" and done.object_name == "remote_slim" and done.finger == "th"
    assert done.robot["driver"] == "mujoco_twin" and done.command_accepted.all()
    # The robot either ran every phase or stopped at the first that failed and skipped the rest, saying why
    # (whether this small plan's grasp runs through is the hardware tests' concern, not this one's).
    status = done.phase_status
    bad = next((i for i, s in enumerate(status) if s != "ok"), None)
    if bad is None:
        assert done.outcome in ("succeeded", "failed")
        assert set(np.unique(done.state_phase)) >= set(range(len(execution_plan.PHASES)))
    else:
        assert done.outcome == "aborted" and done.reason.startswith(f"phase {done.phases[bad]}:"), done.summary()
        assert status[bad + 1:] == ["skipped"] * (len(status) - bad - 1)
        assert set(np.unique(done.state_phase)) <= set(range(-1, bad + 1))  # -1: before the first phase


def test_the_run_folder_holds_the_log_and_no_execution_key(runs: tuple[Path, list, list[Path]]) -> None:
    _, results, dirs = runs
    for result, run_dir in zip(results, dirs, strict=True):
        done = result.artifacts["execute"]
        records = [json.loads(line) for line in (run_dir / EXECUTION_LOG).read_text().splitlines()]
        commands = [r for r in records if r["kind"] == "command"]
        states = [r for r in records if r["kind"] == "joint_states"]
        assert len(commands) == len(done.command_seq) and len(states) == len(done.state_time)
        assert np.allclose([s["q"] for s in states], done.state_q, atol=1e-6)
        assert "execute" not in json.loads((run_dir / "keys.json").read_text())  # DVC's receipt stays deterministic
        assert (run_dir / "execute_remote_slim_shadow_lite.rrd").stat().st_size > 10_000
        summary = json.loads((run_dir / "summary.json").read_text())
        assert summary["stages"][-1]["name"] == "execute" and done.outcome in summary["stages"][-1]["summary"]
    # Upstream keys are the same in both runs: the receipts are identical.
    assert (dirs[0] / "keys.json").read_text() == (dirs[1] / "keys.json").read_text()


def test_real_robot_without_credentials_is_refused_before_anything_runs(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"hardware.planner_secret = null"):
        run([*ARGS, "stages=[execute]", "execute.start_twin=false", f"store.path={tmp_path / 'store'}"])
    assert not (tmp_path / "store").exists()


def _robot_server(tmp: Path, obj: str) -> tuple[subprocess.Popen[str], list[str]]:
    """``python -m hardware.robot`` as README's hardware section starts it: its own process, on 127.0.0.1."""
    creds = ephemeral_credentials(tmp, ["planner"])
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cmd = [sys.executable, "-m", "hardware.robot", "+hand=shadow", f"+object={obj}", "driver=sim",
           f"hardware.credentials={creds['credentials']}", f"hardware.endpoint={endpoint}",
           f"twin.cache_dir={tmp / 'coacd'}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 180
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.startswith(READY):
            break
        assert time.monotonic() < deadline and proc.poll() is None, line
    link = [f"hardware.endpoint={endpoint}", f"hardware.planner_secret={creds['planner']}", "execute.start_twin=false"]
    return proc, link


@pytest.fixture
def robot_server(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[list[str]]:
    proc, link = _robot_server(tmp_path, request.param)
    try:
        yield link
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


@pytest.mark.parametrize("robot_server", ["remote_slim"], indirect=True)
def test_execute_on_a_separately_started_robot_server(
    runs: tuple[Path, list, list[Path]], robot_server: list[str], tmp_path: Path
) -> None:
    store, results, _ = runs
    result, lines = run([*ARGS, "stages=[execute]", f"store.path={store}", *robot_server], run_dir=tmp_path / "run")
    done = result.artifacts["execute"]
    assert not any("starting a MuJoCo twin" in line for line in lines)  # it connected; it started nothing
    assert done.robot["driver"] == "mujoco_twin" and done.robot["object"] == "remote_slim"
    assert done.command_accepted.all() and len(done.state_time) > 50
    assert result.status()["execute"] == "computed" and result.status()["plan"] == "cached"


@pytest.mark.parametrize("robot_server", ["remote"], indirect=True)
def test_a_robot_holding_another_tool_is_refused(
    runs: tuple[Path, list, list[Path]], robot_server: list[str]
) -> None:
    store_path, _, _ = runs
    store = ArtifactStore(store_path)
    before = (store.tip(), sorted(store.keys("execute")))
    with pytest.raises(LinkError, match=r"simulates object 'remote', not 'remote_slim'") as err:
        run([*ARGS, "stages=[execute]", f"store.path={store_path}", *robot_server])
    assert "\n" not in str(err.value)
    store = ArtifactStore(store_path)
    assert (store.tip(), sorted(store.keys("execute"))) == before  # nothing written, upstream results kept
