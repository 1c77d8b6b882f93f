"""What a user looks at of one simulated grasp: its rollout as a rerun recording and as an animated GIF.

:func:`capture_rollout` re-runs the simulate stage's protocol (:func:`stages.sim_protocol.simulate_grasp`,
prepared as :func:`stages.simulate.run` prepares it) for one grasp with an observer, and keeps every
``every``-th physics step as a :class:`RolloutFrames`. :func:`write_rollout_recording` turns the frames into
a rerun recording (.rrd) on the ``sim_time`` timeline; :func:`render_rollout_gif` into an offscreen MuJoCo
animation (EGL; Mesa llvmpipe on CPU machines).

Frames: the simulation's world frame is the object frame at the start of the rollout (gravity along -z),
metres. Quaternions are MuJoCo's (w, x, y, z) unless said otherwise (rerun takes x, y, z, w).

Time: a frame's ``time`` is the simulated time elapsed since the rollout's first step (step count times the
timestep, seconds), increasing over the whole rollout. The protocol restarts each of the six disturbances and
the collapse ramp from one saved state, so MuJoCo's own clock (``state_time``) jumps back at each of them;
``time`` lays them one after another.

Recording entities (world frame):

* ``world/object``: the object's pose (Transform3D) per frame; under it ``world/object/mesh`` (the object's
  mesh, object frame, static), ``world/object/functional_point`` and ``world/object/function_direction``.
* ``world/hand/<body>``: each hand body's pose per frame (from ``mj_kinematics`` on the frame's qpos), with
  its collision geoms in the body frame under ``world/hand/<body>/{capsules,boxes,ellipsoids,cylinders,meshes}``
  (logged once, at the first frame's time); the palm body's entity also shows its axes.
* ``phase``: a text line at the start of each protocol phase (approach, close, settle, lift, press, release,
  disturb+x ... disturb-z, collapse).
* ``in_hand/deviation_mm`` and ``in_hand/angle_deg``: the object's in-hand deviation (scalar series) from its
  in-hand pose when gravity came on (the lift's reference), from then on.
* ``summary``: the grasp's outcome (static text).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from PIL import Image, ImageDraw

from pipeline.figures import ensure_egl, load_font
from pipeline.posed_hand import PosedGeom
from pipeline.recording import log_function_marks, log_geoms, rgba8
from stages.artifacts import SimResults
from stages.hand_model import HandModel
from stages.object_model import ObjectModel
from stages.reach import resolve_functional_finger
from stages.sim_protocol import DIRECTION_NAMES, GraspOutcome, GraspPlan, Rollout, simulate_grasp
from stages.sim_scene import SimScene
from stages.simulate import (
    GraspInput,
    SimulateParams,
    _grasp_arrays,
    check_actuation,
    functional_region,
    prepare_grasp,
    scene_spec,
)

TIMELINE = "sim_time"
#: Object mesh colour in the recording (the simulation scene's object colour).
OBJECT_RGBA = (0.85, 0.55, 0.2, 1.0)
#: GIF camera: azimuth and elevation, degrees (MuJoCo's free camera), and the factor on the framed extent.
CAMERA_AZIMUTH = 135.0
CAMERA_ELEVATION = -20.0
CAMERA_MARGIN = 1.1
CAMERA_ITERATIONS = 8
#: Geom types drawn in the recording (as :func:`pipeline.posed_hand.posed_hand_geoms`).
_DRAWN = {
    int(mujoco.mjtGeom.mjGEOM_SPHERE),
    int(mujoco.mjtGeom.mjGEOM_CAPSULE),
    int(mujoco.mjtGeom.mjGEOM_BOX),
    int(mujoco.mjtGeom.mjGEOM_CYLINDER),
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID),
    int(mujoco.mjtGeom.mjGEOM_MESH),
}


class GraspRow(Protocol):
    """One grasp: a :class:`stages.simulate.GraspInput` or anything with its two fields."""

    @property
    def T_object_palm(self) -> np.ndarray: ...  # (4, 4) palm body pose, object frame, metres

    @property
    def joints(self) -> np.ndarray: ...  # (n_joints,) HandModel.joint_names order, radians


@dataclass(frozen=True)
class PhaseSpan:
    """One contiguous run of physics steps of a protocol phase.

    Attributes:
        name: the phase ("approach", "close", "settle", "lift", "press", "release", "disturb+x", ... "collapse").
        start, end: elapsed simulated time (s, the frames' ``time`` axis) at the start of its first step and the
            end of its last step.
        first_step, stop_step: its physics steps, ``first_step`` to ``stop_step`` - 1 (0-based over the rollout).
        first_frame, stop_frame: the kept frames of this phase, ``first_frame`` to ``stop_frame`` - 1 (empty
            when the phase is shorter than the frame interval).
    """

    name: str
    start: float
    end: float
    first_step: int
    stop_step: int
    first_frame: int
    stop_frame: int


@dataclass(frozen=True)
class RolloutFrames:
    """Every ``every``-th physics step of one grasp's rollout (F frames; see the module docstring for frames).

    Attributes:
        scene: the compiled simulation scene (``scene.model`` the MjModel, ``scene.spec`` what rebuilds it, and the
            qpos addresses); its gravity and contact flags are as the rollout left them.
        plan: the grasp as prepared for the protocol. outcome: the protocol's outcome (as the stage records it).
        finger: the functional finger. object_name, object_hash, hand_name: what was simulated.
        every: frame interval, physics steps. dt: timestep, s. n_steps: physics steps of the whole rollout.
        step: (F,) 0-based index of each frame's physics step (the state after it).
        time: (F,) elapsed simulated time at the end of that step, s: (step + 1) dt.
        state_time: (F,) MuJoCo's clock (``MjData.time``), s; it restarts with each disturbance.
        phase: (F,) phase name of each frame.
        qpos: (F, nq) full generalised positions (hand root free joint, hand joints, object free joint).
        object_pos, object_quat: (F, 3) m and (F, 4) w-first: the object body's frame (the mesh's object frame)
            in the world.
        palm_pos, palm_quat: (F, 3) m and (F, 4) w-first: the palm body's frame in the world.
        deviation, angle: (F,) m and rad, the object's in-hand deviation (centre of mass and orientation in the
            palm frame, :meth:`stages.sim_protocol.Rollout.deviation`) from its in-hand pose when gravity came on
            (the lift's reference); NaN before.
        spans: the phases in order, with their boundaries.
    """

    scene: SimScene
    plan: GraspPlan
    outcome: GraspOutcome
    finger: str
    object_name: str
    object_hash: str
    hand_name: str
    every: int
    dt: float
    n_steps: int
    step: np.ndarray
    time: np.ndarray
    state_time: np.ndarray
    phase: tuple[str, ...]
    qpos: np.ndarray
    object_pos: np.ndarray
    object_quat: np.ndarray
    palm_pos: np.ndarray
    palm_quat: np.ndarray
    deviation: np.ndarray
    angle: np.ndarray
    spans: tuple[PhaseSpan, ...]

    @property
    def model(self) -> mujoco.MjModel:
        """The compiled scene model."""
        return self.scene.model

    def __len__(self) -> int:
        return len(self.time)

    def span(self, name: str) -> PhaseSpan:
        """The first span of phase ``name``.

        Raises:
            KeyError: the rollout has no such phase (e.g. it stopped at a failed lift).
        """
        for s in self.spans:
            if s.name == name:
                return s
        raise KeyError(f"the rollout has no phase {name!r}: it has {[s.name for s in self.spans]}")


# ----------------------------------------------------------------------------------------------
# Capture


def capture_rollout(
    params: SimulateParams,
    grasp: GraspRow,
    obj: ObjectModel,
    hand: HandModel,
    finger: str | None = None,
    cache_dir: Path | None = None,
    every: int = 10,
) -> RolloutFrames:
    """Re-simulate one grasp as the simulate stage does and keep every ``every``-th physics step.

    The scene, the grasp's preparation and the protocol are the stage's own (:func:`stages.simulate.run` with
    ``workers`` = 1), so the outcome equals the stage's for the same grasp. A grasp rejected for deep initial
    penetration is not simulated: its frames are empty (``outcome.rejected``).

    Args:
        params: the simulate stage's parameters.
        grasp: ``T_object_palm`` (4, 4), palm body pose in the object frame (m), and ``joints`` (n_joints,) in
            ``hand.joint_names`` order (rad): a :class:`stages.simulate.GraspInput` or a row of the planner's grasps.
        obj: the object. hand: the hand.
        finger: functional finger (role or name); default the object's role. Pass the grasps artifact's ``finger``
            for a planned grasp.
        cache_dir: where convex decompositions are cached (the stage's cache; None: computed anew).
        every: keep the state after steps every - 1, 2 every - 1, ... (frames every ``every`` x timestep s).

    Raises:
        ValueError: ``every`` < 1.
        StageInputError: bad grasp shapes, an unknown finger or a mesh that cannot be decomposed.
        HandSpecError: the hand MJCF lacks force-limited position actuators for its DOF.
    """
    if int(every) != every or every < 1:
        raise ValueError(f"every = {every!r}: expected a whole number of physics steps >= 1")
    every = int(every)
    finger = resolve_functional_finger(hand, obj, finger)
    T, Q = _grasp_arrays([GraspInput(np.asarray(grasp.T_object_palm), np.asarray(grasp.joints))], obj, hand, finger)
    spec = scene_spec(params, obj, hand, cache_dir)
    scene = spec.build()
    check_actuation(scene, hand)
    t = np.asarray(obj.function_direction, dtype=np.float64)
    plan = prepare_grasp(hand, Rollout(scene), finger, T[0], Q[0], t, params)
    region = functional_region(obj, params.region_tolerance, params.seed)

    recorder = _Recorder(scene, every)
    rollout = Rollout(scene, recorder.observe)
    recorder.rollout = rollout
    outcome = simulate_grasp(rollout, plan, region, params.protocol())
    return recorder.frames(plan, outcome, finger, obj, hand)


class _Recorder:
    """The observer of a rollout: keeps every ``every``-th step and the phase boundaries."""

    def __init__(self, scene: SimScene, every: int) -> None:
        self.scene = scene
        self.every = every
        self.rollout: Rollout | None = None
        self.dt = float(scene.model.opt.timestep)
        self.k = 0  # physics steps so far
        self.span_names: list[str] = []
        self.span_bounds: list[list[int]] = []  # first_step, stop_step, first_frame, stop_frame
        self.rows: dict[str, list[object]] = {
            key: [] for key in ("step", "state_time", "phase", "qpos", "deviation", "angle")
        }
        self._previous: tuple[np.ndarray, np.ndarray] | None = None
        self._ref: tuple[np.ndarray, np.ndarray] | None = None

    def observe(self, phase: str, data: mujoco.MjData) -> None:
        """The rollout's observer: called after every physics step with the step's phase."""
        rollout = self.rollout
        assert rollout is not None and data is rollout.data
        k, n_frames = self.k, len(self.rows["step"])
        if not self.span_names or self.span_names[-1] != phase:
            self.span_names.append(phase)
            self.span_bounds.append([k, k + 1, n_frames, n_frames])
        self.span_bounds[-1][1] = k + 1
        if self._ref is None:
            # The protocol takes the lift's reference (Rollout.in_hand) just before it turns gravity on:
            # the state after the last step without gravity.
            if rollout.model.opt.gravity[2] != 0.0 and self._previous is not None:
                self._ref = self._previous
            else:
                self._previous = rollout.in_hand()
        if (k + 1) % self.every == 0:
            dev, ang = rollout.deviation(self._ref) if self._ref is not None else (math.nan, math.nan)
            for key, value in (
                ("step", k),
                ("state_time", float(data.time)),
                ("phase", phase),
                ("qpos", data.qpos.copy()),
                ("deviation", dev),
                ("angle", ang),
            ):
                self.rows[key].append(value)
            self.span_bounds[-1][3] = n_frames + 1
        self.k = k + 1

    def frames(
        self, plan: GraspPlan, outcome: GraspOutcome, finger: str, obj: ObjectModel, hand: HandModel
    ) -> RolloutFrames:
        """The kept steps as frames (palm poses from the hand root's free joint and the palm's offset in it)."""
        s, dt = self.scene, self.dt
        qpos = np.array(self.rows["qpos"], dtype=np.float64).reshape(-1, s.model.nq)
        obj_q = qpos[:, s.object_qpos]
        root = qpos[:, s.root_qpos]
        palm_pos, palm_quat = np.zeros((len(qpos), 3)), np.zeros((len(qpos), 4))
        q_root_palm = np.zeros(4)
        mujoco.mju_mat2Quat(q_root_palm, np.ascontiguousarray(s.T_root_palm[:3, :3]).ravel())
        for i, r in enumerate(root):
            mujoco.mju_rotVecQuat(palm_pos[i], s.T_root_palm[:3, 3], r[3:])
            palm_pos[i] += r[:3]
            mujoco.mju_mulQuat(palm_quat[i], r[3:], q_root_palm)
        step = np.array(self.rows["step"], dtype=np.int64)
        spans = tuple(
            PhaseSpan(name, a * dt, b * dt, a, b, f0, f1)
            for name, (a, b, f0, f1) in zip(self.span_names, self.span_bounds, strict=True)
        )
        return RolloutFrames(
            scene=s,
            plan=plan,
            outcome=outcome,
            finger=finger,
            object_name=obj.name,
            object_hash=obj.content_hash(),
            hand_name=hand.name,
            every=self.every,
            dt=dt,
            n_steps=self.k,
            step=step,
            time=(step + 1) * dt,
            state_time=np.array(self.rows["state_time"], dtype=np.float64),
            phase=tuple(str(p) for p in self.rows["phase"]),
            qpos=qpos,
            object_pos=obj_q[:, :3].copy(),
            object_quat=obj_q[:, 3:].copy(),
            palm_pos=palm_pos,
            palm_quat=palm_quat,
            deviation=np.array(self.rows["deviation"], dtype=np.float64),
            angle=np.array(self.rows["angle"], dtype=np.float64),
            spans=spans,
        )


def grasp_to_show(results: SimResults, preferred: int | None = None) -> int | None:
    """Index of the grasp whose rollout is worth showing: one that passed, else one simulated.

    Within each of the two groups ``preferred`` (the grasp a run's figure shows,
    :meth:`~stages.artifacts.Grasps.best_index`) comes first, then the lowest index. So a run
    whose shown grasp fails while another passes shows the one that passes, and a run where
    none passes shows its own figure's grasp failing. Returns None when every grasp was rejected
    before simulation (nothing to show).
    """
    for candidates in (np.asarray(results.passed, dtype=bool), ~np.asarray(results.rejected, dtype=bool)):
        if preferred is not None and 0 <= preferred < len(candidates) and candidates[preferred]:
            return int(preferred)
        hits = np.flatnonzero(candidates)
        if len(hits):
            return int(hits[0])
    return None


def outcome_text(outcome: GraspOutcome) -> str:
    """One line on a grasp's outcome (deviations mm, angles deg, forces N)."""
    if outcome.rejected:
        return f"rejected: initial penetration {1000 * outcome.initial_penetration:.1f} mm (not simulated)"
    parts = [
        "PASSED" if outcome.passed else "FAILED",
        f"lift {'ok' if outcome.lift_ok else 'failed'} (deviation {1000 * outcome.lift_deviation:.1f} mm, "
        f"{np.degrees(outcome.lift_angle):.1f} deg)",
    ]
    if outcome.lift_ok:
        parts.append(f"press {'ok' if outcome.press_ok else 'failed'} ({outcome.press_force:.2f} N)")
        worst = int(np.nanargmax(outcome.disturb_deviation))
        largest = 1000 * float(outcome.disturb_deviation[worst])
        held = "held" if outcome.disturb_ok else "slipped"
        parts.append(f"disturbance {held} (largest {largest:.1f} mm along {DIRECTION_NAMES[worst]})")
        to_max = " (held to the maximum)" if outcome.collapse_held else ""
        parts.append(f"collapse {outcome.collapse_force:.1f} N along {DIRECTION_NAMES[outcome.weakest]}{to_max}")
    return "; ".join(parts)


# ----------------------------------------------------------------------------------------------
# Poses from qpos


def _check_frames(frames: RolloutFrames) -> None:
    if len(frames) == 0:
        why = (
            outcome_text(frames.outcome)
            if frames.outcome.rejected
            else f"{frames.n_steps} steps, a frame every {frames.every}"
        )
        raise ValueError(f"the rollout has no frames to show: {why}")


def body_poses(frames: RolloutFrames, bodies: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """World poses of ``bodies`` at every frame, from ``mj_kinematics`` on the frame's qpos.

    Returns:
        Positions (F, B, 3), metres, and quaternions (F, B, 4), w first.
    """
    model = frames.model
    data = mujoco.MjData(model)
    pos = np.zeros((len(frames), len(bodies), 3))
    quat = np.zeros((len(frames), len(bodies), 4))
    for i, q in enumerate(frames.qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pos[i] = data.xpos[bodies]
        quat[i] = data.xquat[bodies]
    return pos, quat


def log_tool(rec: rr.RecordingStream, obj: ObjectModel) -> float:
    """Log the tool's mesh (object frame, static) under ``world/object/mesh`` with its functional point and
    direction t; returns the mesh's bounding-box diagonal (m), the scale of the other marks."""
    mesh = obj.mesh
    diag = float(np.linalg.norm(mesh.extents))
    rec.log(
        "world/object/mesh",
        rr.Mesh3D(
            vertex_positions=np.asarray(mesh.vertices, dtype=np.float32),
            triangle_indices=np.asarray(mesh.faces, dtype=np.uint32),
            vertex_normals=np.asarray(mesh.vertex_normals, dtype=np.float32),
            albedo_factor=rgba8(np.array(OBJECT_RGBA[:3]))[0],
        ),
        static=True,
    )
    log_function_marks(rec, obj, "world/object", diag)
    return diag


def hand_body_geoms(model: mujoco.MjModel, geoms: Iterable[int] | None = None) -> dict[int, list[PosedGeom]]:
    """Collision geoms of drawn types, by body id, posed in their body's frame.

    Args:
        model: a MuJoCo model. geoms: the geom ids to consider (default: every geom of ``model``).
    """
    out: dict[int, list[PosedGeom]] = {}
    for g in sorted(range(model.ngeom) if geoms is None else geoms):
        gtype = int(model.geom_type[g])
        if gtype not in _DRAWN or not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        T = np.eye(4)
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, model.geom_quat[g])
        T[:3, :3] = R.reshape(3, 3)
        T[:3, 3] = model.geom_pos[g]
        vertices = faces = None
        if gtype == int(mujoco.mjtGeom.mjGEOM_MESH):
            m = int(model.geom_dataid[g])
            va, vn = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
            fa, fn = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
            vertices = np.array(model.mesh_vert[va : va + vn], dtype=np.float64)
            faces = np.array(model.mesh_face[fa : fa + fn], dtype=np.int64)
        body = int(model.geom_bodyid[g])
        out.setdefault(body, []).append(
            PosedGeom(
                name=mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}",
                type=gtype,
                size=np.array(model.geom_size[g], dtype=np.float64),
                T=T,
                rgba=np.array(model.geom_rgba[g], dtype=np.float64),
                vertices=vertices,
                faces=faces,
                body=body,
            )
        )
    return out


def _xyzw(quat_wxyz: np.ndarray) -> np.ndarray:
    """(..., 4) x, y, z, w of (..., 4) w-first quaternions."""
    return np.concatenate([quat_wxyz[..., 1:], quat_wxyz[..., :1]], axis=-1)


def _check_subject(frames: RolloutFrames, obj: ObjectModel, hand: HandModel) -> None:
    if frames.object_hash != obj.content_hash():
        raise ValueError(
            f"the frames are of object {frames.object_name!r} (hash {frames.object_hash[:12]}), not of object "
            f"{obj.name!r} (hash {obj.content_hash()[:12]})"
        )
    if frames.hand_name != hand.name or Path(frames.scene.spec.hand_model_path) != Path(hand.meta.model_path):
        raise ValueError(f"the frames are of hand {frames.hand_name!r}, not of hand {hand.name!r}")


# ----------------------------------------------------------------------------------------------
# Recording


def write_rollout_recording(
    path: str | Path,
    frames: RolloutFrames,
    obj: ObjectModel,
    hand: HandModel,
    *,
    application_id: str = "funcgrasp",
) -> Path:
    """Write a rerun recording (.rrd) of a captured rollout on the ``sim_time`` timeline (module docstring).

    Each frame is one time point of ``sim_time`` at the frame's ``time`` (s). The file is written with its own
    :class:`rerun.RecordingStream`, without a viewer; open it with ``rerun <file>.rrd``.

    Args:
        path: the .rrd file to write (its folder is created; nothing else is written).
        frames: from :func:`capture_rollout`.
        obj: the object simulated (its mesh is drawn). hand: the hand simulated.
        application_id: rerun application id.

    Returns:
        The written path.

    Raises:
        ValueError: the frames are empty (a rejected grasp) or of another object or hand.
    """
    _check_frames(frames)
    _check_subject(frames, obj, hand)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(application_id=application_id)
    blueprint = rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="rollout"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/in_hand", name="in-hand deviation"),
                rrb.TextLogView(contents=["+ /phase", "+ /summary"], name="phase"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=TIMELINE),
    )
    rec.save(path, default_blueprint=blueprint)
    try:
        _log_rollout(rec, frames, obj, hand)
        rec.flush()
    finally:
        rec.disconnect()
    return path


def _log_rollout(rec: rr.RecordingStream, frames: RolloutFrames, obj: ObjectModel, hand: HandModel) -> None:
    scene, model = frames.scene, frames.model
    times = rr.TimeColumn(TIMELINE, duration=frames.time)
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("summary", rr.TextLog(f"{obj.name} / {hand.name} / finger {frames.finger}: "
                                  f"{outcome_text(frames.outcome)}", level="INFO"), static=True)

    # The object: its mesh (object frame) under its pose.
    diag = log_tool(rec, obj)
    rec.send_columns(
        "world/object",
        indexes=[times],
        columns=rr.Transform3D.columns(translation=frames.object_pos, quaternion=_xyzw(frames.object_quat)),
    )

    # The hand: each body's pose per frame, its geoms in the body frame once.
    geoms = hand_body_geoms(scene.model, scene.hand_geoms)
    bodies = sorted(geoms)
    if scene.palm_body not in geoms:
        bodies = sorted([*bodies, scene.palm_body])
    pos, quat = body_poses(frames, bodies)
    rec.set_time(TIMELINE, duration=float(frames.time[0]))
    for j, b in enumerate(bodies):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}"
        entity = f"world/hand/{rr.escape_entity_path_part(name)}"
        if b == scene.palm_body:
            rec.log(entity, rr.TransformAxes3D(axis_length=0.3 * diag), static=True)
        if b in geoms:
            log_geoms(rec, entity, geoms[b])
        rec.send_columns(
            entity, indexes=[times], columns=rr.Transform3D.columns(translation=pos[:, j], quaternion=_xyzw(quat[:, j]))
        )

    # Phases and the in-hand deviation.
    spans = frames.spans
    rec.send_columns(
        "phase",
        indexes=[rr.TimeColumn(TIMELINE, duration=[s.start for s in spans])],
        columns=rr.TextLog.columns(
            text=[f"{s.name}: {s.start:.3f}-{s.end:.3f} s ({s.stop_step - s.first_step} steps)" for s in spans],
            level=["INFO"] * len(spans),
        ),
    )
    known = np.isfinite(frames.deviation)
    if known.any():
        at = rr.TimeColumn(TIMELINE, duration=frames.time[known])
        rec.send_columns(
            "in_hand/deviation_mm", indexes=[at], columns=rr.Scalars.columns(scalars=1000 * frames.deviation[known])
        )
        rec.send_columns(
            "in_hand/angle_deg", indexes=[at], columns=rr.Scalars.columns(scalars=np.degrees(frames.angle[known]))
        )


