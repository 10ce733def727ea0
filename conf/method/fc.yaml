# @package _global_
# Table row "fc": fusion step fc, trained without augmentation.
defaults:
  - override /fusion: fc
  - override /augment: none
