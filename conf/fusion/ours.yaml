# fusion step ours: the class (a FusionStep subclass) and what the reports show
_target_: fusionlab.model.fusion.Ours
name: ours
label: ours            # method label in tables and plots
description: "conv + encoder-decoder + SE-block (ours)"
order: 8                 # table row order (lower first; steps without one come last)
