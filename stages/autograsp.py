"""GraspIt's auto-grasp: close the fingers onto the object until they touch, then collect contacts.

Which DOF close, and in which direction, is read from the hand model (no per-hand
table): a DOF *closes* a finger when

1. every joint it drives lies on that one finger's chain (``hand.finger_joints``),
   so DOF shared by several fingers, such as the Barrett spread, stay put; and
2. at the reference pose (every DOF at 0 clamped into its limits, the pose the
   reach stage rests fingers in) moving it turns that finger's pad along the pad's
   outward normal: ``|cos(dp/da, n_pad)| >= 0.5``. Flexion does (cosine 0.89-0.99
   on the shipped hands); abduction and the Shadow thumb's rotation THJ5 and
   opposition THJ4 move the pad sideways (cosine 0) and keep their values. The
   cosine's sign is the closing direction: +1 closes toward ``a_upper`` (flexion on
   both shipped hands), -1 toward ``a_lower``.

Closing (batched over grasps, every grasp and finger in lockstep): every closing
DOF of every finger not kept moves ``step`` rad toward its closing limit. A
DOF's *gap* is the smallest SDF distance minus radius over the collision spheres
on the bodies its joints move, a finger's gap the smallest over its closing DOF.
A step that leaves the finger's gap at or above ``-touch`` is taken; where a step
would push it below ``-touch``, that finger's step fraction halves and it tries
again on the next iteration (a bisection on the fraction of the step, up to 12
halvings, spread over the iterations so that each iteration is one batched
distance query for every grasp and finger), until a step lands within
``[-touch, touch]``. By default a finger stops as a whole when
its gap is at most ``touch`` (it touches) and each DOF at its limit. With
``per_dof`` (GraspIt's auto-grasp, which the planner uses), a DOF stops when a link
it moves touches (its own gap is at most ``touch``) or it reaches its limit, so
the links beyond a touching link keep closing and wrap the object: a Shadow
finger whose proximal phalanx touches first stops J3 while J0 curls the middle
and distal phalanges on (a finger with one DOF, as the Barrett's, stops as a
whole either way). A DOF (or, by default, a finger) whose links already touch at
the start does not move. So closing never
creates penetration beyond ``touch`` as seen by the SDF grid (the grid's own
interpolation error comes on top). With ``self_collision`` (the planner's
setting, GraspIt's behaviour) a link also stops on the other fingers' links,
kept fingers included: the gap is then the smaller of the SDF gap and the gap to
the other fingers' collision spheres, both where they are and where they would
step (so no pair of fingers ends crossed whichever of them moves). Without it,
collisions between the hand's own links are not checked: with nothing in reach
every finger closes to its limit, given ``max_steps * step`` covers its widest
closing DOF (the Shadow J0 spans 3.142 rad, more than the default 300 x 0.01 rad).

Contacts are the hand's virtual contacts (``hand.contacts``) within
``contact_distance`` of the surface, projected onto it along the SDF gradient.
They are a sparse set (one to five per link): a finger can touch with a sphere
between two of them and contribute no contact.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from stages.errors import HandSpecError
from stages.hand_model import HandModel
from stages.object_geometry import SDFGrid

#: Smallest |cos(pad velocity, pad normal)| for a DOF to count as closing (60 degrees).
CLOSING_COSINE = 0.5

#: Halvings of a step that would penetrate: contact is found to within step / 2**12 rad.
BISECTIONS = 12

#: A DOF closer than this to its closing limit is at it, radians.
LIMIT_TOL = 1e-9


@dataclass(frozen=True)
class ClosingDof:
    """A DOF that closes a finger: its index in ``hand.dof_names`` and direction (+1: toward a_upper)."""

    dof: int
    direction: int


@dataclass(frozen=True)
class AutoGraspResult:
    """Fingers closed onto the object, with the contacts they make.

    Attributes:
        q: joint values after closing, (B, n_joints), radians, dtype and device of the input ``q``.
        contact_points: virtual contacts projected onto the object surface, (B, C, 3), metres,
            C = ``len(hand.contact_body)``, in the object frame.
        contact_normals: inward unit object normals at those points (object surface normal negated:
            the direction the hand pushes), (B, C, 3).
        valid: (B, C) bool, contacts within ``contact_distance`` of the surface.
        touched: (B, n_fingers) bool, fingers that stopped on contact (False for fingers at their
            limits, kept fingers and fingers without closing DOF).
    """

    q: torch.Tensor
    contact_points: torch.Tensor
    contact_normals: torch.Tensor
    valid: torch.Tensor
    touched: torch.Tensor


def closing_dofs(hand: HandModel) -> dict[str, list[ClosingDof]]:
    """The DOF that close each finger, by the rule in the module docstring; finger name -> DOF list."""
    a_ref = torch.clamp(torch.zeros(hand.n_dof, dtype=hand.dtype, device=hand.device), hand.a_lower, hand.a_upper)
    q_ref = hand.joints_from_dofs(a_ref)
    pad_normal = hand.pads(q_ref).normal  # (n_fingers, 3)
    chain_of = {name: set(joints) for name, joints in hand.finger_joints.items()}
    out: dict[str, list[ClosingDof]] = {name: [] for name in hand.finger_names}
    for d in range(hand.n_dof):
        driven = set(torch.nonzero(hand.coupling[:, d]).flatten().tolist())
        owners = [name for name, chain in chain_of.items() if driven & chain]
        if len(owners) != 1 or not driven <= chain_of[owners[0]]:
            continue
        name = owners[0]
        f = hand.finger_index(name)
        jac = hand.finger_jacobian(q_ref, name) @ hand.coupling[hand.finger_joints[name], d]  # (3,)
        speed = float(torch.linalg.norm(jac))
        if speed < 1e-9:
            continue
        cosine = float(jac @ pad_normal[f]) / speed
        if abs(cosine) >= CLOSING_COSINE:
            out[name].append(ClosingDof(d, 1 if cosine > 0 else -1))
    return out


def finger_sphere_masks(hand: HandModel, closing: dict[str, list[ClosingDof]]) -> torch.Tensor:
    """(n_fingers, n_spheres) bool: the spheres on bodies moved by each finger's closing joints.

    Raises:
        HandSpecError: when two fingers' closing joints move a common sphere (fingers could not
            then stop individually).
    """
    masks = torch.zeros(len(hand.finger_names), len(hand.sphere_body), dtype=torch.bool, device=hand.device)
    for f, name in enumerate(hand.finger_names):
        dofs = [c.dof for c in closing[name]]
        if not dofs:
            continue
        joints = torch.nonzero(hand.coupling[:, dofs].abs().sum(dim=1) > 0).flatten()
        moved = hand.tree.moves[:, joints].any(dim=1)  # (n_bodies,)
        masks[f] = moved[hand.sphere_body]
    shared = masks.sum(dim=0) > 1
    if bool(shared.any()):
        bodies = sorted({hand.tree.body_names[int(b)] for b in hand.sphere_body[shared]})
        raise HandSpecError(f"hand {hand.name!r}: bodies {bodies} are moved by the closing DOF of several fingers")
    return masks


def _advance(a: torch.Tensor, delta: torch.Tensor, fraction: torch.Tensor) -> torch.Tensor:
    """DOF ``a`` (B, n_dof) moved by ``fraction`` (B, F) of each finger's step ``delta`` (B, F, n_dof).

    Fingers' closing DOF are disjoint, so the sum over fingers moves each DOF by its own finger's step.
    """
    return a + (fraction.unsqueeze(-1) * delta).sum(dim=1)


def close_fingers(
    hand: HandModel,
    q: torch.Tensor,
    T_object_palm: torch.Tensor,
    sdf: SDFGrid,
    keep_fingers: Sequence[str] = (),
    step: float = 0.01,
    touch: float = 0.0002,
    max_steps: int = 300,
    contact_distance: float = 0.002,
    per_dof: bool = False,
    self_collision: bool = False,
) -> AutoGraspResult:
    """Close every finger not in ``keep_fingers`` onto the object until it touches or hits its limits.

    Args:
        hand: the hand.
        q: joint values before closing, (B, n_joints), radians, consistent with the coupling
            (``hand.joints_from_dofs`` of some DOF values; otherwise closing moves from its
            least-squares DOF values and keeps the inconsistency).
        T_object_palm: palm poses in the object frame, (B, 4, 4), metres.
        sdf: the object's signed distance grid (object frame, metres, negative inside).
        keep_fingers: names of fingers that keep their joint values (e.g. the functional finger).
        step: closing step of every closing DOF, radians (> 0).
        touch: contact tolerance, metres (>= 0): a finger touches when a sphere's SDF distance minus
            radius is at most ``touch``, and closing never brings it below ``-touch``.
        max_steps: most closing steps (a finger still moving after them stops where it is).
        contact_distance: a virtual contact counts when its |SDF distance| is at most this, metres.
        per_dof: each closing DOF stops when a link it moves touches (GraspIt); False: a finger
            stops as a whole when any of its links touches.
        self_collision: links also stop on the other fingers (kept ones included), as GraspIt's
            auto-grasp stops on any collision: a gap is then the smaller of the SDF gap and the gap
            to other fingers' spheres (:meth:`HandModel.self_collision_spheres`).

    Returns:
        The closed joint values and the contacts, see :class:`AutoGraspResult`. Only the joints
        driven by closing DOF change, by ``coupling @ (change of those DOF)``; all others keep
        their input values exactly.
    """
    if q.ndim != 2 or q.shape[-1] != hand.n_joints:
        raise ValueError(f"q: expected shape (B, {hand.n_joints}), got {tuple(q.shape)}")
    if T_object_palm.shape != (q.shape[0], 4, 4):
        raise ValueError(f"T_object_palm: expected shape ({q.shape[0]}, 4, 4), got {tuple(T_object_palm.shape)}")
    if not step > 0:
        raise ValueError(f"step: expected an angle > 0 rad, got {step}")
    if not touch >= 0:
        raise ValueError(f"touch: expected a distance >= 0 m, got {touch}")
    if max_steps < 0:
        raise ValueError(f"max_steps: expected a count >= 0, got {max_steps}")
    if not contact_distance >= 0:
        raise ValueError(f"contact_distance: expected a distance >= 0 m, got {contact_distance}")
    kept = {hand.finger_index(name) for name in keep_fingers}  # unknown names raise HandSpecError

    dt, dev = hand.dtype, hand.device
    closing = closing_dofs(hand)
    masks = finger_sphere_masks(hand, closing)  # (F, S)
    n_fingers = len(hand.finger_names)
    direction = torch.zeros(n_fingers, hand.n_dof, dtype=dt, device=dev)  # (F, n_dof), +-1 on closing DOF
    for f, name in enumerate(hand.finger_names):
        if f not in kept:
            for c in closing[name]:
                direction[f, c.dof] = float(c.direction)
    closes = direction.abs().sum(dim=1) > 0  # (F,)
    limit = torch.where(direction > 0, hand.a_upper, hand.a_lower)  # closing limit per finger and DOF
    # The closing DOF of the fingers that close, one row each: DOF index, finger, spheres its joints move.
    rows = [(c.dof, f) for f, name in enumerate(hand.finger_names) if f not in kept for c in closing[name]]
    dof_index = torch.tensor([d for d, _ in rows], dtype=torch.long, device=dev)
    dof_finger = torch.tensor([f for _, f in rows], dtype=torch.long, device=dev)
    dof_masks = torch.zeros(len(rows), len(hand.sphere_body), dtype=torch.bool, device=dev)  # (K, S)
    for k, (d, _) in enumerate(rows):
        moved = hand.tree.moves[:, torch.nonzero(hand.coupling[:, d]).flatten()].any(dim=1)  # (n_bodies,)
        dof_masks[k] = moved[hand.sphere_body]
    finger_of_dof = torch.nn.functional.one_hot(dof_finger, n_fingers).to(torch.bool).T if rows else (
        torch.zeros(n_fingers, 0, dtype=torch.bool, device=dev))  # (F, K)

    q0 = q.to(device=dev, dtype=dt)
    T = T_object_palm.to(device=dev, dtype=dt)
    a0 = hand.dofs_from_joints(q0)  # (B, n_dof)

    def joints(a: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
        # Only the change of DOF is mapped back, so joints that no closing DOF drives stay bit-exact.
        if rows is None:
            return q0 + (a - a0) @ hand.coupling.T
        return q0[rows] + (a - a0[rows]) @ hand.coupling.T

    # Only spheres that closing moves are queried (the palm's are most of them and never move).
    masks_all, dof_masks_all = masks, dof_masks  # (F, n_spheres), (K, n_spheres)
    used = torch.nonzero(masks.any(dim=0)).flatten()
    masks, radius = masks[:, used], hand.sphere_radius[used]
    dof_masks = dof_masks[:, used]
    body, center = hand.sphere_body[used], hand.sphere_center[used]

    # Finger against finger: the closing-moved spheres among the self-collision ones (rows) against every
    # finger's (columns), of other fingers only.
    if self_collision:
        own = hand.self_collision_spheres()
        own_finger = hand.sphere_fingers()[own]
        own_moved = torch.nonzero(masks_all[:, own].any(dim=0)).flatten()  # indices into ``own``
        cross = own_finger[own_moved].unsqueeze(1) != own_finger.unsqueeze(0)  # (M, S2)
        radius_sum = hand.sphere_radius[own][own_moved].unsqueeze(1) + hand.sphere_radius[own].unsqueeze(0)
        moved_of_dof = torch.stack([moved_k[own][own_moved] for moved_k in dof_masks_all]) if rows else (
            torch.zeros(0, len(own_moved), dtype=torch.bool, device=dev))  # (K, M)
        moved_of_finger = masks_all[:, own][:, own_moved]  # (F, M)

    def gaps(
        a: torch.Tensor, T: torch.Tensor, others: torch.Tensor | None = None, rows: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Per-finger gap (B, F) and per-closing-DOF gap (B, K): min over the spheres they move of SDF distance
        minus radius, metres, and with self-collision of the distance to other fingers' spheres minus both
        radii, at ``a`` (palm poses ``T``) and (conservatively, whichever of the two others end at) at
        ``others`` (B, S2, 3); and the self-collision spheres at ``a`` (None without self-collision)."""
        poses = hand.forward(joints(a, rows), T)
        d, _ = sdf(poses.transform_points(body, center))
        clearance = (d - radius).unsqueeze(1)  # (B, 1, S)
        per_finger = torch.where(masks, clearance, torch.inf).amin(dim=-1)
        per_dof = torch.where(dof_masks, clearance, torch.inf).amin(dim=-1)
        if not self_collision:
            return per_finger, per_dof, None
        c = poses.transform_points(hand.sphere_body[own], hand.sphere_center[own])  # (B, S2, 3)
        near = torch.cdist(c[:, own_moved], c)
        if others is not None:
            near = torch.minimum(near, torch.cdist(c[:, own_moved], others))
        gap = torch.where(cross, near - radius_sum, torch.inf).amin(dim=-1).unsqueeze(1)  # (B, 1, M)
        per_finger = torch.minimum(per_finger, torch.where(moved_of_finger, gap, torch.inf).amin(dim=-1))
        per_dof = torch.minimum(per_dof, torch.where(moved_of_dof, gap, torch.inf).amin(dim=-1))
        return per_finger, per_dof, c

    def finger_any(x: torch.Tensor) -> torch.Tensor:
        """(B, F): some closing DOF of the finger is set in ``x`` (B, K)."""
        return (x.unsqueeze(1) & finger_of_dof.unsqueeze(0)).any(dim=-1)

    def dof_vector(x: torch.Tensor) -> torch.Tensor:
        """(B, n_dof) float: the closing-DOF flags ``x`` (B, K) at their DOF."""
        out = torch.zeros(x.shape[0], hand.n_dof, dtype=dt, device=dev)
        return out.index_copy(1, dof_index, x.to(dt)) if len(dof_index) else out

    def remaining(a: torch.Tensor) -> torch.Tensor:
        """Per-finger distance (B, F, n_dof) each closing DOF may still move toward its limit, >= 0 rad."""
        left = direction * (limit - a.unsqueeze(1))
        # Rounding can leave a DOF an ulp short of its limit: that counts as at the limit.
        return torch.where(left > LIMIT_TOL, left, 0.0)

    def stop_gap(g_f: torch.Tensor, g_k: torch.Tensor) -> torch.Tensor:
        """(B, K): the gap that stops each closing DOF: its own (per_dof) or its finger's."""
        return g_k if per_dof else g_f[:, dof_finger]

    def left_k(a: torch.Tensor) -> torch.Tensor:
        """(B, K): closing DOF not yet at their closing limits."""
        return remaining(a)[:, dof_finger, dof_index] > 0

    a = a0.clone()
    B = q0.shape[0]
    moving_k = torch.ones(B, len(rows), dtype=torch.bool, device=dev)  # (B, K)
    moving = closes.expand(B, -1).clone()  # (B, F)
    touched = torch.zeros_like(moving)
    # Each finger's step fraction, halved where a step would push it below -touch (a bisection
    # spread over the iterations, so every iteration is one batched distance query for all
    # fingers); its halvings, and the steps it has taken.
    fraction = torch.ones(B, n_fingers, dtype=dt, device=dev)
    halvings = torch.zeros(B, n_fingers, dtype=torch.long, device=dev)
    taken = torch.zeros(B, n_fingers, dtype=torch.long, device=dev)
    c_now = None  # the self-collision spheres at ``a`` (with self_collision)
    if bool(moving.any()):
        g_f, g_k, c_now = gaps(a, T)
        touched = moving & (g_f <= touch)
        moving_k &= (stop_gap(g_f, g_k) > touch) & left_k(a)
        moving = finger_any(moving_k)
    # Fingers' spheres are disjoint and each moves with its own finger's DOF only, so one query at
    # the candidate gives every finger's gap to the object whether or not the others' steps are taken;
    # against other fingers, the gap is to both where they are and where they would step.
    for _ in range(max_steps * (BISECTIONS + 2)):
        if not bool(moving.any()):
            break
        # Each moving DOF moves (a fraction of) a full step or up to its limit, never backward
        # (DOF past a limit stay put).
        delta = direction * torch.minimum(remaining(a), torch.tensor(step, dtype=dt, device=dev))  # (B, F, n_dof)
        delta = delta * dof_vector(moving_k).unsqueeze(1)
        trial = torch.where(moving, fraction, 0.0)
        a_trial = _advance(a, delta, trial)
        # Only grasps with a finger still moving are queried: closing ends with a long tail of few movers.
        active = moving.any(dim=1)
        if bool(active.all()):
            g_f_new, g_k_new, c_new = gaps(a_trial, T, c_now)
        else:
            rows_on = torch.nonzero(active).flatten()
            g_f_on, g_k_on, c_on = gaps(a_trial[rows_on], T[rows_on], None if c_now is None else c_now[rows_on],
                                        rows_on)
            g_f_new, g_k_new = g_f.index_copy(0, rows_on, g_f_on), g_k.index_copy(0, rows_on, g_k_on)
            c_new = None if c_now is None else c_now.index_copy(0, rows_on, c_on)
        ok = moving & (g_f_new >= -touch)
        over = moving & ~ok
        a = _advance(a, delta, torch.where(ok, trial, 0.0))
        if c_new is not None:
            c_now = torch.where(ok[:, own_finger].unsqueeze(-1), c_new, c_now)
        g_f = torch.where(ok, g_f_new, g_f)
        g_k = torch.where(ok[:, dof_finger], g_k_new, g_k)
        taken += ok.long()
        fraction = torch.where(over, 0.5 * fraction, fraction)
        halvings += over.long()
        # Bisected to within step / 2**BISECTIONS: the finger is at the gap's zero (touching).
        stuck = over & (halvings > BISECTIONS)
        touched |= (ok & (g_f <= touch)) | stuck
        before = moving_k
        moving_k = moving_k & (stop_gap(g_f, g_k) > touch) & left_k(a)
        moving_k &= ~(stuck | (taken >= max_steps))[:, dof_finger]
        # A finger whose set of moving DOF changed starts again from a full step.
        reset = finger_any(before & ~moving_k)
        fraction = torch.where(reset, 1.0, fraction)
        halvings = torch.where(reset, 0, halvings)
        moving = finger_any(moving_k)

    q_out = joints(a)
    world = hand.contacts(q_out, T)
    d, grad = sdf(world.position)
    norm = torch.linalg.norm(grad, dim=-1)
    outward = grad / norm.clamp_min(1e-12).unsqueeze(-1)
    # A vanishing gradient (a grid cell straddling a medial axis) gives no normal: no contact there.
    valid = (d.abs() <= contact_distance) & (norm > 1e-6)
    return AutoGraspResult(
        q=q_out.to(dtype=q.dtype, device=q.device),
        contact_points=world.position - d.unsqueeze(-1) * outward,
        contact_normals=-outward,
        valid=valid,
        touched=touched,
    )
