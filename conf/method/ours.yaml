# @package _global_
# Table row "ours": fusion step ours, trained without augmentation.
defaults:
  - override /fusion: ours
  - override /augment: none
