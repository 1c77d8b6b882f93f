"""The planner side of the link: a Zenoh client session that commands the robot server.

:class:`RobotClient` connects as the planner identity (user name and password),
opens a session with the server (the ``session`` query: a fresh token and the
robot's limits), sends trajectories in envelopes with strictly increasing sequence
numbers, keeps the watchdog fed with heartbeats from a thread, and keeps the latest
state of every state topic (joint states, palm pose, tool pose, status, acks) for
waiting on acknowledgements and goals. Every received sample can also go to a
callback (the execute stage logs them).

Times: ``received`` fields are this process's ``time.monotonic()`` seconds;
``stamp`` fields are the server's wall clock (``time.time()``) seconds.
"""

from __future__ import annotations

import gc
import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hardware import messages as msgs
from hardware.link import LinkError, LinkSettings, client_config, zenoh_config


@dataclass(frozen=True)
class Ack:
    """The server's reply to one message.

    Attributes:
        topic: the command's topic. seq: its sequence number (None when the envelope was unreadable).
        accepted: it was accepted. code: "accepted" or a rejection code. reason: one line.
        values: every value of the reply (e.g. ``duration_s`` of an accepted trajectory). received: monotonic s.
    """

    topic: str
    seq: int | None
    accepted: bool
    code: str
    reason: str
    values: dict[str, str]
    received: float


@dataclass(frozen=True)
class JointSample:
    """A joint state: positions (n,) rad, velocities (n,) rad/s, efforts (n,) N m, in the session's joint order."""

    received: float
    stamp: float
    q: np.ndarray
    qd: np.ndarray
    effort: np.ndarray


@dataclass(frozen=True)
class PoseSample:
    """A pose (4, 4), metres, in ``frame``."""

    received: float
    stamp: float
    frame: str
    T: np.ndarray


@dataclass(frozen=True)
class StatusSample:
    """The server's status: DiagnosticStatus level, message, and values (strings)."""

    received: float
    level: int
    message: str
    values: dict[str, str]

    @property
    def mode(self) -> str:
        return self.values.get("mode", "")

    def number(self, key: str, default: float = float("nan")) -> float:
        """A value as a float (``default`` when absent or empty)."""
        v = self.values.get(key, "")
        try:
            return float(v) if v != "" else default
        except ValueError:
            return default


Callback = Callable[[str, Any], None]


