"""The approach heatmap on a finely subdivided copy of the object's surface, for figures and recordings.

The stages keep the heatmap per approach point and, interpolated, per vertex of the object's
mesh (:class:`stages.artifacts.Heatmap`). A generated object's mesh has few, long faces on its
flat sides (a remote's top is a handful of triangles), so per-vertex values drawn on it come
out as streaks that say little about where the points were reachable. For display the surface
is therefore subdivided (:func:`bisect_longest_edges`) to about the approach points' spacing and
each new vertex takes its values from the approach points near it that face the same way (outward normals within
:data:`NORMAL_AGREEMENT_DEG`): a point on the far side of a thin slab, a few millimetres away,
does not colour this side. A vertex belongs to the refined (selected) region when its nearest
such point does, so the region is drawn where its points are, to within one point spacing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from stages.artifacts import ApproachSamples, Heatmap

#: Approach points farther than this angle between outward normals do not colour a vertex, degrees.
NORMAL_AGREEMENT_DEG = 60.0
#: Approach points averaged per display vertex (inverse-square distance weights).
NEIGHBOURS = 8
#: Most faces of a display surface: the default edge grows (by EDGE_GROWTH) until the surface fits.
#: Generated meshes are made of long slivers (a can's side is a fan of 0.2 mm strips), each of which
#: becomes a row of pieces, so the count depends on the mesh as much as on the edge length.
FACE_BUDGET = 80_000
EDGE_GROWTH = 1.4


@dataclass(frozen=True)
class HeatmapSurface:
    """A triangle surface carrying the heatmap per vertex.

    Attributes:
        vertices: (V, 3) object frame, metres. faces: (F, 3) vertex indices.
        normals: (V, 3) unit outward vertex normals (shading).
        score: (V,) full normalised heatmap in [0, 1].
        refined: (V,) refined heatmap: > 0 inside the selected region, 0 outside.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    score: np.ndarray
    refined: np.ndarray


def mesh_surface(mesh: trimesh.Trimesh, heatmap: Heatmap | None = None) -> HeatmapSurface:
    """The object's own mesh with the stage's per-vertex heatmap (zeros without ``heatmap``).

    Raises:
        ValueError: the heatmap's vertex arrays do not have one value per mesh vertex.
    """
    n = len(mesh.vertices)
    if heatmap is None:
        score, refined = np.zeros(n), np.zeros(n)
    else:
        score, refined = (np.asarray(getattr(heatmap, f), dtype=np.float64) for f in ("vertex_score", "vertex_refined"))
        for field, arr in (("vertex_score", score), ("vertex_refined", refined)):
            if arr.shape != (n,):
                raise ValueError(f"heatmap.{field} has shape {arr.shape}: expected ({n},), one value per mesh vertex")
    return HeatmapSurface(
        np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64),
        np.asarray(mesh.vertex_normals, dtype=np.float64), score, refined,
    )


