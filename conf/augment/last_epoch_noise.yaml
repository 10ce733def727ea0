# misalignment noise on the training samples of the final epoch only (the paper's "augmented")
name: last_epoch_noise
epochs: 1                                      # number of final epochs with noise
lr: null                                       # their learning rate; null = the schedule's (1e-5 in the last epoch)
misalign: {trans: 0.1, rot: 1.0, space: metric} # trans: metres, rot: degrees, as in corruption
# seed tag of the per-sample draws; 'misalign' = exactly the noise the evaluation under
# trans10_rot1 draws for the same sample, as in the authors' code
purpose: misalign
label: aug   # what the reports append to the step's label: "ours + aug"
