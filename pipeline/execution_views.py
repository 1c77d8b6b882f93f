"""What a user looks at of one execution on a robot (or its twin): a rerun recording of the execute stage's log.

:func:`write_execution_recording` turns a :class:`stages.artifacts.ExecutionResult` into a rerun recording (.rrd)
on the ``time`` timeline (seconds since the start of the execution, the planner's monotonic clock: the times the
state samples were received). Open it with ``rerun <file>.rrd``.

Recording entities (the robot's world frame, metres; joints radians):

* ``joints/q/<joint>``: each hand joint's measured position as a scalar series (rad), from ``joint_states``.
* ``phase``: one text line at the start of each phase that ran (``<name>: <status> in <s> s``, and the reason
  when it failed); WARN or ERROR when it did not reach its goal.
* ``commands``: one text line per command sent (topic, sequence number, accepted or the rejection).
* ``twin/lift_m`` and ``twin/press_force_n``: the twin's figures from its status samples (scalar series;
  only when a twin judged the execution).
* ``world/wrist/path``: the palm's measured positions as one line strip (static); ``world/wrist/palm``: the
  palm body's pose per wrist sample (Transform3D, with axes).
* ``world/hand/<body>``: each hand body's pose at every joint state sample (the hand's MuJoCo model posed at
  the measured joints and the nearest-in-time palm pose), with the body's collision geoms in its frame
  under ``world/hand/<body>/{capsules,boxes,ellipsoids,cylinders,meshes}`` (logged once).
* ``world/object``: the tool's pose per ``object_pose`` sample; under it ``world/object/mesh`` (object frame,
  static), ``world/object/functional_point`` and ``world/object/function_direction``.
* ``summary``: the execution's outcome (static text).
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pipeline.recording import log_geoms, rgba8
from pipeline.rollout_views import hand_body_geoms, log_tool
from stages.artifacts import ExecutionResult
from stages.hand_model import HandModel
from stages.object_model import ObjectModel

TIMELINE = "time"
WRIST_RGBA = (0.2, 0.4, 0.9, 1.0)


def joint_entity(name: str) -> str:
    """Entity path of one joint's position series."""
    return f"joints/q/{rr.escape_entity_path_part(name)}"


def _check(result: ExecutionResult, hand: HandModel, obj: ObjectModel) -> None:
    if result.hand_name != hand.name or list(result.joint_names) != list(hand.joint_names):
        raise ValueError(f"the execution is of hand {result.hand_name!r}, not of hand {hand.name!r}")
    if result.object_hash != obj.content_hash():
        raise ValueError(
            f"the execution is of object {result.object_name!r} (hash {result.object_hash[:12]}), not of object "
            f"{obj.name!r} (hash {obj.content_hash()[:12]})"
        )
    S, n = len(result.state_time), len(result.joint_names)
    if result.state_q.shape != (S, n):
        raise ValueError(f"state_q has shape {result.state_q.shape}: expected ({S}, {n})")
    if result.wrist_pose.shape != (len(result.wrist_time), 4, 4):
        raise ValueError(f"wrist_pose has shape {result.wrist_pose.shape}: expected ({len(result.wrist_time)}, 4, 4)")
    if result.object_pose.shape != (len(result.object_time), 4, 4):
        raise ValueError(
            f"object_pose has shape {result.object_pose.shape}: expected ({len(result.object_time)}, 4, 4)"
        )


