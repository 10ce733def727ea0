# @package _global_
# The world check: the three references at a reduced budget, clean and under trans100, rot3 and
# layers1, then one line per sensor-balance target (fusionlab/analysis/world_check.py). Run it
# first after changing the world, the streams or the protocol (docs/world.md):
#   python -m fusionlab -m experiment=world_check [seed=0] [data.reader.<param>=...]
# The budget below is the short loop's, not the study's: fewer training scenes and epochs and a
# quarter of the val samples (the first 200 of the study's 800, so the cells pair with it). At it
# the LiDAR stream is far from converged, so the camera share reads high: docs/world.md says by
# how much, and how to run a candidate at the full budget instead.
data:
  splits: {train: 600, val: 200}
  val_during_training: 50
schedule:
  lidar_pretrain_epochs: 5
  camera_pretrain_epochs: 5
  epochs: 2
hydra:
  callbacks:
    report:
      world_check: true
  sweeper:
    params:
      method: lidar_only,camera_only,conv_se
      corruption: none,trans100,rot3,layers1
