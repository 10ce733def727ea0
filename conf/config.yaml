# fusionlab: one job = find or train the model for this training config, evaluate it under
# the chosen corruption, write metrics.json. Groups select the parts; see README.
defaults:
  - paths: default
  - data: synthetic
  - backbone: small
  - fusion: conv_se
  - corruption: none
  - augment: none
  - schedule: paper
  - trainer: cpu
  - optional method: null     # a table row: a fusion step, or a combined row (conf/method/README.md)
  - scale: full               # smoke: the tiniest sizes, for tests and trying commands
  - _self_
  - experiment: null

seed: 0            # honoured even when 0
mode: train        # train: train (or reuse cached) then evaluate; eval: evaluate ckpt only
ckpt: null         # checkpoint for mode=eval
fail_fast: false   # true: a failing job raises (stops a sweep) instead of recording status failed
sweep:
  allow_failures: false   # true: a sweep whose jobs failed still exits 0 (the grid marks them)
  share_eval_mb: 1024     # MB a sweep's evaluations keep in one process for the next (the model and
                          # its streams' clean outputs; bit-identical results); a cell whose corruption
                          # reaches no sensor its model reads takes its clean cell's record
                          # (derived_from); 0 = off: every cell evaluated in full

hydra:
  callbacks:
    report:   # grid.csv/md/tex/png in the sweep root when a multirun ends
      _target_: fusionlab.analysis.callback.ReportCallback
      baseline: conv_se   # the corruption suite's RRA / CE baseline (robustness.md)
  job:
    name: fusionlab
    chdir: false
    config:
      override_dirname:
        exclude_keys: [sweep.allow_failures, sweep.share_eval_mb]   # how a sweep runs is not part of a job's name
  run:
    dir: ${paths.output_dir}/runs/${now:%Y-%m-%d_%H-%M-%S-%f}
  sweep:
    dir: ${paths.output_dir}/sweeps/${now:%Y-%m-%d_%H-%M-%S-%f}
    subdir: ${hydra:job.num}_${job_dirname:${hydra:job.override_dirname}}   # long override lists shortened (fusionlab/cli.py)
