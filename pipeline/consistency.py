"""``python -m pipeline.consistency``: the paper's Table I (planner consistency) and Table II (in simulation)
for every shipped object x hand.

For each shipped object and each hand, runs the pipeline up to the plan stage through the
cache (the store ``outputs/store`` unless ``store.path=`` is given) with ``plan.attempts``
attempts (default 5, as the paper; ``plan.extra_attempts=0``, so a pair's attempts are exactly
those), and counts the attempts whose result is a functional
grasp (:mod:`stages.plan`: pad on the functional part, penetration within the limit, holding
contacts in force closure). Pairs the hand cannot do (no reachable palm placement, or no
finger that can be functional) get "-" with the reason, as the paper's Barrett on object g.

Then each attempt's result (its rank-0 grasp) is simulated with the simulate stage
(:func:`stages.simulate.run`, the config's ``simulate`` settings; convex decompositions cached
beside the store). The Table I column "passes simulation" counts the functional grasps that pass
steps 2-4 of the protocol (lift, press, 4 N disturbance) of the functional grasps; "all pass" the
attempts' results that pass, functional or not. Table II (success / trials over the attempts'
results, object deviation under the 4 N disturbance mean ± std in cm and collapse force mean ± std
in N over the passing grasps) stands beside the paper's real-robot numbers (Shadow Hand Lite).

Writes ``consistency.md`` / ``consistency.csv`` and ``table_ii.md`` / ``table_ii.csv`` into ``--out``
(default ``outputs/consistency``) and prints both tables. ``--rollouts DIR`` also renders one rollout
GIF per object-hand (``DIR/rollout_<object>_<hand>.gif``, the first attempt result that passed, else
the first simulated) and ``DIR/README.md``, a table linking them; ``--readme FILE`` puts that table
between the ``<!-- rollouts -->`` and ``<!-- /rollouts -->`` markers of FILE.

    python -m pipeline.consistency                                   # both tables, the default planner
    python -m pipeline.consistency --rollouts docs/rollouts --readme README.md   # and the README's GIFs
    python -m pipeline.consistency --no-simulate                     # Table I only
    python -m pipeline.consistency plan.steps=70000 plan.chains=1    # the paper's setting
    python -m pipeline.consistency --out outputs/consistency_unseeded plan.seed_from_reach=false

Any further arguments are Hydra-style config overrides for every run.
"""

from __future__ import annotations

import argparse
import csv
import re
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.cli_args import OneLineParser, output_folder, positive
from pipeline.config import PROJECT_ROOT, available_options, compose
from pipeline.contact_report import VERDICTS, palm_facing, verdict
from pipeline.runner import run_pipeline
from stages.artifacts import Grasps, SimResults
from stages.errors import UserInputError
from stages.hand_model import HandModel
from stages.object_model import ObjectModel, load_object

HANDS = ("shadow", "barrett")
#: The paper's Table I (successes in 5 attempts, %), objects a-g, per hand; None: not feasible.
PAPER_TABLE_I: dict[str, dict[str, float | None]] = {
    "shadow": {"a": 100, "b": 40, "c": 100, "d": 60, "e": 100, "f": 80, "g": 100},
    "barrett": {"a": 100, "b": 100, "c": 80, "d": 80, "e": 60, "f": 100, "g": None},
}
PAPER_AVERAGE = {"shadow": 82.86, "barrett": 86.67}
#: Shipped objects that stand for the paper's objects: by the Table II masses their specs cite (a spray,
#: b small spray, c aerosol, d drill, e remote), and the slim thumb remote for g (the paper gives no Barrett
#: figure for it). The paper's f has no counterpart; the YCB scans are not in the paper.
PAPER_LETTER = {"spray": "a", "spray_small": "b", "aerosol": "c", "drill": "d", "remote": "e", "remote_slim": "g"}
#: README markers between which ``--readme`` puts the rollout table.
README_BEGIN, README_END = "<!-- rollouts -->", "<!-- /rollouts -->"
#: Rollout GIFs: image size (pixels), physics steps per frame (2 ms steps) and playback frames per second.
GIF_WIDTH, GIF_HEIGHT, GIF_EVERY, GIF_FPS = 320, 240, 25, 20.0
#: A rollout GIF above this size (bytes) is reported.
GIF_MAX_BYTES = 2 * 1024 * 1024


