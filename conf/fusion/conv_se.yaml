# fusion step conv_se: the class (a FusionStep subclass) and what the reports show
_target_: fusionlab.model.fusion.ConvSE
name: conv_se
label: conv_se            # method label in tables and plots
description: "conv + SE-block (baseline), as in BEVFusion-Liang"
order: 7                 # table row order (lower first; steps without one come last)
