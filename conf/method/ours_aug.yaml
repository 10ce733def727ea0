# @package _global_
# Table row "ours + aug": the proposed step with last-epoch misalignment noise (SPEC 3).
defaults:
  - override /fusion: ours
  - override /augment: last_epoch_noise
