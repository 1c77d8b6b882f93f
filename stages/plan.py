"""The plan stage: functional eigengrasp planning (paper, section V), GraspIt's planner batched in torch.

The stage's parts, one module each:

- the search space (:mod:`stages.grasp_space`): GraspIt's axis-angle wrist space, 6 + N
  variables (wrist position and rotation, the hand's N eigengrasp amplitudes), plus, with
  ``free_functional_finger`` (default on), the F DOF that drive only the functional finger as
  variables of their own: the functional finger must sit on the trigger or button while the
  synergies close the others. Off, the space is the paper's 6 + N. With ``track_functional``
  iterations (default 3) of the reach stage's pad IK per evaluated state, those variables follow
  the palm so the pad stays on the part where the palm allows
  (:class:`stages.state_evaluation.FunctionalTracker`);
- the evaluation of states (:mod:`stages.state_evaluation`): E = alpha E_c + beta E_f + gamma E_p
  (:mod:`stages.grasp_energy`) over the holding contacts (palm and the non-functional fingers),
  the functional finger's pad-link contacts against the functional part, and the palm against
  the refined heatmap; a state is legal (GraspIt: collision-free) when every collision sphere of
  the hand penetrates the object's signed distance grid by at most ``penetration_tolerance`` and
  no two spheres of different fingers overlap by more than it. Illegal neighbours are redrawn
  and the chain's counter does not advance (:func:`stages.annealing.run_chains`);
- finishing (:mod:`stages.grasp_finishing`): the best states approach to contact, the functional
  finger is re-solved onto the part where it is off it, the other fingers close until contact,
  every metric is measured, and grasps that miss holding closure are retried.

An *attempt* is one planner run: ``chains`` chains advanced together in one tensor program
(several attempts run batched in the same program), each with GraspIt's best list; every
``resample_every`` rounds the worse half of an attempt's chains restart from states of its
better half (0: independent chains). The ``finish_k`` best distinct states of the attempt
(GraspIt's distance rule) are finished (:func:`stages.grasp_finishing.finish`).
Chains start, with ``seed_from_reach`` (default on), at the reach stage's palm placements
(and functional-finger configurations) of the refined region, drawn in proportion to their
score; otherwise at palm placements on approach points drawn uniformly over the whole
object (random roll, the eigengrasp origin), as a GraspIt user starts with the hand near
the object.

A grasp is a **functional grasp** (``success``) when

- the functional finger's pad (its segment, ``pad.span``) is within ``functional_distance``
  (5 mm) of the functional part's surface samples and its outward normal within
  ``functional_angle_deg`` (30 degrees) of t (``functional_ok``);
- no collision sphere penetrates the object, and no two fingers' spheres each other, deeper than
  ``max_penetration`` (2 mm); and
- the holding contacts give force closure: the contacts after closing (collision spheres
  within ``contact_distance`` of the surface, one per link and ``CONTACT_CELL`` cube,
  :mod:`stages.grasp_contacts`) of the palm and the other fingers have a positive
  Ferrari-Canny epsilon (friction ``friction``, by default the object's, ``cone_edges``-edge
  cones).

An attempt keeps ``best_k`` grasps: with ``rank = verified`` (default) its functional grasps
first, each group by energy after closing; with ``rank = energy`` by energy alone (the
paper: the lowest-energy grasp is the attempt's result). Row ``rank == 0`` of each attempt
is its result. When no attempt's result is a functional grasp, ``extra_attempts`` more attempts
run once (batched, from the same random stream) and join the output, so that a default run (one
attempt) of a pair whose attempts succeed only sometimes still ends with a functional grasp; the
output's ``attempts`` counts them all, and the consistency table sets it to 0 (fixed attempts).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from stages.annealing import ChainResult, Schedule, run_chains, select_distinct
from stages.artifacts import ApproachSamples, Grasps, Heatmap, ReachMap
from stages.errors import ConfigError, StageInputError
from stages.grasp_energy import EnergyWeights, PalmEnergyParams
from stages.grasp_finishing import Finished, FinishTask, finish
from stages.grasp_space import GraspSpace, state_distance
from stages.hand_model import HandModel
from stages.kinematics import MATMUL_BATCH
from stages.object_model import ObjectModel
from stages.params import get_float, get_int, reject_unknown
from stages.reach import palm_placements
from stages.state_evaluation import FunctionalTracker, GraspEnergy, state_evaluator
from stages.tracing import TracedBatch

#: Orders of an attempt's finished grasps (PlanParams.rank).
RANKINGS = ("energy", "verified")


@dataclass(frozen=True)
class PlanParams:
    """Parameters of the plan stage (config group ``plan``).

    Attributes:
        steps: annealing length in GraspIt's step count (the paper: 70,000, i.e. 40,000 legal
            steps from the counter's start at 30,000); fewer compress the same temperature span
            (:class:`stages.annealing.Schedule`).
        chains: chains per attempt, advanced together (GraspIt: 1).
        attempts: planner attempts, run batched (each returns its own grasps).
        extra_attempts: when no attempt's result is a functional grasp, this many more attempts run once,
            batched, and join the output (0: off; the consistency table and the benchmarks count fixed
            attempts, as the paper, with 0).
        best_k: distinct grasps returned per attempt.
        finish_k: distinct best states finished (auto-grasp and metrics) per attempt, at least best_k.
        rank: ``energy``: an attempt's grasps by energy after closing (the paper: the lowest-energy
            grasp is the attempt's result); ``verified``: its functional grasps first (the planner
            checks its finished candidates), then by energy.
        best_list: best-list length per chain (GraspIt: 20).
        candidates: neighbours drawn per chain and round (GraspIt's redraws, batched).
        round_factor: round budget in units of the schedule's legal steps per chain.
        resample_every: rounds between resampling of each attempt's chains (0: independent chains,
            as GraspIt's); see :func:`stages.annealing.run_chains`.
        distinct_distance: GraspIt's distinctness distance, max(|dt| / object radius, 0.5 |d angle| / pi).
        weights: {alpha, beta, gamma}, or None for the hand's (the paper's per-hand weights).
        omega, max_energy, palm_score_gain: palm energy (:class:`stages.grasp_energy.PalmEnergyParams`).
        penetration_tolerance: collision-sphere depth allowed while planning, metres.
        self_collision: check spheres of different fingers against each other.
        seed_from_reach: start chains at the reach stage's placements in the refined region.
        free_functional_finger: the functional finger's own DOF are search variables.
        free_fingers: holding fingers (names or roles) whose own DOF are search variables too, beside the
            eigengrasp amplitudes (GraspIt's space has none: ``()``); the functional finger is left out of it
            (see ``free_functional_finger``). None: the hand's (its metadata's ``free_fingers``; the Shadow
            hand frees its thumb from the synergies, README "Freeing the thumb").
        refine_functional: before closing, re-solve the functional finger onto the part where it is
            off it (:func:`stages.grasp_finishing.refine_functional_finger`).
        track_functional: pad IK iterations per evaluated state that hold the free functional finger on
            the part while the palm moves (:class:`stages.state_evaluation.FunctionalTracker`; 0: off, the
            finger is annealed).
        approach_distance: before closing, the hand moves along its approach axis up to this far, metres,
            until the palm touches (:func:`stages.grasp_finishing.approach_to_contact`; 0: off).
        close_step: auto-grasp closing step, radians. touch: auto-grasp contact distance, metres.
        contact_distance: after closing, a collision sphere within this distance of the surface is a contact, metres.
        friction: Coulomb coefficient of the epsilon/volume metrics; None: the object's (its spec's
            ``friction``, which the simulation uses too). cone_edges: friction-cone edges.
        functional_distance: pad to functional part for a functional grasp, metres.
        functional_angle_deg: pad normal to t for a functional grasp, degrees.
        max_penetration: deepest sphere penetration of a functional grasp, metres.
        holding_retries: finished grasps that are functional but whose holding contacts lack force
            closure are re-closed from this many perturbed holding postures (0: off); see
            :func:`stages.grasp_finishing.retry_holding`.
        retry_spread: half-width of the uniform perturbation of each holding DOF, radians.
        retry_shift: half of the retries also move the palm by up to this far along each palm axis
            (metres) and turn it by up to ten times as many radians about each, the functional finger
            re-solved onto the part (0: the palm stays).
        palm_first_retries: functional grasps still without holding force closure after those retries are
            re-grasped palm first from this many palm poses (0: off); see
            :func:`stages.grasp_finishing.retry_palm_first`.
        palm_first_distance: how far the palm may move along its approach axis until it touches, metres.
        palm_first_shift: all but the first palm-first retry start from the palm moved by up to this far
            along each palm axis (metres) and turned by up to ten times as many radians about each.
        palm_first_near: attempts still without a functional grasp after the palm-first retries also
            re-grasp palm first (``palm_first_retries`` variants each, so off when that is 0) their other
            grasps whose pad ends within this far of the functional part (at any angle), metres (0: off);
            see :func:`stages.grasp_finishing.rescue_targets`.
    """

    steps: int = 490
    chains: int = 24
    attempts: int = 1
    extra_attempts: int = 4
    best_k: int = 5
    finish_k: int = 8
    rank: str = "verified"
    best_list: int = 20
    candidates: int = 3
    round_factor: float = 2.0
    resample_every: int = 20
    distinct_distance: float = 0.2
    weights: dict[str, float] | None = None
    omega: float = 0.1
    max_energy: float = 1000.0
    palm_score_gain: float = 10.0
    penetration_tolerance: float = 0.0015
    self_collision: bool = True
    seed_from_reach: bool = True
    free_functional_finger: bool = True
    free_fingers: tuple[str, ...] | None = None
    refine_functional: bool = True
    track_functional: int = 3
    approach_distance: float = 0.01
    close_step: float = 0.01
    touch: float = 0.0002
    contact_distance: float = 0.002
    friction: float | None = None
    cone_edges: int = 8
    functional_distance: float = 0.005
    functional_angle_deg: float = 30.0
    max_penetration: float = 0.002
    holding_retries: int = 16
    retry_spread: float = 0.3
    retry_shift: float = 0.004
    palm_first_retries: int = 16
    palm_first_distance: float = 0.04
    palm_first_shift: float = 0.008
    palm_first_near: float = 0.02

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> PlanParams:
        """Validated parameters from the ``plan`` config group.

        Raises:
            ConfigError: a value missing, of the wrong type or out of range (one line).
        """
        p = "plan"
        reject_unknown(cfg, set(cls.__dataclass_fields__), p)

        def flag(key: str) -> bool:
            v = cfg.get(key)
            if not isinstance(v, bool):
                raise ConfigError(f"plan.{key} = {v!r}: expected true or false")
            return v

        rank = cfg.get("rank")
        if rank not in RANKINGS:
            raise ConfigError(f"plan.rank = {rank!r}: expected one of {list(RANKINGS)}")
        weights = cfg.get("weights")
        if weights is not None:
            weights = EnergyWeights.from_mapping(weights, "plan.weights").__dict__
        free = cfg.get("free_fingers")
        if free is not None and (
            not isinstance(free, Sequence) or isinstance(free, str) or not all(isinstance(f, str) for f in free)
        ):
            raise ConfigError(
                f"plan.free_fingers = {free!r}: expected a list of finger names or roles, e.g. [th], "
                "or null (the hand's)"
            )
        params = cls(
            steps=get_int(cfg, "steps", p, minimum=10),
            chains=get_int(cfg, "chains", p, minimum=1),
            attempts=get_int(cfg, "attempts", p, minimum=1),
            extra_attempts=get_int(cfg, "extra_attempts", p, minimum=0),
            best_k=get_int(cfg, "best_k", p, minimum=1),
            finish_k=get_int(cfg, "finish_k", p, minimum=1),
            rank=rank,
            best_list=get_int(cfg, "best_list", p, minimum=1),
            candidates=get_int(cfg, "candidates", p, minimum=1),
            round_factor=get_float(cfg, "round_factor", p, minimum=1.0, maximum=100.0),
            resample_every=get_int(cfg, "resample_every", p, minimum=0),
            distinct_distance=get_float(cfg, "distinct_distance", p, minimum=0.0, maximum=10.0),
            weights=weights,
            omega=get_float(cfg, "omega", p, minimum=0.0, maximum=1.0),
            max_energy=get_float(cfg, "max_energy", p, minimum=0.0, strict=True),
            palm_score_gain=get_float(cfg, "palm_score_gain", p, minimum=0.0),
            penetration_tolerance=get_float(cfg, "penetration_tolerance", p, minimum=0.0, maximum=0.05),
            self_collision=flag("self_collision"),
            seed_from_reach=flag("seed_from_reach"),
            free_functional_finger=flag("free_functional_finger"),
            free_fingers=None if free is None else tuple(free),
            refine_functional=flag("refine_functional"),
            track_functional=get_int(cfg, "track_functional", p, minimum=0),
            approach_distance=get_float(cfg, "approach_distance", p, minimum=0.0, maximum=0.1),
            close_step=get_float(cfg, "close_step", p, minimum=0.0, maximum=0.5, strict=True),
            touch=get_float(cfg, "touch", p, minimum=0.0, maximum=0.01),
            contact_distance=get_float(cfg, "contact_distance", p, minimum=0.0, maximum=0.05),
            friction=None if cfg.get("friction") is None else get_float(cfg, "friction", p, minimum=0.0, maximum=10.0),
            cone_edges=get_int(cfg, "cone_edges", p, minimum=3),
            functional_distance=get_float(cfg, "functional_distance", p, minimum=0.0, maximum=0.1, strict=True),
            functional_angle_deg=get_float(cfg, "functional_angle_deg", p, minimum=0.0, maximum=180.0, strict=True),
            max_penetration=get_float(cfg, "max_penetration", p, minimum=0.0, maximum=0.05),
            holding_retries=get_int(cfg, "holding_retries", p, minimum=0),
            retry_spread=get_float(cfg, "retry_spread", p, minimum=0.0, maximum=math.pi),
            retry_shift=get_float(cfg, "retry_shift", p, minimum=0.0, maximum=0.05),
            palm_first_retries=get_int(cfg, "palm_first_retries", p, minimum=0),
            palm_first_distance=get_float(cfg, "palm_first_distance", p, minimum=0.0, maximum=0.1),
            palm_first_shift=get_float(cfg, "palm_first_shift", p, minimum=0.0, maximum=0.05),
            palm_first_near=get_float(cfg, "palm_first_near", p, minimum=0.0, maximum=0.1),
        )
        return params

    def energy_weights(self, hand: HandModel) -> EnergyWeights:
        """The blend weights: ``weights`` or the hand's metadata defaults (validated)."""
        if self.weights is not None:
            return EnergyWeights.from_mapping(self.weights, "plan.weights")
        if not hand.meta.energy_weights:
            raise ConfigError(
                f"plan.weights = null but hand {hand.name!r} has no energy_weights in its metadata: "
                "set plan.weights={alpha:..,beta:..,gamma:..}"
            )
        return EnergyWeights.from_mapping(hand.meta.energy_weights, f"{hand.meta.path.name}: energy_weights")

    @property
    def schedule(self) -> Schedule:
        return Schedule(steps=self.steps)


