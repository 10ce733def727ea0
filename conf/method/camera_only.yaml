# @package _global_
# Table row "camera_only": fusion step camera_only, trained without augmentation.
defaults:
  - override /fusion: camera_only
  - override /augment: none
