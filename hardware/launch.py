"""Starting a robot server as its own process (tests, and the execute stage's twin), and loopback helpers.

:class:`RobotProcess` runs ``python -m hardware.robot --spec <file>`` with a composed
config, waits for its ready line and stops it (SIGTERM, then SIGKILL). Its output
is collected in a thread so the pipes never fill. :func:`ephemeral_credentials`
writes a fresh planner password for a twin that only this process talks to.
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hardware.link import LinkError
from hardware.robot import READY

PROJECT_ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (the OS picks it; a race with other processes is possible but rare)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def ephemeral_credentials(directory: Path, users: Sequence[str]) -> dict[str, Path]:
    """Random passwords for ``users``: the router's dictionary (``credentials``) and one secret file per user.

    Returns:
        {"credentials": dictionary path, <user>: that user's secret file}; files are mode 0600.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    passwords = {u: secrets.token_urlsafe(24) for u in users}
    out: dict[str, Path] = {}

    def write(path: Path, text: str) -> Path:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(text)
        return path

    out["credentials"] = write(directory / "credentials.txt", "".join(f"{u}:{p}\n" for u, p in passwords.items()))
    for u, p in passwords.items():
        out[u] = write(directory / f"{u}.secret", f"{u}:{p}\n")
    return out


def twin_spec(
    link: Mapping[str, Any],
    hand: Mapping[str, Any],
    obj: Mapping[str, Any],
    overrides: Sequence[str] = (),
    finger: str | None = None,
) -> dict[str, Any]:
    """The composed config of a twin server: conf/hardware/robot.yaml with ``overrides``, this ``hardware`` link
    mapping, and the hand and object config subtrees (``cfg["hand"]``, ``cfg["object"]`` of a composed config)."""
    from hardware.robot import compose_robot

    spec = compose_robot(list(overrides))
    spec.update(hardware=dict(link), hand=dict(hand), object=dict(obj), driver="sim")
    spec["functional_finger"] = finger
    return spec


class RobotProcess:
    """A running ``python -m hardware.robot`` process.

    Attributes:
        process: the Popen. lines: its output so far (stdout and stderr lines, in arrival order).
        ready_line: the line it printed once listening.
    """

    def __init__(self, process: subprocess.Popen[bytes]) -> None:
        self.process = process
        self.lines: list[str] = []
        self.ready_line = ""
        self._spec_path: Path | None = None
        self._ready = threading.Event()
        self._threads = [
            threading.Thread(target=self._pump, args=(process.stdout,), daemon=True),
            threading.Thread(target=self._pump, args=(process.stderr,), daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _pump(self, stream: Any) -> None:
        for raw in iter(stream.readline, b""):
            line = raw.decode("utf-8", "replace").rstrip("\n")
            self.lines.append(line)
            if line.startswith(READY):
                self.ready_line = line
                self._ready.set()

    @classmethod
    def start(
        cls,
        spec: Mapping[str, Any],
        timeout: float = 120.0,
        env: Mapping[str, str] | None = None,
        spec_dir: Path | None = None,
    ) -> RobotProcess:
        """Start the server of the composed config ``spec`` and wait until it listens.

        Raises:
            LinkError: the server exited or did not get ready within ``timeout`` s (with its last error line).
        """
        fd, path = tempfile.mkstemp(prefix="robot_spec_", suffix=".json", dir=spec_dir)
        with os.fdopen(fd, "w") as f:
            json.dump(spec, f)
        proc = subprocess.Popen(
            [sys.executable, "-m", "hardware.robot", "--spec", path],
            cwd=PROJECT_ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=None if env is None else {**os.environ, **env},
        )
        rp = cls(proc)
        rp._spec_path = Path(path)
        deadline = time.monotonic() + timeout
        while not rp._ready.wait(0.05):
            if proc.poll() is not None or time.monotonic() > deadline:
                rp.stop()
                errors = [ln for ln in rp.lines if ln.startswith("error:")]
                why = errors[-1] if errors else (rp.lines[-1] if rp.lines else "no output")
                state = f"exited with status {proc.returncode}" if proc.returncode is not None else "timed out"
                raise LinkError(f"the robot server {state} before it was ready: {why}")
        return rp

    @property
    def pid(self) -> int:
        return self.process.pid

    def output(self) -> str:
        return "\n".join(self.lines)

    def stop(self, timeout: float = 10.0) -> int:
        """SIGTERM, then SIGKILL after ``timeout`` s; returns the exit status."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        for t in self._threads:
            t.join(1.0)
        if self._spec_path is not None:
            self._spec_path.unlink(missing_ok=True)
        return int(self.process.returncode)
