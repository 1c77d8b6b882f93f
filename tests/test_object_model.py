"""Every shipped object spec loads; functional parts lie on the surface; user meshes in every format."""

from __future__ import annotations

import inspect
from pathlib import Path

import numpy as np
import pytest
import trimesh

from pipeline.config import available_options, compose
from stages.errors import ObjectSpecError
from stages.object_families import FAMILIES
from stages.object_geometry import signed_distance
from stages.object_model import load_object

SHIPPED = [o for o in available_options("object") if o != "custom"]


def test_shipped_objects_cover_the_families() -> None:
    assert set(SHIPPED) >= {"drill", "spray", "spray_small", "aerosol", "remote", "remote_slim", "ycb_drill", "ycb_spray"}


@pytest.mark.parametrize("name", SHIPPED)
def test_object_spec_loads_with_functional_part_on_surface(name: str) -> None:
    obj = load_object(compose([f"+object={name}"])["object"])
    mesh = obj.mesh
    if obj.source.startswith("generated"):
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
        assert len(mesh.split(only_watertight=False)) == 1
    assert len(obj.functional_faces) > 0
    # The meeting point lies on the functional part's faces (independent check with trimesh).
    part = mesh.submesh([obj.functional_faces], append=True)
    _, dist, tri = trimesh.proximity.closest_point(part, obj.functional_point[None])
    assert dist[0] < 2e-3
    # The pad pushes into the part: t points into the surface at the meeting point.
    outside = signed_distance(mesh, (obj.functional_point - 3e-3 * obj.function_direction)[None])[0]
    inside = signed_distance(mesh, (obj.functional_point + 3e-3 * obj.function_direction)[None])[0]
    assert outside > 0 > inside - 1e-3
    assert np.linalg.norm(obj.function_direction) == pytest.approx(1.0)
    assert 0.01 < obj.mass < 3.0 and 0 < obj.friction <= 2.0
    roles = {"index", "thumb"}
    assert obj.functional_finger in roles
    # Remotes use the thumb, every other shipped tool the index (the paper).
    assert (obj.functional_finger == "thumb") == name.startswith("remote")


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply", ".glb"])
def test_user_mesh_in_any_format(tmp_path: Path, suffix: str) -> None:
    box = trimesh.creation.box(extents=[0.06, 0.04, 0.1])
    box.apply_translation([0, 0, 0.05])
    path = tmp_path / f"tool{suffix}"
    box.export(path)
    spec = {
        "name": "tool",
        "mesh": {"source": "file", "path": str(path), "scale": 1.0},
        "functional_part": {"box": {"center": [0.0, 0.0, 0.1], "half_extents": [0.03, 0.02, 0.002]}},
        "function_direction": [0, 0, -1],
        "functional_point": [0.0, 0.0, 0.1],
        "functional_finger": "thumb",
        "mass": 0.2,
        "friction": 0.5,
    }
    obj = load_object(spec)
    assert obj.mesh.volume == pytest.approx(0.06 * 0.04 * 0.1, rel=1e-6)
    np.testing.assert_allclose(obj.mesh.triangles_center[obj.functional_faces][:, 2], 0.1)
    # Millimetre files work with a scale.
    mm = box.copy()
    mm.apply_scale(1000)
    mm.export(tmp_path / f"mm{suffix}")
    spec_mm = {**spec, "mesh": {"source": "file", "path": str(tmp_path / f"mm{suffix}")}}
    with pytest.raises(ObjectSpecError, match="expected metres"):
        load_object(spec_mm)
    spec_mm["mesh"]["scale"] = 0.001
    assert load_object(spec_mm).mesh.volume == pytest.approx(obj.mesh.volume, rel=1e-6)


