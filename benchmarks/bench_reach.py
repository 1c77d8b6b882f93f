"""Benchmark of the reach stage: batched torch IK vs a sequential per-solve pinocchio reference.

Times the reach stage per object-hand at 500 x 5 (the paper's setting) and at
500 x 64 (the default), and in the same run a sequential reference that solves
one IK problem at a time with pinocchio (as a MoveIt-based pipeline would) on a
subsample of the default problem's trials, extrapolated to 500 x 64: the stage's
own problem and schedule (:class:`SequentialIK`: pad position and normal, pad and
meeting offsets, pruning, the roll phase, the reach envelope's skips;
tests/test_reach.py checks that it ends where the stage does), and for comparison
the pad position alone with 20 plain steps (the easier reference this benchmark
used before). Prints medians over repeats and the speed-up ratios. The reference
is Python (numpy per step, pinocchio's C++ kinematics): a compiled sequential
solver would spend less per iteration, so the ratio is of this implementation.

    python benchmarks/bench_reach.py [--repeats 5] [--subsample 1000]
"""

from __future__ import annotations

import argparse
import math
import resource
import shlex
import statistics
import sys
import time

import numpy as np
import pinocchio as pin
import torch

from pipeline.cli_args import positive
from pipeline.config import compose
from stages import reach, sample
from stages.hand_model import HandModel
from stages.object_model import load_object
from stages.reach import OFFSET_SCALE

CASES = [("drill", "shadow"), ("spray", "shadow"), ("remote", "shadow"), ("spray", "barrett"), ("aerosol", "barrett")]


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """u x v of 3-vectors; np.cross costs about 15 us a call, 14 times this."""
    return np.array([u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]])


