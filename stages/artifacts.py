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


#: Outcome codes of a reach trial, from worst to best; a point's code is its best trial's.
REACH_OUTCOMES: tuple[str, ...] = ("no_ik", "joint_limits", "orientation", "off_part", "penetration", "reachable")


@dataclass(frozen=True)
class ReachMap:
    """Output of the reach stage: functional reachability and score per approach point.

    N approach points (the sample stage's order), F functional-finger DOF, C chain joints,
    V mesh vertices.

    Attributes:
        reachable: (N,) bool, some trial put the pad on the functional point within
            tolerance, facing t, within joint limits, without penetration.
        outcome: (N,) int8, index into REACH_OUTCOMES of the point's best trial.
        outcome_counts: (N, len(REACH_OUTCOMES)) int32, trials per outcome.
        score: (N,) weighted directional manipulability of the best reachable trial,
            m^2/rad^2 (J in m/rad; 0 where unreachable).
        score_normalised: (N,) score / p99, clipped to [0, 1].
        vertex_score: (V,) normalised score interpolated onto the mesh vertices.
        T_object_palm: (N, 4, 4) palm body pose of the best trial (object frame).
        finger_dofs: (N, F) actuated DOF values of the functional finger, radians.
        finger_joints: (N, C) joint values of its chain, radians.
        position_error: (N,) metres, pad to functional point, best trial.
        angle_error: (N,) radians, pad normal to t, best trial.
        penetration: (N,) metres, deepest collision-sphere penetration of palm and finger, best trial
            (NaN where the pad never met the part, so no collision check ran).
        pad_offset: (N,) metres along the pad's axis where it touches, best trial.
        meeting_point: (N, 3) metres, object frame: where the pad meets the functional part, best trial.
        finger: functional finger name; dof_names: its DOF (F); joint_names: its chain joints (C).
        trials: trials per point. p99: the normalising score. reachable_fraction: of the N points.
        object_name, hand_name: what it was computed for.
    """

    STAGE: ClassVar[str] = "reach"
    SCHEMA_VERSION: ClassVar[int] = 2

    reachable: np.ndarray
    outcome: np.ndarray
    outcome_counts: np.ndarray
    score: np.ndarray
    score_normalised: np.ndarray
    vertex_score: np.ndarray
    T_object_palm: np.ndarray
    finger_dofs: np.ndarray
    finger_joints: np.ndarray
    position_error: np.ndarray
    angle_error: np.ndarray
    penetration: np.ndarray
    pad_offset: np.ndarray
    meeting_point: np.ndarray
    finger: str
    dof_names: list[str]
    joint_names: list[str]
    trials: int
    p99: float
    reachable_fraction: float
    object_name: str
    hand_name: str

    def metrics(self) -> dict[str, float]:
        """Key figures for sweep tables."""
        s = self.score_normalised[self.reachable]
        return {
            "reachable_fraction": self.reachable_fraction,
            "reachable_points": int(self.reachable.sum()),
            "score_median": float(np.median(s)) if s.size else 0.0,
        }

    def summary(self) -> str:
        """Reachable fraction, score distribution and why the rest failed."""
        counts = np.bincount(self.outcome.astype(np.int64), minlength=len(REACH_OUTCOMES))
        failed = ", ".join(f"{REACH_OUTCOMES[i]} {counts[i]}" for i in range(len(REACH_OUTCOMES) - 1) if counts[i])
        s = self.score_normalised[self.reachable]
        dist = "no scores"
        if s.size:
            q1, q2, q3 = np.quantile(s, [0.25, 0.5, 0.75])
            dist = f"normalised score median {q2:.2f}, quartiles {q1:.2f}-{q3:.2f}"
        return (
            f"finger {self.finger}: {self.reachable.sum()}/{len(self.reachable)} points reachable "
            f"({100 * self.reachable_fraction:.1f} %), {self.trials} trials each; {dist}; "
            f"p99 {self.p99:.3g} m^2/rad^2; unreachable: {failed or 'none'}"
        )


@dataclass(frozen=True)
class Heatmap:
    """Output of the cluster stage: the approach heatmap and its refined region.

    Attributes:
        point_score: (N,) the full normalised heatmap per approach point (from reach).
        point_refined: (N,) the refined heatmap: point_score inside the selected cluster, 0 elsewhere.
        labels: (N,) int32 HDBSCAN cluster label per point (-1: noise or unreachable).
        region: (N,) bool, the point lies in the selected cluster.
        vertex_score: (V,) full heatmap on the mesh vertices.
        vertex_refined: (V,) refined heatmap on the mesh vertices.
        selected: label of the selected cluster.
        cluster_sizes, cluster_mean_scores: per label 0..K-1.
        clustered: False when there were too few reachable points for HDBSCAN (or all were
            noise) and every reachable point was taken as cluster 0.
        object_name, hand_name, finger: what it was computed for.
    """

    STAGE: ClassVar[str] = "cluster"
    SCHEMA_VERSION: ClassVar[int] = 1

    point_score: np.ndarray
    point_refined: np.ndarray
    labels: np.ndarray
    region: np.ndarray
    vertex_score: np.ndarray
    vertex_refined: np.ndarray
    selected: int
    cluster_sizes: list[int]
    cluster_mean_scores: list[float]
    clustered: bool
    object_name: str
    hand_name: str
    finger: str

    def metrics(self) -> dict[str, float]:
        """Key figures for sweep tables."""
        return {"clusters": len(self.cluster_sizes), "region_points": int(self.region.sum())}

    def summary(self) -> str:
        """Cluster count and the selected cluster's size."""
        k = len(self.cluster_sizes)
        how = "" if self.clustered else " (too few reachable points for HDBSCAN: all taken as one cluster)"
        return (
            f"{k} clusters{how} over {int((self.labels >= 0).sum())} clustered points; selected cluster "
            f"{self.selected}: {int(self.region.sum())} points, mean score "
            f"{self.cluster_mean_scores[self.selected]:.2f}"
        )