def test_cad_mesh_with_large_faces_is_split_so_a_button_holds_faces(tmp_path: Path) -> None:
    # A CAD export: a 5 x 3 x 18 cm bar in 12 triangles; the button is a 2 x 2 cm square on its -y side.
    size = np.array([0.05, 0.03, 0.18])
    bar = trimesh.creation.box(extents=size)
    bar.export(tmp_path / "bar.stl")
    half = np.array([0.01, 0.004, 0.01])
    center = np.array([0.0, -0.015, 0.05])
    spec = {
        "name": "bar",
        "mesh": {"source": "file", "path": str(tmp_path / "bar.stl")},
        "functional_part": {"box": {"center": center.tolist(), "half_extents": half.tolist()}},
        "function_direction": [0, 1, 0],
        "functional_point": center.tolist(),
        "functional_finger": "index",
    }
    # No face centre lies in the square: the message says what to set.
    with pytest.raises(ObjectSpecError, match=r"contains the centre of no mesh face; .* set object.mesh.max_edge"):
        load_object(spec)
    max_edge = 0.005
    obj = load_object({**spec, "mesh": {**spec["mesh"], "max_edge": max_edge}})
    mesh = obj.mesh
    edges = np.linalg.norm(mesh.vertices[mesh.edges_unique[:, 0]] - mesh.vertices[mesh.edges_unique[:, 1]], axis=1)
    assert edges.max() <= max_edge + 1e-9
    # The same solid: volume and area of the bar (closed forms), still watertight.
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(np.prod(size), rel=1e-6)
    assert mesh.area == pytest.approx(2 * (size[0] * size[1] + size[1] * size[2] + size[0] * size[2]), rel=1e-6)
    # The part: faces of the -y side whose centres lie in the square, covering it up to a band of one
    # face along its border (perimeter x longest edge).
    part = mesh.triangles_center[obj.functional_faces]
    assert np.all(np.abs(part - center) <= half + 1e-12)
    np.testing.assert_allclose(mesh.face_normals[obj.functional_faces], [[0, -1, 0]] * len(part), atol=1e-6)
    area = float(mesh.area_faces[obj.functional_faces].sum())
    assert abs(area - 4 * half[0] * half[2]) <= 4 * (half[0] + half[2]) * max_edge
    # Explicit face ids name the faces of the file: the two triangles of its top become all their pieces.
    top = np.nonzero(bar.face_normals[:, 2] > 0.5)[0]
    faces_spec = {**spec, "mesh": {**spec["mesh"], "max_edge": max_edge}, "functional_part": {"faces": top.tolist()},
                  "function_direction": [0, 0, -1], "functional_point": [0.0, 0.0, size[2] / 2]}
    by_id = load_object(faces_spec)
    assert float(by_id.mesh.area_faces[by_id.functional_faces].sum()) == pytest.approx(size[0] * size[1], rel=1e-6)
    assert np.all(by_id.mesh.face_normals[by_id.functional_faces][:, 2] > 0.999)
    with pytest.raises(ObjectSpecError, match=r"face ids in \[0, 12\)"):
        load_object({**faces_spec, "functional_part": {"faces": [12]}})
    # Too fine a split is refused before it is made; max_edge must be a length.
    with pytest.raises(ObjectSpecError, match="mesh.max_edge = 0.0001 m would split the mesh into up to"):
        load_object({**spec, "mesh": {**spec["mesh"], "max_edge": 0.0001}})
    with pytest.raises(ObjectSpecError, match="mesh.max_edge = -1: expected a positive number"):
        load_object({**spec, "mesh": {**spec["mesh"], "max_edge": -1}})


@pytest.mark.parametrize("name", [o for o in SHIPPED if not o.startswith("ycb")])
def test_configs_list_every_generator_parameter(name: str) -> None:
    mesh = compose([f"+object={name}"])["object"]["mesh"]
    signature = inspect.signature(FAMILIES[mesh["family"]]).parameters
    assert list(mesh["params"]) == list(signature)


def test_generated_spec_values_override_the_generator() -> None:
    cfg = compose(["+object=drill", "object.function_direction=[-2,0,0]"])
    obj = load_object(cfg["object"])
    np.testing.assert_allclose(obj.function_direction, [-1, 0, 0])
    bigger = load_object(compose(["+object=drill", "object.mesh.params.grip_length=0.14"])["object"])
    assert bigger.mesh.extents[2] == pytest.approx(obj.mesh.extents[2] + 0.03, abs=2e-3)
    assert bigger.content_hash() != obj.content_hash()


def test_scan_with_holes_and_mixed_winding_is_repaired(tmp_path: Path) -> None:
    box = trimesh.creation.box(extents=[0.1, 0.1, 0.1])
    keep = box.face_normals[:, 2] < 0.5  # top removed: not watertight
    faces = box.faces[keep].copy()
    faces[::3] = faces[::3, ::-1]  # mixed orientation, as in broken exports
    trimesh.Trimesh(box.vertices, faces, process=False).export(tmp_path / "scan.ply")
    spec = {
        "name": "scan",
        "mesh": {"source": "file", "path": str(tmp_path / "scan.ply")},
        "functional_part": {"box": {"center": [0.05, 0.0, 0.0], "half_extents": [0.002, 0.03, 0.03]}},
        "function_direction": [-1, 0, 0],
        "functional_point": [0.05, 0.0, 0.0],
        "functional_finger": "index",
    }
    obj = load_object(spec)
    assert obj.mesh.is_winding_consistent
    d = signed_distance(obj.mesh, np.array([[0, 0, 0], [0, 0, -0.08], [0.08, 0, 0]]))
    assert d[0] < 0 < d[1] and d[2] > 0
