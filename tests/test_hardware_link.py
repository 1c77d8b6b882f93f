"""The robot link over real Zenoh sessions on loopback, the server in its own process (hardware/).

One robot server (``python -m hardware.robot``: the MuJoCo twin of the Barrett hand with a
10 cm box) serves the module; the router listens on 127.0.0.1 at a free port with scouting
off. Three identities: ``planner`` (may command), ``observer`` (a monitor: watches the state
and may press the e-stop) and ``stranger`` (authenticated, no permission).

Measured and printed (``pytest -s``): the e-stop latency, the hold time after the planner
process is killed mid-trajectory, and the fuzz counts per rejection code.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hardware import messages as msgs
from hardware.client import RobotClient
from hardware.fuzz import fuzz_messages
from hardware.launch import PROJECT_ROOT, RobotProcess, ephemeral_credentials, free_port, twin_spec
from hardware.link import LinkError, LinkSettings, client_config, read_secret, zenoh_config
from hardware.messages import Envelope
from hardware.safety import REJECTION_CODES
from pipeline.config import compose

WATCHDOG = 0.2
HEARTBEAT = 0.05
FUZZ_MESSAGES = 10_000


class Robot:
    """The running server and how to reach it."""

    def __init__(self, process: RobotProcess, link: LinkSettings, secrets: dict[str, Path]) -> None:
        self.process, self.link, self.secrets = process, link, secrets

    def client(self, user: str = "planner", link: LinkSettings | None = None) -> RobotClient:
        u, p = read_secret(self.secrets[user])
        return RobotClient(link or self.link, u, p, heartbeat_period=HEARTBEAT).connect()


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Robot]:
    import trimesh

    tmp = tmp_path_factory.mktemp("robot")
    secrets = ephemeral_credentials(tmp / "creds", ["planner", "observer", "stranger"])
    box = tmp / "box.stl"
    trimesh.creation.box([0.1, 0.1, 0.1]).export(box)
    cfg = compose(["+object=custom", "+hand=barrett", f"object.mesh.path={box}",
                   "object.functional_part={box:{center:[0,0,0.05],half_extents:[0.03,0.03,0.005]}}",
                   "object.function_direction=[0,0,-1]", "object.functional_point=[0,0,0.05]"])
    link = LinkSettings.from_config({
        **compose_link(), "endpoint": f"tcp/127.0.0.1:{free_port()}", "credentials": str(secrets["credentials"]),
        "monitor_users": ["observer"], "planner_secret": str(secrets["planner"]),
    })
    spec = twin_spec(link.to_config(), cfg["hand"], cfg["object"], [f"twin.cache_dir={tmp / 'cache'}",
                     f"safety.watchdog={WATCHDOG}"])
    process = RobotProcess.start(spec, spec_dir=tmp)
    yield Robot(process, link, secrets)
    assert process.process.poll() is None, "the server died during the tests:\n" + process.output()[-3000:]
    process.stop()


def compose_link() -> dict[str, Any]:
    from hardware.robot import compose_robot

    return compose_robot([])["hardware"]


class Watch:
    """An observer's record of the state topics: (monotonic time, sample) lists."""

    def __init__(self) -> None:
        self.joints: list[Any] = []
        self.status: list[Any] = []
        self.acks: list[Any] = []

    def __call__(self, kind: str, sample: Any) -> None:
        {"joint_states": self.joints, "status": self.status, "ack": self.acks}.get(kind, []).append(sample)

    def first_status(self, mode: str, after: float) -> float:
        times = [s.received for s in self.status if s.received >= after and s.mode == mode]
        return times[0] if times else float("nan")

    def at_rest_from(self, after: float, speed: float = 0.05) -> float:
        """The first time after ``after`` from which every later joint sample has all |qd| < ``speed``."""
        later = [s for s in self.joints if s.received >= after]
        moving = [s.received for s in later if np.abs(s.qd).max() >= speed]
        rest = [s.received for s in later if not moving or s.received > moving[-1]]
        return rest[0] if rest else float("nan")


@contextmanager
def observer(robot: Robot) -> Iterator[tuple[RobotClient, Watch]]:
    """A monitor's client (no session) and its record of the state topics; closed on exit."""
    watch = Watch()
    u, p = read_secret(robot.secrets["observer"])
    with RobotClient(robot.link, u, p, on_sample=watch) as c:
        assert c.wait(lambda: c.joint_state is not None and c.status is not None, 5.0)
        yield c, watch


