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
finger's *gap* is the smallest SDF distance minus radius over the collision
spheres on the bodies its closing joints move. A step that leaves the gap above
``-touch`` is taken; a step that would push it below ``-touch`` is bisected
(on the fraction of the step) to the gap's zero, to within ``step / 2**12``. A finger stops
when its gap is at most ``touch`` (it touches) or all its closing DOF are at their
limits; a finger that already touches at the start does not move. So closing never
creates penetration beyond ``touch`` as seen by the SDF grid (the grid's own
interpolation error comes on top). Collisions between the hand's own links are
not checked: with nothing in reach every finger closes to its limit, given
``max_steps * step`` covers its widest closing DOF (the Shadow J0 spans 3.142 rad,
more than the default 300 x 0.01 rad).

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

#: Bisections of a step that would penetrate: contact is found to within step / 2**12 rad.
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

    q0 = q.to(device=dev, dtype=dt)
    T = T_object_palm.to(device=dev, dtype=dt)
    a0 = hand.dofs_from_joints(q0)  # (B, n_dof)

    def joints(a: torch.Tensor) -> torch.Tensor:
        # Only the change of DOF is mapped back, so joints that no closing DOF drives stay bit-exact.
        return q0 + (a - a0) @ hand.coupling.T

    # Only spheres that closing moves are queried (the palm's are most of them and never move).
    used = torch.nonzero(masks.any(dim=0)).flatten()
    masks, radius = masks[:, used], hand.sphere_radius[used]
    body, center = hand.sphere_body[used], hand.sphere_center[used]

    def gaps(a: torch.Tensor) -> torch.Tensor:
        """Per-finger gap (B, F): min over its spheres of SDF distance minus radius, metres."""
        d, _ = sdf(hand.forward(joints(a), T).transform_points(body, center))
        clearance = (d - radius).unsqueeze(1)  # (B, 1, S)
        return torch.where(masks, clearance, torch.inf).amin(dim=-1)

    def remaining(a: torch.Tensor) -> torch.Tensor:
        """Per-finger distance (B, F, n_dof) each closing DOF may still move toward its limit, >= 0 rad."""
        left = direction * (limit - a.unsqueeze(1))
        # Rounding can leave a DOF an ulp short of its limit: that counts as at the limit.
        return torch.where(left > LIMIT_TOL, left, 0.0)

    a = a0.clone()
    moving = closes.expand(q0.shape[0], -1).clone()  # (B, F)
    touched = torch.zeros_like(moving)
    if bool(moving.any()):
        start = gaps(a) <= touch
        touched = moving & start
        moving &= ~start & (remaining(a).sum(-1) > 0)
    for _ in range(max_steps):
        if not bool(moving.any()):
            break
        # Each DOF moves a full step or up to its limit, never backward (DOF past a limit stay put).
        delta = direction * torch.minimum(remaining(a), torch.tensor(step, dtype=dt, device=dev))  # (B, F, n_dof)
        delta = delta * moving.unsqueeze(-1)

        ones = moving.to(dt)
        g = gaps(_advance(a, delta, ones))
        over = moving & (g < -touch)
        fraction = ones
        if bool(over.any()):
            # Bisect the fraction of the step for the gap's zero: the gap at lo stays >= 0 (it is
            # > touch at 0) and that at hi < 0, so lo ends touching within step / 2**BISECTIONS.
            lo, hi = torch.zeros_like(ones), torch.ones_like(ones)
            for _ in range(BISECTIONS):
                mid = 0.5 * (lo + hi)
                gm = gaps(_advance(a, delta, torch.where(over, mid, 0.0)))
                deep = gm < 0
                lo = torch.where(over & ~deep, mid, lo)
                hi = torch.where(over & deep, mid, hi)
            fraction = torch.where(over, lo, fraction)
        a = _advance(a, delta, fraction)
        hit = moving & (g <= touch)
        touched |= hit
        moving &= ~hit & (remaining(a).sum(-1) > 0)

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
