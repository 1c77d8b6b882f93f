# Reproducible reruns over objects x hands (`dvc repro`). Minimal for now: the
# sample stage, the only one implemented. Each stage runs the Hydra pipeline,
# which caches its result in the Icechunk store; DVC tracks the run summary.
stages:
  sample:
    matrix:
      object: [drill, spray, spray_small, aerosol, remote, remote_slim, ycb_drill, ycb_spray]
    cmd: >-
      python -m pipeline +object=${item.object} +hand=shadow stages=[sample]
      hydra.run.dir=outputs/dvc/sample/${item.object}
    deps:
      - stages/sample.py
      - stages/object_geometry.py
      - stages/object_model.py
      - stages/object_families.py
      - conf/object/${item.object}.yaml
    params:
      - conf/config.yaml:
          - sample
          - seed
    outs:
      - outputs/dvc/sample/${item.object}/summary.md:
          cache: false
