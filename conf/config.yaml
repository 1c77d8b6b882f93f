# Top-level config of `python -m pipeline`. Pick an object and a hand with
# +object=<name> +hand=<name> (conf/object/, conf/hand/); override any value
# with key=value. Lengths in metres, angles in radians.
defaults:
  - hardware/link@hardware  # the robot link of the execute stage (conf/hardware/link.yaml, hardware/README.md)
  - _self_

# Stages to run, in graph order (upstream stages are added); null = all but execute (it drives a robot).
stages: null
seed: 0
device: cpu                 # torch device of the batched stages: cpu or cuda
trace: true                 # replay the planner's state evaluation from TorchScript traces: the same grasps
                            # bit for bit, faster (false: plain Python, e.g. to debug it; not in the plan's
                            # cache key, so a stored plan is read back: use a fresh store.path)
functional_finger: null     # null: the object's role (index, thumb) mapped by the hand; or a finger name

outputs:                    # written into the run folder
  figures: true             # PNG heatmap figure (MuJoCo offscreen, MUJOCO_GL=egl)
  recording: true           # rerun .rrd recordings (heatmap; with simulate, the shown grasp's rollout; execute)
  animation: true           # with simulate, a GIF of the shown grasp's rollout

store:
  path: outputs/store       # Icechunk repository (relative to the working directory)
  branch: main
  tag: null                 # tag the final snapshot of this run

sample:
  points: 500               # N approach points (paper: 500)
  surface_samples: 20000    # dense surface samples for nearest-point queries
  sdf_spacing: 0.0025       # SDF grid cell, m
  sdf_margin: 0.03          # SDF grid margin around the mesh bounds, m

reach:                      # functional reachability IK (stages/reach.py)
  trials: 64                # palm rolls / IK restarts per point (paper: 5)
  iterations: 20            # damped least-squares iterations at the sampled palm roll
  roll_iterations: 15       # further iterations that also refine the roll
  prune_after: 8            # then trials farther than prune_distance stop (0: never)
  prune_distance: 0.05      # m
  position_tolerance: 0.003 # pad to functional point, m
  angle_tolerance_deg: 25.0 # pad normal to the function direction, degrees
  meeting_radius: 0.01      # the meeting point may slide this far over the functional part, m (0: the point)
  penetration_tolerance: 0.002  # allowed palm/finger collision-sphere depth, m
  orientation_weight: 0.001 # secondary pad-normal task weight, m/rad
  damping: 0.003            # damping of the position step, m
  max_step: 0.3             # largest DOF change per iteration, rad
  batch_size: 65536         # trials per tensor batch
  neighbours: 6             # approach points averaged per mesh vertex

cluster:                    # HDBSCAN refinement (stages/cluster.py)
  min_cluster_size: 5
  min_samples: 3
  selection_epsilon: 0.0    # m
  normal_scale: 0.03        # m per unit of outward normal in HDBSCAN's features (0: positions only)
  neighbours: 6

plan:                       # functional eigengrasp planner, GraspIt's annealer batched (stages/plan.py)
  steps: 490                # GraspIt step count; 70000 = the paper (40000 legal steps from k=30000); fewer
                            # compress the same temperature span (stride 70000/steps)
  chains: 24                # chains per attempt, advanced together (GraspIt: 1)
  attempts: 1               # planner attempts, batched; each returns best_k grasps
  extra_attempts: 4         # none of them functional: this many more, batched, once (0: off; Table I uses 0)
  best_k: 5                 # distinct grasps returned per attempt
  finish_k: 8               # distinct best states finished (auto-grasp, metrics) per attempt, >= best_k
  rank: verified            # verified: the attempt's functional grasps first; energy: lowest energy after closing (paper)
  best_list: 20             # GraspIt's best list per chain
  candidates: 3             # neighbours drawn per chain and round (GraspIt's redraws of illegal ones)
  round_factor: 2.0         # round budget: round_factor * legal steps per chain
  resample_every: 20        # rounds between resampling the worse half of the chains onto the better (0: off)
  distinct_distance: 0.2    # GraspIt's max(|dt| / object radius, 0.5 |d angle| / pi)
  weights: null             # {alpha, beta, gamma}; null = the hand's (paper: Shadow 0.75/0.2/0.05, Barrett 0.6/0.35/0.05)
  omega: 0.1                # palm energy: heatmap score threshold
  max_energy: 1000.0        # palm energy outside the region, mm equivalents
  palm_score_gain: 10.0     # palm energy: mm equivalents per unit heatmap score
  penetration_tolerance: 0.0015  # sphere depth allowed while planning, m (below max_penetration)
  self_collision: true      # spheres of different fingers must not overlap
  seed_from_reach: true     # chains start at the reach stage's placements in the refined region
  free_functional_finger: true  # the functional finger's own DOF are search variables (false: 6 + N)
  free_fingers: null        # holding fingers (names or roles) whose own DOF are search variables too, e.g. [th];
                            # null: the hand's (grasp.yaml free_fingers: the Shadow thumb, README "Freeing the
                            # thumb"); []: the eigengrasps drive every holding finger (GraspIt)
  refine_functional: true   # before closing, re-solve the functional finger onto the part (reach IK) where it is off it
  track_functional: 3       # pad IK iterations per evaluated state holding the functional finger on the part (0: off)
  approach_distance: 0.01   # before closing, move the hand along its approach axis up to this far until the palm touches, m
  close_step: 0.01          # auto-grasp step, rad (GraspIt)
  touch: 0.0002             # auto-grasp contact distance, m (GraspIt)
  contact_distance: 0.002   # a collision sphere this close to the surface after closing is a contact, m
  friction: null            # Coulomb coefficient of the epsilon / volume metrics; null: the object's
  cone_edges: 8             # friction-cone edges
  functional_distance: 0.005    # functional grasp: pad to the functional part, m
  functional_angle_deg: 30.0    # functional grasp: pad normal to t, degrees
  max_penetration: 0.002    # functional grasp: deepest penetration, m
  holding_retries: 16       # functional grasps without holding force closure: re-close from this many perturbed
                            # holding postures (DOF not driving the functional finger), keep the best (0: off)
  retry_spread: 0.3         # rad, half-width of those perturbations
  retry_shift: 0.004        # m: half the retries also move the palm up to this far per axis (and turn it up to 10x
                            # as many rad), re-solving the functional finger (0: off)
  palm_first_retries: 16    # functional grasps still without holding closure: re-grasp palm first (holding fingers
                            # open, palm moved onto the object, functional finger re-solved) from this many palm poses
  palm_first_distance: 0.04 # m the palm may move along its approach axis until it touches
  palm_first_shift: 0.008   # m: all but the first of those poses move the palm up to this far per axis (10x in rad)
  palm_first_near: 0.02     # m: attempts still without a functional grasp also re-grasp palm first their grasps
                            # whose pad ends this near the part, at any angle (0: off)

