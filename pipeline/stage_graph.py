"""The stage graph: which stages exist, what each reads, and how to run it.

Stage order follows the paper: sample -> reach -> cluster -> plan -> simulate ->
execute. Each entry names the config subtrees and assets the stage reads (they
enter its cache key), its upstream stages, and an adapter that calls the pure
stage function. ``execute`` drives a robot: it is never read from the cache
(each run is a new record in the store) and runs only when asked for.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stages import cluster, execute, plan, reach, sample, simulate
from stages.artifacts import ApproachSamples, ExecutionResult, Grasps, Heatmap, ReachMap, SimResults
from stages.errors import ConfigError
from stages.hand_model import HandModel
from stages.object_model import ObjectModel

#: The paper's stage order (DESIGN.md); the implemented ones are in STAGES.
ORDER = ("sample", "reach", "cluster", "plan", "simulate", "execute")


@dataclass
class StageContext:
    """What a stage adapter may use: the plain config, the object, the hand, a progress callback and a log.

    ``hand`` is None only when no requested stage reads the hand (the runner checks). ``log`` takes
    lines a stage reports as it goes (the execute stage's phases).
    """

    cfg: Mapping[str, Any]
    obj: ObjectModel
    hand: HandModel | None
    progress: Callable[[float, str], None]
    log: Callable[[str], None] = print

    def require_hand(self) -> HandModel:
        assert self.hand is not None, "the runner loads the hand for every stage that reads it"
        return self.hand


@dataclass(frozen=True)
class StageSpec:
    """One stage of the graph.

    Attributes:
        name: stage name (also the artifact's ``STAGE``).
        artifact: the artifact dataclass it produces.
        reads: top-level config keys whose subtrees enter the cache key.
        object_facets: facets of the object that enter the key: ``geometry``
            (mesh and functional part), ``finger`` (functional finger), ``physics``
            (mass, friction).
        reads_hand: whether the hand's assets enter the key.
        inputs: upstream stages whose artifacts the stage consumes.
        compute: adapter ``(ctx, inputs) -> artifact``.
        validate: checks the stage's config before anything runs (raises ConfigError; the
            return value is ignored).
        preflight: checks that need the object and hand (e.g. the functional finger), run
            for every requested stage before any stage computes, so bad input writes nothing.
        cached: a stored result with the same key is reused. False for a stage with effects in the
            world (execute): it runs every time and each run is stored under its own key.
        default: run when ``stages`` is null.
    """

    name: str
    artifact: type
    reads: tuple[str, ...]
    object_facets: tuple[str, ...]
    reads_hand: bool
    inputs: tuple[str, ...]
    compute: Callable[[StageContext, Mapping[str, Any]], Any]
    validate: Callable[[Mapping[str, Any]], object]
    preflight: Callable[[StageContext], object] = lambda ctx: None
    cached: bool = True
    default: bool = True


def _validate_sample(cfg: Mapping[str, Any]) -> None:
    sample.SampleParams.from_config(cfg["sample"])
    seed = cfg.get("seed")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"seed = {seed!r}: expected an integer >= 0")


def _sample(ctx: StageContext, inputs: Mapping[str, Any]) -> ApproachSamples:
    params = sample.SampleParams.from_config(ctx.cfg["sample"])
    return sample.run(params, ctx.obj, int(ctx.cfg["seed"]), progress=ctx.progress)


def functional_finger(ctx: StageContext) -> str:
    """The run's functional finger: the ``functional_finger`` override or the object's role, mapped by the hand."""
    return reach.resolve_functional_finger(ctx.require_hand(), ctx.obj, ctx.cfg.get("functional_finger"))


def _reach(ctx: StageContext, inputs: Mapping[str, Any]) -> ReachMap:
    params = reach.ReachParams.from_config(ctx.cfg["reach"])
    finger = functional_finger(ctx)
    return reach.run(params, inputs["sample"], ctx.obj, ctx.require_hand(), finger, int(ctx.cfg["seed"]), ctx.progress)


def _cluster(ctx: StageContext, inputs: Mapping[str, Any]) -> Heatmap:
    params = cluster.ClusterParams.from_config(ctx.cfg["cluster"])
    return cluster.run(params, inputs["reach"], inputs["sample"], ctx.obj)


def _validate_plan(cfg: Mapping[str, Any]) -> None:
    plan.PlanParams.from_config(cfg["plan"])
    _traced(cfg)


def _traced(cfg: Mapping[str, Any]) -> bool:
    """The top-level ``trace`` flag (not in the plan stage's key: it changes no result, only the speed)."""
    value = cfg.get("trace", True)
    if not isinstance(value, bool):
        raise ConfigError(f"trace = {value!r}: expected true or false")
    return value


def _preflight_plan(ctx: StageContext) -> None:
    """The functional finger, the energy weights (the hand's defaults when plan.weights is null) and the free
    holding fingers."""
    finger, hand = functional_finger(ctx), ctx.require_hand()
    params = plan.PlanParams.from_config(ctx.cfg["plan"])
    params.energy_weights(hand)
    plan.free_holding_fingers(params, hand, finger)


def _plan(ctx: StageContext, inputs: Mapping[str, Any]) -> Grasps:
    params = plan.PlanParams.from_config(ctx.cfg["plan"])
    return plan.run(
        params, inputs["sample"], inputs["reach"], inputs["cluster"], ctx.obj, ctx.require_hand(),
        functional_finger(ctx), int(ctx.cfg["seed"]), ctx.progress, traced=_traced(ctx.cfg),
    )


def decomposition_cache(cfg: Mapping[str, Any]) -> Path:
    """Where the simulate stage caches convex decompositions: ``coacd/`` beside the store."""
    store = Path((cfg.get("store") or {}).get("path", "outputs/store"))
    return store.parent / "coacd"


def _simulate(ctx: StageContext, inputs: Mapping[str, Any]) -> SimResults:
    params = simulate.SimulateParams.from_config(ctx.cfg["simulate"])
    grasps = inputs["plan"]
    return simulate.run(params, grasps, ctx.obj, ctx.require_hand(), grasps.finger, decomposition_cache(ctx.cfg),
                        ctx.progress)


def twin_overrides(cfg: Mapping[str, Any]) -> tuple[str, ...]:
    """The execute stage's twin overrides, with the twin's decompositions cached beside the store."""
    overrides = tuple((cfg.get("execute") or {}).get("twin_overrides") or ())
    if any(o.split("=", 1)[0].lstrip("+") == "twin.cache_dir" for o in overrides):
        return overrides
    return (f"twin.cache_dir={decomposition_cache(cfg)}", *overrides)


def _validate_execute(cfg: Mapping[str, Any]) -> None:
    from hardware.link import LinkSettings

    params = execute.ExecuteParams.from_config(cfg["execute"])
    link = LinkSettings.from_config(cfg["hardware"])
    if not params.start_twin and link.planner_secret is None:
        raise ConfigError(
            "execute.start_twin = false and hardware.planner_secret = null: give the file with the planner's "
            "user:password (hardware/README.md)"
        )


def _execute(ctx: StageContext, inputs: Mapping[str, Any]) -> ExecutionResult:
    params = execute.ExecuteParams.from_config(ctx.cfg["execute"])
    params = dataclasses.replace(params, twin_overrides=twin_overrides(ctx.cfg))
    grasps = inputs["plan"]
    # Without execute.grasp, the stage picks from the simulation's verdicts (execute.choose_grasp).
    return execute.run(
        params, ctx.cfg["hardware"], grasps, ctx.obj, ctx.require_hand(), ctx.cfg["hand"], ctx.cfg["object"],
        grasps.finger, ctx.log, sim=inputs["simulate"],
    )


STAGES: dict[str, StageSpec] = {
    "sample": StageSpec(
        name="sample",
        artifact=ApproachSamples,
        reads=("sample", "seed"),
        object_facets=("geometry",),
        reads_hand=False,
        inputs=(),
        compute=_sample,
        validate=_validate_sample,
    ),
    "reach": StageSpec(
        name="reach",
        artifact=ReachMap,
        reads=("reach", "seed", "functional_finger"),
        object_facets=("geometry", "finger"),
        reads_hand=True,
        inputs=("sample",),
        compute=_reach,
        validate=lambda cfg: reach.ReachParams.from_config(cfg["reach"]),
        preflight=functional_finger,
    ),
    "cluster": StageSpec(
        name="cluster",
        artifact=Heatmap,
        reads=("cluster",),
        object_facets=("geometry",),
        reads_hand=False,
        inputs=("reach", "sample"),
        compute=_cluster,
        validate=lambda cfg: cluster.ClusterParams.from_config(cfg["cluster"]),
    ),
    "plan": StageSpec(
        name="plan",
        artifact=Grasps,
        reads=("plan", "seed", "functional_finger"),
        object_facets=("geometry", "finger", "physics"),  # physics: the object's friction (metrics)
        reads_hand=True,
        inputs=("cluster", "reach", "sample"),
        compute=_plan,
        validate=_validate_plan,
        preflight=_preflight_plan,
    ),
    "simulate": StageSpec(
        name="simulate",
        artifact=SimResults,
        reads=("simulate",),
        object_facets=("geometry", "finger", "physics"),
        reads_hand=True,
        inputs=("plan",),
        compute=_simulate,
        validate=lambda cfg: simulate.SimulateParams.from_config(cfg["simulate"]),
    ),
    "execute": StageSpec(
        name="execute",
        artifact=ExecutionResult,
        reads=("execute", "hardware"),
        object_facets=("geometry", "finger", "physics"),
        reads_hand=True,
        inputs=("plan", "simulate"),
        compute=_execute,
        validate=_validate_execute,
        cached=False,
        default=False,
    ),
}
