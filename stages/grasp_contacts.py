"""Contacts of a closed grasp, as GraspIt collects them after auto-grasp, from the collision spheres.

A collision sphere touches when its SDF gap (distance minus radius) is at most ``contact_distance``.
Its contact is the surface point nearest the sphere's centre (the centre moved back along the SDF
gradient by its distance), pushing on the object along the inward normal. Neighbouring spheres of
one link touch together, so only one contact per link and ``CONTACT_CELL`` cube of the object frame
is kept (the closest sphere): that leaves the wrench hull's shape and the per-link contact count.
These contacts give the plan stage's Ferrari-Canny metrics (:mod:`stages.grasp_quality`) and the
contact reports of a stored grasp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from stages.hand_model import HandModel
from stages.object_geometry import SDFGrid

#: Contacts after closing: one per link and cube of this size (object frame), metres.
CONTACT_CELL = 0.015


@dataclass(frozen=True)
class SphereContacts:
    """Contacts of G grasps, one slot per collision sphere (S of them), object frame.

    Attributes:
        centers: (G, S, 3) sphere centres, metres.
        distance: (G, S) SDF distance of the centres, metres (negative inside the object).
        points: (G, S, 3) nearest surface points, metres.
        push: (G, S, 3) unit inward surface normals: the direction each contact pushes the object.
        touching: (G, S) bool, the kept contacts (within the contact distance, thinned).
    """

    centers: torch.Tensor
    distance: torch.Tensor
    points: torch.Tensor
    push: torch.Tensor
    touching: torch.Tensor


def thin_contacts(points: torch.Tensor, gap: torch.Tensor, body: torch.Tensor) -> torch.Tensor:
    """(G, S) bool: for each grasp, link and CONTACT_CELL cell of the contact points (G, S, 3), the closest sphere."""
    cell = torch.floor(points / CONTACT_CELL).to(torch.long)
    keep = torch.zeros(gap.shape, dtype=torch.bool, device=gap.device)
    for g in range(points.shape[0]):
        _, group = torch.unique(torch.cat([body.unsqueeze(-1), cell[g]], dim=-1), dim=0, return_inverse=True)
        closest = torch.full((int(group.max()) + 1,), math.inf, dtype=gap.dtype, device=gap.device)
        closest = closest.scatter_reduce(0, group, gap[g], reduce="amin")
        keep[g] = gap[g] <= closest[group]
    return keep


def sphere_contacts(
    hand: HandModel, q: torch.Tensor, T_object_palm: torch.Tensor, sdf: SDFGrid, contact_distance: float
) -> SphereContacts:
    """The contacts of grasps with joints ``q`` (G, n_joints) at palm poses ``T_object_palm`` (G, 4, 4).

    ``sdf`` is the object's signed distance grid (object frame); a sphere touches within
    ``contact_distance`` metres of the surface.
    """
    centers = hand.spheres(q, T_object_palm)
    dist, grad = sdf(centers)
    outward = grad / torch.linalg.norm(grad, dim=-1, keepdim=True).clamp_min(1e-12)
    points = centers - dist.unsqueeze(-1) * outward
    gap = dist - hand.sphere_radius
    touching = (gap <= contact_distance) & thin_contacts(points, gap, hand.sphere_body)
    return SphereContacts(centers=centers, distance=dist, points=points, push=-outward, touching=touching)
