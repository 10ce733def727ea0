# fusion step concat: the class (a FusionStep subclass) and what the reports show
_target_: fusionlab.model.fusion.Concat
name: concat
label: concat            # method label in tables and plots
description: "concatenation, as in PointPainting"
order: 3                 # table row order (lower first; steps without one come last)
