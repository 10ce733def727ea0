# Multi-GPU / multi-node data parallel (Lightning DDP). On CPU: trainer.accelerator=cpu trainer.devices=2 (gloo).
defaults:
  - cpu
  - _self_
name: ddp
accelerator: auto
devices: -1
strategy: ddp
