"""The README's results section, generated from run reports (never typed by hand).

``python -m pipeline.results`` reads

- a sweep folder (``--sweep``): every job's ``summary.json`` (pipeline/runner.py), with the machine it
  ran on and its load;
- the consistency command's output folder (``--consistency``): ``consistency.md``, ``table_ii.md`` and
  ``failures.md`` where present (pipeline/consistency.py);
- the reach certificate's output folder (``--certificate``): ``reach_certificate.md``
  (pipeline/reach_certificate.py);
- benchmark outputs (``--bench``): text files whose first line is the command that printed them,
  ``$ python benchmarks/...``, the rest its output;

and writes one Markdown block: a per-run table (stage times, reachable fraction, functional attempts,
grasps passing simulation), the Table I / II reports and the benchmarks' figures, each with where it
came from. With ``--readme`` the block replaces the text between the README's
``<!-- results -->`` and ``<!-- /results -->`` markers; without, it is printed.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pipeline.sweep import job_records, markdown_table
from stages.errors import UserInputError

BEGIN, END = "<!-- results -->", "<!-- /results -->"

#: Stage columns of the run table (seconds; "c" marks a stage read from the store's cache).
STAGE_COLUMNS = ("sample", "reach", "cluster", "plan", "simulate")


def _metric(record: dict[str, Any], stage: str, name: str) -> Any:
    for st in record.get("stages", []):
        if st["name"] == stage:
            return st.get("metrics", {}).get(name)
    return None


def run_table(records: Sequence[dict[str, Any]]) -> str:
    """One row per job: stage times (s), reachable fraction, functional attempts, grasps passing simulation."""
    header = ["object", "hand", *(f"{s} (s)" for s in STAGE_COLUMNS), "reachable", "functional attempts",
              "s / attempt", "pass simulation"]
    rows = []
    for r in records:
        if r.get("failed"):
            reason = r["error"] if len(r["error"]) <= 160 else r["error"][:157] + "..."
            given = dict(re.findall(r"\+{0,2}(object|hand)=(\S+)", r["overrides"]))
            rows.append([given.get("object", "-"), given.get("hand", "-"), f"stopped: {reason}",
                         *[""] * (len(header) - 3)])
            continue
        by_stage = {st["name"]: st for st in r.get("stages", [])}
        times = []
        for s in STAGE_COLUMNS:
            st = by_stage.get(s)
            times.append("-" if st is None else f"{st['seconds']:.2f}" + (" c" if st["status"] == "cached" else ""))
        frac = _metric(r, "reach", "reachable_fraction")
        ok, n = _metric(r, "plan", "functional_attempts"), _metric(r, "plan", "attempts")
        extra = _metric(r, "plan", "extra_attempts")
        spa = _metric(r, "plan", "seconds_per_attempt")
        passed, simulated = _metric(r, "simulate", "passed"), _metric(r, "simulate", "simulated")
        rows.append([
            r.get("object", "-"), r.get("hand") or "-", *times,
            "-" if frac is None else f"{100 * frac:.1f} %",
            "-" if ok is None else f"{ok}/{n}" + (f" ({extra} extra)" if extra else ""),
            "-" if spa is None else f"{spa:.2f}",
            "-" if passed is None else f"{passed}/{simulated}",
        ])
    return markdown_table(header, rows)


def machine_line(records: Sequence[dict[str, Any]]) -> str:
    """Where and when the runs ran: hosts, CPUs, the 1-minute load average range, code versions, dates."""
    machines = [r["machine"] for r in records if "machine" in r]
    if not machines:
        return "(the runs recorded no machine information)"
    loads = [m["load_average_1min"] for m in machines]
    dates = sorted(m["created"] for m in machines)
    hosts = sorted({f"{m['host']} ({m['cpus']} CPUs" + (f", {m['cpu']}, {m['cpu_capability']}" if "cpu" in m else "")
                    + ")" for m in machines})
    codes = sorted({m["code_version"][:12] + ("+dirty" if m["code_version"].endswith("+dirty") else "")
                    for m in machines})
    return (
        f"{len(machines)} runs on {', '.join(hosts)}, {dates[0]} to {dates[-1]}, load average (1 min) at the end "
        f"of each run {min(loads):.1f}-{max(loads):.1f}, code {', '.join(codes)}"
    )


def _demote(markdown: str, levels: int = 2) -> str:
    """Headings one or more levels down, to nest a report under the results section."""
    return re.sub(r"^(#+) ", lambda m: "#" * (len(m.group(1)) + levels) + " ", markdown, flags=re.M)


def bench_block(path: Path) -> str:
    """A benchmark's output: its command (first line, ``$ ...``) and the printed figures."""
    lines = path.read_text().splitlines()
    if not lines or not lines[0].startswith("$ "):
        raise UserInputError(f"--bench {path}: expected its first line to be the command, '$ python benchmarks/...'")
    body = "\n".join(lines[1:]).strip("\n")
    return f"`{lines[0][2:]}`:\n\n```\n{body}\n```"


