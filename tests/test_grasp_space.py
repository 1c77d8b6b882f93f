"""The planner's search space (stages/grasp_space.py): axis-angle rotations against scipy, GraspIt's state
distance, the eigengrasp map and the encode/decode round trip."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from conftest import hand_of
from scipy.spatial.transform import Rotation

from stages import grasp_space

f64 = torch.float64



def test_axis_angle_rotations_match_scipy() -> None:
    rng = np.random.default_rng(0)
    theta, phi, alpha = rng.uniform(0, np.pi, 50), rng.uniform(-np.pi, np.pi, 50), rng.uniform(0, np.pi, 50)
    axis = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
    expected = Rotation.from_rotvec(axis * alpha[:, None]).as_matrix()
    R = grasp_space.rotation_from_axis_angle(*(torch.as_tensor(v) for v in (theta, phi, alpha)))
    assert np.allclose(R.numpy(), expected, atol=1e-12)
    back = grasp_space.axis_angle_from_rotation(expected)
    assert np.allclose(grasp_space.rotation_from_axis_angle(*torch.as_tensor(back).unbind(-1)).numpy(), expected, atol=1e-10)
    assert (back[:, 0] >= 0).all() and (back[:, 0] <= np.pi).all() and (back[:, 2] <= np.pi + 1e-12).all()


def test_state_distance_is_graspits_rule() -> None:
    a = torch.tensor([0.0, 0.0, 0.0, 0.5, 0.2, 0.3], dtype=f64)
    b = a.clone()
    b[0] = 0.03
    assert float(grasp_space.state_distance(a, b, object_radius=0.1)) == pytest.approx(0.3)
    c = a.clone()
    c[5] = 0.3 + 0.8  # the same axis, 0.8 rad further
    assert float(grasp_space.state_distance(a, c, object_radius=0.1)) == pytest.approx(0.5 * 0.8 / math.pi)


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
    lo, hi = grasp_space.eigen_ranges(hand)
    for k in range(len(hand.eigen_names)):
        for end, out in ((lo[k], lo[k] - 0.5), (hi[k], hi[k] + 0.5)):
            x0, x1 = torch.zeros(len(hand.eigen_names), dtype=f64), torch.zeros(len(hand.eigen_names), dtype=f64)
            x0[k], x1[k] = end, out
            assert torch.allclose(hand.dofs_from_eigen(x0), hand.dofs_from_eigen(x1))


@pytest.mark.parametrize(
    ("name", "finger", "free", "holding"),
    [("shadow", "ff", True, ()), ("shadow", "th", False, ()), ("barrett", "f1", True, ()), ("shadow", "ff", True, ("th",)),
     ("barrett", "f1", True, ("f3",))],
)
def test_space_encode_decode_round_trips(name: str, finger: str, free: bool, holding: tuple[str, ...]) -> None:
    hand = hand_of(name)
    center = np.array([0.01, -0.02, 0.05])
    space = grasp_space.GraspSpace.build(hand, center, finger, free, holding)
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
    free_names = [n.removeprefix("dof:") for n in space.variables.names[6 + space.n_eigen :]]
    assert space.free_dofs == [hand.dof_names.index(n) for n in free_names]
    if free:
        assert space.finger_dofs == hand.own_dofs(finger)
        assert "spread" not in [hand.dof_names[d] for d in space.finger_dofs]  # shared DOF stay eigengrasp-driven
    # A free holding finger's DOF take the state's values, the others follow the amplitudes.
    assert space.free_holding_dofs == [d for f in holding for d in hand.own_dofs(f)]
    if holding:
        np.testing.assert_array_equal(a[:, space.free_holding_dofs].numpy(), x[:, 6 + space.n_eigen + len(space.finger_dofs) :])
        eigen_only = [d for d in range(hand.n_dof) if d not in space.free_dofs]
        driven = hand.dofs_from_eigen(x[:, 6 : 6 + space.n_eigen])
        assert torch.allclose(a[:, eigen_only], driven[:, eigen_only])


def test_a_free_holding_finger_that_is_functional_adds_nothing() -> None:
    hand = hand_of("shadow")
    space = grasp_space.GraspSpace.build(hand, np.zeros(3), "th", True, ("th", "mf"))
    assert space.finger_dofs == hand.own_dofs("th") and space.free_holding_dofs == hand.own_dofs("mf")


