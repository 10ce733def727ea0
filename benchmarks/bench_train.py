"""Training speed of the default model: samples/s, FLOPs per step, achieved GFLOP/s vs a matmul.

    python benchmarks/bench_train.py [--fusion ours conv_se ...] [--steps 10] [--bf16] [--profile]
                                     [overrides...]

Measures the real training step (DataLoader with collate, pillar scatter, LSS splat, losses,
backward, AdamW step) at the configured size, and in the same run a dense fp32 matmul as the
reference of what this machine can do. Prints one line per fusion step. ``--profile`` adds, per
fusion step, where the step's time goes (torch.profiler, operators by self CPU time), which is
what says why the ratio is what it is.
"""

from __future__ import annotations

import argparse
import time

import torch
from hydra import compose, initialize_config_dir
from torch.profiler import ProfilerActivity, profile
from torch.utils.flop_counter import FlopCounterMode

from fusionlab.cli import CONFIG_DIR
from fusionlab.experiment import make_context
from fusionlab.train.builders import build_datamodule, new_detector
from fusionlab.train.module import param_groups

ALL = ["add", "concat", "fc", "conv", "conv_encdec", "conv_se", "ours", "lidar_only", "camera_only"]


def matmul_gflops(n: int = 2048, reps: int = 10) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    t = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * n**3 * reps / (time.perf_counter() - t) / 1e9


def profile_table(step, batch, rows: int = 12) -> str:
    """The step's operators by self CPU time (one profiled step after the warm-up)."""
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        step(batch)
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows)


def bench(cfg, fusion: str, steps: int, bf16: bool, profile: bool = False) -> dict:
    ctx = make_context(cfg, out_dir=None)
    ctx.samples.prepare(ctx.train_keys[: steps * int(cfg.schedule.batch_size) + 8])
    detector = new_detector(ctx, fusion).train()
    if cfg.trainer.get("channels_last"):
        detector = detector.to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(param_groups(detector, 0.05), lr=1e-4)
    loader = build_datamodule(ctx).train_dataloader()

    def step(batch):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = detector(batch)["total"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(detector.parameters(), 35.0)
        opt.step()

    it = iter(loader)
    first = next(it)
    with FlopCounterMode(display=False) as counter:
        step(first)
    flops = counter.get_total_flops()
    step(first)  # warm-up
    table = profile_table(step, first) if profile else None
    wait = compute = 0.0
    n = 0
    t_all = time.perf_counter()
    for _ in range(steps):
        t = time.perf_counter()
        try:
            batch = next(it)
        except StopIteration:
            it = iter(loader)
            batch = next(it)
        wait += time.perf_counter() - t
        t = time.perf_counter()
        step(batch)
        compute += time.perf_counter() - t
        n += batch.size
    total = time.perf_counter() - t_all
    per_step = flops / first.size * (n / steps)
    return {"fusion": fusion, "samples_s": n / total, "gflop_step": per_step / 1e9,
            "gflops": per_step * steps / total / 1e9, "data_wait": wait / total, "profile": table}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fusion", nargs="*", default=ALL)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--bf16", action="store_true")
    ap.add_argument("--profile", action="store_true", help="print where each step's time goes")
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=args.overrides)
    ref = matmul_gflops()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, backbone={cfg.backbone.name}, "
          f"batch {cfg.schedule.batch_size}, {'bf16 autocast' if args.bf16 else 'fp32'}")
    print(f"reference fp32 matmul 2048^3: {ref:.1f} GFLOP/s")
    print(f"{'fusion':<12} {'samples/s':>9} {'GFLOP/step':>10} {'GFLOP/s':>8} {'ratio':>6} {'data wait':>9}")
    for fusion in args.fusion:
        r = bench(cfg, fusion, args.steps, args.bf16, args.profile)
        print(f"{fusion:<12} {r['samples_s']:9.2f} {r['gflop_step']:10.2f} {r['gflops']:8.1f} "
              f"{r['gflops'] / ref:6.2f} {r['data_wait']:8.1%}")
        if r["profile"]:
            print(r["profile"])


if __name__ == "__main__":
    main()
