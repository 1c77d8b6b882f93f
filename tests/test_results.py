"""The README's results block is generated from real run reports (a multirun's summary.json files)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from conftest import SMALL

from pipeline.results import BEGIN, END, main, replace_between_markers, results_markdown
from pipeline.store import ArtifactStore
from stages.artifacts import ReachMap
from stages.errors import UserInputError

PROJECT_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A real two-job sweep: the aerosol with the Shadow (reaches) and the Barrett (reaches from no placement)."""
    root = tmp_path_factory.mktemp("results")
    store, sweep_dir = root / "store", root / "sweep"
    cmd = [sys.executable, "-m", "pipeline", "-m", "+object=aerosol", "+hand=shadow,barrett",
           "stages=[cluster]", *SMALL, "sample.points=300", "reach.trials=16", f"store.path={store}",
           f"hydra.sweep.dir={sweep_dir}", "outputs.figures=false", "outputs.recording=false"]
    env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT)}
    proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2, proc.stderr[-2000:]  # the Barrett job stops on bad input; the sweep says so
    return store, sweep_dir


def test_run_table_matches_the_store(sweep: tuple[Path, Path]) -> None:
    store_path, sweep_dir = sweep
    md = results_markdown(sweep_dir, None, [])
    rows = [line for line in md.splitlines() if line.startswith("| aerosol | shadow_lite")]
    assert len(rows) == 1
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    store = ArtifactStore(store_path)
    (key,) = store.keys("reach")
    reach = store.read(ReachMap, key)
    assert cells[:2] == ["aerosol", "shadow_lite"]
    assert cells[7] == f"{100 * reach.reachable_fraction:.1f} %"
    assert cells[5] == "-" and cells[6] == "-"  # no plan or simulate in this sweep
    record = json.loads(next(sweep_dir.glob("*shadow*/summary.json")).read_text())
    assert cells[3] == f"{record['stages'][1]['seconds']:.2f}"
    stopped = [line for line in md.splitlines() if "stopped:" in line]
    assert len(stopped) == 1 and stopped[0].startswith("| aerosol | barrett | stopped: ")
    cpu = f"{record['machine']['cpu']}, {torch.backends.cpu.get_cpu_capability()}"
    assert "runs on" in md and f"({os.cpu_count()} CPUs, {cpu})" in md and "load average" in md


def test_run_table_names_extra_attempts() -> None:
    """A run whose first attempt found no functional grasp shows its extra attempts beside the count."""
    from pipeline.results import run_table

    def record(extra: int) -> dict:
        plan = {"name": "plan", "status": "computed", "seconds": 12.0,
                "metrics": {"functional_attempts": 1, "attempts": 1 + extra, "extra_attempts": extra,
                            "seconds_per_attempt": 12.0 / (1 + extra)}}
        return {"object": "drill", "hand": "shadow_lite", "stages": [plan]}

    rows = [line for line in run_table([record(4), record(0)]).splitlines() if line.startswith("| drill")]
    cells = [[c.strip() for c in row.strip("|").split("|")] for row in rows]
    assert cells[0][8] == "1/5 (4 extra)" and cells[0][9] == "2.40"
    assert cells[1][8] == "1/1" and cells[1][9] == "12.00"


def test_readme_block_is_replaced_and_nothing_else(sweep: tuple[Path, Path], tmp_path: Path) -> None:
    _, sweep_dir = sweep
    bench = tmp_path / "bench.txt"
    bench.write_text("$ python benchmarks/bench_x.py --n 3\nmedian 1.5 s\n")
    readme = tmp_path / "README.md"
    readme.write_text(f"# T\n\nbefore\n{BEGIN}\nold figures\n{END}\nafter\n")
    assert main(["--sweep", str(sweep_dir), "--bench", str(bench), "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert text.startswith("# T\n\nbefore\n" + BEGIN) and text.endswith(END + "\nafter\n")
    assert "old figures" not in text and "`python benchmarks/bench_x.py --n 3`" in text and "median 1.5 s" in text


@pytest.mark.parametrize(
    "argv, words",
    [
        ([], "nothing to report"),
        (["--sweep", "/nonexistent/sweep"], "--sweep /nonexistent/sweep: not a folder"),
        (["--bench", "/nonexistent.txt"], "--bench /nonexistent.txt: no such file"),
    ],
)
def test_bad_input_is_one_line(argv: list[str], words: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and words in err


def test_consistency_reports_go_in_with_their_sources(tmp_path: Path) -> None:
    folder = tmp_path / "consistency"
    folder.mkdir()
    (folder / "consistency.md").write_text("# Planner consistency\n\n| a |\n|---|\n| 1 |\n")
    md = results_markdown(None, folder, [])
    assert f"From `{folder / 'consistency.md'}`" in md and "failures.md" not in md
    (folder / "failures.md").write_text("# Why attempts are not functional grasps\n\n| b |\n|---|\n| 2 |\n")
    md = results_markdown(None, folder, [])
    assert md.index("consistency.md") < md.index("failures.md") and "### Why attempts are not functional grasps" in md


def test_bench_without_its_command_and_readme_without_markers_are_refused(tmp_path: Path) -> None:
    bench = tmp_path / "b.txt"
    bench.write_text("median 1.5 s\n")
    with pytest.raises(UserInputError, match="first line to be the command"):
        results_markdown(None, None, [bench])
    with pytest.raises(UserInputError, match="expected one"):
        replace_between_markers("no markers", "x", "README.md")


def test_reach_certificate_goes_in_with_its_source(tmp_path: Path) -> None:
    folder = tmp_path / "cert"
    with pytest.raises(UserInputError, match="no reach_certificate.md"):
        results_markdown(None, None, [], folder)
    folder.mkdir()
    (folder / "reach_certificate.md").write_text("# Reach certificate\n\n| object |\n|---|\n| drill |\n")
    md = results_markdown(None, None, [], folder)
    assert f"From `{folder / 'reach_certificate.md'}`" in md and "### Reach certificate" in md and "| drill |" in md
