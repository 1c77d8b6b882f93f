"""Geometry of an object for batched queries: a signed distance grid and dense surface samples.

Built once per object by the sample stage and cached with its artifact. The
signed distance (negative inside, metres) is evaluated on a regular grid with
libigl: with the angle-weighted pseudonormal sign on watertight meshes (fast),
and with the fast winding number sign otherwise, which stays right on scans that
are not watertight (several YCB meshes). :class:`SDFGrid` answers distance and gradient
for any batch of points in torch by trilinear interpolation; its gradient is
the exact gradient of that interpolant.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import igl
import numpy as np
import torch
import trimesh


@dataclass(frozen=True)
class SurfaceSamples:
    """Dense points on the surface: ``points`` (M, 3) m, outward unit ``normals`` (M, 3),
    the ``faces`` (M,) they lie on, and ``functional`` (M,) whether that face is on the functional part."""

    points: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    functional: np.ndarray


def _igl_arrays(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    return np.array(mesh.vertices, dtype=np.float64), np.array(mesh.faces, dtype=np.int64)


def signed_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Exact signed distance (N,) of ``points`` (N, 3) to ``mesh``, metres, negative inside."""
    V, F = _igl_arrays(mesh)
    closed = mesh.is_watertight and mesh.is_winding_consistent
    sign = igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL if closed else igl.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER
    s, _, _, _ = igl.signed_distance(np.array(points, dtype=np.float64), V, F, sign)
    return s


