# The embedded synthetic camera+LiDAR dataset (the package fusionlab/data/synthetic/): procedural
# driving scenes rebuilt bit for bit from each sample key; nothing to download. The reader's keys
# below are the fields of fusionlab.data.synthetic.WorldParams (plus splits), which checks them.
name: synthetic
classes: [car, truck, pedestrian, bicycle, traffic_cone, barrier]
# The calibrated world (docs/world.md, *The calibrated world*): 48 m of road each way, six 70°
# cameras, look-alikes only the camera tells apart; the first world's values are listed there.
bev_range: [-48, -48, 48, 48]   # x_min, y_min, x_max, y_max (m): labelled objects lie inside
z_range: [-5, 3]                # m, LiDAR frame (ground at -lidar_height)
eval: synthetic48               # metric preset: the class ranges of the 32 m world x 1.5
splits: {train: 1600, val: 800} # samples per split (val 800: docs/statistics.md gives the intervals; 400 training scenes starved the camera, docs/world.md)
max_samples: {train: null, val: null}   # truncate the key lists (smoke runs)
val_during_training: 100        # first val samples a training scores each epoch (monitoring only)
num_workers: 2                  # processes generating / loading samples

reader:
  _target_: fusionlab.data.synthetic.SyntheticReader
  _convert_: all
  classes: ${data.classes}
  bev_range: ${data.bev_range}
  z_range: ${data.z_range}
  splits: ${data.splits}
  seed: 0                       # world seed: a different seed gives different scenes per key
  # LiDAR: spinning 32 beams at the HDL-32E elevations of docs/recipe.md §4.2
  num_sweeps: 3                 # keyframe + 2 earlier sweeps
  sweep_interval: 0.225         # s between sweeps: 3 sweeps span 0.45 s, as nuScenes' 10 do
  lidar_height: 1.84            # m above the ground
  azimuth_res_deg: 0.4
  max_range: 70.0               # m
  min_range: 1.0                # m
  range_noise: 0.02             # m (std)
  dropout: 0.02                 # base probability a return is lost, plus
  range_dropout: 1.5            # x (1 - reflectivity) x (range / max_range)^2: dark, far surfaces return less
  elevation_jitter_deg: 0.05    # per-ray elevation noise (stays inside the beam's bin)
  # cameras (evenly spaced yaws unless camera_yaws_deg is given; 0 = forward, 90 = left)
  num_cameras: 6                # six 70° cameras: 183 px focal length (four at 100° gave 107)
  image_hw: [96, 256]
  camera_hfov_deg: 70.0
  camera_height: 1.5            # m above the ground
  camera_offset: 0.5            # m from the LiDAR axis, along each camera's yaw
  camera_pitch_deg: 0.0
  camera_yaws_deg: null
  image_noise: 3.0              # std of the pixel noise (0-255 scale)
  # scene content
  density: 1.0                  # scales the number of labelled objects
  lookalikes: 10.0              # mean number of unlabelled LiDAR look-alikes per scene (every class)
  lookalike_parts: 1.0          # share of them built from their class's own parts: the LiDAR sees the class's shape, only the camera tells them apart (docs/world.md)
  road_reach: 48                # m of road each way that the content fills (extents and counts scale with it; set it with data.bev_range, docs/world.md); 48 as written keys the calibrated records (tests/test_training.py)
