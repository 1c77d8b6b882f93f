# @package _global_
# Primary config of the robot-side server: python -m hardware.robot +hand=<name> [+object=<name>] driver=sim
# Lengths metres, angles radians, times seconds.
defaults:
  - link@hardware
  - _self_

driver: sim                   # sim: the MuJoCo twin (hardware/twin.py; needs +object=<name>)
functional_finger: null       # twin: the finger whose press is measured (null: the object's role mapped by the hand)

rates:                        # Hz
  control: 200                # setpoint interpolation, watchdog and driver update
  state: 100                  # joint_states, wrist/pose, object_pose
  status: 20                  # status (and at once on a change of mode)

safety:                       # hardware/safety.py; joint position limits come from the hand model
  watchdog: 0.2               # s without a planner heartbeat -> hold position
  joint_velocity: 3.0         # rad/s, peak of every joint
  joint_acceleration: 30.0    # rad/s^2
  wrist_speed: 0.3            # m/s, palm
  wrist_angular_speed: 2.0    # rad/s
  wrist_acceleration: 2.0     # m/s^2
  wrist_angular_acceleration: 12.0  # rad/s^2
  workspace:                  # palm origin box, world frame
    lower: [-0.6, -0.6, -0.4]
    upper: [0.6, 0.6, 0.8]
  frame: world
  max_points: 1000            # waypoints per trajectory
  max_duration: 30.0          # s per trajectory
  max_payload: 65536          # bytes per message

twin:                         # the MuJoCo twin driver (hardware/twin.py)
  timestep: 0.002
  home_position: [0.0, 0.0, 0.15]   # palm start above the top centre of the tool's bounding box, world
  home_rpy: [3.141592653589793, 0.0, 0.0]
  release_contacts: 2         # hand bodies touching the tool before the fixture lets go
  region_tolerance: 0.005     # m, contacts on the functional part
  max_lag: 0.05               # s behind the wall clock before time is dropped
  cache_dir: outputs/cache    # convex decompositions (relative to the working directory)
  decomposition_threshold: 0.03
  max_hulls: 16
  max_hull_vertices: 64
  seed: 0
