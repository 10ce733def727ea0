# @package _global_
# The paper's Table III: fusion step x camera-LiDAR misalignment.
#   python -m fusionlab -m experiment=misalignment_grid [scale=smoke] [seed=0,1,2]
# A method = fusion step + training variant (conf/method); models train once, then every
# corruption is an evaluation of the cached model.
hydra:
  sweeper:
    params:
      method: add,concat,fc,conv,conv_encdec,conv_se,ours,ours_aug
      corruption: none,trans10,trans100,rot1,rot3,trans10_rot1
