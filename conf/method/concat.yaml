# @package _global_
# Table row "concat": fusion step concat, trained without augmentation.
defaults:
  - override /fusion: concat
  - override /augment: none
