"""Benchmark of a hand given by mesh collision geoms against the same hand given by primitives.

Most published hands (URDF) collide through meshes. This writes a copy of a shipped hand whose
collision primitives are mesh geoms of the same shapes (capsules and spheres as hulls of
icospheres, cylinders as 48-gon prisms, boxes as their 8 corners; MuJoCo collides a mesh as its
convex hull), so that the mesh path of :mod:`stages.hand_primitives` derives its collision
spheres and virtual contacts. Then, in the same run and into one fresh store, it runs the
pipeline to the plan stage for both hands on each object (``plan.attempts`` attempts, no extra
ones) and prints, per object and hand: the collision spheres, the reachable approach points,
the functional grasps among the attempts' results and the plan stage's seconds per attempt.

    python benchmarks/bench_mesh_hand.py [--hand barrett] [--objects spray drill spray_small] [--attempts 5]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import mujoco
import numpy as np
import trimesh

from pipeline.cli_args import positive
from pipeline.config import PROJECT_ROOT, compose
from pipeline.runner import run_pipeline
from stages.hand_model import HandModel
from stages.kinematics import quat_to_matrix_np

HANDS = {"barrett": PROJECT_ROOT / "data/hands/barrett", "shadow": PROJECT_ROOT / "data/hands/shadow_lite"}


def hull_vertices(gtype: int, size: np.ndarray) -> np.ndarray | None:
    """Vertices (n, 3), geom frame, whose hull is the primitive (None: not a primitive)."""
    ball = trimesh.creation.icosphere(subdivisions=2).vertices
    if gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return np.concatenate([np.array([0.0, 0.0, z]) + size[0] * ball for z in (-size[1], size[1])])
    if gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        return size[0] * ball
    if gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:
        a = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
        ring = np.c_[size[0] * np.cos(a), size[0] * np.sin(a)]
        return np.concatenate([np.c_[ring, np.full(48, z)] for z in (-size[1], size[1])])
    if gtype == mujoco.mjtGeom.mjGEOM_BOX:
        return np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * size[:3]
    return None


def write_mesh_hand(folder: Path, out: Path) -> Path:
    """Copy the hand in ``folder`` into ``out`` with every collision primitive a mesh geom; its grasp.yaml."""
    meta = (folder / "grasp.yaml").read_text()
    model_file = next(line.split(":", 1)[1].strip() for line in meta.splitlines() if line.startswith("model:"))
    model = mujoco.MjModel.from_xml_path(str(folder / model_file))
    spec = mujoco.MjSpec.from_file(str(folder / model_file))
    for g, geom in enumerate(spec.geoms):  # the compiled model keeps the spec's geom order
        if model.geom_bodyid[g] == 0 or not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        v = hull_vertices(int(model.geom_type[g]), model.geom_size[g])
        if v is None:
            continue
        mesh = spec.add_mesh()
        mesh.name = f"hull{g}"
        # Body-frame vertices and an identity geom pose: MuJoCo moves the mesh to its own frame.
        mesh.uservert = (v @ quat_to_matrix_np(model.geom_quat[g]).T + model.geom_pos[g]).ravel().tolist()
        geom.type, geom.meshname = mujoco.mjtGeom.mjGEOM_MESH, mesh.name
        geom.fromto, geom.pos, geom.quat = [np.nan] * 6, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]
    out.mkdir(parents=True, exist_ok=True)
    (out / model_file).write_text(spec.to_xml())
    (out / "grasp.yaml").write_text(meta)
    return out / "grasp.yaml"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--hand", choices=sorted(HANDS), default="barrett")
    parser.add_argument("--objects", nargs="+", default=["spray", "drill", "spray_small"])
    parser.add_argument("--attempts", type=positive(int), default=5)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        meshed = write_mesh_hand(HANDS[args.hand], Path(tmp) / "hand")
        variants = {"primitives": [], "meshes": [f"hand.name={args.hand}_meshes", f"hand.metadata={meshed}"]}
        print(f"{args.hand}: {args.attempts} attempts per object, one fresh store for both hands")
        print(f"{'object':<12} {'geoms':<11} {'spheres':>7} {'reachable':>10} {'functional':>10} {'s/attempt':>9}")
        for obj in args.objects:
            for label, extra in variants.items():
                cfg = compose([f"+object={obj}", f"+hand={args.hand}", "stages=[plan]",
                               f"plan.attempts={args.attempts}", "plan.extra_attempts=0", "outputs.figures=false",
                               "outputs.recording=false", f"store.path={Path(tmp) / 'store'}", *extra])
                hand = HandModel.load(cfg["hand"]["metadata"])
                result = run_pipeline(cfg, run_dir=None, show_progress=False, log=lambda line: None)
                reach, grasps = result.artifacts["reach"], result.artifacts["plan"]
                reachable = f"{int(reach.reachable.sum())}/{len(reach.reachable)}"
                functional = f"{int(grasps.attempt_success.sum())}/{grasps.attempts}"
                print(f"{obj:<12} {label:<11} {len(hand.sphere_radius):>7} {reachable:>10} {functional:>10} "
                      f"{grasps.seconds_per_attempt:>9.2f}")


if __name__ == "__main__":
    main()
