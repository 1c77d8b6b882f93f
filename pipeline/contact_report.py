"""The contacts of a planned grasp, link by link: what holds the object and which way it pushes.

A stored grasp keeps its contact count and Ferrari-Canny epsilons, not the contacts themselves.
This module recomputes them from the grasp's joints and palm pose with the plan stage's own rule
(:func:`stages.grasp_contacts.sphere_contacts` on the sample stage's SDF grid, the plan's
``contact_distance``), so a user can see why a grasp lacks holding force closure: e.g. a palm that
does not touch, or holding contacts that all push the same way. The run summary lists them and
the grasp figure marks them. The points and pushes come from the SDF grid (``sample.sdf_spacing``,
2.5 mm by default): against the exact mesh they are within half a spacing almost everywhere, and
within about two at concave edges, where the grid blurs the gradient (tests/test_contact_report.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import minimize

from stages.artifacts import ApproachSamples, Grasps, format_epsilon
from stages.grasp_contacts import sphere_contacts
from stages.hand_model import HandModel
from stages.object_geometry import SDFGrid

#: Contact roles: the palm, a holding finger's link, the functional finger's link.
ROLES = ("palm", "holding", "functional")


@dataclass(frozen=True)
class GraspContact:
    """One contact of a grasp (object frame).

    Attributes:
        link: the hand body touching.
        finger: its finger, or None for the palm.
        role: ``palm``, ``holding`` (another finger) or ``functional`` (the functional finger).
        point: (3,) the surface point touched, metres.
        push: (3,) unit direction the contact pushes the object (the inward surface normal).
        gap: collision sphere's distance to the surface minus its radius, metres (negative: penetrating).
        sphere: the index of that collision sphere (:attr:`HandModel.sphere_body`).
    """

    link: str
    finger: str | None
    role: str
    point: np.ndarray
    push: np.ndarray
    gap: float
    sphere: int


def grasp_joint_values(hand: HandModel, grasps: Grasps, index: int) -> np.ndarray:
    """Joint values (n_joints,), radians, of grasp row ``index`` in :attr:`HandModel.joint_names` order.

    ``grasps.joints`` columns follow ``grasps.joint_names``; they are matched to the hand by name.

    Raises:
        ValueError: the grasps' joints are not the hand's.
    """
    if sorted(grasps.joint_names) != sorted(hand.joint_names):
        raise ValueError(
            f"grasps' joints {grasps.joint_names} are not the joints of hand {hand.name!r} ({hand.joint_names})"
        )
    row = np.asarray(grasps.joints[index], dtype=np.float64)
    return np.array([row[grasps.joint_names.index(name)] for name in hand.joint_names])


def _check_row(hand: HandModel, grasps: Grasps, index: int) -> None:
    if grasps.hand_name != hand.name:
        raise ValueError(f"grasps are of hand {grasps.hand_name!r}, not {hand.name!r}")
    n = len(np.asarray(grasps.energy))
    if not 0 <= index < n:
        raise ValueError(f"grasp index {index}: expected 0..{n - 1}")


def _sdf(hand: HandModel, samples: ApproachSamples) -> SDFGrid:
    return SDFGrid(samples.sdf_values, samples.sdf_origin, samples.sdf_spacing, device=hand.device, dtype=hand.dtype)


def _grasp_state(
    hand: HandModel, sdf: SDFGrid, grasps: Grasps, index: int, contact_distance: float
) -> tuple[list[GraspContact], tuple[float, np.ndarray]]:
    """The contacts of grasp row ``index`` and its palm offset (:func:`palm_offset`), from one sphere query."""
    _check_row(hand, grasps, index)
    dt, dev = hand.dtype, hand.device
    q = torch.as_tensor(grasp_joint_values(hand, grasps, index), dtype=dt, device=dev).unsqueeze(0)
    T = np.asarray(grasps.T_object_palm[index], dtype=np.float64)
    found = sphere_contacts(hand, q, torch.as_tensor(T, dtype=dt, device=dev).unsqueeze(0), sdf, contact_distance)
    finger_of_sphere = hand.sphere_fingers().cpu().numpy()
    body = hand.sphere_body.cpu().numpy()
    gap = (found.distance - hand.sphere_radius)[0].cpu().numpy()
    points, push = found.points[0].cpu().numpy(), found.push[0].cpu().numpy()
    out = []
    for s in np.nonzero(found.touching[0].cpu().numpy())[0]:
        f = int(finger_of_sphere[s])
        finger = None if f < 0 else hand.finger_names[f]
        role = "palm" if finger is None else "functional" if finger == grasps.finger else "holding"
        out.append(GraspContact(hand.tree.body_names[int(body[s])], finger, role, points[s], push[s], float(gap[s]),
                                int(s)))
    order = {name: k for k, name in enumerate(hand.finger_names)}
    out.sort(key=lambda c: (-1 if c.finger is None else order[c.finger], c.link, c.gap))
    palm = (hand.sphere_body == hand.palm_body).cpu().numpy()
    return out, (float(gap[palm].min()), T[:3, :3] @ hand.palm_approach.cpu().numpy())


def grasp_contacts(
    hand: HandModel, samples: ApproachSamples, grasps: Grasps, index: int, contact_distance: float
) -> list[GraspContact]:
    """The contacts of grasp row ``index`` (as the plan stage counts them), palm first, then by finger.

    Args:
        hand: the hand of ``grasps``.
        samples: the sample stage's result of the grasps' object (its SDF grid).
        grasps: the plan stage's result.
        index: the grasp row.
        contact_distance: a collision sphere within this distance of the surface touches, metres
            (the plan's ``contact_distance``).

    Raises:
        ValueError: grasps of another hand, or an index out of range.
    """
    return _grasp_state(hand, _sdf(hand, samples), grasps, index, contact_distance)[0]


def palm_offset(hand: HandModel, samples: ApproachSamples, grasps: Grasps, index: int) -> tuple[float, np.ndarray]:
    """The palm of grasp row ``index``: its collision spheres' smallest gap to the surface (metres, negative:
    penetrating) and its approach axis (3,) in the object frame (the direction a palm contact pushes).

    Raises:
        ValueError: as :func:`grasp_contacts`.
    """
    return _grasp_state(hand, _sdf(hand, samples), grasps, index, 0.0)[1]


def holding_cone(contacts: Sequence[GraspContact]) -> tuple[np.ndarray, float] | None:
    """The narrowest cone around the holding contacts' (palm included) push directions: its axis (3,)
    and half-angle, degrees; None without holding contacts or when no cone narrower than 90 degrees holds them.

    Every holding contact force lies in its friction cone (half-angle ``atan(mu)``) about its push, so
    when the half-angle plus ``atan(mu)`` is below 90 degrees every holding force has a positive
    component along the axis: no combination of them resists the object moving along it, and the
    grasp has no holding force closure, whatever the contact forces (:func:`one_sided`). The axis
    maximises the smallest cosine to the pushes (a small convex problem, solved by SLSQP from
    their mean direction).
    """
    pushes = np.array([c.push for c in contacts if c.role != "functional"], dtype=np.float64)
    if len(pushes) == 0:
        return None
    mean = pushes.mean(axis=0)
    start = mean / max(float(np.linalg.norm(mean)), 1e-12)
    best = start
    if len(pushes) > 1:
        x0 = np.append(start, float((pushes @ start).min()))
        res = minimize(
            lambda x: -x[3], x0, method="SLSQP",
            constraints=[{"type": "ineq", "fun": lambda x: pushes @ x[:3] - x[3]},
                         {"type": "ineq", "fun": lambda x: 1.0 - x[:3] @ x[:3]}],
        )
        d = res.x[:3] / max(float(np.linalg.norm(res.x[:3])), 1e-12)
        if (pushes @ d).min() > (pushes @ best).min():
            best = d
    worst = float((pushes @ best).min())
    if worst <= 0.0:
        return None
    return best, math.degrees(math.acos(min(1.0, worst)))


def one_sided(contacts: Sequence[GraspContact], friction: float) -> bool:
    """True when the holding contacts provably cannot give force closure: all their friction cones
    (coefficient ``friction``) lie strictly on one side of a plane through the origin (:func:`holding_cone`)."""
    cone = holding_cone(contacts)
    return cone is not None and cone[1] + math.degrees(math.atan(friction)) < 90.0


def _yes(flag: object) -> str:
    return "yes" if flag else "no"


def _mm(metres: float) -> str:
    text = f"{1e3 * metres:.1f}"
    return "0.0" if text == "-0.0" else text


def _direction(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:+.2f}" for x in v) + "]"


def palm_facing(contacts: Sequence[GraspContact], palm_axis: np.ndarray) -> str | None:
    """How a palm that does not touch would push, given its approach axis (3,) (:func:`palm_offset`), against
    the holding contacts' pushes (:func:`holding_cone`): ``"against"`` (its contact would oppose them, so
    touching could close the grasp), ``"along"`` (it would push the same way: touching cannot make one-sided
    holding contacts two-sided) or ``"across"`` (cosine to the cone's axis within 0.5); None without a cone."""
    cone = holding_cone(contacts)
    if cone is None:
        return None
    cos = float(palm_axis @ cone[0])
    return "against" if cos < -0.5 else "along" if cos > 0.5 else "across"


def contact_summary(
    contacts: Sequence[GraspContact], friction: float, palm: tuple[float, np.ndarray] | None = None
) -> str:
    """One line: whether the palm touches, the finger links that touch, and how the holding contacts push.

    With ``palm`` (:func:`palm_offset`), a palm that does not touch is said how far off it is and whether it faces
    against the holding pushes (its contact would oppose them), along them or across them.
    """
    links = {role: len({c.link for c in contacts if c.role == role}) for role in ROLES}
    cone = holding_cone(contacts)
    palm_text = "palm touches" if links["palm"] else "palm does not touch"
    if not links["palm"] and palm is not None:
        palm_text += f" ({_mm(palm[0])} mm off"
        facing = palm_facing(contacts, palm[1])
        if facing is not None:
            palm_text += f"; facing {facing} the holding pushes"
        palm_text += ")"
    if cone is None:
        pushes = "no holding contacts" if links["palm"] + links["holding"] == 0 else (
            "holding pushes span more than a half-space")
    else:
        pushes = f"holding pushes within {cone[1]:.0f} deg of {_direction(cone[0])}"
        if one_sided(contacts, friction):
            pushes += f" (one-sided at friction {friction:g}: no holding force closure possible)"
    return (
        f"{palm_text}; {links['holding']} holding and {links['functional']} functional finger links touch "
        f"({len(contacts)} contact points); {pushes}"
    )


def contact_table(contacts: Sequence[GraspContact]) -> list[str]:
    """Markdown table of the contacts by link: finger, role, contact points, mean push (object frame), gap."""
    lines = ["| link | finger | role | contact points | mean push direction (object frame) | smallest gap (mm) |",
             "|---|---|---|---|---|---|"]
    for link in dict.fromkeys(c.link for c in contacts):  # first-seen order: palm, then by finger
        on = [c for c in contacts if c.link == link]
        push = np.mean([c.push for c in on], axis=0)
        push /= max(float(np.linalg.norm(push)), 1e-12)
        lines.append(
            f"| {link} | {on[0].finger or '-'} | {on[0].role} | {len(on)} | {_direction(push)} | "
            f"{_mm(min(c.gap for c in on))} |"
        )
    return lines


def contact_records(contacts: Sequence[GraspContact]) -> list[dict[str, object]]:
    """The contacts as JSON-ready records (``summary.json``)."""
    return [
        {"link": c.link, "finger": c.finger, "role": c.role, "point_m": [round(float(x), 6) for x in c.point],
         "push": [round(float(x), 4) for x in c.push], "gap_m": round(c.gap, 6), "sphere": c.sphere}
        for c in contacts
    ]


@dataclass(frozen=True)
class ContactReport:
    """The contacts of a plan result's shown grasp (:meth:`Grasps.best_index`) and of each attempt's result.

    Attributes:
        shown: row of the shown grasp. contacts: its contacts.
        attempts: (attempt, row, contacts) of each attempt's result (its rank-0 grasp).
        friction: the Coulomb coefficient of the plan's metrics.
        contact_distance: the plan's contact distance, metres.
        palms: row -> :func:`palm_offset` of the shown grasp and each attempt's result.
    """

    shown: int
    contacts: list[GraspContact]
    attempts: list[tuple[int, int, list[GraspContact]]]
    friction: float
    contact_distance: float
    palms: dict[int, tuple[float, np.ndarray]]

    def summary(self, row: int, contacts: Sequence[GraspContact]) -> str:
        """:func:`contact_summary` of grasp ``row`` (the shown grasp or an attempt's result) with its palm."""
        return contact_summary(contacts, self.friction, self.palms.get(row))

    def markdown(self, grasps: Grasps) -> list[str]:
        """The summary's contact section: the shown grasp's contacts, then one line per attempt."""
        lines = [
            "", f"## Contacts of grasp {self.shown} (the shown grasp)", "",
            self.summary(self.shown, self.contacts) + f"; holding epsilon "
            f"{format_epsilon(float(grasps.epsilon_holding[self.shown]))}.", "",
            *contact_table(self.contacts),
            "", "## Each attempt's result", "",
            "| attempt | grasp | functional grasp | pad on the part | holding epsilon | contacts |",
            "|---|---|---|---|---|---|",
        ]
        for attempt, row, contacts in self.attempts:
            lines.append(
                f"| {attempt} | {row} | {_yes(grasps.success[row])} | {_yes(grasps.functional_ok[row])} | "
                f"{format_epsilon(float(grasps.epsilon_holding[row]))} | {self.summary(row, contacts)} |"
            )
        return lines

    def record(self) -> dict[str, object]:
        """JSON-ready: the shown grasp's contacts and each attempt's (``summary.json``)."""
        return {
            "shown_grasp": self.shown,
            "friction": self.friction,
            "palm_gap_m": round(self.palms[self.shown][0], 6),
            "contacts": contact_records(self.contacts),
            "attempts": [
                {"attempt": a, "grasp": row, "palm_gap_m": round(self.palms[row][0], 6), "contacts": contact_records(c)}
                for a, row, c in self.attempts
            ],
        }


def contact_report(
    hand: HandModel, samples: ApproachSamples, grasps: Grasps, contact_distance: float, friction: float
) -> ContactReport:
    """The :class:`ContactReport` of a plan result (``contact_distance`` m and ``friction``: the plan's)."""
    shown = grasps.best_index()
    rows = [
        (int(a), int(np.nonzero((grasps.attempt == a) & (grasps.rank == 0))[0][0]))
        for a in np.unique(grasps.attempt)
    ]
    sdf = _sdf(hand, samples)
    states = {row: _grasp_state(hand, sdf, grasps, row, contact_distance) for row in {shown, *(r for _, r in rows)}}
    return ContactReport(
        shown, states[shown][0], [(a, row, states[row][0]) for a, row in rows], friction, contact_distance,
        {row: palm for row, (_, palm) in states.items()},
    )


#: Why an attempt's result is or is not a functional grasp (:func:`verdict`), in table order.
VERDICTS = ("functional grasp", "pad off the part", "penetration", "holding one-sided, palm off",
            "holding one-sided, palm on", "holding closure missing, palm off", "holding closure missing, palm on")


def verdict(grasps: Grasps, row: int, contacts: Sequence[GraspContact], friction: float) -> str:
    """One of :data:`VERDICTS` for grasp ``row`` with its ``contacts``: the first of the functional-grasp checks it
    fails, in the order pad on the part, holding force closure, penetration; for a closure miss, whether the
    holding contacts are one-sided (:func:`one_sided`) and whether the palm touches."""
    if grasps.success[row]:
        return VERDICTS[0]
    if not grasps.functional_ok[row]:
        return VERDICTS[1]
    if grasps.force_closure[row]:  # the pad on the part and closure, yet no functional grasp: penetration
        return VERDICTS[2]
    palm = "palm on" if any(c.role == "palm" for c in contacts) else "palm off"
    return f"holding {'one-sided' if one_sided(contacts, friction) else 'closure missing'}, {palm}"
