hardware:
  prefix: funcgrasp/robot
  endpoint: tcp/127.0.0.1:7447
  allow_network: false
  credentials: null
  planner_user: planner
  planner_secret: null
  monitor_users: []
  connect_timeout: 3.0
stages: null
seed: 0
device: cpu
trace: true
functional_finger: null
outputs:
  figures: false
  recording: false
  animation: false
store:
  path: outputs/store
  branch: main
  tag: null
sample:
  points: 500
  surface_samples: 20000
  sdf_spacing: 0.0025
  sdf_margin: 0.03
reach:
  trials: 64
  iterations: 20
  roll_iterations: 15
  prune_after: 8
  prune_distance: 0.05
  position_tolerance: 0.003
  angle_tolerance_deg: 25.0
  meeting_radius: 0.01
  penetration_tolerance: 0.002
  orientation_weight: 0.001
  damping: 0.003
  max_step: 0.3
  batch_size: 65536
  neighbours: 6
cluster:
  min_cluster_size: 5
  min_samples: 3
  selection_epsilon: 0.0
  normal_scale: 0.03
  neighbours: 6
plan:
  steps: 490
  chains: 24
  attempts: 1
  extra_attempts: 4
  best_k: 5
  finish_k: 8
  rank: verified
  best_list: 20
  candidates: 3
  round_factor: 2.0
  resample_every: 20
  distinct_distance: 0.2
  weights: null
  omega: 0.1
  max_energy: 1000.0
  palm_score_gain: 10.0
  penetration_tolerance: 0.0015
  self_collision: true
  seed_from_reach: true
  free_functional_finger: true
  free_fingers: null
  refine_functional: true
  track_functional: 3
  approach_distance: 0.01
  close_step: 0.01
  touch: 0.0002
  contact_distance: 0.002
  friction: null
  cone_edges: 8
  functional_distance: 0.005
  functional_angle_deg: 30.0
  max_penetration: 0.002
  holding_retries: 16
  retry_spread: 0.3
  retry_shift: 0.004
  palm_first_retries: 16
  palm_first_distance: 0.04
  palm_first_shift: 0.008
  palm_first_near: 0.02
simulate:
  timestep: 0.002
  approach_time: 0.15
  pre_grasp_offset: 0.05
  close_time: 0.25
  settle_time: 0.2
  open_margin: 0.3
  squeeze: 0.4
  squeeze_distance: 0.005
  lift_height: 0.1
  lift_time: 1.0
  max_deviation: 0.02
  max_angle_deg: 15.0
  press_force: 1.0
  press_travel: 0.02
  press_time: 0.25
  press_max_deviation: 0.01
  region_tolerance: 0.005
  disturb_force: 4.0
  disturb_time: 0.2
  collapse_max_force: 30.0
  collapse_time: 0.5
  max_penetration: 0.005
  decomposition_threshold: 0.03
  max_hulls: 16
  max_hull_vertices: 256
  seed: 0
  workers: 1
execute:
  grasp: null
  start_twin: true
  twin_overrides: []
  approach_motion: linear
  pre_grasp_offset: 0.05
  open_margin: 1.0
  squeeze: 0.4
  lift_height: 0.1
  press_travel: 0.02
  joint_speed: 1.5
  joint_acceleration: 15.0
  wrist_speed: 0.25
  wrist_angular_speed: 1.0
  wrist_acceleration: 1.0
  wrist_angular_acceleration: 6.0
  joint_tolerance: 0.05
  wrist_tolerance: 0.01
  wrist_angle_tolerance: 0.05
  settle_speed: 0.1
  ack_timeout: 1.0
  goal_margin: 1.5
  link_timeout: 0.5
  heartbeat_period: 0.05
  press_force: 1.0
object:
  name: ycb_spray
  mesh:
    source: ycb
    id: 022_windex_bottle
  functional_part:
    box:
      center:
      - 0.028
      - 0.047
      - 0.23
      half_extents:
      - 0.013
      - 0.012
      - 0.018
  function_direction:
  - 0.0
  - -1.0
  - 0.0
  functional_point:
  - 0.028
  - 0.0511
  - 0.228
  functional_finger: index
  mass: 1.022
  friction: 0.6
hand:
  name: shadow_lite
  metadata: ${asset:data/hands/shadow_lite/grasp.yaml}
