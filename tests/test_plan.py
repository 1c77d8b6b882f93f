"""The plan stage (stages/plan.py): search space, legality, finishing, errors, and planning a test object.

References: scipy's rotations for the axis-angle space, the SDF grid and hand model for
collision and contact checks (computed here independently of the planner's own batched
path), and a box whose top face carries a button, planned from its own heatmap.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import trimesh
from conftest import mujoco_finger_overlap, run
from scipy.spatial.transform import Rotation

from pipeline.config import compose
from pipeline.store import ArtifactStore
from stages import cluster, plan, reach, sample
from stages.artifacts import Grasps, Heatmap
from stages.errors import ConfigError, StageInputError
from stages.grasp_energy import EnergyWeights, PalmEnergyParams
from stages.hand_model import HandModel
from stages.kinematics import MATMUL_BATCH
from stages.object_geometry import SDFGrid
from stages.object_model import load_object
from stages.tracing import TracedBatch

f64 = torch.float64


def hand_of(name: str) -> HandModel:
    return HandModel.load(compose([f"+hand={name}"])["hand"]["metadata"])


def default_plan_cfg() -> dict[str, Any]:
    return dict(compose(["+object=drill", "+hand=shadow"])["plan"])


# --- config ---------------------------------------------------------------------------------------


def test_config_group_parses_and_paper_setting() -> None:
    p = plan.PlanParams.from_config(default_plan_cfg())
    assert p.weights is None and p.seed_from_reach
    paper = plan.PlanParams.from_config({**default_plan_cfg(), "steps": 70000, "chains": 1})
    assert paper.schedule.stride == 1.0 and paper.schedule.legal_steps == 40000
    assert p.schedule.k_end == paper.schedule.k_end  # the default spans the paper's temperatures


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"weights": {"alpha": 0.5, "beta": 0.6, "gamma": -0.1}}, "plan.weights.gamma = -0.1"),
        ({"weights": {"alpha": 0.5, "beta": 0.2, "gamma": 0.1}}, "sum to 0.8"),
        ({"steps": 0}, "plan.steps = 0"),
        ({"chains": 1.5}, "plan.chains = 1.5"),
        ({"rank": "best"}, "plan.rank = 'best'"),
        ({"seed_from_reach": "yes"}, "plan.seed_from_reach = 'yes'"),
        ({"temperature": 3}, "unknown key 'temperature'"),
    ],
)
def test_bad_config_values(change: dict[str, Any], needle: str) -> None:
    with pytest.raises(ConfigError, match=needle.replace(".", r"\.").replace("(", r"\(")):
        plan.PlanParams.from_config({**default_plan_cfg(), **change})


def test_hand_weights_are_the_papers() -> None:
    p = plan.PlanParams.from_config(default_plan_cfg())
    assert p.energy_weights(hand_of("shadow")) == EnergyWeights(0.75, 0.2, 0.05)
    assert p.energy_weights(hand_of("barrett")) == EnergyWeights(0.6, 0.35, 0.05)


# --- search space ---------------------------------------------------------------------------------


def test_axis_angle_rotations_match_scipy() -> None:
    rng = np.random.default_rng(0)
    theta, phi, alpha = rng.uniform(0, np.pi, 50), rng.uniform(-np.pi, np.pi, 50), rng.uniform(0, np.pi, 50)
    axis = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
    expected = Rotation.from_rotvec(axis * alpha[:, None]).as_matrix()
    R = plan.rotation_from_axis_angle(*(torch.as_tensor(v) for v in (theta, phi, alpha)))
    assert np.allclose(R.numpy(), expected, atol=1e-12)
    back = plan.axis_angle_from_rotation(expected)
    assert np.allclose(plan.rotation_from_axis_angle(*torch.as_tensor(back).unbind(-1)).numpy(), expected, atol=1e-10)
    assert (back[:, 0] >= 0).all() and (back[:, 0] <= np.pi).all() and (back[:, 2] <= np.pi + 1e-12).all()


def test_state_distance_is_graspits_rule() -> None:
    a = torch.tensor([0.0, 0.0, 0.0, 0.5, 0.2, 0.3], dtype=f64)
    b = a.clone()
    b[0] = 0.03
    assert float(plan.state_distance(a, b, object_radius=0.1)) == pytest.approx(0.3)
    c = a.clone()
    c[5] = 0.3 + 0.8  # the same axis, 0.8 rad further
    assert float(plan.state_distance(a, c, object_radius=0.1)) == pytest.approx(0.5 * 0.8 / math.pi)


@pytest.mark.parametrize("name", ["shadow", "barrett"])
def test_eigengrasp_map_round_trips(name: str) -> None:
    hand = hand_of(name)
    gen = torch.Generator().manual_seed(1)
    # Amplitudes small enough that no DOF reaches a limit (the map is then affine and invertible).
    e = 0.05 * (torch.rand(100, len(hand.eigen_names), generator=gen, dtype=f64) - 0.5)
    a = hand.dofs_from_eigen(e)
    assert bool(((a > hand.a_lower) & (a < hand.a_upper)).all())
    assert torch.allclose(hand.eigen_from_dofs(a), e, atol=1e-12)
    # Each amplitude range ends where the last of its DOF reaches a limit: beyond, nothing moves.
    lo, hi = plan.eigen_ranges(hand)
    for k in range(len(hand.eigen_names)):
        for end, out in ((lo[k], lo[k] - 0.5), (hi[k], hi[k] + 0.5)):
            x0, x1 = torch.zeros(len(hand.eigen_names), dtype=f64), torch.zeros(len(hand.eigen_names), dtype=f64)
            x0[k], x1[k] = end, out
            assert torch.allclose(hand.dofs_from_eigen(x0), hand.dofs_from_eigen(x1))


@pytest.mark.parametrize(("name", "finger", "free"), [("shadow", "ff", True), ("shadow", "th", False), ("barrett", "f1", True)])
def test_space_encode_decode_round_trips(name: str, finger: str, free: bool) -> None:
    hand = hand_of(name)
    center = np.array([0.01, -0.02, 0.05])
    space = plan.GraspSpace.build(hand, center, finger, free)
    gen = torch.Generator().manual_seed(2)
    x = space.variables.uniform((64,), gen)
    x[:, :3] *= 0.2
    x[:, 6 : 6 + space.n_eigen] = 0.05 * (torch.rand(64, space.n_eigen, generator=gen, dtype=f64) - 0.5)
    T, a, q = space.decode(x)
    assert torch.allclose(q, hand.joints_from_dofs(a))
    assert torch.allclose(T[:, :3, 3], x[:, :3] + torch.as_tensor(center))
    x2 = space.encode(T.numpy(), a.numpy())
    T2, a2, _ = space.decode(x2)
    assert torch.allclose(T2, T, atol=1e-10) and torch.allclose(a2, a, atol=1e-10)
    if free:
        assert space.finger_dofs == [hand.dof_names.index(n) for n in space.variables.names[6 + space.n_eigen :]
                                     for n in [n.removeprefix("dof:")]]
        assert "spread" not in [hand.dof_names[d] for d in space.finger_dofs]  # shared DOF stay eigengrasp-driven


# --- legality ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def box_case() -> dict[str, Any]:
    """A 4.5 x 4.5 x 14 cm box whose top face carries a button (the functional part), pressed down by the index."""
    return make_box_case(Path(__import__("tempfile").mkdtemp()) / "tall_box.stl")


BUTTON = {"box": {"center": [0.0, 0.0, 0.07], "half_extents": [0.008, 0.008, 0.003]}}


def box_spec(mesh: Path) -> dict[str, Any]:
    return {
        "name": "button_box",
        "mesh": {"source": "file", "path": str(mesh), "scale": 1.0},
        "functional_part": BUTTON,
        "function_direction": [0.0, 0.0, -1.0],
        "functional_point": [0.0, 0.0, 0.07],
        "functional_finger": "index",
        "mass": 0.3,
        "friction": 0.6,
    }


def make_box_case(path: Path) -> dict[str, Any]:
    box = trimesh.creation.box([0.045, 0.045, 0.14])
    v, f = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, max_edge=0.006)
    trimesh.Trimesh(v, f).export(path)
    obj = load_object(box_spec(path))
    hand = hand_of("shadow")
    samples = sample.run(sample.SampleParams(points=400, surface_samples=12000, sdf_spacing=0.0025), obj, seed=0)
    finger = reach.resolve_functional_finger(hand, obj)
    reach_map = reach.run(reach.ReachParams(trials=48), samples, obj, hand, finger, seed=0)
    heatmap = cluster.run(cluster.ClusterParams(), reach_map, samples, obj)
    return {"path": path, "obj": obj, "hand": hand, "samples": samples, "finger": finger, "reach": reach_map,
            "heatmap": heatmap}


def test_collider_matches_the_sdf_grid(box_case: dict[str, Any]) -> None:
    hand, samples = box_case["hand"], box_case["samples"]
    energy = plan.GraspEnergy(hand, samples, box_case["heatmap"].point_refined, "ff", EnergyWeights(0.75, 0.2, 0.05),
                              PalmEnergyParams(), self_collision=True)
    grid = SDFGrid(samples.sdf_values, samples.sdf_origin, samples.sdf_spacing)
    gen = torch.Generator().manual_seed(3)
    x = (torch.rand(2000, 3, generator=gen, dtype=f64) - 0.5) * torch.tensor([0.1, 0.1, 0.2], dtype=f64)
    assert torch.allclose(energy.collider.distance(x), grid(x)[0], atol=1e-9)
    # Penetration of whole hands, from placements on the box with random postures.
    space = plan.GraspSpace.build(hand, np.zeros(3), "ff", True)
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
        c = plan.Collider(hand, samples, self_collision=True)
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
    overlap = plan.Collider(hand, sample_free_space(), self_collision=True).self_overlap(poses)
    s = hand.self_collision_spheres()
    centers, r, fingers = hand.spheres(q)[:, s], hand.sphere_radius[s], hand.sphere_fingers()[s]
    depth = (r[:, None] + r[None, :]) - torch.cdist(centers, centers)
    brute = torch.where(fingers[:, None] != fingers[None, :], depth, -torch.inf).amax(dim=(-2, -1))
    torch.testing.assert_close(overlap, brute, rtol=0, atol=1e-12)
    assert 0 < int((brute > 0).sum()) < 64  # random hands: some with fingers crossed, some apart
    assert not bool(plan.Collider(hand, sample_free_space(), self_collision=False).self_overlap(poses).any())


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
    space = plan.GraspSpace.build(hand, c["obj"].mesh.bounds.mean(0), "ff", True)
    energy32 = plan.GraspEnergy(hand32, samples, c["heatmap"].point_refined, "ff", EnergyWeights(0.75, 0.2, 0.05),
                                PalmEnergyParams(), self_collision=True)
    tracker = plan.FunctionalTracker(space.with_hand(hand32), "ff", c["obj"], 3)
    tol = 0.0015
    evaluate = plan.state_evaluator(space.with_hand(hand32), energy32, tol, tracker)
    gen = torch.Generator().manual_seed(7)
    x0 = plan.start_states(space, plan.PlanParams(), samples, c["reach"], c["heatmap"].point_refined, 16, gen)
    res = run_chains(x0.float(), space.with_hand(hand32).variables, plan.PlanParams(steps=140).schedule, evaluate, gen,
                     lambda a, b: plan.state_distance(a, b, 0.08), candidates=3)
    assert res.accepted > 0 and res.legal_proposals < res.proposals  # some neighbours were illegal
    kept = torch.cat([res.state[res.energy < 1e8], res.best_states[torch.isfinite(res.best_energies)]]).double()
    T, _, q = space.decode(kept)
    grid = SDFGrid(samples.sdf_values, samples.sdf_origin, samples.sdf_spacing)
    centers = hand.spheres(q, T)
    depth = (hand.sphere_radius - grid(centers)[0]).amax(-1)
    assert float(depth.max()) <= tol + 1e-5  # float32 planning vs this float64 check
    fingers = plan.Collider(hand, samples, True).finger_of_sphere
    cross = (fingers[:, None] != fingers[None, :]) & (fingers[:, None] >= 0) & (fingers[None, :] >= 0)
    overlap = (hand.sphere_radius[:, None] + hand.sphere_radius[None, :]) - torch.cdist(centers, centers)
    # The planner checks every other sphere of each finger link: overlaps of the full set stay small.
    assert float(overlap[:, cross].max()) <= tol + 0.003


def test_approach_to_contact_stops_when_the_palm_touches(box_case: dict[str, Any]) -> None:
    hand, samples = box_case["hand"], box_case["samples"]
    energy = plan.GraspEnergy(hand, samples, box_case["heatmap"].point_refined, "ff", EnergyWeights(0.75, 0.2, 0.05),
                              PalmEnergyParams(), self_collision=True)
    grid = SDFGrid(samples.sdf_values, samples.sdf_origin, samples.sdf_spacing)
    # The palm facing the box's -x face at the middle, 6 mm (placement standoff 2 mm + 4 mm) away,
    # the fingers straight; and the same hand turned away from the box.
    point, normal = np.array([[-0.0225, 0.0, -0.02]]), np.array([[-1.0, 0.0, 0.0]])
    T = reach.palm_placements(hand, point, normal, 1, torch.Generator().manual_seed(0))[:, 0]
    T[:, 0, 3] -= 0.004
    away = T.clone()
    away[:, :3, :3] = away[:, :3, :3] @ torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=f64))
    q = hand.clamp_joints(torch.zeros(2, hand.n_joints, dtype=f64))
    params = plan.PlanParams()
    out = plan.approach_to_contact(hand, energy, q, torch.cat([T, away]), params)
    palm = hand.sphere_body == hand.palm_body
    gap0 = float((grid(hand.spheres(q[:1], T))[0] - hand.sphere_radius)[0][palm].min())
    gap = grid(hand.spheres(q, out))[0] - hand.sphere_radius
    moved = float(torch.linalg.norm(out[0, :3, 3] - T[0, :3, 3]))
    assert gap0 > 0.002
    # It stops at the first 0.5 mm step where the palm is within `touch` of the box.
    assert gap0 - params.touch - 1e-9 <= moved <= gap0 - params.touch + plan.APPROACH_STEP + 1e-9
    assert -params.penetration_tolerance <= float(gap[0].min()) and float(gap[0][palm].min()) <= params.touch
    assert torch.equal(out[1], away[0])  # no palm contact within reach: the pose is kept


# --- planning the test object ----------------------------------------------------------------------

SMALL = plan.PlanParams(attempts=5)  # the default planner


@pytest.fixture(scope="module")
def planned(box_case: dict[str, Any]) -> Grasps:
    c = box_case
    return plan.run(SMALL, c["samples"], c["reach"], c["heatmap"], c["obj"], c["hand"], c["finger"], seed=0)


def test_planner_finds_a_functional_grasp_in_every_attempt(planned: Grasps, box_case: dict[str, Any]) -> None:
    g = planned
    assert g.attempt_success.tolist() == [True] * 5, g.summary()
    first = np.nonzero(g.rank == 0)[0]
    assert sorted(g.attempt[first].tolist()) == list(range(5))
    # Re-check each attempt's grasp independently of the planner's metrics: the pad on the button
    # facing down, no sphere deeper than 2 mm, contacts on the box.
    hand, samples = box_case["hand"], box_case["samples"]
    grid = SDFGrid(samples.sdf_values, samples.sdf_origin, samples.sdf_spacing)
    q, T = torch.as_tensor(g.joints[first]), torch.as_tensor(g.T_object_palm[first])
    pads = hand.pads(q, T)
    f = hand.finger_index("ff")
    assert (pads.normal[:, f, 2] < -math.cos(math.radians(30))).all()
    d_top = (pads.position[:, f, 2] - 0.07).abs()  # the pad centre over the top face
    assert (d_top < 0.012).all()
    depth = (hand.sphere_radius - grid(hand.spheres(q, T))[0]).amax(-1)
    assert (depth <= 0.002 + 1e-6).all()
    assert np.allclose(depth.numpy(), g.penetration[first], atol=1e-9)
    assert (g.contact_count[first] >= 3).all() and (g.epsilon_holding[first] > 0).all()
    assert "functional grasp in 5/5 attempts" in g.summary()


def test_per_dof_closing_wraps_past_a_touching_link() -> None:
    """The planner's closing (GraspIt's rule: a DOF stops when a link it moves touches) keeps every
    invariant of test_autograsp's checks, never closes less than the finger-wise rule, and curls J0
    on where a proximal phalanx touched first."""
    from test_autograsp import TOUCH, check_closed, check_contacts, grid_of, pose

    from stages.autograsp import close_fingers

    cyl = trimesh.creation.cylinder(radius=0.025, height=0.10, sections=48)
    hand = hand_of("shadow")
    R_palm_obj = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    T = torch.linalg.inv(pose(R_palm_obj, [0.01, -0.0085 - 0.004 - 0.025, 0.10])).repeat(3, 1, 1)
    T[1, :3, 3] += torch.tensor([0.0, 0.004, 0.0])
    T[2, :3, 3] += torch.tensor([0.01, 0.0, 0.0])
    q = torch.zeros(3, hand.n_joints, dtype=f64)
    q[:, hand.joint_names.index("THJ4")] = 0.6
    sdf = grid_of(cyl)
    whole = close_fingers(hand, q, T, sdf, keep_fingers=("ff",), touch=TOUCH)
    per_dof = close_fingers(hand, q, T, sdf, keep_fingers=("ff",), touch=TOUCH, per_dof=True)
    check_closed(hand, cyl, sdf, q, T, per_dof, keep=("ff",))
    check_contacts(cyl, per_dof)
    a_whole, a_dof = hand.dofs_from_joints(whole.q), hand.dofs_from_joints(per_dof.q)
    j0 = [hand.dof_names.index(n) for n in ("MFJ0", "RFJ0")]
    assert bool((a_dof[:, j0] >= a_whole[:, j0] - 1e-9).all())
    assert bool((a_dof[:, j0] > a_whole[:, j0] + 0.05).any()), "no finger curled on past a touching link"


def test_holding_dofs_leave_the_functional_finger_alone() -> None:
    shadow, barrett = hand_of("shadow"), hand_of("barrett")
    names = [shadow.dof_names[d] for d in plan.holding_dofs(shadow, "ff")]
    assert not {"FFJ4", "FFJ3", "FFJ0"} & set(names) and {"MFJ0", "RFJ3", "THJ5", "THJ4"} <= set(names)
    # The Barrett spread drives f1 too: it is not a holding DOF of f1, but it is of f3.
    assert [barrett.dof_names[d] for d in plan.holding_dofs(barrett, "f1")] == ["f2", "f3"]
    assert "spread" in [barrett.dof_names[d] for d in plan.holding_dofs(barrett, "f3")]


@pytest.mark.parametrize("shift", [0.0, 0.004])
def test_holding_retries_only_turn_failures_into_verified_closure(
    shift: float, planned: Grasps, box_case: dict[str, Any]
) -> None:
    """Retries keep every grasp that needs none; without ``retry_shift`` they keep the palm and the functional
    finger, with it a moved palm stays within the shift and its grasp functional; and what they replace has
    force closure by an independent recomputation (contacts from the stored joints and palm, wrench hull by
    scipy's LP: no direction u with w . u <= 0 for every wrench)."""


    c = box_case
    hand, samples, obj = c["hand"], c["samples"], c["obj"]
    energy = plan.GraspEnergy(hand, samples, c["heatmap"].point_refined, "ff", EnergyWeights(0.75, 0.2, 0.05),
                              PalmEnergyParams(), self_collision=True)
    T = torch.as_tensor(planned.T_object_palm)
    # Start from the planned grasps with the holding fingers wide open and the thumb turned away, so
    # that a plain closing often misses closure.
    a = hand.dofs_from_joints(torch.as_tensor(planned.joints))
    hold = plan.holding_dofs(hand, "ff")
    a[:, hold] = hand.a_lower[hold]
    q_open = hand.joints_from_dofs(a)
    center = 0.5 * (obj.mesh.bounds[0] + obj.mesh.bounds[1])
    radius = float(np.linalg.norm(obj.mesh.vertices - center, axis=1).max())
    def finish(params: plan.PlanParams) -> plan.Finished:
        return plan.finish(hand, energy, "ff", T, q_open, params, obj.functional_point, obj.function_direction,
                           center, radius, 0.6, generator=torch.Generator().manual_seed(0))

    # The palm-first retries are off here: they have their own test.
    params = dataclasses.replace(SMALL, retry_shift=shift, palm_first_retries=0)
    plain, retried = finish(dataclasses.replace(params, holding_retries=0)), finish(params)
    own = hand.finger_joints["ff"]
    moved = np.any(retried.T_object_palm != plain.T_object_palm, axis=(1, 2))
    if shift == 0:
        assert not moved.any()
        np.testing.assert_array_equal(retried.joints[:, own], plain.joints[:, own])
    else:
        # A moved palm's origin stays within the shift along each palm axis.
        local = np.einsum("bji,bj->bi", plain.T_object_palm[:, :3, :3],
                          retried.T_object_palm[:, :3, 3] - plain.T_object_palm[:, :3, 3])
        assert np.all(np.abs(local[moved]) <= shift + 1e-12)
        assert np.all(retried.functional_distance[moved] <= SMALL.functional_distance)
        assert np.all(retried.functional_angle[moved] <= math.radians(SMALL.functional_angle_deg))
    changed = np.any(retried.joints != plain.joints, axis=1) | moved
    print(f"holding retries: {int(changed.sum())} of {len(changed)} grasps re-closed; holding closure "
          f"{int((plain.epsilon_holding > 0).sum())} -> {int((retried.epsilon_holding > 0).sum())}")
    # Grasps that had closure, or were not functional, are untouched.
    assert not np.any(changed & (plain.epsilon_holding > 0))
    functional = (plain.functional_distance <= SMALL.functional_distance) & (
        plain.functional_angle <= math.radians(SMALL.functional_angle_deg))
    assert not np.any(changed & ~functional)
    grid = SDFGrid(samples.sdf_values, samples.sdf_origin, samples.sdf_spacing)
    for i in np.nonzero(changed)[0]:
        assert retried.epsilon_holding[i] > 0 and retried.terms["penetration"][i] <= SMALL.max_penetration
        assert_holding_closure(hand, "ff", grid, retried.joints[i], retried.T_object_palm[i], 0.6, center, radius)


def assert_holding_closure(
    hand: HandModel, finger: str, grid: SDFGrid, q: np.ndarray, T_object_palm: np.ndarray, friction: float,
    center: np.ndarray, radius: float,
) -> None:
    """Force closure of the contacts of every link but ``finger``'s, recomputed from the joints and palm pose: the
    spheres within ``contact_distance`` of the surface, wrench hull by scipy's LP (no direction u with
    w . u <= 0 for every wrench)."""
    from scipy.optimize import linprog

    from stages.grasp_quality import contact_wrenches

    holding = ~hand.tree.moves[:, hand.finger_joints[finger]].any(dim=1)[hand.sphere_body]
    centers = hand.spheres(torch.as_tensor(q), torch.as_tensor(T_object_palm))
    d, grad = grid(centers)
    near = (((d - hand.sphere_radius) <= SMALL.contact_distance) & holding).numpy()
    outward = torch.nn.functional.normalize(grad, dim=-1)
    points = (centers - d.unsqueeze(-1) * outward).numpy()[near]
    W = contact_wrenches(points, -outward.numpy()[near], friction, center, radius, SMALL.cone_edges)
    for k in range(12):
        u = np.zeros(6)
        u[k // 2] = 1.0 if k % 2 == 0 else -1.0
        res = linprog(-u, A_ub=W, b_ub=np.zeros(len(W)), bounds=[(-1, 1)] * 6, method="highs")
        assert -res.fun < 1e-7, "a direction no holding wrench opposes: no force closure"


@pytest.fixture(scope="module")
def barrett_spray() -> dict[str, Any]:
    """The YCB spray with the Barrett (f1 on the trigger): the default stages, 32 reach trials, and two planned
    attempts without the palm-first retries. (The slim remote's palm-first grasps held it only with f2 and f3
    curled through each other; closing now stops them on each other, and none closes.)"""
    cfg = compose(["+object=ycb_spray", "+hand=barrett"])
    obj, hand = load_object(cfg["object"]), hand_of("barrett")
    samples = sample.run(sample.SampleParams.from_config(cfg["sample"]), obj, seed=0)
    finger = reach.resolve_functional_finger(hand, obj)
    reach_map = reach.run(reach.ReachParams(trials=32), samples, obj, hand, finger, seed=0)
    heatmap = cluster.run(cluster.ClusterParams.from_config(cfg["cluster"]), reach_map, samples, obj)
    params = plan.PlanParams.from_config(cfg["plan"])
    grasps = plan.run(dataclasses.replace(params, attempts=2, palm_first_retries=0), samples, reach_map, heatmap,
                      obj, hand, finger, seed=0)
    scores = plan.check_inputs(samples, reach_map, heatmap, obj, hand, finger, params.omega)
    energy = plan.GraspEnergy(hand, samples, scores, finger, params.energy_weights(hand),
                              PalmEnergyParams(params.omega, params.max_energy, params.palm_score_gain), True)
    return {"obj": obj, "hand": hand, "samples": samples, "finger": finger, "grasps": grasps, "energy": energy,
            "params": params}


def finish_barrett_spray(c: dict[str, Any], p: plan.PlanParams, T_object_palm: np.ndarray | None = None) -> plan.Finished:
    """The fixture's planned grasps (or its joints at ``T_object_palm`` (G, 4, 4)) finished with ``p``, each grasp
    its own group."""
    obj, g = c["obj"], c["grasps"]
    center = 0.5 * (obj.mesh.bounds[0] + obj.mesh.bounds[1])
    radius = float(np.linalg.norm(obj.mesh.vertices - center, axis=1).max())
    T = g.T_object_palm if T_object_palm is None else T_object_palm
    return plan.finish(c["hand"], c["energy"], c["finger"], torch.as_tensor(T), torch.as_tensor(g.joints), p,
                       obj.functional_point, obj.function_direction, center, radius, obj.friction,
                       generator=torch.Generator().manual_seed(0))


def assert_regrasped_palm_first(c: dict[str, Any], done: plan.Finished, rows: np.ndarray) -> None:
    """Each of ``rows`` of ``done`` is a palm-first grasp, checked without the planner's grid: the palm touches the
    object (trimesh's distance to the mesh), nothing penetrates beyond the limit, no two fingers cross (MuJoCo's
    contacts on the hand's MJCF, within the spheres' 1 mm approximation of its capsules), the pad is on the
    functional faces facing t (plain pad geometry), and the holding contacts have force closure
    (:func:`assert_holding_closure`)."""
    hand, obj, finger, params, samples = c["hand"], c["obj"], c["finger"], c["params"], c["samples"]
    center = 0.5 * (obj.mesh.bounds[0] + obj.mesh.bounds[1])
    radius = float(np.linalg.norm(obj.mesh.vertices - center, axis=1).max())
    grid = SDFGrid(samples.sdf_values, samples.sdf_origin, samples.sdf_spacing)
    palm = (hand.sphere_body == hand.palm_body).numpy()
    f = hand.finger_index(finger)
    t = np.asarray(obj.function_direction)
    part = obj.mesh.submesh([obj.functional_faces], append=True)
    for i in rows:
        q, T = torch.as_tensor(done.joints[i]), torch.as_tensor(done.T_object_palm[i])
        gap = -trimesh.proximity.signed_distance(obj.mesh, hand.spheres(q, T).numpy()) - hand.sphere_radius.numpy()
        assert gap[palm].min() <= params.contact_distance, f"grasp {i}: palm {1000 * gap[palm].min():.1f} mm off"
        assert gap.min() >= -params.max_penetration - 0.0005
        assert mujoco_finger_overlap(hand, done.joints[i]) <= 0.001, f"grasp {i}: fingers cross"
        assert float(hand.pads(q, T).normal[f].numpy() @ t) > math.cos(math.radians(params.functional_angle_deg))
        along_pad = plan.pad_segment(hand, finger, q.unsqueeze(0), T.unsqueeze(0))[0].numpy()
        _, to_part, _ = trimesh.proximity.closest_point(part, along_pad)
        assert to_part.min() <= params.functional_distance + 0.0005, f"grasp {i}: pad {1000 * to_part.min():.1f} mm off"
        assert_holding_closure(hand, finger, grid, done.joints[i], done.T_object_palm[i], obj.friction, center, radius)


def test_palm_first_retries_put_the_palm_on_the_object_and_verified_closure(barrett_spray: dict[str, Any]) -> None:
    """The Barrett's usual miss, fingertips on the spray with the palm off it, re-grasped palm first: the palm
    touches the spray (trimesh's distance to the mesh, not the planner's grid), the pad is on the trigger
    facing t (plain pad geometry), nothing penetrates beyond the limit (trimesh), and the holding contacts
    have force closure by an independent recomputation; grasps that needed no retry are untouched."""
    c = barrett_spray
    params = dataclasses.replace(c["params"], holding_retries=0, palm_first_near=0.0)
    plain = finish_barrett_spray(c, dataclasses.replace(params, palm_first_retries=0))
    retried = finish_barrett_spray(c, params)
    changed = np.any(retried.T_object_palm != plain.T_object_palm, axis=(1, 2)) | np.any(
        retried.joints != plain.joints, axis=1)
    print(f"palm first: {int(changed.sum())} of {len(changed)} grasps re-grasped; holding closure "
          f"{int((plain.epsilon_holding > 0).sum())} -> {int((retried.epsilon_holding > 0).sum())}")
    assert changed.any(), "no grasp re-grasped palm first"
    assert not np.any(changed & ~(plain.usable(params) & (plain.epsilon_holding <= 0)))
    assert_regrasped_palm_first(c, retried, np.nonzero(changed)[0])


def test_grasps_with_the_pad_near_the_part_are_rescued_palm_first(barrett_spray: dict[str, Any]) -> None:
    """Grasps whose pad ends off the trigger but within ``palm_first_near`` of it (the planned grasps with the palm
    moved 12 mm sideways) become functional grasps palm first, verified as the palm-first retries are; the others
    are untouched."""
    c = barrett_spray
    hand, params = c["hand"], dataclasses.replace(c["params"], holding_retries=0)
    # Move each palm 12 mm along a palm axis perpendicular to its approach axis.
    a = hand.palm_approach.numpy()
    side = np.cross(a, np.eye(3)[int(np.argmin(np.abs(a)))])
    offset = np.eye(4)
    offset[:3, 3] = -0.012 * side / np.linalg.norm(side)
    T_moved = c["grasps"].T_object_palm @ offset
    plain = finish_barrett_spray(c, dataclasses.replace(params, palm_first_near=0.0), T_moved)
    rescued = finish_barrett_spray(c, params, T_moved)
    changed = np.any(rescued.T_object_palm != plain.T_object_palm, axis=(1, 2)) | np.any(
        rescued.joints != plain.joints, axis=1)
    off = ~plain.usable(params) & (plain.functional_distance <= params.palm_first_near)
    print(f"rescue: {int(off.sum())} of {len(off)} grasps off the part within {params.palm_first_near} m, "
          f"{int(changed.sum())} rescued; functional {int((plain.usable(params) & (plain.epsilon_holding > 0)).sum())}"
          f" -> {int((rescued.usable(params) & (rescued.epsilon_holding > 0)).sum())}")
    assert changed.any(), "no grasp rescued palm first"
    assert not np.any(changed & ~off)
    assert_regrasped_palm_first(c, rescued, np.nonzero(changed)[0])


def test_grasp_energies_are_recomputed_from_the_stored_state(planned: Grasps, box_case: dict[str, Any]) -> None:
    c = box_case
    weights = EnergyWeights(0.75, 0.2, 0.05)
    energy = plan.GraspEnergy(c["hand"], c["samples"], c["heatmap"].point_refined, "ff", weights, PalmEnergyParams(),
                              self_collision=True)
    terms = energy(torch.as_tensor(planned.joints), torch.as_tensor(planned.T_object_palm))
    assert np.allclose(terms.energy.numpy(), planned.energy, atol=1e-9)
    assert np.allclose(terms.contact.numpy(), planned.energy_contact, atol=1e-9)
    assert np.allclose(terms.functional.numpy(), planned.energy_functional, atol=1e-9)
    assert np.allclose(terms.palm.numpy(), planned.energy_palm, atol=1e-9)
    assert np.allclose(
        planned.energy, 0.75 * planned.energy_contact + 0.2 * planned.energy_functional + 0.05 * planned.energy_palm
    )


def test_planner_says_so_when_no_grasp_is_functional(box_case: dict[str, Any]) -> None:
    c = box_case
    strict = dataclasses.replace(SMALL, attempts=1, extra_attempts=0, functional_distance=1e-6, refine_functional=False)
    g = plan.run(strict, c["samples"], c["reach"], c["heatmap"], c["obj"], c["hand"], c["finger"], seed=1)
    assert not g.functional_ok.any() and not g.success.any() and not g.attempt_success.any()
    assert g.attempts == 1 and "NO functional grasp found in 1 attempt(s)" in g.summary()

    # A failed first attempt brings the extra attempts; the first attempt's grasps stay what they were.
    more = plan.run(dataclasses.replace(strict, extra_attempts=2), c["samples"], c["reach"], c["heatmap"], c["obj"],
                    c["hand"], c["finger"], seed=1)
    assert more.attempts == 3 and len(more.attempt_success) == 3 and not more.attempt_success.any()
    assert more.trace_energy.shape[:2] == (3, strict.chains) and len(more.trace_round) == more.trace_energy.shape[2]
    assert sorted(set(more.attempt.tolist())) == [0, 1, 2] and "NO functional grasp found in 3 attempt(s)" in more.summary()
    first = more.attempt == 0
    assert np.array_equal(more.joints[first], g.joints) and np.array_equal(more.energy[first], g.energy)
    assert np.array_equal(more.T_object_palm[first], g.T_object_palm)


def assert_same_grasps(a: Grasps, b: Grasps) -> None:
    """Every field of two planner results equal bit for bit (NaN equal to NaN), timings aside."""
    for field in dataclasses.fields(Grasps):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if field.name.startswith("seconds"):
            continue
        if isinstance(x, np.ndarray):
            assert x.shape == y.shape and np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), field.name
        else:
            assert x == y, field.name


def traced_evaluators(monkeypatch: pytest.MonkeyPatch) -> list[TracedBatch[Any]]:
    """The planner's traced state evaluators, as it makes them (one per stage run)."""
    made: list[TracedBatch[Any]] = []

    class Recorded(TracedBatch):  # type: ignore[type-arg]
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(plan, "TracedBatch", Recorded)
    return made


def test_planner_runs_in_inference_mode_and_traced_with_the_same_grasps_as_plain_python(
    box_case: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    # The stage runs in torch's inference mode and replays its state evaluation from TorchScript traces for
    # speed (its rounds are bound by per-operation overhead); neither may change a single bit of what it plans.
    c = box_case
    short = dataclasses.replace(SMALL, attempts=1, extra_attempts=0, steps=120)
    inputs = (c["samples"], c["reach"], c["heatmap"], c["obj"], c["hand"], c["finger"])
    made = traced_evaluators(monkeypatch)
    modes: list[bool] = []
    fast = plan.run(short, *inputs, seed=3, progress=lambda fraction, what: modes.append(torch.is_inference_mode_enabled()))
    assert modes and all(modes)
    assert not torch.is_inference_mode_enabled()
    assert len(made) == 1 and list(made[0].traces) == [False]  # 24 chains x 3 candidates: one trace
    with plan.single_thread():
        slow = plan._run(short, *inputs, seed=3, progress=None, traced=False)
    assert_same_grasps(fast, slow)


def test_traces_of_both_kinematics_paths_plan_the_same_grasps(
    box_case: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    # Forward kinematics turns hinges one way for batches up to MATMUL_BATCH states and another beyond: with
    # 200 chains of 3 candidates the rounds start above it and end below it, so both traces are replayed.
    c = box_case
    wide = dataclasses.replace(SMALL, attempts=1, extra_attempts=0, steps=30, chains=200, finish_k=5)
    assert wide.chains * wide.candidates > MATMUL_BATCH
    inputs = (c["samples"], c["reach"], c["heatmap"], c["obj"], c["hand"], c["finger"])
    made = traced_evaluators(monkeypatch)
    traced = plan.run(wide, *inputs, seed=1)
    assert len(made) == 1 and set(made[0].traces) == {False, True}
    assert_same_grasps(traced, plan.run(wide, *inputs, seed=1, traced=False))


def test_extra_attempts_run_only_after_a_failed_first_batch(box_case: dict[str, Any]) -> None:
    c = box_case
    once = dataclasses.replace(SMALL, attempts=1, extra_attempts=4)
    g = plan.run(once, c["samples"], c["reach"], c["heatmap"], c["obj"], c["hand"], c["finger"], seed=0)
    assert g.attempt_success.all() and g.attempts == 1 and set(g.attempt.tolist()) == {0}


def test_empty_refined_heatmap_names_the_stage(box_case: dict[str, Any]) -> None:
    c = box_case
    empty: Heatmap = dataclasses.replace(c["heatmap"], point_refined=np.zeros_like(c["heatmap"].point_refined),
                                         region=np.zeros_like(c["heatmap"].region))
    with pytest.raises(StageInputError, match=r"refined heatmap .* has no reachable point .* rerun stages=\[cluster\]"):
        plan.run(SMALL, c["samples"], c["reach"], empty, c["obj"], c["hand"], c["finger"], seed=0)
    other = dataclasses.replace(c["heatmap"], finger="mf")
    with pytest.raises(StageInputError, match=r"rerun stages=\[cluster\]"):
        plan.run(SMALL, c["samples"], c["reach"], other, c["obj"], c["hand"], c["finger"], seed=0)


# --- through the pipeline ------------------------------------------------------------------------------


def box_overrides(mesh: Path, store: Path, *extra: str) -> list[str]:
    return [
        "+object=custom", "+hand=shadow", f"object.mesh.path='{mesh}'",
        "object.functional_part={box:{center:[0,0,0.07],half_extents:[0.008,0.008,0.003]}}",
        "object.function_direction=[0,0,-1]", "object.functional_point=[0,0,0.07]",
        "sample.points=300", "sample.surface_samples=8000", "sample.sdf_spacing=0.003", "reach.trials=32",
        "plan.attempts=1", "plan.chains=8", "plan.steps=140", "plan.finish_k=5", f"store.path={store}", *extra,
    ]


def test_pipeline_plans_caches_and_stores_grasps(box_case: dict[str, Any], tmp_path: Path) -> None:
    store = tmp_path / "store"
    result, lines = run(box_overrides(box_case["path"], store, "stages=[plan]"))
    assert result.status() == {"sample": "computed", "reach": "computed", "cluster": "computed", "plan": "computed"}
    g = result.artifacts["plan"]
    assert isinstance(g, Grasps) and g.joint_names == box_case["hand"].joint_names
    assert any(line.lstrip().startswith("plan") and "attempt(s) x 8 chains" in line for line in lines)
    again, _ = run(box_overrides(box_case["path"], store, "stages=[plan]"))
    assert again.status()["plan"] == "cached"
    back = ArtifactStore(store).read(Grasps, again.outcomes[-1].key)
    assert np.array_equal(back.joints, g.joints) and back.summary() == g.summary()
    changed, _ = run(box_overrides(box_case["path"], store, "stages=[plan]", "plan.omega=0.2"))
    assert changed.status() == {"sample": "cached", "reach": "cached", "cluster": "cached", "plan": "computed"}


@pytest.mark.parametrize(
    ("extra", "error", "needle"),
    [
        (["plan.weights={alpha:0.9,beta:0.2,gamma:0.1}"], ConfigError, "sum to 1.2"),
        (["plan.weights={alpha:1.1,beta:-0.2,gamma:0.1}"], ConfigError, "plan.weights.beta = -0.2"),
        (["functional_finger=pinky"], StageInputError, "functional finger 'pinky' is not a role or finger"),
    ],
)
def test_bad_input_writes_nothing(
    extra: list[str], error: type, needle: str, box_case: dict[str, Any], tmp_path: Path
) -> None:
    store = tmp_path / "store"
    with pytest.raises(error, match=needle.replace(".", r"\.")):
        run(box_overrides(box_case["path"], store, *extra))
    assert not store.exists() or ArtifactStore(store).keys("sample") == []
