"""The driver interface: what the robot server asks of a robot (or of its MuJoCo twin).

The server owns the setpoints: every control tick it hands the driver the hand's
joint setpoint and the palm's pose setpoint (already checked by the safety layer,
interpolated along the accepted trajectory, frozen while the robot holds) and asks
for the measured state. A driver for a real robot forwards the setpoints to the
robot's controllers (for example through the zenoh ROS 2 bridge) and reads its
joint states; :class:`hardware.twin.MujocoTwin` simulates them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class DriverState:
    """The measured robot state.

    Attributes:
        q: (n,) joint positions, rad (the driver's joint order). qd: (n,) rad/s. effort: (n,) N m.
        T_world_palm: (4, 4) palm body pose in the driver's world frame, metres.
    """

    q: np.ndarray
    qd: np.ndarray
    effort: np.ndarray
    T_world_palm: np.ndarray


class Driver(Protocol):
    """A robot behind the server.

    Attributes:
        name: the driver's name (reported in the status). joint_names: (n) hand joints.
        frame: the world frame of palm poses.
    """

    name: str
    joint_names: tuple[str, ...]
    frame: str

    def read(self) -> DriverState:
        """The latest measured state."""
        ...

    def command(self, q: np.ndarray, T_world_palm: np.ndarray, free: bool) -> None:
        """Set the joint setpoint (n,) rad and the palm setpoint (4, 4); ``free``: a free-space transit move."""
        ...

    def advance(self, now: float) -> None:
        """Bring the robot up to wall time ``now`` (s, monotonic); a real robot runs on its own and returns."""
        ...

    def object_pose(self) -> np.ndarray | None:
        """The tool's pose (4, 4) in the world frame if the driver knows it (a twin does), else None."""
        ...

    def diagnostics(self) -> dict[str, float | int | bool | str]:
        """Driver-specific figures for the status topic."""
        ...

    def close(self) -> None:
        """Release the robot."""
        ...
