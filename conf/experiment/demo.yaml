# @package _global_
# The first run (make demo): LiDAR-only beside a fusion model (conv_se), clean and misaligned, at
# a demo budget sized for minutes on two CPU cores (docs/guide.md, *The demo*). The
# streams and the fusion model train far short of the study's protocol, so the numbers show
# what a grid reports, not what the study finds: for that, run the protocol
# (python -m fusionlab fusion=ours corruption=rot3, hours).
#   python -m fusionlab -m experiment=demo
data:
  splits: {train: 320, val: 100}   # the first 100 of the study's 800 val samples
  val_during_training: 20          # a short monitoring pass per epoch (null would score all 100)
schedule:
  lidar_pretrain_epochs: 4
  camera_pretrain_epochs: 4
  epochs: 2
trainer:
  num_threads: 2                   # one job at a time: both cores
hydra:
  sweep:
    dir: ${paths.output_dir}/sweeps/demo
  sweeper:
    params:
      method: lidar_only,conv_se      # ours took 5 min per demo epoch where the LiDAR took 1.4 (docs/guide.md)
      corruption: none,trans100,rot3
