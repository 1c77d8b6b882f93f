"""``python -m pipeline.regenerate``: remake every generated table and figure of the README in one run.

The README's measured figures come from several commands (the sweep, the consistency command, the
reach certificate, the gallery, the benchmarks, then ``python -m pipeline.results``), which together
run for about an hour or more. This runs them in order, and so that a failure or an interruption
half-way never leaves the project half-regenerated:

1. A *staging* folder (``outputs/regenerate/<date>_<time>/``) mirrors the project's layout: it gets a
   copy of every generated file (``README.md``, ``docs/results/...``, ``docs/figures``,
   ``docs/rollouts``) and a link to ``benchmarks/``, so the commands run there exactly as the README
   prints them and every path they record reads as it does in the project. Its store
   (``outputs/store`` inside it) starts empty, so every stage computes and the tables time
   computing, not cache reads; the project's own store is not touched. The simulation's cache of
   convex decompositions (``outputs/coacd``, mesh processing, not results) is shared with the project's.
2. The steps run one after another in the staging folder, each logging to ``logs/<step>.log`` there
   (a benchmark's output goes to its report file). The first step that fails stops the run.
3. Only when every step succeeded are the generated files copied back into the project, and only if
   the project's README did not change meanwhile. Otherwise nothing in the project changes, and the
   staging folder stays for a look.

``--skip`` leaves steps out (``--skip bench-paper`` saves most of the time); the reports of skipped steps
stay as committed. ``--only`` runs just the named steps. ``--dry-run`` prints the steps and does nothing.
The README's prose outside the generated blocks quotes some figures by hand: review it afterwards.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from tqdm import tqdm

from pipeline.cli_args import OneLineParser
from pipeline.config import PROJECT_ROOT, available_options

#: Hands of the README's tables.
HANDS = ("shadow", "barrett")

#: The benchmarks of the README's results block, in its order: (step name, script, its arguments, report).
BENCHMARKS: tuple[tuple[str, str, tuple[str, ...], str], ...] = (
    ("bench-reach", "bench_reach.py", ("--repeats", "5"), "reach"),
    ("bench-plan", "bench_plan.py", (), "plan"),
    ("bench-paper", "bench_plan.py", ("--pairs", "all", "--paper", "--paper-attempts", "5", "--jobs", "2"),
     "plan_paper"),
    ("bench-simulate", "bench_simulate.py", ("--grasps", "48", "--repeats", "3", "--workers", "2"), "simulate"),
    ("bench-hardware", "bench_hardware.py", (), "hardware"),
)


@dataclass(frozen=True)
class Step:
    """One command of the regeneration, run in the staging folder.

    Attributes:
        name: what ``--skip`` and ``--only`` call it.
        argv: the command; ``python`` stands for this interpreter.
        writes: the project paths (files or folders, relative to the project root) it remakes; a
            folder is emptied before the step runs, so nothing stale survives in it.
        stdout_to: the file (relative) that receives the command's standard output, else its log does.
        ok_codes: exit codes that count as success.
    """

    name: str
    argv: tuple[str, ...]
    writes: tuple[str, ...]
    stdout_to: str | None = None
    ok_codes: frozenset[int] = frozenset({0})

    def shell(self) -> str:
        """The command as one would type it in the staging folder."""
        line = shlex.join(self.argv)
        return f"{line} > {self.stdout_to}" if self.stdout_to else line


def bench_report(name: str) -> str:
    """Where a benchmark's printed output is committed (relative to the project root)."""
    return f"docs/results/bench/{name}.txt"


def default_steps() -> list[Step]:
    """The README's regeneration, in order: the sweep first (it fills the fresh store that the others read)."""
    objects = [o for o in available_options("object") if o != "custom"]
    steps = [
        # Exit 2: some pair cannot be planned (the Barrett on the aerosol); its row says why.
        Step("sweep", ("python", "-m", "pipeline", "-m", f"+object={','.join(objects)}", f"+hand={','.join(HANDS)}",
                       "hydra.sweep.dir=docs/results/sweep", "outputs.figures=false", "outputs.recording=false",
                       "outputs.animation=false"),
             ("docs/results/sweep",), ok_codes=frozenset({0, 2})),
        Step("consistency", ("python", "-m", "pipeline.consistency", "--out", "docs/results/consistency",
                             "--rollouts", "docs/rollouts", "--readme", "README.md"),
             ("docs/results/consistency", "docs/rollouts", "README.md")),
        Step("certificate", ("python", "-m", "pipeline.reach_certificate", "--out", "docs/results/reach_certificate"),
             ("docs/results/reach_certificate",)),
        Step("gallery", ("python", "-m", "pipeline.gallery", "--out", "docs/figures", "--readme", "README.md"),
             ("docs/figures", "README.md")),
    ]
    for name, script, args, report in BENCHMARKS:
        steps.append(Step(name, ("python", f"benchmarks/{script}", *args), (bench_report(report),),
                          stdout_to=bench_report(report)))
    steps.append(Step(
        "results",
        ("python", "-m", "pipeline.results", "--sweep", "docs/results/sweep",
         "--consistency", "docs/results/consistency", "--certificate", "docs/results/reach_certificate",
         "--bench", *(bench_report(report) for *_, report in BENCHMARKS), "--readme", "README.md"),
        ("README.md",),
    ))
    return steps


