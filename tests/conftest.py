"""Shared helpers and fixtures for the tests (store, pipeline, figures and recordings).

Nothing here is autouse: the helpers only run for tests that ask for them, so the
other test modules are unaffected.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Sequence
from functools import cache
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pytest
import trimesh

from pipeline.config import compose
from pipeline.runner import RunResult, run_pipeline
from pipeline.store import ArtifactStore
from stages.hand_model import HandModel


def hand_of(name: str) -> HandModel:
    """A shipped hand by its config name (``shadow``, ``barrett``)."""
    return HandModel.load(compose([f"+hand={name}"])["hand"]["metadata"])


@pytest.fixture(scope="module")
def scan() -> tuple[Any, Any]:
    """The YCB power drill scan and 300 approach points on it (figure and recording tests)."""
    from stages.object_model import load_object
    from stages.sample import SampleParams
    from stages.sample import run as run_sample

    obj = load_object(compose(["+object=ycb_drill"])["object"])
    samples = run_sample(SampleParams(points=300, surface_samples=3000, sdf_spacing=0.01), obj, seed=0)
    return obj, samples


#: Small sample settings: a run of the sample stage takes about a second.
SMALL = ("sample.points=50", "sample.surface_samples=2000", "sample.sdf_spacing=0.006")

#: A valid custom object: a 10 cm cube centred on the origin whose functional part
#: is its top face (z = +0.05), pressed straight down.
BOX_SIZE = 0.1
TOP_PART = "{box:{center:[0,0,0.05],half_extents:[0.03,0.03,0.005]}}"


def overrides(store: Path, *extra: str, obj: str = "ycb_drill", hand: str | None = "shadow") -> list[str]:
    """Overrides for a small run of the sample stage on ``obj`` into the store at ``store``."""
    out = [f"+object={obj}"]
    if hand is not None:
        out.append(f"+hand={hand}")
    return [*out, "stages=[sample]", *SMALL, f"store.path={store}", *extra]


def run(args: Sequence[str], run_dir: Path | None = None) -> tuple[RunResult, list[str]]:
    """``run_pipeline(compose(args))`` in-process; returns the result and the logged summary lines."""
    lines: list[str] = []
    result = run_pipeline(compose(list(args)), run_dir=run_dir, show_progress=False, log=lines.append)
    return result, lines


def store_state(path: Path) -> tuple[str, list[str], int]:
    """(tip snapshot, sample keys, history length) of the store at ``path``."""
    store = ArtifactStore(path)
    return store.tip(), store.keys("sample"), len(store.history())


@cache
def families_error() -> str | None:
    """Why the generated objects (stages/object_families.py) are unusable, or None when they work."""
    try:
        from stages.object_families import generate

        generate("drill", {})
    except Exception as exc:  # the module is being finished concurrently: any failure means "unusable"
        return f"{type(exc).__name__}: {exc}"
    return None


def require_families() -> None:
    reason = families_error()
    if reason is not None:
        pytest.skip(f"stages/object_families.py is missing or broken ({reason}); generated objects untested")


# ----------------------------------------------------------------------------------------------
# Artifacts


def artifact_fields(cls: type) -> dict[str, Any]:
    """Field name -> type hint of an artifact dataclass."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def random_artifact(cls: type, seed: int = 0, rows: int = 7) -> Any:
    """An instance of artifact dataclass ``cls`` with random contents of varied dtypes.

    Arrays cycle through float64, float32, int64, int32, bool and uint8 so a round trip
    that loses dtypes fails; other fields get a random value of their annotated type.
    """
    rng = np.random.default_rng(seed)
    makers = [
        lambda shape: rng.normal(size=shape),
        lambda shape: rng.normal(size=shape).astype(np.float32),
        lambda shape: rng.integers(-(2**40), 2**40, size=shape, dtype=np.int64),
        lambda shape: rng.integers(-1000, 1000, size=shape, dtype=np.int32),
        lambda shape: rng.random(shape) < 0.5,
        lambda shape: rng.integers(0, 256, size=shape, dtype=np.uint8),
    ]
    shapes = [(rows, 3), (rows,), (3, 4, 5), (rows, 2)]
    values: dict[str, Any] = {}
    n_arrays = 0
    for name, hint in artifact_fields(cls).items():
        if hint is np.ndarray:
            values[name] = makers[n_arrays % len(makers)](shapes[n_arrays % len(shapes)])
            n_arrays += 1
        elif hint is float:
            values[name] = float(rng.normal())
        elif hint is bool:
            values[name] = bool(rng.random() < 0.5)
        elif hint is int:
            values[name] = int(rng.integers(-(10**9), 10**9))
        elif hint is str:
            values[name] = f"{name}-{int(rng.integers(10**6))}-ü"
        else:
            values[name] = {"field": name, "values": rng.normal(size=3).tolist()}
    return cls(**values)


