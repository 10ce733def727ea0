defaults:
  - cpu
  - _self_
name: gpu
accelerator: gpu
devices: 1
precision: bf16-mixed
