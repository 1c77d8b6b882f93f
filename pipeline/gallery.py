"""``python -m pipeline.gallery``: the heatmap and the best functional grasp of every shipped object
with both hands, like the paper's Fig. 5.

For each shipped object x hand, runs sample, reach and cluster, then plan, through the cache
(store ``outputs/store`` unless overridden) and renders into ``docs/figures/``:

* ``heatmap_<object>_<hand>.png``: :func:`pipeline.figures.render_heatmap` (Fig. 5, left column);
* ``grasp_<object>_<hand>.png``: :func:`pipeline.figures.render_grasp` of the plan's shown grasp
  (the lowest-energy functional grasp, else the lowest-energy grasp; Fig. 5, right column).

It then writes ``docs/figures/README.md`` (a table per object x hand: what reach and plan gave,
linking both figures) and replaces the block between ``<!-- gallery -->`` and ``<!-- /gallery -->``
in the project README with a table of thumbnails (one row per object, one column per hand). A pair
that fails with a user-facing error (e.g. a hand that reaches the functional point from no palm
placement, or a functional finger the hand does not have) gets a cell saying so, and its old
figures are removed so nothing stale is linked.

Usage::

    python -m pipeline.gallery [--objects drill,remote] [--hands shadow] [--out DIR] [--readme FILE | --no-readme]
                               [hydra overrides, e.g. plan.attempts=5 store.path=outputs/store]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.cli_args import output_folder
from pipeline.config import PROJECT_ROOT, available_options, compose
from pipeline.runner import RunResult, run_pipeline
from stages.artifacts import Grasps, Heatmap, ReachMap, format_epsilon
from stages.errors import UserInputError
from stages.hand_model import HandModel
from stages.object_model import load_object

OUT = PROJECT_ROOT / "docs" / "figures"
README = PROJECT_ROOT / "README.md"
HANDS = ("shadow", "barrett")
#: Column titles of the hands in the README table.
HAND_LABELS = {"shadow": "Shadow Hand Lite", "barrett": "Barrett BH-280"}
BEGIN, END = "<!-- gallery -->", "<!-- /gallery -->"
#: Figure sizes, pixels.
HEATMAP_SIZE = (900, 450)
GRASP_SIZE = (1200, 500)
#: Thumbnail width in the README table, pixels.
THUMB_WIDTH = 380


@dataclass
class PairResult:
    """What the gallery got for one object x hand.

    Attributes:
        object, hand: config names (``+object=``, ``+hand=``).
        heatmap, grasp: figure file names in the output folder, or None when not rendered.
        heatmap_text: reach and cluster in a line, or why there is no heatmap.
        grasp_text: the shown grasp in a line, or why there is none.
        functional: the shown grasp is a functional grasp.
        seconds: wall time of the pair (stages and rendering).
    """

    object: str
    hand: str
    heatmap: str | None
    grasp: str | None
    heatmap_text: str
    grasp_text: str
    functional: bool = False
    seconds: float = 0.0


def heatmap_text(reach: ReachMap, heatmap: Heatmap) -> str:
    """One line on the reach and cluster results."""
    return (
        f"{100 * reach.reachable_fraction:.1f} % reachable ({int(np.sum(reach.reachable))}/"
        f"{len(reach.reachable)}), selected region {int(np.sum(heatmap.region))} points"
    )


def grasp_text(grasps: Grasps) -> str:
    """One line on the shown grasp (:meth:`Grasps.best_index`): verdict, energy, functional contact, epsilon."""
    i = grasps.best_index()
    n_ok = int(np.sum(grasps.attempt_success))
    metrics = (
        f"E {grasps.energy[i]:.2f}, pad {1000 * grasps.functional_distance[i]:.1f} mm / "
        f"{np.degrees(grasps.functional_angle[i]):.0f} deg from the part, epsilon {format_epsilon(grasps.epsilon[i])} "
        f"(holding {format_epsilon(grasps.epsilon_holding[i])})"
    )
    if bool(grasps.success[i]):
        return f"functional grasp in {n_ok}/{grasps.attempts} attempt(s): {metrics}"
    why = grasps.failure_reasons(i)
    return f"no functional grasp in {grasps.attempts} attempt(s) ({'; '.join(why)}); closest: {metrics}"


def _remove(out: Path, name: str) -> None:
    (out / name).unlink(missing_ok=True)


def gallery_pair(obj_name: str, hand_name: str, out: Path, extra: Sequence[str]) -> PairResult:
    """Run and render one object x hand into ``out``; user-facing errors become the result's text.

    Stage results are committed before rendering, so a rendering failure is reported in the
    text (``figure not rendered: ...``) and loses no result.
    """
    t0 = time.perf_counter()
    heat_name, grasp_name = f"heatmap_{obj_name}_{hand_name}.png", f"grasp_{obj_name}_{hand_name}.png"
    base = [f"+object={obj_name}", f"+hand={hand_name}", *extra]

    def run(stages: str) -> RunResult:
        return run_pipeline(compose([*base, f"stages=[{stages}]"]), run_dir=None, show_progress=False,
                            log=lambda line: None)

    try:
        first = run("sample,reach,cluster")
    except UserInputError as exc:
        for name in (heat_name, grasp_name):
            _remove(out, name)
        text = f"no heatmap: {exc}"
        return PairResult(obj_name, hand_name, None, None, text, "no grasp: no heatmap",
                          seconds=time.perf_counter() - t0)
    cfg = compose(base)
    obj = load_object(cfg["object"])
    hand = HandModel.load(cfg["hand"]["metadata"])
    reach, heatmap = first.artifacts["reach"], first.artifacts["cluster"]
    h_text = heatmap_text(reach, heatmap)
    heat_file: str | None = heat_name
    try:
        from pipeline.figures import render_heatmap

        render_heatmap(obj, heatmap, out / heat_name, samples=first.artifacts["sample"], reach=reach, hand=hand,
                       width=HEATMAP_SIZE[0], height=HEATMAP_SIZE[1])
    except Exception as exc:  # rendering needs EGL; the stage results are already stored
        _remove(out, heat_name)
        heat_file = None
        h_text += f"; figure not rendered: {type(exc).__name__}: {exc}"

    try:
        planned = run("plan")
    except UserInputError as exc:
        _remove(out, grasp_name)
        return PairResult(obj_name, hand_name, heat_file, None, h_text, f"no grasp: {exc}",
                          seconds=time.perf_counter() - t0)
    grasps = planned.artifacts["plan"]
    g_text = grasp_text(grasps)
    grasp_file: str | None = grasp_name
    try:
        from pipeline.figures import render_grasp

        render_grasp(obj, hand, grasps, out / grasp_name, heatmap=heatmap, samples=first.artifacts["sample"],
                     contacts=None if planned.contacts is None else planned.contacts.contacts,
                     width=GRASP_SIZE[0], height=GRASP_SIZE[1])
    except Exception as exc:  # rendering needs EGL; the stage results are already stored
        _remove(out, grasp_name)
        grasp_file = None
        g_text += f"; figure not rendered: {type(exc).__name__}: {exc}"
    return PairResult(obj_name, hand_name, heat_file, grasp_file, h_text, g_text,
                      functional=bool(grasps.success[grasps.best_index()]), seconds=time.perf_counter() - t0)


def _cell(text: str) -> str:
    """Text safe inside a Markdown table cell."""
    return text.replace("|", "\\|").replace("\n", " ")


def _link(name: str | None, prefix: str) -> str:
    return "-" if name is None else f"![{name}]({prefix}{name})"


def figures_table(results: Sequence[PairResult], prefix: str = "") -> list[str]:
    """The detailed table (one row per object x hand) of ``docs/figures/README.md``."""
    rows = [
        "| object | hand | heatmap (reach, cluster) | best grasp (plan) | heatmap figure | grasp figure |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        rows.append(
            f"| {r.object} | {r.hand} | {_cell(r.heatmap_text)} | {_cell(r.grasp_text)} | "
            f"{_link(r.heatmap, prefix)} | {_link(r.grasp, prefix)} |"
        )
    return rows


def readme_table(results: Sequence[PairResult], prefix: str = "docs/figures/") -> list[str]:
    """The README's gallery: one row per object, per hand the heatmap and grasp thumbnails with a verdict."""
    hands = list(dict.fromkeys(r.hand for r in results))
    objects = list(dict.fromkeys(r.object for r in results))
    by_pair = {(r.object, r.hand): r for r in results}
    rows = [
        "| object | " + " | ".join(HAND_LABELS.get(h, h) for h in hands) + " |",
        "|---|" + "---|" * len(hands),
    ]
    for o in objects:
        cells = []
        for h in hands:
            r = by_pair.get((o, h))
            if r is None:
                cells.append("-")
                continue
            parts = [
                f'<img src="{prefix}{name}" width="{THUMB_WIDTH}" alt="{name}">'
                for name in (r.heatmap, r.grasp) if name is not None
            ]
            if r.heatmap is None:
                parts.append(_cell(r.heatmap_text))
            elif r.grasp is None:
                parts.append(_cell(r.grasp_text))
            else:
                parts.append(_cell(r.grasp_text))
            cells.append("<br>".join(parts))
        rows.append(f"| {o} | " + " | ".join(cells) + " |")
    return rows


