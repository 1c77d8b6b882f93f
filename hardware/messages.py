"""ROS 2 messages as CDR bytes (rosbags' Humble type store), and the link's envelope.

Payloads are plain ROS 2 messages (little-endian CDR with the 4-byte encapsulation
header, as the zenoh ROS 2 bridge carries them). Decoding is strict: the bytes
must be the canonical encoding of the decoded message (re-encoding gives the same
bytes), so truncated, padded or trailing-garbage payloads are rejected.

Commands also carry an :class:`Envelope` as the Zenoh attachment (compact JSON):
the planner's session token, a sequence number strictly increasing over the
session's messages on each topic, the phase name and, for wrist trajectories, the motion
kind. The envelope is not part of the ROS message, so a ROS 2 tool can read every
payload as it is.

Frames and units: poses are 4x4 homogeneous matrices (metres) of a body in
``header.frame_id``; joint values radians; times seconds.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

#: Largest envelope (attachment) accepted, bytes.
MAX_ENVELOPE_BYTES = 512
#: Motion kinds of a wrist trajectory: a Cartesian straight line between the waypoints, or a free-space
#: move whose path between them is the arm's choice (collision-free transit).
MOTIONS = ("linear", "free")
#: DiagnosticStatus levels.
OK, WARN, ERROR = 0, 1, 2


class DecodeError(ValueError):
    """A payload or envelope that is not a well-formed message of the expected type."""


@cache
def typestore() -> Any:
    """The ROS 2 Humble type store of rosbags (message classes and CDR serialisation)."""
    return get_typestore(Stores.ROS2_HUMBLE)


def msg_class(msgtype: str) -> Any:
    """The rosbags class of ``msgtype`` (e.g. ``sensor_msgs/msg/JointState``)."""
    return typestore().types[msgtype]


def encode(msg: Any) -> bytes:
    """CDR bytes of a rosbags message."""
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def decode(data: bytes, msgtype: str) -> Any:
    """The message of type ``msgtype`` encoded in ``data``.

    Raises:
        DecodeError: the bytes are not the canonical CDR encoding of a ``msgtype`` message.
    """
    ts = typestore()
    try:
        msg = ts.deserialize_cdr(data, msgtype)
        again = bytes(ts.serialize_cdr(msg, msgtype))
    except (SerdeError, ValueError, TypeError, IndexError, KeyError, OverflowError, UnicodeDecodeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DecodeError(f"not a {msgtype} in CDR: {first[:160]}") from None
    if again != bytes(data):
        raise DecodeError(f"not a canonical {msgtype} in CDR ({len(data)} bytes, re-encoded {len(again)})")
    return msg


# ----------------------------------------------------------------------------------------------
# Builders and readers


def _time(seconds: float) -> Any:
    sec = math.floor(seconds)
    return msg_class("builtin_interfaces/msg/Time")(sec=int(sec), nanosec=int(round((seconds - sec) * 1e9)) % 10**9)


def _duration(seconds: float) -> Any:
    sec = math.floor(seconds)
    nsec = int(round((seconds - sec) * 1e9))
    if nsec >= 10**9:
        sec, nsec = sec + 1, nsec - 10**9
    return msg_class("builtin_interfaces/msg/Duration")(sec=int(sec), nanosec=nsec)


def stamp_seconds(stamp: Any) -> float:
    """Seconds of a builtin_interfaces Time or Duration."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def header(stamp: float, frame_id: str = "") -> Any:
    """std_msgs/Header at ``stamp`` (s, the sender's clock) in ``frame_id``."""
    return msg_class("std_msgs/msg/Header")(stamp=_time(stamp), frame_id=frame_id)


def _f64(values: Any) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(values, dtype=np.float64).reshape(-1))


def joint_trajectory(names: list[str], positions: np.ndarray, times: np.ndarray, stamp: float = 0.0) -> Any:
    """trajectory_msgs/JointTrajectory of waypoints ``positions`` (P, n) rad at ``times`` (P,) s from start."""
    P = msg_class("trajectory_msgs/msg/JointTrajectoryPoint")
    empty = np.zeros(0)
    points = [
        P(positions=_f64(q), velocities=empty, accelerations=empty, effort=empty, time_from_start=_duration(float(t)))
        for q, t in zip(np.asarray(positions, dtype=np.float64), np.asarray(times, dtype=np.float64), strict=True)
    ]
    return msg_class("trajectory_msgs/msg/JointTrajectory")(
        header=header(stamp), joint_names=list(names), points=points
    )