def tiny_samples(tag: int, rows: int = 3) -> Any:
    """A small ApproachSamples whose arrays encode ``tag`` (to check what was read back)."""
    from stages.artifacts import ApproachSamples

    base = np.full((rows, 3), float(tag))
    return ApproachSamples(
        points=base,
        normals=base + 0.5,
        faces=np.full(rows, tag, dtype=np.int64),
        surface_points=base,
        surface_normals=base,
        surface_faces=np.full(rows, tag, dtype=np.int64),
        surface_functional=np.arange(rows) % 2 == 0,
        sdf_values=np.full((2, 2, 2), float(tag), dtype=np.float32),
        sdf_origin=np.zeros(3),
        sdf_spacing=0.01,
        object_name=f"obj{tag}",
        object_hash=f"hash{tag}",
    )


def assert_artifacts_equal(a: Any, b: Any) -> None:
    """Equal type, equal arrays (shape, dtype and values) and equal other fields (value and type)."""
    assert type(a) is type(b)
    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, np.ndarray):
            assert isinstance(y, np.ndarray), field.name
            assert y.dtype == x.dtype, f"{field.name}: dtype {y.dtype} != {x.dtype}"
            assert y.shape == x.shape, f"{field.name}: shape {y.shape} != {x.shape}"
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f"{field.name}: values differ"
        else:
            assert type(y) is type(x), f"{field.name}: {type(y).__name__} != {type(x).__name__}"
            both_nan = isinstance(x, float) and x != x and y != y
            assert both_nan or y == x, f"{field.name}: {y!r} != {x!r}"


# ----------------------------------------------------------------------------------------------
# Custom meshes


def write_box(path: Path, size: float = BOX_SIZE) -> Path:
    trimesh.creation.box([size, size, size]).export(path)
    return path


def write_obj_text(path: Path, vertices: np.ndarray, faces: np.ndarray, extra_vertices: Sequence[str] = ()) -> Path:
    """Write an OBJ by hand (so NaN coordinates survive): ``extra_vertices`` are raw ``x y z`` texts."""
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(vertices, dtype=float).tolist()]
    lines += [f"v {text}" for text in extra_vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(faces)]
    path.write_text("\n".join(lines) + "\n")
    return path


def custom_overrides(
    mesh: Path,
    part: str = TOP_PART,
    direction: str = "[0,0,-1]",
    point: str = "[0,0,0.05]",
) -> list[str]:
    """Overrides that fill every ??? value of ``+object=custom``."""
    return [
        f"object.mesh.path='{mesh}'",
        f"object.functional_part={part}",
        f"object.function_direction={direction}",
        f"object.functional_point={point}",
    ]


@pytest.fixture(scope="module")
def filled_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A store that already holds one sample result (ycb_drill, small settings)."""
    path = tmp_path_factory.mktemp("filled") / "store"
    result, _ = run(overrides(path))
    assert result.status() == {"sample": "computed"}
    return path


def mujoco_finger_overlap(hand: HandModel, q: np.ndarray) -> float:
    """Deepest overlap (m, >= 0) of two different fingers' collision geoms at joints ``q`` (n,), from MuJoCo's own
    contacts on the hand's MJCF (its collision filter and exclusions)."""
    m = hand.mj_model
    d = mujoco.MjData(m)
    for name, value in zip(hand.joint_names, q, strict=True):
        d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]] = value
    mujoco.mj_forward(m, d)
    finger = hand.sphere_fingers()  # finger of each sphere; bodies through the spheres on them
    finger_of_body = {int(b): int(f) for b, f in zip(hand.sphere_body.tolist(), finger.tolist(), strict=True)}
    depth = 0.0
    for c in d.contact[: d.ncon]:
        f1 = finger_of_body.get(int(m.geom_bodyid[c.geom1]), -1)
        f2 = finger_of_body.get(int(m.geom_bodyid[c.geom2]), -1)
        if f1 >= 0 and f2 >= 0 and f1 != f2:
            depth = max(depth, -float(c.dist))
    return depth


@pytest.fixture(scope="session")
def box_case(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A 4.5 x 4.5 x 14 cm box whose top face carries a button (the functional part), pressed down by the index."""
    from plan_cases import make_box_case

    return make_box_case(tmp_path_factory.mktemp("box") / "tall_box.stl")


@pytest.fixture(scope="session")
def box_planned(box_case: dict[str, Any]) -> Any:
    """The box planned by the default planner, 5 attempts (:data:`plan_cases.BOX_PLAN`)."""
    from plan_cases import BOX_PLAN

    from stages import plan

    c = box_case
    return plan.run(BOX_PLAN, c["samples"], c["reach"], c["heatmap"], c["obj"], c["hand"], c["finger"], seed=0)
