"""Benchmark of the robot link: e-stop latency, watchdog hold, command round trip, state rate, fuzz throughput.

Setup: one robot server process (``python -m hardware.robot``, the MuJoCo twin of the Barrett hand holding a
10 cm box, as tests/test_hardware_link.py) listening on 127.0.0.1 at a free port, scouting off, with throwaway
credentials for a planner and a monitor (``observer``). Every figure is a median over ``--repeats`` (the round
trip: over every command of every repeat). Times are from this machine's monotonic clock, so every interval is
between two events seen by processes on the same host.

- **e-stop**: the monitor publishes ``estop`` while a joint moves at > 0.3 rad/s; latency to the first
  ``status`` saying ``estop`` (the robot's report) and to the joints at rest (every later sample below 0.05 rad/s).
- **watchdog hold**: a planner process (its own interpreter) starts a 1 rad, 2 s move and is SIGKILLed mid-way;
  time from the kill to the first ``status`` saying ``hold`` (the watchdog's setting is printed).
- **command round trip**: a hand trajectory to the current setpoint (``--commands`` per repeat, each waited for
  until its 20 ms trajectory has run): publish to its ``ack``.
- **state rate**: ``joint_states`` samples received per second over ``--window`` s, and the largest gap.
- **fuzz throughput**: ``--fuzz`` malformed and unsafe messages (:func:`hardware.fuzz.fuzz_messages`), sent in
  batches of 100 each waited for until every reply came: rejections per second (each must be rejected).

    python benchmarks/bench_hardware.py [--repeats 5] [--commands 50] [--fuzz 2000] [--window 2.0]
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from hardware import messages as msgs
from hardware.client import RobotClient
from hardware.fuzz import fuzz_messages
from hardware.launch import PROJECT_ROOT, RobotProcess, ephemeral_credentials, free_port, twin_spec
from hardware.link import LinkSettings, read_secret
from hardware.robot import compose_robot
from pipeline.cli_args import positive
from pipeline.config import compose

WATCHDOG = 0.2
HEARTBEAT = 0.05

PLANNER_SCRIPT = """
import json, sys, time
import numpy as np
from hardware.client import RobotClient
from hardware.link import LinkSettings, read_secret
link = LinkSettings.from_config(json.loads(sys.argv[1]))
user, password = read_secret(link.planner_secret)
c = RobotClient(link, user, password, heartbeat_period=float(sys.argv[2])).connect()
c.open_session()
c.wait(lambda: c.joint_state is not None and c.status is not None and c.status.mode != "hold", 5.0)
if c.status.mode == "estop":
    c.wait_ack("estop_clear", c.clear_estop(), 2.0)
names = c.joint_names
q = np.clip(c.joint_state.q, c.description["limits"]["q_lower"], c.description["limits"]["q_upper"])
i = names.index("f1_inner")
q[i] = 0.1 if q[i] > 0.6 else 1.1
q[names.index("f1_outer")] = q[i] / 3.0
ack = c.wait_ack("hand/joint_trajectory", c.send_hand(q[None], [2.0], "slow"), 2.0)
print("moving" if ack.accepted else "rejected " + ack.reason, flush=True)
time.sleep(60)
"""


class Watch:
    """A monitor's record of the state topics: the samples in arrival order."""

    def __init__(self) -> None:
        self.joints: list[Any] = []
        self.status: list[Any] = []

    def __call__(self, kind: str, sample: Any) -> None:
        if kind == "joint_states":
            self.joints.append(sample)
        elif kind == "status":
            self.status.append(sample)

    def first_status(self, mode: str, after: float) -> float:
        times = [s.received for s in list(self.status) if s.received >= after and s.mode == mode]
        return times[0] if times else float("nan")

    def at_rest_from(self, after: float, speed: float = 0.05) -> float:
        later = [s for s in list(self.joints) if s.received >= after]
        moving = [s.received for s in later if np.abs(s.qd).max() >= speed]
        rest = [s.received for s in later if not moving or s.received > moving[-1]]
        return rest[0] if rest else float("nan")


