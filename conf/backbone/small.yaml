# The CPU default: the paper's model (backbone=paper) scaled down.
# Cl = 3 x 64 = 192 (SECOND 32/64/128 + FPN 64 each, half the paper's widths; at a quarter,
# 16/32/64 + 32, it underfitted: the same mAP and mAVE on its training samples as on val;
# docs/history.md, "Orientation and velocity"), Cc = 64; 1 m BEV cells (96x96 over the
# synthetic [-48, 48] m square; 1.5 m cells flipped a third of the parked cars, docs/world.md),
# 0.5 m pillars; 96x256 images. Speed and FLOPs per step:
# benchmarks/bench_train.py.
name: small
bev_cell: 1.0
image_size: [96, 256]     # (H, W) the images are resized to; K is scaled with them
channels_last: true       # channels-last convs are faster on CPU (oneDNN)
lidar:
  pfn_channels: 32
  second_channels: [32, 64, 128]
  second_layers: [3, 5, 5]
  second_strides: [2, 2, 2]
  fpn_channels: [64, 64, 64]
  fpn_upsample: [1, 2, 4]
  use_intensity: false    # the paper uses x, y, z, dt only
  max_points_per_pillar: null   # keep every point (no sort); paper: 64
  dt_scale: 0.5           # seconds that count as 1 in the pillar features (sweep time offset)
  # The measured motion cue (not the paper's): per 1 m and 2 m cell, the slope of the points' x, y
  # against sweep time above the cell's lowest point, 3 channels per cell size (docs/model.md);
  # [] is the paper's HardVFE. Points count from
  # backbone.lidar.motion_min_height (default 0.3 m) above the cell's lowest point.
  motion_cells: [1.0, 2.0]      # m, multiples of the pillar (bev_cell / 2)
  # ++backbone.lidar.time_bins=3: one pillar max per third of [0, dt_scale) (default 1, the
  # paper's); tried: docs/history.md, "Orientation and velocity"
  # '++backbone.lidar.shift_windows=[2.5]': per pillar, the shift of the points' mean between the
  # oldest and the newest sweep in a window of that size (m, odd pillars), as a velocity (3
  # channels per window); default [] (off); tried: docs/history.md, "Orientation and velocity"
  # The sweep correlation (not the paper's; docs/model.md): the
  # newest sweep's occupancy above the ground matched against the oldest's at every displacement
  # up to radius cells of cell metres (a cost volume), into ++backbone.lidar.correlation_channels
  # (default 16) channels; [] is off. 7 m covers 15 m/s over the sweeps' 0.45 s; the 0.5 m
  # cells are for walkers' shorter moves (0.5 m at 1.2 m/s).
  correlation:
    - {cell: 1.0, radius: 7}
    - {cell: 0.5, radius: 2}
camera:
  image_channels: [16, 32, 64, 128]   # stages at strides 2, 4, 8, 16
  image_blocks: [0, 1, 1, 1]          # extra 3x3 CBRs per stage
  neck_channels: 64                   # stride-8 features
  depth: [1.0, 68.2, 2.1]             # 32 depth bins out to the square's corners (67.9 m)
  # The depth distribution also trained on the LiDAR's depth, BEVDepth-style (not the paper's;
  # docs/model.md), with this loss weight; 0 is off. Training samples only.
  depth_supervision: 1.0
  z_bins: 8
  context_channels: 16                # 8 z bins x 16 = 128 channels into the BEV stack
  bev_channels: [64, 64]              # 3x3 CBRs; the last is Cc
head:
  channels: 32
  min_radius: 2
  min_overlap: 0.1
  max_detections: 200
  score_threshold: 0.05
  # The velocity output in units of 4 m/s (the head's default 1): vehicles reach 14 m/s where
  # every other target is about 1 (docs/model.md).
  velocity_unit: 4.0
  # ++backbone.head.regression_radius=1: box regression at every cell within 1 of the centre
  # (default 0, CenterPoint's centre cell only); ++backbone.head.separate_regression=true: a
  # branch per regression term (default one shared branch); each tried: docs/history.md,
  # "Orientation and velocity"
  # The moving gate (not the paper's; docs/model.md): a logit that
  # the object moves, the velocity regressed for moving objects only and decoded as 0 where the
  # gate says still; false is CenterPoint's single velocity regression.
  moving_gate: true
# The boxes' velocities read from the sweeps (not the paper's; docs/model.md):
# each box's keyframe points matched against the earlier sweeps' by a vote over
# velocities, in place of the head's; null keeps the head's. Decoding only: it trains nothing and
# is not part of the model-cache key. speeds: per class, the vote's [along, across] range in m/s
# around the box's heading (classes not listed keep the head's velocity); the nuScenes names
# are listed too. Boxes scoring under min_score, decoded still by the gate, or with fewer than 3
# points keep the head's velocity.
point_velocity:
  speeds:
    car: [16.0, 2.5]
    truck: [16.0, 2.5]
    bus: [16.0, 2.5]
    trailer: [16.0, 2.5]
    construction_vehicle: [8.0, 2.5]
    motorcycle: [12.0, 2.5]
    bicycle: [10.0, 2.5]
    pedestrian: [3.0, 3.0]
  step: 0.2          # m/s, the vote's bins
  tolerance: 0.15    # m: how far an earlier point may lie from a keyframe point's moved position
  max_points: 64     # keyframe points per box that vote (4x as many earlier points per sweep)
  min_score: 0.2
  gated: true        # boxes the moving gate decodes as still keep 0
