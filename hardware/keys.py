"""The link's key space: topic-named Zenoh keys under one configurable prefix.

Every key is ``<prefix>/<topic>``, with ``<prefix>`` a ROS 2 namespace without its
leading slash (letters, digits, ``_`` and ``/``-separated segments). The zenoh ROS 2
bridge (``zenoh-bridge-ros2dds``) maps the ROS 2 topic ``/<prefix>/<topic>`` to the
same key with the same CDR payload, so a ROS 2 node can read the robot's state and a
ROS 2 driver can stand behind the server. The message of each key is in
:data:`MESSAGE_TYPES`; hardware/README.md documents them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from stages.errors import ConfigError

#: A ROS 2 namespace without its leading slash: segments of [A-Za-z_][A-Za-z0-9_]*.
_PREFIX = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")

#: ROS 2 message type of each topic (relative to the prefix).
MESSAGE_TYPES: dict[str, str] = {
    "hand/joint_trajectory": "trajectory_msgs/msg/JointTrajectory",
    "wrist/trajectory": "trajectory_msgs/msg/MultiDOFJointTrajectory",
    "heartbeat": "std_msgs/msg/Header",
    "estop": "std_msgs/msg/Bool",
    "estop_clear": "std_msgs/msg/Empty",
    "session": "std_msgs/msg/String",
    "joint_states": "sensor_msgs/msg/JointState",
    "wrist/pose": "geometry_msgs/msg/PoseStamped",
    "object_pose": "geometry_msgs/msg/PoseStamped",
    "ack": "diagnostic_msgs/msg/DiagnosticStatus",
    "status": "diagnostic_msgs/msg/DiagnosticStatus",
}

#: Topics only the planner identity may publish (or query): the access-control rules enforce it.
PLANNER_TOPICS: tuple[str, ...] = ("hand/joint_trajectory", "wrist/trajectory", "heartbeat", "estop_clear", "session")
#: Topics the server publishes; any permitted identity may subscribe.
STATE_TOPICS: tuple[str, ...] = ("joint_states", "wrist/pose", "object_pose", "ack", "status")


def check_prefix(prefix: object) -> str:
    """``prefix`` validated as a ROS 2 namespace without its leading slash.

    Raises:
        ConfigError: not a string of ``/``-separated ROS 2 name segments (no wildcards, no leading slash).
    """
    if not isinstance(prefix, str) or not _PREFIX.match(prefix):
        raise ConfigError(
            f"hardware.prefix = {prefix!r}: expected a ROS 2 namespace without the leading slash, "
            "e.g. 'funcgrasp/robot' (segments of letters, digits and _)"
        )
    return prefix


@dataclass(frozen=True)
class KeySpace:
    """The Zenoh keys of one robot (all ``<prefix>/<topic>``, see :data:`MESSAGE_TYPES`)."""

    prefix: str

    def __post_init__(self) -> None:
        check_prefix(self.prefix)

    def key(self, topic: str) -> str:
        """The key of ``topic`` (one of :data:`MESSAGE_TYPES`)."""
        assert topic in MESSAGE_TYPES, topic
        return f"{self.prefix}/{topic}"

    def topic(self, key: str) -> str:
        """The topic of a key of this space (the inverse of :meth:`key`)."""
        assert key.startswith(self.prefix + "/"), key
        return key[len(self.prefix) + 1 :]

    @property
    def hand_trajectory(self) -> str:
        return self.key("hand/joint_trajectory")

    @property
    def wrist_trajectory(self) -> str:
        return self.key("wrist/trajectory")

    @property
    def heartbeat(self) -> str:
        return self.key("heartbeat")

    @property
    def estop(self) -> str:
        return self.key("estop")

    @property
    def estop_clear(self) -> str:
        return self.key("estop_clear")

    @property
    def session(self) -> str:
        return self.key("session")

    @property
    def joint_states(self) -> str:
        return self.key("joint_states")

    @property
    def wrist_pose(self) -> str:
        return self.key("wrist/pose")

    @property
    def object_pose(self) -> str:
        return self.key("object_pose")

    @property
    def ack(self) -> str:
        return self.key("ack")

    @property
    def status(self) -> str:
        return self.key("status")
