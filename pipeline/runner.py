"""Run the requested stages for one object and hand through the cache.

:func:`run_pipeline` takes a plain config mapping (Hydra-free, so tests and
notebooks call it directly): it validates every stage's config first, loads the
object and hand, then for each stage in order computes its cache key, reads the
result from the store on a hit or computes and commits it on a miss, and
finally prints a summary of what ran, what came from the cache and where the
results are.
"""

from __future__ import annotations

import functools
import importlib.metadata
import json
import os
import platform
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from tqdm import tqdm

from pipeline.cache_keys import cache_key
from pipeline.config import PROJECT_ROOT, available_options
from pipeline.contact_report import ContactReport, contact_report
from pipeline.stage_graph import ORDER, STAGES, StageContext
from pipeline.store import ArtifactStore
from stages.errors import ConfigError
from stages.hand_model import HandModel
from stages.object_model import ObjectModel, load_object
from stages.plan import PlanParams

#: Simulation steps per frame of a run's rollout recording and animation (2 ms steps: 25 frames/s).
ROLLOUT_FRAME_EVERY = 20

PACKAGES = ("torch", "numpy", "mujoco", "trimesh", "zarr", "icechunk", "libigl", "pin", "hydra-core")


@dataclass
class StageOutcome:
    """What happened to one stage in a run."""

    name: str
    key: str
    status: str  # "computed" or "cached"
    seconds: float
    summary: str


@dataclass
class RunResult:
    """Outcome of :func:`run_pipeline`."""

    outcomes: list[StageOutcome]
    store_path: Path
    snapshot: str
    artifacts: dict[str, Any] = field(default_factory=dict)
    run_dir: Path | None = None
    #: The plan result's contacts (:mod:`pipeline.contact_report`); None without a plan result.
    contacts: ContactReport | None = None

    def status(self) -> dict[str, str]:
        """Stage name -> "computed" / "cached"."""
        return {o.name: o.status for o in self.outcomes}


def requested_stages(cfg: Mapping[str, Any]) -> list[str]:
    """The stages to run, in graph order, with their upstream stages added (null: every default stage)."""
    wanted = cfg.get("stages")
    if wanted is None:
        wanted = [name for name, spec in STAGES.items() if spec.default]
    if isinstance(wanted, str) or not isinstance(wanted, list | tuple):
        raise ConfigError(f"stages = {wanted!r}: expected a list such as stages=[sample]")
    if not wanted:  # a run that does nothing would still make a run folder and report success
        raise ConfigError(f"stages = []: expected at least one of {list(STAGES)} (or null: every default stage)")
    for name in wanted:
        if name not in STAGES:
            raise ConfigError(f"stages: unknown stage {name!r}: expected some of {list(STAGES)}")
    needed: set[str] = set()
    todo = list(wanted)
    while todo:
        name = todo.pop()
        if name not in needed:
            needed.add(name)
            todo.extend(STAGES[name].inputs)
    return [s for s in ORDER if s in needed]


def object_facets(obj: ObjectModel) -> dict[str, str]:
    """Fingerprints of the object's facets that stages may read (see StageSpec)."""
    return {
        "geometry": obj.content_hash(),
        "finger": obj.functional_finger,
        "physics": f"mass={obj.mass!r},friction={obj.friction!r}",
    }


@functools.cache
def processor() -> dict[str, str]:
    """The processor's model name and the vector instruction set torch's CPU kernels use on it.

    Floating-point results can differ between processors (torch picks its kernels by instruction set,
    e.g. AVX2 or AVX512), and the planner's annealing can turn a last-bit difference into other grasps
    (README, "Reproducing the figures on another processor"), so runs and stored results record both
    (read once per process; callers copy the mapping).
    """
    import torch

    name = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as cpuinfo:
            name = next((line.split(":", 1)[1].strip() for line in cpuinfo if line.startswith("model name")), name)
    except OSError:
        pass
    return {"cpu": name, "cpu_capability": str(torch.backends.cpu.get_cpu_capability())}


