hydra:
  run:
    dir: ${paths.output_dir}/runs/${now:%Y-%m-%d_%H-%M-%S-%f}
  sweep:
    dir: outputs/sweeps/misalignment_v4_seed3_avx512_conv_se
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
    - hydra.sweep.dir=outputs/sweeps/misalignment_v4_seed3_avx512_conv_se
    - hydra.mode=MULTIRUN
    task:
    - experiment=misalignment_grid
    - method=conv_se
    - seed=3
    - trainer.num_threads=1
  job:
    name: fusionlab
    chdir: false
    override_dirname: experiment=misalignment_grid,method=conv_se,seed=3,trainer.num_threads=1
    id: ???
    num: ???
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
    - path: conf
      schema: file
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: ???
    choices:
      experiment: misalignment_grid
      scale: full
      method: conv_se
      trainer: cpu
      schedule: paper
      augment: none
      corruption: none
      fusion: conv_se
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
paths:
  root_dir: ${oc.env:FUSIONLAB_ROOT,.}
  output_dir: ${oc.env:FUSIONLAB_OUTPUT,${paths.root_dir}/outputs}
  cache_dir: ${paths.output_dir}/cache
data:
  name: synthetic
  classes:
  - car
  - truck
  - pedestrian
  - bicycle
  - traffic_cone
  - barrier
  bev_range:
  - -32
  - -32
  - 32
  - 32
  z_range:
  - -5
  - 3
  eval: synthetic
  splits:
    train: 400
    val: 800
  max_samples:
    train: null
    val: null
  val_during_training: 100
  num_workers: 2
  reader:
    _target_: fusionlab.data.synthetic.SyntheticReader
    _convert_: all
    classes: ${data.classes}
    bev_range: ${data.bev_range}
    z_range: ${data.z_range}
    splits: ${data.splits}
    seed: 0
    num_sweeps: 3
    sweep_interval: 0.225
    lidar_height: 1.84
    azimuth_res_deg: 0.4
    max_range: 70.0
    min_range: 1.0
    range_noise: 0.02
    dropout: 0.02
    range_dropout: 1.5
    elevation_jitter_deg: 0.05
    num_cameras: 4
    image_hw:
    - 96
    - 256
    camera_hfov_deg: 100.0
    camera_height: 1.5
    camera_offset: 0.5
    camera_pitch_deg: 0.0
    camera_yaws_deg: null
    image_noise: 3.0
    density: 1.0
    lookalikes: 10.0
backbone:
  name: small
  bev_cell: 1.0
  image_size:
  - 96
  - 256
  channels_last: true
  lidar:
    pfn_channels: 32
    second_channels:
    - 32
    - 64
    - 128
    second_layers:
    - 3
    - 5
    - 5
    second_strides:
    - 2
    - 2
    - 2
    fpn_channels:
    - 64
    - 64
    - 64
    fpn_upsample:
    - 1
    - 2
    - 4
    use_intensity: false
    max_points_per_pillar: null
    dt_scale: 0.5
    motion_cells:
    - 1.0
    - 2.0
    correlation:
    - cell: 1.0
      radius: 7
    - cell: 0.5
      radius: 2
  camera:
    image_channels:
    - 16
    - 32
    - 64
    - 128
    image_blocks:
    - 0
    - 1
    - 1
    - 1
    neck_channels: 64
    depth:
    - 1.0
    - 45.8
    - 1.4
    z_bins: 8
    context_channels: 16
    bev_channels:
    - 64
    - 64
  head:
    channels: 32
    min_radius: 2
    min_overlap: 0.1
    max_detections: 200
    score_threshold: 0.05
    velocity_unit: 4.0
    moving_gate: true
  point_velocity:
    speeds:
      car:
      - 16.0
      - 2.5
      truck:
      - 16.0
      - 2.5
      bus:
      - 16.0
      - 2.5
      trailer:
      - 16.0
      - 2.5
      construction_vehicle:
      - 8.0
      - 2.5
      motorcycle:
      - 12.0
      - 2.5
      bicycle:
      - 10.0
      - 2.5
      pedestrian:
      - 3.0
      - 3.0
    step: 0.2
    tolerance: 0.15
    max_points: 64
    min_score: 0.2
    gated: true
fusion:
  _target_: fusionlab.model.fusion.ConvSE
  name: conv_se
  label: conv_se
  description: conv + SE-block (baseline), as in BEVFusion-Liang
  order: 7
corruption:
  name: none
  misalign:
    trans: 0.0
    rot: 0.0
    space: metric
  beams:
    keep: null
    sensor: ${oc.select:data.lidar_sensor,hdl32e_elevation}
  points:
    keep: null
  severity: null
  label: None
  tex: None
  family: clean
  family_title: Clean
  family_tex: Clean
  family_order: 0
augment:
  name: none
  epochs: 1
  misalign:
    trans: 0.0
    rot: 0.0
    space: metric
  purpose: misalign
schedule:
  name: paper
  pretrain: true
  epochs: 6
  lidar_pretrain_epochs: 36
  camera_pretrain_epochs: 9
  freeze_camera: true
  batch_size: 4
  lr: 0.001
  betas:
  - 0.9
  - 0.999
  weight_decay: 0.05
  grad_clip: 35.0
  warmup_epochs: 0.5
  warmup_ratio: 0.001
  milestones:
  - 0.5
  - 0.8333333333
  gamma: 0.1
  global_augmentation:
    enabled: true
    rotation_deg: 22.5
    scale:
    - 0.95
    - 1.05
    flip_prob: 0.5
trainer:
  name: cpu
  accelerator: cpu
  devices: 1
  num_nodes: 1
  strategy: auto
  precision: 32-true
  num_threads: 1
  channels_last: true
  compile: false
  compile_cache_dir: ${paths.cache_dir}/compile
  log_every_n_steps: 5
  progress: auto
seed: 3
mode: train
ckpt: null
fail_fast: false
sweep:
  allow_failures: false
  share_eval_mb: 1024
