"""The planner's evaluation of states (stages/state_evaluation.py): collision against the SDF grid and between
fingers by brute force, and the annealer never keeping a state in collision (re-checked in float64)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch
from conftest import hand_of

from stages import grasp_space, plan, state_evaluation
from stages.grasp_energy import EnergyWeights, PalmEnergyParams
from stages.hand_model import HandModel
from stages.object_geometry import SDFGrid

f64 = torch.float64



def test_collider_matches_the_sdf_grid(box_case: dict[str, Any]) -> None:
    hand, samples = box_case["hand"], box_case["samples"]
    energy = state_evaluation.GraspEnergy(hand, samples, box_case["heatmap"].point_refined, "ff", EnergyWeights(0.75, 0.2, 0.05),
                                          PalmEnergyParams(), self_collision=True)
    grid = SDFGrid(samples.sdf_values, samples.sdf_origin, samples.sdf_spacing)
    gen = torch.Generator().manual_seed(3)
    x = (torch.rand(2000, 3, generator=gen, dtype=f64) - 0.5) * torch.tensor([0.1, 0.1, 0.2], dtype=f64)
    assert torch.allclose(energy.collider.distance(x), grid(x)[0], atol=1e-9)
    # Penetration of whole hands, from placements on the box with random postures.
    space = grasp_space.GraspSpace.build(hand, np.zeros(3), "ff", True)
    states = plan.start_states(space, plan.PlanParams(seed_from_reach=False), samples, box_case["reach"],
                               box_case["heatmap"].point_refined, 64, gen)
    states[:, 6:] = space.variables.uniform((64,), gen)[:, 6:]
    T, _, q = space.decode(states)
    d, _ = grid(hand.spheres(q, T))
    expected = (hand.sphere_radius - d).amax(-1)
    terms = energy(q, T)
    assert torch.allclose(terms.penetration, expected, atol=1e-9)
    assert 0 < int((expected > 0.0015).sum()) < 64  # some placements collide, some do not


def test_self_collision_between_fingers() -> None:
    hand = hand_of("shadow")
    energy_terms = []
    for spread in (0.0, -0.349):
        a = torch.clamp(torch.zeros(hand.n_dof, dtype=f64), hand.a_lower, hand.a_upper)
        a[hand.dof_names.index("FFJ4")] = -spread  # index toward the middle finger
        a[hand.dof_names.index("MFJ4")] = spread  # middle toward the index
        q = hand.joints_from_dofs(a).unsqueeze(0)
        poses = hand.forward(q, torch.eye(4, dtype=f64).unsqueeze(0))
        samples = sample_free_space()
        c = state_evaluation.Collider(hand, samples, self_collision=True)
        energy_terms.append(float(c.self_overlap(poses)))
        # Reference: brute force over every pair of spheres on different fingers.
        centers = hand.spheres(q)[0]
        fingers = c.finger_of_sphere
        dist = torch.cdist(centers, centers) - (hand.sphere_radius[:, None] + hand.sphere_radius[None, :])
        cross = (fingers[:, None] != fingers[None, :]) & (fingers[:, None] >= 0) & (fingers[None, :] >= 0)
        brute = float((-dist[cross]).max())
        assert energy_terms[-1] <= brute + 1e-9  # the planner checks a subset of the spheres
        assert (energy_terms[-1] > 0) == (brute > 0.003)
    assert energy_terms[0] <= 0 < energy_terms[1]


@pytest.mark.parametrize("name", ["shadow", "barrett"])
def test_self_overlap_is_the_deepest_overlap_of_the_checked_spheres(name: str) -> None:
    """At 64 random configurations the finger-against-finger overlap equals brute force over every pair of the
    checked spheres (hand.self_collision_spheres) that lie on different fingers."""
    hand = hand_of(name)
    gen = torch.Generator().manual_seed(0)
    a = hand.a_lower + (hand.a_upper - hand.a_lower) * torch.rand(64, hand.n_dof, generator=gen, dtype=f64)
    q = hand.joints_from_dofs(a)
    poses = hand.forward(q, torch.eye(4, dtype=f64).expand(64, 4, 4))
    overlap = state_evaluation.Collider(hand, sample_free_space(), self_collision=True).self_overlap(poses)
    s = hand.self_collision_spheres()
    centers, r, fingers = hand.spheres(q)[:, s], hand.sphere_radius[s], hand.sphere_fingers()[s]
    depth = (r[:, None] + r[None, :]) - torch.cdist(centers, centers)
    brute = torch.where(fingers[:, None] != fingers[None, :], depth, -torch.inf).amax(dim=(-2, -1))
    torch.testing.assert_close(overlap, brute, rtol=0, atol=1e-12)
    assert 0 < int((brute > 0).sum()) < 64  # random hands: some with fingers crossed, some apart
    assert not bool(state_evaluation.Collider(hand, sample_free_space(), self_collision=False).self_overlap(poses).any())


def sample_free_space() -> Any:
    """A sample-stage artifact of a tiny far-away object (the SDF grid is unused by self-collision)."""
    from stages.artifacts import ApproachSamples

    return ApproachSamples(
        points=np.zeros((1, 3)), normals=np.tile([0.0, 0.0, 1.0], (1, 1)), faces=np.zeros(1, dtype=np.int64),
        surface_points=np.zeros((1, 3)), surface_normals=np.tile([0.0, 0.0, 1.0], (1, 1)),
        surface_faces=np.zeros(1, dtype=np.int64), surface_functional=np.ones(1, dtype=bool),
        sdf_values=np.ones((2, 2, 2), dtype=np.float32), sdf_origin=np.full(3, 5.0), sdf_spacing=0.01,
        object_name="far", object_hash="far",
    )


def test_annealed_states_are_never_in_collision(box_case: dict[str, Any]) -> None:
    """The planner's own evaluation inside GraspIt's loop: every state a chain holds or keeps is legal,
    re-checked in float64 against the SDF grid over all spheres and all finger pairs."""
    from stages.annealing import run_chains

    c = box_case
    hand, samples = c["hand"], c["samples"]
    hand32 = HandModel(hand.meta, dtype=torch.float32)
    space = grasp_space.GraspSpace.build(hand, c["obj"].mesh.bounds.mean(0), "ff", True)
    energy32 = state_evaluation.GraspEnergy(hand32, samples, c["heatmap"].point_refined, "ff", EnergyWeights(0.75, 0.2, 0.05),
                                            PalmEnergyParams(), self_collision=True)
    tracker = state_evaluation.FunctionalTracker(space.with_hand(hand32), "ff", c["obj"], 3)
    tol = 0.0015
    evaluate = state_evaluation.state_evaluator(space.with_hand(hand32), energy32, tol, tracker)
    gen = torch.Generator().manual_seed(7)
    x0 = plan.start_states(space, plan.PlanParams(), samples, c["reach"], c["heatmap"].point_refined, 16, gen)
    res = run_chains(x0.float(), space.with_hand(hand32).variables, plan.PlanParams(steps=140).schedule, evaluate, gen,
                     lambda a, b: grasp_space.state_distance(a, b, 0.08), candidates=3)
    assert res.accepted > 0 and res.legal_proposals < res.proposals  # some neighbours were illegal
    kept = torch.cat([res.state[res.energy < 1e8], res.best_states[torch.isfinite(res.best_energies)]]).double()
    T, _, q = space.decode(kept)
    grid = SDFGrid(samples.sdf_values, samples.sdf_origin, samples.sdf_spacing)
    centers = hand.spheres(q, T)
    depth = (hand.sphere_radius - grid(centers)[0]).amax(-1)
    assert float(depth.max()) <= tol + 1e-5  # float32 planning vs this float64 check
    fingers = state_evaluation.Collider(hand, samples, True).finger_of_sphere
    cross = (fingers[:, None] != fingers[None, :]) & (fingers[:, None] >= 0) & (fingers[None, :] >= 0)
    overlap = (hand.sphere_radius[:, None] + hand.sphere_radius[None, :]) - torch.cdist(centers, centers)
    # The planner checks every other sphere of each finger link: overlaps of the full set stay small.
    assert float(overlap[:, cross].max()) <= tol + 0.003


def test_the_tracker_moves_the_functional_finger_only(box_case: dict[str, Any]) -> None:
    """With the thumb free too, the tracker's pad IK brings the index pad toward the button (plain forward
    kinematics) and leaves the wrist, the amplitudes and the thumb's variables as they were."""
    c = box_case
    hand = c["hand"]
    space = grasp_space.GraspSpace.build(hand, c["obj"].mesh.bounds.mean(0), "ff", True, ("th",))
    gen = torch.Generator().manual_seed(5)
    x = plan.start_states(space, plan.PlanParams(), c["samples"], c["reach"], c["heatmap"].point_refined, 16, gen)
    first, F = 6 + space.n_eigen, len(space.finger_dofs)
    v = space.variables
    # The index bent 0.2 rad off its reach solutions (the pad about 1 cm further off), the thumb anywhere.
    x[:, first : first + F] = torch.minimum(x[:, first : first + F] + 0.2, v.upper[first : first + F])
    x[:, first + F :] = v.uniform((16,), gen)[:, first + F :]
    y = state_evaluation.FunctionalTracker(space, "ff", c["obj"], 3)(x)
    assert torch.equal(y[:, :first], x[:, :first]) and torch.equal(y[:, first + F :], x[:, first + F :])
    point = torch.as_tensor(c["obj"].functional_point, dtype=f64)
    ff = hand.finger_index("ff")

    def pad_distance(states: torch.Tensor) -> torch.Tensor:
        T, _, q = space.decode(states)
        return torch.linalg.norm(hand.pads(q, T).position[:, ff] - point, dim=-1)

    # Back to within the meeting disc's reach of the point (the pad meets the part up to 1 cm from it).
    before, after = pad_distance(x), pad_distance(y)
    assert float(after.median()) < 0.7 * float(before.median()) and float(after.max()) < 0.012
