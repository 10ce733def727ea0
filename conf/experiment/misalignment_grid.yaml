# @package _global_
# The paper's Table III: fusion step x camera-LiDAR misalignment.
#   python -m fusionlab -m experiment=misalignment_grid [scale=smoke] [seed=0,1,2]
# A method is a plain fusion step (no file needed) or a combined row of conf/method (ours_aug:
# ours + last-epoch noise); models train once, then every
# corruption is an evaluation of the cached model.
hydra:
  sweeper:
    params:
      method: add,concat,fc,conv,conv_encdec,conv_se,ours,ours_aug
      corruption: none,trans10,trans100,rot1,rot3,trans10_rot1
