"""The Zenoh link to a robot: messages, planner-side client, robot-side server with
its safety layer, and a MuJoCo twin that stands in for the robot.

- :mod:`hardware.keys`, :mod:`hardware.messages`: the key space and the ROS 2 messages (CDR);
- :mod:`hardware.client`: the planner side (used by :mod:`stages.execute`);
- :mod:`hardware.robot` (``python -m hardware.robot``), :mod:`hardware.server`,
  :mod:`hardware.safety`, :mod:`hardware.trajectory`: the robot side;
- :mod:`hardware.driver`, :mod:`hardware.twin`: the driver interface and the MuJoCo twin;
- :mod:`hardware.link`, :mod:`hardware.acl_log`, :mod:`hardware.launch`: Zenoh configuration,
  authentication and access control, starting a server process.

hardware/README.md documents the key space, every message and the safety checks.
"""
