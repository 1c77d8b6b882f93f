"""Tests for stages.object_families: mesh validity, functional parts, sizes, validation.

Expected sizes are written out from the documented parameter meanings (e.g. a drill is
battery_height + grip_length + 2 * body_radius tall), not taken from the module, so
the tests check the geometry against independent facts.
"""

from __future__ import annotations

import dataclasses
import math
from functools import cache
from typing import Any

import numpy as np
import pytest
import trimesh

from stages.errors import ObjectSpecError, UserInputError
from stages.object_families import FAMILIES, GeneratedObject, generate

# (family, params): every family and design at defaults, plus non-default sizes.
CASES: list[tuple[str, dict[str, Any]]] = [
    ("drill", {}),
    ("drill", {"grip_length": 0.13, "trigger_depth": 0.018, "body_radius": 0.03}),
    ("trigger_spray", {"design": "tall"}),
    ("trigger_spray", {"design": "small"}),
    ("trigger_spray", {"design": "small", "body_height": 0.13, "trigger_width": 0.01}),
    ("aerosol", {}),
    ("aerosol", {"body_radius": 0.026, "body_height": 0.15, "button_radius": 0.007}),
    ("remote", {"design": "flat"}),
    ("remote", {"design": "slim"}),
    ("remote", {"design": "slim", "length": 0.18, "button_radius": 0.006}),
]
ROLES = {"drill": "index", "trigger_spray": "index", "aerosol": "index", "remote": "thumb"}
IDS = ["-".join([family, *(f"{k}={v}" for k, v in params.items())]) for family, params in CASES]


@cache
def _cached(family: str, items: tuple[tuple[str, Any], ...]) -> GeneratedObject:
    return generate(family, dict(items))


def build(family: str, params: dict[str, Any] | None = None) -> GeneratedObject:
    """Generate once per distinct (family, params); meshes are not mutated by tests."""
    return _cached(family, tuple(sorted((params or {}).items())))


def part_box(obj: GeneratedObject) -> tuple[np.ndarray, np.ndarray]:
    return obj.part_center - obj.part_half_extents, obj.part_center + obj.part_half_extents


def section_center_x(mesh: trimesh.Trimesh, z: float) -> float:
    """Mean x of the mesh's horizontal cross-section outline at height z (m)."""
    path = mesh.section(plane_origin=[0.0, 0.0, z], plane_normal=[0.0, 0.0, 1.0])
    assert path is not None, f"no cross-section at z={z}"
    return float(path.vertices[:, 0].mean())


def section_area(mesh: trimesh.Trimesh, z: float) -> float:
    """Area (m^2) enclosed by the mesh's horizontal cross-section at height z (shoelace)."""
    path = mesh.section(plane_origin=[0.0, 0.0, z], plane_normal=[0.0, 0.0, 1.0])
    if path is None:
        return 0.0
    area = 0.0
    for loop in path.discrete:
        x, y = loop[:, 0], loop[:, 1]
        area += 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    return area


# ------------------------------------------------------------------------ mesh validity


@pytest.mark.parametrize(("family", "params"), CASES, ids=IDS)
def test_mesh_is_one_clean_solid(family: str, params: dict[str, Any]) -> None:
    mesh = build(family, params).mesh
    assert mesh.is_watertight
    assert mesh.is_winding_consistent
    assert mesh.is_volume
    assert mesh.volume > 0.0
    # A solid never exceeds its convex hull or its bounding box.
    assert mesh.volume <= mesh.convex_hull.volume * (1.0 + 1e-9)
    assert mesh.volume < float(np.prod(mesh.extents))
    assert len(mesh.split(only_watertight=False)) == 1
    assert 500 <= len(mesh.faces) <= 20_000


@pytest.mark.parametrize(("family", "params"), CASES, ids=IDS)
def test_object_frame(family: str, params: dict[str, Any]) -> None:
    lo, hi = build(family, params).mesh.bounds
    assert lo[2] == pytest.approx(0.0, abs=1e-9)
    assert 0.5 * (lo[0] + hi[0]) == pytest.approx(0.0, abs=1e-9)
    assert 0.5 * (lo[1] + hi[1]) == pytest.approx(0.0, abs=1e-9)


# ---------------------------------------------------------------------- functional part


