"""``python -m pipeline.regenerate``: the README's figures remade in a staging folder, published only whole."""

from __future__ import annotations

import importlib.util
import shutil
import signal
import sys
import time
from pathlib import Path

import pytest

from pipeline import regenerate as R

PROJECT_ROOT = Path(__file__).resolve().parents[1]


def _py(code: str) -> tuple[str, ...]:
    return ("python", "-c", code)


def _project(root: Path) -> Path:
    """A tiny project: a README and two generated folders, one with a stale file."""
    (root / "docs" / "results" / "a").mkdir(parents=True)
    (root / "docs" / "results" / "a" / "stale.txt").write_text("old a\n")
    (root / "docs" / "results" / "b").mkdir()
    (root / "docs" / "results" / "b" / "b.txt").write_text("old b\n")
    (root / "README.md").write_text("old readme\n")
    return root


def _tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): p.read_text() for p in sorted(root.rglob("*")) if p.is_file()}


def test_every_step_runs_a_real_command_and_the_results_step_reads_every_report() -> None:
    steps = R.default_steps()
    names = [s.name for s in steps]
    assert names[0] == "sweep" and names[-1] == "results" and len(set(names)) == len(names)
    for step in steps:
        if step.argv[1] == "-m":
            assert importlib.util.find_spec(step.argv[2]) is not None, step.argv[2]
        else:
            assert (PROJECT_ROOT / step.argv[1]).is_file(), step.argv[1]
    results = steps[-1]
    read = set(results.argv)
    # Every report another step writes feeds the results block, except the README blocks that the
    # consistency command (rollouts) and the gallery fill themselves, and their GIFs and figures.
    own_blocks = {"README.md", "docs/rollouts", "docs/figures"}
    for step in steps[:-1]:
        for path in step.writes:
            assert path in own_blocks or path in read, f"{step.name} writes {path}, which the results step does not read"
    # The README lists the same commands, so that a user can run any one of them alone.
    readme = (PROJECT_ROOT / "README.md").read_text().replace(" \\\n    ", " ")
    for step in steps:
        assert step.shell() in readme, step.shell()


def test_committed_results_block_is_what_the_committed_reports_give(tmp_path: Path) -> None:
    """The README's generated block was not edited by hand and is not stale: remade from the reports, it is
    the same byte for byte."""
    root = tmp_path / "project"
    root.mkdir()
    shutil.copy2(PROJECT_ROOT / "README.md", root / "README.md")
    shutil.copytree(PROJECT_ROOT / "docs" / "results", root / "docs" / "results")
    results = [s for s in R.default_steps() if s.name == "results"]
    lines: list[str] = []
    code = R.regenerate(root, results, tmp_path / "staging", copies=R.generated_paths(R.default_steps()),
                        log=lines.append)
    assert code == 0, "\n".join(lines)
    assert (root / "README.md").read_text() == (PROJECT_ROOT / "README.md").read_text()


def test_a_failing_step_leaves_the_project_as_it_was(tmp_path: Path) -> None:
    root = _project(tmp_path / "project")
    before = _tree(root)
    steps = [
        R.Step("first", _py("import pathlib; pathlib.Path('docs/results/a/new.txt').write_text('new')"),
               ("docs/results/a",)),
        R.Step("second", _py("import sys; print('boom'); sys.exit(3)"), ("README.md",)),
        R.Step("third", _py("raise SystemExit('must not run')"), ("docs/results/b",)),
    ]
    lines: list[str] = []
    staging = tmp_path / "staging"
    assert R.regenerate(root, steps, staging, log=lines.append) == 1
    assert _tree(root) == before
    error = next(line for line in lines if line.startswith("error:"))
    assert "'second'" in error and "exit code 3" in error and "unchanged" in error
    assert (staging / "logs" / "second.log").read_text().strip() == "boom"
    assert not (staging / "logs" / "third.log").exists()
    assert (staging / "docs" / "results" / "a" / "new.txt").read_text() == "new"  # kept for a look


def test_success_publishes_the_remade_paths_only_and_drops_stale_files(tmp_path: Path) -> None:
    root = _project(tmp_path / "project")
    steps = [
        R.Step("folder", _py("import pathlib; pathlib.Path('docs/results/a/new.txt').write_text('new a')"),
               ("docs/results/a",)),
        R.Step("report", _py("print('report line')"), ("docs/results/r.txt",), stdout_to="docs/results/r.txt"),
        R.Step("readme", _py("import pathlib; p = pathlib.Path('README.md'); p.write_text(p.read_text() + 'more\\n')"),
               ("README.md",), ok_codes=frozenset({0, 2})),
    ]
    staging = tmp_path / "staging"
    assert R.regenerate(root, steps, staging, log=lambda line: None) == 0
    assert _tree(root) == {
        "README.md": "old readme\nmore\n",
        "docs/results/a/new.txt": "new a",  # the stale file went with the old folder
        "docs/results/b/b.txt": "old b\n",  # no step remakes it: untouched
        "docs/results/r.txt": "report line\n",
    }
    assert (staging / "logs" / "folder.log").exists() and not (staging / "outputs").exists()


