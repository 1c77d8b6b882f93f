hydra:
  run:
    dir: outputs/runs/${now:%Y-%m-%d_%H-%M-%S}_${oc.select:object.name,none}_${oc.select:hand.name,none}
  sweep:
    dir: docs/results/sweep
    subdir: ${hydra.job.num}_${oc.select:object.name,none}_${oc.select:hand.name,none}
  launcher:
    _target_: hydra._internal.core_plugins.basic_launcher.BasicLauncher
  sweeper:
    _target_: hydra._internal.core_plugins.basic_sweeper.BasicSweeper
    max_batch_size: null
    params: null
  help:
    app_name: pipeline
    header: 'Functional grasping pipeline: approach heatmaps and functional eigengrasp
      planning.


      Usage: python -m pipeline +object=<name> +hand=<name> [stages=[sample,...]]
      [key=value ...]'
    footer: 'Results are cached in the versioned store (store.path); each run prints
      what ran,

      what came from the cache, and where the results are. See README.md.'
    template: '${hydra.help.header}


      == Configuration groups ==

      Pick one of each with +group=option (they are not in the defaults list):


      $APP_CONFIG_GROUPS


      == Config ==

      Override anything in the config (foo.bar=value):


      $CONFIG


      ${hydra.help.footer}'
  hydra_help:
    template: 'Hydra (${hydra.runtime.version})

      See https://hydra.cc for more info.


      == Flags ==

      $FLAGS_HELP


      == Configuration groups ==

      Compose your configuration from those groups (For example, append hydra/job_logging=disabled
      to command line)


      $HYDRA_CONFIG_GROUPS


      Use ''--cfg hydra'' to Show the Hydra config.

      '
    hydra_help: ???
  hydra_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][HYDRA] %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
    root:
      level: INFO
      handlers:
      - console
    loggers:
      logging_example:
        level: DEBUG
    disable_existing_loggers: false
  job_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
      file:
        class: logging.FileHandler
        formatter: simple
        filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
    root:
      level: INFO
      handlers:
      - console
      - file
    disable_existing_loggers: false
  env: {}
  mode: MULTIRUN
  searchpath: []
  callbacks:
    sweep_summary:
      _target_: pipeline.sweep.SweepSummary
  output_subdir: .hydra
  overrides:
    hydra:
    - hydra.sweep.dir=docs/results/sweep
    - hydra.mode=MULTIRUN
    task:
    - +object=drill
    - +hand=shadow
    - outputs.figures=False
    - outputs.recording=False
    - outputs.animation=False
  job:
    name: __main__
    chdir: false
    override_dirname: +hand=shadow,+object=drill,outputs.animation=False,outputs.figures=False,outputs.recording=False
    id: '2'
    num: 2
    config_name: config
    env_set: {}
    env_copy: []
    config:
      override_dirname:
        kv_sep: '='
        item_sep: ','
        exclude_keys: []
  runtime:
    version: 1.3.8
    version_base: '1.3'
    cwd: /work/main/outputs/regenerate/2026-12-22_02-45-51
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: /work/main/conf
      schema: file
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: /work/main/outputs/regenerate/2026-12-22_02-45-51/docs/results/sweep/2_drill_shadow_lite
    choices:
      hand: shadow
      object: drill
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: default
      hydra/hydra_logging: default
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: basic
      hydra/launcher: basic
      hydra/output: default
  verbose: false
