"""The sample stage: approach points spread evenly over the object's surface.

Paper, section IV-A: the object's surface is sampled into N potential approach
points (N = 500). Points are a farthest-point subset of dense area-uniform
surface samples, so they cover the surface evenly (every surface point lies
within about one spacing sqrt(area / N) of an approach point), and are
reproducible by seed. The stage also builds the object's query geometry (SDF
grid and dense samples) once, so later stages read it from the cache.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from stages.artifacts import ApproachSamples
from stages.errors import ConfigError
from stages.object_geometry import compute_sdf_grid, farthest_point_indices, sample_surface, sdf_grid_spec
from stages.object_model import ObjectModel
from stages.params import get_float, get_int, reject_unknown


@dataclass(frozen=True)
class SampleParams:
    """Parameters of the sample stage (config group ``sample``).

    Attributes:
        points: number N of approach points.
        surface_samples: number M of dense surface samples (M >= N).
        sdf_spacing: SDF grid cell, metres.
        sdf_margin: grid margin around the mesh bounds, metres.
    """

    points: int = 500
    surface_samples: int = 20000
    sdf_spacing: float = 0.0025
    sdf_margin: float = 0.03

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> SampleParams:
        reject_unknown(cfg, {"points", "surface_samples", "sdf_spacing", "sdf_margin"}, "sample")
        p = cls(
            points=get_int(cfg, "points", "sample", minimum=1),
            surface_samples=get_int(cfg, "surface_samples", "sample", minimum=1),
            sdf_spacing=get_float(cfg, "sdf_spacing", "sample", minimum=2e-4, maximum=0.05),
            sdf_margin=get_float(cfg, "sdf_margin", "sample", minimum=0.0, maximum=0.5),
        )
        if p.surface_samples < p.points:
            raise ConfigError(
                f"sample.surface_samples = {p.surface_samples}: expected at least sample.points = {p.points}"
            )
        return p


def run(
    params: SampleParams,
    obj: ObjectModel,
    seed: int,
    progress: Callable[[float, str], None] | None = None,
) -> ApproachSamples:
    """Sample approach points and build the query geometry of ``obj``.

    Args:
        params: stage parameters.
        obj: the object.
        seed: random seed; equal seeds give equal points.
        progress: optional callback (fraction done, what) for progress bars.
    """
    report = progress or (lambda fraction, what: None)
    report(0.0, "surface samples")
    dense = sample_surface(obj.mesh, params.surface_samples, obj.functional_faces, seed)
    report(0.1, "approach points")
    idx = farthest_point_indices(dense.points, params.points, seed)
    report(0.2, "SDF grid")
    grid = sdf_grid_spec(obj.mesh, params.sdf_spacing, params.sdf_margin)
    n_nodes = grid.shape[0] * grid.shape[1] * grid.shape[2]
    if n_nodes > 64_000_000:
        raise ConfigError(
            f"sample.sdf_spacing = {params.sdf_spacing}: the grid {grid.shape} has {n_nodes} nodes: "
            "expected at most 64 million (use a coarser spacing)"
        )
    return ApproachSamples(
        points=dense.points[idx],
        normals=dense.normals[idx],
        faces=dense.faces[idx],
        surface_points=dense.points,
        surface_normals=dense.normals,
        surface_faces=dense.faces,
        surface_functional=dense.functional,
        sdf_values=compute_sdf_grid(obj.mesh, grid, lambda f: report(0.2 + 0.8 * f, "SDF grid")),
        sdf_origin=grid.origin,
        sdf_spacing=grid.spacing,
        object_name=obj.name,
        object_hash=obj.content_hash(),
    )
