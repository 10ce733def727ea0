# The paper's protocol (docs/recipe.md §3): pretrain a LiDAR-only and a camera-only detector (24:36 epochs
# in the paper), then train the fusion model 6 epochs with the camera frozen. At the CPU scale the
# LiDAR stream needs the longer pretraining: after 6 epochs it had learned cars only (val mAP 8.9,
# AP 0 on the other five classes), after 18 epochs val mAP 31.2 (seed 0, backbone=small). With
# the global augmentation 18 epochs left it underfit (train and val mAP equal; headings and
# velocities barely fitted on its own training samples), so it trains 36 (docs/history.md).
name: paper
pretrain: true              # false: the fusion model trains from scratch, nothing frozen
epochs: 6                   # fusion model epochs
lidar_pretrain_epochs: 36   # paper 24
camera_pretrain_epochs: 9   # paper 36
freeze_camera: true
batch_size: 4
lr: 1.0e-3
betas: [0.9, 0.999]
weight_decay: 0.05          # none on norm layers and biases
grad_clip: 35.0             # L2 norm
warmup_epochs: 0.5          # paper: 1000 iterations ~ 0.57 of a nuScenes epoch at batch 16
warmup_ratio: 1.0e-3        # warm-up starts at lr * warmup_ratio
milestones: [0.5, 0.8333333333]  # fractions of the epoch count: after epochs 3 and 5 of 6
gamma: 0.1
# Training-data augmentation (docs/recipe.md §3.4), as the paper's mmdet3d pipeline: one global BEV transform
# per training sample and epoch, applied to every sweep's points, the boxes and the extrinsics
# (projections stay exact); never at evaluation. `schedule.global_augmentation.enabled=false` is off.
global_augmentation:
  enabled: true
  rotation_deg: 22.5        # U(-22.5, 22.5) degrees about z
  scale: [0.95, 1.05]       # U(0.95, 1.05), points, boxes and velocities
  flip_prob: 0.5            # x -> -x and y -> -y, each with this probability
