hydra:
  run:
    dir: ${paths.output_dir}/runs/${now:%Y-%m-%d_%H-%M-%S-%f}
  sweep:
    dir: outputs/sweeps/i13_mis_rest_c
    subdir: ${hydra:job.num}_${hydra:job.override_dirname}
  launcher:
    _target_: hydra._internal.core_plugins.basic_launcher.BasicLauncher
  sweeper:
    _target_: hydra._internal.core_plugins.basic_sweeper.BasicSweeper
    max_batch_size: null
    params:
      method: add,concat,fc,conv,conv_encdec,conv_se,ours,ours_aug
      corruption: none,trans10,trans100,rot1,rot3,trans10_rot1
  help:
    app_name: ${hydra.job.name}
    header: '${hydra.help.app_name} is powered by Hydra.

      '
    footer: 'Powered by Hydra (https://hydra.cc)

      Use --hydra-help to view Hydra specific help

      '
    template: '${hydra.help.header}

      == Configuration groups ==

      Compose your configuration from those groups (group=option)


      $APP_CONFIG_GROUPS


      == Config ==

      Override anything in the config (foo.bar=value)


      $CONFIG


      ${hydra.help.footer}

      '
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
    report:
      _target_: fusionlab.analysis.callback.ReportCallback
      baseline: conv_se
  output_subdir: .hydra
  overrides:
    hydra:
    - hydra.sweep.dir=outputs/sweeps/i13_mis_rest_c
    - hydra.mode=MULTIRUN
    task:
    - method=conv
    - corruption=rot3
    - experiment=misalignment_grid
    - seed=0
    - trainer.num_threads=1
  job:
    name: fusionlab
    chdir: false
    override_dirname: corruption=rot3,experiment=misalignment_grid,method=conv,seed=0,trainer.num_threads=1
    id: '10'
    num: 10
    config_name: config
    env_set: {}
    env_copy: []
    config:
      override_dirname:
        kv_sep: '='
        item_sep: ','
        exclude_keys:
        - sweep.allow_failures
        - sweep.share_eval_mb
  runtime:
    version: 1.3.8
    version_base: '1.3'
    cwd: .
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: ./conf
      schema: file
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: outputs/sweeps/i13_mis_rest_c/10_corruption=rot3,experiment=misalignment_grid,method=conv,seed=0,trainer.num_threads=1
    choices:
      experiment: misalignment_grid
      scale: full
      method: conv
      trainer: cpu
      schedule: paper
      augment: none
      corruption: rot3
      fusion: conv
      backbone: small
      data: synthetic
      paths: default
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