@pytest.mark.parametrize(("family", "params"), CASES, ids=IDS)
def test_functional_point_is_on_the_pressed_face(family: str, params: dict[str, Any]) -> None:
    obj = build(family, params)
    t = obj.function_direction
    assert t.shape == (3,)
    assert np.linalg.norm(t) == pytest.approx(1.0, abs=1e-9)
    _, distance, face = trimesh.proximity.closest_point(obj.mesh, obj.functional_point[None])
    assert distance[0] < 5e-4
    lo, hi = part_box(obj)
    assert np.all(obj.functional_point >= lo) and np.all(obj.functional_point <= hi)
    normal = obj.mesh.face_normals[face[0]]
    assert float(normal @ t) < -0.7
    assert obj.functional_role == ROLES[family]


@pytest.mark.parametrize(("family", "params"), CASES, ids=IDS)
def test_part_box_encloses_part_faces(family: str, params: dict[str, Any]) -> None:
    obj = build(family, params)
    lo, hi = part_box(obj)
    centroids = obj.mesh.triangles_center
    inside = np.all((centroids >= lo) & (centroids <= hi), axis=1)
    assert inside.sum() >= 4
    assert np.all(obj.part_half_extents > 0.0)
    # The part is a small piece of the tool, and its box lies within the tool's bounds.
    assert np.prod(2 * obj.part_half_extents) < 0.05 * np.prod(obj.mesh.extents)
    mesh_lo, mesh_hi = obj.mesh.bounds
    assert np.all(lo >= mesh_lo - 0.0011) and np.all(hi <= mesh_hi + 0.0011)


def test_function_directions() -> None:
    assert np.allclose(build("drill").function_direction, [-1.0, 0.0, 0.0])
    assert np.allclose(build("trigger_spray").function_direction, [-1.0, 0.0, 0.0])
    assert np.allclose(build("aerosol").function_direction, [0.0, 0.0, -1.0])
    assert np.allclose(build("remote").function_direction, [0.0, 0.0, -1.0])


def test_generated_object_is_frozen() -> None:
    obj = build("aerosol")
    with pytest.raises(dataclasses.FrozenInstanceError):
        obj.functional_role = "thumb"  # type: ignore[misc]
    with pytest.raises(ValueError):
        obj.functional_point[0] = 1.0


# ------------------------------------------------------------------ family-specific shape


def test_drill_default_dimensions() -> None:
    extents = build("drill").mesh.extents
    # battery_height + grip_length + 2 * body_radius
    assert extents[2] == pytest.approx(0.065 + 0.11 + 2 * 0.034, abs=1e-4)
    assert extents[1] == pytest.approx(0.078, abs=1e-4)  # the battery is the widest part
    # body + chuck + bit, the battery may overhang the rounded rear a little
    assert 0.295 - 1e-4 <= extents[0] <= 0.31


def test_drill_trigger_in_front_of_grip_and_below_body() -> None:
    obj = build("drill")
    mesh = obj.mesh
    lo, hi = part_box(obj)
    battery_h, grip_l, body_r = 0.065, 0.11, 0.034
    grip_mid_z = battery_h + 0.5 * grip_l
    grip_center_x = section_center_x(mesh, grip_mid_z)
    assert obj.functional_point[0] > grip_center_x
    assert lo[0] > grip_center_x
    body_bottom = mesh.bounds[1][2] - 2 * body_r
    assert hi[2] <= body_bottom + 1e-9  # below the housing ...
    assert lo[2] > grip_mid_z  # ... at the top of the grip
    # The grip is raked back: lower slices sit further toward -x.
    assert section_center_x(mesh, battery_h + 0.2 * grip_l) < section_center_x(
        mesh, battery_h + 0.4 * grip_l
    )
    # The chuck is the front: the frontmost point is at housing height.
    front = mesh.vertices[np.argmax(mesh.vertices[:, 0])]
    assert front[2] > body_bottom


def test_drill_grip_length_sets_height() -> None:
    base = build("drill").mesh.extents[2]
    longer = build("drill", {"grip_length": 0.13}).mesh.extents[2]
    assert longer - base == pytest.approx(0.02, abs=1e-6)


def test_drill_trigger_depth_moves_its_face_forward() -> None:
    base = build("drill").functional_point
    deeper = build("drill", {"trigger_depth": 0.02}).functional_point
    assert deeper[0] - base[0] == pytest.approx(0.006, abs=1e-6)


@pytest.mark.parametrize(("design", "height"), [("tall", 0.17 + 0.055 + 0.04), ("small", 0.177)])
def test_trigger_spray_heights(design: str, height: float) -> None:
    assert build("trigger_spray", {"design": design}).mesh.extents[2] == pytest.approx(
        height, abs=1e-4
    )


