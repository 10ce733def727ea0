# @package _global_
# Table row "lidar_only": fusion step lidar_only, trained without augmentation.
defaults:
  - override /fusion: lidar_only
  - override /augment: none