def bisect_longest_edges(vertices: np.ndarray, faces: np.ndarray, max_edge: float,
                         max_rounds: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Split every face whose longest edge exceeds ``max_edge`` (m) at that edge's midpoint, until none does.

    Longest-edge bisection: a face becomes two, so a long sliver (a rounded edge's strip, a cap's fan)
    becomes about 3^k pieces for k halvings of its length instead of the 4^k of splitting every edge
    (a 100 mm x 1 mm sliver at 5 mm: 162 faces against 512). A midpoint is shared
    by the faces on both sides of an edge that both split it; where only one side splits, the other
    side's edge keeps a T-junction, which the renderers draw without a visible gap.

    Returns:
        vertices (V', 3) (the input's first) and faces (F', 3), same orientation.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    for _ in range(max_rounds):
        corners = vertices[faces]  # (F, 3, 3)
        lengths = np.linalg.norm(corners[:, [1, 2, 0]] - corners, axis=-1)  # edge k runs from corner k to k+1
        k = np.argmax(lengths, axis=1)
        split = lengths[np.arange(len(faces)), k] > max_edge
        if not split.any():
            break
        f, kk = faces[split], k[split]
        rows = np.arange(len(f))
        a, b, c = f[rows, kk], f[rows, (kk + 1) % 3], f[rows, (kk + 2) % 3]
        # One midpoint per undirected edge.
        unique, inverse = np.unique(np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1), axis=0,
                                    return_inverse=True)
        m = len(vertices) + inverse.ravel()
        vertices = np.concatenate([vertices, 0.5 * (vertices[unique[:, 0]] + vertices[unique[:, 1]])])
        faces = np.concatenate([faces[~split], np.stack([a, m, c], axis=1), np.stack([m, b, c], axis=1)])
    return vertices, faces


def heatmap_surface(
    mesh: trimesh.Trimesh,
    samples: ApproachSamples,
    heatmap: Heatmap,
    max_edge: float | None = None,
    neighbours: int = NEIGHBOURS,
) -> HeatmapSurface:
    """The heatmap on ``mesh`` subdivided to edges of at most ``max_edge`` metres (see the module docstring).

    Args:
        mesh: the object's mesh (object frame).
        samples: the approach points and their outward normals.
        heatmap: the cluster stage's per-point heatmap (``point_score``, ``point_refined``, ``region``).
        max_edge: longest edge, metres. Default: the approach points' mean spacing, sqrt(area / N)
            (the heatmap has no detail finer than that), lengthened until the surface has at most
            :data:`FACE_BUDGET` faces.
        neighbours: approach points considered per vertex.

    Raises:
        ValueError: the heatmap has not one value per approach point, or ``max_edge`` is not positive.
    """
    points = np.asarray(samples.points, dtype=np.float64)
    n_points = len(points)
    for field in ("point_score", "point_refined", "region"):
        if np.asarray(getattr(heatmap, field)).shape != (n_points,):
            raise ValueError(
                f"heatmap.{field} has shape {np.asarray(getattr(heatmap, field)).shape}: expected ({n_points},), "
                "one value per approach point"
            )
    if max_edge is not None and not max_edge > 0:
        raise ValueError(f"max_edge = {max_edge!r}: expected a positive length in metres")
    V0, F0 = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces)
    if max_edge is not None:
        vertices, faces = bisect_longest_edges(V0, F0, max_edge)
    else:
        edge = math.sqrt(float(mesh.area) / max(n_points, 1))
        while True:
            vertices, faces = bisect_longest_edges(V0, F0, edge)
            if len(faces) <= FACE_BUDGET or len(faces) <= len(F0):
                break
            edge *= EDGE_GROWTH
    fine = trimesh.Trimesh(vertices, faces, process=False)
    normals = np.asarray(fine.vertex_normals, dtype=np.float64)
    point_normals = np.asarray(samples.normals, dtype=np.float64)
    point_normals = point_normals / np.linalg.norm(point_normals, axis=1, keepdims=True)

    k = min(neighbours, n_points)
    dist, idx = cKDTree(points).query(vertices, k=k)
    dist, idx = dist.reshape(len(vertices), k), idx.reshape(len(vertices), k)
    agree = np.einsum("vkc,vc->vk", point_normals[idx], normals) >= math.cos(math.radians(NORMAL_AGREEMENT_DEG))
    # A vertex with no same-facing point among its neighbours (a sliver or tip) takes all of them.
    agree[~agree.any(axis=1)] = True
    w = np.where(agree, 1.0 / np.maximum(dist, 1e-6) ** 2, 0.0)
    score = (w * np.asarray(heatmap.point_score)[idx]).sum(1) / w.sum(1)

    region = np.asarray(heatmap.region, dtype=bool)[idx]
    nearest = np.argmax(agree, axis=1)  # neighbours come sorted by distance: the first agreeing one
    member = region[np.arange(len(vertices)), nearest]
    w_in = np.where(region, w, 0.0)
    refined_value = (w_in * np.asarray(heatmap.point_refined)[idx]).sum(1) / np.maximum(w_in.sum(1), 1e-300)
    # Members keep a visible value even where the refined score itself is ~0.
    refined = np.where(member, np.maximum(refined_value, 1e-6), 0.0)
    return HeatmapSurface(vertices, faces.astype(np.int64), normals, np.clip(score, 0.0, 1.0), refined)