@dataclass(frozen=True)
class Row:
    """One object x hand: successes of ``attempts`` (None: not feasible, ``note`` says why).

    ``sim_passed``: functional attempt results (of ``successes``) that pass simulation steps 2-4;
    ``sim_any``: attempt results that pass, functional or not (None: not simulated, ``sim_note`` says why).
    """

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
    sim_passed: int | None = None
    sim_any: int | None = None
    sim_seconds: float | None = None
    sim_note: str = ""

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


@dataclass(frozen=True)
class BestGrasps:
    """Each planner attempt's result (its rank-0 grasp): what :func:`stages.simulate.run` reads.

    Attributes:
        T_object_palm: (A, 4, 4) palm body pose, object frame, metres.
        joints: (A, n_joints) joint values, radians, ``joint_names`` order.
        attempt: (A,) the attempt of each row. functional: (A,) bool, the planner's functional-grasp verdict.
        joint_names, finger, object_name, object_hash, hand_name: as the planner's artifact.
    """

    T_object_palm: np.ndarray
    joints: np.ndarray
    attempt: np.ndarray
    functional: np.ndarray
    joint_names: list[str]
    finger: str
    object_name: str
    object_hash: str
    hand_name: str

    @classmethod
    def of(cls, grasps: Grasps) -> BestGrasps:
        """The rank-0 rows of a grasps artifact, in attempt order."""
        first = np.flatnonzero(np.asarray(grasps.rank) == 0)
        first = first[np.argsort(np.asarray(grasps.attempt)[first], kind="stable")]
        return cls(
            T_object_palm=np.asarray(grasps.T_object_palm)[first],
            joints=np.asarray(grasps.joints)[first],
            attempt=np.asarray(grasps.attempt)[first],
            functional=np.asarray(grasps.success, dtype=bool)[first],
            joint_names=list(grasps.joint_names),
            finger=grasps.finger,
            object_name=grasps.object_name,
            object_hash=grasps.object_hash,
            hand_name=grasps.hand_name,
        )


@dataclass
class Pair:
    """One object x hand through the planner, and (after :func:`simulate_pair`) the simulation.

    ``cfg`` is the composed config of its run; ``best`` None when the pair is not feasible.
    """

    row: Row
    cfg: dict[str, Any] | None = None
    best: BestGrasps | None = None
    sim: SimResults | None = None
    #: Each attempt's result by :func:`pipeline.contact_report.verdict`, in attempt order (None: not feasible).
    verdicts: list[str] | None = None
    #: Each attempt's result's palm gap, metres: its collision spheres' smallest distance to the surface.
    palm_gaps: list[float] | None = None
    #: Each attempt's result's palm against its holding pushes (:func:`pipeline.contact_report.palm_facing`).
    palm_facings: list[str | None] | None = None
    obj: ObjectModel | None = field(default=None, repr=False)
    hand: HandModel | None = field(default=None, repr=False)


def pair_args(obj: str, hand: str, attempts: int, overrides: Sequence[str]) -> list[str]:
    """The config overrides of one pair's run to the plan stage."""
    return [f"+object={obj}", f"+hand={hand}", "stages=[plan]", f"plan.attempts={attempts}", "plan.extra_attempts=0",
            "outputs.figures=false", "outputs.recording=false", *overrides]


def plan_pair(obj: str, hand: str, attempts: int, overrides: Sequence[str]) -> Row:
    """Run the pipeline to the plan stage for one pair and count its functional attempts."""
    return plan(obj, hand, attempts, overrides).row