# ----------------------------------------------------------------------------------------------
# GIF


def fit_camera(frames: RolloutFrames, aspect: float) -> mujoco.MjvCamera:
    """A fixed free camera that frames the hand at every frame and the object at the first.

    It looks from :data:`CAMERA_AZIMUTH`, :data:`CAMERA_ELEVATION` (degrees) at the middle of the image-plane
    extent of those geoms' bounding boxes (their corners, world frame), from the nearest distance at which all
    corners lie in the field of view with :data:`CAMERA_MARGIN` to spare. An object that leaves the hand may
    leave the view. ``aspect``: image width / height.
    """
    scene, model = frames.scene, frames.model
    data = mujoco.MjData(model)
    hand = np.array(sorted(scene.hand_geoms))
    objs = np.array(sorted(scene.object_geoms))
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=np.float64)
    corners = []
    for i, q in enumerate(frames.qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        ids = np.concatenate([hand, objs]) if i == 0 else hand
        box = model.geom_aabb[ids]  # (n, 6): centre and half sizes in the geom frame
        local = box[:, None, :3] + signs[None] * box[:, None, 3:]  # (n, 8, 3)
        R = data.geom_xmat[ids].reshape(-1, 3, 3)
        corners.append((np.einsum("nij,nkj->nki", R, local) + data.geom_xpos[ids][:, None]).reshape(-1, 3))
    c = np.concatenate(corners)
    # MuJoCo's free camera looks along forward from lookat - distance * forward, up as close to +z as can be.
    az, el = math.radians(CAMERA_AZIMUTH), math.radians(CAMERA_ELEVATION)
    forward = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    half_v = math.radians(float(model.vis.global_.fovy)) / 2
    half_h = math.atan(math.tan(half_v) * aspect)
    tangents = ((right, math.tan(half_h)), (up, math.tan(half_v)))

    def distance(lookat: np.ndarray) -> float:
        # A corner at lateral offset u and depth (beyond lookat) is in view when CAMERA_MARGIN |u| <= (d + depth) tan.
        rel = c - lookat
        depth = rel @ forward
        return max(float(np.max(CAMERA_MARGIN * np.abs(rel @ axis) / tan - depth)) for axis, tan in tangents)

    # Centre the corners' perspective image (their tangents x / (d + depth)) by moving lookat sideways.
    lookat = 0.5 * (c.min(0) + c.max(0))
    for _ in range(CAMERA_ITERATIONS):
        d = distance(lookat)
        rel = c - lookat
        ahead = d + rel @ forward
        for axis, _tan in tangents:
            t = (rel @ axis) / ahead
            lookat = lookat + 0.5 * (t.min() + t.max()) * d * axis
    need = distance(lookat)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = lookat
    cam.distance = need
    cam.azimuth = CAMERA_AZIMUTH
    cam.elevation = CAMERA_ELEVATION
    return cam


def render_frames(frames: RolloutFrames, width: int = 480, height: int = 360) -> list[np.ndarray]:
    """Offscreen MuJoCo renders (height, width, 3) uint8 of every frame, from :func:`fit_camera`'s camera.

    The simulation scene itself is drawn (the object as its convex parts, the hand's MJCF geoms).

    Raises:
        ValueError: no frames, or a size under 16 pixels.
        RuntimeError: MuJoCo's EGL backend does not load.
    """
    _check_frames(frames)
    if width < 16 or height < 16:
        raise ValueError(f"image size {width}x{height}: expected at least 16x16 pixels")
    ensure_egl()
    model = copy.copy(frames.model)  # the offscreen buffer size is the model's
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    cam = fit_camera(frames, width / height)
    data = mujoco.MjData(model)
    images = []
    with mujoco.Renderer(model, height=height, width=width) as renderer:
        for q in frames.qpos:
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)
            renderer.update_scene(data, camera=cam)
            images.append(renderer.render().copy())
    return images