def transform_msg(T: np.ndarray) -> Any:
    """geometry_msgs/Transform of a 4x4 pose."""
    x, y, z, w = Rotation.from_matrix(np.asarray(T)[:3, :3]).as_quat()
    V = msg_class("geometry_msgs/msg/Vector3")
    Q = msg_class("geometry_msgs/msg/Quaternion")
    t = np.asarray(T, dtype=np.float64)[:3, 3]
    return msg_class("geometry_msgs/msg/Transform")(
        translation=V(x=float(t[0]), y=float(t[1]), z=float(t[2])), rotation=Q(x=x, y=y, z=z, w=w)
    )


def wrist_trajectory(frame: str, poses: np.ndarray, times: np.ndarray, stamp: float = 0.0) -> Any:
    """trajectory_msgs/MultiDOFJointTrajectory of the palm: ``poses`` (P, 4, 4) in ``frame`` at ``times`` (P,) s.

    One multi-DOF joint named ``palm`` (the palm body's pose), as MoveIt writes floating joints.
    """
    P = msg_class("trajectory_msgs/msg/MultiDOFJointTrajectoryPoint")
    points = [
        P(transforms=[transform_msg(T)], velocities=[], accelerations=[], time_from_start=_duration(float(t)))
        for T, t in zip(np.asarray(poses, dtype=np.float64), np.asarray(times, dtype=np.float64), strict=True)
    ]
    return msg_class("trajectory_msgs/msg/MultiDOFJointTrajectory")(
        header=header(stamp, frame), joint_names=["palm"], points=points
    )


def joint_state(names: list[str], q: np.ndarray, qd: np.ndarray, effort: np.ndarray, stamp: float) -> Any:
    """sensor_msgs/JointState: positions rad, velocities rad/s, efforts N m (n,) each."""
    return msg_class("sensor_msgs/msg/JointState")(
        header=header(stamp), name=list(names), position=_f64(q), velocity=_f64(qd), effort=_f64(effort)
    )


def pose_stamped(T: np.ndarray, frame: str, stamp: float) -> Any:
    """geometry_msgs/PoseStamped of a 4x4 pose in ``frame``."""
    tf = transform_msg(T)
    Pt = msg_class("geometry_msgs/msg/Point")
    pose = msg_class("geometry_msgs/msg/Pose")(
        position=Pt(x=tf.translation.x, y=tf.translation.y, z=tf.translation.z), orientation=tf.rotation
    )
    return msg_class("geometry_msgs/msg/PoseStamped")(header=header(stamp, frame), pose=pose)


def quaternion_matrix(x: float, y: float, z: float, w: float, tolerance: float = 1e-3) -> np.ndarray:
    """Rotation (3, 3) of a unit quaternion (x, y, z, w).

    Raises:
        DecodeError: non-finite, or its norm differs from 1 by more than ``tolerance``.
    """
    q = np.array([x, y, z, w], dtype=np.float64)
    if not np.all(np.isfinite(q)):
        raise DecodeError(f"quaternion {q.tolist()} is not finite")
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > tolerance:
        raise DecodeError(f"quaternion norm {n:.6g}: expected a unit quaternion (within {tolerance})")
    return Rotation.from_quat(q / n).as_matrix()


def pose_matrix(pose: Any) -> np.ndarray:
    """4x4 matrix of a geometry_msgs/Pose (raises DecodeError for a bad quaternion or position)."""
    T = np.eye(4)
    o, p = pose.orientation, pose.position
    T[:3, :3] = quaternion_matrix(o.x, o.y, o.z, o.w)
    T[:3, 3] = [p.x, p.y, p.z]
    if not np.all(np.isfinite(T[:3, 3])):
        raise DecodeError(f"position {T[:3, 3].tolist()} is not finite")
    return T