@pytest.mark.parametrize("design", ["tall", "small"])
def test_trigger_spray_layout(design: str) -> None:
    obj = build("trigger_spray", {"design": design})
    mesh = obj.mesh
    lo, hi = part_box(obj)
    # In front of the neck (the bottle axis is the centre of the bottom face) ...
    bottom = mesh.vertices[mesh.vertices[:, 2] < 1e-6]
    axis_x = 0.5 * (bottom[:, 0].min() + bottom[:, 0].max())
    assert lo[0] > axis_x + 0.02
    # ... and below the nozzle, the frontmost point of the head.
    nozzle_tip = mesh.vertices[np.argmax(mesh.vertices[:, 0])]
    assert nozzle_tip[2] > hi[2]
    assert obj.functional_point[0] < nozzle_tip[0]


def test_trigger_spray_tall_is_a_500ml_bottle() -> None:
    mesh = build("trigger_spray", {"design": "tall"}).mesh
    # Integrate cross-section areas over the bottle body (below its 0.17 m top).
    dz = 0.005
    volume = sum(section_area(mesh, z) * dz for z in np.arange(0.5 * dz, 0.17, dz))
    assert 0.45e-3 < volume < 0.65e-3  # outer volume of a 500 ml bottle


def test_aerosol_dimensions_and_volume() -> None:
    obj = build("aerosol")
    mesh = obj.mesh
    assert mesh.extents[2] == pytest.approx(0.2 + 0.006 + 0.003 + 0.012, abs=1e-4)
    assert mesh.extents[0] == pytest.approx(0.066, abs=1e-3)
    assert mesh.extents[1] == pytest.approx(0.066, abs=1e-3)
    r, h, shoulder = 0.033, 0.2, 0.025
    assert math.pi * r**2 * (h - shoulder) < mesh.volume < math.pi * r**2 * h
    # The button top is the highest point of the can.
    assert obj.functional_point[2] == pytest.approx(mesh.bounds[1][2], abs=1e-9)


@pytest.mark.parametrize(
    ("design", "size"), [("flat", (0.19, 0.05, 0.018 + 0.0025)), ("slim", (0.16, 0.04, 0.025))]
)
def test_remote_dimensions(design: str, size: tuple[float, float, float]) -> None:
    obj = build("remote", {"design": design})
    assert np.allclose(obj.mesh.extents, size, atol=2e-4)
    length, width, height = size
    assert obj.mesh.volume < length * width * height
    assert obj.mesh.volume > 0.6 * length * width * height


@pytest.mark.parametrize("design", ["flat", "slim"])
def test_remote_button_on_top_face_near_front(design: str) -> None:
    obj = build("remote", {"design": design})
    mesh = obj.mesh
    lo, _ = part_box(obj)
    assert obj.functional_point[2] == pytest.approx(mesh.bounds[1][2], abs=1e-9)
    thickness = {"flat": 0.018, "slim": 0.022}[design]
    assert lo[2] > thickness - 0.0015
    assert obj.functional_point[0] > 0.25 * mesh.extents[0]  # in the front quarter
    assert abs(obj.functional_point[1]) < 1e-9
    # Other (keypad) buttons stand on the top face too.
    top_faces = mesh.triangles_center[:, 2] > thickness + 1e-4
    assert np.any(top_faces & (mesh.triangles_center[:, 0] < lo[0] - 0.005))


def test_remote_slim_is_narrower_and_thicker_than_flat() -> None:
    flat = build("remote", {"design": "flat"}).mesh.extents
    slim = build("remote", {"design": "slim"}).mesh.extents
    assert slim[1] < flat[1]
    assert slim[2] > flat[2]


# ------------------------------------------------------------------ sizes drive the mesh

GROWTH = [
    ("drill", {}, "body_length", 0.23, 0),
    ("drill", {}, "battery_width", 0.09, 1),
    ("drill", {}, "battery_height", 0.08, 2),
    ("trigger_spray", {"design": "tall"}, "body_width", 0.07, 1),
    ("trigger_spray", {"design": "small"}, "body_height", 0.13, 2),
    ("trigger_spray", {"design": "tall"}, "nozzle_length", 0.02, 0),
    ("aerosol", {}, "body_radius", 0.04, 0),
    ("aerosol", {}, "body_height", 0.25, 2),
    ("remote", {"design": "flat"}, "length", 0.22, 0),
    ("remote", {"design": "slim"}, "width", 0.045, 1),
    ("remote", {"design": "flat"}, "thickness", 0.022, 2),
]


