# @package _global_
# Table row "conv_encdec": fusion step conv_encdec, trained without augmentation.
defaults:
  - override /fusion: conv_encdec
  - override /augment: none
