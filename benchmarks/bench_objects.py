"""Benchmark of the parametric object generators: seconds per object, against loading the same mesh.

For every family of :mod:`stages.object_families`, the median time of ``generate(family, {})``
(the family's default design, everything the object needs: mesh, functional part and meeting
point) beside, measured in the same run, the median time of reading that object's mesh back
from an STL file with trimesh (what a user would do with a mesh made elsewhere); the ratio says
what the generator costs beyond the file it replaces.

    python benchmarks/bench_objects.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import trimesh

from pipeline.cli_args import positive
from stages.object_families import FAMILIES, generate


def median_seconds(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time (s) of ``repeats`` calls of ``fn``."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=positive(int), default=7, help="timed calls per family (median)")
    args = parser.parse_args(argv)
    print(f"median of {args.repeats} calls; STL: trimesh.load of the same mesh written to disk")
    print(f"{'family':<14} {'faces':>6} {'generate ms':>12} {'STL load ms':>12} {'ratio':>7}")
    with tempfile.TemporaryDirectory() as tmp:
        for family in FAMILIES:
            obj = generate(family, {})
            path = Path(tmp) / f"{family}.stl"
            obj.mesh.export(path)
            gen = median_seconds(lambda family=family: generate(family, {}), args.repeats)
            load = median_seconds(lambda path=path: trimesh.load(path, force="mesh"), args.repeats)
            print(f"{family:<14} {len(obj.mesh.faces):>6} {1e3 * gen:>12.1f} {1e3 * load:>12.1f} {gen / load:>6.1f}x")


if __name__ == "__main__":
    main()
