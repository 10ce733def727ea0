# @package _global_
# One smoke-sized job (see conf/scale/smoke.yaml).
defaults:
  - override /scale: smoke
