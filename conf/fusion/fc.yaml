# fusion step fc: the class (a FusionStep subclass) and what the reports show
_target_: fusionlab.model.fusion.FC
name: fc
label: fc            # method label in tables and plots
description: "fully connected, as in PointFusion"
order: 4                 # table row order (lower first; steps without one come last)
