"""Benchmark of the simulate stage: grasps checked per second, full protocol, one process and a pool.

Workload: Barrett power grasps of a 6 cm x 14 cm bar (0.3 kg), the palm facing down at the lowest
height where the palm clears the bar and every finger closed to its first contact (from the hand's
collision spheres), turned about the bar's axis in equal steps so that gravity pulls the bar out of
the hand at every angle around it. Every grasp that keeps the bar through the lift runs all five
steps (the protocol's most expensive path); the table says how many did. Times are of whole
``stages.simulate.run`` calls (scene build, grasp preparation and simulation; the convex
decomposition comes from its cache after a warm-up call), medians over repeats; the pool's
include starting its spawned workers.

    python benchmarks/bench_simulate.py [--grasps 48] [--repeats 3] [--workers 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import statistics
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np
import torch
import trimesh

from pipeline.cli_args import positive
from stages.hand_model import HandModel
from stages.object_model import ObjectModel, load_object
from stages.simulate import GraspInput, SimulateParams, run

HANDS = Path(__file__).resolve().parents[1] / "data" / "hands"
RADIUS, LENGTH, MASS = 0.03, 0.14, 0.3


def bar_object(folder: Path, part_point: np.ndarray) -> ObjectModel:
    """The bar along x, its functional part a 2.4 cm band all round at ``part_point``, pressed inward there."""
    mesh = trimesh.creation.cylinder(RADIUS, LENGTH, sections=48)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    path = folder / "bar.stl"
    mesh.subdivide_to_size(0.01).export(path)
    inward = -np.array([0.0, part_point[1], part_point[2]]) / RADIUS
    return load_object({
        "name": "bar", "mesh": {"source": "file", "path": str(path)},
        "functional_part": {"box": {"center": [part_point[0], 0, 0], "half_extents": [0.012, 0.04, 0.04]}},
        "function_direction": inward.tolist(), "functional_point": part_point.tolist(),
        "functional_finger": "index", "mass": MASS, "friction": 0.8,
    })


def power_grasp(hand: HandModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T_object_palm (4, 4), joints (n_joints,), f1's first contact on the bar (3,)) of the top-down grasp."""
    flex = [hand.dof_names.index(n) for n in ("f1", "f2", "f3")]

    def spheres(a: np.ndarray, T: np.ndarray) -> np.ndarray:
        return hand.spheres(hand.joints_from_dofs(torch.as_tensor(a)), torch.as_tensor(T)).numpy()

    def gap(c: np.ndarray) -> np.ndarray:
        g = np.hypot(c[..., 1], c[..., 2]) - RADIUS - hand.sphere_radius.numpy()
        return np.where(np.abs(c[..., 0]) <= LENGTH / 2, g, np.inf)

    a0 = np.zeros(hand.n_dof)
    bent = a0.copy()
    bent[flex] = 0.5
    fixed = np.abs(spheres(bent, np.eye(4)) - spheres(a0, np.eye(4))).sum(-1) < 1e-12
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    lo, hi = 0.0, 0.2
    for _ in range(40):
        T[2, 3] = 0.5 * (lo + hi)
        lo, hi = (T[2, 3], hi) if gap(spheres(a0, T))[fixed].min() < 0.001 else (lo, T[2, 3])
    T[2, 3] = hi
    a, contact = a0.copy(), np.zeros(3)
    grid = np.linspace(0.0, float(hand.a_upper[flex[0]]), 1000)
    for d in flex:
        A = np.tile(a0, (len(grid), 1))
        A[:, d] = grid
        S = spheres(A, T)
        moved = np.abs(S[-1] - S[0]).sum(-1) > 1e-9
        g = gap(S)[:, moved]
        k = int(np.argmax(g.min(1) <= 0.0))
        a[d] = grid[k]
        if d == flex[0]:
            c = S[k, np.nonzero(moved)[0][np.argmin(g[k])]]
            contact = np.array([c[0], *(RADIUS * c[1:] / np.linalg.norm(c[1:]))])
    return T, hand.joints_from_dofs(torch.as_tensor(a)).numpy(), contact


def turned(T: np.ndarray, angle: float) -> np.ndarray:
    """``T`` turned by ``angle`` about the bar's axis (x)."""
    R = np.eye(4)
    c, s = np.cos(angle), np.sin(angle)
    R[1:3, 1:3] = [[c, -s], [s, c]]
    return R @ T


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grasps", type=positive(int), default=48)
    parser.add_argument("--repeats", type=positive(int), default=3)
    parser.add_argument("--workers", type=positive(int), default=2)
    args = parser.parse_args()
    print("$ python " + shlex.join(sys.argv), flush=True)  # the command, for pipeline.results
    hand = HandModel.load(HANDS / "barrett" / "grasp.yaml")
    T, q, contact = power_grasp(hand)
    params = SimulateParams()
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp)
        obj = bar_object(cache, contact)
        grasps = [GraspInput(turned(T, a), q) for a in np.linspace(0, 2 * np.pi, args.grasps, endpoint=False)]
        res = run(params, grasps[:1], obj, hand, None, cache)  # warm-up: decomposition into the cache
        steps = (
            params.approach_time + params.close_time + params.settle_time + params.lift_time + params.press_time
            + params.settle_time / 2 + 6 * params.disturb_time + params.collapse_time
        ) / params.timestep
        print(f"mujoco {mujoco.__version__}; timestep {params.timestep * 1000:g} ms; full protocol at most "
              f"{steps:.0f} steps ({steps * params.timestep:.2f} s simulated) per grasp")
        rows = []
        for workers in (1, args.workers):
            p = dataclasses.replace(params, workers=workers)
            times = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                res = run(p, grasps, obj, hand, None, cache)
                times.append(time.perf_counter() - t0)
            rows.append((workers, statistics.median(times), res))
        print(f"{'workers':>7} {'grasps':>6} {'median s':>9} {'grasps/s':>9} {'lift ok':>8} {'passed':>7}")
        for workers, t, r in rows:
            print(f"{workers:>7} {len(grasps):>6} {t:>9.2f} {len(grasps) / t:>9.1f} {int(r.lift_ok.sum()):>8} "
                  f"{int(r.passed.sum()):>7}")


if __name__ == "__main__":
    main()