@contextmanager
def planner(robot: Robot, link: LinkSettings | None = None) -> Iterator[RobotClient]:
    """The planner's client with a fresh session (and the e-stop cleared); closed on exit."""
    with robot.client("planner", link) as c:
        c.open_session()
        assert c.wait(lambda: c.joint_state is not None and c.status is not None and c.status.mode != "hold", 5.0)
        if c.status.mode == "estop":
            assert c.wait_ack("estop_clear", c.clear_estop(), 2.0).accepted
        yield c


def setpoint_move(c: RobotClient, joint: str, delta: float) -> np.ndarray:
    """A target (n,) moving ``joint`` (a Barrett inner joint) by ``delta`` rad, outer joint coupled at 1/3."""
    names = c.joint_names
    q = np.clip(c.joint_state.q, c.description["limits"]["q_lower"], c.description["limits"]["q_upper"])
    i = names.index(joint)
    q[i] += delta
    q[names.index(joint.replace("inner", "outer"))] = q[i] / 3.0
    return q


# ----------------------------------------------------------------------------------------------
# Access


def test_no_or_wrong_credentials_cannot_connect(robot: Robot) -> None:
    import zenoh

    quick = LinkSettings.from_config({**robot.link.to_config(), "connect_timeout": 0.5})
    with pytest.raises(LinkError, match="credentials were refused"):
        RobotClient(quick, "planner", "not-the-password").connect()
    with pytest.raises(LinkError):
        RobotClient(quick, "nobody", "x").connect()
    cfg = client_config(quick, "planner", "x")
    del cfg["transport"]
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config(cfg))


def test_sessions_without_permission_cannot_command_and_are_counted(robot: Robot) -> None:
    with observer(robot) as (c, watch):
        before = dict(c.status.values)
        q0 = c.joint_state.q.copy()
        names = ["f1_spread", "f1_inner", "f1_outer", "f2_spread", "f2_inner", "f2_outer", "f3_inner", "f3_outer"]
        target = np.clip(q0, 0.0, None)
        target[1] += 1.0
        payload = msgs.encode(msgs.joint_trajectory(names, target[None], np.array([1.0])))
        sent = 0
        for user in ("observer", "stranger"):
            with robot.client(user) as other:
                for k in range(50):  # session.put: sent whether or not the router told it of a subscriber
                    env = Envelope("0123456789abcdef", k + 1).encode()
                    other.session.put(robot.link.keys.hand_trajectory, payload, attachment=env)
                    other.session.put(robot.link.keys.estop_clear, msgs.encode(msgs.empty_msg()), attachment=env)
                    sent += 2
                with pytest.raises(LinkError, match="did not answer the session request"):
                    other.open_session(timeout=0.5)
        time.sleep(0.5)
        after = c.status.values
        denied = int(after["acl_denied"]) - int(before.get("acl_denied", 0))
        print(f"\naccess: {sent} commands from observer and stranger: accepted "
              f"{int(after['accepted']) - int(before['accepted'])}, acks {len(watch.acks)}, dropped by the router's ACL "
              f"and counted {denied} (observer {after.get('acl_denied_observer')}, stranger {after.get('acl_denied_stranger')})")
        assert int(after["accepted"]) == int(before["accepted"])
        assert int(after["rejected"]) == int(before["rejected"])  # nothing reached the server's safety layer
        assert not watch.acks
        assert denied >= sent  # every put, plus the session queries
        assert np.abs(c.joint_state.q - q0).max() < 1e-3


# ----------------------------------------------------------------------------------------------
# E-stop and rejected commands


def test_estop_stops_motion_at_once(robot: Robot) -> None:
    with planner(robot) as c, observer(robot) as (obs, watch):
        ack = c.wait_ack("hand/joint_trajectory", c.send_hand(setpoint_move(c, "f1_inner", 1.5)[None], [2.0], "t"), 2.0)
        assert ack.accepted, ack.reason
        assert obs.wait(lambda: obs.joint_state is not None and np.abs(obs.joint_state.qd).max() > 0.3, 2.0)
        t0 = time.monotonic()
        obs.estop()  # a monitor may press it
        assert obs.wait(lambda: obs.status is not None and obs.status.mode == "estop", 2.0)
        time.sleep(0.5)
        t_status = watch.first_status("estop", t0) - t0
        t_rest = watch.at_rest_from(t0) - t0
        print(f"\ne-stop latency: status 'estop' after {1000 * t_status:.1f} ms, joints at rest (|qd| < 0.05 rad/s) "
              f"after {1000 * t_rest:.1f} ms (publish on {robot.link.keys.estop} to reception, same host)")
        assert t_status < 0.1 and t_rest < 0.4
        # Latched: the planner's next command is rejected until it clears the e-stop.
        ack = c.wait_ack("hand/joint_trajectory", c.send_hand(c.joint_state.q[None], [1.0], "t"), 2.0)
        assert not ack.accepted and ack.code == "estop"
        assert c.wait_ack("estop_clear", c.clear_estop(), 2.0).accepted