simulate:                   # MuJoCo checks (stages/simulate.py, sim_protocol.py, sim_scene.py); s, m, N, rad
  timestep: 0.002
  approach_time: 0.15       # from pre_grasp_offset back along the approach axis, contacts off
  pre_grasp_offset: 0.05
  close_time: 0.25          # fingers close on the held object
  settle_time: 0.2          # released: half without gravity (then the lift reference), half with
  open_margin: 0.3          # rad the closing DOF start open from the plan (the approach runs with contacts off)
  squeeze: 0.4              # rad beyond the plan, holding fingers touching the object
  squeeze_distance: 0.005   # m: a link this close "touches"
  lift_height: 0.1
  lift_time: 1.0
  max_deviation: 0.02       # m, in-hand limit for lift / disturbance / collapse
  max_angle_deg: 15.0
  press_force: 1.0          # N along t on the functional part
  press_travel: 0.02
  press_time: 0.25
  press_max_deviation: 0.01
  region_tolerance: 0.005   # m, contact to functional-part samples
  disturb_force: 4.0        # N (the paper's)
  disturb_time: 0.2         # s per direction
  collapse_max_force: 30.0  # N, end of the collapse ramp
  collapse_time: 0.5
  max_penetration: 0.005    # m, deeper initial penetration is rejected before simulating
  decomposition_threshold: 0.03   # CoACD concavity
  max_hulls: 16
  max_hull_vertices: 256
  seed: 0
  workers: 1                # worker processes (results do not depend on it)

execute:                    # run a planned grasp on the robot (stages/execute.py, hardware/); never cached: s, m, rad
  grasp: null               # row of the plan's grasps (null: the lowest-energy grasp that passed simulation, else
                            # that passed lift and press, else not rejected; stages/execute.py choose_grasp)
  start_twin: true          # start a MuJoCo twin server on loopback (false: connect to the robot of `hardware`)
  twin_overrides: []        # the twin's config (conf/hardware/robot.yaml); on the command line quote each:
                            # 'execute.twin_overrides=["safety.watchdog=0.3"]'
  approach_motion: linear   # linear: straight pre-grasp -> grasp; free: the arm's planner (twin: contacts off)
  pre_grasp_offset: 0.05
  open_margin: 1.0          # rad the closing DOF start open from the plan (clamped to the limits): wider than
                            # simulate's 0.3, since here contacts stay on from the pre-grasp pose
  squeeze: 0.4              # rad beyond the plan, holding fingers
  lift_height: 0.1
  press_travel: 0.02        # functional fingertip along t
  joint_speed: 1.5          # nominal peaks the trajectories are timed with (the server enforces its own)
  joint_acceleration: 15.0
  wrist_speed: 0.25
  wrist_angular_speed: 1.0
  wrist_acceleration: 1.0
  wrist_angular_acceleration: 6.0
  joint_tolerance: 0.05     # phase goals
  wrist_tolerance: 0.01
  wrist_angle_tolerance: 0.05
  settle_speed: 0.1
  ack_timeout: 1.0          # s for the robot's acknowledgement of each command
  goal_margin: 1.5          # s beyond a phase's duration to reach its goal
  link_timeout: 0.5         # s without robot state -> link lost
  heartbeat_period: 0.05
  press_force: 1.0          # N along t for the twin to count the press

hydra:
  run:
    dir: outputs/runs/${now:%Y-%m-%d_%H-%M-%S}_${oc.select:object.name,none}_${oc.select:hand.name,none}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${oc.select:object.name,none}_${oc.select:hand.name,none}
  job:
    chdir: false
  callbacks:
    sweep_summary:            # one table over all jobs when a multirun ends (pipeline/sweep.py)
      _target_: pipeline.sweep.SweepSummary
  help:
    app_name: pipeline
    header: |-
      Functional grasping pipeline: approach heatmaps and functional eigengrasp planning.

      Usage: python -m pipeline +object=<name> +hand=<name> [stages=[sample,...]] [key=value ...]
    template: |-
      ${hydra.help.header}

      == Configuration groups ==
      Pick one of each with +group=option (they are not in the defaults list):

      $APP_CONFIG_GROUPS

      == Config ==
      Override anything in the config (foo.bar=value):

      $CONFIG

      ${hydra.help.footer}
    footer: |-
      Results are cached in the versioned store (store.path); each run prints what ran,
      what came from the cache, and where the results are. See README.md.
