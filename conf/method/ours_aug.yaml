# @package _global_
# Table row "ours + aug": the proposed step with last-epoch misalignment noise (docs/recipe.md §3.5).
defaults:
  - override /fusion: ours
  - override /augment: last_epoch_noise
