# fusion step conv: the class (a FusionStep subclass) and what the reports show
_target_: fusionlab.model.fusion.Conv
name: conv
label: conv            # method label in tables and plots
description: "convolution"
order: 5                 # table row order (lower first; steps without one come last)
