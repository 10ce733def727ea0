# @package _global_
# Table row "add": fusion step add, trained without augmentation.
defaults:
  - override /fusion: add
  - override /augment: none
