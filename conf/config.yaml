# Top-level config of `python -m pipeline`. Pick an object and a hand with
# +object=<name> +hand=<name> (conf/object/, conf/hand/); override any value
# with key=value. Lengths in metres, angles in radians.
defaults:
  - _self_

# Stages to run, in graph order (upstream stages are added); null = all implemented.
stages: null
seed: 0
device: cpu

store:
  path: outputs/store       # Icechunk repository (relative to the working directory)
  branch: main
  tag: null                 # tag the final snapshot of this run

sample:
  points: 500               # N approach points (paper: 500)
  surface_samples: 20000    # dense surface samples for nearest-point queries
  sdf_spacing: 0.0025       # SDF grid cell, m
  sdf_margin: 0.03          # SDF grid margin around the mesh bounds, m

hydra:
  run:
    dir: outputs/runs/${now:%Y-%m-%d_%H-%M-%S}_${oc.select:object.name,none}_${oc.select:hand.name,none}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${oc.select:object.name,none}_${oc.select:hand.name,none}
  job:
    chdir: false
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
