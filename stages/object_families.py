"""Parametric mesh generators for families of everyday tools with a functional part.

Each family (power drill, trigger spray bottle, aerosol can, TV remote) is a function
taking keyword size parameters in metres with realistic defaults; :data:`FAMILIES` maps
family names to these functions and :func:`generate` validates a parameter mapping
before calling one.

Frame conventions (shared by every family):

* Units are metres.
* z points up; the object stands or lies as it would on a table, its lowest point
  at z = 0 and its axis-aligned bounding box centred on x = y = 0.
* The tool's "front" faces +x: the drill's chuck, the sprayer's nozzle, the end of
  the remote that points at the TV.

Every mesh is a boolean union (manifold engine) of watertight primitives, so it is
watertight, a single body with outward normals and positive volume. Each generated
object also describes its functional part (trigger or button): an axis-aligned box
around the part, the direction the finger moves it (pull or press direction ``t``)
and the point on the part's surface where the fingertip pad meets it.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from inspect import signature
from typing import Any

import numpy as np
import trimesh

from stages.errors import ObjectSpecError

# Sections around round parts: smooth enough for contact, few enough faces to stay fast.
ROUND_SECTIONS = 48
SMALL_SECTIONS = 24
# Margin added around the functional part's primitive to form its box (m).
PART_MARGIN = 0.001
# How deep touching primitives are sunk into each other so unions stay single-bodied (m).
EMBED = 0.001
# Handheld tools are far below 1 m; larger values are almost surely millimetres.
MAX_LENGTH = 1.0
# The functional point must lie this close to the surface (m) ...
SURFACE_TOLERANCE = 5e-4
# ... on a face whose outward normal opposes t at least this much (n . t below it).
OPPOSING_NORMAL = -0.7

ROLE_INDEX = "index"
ROLE_THUMB = "thumb"


@dataclass(frozen=True)
class GeneratedObject:
    """A generated tool mesh and its functional part, in the object frame.

    Attributes:
        mesh: Watertight single-body mesh, metres, object frame (z up, lowest point
            at z = 0, bounding box centred on x = y = 0, front toward +x).
        part_center: (3,) centre of the axis-aligned box enclosing the functional
            part's exposed surface, metres.
        part_half_extents: (3,) half sizes of that box, metres.
        function_direction: (3,) unit vector t: the direction the finger moves the
            part (trigger pull, button press).
        functional_point: (3,) where the fingertip pad meets the part, on the mesh
            surface, inside the part box, on the face the finger pushes (its outward
            normal opposes t), metres.
        functional_role: Finger that actuates the part: ``"index"`` or ``"thumb"``.
    """

    mesh: trimesh.Trimesh
    part_center: np.ndarray
    part_half_extents: np.ndarray
    function_direction: np.ndarray
    functional_point: np.ndarray
    functional_role: str


# --------------------------------------------------------------------------- validation


def _fail(message: str) -> ObjectSpecError:
    """Build the one-line error raised for any bad object spec."""
    return ObjectSpecError(message)


def _length(family: str, name: str, value: object) -> float:
    """Validate one size parameter.

    Args:
        family: Family name, for the message.
        name: Parameter name, for the message.
        value: Candidate length in metres.

    Returns:
        The length as a float, metres.

    Raises:
        ObjectSpecError: ``value`` is not a finite number in (0, MAX_LENGTH].
    """
    # bool is an int subclass; a flag is never a length.
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise _fail(
            f"{family} parameter {name!r} = {value!r}: expected a positive length in metres"
        )
    length = float(value)
    if not math.isfinite(length) or length <= 0.0:
        raise _fail(
            f"{family} parameter {name!r} = {value!r}: expected a positive length in metres"
        )
    if length > MAX_LENGTH:
        raise _fail(
            f"{family} parameter {name!r} = {value!r} is over {MAX_LENGTH:g} m: expected a "
            "positive length in metres (was it given in millimetres?)"
        )
    return length


def _lengths(family: str, sizes: Mapping[str, object]) -> dict[str, float]:
    """Validate every size parameter of a family call (see :func:`_length`)."""
    return {name: _length(family, name, value) for name, value in sizes.items()}


def _design_sizes(
    family: str,
    design: object,
    defaults: Mapping[str, Mapping[str, float]],
    given: Mapping[str, float | None],
) -> dict[str, float]:
    """Fill unset sizes from the design's defaults, then validate them.

    Args:
        family: Family name, for messages.
        design: Requested design name.
        defaults: Design name -> size name -> default length (m).
        given: Size name -> user value, or None to take the design default.

    Returns:
        Size name -> validated length (m).

    Raises:
        ObjectSpecError: Unknown design or a bad size.
    """
    if not isinstance(design, str) or design not in defaults:
        raise _fail(f"unknown {family} design {design!r}: expected one of {list(defaults)}")
    chosen = defaults[design]
    return _lengths(
        family,
        {name: chosen[name] if value is None else value for name, value in given.items()},
    )


def _require(ok: bool, message: str) -> None:
    """Raise a one-line ObjectSpecError unless ``ok`` (size consistency checks)."""
    if not ok:
        raise _fail(message)


# ---------------------------------------------------------------------------- primitives


def _box(lo: np.ndarray | list[float], hi: np.ndarray | list[float]) -> trimesh.Trimesh:
    """Axis-aligned box between corners ``lo`` and ``hi`` (m)."""
    return trimesh.creation.box(bounds=np.array([lo, hi], dtype=float))


def _cylinder(
    radius: float,
    start: list[float] | np.ndarray,
    end: list[float] | np.ndarray,
    sections: int = ROUND_SECTIONS,
) -> trimesh.Trimesh:
    """Cylinder of ``radius`` (m) whose axis runs from ``start`` to ``end`` (m)."""
    return trimesh.creation.cylinder(
        radius=radius, segment=np.array([start, end], dtype=float), sections=sections
    )


def _revolved(
    profile: list[tuple[float, float]], sections: int = ROUND_SECTIONS * 4 // 3
) -> trimesh.Trimesh:
    """Solid of revolution about z.

    Args:
        profile: (radius, z) points in metres, starting and ending on the axis
            (radius 0) and running bottom -> outside -> top so normals face out.
        sections: Angular sections.

    Returns:
        Watertight mesh symmetric about the z axis.
    """
    return trimesh.creation.revolve(np.array(profile, dtype=float), sections=sections)


def _rounded_rect(length: float, width: float, radius: float, arc: int = 12) -> np.ndarray:
    """Outline points of a rectangle centred at the origin with rounded corners.

    Args:
        length: Size along x (m).
        width: Size along y (m).
        radius: Corner radius (m), at most half the smaller side.
        arc: Points per corner arc.

    Returns:
        (4 * arc, 2) outline points (m); duplicates are harmless for hulls.
    """
    radius = min(max(radius, 0.0), 0.5 * min(length, width))
    points = []
    corners = [(1, 1, 0.0), (-1, 1, 0.5 * math.pi), (-1, -1, math.pi), (1, -1, 1.5 * math.pi)]
    for sx, sy, start in corners:
        cx = sx * (0.5 * length - radius)
        cy = sy * (0.5 * width - radius)
        for k in range(arc):
            angle = start + 0.5 * math.pi * k / (arc - 1)
            points.append((cx + radius * math.cos(angle), cy + radius * math.sin(angle)))
    return np.array(points)


def _rounded_slab(
    length: float,
    width: float,
    height: float,
    corner_radius: float,
    edge_radius: float,
    center_x: float = 0.0,
    bottom_z: float = 0.0,
    levels: int = 6,
) -> trimesh.Trimesh:
    """Convex slab: rounded-rectangle plan with rounded top and bottom edges.

    Built as the convex hull of rounded-rectangle outlines stacked on quarter-circle
    edge profiles, i.e. the Minkowski sum of a thinner slab and a sphere of
    ``edge_radius``, which is exact for convex shapes and cheap.

    Args:
        length: Size along x (m).
        width: Size along y (m).
        height: Size along z (m).
        corner_radius: Plan corner radius (m); ``width / 2`` gives stadium ends.
        edge_radius: Radius rounding the top and bottom edges (m), at most height / 2.
        center_x: x of the slab centre (m); the slab is centred on y = 0.
        bottom_z: z of the flat bottom face (m).
        levels: Samples per quarter-circle edge profile.

    Returns:
        Watertight convex mesh.
    """
    edge = min(edge_radius, 0.5 * height)
    # Plan corners at least as round as the edges, so every inset outline is valid.
    corner = max(corner_radius, edge)
    rows = []
    for k in range(levels + 1):
        phi = 0.5 * math.pi * k / levels
        inset = edge * (1.0 - math.sin(phi))
        for z in (edge * (1.0 - math.cos(phi)), height - edge * (1.0 - math.cos(phi))):
            outline = _rounded_rect(length - 2 * inset, width - 2 * inset, corner - inset)
            rows.append(np.column_stack([outline, np.full(len(outline), z)]))
    points = np.vstack(rows) + np.array([center_x, 0.0, bottom_z])
    return trimesh.convex.convex_hull(points)


def _union(
    family: str, parts: list[trimesh.Trimesh], sizes: Mapping[str, float]
) -> trimesh.Trimesh:
    """Boolean union of primitives, checked to be one clean solid.

    Args:
        family: Family name, for messages.
        parts: Watertight primitives (m).
        sizes: The sizes used, for messages.

    Returns:
        Watertight, winding-consistent single-body mesh with positive volume.

    Raises:
        ObjectSpecError: The sizes produced a broken or disconnected solid.
    """
    try:
        mesh = trimesh.boolean.union(parts, engine="manifold")
    except ValueError as exc:  # a part too thin to be a solid at all ("Not all meshes are volumes!")
        raise _fail(f"{family} sizes {dict(sizes)} give a broken mesh ({str(exc).strip() or 'no solid'})") from None
    problems = []
    if not (mesh.is_watertight and mesh.is_winding_consistent):
        problems.append("not watertight")
    elif mesh.volume <= 0.0:
        problems.append("non-positive volume")
    elif mesh.body_count != 1:
        problems.append(f"{mesh.body_count} separate bodies")
    if problems:
        raise _fail(f"{family} sizes {dict(sizes)} give a broken mesh ({problems[0]})")
    return mesh


def _finish(
    family: str,
    mesh: trimesh.Trimesh,
    part_lo: np.ndarray,
    part_hi: np.ndarray,
    direction: np.ndarray,
    point: np.ndarray,
    role: str,
    sizes: Mapping[str, float],
) -> GeneratedObject:
    """Move the mesh into the object frame and check the functional part.

    Args:
        family: Family name, for messages.
        mesh: The unioned mesh in construction coordinates (m).
        part_lo: Lower corner of the functional part's box, construction coords (m).
        part_hi: Upper corner of that box (m).
        direction: Pull / press direction t (any length).
        point: Functional point, construction coords (m).
        role: Finger role.
        sizes: The sizes used, for messages.

    Returns:
        The finished object with read-only arrays.

    Raises:
        ObjectSpecError: The sizes buried the face the finger presses.
    """
    lo, hi = mesh.bounds
    shift = np.array([-0.5 * (lo[0] + hi[0]), -0.5 * (lo[1] + hi[1]), -lo[2]])
    mesh.apply_translation(shift)
    point = np.asarray(point, dtype=float) + shift
    direction = np.asarray(direction, dtype=float)
    direction = direction / np.linalg.norm(direction)
    # Cheap (~ms) guard: another primitive must not cover the pressed face.
    _, distance, face = trimesh.proximity.closest_point(mesh, point[None, :])
    normal = mesh.face_normals[face[0]]
    if distance[0] > SURFACE_TOLERANCE or float(normal @ direction) > OPPOSING_NORMAL:
        raise _fail(f"{family} sizes {dict(sizes)} cover the functional part's pressed face")
    center = 0.5 * (np.asarray(part_lo) + np.asarray(part_hi)) + shift
    half = 0.5 * (np.asarray(part_hi) - np.asarray(part_lo))
    arrays = [center, half, direction, point]
    for array in arrays:
        array.setflags(write=False)  # frozen object: keep its arrays frozen too
    return GeneratedObject(
        mesh=mesh,
        part_center=center,
        part_half_extents=half,
        function_direction=direction,
        functional_point=point,
        functional_role=role,
    )


# ------------------------------------------------------------------------------- drill

# The grip leans back (bottom toward -x) by this angle from vertical, like real drills.
DRILL_GRIP_RAKE = math.radians(15.0)
# Clearance between the trigger's top and the housing, so the trigger stays distinct (m).
DRILL_TRIGGER_GAP = 0.003
# A 7 mm drill bit.
DRILL_BIT_RADIUS = 0.0035


def drill(
    *,
    body_length: float = 0.20,
    body_radius: float = 0.034,
    chuck_length: float = 0.045,
    chuck_radius: float = 0.02,
    bit_length: float = 0.05,
    grip_length: float = 0.11,
    grip_width: float = 0.038,
    grip_depth: float = 0.05,
    trigger_width: float = 0.012,
    trigger_height: float = 0.022,
    trigger_depth: float = 0.014,
    battery_length: float = 0.11,
    battery_width: float = 0.078,
    battery_height: float = 0.065,
) -> GeneratedObject:
    """Pistol-grip cordless drill; the functional part is the trigger.

    A horizontal motor housing along x with a clutch collar, chuck and bit at the
    front (+x), an elliptical grip below it raked back 15 degrees, a battery pack
    under the grip (lowest point, z = 0) and a trigger block protruding forward from
    the top front of the grip, just below the housing. The index finger pulls the
    trigger toward the grip: t = -x. Total height is
    ``battery_height + grip_length + 2 * body_radius``.

    Args:
        body_length: Housing length along x, rounded rear included (m).
        body_radius: Housing radius (m).
        chuck_length: How far collar and chuck reach past the housing front (m).
        chuck_radius: Chuck radius (m).
        bit_length: Exposed drill bit length (m).
        grip_length: Vertical grip length between the housing underside and the
            battery top (m).
        grip_width: Grip size across (y) (m).
        grip_depth: Grip front-to-back thickness, perpendicular to its axis (m).
        trigger_width: Trigger size across (y) (m).
        trigger_height: Trigger size along z (m).
        trigger_depth: How far the trigger protrudes forward from the grip front (m).
        battery_length: Battery pack size along x (m).
        battery_width: Battery pack size along y (m).
        battery_height: Battery pack size along z (m).

    Returns:
        The drill, its trigger box, t = -x, the trigger's front face centre and
        role ``"index"``.

    Raises:
        ObjectSpecError: A size is not a positive length or the sizes do not fit.
    """
    sizes = _lengths("drill", dict(locals()))  # every parameter is a length
    s = sizes
    radius, length = s["body_radius"], s["body_length"]
    a, b = 0.5 * s["grip_depth"], 0.5 * s["grip_width"]  # grip ellipse semi-axes
    sin_r, cos_r, tan_r = (f(DRILL_GRIP_RAKE) for f in (math.sin, math.cos, math.tan))
    half_x = a / cos_r  # half x-extent of a horizontal slice through the tilted grip

    _require(
        length >= 3.0 * radius,
        f"drill body_length {length} m must be at least 3 x body_radius ({3 * radius:.3f} m)",
    )
    _require(
        1.5 * DRILL_BIT_RADIUS <= s["chuck_radius"] <= 0.8 * radius,
        f"drill chuck_radius {s['chuck_radius']} m must lie in "
        f"[{1.5 * DRILL_BIT_RADIUS:.4f}, {0.8 * radius:.4f}] m (bit radius to 0.8 x body_radius)",
    )
    # The grip's tilted top end must end inside the housing, not poke through it.
    _require(
        math.hypot(b, a * sin_r) <= 0.9 * radius,
        f"drill grip_width {s['grip_width']} m / grip_depth {s['grip_depth']} m are too big "
        f"for body_radius {radius} m: the grip must be narrower than the housing",
    )
    _require(
        2.0 * half_x <= 0.6 * length,
        f"drill grip_depth {s['grip_depth']} m is too big for body_length {length} m "
        f"(at most {0.6 * length * cos_r:.3f} m)",
    )
    _require(
        s["trigger_width"] <= 0.8 * s["grip_width"],
        f"drill trigger_width {s['trigger_width']} m must be at most 0.8 x grip_width "
        f"({0.8 * s['grip_width']:.4f} m)",
    )
    _require(
        s["trigger_height"] + DRILL_TRIGGER_GAP <= 0.5 * s["grip_length"],
        f"drill trigger_height {s['trigger_height']} m does not fit the upper half of "
        f"grip_length {s['grip_length']} m "
        f"(at most {0.5 * s['grip_length'] - DRILL_TRIGGER_GAP:.4f} m)",
    )
    _require(
        s["trigger_depth"] <= s["grip_depth"],
        f"drill trigger_depth {s['trigger_depth']} m must not exceed grip_depth "
        f"{s['grip_depth']} m",
    )
    _require(
        s["battery_width"] >= s["grip_width"] + 0.004,
        f"drill battery_width {s['battery_width']} m must be at least grip_width + 4 mm "
        f"({s['grip_width'] + 0.004:.3f} m) to carry the grip",
    )

    bh = s["battery_height"]
    zc = bh + s["grip_length"] + radius  # housing axis height
    x_top = -0.1 * length  # grip axis meets the housing axis a little behind centre

    def axis_x(z: float) -> float:
        """x of the grip axis at height z (it leans back going down)."""
        return x_top - (zc - z) * tan_r

    # Grip footprint on the battery top, and where its sunk bottom end reaches.
    rear = axis_x(0.5 * bh) - half_x
    front = axis_x(bh) + half_x
    need = (front - rear) + 0.01
    _require(
        s["battery_length"] >= need,
        f"drill battery_length {s['battery_length']} m is too short to carry the grip "
        f"(at least {need:.3f} m)",
    )
    # Battery sits under the grip, biased forward as on real drills, but always covering it.
    slack = 0.5 * (s["battery_length"] - need)
    battery_x = 0.5 * (front + rear) + min(0.15 * s["battery_length"], slack)

    # Housing: rounded rear, slight taper at the gearbox front; revolved about z, laid on x.
    profile = [(0.0, 0.0)]
    for k in range(1, 9):
        phi = 0.5 * math.pi * k / 8
        profile.append((radius * math.sin(phi), radius * (1.0 - math.cos(phi))))
    profile += [(radius, length - 0.3 * radius), (0.85 * radius, length), (0.0, length)]
    housing = _revolved(profile)
    housing.apply_transform(trimesh.transformations.rotation_matrix(0.5 * math.pi, [0, 1, 0]))
    housing.apply_translation([-0.5 * length, 0.0, zc])

    x_front = 0.5 * length
    chuck_r = s["chuck_radius"]
    chuck_end = x_front + s["chuck_length"]
    collar = _cylinder(
        0.5 * (radius + chuck_r),
        [x_front - 0.2 * radius, 0, zc],
        [x_front + 0.3 * s["chuck_length"], 0, zc],
    )
    chuck = _cylinder(chuck_r, [x_front - 0.1 * radius, 0, zc], [chuck_end, 0, zc])
    bit = _cylinder(
        DRILL_BIT_RADIUS,
        [chuck_end - 0.005, 0, zc],
        [chuck_end + s["bit_length"], 0, zc],
        sections=SMALL_SECTIONS,
    )

    # Grip: elliptical cylinder from half-way into the battery up to the housing axis.
    z_bottom = 0.5 * bh
    grip_len = (zc - z_bottom) / cos_r
    grip = trimesh.creation.cylinder(radius=1.0, height=grip_len, sections=ROUND_SECTIONS)
    grip.apply_scale([a, b, 1.0])
    grip.apply_transform(trimesh.transformations.rotation_matrix(DRILL_GRIP_RAKE, [0, 1, 0]))
    grip.apply_translation([0.5 * (axis_x(z_bottom) + x_top), 0.0, 0.5 * (z_bottom + zc)])

    battery = _rounded_slab(
        s["battery_length"],
        s["battery_width"],
        bh,
        corner_radius=min(0.008, 0.2 * s["battery_width"]),
        edge_radius=min(0.004, 0.25 * bh),
        center_x=battery_x,
    )

    # Trigger: a block whose back is sunk into the grip front and whose front face,
    # the one the finger pulls, stands trigger_depth proud of the grip.
    half_w = 0.5 * s["trigger_width"]
    t_top = zc - radius - DRILL_TRIGGER_GAP
    t_bottom = t_top - s["trigger_height"]
    side = math.sqrt(1.0 - (half_w / b) ** 2)  # ellipse depth left at the trigger's sides
    exposed_from = axis_x(t_bottom) + half_x * side  # lowest / outermost exit from the grip
    t_front = axis_x(t_top) + half_x + s["trigger_depth"]
    t_back = exposed_from - min(0.005, half_x * side)
    trigger = _box([t_back, -half_w, t_bottom], [t_front, half_w, t_top])

    mesh = _union("drill", [housing, collar, chuck, bit, grip, battery, trigger], sizes)
    margin = np.full(3, PART_MARGIN)
    return _finish(
        "drill",
        mesh,
        np.array([exposed_from, -half_w, t_bottom]) - margin,
        np.array([t_front, half_w, t_top]) + margin,
        np.array([-1.0, 0.0, 0.0]),
        np.array([t_front, 0.0, 0.5 * (t_top + t_bottom)]),
        ROLE_INDEX,
        sizes,
    )


# ----------------------------------------------------------------------- trigger spray

TRIGGER_SPRAY_DESIGNS: dict[str, dict[str, float]] = {
    # 500 ml bottle with an oval body, about 0.265 m tall.
    "tall": {
        "body_height": 0.17,
        "body_depth": 0.08,
        "body_width": 0.055,
        "neck_radius": 0.014,
        "neck_height": 0.055,
        "head_length": 0.08,
        "head_height": 0.04,
        "head_width": 0.032,
        "nozzle_length": 0.012,
        "trigger_width": 0.016,
        "trigger_height": 0.045,
        "trigger_depth": 0.012,
    },
    # Small round bottle, about 0.177 m tall.
    "small": {
        "body_height": 0.105,
        "body_depth": 0.06,
        "body_width": 0.06,
        "neck_radius": 0.012,
        "neck_height": 0.042,
        "head_length": 0.065,
        "head_height": 0.03,
        "head_width": 0.026,
        "nozzle_length": 0.01,
        "trigger_width": 0.014,
        "trigger_height": 0.034,
        "trigger_depth": 0.01,
    },
}
# Wall thickness of the screw collar around the bottle neck (m).
SPRAY_COLLAR_WALL = 0.003
# Free space between the trigger's back and the collar, for the finger tips' travel (m).
SPRAY_TRIGGER_CLEARANCE = 0.008


def trigger_spray(
    *,
    design: str = "tall",
    body_height: float | None = None,
    body_depth: float | None = None,
    body_width: float | None = None,
    neck_radius: float | None = None,
    neck_height: float | None = None,
    head_length: float | None = None,
    head_height: float | None = None,
    head_width: float | None = None,
    nozzle_length: float | None = None,
    trigger_width: float | None = None,
    trigger_height: float | None = None,
    trigger_depth: float | None = None,
) -> GeneratedObject:
    """Trigger spray bottle; the functional part is the trigger.

    A bottle (oval or round body with a rounded shoulder), its neck and screw collar,
    a sprayer head on top with the nozzle pointing +x, and a trigger hanging below
    the head in front of the collar. The index finger pulls the trigger toward the
    neck: t = -x. Total height is ``body_height + neck_height + head_height``.
    Unset sizes take the design's defaults (:data:`TRIGGER_SPRAY_DESIGNS`).

    Args:
        design: ``"tall"`` (500 ml, oval, ~0.265 m) or ``"small"`` (round, ~0.177 m).
        body_height: Bottle height, shoulder included (m).
        body_depth: Bottle size along x (m).
        body_width: Bottle size along y (m).
        neck_radius: Bottle neck radius (m); the collar is 3 mm wider.
        neck_height: From the bottle top to the underside of the head (m).
        head_length: Sprayer head length along x, nozzle excluded (m).
        head_height: Sprayer head height (m).
        head_width: Sprayer head width (y) (m).
        nozzle_length: How far the nozzle sticks out of the head front (m).
        trigger_width: Trigger size across (y) (m).
        trigger_height: Trigger length hanging below the head (m).
        trigger_depth: Trigger front-to-back thickness (x) (m).

    Returns:
        The bottle, its trigger box, t = -x, the middle of the trigger's front face
        and role ``"index"``.

    Raises:
        ObjectSpecError: Unknown design, a bad size, or sizes that do not fit.
    """
    given = dict(locals())  # every parameter but the design is a length
    del given["design"]
    s = _design_sizes("trigger_spray", design, TRIGGER_SPRAY_DESIGNS, given)
    height, neck_r = s["body_height"], s["neck_radius"]
    half_min = 0.5 * min(s["body_depth"], s["body_width"])
    collar_r = neck_r + SPRAY_COLLAR_WALL
    head_back = -(collar_r + 0.006)  # the head overhangs the collar a little at the back
    head_front = head_back + s["head_length"]
    t_front = head_front - 0.004  # recessed behind the head front so the faces stay apart
    t_back = t_front - s["trigger_depth"]
    head_bottom = height + s["neck_height"]
    t_bottom = head_bottom - s["trigger_height"]
    shoulder = min(0.35 * max(s["body_depth"], s["body_width"]), 0.4 * height)

    _require(
        neck_r + 0.004 <= 0.9 * half_min,
        f"trigger_spray neck_radius {neck_r} m is too wide for the body "
        f"(at most {0.9 * half_min - 0.004:.4f} m)",
    )
    _require(
        t_back >= collar_r + SPRAY_TRIGGER_CLEARANCE,
        f"trigger_spray head_length {s['head_length']} m is too short for trigger_depth "
        f"{s['trigger_depth']} m: expected head_length >= "
        f"{s['head_length'] + collar_r + SPRAY_TRIGGER_CLEARANCE - t_back:.4f} m",
    )
    _require(
        s["trigger_height"] <= s["neck_height"] - 0.004,
        f"trigger_spray trigger_height {s['trigger_height']} m must be at most neck_height "
        f"- 4 mm ({s['neck_height'] - 0.004:.4f} m) so it hangs clear of the bottle",
    )
    _require(
        s["trigger_width"] <= 0.8 * s["head_width"],
        f"trigger_spray trigger_width {s['trigger_width']} m must be at most 0.8 x head_width "
        f"({0.8 * s['head_width']:.4f} m)",
    )
    _require(
        s["head_height"] >= 0.012,
        f"trigger_spray head_height {s['head_height']} m is too low to hold the nozzle "
        "(at least 0.012 m)",
    )

    # Body: unit-radius profile revolved, then stretched to the oval's semi-axes.
    sx, sy = 0.5 * s["body_depth"], 0.5 * s["body_width"]
    top_r = (neck_r + 0.004) / min(sx, sy)  # flat top just wider than the neck
    fillet_z = min(0.005, 0.2 * height)
    fillet_r = fillet_z / min(sx, sy)
    profile = [(0.0, 0.0)]
    for k in range(7):
        phi = 0.5 * math.pi * k / 6
        profile.append((1.0 - fillet_r + fillet_r * math.sin(phi), fillet_z * (1 - math.cos(phi))))
    for k in range(11):
        phi = 0.5 * math.pi * k / 10
        rise = shoulder * (1.0 - math.sin(phi))
        profile.append((top_r + (1.0 - top_r) * math.cos(phi), height - rise))
    profile.append((0.0, height))
    body = _revolved(profile, sections=64)
    body.apply_scale([sx, sy, 1.0])

    neck = _cylinder(neck_r, [0, 0, height - EMBED], [0, 0, height + 0.5 * s["neck_height"]])
    collar = _cylinder(
        collar_r, [0, 0, height + 0.3 * s["neck_height"]], [0, 0, head_bottom + EMBED]
    )
    head = _rounded_slab(
        s["head_length"],
        s["head_width"],
        s["head_height"],
        corner_radius=min(0.008, 0.3 * s["head_width"]),
        edge_radius=min(0.004, 0.15 * s["head_height"]),
        center_x=0.5 * (head_back + head_front),
        bottom_z=head_bottom,
    )
    nozzle_r = min(0.005, 0.2 * s["head_height"])
    nozzle_z = head_bottom + 0.55 * s["head_height"]
    nozzle = _cylinder(
        nozzle_r,
        [head_front - 0.003, 0, nozzle_z],
        [head_front + s["nozzle_length"], 0, nozzle_z],
        sections=SMALL_SECTIONS,
    )
    half_w = 0.5 * s["trigger_width"]
    # The trigger's top is sunk into the head, where its pivot is.
    trigger = _box([t_back, -half_w, t_bottom], [t_front, half_w, head_bottom + 0.004])

    mesh = _union("trigger_spray", [body, neck, collar, head, nozzle, trigger], s)
    margin = np.full(3, PART_MARGIN)
    return _finish(
        "trigger_spray",
        mesh,
        np.array([t_back, -half_w, t_bottom]) - margin,
        np.array([t_front, half_w, head_bottom]) + margin,
        np.array([-1.0, 0.0, 0.0]),
        np.array([t_front, 0.0, 0.5 * (t_bottom + head_bottom)]),
        ROLE_INDEX,
        s,
    )


# ----------------------------------------------------------------------------- aerosol

# Valve stem radius between the valve cup and the actuator button (m).
AEROSOL_STEM_RADIUS = 0.0025
# Gap between the cup top and the button underside, the button's press travel (m).
AEROSOL_BUTTON_GAP = 0.003


def aerosol(
    *,
    body_radius: float = 0.033,
    body_height: float = 0.2,
    shoulder_height: float = 0.025,
    cup_radius: float = 0.0127,
    cup_height: float = 0.006,
    button_radius: float = 0.009,
    button_height: float = 0.012,
) -> GeneratedObject:
    """Aerosol spray can; the functional part is the actuator button.

    A cylindrical can with a domed shoulder, the valve (mounting) cup on top, the
    valve stem and a cylindrical actuator button with a small nozzle facing +x. The
    index finger presses the button's top down: t = -z. Total height is
    ``body_height + cup_height + 3 mm + button_height``.

    Args:
        body_radius: Can radius (m); 0.033 m is the common 66 mm can.
        body_height: Can height up to the top of the shoulder (m).
        shoulder_height: Height of the domed shoulder (m).
        cup_radius: Valve cup radius (m); 0.0127 m is the standard 1 inch cup.
        cup_height: Valve cup height above the can top (m).
        button_radius: Actuator button radius (m).
        button_height: Actuator button height (m).

    Returns:
        The can, its button box, t = -z, the button's top centre and role ``"index"``.

    Raises:
        ObjectSpecError: A bad size or sizes that do not fit.
    """
    s = _lengths("aerosol", dict(locals()))  # every parameter is a length
    radius, height = s["body_radius"], s["body_height"]
    cup_r, button_r, button_h = s["cup_radius"], s["button_radius"], s["button_height"]
    _require(
        s["shoulder_height"] <= 0.5 * height,
        f"aerosol shoulder_height {s['shoulder_height']} m must be at most half of "
        f"body_height ({0.5 * height:.4f} m)",
    )
    _require(
        cup_r + 0.002 <= 0.9 * radius,
        f"aerosol cup_radius {cup_r} m is too wide for body_radius {radius} m "
        f"(at most {0.9 * radius - 0.002:.4f} m)",
    )
    _require(
        2 * AEROSOL_STEM_RADIUS <= button_r <= radius,
        f"aerosol button_radius {button_r} m must lie in [{2 * AEROSOL_STEM_RADIUS}, "
        f"{radius}] m (valve stem to can radius)",
    )
    _require(
        button_h >= 0.004,
        f"aerosol button_height {button_h} m is too low for its nozzle (at least 0.004 m)",
    )

    fillet = min(0.003, 0.1 * radius)
    shoulder = s["shoulder_height"]
    top_r = cup_r + 0.002  # the can's curl, just wider than the cup crimped into it
    profile = [(0.0, 0.0)]
    for k in range(6):
        phi = 0.5 * math.pi * k / 5
        profile.append((radius - fillet + fillet * math.sin(phi), fillet * (1 - math.cos(phi))))
    for k in range(13):
        phi = 0.5 * math.pi * k / 12
        rise = shoulder * (1.0 - math.sin(phi))
        profile.append((top_r + (radius - top_r) * math.cos(phi), height - rise))
    profile.append((0.0, height))
    can = _revolved(profile)

    cup_top = height + s["cup_height"]
    cup = _cylinder(cup_r, [0, 0, height - EMBED], [0, 0, cup_top])
    button_bottom = cup_top + AEROSOL_BUTTON_GAP
    button_top = button_bottom + button_h
    stem = _cylinder(
        AEROSOL_STEM_RADIUS,
        [0, 0, cup_top - EMBED],
        [0, 0, button_bottom + EMBED],
        sections=SMALL_SECTIONS,
    )
    button = _cylinder(button_r, [0, 0, button_bottom], [0, 0, button_top])
    nozzle_r = min(0.0018, 0.25 * button_h)
    nozzle_z = button_bottom + 0.5 * button_h
    nozzle_tip = button_r + 0.0025
    nozzle = _cylinder(
        nozzle_r,
        [button_r - 0.002, 0, nozzle_z],
        [nozzle_tip, 0, nozzle_z],
        sections=SMALL_SECTIONS,
    )

    mesh = _union("aerosol", [can, cup, stem, button, nozzle], s)
    margin = np.full(3, PART_MARGIN)
    return _finish(
        "aerosol",
        mesh,
        np.array([-button_r, -button_r, button_bottom]) - margin,
        np.array([nozzle_tip, button_r, button_top]) + margin,
        np.array([0.0, 0.0, -1.0]),
        np.array([0.0, 0.0, button_top]),
        ROLE_INDEX,
        s,
    )


# ------------------------------------------------------------------------------ remote

REMOTE_DESIGNS: dict[str, dict[str, float]] = {
    # Wide thin slab.
    "flat": {
        "length": 0.19,
        "width": 0.05,
        "thickness": 0.018,
        "button_radius": 0.009,
        "button_height": 0.0025,
    },
    # Narrower, thicker, stadium-shaped with well rounded edges.
    "slim": {
        "length": 0.16,
        "width": 0.04,
        "thickness": 0.022,
        "button_radius": 0.0075,
        "button_height": 0.003,
    },
}
# Design -> (plan corner radius / width, edge radius / thickness).
REMOTE_ROUNDING: dict[str, tuple[float, float]] = {"flat": (0.2, 0.2), "slim": (0.5, 0.35)}


def remote(
    *,
    design: str = "flat",
    length: float | None = None,
    width: float | None = None,
    thickness: float | None = None,
    button_radius: float | None = None,
    button_height: float | None = None,
) -> GeneratedObject:
    """TV remote control lying flat; the functional part is the main (OK) button.

    A rounded slab (length along x, width along y, thickness along z) with a big
    round main button near the front (+x) end of the top face and a keypad grid of
    smaller, lower buttons behind it. The thumb presses the main button down:
    t = -z. Bounding box: ``length x width x (thickness + button_height)``. Unset
    sizes take the design's defaults (:data:`REMOTE_DESIGNS`).

    Args:
        design: ``"flat"`` (wide thin slab) or ``"slim"`` (narrow, thick, stadium ends).
        length: Size along x (m).
        width: Size along y (m).
        thickness: Case thickness along z, buttons excluded (m).
        button_radius: Main button radius (m).
        button_height: How far the main button stands above the top face (m).

    Returns:
        The remote, its main button box, t = -z, the button's top centre and role
        ``"thumb"``.

    Raises:
        ObjectSpecError: Unknown design, a bad size, or sizes that do not fit.
    """
    given = dict(locals())  # every parameter but the design is a length
    del given["design"]
    s = _design_sizes("remote", design, REMOTE_DESIGNS, given)
    length, width, thick = s["length"], s["width"], s["thickness"]
    main_r, main_h = s["button_radius"], s["button_height"]
    corner_frac, edge_frac = REMOTE_ROUNDING[design]
    corner, edge = corner_frac * width, edge_frac * thick
    flat_half_w = 0.5 * width - edge  # half width of the flat part of the top face

    _require(
        length >= 2.0 * width,
        f"remote length {length} m must be at least twice the width ({2 * width:.3f} m)",
    )
    _require(
        thick <= width,
        f"remote thickness {thick} m must not exceed the width {width} m",
    )
    _require(
        main_r <= flat_half_w - 0.001,
        f"remote button_radius {main_r} m does not fit on the top face "
        f"(at most {flat_half_w - 0.001:.4f} m)",
    )
    _require(
        main_h <= thick,
        f"remote button_height {main_h} m must not exceed the thickness {thick} m",
    )

    case = _rounded_slab(length, width, thick, corner, edge)
    # Main button: a fifth of the length from the front, clear of the rounded end.
    main_x = 0.5 * length - max(0.2 * length, corner, edge + main_r + 0.003)
    main = _cylinder(main_r, [main_x, 0, thick - EMBED], [main_x, 0, thick + main_h])

    # Keypad: 3 (or fewer, if narrow) columns of small buttons behind the main one.
    small_r = min(0.0035, width / 12.0)
    small_h = 0.7 * main_h
    column = min(0.25 * width, flat_half_w - small_r - 0.001)
    columns = [-column, 0.0, column] if column >= 2 * small_r + 0.002 else [0.0]
    pitch = 2 * small_r + 0.006
    x = main_x - main_r - 0.008 - small_r
    last = -0.5 * length + max(corner, edge + small_r + 0.003) + 0.02  # blank lower end
    keys = []
    while x >= last and len(keys) < 6 * len(columns):
        for y in columns:
            keys.append(
                _cylinder(
                    small_r, [x, y, thick - EMBED], [x, y, thick + small_h], sections=SMALL_SECTIONS
                )
            )
        x -= pitch

    mesh = _union("remote", [case, main, *keys], s)
    margin = np.full(3, PART_MARGIN)
    return _finish(
        "remote",
        mesh,
        np.array([main_x - main_r, -main_r, thick]) - margin,
        np.array([main_x + main_r, main_r, thick + main_h]) + margin,
        np.array([0.0, 0.0, -1.0]),
        np.array([main_x, 0.0, thick + main_h]),
        ROLE_THUMB,
        s,
    )


# ---------------------------------------------------------------------------- registry

FAMILIES: dict[str, Callable[..., GeneratedObject]] = {
    "drill": drill,
    "trigger_spray": trigger_spray,
    "aerosol": aerosol,
    "remote": remote,
}


def generate(family: str, params: Mapping[str, Any] | None = None) -> GeneratedObject:
    """Generate one object of a family from a parameter mapping.

    Args:
        family: A key of :data:`FAMILIES`.
        params: Parameter name -> value: sizes in metres and, for families that have
            them, ``design``. Missing parameters take their defaults.

    Returns:
        The generated object in the object frame.

    Raises:
        ObjectSpecError: Unknown family or parameter, a size that is not a positive
            length, an unknown design, or sizes that do not fit together.
    """
    if family not in FAMILIES:
        raise _fail(f"unknown object family {family!r}: expected one of {list(FAMILIES)}")
    params = {} if params is None else params
    if not isinstance(params, Mapping):
        raise _fail(
            f"{family} parameters must be a mapping of name to value, got {type(params).__name__}"
        )
    builder = FAMILIES[family]
    valid = list(signature(builder).parameters)
    for name in params:
        if name not in valid:
            raise _fail(f"unknown {family} parameter {name!r}: expected one of {valid}")
    return builder(**params)