def plan(obj: str, hand: str, attempts: int, overrides: Sequence[str]) -> Pair:
    """Run the pipeline to the plan stage for one pair: its Table I row and its attempts' results."""
    cfg = compose(pair_args(obj, hand, attempts, overrides))
    t0 = time.perf_counter()
    try:
        result = run_pipeline(cfg, run_dir=None, show_progress=False, log=lambda line: None)
    except UserInputError as exc:
        return Pair(Row(obj, hand, attempts, None, None, None, None, None, "not feasible", str(exc)), cfg)
    grasps: Grasps = result.artifacts["plan"]
    first = grasps.rank == 0
    status = result.status()["plan"]
    seconds = grasps.seconds_per_attempt
    note = "" if status == "computed" else f"from cache (run {time.perf_counter() - t0:.1f} s)"
    row = Row(
        obj, hand, grasps.attempts, int(grasps.attempt_success.sum()), int(grasps.functional_ok[first].sum()),
        int(grasps.force_closure[first].sum()), int((grasps.epsilon[first] > 0).sum()), seconds, status, note,
    )
    report = result.contacts
    verdicts = None if report is None else [verdict(grasps, i, c, report.friction) for _, i, c in report.attempts]
    gaps = None if report is None else [report.palms[i][0] for _, i, _ in report.attempts]
    facings = None if report is None else [palm_facing(c, report.palms[i][1]) for _, i, c in report.attempts]
    return Pair(row, cfg, BestGrasps.of(grasps), verdicts=verdicts, palm_gaps=gaps, palm_facings=facings)


#: How a palm off the object faces its grasp's holding pushes (:func:`pipeline.contact_report.palm_facing`).
FACINGS = ("against", "along", "across")


def failure_lines(pairs: Sequence[Pair], attempts: int, overrides: Sequence[str], simulate: bool = True) -> list[str]:
    """``failures.md``: each attempt's result by :func:`pipeline.contact_report.verdict`, per pair and per hand."""
    lines = [
        "# Why attempts are not functional grasps", "",
        f"`{_command(attempts, overrides, simulate)}`: each attempt's result (rank 0) by the first functional-grasp "
        "check it fails (pad on the part, holding force closure, penetration). For a closure miss: whether the holding "
        "contacts (palm and other fingers, `pipeline/contact_report.py`) are one-sided (their friction cones on one "
        "side of a plane: provably no closure) and whether the palm touches; if not, how far off it is (its "
        "collision spheres' smallest distance to the surface: a near miss or a palm the grasp holds away) and how "
        "it faces the holding contacts' pushes (against: its contact would oppose them; along: it would push the "
        "same way).", "",
        "| object | hand | " + " | ".join(f"attempt {a}" for a in range(attempts)) + " |",
        "|---|---|" + "---|" * attempts,
    ]
    totals: dict[str, dict[str, int]] = {}
    facing_totals: dict[str, dict[str, int]] = {}
    for pair in pairs:
        if pair.verdicts is None:
            continue
        for v in pair.verdicts:
            totals.setdefault(pair.row.hand, dict.fromkeys(VERDICTS, 0))[v] += 1
        gaps = pair.palm_gaps or [None] * len(pair.verdicts)
        facings = pair.palm_facings or [None] * len(pair.verdicts)
        cells = [v if g is None or not v.endswith("palm off") else
                 f"{v} {1000 * g:.1f} mm" + ("" if f is None else f", facing {f}")
                 for v, g, f in zip(pair.verdicts, gaps, facings, strict=True)]
        for v, f in zip(pair.verdicts, facings, strict=True):
            if v.endswith("palm off") and f is not None:
                facing_totals.setdefault(pair.row.hand, dict.fromkeys(FACINGS, 0))[f] += 1
        lines.append(f"| {pair.row.obj} | {pair.row.hand} | " + " | ".join(cells) + " |")
    lines += ["", "| hand | " + " | ".join(VERDICTS) + " |", "|---|" + "---|" * len(VERDICTS)]
    lines += [f"| {hand} | " + " | ".join(str(n) for n in counts.values()) + " |" for hand, counts in totals.items()]
    if facing_totals:
        lines += ["", "Closure misses with the palm off, by how the palm would push against the holding contacts' "
                  "pushes (against: touching could close the grasp; along: it would push the same way, so touching "
                  "cannot make one-sided holding two-sided; across: neither):", "",
                  "| hand | " + " | ".join(FACINGS) + " |", "|---|" + "---|" * len(FACINGS)]
        lines += [f"| {hand} | " + " | ".join(str(counts[f]) for f in FACINGS) + " |"
                  for hand, counts in facing_totals.items()]
    return lines


