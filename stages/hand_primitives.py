"""Virtual contacts and collision spheres derived from a hand's primitive and mesh geoms.

DESIGN: what can be derived from geometry is derived, not hand-typed. The
metadata only says, per body, which side is palmar (a normal in the body frame)
and how many contacts to put there; the points themselves come from the body's
collision geoms (capsule, cylinder, box, sphere, or a mesh, which MuJoCo
collides as its convex hull) as compiled by MuJoCo.

Collision spheres cover every collision geom: capsules (and slender cylinders)
by spheres of their radius r along the axis, boxes and other cylinders by a
shell of spheres of radius r = min(thinnest half-size, max(largest half-size / 4,
1 cm)) on a grid over the primitive inset by r, spheres as themselves. Spheres
never reach outside their primitive. Centre spacing s is at most r/2 along capsules, so
every surface point is within sqrt(1 + (s/2r)^2) - 1 = 3.1 % of r of the
spheres' union, and at most 3r/4 on box and cylinder grids, where the worst point sits over
a cell's diagonal: within sqrt(1 + (s/r)^2 / 2) - 1 = 13.2 % of r, away from
the edges (which the spheres round off with radius r, as on a real palm).
Mesh hulls get the box rule with the hull's inscribed radius for the thinnest
half-size, the centres chosen on the hull inset by r until the same 13.2 %
bound holds (:func:`_mesh_spheres`), and their contacts spread over the hull
faces facing the palmar normal (:func:`_mesh_side_points`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError, cKDTree

from stages.errors import HandSpecError
from stages.hand_metadata import ContactSpec, SphereSpec
from stages.kinematics import quat_to_matrix_np

_CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
_CYLINDER = int(mujoco.mjtGeom.mjGEOM_CYLINDER)
_BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
_SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
_MESH = int(mujoco.mjtGeom.mjGEOM_MESH)
_NAMES = {_CAPSULE: "capsule", _CYLINDER: "cylinder", _BOX: "box", _SPHERE: "sphere", _MESH: "mesh"}

SPACING_PER_RADIUS = 0.5  # sphere centre spacing / radius along capsules and cylinders
BOX_SPACING_PER_RADIUS = 0.75  # coarser on boxes (palms), whose 2-D grids hold many spheres
#: Mesh geoms: the sphere radius is this fraction of the box (or rod) rule's, so that the inset hull the
#: centres lie on keeps a little volume (at the hull's inscribed radius it would be a point or a flat piece).
MESH_INSET_FRACTION = 0.99
#: Mesh geoms: grid step on the inset hull, and how far the hull's surface may be outside the spheres there,
#: in sphere radii (0.082 + 0.05 = 0.132, the box grids' bound).
MESH_GRID = 0.05
MESH_COVER = 0.082
#: A mesh hull is slender (spheres of its inscribed radius, as capsules) when its two smaller half-extents
#: are at most this many inscribed radii (a round or square cross-section: 1 and about 1.41) and its
#: largest is at least two.
MESH_SLENDER = 1.5
#: Mesh geoms: lattice cell of the first sphere centres, in sphere radii (a square grid of 0.55 r leaves every
#: point within 0.39 r of a corner; MESH_COVER allows sqrt(1.082^2 - 1) = 0.41 r).
MESH_LATTICE = 0.55
#: Mesh geoms' contacts sit on hull faces whose normal is within this angle of the palmar normal.
MESH_SIDE_DEG = 30.0
LLOYD_ITERATIONS = 20


@dataclass(frozen=True)
class BodyPoints:
    """Points fixed on bodies: ``body`` (k,), ``point`` (k, 3) m and ``normal`` (k, 3) in body frames."""

    body: np.ndarray
    point: np.ndarray
    normal: np.ndarray


@dataclass(frozen=True)
class BodySpheres:
    """Spheres fixed on bodies: ``body`` (k,), ``center`` (k, 3) m in body frames, ``radius`` (k,) m."""

    body: np.ndarray
    center: np.ndarray
    radius: np.ndarray


def collision_geoms(model: mujoco.MjModel, body: int) -> list[int]:
    """Ids of the geoms of ``body`` that take part in collisions."""
    return [
        g
        for g in range(model.ngeom)
        if int(model.geom_bodyid[g]) == body
        and (int(model.geom_contype[g]) or int(model.geom_conaffinity[g]))
    ]


def mesh_hull(model: mujoco.MjModel, g: int) -> ConvexHull:
    """The convex hull of mesh geom ``g``'s vertices in the geom frame (MuJoCo collides a mesh as its hull).

    Raises:
        HandSpecError: the mesh is flat (its hull has no volume).
    """
    m = int(model.geom_dataid[g])
    a, n = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
    try:
        return ConvexHull(np.asarray(model.mesh_vert[a : a + n], dtype=np.float64))
    except QhullError:
        raise HandSpecError(
            f"collision mesh {model.mesh(m).name!r} of geom {model.geom(g).name or g!r} is flat: "
            "expected a solid (or explicit collision_spheres for its body)"
        ) from None


def _half_sizes(model: mujoco.MjModel, g: int, hull: ConvexHull | None) -> np.ndarray:
    """Half sizes of geom ``g`` along its frame's axes: the primitive's sizes, or its mesh ``hull``'s bounding box."""
    if hull is not None:
        return 0.5 * (hull.points.max(axis=0) - hull.points.min(axis=0))
    return np.asarray(model.geom_size[g], dtype=np.float64)


