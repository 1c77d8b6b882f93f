"""Finishing the planner's best states into grasps, GraspIt-style, and measuring them.

The hand first approaches along its palm normal until the palm touches
(:func:`approach_to_contact`, GraspIt's approachToContact), the functional finger is re-solved
onto the part where it is off it (:func:`refine_functional_finger`), and the other fingers
close onto the object until contact (:func:`stages.autograsp.close_fingers`, each DOF stopping
when a link it moves touches, as in GraspIt); :func:`close_and_measure` then takes every metric
(:class:`Finished`). A finished grasp that is functional but whose holding contacts lack force
closure is re-closed from perturbed holding postures (:func:`retry_holding`), and grasps still
without closure are re-grasped palm first (:func:`retry_palm_first`): the holding fingers open,
the palm moves along its approach axis onto the object, the functional finger is re-solved onto
the part with the palm's roll free, and the holding fingers close again (the Barrett's usual
miss is its fingertips touching with the palm a centimetre or more off). This goes beyond
GraspIt, whose auto-grasp closes once from the annealed posture: the annealer's contact energy
rewards contacts on the surface, not their opposition, so a low-energy posture can miss closure
by a few degrees of one finger (measured on the spray and drill: holding epsilon 0 with palm,
middle, ring and thumb all touching). The retries only ever turn a failing grasp into a
functional one; :func:`finish` runs the whole sequence. What these steps need of the object-hand pair
(the hand, its energy on the object, the functional finger and part, the stage's parameters, the
metrics' friction and torque scale) travels as one :class:`FinishTask`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from stages.autograsp import close_fingers, closing_dofs
from stages.grasp_contacts import sphere_contacts
from stages.grasp_quality import epsilon_volume
from stages.hand_model import HandModel
from stages.reach import FingerChain, ReachParams, penetration_depth, roll_about_approach, solve_pad_ik
from stages.state_evaluation import GraspEnergy

if TYPE_CHECKING:
    from stages.plan import PlanParams

#: Points along the pad's span at which the functional contact distance is measured.
PAD_SAMPLES = 7
#: Step of the approach to contact, metres.
APPROACH_STEP = 0.0005
#: Conservative-advancement steps of the palm-first approach (each closes a tilted gap by a constant fraction).
PALM_FIRST_ITERATIONS = 40


@dataclass(frozen=True)
class Finished:
    """Finished grasps (G of them) and their metrics, numpy."""

    T_object_palm: np.ndarray
    joints: np.ndarray
    dofs: np.ndarray
    terms: dict[str, np.ndarray]
    functional_distance: np.ndarray
    functional_angle: np.ndarray
    contact_count: np.ndarray
    epsilon: np.ndarray
    volume: np.ndarray
    epsilon_holding: np.ndarray
    volume_holding: np.ndarray

    def pad_on_part(self, params: PlanParams) -> np.ndarray:
        """(G,) bool: the functional pad touches the part (within the functional distance and angle)."""
        return (self.functional_distance <= params.functional_distance) & (
            self.functional_angle <= math.radians(params.functional_angle_deg)
        )

    def usable(self, params: PlanParams) -> np.ndarray:
        """(G,) bool: the pad on the part and penetration within ``max_penetration``: a functional grasp
        once the holding contacts give force closure."""
        return self.pad_on_part(params) & (self.terms["penetration"] <= params.max_penetration)


@dataclass(frozen=True)
class FinishTask:
    """What finishing needs of one object-hand pair, in the hand's dtype.

    Attributes:
        hand: the hand.
        energy: its hybrid energy and legality on the object (SDF grid, functional-part samples,
            holding spheres).
        finger: the functional finger.
        params: the plan stage's parameters (tolerances, closing, retries).
        functional_point: (3,) the functional meeting point, object frame, metres.
        direction: (3,) the function direction t (unit).
        object_center: (3,) the object's bounding-box centre, metres: the torque origin of the metrics.
        object_radius: the object's radius about it, metres: the metrics' torque scale.
        friction: Coulomb coefficient of the metrics.
    """

    hand: HandModel
    energy: GraspEnergy
    finger: str
    params: PlanParams
    functional_point: np.ndarray
    direction: np.ndarray
    object_center: np.ndarray
    object_radius: float
    friction: float

    def tensor(self, v: np.ndarray) -> torch.Tensor:
        """``v`` as a tensor of the hand's dtype and device."""
        return torch.as_tensor(v, dtype=self.hand.dtype, device=self.hand.device)