def render_rollout_gif(
    path: str | Path, frames: RolloutFrames, width: int = 480, height: int = 360, fps: float = 15
) -> Path:
    """Write the rollout as an animated GIF (Pillow): one image per frame, the phase and time written on it.

    Every frame is kept (its time label differs from its neighbours', so the GIF writer merges none); GIF
    stores frame durations in hundredths of a second, so ``fps`` is honoured to that precision.

    Args:
        path: the .gif file to write (its folder is created).
        frames: from :func:`capture_rollout`.
        width, height: image size, pixels. fps: frames per second of playback.

    Returns:
        The written path.

    Raises:
        ValueError: no frames, a size under 16 pixels, or ``fps`` <= 0.
        RuntimeError: MuJoCo's EGL backend does not load.
    """
    if not fps > 0:
        raise ValueError(f"fps = {fps!r}: expected > 0")
    path = Path(path)
    images = render_frames(frames, width, height)
    font = load_font(max(9, height // 24))
    pad = max(3, height // 60)
    pictures = []
    for image, t, phase in zip(images, frames.time, frames.phase, strict=True):
        picture = Image.fromarray(image)
        draw = ImageDraw.Draw(picture)
        draw.text((pad, pad), f"{phase}  t = {t:.2f} s", fill=(255, 255, 255), font=font, stroke_width=2,
                  stroke_fill=(0, 0, 0))
        pictures.append(picture)
    path.parent.mkdir(parents=True, exist_ok=True)
    pictures[0].save(
        path, save_all=True, append_images=pictures[1:], duration=round(1000.0 / fps), loop=0, disposal=1
    )
    return path
