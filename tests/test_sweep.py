"""Multirun sweeps: the basic, joblib and Ray launchers, a shared store, the sweep summary, bad sweep values.

Each sweep runs the real CLI in a subprocess with a small sample stage. The Ray sweep runs in a
private network namespace (``unshare -rn``: only a loopback interface), because Ray's servers
bind every interface and the tests must never listen beyond 127.0.0.1.
"""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.store import ArtifactStore

SMALL = ["stages=[sample]", "sample.points=60", "sample.surface_samples=1500", "sample.sdf_spacing=0.008"]


def sweep(args: list[str], sweep_dir: Path, prefix: list[str] | None = None) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    env.pop("HYDRA_FULL_ERROR", None)
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    cmd = [*(prefix or []), sys.executable, "-m", "pipeline", "-m", *args, f"hydra.sweep.dir={sweep_dir}"]
    return subprocess.run(cmd, cwd=Path(__file__).parents[1], env=env, capture_output=True, text=True, timeout=300)


def summary_rows(sweep_dir: Path) -> list[dict[str, str]]:
    with (sweep_dir / "sweep_summary.csv").open() as f:
        return list(csv.DictReader(f))


def test_joblib_sweep_of_four_parallel_jobs_shares_one_store(tmp_path: Path) -> None:
    store = tmp_path / "store"
    objects = ["drill", "spray", "aerosol", "remote"]
    proc = sweep(
        [f"+object={','.join(objects)}", "+hand=shadow", *SMALL, f"store.path={store}",
         "hydra/launcher=joblib", "hydra.launcher.n_jobs=4"],
        tmp_path / "sweep",
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    # Four processes committed to one store: every job's result is there.
    assert len(ArtifactStore(store).keys("sample")) == 4
    rows = summary_rows(tmp_path / "sweep")
    assert sorted(r["object"] for r in rows) == sorted(objects)
    assert all(r["sample (s)"] not in ("", "-") for r in rows)
    assert "4 jobs, 0 failed" in (tmp_path / "sweep" / "sweep_summary.md").read_text()
    assert "| job | object | hand |" in proc.stdout


def test_basic_sweep_over_hands_and_seeds_then_hits_the_cache(tmp_path: Path) -> None:
    store = tmp_path / "store"
    args = ["+object=remote", "+hand=shadow,barrett", *SMALL, "seed=0,1", f"store.path={store}"]
    first = sweep(args, tmp_path / "first")
    assert first.returncode == 0, first.stderr[-2000:]
    rows = summary_rows(tmp_path / "first")
    assert len(rows) == 4
    # The sample stage does not read the hand: two seeds give two results, shared by both hands.
    assert len(ArtifactStore(store).keys("sample")) == 2
    second = sweep(args, tmp_path / "second")
    assert second.returncode == 0, second.stderr[-2000:]
    assert all(r["sample (s)"].endswith("cached") for r in summary_rows(tmp_path / "second"))


def _private_network() -> list[str] | None:
    """A command prefix that runs in a new network namespace with loopback up, or None if not permitted."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return None
    probe = subprocess.run(["unshare", "-rn", "ip", "link", "set", "lo", "up"], capture_output=True, timeout=20)
    if probe.returncode != 0:
        return None
    return ["unshare", "-rn", "sh", "-c", 'ip link set lo up && exec "$@"', "sh"]


def test_ray_sweep_on_a_local_ray(tmp_path: Path) -> None:
    prefix = _private_network()
    if prefix is None:
        pytest.skip("unshare -rn is not permitted here: a local Ray would listen beyond loopback")
    store = tmp_path / "store"
    proc = sweep(
        ["+object=drill,spray", "+hand=shadow", *SMALL, f"store.path={store}", "hydra/launcher=ray_local"],
        tmp_path / "sweep", prefix=prefix,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert len(ArtifactStore(store).keys("sample")) == 2
    assert sorted(r["object"] for r in summary_rows(tmp_path / "sweep")) == ["drill", "spray"]


def test_unknown_sweep_value_is_one_line_and_writes_nothing(tmp_path: Path) -> None:
    store = tmp_path / "store"
    proc = sweep(["+object=drill,nope", "+hand=shadow", *SMALL, f"store.path={store}"], tmp_path / "sweep")
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: unknown object 'nope': expected one of ['aerosol', ")
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not store.exists() and not (tmp_path / "sweep").exists()


def test_a_failing_job_does_not_stop_the_sweep(tmp_path: Path) -> None:
    """A job with bad input (here a seed the sample stage rejects) is listed with its reason; the rest run."""
    store = tmp_path / "store"
    proc = sweep(["+object=remote", "+hand=shadow", *SMALL, "seed=0,-1", f"store.path={store}"], tmp_path / "sweep")
    assert proc.returncode == 2
    rows = summary_rows(tmp_path / "sweep")
    assert len(rows) == 2
    ok = [r for r in rows if "seed=0" in r["overrides"]][0]
    bad = [r for r in rows if "seed=-1" in r["overrides"]][0]
    assert ok["sample (s)"] not in ("", "-")
    assert bad["sample (s)"].startswith("failed: seed = -1: expected an integer >= 0")
    assert len(ArtifactStore(store).keys("sample")) == 1