def short_reason(note: str) -> str:
    """The first clause of a reason, without its parenthesised counts (for the Table II and rollout tables)."""
    return re.sub(r"\s*\([^()]*\)", "", note).split("; ")[0].strip()


def _models(pair: Pair) -> tuple[ObjectModel, HandModel]:
    if pair.obj is None or pair.hand is None:
        assert pair.cfg is not None
        pair.obj = load_object(pair.cfg["object"])
        pair.hand = HandModel.load(pair.cfg["hand"]["metadata"], device=pair.cfg.get("device", "cpu"))
    return pair.obj, pair.hand


def simulate_pair(pair: Pair) -> Pair:
    """Simulate the pair's attempt results with the simulate stage; fill the row's simulation columns."""
    from pipeline.stage_graph import decomposition_cache
    from stages.simulate import SimulateParams, run

    if pair.best is None or pair.cfg is None:
        pair.row = replace(pair.row, sim_note="not planned")
        return pair
    obj, hand = _models(pair)
    t0 = time.perf_counter()
    params = SimulateParams.from_config(pair.cfg["simulate"])
    sim = run(params, pair.best, obj, hand, pair.best.finger, decomposition_cache(pair.cfg))
    passed = np.asarray(sim.passed, dtype=bool)
    pair.sim = sim
    pair.row = replace(
        pair.row,
        sim_passed=int((passed & pair.best.functional).sum()),
        sim_any=int(passed.sum()),
        sim_seconds=time.perf_counter() - t0,
    )
    return pair


# ----------------------------------------------------------------------------------------------
# Table I


def _command(attempts: int, overrides: Sequence[str], simulate: bool = True) -> str:
    return " ".join(["python -m pipeline.consistency", *(["--attempts", str(attempts)] if attempts != 5 else []),
                     *([] if simulate else ["--no-simulate"]), *overrides])


def _fraction(k: int | None, n: int | None) -> str:
    return "-" if k is None or n is None else f"{k}/{n}"