def hand_body_poses(
    hand: HandModel, q: np.ndarray, T_world_palm: np.ndarray, bodies: list[int]
) -> tuple[np.ndarray, np.ndarray]:
    """World positions (S, B, 3) and w-first quaternions (S, B, 4) of ``bodies`` of the hand's MuJoCo model.

    Args:
        hand: the hand. q: (S, n_joints) joints, HandModel order, rad.
        T_world_palm: (S, 4, 4) the palm body's pose per sample, world frame, metres.
        bodies: body ids of ``hand.mj_model``.
    """
    model = hand.mj_model
    data = mujoco.MjData(model)
    adr = [int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)]) for n in hand.joint_names]
    palm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, hand.meta.palm.body)
    S = len(q)
    pos, quat = np.zeros((S, len(bodies), 3)), np.zeros((S, len(bodies), 4))
    R_body = np.zeros((len(bodies), 3, 3))
    for i in range(S):
        data.qpos[adr] = q[i]
        mujoco.mj_kinematics(model, data)
        R_mp, p_mp = data.xmat[palm].reshape(3, 3), data.xpos[palm]
        R_wm = T_world_palm[i, :3, :3] @ R_mp.T  # world <- model root frame
        p_wm = T_world_palm[i, :3, 3] - R_wm @ p_mp
        pos[i] = data.xpos[bodies] @ R_wm.T + p_wm
        R_body[:] = R_wm @ data.xmat[bodies].reshape(-1, 3, 3)
        for j in range(len(bodies)):
            mujoco.mju_mat2Quat(quat[i, j], R_body[j].ravel())
    return pos, quat


def _xyzw(quat_wxyz: np.ndarray) -> np.ndarray:
    return np.concatenate([quat_wxyz[..., 1:], quat_wxyz[..., :1]], axis=-1)


def _quats_xyzw(R: np.ndarray) -> np.ndarray:
    """(K, 4) x, y, z, w quaternions of rotations (K, 3, 3)."""
    out = np.zeros((len(R), 4))
    for k in range(len(R)):
        mujoco.mju_mat2Quat(out[k], np.ascontiguousarray(R[k]).ravel())
    return _xyzw(out)