def generated_paths(steps: Sequence[Step]) -> list[str]:
    """Every project path the steps remake, each once, in first-use order."""
    return list(dict.fromkeys(p for s in steps for p in s.writes))


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else ""


def _copy(src: Path, dst: Path) -> None:
    """Replace ``dst`` by a copy of ``src`` (a file or a folder); a missing ``src`` removes ``dst``."""
    if dst.is_dir() and not dst.is_symlink():
        shutil.rmtree(dst)
    elif dst.exists() or dst.is_symlink():
        dst.unlink()
    if src.is_dir():
        shutil.copytree(src, dst, symlinks=True)
    elif src.exists():
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dst)


def prepare(root: Path, staging: Path, paths: Sequence[str]) -> None:
    """The staging folder: copies of the project's generated ``paths`` and a link to its ``benchmarks/``."""
    staging.mkdir(parents=True)
    (staging / "logs").mkdir()
    for rel in paths:
        if (root / rel).exists():
            _copy(root / rel, staging / rel)
    if (root / "benchmarks").is_dir():
        (staging / "benchmarks").symlink_to(root / "benchmarks", target_is_directory=True)
    # The simulation's convex decompositions (beside the store) are mesh processing, not results: shared, so
    # that the simulate stage's times are not those of decomposing the scans once more.
    coacd = root / "outputs" / "coacd"
    if coacd.is_dir():
        (staging / "outputs").mkdir()
        (staging / "outputs" / "coacd").symlink_to(coacd.resolve(), target_is_directory=True)


