# fusion step lidar_only: the class (a FusionStep subclass) and what the reports show
_target_: fusionlab.model.fusion.LidarOnly
name: lidar_only
label: lidar_only            # method label in tables and plots
description: "LiDAR only (PointPillars)"
order: 0                 # table row order (lower first; steps without one come last)