def nearest_samples(times: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Index (len(at),) of the sample of sorted ``times`` nearest to each of ``at`` (s); ``times`` not empty."""
    k = np.clip(np.searchsorted(times, at), 1, len(times) - 1) if len(times) > 1 else np.zeros(len(at), dtype=int)
    if len(times) > 1:
        k = np.where(np.abs(times[k - 1] - at) <= np.abs(times[k] - at), k - 1, k)
    return k.astype(np.int64)


def write_execution_recording(
    path: Path, result: ExecutionResult, hand: HandModel, obj: ObjectModel, *, application_id: str = "funcgrasp"
) -> Path:
    """Write a rerun recording (.rrd) of an execution on the ``time`` timeline (module docstring).

    Args:
        path: the .rrd file to write (its folder is created; nothing else is written).
        result: the execute stage's result. hand, obj: the hand and the tool it executed.
        application_id: rerun application id.

    Returns:
        The written path.

    Raises:
        ValueError: the result is of another hand or object, or its arrays disagree in size.
    """
    _check(result, hand, obj)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(application_id=application_id)
    blueprint = rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="execution"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/joints", name="joints (rad)"),
                rrb.TimeSeriesView(origin="/twin", name="twin: lift (m), press (N)"),
                rrb.TextLogView(contents=["+ /phase", "+ /commands", "+ /summary"], name="phases"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=TIMELINE),
    )
    rec.save(path, default_blueprint=blueprint)
    try:
        _log_execution(rec, result, hand, obj)
        rec.flush()
    finally:
        rec.disconnect()
    return path


def _log_execution(rec: rr.RecordingStream, result: ExecutionResult, hand: HandModel, obj: ObjectModel) -> None:
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    level = {"succeeded": "INFO", "failed": "WARN", "aborted": "ERROR"}.get(result.outcome, "INFO")
    rec.log("summary", rr.TextLog(f"{obj.name} / {hand.name} / finger {result.finger}: {result.summary()}",
                                  level=level), static=True)
    diag = float(np.linalg.norm(obj.mesh.extents))

    # Joints.
    t_state = np.asarray(result.state_time, dtype=np.float64)
    if len(t_state):
        times = rr.TimeColumn(TIMELINE, duration=t_state)
        for j, name in enumerate(result.joint_names):
            entity = joint_entity(name)
            rec.log(entity, rr.SeriesLines(names=name), static=True)
            rec.send_columns(entity, indexes=[times], columns=rr.Scalars.columns(scalars=result.state_q[:, j]))

    # Phases and commands.
    ran = [i for i, s in enumerate(result.phase_status) if s != "skipped" and np.isfinite(result.phase_start[i])]
    if ran:
        texts, levels = [], []
        for i in ran:
            status = result.phase_status[i]
            why = f": {result.phase_reason[i]}" if result.phase_reason[i] else ""
            texts.append(f"{result.phases[i]}: {status} in {result.phase_seconds[i]:.2f} s{why}")
            levels.append("INFO" if status == "ok" else "ERROR")
        rec.send_columns(
            "phase",
            indexes=[rr.TimeColumn(TIMELINE, duration=[float(result.phase_start[i]) for i in ran])],
            columns=rr.TextLog.columns(text=texts, level=levels),
        )
    if len(result.command_seq):
        texts = [
            f"{result.command_topics[c]} seq {int(result.command_seq[c])} "
            f"({result.phases[int(result.command_phase[c])]}): "
            + ("accepted" if result.command_accepted[c] else f"rejected, {result.command_reasons[c]}")
            for c in range(len(result.command_seq))
        ]
        rec.send_columns(
            "commands",
            indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(result.command_time, dtype=np.float64))],
            columns=rr.TextLog.columns(
                text=texts, level=["INFO" if a else "ERROR" for a in np.asarray(result.command_accepted)]
            ),
        )

    # The twin's figures.
    if len(result.twin_time):
        at = rr.TimeColumn(TIMELINE, duration=np.asarray(result.twin_time, dtype=np.float64))
        series = [("twin/lift_m", result.twin_lift), ("twin/press_force_n", result.twin_press),
                  ("twin/dropped_time_s", result.twin_dropped)]
        for entity, values in series:
            rec.send_columns(entity, indexes=[at], columns=rr.Scalars.columns(scalars=np.asarray(values)))

    # The wrist: its path and its pose.
    t_wrist = np.asarray(result.wrist_time, dtype=np.float64)
    if len(t_wrist):
        W = np.asarray(result.wrist_pose, dtype=np.float64)
        rec.log("world/wrist/path", rr.LineStrips3D([W[:, :3, 3]], colors=rgba8(np.array(WRIST_RGBA[:3]))),
                static=True)
        rec.log("world/wrist/palm", rr.TransformAxes3D(axis_length=0.15 * diag), static=True)
        rec.send_columns(
            "world/wrist/palm",
            indexes=[rr.TimeColumn(TIMELINE, duration=t_wrist)],
            columns=rr.Transform3D.columns(translation=W[:, :3, 3], quaternion=_quats_xyzw(W[:, :3, :3])),
        )

    # The hand posed at every joint state sample (palm pose: the nearest wrist sample).
    if len(t_state) and len(t_wrist):
        geoms = hand_body_geoms(hand.mj_model)
        bodies = sorted(geoms)
        T_palm = np.asarray(result.wrist_pose)[nearest_samples(t_wrist, t_state)]
        pos, quat = hand_body_poses(hand, np.asarray(result.state_q), T_palm, bodies)
        rec.set_time(TIMELINE, duration=float(t_state[0]))
        for j, b in enumerate(bodies):
            name = mujoco.mj_id2name(hand.mj_model, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}"
            entity = f"world/hand/{rr.escape_entity_path_part(name)}"
            log_geoms(rec, entity, geoms[b])
            rec.send_columns(
                entity, indexes=[times],
                columns=rr.Transform3D.columns(translation=pos[:, j], quaternion=_xyzw(quat[:, j])),
            )

    # The tool: its mesh under its pose.
    log_tool(rec, obj)
    t_obj = np.asarray(result.object_time, dtype=np.float64)
    if len(t_obj):
        T_world_object = np.asarray(result.object_pose, dtype=np.float64)
        rec.send_columns(
            "world/object",
            indexes=[rr.TimeColumn(TIMELINE, duration=t_obj)],
            columns=rr.Transform3D.columns(
                translation=T_world_object[:, :3, 3], quaternion=_quats_xyzw(T_world_object[:, :3, :3])
            ),
        )
