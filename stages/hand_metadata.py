"""Grasp metadata of a hand: the YAML file beside its MJCF/URDF model.

The metadata names what the kinematic model alone does not say: the palm frame
and approach axis, the finger chains to their fingertip pads, how actuated DOF
drive joints (couplings), eigengrasps, where virtual contacts sit, which
fingers may be functional, and the paper's energy weights. Its format is
documented in ``data/hands/README.md``. Lengths are metres, angles radians,
vectors are in the named body's frame.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from stages.errors import HandSpecError


@dataclass(frozen=True)
class PalmSpec:
    """Palm frame: the palm's contact point and outward normal in ``body``'s frame."""

    body: str
    point: np.ndarray  # (3,) metres
    approach: np.ndarray  # (3,) unit outward palm normal; the hand moves along it onto an object
    standoff: float  # metres


@dataclass(frozen=True)
class PadSpec:
    """A fingertip pad: contact point and outward normal on the tip body.

    The pad is a segment ``point + s * axis``, ``s`` in ``span`` (metres), along the
    palmar side of the tip link, with the same normal everywhere: a finger presses a
    trigger with any part of it, not one point. ``span = (0, 0)`` is a point pad.
    """

    body: str
    point: np.ndarray  # (3,) metres
    normal: np.ndarray  # (3,) unit
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))  # (3,) unit, perpendicular to normal
    span: tuple[float, float] = (0.0, 0.0)  # metres along axis, lo <= 0 <= hi


@dataclass(frozen=True)
class FingerSpec:
    """A finger chain: its joints from the palm outward and its pad."""

    name: str
    joints: tuple[str, ...]
    pad: PadSpec


@dataclass(frozen=True)
class ContactSpec:
    """Virtual contacts on one body: ``count`` points on its side facing ``normal``."""

    body: str
    normal: np.ndarray  # (3,) unit, body frame
    count: int
    geoms: tuple[str, ...] | None  # collision geoms to place them on (None: all of the body's)


@dataclass(frozen=True)
class SphereSpec:
    """An explicit collision sphere (for bodies whose geoms are meshes)."""

    body: str
    center: np.ndarray  # (3,) metres
    radius: float  # metres


@dataclass(frozen=True)
class HandMetadata:
    """Parsed and validated grasp metadata of one hand."""

    name: str
    path: Path
    model_path: Path
    palm: PalmSpec
    fingers: dict[str, FingerSpec]
    dofs: dict[str, dict[str, float]] | None  # None: one DOF per joint
    joint_offsets: dict[str, float]
    eigen_origin: dict[str, float] | None
    eigen_basis: dict[str, dict[str, float]] | None
    contacts: tuple[ContactSpec, ...]
    spheres: tuple[SphereSpec, ...]
    functional_fingers: tuple[str, ...]
    roles: dict[str, str]
    energy_weights: dict[str, float] = field(default_factory=dict)
    free_fingers: tuple[str, ...] = ()  # holding fingers the planner frees from the eigengrasps by default


def _fail(path: Path, key: str, message: str) -> HandSpecError:
    return HandSpecError(f"{path.name}: {key}: {message}")


def _vector(path: Path, key: str, value: Any, unit: bool = False) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _fail(path, key, f"{value!r} is not a 3-vector of numbers") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise _fail(path, key, f"{value!r} is not a finite 3-vector")
    if unit:
        n = float(np.linalg.norm(v))
        if n < 1e-9:
            raise _fail(path, key, f"{value!r} is a zero vector: expected a direction")
        v = v / n
    return v


def _number(path: Path, key: str, value: Any, minimum: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
        raise _fail(path, key, f"{value!r} is not a finite number")
    if minimum is not None and value < minimum:
        raise _fail(path, key, f"{value!r} is below the minimum {minimum}")
    return float(value)


def _mapping(path: Path, key: str, value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise _fail(path, key, f"expected a mapping, got {type(value).__name__}")
    return value


def _weights(path: Path, key: str, value: Any) -> dict[str, float]:
    return {str(k): _number(path, f"{key}.{k}", v) for k, v in _mapping(path, key, value).items()}


def _pad(path: Path, key: str, raw: Mapping[str, Any]) -> PadSpec:
    normal = _vector(path, f"{key}.normal", raw.get("normal"), True)
    span_raw = raw.get("span", [0.0, 0.0])
    if not isinstance(span_raw, list | tuple) or len(span_raw) != 2:
        raise _fail(path, f"{key}.span", f"{span_raw!r}: expected [lo, hi] in metres with lo <= 0 <= hi")
    lo, hi = (_number(path, f"{key}.span", v) for v in span_raw)
    if not lo <= 0.0 <= hi:
        raise _fail(path, f"{key}.span", f"{list(span_raw)!r}: expected [lo, hi] in metres with lo <= 0 <= hi")
    axis = _vector(path, f"{key}.axis", raw.get("axis", [0.0, 0.0, 1.0]), True)
    if hi > lo and abs(float(axis @ normal)) > 1e-6:
        raise _fail(path, f"{key}.axis", f"{raw.get('axis')!r} is not perpendicular to the pad normal")
    return PadSpec(
        body=str(raw.get("body", "")),
        point=_vector(path, f"{key}.point", raw.get("point")),
        normal=normal,
        axis=axis,
        span=(lo, hi),
    )


def load_hand_metadata(path: str | Path) -> HandMetadata:
    """Read and validate a hand's grasp metadata YAML.

    Args:
        path: the metadata file; its ``model`` entry is relative to it.

    Raises:
        HandSpecError: the file is missing, malformed, or a value is out of range.
    """
    path = Path(path)
    if not path.is_file():
        raise HandSpecError(f"hand metadata file {str(path)!r} does not exist")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise HandSpecError(f"{path.name}: not valid YAML ({str(exc).splitlines()[0]})") from None
    raw = _mapping(path, "<top level>", raw)
    for key in ("name", "model", "palm", "fingers"):
        if key not in raw:
            raise _fail(path, key, "missing required entry")
    model_path = (path.parent / str(raw["model"])).resolve()
    if not model_path.is_file() or model_path.suffix.lower() not in (".xml", ".urdf", ".mjcf"):
        raise _fail(path, "model", f"{str(model_path)!r} is not an MJCF (.xml) or URDF file")

    palm_raw = _mapping(path, "palm", raw["palm"])
    palm = PalmSpec(
        body=str(palm_raw.get("body", "")),
        point=_vector(path, "palm.point", palm_raw.get("point")),
        approach=_vector(path, "palm.approach", palm_raw.get("approach"), unit=True),
        standoff=_number(path, "palm.standoff", palm_raw.get("standoff", 0.0), minimum=0.0),
    )

    fingers: dict[str, FingerSpec] = {}
    for fname, fraw in _mapping(path, "fingers", raw["fingers"]).items():
        fraw = _mapping(path, f"fingers.{fname}", fraw)
        joints = fraw.get("joints")
        if not isinstance(joints, list) or not joints:
            raise _fail(path, f"fingers.{fname}.joints", "expected a non-empty list of joint names")
        pad_raw = _mapping(path, f"fingers.{fname}.pad", fraw.get("pad"))
        fingers[str(fname)] = FingerSpec(
            name=str(fname), joints=tuple(str(j) for j in joints), pad=_pad(path, f"fingers.{fname}.pad", pad_raw)
        )
    if not fingers:
        raise _fail(path, "fingers", "expected at least one finger")

    dofs = None
    if raw.get("dofs") is not None:
        dofs = {
            str(d): _weights(path, f"dofs.{d}", w)
            for d, w in _mapping(path, "dofs", raw["dofs"]).items()
        }
    joint_offsets = _weights(path, "joint_offsets", raw.get("joint_offsets") or {})

    eigen_origin = eigen_basis = None
    if raw.get("eigengrasps") is not None:
        eg = _mapping(path, "eigengrasps", raw["eigengrasps"])
        eigen_origin = _weights(path, "eigengrasps.origin", eg.get("origin") or {})
        eigen_basis = {
            str(k): _weights(path, f"eigengrasps.basis.{k}", v)
            for k, v in _mapping(path, "eigengrasps.basis", eg.get("basis")).items()
        }
        if not eigen_basis:
            raise _fail(path, "eigengrasps.basis", "expected at least one eigengrasp")

    contacts = []
    for body, craw in _mapping(path, "contacts", raw.get("contacts") or {}).items():
        craw = _mapping(path, f"contacts.{body}", craw)
        count = craw.get("count", 1)
        if isinstance(count, bool) or not isinstance(count, int) or count < 1:
            raise _fail(path, f"contacts.{body}.count", f"{count!r} is not a positive integer")
        geoms = craw.get("geoms")
        contacts.append(
            ContactSpec(
                body=str(body),
                normal=_vector(path, f"contacts.{body}.normal", craw.get("normal"), unit=True),
                count=count,
                geoms=None if geoms is None else tuple(str(g) for g in geoms),
            )
        )

    spheres = []
    for i, sraw in enumerate(raw.get("collision_spheres") or []):
        sraw = _mapping(path, f"collision_spheres[{i}]", sraw)
        spheres.append(
            SphereSpec(
                body=str(sraw.get("body", "")),
                center=_vector(path, f"collision_spheres[{i}].center", sraw.get("center")),
                radius=_number(path, f"collision_spheres[{i}].radius", sraw.get("radius"), 1e-4),
            )
        )

    func = _mapping(path, "functional", raw.get("functional") or {})
    functional_fingers = tuple(str(f) for f in func.get("fingers", list(fingers)))
    for f in functional_fingers:
        if f not in fingers:
            raise _fail(path, "functional.fingers", f"{f!r} is not a finger: expected one of {list(fingers)}")
    roles = {str(k): str(v) for k, v in _mapping(path, "functional.roles", func.get("roles") or {}).items()}
    for role, f in roles.items():
        if f not in fingers:
            raise _fail(path, f"functional.roles.{role}", f"{f!r} is not a finger: expected one of {list(fingers)}")

    weights = _weights(path, "energy_weights", raw.get("energy_weights") or {})
    free_raw = raw.get("free_fingers")
    free_raw = [] if free_raw is None else free_raw  # absent or null: none (a falsy non-list still fails)
    if not isinstance(free_raw, list | tuple):
        raise _fail(path, "free_fingers", f"{free_raw!r}: expected a list of finger names or roles")
    for f in free_raw:
        if str(f) not in fingers and str(f) not in roles:
            choices = sorted({*fingers, *roles})
            raise _fail(path, "free_fingers", f"{f!r} is not a finger or role: expected some of {choices}")
    return HandMetadata(
        name=str(raw["name"]),
        path=path.resolve(),
        model_path=model_path,
        palm=palm,
        fingers=fingers,
        dofs=dofs,
        joint_offsets=joint_offsets,
        eigen_origin=eigen_origin,
        eigen_basis=eigen_basis,
        contacts=tuple(contacts),
        spheres=tuple(spheres),
        functional_fingers=functional_fingers,
        roles=roles,
        energy_weights=weights,
        free_fingers=tuple(str(f) for f in free_raw),
    )
