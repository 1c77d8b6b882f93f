"""TorchScript replay of batched functions (stages/tracing.py): the same results bit for bit, or an error.

References: the functions run as plain Python on the same inputs.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stages.object_geometry import SDFGrid
from stages.tracing import TracedBatch, trace


def sphere_grid() -> SDFGrid:
    """The signed distance of a 3 cm sphere on a 2 mm grid spanning +-5 cm."""
    axis = np.arange(-0.05, 0.0501, 0.002)
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
    return SDFGrid(np.sqrt(x**2 + y**2 + z**2) - 0.03, origin=(-0.05, -0.05, -0.05), spacing=0.002)


def test_a_trace_recorded_inside_the_grid_is_exact_outside_it() -> None:
    # The grid's distance takes a Python branch when some point lies outside the grid; a trace recorded on
    # points inside it must still add the distance to the grid for points outside.
    grid = sphere_grid()
    gen = torch.Generator().manual_seed(0)
    inside = (torch.rand(40, 3, generator=gen, dtype=torch.float64) - 0.5) * 0.08
    outside = (torch.rand(40, 3, generator=gen, dtype=torch.float64) - 0.5) * 0.3
    assert bool(((outside.abs() > 0.05).any(dim=-1)).any())
    traced = trace(lambda x: grid(x), inside)
    for x in (inside, outside, torch.cat([inside, outside])):
        d, g = grid(x)
        d_t, g_t = traced(x)
        assert torch.equal(d, d_t) and torch.equal(g, g_t)


def test_tracing_a_branch_on_values_is_an_error() -> None:
    def clipped(x: torch.Tensor) -> torch.Tensor:
        return x.clamp(max=1.0) if bool((x > 1.0).any()) else x

    with pytest.raises(RuntimeError, match="Python boolean"):
        trace(clipped, torch.zeros(4, 3))


def test_one_trace_per_shape_class_serves_every_batch_size() -> None:
    w = torch.linspace(-1.0, 1.0, 9, dtype=torch.float64).reshape(3, 3)

    def f(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # A branch on the batch's size, as forward kinematics takes one: the shape class keys it.
        y = x @ w if x.shape[:-1].numel() > 8 else (x.unsqueeze(-2) * w.T).sum(-1)
        return torch.sin(y).amax(dim=-1), y.clone()

    batched = TracedBatch(f, shape_class=lambda x: x.shape[0] > 8)
    gen = torch.Generator().manual_seed(1)
    for n in (3, 5, 8, 9, 20, 1):
        x = torch.rand(n, 3, generator=gen, dtype=torch.float64)
        for a, b in zip(f(x), batched(x), strict=True):
            assert a.shape == b.shape and torch.equal(a, b)
    assert set(batched.traces) == {False, True}
