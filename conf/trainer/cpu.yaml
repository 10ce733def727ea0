# Lightning Trainer settings. precision: 32-true or bf16-mixed (1.2-1.7x faster fits on CPUs with bf16, but
# up to about a point lower mAP for camera_only and conv_se, paired by seed: docs/history.md, so 32-true stays the default).
name: cpu
accelerator: cpu
devices: 1
num_nodes: 1
strategy: auto
precision: 32-true
num_threads: null           # torch intra-op threads; null = torch's default
channels_last: true
compile: false              # true: torch.compile the detector's dense parts and loss (off: no gain on CPU, docs/history.md)
compile_cache_dir: ${paths.cache_dir}/compile   # inductor's compiled kernels and graphs, reused by later runs
log_every_n_steps: 5
progress: auto              # auto: rich bar when interactive, quiet in sweeps/CI; true/false to force
