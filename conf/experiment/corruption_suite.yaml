# @package _global_
# The field's corruption suite (MultiCorrupt's families plus crosstalk, FOV loss and object
# failure): every method x clean and every family at severities 1-3.
#   python -m fusionlab -m experiment=corruption_suite [scale=smoke] [seed=0,1,2]
# Models train once per method (the model cache is shared); every cell is an evaluation of the
# cached model. Hydra's sweep is a product, so the clean column is evaluated once per severity
# (three identical evaluations of `none`, which ignores the severity).
# temporal_misalignment needs a reader with sequences: on KITTI drop it from the list, e.g.
#   corruption=none,beams_reducing,...   (every family but temporal_misalignment)
hydra:
  sweeper:
    params:
      method: lidar_only,camera_only,add,concat,fc,conv,conv_encdec,conv_se,ours,ours_aug
      corruption: none,beams_reducing,points_reducing,fog,snow,motion_blur,brightness,dark,missing_camera,temporal_misalignment,spatial_misalignment,crosstalk,fov_loss,object_failure
      corruption.severity: 1,2,3
