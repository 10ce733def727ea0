name: lidar_only
