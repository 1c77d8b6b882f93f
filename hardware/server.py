"""The robot-side server: the Zenoh router, the safety layer, setpoint execution and the driver loop.

One process (``python -m hardware.robot``, :mod:`hardware.robot`) runs:

- the Zenoh router of the link (:func:`hardware.link.router_config`: one listener,
  authentication, access control), with the server's subscribers and the session
  queryable in the router's own session;
- message callbacks (Zenoh's threads): every message passes the
  :class:`hardware.safety.SafetyLayer`; an accepted trajectory becomes the active
  setpoint path of its channel (hand or wrist), every command and every rejection
  gets a reply on ``ack``;
- the control loop (the main thread, ``rates.control`` Hz): the watchdog, setpoints
  sampled from the active paths (frozen while holding), the driver's update, and the
  state topics at ``rates.state`` Hz and ``status`` at ``rates.status`` Hz (at once
  on a change of mode).

A new trajectory on a channel whose previous one is still running is rejected
(``busy``): trajectories run rest to rest, and preempting one mid-motion would step
its velocity. Holding (watchdog, e-stop, a new session) freezes both setpoints where
they are; the driver's servos bring the robot to rest there.

Modes (status): ``idle``, ``moving``, ``hold`` (watchdog; a new session clears it),
``estop`` (latched; ``estop_clear`` from the current session clears it).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hardware import messages as msgs
from hardware.acl_log import AclDenialCounter
from hardware.driver import Driver
from hardware.link import LinkSettings, router_config, zenoh_config
from hardware.safety import HandCommand, Rejected, SafetyLayer, SafetyLimits, WristCommand
from stages.errors import ConfigError
from stages.params import get_float, reject_unknown


@dataclass(frozen=True)
class ServerRates:
    """Loop and publication rates, Hz (config group ``rates``)."""

    control: float = 200.0
    state: float = 100.0
    status: float = 20.0

    @classmethod
    def from_config(cls, cfg: dict[str, Any]) -> ServerRates:
        reject_unknown(cfg, {"control", "state", "status"}, "rates")
        values = {k: get_float(cfg, k, "rates", 1.0, 2000.0) for k in ("control", "state", "status")}
        if values["state"] > values["control"] or values["status"] > values["control"]:
            raise ConfigError("rates: state and status must not exceed the control rate")
        return cls(**values)


@dataclass
class _Active:
    """A running trajectory: started at ``t0`` (monotonic s)."""

    t0: float
    command: HandCommand | WristCommand


class RobotServer:
    """The server (module docstring) of ``driver`` on the link ``link``.

    Args:
        link: connection settings (endpoint, credentials, identities, prefix).
        limits: the safety limits (joint order = the driver's).
        driver: the robot.
        rates: loop and publication rates.
        acl: the counter of the router's access-control denials (installed before the router starts), or None.
        describe: extra facts for the session reply (hand, object, ...).
    """

    def __init__(
        self,
        link: LinkSettings,
        limits: SafetyLimits,
        driver: Driver,
        rates: ServerRates,
        acl: AclDenialCounter | None = None,
        describe: dict[str, Any] | None = None,
    ) -> None:
        assert tuple(limits.joint_names) == tuple(driver.joint_names)
        self.link, self.keys, self.limits, self.driver, self.rates = link, link.keys, limits, driver, rates
        self.acl = acl
        self.describe = dict(describe or {})
        self.safety = SafetyLayer(limits)
        self.lock = threading.RLock()  # safety state and setpoints
        self.driver_lock = threading.Lock()  # the driver is not thread-safe: the loop and status publishers share it
        state = driver.read()  # the setpoints start where the robot is
        self.q_ref = state.q.copy()
        self.T_ref = state.T_world_palm.copy()
        self.hand: _Active | None = None
        self.wrist: _Active | None = None
        self.hand_seq = 0
        self.wrist_seq = 0
        self.mode = "idle"
        self._status_now = threading.Event()
        self._stop = threading.Event()
        self.session: Any = None
        self._declared: list[Any] = []

    # --- lifecycle -------------------------------------------------------------------------------
    def open(self) -> None:
        """Start the router and declare the server's subscribers, queryable and publishers."""
        import zenoh

        self.session = zenoh.open(zenoh_config(router_config(self.link)))
        k = self.keys
        handlers: dict[str, Callable[[Any], None]] = {
            k.hand_trajectory: self._on_hand,
            k.wrist_trajectory: self._on_wrist,
            k.heartbeat: self._on_heartbeat,
            k.estop: self._on_estop,
            k.estop_clear: self._on_clear,
        }
        for key, fn in handlers.items():
            self._declared.append(self.session.declare_subscriber(key, fn))
        self._declared.append(self.session.declare_queryable(k.session, self._on_session))
        block = zenoh.CongestionControl.BLOCK
        self.pub = {
            "joint_states": self.session.declare_publisher(k.joint_states),
            "wrist/pose": self.session.declare_publisher(k.wrist_pose),
            "object_pose": self.session.declare_publisher(k.object_pose),
            "ack": self.session.declare_publisher(k.ack, congestion_control=block, express=True),
            "status": self.session.declare_publisher(k.status, congestion_control=block, express=True),
        }

    def stop(self) -> None:
        """Ask :meth:`run` to return."""
        self._stop.set()

    def close(self) -> None:
        """Close the Zenoh session and the driver."""
        if self.session is not None:
            for d in self._declared:
                d.undeclare()
            self.session.close()
            self.session = None
        self.driver.close()

    # --- acks and status -----------------------------------------------------------------------
    def _ack(self, topic: str, env: msgs.Envelope | None, error: Rejected | None, extra: dict[str, Any]) -> None:
        """Publish the reply to one message (never under the lock: a blocking put must not stall the watchdog)."""
        values: dict[str, Any] = {"seq": env.seq if env else "", "phase": env.phase if env else ""}
        values["code"] = error.code if error else "accepted"
        values.update(extra)
        msg = msgs.diagnostic(
            msgs.ERROR if error else msgs.OK, topic, error.reason if error else "accepted", values, self.driver.name
        )
        self.pub["ack"].put(msgs.encode(msg))

    def status_values(self, now: float) -> dict[str, Any]:
        """The status topic's values (under the lock)."""
        s = self.safety
        values: dict[str, Any] = {
            "mode": self.mode,
            "session_open": s.session is not None,
            "heartbeat_age_ms": "" if s.last_heartbeat is None else round(1000 * (now - s.last_heartbeat), 1),
            "hand_seq": self.hand_seq,
            "hand_active": self.hand is not None,
            "wrist_seq": self.wrist_seq,
            "wrist_active": self.wrist is not None,
            "accepted": s.accepted,
            "rejected": sum(s.rejected.values()),
        }
        for topic, seq in sorted(s.last_seq.items()):
            values[f"last_seq_{topic}"] = seq
        for code, n in sorted(s.rejected.items()):
            values[f"rejected_{code}"] = n
        if self.acl is not None:
            values["acl_denied"] = self.acl.total()
            for user, n in sorted(self.acl.by_user().items()):
                values[f"acl_denied_{user}"] = n
        with self.driver_lock:
            values.update(self.driver.diagnostics())
        return values

    def _publish_status(self, now: float) -> None:
        with self.lock:
            values = self.status_values(now)
            mode = self.mode
            reason = self.safety.estop_reason if mode == "estop" else self.safety.hold_reason if mode == "hold" else ""
        level = {"estop": msgs.ERROR, "hold": msgs.WARN}.get(mode, msgs.OK)
        msg = msgs.diagnostic(level, "status", f"{mode}: {reason}" if reason else mode, values, self.driver.name)
        self.pub["status"].put(msgs.encode(msg))

    # --- holding ------------------------------------------------------------------------------------
    def _sample(self, now: float) -> None:
        """Advance the setpoints along the active paths to ``now`` (under the lock)."""
        if self.hand is not None:
            t = now - self.hand.t0
            self.q_ref = self.hand.command.path.sample(t)[0]
            if t >= self.hand.command.path.duration:
                self.hand = None
        if self.wrist is not None:
            t = now - self.wrist.t0
            self.T_ref = self.wrist.command.path.sample(t)
            if t >= self.wrist.command.path.duration:
                self.wrist = None

    def _hold(self, now: float) -> None:
        """Freeze both setpoints where they are now (under the lock)."""
        self._sample(now)
        self.hand = None
        self.wrist = None
        self._update_mode()
        self._status_now.set()

    def _update_mode(self) -> None:
        if self.safety.estop:
            self.mode = "estop"
        elif self.safety.hold_reason:
            self.mode = "hold"
        elif self.hand is not None or self.wrist is not None:
            self.mode = "moving"
        else:
            self.mode = "idle"

    # --- callbacks ---------------------------------------------------------------------------------
    @staticmethod
    def _bytes(sample: Any) -> tuple[bytes, bytes | None]:
        att = sample.attachment
        return sample.payload.to_bytes(), (None if att is None else att.to_bytes())

    def _on_hand(self, sample: Any) -> None:
        self._command(sample, "hand/joint_trajectory")

    def _on_wrist(self, sample: Any) -> None:
        self._command(sample, "wrist/trajectory")

    def _command(self, sample: Any, topic: str) -> None:
        """A trajectory on ``topic``: checked, then the active path of its channel; replied to after the lock."""
        payload, att = self._bytes(sample)
        now = time.monotonic()
        hand = topic == "hand/joint_trajectory"
        with self.lock:
            self._sample(now)
            try:
                cmd: HandCommand | WristCommand = (
                    self.safety.hand(payload, att, self.q_ref) if hand else self.safety.wrist(payload, att, self.T_ref)
                )
                running = self.hand if hand else self.wrist
                if running is not None:
                    left = running.command.path.duration - (now - running.t0)
                    seq = self.hand_seq if hand else self.wrist_seq
                    raise Rejected("busy", f"{topic} seq {seq} still running ({left:.2f} s left)", cmd.envelope)
            except Rejected as exc:
                self.safety.rejected[exc.code] += 1
                reply: tuple[msgs.Envelope | None, Rejected | None, dict[str, Any]] = (exc.envelope, exc, {})
            else:
                if hand:
                    self.hand, self.hand_seq = _Active(now, cmd), cmd.envelope.seq
                else:
                    self.wrist, self.wrist_seq = _Active(now, cmd), cmd.envelope.seq
                self.safety.accepted += 1
                self._update_mode()
                reply = (cmd.envelope, None, {"duration_s": cmd.path.duration})
        self._ack(topic, *reply)

    def _on_heartbeat(self, sample: Any) -> None:
        payload, att = self._bytes(sample)
        with self.lock:
            try:
                self.safety.heartbeat(payload, att, time.monotonic())
                return
            except Rejected as exc:
                self.safety.rejected[exc.code] += 1
                error = exc
        self._ack("heartbeat", error.envelope, error, {})

    def _on_estop(self, sample: Any) -> None:
        payload, _ = self._bytes(sample)
        now = time.monotonic()
        with self.lock:
            try:
                self.safety.engage_estop(payload)
            except Rejected as exc:
                self.safety.rejected[exc.code] += 1
                error: Rejected | None = exc
            else:
                self._hold(now)
                self.safety.accepted += 1
                error = None
        self._ack("estop", None, error, {})
        if error is None:
            self._publish_status(now)

    def _on_clear(self, sample: Any) -> None:
        payload, att = self._bytes(sample)
        with self.lock:
            try:
                env = self.safety.clear_estop(payload, att)
            except Rejected as exc:
                self.safety.rejected[exc.code] += 1
                reply: tuple[msgs.Envelope | None, Rejected | None] = (exc.envelope, exc)
            else:
                self.safety.accepted += 1
                self._update_mode()
                reply = (env, None)
        self._ack("estop_clear", *reply, {})
        self._status_now.set()

    def _on_session(self, query: Any) -> None:
        now = time.monotonic()
        with self.lock:
            had = self.hand is not None or self.wrist is not None
            token = self.safety.open_session(now)
            if had:
                self._hold(now)  # a new session retires the old one's plan
            self._update_mode()
            reply = {
                "session": token,
                "driver": self.driver.name,
                "limits": self.limits.describe(),
                "rates": {"control": self.rates.control, "state": self.rates.state, "status": self.rates.status},
                **self.describe,
            }
        query.reply(self.keys.session, msgs.encode(msgs.string_msg(json.dumps(reply))))
        self._status_now.set()

    # --- the loop ------------------------------------------------------------------------------
    def run(self) -> None:
        """The control loop (module docstring) until :meth:`stop`."""
        period = 1.0 / self.rates.control
        state_every = 1.0 / self.rates.state
        status_every = 1.0 / self.rates.status
        next_tick = time.monotonic()
        next_state = next_status = next_tick
        names = list(self.driver.joint_names)
        while not self._stop.is_set():
            now = time.monotonic()
            with self.lock:
                if self.safety.tick(now) is not None:
                    self._hold(now)
                self._sample(now)
                self._update_mode()
                q, T = self.q_ref.copy(), self.T_ref.copy()
                free = self.wrist is not None and self.wrist.command.free
            with self.driver_lock:
                self.driver.command(q, T, free)
                self.driver.advance(now)
            if now >= next_state:
                next_state += state_every * max(1, int((now - next_state) / state_every) + 1)
                with self.driver_lock:
                    st = self.driver.read()
                    T_obj = self.driver.object_pose()
                stamp = time.time()
                self.pub["joint_states"].put(msgs.encode(msgs.joint_state(names, st.q, st.qd, st.effort, stamp)))
                self.pub["wrist/pose"].put(msgs.encode(msgs.pose_stamped(st.T_world_palm, self.driver.frame, stamp)))
                if T_obj is not None:
                    self.pub["object_pose"].put(msgs.encode(msgs.pose_stamped(T_obj, self.driver.frame, stamp)))
            if now >= next_status or self._status_now.is_set():
                self._status_now.clear()
                next_status = now + status_every
                self._publish_status(now)
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_tick = time.monotonic()  # behind: do not try to catch up with a burst