def transform_matrix(tf: Any) -> np.ndarray:
    """4x4 matrix of a geometry_msgs/Transform (raises DecodeError for a bad quaternion or translation)."""
    T = np.eye(4)
    r, t = tf.rotation, tf.translation
    T[:3, :3] = quaternion_matrix(r.x, r.y, r.z, r.w)
    T[:3, 3] = [t.x, t.y, t.z]
    if not np.all(np.isfinite(T[:3, 3])):
        raise DecodeError(f"translation {T[:3, 3].tolist()} is not finite")
    return T


def diagnostic(level: int, name: str, message: str, values: dict[str, Any], hardware_id: str = "") -> Any:
    """diagnostic_msgs/DiagnosticStatus; ``values`` become KeyValue pairs (str of each value)."""
    KV = msg_class("diagnostic_msgs/msg/KeyValue")
    return msg_class("diagnostic_msgs/msg/DiagnosticStatus")(
        level=int(level),
        name=name,
        message=message,
        hardware_id=hardware_id,
        values=[KV(key=str(k), value=_value_text(v)) for k, v in values.items()],
    )


def _value_text(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def diagnostic_values(msg: Any) -> dict[str, str]:
    """The KeyValue pairs of a DiagnosticStatus as a dict of strings."""
    return {kv.key: kv.value for kv in msg.values}


def bool_msg(value: bool) -> Any:
    return msg_class("std_msgs/msg/Bool")(data=bool(value))


def empty_msg() -> Any:
    return msg_class("std_msgs/msg/Empty")(structure_needs_at_least_one_member=0)


def string_msg(text: str) -> Any:
    return msg_class("std_msgs/msg/String")(data=text)


# ----------------------------------------------------------------------------------------------
# Envelope


@dataclass(frozen=True)
class Envelope:
    """The attachment of every planner message.

    Attributes:
        session: the session token the server issued (16 hex digits).
        seq: sequence number, strictly increasing over the session's messages on one topic (>= 1).
        phase: the execution phase the message belongs to ("" for heartbeats).
        motion: for wrist trajectories, one of :data:`MOTIONS`; "" otherwise.
    """

    session: str
    seq: int
    phase: str = ""
    motion: str = ""

    def encode(self) -> bytes:
        d: dict[str, Any] = {"session": self.session, "seq": self.seq}
        if self.phase:
            d["phase"] = self.phase
        if self.motion:
            d["motion"] = self.motion
        return json.dumps(d, separators=(",", ":")).encode()

    @classmethod
    def decode(cls, data: bytes | None) -> Envelope:
        """The envelope in ``data``.

        Raises:
            DecodeError: missing, too large, not JSON, unknown keys, or fields of the wrong type.
        """
        if data is None:
            raise DecodeError("no envelope (attachment with session and seq)")
        if len(data) > MAX_ENVELOPE_BYTES:
            raise DecodeError(f"envelope of {len(data)} bytes: expected at most {MAX_ENVELOPE_BYTES}")
        try:
            d = json.loads(bytes(data).decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            raise DecodeError("envelope is not UTF-8 JSON") from None
        if not isinstance(d, dict):
            raise DecodeError("envelope is not a JSON object")
        unknown = sorted(set(d) - {"session", "seq", "phase", "motion"})
        if unknown:
            raise DecodeError(f"envelope has unknown key {unknown[0]!r}")
        session, seq = d.get("session"), d.get("seq")
        phase, motion = d.get("phase", ""), d.get("motion", "")
        if not isinstance(session, str) or len(session) != 16 or any(c not in "0123456789abcdef" for c in session):
            raise DecodeError(f"envelope session {session!r}: expected 16 lower-case hex digits")
        if isinstance(seq, bool) or not isinstance(seq, int) or not 1 <= seq < 2**63:
            raise DecodeError(f"envelope seq {seq!r}: expected an integer in [1, 2^63)")
        if not isinstance(phase, str) or len(phase) > 64:
            raise DecodeError(f"envelope phase {phase!r}: expected a string of at most 64 characters")
        if not isinstance(motion, str) or motion not in ("", *MOTIONS):
            raise DecodeError(f"envelope motion {motion!r}: expected one of {list(MOTIONS)}")
        return cls(session=session, seq=seq, phase=phase, motion=motion)