def pad_segment(hand: HandModel, finger: str, q: torch.Tensor, T_object_palm: torch.Tensor) -> torch.Tensor:
    """Points (B, PAD_SAMPLES, 3) along the finger's pad segment (``pad.span``), object frame."""
    f = hand.finger_index(finger)
    s = torch.linspace(float(hand.pad_span[f, 0]), float(hand.pad_span[f, 1]), PAD_SAMPLES, dtype=hand.dtype)
    local = hand.pad_point[f] + s.to(hand.device).unsqueeze(-1) * hand.pad_axis[f]
    body = hand.pad_body[f].repeat(PAD_SAMPLES)
    return hand.forward(q, T_object_palm).transform_points(body, local)


def functional_metrics(
    task: FinishTask, q: torch.Tensor, T_object_palm: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pad segment to the functional part's samples (B,) metres, and the pad normal's angle to t (B,) radians."""
    hand, finger = task.hand, task.finger
    pad = pad_segment(hand, finger, q, T_object_palm)  # (B, P, 3)
    d = torch.cdist(pad, task.energy.part_points.unsqueeze(0).expand(pad.shape[0], -1, -1)).amin(dim=(-1, -2))
    n_pad = hand.pads(q, T_object_palm).normal[:, hand.finger_index(finger)]
    return d, torch.arccos(torch.clamp(n_pad @ task.tensor(task.direction), -1.0, 1.0))


def refine_functional_finger(task: FinishTask, q: torch.Tensor, T_object_palm: torch.Tensor) -> torch.Tensor:
    """Joints (B, n_joints): the functional finger re-solved onto the functional part where it is not on it.

    For grasps whose pad is not within the functional tolerances, the reach stage's pad IK
    (:func:`stages.reach.solve_pad_ik`, its default parameters, the palm fixed) is run from the
    finger's current DOF toward the functional point and t; its solution replaces the finger's
    DOF when it meets the functional tolerances and the palm and finger spheres penetrate at most
    ``penetration_tolerance``. Other grasps keep ``q``.
    """
    hand, params = task.hand, task.params
    t = task.tensor(task.direction)
    dist, angle = functional_metrics(task, q, T_object_palm)
    angle_tol = math.radians(params.functional_angle_deg)
    todo = ~((dist <= params.functional_distance) & (angle <= angle_tol))
    if not bool(todo.any()):
        return q
    chain = FingerChain(hand, task.finger)
    a_full = hand.dofs_from_joints(q[todo])
    T = T_object_palm[todo]
    R, p = T[:, :3, :3], T[:, :3, 3]
    target = (R.transpose(-1, -2) @ (task.tensor(task.functional_point) - p).unsqueeze(-1)).squeeze(-1)
    res = solve_pad_ik(chain, target, t @ R, a_full[:, chain.dofs], ReachParams(), refine_roll=False)
    a_new = a_full.clone()
    a_new[:, chain.dofs] = res.dofs
    q_new = hand.clamp_joints(hand.joints_from_dofs(a_new))
    d_new, ang_new = functional_metrics(task, q_new, T)
    free = penetration_depth(chain, res.dofs, T, task.energy.sdf) <= params.penetration_tolerance
    ok = (d_new <= params.functional_distance) & (ang_new <= angle_tol) & free
    out = q.clone()
    rows = torch.nonzero(todo).flatten()[ok]
    out[rows] = q_new[ok]
    return out


def approach_to_contact(task: FinishTask, q: torch.Tensor, T_object_palm: torch.Tensor) -> torch.Tensor:
    """Palm poses (B, 4, 4) moved along the palm's approach axis until the palm touches (GraspIt's approachToContact).

    The hand moves in steps of ``APPROACH_STEP`` up to ``approach_distance``; it stops at the first
    step where a palm sphere is within ``touch`` of the surface (or penetrates), provided no sphere
    penetrates deeper than ``penetration_tolerance`` on the way. A hand whose palm makes no such
    contact keeps its pose (GraspIt: "grasp from the initial position").
    """
    hand, params = task.hand, task.params
    if params.approach_distance <= 0:
        return T_object_palm
    B = q.shape[0]
    n = max(1, round(params.approach_distance / APPROACH_STEP))
    s = APPROACH_STEP * torch.arange(n + 1, dtype=hand.dtype, device=hand.device)  # (K,)
    axis = (T_object_palm[:, :3, :3] @ hand.palm_approach).unsqueeze(1)  # (B, 1, 3), object frame
    T = T_object_palm.unsqueeze(1).repeat(1, n + 1, 1, 1)
    T[..., :3, 3] = T[..., :3, 3] + s.view(1, -1, 1) * axis
    centers = hand.spheres(q.unsqueeze(1).expand(-1, n + 1, -1), T)  # (B, K, S, 3)
    d, _ = task.energy.sdf(centers)
    gap = d - hand.sphere_radius
    palm = hand.sphere_body == hand.palm_body
    palm_gap = torch.where(palm, gap, torch.inf).amin(dim=-1)  # (B, K)
    safe = torch.cumprod((gap.amin(dim=-1) >= -params.penetration_tolerance).to(torch.int64), dim=1).bool()
    touching = (palm_gap <= params.touch) & safe
    k = torch.argmax(touching.to(torch.int8), dim=1)
    k = torch.where(touching.any(dim=1), k, torch.zeros_like(k))
    return T[torch.arange(B, device=hand.device), k]


def finish(
    task: FinishTask,
    T_object_palm: torch.Tensor,
    q: torch.Tensor,
    generator: torch.Generator,
    groups: np.ndarray | None = None,
) -> Finished:
    """Palm poses (B, 4, 4) and joints (B, n_joints) finished: auto-grasp (the fingers other than the functional
    one close until contact), every metric, and the holding retries.

    The hand first approaches to contact (:func:`approach_to_contact`), the functional finger is
    re-solved onto the part where needed (:func:`refine_functional_finger`), then the other fingers
    close (:func:`stages.autograsp.close_fingers`); with ``params.holding_retries`` grasps that are
    functional without holding force closure are retried (:func:`retry_holding`, ``generator``
    draws the perturbations; ``groups`` (B,), the attempt of each grasp, spares attempts that
    already have a functional grasp; None: every grasp is its own group), and with
    ``params.palm_first_retries`` those still without closure are re-grasped palm first
    (:func:`retry_palm_first`), and with ``params.palm_first_near`` so are the grasps near the part in
    attempts that still have no functional grasp (:func:`rescue_targets`).
    """
    params = task.params
    T_object_palm = approach_to_contact(task, q, T_object_palm)
    if params.refine_functional:
        q = refine_functional_finger(task, q, T_object_palm)
    done = close_and_measure(task, T_object_palm, q)
    if params.holding_retries > 0:
        done = retry_holding(task, T_object_palm, q, done, generator, groups)
    if params.palm_first_retries > 0:
        done = retry_palm_first(task, done, generator, groups)
        if params.palm_first_near > 0:
            done = retry_palm_first(task, done, generator, groups, rescue_targets(done, params, groups))
    return done


def close_and_measure(
    task: FinishTask, T_object_palm: torch.Tensor, q: torch.Tensor, holding_only: bool = False
) -> Finished:
    """Close the fingers other than the functional one from ``q`` (B, n_joints) at the palm poses (B, 4, 4), and
    measure the grasps.

    With ``holding_only`` the epsilon and volume of all contacts (functional finger included) are not
    computed (left 0), nor the holding volume (NaN): the holding retries rank their variants by the
    holding epsilon alone.
    """
    hand, energy, params = task.hand, task.energy, task.params
    res = close_fingers(
        hand, q, T_object_palm, energy.sdf, keep_fingers=[task.finger], step=params.close_step, touch=params.touch,
        contact_distance=params.contact_distance, per_dof=True, self_collision=params.self_collision,
    )
    qc = res.q
    terms = energy(qc, T_object_palm)
    d, angle = functional_metrics(task, qc, T_object_palm)
    contacts = sphere_contacts(hand, qc, T_object_palm, energy.sdf, params.contact_distance)
    dist, points, push, touching = contacts.distance, contacts.points, contacts.push, contacts.touching
    # Fingers crossing each other count as penetration too (re-solving the functional finger onto the part
    # can move it into a holding finger; closing stops on other fingers but cannot undo that).
    penetration = torch.maximum((hand.sphere_radius - dist).amax(dim=-1), terms.self_overlap)
    kw = dict(friction=task.friction, object_center=task.tensor(task.object_center),
              object_radius=task.object_radius, edges=params.cone_edges)
    if holding_only:
        eps, vol = torch.zeros_like(dist[:, 0]), torch.zeros_like(dist[:, 0])
    else:
        eps, vol = epsilon_volume(points, push, touching, **kw)
    hold = touching & energy.holding_spheres.unsqueeze(0)
    # The retries rank variants by the holding epsilon alone: grasps provably open skip the hull.
    eps_h, vol_h = epsilon_volume(points, push, hold, **kw, volume=not holding_only)
    links = torch.zeros(touching.shape[0], hand.tree.n_bodies, dtype=hand.dtype, device=hand.device)
    links = links.index_add_(1, hand.sphere_body, touching.to(hand.dtype)) > 0
    a = hand.dofs_from_joints(qc)
    np_ = lambda x: x.detach().cpu().numpy()  # noqa: E731
    return Finished(
        T_object_palm=np_(T_object_palm),
        joints=np_(qc),
        dofs=np_(a),
        terms={
            "energy": np_(terms.energy),
            "contact": np_(terms.contact),
            "functional": np_(terms.functional),
            "palm": np_(terms.palm),
            "penetration": np_(penetration),
        },
        functional_distance=np_(d),
        functional_angle=np_(angle),
        contact_count=np_(links.sum(dim=-1)).astype(np.int32),
        epsilon=np_(eps),
        volume=np_(vol),
        epsilon_holding=np_(eps_h),
        volume_holding=np_(vol_h),
    )


def holding_dofs(hand: HandModel, finger: str) -> list[int]:
    """DOF (indices) that drive no joint of ``finger``: the holding posture the retries perturb."""
    own = hand.coupling[hand.finger_joints[finger]].abs().sum(dim=0) > 0
    return [d for d in range(hand.n_dof) if not bool(own[d])]


def retry_holding(
    task: FinishTask,
    T_object_palm: torch.Tensor,
    q_open: torch.Tensor,
    done: Finished,
    generator: torch.Generator,
    groups: np.ndarray | None = None,
) -> Finished:
    """Re-close functional grasps whose holding contacts lack force closure from perturbed holding postures.

    For every finished grasp whose functional finger is on the part (:meth:`Finished.pad_on_part`) and whose
    penetration is within ``max_penetration`` but whose holding epsilon is 0, ``holding_retries``
    variants of its closed posture are drawn: each DOF that drives no joint of the functional finger
    (:func:`holding_dofs`: the other fingers, the thumb's rotation and opposition, a spread not
    shared with it) moves by a uniform offset in ``[-retry_spread, retry_spread]`` rad, and the
    closing DOF among them (:func:`stages.autograsp.closing_dofs`) open by ``retry_spread`` more,
    clamped to the limits; the functional finger keeps its joints in ``q_open`` (B, n_joints), the
    pre-closing joints. In the first half of the variants the palm stays; in the second half (with
    ``params.retry_shift`` > 0) it moves by a uniform offset of up to
    ``retry_shift`` m along each palm axis and turns by up to ``10 * retry_shift`` rad about each,
    and the functional finger is re-solved onto the part where the move took it off
    (:func:`refine_functional_finger`): a one-DOF finger such as the Barrett's closes onto the same
    contact from any start, so only moving the palm changes its holding contacts. The variants
    close like the grasp (:func:`close_and_measure`), and the one with the largest positive holding
    epsilon that is still functional with penetration within ``max_penetration`` replaces the grasp
    (its palm pose, energies and metrics with it). Grasps no variant closes keep their first closing,
    so the retries can only turn a failing grasp into a functional one, never hide a failure. With
    ``groups`` (B,) (the attempt of each grasp), grasps of a group that already holds a functional
    grasp are not retried: the attempt's result is a functional grasp either way.
    """
    hand, finger, params = task.hand, task.finger, task.params
    todo = retry_targets(done, params, groups)
    dofs = holding_dofs(hand, finger)
    if len(todo) == 0 or not dofs:
        return done
    V = params.holding_retries
    rows = torch.as_tensor(todo, device=hand.device).repeat_interleave(V)
    # From the closed posture: every holding DOF moves by a uniform offset, and the closing ones open by
    # retry_spread on top, so that closing starts clear of the object and takes few steps.
    a = hand.dofs_from_joints(torch.as_tensor(done.joints, dtype=hand.dtype, device=hand.device)[rows])
    cols = torch.as_tensor(dofs, device=hand.device)
    opening = torch.zeros(hand.n_dof, dtype=hand.dtype, device=hand.device)
    for name, closing in closing_dofs(hand).items():
        if name != finger:
            for c in closing:
                opening[c.dof] = -float(c.direction) * params.retry_spread
    noise = (2.0 * torch.rand(len(rows), len(dofs), generator=generator, dtype=hand.dtype) - 1.0) * params.retry_spread
    moved = a[:, cols] + noise.to(hand.device) + opening[cols]
    a[:, cols] = torch.maximum(torch.minimum(moved, hand.a_upper[cols]), hand.a_lower[cols])
    # Joints from the perturbed DOF; the functional finger's joints are exactly those of q_open.
    q_var = hand.clamp_joints(hand.joints_from_dofs(a))
    own = torch.as_tensor(hand.finger_joints[finger], device=hand.device)
    q_var[:, own] = q_open[rows][:, own]
    T_var = T_object_palm[rows]
    if params.retry_shift > 0:
        # The second half of the variants also moves the palm by up to retry_shift along each palm axis and
        # turns it by up to 10 * retry_shift rad about each; the functional finger is re-solved onto the part.
        half = torch.arange(len(rows), device=hand.device) % V >= V // 2
        T_var = shift_palm(T_var, params.retry_shift, half, generator)
        q_var = refine_functional_finger(task, q_var, T_var)
    var = close_and_measure(task, T_var, q_var, holding_only=True)
    score = np.where(var.usable(params), var.epsilon_holding, 0.0)
    return keep_best_variants(task, done, todo, T_var, q_var, score)


def unsolved(done: Finished, params: PlanParams, groups: np.ndarray | None) -> np.ndarray:
    """(G,) bool: the grasp's group holds no functional grasp yet (None: every grasp is its own group)."""
    solved = done.usable(params) & (done.epsilon_holding > 0)
    return ~solved if groups is None else ~np.isin(groups, np.unique(groups[solved]))


