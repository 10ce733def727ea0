# For tests only: 4 m cells (24x24 over the synthetic square), a handful of channels, 32x88 images.
name: tiny
bev_cell: 4.0
image_size: [32, 88]
channels_last: false
lidar:
  pfn_channels: 8
  second_channels: [8, 8, 16]
  second_layers: [1, 1, 1]
  second_strides: [2, 2, 2]
  fpn_channels: [8, 8, 8]
  fpn_upsample: [1, 2, 4]
  use_intensity: false
  max_points_per_pillar: 16
  dt_scale: 0.5           # seconds that count as 1 in the pillar features (sweep time offset)
  motion_cells: [2.0, 4.0]      # the motion cue as in backbone=small, at this size's 2 m pillars
camera:
  image_channels: [8, 8, 16]
  image_blocks: [0, 0, 1]
  neck_channels: 16
  depth: [1.0, 69.0, 4.0]
  z_bins: 2
  context_channels: 4
  bev_channels: [16]
head:
  channels: 8
  min_radius: 1
  min_overlap: 0.1
  max_detections: 50
  score_threshold: 0.05
# The boxes' velocities from the sweeps (conf/backbone/small.yaml has the settings); null keeps the
# head's, as the paper does.
point_velocity: null