def replace_block(text: str, block: Sequence[str]) -> str:
    """``text`` with the lines between :data:`BEGIN` and :data:`END` replaced by ``block``.

    Raises:
        ValueError: the markers are missing or out of order.
    """
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        raise ValueError(f"the README has no {BEGIN} ... {END} block to fill")
    return text[: start + len(BEGIN)] + "\n" + "\n".join(block) + "\n" + text[end:]


def _write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (a temporary file renamed over it)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def main(argv: Sequence[str] | None = None, log: Callable[[str], None] = print) -> list[PairResult]:
    """Render the gallery; ``argv`` as on the command line (see the module docstring)."""
    parser = argparse.ArgumentParser(prog="python -m pipeline.gallery", description=__doc__.split("\n\n")[0])
    parser.add_argument("--objects", help="comma-separated objects (default: every shipped object)")
    parser.add_argument("--hands", default=",".join(HANDS), help="comma-separated hands (default: shadow,barrett)")
    parser.add_argument("--out", type=Path, default=OUT, help="figure folder (default: docs/figures)")
    parser.add_argument("--readme", type=Path, default=README, help="README whose gallery block is replaced")
    parser.add_argument("--no-readme", action="store_true", help="leave the README alone")
    args, extra = parser.parse_known_args(list(sys.argv[1:] if argv is None else argv))
    unknown = [a for a in extra if a.startswith("--")]
    if unknown:
        parser.error(f"unrecognised arguments: {' '.join(unknown)}")
    known = [o for o in available_options("object") if o != "custom"]
    objects = known if args.objects is None else [o.strip() for o in args.objects.split(",") if o.strip()]
    hands = [h.strip() for h in args.hands.split(",") if h.strip()]
    for name, group, options in (("object", "object", known), ("hand", "hand", available_options("hand"))):
        for value in objects if group == "object" else hands:
            if value not in options:
                parser.error(f"unknown {name} {value!r}: expected some of {options}")
    if not args.no_readme and not args.readme.is_file():
        parser.error(f"--readme {str(args.readme)!r} is not a file (or give --no-readme)")
    if not args.no_readme and BEGIN not in args.readme.read_text():
        parser.error(f"{args.readme} has no {BEGIN} ... {END} block to fill")

    out: Path = output_folder(parser, args.out, "--out")
    t0 = time.perf_counter()
    results = []
    for obj_name in objects:
        for hand_name in hands:
            r = gallery_pair(obj_name, hand_name, out, extra)
            results.append(r)
            log(f"{obj_name} x {hand_name} ({r.seconds:.1f} s): {r.heatmap_text}; {r.grasp_text}")
    command = " ".join(["python -m pipeline.gallery", *(argv if argv is not None else sys.argv[1:])])
    _write(
        out / "README.md",
        "# Gallery: approach heatmaps and functional grasps\n\n"
        "Like the paper's Fig. 5, per object and hand: the approach heatmap (full heatmap in blue, selected "
        "(refined) region in red, functional point and direction t in green, the hand at the best refined "
        "placement in grey) and the planner's shown grasp (the lowest-energy functional grasp, else the "
        "lowest-energy grasp; the functional finger in orange; its contacts as magenta pins, a dot where a link "
        "touches and a stick along its push; caption: energies in GraspIt's mm equivalents, functional pad "
        "distance and angle to t, the links touching, Ferrari-Canny epsilon, the functional-grasp verdict). "
        f"Generated by `{command}`.\n\n" + "\n".join(figures_table(results)) + "\n",
    )
    if not args.no_readme:
        prefix = os.path.relpath(out, args.readme.parent).replace(os.sep, "/") + "/"
        _write(args.readme, replace_block(args.readme.read_text(), readme_table(results, prefix)))
    log(f"gallery of {len(results)} pairs in {time.perf_counter() - t0:.0f} s: {out / 'README.md'}"
        + ("" if args.no_readme else f", {args.readme}"))
    return results


if __name__ == "__main__":
    main()