class SequentialIK:
    """The reach stage's solver (:func:`stages.reach.solve_pad_ik` and its phases in :func:`stages.reach.run`) for
    one trial at a time: pinocchio forward kinematics and frame Jacobians, numpy for the task-priority step.

    The same problem as the stage's: pad position first, pad normal in the null space, the pad and meeting
    offsets as variables, ``prune_after`` iterations then the rest for trials within ``prune_distance``, and
    the roll phase for trials ending within ``ROLL_PHASE_RADIUS`` position tolerances. Trials beyond the
    stage's reach envelope are skipped by the caller, as the stage skips them.
    """

    def __init__(self, hand: HandModel, chain: reach.FingerChain, params: reach.ReachParams) -> None:
        self.model = pin.buildModelFromMJCF(str(hand.meta.model_path))
        self.data = self.model.createData()
        self.idx_q = np.array([self.model.joints[self.model.getJointId(n)].idx_q for n in hand.joint_names])
        self.fid = self.model.getFrameId(hand.tree.body_names[chain.pad_body], pin.FrameType.BODY)
        self.cols = [self.model.joints[self.model.getJointId(hand.joint_names[j])].idx_v for j in chain.joints]
        self.chain_joints = np.asarray(chain.joints)
        self.C, self.off = chain.coupling.numpy(), chain.offset.numpy()
        self.lo, self.hi = chain.lower.numpy(), chain.upper.numpy()
        self.pad_point, self.pad_normal = chain.pad_point.numpy(), chain.pad_normal.numpy()
        self.pad_axis = chain.pad_axis.numpy()
        self.span = (chain.span_lo, chain.span_hi)
        self.q_rest = chain.q_rest.numpy()
        self.axis, self.c = hand.palm_approach.numpy(), hand.palm_point.numpy()
        a = self.axis
        self.K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        self.params = params
        self.iterations = 0  # counted, for the per-iteration cost
        self.eye3 = np.eye(3)

    def pad(self, a: np.ndarray, s: float) -> tuple[np.ndarray, ...]:
        """Pad position, normal, axis (3,) and Jacobians J_pos, J_rot (3, F) in the palm frame."""
        q = self.q_rest.copy()
        q[self.chain_joints] = self.off + self.C @ a
        qp = np.zeros(self.model.nq)
        qp[self.idx_q] = q
        J6 = pin.computeFrameJacobian(self.model, self.data, qp, self.fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        M = self.data.oMf[self.fid]
        R = M.rotation
        pad = M.translation + R @ (self.pad_point + s * self.pad_axis)
        r = pad - M.translation
        skew = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
        J_pos = (J6[:3] - skew @ J6[3:])[:, self.cols] @ self.C
        J_rot = J6[3:][:, self.cols] @ self.C
        return pad, R @ self.pad_normal, R @ self.pad_axis, J_pos, J_rot

    def roll(self, phi: float) -> tuple[np.ndarray, np.ndarray]:
        """Rotation and translation turning the palm frame by ``phi`` about the approach axis through c."""
        R = np.eye(3) + math.sin(phi) * self.K + (1.0 - math.cos(phi)) * (self.K @ self.K)
        return R, self.c - R @ self.c

    def iterate(self, x: dict, target: np.ndarray, direction: np.ndarray, basis: np.ndarray, n: int,
                rolled: bool) -> None:
        """``n`` iterations on the variables ``x`` (a, s, m, phi), in place."""
        p = self.params
        lam2 = p.damping**2
        slide, disc = self.span[1] > self.span[0], p.meeting_radius > 0
        F = len(x["a"])
        self.iterations += n
        for _ in range(n):
            tgt, dirn, basis_now = self.placed(x, target, direction, basis, rolled)
            pad, normal, axis, J_pos, J_rot = self.pad(x["a"], x["s"])
            cols_pos, cols_rot = [J_pos], [J_rot]
            if slide:
                cols_pos.append(OFFSET_SCALE * axis[:, None])
                cols_rot.append(np.zeros((3, 1)))
            if disc:
                cols_pos.append(-OFFSET_SCALE * basis_now)
                cols_rot.append(np.zeros((3, 2)))
            if rolled:
                cols_pos.append(_cross(self.axis, tgt - self.c)[:, None])
                cols_rot.append(self.axis[:, None])
            Jp, Jr = np.hstack(cols_pos), np.hstack(cols_rot)
            e_pos = tgt - pad
            e_rot = _cross(normal, dirn)
            Jr = Jr - np.outer(normal, normal @ Jr)
            P = Jp.T @ np.linalg.inv(Jp @ Jp.T + lam2 * self.eye3)
            step = P @ e_pos
            if p.orientation_weight > 0 and Jp.shape[1] > 3:
                JrN = Jr - (Jr @ P) @ Jp
                rest = e_rot - Jr @ step
                inner = JrN @ JrN.T + (lam2 / p.orientation_weight**2) * self.eye3
                step2 = JrN.T @ np.linalg.solve(inner, rest)
                step = step + step2 - P @ (Jp @ step2)
            step = np.minimum(np.maximum(step, -p.max_step), p.max_step)
            x["a"] = np.minimum(np.maximum(x["a"] + step[:F], self.lo), self.hi)
            k = F
            if slide:
                x["s"] = float(np.clip(x["s"] + OFFSET_SCALE * step[k], *self.span))
                k += 1
            if disc:
                m = x["m"] + OFFSET_SCALE * step[k : k + 2]
                x["m"] = m * p.meeting_radius / max(float(np.linalg.norm(m)), p.meeting_radius)
                k += 2
            if rolled:
                x["phi"] = (x["phi"] + step[k] + math.pi) % (2 * math.pi) - math.pi

    def placed(self, x: dict, target: np.ndarray, direction: np.ndarray, basis: np.ndarray,
               rolled: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        meet = target + basis @ x["m"]
        if not rolled:
            return meet, direction, basis
        R, t = self.roll(-x["phi"])
        return R @ meet + t, R @ direction, R @ basis

    def errors(self, x: dict, target: np.ndarray, direction: np.ndarray, basis: np.ndarray,
               rolled: bool) -> tuple[float, float]:
        tgt, dirn, _ = self.placed(x, target, direction, basis, rolled)
        pad, normal, *_ = self.pad(x["a"], x["s"])
        return float(np.linalg.norm(tgt - pad)), float(np.arccos(np.clip(normal @ dirn, -1.0, 1.0)))

    def solve(self, target: np.ndarray, direction: np.ndarray, a0: np.ndarray) -> dict:
        """One trial: the variables (a, s, m, phi) and the final position and angle errors."""
        p = self.params
        basis = reach.disc_basis(torch.as_tensor(direction)[None])[0].numpy()
        x = {"a": a0.copy(), "s": 0.0, "m": np.zeros(2), "phi": 0.0}
        prune = 0 < p.prune_after < p.iterations
        self.iterate(x, target, direction, basis, p.prune_after if prune else p.iterations, False)
        err, ang = self.errors(x, target, direction, basis, False)
        if prune and err <= p.prune_distance:
            self.iterate(x, target, direction, basis, p.iterations - p.prune_after, False)
            err, ang = self.errors(x, target, direction, basis, False)
        if p.roll_iterations and err <= reach.ROLL_PHASE_RADIUS * p.position_tolerance:
            fixed = dict(x, err=err, ang=ang)
            self.iterate(x, target, direction, basis, p.roll_iterations, True)
            err, ang = self.errors(x, target, direction, basis, True)
            tol, angle_tol = p.position_tolerance, math.radians(p.angle_tolerance_deg)

            def rank(e: float, g: float) -> float:
                return 2.0 * (e <= tol and g <= angle_tol) + (e <= tol) - e

            if rank(err, ang) < rank(fixed["err"], fixed["ang"]):  # the stage keeps the better solution
                x, err, ang = {k: fixed[k] for k in ("a", "s", "m", "phi")}, fixed["err"], fixed["ang"]
        return dict(x, err=err, ang=ang)


def sequential_reference(
    hand: HandModel, chain: reach.FingerChain, targets: np.ndarray, directions: np.ndarray, a0: np.ndarray,
    skip: np.ndarray, params: reach.ReachParams,
) -> tuple[float, int]:
    """Seconds and iterations to solve the trials (M, palm frame) one at a time with :class:`SequentialIK`
    (``skip``: beyond the reach envelope, not solved, as in the stage)."""
    solver = SequentialIK(hand, chain, params)
    t0 = time.perf_counter()
    for target, direction, a, beyond in zip(targets, directions, a0, skip, strict=True):
        if not beyond:
            solver.solve(target, direction, a)
    return time.perf_counter() - t0, solver.iterations


def position_only_reference(
    hand: HandModel, chain: reach.FingerChain, targets: np.ndarray, a0: np.ndarray, params: reach.ReachParams
) -> float:
    """Seconds to solve ``targets`` (M, 3, palm frame) one at a time with pinocchio: the pad position alone,
    ``params.iterations`` plain damped least-squares steps (no pad normal, offsets, pruning or roll phase): the
    easier problem this benchmark timed before, printed for comparison."""
    kinematics = SequentialIK(hand, chain, params)  # its pinocchio pad and Jacobian; the step here is plain DLS
    lo, hi = kinematics.lo, kinematics.hi
    lam2 = params.damping**2
    t0 = time.perf_counter()
    for target, a in zip(targets, a0, strict=True):
        a = a.copy()
        for _ in range(params.iterations):
            pad, _, _, J, _ = kinematics.pad(a, 0.0)
            step = J.T @ np.linalg.solve(J @ J.T + lam2 * kinematics.eye3, target - pad)
            a = np.minimum(np.maximum(a + np.minimum(np.maximum(step, -params.max_step), params.max_step), lo), hi)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=positive(int), default=5)
    parser.add_argument("--subsample", type=positive(int), default=1000, help="sequential trials timed per case")
    args = parser.parse_args()
    print("$ python " + shlex.join(sys.argv), flush=True)  # the command, for pipeline.results
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, CPU")
    print("seq: the stage's problem solved one trial at a time (SequentialIK); us/it: its cost per iteration;")
    print("pos-only: the pad position alone, 20 plain steps per trial (this benchmark's earlier, easier reference)")
    print(f"{'object':<9} {'hand':<8} {'500x5 s':>8} {'500x64 s':>9} {'seq 500x64 s':>13} {'ratio':>7} {'us/it':>6} "
          f"{'pos-only s':>11} {'ratio':>7} {'reach %':>8}")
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
        # Sequential reference on a subsample of the default problem's trials (the stage's placements, targets
        # and starts drawn the same way), extrapolated; the reach envelope is built once and skips the same trials.
        params = reach.ReachParams()
        chain = reach.FingerChain(hand, finger)
        gen = torch.Generator().manual_seed(0)
        T = reach.palm_placements(hand, samples.points, samples.normals, params.trials, gen).reshape(-1, 4, 4)
        pick = np.random.default_rng(0).choice(len(T), size=args.subsample, replace=False)
        R, p = T[pick, :3, :3], T[pick, :3, 3]
        f = torch.tensor(obj.functional_point, dtype=torch.float64)
        targets = (R.transpose(-1, -2) @ (f - p).unsqueeze(-1)).squeeze(-1)
        directions = torch.tensor(obj.function_direction, dtype=torch.float64) @ R
        a0 = chain.lower + (chain.upper - chain.lower) * torch.rand(args.subsample, len(chain.dofs), generator=gen,
                                                                    dtype=torch.float64)
        t0 = time.perf_counter()
        envelope = reach.ReachEnvelope(chain)
        margin = params.position_tolerance + params.meeting_radius + reach.ENVELOPE_SLACK
        skip = (envelope.distance(*reach.ReachEnvelope.coordinates(hand, targets)) > margin).numpy()
        t_envelope = time.perf_counter() - t0
        solve, iters = sequential_reference(hand, chain, targets.numpy(), directions.numpy(), a0.numpy(), skip,
                                            params)
        seq = t_envelope + solve / args.subsample * len(T)
        pos_only = position_only_reference(hand, chain, targets.numpy(), a0.numpy(), params) / args.subsample * len(T)
        t64 = statistics.median(times[64])
        print(
            f"{obj_name:<9} {hand_name:<8} {statistics.median(times[5]):8.2f} {t64:9.2f} {seq:13.1f} "
            f"{seq / t64:6.0f}x {1e6 * solve / max(iters, 1):6.0f} {pos_only:11.1f} {pos_only / t64:6.0f}x "
            f"{100 * fraction:7.1f}"
        )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory of this process: {peak:.0f} MiB")


if __name__ == "__main__":
    main()
