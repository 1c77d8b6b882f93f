"""Tests of the artifact store (pipeline/store.py) and the stage cache (pipeline/runner.py).

Round trips of every artifact type, provenance, cache hits and misses by what a stage
reads, concurrent writers, a writer killed mid-write, and reads of tags and snapshots.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
import typing
from pathlib import Path

import numpy as np
import pytest
from conftest import (
    assert_artifacts_equal,
    overrides,
    random_artifact,
    require_families,
    run,
    tiny_samples,
)
from filelock import FileLock, Timeout

import stages.artifacts
from pipeline.stage_graph import STAGES
from pipeline.store import ArtifactStore, StoreError
from stages.artifacts import ApproachSamples

ARTIFACT_TYPES = [
    cls
    for _, cls in inspect.getmembers(stages.artifacts, inspect.isclass)
    if cls.__module__ == stages.artifacts.__name__ and dataclasses.is_dataclass(cls) and hasattr(cls, "STAGE")
]
PROJECT_ROOT = Path(__file__).resolve().parents[1]
PROVENANCE = {"stage": "sample", "config": {"sample": {"points": 3}}, "inputs": {}, "note": Path("/x")}


def test_artifact_types_are_found() -> None:
    assert ApproachSamples in ARTIFACT_TYPES
    for cls in ARTIFACT_TYPES:
        assert isinstance(cls.STAGE, str) and isinstance(cls.SCHEMA_VERSION, int)


def _real_artifact(cls: type, tmp_path: Path) -> object:
    """An artifact made by running its real stage (small settings), or random when not implemented."""
    if cls.STAGE not in STAGES:
        return random_artifact(cls, seed=3)
    if cls.STAGE == "sample":
        result, _ = run(overrides(tmp_path / "source", f"stages=[{cls.STAGE}]"))
    else:  # the slim remote with the Shadow thumb has reachable points even at small settings
        extra = ("sample.points=300", "reach.trials=16")
        result, _ = run(overrides(tmp_path / "source", f"stages=[{cls.STAGE}]", *extra, obj="remote_slim"))
    artifact = result.artifacts[cls.STAGE]
    assert type(artifact) is cls
    return artifact


@pytest.mark.parametrize("cls", ARTIFACT_TYPES, ids=lambda c: c.__name__)
def test_round_trip_of_stage_output(cls: type, tmp_path: Path) -> None:
    artifact = _real_artifact(cls, tmp_path)
    store = ArtifactStore(tmp_path / "store")
    snapshot = store.write(artifact, "k1", PROVENANCE)
    assert snapshot == store.tip()
    assert store.has(cls.STAGE, "k1")
    assert store.keys(cls.STAGE) == ["k1"]
    assert_artifacts_equal(store.read(cls, "k1"), artifact)
    # A fresh handle (another process's view) reads the same.
    assert_artifacts_equal(ArtifactStore(tmp_path / "store").read(cls, "k1"), artifact)


@pytest.mark.parametrize("cls", ARTIFACT_TYPES, ids=lambda c: c.__name__)
def test_round_trip_keeps_dtypes_and_scalars(cls: type, tmp_path: Path) -> None:
    artifact = random_artifact(cls, seed=1)
    arrays = [v for v in vars(artifact).values() if isinstance(v, np.ndarray)]
    assert len({a.dtype for a in arrays}) == min(len(arrays), 6)  # the check below sees varied dtypes
    store = ArtifactStore(tmp_path / "store")
    store.write(artifact, "rand", PROVENANCE)
    assert_artifacts_equal(store.read(cls, "rand"), artifact)


def test_write_of_existing_key_keeps_first_and_commits_nothing(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path / "store")
    assert store.write(tiny_samples(1), "same", PROVENANCE) is not None
    tip, n = store.tip(), len(store.history())
    assert store.write(tiny_samples(2), "same", PROVENANCE) is None
    assert (store.tip(), len(store.history())) == (tip, n)
    assert_artifacts_equal(store.read(ApproachSamples, "same"), tiny_samples(1))


def test_direct_provenance_round_trip(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path / "store")
    store.write(tiny_samples(1), "p", PROVENANCE)
    assert store.provenance("sample", "p") == {**PROVENANCE, "note": "/x"}  # non-JSON values as text


def test_pipeline_stores_provenance(tmp_path: Path) -> None:
    result, _ = run(overrides(tmp_path / "store", "seed=3"))
    (outcome,) = result.outcomes
    prov = ArtifactStore(tmp_path / "store").provenance("sample", outcome.key)
    assert prov["stage"] == "sample"
    assert prov["config"] == {
        "sample": {"points": 50, "surface_samples": 2000, "sdf_spacing": 0.006, "sdf_margin": 0.03},
        "seed": 3,
    }
    assert prov["inputs"] == {}
    assert prov["assets"] == {"object:geometry": result.artifacts["sample"].object_hash}
    assert prov["object"] == "ycb_drill"
    assert isinstance(prov["code_version"], str) and prov["code_version"]
    assert prov["packages"]["numpy"] == np.__version__
    assert {"python", "zarr", "icechunk", "trimesh", "torch"} <= set(prov["packages"])
    assert isinstance(prov["wall_time_s"], float)
    assert 0.0 < prov["wall_time_s"] <= outcome.seconds


# ----------------------------------------------------------------------------------------------
# Cache hits and misses


def test_cache_hits_and_misses_ycb(tmp_path: Path) -> None:
    path = tmp_path / "store"
    first, lines = run(overrides(path))
    assert first.status() == {"sample": "computed"}
    key = first.outcomes[0].key
    store = ArtifactStore(path)
    tip, n_history = store.tip(), len(store.history())
    assert first.snapshot == tip
    assert store.keys("sample") == [key]

    def again(*extra: str, hand: str = "shadow") -> tuple[str, str]:
        result, _ = run(overrides(path, *extra, hand=hand))
        return result.status()["sample"], result.outcomes[0].key

    # Identical run: a hit, no new snapshot, the same artifact.
    second, lines2 = run(overrides(path))
    assert second.status() == {"sample": "cached"}
    assert second.outcomes[0].key == key
    assert (store.tip(), len(store.history())) == (tip, n_history)
    assert second.snapshot == tip
    assert_artifacts_equal(second.artifacts["sample"], first.artifacts["sample"])
    assert any("cached" in line and key in line for line in lines2)
    assert "1 from cache" in lines2[-1] and "0 computed" in lines2[-1]

    # What sample does not read keeps the hit: the hand, the object's mass and friction.
    assert again(hand="barrett") == ("cached", key)
    assert again("object.mass=2.5", "object.friction=0.3") == ("cached", key)
    assert (store.tip(), len(store.history())) == (tip, n_history)

    # What it reads reruns it under a new key: its parameters, the seed, the object's geometry spec.
    new_keys = set()
    for extra in ("sample.points=60", "seed=1", "object.functional_point=[-0.0661,0.045,0.027]"):
        status, new_key = again(extra)
        assert status == "computed", extra
        assert new_key != key, extra
        new_keys.add(new_key)
    assert len(new_keys) == 3
    assert len(store.history()) == n_history + 3
    assert sorted(store.keys("sample")) == sorted({key, *new_keys})
    # ... and each rerun is itself cached afterwards.
    assert again("sample.points=60")[0] == "cached"


def test_cache_follows_generated_geometry(tmp_path: Path) -> None:
    require_families()
    path = tmp_path / "store"
    base, _ = run(overrides(path, obj="drill"))
    assert base.status() == {"sample": "computed"}
    key = base.outcomes[0].key
    mass, _ = run(overrides(path, "object.mass=3.0", obj="drill"))
    assert mass.status() == {"sample": "cached"} and mass.outcomes[0].key == key
    bigger, _ = run(overrides(path, "+object.mesh.params.grip_length=0.12", obj="drill"))
    assert bigger.status() == {"sample": "computed"}
    assert bigger.outcomes[0].key != key
    assert bigger.artifacts["sample"].object_hash != base.artifacts["sample"].object_hash


# ----------------------------------------------------------------------------------------------
# Concurrent writers

WRITER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    import numpy as np
    from pipeline.store import ArtifactStore

    path, worker, signals = sys.argv[1], int(sys.argv[2]), Path(sys.argv[3])
    store = ArtifactStore(path)
    (signals / f"ready{worker}").touch()
    deadline = time.time() + 60
    while not (signals / "go").exists() and time.time() < deadline:
        time.sleep(0.01)
    for i in range(10):
        tag = 100 * worker + i
        assert store.write(tiny_samples(tag), f"w{worker}-{i}", {"worker": worker, "i": i}) is not None
    """
)
#: Child scripts define tiny_samples from the same source as the tests.
HELPER = "from __future__ import annotations\n\nimport numpy as np\n\n" + inspect.getsource(tiny_samples) + "\n"


