"""One grasp as a posed scene: a GLB for any 3D viewer and an MJCF scene that MuJoCo opens.

Both are in the object frame (metres): the object's mesh (functional part in red) and the
hand's collision geoms at the grasp's joint values with the palm body at ``T_object_palm``.
The MJCF attaches the hand's own model (its joints set by a ``grasp`` keyframe, the object
a static mesh body), so ``python -m mujoco.viewer --mjcf scene.xml`` shows the grasp and the
scene can be simulated from there.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import trimesh

from pipeline.posed_hand import PosedGeom, posed_hand_geoms
from stages.hand_model import HandModel
from stages.object_model import ObjectModel

OBJECT_RGBA = np.array([0.72, 0.74, 0.78, 1.0])
FUNCTIONAL_RGBA = np.array([0.85, 0.15, 0.12, 1.0])


def geom_mesh(geom: PosedGeom) -> trimesh.Trimesh:
    """A hand geom as a triangle mesh in the object frame."""
    s, t = geom.size, mujoco.mjtGeom
    if geom.type == t.mjGEOM_SPHERE:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=s[0])
    elif geom.type == t.mjGEOM_CAPSULE:
        mesh = trimesh.creation.capsule(height=2 * s[1], radius=s[0], count=[16, 16])
    elif geom.type == t.mjGEOM_CYLINDER:
        mesh = trimesh.creation.cylinder(radius=s[0], height=2 * s[1], sections=24)
    elif geom.type == t.mjGEOM_BOX:
        mesh = trimesh.creation.box(extents=2 * s)
    elif geom.type == t.mjGEOM_ELLIPSOID:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        mesh.apply_scale(s)
    elif geom.type == t.mjGEOM_MESH and geom.vertices is not None and geom.faces is not None:
        mesh = trimesh.Trimesh(geom.vertices, geom.faces, process=False)
    else:
        raise ValueError(f"geom {geom.name!r}: type {geom.type} has no mesh")
    mesh.apply_transform(geom.T)
    mesh.visual.face_colors = (255 * geom.rgba).astype(np.uint8)
    return mesh


def object_mesh(obj: ObjectModel) -> trimesh.Trimesh:
    """The object's mesh with the functional part's faces coloured."""
    mesh = obj.mesh.copy()
    colors = np.tile((255 * OBJECT_RGBA).astype(np.uint8), (len(mesh.faces), 1))
    colors[obj.functional_faces] = (255 * FUNCTIONAL_RGBA).astype(np.uint8)
    mesh.visual.face_colors = colors
    return mesh


def write_glb(path: Path, obj: ObjectModel, hand: HandModel, q: np.ndarray, T_object_palm: np.ndarray) -> Path:
    """Write the posed grasp as a binary glTF (object frame, metres); returns the path."""
    scene = trimesh.Scene()
    scene.add_geometry(object_mesh(obj), node_name=f"object_{obj.name}", geom_name=f"object_{obj.name}")
    for g in posed_hand_geoms(hand, q, T_object_palm):
        scene.add_geometry(geom_mesh(g), node_name=f"hand_{g.name}", geom_name=f"hand_{g.name}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(scene.export(file_type="glb"))
    return path


def _pose(T: np.ndarray) -> tuple[list[float], list[float]]:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T[:3, :3]).reshape(9))
    return T[:3, 3].tolist(), quat.tolist()


def mjcf_scene(
    obj: ObjectModel, hand: HandModel, q: np.ndarray, T_object_palm: np.ndarray, mesh_file: str, mesh_bytes: bytes
) -> str:
    """The MJCF text of the posed scene; the object mesh is ``mesh_file`` (STL bytes, relative to the XML)."""
    hand_spec = mujoco.MjSpec.from_file(str(hand.meta.model_path))
    spec = mujoco.MjSpec()
    spec.option.timestep, spec.option.impratio = hand_spec.option.timestep, hand_spec.option.impratio
    spec.assets = {mesh_file: mesh_bytes}
    spec.modelname = f"grasp_{obj.name}_{hand.name}"
    spec.compiler.degree = False
    spec.add_mesh(name="object", file=mesh_file)
    body = spec.worldbody.add_body(name="object")
    body.add_geom(name="object", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="object", rgba=OBJECT_RGBA.tolist(),
                  friction=[obj.friction, 0.005, 0.0001])
    # The hand model's root frame sits where its palm lands at T_object_palm.
    model, data = hand.mj_model, mujoco.MjData(hand.mj_model)
    mujoco.mj_kinematics(model, data)
    palm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, hand.meta.palm.body)
    T_model_palm = np.eye(4)
    T_model_palm[:3, :3] = data.xmat[palm].reshape(3, 3)
    T_model_palm[:3, 3] = data.xpos[palm]
    pos, quat = _pose(np.asarray(T_object_palm, dtype=np.float64) @ np.linalg.inv(T_model_palm))
    frame = spec.worldbody.add_frame(name="hand_mount", pos=pos, quat=quat)
    frame.attach_body(hand_spec.worldbody.first_body(), "hand_", "")
    compiled = spec.compile()
    qpos = np.array(compiled.qpos0)
    for j, name in enumerate(hand.joint_names):
        jid = mujoco.mj_name2id(compiled, mujoco.mjtObj.mjOBJ_JOINT, f"hand_{name}")
        qpos[compiled.jnt_qposadr[jid]] = float(q[j])
    spec.add_key(name="grasp", qpos=qpos.tolist())
    return spec.to_xml()


def write_mjcf(path: Path, obj: ObjectModel, hand: HandModel, q: np.ndarray, T_object_palm: np.ndarray) -> Path:
    """Write the posed grasp as an MJCF scene plus the object's mesh beside it; returns the XML path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh_file = f"{path.stem}_object.stl"
    mesh_bytes = obj.mesh.export(file_type="stl")
    (path.parent / mesh_file).write_bytes(mesh_bytes)
    path.write_text(mjcf_scene(obj, hand, q, T_object_palm, mesh_file, mesh_bytes))
    return path
