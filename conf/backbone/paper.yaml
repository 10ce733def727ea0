# The paper's sizes (docs/recipe.md §1), for GPUs and real data: 0.5 m BEV cells (200x200 over
# [-50, 50] m), 0.25 m pillars, LiDAR BEV 384 (SECOND 64/128/256 + FPN 128 x 3), camera BEV 256
# (LSS, depth 4..45 m step 1, 16 z bins, 64 context channels, BEV encoder 1024->1024->512->512->256).
# The camera CNN stands in for CB-Swin-T + FPN (no torchvision here); features at stride 8.
# Images 256x704 (H, W): the common BEVFusion/BEVDet nuScenes input (1600x900 scaled by 0.44 and
# cropped), 32x88 features per camera.
name: paper
bev_cell: 0.5
image_size: [256, 704]
channels_last: true
lidar:
  pfn_channels: 64
  second_channels: [64, 128, 256]
  second_layers: [3, 5, 5]
  second_strides: [2, 2, 2]
  fpn_channels: [128, 128, 128]
  fpn_upsample: [1, 2, 4]
  use_intensity: false
  max_points_per_pillar: 64
  dt_scale: 0.5           # seconds that count as 1 in the pillar features (sweep time offset)
  motion_cells: []        # the paper's HardVFE; backbone=small adds a measured motion cue (docs/model.md)
camera:
  image_channels: [32, 64, 128, 256, 512]   # strides 2..32; the neck merges 8, 16, 32
  image_blocks: [1, 2, 2, 2, 2]
  neck_channels: 256
  depth: [4.0, 45.0, 1.0]                   # 41 bins
  z_bins: 16
  context_channels: 64
  bev_channels: [1024, 512, 512, 256]
head:
  channels: 64
  min_radius: 2
  min_overlap: 0.1
  max_detections: 500
  score_threshold: 0.05
# The boxes' velocities from the sweeps (conf/backbone/small.yaml has the settings); null keeps the
# head's, as the paper does.
point_velocity: null
