"""The link's messages, trajectories and safety layer, without a network (hardware/messages.py,
hardware/trajectory.py, hardware/safety.py).

References are independent of the code under test: CDR bytes written out by hand from the
OMG CDR rules, minimum-jerk peaks against finite differences of densely sampled setpoints,
and limit checks against hand-computed numbers.
"""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hardware import messages as msgs
from hardware.keys import MESSAGE_TYPES, KeySpace, check_prefix
from hardware.messages import DecodeError, Envelope
from hardware.safety import FIRST_HEARTBEAT_GRACE, REJECTION_CODES, Rejected, SafetyLayer, SafetyLimits
from hardware.trajectory import PEAK_ACCELERATION, PEAK_SPEED, JointPath, PosePath, segment_duration
from stages.errors import ConfigError

NAMES = ("a", "b", "c")


def limits(**kw: object) -> SafetyLimits:
    base = dict(
        joint_names=NAMES,
        q_lower=np.array([-1.0, 0.0, 0.0]),
        q_upper=np.array([1.0, 1.5, 2.0]),
        joint_velocity=2.0,
        joint_acceleration=20.0,
        wrist_speed=0.3,
        wrist_angular_speed=2.0,
        wrist_acceleration=2.0,
        wrist_angular_acceleration=12.0,
        workspace_lower=np.array([-0.5, -0.5, -0.5]),
        workspace_upper=np.array([0.5, 0.5, 0.8]),
    )
    base.update(kw)
    return SafetyLimits(**base)  # type: ignore[arg-type]


def session(layer: SafetyLayer, now: float = 0.0) -> str:
    token = layer.open_session(now)
    layer.heartbeat(msgs.encode(msgs.header(now)), Envelope(token, 1).encode(), now)
    return token


def hand_msg(q: np.ndarray, t: np.ndarray, names: tuple[str, ...] = NAMES) -> bytes:
    return msgs.encode(msgs.joint_trajectory(list(names), np.atleast_2d(q), np.atleast_1d(t)))


def wrist_msg(T: np.ndarray, t: float, frame: str = "world") -> bytes:
    return msgs.encode(msgs.wrist_trajectory(frame, T[None], np.array([t])))


# ----------------------------------------------------------------------------------------------
# Messages


def test_cdr_matches_hand_written_bytes() -> None:
    # Encapsulation header CDR_LE (00 01 00 00), then the members aligned to their size from the body start.
    assert msgs.encode(msgs.bool_msg(True)) == b"\x00\x01\x00\x00\x01"
    stamp = msgs.header(12.5, "world")
    expected = b"\x00\x01\x00\x00" + struct.pack("<iI", 12, 500_000_000) + struct.pack("<I", 6) + b"world\x00"
    assert msgs.encode(stamp) == expected
    js = msgs.joint_state(["j"], np.array([0.25]), np.array([-1.0]), np.array([2.0]), 1.0)
    body = struct.pack("<iI", 1, 0) + struct.pack("<I", 1) + b"\x00"  # header: stamp, empty frame_id
    body += b"\x00" * 3 + struct.pack("<I", 1) + struct.pack("<I", 2) + b"j\x00"  # name: ["j"]
    body += b"\x00" * 2 + struct.pack("<I", 1) + struct.pack("<d", 0.25)  # position: count at 28, double at 32
    body += struct.pack("<I", 1) + b"\x00" * 4 + struct.pack("<d", -1.0)  # count at 40, double 8-aligned at 48
    body += struct.pack("<I", 1) + b"\x00" * 4 + struct.pack("<d", 2.0)
    assert msgs.encode(js) == b"\x00\x01\x00\x00" + body


def test_decode_round_trips_and_rejects_damage() -> None:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.3, -0.2, 1.1]).as_matrix()
    T[:3, 3] = [0.1, -0.2, 0.3]
    data = msgs.encode(msgs.pose_stamped(T, "world", 3.0))
    back = msgs.decode(data, MESSAGE_TYPES["wrist/pose"])
    assert np.allclose(msgs.pose_matrix(back.pose), T, atol=1e-12)
    assert back.header.frame_id == "world"
    with pytest.raises(DecodeError, match="CDR"):
        msgs.decode(data[:-3], MESSAGE_TYPES["wrist/pose"])
    with pytest.raises(DecodeError, match="PoseStamped"):
        msgs.decode(data + b"\x00\x00\x00\x00", MESSAGE_TYPES["wrist/pose"])
    # Garbage in the alignment padding (body bytes 13..15, after the empty frame_id) decodes, but is not canonical.
    js = bytearray(msgs.encode(msgs.joint_state(["j"], np.zeros(1), np.zeros(1), np.zeros(1), 0.0)))
    js[4 + 13] = 0xAB
    with pytest.raises(DecodeError, match="canonical"):
        msgs.decode(bytes(js), MESSAGE_TYPES["joint_states"])
    with pytest.raises(DecodeError):
        msgs.decode(b"\x00\x01\x00\x00\xff\xff\xff\x7f", MESSAGE_TYPES["joint_states"])
    with pytest.raises(DecodeError, match="unit quaternion"):
        msgs.quaternion_matrix(0.0, 0.0, 0.0, 2.0)


