"""The Zenoh link to a robot: messages, planner-side client, robot-side server with
its safety layer, and a MuJoCo twin that stands in for the robot.

Not implemented yet (issue 6); the package exists so the layout matches DESIGN.md.
"""
