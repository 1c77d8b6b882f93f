"""Cluster selection on synthetic blobs of known size and score."""

from __future__ import annotations

import dataclasses

import numpy as np
from conftest import random_artifact

from stages.artifacts import Heatmap
from stages.cluster import ClusterParams, cluster_features, cluster_points, select_cluster


def blobs(specs: list[tuple[tuple[float, float, float], int, float]], seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pts, scores, truth = [], [], []
    for k, (center, n, score) in enumerate(specs):
        pts.append(np.asarray(center) + 0.008 * rng.normal(size=(n, 3)))
        scores.append(np.clip(score + 0.02 * rng.normal(size=n), 0, 1))
        truth.append(np.full(n, k))
    return np.concatenate(pts), np.concatenate(scores), np.concatenate(truth)


def recovered(labels: np.ndarray, truth: np.ndarray, label: int) -> int:
    """The true blob that cluster ``label`` recovered (all its members from one blob)."""
    members = truth[labels == label]
    assert len(set(members.tolist())) == 1
    return int(members[0])


def test_hdbscan_recovers_blobs_and_selection_takes_the_score_mass() -> None:
    # Masses: A 60 x 0.9 = 54, B 150 x 0.5 = 75, C 30 x 1.0 = 30 -> B.
    pts, scores, truth = blobs([((0, 0, 0), 60, 0.9), ((0.2, 0, 0), 150, 0.5), ((0, 0.2, 0), 30, 1.0)])
    labels = cluster_points(pts, ClusterParams())
    assert len(set(labels[labels >= 0].tolist())) == 3
    chosen = select_cluster(labels, scores)
    assert recovered(labels, truth, chosen) == 1
    assert (labels == chosen).sum() >= 0.9 * 150


def test_a_big_poor_cluster_loses_to_a_good_one() -> None:
    # Masses: A 60 x 0.9 = 54, B 150 x 0.3 = 45 -> A, although B is larger.
    pts, scores, truth = blobs([((0, 0, 0), 60, 0.9), ((0.2, 0, 0), 150, 0.3)], seed=1)
    labels = cluster_points(pts, ClusterParams())
    assert recovered(labels, truth, select_cluster(labels, scores)) == 0


def test_ties_go_to_the_larger_cluster_and_noise_is_never_selected() -> None:
    labels = np.array([0, 0, 1, 1, 1, 1, -1, -1])
    scores = np.array([1.0, 1.0, 0.5, 0.5, 0.5, 0.5, 1.0, 1.0])
    assert select_cluster(labels, scores) == 1
    assert select_cluster(np.full(4, -1), np.ones(4)) == -1


def test_too_few_points_are_not_clustered() -> None:
    pts = np.zeros((3, 3))
    assert np.all(cluster_points(pts, ClusterParams(min_cluster_size=5)) == -1)


def test_normals_split_two_faces_that_meet_at_an_edge() -> None:
    """An L of two perpendicular 3 x 6 cm faces, 100 random approach points each: one connected sheet by
    position, two palm orientations. With the normals (default scale) each face is one cluster of its own."""
    params = ClusterParams()
    assert params.normal_scale > 0
    for seed in range(5):
        rng = np.random.default_rng(seed)
        a, b = rng.uniform([0, 0], [0.03, 0.06], size=(2, 100, 2))
        bottom = np.stack([a[:, 0], a[:, 1], np.zeros(100)], axis=1)  # z = 0, normal +z
        side = np.stack([np.zeros(100), b[:, 1], b[:, 0]], axis=1)  # x = 0, normal -x
        points = np.concatenate([bottom, side])
        normals = np.concatenate([np.tile([0.0, 0.0, 1.0], (100, 1)), np.tile([-1.0, 0.0, 0.0], (100, 1))])
        np.testing.assert_array_equal(cluster_features(points, normals, 0.0), points)
        labels = cluster_points(cluster_features(points, normals, params.normal_scale), params)
        face_labels = [set(labels[:100].tolist()) - {-1}, set(labels[100:].tolist()) - {-1}]
        assert all(len(f) == 1 for f in face_labels) and face_labels[0] != face_labels[1]
        assert (labels >= 0).mean() >= 0.9


def test_summary_counts_clusters_in_words() -> None:
    base = random_artifact(Heatmap, rows=6)
    one = dataclasses.replace(base, cluster_sizes=np.array([6]), cluster_mean_scores=np.array([0.5]), selected=0,
                              labels=np.zeros(6, dtype=np.int64), region=np.ones(6, dtype=bool), clustered=False)
    assert one.summary().startswith("1 cluster (too few reachable points for HDBSCAN: all taken as one cluster) over 6")
    two = dataclasses.replace(one, cluster_sizes=np.array([4, 2]), cluster_mean_scores=np.array([0.5, 0.7]),
                              selected=1, labels=np.array([0, 0, 0, 0, 1, 1]), region=np.arange(6) >= 4,
                              clustered=True)
    assert two.summary() == "2 clusters over 6 clustered points; selected cluster 1: 2 points, mean score 0.70"