def test_envelope_schema() -> None:
    env = Envelope("0123456789abcdef", 7, "lift", "linear")
    assert Envelope.decode(env.encode()) == env
    for bad in (
        None,
        b"\xff",
        b"[1]",
        json.dumps({"session": "0123456789abcdef", "seq": 0}).encode(),
        json.dumps({"session": "0123456789abcdef", "seq": True}).encode(),
        json.dumps({"session": "0123456789ABCDEF", "seq": 1}).encode(),
        json.dumps({"session": "0123456789abcdef", "seq": 1, "x": 1}).encode(),
        json.dumps({"session": "0123456789abcdef", "seq": 1, "motion": "fast"}).encode(),
        b" " * 600,
    ):
        with pytest.raises(DecodeError):
            Envelope.decode(bad)


def test_key_space() -> None:
    keys = KeySpace("lab/arm_1")
    assert keys.hand_trajectory == "lab/arm_1/hand/joint_trajectory"
    assert keys.topic(keys.status) == "status"
    for bad in ("/lab", "lab/", "lab/*", "lab//x", "1lab", "lab-1", 3):
        with pytest.raises(ConfigError):
            check_prefix(bad)


# ----------------------------------------------------------------------------------------------
# Trajectories


def test_min_jerk_peaks_match_finite_differences() -> None:
    path = JointPath(np.array([0.0, 0.4, 1.1]), np.array([[0.0, 1.0], [0.3, -0.5], [0.3, 0.2]]))
    t = np.linspace(0.0, 1.1, 110001)
    q = np.array([path.sample(x)[0] for x in t])
    v = np.gradient(q, t, axis=0)
    a = np.gradient(v, t, axis=0)
    for k, (lo, hi) in enumerate(((0.0, 0.4), (0.4, 1.1))):
        m = (t > lo + 1e-3) & (t < hi - 1e-3)
        assert np.allclose(np.abs(v[m]).max(0), path.peak_speed()[k], rtol=1e-4)
        assert np.allclose(np.abs(a[m]).max(0), path.peak_acceleration()[k], rtol=2e-3, atol=1e-5)
    # Analytic velocity of sample() against the finite difference, and rest at the waypoints.
    assert np.allclose(np.array([path.sample(x)[1] for x in t[1:-1:997]]), v[1:-1:997], atol=1e-4)
    assert np.allclose(path.sample(0.4)[1], 0.0) and np.allclose(path.sample(5.0)[0], [0.3, 0.2])
    T = segment_duration(0.5, speed=2.0, acceleration=20.0)
    assert pytest.approx(max(PEAK_SPEED * 0.5 / 2.0, np.sqrt(PEAK_ACCELERATION * 0.5 / 20.0))) == T


def test_pose_path_moves_straight_and_on_the_geodesic() -> None:
    A, B = np.eye(4), np.eye(4)
    B[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 1.2]).as_matrix()
    B[:3, 3] = [0.2, 0.0, -0.1]
    path = PosePath(np.array([0.0, 2.0]), np.stack([A, B]))
    mid = path.sample(1.0)
    assert np.allclose(mid[:3, 3], [0.1, 0.0, -0.05])
    assert Rotation.from_matrix(mid[:3, :3]).as_rotvec() == pytest.approx([0.0, 0.0, 0.6])
    v, w, a, alpha = path.peaks()
    assert v[0] == pytest.approx(PEAK_SPEED * np.hypot(0.2, 0.1) / 2.0)
    assert w[0] == pytest.approx(PEAK_SPEED * 1.2 / 2.0)
    assert alpha[0] == pytest.approx(PEAK_ACCELERATION * 1.2 / 4.0)


# ----------------------------------------------------------------------------------------------
# The safety layer


