# @package _global_
# Table row "conv": fusion step conv, trained without augmentation.
defaults:
  - override /fusion: conv
  - override /augment: none