def retry_targets(done: Finished, params: PlanParams, groups: np.ndarray | None) -> np.ndarray:
    """Rows (indices) of ``done`` to retry: functional but for holding closure, in no solved group."""
    retry = done.usable(params) & (done.epsilon_holding <= 0)
    return np.nonzero(retry & unsolved(done, params, groups))[0]


def rescue_targets(done: Finished, params: PlanParams, groups: np.ndarray | None) -> np.ndarray:
    """Rows (indices) of ``done`` to re-grasp palm first although their pad is off the part: in no solved
    group, not usable (:meth:`Finished.usable`: those had their retries), the pad within
    ``params.palm_first_near`` of the part at any angle (the re-grasp re-solves the finger) and
    penetration within ``max_penetration``."""
    near = (done.functional_distance <= params.palm_first_near) & (done.terms["penetration"] <= params.max_penetration)
    return np.nonzero(near & ~done.usable(params) & unsolved(done, params, groups))[0]


def keep_best_variants(
    task: FinishTask, done: Finished, todo: np.ndarray, T_var: torch.Tensor, q_var: torch.Tensor, score: np.ndarray
) -> Finished:
    """``done`` with each grasp ``todo[i]`` replaced by its best-scoring variant, where that scores above 0.

    The variants are V consecutive rows per grasp of ``T_var`` (len(todo) * V, 4, 4), ``q_var`` and
    ``score`` (their holding epsilon where usable, else 0). The chosen ones are closed again with every
    metric (closing is deterministic: the same grasp).
    """
    score = score.reshape(len(todo), -1)
    V = score.shape[1]
    best = score.argmax(axis=1)
    won = np.nonzero(score[np.arange(len(todo)), best] > 0)[0]
    if len(won) == 0:
        return done
    pick = torch.as_tensor(won * V + best[won], device=task.hand.device)
    var = close_and_measure(task, T_var[pick], q_var[pick])
    return replace_rows(done, todo[won], var)


