"""Benchmark of the reach stage: batched torch IK vs a sequential per-solve pinocchio reference.

Times the reach stage per object-hand at 500 x 5 (the paper's setting) and at
500 x 64 (the default), and in the same run a sequential reference that solves
one IK problem at a time with pinocchio (as a MoveIt-based pipeline would),
using the same damped least-squares step and iteration count, on a subsample,
extrapolated to 500 x 64. Prints medians over repeats and the speed-up ratio.

    python benchmarks/bench_reach.py [--repeats 3] [--subsample 200]
"""

from __future__ import annotations

import argparse
import resource
import shlex
import statistics
import sys
import time

import numpy as np
import pinocchio as pin
import torch

from pipeline.config import compose
from stages import reach, sample
from stages.hand_model import HandModel
from stages.object_model import load_object

CASES = [("drill", "shadow"), ("spray", "shadow"), ("remote", "shadow"), ("spray", "barrett"), ("aerosol", "barrett")]


def sequential_reference(
    hand: HandModel, chain: reach.FingerChain, targets: np.ndarray, a0: np.ndarray, params: reach.ReachParams
) -> float:
    """Seconds to solve ``targets`` (M, 3, palm frame) one at a time with pinocchio (position task, same DLS)."""
    model = pin.buildModelFromMJCF(str(hand.meta.model_path))
    data = model.createData()
    idx_q = np.array([model.joints[model.getJointId(n)].idx_q for n in hand.joint_names])
    body = hand.tree.body_names[chain.pad_body]
    fid = model.getFrameId(body, pin.FrameType.BODY)
    cols = [model.joints[model.getJointId(hand.joint_names[j])].idx_v for j in chain.joints]
    C = chain.coupling.numpy()
    off = chain.offset.numpy()
    lo, hi = chain.lower.numpy(), chain.upper.numpy()
    pad_point = chain.pad_point.numpy()
    q_rest = chain.q_rest.numpy()
    lam2 = params.damping**2
    t0 = time.perf_counter()
    for target, a in zip(targets, a0, strict=True):
        a = a.copy()
        for _ in range(params.iterations):
            q = q_rest.copy()
            q[chain.joints] = off + C @ a
            qp = np.zeros(model.nq)
            qp[idx_q] = q
            pin.forwardKinematics(model, data, qp)
            pin.updateFramePlacements(model, data)
            J6 = pin.computeFrameJacobian(model, data, qp, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            M = data.oMf[fid]
            pad = M.act(pad_point)
            r = pad - M.translation
            skew = np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])
            J = (J6[:3] - skew @ J6[3:])[:, cols] @ C
            step = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(3), target - pad)
            a = np.clip(a + np.clip(step, -params.max_step, params.max_step), lo, hi)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--subsample", type=int, default=200, help="sequential solves timed per case")
    args = parser.parse_args()
    print("$ python " + shlex.join(sys.argv), flush=True)  # the command, for pipeline.results
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, CPU")
    print(f"{'object':<9} {'hand':<8} {'500x5 s':>8} {'500x64 s':>9} {'seq 500x64 s':>13} {'ratio':>7} {'reach %':>8}")
    for obj_name, hand_name in CASES:
        cfg = compose([f"+object={obj_name}", f"+hand={hand_name}"])
        obj = load_object(cfg["object"])
        hand = HandModel.load(cfg["hand"]["metadata"])
        samples = sample.run(sample.SampleParams(), obj, seed=0)
        finger = reach.resolve_functional_finger(hand, obj)
        times: dict[int, list[float]] = {5: [], 64: []}
        fraction = 0.0
        for trials in (5, 64):
            params = reach.ReachParams(trials=trials)
            for rep in range(args.repeats + 1):  # the first run warms up torch and is not counted
                t0 = time.perf_counter()
                try:
                    fraction = reach.run(params, samples, obj, hand, finger, seed=rep).reachable_fraction
                except reach.StageInputError:
                    fraction = 0.0
                if rep:
                    times[trials].append(time.perf_counter() - t0)
        # Sequential reference on a subsample of the default problem.
        params = reach.ReachParams()
        chain = reach.FingerChain(hand, finger)
        gen = torch.Generator().manual_seed(0)
        T = reach.palm_placements(hand, samples.points, samples.normals, params.trials, gen).reshape(-1, 4, 4)
        pick = np.random.default_rng(0).choice(len(T), size=args.subsample, replace=False)
        R, p = T[pick, :3, :3], T[pick, :3, 3]
        f = torch.tensor(obj.functional_point, dtype=torch.float64)
        targets = (R.transpose(-1, -2) @ (f - p).unsqueeze(-1)).squeeze(-1).numpy()
        a0 = (chain.lower + (chain.upper - chain.lower) * torch.rand(args.subsample, len(chain.dofs), generator=gen,
                                                                      dtype=torch.float64)).numpy()
        seq = sequential_reference(hand, chain, targets, a0, params) / args.subsample * len(T)
        t64 = statistics.median(times[64])
        print(
            f"{obj_name:<9} {hand_name:<8} {statistics.median(times[5]):8.2f} {t64:9.2f} {seq:13.1f} "
            f"{seq / t64:6.0f}x {100 * fraction:7.1f}"
        )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory of this process: {peak:.0f} MiB")


if __name__ == "__main__":
    main()
