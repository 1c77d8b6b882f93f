"""Benchmark of the plan stage: time per attempt and consistency, default batched setting vs the paper's.

Per object-hand (upstream stages through the pipeline's cache, store ``--store``), runs the
planner directly (no cache):

- default: one attempt alone (its wall time), then ``--attempts`` attempts batched (wall time
  per attempt and the attempts that found a functional grasp);
- with ``--paper``: GraspIt's setting, one chain of 70,000 steps (40,000 legal steps), with
  ``--paper-attempts`` attempts batched (one chain each), and their consistency.

Prints a Markdown table. The paper's planner needed up to 120 s per grasp (Table I setting).

    python benchmarks/bench_plan.py [--pairs spray:shadow aerosol:shadow] [--attempts 5] [--paper]
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import shlex
import sys
import time

import torch

from pipeline.config import compose
from pipeline.runner import run_pipeline
from stages import plan
from stages.errors import UserInputError
from stages.hand_model import HandModel
from stages.object_model import load_object
from stages.reach import resolve_functional_finger

PAIRS = ["spray:shadow", "aerosol:shadow", "drill:shadow", "remote:shadow", "spray_small:barrett", "ycb_spray:barrett"]


def timed(params: plan.PlanParams, inputs: dict, seed: int) -> tuple[float, plan.Grasps]:
    t0 = time.perf_counter()
    grasps = plan.run(params, *inputs["args"], seed=seed)
    return time.perf_counter() - t0, grasps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", nargs="+", default=PAIRS, help="object:hand pairs")
    parser.add_argument("--attempts", type=int, default=5)
    parser.add_argument("--paper", action="store_true", help="also run the paper's setting (minutes per pair)")
    parser.add_argument("--paper-attempts", type=int, default=5)
    parser.add_argument("--store", default="outputs/store")
    args = parser.parse_args()
    print("$ python " + shlex.join(sys.argv), flush=True)  # the command, for pipeline.results
    rows = [
        "| object | hand | default: 1 attempt (s) | default: s / attempt batched | default consistency "
        "| paper setting: s / attempt | paper consistency |",
        "|---|---|---|---|---|---|---|",
    ]
    for pair in args.pairs:
        obj_name, hand_name = pair.split(":")
        cfg = compose([f"+object={obj_name}", f"+hand={hand_name}", "stages=[cluster]", f"store.path={args.store}"])
        try:
            art = run_pipeline(cfg, show_progress=False, log=lambda line: None).artifacts
        except UserInputError as exc:
            rows.append(f"| {obj_name} | {hand_name} | - | - | - | - | not feasible: {str(exc)[:80]} |")
            continue
        obj, hand = load_object(cfg["object"]), HandModel.load(cfg["hand"]["metadata"])
        finger = resolve_functional_finger(hand, obj)
        inputs = {"args": (art["sample"], art["reach"], art["cluster"], obj, hand, finger)}
        base = plan.PlanParams.from_config(cfg["plan"])
        t1, _ = timed(dataclasses.replace(base, attempts=1), inputs, seed=0)
        tb, g = timed(dataclasses.replace(base, attempts=args.attempts), inputs, seed=1)
        paper_t = paper_c = "-"
        if args.paper:
            paper = dataclasses.replace(base, steps=70000, chains=1, attempts=args.paper_attempts)
            tp, gp = timed(paper, inputs, seed=2)
            paper_t = f"{tp / args.paper_attempts:.1f}"
            paper_c = f"{int(gp.attempt_success.sum())}/{args.paper_attempts}"
        rows.append(
            f"| {obj_name} | {hand_name} | {t1:.2f} | {tb / args.attempts:.2f} | "
            f"{int(g.attempt_success.sum())}/{args.attempts} | {paper_t} | {paper_c} |"
        )
        print(rows[-1], flush=True)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\ntorch {torch.__version__}, 1 thread inside the stage; peak RSS {peak:.0f} MiB\n")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
