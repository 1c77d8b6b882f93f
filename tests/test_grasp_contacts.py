"""Contacts of a closed grasp (stages/grasp_contacts.py) against a sphere's closed-form geometry.

Reference: a ball of radius R at the origin, whose distance |x| - R, nearest surface point R x / |x|
and inward normal -x / |x| are exact; the SDF grid the function reads is sampled from the same
closed form, so what is checked is the function's use of it (gaps, points, pushes, thinning).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from pipeline.config import compose
from stages.grasp_contacts import CONTACT_CELL, sphere_contacts, thin_contacts
from stages.hand_model import HandModel
from stages.object_geometry import SDFGrid

f64 = torch.float64
RADIUS = 0.05  # m, the ball
CONTACT_DISTANCE = 0.002  # m, the plan's default


@pytest.fixture(scope="module")
def ball() -> SDFGrid:
    h = 0.0025
    axis = np.arange(-0.2, 0.2 + 1e-9, h)
    X, Y, Z = np.meshgrid(axis, axis, axis, indexing="ij")
    return SDFGrid(np.sqrt(X**2 + Y**2 + Z**2) - RADIUS, np.full(3, -0.2), h)


def palm_on_ball(hand: HandModel, height: float, tilt: np.ndarray) -> np.ndarray:
    """A palm pose (4, 4) with the palm's approach axis toward the ball's centre (tilted by the rotation
    vector ``tilt``) and its contact point ``height`` m above the surface."""
    R_align, _ = Rotation.align_vectors([[0.0, 0.0, -1.0]], [hand.palm_approach.numpy()])
    R = Rotation.from_rotvec(tilt).as_matrix() @ R_align.as_matrix()
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = R @ (R_align.as_matrix().T @ np.array([0.0, 0.0, RADIUS + height])) - R @ hand.palm_point.numpy()
    return T


def test_contacts_match_the_ball_closed_form(ball: SDFGrid) -> None:
    hand = HandModel.load(compose(["+hand=shadow"])["hand"]["metadata"])
    rng = np.random.default_rng(0)
    T = np.stack([palm_on_ball(hand, h, rng.normal(0.0, 0.15, 3)) for h in (0.002, 0.004, 0.006, 0.008)])
    eigen = torch.as_tensor(rng.uniform(-0.5, 0.5, (4, hand.eigen_basis.shape[0])), dtype=f64)
    q = hand.clamp_joints(hand.joints_from_dofs(hand.dofs_from_eigen(eigen)))
    found = sphere_contacts(hand, q, torch.as_tensor(T), ball, CONTACT_DISTANCE)

    centers = hand.spheres(q, torch.as_tensor(T)).numpy()  # (G, S, 3)
    norm = np.linalg.norm(centers, axis=-1)
    gap_true = norm - RADIUS - hand.sphere_radius.numpy()
    assert np.allclose(found.distance.numpy(), norm - RADIUS, atol=1e-4)  # trilinear: O(h^2 / R)
    # Every sphere clearly within the contact distance touches before thinning, none clearly beyond it.
    clear_in, clear_out = gap_true < CONTACT_DISTANCE - 1e-4, gap_true > CONTACT_DISTANCE + 1e-4
    touching = found.touching.numpy()
    assert not (touching & clear_out).any()
    assert clear_in.sum() >= 10 and touching.sum() < clear_in.sum()  # several touch, thinning drops some
    # Each kept contact is the nearest surface point, pushing along the inward normal.
    true_point = RADIUS * centers / norm[..., None]
    assert np.abs(found.points.numpy()[touching] - true_point[touching]).max() < 3e-4  # grid-gradient error
    cos = (found.push.numpy()[touching] * (-centers / norm[..., None])[touching]).sum(-1)
    assert cos.min() > 0.999
    # Thinning keeps, per link and cell, the sphere with the smallest gap.
    body = hand.sphere_body.numpy()
    cells = np.floor(found.points.numpy() / CONTACT_CELL).astype(int)
    for g in range(len(T)):
        for s in np.nonzero(clear_in[g])[0]:
            same = (body == body[s]) & (cells[g] == cells[g, s]).all(-1) & (gap_true[g] <= CONTACT_DISTANCE)
            kept = np.nonzero(same & touching[g])[0]
            assert len(kept) >= 1 and gap_true[g, kept].min() <= gap_true[g][same].min() + 1e-4


def test_contacts_are_thinned_to_one_per_link_and_cell() -> None:
    points = torch.tensor([[[0.001, 0.0, 0.0], [0.004, 0.0, 0.0], [0.001, 0.0, 0.0], [0.031, 0.0, 0.0]]], dtype=f64)
    gap = torch.tensor([[0.0005, 0.0001, 0.0002, 0.0003]], dtype=f64)
    body = torch.tensor([3, 3, 4, 3])
    keep = thin_contacts(points, gap, body)
    # Spheres 0 and 1 share link 3 and a cell: the closer (1) stays; 2 is on another link, 3 in another cell.
    assert keep.tolist() == [[False, True, True, True]]
