# @package _global_
# Table row "conv_se": fusion step conv_se, trained without augmentation.
defaults:
  - override /fusion: conv_se
  - override /augment: none
