"""A few minutes on one GPU: do `trainer=gpu`, both model sizes, evaluation and DDP run there?

    python benchmarks/gpu_check.py [--device cuda] [--steps 10] [--skip-cli]   (or gpu_check.sh)

1. The training step of conv_se at ``backbone=small`` and ``backbone=paper`` on synthetic data,
   bf16 autocast, ``--steps`` steps after two warm-up steps: samples/s and peak device memory.
2. One whole job through the CLI on the device (``experiment=smoke trainer=gpu``: both streams,
   the fusion model, one evaluation), in a temporary output directory.
3. With two or more GPUs, the same job as a 2-process DDP run (``trainer=ddp``).

Exits non-zero on the first failure, and at once where the device is missing. ``--device cpu``
runs the same checks on the CPU (what the test suite does, at its smallest sizes), so the script
is known to work before a GPU is lent.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time

import torch
from hydra import compose, initialize_config_dir

from fusionlab.cli import CONFIG_DIR
from fusionlab.experiment import make_context
from fusionlab.train.builders import build_datamodule, new_detector
from fusionlab.train.module import param_groups


def peak_memory_mb(device: torch.device) -> float:
    """Peak memory of the step: the device's allocator on CUDA, the process's RSS on the CPU."""
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def train_steps(backbone: str, device: torch.device, steps: int, overrides: list[str]) -> dict:
    """conv_se's training step at ``backbone``, bf16 autocast: samples/s and peak memory."""
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"backbone={backbone}", "data.num_workers=0",
                                                       *overrides])
    ctx = make_context(cfg, out_dir=None)
    ctx.samples.prepare(ctx.train_keys[: (steps + 2) * int(cfg.schedule.batch_size)])
    torch.manual_seed(0)
    detector = new_detector(ctx, "conv_se").to(device).train()
    opt = torch.optim.AdamW(param_groups(detector, 0.05), lr=1e-4)
    loader = build_datamodule(ctx).train_dataloader()
    batches = (b for _ in iter(int, 1) for b in loader)  # round and round: few samples at smoke size
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)

    def step() -> int:
        batch = next(batches).to(device)
        with torch.autocast(device.type, dtype=torch.bfloat16):
            loss = detector(batch)["total"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if not torch.isfinite(loss):
            raise RuntimeError(f"backbone={backbone}: the loss is {loss.item()}")
        return batch.size

    step(), step()  # warm-up
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    t, n = time.perf_counter(), 0
    for _ in range(steps):
        n += step()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return {"samples_s": n / (time.perf_counter() - t), "peak_mb": peak_memory_mb(device)}


def cli_job(args: list[str], name: str) -> float:
    """One `python -m fusionlab` job in a fresh output directory; its wall seconds."""
    with tempfile.TemporaryDirectory(prefix="fusionlab-gpu-check-") as out:
        env = {**os.environ, "FUSIONLAB_OUTPUT": out}
        t = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "fusionlab", *args, "fail_fast=true"], env=env)
        if done.returncode:
            raise RuntimeError(f"{name}: `python -m fusionlab {' '.join(args)}` exited {done.returncode}")
        return time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda", help="cuda (default) or cpu")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--backbones", default="small,paper", help="comma-separated model sizes")
    ap.add_argument("--skip-cli", action="store_true", help="only the training steps")
    ap.add_argument("overrides", nargs="*", help="config overrides for the training steps")
    args = ap.parse_args()
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("gpu_check: no CUDA device here (torch.cuda.is_available() is False)", file=sys.stderr)
        return 1
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    print(f"torch {torch.__version__}, device {name}")
    for backbone in [b.strip() for b in args.backbones.split(",") if b.strip()]:
        r = train_steps(backbone, device, args.steps, args.overrides)
        print(f"conv_se backbone={backbone} bf16: {r['samples_s']:.2f} samples/s, peak memory "
              f"{r['peak_mb']:.0f} MiB")
    if not args.skip_cli:
        trainer = ["trainer=gpu"] if device.type == "cuda" else ["trainer=cpu"]
        s = cli_job(["experiment=smoke", *trainer], "one job")
        print(f"experiment=smoke {trainer[0]} (two streams, conv_se, one evaluation): {s:.0f} s")
        if device.type == "cuda" and torch.cuda.device_count() >= 2:
            s = cli_job(["experiment=smoke", "trainer=ddp", "trainer.accelerator=gpu", "trainer.devices=2"],
                        "DDP")
            print(f"experiment=smoke trainer=ddp on 2 GPUs: {s:.0f} s")
        else:
            print("DDP: skipped (fewer than 2 GPUs)")
    print("gpu_check: all passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
