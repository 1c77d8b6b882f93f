"""One summary table over all jobs of a Hydra multirun (``python -m pipeline -m ...``).

Every run writes ``summary.json`` in its run folder (:func:`pipeline.runner.summary_record`).
:class:`SweepSummary` is a Hydra callback (registered in ``conf/config.yaml``) that, when a
multirun ends, whatever launcher ran it (basic, joblib, Ray, Slurm), reads those records
and writes ``sweep_summary.md`` and ``sweep_summary.csv`` into the sweep folder and
prints the table. A job that left no record (it failed) is listed as failed, with the one-line
reason it left in ``error.txt``, and the sweep then exits with status 2.
"""

from __future__ import annotations

import csv
import io
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

#: Exit status of a sweep in which some job failed (the others ran to the end).
EXIT_JOBS_FAILED = 2

#: Columns after the job, object and hand: per stage its status and seconds, then stage metrics.
FIXED_COLUMNS = ("job", "object", "hand", "overrides")


def job_records(sweep_dir: Path) -> list[dict[str, Any]]:
    """The run records of a sweep folder's jobs, in job order; failed jobs as ``{"job", "failed": True}``."""
    records = []
    for job_dir in sorted((p for p in sweep_dir.iterdir() if p.is_dir()), key=_job_number):
        overrides_file = job_dir / ".hydra" / "overrides.yaml"
        if not overrides_file.exists():
            continue  # not a job folder
        import yaml

        overrides = yaml.safe_load(overrides_file.read_text()) or []
        record_file = job_dir / "summary.json"
        record: dict[str, Any] = {"job": job_dir.name, "overrides": " ".join(overrides)}
        error_file = job_dir / "error.txt"
        if record_file.exists():
            record.update(json.loads(record_file.read_text()))
        else:
            record["failed"] = True
            reason = error_file.read_text().strip() if error_file.exists() else "no summary (see the job's log)"
            record["error"] = reason
        records.append(record)
    return records


def _job_number(path: Path) -> tuple[int, str]:
    head = path.name.split("_", 1)[0]
    return (int(head) if head.isdigit() else 1 << 30, path.name)


def sweep_table(records: Sequence[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    """Header and rows: one row per job with each stage's status, time and metrics."""
    stage_names: list[str] = []
    metric_names: list[str] = []
    for r in records:
        for st in r.get("stages", []):
            if st["name"] not in stage_names:
                stage_names.append(st["name"])
            for m in st.get("metrics", {}):
                name = f"{st['name']}.{m}"
                if name not in metric_names:
                    metric_names.append(name)
    header = [*FIXED_COLUMNS, *(f"{s} (s)" for s in stage_names), *metric_names]
    rows = []
    for r in records:
        row = [r["job"], r.get("object", "-"), r.get("hand") or "-", r["overrides"]]
        by_stage = {st["name"]: st for st in r.get("stages", [])}
        if r.get("failed"):
            row += [f"failed: {r['error']}"] + [""] * (len(header) - len(row) - 1)
            rows.append(row)
            continue
        for s in stage_names:
            st = by_stage.get(s)
            cached = " cached" if st is not None and st["status"] == "cached" else ""
            row.append("-" if st is None else f"{st['seconds']:.2f}{cached}")
        for name in metric_names:
            s, m = name.split(".", 1)
            value = by_stage.get(s, {}).get("metrics", {}).get(m)
            row.append("-" if value is None else f"{value:.4g}" if isinstance(value, float) else str(value))
        rows.append(row)
    return header, rows


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def write_sweep_summary(sweep_dir: Path) -> str:
    """Write ``sweep_summary.md`` and ``.csv`` for a sweep folder; returns the Markdown."""
    records = job_records(sweep_dir)
    header, rows = sweep_table(records)
    failed = sum(1 for r in records if r.get("failed"))
    md = "\n".join([
        f"# Sweep: {sweep_dir}",
        "",
        f"{len(records)} jobs, {failed} failed. Times in seconds (`cached`: read from the store).",
        "",
        markdown_table(header, rows),
        "",
    ])
    (sweep_dir / "sweep_summary.md").write_text(md)
    buf = io.StringIO()
    csv.writer(buf).writerows([header, *rows])
    (sweep_dir / "sweep_summary.csv").write_text(buf.getvalue())
    return md


class SweepSummary(Callback):
    """Hydra callback: the sweep's summary table when a multirun ends."""

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        if not sweep_dir.is_dir():
            return
        md = write_sweep_summary(sweep_dir)
        print(md)
        print(f"sweep summary {sweep_dir / 'sweep_summary.md'} and .csv")
        failed = [r for r in job_records(sweep_dir) if r.get("failed")]
        if failed:
            where = sweep_dir / "sweep_summary.md"
            print(f"error: {len(failed)} of the sweep's jobs failed (see {where})", file=sys.stderr)
            sys.exit(EXIT_JOBS_FAILED)
