"""Benchmark of the plan stage: time per attempt and consistency, default batched setting vs the paper's.

Per object-hand (upstream stages through the pipeline's cache, store ``--store``), runs the
planner directly (no cache), with fixed attempts (``extra_attempts`` 0):

- default: one attempt alone (its wall time), then ``--attempts`` attempts batched (wall time
  per attempt and the attempts that found a functional grasp);
- with ``--paper``: GraspIt's setting, one chain of 70,000 steps (40,000 legal steps), with
  ``--paper-attempts`` attempts batched (one chain each), and their consistency.

Prints a Markdown table (each row also goes to stderr as it is measured). The paper's planner
needed up to 120 s per grasp (Table I setting).
``--pairs all`` takes every shipped object with both hands; ``--jobs N`` measures N pairs at a
time in separate processes (the planner runs on one thread in each; keep N at most the cores).

    python benchmarks/bench_plan.py [--pairs spray:shadow aerosol:shadow | all] [--attempts 5] [--paper] [--jobs 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import resource
import shlex
import statistics
import sys
import time

import torch
from bench_plan_overhead import op_microseconds

from pipeline.cli_args import positive
from pipeline.config import available_options, compose
from pipeline.runner import run_pipeline
from stages import plan
from stages.errors import UserInputError
from stages.hand_model import HandModel
from stages.object_model import load_object
from stages.reach import resolve_functional_finger

PAIRS = ["spray:shadow", "aerosol:shadow", "drill:shadow", "remote:shadow", "spray_small:barrett", "ycb_spray:barrett"]
HANDS = ("shadow", "barrett")


def timed(params: plan.PlanParams, inputs: dict, seed: int) -> tuple[float, plan.Grasps]:
    t0 = time.perf_counter()
    grasps = plan.run(params, *inputs["args"], seed=seed)
    return time.perf_counter() - t0, grasps


@dataclasses.dataclass(frozen=True)
class Settings:
    """What to measure per pair (the command line's options)."""

    attempts: int
    paper: bool
    paper_attempts: int
    store: str


def all_pairs() -> list[str]:
    """Every shipped object (not the ``custom`` template) with both hands."""
    return [f"{o}:{h}" for o in available_options("object") if o != "custom" for h in HANDS]


def measure(pair: str, settings: Settings) -> str:
    """One Markdown row: the default setting alone and batched, and with ``settings.paper`` the paper's."""
    obj_name, hand_name = pair.split(":")
    cfg = compose([f"+object={obj_name}", f"+hand={hand_name}", "stages=[cluster]", f"store.path={settings.store}"])
    try:
        art = run_pipeline(cfg, show_progress=False, log=lambda line: None).artifacts
    except UserInputError as exc:
        return f"| {obj_name} | {hand_name} | - | - | - | - | not feasible: {str(exc)[:80]} |"
    obj, hand = load_object(cfg["object"]), HandModel.load(cfg["hand"]["metadata"])
    finger = resolve_functional_finger(hand, obj)
    inputs = {"args": (art["sample"], art["reach"], art["cluster"], obj, hand, finger)}
    # Fixed attempts: the extra attempts a default run adds after a failed first one are not timed here.
    base = dataclasses.replace(plan.PlanParams.from_config(cfg["plan"]), extra_attempts=0)
    t1, _ = timed(dataclasses.replace(base, attempts=1), inputs, seed=0)
    tb, g = timed(dataclasses.replace(base, attempts=settings.attempts), inputs, seed=1)
    paper_t = paper_c = "-"
    if settings.paper:
        paper = dataclasses.replace(base, steps=70000, chains=1, attempts=settings.paper_attempts)
        tp, gp = timed(paper, inputs, seed=2)
        paper_t = f"{tp / settings.paper_attempts:.1f}"
        paper_c = f"{int(gp.attempt_success.sum())}/{settings.paper_attempts}"
    return (
        f"| {obj_name} | {hand_name} | {t1:.2f} | {tb / settings.attempts:.2f} | "
        f"{int(g.attempt_success.sum())}/{settings.attempts} | {paper_t} | {paper_c} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", nargs="+", default=PAIRS, help="object:hand pairs, or all")
    parser.add_argument("--attempts", type=positive(int), default=5)
    parser.add_argument("--paper", action="store_true", help="also run the paper's setting (minutes per pair)")
    parser.add_argument("--paper-attempts", type=positive(int), default=5)
    parser.add_argument("--store", default="outputs/store")
    parser.add_argument("--jobs", type=positive(int), default=1, help="pairs measured at a time, one process each")
    args = parser.parse_args()
    print("$ python " + shlex.join(sys.argv), flush=True)  # the command, for pipeline.results
    rows = [
        "| object | hand | default: 1 attempt (s) | default: s / attempt batched | default consistency "
        "| paper setting: s / attempt | paper consistency |",
        "|---|---|---|---|---|---|---|",
    ]
    if args.jobs < 1:
        parser.error(f"--jobs {args.jobs}: expected at least 1")
    pairs = all_pairs() if args.pairs == ["all"] else args.pairs
    objects = available_options("object")
    for pair in pairs:
        obj_name, _, hand_name = pair.partition(":")
        if obj_name not in objects or hand_name not in HANDS:
            parser.error(f"--pairs {pair!r}: expected object:hand with an object of {objects} and a hand of "
                         f"{list(HANDS)}, or all")
    settings = Settings(args.attempts, args.paper, args.paper_attempts, args.store)
    if args.jobs > 1:
        # spawn: a fresh interpreter per worker, no forked torch or store state.
        with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
            results = [pool.apply_async(measure, (pair, settings)) for pair in pairs]
            for r in results:
                rows.append(r.get())
                print(rows[-1], file=sys.stderr, flush=True)  # progress; the table goes to stdout
    else:
        for pair in pairs:
            rows.append(measure(pair, settings))
            print(rows[-1], file=sys.stderr, flush=True)  # progress; the table goes to stdout
    # The largest of this process and its workers (ru_maxrss is KiB on Linux).
    peak = max(resource.getrusage(who).ru_maxrss for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)) / 1024
    # The planner's time follows this machine's cost per small operation (bench_plan_overhead.py).
    op_us = statistics.median(op_microseconds(True, reps=5000) for _ in range(5))
    print(f"\ntorch {torch.__version__}, 1 thread inside the stage, {args.jobs} job(s); peak RSS {peak:.0f} MiB per "
          f"process; one small torch operation {op_us:.1f} us (inference mode, median of 5)\n")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