@pytest.mark.parametrize(("family", "base", "name", "value", "axis"), GROWTH)
def test_bigger_param_gives_bigger_extent(
    family: str, base: dict[str, Any], name: str, value: float, axis: int
) -> None:
    small = build(family, base).mesh
    big = build(family, {**base, name: value}).mesh
    assert big.extents[axis] > small.extents[axis] + 0.5 * (value - _default(family, base, name))
    assert big.volume > small.volume


def _default(family: str, base: dict[str, Any], name: str) -> float:
    """The default of one size, read from the builder's defaults or design table."""
    defaults = {
        ("drill", ""): {"body_length": 0.20, "battery_width": 0.078, "battery_height": 0.065},
        ("trigger_spray", "tall"): {"body_width": 0.055, "nozzle_length": 0.012},
        ("trigger_spray", "small"): {"body_height": 0.105},
        ("aerosol", ""): {"body_radius": 0.033, "body_height": 0.2},
        ("remote", "flat"): {"length": 0.19, "thickness": 0.018},
        ("remote", "slim"): {"width": 0.04},
    }
    return defaults[(family, base.get("design", ""))][name]


# ---------------------------------------------------------------------------- validation


def test_registry() -> None:
    assert set(FAMILIES) == {"drill", "trigger_spray", "aerosol", "remote"}
    for name, builder in FAMILIES.items():
        assert isinstance(builder(), GeneratedObject), name


def test_unknown_family() -> None:
    with pytest.raises(ObjectSpecError, match="unknown object family 'hammer'") as info:
        generate("hammer", {})
    for name in FAMILIES:
        assert name in str(info.value)


def test_unknown_param_lists_valid_ones() -> None:
    with pytest.raises(ObjectSpecError, match="grip_lenght") as info:
        generate("drill", {"grip_lenght": 0.1})
    assert "grip_length" in str(info.value)


@pytest.mark.parametrize("value", [0.0, -0.01, math.nan, math.inf, "0.1", None, True])
def test_bad_length_is_rejected(value: object) -> None:
    with pytest.raises(ObjectSpecError, match="expected a positive length in metres") as info:
        generate("drill", {"grip_length": value})
    message = str(info.value)
    assert "grip_length" in message
    assert repr(value) in message


def test_millimetres_are_rejected() -> None:
    with pytest.raises(ObjectSpecError, match="body_height"):
        generate("aerosol", {"body_height": 200})


@pytest.mark.parametrize("family", ["trigger_spray", "remote"])
def test_bad_design_lists_valid_designs(family: str) -> None:
    with pytest.raises(ObjectSpecError, match="'huge'") as info:
        generate(family, {"design": "huge"})
    valid = {"trigger_spray": ["tall", "small"], "remote": ["flat", "slim"]}[family]
    for design in valid:
        assert design in str(info.value)


@pytest.mark.parametrize(
    ("family", "params", "name"),
    [
        ("drill", {"trigger_width": 0.05}, "trigger_width"),
        ("drill", {"trigger_height": 0.08}, "trigger_height"),
        ("drill", {"grip_width": 0.09}, "grip_width"),
        ("drill", {"battery_length": 0.04}, "battery_length"),
        ("trigger_spray", {"trigger_height": 0.08}, "trigger_height"),
        ("trigger_spray", {"trigger_depth": 0.05}, "trigger_depth"),
        ("trigger_spray", {"design": "small", "neck_radius": 0.03}, "neck_radius"),
        ("aerosol", {"shoulder_height": 0.15}, "shoulder_height"),
        ("aerosol", {"button_radius": 0.05}, "button_radius"),
        ("remote", {"button_radius": 0.03}, "button_radius"),
        ("remote", {"design": "slim", "length": 0.05}, "length"),
        ("aerosol", {"cup_radius": 0.0001}, "cup_radius"),  # too thin to be a solid: the union refuses it
    ],
)
def test_inconsistent_sizes_are_rejected(family: str, params: dict[str, Any], name: str) -> None:
    with pytest.raises(ObjectSpecError, match=name) as info:
        generate(family, params)
    assert "\n" not in str(info.value)


def test_builders_validate_when_called_directly() -> None:
    with pytest.raises(ObjectSpecError, match="body_radius"):
        FAMILIES["aerosol"](body_radius=-1.0)


def test_errors_are_user_input_errors() -> None:
    with pytest.raises(UserInputError):
        generate("remote", {"width": 0.0})
