"""The cluster stage: refining the approach heatmap with HDBSCAN (paper, section IV-C).

Feature space: the reachable approach points' positions (metres, object
frame) joined with their outward normals times ``normal_scale`` (metres per
unit of normal; 0: positions alone). A point's palm placement is its position
and its normal (the palm's approach axis is -n), so two faces meeting at an
edge ask for different palm orientations: with the default 0.03 m, normals 90
degrees apart are as far apart as points 4.2 cm apart, 3.5 to 7 nearest-
neighbour spacings of the shipped objects' 500 approach points (6-12 mm).
Scores do not enter the clustering, they rank the clusters. HDBSCAN
(``hdbscan`` package) runs with ``min_cluster_size`` and ``min_samples`` from
the config; noise points (label -1) belong to no cluster.

Selection of "the largest cluster with the highest score": the cluster with
the largest *score mass*, the sum of its points' normalised scores (= size x
mean score), so a big cluster of good points beats a tiny cluster of excellent
ones and a big cluster of poor ones; ties go to the larger cluster. Points
outside the selected cluster get zero in the refined heatmap. When there are
fewer reachable points than ``min_cluster_size``, or HDBSCAN labels them all
noise, every reachable point forms cluster 0 and ``clustered`` is False (the
summary says so).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import hdbscan
import numpy as np

from stages.artifacts import ApproachSamples, Heatmap, ReachMap
from stages.errors import ConfigError, StageInputError
from stages.object_model import ObjectModel
from stages.params import get_float, get_int, reject_unknown
from stages.reach import interpolate_to_vertices


@dataclass(frozen=True)
class ClusterParams:
    """Parameters of the cluster stage (config group ``cluster``).

    Attributes:
        min_cluster_size: HDBSCAN's smallest cluster, points.
        min_samples: HDBSCAN's neighbourhood size for core points.
        selection_epsilon: HDBSCAN's cluster_selection_epsilon, metres (0: off).
        normal_scale: metres per unit of outward normal in the feature space (0: positions only).
        neighbours: approach points averaged per mesh vertex for the refined heatmap (the
            full one is the reach stage's own interpolation).
    """

    min_cluster_size: int = 5
    min_samples: int = 3
    selection_epsilon: float = 0.0
    normal_scale: float = 0.03
    neighbours: int = 6

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> ClusterParams:
        reject_unknown(cfg, set(cls.__dataclass_fields__), "cluster")
        p = cls(
            min_cluster_size=get_int(cfg, "min_cluster_size", "cluster", minimum=2),
            min_samples=get_int(cfg, "min_samples", "cluster", minimum=1),
            selection_epsilon=get_float(cfg, "selection_epsilon", "cluster", minimum=0.0, maximum=1.0),
            normal_scale=get_float(cfg, "normal_scale", "cluster", minimum=0.0, maximum=1.0),
            neighbours=get_int(cfg, "neighbours", "cluster", minimum=1),
        )
        if p.min_samples > p.min_cluster_size:
            raise ConfigError(
                f"cluster.min_samples = {p.min_samples}: expected at most "
                f"cluster.min_cluster_size = {p.min_cluster_size}"
            )
        return p


def select_cluster(labels: np.ndarray, scores: np.ndarray) -> int:
    """The label with the largest score mass (sum of scores); ties go to the larger cluster.

    Args:
        labels: (M,) cluster labels, -1 for noise.
        scores: (M,) normalised scores.

    Returns:
        The selected label, or -1 when every point is noise.
    """
    best, key = -1, (-np.inf, -1)
    for label in np.unique(labels[labels >= 0]):
        members = labels == label
        k = (float(scores[members].sum()), int(members.sum()))
        if k > key:
            best, key = int(label), k
    return best


def cluster_features(points: np.ndarray, normals: np.ndarray, normal_scale: float) -> np.ndarray:
    """Features (M, 3) or (M, 6) of approach points (M, 3) m with outward normals (M, 3): the positions, then
    the unit normals times ``normal_scale`` m when it is positive."""
    if normal_scale <= 0:
        return np.asarray(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True).clip(1e-12)
    return np.concatenate([np.asarray(points, dtype=np.float64), normal_scale * n], axis=1)


def cluster_points(features: np.ndarray, params: ClusterParams) -> np.ndarray:
    """HDBSCAN labels (M,) of ``features`` (M, d): positions in metres (:func:`cluster_features`)."""
    if len(features) < params.min_cluster_size:
        return np.full(len(features), -1, dtype=np.int64)
    model = hdbscan.HDBSCAN(
        min_cluster_size=params.min_cluster_size,
        min_samples=params.min_samples,
        cluster_selection_epsilon=params.selection_epsilon,
    )
    return model.fit_predict(features).astype(np.int64)


def run(params: ClusterParams, reach: ReachMap, samples: ApproachSamples, obj: ObjectModel) -> Heatmap:
    """Cluster the reachable approach points and keep the selected region as the refined heatmap."""
    if reach.object_name != obj.name or samples.object_hash != obj.content_hash():
        raise StageInputError(f"reach result is of object {reach.object_name!r}, not {obj.name!r}: rerun reach")
    reachable = reach.reachable.astype(bool)
    idx = np.nonzero(reachable)[0]
    if idx.size == 0:
        raise StageInputError(f"the heatmap of {obj.name!r} has no reachable point: nothing to cluster")
    sub = cluster_points(cluster_features(samples.points[idx], samples.normals[idx], params.normal_scale), params)
    clustered = bool((sub >= 0).any())
    if not clustered:
        sub = np.zeros(len(idx), dtype=np.int64)
    labels = np.full(len(reachable), -1, dtype=np.int32)
    labels[idx] = sub
    scores = reach.score_normalised
    selected = select_cluster(labels[idx], scores[idx])
    region = labels == selected
    refined = np.where(region, scores, 0.0)
    k = int(labels.max()) + 1
    sizes = [int((labels == c).sum()) for c in range(k)]
    means = [float(scores[labels == c].mean()) for c in range(k)]
    vertices = np.asarray(obj.mesh.vertices)
    return Heatmap(
        point_score=scores.copy(),
        point_refined=refined,
        labels=labels,
        region=region,
        vertex_score=reach.vertex_score.copy(),
        vertex_refined=interpolate_to_vertices(vertices, samples.points, refined, params.neighbours),
        selected=selected,
        cluster_sizes=sizes,
        cluster_mean_scores=means,
        clustered=clustered,
        object_name=obj.name,
        hand_name=reach.hand_name,
        finger=reach.finger,
    )