def _triangle_grid(corners: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Points on triangles ``corners`` (F, 3, 3), and the triangle (P,) each is on: on each, the grid of
    parallelograms spanned from its widest corner by steps of at most ``h`` along its two edges there.

    Half a cell's longer diagonal is at most h max(cos, sin)(theta / 2) <= h for the corner's angle
    theta, and the far edge gets points of its own at most h apart, so every point of a triangle is
    within about h of a grid point; slivers get few points, as their short edge is one of the two.
    """
    points, owner = [], []
    for t, tri in enumerate(corners):
        e = [np.linalg.norm(tri[(k + 1) % 3] - tri[(k + 2) % 3]) for k in range(3)]  # e[k]: opposite corner k
        k = int(np.argmax(e))  # the widest corner faces the longest edge
        a, b, c = tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]
        nb = max(1, math.ceil(float(np.linalg.norm(b - a)) / h - 1e-9))
        nc = max(1, math.ceil(float(np.linalg.norm(c - a)) / h - 1e-9))
        i, j = np.nonzero(np.add.outer(np.arange(nb + 1) / nb, np.arange(nc + 1) / nc) <= 1.0 + 1e-12)
        edge = np.linspace(0.0, 1.0, max(1, math.ceil(float(e[k]) / h - 1e-9)) + 1)[:, None]
        points += [a + np.outer(i / nb, b - a) + np.outer(j / nc, c - a), b + edge * (c - b)]
        owner.append(np.full(len(i) + len(edge), t))
    return np.concatenate(points), np.concatenate(owner)


def _farthest_points(points: np.ndarray, start: int, k: int) -> np.ndarray:
    """Indices (k,) of ``points`` chosen by farthest-point sampling from index ``start``."""
    picked = [start]
    gap = np.linalg.norm(points - points[start], axis=1)
    while len(picked) < k:
        j = int(np.argmax(gap))
        picked.append(j)
        gap = np.minimum(gap, np.linalg.norm(points - points[j], axis=1))
    return np.asarray(picked)


def _mesh_side_points(hull: ConvexHull, d: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``k`` points and outward normals on the side of a mesh hull facing ``d`` (geom frame).

    The side: the hull faces whose normal is within ``MESH_SIDE_DEG`` of d (the face closest to d if none).
    The points spread over it as the primitives' grids do: the centres of ``k`` cells of equal area
    (Lloyd's iterations over a grid on its faces, cells of about a fortieth of the hull's size, from a
    farthest-point start), each moved to the nearest grid point so that it lies on the surface.
    """
    normals = hull.equations[:, :3]
    cos = normals @ d
    side = np.nonzero(cos >= min(math.cos(math.radians(MESH_SIDE_DEG)), float(cos.max())))[0]
    size = float(np.linalg.norm(hull.points.max(axis=0) - hull.points.min(axis=0)))
    points, owner = _triangle_grid(hull.points[hull.simplices[side]], size / 40)
    start = int(np.argmin(np.linalg.norm(points - points.mean(axis=0), axis=1)))
    centres = points[_farthest_points(points, start, k)]
    for _ in range(LLOYD_ITERATIONS):
        cell = np.argmin(np.linalg.norm(points[:, None] - centres[None], axis=2), axis=1)
        centres = np.stack([points[cell == i].mean(axis=0) if np.any(cell == i) else centres[i] for i in range(k)])
    picked = np.argmin(np.linalg.norm(points[:, None] - centres[None], axis=2), axis=0)
    return points[picked], normals[side[owner[picked]]]


def _mesh_spheres(hull: ConvexHull) -> tuple[np.ndarray, np.ndarray]:
    """Spheres (centres (k, 3), radii (k,), geom frame) inside a mesh hull, covering it like a box's shell.

    The radius r: for a slender hull (its two smaller half-extents at most ``MESH_SLENDER`` times its
    inscribed radius r_in, the Chebyshev centre's, by LP, and its largest at least 2 r_in) r_in, as a
    capsule's; otherwise the rule for boxes (:func:`_solid_radius`) with r_in for the thinnest
    half-size; either times ``MESH_INSET_FRACTION``. The centres lie on the surface of the hull inset
    by r (its facets moved inward: the distance from a point inside a convex polytope to its boundary
    is the smallest distance to a facet plane, so no sphere reaches outside the hull). Each point c of
    a grid on that surface (steps ``MESH_GRID`` r) stands for the hull's surface point c + r n above it
    (n the inset face's normal); centres are added greedily at grid points whose surface point is still
    more than ``MESH_COVER`` r outside the spheres so far, first one per cell of a cubic lattice (about
    a box grid), then wherever gaps remain. Away from the edges (rounded off with radius r) the hull's
    surface is then within (MESH_COVER + MESH_GRID) r of the spheres' union: 13.2 % of r, the bound of
    the box grids.
    """
    A, b = hull.equations[:, :3], hull.equations[:, 3]  # A x + b <= 0 inside, rows of A unit
    lp = linprog(np.array([0.0, 0.0, 0.0, -1.0]), A_ub=np.c_[A, np.ones(len(A))], b_ub=-b,
                 bounds=[(None, None)] * 3 + [(0.0, None)], method="highs")
    centre, r_in = lp.x[:3], float(lp.x[3])
    half = np.sort(0.5 * (hull.points.max(axis=0) - hull.points.min(axis=0)))  # MuJoCo aligns meshes to their
    slender = half[1] <= MESH_SLENDER * r_in and half[2] >= 2 * r_in  # principal axes: a rod, as a capsule
    r = MESH_INSET_FRACTION * (r_in if slender else min(r_in, max(float(half[2]) / 4, MAX_SOLID_SPHERE)))
    inner = ConvexHull(HalfspaceIntersection(np.c_[A, b + r], centre).intersections)
    h = MESH_GRID * r
    c, owner = _triangle_grid(inner.points[inner.simplices], h)
    p = c + r * inner.equations[owner, :3]  # the hull's surface above each grid point
    # Candidates in order: per cell of a cubic lattice of MESH_LATTICE radii, the grid point nearest the
    # cell's centre (about a box grid's spacing on each face), then every other grid point to fill gaps.
    cell = np.floor(c / (MESH_LATTICE * r)).astype(np.int64)
    offset = np.linalg.norm(c - (cell + 0.5) * MESH_LATTICE * r, axis=1)
    by_cell = np.lexsort((offset, *cell.T[::-1]))
    first = np.r_[True, np.any(np.diff(cell[by_cell], axis=0) != 0, axis=1)]
    reps = by_cell[first]
    order = np.concatenate([reps, np.setdiff1d(np.arange(len(c)), reps)])
    near = cKDTree(p)
    covered = np.zeros(len(p), dtype=bool)
    picked = []
    for i in order:
        if not covered[i]:
            picked.append(i)
            covered[near.query_ball_point(c[i], (1.0 + MESH_COVER) * r)] = True
    return c[picked], np.full(len(picked), r)


def _grid(k: int, half_u: float, half_v: float) -> np.ndarray:
    """``k`` points (k, 2) spread over a rectangle of half sizes (half_u, half_v), inset by half a cell."""
    best = min(
        (d for d in range(1, k + 1) if k % d == 0),
        key=lambda d: abs(math.log((d / (k // d)) / max(half_u / max(half_v, 1e-9), 1e-9))),
    )
    nu, nv = best, k // best
    u = (np.arange(nu) + 0.5) / nu * 2 - 1
    v = (np.arange(nv) + 0.5) / nv * 2 - 1
    uu, vv = np.meshgrid(u * half_u, v * half_v, indexing="ij")
    return np.stack([uu.ravel(), vv.ravel()], axis=-1)


def _side_points(gtype: int, size: np.ndarray, d: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``k`` surface points and normals of a primitive (geom frame) on its side facing ``d``."""
    if gtype == _SPHERE:
        return np.repeat((size[0] * d)[None], k, 0), np.repeat(d[None], k, 0)
    if gtype in (_CAPSULE, _CYLINDER):
        r, h = float(size[0]), float(size[1])
        axial = d[2]
        if gtype == _CYLINDER and abs(axial) > 0.7:
            # Facing an end cap: points on a ring of half the radius.
            n = np.array([0.0, 0.0, math.copysign(1.0, axial)])
            ang = 2 * math.pi * (np.arange(k) + 0.5) / k
            ring = 0.0 if k == 1 else 0.5 * r
            pts = np.stack([ring * np.cos(ang), ring * np.sin(ang), np.full(k, n[2] * h)], -1)
            return pts, np.repeat(n[None], k, 0)
        radial = np.array([d[0], d[1], 0.0])
        if np.linalg.norm(radial) < 1e-6:
            raise HandSpecError(f"contact normal {d.tolist()} is along a {_NAMES[gtype]}'s axis")
        radial /= np.linalg.norm(radial)
        s = (np.arange(k) + 0.5) / k * 2 - 1
        pts = np.stack([np.zeros(k), np.zeros(k), s * h], -1) + r * radial
        return pts, np.repeat(radial[None], k, 0)
    if gtype == _BOX:
        axis = int(np.argmax(np.abs(d)))
        n = np.zeros(3)
        n[axis] = math.copysign(1.0, d[axis])
        u, v = [i for i in range(3) if i != axis]
        uv = _grid(k, float(size[u]), float(size[v]))
        pts = np.zeros((k, 3))
        pts[:, axis] = n[axis] * size[axis]
        pts[:, u], pts[:, v] = uv[:, 0], uv[:, 1]
        return pts, np.repeat(n[None], k, 0)
    raise HandSpecError(f"geom type {gtype} is not a primitive")


def derive_contacts(
    model: mujoco.MjModel, specs: tuple[ContactSpec, ...], body_index: dict[str, int]
) -> BodyPoints:
    """Virtual contacts (body-frame points and outward normals) from the contact specs."""
    bodies, points, normals = [], [], []
    for spec in specs:
        if spec.body not in body_index:
            raise HandSpecError(f"contacts: unknown body {spec.body!r}: expected one of {list(body_index)}")
        b = body_index[spec.body]
        geoms = collision_geoms(model, b)
        if spec.geoms is not None:
            names = {model.geom(g).name: g for g in geoms}
            missing = [g for g in spec.geoms if g not in names]
            if missing:
                raise HandSpecError(
                    f"contacts.{spec.body}.geoms: {missing} are not collision geoms of the body: "
                    f"expected some of {list(names)}"
                )
            geoms = [names[g] for g in spec.geoms]
        geoms = [g for g in geoms if int(model.geom_type[g]) in _NAMES]
        if not geoms:
            raise HandSpecError(f"contacts.{spec.body}: the body has no primitive or mesh collision geom")
        # Place all of the body's contacts on the geom whose facing side is widest.
        hulls = {g: mesh_hull(model, g) if int(model.geom_type[g]) == _MESH else None for g in geoms}
        g = max(geoms, key=lambda g: float(np.prod(np.sort(_half_sizes(model, g, hulls[g]))[-2:])))
        R = quat_to_matrix_np(model.geom_quat[g])
        d_geom = R.T @ spec.normal
        if hulls[g] is not None:
            p, n = _mesh_side_points(hulls[g], d_geom, spec.count)
        else:
            p, n = _side_points(int(model.geom_type[g]), model.geom_size[g], d_geom, spec.count)
        points.append(p @ R.T + model.geom_pos[g])
        normals.append(n @ R.T)
        bodies.append(np.full(spec.count, b))
    if not bodies:
        return BodyPoints(np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3)))
    return BodyPoints(np.concatenate(bodies), np.concatenate(points), np.concatenate(normals))


def _levels(span: float, step: float) -> np.ndarray:
    """Evenly spaced values from -span to span, at most ``step`` apart (both ends included)."""
    n = max(1, math.ceil(2 * span / step - 1e-9) + 1) if span > 0 else 1
    return np.linspace(-span, span, n) if n > 1 else np.zeros(1)


#: Spheres on boxes and cylinders are at most this large unless the solid is that thin, metres.
MAX_SOLID_SPHERE = 0.01


def _solid_radius(size: np.ndarray) -> float:
    """Sphere radius for a box or cylinder: its thinnest half-size, capped for fat solids.

    The cap (a quarter of the largest half-size, but not under MAX_SOLID_SPHERE)
    keeps fat solids like the Barrett palm from being rounded off by a few huge spheres.
    """
    return float(min(np.min(size), max(np.max(size) / 4, MAX_SOLID_SPHERE)))


def _spheres_of(gtype: int, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sphere centres (k, 3) in the geom frame and radii (k,) covering one primitive.

    Boxes and cylinders get a shell of equal spheres whose centres lie on the
    primitive inset by the sphere radius; interior centres add nothing to
    penetration tests and are dropped.
    """
    if gtype == _SPHERE:
        return np.zeros((1, 3)), np.array([size[0]])
    if gtype == _CAPSULE:
        r, h = float(size[0]), float(size[1])
        z = _levels(h, SPACING_PER_RADIUS * r)
        return np.stack([np.zeros_like(z), np.zeros_like(z), z], -1), np.full(len(z), r)
    if gtype == _CYLINDER:
        r, h = float(size[0]), float(size[1])
        if h >= 2 * r:  # slender: one row of spheres along the axis, like a capsule
            z = _levels(h - r, SPACING_PER_RADIUS * r)
            return np.stack([np.zeros_like(z), np.zeros_like(z), z], -1), np.full(len(z), r)
        rs = _solid_radius(np.array([r, h]))
        step = BOX_SPACING_PER_RADIUS * rs
        ri, hi = r - rs, h - rs
        zs = _levels(hi, step)
        rings = np.linspace(0.0, ri, max(1, math.ceil(ri / step - 1e-9)) + 1) if ri > 0 else np.zeros(1)
        pts = []
        for k, z in enumerate(zs):
            cap = k in (0, len(zs) - 1)
            for rho in rings if cap else rings[-1:]:
                # Arc spacing measured on the surface (radius rho + rs), not on the inset ring.
                n = max(1, math.ceil(2 * math.pi * (rho + rs) / step - 1e-9)) if rho > 0 else 1
                ang = 2 * math.pi * np.arange(n) / n
                pts.append(np.stack([rho * np.cos(ang), rho * np.sin(ang), np.full(n, z)], -1))
        c = np.concatenate(pts)
        return c, np.full(len(c), rs)
    if gtype == _BOX:
        size = np.asarray(size[:3], dtype=np.float64)
        rs = _solid_radius(size)
        span = size - rs
        axes = [_levels(float(span[i]), BOX_SPACING_PER_RADIUS * rs) for i in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        # Shell: a centre on the inset box's boundary along some axis that has extent.
        on_face = np.zeros(len(grid), dtype=bool)
        for i in range(3):
            if len(axes[i]) > 1:
                on_face |= np.isclose(np.abs(grid[:, i]), span[i])
            else:
                on_face[:] = True  # a single layer is all shell
        return grid[on_face], np.full(int(on_face.sum()), rs)
    raise HandSpecError(f"geom type {gtype} is not a primitive")


def derive_spheres(
    model: mujoco.MjModel, explicit: tuple[SphereSpec, ...], body_index: dict[str, int]
) -> BodySpheres:
    """Collision spheres for every collision geom, plus the metadata's explicit spheres.

    Mesh geoms get spheres inside their convex hull (:func:`_mesh_spheres`) unless their body has
    explicit spheres, which then stand for its meshes.

    Raises:
        HandSpecError: a collision geom is neither a primitive nor a mesh and its body has no explicit
            spheres, or a mesh is flat.
    """
    explicit_bodies = set()
    bodies, centers, radii = [], [], []
    for s in explicit:
        if s.body not in body_index:
            raise HandSpecError(f"collision_spheres: unknown body {s.body!r}: expected one of {list(body_index)}")
        explicit_bodies.add(body_index[s.body])
        bodies.append(np.array([body_index[s.body]]))
        centers.append(s.center[None])
        radii.append(np.array([s.radius]))
    for g in range(model.ngeom):
        b = int(model.geom_bodyid[g])
        if b == 0 or not (int(model.geom_contype[g]) or int(model.geom_conaffinity[g])):
            continue
        gtype = int(model.geom_type[g])
        if gtype == _MESH and b in explicit_bodies:
            continue  # the metadata's spheres stand for the body's meshes
        if gtype not in _NAMES:
            if b in explicit_bodies:
                continue
            raise HandSpecError(
                f"collision geom {model.geom(g).name or g!r} of body {model.body(b).name!r} is of "
                f"MuJoCo type {gtype}: expected capsule, cylinder, box, sphere or mesh, or explicit "
                "collision_spheres for that body in the metadata"
            )
        c, r = _mesh_spheres(mesh_hull(model, g)) if gtype == _MESH else _spheres_of(gtype, model.geom_size[g])
        R = quat_to_matrix_np(model.geom_quat[g])
        centers.append(c @ R.T + model.geom_pos[g])
        radii.append(r)
        bodies.append(np.full(len(r), b))
    return BodySpheres(np.concatenate(bodies), np.concatenate(centers), np.concatenate(radii))
