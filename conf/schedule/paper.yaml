# The paper's protocol (docs/recipe.md §3): pretrain a LiDAR-only and a camera-only detector (24:36 epochs
# in the paper), then train the fusion model 6 epochs with the camera frozen. At the CPU scale the
# streams count steps, not epochs: the LiDAR stream needed 3,600 steps (36 epochs of the first
# world's 400 scenes: after 6 it had learned cars only, after 18 it underfit; docs/history.md),
# and the camera, starved at 900, gets as many. On the calibrated world's 1,600 scenes (batch 4)
# that is 9 epochs each, and the fusion model's 3 epochs are 1,200 steps (docs/world.md).
name: paper
pretrain: true              # false: the fusion model trains from scratch, nothing frozen
epochs: 3                   # fusion model epochs, paper 6
lidar_pretrain_epochs: 9    # paper 24
camera_pretrain_epochs: 9   # paper 36
freeze_camera: true
batch_size: 4
lr: 1.0e-3
betas: [0.9, 0.999]
weight_decay: 0.05          # none on norm layers and biases
grad_clip: 35.0             # L2 norm
warmup_epochs: 0.5          # paper: 1000 iterations ~ 0.57 of a nuScenes epoch at batch 16
warmup_ratio: 1.0e-3        # warm-up starts at lr * warmup_ratio
milestones: [0.5, 0.8333333333]  # fractions of the epoch count: the paper's after epochs 3 and 5 of 6
gamma: 0.1
# Training-data augmentation (docs/recipe.md §3.4), as the paper's mmdet3d pipeline: one global BEV transform
# per training sample and epoch, applied to every sweep's points, the boxes and the extrinsics
# (projections stay exact); never at evaluation. `schedule.global_augmentation.enabled=false` is off.
global_augmentation:
  enabled: true
  rotation_deg: 22.5        # U(-22.5, 22.5) degrees about z
  scale: [0.95, 1.05]       # U(0.95, 1.05), points, boxes and velocities
  flip_prob: 0.5            # x -> -x and y -> -y, each with this probability
