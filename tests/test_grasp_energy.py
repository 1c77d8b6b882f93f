"""The planner's energies (stages/grasp_energy.py) against closed forms on planes, spheres and hand-made heatmaps."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from stages.errors import ConfigError
from stages.grasp_energy import (
    ALIGN_OFFSET,
    EnergyWeights,
    PalmEnergyParams,
    contact_energy,
    functional_energy,
    hybrid_energy,
    palm_energy,
)
from stages.object_geometry import SDFGrid

f64 = torch.float64


def plane(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The half space z < 0: distance z, gradient +z."""
    return x[..., 2], torch.tensor([0.0, 0.0, 1.0], dtype=x.dtype).expand_as(x)


def ball(radius: float):  # noqa: ANN201
    def sdf(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        r = torch.linalg.norm(x, dim=-1)
        return r - radius, x / r.unsqueeze(-1)

    return sdf


def tilted(theta: float) -> torch.Tensor:
    """A unit normal tilted by theta from -z (facing the plane straight on at theta = 0)."""
    return torch.tensor([math.sin(theta), 0.0, -math.cos(theta)], dtype=f64)


def one(position: list[float], normal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.tensor([[position]], dtype=f64), normal.reshape(1, 1, 3)


def test_contact_on_the_surface_facing_it_has_zero_energy() -> None:
    pos, nrm = one([0.01, -0.02, 0.0], tilted(0.0))
    assert float(contact_energy(pos, nrm, plane)) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("height", [0.001, 0.004, 0.02])
@pytest.mark.parametrize("theta", [0.0, 0.3, 1.2, math.pi])
def test_contact_energy_is_distance_in_mm_plus_50_times_misalignment(height: float, theta: float) -> None:
    pos, nrm = one([0.0, 0.0, height], tilted(theta))
    expected = 1000.0 * height + 50.0 * (1.0 - math.cos(theta))
    assert float(contact_energy(pos, nrm, plane)) == pytest.approx(expected, rel=1e-9, abs=1e-9)


def test_contact_slightly_inside_still_faces_the_surface() -> None:
    depth = 0.5 * ALIGN_OFFSET
    pos, nrm = one([0.0, 0.0, -depth], tilted(0.0))
    assert float(contact_energy(pos, nrm, plane)) == pytest.approx(1000.0 * depth, rel=1e-9)


def test_contact_energy_on_a_sphere_and_the_mask() -> None:
    R = 0.05
    dirs = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.6, 0.8], [0.0, 0.0, -1.0]], dtype=f64)
    heights = torch.tensor([0.002, 0.01, 0.03], dtype=f64)
    pos = (dirs * (R + heights).unsqueeze(-1)).unsqueeze(0)
    nrm = (-dirs).unsqueeze(0).clone()
    nrm[0, 2] = torch.tensor([1.0, 0.0, 0.0], dtype=f64)  # the third contact looks sideways: 90 degrees off
    per = 1000.0 * heights + torch.tensor([0.0, 0.0, 50.0], dtype=f64)
    assert float(contact_energy(pos, nrm, ball(R))) == pytest.approx(float(per.mean()), rel=1e-9)
    mask = torch.tensor([True, False, True])
    assert float(contact_energy(pos, nrm, ball(R), mask)) == pytest.approx(float(per[mask].mean()), rel=1e-9)


