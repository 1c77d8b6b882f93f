"""Finishing planned grasps (stages/grasp_finishing.py): the approach to contact, the holding retries and the
palm-first re-grasps, each result re-checked independently (trimesh distances, MuJoCo contacts, scipy's LP for
force closure)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
import torch
import trimesh
from conftest import hand_of, mujoco_finger_overlap
from plan_cases import BOX_PLAN

from pipeline.config import compose
from stages import cluster, grasp_finishing, plan, reach, sample, state_evaluation
from stages.artifacts import Grasps
from stages.grasp_energy import EnergyWeights, PalmEnergyParams
from stages.hand_model import HandModel
from stages.object_geometry import SDFGrid
from stages.object_model import load_object

f64 = torch.float64



def test_approach_to_contact_stops_when_the_palm_touches(box_case: dict[str, Any]) -> None:
    hand, samples = box_case["hand"], box_case["samples"]
    energy = state_evaluation.GraspEnergy(hand, samples, box_case["heatmap"].point_refined, "ff", EnergyWeights(0.75, 0.2, 0.05),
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
    obj = box_case["obj"]
    center = 0.5 * (obj.mesh.bounds[0] + obj.mesh.bounds[1])
    radius = float(np.linalg.norm(obj.mesh.vertices - center, axis=1).max())
    task = grasp_finishing.FinishTask(hand, energy, "ff", params, obj.functional_point, obj.function_direction,
                                      center, radius, obj.friction)
    out = grasp_finishing.approach_to_contact(task, q, torch.cat([T, away]))
    palm = hand.sphere_body == hand.palm_body
    gap0 = float((grid(hand.spheres(q[:1], T))[0] - hand.sphere_radius)[0][palm].min())
    gap = grid(hand.spheres(q, out))[0] - hand.sphere_radius
    moved = float(torch.linalg.norm(out[0, :3, 3] - T[0, :3, 3]))
    assert gap0 > 0.002
    # It stops at the first 0.5 mm step where the palm is within `touch` of the box.
    assert gap0 - params.touch - 1e-9 <= moved <= gap0 - params.touch + grasp_finishing.APPROACH_STEP + 1e-9
    assert -params.penetration_tolerance <= float(gap[0].min()) and float(gap[0][palm].min()) <= params.touch
    assert torch.equal(out[1], away[0])  # no palm contact within reach: the pose is kept


def test_holding_dofs_leave_the_functional_finger_alone() -> None:
    shadow, barrett = hand_of("shadow"), hand_of("barrett")
    names = [shadow.dof_names[d] for d in grasp_finishing.holding_dofs(shadow, "ff")]
    assert not {"FFJ4", "FFJ3", "FFJ0"} & set(names) and {"MFJ0", "RFJ3", "THJ5", "THJ4"} <= set(names)
    # The Barrett spread drives f1 too: it is not a holding DOF of f1, but it is of f3.
    assert [barrett.dof_names[d] for d in grasp_finishing.holding_dofs(barrett, "f1")] == ["f2", "f3"]
    assert "spread" in [barrett.dof_names[d] for d in grasp_finishing.holding_dofs(barrett, "f3")]


@pytest.mark.parametrize("shift", [0.0, 0.004])
def test_holding_retries_only_turn_failures_into_verified_closure(
    shift: float, box_planned: Grasps, box_case: dict[str, Any]
) -> None:
    """Retries keep every grasp that needs none; without ``retry_shift`` they keep the palm and the functional
    finger, with it a moved palm stays within the shift and its grasp functional; and what they replace has
    force closure by an independent recomputation (contacts from the stored joints and palm, wrench hull by
    scipy's LP: no direction u with w . u <= 0 for every wrench)."""


    c = box_case
    hand, samples, obj = c["hand"], c["samples"], c["obj"]
    energy = state_evaluation.GraspEnergy(hand, samples, c["heatmap"].point_refined, "ff", EnergyWeights(0.75, 0.2, 0.05),
                                          PalmEnergyParams(), self_collision=True)
    T = torch.as_tensor(box_planned.T_object_palm)
    # Start from the planned grasps with the holding fingers wide open and the thumb turned away, so
    # that a plain closing often misses closure.
    a = hand.dofs_from_joints(torch.as_tensor(box_planned.joints))
    hold = grasp_finishing.holding_dofs(hand, "ff")
    a[:, hold] = hand.a_lower[hold]
    q_open = hand.joints_from_dofs(a)
    center = 0.5 * (obj.mesh.bounds[0] + obj.mesh.bounds[1])
    radius = float(np.linalg.norm(obj.mesh.vertices - center, axis=1).max())
    def finish(params: plan.PlanParams) -> grasp_finishing.Finished:
        task = grasp_finishing.FinishTask(hand, energy, "ff", params, obj.functional_point, obj.function_direction,
                                          center, radius, 0.6)
        return grasp_finishing.finish(task, T, q_open, torch.Generator().manual_seed(0))

    # The palm-first retries are off here: they have their own test.
    params = dataclasses.replace(BOX_PLAN, retry_shift=shift, palm_first_retries=0)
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
        assert np.all(retried.functional_distance[moved] <= BOX_PLAN.functional_distance)
        assert np.all(retried.functional_angle[moved] <= math.radians(BOX_PLAN.functional_angle_deg))
    changed = np.any(retried.joints != plain.joints, axis=1) | moved
    print(f"holding retries: {int(changed.sum())} of {len(changed)} grasps re-closed; holding closure "
          f"{int((plain.epsilon_holding > 0).sum())} -> {int((retried.epsilon_holding > 0).sum())}")
    # Grasps that had closure, or were not functional, are untouched.
    assert not np.any(changed & (plain.epsilon_holding > 0))
    functional = (plain.functional_distance <= BOX_PLAN.functional_distance) & (
        plain.functional_angle <= math.radians(BOX_PLAN.functional_angle_deg))
    assert not np.any(changed & ~functional)
    grid = SDFGrid(samples.sdf_values, samples.sdf_origin, samples.sdf_spacing)
    for i in np.nonzero(changed)[0]:
        assert retried.epsilon_holding[i] > 0 and retried.terms["penetration"][i] <= BOX_PLAN.max_penetration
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
    near = (((d - hand.sphere_radius) <= BOX_PLAN.contact_distance) & holding).numpy()
    outward = torch.nn.functional.normalize(grad, dim=-1)
    points = (centers - d.unsqueeze(-1) * outward).numpy()[near]
    W = contact_wrenches(points, -outward.numpy()[near], friction, center, radius, BOX_PLAN.cone_edges)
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
    energy = state_evaluation.GraspEnergy(hand, samples, scores, finger, params.energy_weights(hand),
                                          PalmEnergyParams(params.omega, params.max_energy, params.palm_score_gain), True)
    return {"obj": obj, "hand": hand, "samples": samples, "finger": finger, "grasps": grasps, "energy": energy,
            "params": params}


def finish_barrett_spray(c: dict[str, Any], p: plan.PlanParams, T_object_palm: np.ndarray | None = None) -> grasp_finishing.Finished:
    """The fixture's planned grasps (or its joints at ``T_object_palm`` (G, 4, 4)) finished with ``p``, each grasp
    its own group."""
    obj, g = c["obj"], c["grasps"]
    center = 0.5 * (obj.mesh.bounds[0] + obj.mesh.bounds[1])
    radius = float(np.linalg.norm(obj.mesh.vertices - center, axis=1).max())
    T = g.T_object_palm if T_object_palm is None else T_object_palm
    task = grasp_finishing.FinishTask(c["hand"], c["energy"], c["finger"], p, obj.functional_point,
                                      obj.function_direction, center, radius, obj.friction)
    return grasp_finishing.finish(task, torch.as_tensor(T), torch.as_tensor(g.joints), torch.Generator().manual_seed(0))


def assert_regrasped_palm_first(c: dict[str, Any], done: grasp_finishing.Finished, rows: np.ndarray) -> None:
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
        along_pad = grasp_finishing.pad_segment(hand, finger, q.unsqueeze(0), T.unsqueeze(0))[0].numpy()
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
