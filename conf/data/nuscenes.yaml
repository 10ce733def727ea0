# nuScenes through the official devkit (pip install "fusionlab[nuscenes]"); see docs/real_data.md.
#   python -m fusionlab data=nuscenes data.root=/data/nuscenes data.version=v1.0-mini
# Splits are the devkit's: v1.0-mini -> mini_train / mini_val, v1.0-trainval -> train / val.
# A folder written by `python -m fusionlab.export format=nuscenes` (it holds fusionlab_export.json)
# gives its own version, cameras, image scale and range (${from_export:...}); overrides still win.
# Frames: keyframe LiDAR frame = ego axes (x forward, y left, z up) at the LIDAR_TOP sensor.
name: nuscenes
root: ???                     # folder holding v1.0-*/ (JSON tables), samples/, sweeps/, maps/
version: ${from_export:${data.root},version,v1.0-trainval}   # or v1.0-mini
classes: [car, truck, construction_vehicle, bus, trailer, barrier, motorcycle, bicycle,
          pedestrian, traffic_cone]
bev_range: ${from_export:${data.root},bev_range,[-50.0,-50.0,50.0,50.0]}  # [x_min, y_min, x_max, y_max] m (paper: 400x400 pillars)
                                         # experiment=smoke (4 m cells) needs a side that is a
                                         # multiple of 16 m: data.bev_range=[-48,-48,48,48]
z_range: [-5.0, 3.0]                     # relative to the LiDAR, as the paper's point range
eval: detection_cvpr_2019                # the devkit's official 10-class preset
max_samples: {train: null, val: null}    # null = the whole split
num_workers: 4
lidar_sensor: hdl32e_elevation           # beam table for layer removal (fusionlab.corrupt)
reader:
  _target_: fusionlab.data.nuscenes.NuScenesReader
  root: ${data.root}
  version: ${data.version}
  num_sweeps: 10              # previous sweeps in addition to the keyframe (mmdet3d sweeps_num)
  cameras: ${from_export:${data.root},reader.cameras,[CAM_FRONT_LEFT,CAM_FRONT,CAM_FRONT_RIGHT,CAM_BACK_RIGHT,CAM_BACK,CAM_BACK_LEFT]}
  classes: ${data.classes}
  image_scale: ${from_export:${data.root},reader.image_scale,0.44}   # 1600x900 -> 704x396 before caching (the model resizes again)
  on_bad_sample: skip         # skip | raise: empty or truncated .pcd.bin files
  index_dir: ${paths.cache_dir}/index   # the parsed tables, so later runs skip the JSON
  progress: true
