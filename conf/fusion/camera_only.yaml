name: camera_only
