# @package _global_
# The tiniest configuration: seconds per job, for tests and for trying any command
# (`scale=smoke`, or `experiment=smoke`), e.g. a whole grid: -m experiment=misalignment_grid scale=smoke
defaults:
  - override /backbone: tiny

data:
  max_samples: {train: 8, val: 4}
  num_workers: 0
schedule:
  epochs: 2
  lidar_pretrain_epochs: 1
  camera_pretrain_epochs: 1
  batch_size: 4
trainer:
  log_every_n_steps: 1
  progress: false
