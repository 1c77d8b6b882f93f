"""GraspIt's annealer (stages/annealing.py) against closed forms and hand-made populations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from stages.annealing import (
    ERR_ADJ,
    START_ENERGY,
    BestList,
    Schedule,
    SearchVariables,
    accept,
    ingber_step,
    neighbour,
    run_chains,
    select_distinct,
    temperature,
)


def variables(lower: list[float], upper: list[float], jump: list[float], circular: list[bool]) -> SearchVariables:
    t = lambda v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
    names = tuple(f"v{i}" for i in range(len(lower)))
    return SearchVariables(names, t(lower), t(upper), t(jump), torch.tensor(circular))


def euclid(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.linalg.norm(a - b, dim=-1)


@pytest.mark.parametrize("k", [30000, 70000])
def test_temperature_matches_the_closed_form(k: int) -> None:
    expected = 1.0e6 * math.exp(-7.0 * k ** (1.0 / 8.0))
    assert float(temperature(k)) == pytest.approx(expected, rel=1e-12)


def test_energy_temperatures_are_graspits() -> None:
    # REFERENCE.md section 3: in energy units the acceptance temperature falls from about 9.4
    # to 0.55 over GraspIt's 70,000-step run (its counter runs from 30,000 to 70,000).
    schedule = Schedule(steps=70000)
    start = float(schedule.energy_temperature(torch.tensor(0)))
    end = float(schedule.energy_temperature(torch.tensor(schedule.legal_steps)))
    assert 9.2 < start < 9.5
    assert 0.54 < end < 0.56


def test_compressed_schedule_spans_the_same_temperatures() -> None:
    paper, short = Schedule(steps=70000), Schedule(steps=700)
    assert paper.stride == 1.0 and paper.legal_steps == 40000
    assert short.stride == pytest.approx(100.0) and short.legal_steps == 400
    for s in (paper, short):
        assert float(s.counter(torch.tensor(0))) == 30000
        assert float(s.counter(torch.tensor(s.legal_steps))) == pytest.approx(70000)


def test_ingber_step_closed_form_values_and_distribution() -> None:
    T = torch.tensor(1e-3, dtype=torch.float64)
    u = torch.tensor([0.0, 0.25, 0.5, 0.75, 1.0], dtype=torch.float64)
    y = ingber_step(T, u)
    mid = 1e-3 * ((1 + 1e3) ** 0.5 - 1)
    assert torch.allclose(y, torch.tensor([-1.0, -mid, 0.0, mid, 1.0], dtype=torch.float64), rtol=1e-12, atol=1e-15)
    # |y| has CDF log(1 + x / T) / log(1 + 1 / T) (the inverse of the generator): compare empirically.
    gen = torch.Generator().manual_seed(1)
    draws = ingber_step(T, torch.rand(200000, generator=gen, dtype=torch.float64)).abs()
    for x in (1e-4, 1e-3, 1e-2, 1e-1, 0.5):
        cdf = math.log(1 + x / 1e-3) / math.log(1 + 1e3)
        assert float((draws <= x).double().mean()) == pytest.approx(cdf, abs=0.005)


def test_neighbours_stay_in_range_redraw_and_wrap() -> None:
    v = variables([0.0, -math.pi], [1.0, math.pi], [1.0, math.pi / 2], [False, True])
    n = 20000
    state = torch.tensor([[1.0, math.pi - 0.1]], dtype=torch.float64).expand(n, 2).clone()
    out = neighbour(state, torch.full((n,), 1.0, dtype=torch.float64), v, torch.Generator().manual_seed(0))
    assert bool(((out >= v.lower) & (out <= v.upper)).all())
    # Redrawn, not clamped: no mass piles up at the bound the state sits on.
    assert int((out[:, 0] == 1.0).sum()) == 0
    assert float(out[:, 0].min()) < 0.05  # and large steps down do happen
    # From pi - 0.1 a step of at most pi / 2 can only reach negative values by wrapping past pi.
    wrapped = out[:, 1] < 0
    assert 0.05 < float(wrapped.double().mean()) < 0.5
    assert float(out[wrapped, 1].max()) <= -math.pi + math.pi / 2 - 0.1 + 1e-9


def test_neighbour_steps_scale_with_the_jump_and_temperature() -> None:
    v = variables([-10.0, -10.0], [10.0, 10.0], [0.1, 1.0], [False, False])
    gen = torch.Generator().manual_seed(2)
    state = torch.zeros(50000, 2, dtype=torch.float64)
    hot = (neighbour(state, torch.full((50000,), 1e-2, dtype=torch.float64), v, gen) - state).abs()
    cold = (neighbour(state, torch.full((50000,), 1e-6, dtype=torch.float64), v, gen) - state).abs()
    assert float(hot[:, 0].max()) <= 0.1 and float(hot[:, 1].max()) <= 1.0
    assert float(hot[:, 1].median()) == pytest.approx(10 * float(hot[:, 0].median()), rel=0.1)
    # Median |y| is T ((1 + 1/T)^0.5 - 1), about sqrt(T): 100x smaller at T = 1e-6 than 1e-2.
    assert float(cold[:, 1].median()) == pytest.approx(1e-6 * ((1 + 1e6) ** 0.5 - 1), rel=0.05)


def test_acceptance_probability_is_metropolis_with_err_adj() -> None:
    n = 200000
    gen = torch.Generator().manual_seed(3)
    u = torch.rand(n, generator=gen, dtype=torch.float64)
    T_H = torch.full((n,), 5e-6, dtype=torch.float64)  # 5 in energy units
    e_old = torch.zeros(n, dtype=torch.float64)
    worse = accept(e_old, torch.full((n,), 3.0, dtype=torch.float64), T_H, u)
    assert float(worse.double().mean()) == pytest.approx(math.exp(-ERR_ADJ * 3.0 / 5e-6), abs=0.005)
    assert bool(accept(e_old, torch.full((n,), -1e-9, dtype=torch.float64), T_H, u).all())


def test_best_list_keeps_distinct_lowest_states() -> None:
    best = BestList(chains=1, size=3, dim=1, distance=euclid, threshold=0.5)
    jumped = torch.tensor([True])

    def offer(x: float, e: float) -> None:
        best.insert(torch.tensor([[x]], dtype=torch.float64), torch.tensor([e], dtype=torch.float64), jumped,
                    torch.tensor([0.0]))

    offer(0.0, 10.0)
    offer(0.2, 12.0)  # close to 0.0 and worse: dropped
    offer(5.0, 8.0)
    offer(0.3, 7.0)  # close to 0.0 and better: replaces it
    offer(9.0, 9.0)
    offer(20.0, 11.0)  # list full and worse than its worst (9): dropped
    offer(15.0, 1.0)  # better than the worst: the worst (9.0 at x = 9) goes
    states, energies, _ = best.sorted()
    assert energies[0].tolist() == [1.0, 7.0, 8.0]
    assert states[0, :, 0].tolist() == [15.0, 0.3, 5.0]
    # Not jumped: never offered.
    best.insert(torch.tensor([[30.0]], dtype=torch.float64), torch.tensor([0.0], dtype=torch.float64),
                torch.tensor([False]), torch.tensor([0.0]))
    assert best.sorted()[1][0].tolist() == [1.0, 7.0, 8.0]


def test_select_distinct_skips_close_states() -> None:
    states = torch.tensor([[0.0], [0.1], [1.0], [1.05], [3.0]], dtype=torch.float64)
    energies = torch.tensor([1.0, 0.5, 2.0, 3.0, math.inf], dtype=torch.float64)
    idx = select_distinct(states, energies, k=5, distance=euclid, threshold=0.2)
    assert idx.tolist() == [1, 2]  # 0.0 is close to 0.1 (better), 1.05 close to 1.0, 3.0 is empty


def quadratic(legal_region: bool) -> tuple[SearchVariables, object, list[torch.Tensor]]:
    """A 2-D bowl with its minimum at (0.3, -0.2), E in energy units; the band x0 in (0.1, 0.2) is illegal."""
    v = variables([-1.0, -1.0], [1.0, 1.0], [0.5, 0.5], [False, False])
    seen: list[torch.Tensor] = []

    def evaluate(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        legal = ~((x[:, 0] > 0.1) & (x[:, 0] < 0.2)) if legal_region else torch.ones(len(x), dtype=torch.bool)
        seen.append(x[~legal].clone())
        return legal, 200.0 * ((x[:, 0] - 0.3) ** 2 + (x[:, 1] + 0.2) ** 2), x

    return v, evaluate, seen


def test_chains_never_accept_states_in_collision_and_find_the_minimum() -> None:
    v, evaluate, seen = quadratic(legal_region=True)
    gen = torch.Generator().manual_seed(4)
    x0 = torch.tensor([[-0.8, 0.8]], dtype=torch.float64).repeat(16, 1)  # left of the illegal band
    res = run_chains(x0, v, Schedule(steps=3500), evaluate, gen, euclid, best_size=5, threshold=0.05)
    illegal = torch.cat(seen)
    assert illegal.shape[0] > 0  # the band was proposed, and refused
    kept = torch.cat([res.state, res.best_states[torch.isfinite(res.best_energies)]])
    assert not bool(((kept[:, 0] > 0.1) & (kept[:, 0] < 0.2)).any())
    # The minimum lies beyond the band: chains jumped over it and found it.
    assert float(res.best_energies[:, 0].min()) < 0.05
    assert bool((res.steps_done == Schedule(steps=3500).legal_steps).all())


def test_illegal_neighbours_do_not_advance_the_counter() -> None:
    v = variables([-1.0], [1.0], [0.5], [False])

    def nothing_legal(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return torch.zeros(len(x), dtype=torch.bool), torch.zeros(len(x), dtype=torch.float64), x

    x0 = torch.zeros(4, 1, dtype=torch.float64)
    res = run_chains(x0, v, Schedule(steps=70), nothing_legal, torch.Generator().manual_seed(5), euclid)
    assert bool((res.steps_done == 0).all())
    assert torch.equal(res.state, x0)
    assert bool((res.energy == START_ENERGY).all())
    assert not bool(torch.isfinite(res.best_energies).any())
    assert res.legal_proposals == 0 and res.rounds > 0


def test_resampling_moves_the_worse_half_onto_the_better() -> None:
    from stages.annealing import resample

    state = torch.arange(8, dtype=torch.float64).unsqueeze(-1)
    energy = torch.tensor([5.0, 1.0, 7.0, 3.0, 0.0, 9.0, 2.0, 4.0], dtype=torch.float64)
    groups = torch.tensor([0, 0, 0, 0, 1, 1, 1, 1])
    resample(state, energy, groups, torch.Generator().manual_seed(6))
    # Group 0: energies 5, 1, 7, 3 -> chains 0 and 2 take chain 1's or 3's state; group 1 likewise.
    assert set(state[[0, 2], 0].tolist()) <= {1.0, 3.0}
    assert set(state[[5, 7], 0].tolist()) <= {4.0, 6.0}
    assert state[[1, 3, 4, 6], 0].tolist() == [1.0, 3.0, 4.0, 6.0]
    assert np.allclose(energy.numpy()[[0, 2]], [1.0 if s == 1.0 else 3.0 for s in state[[0, 2], 0].tolist()])
