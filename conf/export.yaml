# python -m fusionlab.export format=nuscenes|kitti out=DIR [data overrides]
# The full fusionlab config (conf/config.yaml; data=... selects the reader to export) plus:
defaults:
  - config
  - _self_

format: nuscenes              # nuscenes | kitti
out: ???                      # the dataset folder to write (new or empty, or an earlier export)
overwrite: false              # true: replace an earlier export in out (never other data)
nuscenes_version: v1.0-mini   # its mini_train / mini_val scene names carry the splits
jpeg_quality: 95
kitti_camera: auto            # camera index for image_2, or auto = the one facing +x
progress: true

hydra:
  run:
    dir: ${paths.output_dir}/exports/${now:%Y-%m-%d_%H-%M-%S-%f}
