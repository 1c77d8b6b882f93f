"""The safety layer in front of every driver: what a command must satisfy before anything moves.

Every message from the link passes :class:`SafetyLayer` first; a failed check raises
:class:`Rejected` with a code (:data:`REJECTION_CODES`) and a one-line reason, and
nothing reaches the driver. In order:

1. **Size**: the payload is at most ``max_payload`` bytes.
2. **Envelope** (:class:`hardware.messages.Envelope`): present and well-formed; the
   session is the current one (a retired session's messages are ``stale_session``);
   the sequence number is above every earlier one of the session *on the same topic*
   (``replay``: a replayed or reordered message). A message that passes consumes its
   number. Numbers are per topic because Zenoh keeps the order of one publisher's
   messages per key only (the server's callbacks of different keys run on different
   threads).
3. **Latched faults**: while the e-stop is engaged every motion command is rejected.
4. **Schema**: the payload decodes as the topic's ROS 2 type (canonical CDR), with the
   hand's joint names (each once, any order), 1..``max_points`` waypoints of the right
   length, finite values, strictly increasing ``time_from_start`` (first > 0, last at
   most ``max_duration``), no waypoint velocities (the server moves rest to rest).
5. **Limits**: every joint waypoint within the joint limits; every palm waypoint
   inside the workspace box and in the robot's frame; the peak velocity and
   acceleration of every rest-to-rest minimum-jerk segment (:mod:`hardware.trajectory`),
   the first starting from the current setpoint, within the joint and wrist limits.

The **watchdog**: motion needs a live session: no motion command is accepted before
the session's first heartbeat, the first must come within ``FIRST_HEARTBEAT_GRACE``
seconds of the session's opening, and a gap of more than ``watchdog`` seconds between
heartbeats trips it: the session is retired (its later messages are
``stale_session``, so a stale plan can never resume) and the server holds position.
A new session (an explicit request of the planner) clears the hold. The **e-stop**
latches until the current session clears it.

Units: radians, rad/s, rad/s^2; metres, m/s, m/s^2; seconds.
"""

from __future__ import annotations

import secrets
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from hardware import messages as msgs
from hardware.messages import DecodeError, Envelope
from hardware.trajectory import JointPath, PosePath
from stages.errors import ConfigError
from stages.params import get_float, get_int, reject_unknown

#: Seconds a new session may take to send its first heartbeat (the session reply's trip back included).
FIRST_HEARTBEAT_GRACE = 1.0

#: Why a message was rejected.
REJECTION_CODES: tuple[str, ...] = (
    "oversize",
    "envelope",
    "stale_session",
    "unknown_session",
    "replay",
    "estop",
    "no_heartbeat",
    "busy",
    "malformed",
    "schema",
    "joint_names",
    "joint_count",
    "points",
    "non_finite",
    "timing",
    "joint_limit",
    "velocity_limit",
    "acceleration_limit",
    "frame",
    "quaternion",
    "workspace",
)


class Rejected(Exception):
    """A message failed a safety check.

    Attributes:
        code: one of :data:`REJECTION_CODES`. reason: one line.
        envelope: the message's envelope when it was read before the failing check (the reply echoes its seq).
    """

    def __init__(self, code: str, reason: str, envelope: Envelope | None = None) -> None:
        assert code in REJECTION_CODES, code
        super().__init__(reason)
        self.code = code
        self.reason = " ".join(reason.split())
        self.envelope = envelope