def test_a_readme_edited_during_the_run_is_not_overwritten(tmp_path: Path) -> None:
    root = _project(tmp_path / "project")
    edit = f"import pathlib; pathlib.Path({str(root / 'README.md')!r}).write_text('edited by hand\\n')"
    steps = [
        R.Step("folder", _py("import pathlib; pathlib.Path('docs/results/b/new.txt').write_text('x')"),
               ("docs/results/b",)),
        R.Step("someone edits", _py(edit), ()),
    ]
    lines: list[str] = []
    assert R.regenerate(root, steps, tmp_path / "staging", log=lines.append) == 1
    assert (root / "README.md").read_text() == "edited by hand\n"
    assert (root / "docs" / "results" / "b" / "b.txt").read_text() == "old b\n"
    assert any(line.startswith("error:") and "changed during the run" in line for line in lines)


def test_cli_names_a_bad_step_in_one_line_and_a_dry_run_writes_nothing(
    capsys: pytest.CaptureFixture[str],
) -> None:
    for argv, message in ((["--skip", "nope"], "--skip 'nope': expected one of ['sweep'"),
                          (["--only", "results", "--skip", "sweep"], "not both"),
                          (["--skip", *(s.name for s in R.default_steps())], "no step left")):
        with pytest.raises(SystemExit) as exc:
            R.main(argv)
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err and err.count("\n") == 1
    staging_parent = PROJECT_ROOT / "outputs" / "regenerate"
    before = sorted(staging_parent.iterdir()) if staging_parent.exists() else []
    assert R.main(["--dry-run", "--skip", "bench-paper"]) == 0
    out = capsys.readouterr().out
    assert "bench-paper" not in out and "[9/9] results: python -m pipeline.results" in out
    assert R.main(["--dry-run", "--only", "bench-reach"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("note: the README's results block reads what bench-reach remakes; add 'results'")
    assert R.main(["--dry-run", "--only", "bench-reach", "results"]) == 0
    assert not capsys.readouterr().out.startswith("note:")
    after = sorted(staging_parent.iterdir()) if staging_parent.exists() else []
    assert after == before


@pytest.mark.skipif(sys.platform == "win32", reason="symlinks")
def test_staging_mirrors_the_layout_so_benchmarks_run_as_the_readme_prints_them(tmp_path: Path) -> None:
    root = _project(tmp_path / "project")
    (root / "benchmarks").mkdir()
    (root / "benchmarks" / "bench_x.py").write_text("import sys; print('$ python ' + ' '.join(sys.argv))\n")
    step = R.Step("bench-x", ("python", "benchmarks/bench_x.py", "--n", "2"), ("docs/results/x.txt",),
                  stdout_to="docs/results/x.txt")
    assert R.regenerate(root, [step], tmp_path / "staging", log=lambda line: None) == 0
    assert (root / "docs" / "results" / "x.txt").read_text() == "$ python benchmarks/bench_x.py --n 2\n"


def test_a_running_step_reports_its_logs_last_line(tmp_path: Path) -> None:
    """The progress display polls the step's log while it runs: a redrawn progress bar shows its latest state."""
    (tmp_path / "logs").mkdir()
    code = "import sys, time; sys.stderr.write('sweep 10%\\rsweep 55%'); sys.stderr.flush(); time.sleep(2.5)"
    seen: list[str] = []
    step = R.Step("slow", _py(code), ())
    rc, log = R.run_step(step, tmp_path, sys.executable, tick=lambda path: seen.append(R.last_line(path)))
    assert rc == 0 and seen and seen[-1] == "sweep 55%"
    assert R.last_line(tmp_path / "missing.log") == ""


def test_the_decomposition_cache_is_shared_and_survives_the_staging_clean_up(tmp_path: Path) -> None:
    root = _project(tmp_path / "project")
    (root / "outputs" / "coacd").mkdir(parents=True)
    (root / "outputs" / "coacd" / "mesh.obj").write_text("hull\n")
    # Reads the project's decomposition through the staging folder and adds one, as the simulate stage would.
    code = ("import pathlib; c = pathlib.Path('outputs/coacd'); "
            "pathlib.Path('docs/results/b/seen.txt').write_text((c / 'mesh.obj').read_text()); "
            "(c / 'new.obj').write_text('new hull')")
    step = R.Step("simulate-like", _py(code), ("docs/results/b",))
    assert R.regenerate(root, [step], tmp_path / "staging", log=lambda line: None) == 0
    assert (root / "docs" / "results" / "b" / "seen.txt").read_text() == "hull\n"
    assert sorted(p.name for p in (root / "outputs" / "coacd").iterdir()) == ["mesh.obj", "new.obj"]
    assert not (tmp_path / "staging" / "outputs").exists()


def test_an_interrupt_stops_the_step_and_leaves_the_project_as_it_was(tmp_path: Path) -> None:
    root = _project(tmp_path / "project")
    before = _tree(root)
    marker = tmp_path / "still_running"
    # The step interrupts its caller (as Ctrl-C would), then would write a file 3 s later if left running.
    code = ("import os, signal, time, pathlib; os.kill(os.getppid(), signal.SIGINT); time.sleep(3); "
            f"pathlib.Path({str(marker)!r}).write_text('x')")
    steps = [R.Step("long", _py(code), ("docs/results/a",))]
    lines: list[str] = []
    # Python's own Ctrl-C handler, whatever this process inherited (a shell's background job ignores SIGINT).
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        code_returned = R.regenerate(root, steps, tmp_path / "staging", log=lines.append)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert code_returned == 130
    assert _tree(root) == before
    assert any(line.startswith("error: interrupted during step 'long'") for line in lines)
    time.sleep(4)
    assert not marker.exists()  # the step was stopped, not left running