# --- start states -------------------------------------------------------------------------------


def start_states(
    space: GraspSpace,
    params: PlanParams,
    samples: ApproachSamples,
    reach: ReachMap,
    heat_scores: np.ndarray,
    n: int,
    generator: torch.Generator,
) -> torch.Tensor:
    """Start states (n, D) of the chains (see the module docstring)."""
    hand = space.hand
    rng = np.random.default_rng(int(torch.randint(0, 2**31 - 1, (1,), generator=generator)))
    origin = hand.eigen_origin.cpu().numpy()
    dofs = np.tile(np.clip(origin, hand.a_lower.cpu().numpy(), hand.a_upper.cpu().numpy()), (n, 1))
    if params.seed_from_reach:
        eligible = np.nonzero(reach.reachable & (heat_scores > params.omega))[0]
        w = heat_scores[eligible] / heat_scores[eligible].sum()
        pick = eligible[rng.choice(len(eligible), size=n, p=w)]
        T = reach.T_object_palm[pick]
        for j, name in enumerate(reach.dof_names):
            dofs[:, hand.dof_names.index(name)] = reach.finger_dofs[pick, j]
    else:
        pick = rng.integers(len(samples.points), size=n)
        T = palm_placements(hand, samples.points[pick], samples.normals[pick], 1, generator)[:, 0].cpu().numpy()
    return space.encode(np.asarray(T, dtype=np.float64), dofs)