def last_line(path: Path, width: int = 70) -> str:
    """The last non-blank line of a log (its progress bars' redraws split at carriage returns), shortened."""
    try:
        with open(path, "rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - 4096))
            tail = f.read().decode(errors="replace")
    except OSError:
        return ""
    lines = [ln.strip() for ln in tail.replace("\r", "\n").splitlines() if ln.strip()]
    line = lines[-1] if lines else ""
    return line if len(line) <= width else line[: width - 3] + "..."


def run_step(step: Step, staging: Path, python: str, tick: Callable[[Path], None] | None = None) -> tuple[int, Path]:
    """Run ``step`` in ``staging``: its exit code and its log. ``tick(log)`` is called about once a second
    while it runs (the progress display)."""
    for rel in step.writes:
        target = staging / rel
        if target.is_dir():
            shutil.rmtree(target)  # remade from nothing: no stale job folders or figures
            target.mkdir()
    log = staging / "logs" / f"{step.name}.log"
    argv = [python if a == "python" else a for a in step.argv]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    out_path = None if step.stdout_to is None else staging / step.stdout_to
    if out_path is not None:
        out_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as err, open(out_path or os.devnull, "w") as out:
        proc = subprocess.Popen(argv, cwd=staging, stdout=err if out_path is None else out,
                                stderr=subprocess.STDOUT if out_path is None else err, env=env)
        try:
            while True:
                try:
                    return proc.wait(timeout=1.0), log
                except subprocess.TimeoutExpired:
                    if tick is not None:
                        tick(log)
        except BaseException:  # an interrupt: the step must not run on behind the caller's back
            proc.terminate()
            try:
                proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            raise


def publish(root: Path, staging: Path, paths: Sequence[str]) -> None:
    """Copy the remade ``paths`` from ``staging`` into the project, the README last."""
    for rel in sorted(paths, key=lambda p: p == "README.md"):
        _copy(staging / rel, root / rel)


def regenerate(
    root: Path,
    steps: Sequence[Step],
    staging: Path,
    copies: Sequence[str] | None = None,
    python: str = sys.executable,
    log: Callable[[str], None] = print,
    show_progress: bool = False,
) -> int:
    """Run ``steps`` in a new ``staging`` folder for the project at ``root``; publish only if all succeed.

    ``copies``: the project paths copied into ``staging`` first (default: those the steps remake), so
    that a step finds the reports of steps not run (the results step reads them all). Only the paths the
    steps remake are copied back. Returns 0 when the project got the remade files, 1 when a step failed
    or the project's README changed during the run, 130 when interrupted (the project is then unchanged
    and ``staging`` kept).
    """
    paths = generated_paths(steps)
    readme_before = _digest(root / "README.md")
    prepare(root, staging, paths if copies is None else list(dict.fromkeys([*copies, *paths])))
    log(f"staging folder {staging}")
    t_all = time.perf_counter()
    for i, step in enumerate(steps, 1):
        log(f"[{i}/{len(steps)}] {step.name}: {step.shell()}")
        t0 = time.perf_counter()
        # On a terminal: the step's elapsed time and its log's last line, redrawn in place.
        bar = tqdm(total=None, desc=step.name, disable=not show_progress, file=sys.stderr, leave=False,
                   bar_format="{desc} {elapsed} {postfix}")

        def tick(path: Path, bar: tqdm = bar) -> None:
            bar.set_postfix_str(last_line(path), refresh=False)
            bar.refresh()

        try:
            code, step_log = run_step(step, staging, python, tick)
        except KeyboardInterrupt:
            log(f"error: interrupted during step {step.name!r}; the project is unchanged; the staging folder "
                f"{staging} stays")
            return 130
        finally:
            bar.close()
        took = time.perf_counter() - t0
        if code not in step.ok_codes:
            log(f"error: step {step.name!r} failed with exit code {code} after {took:.0f} s (expected "
                f"{sorted(step.ok_codes)}); its log: {step_log}; the project is unchanged")
            return 1
        log(f"[{i}/{len(steps)}] {step.name}: done in {took:.0f} s (exit {code})")
    if _digest(root / "README.md") != readme_before:
        log(f"error: {root / 'README.md'} changed during the run; the project is unchanged: the remade files "
            f"are in {staging}")
        return 1
    publish(root, staging, paths)
    shutil.rmtree(staging / "outputs", ignore_errors=True)  # the staging store and run folders; the logs stay
    log(f"remade {len(paths)} paths in {root} in {time.perf_counter() - t_all:.0f} s: {', '.join(paths)}")
    log("review `git diff`: the README's prose outside the generated blocks quotes some figures by hand")
    return 0


def chosen_steps(parser: argparse.ArgumentParser, steps: Sequence[Step], skip: Sequence[str],
                 only: Sequence[str]) -> list[Step]:
    """``steps`` without the skipped ones, or just the ``only`` ones; an unknown name is a one-line error."""
    names = [s.name for s in steps]
    for flag, given in (("--skip", skip), ("--only", only)):
        for name in given:
            if name not in names:
                parser.error(f"{flag} {name!r}: expected one of {names}")
    if skip and only:
        parser.error("give --skip or --only, not both")
    chosen = [s for s in steps if (s.name in only if only else s.name not in skip)]
    if not chosen:
        parser.error("no step left to run")
    return chosen


def main(argv: Sequence[str] | None = None) -> int:
    every = default_steps()
    names = ", ".join(s.name for s in every)
    parser = OneLineParser(prog="python -m pipeline.regenerate",
                     description="Remake every generated table and figure of the README in one run, in a staging "
                                 "folder; the project gets the remade files only when every step succeeded.")
    parser.add_argument("--skip", nargs="+", default=[], metavar="STEP", help=f"steps to leave out, of: {names}")
    parser.add_argument("--only", nargs="+", default=[], metavar="STEP", help="run just these steps")
    parser.add_argument("--dry-run", action="store_true", help="print the steps, run nothing")
    args = parser.parse_args(argv)
    steps = chosen_steps(parser, every, args.skip, args.only)
    results = next(s for s in every if s.name == "results")
    fed = [s.name for s in steps if set(s.writes) & set(results.argv)]
    if fed and results.name not in {s.name for s in steps}:
        verb = "remakes" if len(fed) == 1 else "remake"
        print(f"note: the README's results block reads what {', '.join(fed)} {verb}; add 'results' to the steps "
              "to remake it too")
    if args.dry_run:
        print("in a staging copy of the project's generated files, with an empty store:")
        for i, step in enumerate(steps, 1):
            print(f"[{i}/{len(steps)}] {step.name}: {step.shell()}")
        print(f"then, if every step succeeded, copied back: {', '.join(generated_paths(steps))}")
        return 0
    staging = PROJECT_ROOT / "outputs" / "regenerate" / datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    return regenerate(PROJECT_ROOT, steps, staging, copies=generated_paths(every),
                      show_progress=sys.stderr.isatty())


if __name__ == "__main__":
    sys.exit(main())