@dataclass(frozen=True)
class SafetyLimits:
    """What the robot accepts (config group ``safety`` of the robot server, plus the hand's joint limits).

    Attributes:
        joint_names: the hand's joints (n).
        q_lower, q_upper: (n,) joint limits, rad.
        joint_velocity: peak joint speed, rad/s. joint_acceleration: rad/s^2.
        wrist_speed (m/s), wrist_angular_speed (rad/s), wrist_acceleration (m/s^2),
            wrist_angular_acceleration (rad/s^2): palm motion limits.
        workspace_lower, workspace_upper: (3,) the palm origin's box, metres, in ``frame``.
        frame: the robot's world frame name (``header.frame_id`` of wrist trajectories).
        max_points: waypoints per trajectory. max_duration: s. max_payload: bytes.
        watchdog: s without a heartbeat before the robot holds.
        tolerance: slack of the limit checks (relative for rates, absolute rad / m for positions).
    """

    joint_names: tuple[str, ...]
    q_lower: np.ndarray
    q_upper: np.ndarray
    joint_velocity: float
    joint_acceleration: float
    wrist_speed: float
    wrist_angular_speed: float
    wrist_acceleration: float
    wrist_angular_acceleration: float
    workspace_lower: np.ndarray
    workspace_upper: np.ndarray
    frame: str = "world"
    max_points: int = 1000
    max_duration: float = 30.0
    max_payload: int = 65536
    watchdog: float = 0.2
    tolerance: float = 1e-6

    @classmethod
    def from_config(
        cls, cfg: Mapping[str, Any], joint_names: tuple[str, ...], q_lower: np.ndarray, q_upper: np.ndarray
    ) -> SafetyLimits:
        """Validated limits from the ``safety`` mapping and the hand's joint limits (rad).

        Raises:
            ConfigError: a value missing or out of range, or a workspace box that is empty.
        """
        p = "safety"
        floats = {
            "joint_velocity": (1e-3, 100.0),
            "joint_acceleration": (1e-3, 1e4),
            "wrist_speed": (1e-4, 10.0),
            "wrist_angular_speed": (1e-4, 100.0),
            "wrist_acceleration": (1e-4, 1e3),
            "wrist_angular_acceleration": (1e-4, 1e4),
            "max_duration": (0.01, 3600.0),
            "watchdog": (0.01, 60.0),
        }
        ints = {"max_points": 1, "max_payload": 64}
        reject_unknown(cfg, set(floats) | set(ints) | {"workspace", "frame"}, p)
        values: dict[str, Any] = {k: get_float(cfg, k, p, lo, hi) for k, (lo, hi) in floats.items()}
        values.update({k: get_int(cfg, k, p, minimum=lo) for k, lo in ints.items()})
        ws = cfg.get("workspace")
        try:
            lower = np.asarray(ws["lower"], dtype=np.float64)  # type: ignore[index]
            upper = np.asarray(ws["upper"], dtype=np.float64)  # type: ignore[index]
        except (TypeError, KeyError, ValueError):
            raise ConfigError(f"{p}.workspace = {ws!r}: expected {{lower: [x, y, z], upper: [x, y, z]}}") from None
        if lower.shape != (3,) or upper.shape != (3,) or not np.all(np.isfinite(lower) & np.isfinite(upper)):
            raise ConfigError(f"{p}.workspace = {ws!r}: expected finite 3-vectors lower and upper, metres")
        if np.any(lower >= upper):
            raise ConfigError(f"{p}.workspace: lower {lower.tolist()} must be below upper {upper.tolist()}")
        frame = cfg.get("frame")
        if not isinstance(frame, str) or not frame:
            raise ConfigError(f"{p}.frame = {frame!r}: expected the robot's world frame name")
        q_lower, q_upper = np.asarray(q_lower, dtype=np.float64), np.asarray(q_upper, dtype=np.float64)
        assert q_lower.shape == q_upper.shape == (len(joint_names),)
        return cls(
            joint_names=tuple(joint_names), q_lower=q_lower, q_upper=q_upper, workspace_lower=lower,
            workspace_upper=upper, frame=frame, **values,
        )

    def describe(self) -> dict[str, Any]:
        """The limits as plain JSON-able values (the session reply tells the planner what it must satisfy)."""
        return {
            "joint_names": list(self.joint_names),
            "q_lower": self.q_lower.tolist(),
            "q_upper": self.q_upper.tolist(),
            "joint_velocity": self.joint_velocity,
            "joint_acceleration": self.joint_acceleration,
            "wrist_speed": self.wrist_speed,
            "wrist_angular_speed": self.wrist_angular_speed,
            "wrist_acceleration": self.wrist_acceleration,
            "wrist_angular_acceleration": self.wrist_angular_acceleration,
            "workspace_lower": self.workspace_lower.tolist(),
            "workspace_upper": self.workspace_upper.tolist(),
            "frame": self.frame,
            "max_points": self.max_points,
            "max_duration": self.max_duration,
            "max_payload": self.max_payload,
            "watchdog": self.watchdog,
        }


@dataclass(frozen=True)
class HandCommand:
    """An accepted hand trajectory: joint setpoints from the current setpoint (HandModel joint order)."""

    envelope: Envelope
    path: JointPath