def test_contact_energy_through_an_sdf_grid_of_a_sphere() -> None:
    # The stage's own SDF grid (trilinear) against the analytic sphere: within the grid's error.
    R, h = 0.04, 0.0025
    axes = np.arange(-0.06, 0.0601, h)
    grid = np.stack(np.meshgrid(axes, axes, axes, indexing="ij"), -1)
    sdf = SDFGrid(np.linalg.norm(grid, axis=-1) - R, np.full(3, axes[0]), h)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(1, 50, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    heights = rng.uniform(0.0, 0.01, size=(1, 50, 1))
    pos = torch.as_tensor(d * (R + heights))
    nrm = -torch.as_tensor(d)
    expected = float(1000.0 * heights.mean())
    assert float(contact_energy(pos, nrm, sdf)) == pytest.approx(expected, abs=0.15)


def patch(half: float = 0.01, step: float = 0.0005) -> tuple[torch.Tensor, torch.Tensor]:
    """Dense samples of the square z = 0, |x|, |y| <= half, normals +z (a button's face)."""
    a = np.arange(-half, half + 1e-12, step)
    xy = np.stack(np.meshgrid(a, a, indexing="ij"), -1).reshape(-1, 2)
    pts = np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)
    return torch.as_tensor(pts), torch.tensor([0.0, 0.0, 1.0], dtype=f64).expand(len(pts), 3)


def test_functional_energy_over_the_part_and_off_it() -> None:
    pts, nrm_part = patch()
    # Two pad contacts over the part, facing it: their heights in mm.
    pos = torch.tensor([[[0.0, 0.0, 0.003], [0.004, -0.002, 0.001]]], dtype=f64)
    nrm = torch.tensor([0.0, 0.0, -1.0], dtype=f64).expand(1, 2, 3)
    assert float(functional_energy(pos, nrm, pts, nrm_part)) == pytest.approx(2.0, abs=1e-6)
    # A contact 2 cm beside the part edge, 5 mm up, facing down: GraspIt's direction to the nearest
    # part point (the edge at x = 0.01), offset by ALIGN_OFFSET along the part's inward normal.
    c = np.array([0.03, 0.0, 0.005])
    p = np.array([0.01, 0.0, 0.0]) - c
    u = p - ALIGN_OFFSET * np.array([0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    expected = 1000.0 * np.linalg.norm(p) + 50.0 * (1.0 - u @ np.array([0.0, 0.0, -1.0]))
    e = functional_energy(torch.as_tensor(c).reshape(1, 1, 3), nrm[:, :1], pts, nrm_part)
    assert float(e) == pytest.approx(expected, rel=1e-6)


def test_palm_energy_algorithm_2() -> None:
    heat = torch.tensor([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]], dtype=f64)
    scores = torch.tensor([0.9, 0.05, 0.5], dtype=f64)
    params = PalmEnergyParams(omega=0.1, max_energy=777.0, score_gain=10.0)
    palm = torch.tensor([[0.0, 0.0, 0.004], [0.098, 0.0, 0.0], [0.0, 0.09, 0.003]], dtype=f64)
    e = palm_energy(palm, heat, scores, params)
    d3 = 1000.0 * math.hypot(0.01, 0.003)
    assert e.tolist() == pytest.approx([4.0 - 9.0, 777.0, d3 - 5.0])


def test_hybrid_energy_and_weight_validation() -> None:
    w = EnergyWeights.from_mapping({"alpha": 0.75, "beta": 0.2, "gamma": 0.05}, "plan.weights")
    e = hybrid_energy(torch.tensor([10.0]), torch.tensor([20.0]), torch.tensor([-4.0]), w)
    assert float(e) == pytest.approx(7.5 + 4.0 - 0.2)
    with pytest.raises(ConfigError, match=r"plan\.weights\.beta = -0\.1: expected a non-negative weight"):
        EnergyWeights.from_mapping({"alpha": 1.0, "beta": -0.1, "gamma": 0.1}, "plan.weights")
    with pytest.raises(ConfigError, match="sum to 1.1: expected alpha"):
        EnergyWeights.from_mapping({"alpha": 0.8, "beta": 0.2, "gamma": 0.1}, "plan.weights")
    with pytest.raises(ConfigError, match="unknown weight 'delta'"):
        EnergyWeights.from_mapping({"alpha": 1.0, "beta": 0.0, "gamma": 0.0, "delta": 0.0}, "plan.weights")
    with pytest.raises(ConfigError, match="plan.weights.gamma = None"):
        EnergyWeights.from_mapping({"alpha": 1.0, "beta": 0.0}, "plan.weights")
