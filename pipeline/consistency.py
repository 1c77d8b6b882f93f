"""``python -m pipeline.consistency``: the paper's Table I (planner consistency) for every shipped object x hand.

For each shipped object and each hand, runs the pipeline up to the plan stage through the
cache (the store ``outputs/store`` unless ``store.path=`` is given) with ``plan.attempts``
attempts (default 5, as the paper), and counts the attempts whose result is a functional
grasp (:mod:`stages.plan`: pad on the functional part, penetration within the limit, holding
contacts in force closure). Pairs the hand cannot do (no reachable palm placement, or no
finger that can be functional) get "-" with the reason, as the paper's Barrett on object g.

Writes ``consistency.md`` and ``consistency.csv`` (into ``--out``, default
``outputs/consistency``) beside the paper's Table I, with the planner's time per attempt
(the plan stage's wall time divided by its attempts; attempts of one run are batched).

    python -m pipeline.consistency                                   # the default planner
    python -m pipeline.consistency plan.steps=70000 plan.chains=1    # the paper's setting
    python -m pipeline.consistency --out outputs/consistency_unseeded plan.seed_from_reach=false

Any further arguments are Hydra-style config overrides for every run.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from pipeline.config import PROJECT_ROOT, available_options, compose
from pipeline.runner import run_pipeline
from stages.artifacts import Grasps
from stages.errors import UserInputError

HANDS = ("shadow", "barrett")
#: The paper's Table I (successes in 5 attempts, %), objects a-g, per hand; None: not feasible.
PAPER_TABLE_I: dict[str, dict[str, float | None]] = {
    "shadow": {"a": 100, "b": 40, "c": 100, "d": 60, "e": 100, "f": 80, "g": 100},
    "barrett": {"a": 100, "b": 100, "c": 80, "d": 80, "e": 60, "f": 100, "g": None},
}
PAPER_AVERAGE = {"shadow": 82.86, "barrett": 86.67}
#: Shipped objects that stand for the paper's objects: by the Table II masses their specs cite (a spray,
#: b small spray, c aerosol, d drill, e remote), and the slim thumb remote for g (the remote the Barrett
#: cannot do). The paper's f has no counterpart; the YCB scans are not in the paper.
PAPER_LETTER = {"spray": "a", "spray_small": "b", "aerosol": "c", "drill": "d", "remote": "e", "remote_slim": "g"}


@dataclass(frozen=True)
class Row:
    """One object x hand: successes of ``attempts`` (None: not feasible, ``note`` says why)."""

    obj: str
    hand: str
    attempts: int
    successes: int | None
    functional: int | None
    force_closure: int | None
    closure_all: int | None
    seconds_per_attempt: float | None
    status: str
    note: str

    @property
    def letter(self) -> str:
        return PAPER_LETTER.get(self.obj, "-")

    @property
    def paper(self) -> str:
        if self.letter == "-":
            return "-"
        value = PAPER_TABLE_I[self.hand][self.letter]
        return "-" if value is None else f"{value:.0f} %"

    @property
    def consistency(self) -> float | None:
        return None if self.successes is None else 100.0 * self.successes / self.attempts


def plan_pair(obj: str, hand: str, attempts: int, overrides: Sequence[str]) -> Row:
    """Run the pipeline to the plan stage for one pair and count its functional attempts."""
    args = [f"+object={obj}", f"+hand={hand}", "stages=[plan]", f"plan.attempts={attempts}",
            "outputs.figures=false", "outputs.recording=false", *overrides]
    t0 = time.perf_counter()
    try:
        result = run_pipeline(compose(args), run_dir=None, show_progress=False, log=lambda line: None)
    except UserInputError as exc:
        return Row(obj, hand, attempts, None, None, None, None, None, "not feasible", str(exc))
    grasps: Grasps = result.artifacts["plan"]
    first = grasps.rank == 0
    status = result.status()["plan"]
    seconds = grasps.seconds_per_attempt
    note = "" if status == "computed" else f"from cache (run {time.perf_counter() - t0:.1f} s)"
    return Row(
        obj, hand, grasps.attempts, int(grasps.attempt_success.sum()), int(grasps.functional_ok[first].sum()),
        int(grasps.force_closure[first].sum()), int((grasps.epsilon[first] > 0).sum()), seconds, status, note,
    )


def markdown(rows: Sequence[Row], attempts: int, overrides: Sequence[str]) -> list[str]:
    """The consistency table beside the paper's Table I, with per-hand averages."""
    command = " ".join(["python -m pipeline.consistency", *(["--attempts", str(attempts)] if attempts != 5 else []),
                        *overrides])
    lines = [
        "# Planner consistency (the paper's Table I)",
        "",
        f"`{command}`: {attempts} attempts per object and hand; a success is a functional grasp (the",
        "functional pad on the part within 5 mm and 30 degrees of t, penetration at most 2 mm, the palm",
        "and other fingers in force closure; the column after it counts closure with the functional finger's\n"
        "contacts too). Paper letters: a spray, b small spray, c aerosol, d drill,",
        "e remote, g slim thumb remote (f has no shipped counterpart). Time: plan stage wall time per",
        "attempt (attempts batched).",
        "",
        "| object | paper | hand | successes | consistency | paper (Table I) | functional pad | force closure "
        "| closure with the functional finger | s / attempt | note |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r.successes is None:
            lines.append(f"| {r.obj} | {r.letter} | {r.hand} | - | - | {r.paper} | - | - | - | - | {r.note} |")
            continue
        lines.append(
            f"| {r.obj} | {r.letter} | {r.hand} | {r.successes}/{r.attempts} | {r.consistency:.0f} % | {r.paper} | "
            f"{r.functional}/{r.attempts} | {r.force_closure}/{r.attempts} | {r.closure_all}/{r.attempts} | "
            f"{r.seconds_per_attempt:.2f} | {r.note} |"
        )
    lines += ["", "| hand | pairs planned | average consistency | paper average |", "|---|---|---|---|"]
    for hand in HANDS:
        done = [r for r in rows if r.hand == hand and r.consistency is not None]
        avg = f"{sum(r.consistency for r in done) / len(done):.2f} %" if done else "-"
        lines.append(f"| {hand} | {len(done)} | {avg} | {PAPER_AVERAGE[hand]:.2f} % |")
    return lines


def write_csv(rows: Sequence[Row], path: Path) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["object", "paper_object", "hand", "attempts", "successes", "consistency_percent",
                    "paper_percent", "functional_pad", "force_closure", "closure_with_functional_finger",
                    "seconds_per_attempt", "status", "note"])
        for r in rows:
            w.writerow([r.obj, r.letter, r.hand, r.attempts, "" if r.successes is None else r.successes,
                        "" if r.consistency is None else f"{r.consistency:.1f}", r.paper.replace(" %", ""),
                        "" if r.functional is None else r.functional,
                        "" if r.force_closure is None else r.force_closure,
                        "" if r.closure_all is None else r.closure_all,
                        "" if r.seconds_per_attempt is None else f"{r.seconds_per_attempt:.3f}", r.status, r.note])


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipeline.consistency", description=__doc__.splitlines()[0])
    parser.add_argument("--attempts", type=int, default=5, help="planner attempts per object and hand (paper: 5)")
    parser.add_argument("--objects", nargs="+", default=None, help="objects (default: every shipped object)")
    parser.add_argument("--hands", nargs="+", default=list(HANDS), help="hands (default: shadow barrett)")
    parser.add_argument("--out", type=Path, default=PROJECT_ROOT / "outputs" / "consistency", help="output folder")
    parser.add_argument("overrides", nargs="*", help="config overrides for every run (key=value)")
    args = parser.parse_args(argv)
    objects = args.objects or [o for o in available_options("object") if o != "custom"]
    for group, values in (("object", objects), ("hand", args.hands)):
        for v in values:
            if v not in available_options(group):
                print(f"error: unknown {group} {v!r}: expected one of {available_options(group)}", file=sys.stderr)
                return 2
    if args.attempts < 1:
        print(f"error: --attempts {args.attempts}: expected at least 1", file=sys.stderr)
        return 2
    rows = []
    for obj in objects:
        for hand in args.hands:
            row = plan_pair(obj, hand, args.attempts, args.overrides)
            rows.append(row)
            got = "-" if row.successes is None else f"{row.successes}/{row.attempts}"
            timing = "" if row.seconds_per_attempt is None else f"  {row.seconds_per_attempt:.2f} s/attempt"
            print(f"{obj:12s} {hand:8s} {got:>5s}{timing}  {row.note[:140]}", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    text = "\n".join(markdown(rows, args.attempts, args.overrides)) + "\n"
    (args.out / "consistency.md").write_text(text)
    write_csv(rows, args.out / "consistency.csv")
    print(text)
    print(f"wrote {args.out / 'consistency.md'} and {args.out / 'consistency.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