def results_markdown(sweep: Path | None, consistency: Path | None, benches: Sequence[Path],
                     certificate: Path | None = None) -> str:
    """The generated block (without the markers)."""
    parts = [
        "*Generated by `python -m pipeline.results` from the reports named below; do not edit by hand.*",
    ]
    if sweep is not None:
        if not sweep.is_dir():
            raise UserInputError(f"--sweep {sweep}: not a folder (expected a multirun folder, outputs/multirun/...)")
        records = job_records(sweep)
        if not records:
            raise UserInputError(f"--sweep {sweep}: no job folders with .hydra/overrides.yaml")
        parts += [
            "### Every object x hand, end to end",
            f"From `{sweep}` ({machine_line(records)}). Seconds per stage as the run measured them (`c`: read "
            "from the store); reachable: the reach stage's reachable fraction; functional attempts: planner "
            "attempts whose best grasp is a functional grasp (\"extra\": attempts run after the first found "
            "none, `plan.extra_attempts`); s / attempt: plan seconds over all attempts; pass simulation: "
            "planned grasps passing lift, "
            "press and the six 4 N disturbances, of those simulated.",
            run_table(records),
        ]
    if consistency is not None:
        names = ("consistency.md", "failures.md", "table_ii.md")
        found = [consistency / n for n in names if (consistency / n).exists()]
        if not found:
            raise UserInputError(f"--consistency {consistency}: no consistency.md or table_ii.md in it")
        for path in found:
            parts += [f"From `{path}`:", _demote(path.read_text().strip())]
    if certificate is not None:
        path = certificate / "reach_certificate.md"
        if not path.is_file():
            raise UserInputError(f"--certificate {certificate}: no reach_certificate.md in it")
        parts += [f"From `{path}`:", _demote(path.read_text().strip())]
    if benches:
        parts.append("### Benchmarks")
        parts += [bench_block(p) for p in benches]
    return "\n\n".join(parts)


def replace_between_markers(text: str, block: str, where: str) -> str:
    """``text`` with the part between the results markers replaced by ``block``."""
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise UserInputError(f"{where}: expected one {BEGIN} ... {END} pair")
    head, rest = text.split(BEGIN)
    _, tail = rest.split(END)
    return f"{head}{BEGIN}\n{block}\n{END}{tail}"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipeline.results", description=__doc__.splitlines()[0])
    parser.add_argument("--sweep", type=Path, default=None, help="a multirun folder (outputs/multirun/<date>)")
    parser.add_argument("--consistency", type=Path, default=None, help="the consistency command's output folder")
    parser.add_argument("--certificate", type=Path, default=None, help="the reach certificate's output folder")
    parser.add_argument("--bench", type=Path, nargs="*", default=[], help="benchmark outputs ('$ command' first)")
    parser.add_argument("--readme", type=Path, default=None, help="replace the results block of this file")
    args = parser.parse_args(argv)
    try:
        if args.sweep is None and args.consistency is None and args.certificate is None and not args.bench:
            raise UserInputError("nothing to report: give --sweep, --consistency, --certificate or --bench")
        for p in args.bench:
            if not p.is_file():
                raise UserInputError(f"--bench {p}: no such file")
        block = results_markdown(args.sweep, args.consistency, args.bench, args.certificate)
        if args.readme is None:
            print(block)
            return 0
        if not args.readme.is_file():
            raise UserInputError(f"--readme {args.readme}: no such file")
        text = replace_between_markers(args.readme.read_text(), block, str(args.readme))
    except UserInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    args.readme.write_text(text)
    print(f"wrote the results block of {args.readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