def markdown(rows: Sequence[Row], attempts: int, overrides: Sequence[str], simulate: bool = True) -> list[str]:
    """The consistency table beside the paper's Table I, with per-hand averages.

    With ``simulate`` the table has the columns "passes simulation" (functional results that pass steps 2-4
    of the simulate stage, of the functional results) and "all pass" (results that pass, of the attempts).
    """
    sim_head = "| passes simulation | all pass " if simulate else ""
    sim_rule = "---|---|" if simulate else ""
    lines = [
        "# Planner consistency (the paper's Table I)",
        "",
        f"`{_command(attempts, overrides, simulate)}`: {attempts} attempts per object and hand; a success is a",
        "functional grasp (the functional pad on the part within 5 mm and 30 degrees of t, penetration at most",
        "2 mm, the palm and other fingers in force closure; the column after it counts closure with the",
        "functional finger's contacts too). Paper letters: a spray, b small spray, c aerosol, d drill,",
        "e remote, g slim thumb remote (f has no shipped counterpart). Time: plan stage wall time per",
        "attempt (attempts batched).",
    ]
    if simulate:
        lines += [
            "Passes simulation: of the functional grasps (each attempt's result), those that pass the simulate",
            "stage's lift, functional press and six 4 N disturbances (steps 2-4); all pass: of every attempt's",
            "result, functional or not.",
        ]
    lines += [
        "",
        "| object | paper | hand | successes | consistency | paper (Table I) | functional pad | force closure "
        f"| closure with the functional finger {sim_head}| s / attempt | note |",
        f"|---|---|---|---|---|---|---|---|---|{sim_rule}---|---|",
    ]
    for r in rows:
        sim = f"{_fraction(r.sim_passed, r.successes)} | {_fraction(r.sim_any, r.attempts)} | " if simulate else ""
        if r.successes is None:
            lines.append(f"| {r.obj} | {r.letter} | {r.hand} | - | - | {r.paper} | - | - | - | {sim}- | {r.note} |")
            continue
        note = "; ".join(n for n in (r.note, r.sim_note) if n)
        lines.append(
            f"| {r.obj} | {r.letter} | {r.hand} | {r.successes}/{r.attempts} | {r.consistency:.0f} % | {r.paper} | "
            f"{r.functional}/{r.attempts} | {r.force_closure}/{r.attempts} | {r.closure_all}/{r.attempts} | "
            f"{sim}{r.seconds_per_attempt:.2f} | {note} |"
        )
    sim_avg_head = "| functional grasps passing simulation " if simulate else ""
    lines += ["", f"| hand | pairs planned | average consistency | paper average {sim_avg_head}|",
              "|---|---|---|---|" + ("---|" if simulate else "")]
    for hand in HANDS:
        done = [r for r in rows if r.hand == hand and r.consistency is not None]
        avg = f"{sum(r.consistency for r in done) / len(done):.2f} %" if done else "-"
        cell = ""
        if simulate:
            sims = [r for r in done if r.sim_passed is not None]
            functional = sum(r.successes or 0 for r in sims)
            cell = f"{sum(r.sim_passed or 0 for r in sims)}/{functional} | " if sims else "- | "
        lines.append(f"| {hand} | {len(done)} | {avg} | {PAPER_AVERAGE[hand]:.2f} % | {cell}".rstrip())
    return lines


def _cell(value: object) -> object:
    return "" if value is None else value


def write_csv(rows: Sequence[Row], path: Path) -> None:
    """The consistency table as CSV (empty cells: not feasible or not simulated)."""
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["object", "paper_object", "hand", "attempts", "successes", "consistency_percent",
                    "paper_percent", "functional_pad", "force_closure", "closure_with_functional_finger",
                    "passes_simulation", "passes_simulation_all", "seconds_per_attempt", "seconds_simulating",
                    "status", "note"])
        for r in rows:
            w.writerow([r.obj, r.letter, r.hand, r.attempts, _cell(r.successes),
                        "" if r.consistency is None else f"{r.consistency:.1f}", r.paper.replace(" %", ""),
                        _cell(r.functional), _cell(r.force_closure), _cell(r.closure_all), _cell(r.sim_passed),
                        _cell(r.sim_any),
                        "" if r.seconds_per_attempt is None else f"{r.seconds_per_attempt:.3f}",
                        "" if r.sim_seconds is None else f"{r.sim_seconds:.3f}", r.status,
                        "; ".join(n for n in (r.note, r.sim_note) if n)])


# ----------------------------------------------------------------------------------------------
# Table II


def table_ii_entries(pairs: Sequence[Pair]) -> list[Any]:
    """One Table II entry per pair: its SimResults, or a :class:`stages.simulate.NotSimulated` with the reason."""
    from stages.simulate import NotSimulated

    out: list[Any] = []
    for p in pairs:
        if p.sim is not None:
            out.append(p.sim)
        else:
            hand = p.cfg["hand"]["name"] if p.cfg and p.cfg.get("hand") else p.row.hand
            out.append(NotSimulated(p.row.obj, hand, short_reason(p.row.note or p.row.sim_note or "not simulated")))
    return out