def replace_rows(done: Finished, rows: np.ndarray, var: Finished) -> Finished:
    """``done`` with its grasps ``rows`` (R,) replaced by the R grasps of ``var``."""
    arrays = {f.name: getattr(done, f.name).copy() for f in dataclasses.fields(Finished) if f.name != "terms"}
    terms = {name: value.copy() for name, value in done.terms.items()}
    for j, g in enumerate(rows):
        for name in arrays:
            arrays[name][g] = getattr(var, name)[j]
        for name in terms:
            terms[name][g] = var.terms[name][j]
    return Finished(terms=terms, **arrays)


def shift_palm(
    T_object_palm: torch.Tensor, shift: float, mask: torch.Tensor, generator: torch.Generator
) -> torch.Tensor:
    """Palm poses (B, 4, 4) moved by uniform offsets of up to ``shift`` m along each palm axis and turned by up
    to ``10 * shift`` rad about each, where ``mask`` (B,) is set (the others keep their pose)."""
    B, dt, dev = T_object_palm.shape[0], T_object_palm.dtype, T_object_palm.device
    u = (2.0 * torch.rand(B, 6, generator=generator, dtype=dt) - 1.0).to(dev)
    u = u * torch.tensor([shift] * 3 + [10.0 * shift] * 3, dtype=dt, device=dev) * mask.unsqueeze(-1).to(dt)
    J = torch.eye(4, dtype=dt, device=dev).repeat(B, 1, 1)
    J[:, :3, :3] = torch.linalg.matrix_exp(torch.cross(
        u[:, 3:].unsqueeze(-2).expand(-1, 3, -1), torch.eye(3, dtype=dt, device=dev).expand(B, -1, -1), dim=-1
    ).transpose(-1, -2))
    J[:, :3, 3] = u[:, :3]
    return T_object_palm @ J