# --- the stage ------------------------------------------------------------------------------------


def free_holding_fingers(params: PlanParams, hand: HandModel, finger: str) -> list[str]:
    """The fingers of ``params.free_fingers`` (names or the hand's roles; None: the hand metadata's
    ``free_fingers``) other than the functional ``finger``.

    Raises:
        ConfigError: a name that is neither a finger nor a role of the hand (one line).
    """
    wanted_fingers = hand.meta.free_fingers if params.free_fingers is None else params.free_fingers
    out = []
    for wanted in wanted_fingers:
        name = hand.meta.roles.get(wanted, wanted)
        if name not in hand.finger_names:
            choices = sorted(set(hand.finger_names) | set(hand.meta.roles))
            raise ConfigError(
                f"plan.free_fingers: {wanted!r} is not a finger or role of hand {hand.name!r}: "
                f"expected some of {choices}"
            )
        if name != finger and name not in out:
            out.append(name)
    return out


def check_inputs(
    samples: ApproachSamples, reach: ReachMap, heatmap: Heatmap, obj: ObjectModel, hand: HandModel, finger: str,
    omega: float,
) -> np.ndarray:
    """The refined heatmap scores (N,) after checking that the inputs belong together and are usable.

    Raises:
        StageInputError: inputs of another object, hand or finger, or an empty refined heatmap.
    """
    if samples.object_hash != obj.content_hash():
        raise StageInputError(f"approach samples are of another object ({samples.object_name!r}): rerun sample")
    for what, art in (("reach", reach), ("cluster", heatmap)):
        if art.object_name != obj.name or art.hand_name != hand.name or art.finger != finger:
            raise StageInputError(
                f"the {what} result is for {art.object_name!r} x {art.hand_name!r} finger {art.finger!r}, not "
                f"{obj.name!r} x {hand.name!r} finger {finger!r}: rerun stages=[{what}]"
            )
    n = len(samples.points)
    if len(heatmap.point_refined) != n or len(reach.reachable) != n:
        raise StageInputError("the heatmap does not match the approach samples: rerun stages=[cluster]")
    scores = np.asarray(heatmap.point_refined, dtype=np.float64)
    usable = np.asarray(heatmap.region, dtype=bool) & np.asarray(reach.reachable, dtype=bool) & (scores > omega)
    if not usable.any():
        raise StageInputError(
            f"the refined heatmap of {obj.name!r} x {hand.name!r} has no reachable point scoring above "
            f"plan.omega = {omega}: rerun stages=[cluster] (and reach) or lower plan.omega"
        )
    return scores


