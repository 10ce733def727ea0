"""Training speed of the default model: samples/s, FLOPs per step, achieved GFLOP/s vs a matmul.

    python benchmarks/bench_train.py [--fusion ours conv_se ...] [--steps 10]
                                     [--modes eager,compile,bf16,compile-bf16] [--profile]
                                     [overrides...]

Measures the real training step (DataLoader with collate, pillar scatter, LSS splat, losses,
backward, AdamW step) at the configured size, in each mode: eager or ``torch.compile``d
(``Detector.compile_parts``, what ``trainer.compile=true`` does), fp32 or bf16 autocast. In the
same run it measures dense 2048^3 matmuls in fp32 and in bf16 as the reference of what this machine
can do in each precision. Prints one line per fusion step and mode: samples/s, the speed-up
against eager fp32 of the same run, the achieved GFLOP/s and its ratio to the matmul of its own
precision, the time spent waiting for data, and for compiled modes the compile time (spent in the
warm-up steps, outside the measurement). ``--profile`` adds, per fusion step and mode, where the
step's time goes (torch.profiler, operators by self CPU time). ``--bf16`` is ``--modes eager,bf16``.
Each fusion step and mode is one row of benchmarks/results/bench_train.csv (``--no-record``: print only).
"""

from __future__ import annotations

import argparse
import time

import torch
from hydra import compose, initialize_config_dir
from record import record, strip_record_flag
from torch.profiler import ProfilerActivity, profile
from torch.utils.flop_counter import FlopCounterMode

from fusionlab.cli import CONFIG_DIR
from fusionlab.experiment import make_context
from fusionlab.train.builders import build_datamodule, new_detector
from fusionlab.train.compiling import compile_seconds, use_compile_cache
from fusionlab.train.module import param_groups

ALL = ["add", "concat", "fc", "conv", "conv_encdec", "conv_se", "ours", "lidar_only", "camera_only"]


MODES = {"eager": (False, False), "compile": (True, False), "bf16": (False, True),
         "compile-bf16": (True, True)}  # name: (compiled, bf16 autocast)


def matmul_gflops(n: int = 2048, reps: int = 10, dtype=torch.float32) -> float:
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    a @ b
    t = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * n**3 * reps / (time.perf_counter() - t) / 1e9


def profile_table(step, batch, rows: int = 25) -> str:
    """The step's operators by self CPU time (one profiled step after the warm-up)."""
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        step(batch)
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows)


def bench(ctx, cfg, fusion: str, steps: int, mode: str, profile: bool = False,
          flops: float | None = None) -> dict:
    """One fusion step in one mode: ``steps`` timed steps after the warm-up (the compile)."""
    compiled, bf16 = MODES[mode]
    torch.manual_seed(0)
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

    def next_batch():
        nonlocal it
        try:
            return next(it)
        except StopIteration:
            it = iter(loader)
            return next(it)

    first = next_batch()
    if flops is None:
        with FlopCounterMode(display=False) as counter:
            step(first)
        flops = counter.get_total_flops() / first.size  # per sample, counted eager
    if compiled:
        detector.compile_parts()
    compiling = compile_seconds()
    for batch in (first, next_batch(), next_batch()):  # warm-up; compiled: the box count varies
        step(batch)
    compiling = compile_seconds() - compiling
    table = profile_table(step, first) if profile else None
    wait = 0.0
    n = 0
    t_all = time.perf_counter()
    for _ in range(steps):
        t = time.perf_counter()
        batch = next_batch()
        wait += time.perf_counter() - t
        step(batch)
        n += batch.size
    total = time.perf_counter() - t_all
    return {"fusion": fusion, "mode": mode, "samples_s": n / total, "gflop_step": flops * n / steps / 1e9,
            "gflops": flops * n / total / 1e9, "data_wait": wait / total, "compile_s": compiling,
            "flops": flops, "profile": table}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fusion", nargs="*", default=ALL)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--modes", default="eager", help=f"comma-separated, from {', '.join(MODES)}")
    ap.add_argument("--bf16", action="store_true", help="the same as --modes eager,bf16")
    ap.add_argument("--profile", action="store_true", help="print where each step's time goes")
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args(strip_record_flag())
    modes = ["eager", "bf16"] if args.bf16 else list(dict.fromkeys(
        m.strip() for m in args.modes.split(",") if m.strip()))
    unknown = [m for m in modes if m not in MODES]
    if unknown:
        ap.error(f"--modes: unknown {unknown}; known {list(MODES)}")
    modes = [m for m in MODES if m in modes]  # eager first: the others' speed-up is against it
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=args.overrides)
    if any(MODES[m][0] for m in modes):
        use_compile_cache(str(cfg.trainer.compile_cache_dir))
    ref = {"fp32": matmul_gflops(), "bf16": matmul_gflops(dtype=torch.bfloat16)}
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, backbone={cfg.backbone.name}, "
          f"batch {cfg.schedule.batch_size}, modes {','.join(modes)}")
    print(f"reference matmul 2048^3: fp32 {ref['fp32']:.1f} GFLOP/s, bf16 {ref['bf16']:.1f} GFLOP/s")
    print(f"{'fusion':<12} {'mode':<13} {'samples/s':>9} {'vs eager':>8} {'GFLOP/step':>10} {'GFLOP/s':>8} "
          f"{'ratio':>6} {'data wait':>9} {'compile_s':>9}")
    ctx = make_context(cfg, out_dir=None)
    ctx.samples.prepare(ctx.train_keys[: (args.steps + 4) * int(cfg.schedule.batch_size) + 8])
    for fusion in args.fusion:
        flops, base = None, None
        for mode in modes:
            r = bench(ctx, cfg, fusion, args.steps, mode, args.profile, flops)
            flops = r["flops"]
            base = r["samples_s"] if mode == "eager" else base
            speed = f"{r['samples_s'] / base:7.2f}x" if base else "       -"
            own = ref["bf16" if MODES[mode][1] else "fp32"]
            print(f"{fusion:<12} {mode:<13} {r['samples_s']:9.2f} {speed} {r['gflop_step']:10.2f} "
                  f"{r['gflops']:8.1f} {r['gflops'] / own:6.2f} {r['data_wait']:8.1%} {r['compile_s']:9.1f}",
                  flush=True)
            record("bench_train", {
                "backbone": cfg.backbone.name, "batch": int(cfg.schedule.batch_size), "steps": args.steps,
                "fusion": fusion, "mode": mode, "samples_s": r["samples_s"],
                "vs_eager": r["samples_s"] / base if base else "", "gflop_step": r["gflop_step"],
                "gflops": r["gflops"], "ratio": r["gflops"] / own, "data_wait": r["data_wait"],
                "compile_s": r["compile_s"], "matmul_fp32": ref["fp32"], "matmul_bf16": ref["bf16"]})
            if r["profile"]:
                print(r["profile"])


if __name__ == "__main__":
    main()
