"""GraspIt's simulated annealing, batched over independent chains in torch.

This module holds the annealer of GraspIt's eigengrasp planner (Ciocarlie and
Allen; ``SimAnn`` in GraspIt) without anything grasp-specific: the cooling
schedule, the neighbour generator, the acceptance rule and the per-chain list of
best distinct states. :mod:`stages.plan` puts the grasp search space (:mod:`stages.grasp_space`) and the
evaluation of states (:mod:`stages.state_evaluation`) around it.

Schedule (Ingber's, GraspIt's defaults): a chain's step counter ``k`` starts at
``K0 = 30000`` and advances by one after every *legal* step (a neighbour that is
not in collision); both temperatures follow

    T(k) = T0 exp(-c k^(1/d)),   T0 = 1e6, c = 7, d = 8,

one (T_Y) scales the neighbour size, the other (T_H) the acceptance. Energies
are compared scaled by ``ERR_ADJ = 1e-6``: a worse state is accepted with
probability ``exp(ERR_ADJ (E_old - E_new) / T_H)``, so in energy units the
acceptance temperature is ``T_H / ERR_ADJ``, 9.3 at k = 30000 and 0.55 at
k = 70000. GraspIt's planner stops when the counter passes its step budget
(70,000 in the paper), i.e. after 40,000 legal steps.

Compression (:class:`Schedule`): a run of ``steps`` S < 70,000 spans the same
counter interval [K0, 70000] (the same temperatures) with a counter stride of
70000 / S per legal step, i.e. 40000 / stride legal steps; S = 70000 is GraspIt's
run exactly (stride 1).

Neighbours: every variable moves at once, ``v' = v + y * jump`` with Ingber's
heavy-tailed ``y = sign(u - 1/2) T ((1 + 1/T)^|2u - 1| - 1)`` in [-1, 1], u
uniform, T = T_Y. A value out of its range is redrawn (that variable only);
circular variables wrap by their range instead.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

#: GraspIt's default annealing parameters (``SimAnn::setParameters(ANNEAL_DEFAULT)``).
T0 = 1.0e6
COOLING_C = 7.0
COOLING_D = 8
K0 = 30000
ERR_ADJ = 1.0e-6
#: GraspIt's planner step budget in the paper; the counter ends here.
GRASPIT_STEPS = 70000
#: Redraws of an out-of-range variable before it is clamped (GraspIt gives up after 100 too).
MAX_REDRAWS = 100


def temperature(k: torch.Tensor | float, t0: float = T0, c: float = COOLING_C, d: float = COOLING_D) -> torch.Tensor:
    """Ingber's schedule ``T0 exp(-c k^(1/d))`` at step counter(s) ``k`` (any shape), GraspIt's units."""
    k = torch.as_tensor(k, dtype=torch.float64)
    return t0 * torch.exp(-c * k.pow(1.0 / d))


@dataclass(frozen=True)
class Schedule:
    """The step counter of a (possibly compressed) GraspIt run.

    Attributes:
        steps: the run's length in GraspIt's step count (GraspIt's ``maxSteps``; the paper: 70,000).
        k0: the counter's start (GraspIt: 30,000).
        k_end: the counter's end whose temperature the run reaches (GraspIt's 70,000 in the paper).
    """

    steps: int = GRASPIT_STEPS
    k0: int = K0
    k_end: int = GRASPIT_STEPS

    def __post_init__(self) -> None:
        assert self.steps >= 1 and self.k_end > self.k0 >= 0, "a schedule needs steps >= 1 and k_end > k0"

    @property
    def stride(self) -> float:
        """Counter increase per legal step: ``k_end / steps`` (1 for GraspIt's own run)."""
        return self.k_end / self.steps

    @property
    def legal_steps(self) -> int:
        """Legal steps of a chain: ``(k_end - k0) / stride`` rounded, at least 1 (40,000 for GraspIt's run)."""
        return max(1, round((self.k_end - self.k0) / self.stride))

    def counter(self, legal_steps_done: torch.Tensor) -> torch.Tensor:
        """GraspIt's step counter ``k`` (float64) after ``legal_steps_done`` legal steps (any shape)."""
        return self.k0 + legal_steps_done.to(torch.float64) * self.stride

    def energy_temperature(self, legal_steps_done: torch.Tensor) -> torch.Tensor:
        """Acceptance temperature in energy units, ``T_H(k) / ERR_ADJ``, after ``legal_steps_done`` steps."""
        return temperature(self.counter(legal_steps_done)) / ERR_ADJ


def ingber_step(T: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Ingber's neighbour distribution: ``sign(u - 1/2) T ((1 + 1/T)^|2u - 1| - 1)``, in [-1, 1].

    Args:
        T: neighbour temperature(s) T_Y, broadcastable against ``u``, > 0.
        u: uniform draws in [0, 1].

    Returns:
        y with the shape of the broadcast; |y| is log-uniform-like between about T and 1.
    """
    T = T.to(u.dtype)
    v = torch.abs(2.0 * u - 1.0)
    # T ((1 + 1/T)^v - 1), written with expm1/log1p so that tiny T stays accurate.
    y = T * torch.expm1(v * torch.log1p(1.0 / T))
    return torch.where(u < 0.5, -y, y)


@dataclass(frozen=True)
class SearchVariables:
    """Ranges of the annealed variables (D of them), GraspIt's ``SearchVariable`` set.

    Attributes:
        names: variable names (D).
        lower, upper: range (D,), in each variable's unit.
        jump: largest step (D,) (``mMaxJump``); a neighbour moves by ``y * jump``, |y| <= 1.
        circular: (D,) bool, the variable wraps by its range instead of being redrawn.
    """

    names: tuple[str, ...]
    lower: torch.Tensor
    upper: torch.Tensor
    jump: torch.Tensor
    circular: torch.Tensor

    def __post_init__(self) -> None:
        D = len(self.names)
        assert self.lower.shape == self.upper.shape == self.jump.shape == self.circular.shape == (D,)
        assert bool((self.upper > self.lower).all()), "every variable needs a non-empty range"
        assert bool((self.jump > 0).all()), "every variable needs a positive jump"
        # Wrapping once must bring a circular variable back into range.
        assert bool((self.jump[self.circular] <= (self.upper - self.lower)[self.circular]).all())

    def __len__(self) -> int:
        return len(self.names)

    def uniform(self, shape: tuple[int, ...], generator: torch.Generator) -> torch.Tensor:
        """Uniform draws (*shape, D) over the ranges."""
        u = torch.rand(*shape, len(self), generator=generator, dtype=self.lower.dtype).to(self.lower.device)
        return self.lower + u * (self.upper - self.lower)


def neighbour(
    state: torch.Tensor,
    T_Y: torch.Tensor,
    variables: SearchVariables,
    generator: torch.Generator,
    max_redraws: int = MAX_REDRAWS,
) -> torch.Tensor:
    """GraspIt's ``stateNeighbor``: every variable moves by ``y * jump`` at once.

    Args:
        state: current states (B, D), inside the ranges.
        T_Y: neighbour temperature (B,) (GraspIt's units, not divided by ERR_ADJ).
        variables: ranges and jumps.
        generator: the random source (CPU generator).
        max_redraws: redraws of an out-of-range non-circular value; after them it is clamped.

    Returns:
        Neighbour states (B, D), inside the ranges; circular variables wrapped.
    """
    lo, hi, jump, circ = variables.lower, variables.upper, variables.jump, variables.circular
    span = hi - lo
    T = T_Y.to(state.dtype).unsqueeze(-1)
    out = state.clone()
    todo = torch.ones_like(state, dtype=torch.bool)
    for _ in range(max_redraws):
        u = torch.rand(state.shape, generator=generator, dtype=state.dtype).to(state.device)
        v = state + ingber_step(T, u) * jump
        v = torch.where(circ & (v > hi), v - span, v)
        v = torch.where(circ & (v < lo), v + span, v)
        out = torch.where(todo, v, out)
        todo = todo & ((out > hi) | (out < lo))
        if not bool(todo.any()):
            break
    return torch.maximum(torch.minimum(out, hi), lo)


def accept(
    e_old: torch.Tensor, e_new: torch.Tensor, T_H: torch.Tensor, u: torch.Tensor, err_adj: float = ERR_ADJ
) -> torch.Tensor:
    """GraspIt's acceptance: always when better, else with ``exp(err_adj (e_old - e_new) / T_H)`` > u.

    Args:
        e_old, e_new: energies (B,) of the current and the proposed state.
        T_H: acceptance temperature (B,), GraspIt's units (not divided by ERR_ADJ).
        u: uniform draws (B,) in [0, 1).
        err_adj: GraspIt's energy scale ERR_ADJ.

    Returns:
        (B,) bool, the chain jumps to the proposal.
    """
    better = e_new < e_old
    p = torch.exp(torch.clamp(err_adj * (e_old - e_new) / T_H.to(e_old.dtype), max=0.0))
    return better | (p > u)


class BestList:
    """Per-chain lists of the lowest-energy distinct states (GraspIt's ``mBestList``), batched.

    A state enters its chain's list when the chain jumped to it and it is better than the
    list's worst (or the list is not full). GraspIt's uniqueness rule
    (``addToListOfUniqueSolutions``): if an entry closer than ``threshold`` (by ``distance``)
    is at least as good, the state is dropped; otherwise every closer entry is removed and
    the state is added. Empty slots hold energy +inf.

    Attributes:
        states: (C, L, D) stored states. energies: (C, L). steps: (C, L) counter at entry.
    """

    def __init__(
        self,
        chains: int,
        size: int,
        dim: int,
        distance: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
        threshold: float,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str = "cpu",
    ) -> None:
        """Empty lists of ``size`` entries for ``chains`` chains of ``dim`` variables.

        ``distance(a (C, 1, D), b (C, L, D)) -> (C, L)`` is GraspIt's state distance.
        """
        self.states = torch.zeros(chains, size, dim, dtype=dtype, device=device)
        self.energies = torch.full((chains, size), math.inf, dtype=dtype, device=device)
        self.steps = torch.zeros(chains, size, dtype=torch.float64, device=device)
        self.distance = distance
        self.threshold = threshold

    def insert(self, state: torch.Tensor, energy: torch.Tensor, jumped: torch.Tensor, step: torch.Tensor) -> None:
        """Offer each chain's new current state (C, D) with ``energy`` (C,) where ``jumped`` (C,) is True."""
        worst, worst_slot = self.energies.max(dim=1)
        offer = jumped & (energy < worst)  # an empty slot holds +inf, so "not full" passes too
        if not bool(offer.any()):
            return
        d = self.distance(state.unsqueeze(1), self.states)  # (C, L)
        close = (d < self.threshold) & torch.isfinite(self.energies)
        blocked = (close & (self.energies <= energy.unsqueeze(1))).any(dim=1)
        add = offer & ~blocked
        # Remove the close (worse) entries of the chains that add, then fill the worst slot.
        removed = close & add.unsqueeze(1)
        self.energies = torch.where(removed, torch.full_like(self.energies, math.inf), self.energies)
        _, slot = self.energies.max(dim=1)
        slot = torch.where(removed.any(dim=1), slot, worst_slot)
        rows = torch.nonzero(add).flatten()
        self.states[rows, slot[rows]] = state[rows].to(self.states.dtype)
        self.energies[rows, slot[rows]] = energy[rows].to(self.energies.dtype)
        self.steps[rows, slot[rows]] = step[rows].to(torch.float64)

    def sorted(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Entries by increasing energy: states (C, L, D), energies (C, L) (+inf: empty), steps (C, L)."""
        order = torch.argsort(self.energies, dim=1)
        idx = order.unsqueeze(-1).expand_as(self.states)
        return (
            torch.gather(self.states, 1, idx),
            torch.gather(self.energies, 1, order),
            torch.gather(self.steps, 1, order),
        )


def select_distinct(
    states: torch.Tensor,
    energies: torch.Tensor,
    k: int,
    distance: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    threshold: float,
) -> torch.Tensor:
    """Indices of up to ``k`` lowest-energy states, no two closer than ``threshold``.

    Args:
        states: (M, D) candidates. energies: (M,), +inf for empty entries (never chosen).
        k: how many to return.
        distance: ``distance(a (M, 1, D), b (1, M, D)) -> (M, M)``-compatible state distance.
        threshold: GraspIt's distinctness distance.

    Returns:
        (<= k,) long indices into ``states``, by increasing energy.
    """
    order = torch.argsort(energies)
    order = order[torch.isfinite(energies[order])]
    if order.numel() == 0:
        return order
    cand = states[order]
    d = distance(cand.unsqueeze(1), cand.unsqueeze(0))  # (M, M)
    chosen: list[int] = []
    for i in range(len(order)):
        if all(float(d[i, j]) >= threshold for j in chosen):
            chosen.append(i)
            if len(chosen) == k:
                break
    return order[torch.as_tensor(chosen, dtype=torch.long, device=order.device)]


#: GraspIt's energy of a chain's start state (``SimAnnPlanner::resetParameters``): the first legal
#: neighbour is always accepted.
START_ENERGY = 1.0e8

#: Evaluates states (M, D) -> (legal (M,) bool, energy (M,), states (M, D)): the states evaluated, which
#: may be the candidates projected onto a constraint (the chain then moves to the projected state).
Evaluate = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]


@dataclass(frozen=True)
class ChainResult:
    """What a population of annealing chains ended with (N chains, L best-list slots, D variables).

    Attributes:
        state: (N, D) final current states. energy: (N,) their energies (START_ENERGY: never moved).
        best_states: (N, L, D) each chain's best list by increasing energy; best_energies (N, L),
            +inf in empty slots; best_steps (N, L) the counter k at which each entered.
        steps_done: (N,) legal steps each chain made (the schedule's ``legal_steps`` unless the
            round budget ran out first).
        rounds: rounds run (each draws ``candidates`` neighbours for every unfinished chain).
        proposals: neighbours evaluated; legal_proposals: of them legal.
        accepted: jumps made, over all chains.
        trace_energy: (N, P) float32 current energy at P trace rounds (NaN before a chain's first jump).
        trace_round: (P,) the rounds traced.
    """

    state: torch.Tensor
    energy: torch.Tensor
    best_states: torch.Tensor
    best_energies: torch.Tensor
    best_steps: torch.Tensor
    steps_done: torch.Tensor
    rounds: int
    proposals: int
    legal_proposals: int
    accepted: int
    trace_energy: torch.Tensor
    trace_round: torch.Tensor


def resample(
    state: torch.Tensor, energy: torch.Tensor, groups: torch.Tensor | None, generator: torch.Generator
) -> None:
    """In place: in each group, chains of the worse half (by energy) copy a random chain of the better half."""
    N = state.shape[0]
    groups = torch.zeros(N, dtype=torch.long, device=state.device) if groups is None else groups
    for g in torch.unique(groups).tolist():
        members = torch.nonzero(groups == g).flatten()
        n = members.numel()
        if n < 2:
            continue
        order = members[torch.argsort(energy[members])]
        good, bad = order[: n // 2], order[n - n // 2 :]
        src = good[torch.randint(0, good.numel(), (bad.numel(),), generator=generator).to(state.device)]
        state[bad] = state[src]
        energy[bad] = energy[src]


def run_chains(
    initial: torch.Tensor,
    variables: SearchVariables,
    schedule: Schedule,
    evaluate: Evaluate,
    generator: torch.Generator,
    distance: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    *,
    candidates: int = 2,
    round_factor: float = 2.0,
    best_size: int = 20,
    threshold: float = 0.2,
    trace_points: int = 100,
    groups: torch.Tensor | None = None,
    resample_every: int = 0,
    progress: Callable[[float], None] | None = None,
) -> ChainResult:
    """Advance N independent GraspIt annealing chains together until each made its legal steps.

    Per round, every unfinished chain draws ``candidates`` neighbours of its current state at
    its own temperature T_Y(k) and takes the first legal one (GraspIt redraws an illegal
    neighbour; drawing several at once and taking the first legal one is the same sequence of
    draws). A chain with no legal candidate neither moves nor advances its counter (GraspIt:
    "the temperature does not advance"). With a legal one, it jumps by :func:`accept` at
    T_H(k), its counter advances, and an accepted state is offered to its :class:`BestList`.
    Chains stop after ``schedule.legal_steps`` legal steps; all stop after
    ``ceil(round_factor * legal_steps)`` rounds at the latest (a chain stuck in a corner of
    collisions may end short of the schedule's end; ``steps_done`` says how far each got).

    Args:
        initial: (N, D) start states inside the ranges (they need not be legal, and are
            never evaluated: their energy is START_ENERGY, as in GraspIt).
        variables: ranges, jumps and circular flags of the D variables.
        schedule: the (compressed) GraspIt schedule.
        evaluate: states (M, D) -> (legal (M,), energy (M,), states (M, D)); the returned states are
            the ones evaluated (the candidates themselves, or their projection onto a constraint,
            which must stay inside the ranges).
        generator: random source.
        distance: GraspIt's state distance, ``(C, 1, D), (C, L, D) -> (C, L)``.
        candidates: neighbours drawn per chain and round (>= 1).
        round_factor: round budget in units of ``legal_steps``.
        best_size: best-list length per chain (GraspIt: 20).
        threshold: best-list distinctness distance (GraspIt: 0.2).
        trace_points: most rounds kept in the energy trace.
        groups: (N,) long group (attempt) of each chain; chains of a group form one population.
        resample_every: every this many rounds (0: never), in each group the chains whose
            current energy is in the worse half take over the state of a chain of the better
            half (its energy and best list stay their own; their step counters are kept), so the
            population concentrates on its best basins. GraspIt has one chain and no such step.
        progress: optional callback with the fraction of legal steps done.
    """
    N, D = initial.shape
    dev, dt = initial.device, initial.dtype
    n_legal = schedule.legal_steps
    max_rounds = max(1, math.ceil(round_factor * n_legal))
    state = initial.clone()
    energy = torch.full((N,), START_ENERGY, dtype=dt, device=dev)
    steps = torch.zeros(N, dtype=torch.long, device=dev)
    best = BestList(N, best_size, D, distance, threshold, dtype=dt, device=dev)
    trace_every = max(1, math.ceil(min(max_rounds, n_legal * 2) / max(1, trace_points)))
    trace_e: list[torch.Tensor] = []
    trace_r: list[int] = []
    proposals = legal_proposals = accepted = 0
    rounds = 0
    for rounds in range(1, max_rounds + 1):  # noqa: B007 (rounds is reported)
        active = torch.nonzero(steps < n_legal).flatten()
        if active.numel() == 0:
            rounds -= 1
            break
        na = active.numel()
        k = schedule.counter(steps[active])
        T = temperature(k)
        cand = neighbour(state[active].repeat(candidates, 1), T.repeat(candidates), variables, generator)
        legal, e_new, cand = evaluate(cand)
        proposals += cand.shape[0]
        legal_proposals += int(legal.sum())
        legal = legal.reshape(candidates, na)
        first = torch.argmax(legal.to(torch.int8), dim=0)  # index of the first legal candidate
        any_legal = legal.any(dim=0)
        pick = first * na + torch.arange(na, device=dev)
        new_state, new_energy = cand[pick], e_new[pick].to(dt)
        u = torch.rand(na, generator=generator, dtype=torch.float64).to(dev)
        jump = any_legal & accept(energy[active].to(torch.float64), new_energy.to(torch.float64), T, u)
        rows = active[jump]
        state[rows] = new_state[jump]
        energy[rows] = new_energy[jump]
        accepted += int(jump.sum())
        steps[active[any_legal]] += 1
        jumped = torch.zeros(N, dtype=torch.bool, device=dev)
        jumped[rows] = True
        best.insert(state, energy, jumped, schedule.counter(steps))
        if resample_every and rounds % resample_every == 0:
            resample(state, energy, groups, generator)
        if (rounds - 1) % trace_every == 0:
            e = energy.to(torch.float32).clone()
            e[e >= START_ENERGY] = float("nan")
            trace_e.append(e)
            trace_r.append(rounds)
        if progress is not None and rounds % 10 == 0:
            progress(float(steps.sum()) / (N * n_legal))
    best_states, best_energies, best_steps = best.sorted()
    return ChainResult(
        state=state,
        energy=energy,
        best_states=best_states,
        best_energies=best_energies,
        best_steps=best_steps,
        steps_done=steps,
        rounds=rounds,
        proposals=proposals,
        legal_proposals=legal_proposals,
        accepted=accepted,
        trace_energy=torch.stack(trace_e, dim=1) if trace_e else torch.zeros(N, 0),
        trace_round=torch.as_tensor(trace_r, dtype=torch.long),
    )
