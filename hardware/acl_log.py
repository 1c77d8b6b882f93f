"""Counting the messages the router's access control drops.

Zenoh 1.10 drops a denied message silently and exposes no counter of denials (its
admin space ``router/metrics`` holds only the build info). What it does do is log
every access-control decision at trace level, to the process's stdout::

    <zid> on Interface(lo)+Username(observer)+Transport(Tcp)+<zid> is unauthorized to Put (ingress) on <key>
    Msg intercepted!

(a decision already cached for a key reads ``Using cached result: <zid> is ...``).
:class:`AclDenialCounter` turns that trace into counts: it points file descriptor 1
at a pipe before Zenoh starts logging, parses every line in a thread, and counts a
denial when a thread's "Msg intercepted!" follows its "unauthorized ... (ingress)"
decision (decisions are also logged when permissions are cached for a new key, for
every kind of message: those are not drops). Every other line goes on to the
original stdout (Python's ``sys.stdout`` keeps writing there directly). The format
is Zenoh 1.10.2's (pinned); if it changes the counter sees no denials, which the
access test (tests/test_hardware_access.py) catches.

A Zenoh client only sends a declared publisher's messages once the router has told
it of a matching subscriber, and the rules deny that to unauthorised sessions: the
denials counted here are the messages such sessions send anyway (``session.put``).
"""

from __future__ import annotations

import os
import re
import sys
import threading
from collections import Counter

#: The log filter: warnings from Zenoh, and every decision of the routing interceptors.
LOG_FILTER = "warn,zenoh::net::routing::interceptor=trace"
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_THREAD = re.compile(r"ThreadId\((\d+)\)")
_DECISION = re.compile(
    r"(?:Using cached result: )?(?P<zid>[0-9a-f]+)(?: on (?P<subject>\S+))? is (?P<verdict>authorized|unauthorized) "
    r"to (?P<kind>.+?) \((?P<flow>ingress|egress)\) on (?P<key>\S+)"
)
_USERNAME = re.compile(r"Username\(([^)]*)\)")
_INTERCEPTOR = "zenoh::net::routing::interceptor"


class AclDenialCounter:
    """Counts of the router's access-control denials, read from Zenoh's trace log (see the module docstring).

    Attributes:
        denied: Counter of (user, message kind, key) -> denials (ingress only: what a session tried to send).
    """

    def __init__(self) -> None:
        self.denied: Counter[tuple[str, str, str]] = Counter()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._out = -1

    def install(self) -> None:
        """Redirect fd 1 through the counter and start Zenoh's logging (call once, before ``zenoh.open``)."""
        import zenoh

        assert self._thread is None, "installed twice"
        sys.stdout.flush()
        self._out = os.dup(1)
        read_fd, write_fd = os.pipe()
        os.dup2(write_fd, 1)
        os.close(write_fd)
        sys.stdout = os.fdopen(os.dup(self._out), "w", buffering=1)
        self._thread = threading.Thread(target=self._pump, args=(read_fd,), name="acl-log", daemon=True)
        self._thread.start()
        # RUST_LOG, when set, wins over the level given here: add the access-control target to it.
        if os.environ.get("RUST_LOG"):
            os.environ["RUST_LOG"] = os.environ["RUST_LOG"] + f",{_INTERCEPTOR}=trace"
        zenoh.init_log_from_env_or(LOG_FILTER)

    def _pump(self, fd: int) -> None:
        users: dict[str, str] = {}  # zid -> user name, from decisions that name the subject
        last: dict[str, tuple[str, str, str] | None] = {}  # thread -> its last ingress denial decision
        with os.fdopen(fd, "rb", buffering=0) as pipe:
            pending = b""
            while True:
                chunk = pipe.read(65536)
                if not chunk:
                    return
                pending += chunk
                *lines, pending = pending.split(b"\n")
                passthrough = []
                for raw in lines:
                    line = _ANSI.sub("", raw.decode("utf-8", "replace"))
                    if _INTERCEPTOR not in line:
                        passthrough.append(raw + b"\n")
                        continue
                    t = _THREAD.search(line)
                    thread = t.group(1) if t else ""
                    m = _DECISION.search(line)
                    if m is not None:
                        u = _USERNAME.search(m.group("subject") or "")
                        if u is not None:
                            users[m.group("zid")] = u.group(1)
                        denied = m.group("verdict") == "unauthorized" and m.group("flow") == "ingress"
                        user = users.get(m.group("zid"), m.group("zid"))
                        last[thread] = (user, m.group("kind"), m.group("key")) if denied else None
                    elif "Msg intercepted" in line:
                        hit = last.pop(thread, None)
                        if hit is not None:
                            with self._lock:
                                self.denied[hit] += 1
                    elif " WARN " in line or " ERROR " in line:
                        passthrough.append(raw + b"\n")
                if passthrough:
                    os.write(self._out, b"".join(passthrough))

    def total(self) -> int:
        """All ingress denials so far."""
        with self._lock:
            return sum(self.denied.values())

    def by_user(self) -> dict[str, int]:
        """Ingress denials per user name."""
        with self._lock:
            out: Counter[str] = Counter()
            for (user, _, _), n in self.denied.items():
                out[user] += n
            return dict(out)