def start_server(tmp: Path) -> tuple[RobotProcess, LinkSettings, dict[str, Path]]:
    """The twin server (module docstring) and the planner's link settings."""
    secrets = ephemeral_credentials(tmp / "creds", ["planner", "observer"])
    box = tmp / "box.stl"
    trimesh.creation.box([0.1, 0.1, 0.1]).export(box)
    cfg = compose(["+object=custom", "+hand=barrett", f"object.mesh.path={box}",
                   "object.functional_part={box:{center:[0,0,0.05],half_extents:[0.03,0.03,0.005]}}",
                   "object.function_direction=[0,0,-1]", "object.functional_point=[0,0,0.05]"])
    link = LinkSettings.from_config({
        **compose_robot([])["hardware"], "endpoint": f"tcp/127.0.0.1:{free_port()}",
        "credentials": str(secrets["credentials"]), "monitor_users": ["observer"],
        "planner_secret": str(secrets["planner"]),
    })
    spec = twin_spec(link.to_config(), cfg["hand"], cfg["object"],
                     [f"twin.cache_dir={tmp / 'cache'}", f"safety.watchdog={WATCHDOG}"])
    return RobotProcess.start(spec, spec_dir=tmp), link, secrets


def client(link: LinkSettings, secret: Path, on_sample: Callable[[str, Any], None] | None = None) -> RobotClient:
    user, password = read_secret(secret)
    return RobotClient(link, user, password, heartbeat_period=HEARTBEAT, on_sample=on_sample).connect()


def ready(c: RobotClient) -> None:
    """Open a fresh session (clearing a hold) and clear a latched e-stop; returns once a status sample newer than
    both says neither."""
    t_open = time.monotonic()
    c.open_session()
    if not c.wait(lambda: c.joint_state is not None and c.status is not None and c.status.received > t_open
                  and c.status.mode != "hold", 5.0):
        raise SystemExit("error: the robot server sent no fresh state within 5 s of a new session")
    if c.status.mode == "estop":
        t_clear = time.monotonic()
        if not c.wait_ack("estop_clear", c.clear_estop(), 2.0).accepted:
            raise SystemExit("error: the e-stop could not be cleared")
        if not c.wait(lambda: c.status.received > t_clear and c.status.mode != "estop", 2.0):
            raise SystemExit(f"error: the robot still reports {c.status.message!r} after the e-stop was cleared")


def f1_target(c: RobotClient) -> np.ndarray:
    """A joint target (n,) moving the Barrett's f1 inner joint by about 1 rad (outer coupled at 1/3), within the
    range it moves freely in (it meets the box above 1.18 rad)."""
    names = c.joint_names
    q = np.clip(c.joint_state.q, c.description["limits"]["q_lower"], c.description["limits"]["q_upper"])
    i = names.index("f1_inner")
    q[i] = 0.1 if q[i] > 0.6 else 1.1
    q[names.index("f1_outer")] = q[i] / 3.0
    return q


def bench_estop(planner: RobotClient, monitor: RobotClient, watch: Watch) -> tuple[float, float]:
    """(s to the robot's ``estop`` status, s to the joints at rest) of one e-stop pressed mid-move."""
    ready(planner)
    ack = planner.wait_ack("hand/joint_trajectory", planner.send_hand(f1_target(planner)[None], [1.5], "move"), 2.0)
    if not ack.accepted:
        raise SystemExit(f"error: the move was rejected: {ack.reason}")
    if not monitor.wait(lambda: np.abs(monitor.joint_state.qd).max() > 0.3, 3.0):
        raise SystemExit(f"error: the joint did not start moving (robot {monitor.status.message!r}, joints "
                         f"{np.round(monitor.joint_state.q, 2).tolist()})")
    t0 = time.monotonic()
    monitor.estop()
    monitor.wait(lambda: monitor.status is not None and monitor.status.mode == "estop", 2.0)
    time.sleep(0.4)
    return watch.first_status("estop", t0) - t0, watch.at_rest_from(t0) - t0