def test_accepts_a_trajectory_within_every_limit() -> None:
    layer = SafetyLayer(limits())
    token = session(layer)
    q0 = np.zeros(3)
    # Reordered joint names are fine; 0.5 rad in 1 s: peak 0.94 rad/s, 2.9 rad/s^2.
    cmd = layer.hand(hand_msg(np.array([0.5, 0.2, 0.0]), np.array([1.0]), ("b", "a", "c")), Envelope(token, 2).encode(), q0)
    assert np.allclose(cmd.path.positions[-1], [0.2, 0.5, 0.0])
    assert cmd.path.duration == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("q", "t", "names", "lim", "code", "words"),
    [
        ([0.0, 1.6, 0.0], 2.0, NAMES, {}, "joint_limit", "b = 1.6 rad"),
        ([0.0, 1.2, 0.0], 0.5, NAMES, {}, "velocity_limit", "peak 4.5 rad/s"),  # 15/8 * 1.2 / 0.5
        # 1.2 rad in 1 s: peak speed 2.25 (allowed 3), peak acceleration 10/sqrt(3) * 1.2 = 6.93 (allowed 6).
        ([0.0, 1.2, 0.0], 1.0, NAMES, {"joint_velocity": 3.0, "joint_acceleration": 6.0}, "acceleration_limit",
         "peak 6.928"),
        ([0.0, np.nan, 0.0], 1.0, NAMES, {}, "non_finite", "not finite"),
        ([0.0, 0.1, 0.0], 0.0, NAMES, {}, "timing", "expected > 0"),
        ([0.0, 0.1, 0.0], 31.0, NAMES, {}, "timing", "at most 30"),
        ([0.0, 0.1, 0.0], 1.0, ("a", "b", "x"), {}, "joint_names", "unknown ['x']"),
        ([0.0, 0.1, 0.0], 1.0, ("a", "a", "b"), {}, "joint_names", "missing ['c']"),
    ],
)
def test_rejects_limit_and_schema_violations(
    q: list[float], t: float, names: tuple[str, ...], lim: dict[str, float], code: str, words: str
) -> None:
    layer = SafetyLayer(limits(**lim))
    token = session(layer)
    with pytest.raises(Rejected) as err:
        layer.hand(hand_msg(np.array(q), np.array([t]), names), Envelope(token, 2).encode(), np.zeros(3))
    assert err.value.code == code and words in err.value.reason
    assert err.value.envelope is not None and err.value.envelope.seq == 2


def test_joint_count_and_waypoint_velocity() -> None:
    layer = SafetyLayer(limits())
    token = session(layer)
    msg = msgs.joint_trajectory(list(NAMES), np.zeros((1, 3)), np.array([1.0]))
    msg.points[0].positions = np.zeros(2)
    with pytest.raises(Rejected, match="2 positions: expected 3"):
        layer.hand(msgs.encode(msg), Envelope(token, 2).encode(), np.zeros(3))
    msg.points[0].positions = np.zeros(3)
    msg.points[0].velocities = np.array([0.0, 0.1, 0.0])
    with pytest.raises(Rejected, match="rest to rest"):
        layer.hand(msgs.encode(msg), Envelope(token, 3).encode(), np.zeros(3))


def test_sequence_numbers_and_sessions() -> None:
    layer = SafetyLayer(limits())
    token = session(layer)
    ok = hand_msg(np.zeros(3), np.array([0.5]))
    layer.hand(ok, Envelope(token, 5).encode(), np.zeros(3))
    for seq in (5, 4):  # a replay, then an older message
        with pytest.raises(Rejected) as err:
            layer.hand(ok, Envelope(token, seq).encode(), np.zeros(3))
        assert err.value.code == "replay"
    with pytest.raises(Rejected) as err:
        layer.hand(ok, Envelope("f" * 16, 9).encode(), np.zeros(3))
    assert err.value.code == "unknown_session"
    new = session(layer, 1.0)
    with pytest.raises(Rejected) as err:
        layer.hand(ok, Envelope(token, 99).encode(), np.zeros(3))
    assert err.value.code == "stale_session"
    layer.hand(ok, Envelope(new, 2).encode(), np.zeros(3))
    with pytest.raises(Rejected) as err:
        layer.hand(ok, None, np.zeros(3))
    assert err.value.code == "envelope"


def test_watchdog_trips_after_the_configured_gap_and_closes_the_session() -> None:
    layer = SafetyLayer(limits(watchdog=0.2))
    token = session(layer, 10.0)
    assert layer.tick(10.2) is None
    reason = layer.tick(10.2001)
    assert reason is not None and "no planner heartbeat for 200 ms" in reason and "holding" in reason
    with pytest.raises(Rejected) as err:
        layer.heartbeat(msgs.encode(msgs.header(0.0)), Envelope(token, 2).encode(), 10.3)
    assert err.value.code == "stale_session"
    # A session that never sends a heartbeat may not move, and trips after the grace time.
    other = layer.open_session(20.0)
    with pytest.raises(Rejected) as err:
        layer.hand(hand_msg(np.zeros(3), np.array([0.5])), Envelope(other, 1).encode(), np.zeros(3))
    assert err.value.code == "no_heartbeat"
    assert layer.tick(20.0 + FIRST_HEARTBEAT_GRACE) is None
    assert "after the session opened" in (layer.tick(20.0 + FIRST_HEARTBEAT_GRACE + 0.01) or "")


