"""Tests of ``python -m pipeline``: runs, help, config printing and user errors.

The command line is exercised by subprocess for a representative set of cases (exit
status, one-line ``error:`` on stderr, no traceback); the remaining user errors call
``run_pipeline(compose(...))`` in-process, which is what the command line runs.
Every error case checks that the store (which already holds a result) is unchanged.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from conftest import (
    BOX_SIZE,
    custom_overrides,
    overrides,
    run,
    store_state,
    write_box,
    write_obj_text,
)

from pipeline.config import compose
from pipeline.runner import run_pipeline
from pipeline.store import ArtifactStore
from stages.errors import ConfigError, ObjectSpecError, UserInputError

EXIT_USER_ERROR = 2


def cli_command(args: list[str]) -> list[str]:
    return [sys.executable, "-m", "pipeline", *args]


def cli_env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("HYDRA_FULL_ERROR", None)  # with it Hydra prints tracebacks on purpose
    return env


def cli(args: list[str], cwd: Path, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cli_command(args), cwd=cwd, env=cli_env() | env, capture_output=True, text=True,
                          timeout=120)


# ----------------------------------------------------------------------------------------------
# Broken and valid custom meshes


def _box_arrays() -> tuple[np.ndarray, np.ndarray]:
    box = trimesh.creation.box([BOX_SIZE] * 3)
    return np.asarray(box.vertices), np.asarray(box.faces)


MESHES: dict[str, Callable[[Path], Path]] = {
    "box.stl": lambda p: write_box(p),
    "box.obj": lambda p: write_box(p),
    "box_mm.stl": lambda p: write_box(p, size=BOX_SIZE * 1000),
    "empty.obj": lambda p: (p.write_text("# no vertices, no faces\n"), p)[1],
    # The cube with its first vertex at NaN, written by hand (exporters drop NaN).
    "nan.obj": lambda p: write_obj_text(p, np.vstack([[np.nan] * 3, _box_arrays()[0][1:]]), _box_arrays()[1]),
    # A flat square: positive area, zero volume.
    "flat.stl": lambda p: (
        trimesh.Trimesh(
            [[-0.05, -0.05, 0], [0.05, -0.05, 0], [-0.05, 0.05, 0], [0.05, 0.05, 0]], [[0, 1, 2], [1, 3, 2]]
        ).export(p),
        p,
    )[1],
    "mesh.txt": lambda p: (p.write_text("v 0 0 0\n"), p)[1],
}


@pytest.fixture(scope="module")
def meshes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("meshes")
    return {name: make(folder / name) for name, make in MESHES.items()}


def test_nan_mesh_file_holds_nan(meshes: dict[str, Path]) -> None:
    text = meshes["nan.obj"].read_text()
    assert text.startswith("v nan nan nan\n") and text.count("\nf ") == 12


# ----------------------------------------------------------------------------------------------
# Command line: success, cache, help, config


def test_cli_runs_then_hits_cache(tmp_path: Path) -> None:
    store, run_dir = tmp_path / "store", tmp_path / "run"
    args = overrides(store, f"hydra.run.dir={run_dir}")
    first = cli(args, tmp_path)
    assert first.returncode == 0, first.stderr
    assert "Traceback" not in first.stderr
    assert "%|" not in first.stderr  # stderr is a pipe: no progress bars (their redraws pile up on one line)
    (key,) = store_state(store)[1]
    lines = first.stdout.splitlines()
    assert lines[0].startswith("object ycb_drill (ycb:035_power_drill), hand shadow")
    stage_line = next(line for line in lines if line.strip().startswith("sample"))
    assert "computed" in stage_line and key in stage_line and "50 approach points" in stage_line
    assert f"1 computed, 0 from cache; store {store.resolve()}" in first.stdout
    assert f"run folder {run_dir}" in first.stdout
    summary = (run_dir / "summary.md").read_text()
    assert summary.startswith("# Run: ycb_drill x shadow")
    # Where it ran, down to the instruction set torch's kernels use (results can differ across them).
    machine = json.loads((run_dir / "summary.json").read_text())["machine"]
    provenance = ArtifactStore(store).provenance("sample", key)
    for record in (machine, provenance):
        assert record["cpu_capability"] == torch.backends.cpu.get_cpu_capability() and record["cpu"]
    assert "| sample | computed |" in summary and key in summary and str(store.resolve()) in summary
    assert not (tmp_path / "outputs").exists()  # nothing went to the default folders

    # Headless users often export MUJOCO_GL=egl: MuJoCo then loads PyOpenGL, whose INFO line must not show.
    second = cli(args, tmp_path, MUJOCO_GL="egl")
    assert second.returncode == 0, second.stderr
    assert "OpenGL" not in second.stdout + second.stderr
    assert second.stdout.startswith("object ycb_drill")
    stage_line = next(line for line in second.stdout.splitlines() if line.strip().startswith("sample"))
    assert "cached" in stage_line and key in stage_line
    assert "0 computed, 1 from cache" in second.stdout
    assert "| sample | cached |" in (run_dir / "summary.md").read_text()
    assert store_state(store)[1] == [key]


def test_cli_help_lists_groups(tmp_path: Path) -> None:
    out = cli(["--help"], tmp_path)
    assert out.returncode == 0, out.stderr
    assert "Usage: python -m pipeline +object=<name> +hand=<name>" in out.stdout
    groups = {
        line.split(":")[0]: line.split(":")[1]
        for line in out.stdout.splitlines()
        if line.startswith(("object:", "hand:"))
    }
    assert {"ycb_drill", "ycb_spray", "custom", "drill"} <= {s.strip() for s in groups["object"].split(",")}
    assert {s.strip() for s in groups["hand"].split(",")} == {"shadow", "barrett"}


def test_cli_prints_config(tmp_path: Path) -> None:
    out = cli(["--cfg", "job", "sample.sdf_margin=0.04"], tmp_path)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert "sample:" in lines
    assert "  points: 500" in lines
    assert "  sdf_margin: 0.04" in lines
    assert not (tmp_path / "outputs").exists()


# ----------------------------------------------------------------------------------------------
# Command line: user errors (run at once, then checked one by one)

CLI_ERRORS: dict[str, tuple[Callable[[Path, dict[str, Path]], list[str]], str]] = {
    "unknown-object": (lambda s, m: overrides(s, obj="nosuch"), "unknown object 'nosuch'"),
    "unknown-hand": (lambda s, m: overrides(s, hand="nosuch"), "unknown hand 'nosuch'"),
    "object-without-plus": (
        lambda s, m: ["object=drill", "+hand=shadow", f"store.path={s}"],
        "write +object=drill",
    ),
    "execute-motion": (
        lambda s, m: overrides(s, "stages=[execute]", "execute.approach_motion=teleport"),
        "execute.approach_motion = 'teleport'",
    ),
    "points-not-an-integer": (lambda s, m: overrides(s, "sample.points=abc"), "sample.points = 'abc'"),
    "seed-not-an-integer": (lambda s, m: overrides(s, "seed=abc"), "seed = 'abc'"),
    "custom-unset": (lambda s, m: overrides(s, obj="custom"), "object.mesh.path is not set"),
    "custom-flat-mesh": (
        lambda s, m: overrides(s, *custom_overrides(m["flat.stl"]), obj="custom"),
        "degenerate",
    ),
}


@pytest.fixture(scope="module")
def cli_errors(
    filled_store: Path, meshes: dict[str, Path], tmp_path_factory: pytest.TempPathFactory
) -> dict[str, tuple[subprocess.CompletedProcess[str], tuple[str, list[str], int]]]:
    """Every CLI error case, run in parallel against the filled store; with the store state before."""
    before = store_state(filled_store)
    cwd = tmp_path_factory.mktemp("cli_cwd")
    procs = {}
    for name, (make_args, _) in CLI_ERRORS.items():
        args = [*make_args(filled_store, meshes), f"hydra.run.dir={cwd / name}"]
        procs[name] = (
            args,
            subprocess.Popen(
                cli_command(args), cwd=cwd, env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            ),
        )
    results = {}
    for name, (args, proc) in procs.items():
        out, err = proc.communicate(timeout=180)
        results[name] = (subprocess.CompletedProcess(args, proc.returncode, out, err), before)
    return results


@pytest.mark.parametrize("case", list(CLI_ERRORS))
def test_cli_user_error(case: str, cli_errors: dict, filled_store: Path) -> None:
    proc, before = cli_errors[case]
    needle = CLI_ERRORS[case][1]
    assert proc.returncode == EXIT_USER_ERROR, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ")
    assert needle in lines[0]
    assert "computed" not in proc.stdout
    assert store_state(filled_store) == before


# ----------------------------------------------------------------------------------------------
# In-process user errors

# (id, overrides after the small ycb_drill run's, error type, text the message must contain)
CONFIG_ERRORS = [
    ("unknown-stage", ["stages=[nosuch]"], ConfigError, "unknown stage 'nosuch'"),
    ("execute-no-secret", ["stages=[execute]", "execute.start_twin=false"], ConfigError, "hardware.planner_secret = null"),
    ("execute-endpoint-off-loopback", ["stages=[execute]", "hardware.endpoint=tcp/10.0.0.2:7447"], ConfigError,
     "hardware.endpoint"),
    ("stages-not-a-list", ["stages=sample"], ConfigError, "stages = 'sample'"),
    ("stages-empty", ["stages=[]"], ConfigError, "stages = []: expected at least one of"),
    ("points-zero", ["sample.points=0"], ConfigError, "sample.points = 0"),
    ("points-not-an-integer", ["sample.points=abc"], ConfigError, "sample.points = 'abc'"),
    ("points-fractional", ["sample.points=2.5"], ConfigError, "sample.points = 2.5"),
    ("spacing-negative", ["sample.sdf_spacing=-1"], ConfigError, "sample.sdf_spacing = -1"),
    ("spacing-not-a-number", ["sample.sdf_spacing=abc"], ConfigError, "sample.sdf_spacing = 'abc'"),
    ("spacing-grid-too-big", ["sample.sdf_spacing=0.0002"], ConfigError, "sample.sdf_spacing = 0.0002"),
    ("fewer-samples-than-points", ["sample.surface_samples=10"], ConfigError, "sample.surface_samples = 10"),
    ("unknown-sample-key", ["+sample.typo=1"], ConfigError, "'typo'"),
    ("seed-negative", ["seed=-1"], ConfigError, "seed = -1"),
    ("seed-not-an-integer", ["seed=abc"], ConfigError, "seed = 'abc'"),
    ("trace-not-a-flag", ["stages=[plan]", "trace=maybe"], ConfigError, "trace = 'maybe': expected true or false"),
    ("unknown-branch", ["store.branch=nosuch"], UserInputError, "'nosuch'"),
    ("mesh-scale-zero", ["+object.mesh.scale=0"], ObjectSpecError, "mesh.scale"),
    (
        "part-off-the-surface",
        ["object.functional_part={box:{center:[1,1,1],half_extents:[0.01,0.01,0.01]}}"],
        ObjectSpecError,
        "not on the surface",
    ),
    ("point-far-from-part", ["object.functional_point=[-0.0663,0.045,0.06]"], ObjectSpecError, "functional_point"),
    ("zero-direction", ["object.function_direction=[0,0,0]"], ObjectSpecError, "function_direction = [0.0, 0.0, 0.0]"),
]


def _expect_user_error(args: list[str], error: type, needle: str, store: Path) -> None:
    before = store_state(store)
    with pytest.raises(UserInputError) as info:
        run_pipeline(compose(args), show_progress=False, log=lambda line: None)
    assert isinstance(info.value, error), repr(info.value)
    message = str(info.value)
    assert message and "\n" not in message
    assert needle in message, message
    assert store_state(store) == before


@pytest.mark.parametrize(
    ("extra", "error", "needle"), [c[1:] for c in CONFIG_ERRORS], ids=[c[0] for c in CONFIG_ERRORS]
)
def test_config_error(extra: list[str], error: type, needle: str, filled_store: Path) -> None:
    _expect_user_error(overrides(filled_store, *extra), error, needle, filled_store)


def test_no_object_given(filled_store: Path) -> None:
    args = [a for a in overrides(filled_store) if not a.startswith("+object=")]
    _expect_user_error(args, ConfigError, "+object=<name>", filled_store)


# (id, mesh file, overrides of custom_overrides' arguments, error type, message text)
CUSTOM_ERRORS = [
    ("mesh-missing", "nosuch.obj", {}, ObjectSpecError, "nosuch.obj' is not an existing mesh file"),
    ("mesh-wrong-suffix", "mesh.txt", {}, ObjectSpecError, "'.txt'"),
    ("mesh-empty", "empty.obj", {}, ObjectSpecError, "empty"),
    ("mesh-nan", "nan.obj", {}, ObjectSpecError, "NaN"),
    ("mesh-flat", "flat.stl", {}, ObjectSpecError, "degenerate"),
    ("mesh-millimetres", "box_mm.stl", {}, ObjectSpecError, "millimetres"),
    (
        "part-off-the-surface",
        "box.stl",
        {"part": "{box:{center:[0.5,0.5,0.5],half_extents:[0.01,0.01,0.01]}}"},
        ObjectSpecError,
        "not on the surface",
    ),
    ("part-not-a-region", "box.stl", {"part": "{cone:{radius:1}}"}, ObjectSpecError, "functional_part"),
    ("zero-direction", "box.stl", {"direction": "[0,0,0]"}, ObjectSpecError, "function_direction"),
    ("point-far-from-part", "box.stl", {"point": "[0,0,0.08]"}, ObjectSpecError, "functional_point [0.0, 0.0, 0.08]"),
    ("point-not-a-vector", "box.stl", {"point": "[0,0]"}, ObjectSpecError, "functional_point"),
]


@pytest.mark.parametrize(
    ("mesh_name", "kwargs", "error", "needle"),
    [pytest.param(*c[1:], id=c[0]) for c in CUSTOM_ERRORS],
)
def test_custom_object_error(
    mesh_name: str, kwargs: dict, error: type, needle: str, meshes: dict[str, Path], filled_store: Path, tmp_path: Path
) -> None:
    mesh = meshes.get(mesh_name, tmp_path / mesh_name)
    args = overrides(filled_store, *custom_overrides(mesh, **kwargs), obj="custom")
    _expect_user_error(args, error, needle, filled_store)


@pytest.mark.parametrize(
    ("drop", "needle"),
    [
        ("object.mesh.path", "object.mesh.path is not set"),
        ("object.functional_part", "object.functional_part is not set"),
    ],
)
def test_custom_object_unset_value(drop: str, needle: str, meshes: dict[str, Path], filled_store: Path) -> None:
    filled = [a for a in custom_overrides(meshes["box.stl"]) if not a.startswith(drop + "=")]
    _expect_user_error(overrides(filled_store, *filled, obj="custom"), ConfigError, needle, filled_store)


@pytest.mark.parametrize(
    ("mesh_name", "extra"),
    [("box.stl", ()), ("box.obj", ()), ("box_mm.stl", ("object.mesh.scale=0.001",))],
)
def test_valid_custom_object_runs(
    mesh_name: str, extra: tuple[str, ...], meshes: dict[str, Path], tmp_path: Path
) -> None:
    store = tmp_path / "store"
    result, lines = run(overrides(store, *custom_overrides(meshes[mesh_name]), *extra, obj="custom"))
    assert result.status() == {"sample": "computed"}
    assert lines[0].startswith(f"object custom (file:{meshes[mesh_name].resolve()})")
    samples = result.artifacts["sample"]
    assert len(samples.points) == 50
    # In metres (scaled when asked) and on the cube's surface.
    assert np.allclose(np.abs(samples.surface_points).max(axis=1), BOX_SIZE / 2, atol=1e-9)
    # The functional part is the top face's central square.
    top = samples.surface_points[samples.surface_functional]
    assert len(top) > 0
    assert np.allclose(top[:, 2], BOX_SIZE / 2)
    assert np.all(np.abs(top[:, :2]) <= BOX_SIZE / 2)
    assert store_state(store)[1] == [result.outcomes[0].key]


def test_custom_button_on_large_faces_needs_the_default_split(meshes: dict[str, Path], tmp_path: Path) -> None:
    # A 2 x 2 cm button in the middle of the cube's top, whose two triangles have their centres outside it:
    # the custom config splits faces to 5 mm edges (object.mesh.max_edge), so the part holds faces.
    button = "{box:{center:[0,0,0.05],half_extents:[0.01,0.01,0.002]}}"
    args = overrides(tmp_path / "store", *custom_overrides(meshes["box.stl"], part=button), obj="custom")
    result, _ = run(args)
    top = result.artifacts["sample"].surface_points[result.artifacts["sample"].surface_functional]
    assert len(top) > 0 and np.allclose(top[:, 2], BOX_SIZE / 2) and np.all(np.abs(top[:, :2]) <= 0.01 + 0.005)
    _expect_user_error([*args, "object.mesh.max_edge=null"], ObjectSpecError, "set object.mesh.max_edge",
                       tmp_path / "store")


def test_tagged_run_can_be_repeated(tmp_path: Path) -> None:
    store = tmp_path / "store"
    first, _ = run(overrides(store, "store.tag=v1"))
    again, _ = run(overrides(store, "store.tag=v1"))
    assert again.status() == {"sample": "cached"} and again.snapshot == first.snapshot
    with pytest.raises(UserInputError, match="'v1'"):
        run(overrides(store, "store.tag=v1", "sample.points=40"))  # v1 names the earlier snapshot


@pytest.mark.parametrize("section", ["sample", "reach", "cluster", "plan", "simulate"])
def test_config_sections_are_the_stage_defaults(section: str) -> None:
    """conf/config.yaml and each stage's parameter defaults cannot drift apart.

    A stage called without Hydra (``stages.<name>.run(<Name>Params(), ...)``) must do what the
    pipeline does. An edit of config.yaml that changed simulate.open_margin along with
    execute.open_margin went unnoticed until this test existed.
    """
    import importlib

    module = importlib.import_module(f"stages.{section}")
    cls = getattr(module, f"{section.capitalize()}Params")
    cfg = compose(["+object=drill", "+hand=shadow"])
    assert cls.from_config(cfg[section]) == cls()