def bench_watchdog(link: LinkSettings, monitor: RobotClient, watch: Watch) -> float:
    """s from a planner process's SIGKILL mid-move to the robot's ``hold`` status."""
    proc = subprocess.Popen(
        [sys.executable, "-c", PLANNER_SCRIPT, json.dumps(link.to_config()), str(HEARTBEAT)],
        cwd=PROJECT_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        line = proc.stdout.readline().strip() if proc.stdout else ""
        if line != "moving":
            raise SystemExit(f"error: the planner process did not start its move: {line or proc.stderr.read()}")
        monitor.wait(lambda: np.abs(monitor.joint_state.qd).max() > 0.2, 3.0)
        time.sleep(0.3)
        t_kill = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    monitor.wait(lambda: monitor.status is not None and monitor.status.mode == "hold", 2.0)
    time.sleep(0.2)
    return watch.first_status("hold", t_kill) - t_kill


def bench_round_trip(planner: RobotClient, commands: int) -> list[float]:
    """s from publishing each of ``commands`` hand trajectories to receiving its ack."""
    ready(planner)
    out = []
    for _ in range(commands):
        q = np.clip(planner.joint_state.q, planner.description["limits"]["q_lower"],
                    planner.description["limits"]["q_upper"])
        t0 = time.monotonic()
        seq = planner.send_hand(q[None], np.array([0.02]), "rtt")
        ack = planner.wait_ack("hand/joint_trajectory", seq, 2.0)
        out.append(ack.received - t0)
        if not ack.accepted:
            raise SystemExit(f"error: a round-trip command was rejected: {ack.reason}")
        time.sleep(0.03)  # the 20 ms trajectory has run: the next is not busy
    return out


def bench_state_rate(watch: Watch, window: float) -> tuple[float, float]:
    """(joint_states per second, largest gap s) received over ``window`` s."""
    t0 = time.monotonic()
    time.sleep(window)
    t = np.array([s.received for s in list(watch.joints) if t0 <= s.received <= t0 + window])
    if len(t) < 2:
        raise SystemExit(f"error: {len(t)} joint_states samples in {window:g} s")
    return (len(t) - 1) / float(t[-1] - t[0]), float(np.diff(t).max())


def bench_fuzz(planner: RobotClient, count: int, seed: int) -> tuple[float, int]:
    """(rejections per second, messages accepted) of ``count`` fuzzed messages."""
    ready(planner)
    names = planner.joint_names
    q = np.clip(planner.joint_state.q, planner.description["limits"]["q_lower"],
                planner.description["limits"]["q_upper"])
    payload = msgs.encode(msgs.joint_trajectory(names, q[None], np.array([0.05])))
    att: list[bytes] = []
    seq = planner.send_raw("hand/joint_trajectory", payload, lambda e: att.append(e.encode()) or att[-1])
    ack = planner.wait_ack("hand/joint_trajectory", seq, 2.0)
    if not ack.accepted:
        raise SystemExit(f"error: the reference command (replayed by the fuzzer) was rejected: {ack.reason}")
    time.sleep(0.1)
    before = int(planner.status.values["accepted"])
    rejected0 = int(planner.status.values["rejected"])
    n0 = len(planner.rejections)
    t0 = time.monotonic()
    sent = 0
    for topic, data, attachment in fuzz_messages(np.random.default_rng(seed), names, q, (payload, att[0]), count):
        planner.send_raw(topic, data, attachment)
        sent += 1
        answered = sent % 100 and sent < count or planner.wait(lambda n=sent: len(planner.rejections) - n0 >= n, 10.0)
        if not answered:
            raise SystemExit(f"error: {len(planner.rejections) - n0} of {sent} fuzzed messages were answered")
    seconds = time.monotonic() - t0
    # Every message processed by the server (its own counter), before the next session opens.
    if not planner.wait(lambda: int(planner.status.values["rejected"]) - rejected0 >= sent, 10.0):
        raise SystemExit(f"error: the server counted {int(planner.status.values['rejected']) - rejected0} of {sent} "
                         "fuzzed messages as rejected")
    return sent / seconds, int(planner.status.values["accepted"]) - before


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=positive(int), default=5)
    parser.add_argument("--commands", type=positive(int), default=50, help="round-trip commands per repeat")
    parser.add_argument("--fuzz", type=positive(int), default=2000, help="fuzzed messages per repeat")
    parser.add_argument("--window", type=positive(float), default=2.0, help="s of joint_states per state-rate repeat")
    args = parser.parse_args()
    print("$ python " + shlex.join(sys.argv), flush=True)  # the command, for pipeline.results
    for name in ("repeats", "commands", "fuzz"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} = {getattr(args, name)}: expected at least 1")
    if not args.window > 0:
        parser.error(f"--window = {args.window}: expected > 0 s")

    with tempfile.TemporaryDirectory(prefix="bench_hardware_") as tmp:
        process, link, secrets = start_server(Path(tmp))
        watch = Watch()
        monitor = client(link, secrets["observer"], watch)
        planner = client(link, secrets["planner"])
        try:
            monitor.wait(lambda: monitor.joint_state is not None and monitor.status is not None, 5.0)
            rows: list[tuple[str, list[float], str, float]] = []
            estop = [bench_estop(planner, monitor, watch) for _ in range(args.repeats)]
            rows.append(("e-stop -> status 'estop'", [e[0] for e in estop], "ms", 1000.0))
            rows.append(("e-stop -> joints at rest", [e[1] for e in estop], "ms", 1000.0))
            hold = [bench_watchdog(link, monitor, watch) for _ in range(args.repeats)]
            rows.append((f"planner killed -> 'hold' (watchdog {1000 * WATCHDOG:.0f} ms)", hold, "ms", 1000.0))
            rtt: list[float] = []
            for _ in range(args.repeats):
                rtt += bench_round_trip(planner, args.commands)
            rows.append(("command -> ack (round trip)", rtt, "ms", 1000.0))
            rates = [bench_state_rate(watch, args.window) for _ in range(args.repeats)]
            rows.append(("joint_states rate", [r[0] for r in rates], "Hz", 1.0))
            rows.append(("joint_states largest gap", [r[1] for r in rates], "ms", 1000.0))
            fuzz = [bench_fuzz(planner, args.fuzz, seed) for seed in range(args.repeats)]
            rows.append((f"fuzz: {args.fuzz} messages, rejected per s", [f[0] for f in fuzz], "msg/s", 1.0))
            accepted = sum(f[1] for f in fuzz)
        finally:
            planner.close()
            monitor.close()
            alive = process.process.poll() is None
            process.stop()
    print(f"robot server: MuJoCo twin (Barrett, 10 cm box) on {link.endpoint}, scouting off; control "
          f"{compose_robot([])['rates']['control']} Hz; heartbeat {1000 * HEARTBEAT:.0f} ms; {os.cpu_count()} CPUs")
    print(f"{'figure':<48} {'median':>9} {'min':>9} {'max':>9} {'unit':>5} {'n':>5}")
    for name, values, unit, scale in rows:
        v = np.asarray(values, dtype=np.float64) * scale
        print(f"{name:<48} {statistics.median(v):>9.1f} {v.min():>9.1f} {v.max():>9.1f} {unit:>5} {len(v):>5}")
    print(f"fuzzed messages accepted: {accepted} (expected 0); server alive to the end: {alive}")


if __name__ == "__main__":
    main()