def test_estop_latches_until_the_session_clears_it() -> None:
    layer = SafetyLayer(limits())
    token = session(layer)
    with pytest.raises(Rejected, match="does not clear"):
        layer.engage_estop(msgs.encode(msgs.bool_msg(False)))
    layer.engage_estop(msgs.encode(msgs.bool_msg(True)))
    with pytest.raises(Rejected) as err:
        layer.hand(hand_msg(np.zeros(3), np.array([0.5])), Envelope(token, 2).encode(), np.zeros(3))
    assert err.value.code == "estop"
    with pytest.raises(Rejected) as err:
        layer.clear_estop(msgs.encode(msgs.empty_msg()), Envelope("0" * 16, 3).encode())
    assert err.value.code == "unknown_session" and layer.estop
    layer.clear_estop(msgs.encode(msgs.empty_msg()), Envelope(token, 3).encode())
    layer.hand(hand_msg(np.zeros(3), np.array([0.5])), Envelope(token, 4).encode(), np.zeros(3))


def test_wrist_checks() -> None:
    layer = SafetyLayer(limits())
    token = session(layer)
    T0 = np.eye(4)
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.0, 0.0]
    seq = iter(range(2, 100))

    def send(payload: bytes, motion: str = "linear") -> object:
        return layer.wrist(payload, Envelope(token, next(seq), "x", motion).encode(), T0)

    cmd = send(wrist_msg(T, 1.0), "free")
    assert cmd.free and cmd.path.duration == 1.0  # type: ignore[attr-defined]
    far = T.copy()
    far[:3, 3] = [0.0, 0.0, 0.9]
    cases = [
        (wrist_msg(T, 0.5), "velocity_limit"),  # 15/8 * 0.1 / 0.5 = 0.375 m/s > 0.3
        (wrist_msg(far, 10.0), "workspace"),
        (wrist_msg(T, 1.0, frame="base"), "frame"),
    ]
    spun = T.copy()
    spun[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 3.0]).as_matrix()
    cases.append((wrist_msg(spun, 2.0), "velocity_limit"))  # 15/8 * 3 / 2 = 2.81 rad/s > 2
    bad_q = msgs.wrist_trajectory("world", T[None], np.array([1.0]))
    bad_q.points[0].transforms[0].rotation.w = 3.0
    cases.append((msgs.encode(bad_q), "quaternion"))
    for payload, code in cases:
        with pytest.raises(Rejected) as err:
            send(payload)
        assert err.value.code == code, err.value.reason
    with pytest.raises(Rejected) as err:
        send(wrist_msg(T, 1.0), motion="")
    assert err.value.code == "envelope"
    assert set(REJECTION_CODES) >= {"workspace", "frame", "quaternion"}


def test_oversize_payloads_are_rejected_before_decoding() -> None:
    layer = SafetyLayer(limits(max_payload=1000))
    token = session(layer)
    with pytest.raises(Rejected) as err:
        layer.hand(b"\x00" * 1001, Envelope(token, 2).encode(), np.zeros(3))
    assert err.value.code == "oversize"


def test_limits_from_config() -> None:
    cfg = {
        "watchdog": 0.2, "joint_velocity": 3.0, "joint_acceleration": 30.0, "wrist_speed": 0.3,
        "wrist_angular_speed": 2.0, "wrist_acceleration": 2.0, "wrist_angular_acceleration": 12.0,
        "workspace": {"lower": [-1, -1, -1], "upper": [1, 1, 1]}, "frame": "world", "max_points": 10,
        "max_duration": 5.0, "max_payload": 4096,
    }
    lim = SafetyLimits.from_config(cfg, NAMES, np.zeros(3), np.ones(3))
    assert lim.watchdog == 0.2 and lim.max_points == 10
    with pytest.raises(ConfigError, match="safety.watchdog"):
        SafetyLimits.from_config({**cfg, "watchdog": -1}, NAMES, np.zeros(3), np.ones(3))
    with pytest.raises(ConfigError, match="lower"):
        SafetyLimits.from_config({**cfg, "workspace": {"lower": [1, 1, 1], "upper": [0, 0, 0]}}, NAMES, np.zeros(3),
                                 np.ones(3))
