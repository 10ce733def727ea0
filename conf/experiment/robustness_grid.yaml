# @package _global_
# The paper's Tables I and IV: references and fusion steps x LiDAR beam and point reduction.
#   python -m fusionlab -m experiment=robustness_grid [scale=smoke] [seed=0,1,2]
hydra:
  sweeper:
    params:
      method: lidar_only,camera_only,conv_se,ours,ours_aug
      corruption: none,layers16,layers4,layers1,points90,points80,points50