def winding_number(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Generalised winding number (N,) of ``points``: about 1 inside, 0 outside, also for open scans."""
    V, F = _igl_arrays(mesh)
    return igl.fast_winding_number(V, F, np.array(points, dtype=np.float64))


def sample_surface(
    mesh: trimesh.Trimesh, count: int, functional_faces: np.ndarray, seed: int
) -> SurfaceSamples:
    """``count`` area-uniform random surface points with outward normals.

    Normals are face normals, flipped where a step of 1 mm along them lands inside
    (winding number above 1/2): scans often have inconsistent face winding.
    """
    points, faces = trimesh.sample.sample_surface(mesh, count, seed=seed)
    normals = np.array(mesh.face_normals[faces], dtype=np.float64)
    probe = 1e-3 * max(1.0, float(np.linalg.norm(mesh.extents)) / 0.3)
    inside = winding_number(mesh, points + probe * normals) > 0.5
    normals[inside] *= -1.0
    is_functional = np.zeros(len(mesh.faces), dtype=bool)
    is_functional[functional_faces] = True
    return SurfaceSamples(np.asarray(points, np.float64), normals, faces.astype(np.int64), is_functional[faces])


def farthest_point_indices(points: np.ndarray, count: int, seed: int) -> np.ndarray:
    """Indices (count,) of a farthest-point subset of ``points`` (M, 3), from a seeded random start."""
    rng = np.random.default_rng(seed)
    chosen = np.empty(count, dtype=np.int64)
    chosen[0] = rng.integers(len(points))
    dist = np.linalg.norm(points - points[chosen[0]], axis=1)
    for i in range(1, count):
        chosen[i] = int(np.argmax(dist))
        dist = np.minimum(dist, np.linalg.norm(points - points[chosen[i]], axis=1))
    return chosen


@dataclass(frozen=True)
class GridSpec:
    """A regular grid: ``origin`` (3,) m of voxel (0, 0, 0), cell ``spacing`` m, ``shape`` (3,)."""

    origin: np.ndarray
    spacing: float
    shape: tuple[int, int, int]

    def points(self) -> np.ndarray:
        axes = [self.origin[i] + self.spacing * np.arange(self.shape[i]) for i in range(3)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def sdf_grid_spec(mesh: trimesh.Trimesh, spacing: float, margin: float) -> GridSpec:
    """The grid covering the mesh's bounds plus ``margin`` at ``spacing``, metres."""
    lo, hi = mesh.bounds[0] - margin, mesh.bounds[1] + margin
    shape = tuple(int(np.ceil((hi[i] - lo[i]) / spacing)) + 1 for i in range(3))
    return GridSpec(np.asarray(lo, np.float64), float(spacing), shape)  # type: ignore[arg-type]


def compute_sdf_grid(
    mesh: trimesh.Trimesh, grid: GridSpec, progress: Callable[[float], None] | None = None
) -> np.ndarray:
    """Signed distances on ``grid``, shape ``grid.shape``, float32 metres.

    Computed in slabs along x so that ``progress`` (fraction done) can report.
    """
    nx = grid.shape[0]
    slabs = np.array_split(np.arange(nx), min(nx, 16))
    axes_yz = [grid.origin[i] + grid.spacing * np.arange(grid.shape[i]) for i in (1, 2)]
    out = np.empty(grid.shape, dtype=np.float32)
    for k, xs in enumerate(slabs):
        px = grid.origin[0] + grid.spacing * xs
        pts = np.stack(np.meshgrid(px, *axes_yz, indexing="ij"), axis=-1).reshape(-1, 3)
        out[xs] = signed_distance(mesh, pts).reshape(len(xs), grid.shape[1], grid.shape[2])
        if progress is not None:
            progress((k + 1) / len(slabs))
    return out


class SDFGrid:
    """Batched signed distance and gradient by trilinear interpolation of a grid, in torch.

    Outside the grid the distance is the value at the nearest grid point plus
    the distance to it (an upper bound of the true distance, by the triangle
    inequality) and the gradient points away from the grid's box.
    """

    def __init__(
        self,
        values: np.ndarray,
        origin: np.ndarray,
        spacing: float,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float64,
    ) -> None:
        self.device, self.dtype = torch.device(device), dtype
        self.values = torch.as_tensor(np.asarray(values), dtype=dtype, device=self.device)
        self.origin = torch.as_tensor(np.asarray(origin), dtype=dtype, device=self.device)
        self.spacing = float(spacing)
        self.shape = torch.as_tensor(self.values.shape, device=self.device)
        self.upper = self.origin + self.spacing * (self.shape.to(dtype) - 1)
        # The 8 corners of a cell as offsets into the flattened grid, in the order (x, y, z) bits.
        nx, ny, nz = self.values.shape
        self._flat = self.values.reshape(-1)
        self._strides = torch.tensor([ny * nz, nz, 1], dtype=torch.long, device=self.device)
        self._corners = torch.tensor(
            [a * ny * nz + b * nz + c for a in (0, 1) for b in (0, 1) for c in (0, 1)], dtype=torch.long,
            device=self.device,
        )

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Signed distance (...,) and its gradient (..., 3) at points ``x`` (..., 3), metres."""
        x = x.to(dtype=self.dtype, device=self.device)
        xc = torch.maximum(torch.minimum(x, self.upper), self.origin)
        u = (xc - self.origin) / self.spacing
        i0 = torch.clamp(torch.floor(u).long(), min=torch.zeros(3, dtype=torch.long, device=self.device),
                         max=self.shape - 2)
        f = u - i0.to(self.dtype)  # (..., 3) in [0, 1]
        # One gather of the cell's 8 corners (faster than 8 three-axis advanced indexings).
        corner = self._flat[((i0 * self._strides).sum(-1)).unsqueeze(-1) + self._corners].unbind(-1)
        c = [[[corner[4 * a + 2 * b + cc] for cc in (0, 1)] for b in (0, 1)] for a in (0, 1)]
        fx, fy, fz = f.unbind(-1)
        # Interpolate along z, then y, then x, keeping partial derivatives.
        c00 = c[0][0][0] + fz * (c[0][0][1] - c[0][0][0])
        c01 = c[0][1][0] + fz * (c[0][1][1] - c[0][1][0])
        c10 = c[1][0][0] + fz * (c[1][0][1] - c[1][0][0])
        c11 = c[1][1][0] + fz * (c[1][1][1] - c[1][1][0])
        c0 = c00 + fy * (c01 - c00)
        c1 = c10 + fy * (c11 - c10)
        d = c0 + fx * (c1 - c0)
        gx = c1 - c0
        gy = (1 - fx) * (c01 - c00) + fx * (c11 - c10)
        dz = [[c[a][b][1] - c[a][b][0] for b in (0, 1)] for a in (0, 1)]
        gz = (1 - fx) * ((1 - fy) * dz[0][0] + fy * dz[0][1]) + fx * ((1 - fy) * dz[1][0] + fy * dz[1][1])
        grad = torch.stack([gx, gy, gz], dim=-1) / self.spacing
        out = x - xc
        dist_out = torch.linalg.norm(out, dim=-1)
        outside = dist_out > 0
        # A trace (stages.tracing) must not depend on the points: it always takes the branch, which leaves
        # inside points as they are.
        if torch.jit.is_tracing() or bool(outside.any()):
            d = torch.where(outside, d + dist_out, d)
            away = out / dist_out.clamp_min(1e-12).unsqueeze(-1)
            grad = torch.where(outside.unsqueeze(-1), away, grad)
        return d, grad

    def closest_points(self, x: torch.Tensor) -> torch.Tensor:
        """Projection (..., 3) of ``x`` (..., 3) onto the zero level set along the gradient."""
        d, g = self(x)
        n = g / torch.linalg.norm(g, dim=-1, keepdim=True).clamp_min(1e-12)
        return x - d.unsqueeze(-1) * n