def code_version() -> str:
    """The project's git commit (with ``+dirty`` for uncommitted changes), or its package version."""
    try:
        rev = subprocess.run(
            ["git", "-C", str(PROJECT_ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
        if rev.returncode == 0:
            dirty = subprocess.run(
                ["git", "-C", str(PROJECT_ROOT), "status", "--porcelain", "--untracked-files=no"],
                capture_output=True, text=True, timeout=5,
            )
            return rev.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return importlib.metadata.version("funcgrasp")


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "missing"
    return out


def _load_hand(cfg: Mapping[str, Any]) -> HandModel | None:
    hand_cfg = cfg.get("hand")
    if hand_cfg is None:
        return None
    return HandModel.load(hand_cfg["metadata"], device=cfg.get("device", "cpu"))


def run_pipeline(
    cfg: Mapping[str, Any],
    run_dir: Path | None = None,
    show_progress: bool = True,
    log: Callable[[str], None] = print,
) -> RunResult:
    """Run the configured stages through the cache.

    Args:
        cfg: the composed config as plain containers (see :func:`pipeline.config.to_plain`).
        run_dir: the run folder for summaries (and later recordings and figures).
        show_progress: draw progress bars on stderr.
        log: where summary lines go.

    Raises:
        UserInputError: for any bad input, before anything is written to the store.
    """
    stages = requested_stages(cfg)
    if cfg.get("object") is None:
        raise ConfigError(f"no object given: add +object=<name>, one of {available_options('object')}")
    for name in stages:
        STAGES[name].validate(cfg)
    obj = load_object(cfg["object"])
    hand = _load_hand(cfg)
    if hand is None and any(STAGES[s].reads_hand for s in stages):
        raise ConfigError(f"no hand given: add +hand=<name>, one of {available_options('hand')}")

    ctx0 = StageContext(cfg=cfg, obj=obj, hand=hand, progress=lambda fraction, what: None)
    for name in stages:
        STAGES[name].preflight(ctx0)

    store_cfg = cfg.get("store") or {}
    store = ArtifactStore(
        store_cfg.get("path", "outputs/store"), branch=store_cfg.get("branch", "main"), create=False
    )
    facets = object_facets(obj)
    keys: dict[str, str] = {}
    artifacts: dict[str, Any] = {}
    outcomes: list[StageOutcome] = []
    for name in stages:
        spec = STAGES[name]
        key_cfg = {k: cfg.get(k) for k in spec.reads}
        assets = {f"object:{f}": facets[f] for f in spec.object_facets}
        if spec.reads_hand:
            assert hand is not None
            assets.update({f"hand:{n}": h for n, h in hand.asset_hashes().items()})
        inputs = {i: keys[i] for i in spec.inputs}
        key = cache_key(name, spec.artifact.SCHEMA_VERSION, key_cfg, inputs, assets)
        if not spec.cached:  # a stage with effects in the world: every run is a new record
            key = f"{key}_{datetime.now(UTC):%Y%m%dT%H%M%S%fZ}"
        keys[name] = key
        t0 = time.perf_counter()
        if spec.cached and store.has(name, key):
            artifact = store.read(spec.artifact, key)
            status = "cached"
        else:
            bar = tqdm(total=100, desc=f"{name}", unit="%", disable=not show_progress,
                       file=sys.stderr, leave=False, bar_format="{desc} {percentage:3.0f}%|{bar}| {elapsed}")

            def progress(fraction: float, what: str, bar: tqdm = bar, name: str = name) -> None:
                bar.set_description(f"{name}: {what}")
                bar.update(max(0, round(100 * fraction) - bar.n))

            ctx = StageContext(cfg=cfg, obj=obj, hand=hand, progress=progress, log=log)
            try:
                artifact = spec.compute(ctx, {i: artifacts[i] for i in spec.inputs})
            finally:
                bar.close()
            seconds = time.perf_counter() - t0
            store.write(
                artifact,
                key,
                {
                    "stage": name,
                    "config": key_cfg,
                    "inputs": inputs,
                    "assets": assets,
                    "object": obj.name,
                    "hand": None if hand is None else hand.name,
                    "code_version": code_version(),
                    "packages": package_versions(),
                    "wall_time_s": seconds,
                    "created": datetime.now(UTC).isoformat(),
                    "host": socket.gethostname(),
                    **processor(),
                },
            )
            status = "computed"
        seconds = time.perf_counter() - t0
        artifacts[name] = artifact
        outcomes.append(StageOutcome(name, key, status, seconds, artifact.summary()))

    tag = store_cfg.get("tag")
    if tag:
        store.tag(str(tag))
    result = RunResult(outcomes, store.path, store.tip(), artifacts, run_dir, plan_contacts(cfg, obj, hand, artifacts))
    for line in summary_lines(result, obj, hand):
        log(line)
    if run_dir is not None:
        for line in write_views(cfg.get("outputs") or {}, run_dir, obj, hand, artifacts, cfg, result.contacts):
            log(line)
    if run_dir is not None:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "summary.md").write_text("\n".join(summary_markdown(result, obj, hand)) + "\n")
        (run_dir / "summary.json").write_text(json.dumps(summary_record(result, obj, hand), indent=1) + "\n")
        # Deterministic receipt (no timings, no execution records): DVC tracks it, so a stage reruns
        # downstream only when a key changed.
        cached = {o.name: o.key for o in result.outcomes if STAGES[o.name].cached}
        (run_dir / "keys.json").write_text(json.dumps(cached, indent=1) + "\n")
        if "execute" in artifacts:
            log(f"execution log {write_execution_log(run_dir, artifacts['execute'])}")
            if (cfg.get("outputs") or {}).get("recording", True) and hand is not None:
                from pipeline.execution_views import write_execution_recording

                path = write_execution_recording(
                    run_dir / f"execute_{obj.name}_{hand.name}.rrd", artifacts["execute"], hand, obj
                )
                log(f"execution recording {path} (open with: rerun {path})")
    return result


#: The execute stage's command and state log in the run folder (JSON lines, see ExecutionResult.log_lines).
EXECUTION_LOG = "execute_log.jsonl"


def plan_contacts(
    cfg: Mapping[str, Any], obj: ObjectModel, hand: HandModel | None, artifacts: Mapping[str, Any]
) -> ContactReport | None:
    """The contacts of a run's plan result, with the plan's contact distance and friction; None without one."""
    grasps = artifacts.get("plan")
    if grasps is None or hand is None or "sample" not in artifacts or len(grasps.energy) == 0:
        return None
    params = PlanParams.from_config(cfg["plan"])
    friction = obj.friction if params.friction is None else params.friction
    return contact_report(hand, artifacts["sample"], grasps, params.contact_distance, friction)


def write_execution_log(run_dir: Path, result: Any) -> Path:
    """Write the execution's command and state log (one JSON object per line) into the run folder."""
    path = run_dir / EXECUTION_LOG
    path.write_text("".join(line + "\n" for line in result.log_lines()))
    return path


def write_views(
    outputs: Mapping[str, Any],
    run_dir: Path,
    obj: ObjectModel,
    hand: HandModel | None,
    artifacts: Mapping[str, Any],
    cfg: Mapping[str, Any] | None = None,
    contacts: ContactReport | None = None,
) -> list[str]:
    """Heatmap figure (PNG) and rerun recording (.rrd) of a run with a cluster result; with a plan result
    the best grasp's figure (``grasp_<object>_<hand>.png``) and, in the recording, the annealing traces
    and the best grasps; with a simulate result the shown grasp's rollout (.rrd and GIF), in the run folder.

    Results are committed before this runs, so a failure here (e.g. no EGL) is reported and loses nothing.
    """
    if "cluster" not in artifacts or hand is None:
        return []
    lines: list[str] = []
    run_dir.mkdir(parents=True, exist_ok=True)
    stem = f"heatmap_{obj.name}_{hand.name}"
    grasps = artifacts.get("plan")
    if outputs.get("figures", True):
        from pipeline.figures import render_grasp, render_heatmap

        try:
            path = render_heatmap(
                obj, artifacts["cluster"], run_dir / f"{stem}.png",
                samples=artifacts["sample"], reach=artifacts["reach"], hand=hand,
            )
            lines.append(f"figure {path}")
        except Exception as exc:  # rendering needs EGL; the results are already stored
            lines.append(f"warning: heatmap figure not rendered: {type(exc).__name__}: {exc}")
        if grasps is not None:
            try:
                path = render_grasp(
                    obj, hand, grasps, run_dir / f"grasp_{obj.name}_{hand.name}.png",
                    heatmap=artifacts["cluster"], samples=artifacts["sample"], sim=artifacts.get("simulate"),
                    contacts=None if contacts is None else contacts.contacts,
                )
                lines.append(f"grasp figure {path} (grasp {grasps.best_index()})")
            except Exception as exc:  # rendering needs EGL; the results are already stored
                lines.append(f"warning: grasp figure not rendered: {type(exc).__name__}: {exc}")
    if outputs.get("recording", True):
        from pipeline.recording import record_heatmap

        try:
            path = record_heatmap(
                run_dir / f"{stem}.rrd", obj, artifacts["sample"], artifacts["reach"], artifacts["cluster"], hand,
                grasps=grasps, contact_distance=None if contacts is None else contacts.contact_distance,
            )
            lines.append(f"recording {path} (open with: rerun {path})")
        except Exception as exc:  # the results are already stored
            lines.append(f"warning: recording not written: {type(exc).__name__}: {exc}")
    if "simulate" in artifacts:
        lines += _rollout_views(outputs, run_dir, obj, hand, artifacts, cfg)
    return lines


def _rollout_views(
    outputs: Mapping[str, Any],
    run_dir: Path,
    obj: ObjectModel,
    hand: HandModel,
    artifacts: Mapping[str, Any],
    cfg: Mapping[str, Any] | None,
) -> list[str]:
    """The rollout of a grasp that passed simulation (the figure's grasp if it did), else of the figure's
    grasp (:func:`pipeline.rollout_views.grasp_to_show`)."""
    from pipeline.rollout_views import capture_rollout, grasp_to_show, render_rollout_gif, write_rollout_recording
    from pipeline.stage_graph import decomposition_cache
    from stages.simulate import GraspInput, SimulateParams

    grasps = artifacts["plan"]
    i = grasp_to_show(artifacts["simulate"], grasps.best_index())
    if i is None or cfg is None:
        return ["rollout: every planned grasp was rejected before simulating: no rollout to show"]
    run_dir.mkdir(parents=True, exist_ok=True)
    frames = capture_rollout(
        SimulateParams.from_config(cfg["simulate"]), GraspInput(grasps.T_object_palm[i], grasps.joints[i]),
        obj, hand, grasps.finger, decomposition_cache(cfg), every=ROLLOUT_FRAME_EVERY,
    )
    stem = f"rollout_{obj.name}_{hand.name}"
    lines = []
    if outputs.get("recording", True):
        path = write_rollout_recording(run_dir / f"{stem}.rrd", frames, obj, hand)
        lines.append(f"rollout recording {path} (grasp {i})")
    if outputs.get("animation", True):
        try:
            lines.append(f"rollout animation {render_rollout_gif(run_dir / f'{stem}.gif', frames)}")
        except Exception as exc:  # rendering needs EGL; the results are already stored
            lines.append(f"warning: rollout animation not rendered: {type(exc).__name__}: {exc}")
    return lines


def summary_lines(result: RunResult, obj: ObjectModel, hand: HandModel | None) -> list[str]:
    """The short console summary of a run."""
    lines = [f"object {obj.name} ({obj.source}), hand {hand.name if hand else '-'}"]
    for o in result.outcomes:
        lines.append(f"  {o.name:<9} {o.status:<8} {o.seconds:6.2f} s  key {o.key}  {o.summary}")
    computed = sum(o.status == "computed" for o in result.outcomes)
    lines.append(
        f"{computed} computed, {len(result.outcomes) - computed} from cache; "
        f"store {result.store_path} at snapshot {result.snapshot}"
    )
    if result.contacts is not None:
        c = result.contacts
        lines.append(f"contacts of grasp {c.shown}: {c.summary(c.shown, c.contacts)}")
    if result.run_dir is not None:
        lines.append(f"run folder {result.run_dir}")
    return lines


def summary_record(result: RunResult, obj: ObjectModel, hand: HandModel | None) -> dict[str, Any]:
    """The run's machine-readable summary (``summary.json`` in the run folder; sweeps tabulate these)."""
    stages = []
    for o in result.outcomes:
        metrics = getattr(result.artifacts.get(o.name), "metrics", None)
        stages.append({
            "name": o.name, "status": o.status, "seconds": o.seconds, "key": o.key, "summary": o.summary,
            "metrics": metrics() if callable(metrics) else {},
        })
    return {
        "object": obj.name,
        "hand": hand.name if hand else None,
        "store": str(result.store_path),
        "snapshot": result.snapshot,
        "stages": stages,
        "contacts": None if result.contacts is None else result.contacts.record(),
        # Where and when: figures from a busy machine are not comparable with an idle one's.
        "machine": {
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "host": socket.gethostname(),
            "cpus": os.cpu_count(),
            **processor(),
            "load_average_1min": round(os.getloadavg()[0], 2),
            "code_version": code_version(),
        },
    }


def summary_markdown(result: RunResult, obj: ObjectModel, hand: HandModel | None) -> list[str]:
    """The run's Markdown summary (written to ``summary.md`` in the run folder)."""
    lines = [
        f"# Run: {obj.name} x {hand.name if hand else '-'}",
        "",
        f"- object source: `{obj.source}`",
        f"- store: `{result.store_path}`, snapshot `{result.snapshot}`",
        "",
        "| stage | status | time (s) | cache key | result |",
        "|---|---|---|---|---|",
    ]
    for o in result.outcomes:
        lines.append(f"| {o.name} | {o.status} | {o.seconds:.2f} | `{o.key}` | {o.summary} |")
    if result.contacts is not None:
        lines += result.contacts.markdown(result.artifacts["plan"])
    return lines
