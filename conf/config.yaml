# Top-level config of `python -m pipeline`. Pick an object and a hand with
# +object=<name> +hand=<name> (conf/object/, conf/hand/); override any value
# with key=value. Lengths in metres, angles in radians.
defaults:
  - _self_

# Stages to run, in graph order (upstream stages are added); null = all implemented.
stages: null
seed: 0
device: cpu                 # torch device of the batched stages: cpu or cuda
functional_finger: null     # null: the object's role (index, thumb) mapped by the hand; or a finger name

outputs:                    # written into the run folder
  figures: true             # PNG heatmap figure (MuJoCo offscreen, MUJOCO_GL=egl)
  recording: true           # rerun .rrd recording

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
  neighbours: 6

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