def test_rejected_commands_do_not_move_the_robot(robot: Robot) -> None:
    with planner(robot) as c, observer(robot) as (obs, watch):
        time.sleep(0.3)
        q0 = obs.joint_state.q.copy()
        over = setpoint_move(c, "f1_inner", 0.0)
        over[c.joint_names.index("f1_inner")] = 3.0  # limit 2.44 rad
        ack = c.wait_ack("hand/joint_trajectory", c.send_hand(over[None], [3.0], "t"), 2.0)
        assert (ack.accepted, ack.code) == (False, "joint_limit") and "f1_inner = 3 rad" in ack.reason
        fast = setpoint_move(c, "f1_inner", 1.0)
        ack = c.wait_ack("hand/joint_trajectory", c.send_hand(fast[None], [0.2], "t"), 2.0)
        assert (ack.accepted, ack.code) == (False, "velocity_limit")
        # A replay of a message the server accepted (a move to where the robot is) is rejected.
        payload = msgs.encode(msgs.joint_trajectory(c.joint_names, setpoint_move(c, "f1_inner", 0.0)[None], [0.3]))
        captured: list[bytes] = []

        def keep(env: Envelope) -> bytes:
            captured.append(env.encode())
            return captured[-1]

        first = c.send_raw("hand/joint_trajectory", payload, keep)
        assert c.wait_ack("hand/joint_trajectory", first, 2.0).accepted
        time.sleep(0.4)
        replay = Envelope.decode(captured[0]).seq
        c.send_raw("hand/joint_trajectory", payload, captured[0])
        assert c.wait(lambda: any(r.code == "replay" and r.seq == replay for r in c.rejections), 2.0)
        time.sleep(0.3)
        moved = max(np.abs(s.q - q0).max() for s in watch.joints)
        print(f"\nrejected commands: joint limit, velocity limit, replay; largest joint motion meanwhile {moved:.2e} rad")
        assert moved < 5e-3


# ----------------------------------------------------------------------------------------------
# Fuzzing


def replied(c: RobotClient, count: int) -> None:
    """Wait until the client has ``count`` rejections; the session must stay open meanwhile."""
    assert c.wait(lambda: len(c.rejections) >= count, 10.0), f"{len(c.rejections)}/{count} replies"
    assert c.status.mode != "hold", c.status.message


def test_fuzzed_and_malformed_messages_are_each_rejected_with_a_reason(robot: Robot) -> None:
    with planner(robot) as c, observer(robot) as (obs, watch):
        time.sleep(0.3)
        names = c.joint_names
        q = setpoint_move(c, "f1_inner", 0.0)
        payload = msgs.encode(msgs.joint_trajectory(names, q[None], np.array([0.3])))
        att: list[bytes] = []
        seq = c.send_raw("hand/joint_trajectory", payload, lambda e: att.append(e.encode()) or att[-1])
        assert c.wait_ack("hand/joint_trajectory", seq, 2.0).accepted
        time.sleep(0.4)
        q0 = obs.joint_state.q.copy()
        before = {k: int(v) for k, v in c.status.values.items() if k in ("accepted", "rejected")}
        n_before = len(c.rejections)
        rng = np.random.default_rng(0)
        t0 = time.monotonic()
        sent = 0
        for topic, data, attachment in fuzz_messages(rng, names, q, (payload, att[0]), FUZZ_MESSAGES):
            c.send_raw(topic, data, attachment)
            sent += 1
            if sent % 100 == 0:  # paced, so that the replies are checked as they come
                replied(c, n_before + sent)
        replied(c, n_before + sent)
        seconds = time.monotonic() - t0
        rejections = c.rejections[n_before:]
        codes = Counter(r.code for r in rejections)
        time.sleep(0.3)
        after = {k: int(v) for k, v in c.status.values.items() if k in ("accepted", "rejected")}
        lower, upper = np.array(c.description["limits"]["q_lower"]), np.array(c.description["limits"]["q_upper"])
        samples = [s for s in watch.joints if s.received >= t0]
        moved = max(np.abs(s.q - q0).max() for s in samples)
        outside = max(max(np.max(lower - s.q), np.max(s.q - upper)) for s in samples)
        print(f"\nfuzz: {sent} messages in {seconds:.1f} s, {len(rejections)} rejected, "
              f"{after['accepted'] - before['accepted']} accepted; by code: {dict(sorted(codes.items()))}; "
              f"largest joint motion {moved:.1e} rad, furthest outside a limit {max(outside, 0):.1e} rad")
        assert sent >= 10_000 and len(rejections) == sent, Counter((r.topic, r.code) for r in rejections)
        assert after["accepted"] == before["accepted"] and after["rejected"] - before["rejected"] == sent
        assert all(r.reason and r.code in REJECTION_CODES for r in rejections)
        assert {"malformed", "non_finite", "joint_limit", "joint_names", "joint_count", "replay", "envelope",
                "timing", "velocity_limit", "workspace", "frame", "quaternion", "oversize"} <= set(codes)
        assert moved < 5e-3 and outside < 0.01
        assert robot.process.process.poll() is None
        ack = c.wait_ack("hand/joint_trajectory", c.send_hand(q[None], [0.3], "after"), 2.0)
        assert ack.accepted, ack.reason  # still serving