def table_ii_lines(pairs: Sequence[Pair], attempts: int, overrides: Sequence[str]) -> list[str]:
    """Table II in simulation over the pairs, beside the paper's real-robot numbers, as Markdown lines."""
    from stages.simulate import table_ii_markdown

    sims = [p.sim for p in pairs if p.sim is not None]
    disturb = f"{sims[0].disturb_force:g} N" if sims else "the"
    ramp = f"0-{sims[0].collapse_max_force:g} N" if sims else "the"
    return [
        "# Disturbance test (the paper's Table II) in simulation",
        "",
        f"`{_command(attempts, overrides)}`: each attempt's result ({attempts} per object and hand) simulated by",
        "the simulate stage (MuJoCo). Success: the grasp passes the lift, the functional press and the",
        f"{disturb} disturbance along +-x, +-y, +-z (steps 2-4); trials: the attempts' results. Object",
        f"deviation (cm, in-hand, under the {disturb} disturbance, all six directions) and collapse force (N, the",
        f"{ramp} ramp along the weakest direction) are mean ± std over the passing grasps. Paper: real robot,",
        "Shadow Hand Lite, 30 trials of one grasp per object (no Barrett numbers).",
        "",
        *table_ii_markdown(table_ii_entries(pairs), PAPER_LETTER).rstrip("\n").splitlines(),
    ]


# ----------------------------------------------------------------------------------------------
# Rollout GIFs


@dataclass(frozen=True)
class RolloutRow:
    """One pair's rollout GIF (``path`` None: none, ``note`` says why)."""

    obj: str
    hand: str
    grasp: int | None
    path: Path | None
    outcome: str
    note: str


def write_rollout_gif(
    pair: Pair, folder: Path, width: int = GIF_WIDTH, height: int = GIF_HEIGHT, every: int = GIF_EVERY,
    fps: float = GIF_FPS,
) -> RolloutRow:
    """Render the pair's shown attempt result (first that passed, else first simulated) as a GIF in ``folder``.

    Args:
        pair: a simulated pair (:func:`simulate_pair`). folder: where ``rollout_<object>_<hand>.gif`` goes.
        width, height: pixels. every: physics steps per frame. fps: playback frames per second.
    """
    from pipeline.rollout_views import capture_rollout, grasp_to_show, outcome_text, render_rollout_gif
    from pipeline.stage_graph import decomposition_cache
    from stages.simulate import GraspInput, SimulateParams

    if pair.sim is None or pair.best is None or pair.cfg is None:
        return RolloutRow(pair.row.obj, pair.row.hand, None, None, "", short_reason(pair.row.note or "not simulated"))
    i = grasp_to_show(pair.sim)
    if i is None:
        return RolloutRow(pair.row.obj, pair.row.hand, None, None, "",
                          "every attempt result was rejected before simulating (initial penetration)")
    obj, hand = _models(pair)
    frames = capture_rollout(
        SimulateParams.from_config(pair.cfg["simulate"]),
        GraspInput(pair.best.T_object_palm[i], pair.best.joints[i]),
        obj, hand, pair.best.finger, decomposition_cache(pair.cfg), every=every,
    )
    try:
        path = render_rollout_gif(folder / f"rollout_{obj.name}_{hand.name}.gif", frames, width, height, fps)
    except RuntimeError as exc:  # no EGL: the tables are written already
        return RolloutRow(pair.row.obj, pair.row.hand, int(pair.best.attempt[i]), None, outcome_text(frames.outcome),
                          f"GIF not rendered: {exc}")
    size = path.stat().st_size
    note = f"{size / 1e6:.2f} MB" + (" (over the 2 MB budget)" if size > GIF_MAX_BYTES else "")
    return RolloutRow(pair.row.obj, pair.row.hand, int(pair.best.attempt[i]), path,
                      outcome_text(frames.outcome), note)


def rollout_table(rows: Sequence[RolloutRow], relative_to: Path) -> str:
    """A Markdown table linking each pair's GIF (paths relative to ``relative_to``, a folder)."""
    import os

    lines = ["| object | hand | shown attempt | rollout | outcome |", "|---|---|---|---|---|"]
    for r in rows:
        if r.path is None:
            lines.append(f"| {r.obj} | {r.hand} | - | - | {r.note} |")
            continue
        link = Path(os.path.relpath(r.path.resolve(), relative_to.resolve())).as_posix()
        lines.append(f"| {r.obj} | {r.hand} | {r.grasp} | [{r.path.name}]({link}) | {r.outcome} |")
    return "\n".join(lines) + "\n"


