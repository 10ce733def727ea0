"""End-to-end training speed: a whole short ``fit`` per mode, with data, per-epoch validation and
checkpointing, so the number a user feels is measured and not only the step.

    python benchmarks/bench_fit.py [--modes eager,compile,bf16,compile-bf16]
                                   [--fusion lidar_only camera_only conv_se] [--train 32] [--val 16]
                                   [--epochs 2] [--threads 1] [overrides...]

Each mode trains every model of ``--fusion`` in order through ``experiment.train_model`` (the code a
job runs: the Trainer, the DataModule and its workers, validation every epoch scored by the
evaluator, the checkpoint before the final epoch and the final one) into a fresh model cache, so
a fusion model starts from the streams trained just before it in the same mode (loaded and, with
``schedule.freeze_camera``, the camera frozen), as in the paper's protocol. The sample cache is the
usual one (built once). Per model and mode it prints the whole ``train_s`` of ``train.json``, the
part that was compiling (``compile_s``), where the fit loop's time went (training steps, waiting
for batches, validation forward passes, the evaluator, the rest), and the speed-up of the total
against eager fp32 measured in the same run. Modes run one after the other in one process.
Each model and mode is one row of benchmarks/results/bench_fit.csv (``--no-record``: print only).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import lightning.pytorch as pl
from hydra import compose, initialize_config_dir
from record import record, strip_record_flag

from fusionlab import experiment
from fusionlab.cli import CONFIG_DIR
from fusionlab.train.cache import INFO, ModelCache, model_key

MODES = {  # name: (trainer.precision, trainer.compile)
    "eager": ("32-true", False),
    "compile": ("32-true", True),
    "bf16": ("bf16-mixed", False),
    "compile-bf16": ("bf16-mixed", True),
}


class LoopTimer(pl.Callback):
    """Where a fit's time goes: training steps (forward, backward, optimizer), waiting for the next
    batch, validation (the detector's forward and decoding) and the evaluator (scoring the boxes)."""

    def __init__(self):
        self.t = {"step": 0.0, "data": 0.0, "val": 0.0, "evaluator": 0.0}
        self._mark = self._batch = self._val = 0.0

    def on_fit_start(self, trainer, pl_module) -> None:
        pl_module.evaluator = _TimedEvaluator(pl_module.evaluator, self.t)

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self._mark = time.perf_counter()

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self._batch = time.perf_counter()
        self.t["data"] += self._batch - self._mark

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self._mark = time.perf_counter()
        self.t["step"] += self._mark - self._batch

    def on_validation_start(self, trainer, pl_module) -> None:
        self._val = time.perf_counter()

    def on_validation_end(self, trainer, pl_module) -> None:
        self.t["val"] += time.perf_counter() - self._val


class _TimedEvaluator:
    """The module's evaluator with its scoring call timed (gt_of / pred_of pass through)."""

    def __init__(self, inner, totals: dict):
        self.inner, self.totals = inner, totals

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def __call__(self, gt, pred):
        t = time.perf_counter()
        try:
            return self.inner(gt, pred)
        finally:
            self.totals["evaluator"] += time.perf_counter() - t


def _cpu_seconds() -> float:
    """CPU seconds of this process and of its finished children (the DataLoader workers of past
    epochs, inductor's compiler processes): the work done, which a shared machine's other load
    inflates much less than the wall time."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def fit_mode(overrides: list[str], mode: str, fusions: list[str], root: Path) -> dict[str, dict]:
    """Train ``fusions`` in one mode into a fresh model cache ``root``; figures per model."""
    precision, compiled = MODES[mode]
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=[
            *overrides, f"trainer.precision={precision}", f"trainer.compile={str(compiled).lower()}"])
    experiment.validate_config(cfg)
    experiment._reset_process_state(cfg)
    experiment._quiet_lightning()
    ctx = experiment.make_context(cfg, out_dir=root)
    ctx.models = ModelCache(root / "models")
    out = {}
    for fusion in fusions:
        timer = LoopTimer()
        key = model_key(cfg, fusion, {"name": "none"})
        cpu = _cpu_seconds()
        entry = ctx.models.get_or_train(key, lambda tmp, f=fusion, k=key, cb=timer: experiment.train_model(
            ctx, f, {"name": "none"}, tmp, k, extra_callbacks=[cb]))
        cpu = _cpu_seconds() - cpu
        info = json.loads((entry / INFO).read_text())
        t = dict(timer.t, val=timer.t["val"] - timer.t["evaluator"])  # the evaluator runs inside
        out[fusion] = {"train_s": info["train_s"], "cpu_s": cpu, "compile_s": info["compile_s"], **t,
                       "rest": info["train_s"] - sum(t.values()), "mAP": (info["val_metrics"] or {}).get("mAP")}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--modes", default="eager,compile,bf16,compile-bf16",
                    help=f"comma-separated, from {', '.join(MODES)}")
    ap.add_argument("--fusion", nargs="*", default=["lidar_only", "camera_only", "conv_se"])
    ap.add_argument("--train", type=int, default=32, help="training samples (data.max_samples.train)")
    ap.add_argument("--val", type=int, default=16, help="val samples scored each epoch")
    ap.add_argument("--epochs", type=int, default=2, help="epochs of every model")
    ap.add_argument("--threads", type=int, default=None, help="trainer.num_threads")
    ap.add_argument("--repeat", type=int, default=1, help="run the modes in turn this many times")
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args(strip_record_flag())
    modes = list(dict.fromkeys(m.strip() for m in args.modes.split(",") if m.strip()))
    unknown = [m for m in modes if m not in MODES]
    if unknown:
        ap.error(f"--modes: unknown {unknown}; known {list(MODES)}")
    overrides = [f"data.max_samples.train={args.train}", f"data.max_samples.val={args.val}",
                 f"data.val_during_training={args.val}", f"schedule.epochs={args.epochs}",
                 f"schedule.lidar_pretrain_epochs={args.epochs}",
                 f"schedule.camera_pretrain_epochs={args.epochs}", "trainer.progress=false",
                 *([f"trainer.num_threads={args.threads}"] if args.threads else []), *args.overrides]
    runs = [(rep, m) for rep in range(args.repeat) for m in modes]
    with tempfile.TemporaryDirectory(prefix="bench_fit.") as tmp:
        results = {(rep, m): fit_mode(overrides, m, list(args.fusion), Path(tmp) / f"{rep}_{m}")
                   for rep, m in runs}
    import torch

    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; {' '.join(overrides)}")
    print("seconds per model; cpu_s: CPU seconds of the process and its finished workers; steps: "
          "training steps (forward, backward, optimizer); data: waiting for training batches; val: "
          "validation without the evaluator; rest: setup and checkpoints")
    print(f"{'fusion':<12} {'mode':<13} {'train_s':>8} {'cpu_s':>7} {'compile_s':>9} {'steps':>7} {'data':>6} "
          f"{'val':>6} {'evaluator':>9} {'rest':>6} {'vs eager':>8} {'w/o compile':>11} {'cpu vs eager':>12}")
    for fusion in args.fusion:
        for rep, mode in runs:
            base = results.get((rep, "eager"), {}).get(fusion)
            r = results[(rep, mode)][fusion]
            speed = f"{base['train_s'] / r['train_s']:7.2f}x" if base else "       -"
            net = f"{base['train_s'] / (r['train_s'] - r['compile_s']):10.2f}x" if base else "          -"
            cpu = f"{base['cpu_s'] / r['cpu_s']:11.2f}x" if base else "           -"
            print(f"{fusion:<12} {mode:<13} {r['train_s']:8.1f} {r['cpu_s']:7.1f} {r['compile_s']:9.1f} {r['step']:7.1f} "
                  f"{r['data']:6.1f} {r['val']:6.1f} {r['evaluator']:9.1f} {r['rest']:6.1f} {speed} {net} {cpu}")
            record("bench_fit", {
                "train_samples": args.train, "val_samples": args.val, "epochs": args.epochs,
                "run": rep + 1, "fusion": fusion, "mode": mode,
                **{k if k.endswith("_s") else f"{k}_s": r[k] for k in (
                    "train_s", "cpu_s", "compile_s", "step", "data", "val", "evaluator", "rest")},
                "vs_eager": base["train_s"] / r["train_s"] if base else ""})
    for rep in range(args.repeat):
        totals = {m: sum(r["train_s"] for r in results[(rep, m)].values()) for m in modes}
        if "eager" in totals:
            print(f"all models (run {rep + 1}): "
                  + ", ".join(f"{m} {t:.1f} s ({totals['eager'] / t:.2f}x)" for m, t in totals.items()))


if __name__ == "__main__":
    main()