@dataclass(frozen=True)
class WristCommand:
    """An accepted palm trajectory from the current palm setpoint; ``free``: free-space (transit) motion."""

    envelope: Envelope
    path: PosePath
    free: bool


class SafetyLayer:
    """Session, sequence, watchdog and e-stop state, and the checks of every message (module docstring).

    Not thread-safe: the server calls it under its own lock.

    Attributes:
        limits: the limits. session: the current session token (None: none open).
        estop: the e-stop is engaged (latched). hold_reason: why the robot holds ("" when it does not).
        accepted: count of accepted messages; rejected: Counter of rejection codes.
    """

    def __init__(self, limits: SafetyLimits) -> None:
        self.limits = limits
        self.session: str | None = None
        self.retired: set[str] = set()
        self.last_seq: dict[str, int] = {}
        self.opened_at = 0.0
        self.last_heartbeat: float | None = None
        self.estop = False
        self.estop_reason = ""
        self.hold_reason = ""
        self.accepted = 0
        self.rejected: Counter[str] = Counter()
        self._index = {n: i for i, n in enumerate(limits.joint_names)}

    # --- session, watchdog, e-stop -------------------------------------------------------------
    def open_session(self, now: float) -> str:
        """A new session token; the previous session is retired and a watchdog hold is cleared."""
        if self.session is not None:
            self.retired.add(self.session)
        self.session = secrets.token_hex(8)
        self.last_seq = {}
        self.opened_at = now
        self.last_heartbeat = None
        self.hold_reason = ""
        return self.session

    def tick(self, now: float) -> str | None:
        """Run the watchdog at time ``now`` (s); returns the hold reason when it trips, else None."""
        if self.session is None:
            return None
        if self.last_heartbeat is None:
            gap = now - self.opened_at
            if gap <= FIRST_HEARTBEAT_GRACE:
                return None
            why = f"no planner heartbeat {1000 * gap:.0f} ms after the session opened"
        else:
            gap = now - self.last_heartbeat
            if gap <= self.limits.watchdog:
                return None
            why = f"no planner heartbeat for {1000 * gap:.0f} ms (limit {1000 * self.limits.watchdog:.0f} ms)"
        self.retired.add(self.session)
        self.session = None
        self.hold_reason = f"watchdog: {why}: holding position; the session is closed"
        return self.hold_reason

    def engage_estop(self, payload: bytes) -> None:
        """The e-stop message (std_msgs/Bool, data true) engages the latched e-stop."""
        self._size(payload)
        msg = self._decode(payload, "std_msgs/msg/Bool")
        if not msg.data:
            raise Rejected("schema", "estop: data = false does not clear the e-stop: publish on estop_clear")
        self.estop = True
        self.estop_reason = "e-stop engaged"

    def clear_estop(self, payload: bytes, attachment: bytes | None) -> Envelope:
        """Clear the e-stop (std_msgs/Empty from the current session)."""
        self._size(payload)
        env = self.envelope(attachment, "estop_clear")
        try:
            self._decode(payload, "std_msgs/msg/Empty")
        except Rejected as exc:
            exc.envelope = env
            raise
        self.estop = False
        self.estop_reason = ""
        return env

    def heartbeat(self, payload: bytes, attachment: bytes | None, now: float) -> Envelope:
        """Feed the watchdog with a heartbeat (std_msgs/Header) of the current session."""
        self._size(payload)
        env = self.envelope(attachment, "heartbeat")
        try:
            self._decode(payload, "std_msgs/msg/Header")
        except Rejected as exc:
            exc.envelope = env
            raise
        self.last_heartbeat = now
        return env

    # --- checks --------------------------------------------------------------------------------
    def _size(self, payload: bytes) -> None:
        if len(payload) > self.limits.max_payload:
            raise Rejected("oversize", f"payload of {len(payload)} bytes: expected at most {self.limits.max_payload}")

    @staticmethod
    def _decode(payload: bytes, msgtype: str) -> Any:
        try:
            return msgs.decode(payload, msgtype)
        except DecodeError as exc:
            raise Rejected("malformed", str(exc)) from None

    def envelope(self, attachment: bytes | None, topic: str) -> Envelope:
        """The envelope of a message on ``topic``, checked against the session and the topic's sequence;
        consumes its number."""
        try:
            env = Envelope.decode(attachment)
        except DecodeError as exc:
            raise Rejected("envelope", str(exc)) from None
        if env.session != self.session:
            if env.session in self.retired:
                raise Rejected("stale_session", f"session {env.session} is closed: open a new session", env)
            raise Rejected("unknown_session", f"session {env.session} was not issued by this server", env)
        last = self.last_seq.get(topic, 0)
        if env.seq <= last:
            raise Rejected("replay", f"seq {env.seq} <= last seq {last} of the session on {topic} (replay?)", env)
        self.last_seq[topic] = env.seq
        return env

    def _timing(self, times: np.ndarray) -> None:
        lim = self.limits
        if not np.all(np.isfinite(times)):
            raise Rejected("non_finite", "time_from_start is not finite")
        if times[0] <= 0.0:
            raise Rejected("timing", f"first time_from_start {times[0]:.6g} s: expected > 0 (it follows the setpoint)")
        if np.any(np.diff(times) <= 0.0):
            k = int(np.argmax(np.diff(times) <= 0.0))
            raise Rejected("timing", f"time_from_start not strictly increasing at point {k + 1}")
        if times[-1] > lim.max_duration:
            raise Rejected("timing", f"duration {times[-1]:.6g} s: expected at most {lim.max_duration:g} s")

    def _motion_allowed(self) -> None:
        if self.estop:
            raise Rejected("estop", f"{self.estop_reason}: clear it first (estop_clear)")
        if self.last_heartbeat is None:
            raise Rejected("no_heartbeat", "no heartbeat yet in this session: the robot moves only while one is live")

    def hand(self, payload: bytes, attachment: bytes | None, q_start: np.ndarray) -> HandCommand:
        """Check a hand trajectory (trajectory_msgs/JointTrajectory) starting from setpoint ``q_start`` (n,) rad."""
        self._size(payload)
        env = self.envelope(attachment, "hand/joint_trajectory")
        try:
            return HandCommand(env, self._hand_path(payload, q_start))
        except Rejected as exc:
            exc.envelope = env
            raise

    def _hand_path(self, payload: bytes, q_start: np.ndarray) -> JointPath:
        lim = self.limits
        self._motion_allowed()
        msg = self._decode(payload, "trajectory_msgs/msg/JointTrajectory")
        names = list(msg.joint_names)
        n = len(lim.joint_names)
        if len(names) != n or set(names) != set(lim.joint_names):
            extra = sorted(set(names) - set(lim.joint_names))
            missing = sorted(set(lim.joint_names) - set(names))
            what = f"unknown {extra[:3]}" if extra else (f"missing {missing[:3]}" if missing else "duplicates")
            raise Rejected("joint_names", f"joint_names ({len(names)}): {what}: expected the hand's {n} joints")
        order = np.array([names.index(j) for j in lim.joint_names])
        P = len(msg.points)
        if not 1 <= P <= lim.max_points:
            raise Rejected("points", f"{P} waypoints: expected 1..{lim.max_points}")
        q = np.empty((P, n))
        times = np.empty(P)
        for k, pt in enumerate(msg.points):
            if len(pt.positions) != n:
                raise Rejected("joint_count", f"point {k}: {len(pt.positions)} positions: expected {n}")
            for field in ("velocities", "accelerations", "effort"):
                v = np.asarray(getattr(pt, field))
                if len(v) not in (0, n):
                    raise Rejected("joint_count", f"point {k}: {len(v)} {field}: expected 0 or {n}")
                if len(v) and not np.all(np.isfinite(v)):
                    raise Rejected("non_finite", f"point {k}: {field} are not finite")
                if field == "velocities" and len(v) and np.any(v != 0.0):
                    raise Rejected("schema", f"point {k}: non-zero waypoint velocities: the server moves rest to rest")
            q[k] = np.asarray(pt.positions)[order]
            times[k] = msgs.stamp_seconds(pt.time_from_start)
        if not np.all(np.isfinite(q)):
            k = int(np.argmax(~np.all(np.isfinite(q), axis=1)))
            raise Rejected("non_finite", f"point {k}: positions are not finite")
        self._timing(times)
        tol = lim.tolerance
        bad = (q < lim.q_lower - tol) | (q > lim.q_upper + tol)
        if bad.any():
            k, j = map(int, np.argwhere(bad)[0])
            raise Rejected(
                "joint_limit",
                f"{lim.joint_names[j]} = {q[k, j]:.6g} rad at point {k} outside "
                f"[{lim.q_lower[j]:.4g}, {lim.q_upper[j]:.4g}]",
            )
        path = JointPath(np.concatenate([[0.0], times]), np.vstack([np.asarray(q_start, dtype=np.float64), q]))
        v = path.peak_speed()
        if np.any(v > lim.joint_velocity * (1 + tol)):
            k, j = map(int, np.argwhere(v > lim.joint_velocity * (1 + tol))[0])
            raise Rejected(
                "velocity_limit",
                f"{lim.joint_names[j]}: peak {v[k, j]:.4g} rad/s in segment {k}: limit {lim.joint_velocity:g} rad/s",
            )
        a = path.peak_acceleration()
        if np.any(a > lim.joint_acceleration * (1 + tol)):
            k, j = map(int, np.argwhere(a > lim.joint_acceleration * (1 + tol))[0])
            raise Rejected(
                "acceleration_limit",
                f"{lim.joint_names[j]}: peak {a[k, j]:.4g} rad/s^2 in segment {k}: "
                f"limit {lim.joint_acceleration:g} rad/s^2",
            )
        return path

    def wrist(self, payload: bytes, attachment: bytes | None, T_start: np.ndarray) -> WristCommand:
        """Check a palm trajectory (trajectory_msgs/MultiDOFJointTrajectory, joint ``palm``) from ``T_start``."""
        self._size(payload)
        env = self.envelope(attachment, "wrist/trajectory")
        try:
            if not env.motion:
                raise Rejected("envelope", "wrist trajectory without motion: expected 'linear' or 'free'")
            return WristCommand(env, self._wrist_path(payload, T_start), free=env.motion == "free")
        except Rejected as exc:
            exc.envelope = env
            raise

    def _wrist_path(self, payload: bytes, T_start: np.ndarray) -> PosePath:
        lim = self.limits
        self._motion_allowed()
        msg = self._decode(payload, "trajectory_msgs/msg/MultiDOFJointTrajectory")
        if list(msg.joint_names) != ["palm"]:
            raise Rejected("joint_names", f"joint_names {list(msg.joint_names)[:3]}: expected ['palm']")
        if msg.header.frame_id != lim.frame:
            raise Rejected("frame", f"frame_id {msg.header.frame_id[:40]!r}: expected {lim.frame!r}")
        P = len(msg.points)
        if not 1 <= P <= lim.max_points:
            raise Rejected("points", f"{P} waypoints: expected 1..{lim.max_points}")
        poses = np.empty((P, 4, 4))
        times = np.empty(P)
        for k, pt in enumerate(msg.points):
            if len(pt.transforms) != 1 or pt.velocities or pt.accelerations:
                raise Rejected("schema", f"point {k}: expected one transform and no velocities or accelerations")
            try:
                poses[k] = msgs.transform_matrix(pt.transforms[0])
            except DecodeError as exc:
                code = "quaternion" if "quaternion" in str(exc) and "finite" not in str(exc) else "non_finite"
                raise Rejected(code, f"point {k}: {exc}") from None
            times[k] = msgs.stamp_seconds(pt.time_from_start)
        self._timing(times)
        p = poses[:, :3, 3]
        tol = lim.tolerance
        outside = np.any((p < lim.workspace_lower - tol) | (p > lim.workspace_upper + tol), axis=1)
        if outside.any():
            k = int(np.argmax(outside))
            raise Rejected(
                "workspace",
                f"point {k}: palm at {np.round(p[k], 4).tolist()} m outside the workspace "
                f"{lim.workspace_lower.tolist()}..{lim.workspace_upper.tolist()}",
            )
        path = PosePath(np.concatenate([[0.0], times]), np.concatenate([np.asarray(T_start)[None], poses]))
        v, w, a, alpha = path.peaks()
        for values, limit, what, unit, code in (
            (v, lim.wrist_speed, "linear speed", "m/s", "velocity_limit"),
            (w, lim.wrist_angular_speed, "angular speed", "rad/s", "velocity_limit"),
            (a, lim.wrist_acceleration, "linear acceleration", "m/s^2", "acceleration_limit"),
            (alpha, lim.wrist_angular_acceleration, "angular acceleration", "rad/s^2", "acceleration_limit"),
        ):
            if np.any(values > limit * (1 + tol)):
                k = int(np.argmax(values > limit * (1 + tol)))
                raise Rejected(code, f"palm {what}: peak {values[k]:.4g} {unit} in segment {k}: limit {limit:g} {unit}")
        return path