def put_between_markers(text: str, block: str) -> str:
    """``text`` with what lies between :data:`README_BEGIN` and :data:`README_END` replaced by ``block``.

    Raises:
        UserInputError: the markers are missing or out of order.
    """
    begin, end = text.find(README_BEGIN), text.find(README_END)
    if begin < 0 or end < begin:
        raise UserInputError(f"no {README_BEGIN} ... {README_END} markers: add them where the rollout table goes")
    return text[: begin + len(README_BEGIN)] + "\n" + block + text[end:]


# ----------------------------------------------------------------------------------------------
# CLI


def _size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+)x(\d+)", text)
    if not m or min(int(m.group(1)), int(m.group(2))) < 16:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT, each at least 16 pixels, e.g. 320x240")
    return int(m.group(1)), int(m.group(2))


def chosen_objects(parser: argparse.ArgumentParser, objects: Sequence[str] | None, hands: Sequence[str]) -> list[str]:
    """The objects asked for (None: every shipped object); an unknown object or hand is a one-line parser error."""
    chosen = list(objects) if objects else [o for o in available_options("object") if o != "custom"]
    for group, values in (("object", chosen), ("hand", hands)):
        for v in values:
            if "=" in v:  # --objects/--hands take every following word: an override caught among them
                parser.error(f"{v!r} given as {group}: config overrides go before --objects and --hands, "
                             "or after --")
            if v not in available_options(group):
                parser.error(f"unknown {group} {v!r}: expected one of {available_options(group)}")
    return chosen


def check_overrides_once(objects: Sequence[str], hands: Sequence[str], attempts: int, overrides: Sequence[str],
                         stages: Sequence[str] = ("sample", "reach", "cluster", "plan", "simulate")) -> None:
    """Compose every pair's config, validate the ``stages``' settings and load each object and hand once, so
    that a bad override (or one that fits no object asked for) stops the run with one line before any work,
    not once per pair as "not feasible".

    Raises:
        UserInputError: a bad override or setting, or an override that picks the object or hand.
    """
    from pipeline.__main__ import check_overrides
    from pipeline.stage_graph import STAGES

    for override in overrides:
        group = override.lstrip("+~").split("=", 1)[0]
        if group in ("object", "hand"):
            raise UserInputError(f"{override!r} given as a config override: choose the {group}s with --{group}s")
    loaded_objects: set[str] = set()
    loaded_hands: set[str] = set()
    for obj in objects:
        for hand in hands:
            args = pair_args(obj, hand, attempts, overrides)
            try:
                check_overrides(args)
            except UserInputError as exc:  # an override that fits some objects: say which it does not fit
                raise UserInputError(f"{exc} (object {obj!r}, hand {hand!r})") from None
            cfg = compose(args)
            for stage in stages:
                STAGES[stage].validate(cfg)
            if obj not in loaded_objects:
                load_object(cfg["object"])
                loaded_objects.add(obj)
            if hand not in loaded_hands:
                HandModel.load(cfg["hand"]["metadata"])
                loaded_hands.add(hand)