class RobotClient:
    """A planner session with the robot server (module docstring).

    Args:
        link: the link settings (endpoint, prefix, timeouts).
        user, password: the identity to authenticate with.
        heartbeat_period: seconds between heartbeats (well below the server's watchdog).
        on_sample: called as ``on_sample(kind, sample)`` for every received ``joint_states``, ``wrist_pose``,
            ``object_pose``, ``status`` or ``ack`` sample (Zenoh's threads: keep it short).
    """

    def __init__(
        self,
        link: LinkSettings,
        user: str,
        password: str,
        heartbeat_period: float = 0.05,
        on_sample: Callback | None = None,
    ) -> None:
        self.link = link
        self.keys = link.keys
        self._user, self._password = user, password
        self.heartbeat_period = heartbeat_period
        self.on_sample = on_sample
        self.session: Any = None
        self.token: str | None = None
        self.description: dict[str, Any] = {}
        self.joint_names: list[str] = []
        self._seq: dict[str, int] = {}  # per topic: the server checks the order per topic
        self._send_lock = threading.Lock()  # guards the counters; each topic's put order has its own lock
        self._topic_locks: dict[str, threading.Lock] = {}
        self._cond = threading.Condition()
        self._acks: dict[tuple[str, int], Ack] = {}
        self.rejections: list[Ack] = []
        self.joint_state: JointSample | None = None
        self.wrist_pose: PoseSample | None = None
        self.object_pose: PoseSample | None = None
        self.status: StatusSample | None = None
        self.last_received = float("nan")
        self._stop = threading.Event()
        self._heartbeat: threading.Thread | None = None
        self._subs: list[Any] = []

    # --- connection ----------------------------------------------------------------------------
    def connect(self) -> RobotClient:
        """Open the Zenoh client session and subscribe to the state topics.

        Raises:
            LinkError: no router at the endpoint, or the credentials were refused.
        """
        import zenoh

        try:
            self.session = zenoh.open(zenoh_config(client_config(self.link, self._user, self._password)))
        except zenoh.ZError as exc:
            first = str(exc).split(" at ")[0]
            raise LinkError(
                f"cannot connect to the robot server at {self.link.endpoint} as {self._user!r}: no server listening "
                f"there, or the credentials were refused ({first})"
            ) from None
        k = self.keys
        for key, fn in (
            (k.joint_states, self._on_joints),
            (k.wrist_pose, self._on_pose("wrist_pose")),
            (k.object_pose, self._on_pose("object_pose")),
            (k.status, self._on_status),
            (k.ack, self._on_ack),
        ):
            self._subs.append(self.session.declare_subscriber(key, fn))
        return self

    def close(self) -> None:
        """Stop the heartbeats and close the session."""
        self._stop.set()
        if self._heartbeat is not None:
            self._heartbeat.join(2.0)
        if self.session is not None:
            for s in self._subs:
                s.undeclare()
            self.session.close()
            self.session = None

    def __enter__(self) -> RobotClient:
        return self.connect() if self.session is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open_session(self, timeout: float | None = None) -> dict[str, Any]:
        """Ask the server for a new session (retiring any earlier one) and start the heartbeats.

        Returns:
            The server's description: ``session``, ``driver``, ``limits`` (see
            :meth:`hardware.safety.SafetyLimits.describe`), ``rates``, and the hand, object and finger it runs.

        Raises:
            LinkError: no reply within ``timeout`` s (default: the link's ``connect_timeout``), or a malformed one.
        """
        timeout = self.link.connect_timeout if timeout is None else timeout
        replies = self.session.get(self.keys.session, timeout=timeout)
        text = None
        for reply in replies:
            if reply.ok is not None:
                text = msgs.decode(reply.ok.payload.to_bytes(), "std_msgs/msg/String").data
                break
        if text is None:
            raise LinkError(
                f"the robot server at {self.link.endpoint} did not answer the session request on "
                f"{self.keys.session} within {timeout:g} s (is {self._user!r} the planner identity?)"
            )
        desc = json.loads(text)
        with self._send_lock:
            self.description = desc
            self.token = str(desc["session"])
            self._seq = {}
            self.joint_names = list(desc["limits"]["joint_names"])
        with self._cond:
            self._acks.clear()  # the new session's sequence numbers start again at 1: no old reply may match them
        self._put(self.keys.heartbeat, msgs.header(time.time()))  # the first, before any command of the session
        sent = time.monotonic()
        # A full garbage collection of a large heap (torch, meshes) holds the GIL for hundreds of milliseconds,
        # longer than the robot's watchdog: move what exists now out of the collector's reach.
        gc.freeze()
        if self._heartbeat is None:
            self._heartbeat = threading.Thread(target=self._beat, name="heartbeat", daemon=True)
            self._heartbeat.start()

        # The heartbeat and the first command travel on different keys, which the server may take in either order:
        # wait until its status reports a heartbeat it received after this session opened (the status's age of the
        # last heartbeat, taken back from the status's arrival, is no earlier than the first heartbeat's sending).
        def beating() -> bool:
            st = self.status
            return st is not None and st.received - st.number("heartbeat_age_ms") / 1000.0 >= sent
        if not self.wait(beating, timeout):
            raise LinkError(
                f"the robot server at {self.link.endpoint} reported no heartbeat of the new session "
                f"within {timeout:g} s"
            )
        return desc

    # --- sending -------------------------------------------------------------------------------
    def _topic_lock(self, topic: str) -> threading.Lock:
        with self._send_lock:
            return self._topic_locks.setdefault(topic, threading.Lock())

    def _put(self, key: str, msg: Any, phase: str = "", motion: str = "") -> int:
        import zenoh

        if self.token is None:
            raise LinkError("no session: call open_session() first")
        topic = self.keys.topic(key)
        urgent = topic == "heartbeat"  # its own priority queue: never stuck behind a backlog of commands
        with self._topic_lock(topic):
            with self._send_lock:
                seq = self._seq[topic] = self._seq.get(topic, 0) + 1
            env = msgs.Envelope(self.token, seq, phase, motion)
            self.session.put(
                key, msgs.encode(msg), attachment=env.encode(), express=urgent,
                priority=zenoh.Priority.REAL_TIME if urgent else zenoh.Priority.DATA,
                congestion_control=zenoh.CongestionControl.DROP if urgent else zenoh.CongestionControl.BLOCK,
            )
            return seq

    def send_raw(
        self, topic: str, payload: bytes, attachment: Callable[[msgs.Envelope], bytes | None] | bytes | None
    ) -> int:
        """Put pre-encoded ``payload`` bytes on ``topic`` (e.g. a replay, or a test's malformed message).

        ``attachment``: the bytes to attach, or a function of the next envelope of the session (its sequence
        number is taken either way, so the message keeps its place in the session's order). Returns that seq.
        """
        import zenoh

        with self._topic_lock(topic):
            with self._send_lock:
                seq = self._seq[topic] = self._seq.get(topic, 0) + 1
            env = msgs.Envelope(self.token or "0" * 16, seq)
            att = attachment(env) if callable(attachment) else attachment
            self.session.put(
                self.keys.key(topic), payload, attachment=att, congestion_control=zenoh.CongestionControl.BLOCK
            )
            return seq

    def _beat(self) -> None:
        while not self._stop.wait(self.heartbeat_period):
            if self.token is not None and self.session is not None:
                self._put(self.keys.heartbeat, msgs.header(time.time()))

    def send_hand(self, positions: np.ndarray, times: np.ndarray, phase: str) -> int:
        """Send a hand trajectory: waypoints ``positions`` (P, n) rad in the session's joint order, ``times`` (P,) s.

        Returns:
            Its sequence number (to wait for its ack).
        """
        msg = msgs.joint_trajectory(self.joint_names, np.atleast_2d(positions), np.atleast_1d(times), time.time())
        return self._put(self.keys.hand_trajectory, msg, phase)

    def send_wrist(self, poses: np.ndarray, times: np.ndarray, phase: str, motion: str = "linear") -> int:
        """Send a palm trajectory: ``poses`` (P, 4, 4) in the robot's frame at ``times`` (P,) s; motion linear/free."""
        frame = self.description.get("limits", {}).get("frame", "world")
        msg = msgs.wrist_trajectory(frame, np.reshape(poses, (-1, 4, 4)), np.atleast_1d(times), time.time())
        return self._put(self.keys.wrist_trajectory, msg, phase, motion)

    def clear_estop(self) -> int:
        """Clear the e-stop (only the current session of the planner identity may)."""
        return self._put(self.keys.estop_clear, msgs.empty_msg())

    def estop(self) -> None:
        """Engage the e-stop (no envelope: any permitted identity may stop the robot); real-time priority, express."""
        import zenoh

        self.session.put(
            self.keys.estop, msgs.encode(msgs.bool_msg(True)), priority=zenoh.Priority.REAL_TIME, express=True,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    # --- receiving -----------------------------------------------------------------------------
    def _notify(self, kind: str, sample: Any) -> None:
        with self._cond:
            self.last_received = sample.received
            self._cond.notify_all()
        if self.on_sample is not None:
            self.on_sample(kind, sample)

    def _on_joints(self, sample: Any) -> None:
        m = msgs.decode(sample.payload.to_bytes(), "sensor_msgs/msg/JointState")
        names = list(m.name)
        if self.joint_names and names != self.joint_names:
            order = [names.index(n) for n in self.joint_names]
        else:
            order = list(range(len(names)))
        s = JointSample(
            time.monotonic(),
            msgs.stamp_seconds(m.header.stamp),
            np.asarray(m.position)[order],
            np.asarray(m.velocity)[order],
            np.asarray(m.effort)[order],
        )
        self.joint_state = s
        self._notify("joint_states", s)

    def _on_pose(self, kind: str) -> Callable[[Any], None]:
        def handle(sample: Any) -> None:
            m = msgs.decode(sample.payload.to_bytes(), "geometry_msgs/msg/PoseStamped")
            stamp = msgs.stamp_seconds(m.header.stamp)
            s = PoseSample(time.monotonic(), stamp, m.header.frame_id, msgs.pose_matrix(m.pose))
            setattr(self, kind, s)
            self._notify(kind, s)

        return handle

    def _on_status(self, sample: Any) -> None:
        m = msgs.decode(sample.payload.to_bytes(), "diagnostic_msgs/msg/DiagnosticStatus")
        s = StatusSample(time.monotonic(), int(m.level), m.message, msgs.diagnostic_values(m))
        self.status = s
        self._notify("status", s)

    def _on_ack(self, sample: Any) -> None:
        m = msgs.decode(sample.payload.to_bytes(), "diagnostic_msgs/msg/DiagnosticStatus")
        values = msgs.diagnostic_values(m)
        seq = int(values["seq"]) if values.get("seq", "").isdigit() else None
        ack = Ack(m.name, seq, int(m.level) == msgs.OK, values.get("code", ""), m.message, values, time.monotonic())
        with self._cond:
            if seq is not None:
                self._acks[(m.name, seq)] = ack
            if not ack.accepted:
                self.rejections.append(ack)
        self._notify("ack", ack)

    def wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Wait until ``predicate()`` holds, re-checked at every received sample; False after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.05))
        return True

    def ack(self, topic: str, seq: int) -> Ack | None:
        """The reply to message ``seq`` on ``topic``, if it arrived."""
        with self._cond:
            return self._acks.get((topic, seq))

    def wait_ack(self, topic: str, seq: int, timeout: float) -> Ack:
        """The reply to message ``seq`` on ``topic``.

        Raises:
            LinkError: none within ``timeout`` s.
        """
        if not self.wait(lambda: (topic, seq) in self._acks, timeout):
            raise LinkError(f"no reply from the robot server to {topic} seq {seq} within {timeout:g} s")
        return self._acks[(topic, seq)]

    def link_age(self) -> float:
        """Seconds since the last sample from the server (inf before any)."""
        last = self.last_received
        return float("inf") if last != last else time.monotonic() - last