def palm_first(
    task: FinishTask, T_object_palm: torch.Tensor, q: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Palm poses (B, 4, 4), joints (B, n_joints) and which succeeded (B,): the grasps re-placed palm first.

    The other fingers' closing DOF open to their limits; the hand moves along the palm's approach
    axis, up to ``params.palm_first_distance``, until a palm sphere is within ``touch`` of the surface,
    no sphere of the opened fingers penetrating deeper than ``penetration_tolerance`` on the way (the
    functional finger is left out: it is placed next), by conservative advancement (each step as long
    as the palm's gap, or as keeps the other spheres within the tolerance, at most
    ``PALM_FIRST_ITERATIONS`` steps). Then the functional finger is re-solved onto the functional point facing t by the
    reach stage's pad IK, the palm's roll about its approach axis free (the palm turns about its
    own contact point, so it keeps touching). A grasp succeeds when its palm touched and the pad
    meets the functional tolerances with the palm and functional finger within
    ``penetration_tolerance``; the other fingers are left open, to be closed by the caller.
    """
    hand, energy, finger, params = task.hand, task.energy, task.finger, task.params
    B = q.shape[0]
    a = hand.dofs_from_joints(q)
    for name, closing in closing_dofs(hand).items():
        if name != finger:
            for c in closing:
                a[:, c.dof] = hand.a_lower[c.dof] if c.direction > 0 else hand.a_upper[c.dof]
    q_open = hand.clamp_joints(hand.joints_from_dofs(a))
    own = torch.as_tensor(hand.finger_joints[finger], device=hand.device)
    q_open[:, own] = q[:, own]
    # Conservative advancement: a move by s along the axis changes no sphere's distance by more than s, so
    # each step takes the palm's gap, or what keeps the other spheres within the tolerance if less.
    axis = T_object_palm[:, :3, :3] @ hand.palm_approach  # (B, 3), object frame
    centers = hand.spheres(q_open, T_object_palm)  # (B, S, 3)
    palm = hand.sphere_body == hand.palm_body
    holding = energy.holding_spheres & ~palm
    s = torch.zeros(B, dtype=hand.dtype, device=hand.device)
    touching = torch.zeros(B, dtype=torch.bool, device=hand.device)
    moving = torch.ones(B, dtype=torch.bool, device=hand.device)
    for _ in range(PALM_FIRST_ITERATIONS):
        d, _ = energy.sdf(centers + (s.unsqueeze(-1) * axis).unsqueeze(1))
        gap = d - hand.sphere_radius  # (B, S)
        palm_gap = torch.where(palm, gap, torch.inf).amin(dim=-1)
        others = torch.where(holding, gap, torch.inf).amin(dim=-1)
        touching = (palm_gap <= params.touch) & (others >= -params.penetration_tolerance)
        step = torch.minimum(palm_gap, others + params.penetration_tolerance).clamp_min(0.0)
        step = torch.minimum(step, params.palm_first_distance - s)
        moving = ~touching & (step > 1e-6) & (palm_gap >= -params.penetration_tolerance)
        if not bool(moving.any()):
            break
        s = torch.where(moving, s + step, s)
    T_new = T_object_palm.clone()
    T_new[:, :3, 3] = T_new[:, :3, 3] + s.unsqueeze(-1) * axis
    chain = FingerChain(hand, finger)
    t = task.tensor(task.direction)
    R, p = T_new[:, :3, :3], T_new[:, :3, 3]
    target = (R.transpose(-1, -2) @ (task.tensor(task.functional_point) - p).unsqueeze(-1)).squeeze(-1)
    a_open = hand.dofs_from_joints(q_open)
    res = solve_pad_ik(chain, target, t @ R, a_open[:, chain.dofs], ReachParams(), refine_roll=True)
    T_new = T_new @ roll_about_approach(chain, res.roll)
    a_open[:, chain.dofs] = res.dofs
    q_new = hand.clamp_joints(hand.joints_from_dofs(a_open))
    dist, angle = functional_metrics(task, q_new, T_new)
    free = penetration_depth(chain, res.dofs, T_new, energy.sdf) <= params.penetration_tolerance
    ok = touching & (dist <= params.functional_distance)
    ok &= (angle <= math.radians(params.functional_angle_deg)) & free
    return T_new, q_new, ok


def retry_palm_first(
    task: FinishTask,
    done: Finished,
    generator: torch.Generator,
    groups: np.ndarray | None = None,
    todo: np.ndarray | None = None,
) -> Finished:
    """Re-grasp palm first the functional grasps whose holding contacts still lack force closure.

    The common failure this targets (measured on the Barrett): the fingertips touch and the palm
    hangs 1-3 cm off the object, so the holding contacts are two fingertips, which cannot close.
    For each such grasp (chosen as in :func:`retry_holding`), ``palm_first_retries`` variants
    start from its palm pose, all but the first moved by :func:`shift_palm` (``palm_first_shift``);
    each is re-placed by :func:`palm_first` (the palm onto the object, the functional finger
    re-solved onto the part) and its other fingers close (:func:`close_and_measure`). The variant
    with the largest positive holding epsilon that is functional with penetration within
    ``max_penetration`` replaces the grasp; grasps no variant closes stay as they are. ``todo``
    (indices) names other grasps to re-grasp instead (:func:`rescue_targets`).
    """
    hand, params = task.hand, task.params
    todo = retry_targets(done, params, groups) if todo is None else todo
    V = params.palm_first_retries
    if len(todo) == 0 or V == 0:
        return done
    rows = torch.as_tensor(todo, device=hand.device).repeat_interleave(V)
    T0 = torch.as_tensor(done.T_object_palm, dtype=hand.dtype, device=hand.device)[rows]
    moved = torch.arange(len(rows), device=hand.device) % V > 0
    T0 = shift_palm(T0, params.palm_first_shift, moved, generator)
    q0 = torch.as_tensor(done.joints, dtype=hand.dtype, device=hand.device)[rows]
    T_var, q_var, ok = palm_first(task, T0, q0)
    ok_rows = torch.nonzero(ok).flatten()
    if len(ok_rows) == 0:
        return done
    var = close_and_measure(task, T_var[ok_rows], q_var[ok_rows], holding_only=True)
    score = np.zeros(len(rows))
    score[ok_rows.cpu().numpy()] = np.where(var.usable(params), var.epsilon_holding, 0.0)
    return keep_best_variants(task, done, todo, T_var, q_var, score)
