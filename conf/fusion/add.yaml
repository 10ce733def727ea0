# fusion step add: the class (a FusionStep subclass) and what the reports show
_target_: fusionlab.model.fusion.Add
name: add
label: add            # method label in tables and plots
description: "element-wise add, as in MVXNet"
order: 2                 # table row order (lower first; steps without one come last)
