# KITTI 3D object detection (object layout); see docs/real_data.md.
#   python -m fusionlab data=kitti data.root=/data/kitti
# root holds training/{velodyne,image_2,calib,label_2}/ and ImageSets/{train,val}.txt.
# Frames: LiDAR frame = Velodyne frame; one camera (image_2, K = P2[:, :3]).
# A folder written by `python -m fusionlab.export format=kitti` (it holds fusionlab_export.json)
# gives its own ring count and range (${from_export:...}); overrides still win.
name: kitti
root: ???
version: object               # the object-detection layout (the only one read)
classes: [Car, Pedestrian, Cyclist]
bev_range: ${from_export:${data.root},bev_range,[0.0,-40.0,80.0,40.0]}  # front half only: KITTI labels the camera's view
z_range: [-3.0, 1.0]                     # relative to the LiDAR (mounted 1.73 m up)
eval: kitti                              # AP_R40: mAP = moderate 3-D AP_R40, full table in
                                         # metrics.kitti (docs/real_data.md)
max_samples: {train: null, val: null}
num_workers: 4
lidar_sensor: ring64                     # beam table for layer removal: 64 rings, 0 = top
reader:
  _target_: fusionlab.data.kitti.KittiReader
  root: ${data.root}
  split_files: {train: ImageSets/train.txt, val: ImageSets/val.txt}
  classes: ${data.classes}
  image_size: null            # [H, W] to pad/crop to (K unchanged); null keeps each image's size
  image_scale: 1.0
  num_rings: ${from_export:${data.root},reader.num_rings,64}
  ring_from: auto             # auto | scan_order | elevation
  on_bad_sample: skip         # skip | raise: empty or truncated velodyne .bin files