# ----------------------------------------------------------------------------------------------
# Faults: the planner dies, the link is cut


PLANNER_SCRIPT = """
import json, sys, time
import numpy as np
from hardware.client import RobotClient
from hardware.link import LinkSettings, read_secret
link = LinkSettings.from_config(json.loads(sys.argv[1]))
user, password = read_secret(link.planner_secret)
c = RobotClient(link, user, password, heartbeat_period=float(sys.argv[2])).connect()
c.open_session()
c.wait(lambda: c.joint_state is not None and c.status is not None, 5.0)
names = c.joint_names
q = np.clip(c.joint_state.q, c.description["limits"]["q_lower"], c.description["limits"]["q_upper"])
i = names.index("f1_inner")
q[i] += 2.0
q[names.index("f1_outer")] = q[i] / 3.0
ack = c.wait_ack("hand/joint_trajectory", c.send_hand(q[None], [4.0], "slow"), 2.0)
print("moving" if ack.accepted else "rejected " + ack.reason, flush=True)
time.sleep(60)
"""


def test_planner_killed_mid_trajectory_robot_holds_within_the_watchdog(robot: Robot) -> None:
    with observer(robot) as (obs, watch):
        proc = subprocess.Popen(
            [sys.executable, "-c", PLANNER_SCRIPT, json.dumps(robot.link.to_config()), str(HEARTBEAT)],
            cwd=PROJECT_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        try:
            line = proc.stdout.readline().strip()  # type: ignore[union-attr]
            assert line == "moving", line + (proc.stderr.read() if proc.stderr else "")
            assert obs.wait(lambda: np.abs(obs.joint_state.qd).max() > 0.2, 3.0)
            time.sleep(0.3)  # mid-trajectory
            q_kill = obs.joint_state.q.copy()
            t_kill = time.monotonic()
            os.kill(proc.pid, signal.SIGKILL)
        finally:
            proc.kill()
            proc.wait()
        assert obs.wait(lambda: obs.status.mode == "hold", 2.0), obs.status.message
        time.sleep(0.6)
        t_hold = watch.first_status("hold", t_kill) - t_kill
        t_rest = watch.at_rest_from(t_kill) - t_kill
        final = obs.joint_state.q
        print(f"\nplanner killed: status 'hold' {1000 * t_hold:.0f} ms after the SIGKILL (watchdog {1000 * WATCHDOG:.0f} ms, "
              f"heartbeat every {1000 * HEARTBEAT:.0f} ms), joints at rest {1000 * t_rest:.0f} ms after it; "
              f"{obs.status.message}; travel after the kill {np.abs(final - q_kill).max():.3f} rad of the 2 rad move")
        assert WATCHDOG - HEARTBEAT - 0.03 < t_hold < WATCHDOG + HEARTBEAT + 0.1
        assert t_rest < WATCHDOG + HEARTBEAT + 0.4
        assert np.abs(final - q_kill).max() < 0.5  # it stopped mid-way instead of finishing the 2 rad move
        time.sleep(0.3)
        assert np.abs(obs.joint_state.q - final).max() < 5e-3  # and holds there


class TcpProxy:
    """A loopback TCP forwarder 127.0.0.1:port -> 127.0.0.1:target whose :meth:`cut` drops every connection and
    refuses new ones until :meth:`restore` (a cable pulled and plugged back in)."""

    def __init__(self, target: int, port: int) -> None:
        self.target, self.port = target, port
        self._lock = threading.Lock()
        self._conns: list[socket.socket] = []
        self._listener: socket.socket | None = None
        self.restore()

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
                upstream = socket.create_connection(("127.0.0.1", self.target))
            except OSError:
                return
            with self._lock:
                self._conns += [client, upstream]
            threading.Thread(target=self._pump, args=(client, upstream), daemon=True).start()

    @staticmethod
    def _pump(a: socket.socket, b: socket.socket) -> None:
        try:
            while True:
                ready, _, _ = select.select([a, b], [], [], 0.1)
                for s in ready:
                    data = s.recv(65536)
                    if not data:
                        return
                    (b if s is a else a).sendall(data)
        except OSError:
            return
        finally:
            a.close()
            b.close()

    def cut(self) -> None:
        with self._lock:
            if self._listener is not None:
                self._listener.shutdown(socket.SHUT_RDWR)  # wakes the accept() of its thread
                self._listener.close()
                self._listener = None
            for s in self._conns:
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)
            self._conns.clear()

    def restore(self) -> None:
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", self.port))
        listener.listen(8)
        self._listener = listener
        threading.Thread(target=self._accept, args=(listener,), daemon=True).start()


