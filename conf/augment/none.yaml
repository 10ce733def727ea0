# no training-time augmentation
name: none
epochs: 1                                      # number of final epochs with noise (noise is off: magnitudes 0)
misalign: {trans: 0.0, rot: 0.0, space: metric}
purpose: misalign