def ranked(
    done: Finished, attempt: np.ndarray, A: int, params: PlanParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each attempt's ``best_k`` finished grasps in order, and which attempts' results are functional grasps.

    Within an attempt, grasps go by energy after closing (``params.rank`` "energy"), or functional grasps
    first ("verified"). Returns the kept rows of ``done`` (attempt by attempt), their rank within their
    attempt, and (A,) bool: the attempt's first grasp is a functional grasp (False for an attempt with none).
    """
    success = done.usable(params) & (done.epsilon_holding > 0)
    primary = ~success if params.rank == "verified" else np.zeros_like(success)
    order = np.lexsort((done.terms["energy"], primary, attempt))
    keep, rank = [], []
    for a in range(A):
        members = order[attempt[order] == a][: params.best_k]
        keep.extend(members.tolist())
        rank.extend(range(len(members)))
    rows = np.asarray(keep, dtype=np.int64)
    rank_arr = np.asarray(rank, dtype=np.int64)
    attempt_success = np.zeros(A, dtype=bool)
    for k in np.nonzero(rank_arr == 0)[0]:
        attempt_success[attempt[rows[k]]] = success[rows[k]]
    return rows, rank_arr, attempt_success


@dataclass(frozen=True)
class AttemptBatch:
    """Attempts planned together: their finished grasps (G rows) and annealing records (A attempts).

    Attributes:
        done: the finished grasps. attempt: (G,) int attempt of each. planned: (G,) annealer energy before
            closing. found: (G,) step counter at which each entered its chain's best list.
        trace_energy: (A, C, P) float32 chains' energies at the traced rounds; trace_round: (P,).
        legal_proposals, proposals: neighbours evaluated legal, and all. seconds_annealing: wall time.
    """

    done: Finished
    attempt: np.ndarray
    planned: np.ndarray
    found: np.ndarray
    trace_energy: np.ndarray
    trace_round: np.ndarray
    legal_proposals: int
    proposals: int
    seconds_annealing: float

    @staticmethod
    def concatenate(batches: Sequence[AttemptBatch]) -> AttemptBatch:
        """One batch of all, attempts numbered on."""
        if len(batches) == 1:
            return batches[0]
        first, offsets = batches[0], np.cumsum([0] + [len(b.trace_energy) for b in batches[:-1]])
        # Equal schedules trace the same rounds; a batch that stopped sooner is NaN after its last.
        longest = max(batches, key=lambda b: len(b.trace_round))
        P = len(longest.trace_round)
        traces = [np.pad(b.trace_energy, ((0, 0), (0, 0), (0, P - b.trace_energy.shape[2])), constant_values=np.nan)
                  for b in batches]
        cat = lambda name: np.concatenate([getattr(b.done, name) for b in batches])  # noqa: E731
        done = Finished(
            terms={k: np.concatenate([b.done.terms[k] for b in batches]) for k in first.done.terms},
            **{f.name: cat(f.name) for f in dataclasses.fields(Finished) if f.name != "terms"},
        )
        return AttemptBatch(
            done,
            np.concatenate([b.attempt + o for b, o in zip(batches, offsets, strict=True)]),
            np.concatenate([b.planned for b in batches]),
            np.concatenate([b.found for b in batches]),
            np.concatenate(traces),
            longest.trace_round,
            sum(b.legal_proposals for b in batches),
            sum(b.proposals for b in batches),
            sum(b.seconds_annealing for b in batches),
        )


@contextmanager
def single_thread() -> Iterator[None]:
    """Run torch on one CPU thread inside the block (restored after).

    The planner's tensors are small (a few hundred states per round): with several threads,
    every operation waits at an OpenMP barrier, and on a shared machine a descheduled thread
    stalls all of them (rounds became 10-100 times slower on the project's 2-core machines).
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def run(
    params: PlanParams,
    samples: ApproachSamples,
    reach: ReachMap,
    heatmap: Heatmap,
    obj: ObjectModel,
    hand: HandModel,
    finger: str,
    seed: int,
    progress: Callable[[float, str], None] | None = None,
    traced: bool = True,
) -> Grasps:
    """Plan functional grasps: ``params.attempts`` batched attempts, ``best_k`` finished grasps each.

    Args:
        params: stage parameters.
        samples: approach points, SDF grid and functional-part samples (sample stage).
        reach: palm placements and functional-finger configurations (reach stage).
        heatmap: the refined heatmap (cluster stage).
        obj: the object (function direction t, mesh bounds).
        hand: the hand (finishing and metrics in its dtype; the search runs in float32).
        finger: the functional finger.
        seed: random seed.
        progress: optional callback (fraction done, what).
        traced: the annealer's state evaluation is replayed from TorchScript traces
            (:class:`stages.tracing.TracedBatch`): the same grasps bit for bit, faster; False runs it
            as plain Python (e.g. to step through it in a debugger).

    Raises:
        StageInputError: the inputs do not belong to this object, hand and finger, or the refined
            heatmap is empty.
        ConfigError: bad energy weights.
    """
    # Inference mode skips autograd's per-operation bookkeeping (the planner takes no gradients):
    # its rounds are bound by per-operation overhead, so this alone makes an attempt about 1.2 times
    # faster, with the same grasps (benchmarks/bench_plan_overhead.py).
    with single_thread(), torch.inference_mode():
        return _run(params, samples, reach, heatmap, obj, hand, finger, seed, progress, traced)


def _run(
    params: PlanParams,
    samples: ApproachSamples,
    reach: ReachMap,
    heatmap: Heatmap,
    obj: ObjectModel,
    hand: HandModel,
    finger: str,
    seed: int,
    progress: Callable[[float, str], None] | None,
    traced: bool = True,
) -> Grasps:
    report = progress or (lambda fraction, what: None)
    weights = params.energy_weights(hand)
    holding_free = free_holding_fingers(params, hand, finger)
    scores = check_inputs(samples, reach, heatmap, obj, hand, finger, params.omega)
    t_start = time.perf_counter()
    gen = torch.Generator().manual_seed(int(seed))
    bounds = np.asarray(obj.mesh.bounds, dtype=np.float64)
    center = 0.5 * (bounds[0] + bounds[1])
    radius = float(np.linalg.norm(np.asarray(obj.mesh.vertices) - center, axis=1).max())
    palm = PalmEnergyParams(params.omega, params.max_energy, params.palm_score_gain)

    # The search runs in float32 (positions to about a micrometre), finishing in the hand's dtype.
    hand32 = HandModel(hand.meta, device=hand.device, dtype=torch.float32)
    space = GraspSpace.build(hand, center, finger, params.free_functional_finger, holding_free)
    space32 = space.with_hand(hand32)
    energy32 = GraspEnergy(hand32, samples, scores, finger, weights, palm, params.self_collision)

    tracking = params.track_functional > 0 and bool(space32.finger_dofs)
    tracker = FunctionalTracker(space32, finger, obj, params.track_functional) if tracking else None
    evaluate = state_evaluator(space32, energy32, params.penetration_tolerance, tracker)
    if traced:
        # Its only branch on the batch's shape: forward kinematics turns hinges one of two ways by batch size.
        evaluate = TracedBatch(evaluate, shape_class=lambda x: x.shape[0] > MATMUL_BATCH)

    energy64 = GraspEnergy(hand, samples, scores, finger, weights, palm, params.self_collision)
    friction = obj.friction if params.friction is None else params.friction
    # Finishing in the hand's dtype.
    task = FinishTask(hand, energy64, finger, params, obj.functional_point, obj.function_direction, center, radius,
                      friction)

    def distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return state_distance(a, b, radius)

    def attempts(A: int, span: tuple[float, float]) -> AttemptBatch:
        """``A`` attempts, batched: annealing, then the best distinct states of each finished."""
        t0 = time.perf_counter()
        C = params.chains
        x0 = start_states(space, params, samples, reach, scores, A * C, gen).to(torch.float32)
        lo, width = span
        chains: ChainResult = run_chains(
            x0, space32.variables, params.schedule, evaluate, gen, distance,
            candidates=params.candidates, round_factor=params.round_factor, best_size=params.best_list,
            threshold=params.distinct_distance, progress=lambda f: report(lo + 0.9 * width * f, "annealing"),
            groups=torch.arange(A).repeat_interleave(C), resample_every=params.resample_every,
        )
        t_anneal = time.perf_counter() - t0
        report(lo + 0.9 * width, "auto-grasp")
        # The best distinct states of each attempt, then finishing in the hand's dtype.
        L, D = params.best_list, len(space.variables)
        best_states = chains.best_states.reshape(A, C * L, D).to(hand.dtype)
        best_energies = chains.best_energies.reshape(A, C * L).to(hand.dtype)
        best_steps = chains.best_steps.reshape(A, C * L)
        rows, attempt_of, planned, found = [], [], [], []
        for a in range(A):
            k = max(params.best_k, params.finish_k)
            idx = select_distinct(best_states[a], best_energies[a], k, distance, params.distinct_distance)
            rows.append(best_states[a][idx])
            attempt_of += [a] * len(idx)
            planned.append(best_energies[a][idx])
            found.append(best_steps[a][idx])
        states = torch.cat(rows)
        if states.shape[0] == 0:
            raise StageInputError(
                f"no chain of {obj.name!r} x {hand.name!r} ever reached a collision-free state: "
                "raise plan.steps or plan.penetration_tolerance"
            )
        T, _, q = space.decode(states)
        attempt = np.asarray(attempt_of, dtype=np.int64)
        done = finish(task, T, q, gen, groups=attempt)
        return AttemptBatch(
            done, attempt, torch.cat(planned).cpu().numpy(), torch.cat(found).cpu().numpy(),
            chains.trace_energy.reshape(A, C, -1).cpu().numpy().astype(np.float32), chains.trace_round.cpu().numpy(),
            chains.legal_proposals, chains.proposals, t_anneal,
        )

    # The extra attempts run only when no attempt of the first batch found a functional grasp.
    A0, A1 = params.attempts, params.extra_attempts
    share = A0 / (A0 + A1)
    batches = [attempts(A0, (0.0, share if A1 else 1.0))]
    if A1 and not ranked(batches[0].done, batches[0].attempt, A0, params)[2].any():
        batches.append(attempts(A1, (share, 1.0 - share)))
    batch = AttemptBatch.concatenate(batches)
    done, attempt, A = batch.done, batch.attempt, len(batch.trace_energy)
    seconds = time.perf_counter() - t_start

    functional_ok = done.pad_on_part(params)
    force_closure = done.epsilon_holding > 0
    success = done.usable(params) & force_closure
    order, rank_arr, attempt_success = ranked(done, attempt, A, params)
    pick = lambda arr: np.asarray(arr)[order]  # noqa: E731
    eigen = hand.eigen_from_dofs(torch.as_tensor(done.dofs, dtype=hand.dtype, device=hand.device))
    report(1.0, "done")
    return Grasps(
        T_object_palm=pick(done.T_object_palm),
        joints=pick(done.joints),
        dofs=pick(done.dofs),
        eigen=pick(eigen.cpu().numpy()),
        energy=pick(done.terms["energy"]),
        energy_contact=pick(done.terms["contact"]),
        energy_functional=pick(done.terms["functional"]),
        energy_palm=pick(done.terms["palm"]),
        energy_planned=pick(batch.planned),
        step_found=pick(batch.found),
        functional_distance=pick(done.functional_distance),
        functional_angle=pick(done.functional_angle),
        penetration=pick(done.terms["penetration"]),
        contact_count=pick(done.contact_count),
        epsilon=pick(done.epsilon),
        volume=pick(done.volume),
        epsilon_holding=pick(done.epsilon_holding),
        volume_holding=pick(done.volume_holding),
        functional_ok=pick(functional_ok),
        force_closure=pick(force_closure),
        success=pick(success),
        attempt=pick(attempt),
        rank=rank_arr,
        attempt_success=attempt_success,
        trace_energy=batch.trace_energy,
        trace_round=batch.trace_round,
        joint_names=list(hand.joint_names),
        dof_names=list(hand.dof_names),
        eigen_names=list(hand.eigen_names),
        variable_names=list(space.variables.names),
        finger=finger,
        object_name=obj.name,
        object_hash=obj.content_hash(),
        hand_name=hand.name,
        weights=dict(weights.__dict__),
        attempts=A,
        extra_attempts=len(batch.trace_energy) - params.attempts,
        chains=params.chains,
        steps=params.steps,
        legal_steps=params.schedule.legal_steps,
        seeded=params.seed_from_reach,
        free_functional_finger=params.free_functional_finger,
        legal_fraction=batch.legal_proposals / max(1, batch.proposals),
        seconds_annealing=batch.seconds_annealing,
        seconds_per_attempt=seconds / A,
    )