def test_link_cut_and_restored_the_planner_reports_and_never_resumes_the_stale_plan(robot: Robot) -> None:
    from stages.execute import ExecuteParams, Recorder, execute
    from stages.execution_plan import ExecutionPlan, Phase

    port = free_port()
    proxy = TcpProxy(int(robot.link.endpoint.rsplit(":", 1)[1]), port)
    link = LinkSettings.from_config({**robot.link.to_config(), "endpoint": f"tcp/127.0.0.1:{port}"})
    with observer(robot) as (obs, watch), planner(robot, link) as c:
        n = len(c.joint_names)
        targets = [setpoint_move(c, "f1_inner", d) for d in (1.0, 0.2, 1.2)]
        phases = tuple(Phase(f"p{k}", q, 1.5, None, 0.0, contact=np.zeros(n, dtype=bool)) for k, q in enumerate(targets))
        plan = ExecutionPlan(phases, np.eye(4), np.eye(4), np.zeros(3), np.zeros(n), tuple(c.joint_names))
        params = ExecuteParams(link_timeout=0.3, goal_margin=1.0)
        recorder = Recorder(time.monotonic())
        c.on_sample = recorder
        lines: list[str] = []
        cutter = threading.Timer(0.6, proxy.cut)
        cutter.start()
        t0 = time.monotonic()
        status, reasons, _, _, abort = execute(plan, c, params, recorder, lines.append)
        t_report = time.monotonic() - t0
        print("\nlink cut 0.6 s into phase p0: " + "; ".join(lines))
        assert status[0] in ("link_lost", "hold") and status[1:] == ["skipped", "skipped"], (status, reasons)
        assert abort and t_report < 0.6 + params.link_timeout + 0.5
        assert obs.wait(lambda: obs.status.mode == "hold", 2.0)
        q_held = obs.joint_state.q.copy()
        proxy.restore()
        assert c.wait(lambda: c.link_age() < 0.1, 10.0), "the client did not reconnect"
        t_back = time.monotonic() - t0
        # The old session's plan cannot resume: its next command is stale, and nothing moved.
        late = c.send_hand(targets[1][None], np.array([1.5]), "p1")
        ack = c.wait_ack("hand/joint_trajectory", late, 2.0)
        assert (ack.accepted, ack.code) == (False, "stale_session"), ack
        time.sleep(0.3)
        assert np.abs(obs.joint_state.q - q_held).max() < 5e-3
        assert [cmd[3] for cmd in recorder.commands] == [0]  # only phase p0 was ever sent
        # Reconnected: a new session (an explicit decision) commands again.
        c.open_session()
        ack = c.wait_ack("hand/joint_trajectory", c.send_hand(targets[1][None], np.array([1.5]), "new"), 2.0)
        print(f"link restored: the client reconnected {t_back:.2f} s after the start; the stale plan's command was "
              "rejected (stale_session); a new session's command was accepted")
        assert ack.accepted, ack.reason
        proxy.cut()
