# fusion step camera_only: the class (a FusionStep subclass) and what the reports show
_target_: fusionlab.model.fusion.CameraOnly
name: camera_only
label: camera_only            # method label in tables and plots
description: "camera only"
order: 1                 # table row order (lower first; steps without one come last)