def main(argv: Sequence[str] | None = None) -> int:
    parser = OneLineParser(prog="python -m pipeline.consistency", description=__doc__.splitlines()[0])
    parser.add_argument("--attempts", type=positive(int), default=5, help="planner attempts per object and hand")
    parser.add_argument("--objects", nargs="+", default=None, help="objects (default: every shipped object)")
    parser.add_argument("--hands", nargs="+", default=list(HANDS), help="hands (default: shadow barrett)")
    parser.add_argument("--out", type=Path, default=PROJECT_ROOT / "outputs" / "consistency", help="output folder")
    parser.add_argument("--no-simulate", action="store_true", help="Table I only: no simulation, no Table II")
    parser.add_argument("--rollouts", type=Path, default=None, help="write one rollout GIF per pair here")
    parser.add_argument("--readme", type=Path, default=None,
                        help=f"put the rollout table between {README_BEGIN} and {README_END} in this file")
    parser.add_argument("--gif-size", type=_size, default=(GIF_WIDTH, GIF_HEIGHT), help="GIF WIDTHxHEIGHT")
    parser.add_argument("--gif-every", type=positive(int), default=GIF_EVERY, help="physics steps per GIF frame")
    parser.add_argument("--gif-fps", type=positive(float), default=GIF_FPS, help="GIF playback frames per second")
    parser.add_argument("overrides", nargs="*", help="config overrides for every run (key=value)")
    args = parser.parse_args(argv)
    simulate = not args.no_simulate
    if args.no_simulate and args.rollouts is not None:
        parser.error("--rollouts needs the simulation: drop --no-simulate")
    if args.readme is not None and args.rollouts is None:
        parser.error("--readme needs --rollouts DIR")
    objects = chosen_objects(parser, args.objects, args.hands)
    try:
        if args.readme is not None:
            put_between_markers(args.readme.read_text(), "")
        check_overrides_once(objects, args.hands, args.attempts, args.overrides)
    except (UserInputError, OSError) as exc:
        parser.error(str(exc).splitlines()[0])
    output_folder(parser, args.out, "--out")
    if args.rollouts is not None:
        output_folder(parser, args.rollouts, "--rollouts")

    pairs: list[Pair] = []
    for obj in objects:
        for hand in args.hands:
            pair = plan(obj, hand, args.attempts, args.overrides)
            if simulate:
                simulate_pair(pair)
            pairs.append(pair)
            row = pair.row
            got = _fraction(row.successes, row.attempts if row.successes is not None else None)
            timing = "" if row.seconds_per_attempt is None else f"  {row.seconds_per_attempt:.2f} s/attempt"
            sim = "" if row.sim_passed is None else (
                f"  sim {row.sim_passed}/{row.successes} functional, {row.sim_any}/{row.attempts} all"
                f" ({row.sim_seconds:.1f} s)")
            print(f"{obj:12s} {hand:8s} {got:>5s}{timing}{sim}  {row.note[:140]}", flush=True)
    rows = [p.row for p in pairs]
    text = "\n".join(markdown(rows, args.attempts, args.overrides, simulate)) + "\n"
    (args.out / "consistency.md").write_text(text)
    write_csv(rows, args.out / "consistency.csv")
    print(text)
    failures = failure_lines(pairs, args.attempts, args.overrides, simulate)
    (args.out / "failures.md").write_text("\n".join(failures) + "\n")
    written = [args.out / "consistency.md", args.out / "consistency.csv", args.out / "failures.md"]
    if simulate:
        from stages.simulate import table_ii_csv

        table = "\n".join(table_ii_lines(pairs, args.attempts, args.overrides)) + "\n"
        (args.out / "table_ii.md").write_text(table)
        (args.out / "table_ii.csv").write_text(table_ii_csv(table_ii_entries(pairs), PAPER_LETTER))
        print(table)
        written += [args.out / "table_ii.md", args.out / "table_ii.csv"]
    if args.rollouts is not None:
        width, height = args.gif_size
        gifs = []
        for pair in pairs:
            gif = write_rollout_gif(pair, args.rollouts, width, height, args.gif_every, args.gif_fps)
            gifs.append(gif)
            print(f"rollout {pair.row.obj:12s} {pair.row.hand:8s} {gif.path or '-'}  {gif.note}", flush=True)
        index = args.rollouts / "README.md"
        index.write_text(f"# Simulated rollouts\n\n`{_command(args.attempts, args.overrides)} --rollouts "
                         f"{args.rollouts}`: each object-hand's shown attempt result (the first that passed "
                         "simulation, else the first simulated).\n\n" + rollout_table(gifs, args.rollouts))
        written.append(index)
        if args.readme is not None:
            block = rollout_table(gifs, args.readme.parent)
            args.readme.write_text(put_between_markers(args.readme.read_text(), block))
            written.append(args.readme)
        print(rollout_table(gifs, args.rollouts))
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


if __name__ == "__main__":
    sys.exit(main())
