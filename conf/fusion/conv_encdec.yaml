# fusion step conv_encdec: the class (a FusionStep subclass) and what the reports show
_target_: fusionlab.model.fusion.ConvEncDec
name: conv_encdec
label: conv_encdec            # method label in tables and plots
description: "conv + encoder-decoder, as in BEVFusion-MIT"
order: 6                 # table row order (lower first; steps without one come last)
