# No pretrained streams: every fusion model trains end to end from random weights.
defaults:
  - paper
  - _self_
name: scratch
pretrain: false
freeze_camera: false
