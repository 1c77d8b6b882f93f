"""Malformed and unsafe robot-link messages, for the fuzz test and the benchmark (hardware/).

:func:`fuzz_messages` yields messages the robot server must reject, each with a reason: random
bytes, truncated CDR, trailing bytes, the wrong message type, NaN and huge joint values, wrong
joint names and counts, replays of an accepted message, bad envelopes, bad timing, too fast a
move, wrist trajectories outside the workspace, in another frame or with a bad quaternion,
oversize payloads, garbage heartbeats, e-stop clears from no session and e-stop payloads that
must not engage it. The kinds take turns, so any ``count`` covers them evenly.

Attachments are bytes, None (no attachment), or a function of the client's next
:class:`hardware.messages.Envelope` (a valid envelope of the session, or one made from it), as
:meth:`hardware.client.RobotClient.send_raw` takes them.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

import numpy as np

from hardware import messages as msgs
from hardware.messages import Envelope


def fuzz_messages(
    rng: np.random.Generator, names: list[str], q: np.ndarray, accepted: tuple[bytes, bytes], count: int
) -> Iterator[tuple[str, bytes, Any]]:
    """``count`` (topic, payload, attachment) messages, every one to be rejected (module docstring).

    Args:
        rng: the random source. names: (n) the hand's joint names. q: (n,) a joint vector within the limits, rad.
        accepted: (payload, attachment) of a hand trajectory the server accepted (replayed as is).
        count: how many messages.
    """
    n = len(names)
    env = lambda e: e.encode()  # noqa: E731 - a valid envelope of the session
    good = msgs.encode(msgs.joint_trajectory(names, q[None], np.array([1.0])))
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.3]
    wrist = msgs.encode(msgs.wrist_trajectory("world", T[None], np.array([2.0])))
    state = msgs.encode(msgs.joint_state(names, q, q, q, 0.0))
    kinds = [
        "random", "truncated", "trailing", "wrong_type", "nan", "huge", "names", "count", "replay", "envelope",
        "timing", "fast", "wrist", "oversize", "heartbeat", "clear", "estop",
    ]
    for k in range(count):
        kind = kinds[k % len(kinds)]
        if kind == "random":
            yield "hand/joint_trajectory", rng.bytes(int(rng.integers(0, 300))), env
        elif kind == "truncated":
            yield "hand/joint_trajectory", good[: int(rng.integers(0, len(good) - 1))], env
        elif kind == "trailing":
            yield "hand/joint_trajectory", good + rng.bytes(int(rng.integers(1, 9))), env
        elif kind == "wrong_type":
            yield ("hand/joint_trajectory", state, env) if k % 2 else ("wrist/trajectory", good, env)
        elif kind in ("nan", "huge"):
            bad = q.copy()
            values = [np.nan, np.inf, -np.inf] if kind == "nan" else [1e308, -1e6, 50.0]
            bad[int(rng.integers(n))] = values[k % 3]
            yield "hand/joint_trajectory", msgs.encode(msgs.joint_trajectory(names, bad[None], np.array([1.0]))), env
        elif kind == "names":
            wrong = list(names)
            wrong[int(rng.integers(1, n))] = ["thumb", "", names[0]][k % 3]  # unknown, empty, duplicate
            yield "hand/joint_trajectory", msgs.encode(msgs.joint_trajectory(wrong, q[None], np.array([1.0]))), env
        elif kind == "count":
            m = msgs.joint_trajectory(names, q[None], np.array([1.0]))
            m.points[0].positions = np.zeros(n + (1 if k % 2 else -1))
            yield "hand/joint_trajectory", msgs.encode(m), env
        elif kind == "replay":
            yield "hand/joint_trajectory", accepted[0], accepted[1]
        elif kind == "envelope":
            bad_envs = [None, b"{}", b"not json", json.dumps({"session": "f" * 16, "seq": 10**9}).encode(),
                        json.dumps({"session": "0" * 16, "seq": -1}).encode(), rng.bytes(40)]
            yield "hand/joint_trajectory", good, bad_envs[k % len(bad_envs)]
        elif kind == "timing":
            yield "hand/joint_trajectory", msgs.encode(
                msgs.joint_trajectory(names, np.stack([q, q]), np.array([[0.0, 1.0], [1.0, 0.5], [1.0, 99.0]][k % 3]))
            ), env
        elif kind == "fast":
            far = np.array(q)
            far[1] += 1.5
            yield "hand/joint_trajectory", msgs.encode(msgs.joint_trajectory(names, far[None], np.array([0.05]))), env
        elif kind == "wrist":
            Tb = T.copy()
            variant = k % 4
            if variant == 0:
                Tb[:3, 3] = [5.0, 0.0, 0.0]
            m = msgs.wrist_trajectory("world" if variant != 1 else "map", Tb[None], np.array([5.0]))
            if variant == 2:
                m.points[0].transforms[0].rotation.w = float(rng.choice([np.nan, 4.0, 0.0]))
            if variant == 3:  # a well-formed trajectory whose envelope lacks the motion kind
                yield "wrist/trajectory", wrist, env
            else:
                yield "wrist/trajectory", msgs.encode(m), lambda e: Envelope(e.session, e.seq, "", "linear").encode()
        elif kind == "oversize":
            yield "hand/joint_trajectory", good + b"\x00" * 70_000, env
        elif kind == "heartbeat":
            yield "heartbeat", rng.bytes(int(rng.integers(0, 20))), env
        elif kind == "clear":
            yield "estop_clear", msgs.encode(msgs.empty_msg()), b"{\"session\": 1}"
        else:  # estop payloads that must not engage it: false, and garbage of other lengths
            yield "estop", msgs.encode(msgs.bool_msg(False)) if k % 2 else rng.bytes(int(rng.integers(6, 40))), None


