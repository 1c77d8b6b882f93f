"""Benchmark of the planner's per-operation overhead: an attempt with and without autograd's bookkeeping and traces.

An attempt's rounds advance a few dozen chains (a few hundred small tensors), so its time is
that of dispatching torch operations, not of arithmetic. ``stages.plan.run`` therefore runs in
torch's inference mode and replays its state evaluation from TorchScript traces
(:mod:`stages.tracing`). Per object-hand (upstream stages through the pipeline's cache), this
times ``--attempts`` batched attempts (default 1; ``extra_attempts`` 0, seed 0) three ways,
interleaved ``--repeats`` times: the stage's body as plain Python with autograd's bookkeeping
(the stage before both changes), as plain Python in inference mode (``traced=False``), and the
stage itself. All run on one thread like the stage. It prints the median CPU seconds of each,
the stage's speed-up over each, and checks that all three give the same grasps bit for bit. It
first prints this machine's cost of one small torch operation (a product, a sum, a view and a
selection of 72 states of 3 x 3), with and without inference mode. That figure says how much
slower the planner will be on a given machine.

    python benchmarks/bench_plan_overhead.py [--pairs drill:shadow spray:barrett] [--repeats 5] [--attempts 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np
import torch

from pipeline.cli_args import positive
from pipeline.config import compose
from pipeline.runner import run_pipeline
from stages import plan
from stages.hand_model import HandModel
from stages.object_model import load_object
from stages.reach import resolve_functional_finger


def op_microseconds(inference: bool, reps: int = 20000) -> float:
    """CPU microseconds per small operation (4 kinds, 72 states of 3 x 3), on one thread."""
    a = torch.rand(72, 3, 3, dtype=torch.float64)
    b = torch.rand(72, 3, 3, dtype=torch.float64)
    with plan.single_thread(), torch.inference_mode(inference):
        t0 = time.process_time()
        for _ in range(reps):
            c = a @ b
            d = c + a
            d.unsqueeze(-1)
            torch.where(d > 0.5, d, a)
        return (time.process_time() - t0) / (4 * reps) * 1e6


def with_autograd_bookkeeping(*args: object, **kwargs: object) -> plan.Grasps:
    """The plan stage before inference mode and traces: its body as plain Python on one thread, grad mode on."""
    with plan.single_thread():
        return plan._run(*args, progress=None, traced=False, **kwargs)  # type: ignore[arg-type]


def untraced(*args: object, **kwargs: object) -> plan.Grasps:
    """The plan stage (inference mode) with its state evaluation as plain Python."""
    return plan.run(*args, traced=False, **kwargs)  # type: ignore[arg-type]


def same(a: plan.Grasps, b: plan.Grasps) -> bool:
    """Whether two planner results hold the same arrays, bit for bit (NaN equal to NaN)."""
    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if field.name.startswith("seconds"):
            continue
        if isinstance(x, np.ndarray):
            if x.shape != y.shape or not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                return False
        elif x != y:
            return False
    return True


def measure(pair: str, repeats: int, store: str, attempts: int) -> str:
    obj_name, hand_name = pair.split(":")
    cfg = compose([f"+object={obj_name}", f"+hand={hand_name}", "stages=[cluster]", f"store.path={store}"])
    art = run_pipeline(cfg, show_progress=False, log=lambda line: None).artifacts
    obj, hand = load_object(cfg["object"]), HandModel.load(cfg["hand"]["metadata"])
    finger = resolve_functional_finger(hand, obj)
    args = (art["sample"], art["reach"], art["cluster"], obj, hand, finger)
    params = dataclasses.replace(plan.PlanParams.from_config(cfg["plan"]), attempts=attempts, extra_attempts=0)
    ways: dict[str, Callable[..., plan.Grasps]] = {
        "autograd": with_autograd_bookkeeping, "inference": untraced, "stage": plan.run,
    }
    seconds: dict[str, list[float]] = {name: [] for name in ways}
    results: dict[str, plan.Grasps] = {}
    for _ in range(repeats):
        for name, fn in ways.items():
            t0 = time.process_time()
            results[name] = fn(params, *args, seed=0)
            seconds[name].append(time.process_time() - t0)
    med = {name: statistics.median(s) for name, s in seconds.items()}
    identical = all(same(results["stage"], results[name]) for name in ("autograd", "inference"))
    return (f"| {obj_name} | {hand_name} | {med['autograd']:.2f} | {med['inference']:.2f} | {med['stage']:.2f} | "
            f"{med['autograd'] / med['stage']:.2f} | {med['inference'] / med['stage']:.2f} | "
            f"{'yes' if identical else 'NO'} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", nargs="+", default=["drill:shadow", "spray:barrett"], help="object:hand pairs")
    parser.add_argument("--repeats", type=positive(int), default=5)
    parser.add_argument("--attempts", type=positive(int), default=1, help="attempts per run, batched")
    parser.add_argument("--store", default="outputs/store")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats {args.repeats}: expected at least 1")
    if args.attempts < 1:
        parser.error(f"--attempts {args.attempts}: expected at least 1")
    print("$ python " + shlex.join(sys.argv), flush=True)
    per_op: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(9):  # interleaved: the machine's speed drifts
        for mode in per_op:
            per_op[mode].append(op_microseconds(mode, reps=5000))
    ops = {mode: statistics.median(v) for mode, v in per_op.items()}
    print(f"torch {torch.__version__}, 1 thread; one small operation: {ops[False]:.1f} us with autograd's "
          f"bookkeeping, {ops[True]:.1f} us in inference mode (median of 9, interleaved)\n")
    runs = "One attempt" if args.attempts == 1 else f"{args.attempts} attempts batched"
    print(f"{runs}, median CPU seconds of {args.repeats}, interleaved; the stage: inference mode and traces:\n")
    print("| object | hand | plain Python, autograd bookkeeping (s) | plain Python, inference mode (s) | the stage (s) "
          "| speed-up over the first | over the second | same grasps |")
    print("|---|---|---|---|---|---|---|---|")
    for pair in args.pairs:
        print(measure(pair, args.repeats, args.store, args.attempts), flush=True)


if __name__ == "__main__":
    main()
