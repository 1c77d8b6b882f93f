"""Typed stage results (artifacts): small frozen dataclasses of arrays and attributes.

One generic function pair in :mod:`pipeline.store` saves and loads any of them:
``np.ndarray`` fields become zarr arrays, every other field a JSON attribute.
Each class names the stage that writes it and a schema version that enters the
stage's cache key, so a format change never reads stale results.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np


@dataclass(frozen=True)
class ApproachSamples:
    """Output of the sample stage: approach points and the object's query geometry.

    Attributes:
        points: approach points (N, 3), metres, object frame, on the surface.
        normals: outward unit normals (N, 3) at the points.
        faces: mesh face (N,) each point lies on.
        surface_points, surface_normals, surface_faces: dense area-uniform surface
            samples (M, 3), (M, 3), (M,) for batched nearest-point queries.
        surface_functional: (M,) bool, sample lies on the functional part.
        sdf_values: signed distance grid (nx, ny, nz), metres, negative inside.
        sdf_origin: (3,) position of grid node (0, 0, 0), metres.
        sdf_spacing: grid cell size, metres.
        object_name: the object spec's name. object_hash: its content hash.
    """

    STAGE: ClassVar[str] = "sample"
    SCHEMA_VERSION: ClassVar[int] = 1

    points: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    surface_points: np.ndarray
    surface_normals: np.ndarray
    surface_faces: np.ndarray
    surface_functional: np.ndarray
    sdf_values: np.ndarray
    sdf_origin: np.ndarray
    sdf_spacing: float
    object_name: str
    object_hash: str

    def summary(self) -> str:
        """One line for the run summary."""
        return (
            f"{len(self.points)} approach points, {len(self.surface_points)} surface samples "
            f"({int(self.surface_functional.sum())} on the functional part), "
            f"SDF grid {'x'.join(map(str, self.sdf_values.shape))} at {self.sdf_spacing * 1000:.1f} mm"
        )