def test_concurrent_writers_lose_nothing(tmp_path: Path) -> None:
    path, signals = tmp_path / "store", tmp_path / "signals"
    signals.mkdir()
    script = tmp_path / "writer.py"
    script.write_text(HELPER + WRITER)
    # The store does not exist yet: the four also race to create it.
    procs = [
        subprocess.Popen(
            [sys.executable, str(script), str(path), str(w), str(signals)],
            cwd=tmp_path,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for w in range(4)
    ]
    try:
        deadline = time.time() + 60
        while not all((signals / f"ready{w}").exists() for w in range(4)):
            assert time.time() < deadline, "writers did not start"
            assert all(p.poll() is None for p in procs), [p.communicate() for p in procs if p.poll() is not None]
            time.sleep(0.02)
        (signals / "go").touch()
        outputs = [p.communicate(timeout=120) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for p, (_out, err) in zip(procs, outputs, strict=True):
        assert p.returncode == 0, err

    store = ArtifactStore(path)
    expected = {f"w{w}-{i}": 100 * w + i for w in range(4) for i in range(10)}
    assert sorted(store.keys("sample")) == sorted(expected)
    for key, tag in expected.items():
        assert_artifacts_equal(store.read(ApproachSamples, key), tiny_samples(tag))
        assert store.provenance("sample", key) == {"worker": tag // 100, "i": tag % 100}
    messages = [message for _, message in store.history()]
    assert len(messages) == 40 + 2, messages  # "Repository initialized" + "create artifact root"
    assert sorted(m for m in messages if m.startswith("sample ")) == sorted(f"sample {k}" for k in expected)
    assert messages.count("create artifact root") == 1


# ----------------------------------------------------------------------------------------------
# A writer killed mid-write

CRASHER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    import numpy as np
    import dataclasses
    import pipeline.store as store_module

    path, signals = sys.argv[1], Path(sys.argv[2])
    real_save = store_module.save_artifact

    def save_then_hang(group, artifact):
        (signals / "entered").touch()
        real_save(group, artifact)  # the chunks reach the disk, the commit never happens
        (signals / "written").touch()
        time.sleep(600)

    store_module.save_artifact = save_then_hang
    store = store_module.ArtifactStore(path)
    sdf = np.random.default_rng(0).random((370, 370, 370), dtype=np.float32)  # ~200 MB
    big = dataclasses.replace(tiny_samples(7), sdf_values=sdf)
    store.write(big, "crashed", {"worker": "crasher"})
    """
)


def _chunk_files(path: Path) -> set[Path]:
    return {p for p in (path / "chunks").rglob("*") if p.is_file()} if (path / "chunks").exists() else set()


def test_killed_writer_leaves_store_intact(tmp_path: Path) -> None:
    path, signals = tmp_path / "store", tmp_path / "signals"
    signals.mkdir()
    store = ArtifactStore(path)
    for tag in range(3):
        store.write(tiny_samples(tag), f"before{tag}", {"tag": tag})
    tip, n_history = store.tip(), len(store.history())
    chunks_before = _chunk_files(path)
    script = tmp_path / "crasher.py"
    script.write_text(HELPER + CRASHER)
    proc = subprocess.Popen(
        [sys.executable, str(script), str(path), str(signals)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.time() + 60
        while not (signals / "written").exists():
            assert proc.poll() is None, proc.communicate()
            assert time.time() < deadline, "the writer never finished writing its chunks"
            time.sleep(0.02)
        assert (signals / "entered").exists()
        # The writer holds the store lock and has put uncommitted chunks on disk.
        with pytest.raises(Timeout):
            FileLock(str(path) + ".lock").acquire(timeout=0.2)
        assert len(_chunk_files(path) - chunks_before) > 0
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL

    # The lock died with the process.
    t0 = time.perf_counter()
    lock = FileLock(str(path) + ".lock")
    lock.acquire(timeout=5)
    lock.release()
    after = ArtifactStore(path)
    assert after.tip() == tip
    assert len(after.history()) == n_history
    assert after.keys("sample") == ["before0", "before1", "before2"]
    assert not after.has("sample", "crashed")
    for tag in range(3):
        assert_artifacts_equal(after.read(ApproachSamples, f"before{tag}"), tiny_samples(tag))
    with pytest.raises(StoreError):
        after.read(ApproachSamples, "crashed")
    # A new write goes through at once and the crashed key can be written afresh.
    assert after.write(tiny_samples(9), "crashed", {"retry": True}) is not None
    assert time.perf_counter() - t0 < 10
    assert_artifacts_equal(after.read(ApproachSamples, "crashed"), tiny_samples(9))
    assert len(after.history()) == n_history + 1


# ----------------------------------------------------------------------------------------------
# Tags and snapshots


def test_reads_at_tag_and_snapshot(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path / "store")
    store.write(tiny_samples(1), "a", PROVENANCE)
    store.tag("t1")
    snap1 = store.tip()
    store.write(tiny_samples(2), "b", PROVENANCE)
    assert store.tip() != snap1

    assert store.keys("sample") == ["a", "b"]
    assert store.keys("sample", tag="t1") == ["a"]
    assert store.keys("sample", snapshot=snap1) == ["a"]
    assert_artifacts_equal(store.read(ApproachSamples, "a", tag="t1"), tiny_samples(1))
    assert_artifacts_equal(store.read(ApproachSamples, "a", snapshot=snap1), tiny_samples(1))
    assert_artifacts_equal(store.read(ApproachSamples, "b"), tiny_samples(2))
    for where in ({"tag": "t1"}, {"snapshot": snap1}):
        with pytest.raises(StoreError, match="'b'"):
            store.read(ApproachSamples, "b", **where)
    # Another handle sees the tag too; tagging the same snapshot again is harmless.
    assert ArtifactStore(tmp_path / "store").keys("sample", tag="t1") == ["a"]
    store.tag("t1", snap1)
    assert store.keys("sample", tag="t1") == ["a"]


@pytest.mark.parametrize(
    "where",
    [{"tag": "nosuch"}, {"snapshot": "notasnapshotid"}, {"snapshot": "0" * 20}],
    ids=["tag", "bad-snapshot-id", "unknown-snapshot"],
)
def test_missing_tag_or_snapshot_is_a_store_error(tmp_path: Path, where: dict[str, str]) -> None:
    store = ArtifactStore(tmp_path / "store")
    store.write(tiny_samples(1), "a", PROVENANCE)
    (value,) = where.values()
    for call in (lambda: store.keys("sample", **where), lambda: store.read(ApproachSamples, "a", **where)):
        with pytest.raises(StoreError) as info:
            call()
        message = str(info.value)
        assert "\n" not in message and value in message


def test_missing_key_and_retag_are_store_errors(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path / "store")
    with pytest.raises(StoreError, match="'nokey'"):
        store.read(ApproachSamples, "nokey")
    assert store.keys("sample") == []
    store.write(tiny_samples(1), "a", PROVENANCE)
    store.tag("t1")
    store.write(tiny_samples(2), "b", PROVENANCE)
    with pytest.raises(StoreError, match="'t1'") as info:
        store.tag("t1")  # tags are immutable: t1 stays on the first snapshot
    assert "\n" not in str(info.value)
    assert store.keys("sample", tag="t1") == ["a"]


def test_unusable_store_path_and_branch_are_store_errors(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(StoreError) as info:
        ArtifactStore(tmp_path / "file" / "store")
    assert "\n" not in str(info.value) and "file" in str(info.value)
    # Opened lazily (as a run opens it), the store is refused before any stage works, and nothing is made.
    with pytest.raises(StoreError, match=r"cannot be created: '[^']*/file' is not a folder"):
        ArtifactStore(tmp_path / "file" / "deeper" / "store", create=False)
    lazy = ArtifactStore(tmp_path / "new" / "store", create=False)
    assert not (tmp_path / "new").exists() and not list(tmp_path.glob(".store-probe-*"))
    lazy.write(_Scalars(0.0, 0.0, 0.0, 0.0, None, np.zeros(1)), "s", PROVENANCE)  # the first write creates it
    assert ArtifactStore(tmp_path / "new" / "store").keys("scalars") == ["s"]
    ArtifactStore(tmp_path / "store")
    with pytest.raises(StoreError, match="'nosuch'"):
        ArtifactStore(tmp_path / "store", branch="nosuch")


@dataclasses.dataclass(frozen=True)
class _Scalars:
    """A tiny artifact with the scalar fields JSON cannot hold as numbers."""

    STAGE: typing.ClassVar[str] = "scalars"
    SCHEMA_VERSION: typing.ClassVar[int] = 1

    nan: float
    inf: float
    minus_inf: float
    finite: float
    maybe: bool | None
    values: np.ndarray


def test_non_finite_scalars_round_trip(tmp_path: Path) -> None:
    artifact = _Scalars(float("nan"), float("inf"), float("-inf"), 0.25, None, np.array([np.nan, 1.0]))
    store = ArtifactStore(tmp_path / "store")
    store.write(artifact, "s", PROVENANCE)
    back = ArtifactStore(tmp_path / "store").read(_Scalars, "s")
    assert math.isnan(back.nan) and back.inf == math.inf and back.minus_inf == -math.inf
    assert back.finite == 0.25 and back.maybe is None
    assert_artifacts_equal(back, artifact)
