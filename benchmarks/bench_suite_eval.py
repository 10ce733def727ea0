"""Where one corruption-suite evaluation job spends its wall time, stage by stage.

    OMP_NUM_THREADS=1 FUSIONLAB_OUTPUT=<outputs with a trained model cache> \\
        python benchmarks/bench_suite_eval.py [--repeat 2] fusion=conv_se corruption=fog \\
        data.splits.val=100 trainer.num_threads=1 data.num_workers=0

The overrides are a job's (Hydra syntax). The model must already be in the model cache: this
never trains. Stages, in a job's order: process start and imports (timed in a fresh
subprocess), Hydra compose, the job's context (reader, key lists, sample-cache check), the
model-cache lookup (checksums), checkpoint load, detector build, Trainer build, then the val
loop taken apart (sample decode from the cache, corruption, resize, collate, forward, box
decode, per-sample evaluator records), the evaluator itself, and writing predictions,
TensorBoard scalars and images. Finally the whole ``experiment.evaluate`` as a job runs it, and
again after a clean cell of the same model in the same process, as a sweep runs it (the model
and its streams' clean outputs shared, ``sweep.share_eval_mb``), and the cell as a sweep's job
takes it after its clean cell's job: derived from the clean record where the corruption reaches
no sensor the model reads (lidar_only under misalignment, say), else evaluated.

Prints figures for this machine and appends them to benchmarks/results/ (``--no-record``: print
only); nothing is asserted (tests never time anything).
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from record import record, strip_record_flag  # noqa: E402

from fusionlab import experiment  # noqa: E402
from fusionlab.cli import register_plain_methods  # noqa: E402
from fusionlab.corrupt import build_corruption  # noqa: E402
from fusionlab.data.batch import collate  # noqa: E402
from fusionlab.data.transforms import resize_images  # noqa: E402
from fusionlab.records import save_predictions  # noqa: E402
from fusionlab.train.cache import MODEL, model_key  # noqa: E402
from fusionlab.train.shared_eval import SHARED  # noqa: E402
from fusionlab.utils import CONFIG_DIR, git_commit  # noqa: E402

TIMES: dict[str, float] = {}


@contextmanager
def stage(name: str):
    t0 = time.perf_counter()
    yield
    TIMES[name] = TIMES.get(name, 0.0) + time.perf_counter() - t0


def subprocess_seconds(code: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return time.perf_counter() - t0


def breakdown(cfg, out: Path) -> None:
    """The stages of one evaluation, each timed on its own (the val loop unrolled by hand)."""
    from lightning.pytorch.loggers import TensorBoardLogger

    from fusionlab.train.builders import build_datamodule, build_trainer, new_detector
    from fusionlab.train.images import log_eval_images

    out.mkdir(parents=True, exist_ok=True)
    with stage("context (reader, keys, sample-cache check)"):
        experiment._reset_process_state(cfg)
        ctx = experiment.make_context(cfg, out)
    with stage("model-cache lookup (checksums)"):
        key = model_key(cfg, str(cfg.fusion.name), cfg.augment)
        if not ctx.models.has(key):
            raise SystemExit(f"no cached model {key} under {ctx.models.root}: this benchmark never trains")
        path = ctx.models.entry(key) / MODEL
    with stage("checkpoint load"):
        ckpt = experiment.load_checkpoint(path)
    with stage("detector build + load_state_dict"):
        detector = new_detector(ctx, str(cfg.fusion.name))
        detector.load_state_dict(experiment.detector_state(ckpt))
        detector.eval()
        if cfg.trainer.get("channels_last", False):
            detector.to(memory_format=torch.channels_last)
    with stage("module + Trainer build"):
        corruption = build_corruption(cfg.corruption).with_frames(ctx.samples)
        dm = build_datamodule(ctx, corruption=corruption)
        module = experiment._module(ctx, detector, str(cfg.fusion.name), 1, key, cfg.augment)
        logger = TensorBoardLogger(save_dir=str(out), name="tb", version="", default_hp_metric=False)
        build_trainer(ctx, 1, logger, [], validate_each_epoch=True)
    ds, ev = dm.val_set, module.evaluator
    bs = int(cfg.schedule.batch_size)
    gt, pred = {}, {}
    for start in range(0, len(ds.keys), bs):
        samples = []
        for k in ds.keys[start:start + bs]:
            with stage("sample decode (cache .npz)"):
                s = ds.cache.get(k)
            with stage(f"corruption ({cfg.corruption.name})"):
                s = ds.transform(s) if ds.transform is not None else s
            with stage("resize images"):
                s = resize_images(s, ds.image_size)
            samples.append(s)
        with stage("collate"):
            batch = collate(samples)
        with stage("forward (BEV features)"), torch.no_grad():
            feats = detector.bev_features(batch)["fused"]
        with stage("decode boxes"):
            boxes = detector.head.decode(feats)
        with stage("evaluator records per sample"):
            for s, p in zip(batch.samples, boxes):
                gt[s.key], pred[s.key] = ev.gt_of(s), ev.pred_of(p)
    with stage("evaluator (mAP/NDS, ranges, errors)"):
        metrics = ev(gt, pred)
    with stage("write predictions"):
        save_predictions(out, ev.box_gt(gt), pred, ev.config.to_dict(), ev.box_mAP_key)
    with stage("TensorBoard hparams + images"):
        logger.log_hyperparams(experiment.choices_of(cfg), {"hp/mAP": metrics["mAP"]})
        log_eval_images(logger.experiment, detector, dm, ctx.grid)
        logger.experiment.flush()


def whole(cfg, out: Path) -> float:
    """``experiment.evaluate`` as a job calls it (context included); seconds."""
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    experiment._reset_process_state(cfg)
    ctx = experiment.make_context(cfg, out)
    key = model_key(cfg, str(cfg.fusion.name), cfg.augment)
    if not ctx.models.has(key):
        raise SystemExit(f"no cached model {key}: this benchmark never trains")
    experiment.evaluate(ctx, ctx.models.entry(key) / MODEL)
    return time.perf_counter() - t0


def derived(cfg, clean_cfg, out: Path) -> float | None:
    """The cell as a sweep's job takes it after its clean cell ran as a job (``experiment.run``,
    which notes its record): ``evaluate_or_derive``'s seconds when the cell was derived from the
    clean record (its corruption reaches no sensor the model reads), else None."""
    from fusionlab.records import JobRecord

    experiment.run(clean_cfg, out / "clean-job")
    (out / "cell").mkdir(parents=True, exist_ok=True)
    experiment._reset_process_state(cfg)
    ctx = experiment.make_context(cfg, out / "cell")
    ckpt = ctx.models.entry(model_key(cfg, str(cfg.fusion.name), cfg.augment)) / MODEL
    record = JobRecord(status="running", choices=experiment.choices_of(cfg), git_commit=git_commit(),
                       config=experiment._config_record(cfg))
    lineage = ctx.models.lineage(cfg, str(cfg.fusion.name), ckpt)
    t0 = time.perf_counter()
    *_, source = experiment.evaluate_or_derive(ctx, ckpt, record, lineage)
    seconds = time.perf_counter() - t0
    return seconds if source is not None else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=1, help="breakdown repeats (figures are per job)")
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args(strip_record_flag())
    startup = {
        "python start": subprocess_seconds("pass"),
        "imports (fusionlab.experiment, torch, lightning)": subprocess_seconds("import fusionlab.experiment"),
    }
    register_plain_methods()
    t0 = time.perf_counter()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("config", overrides=args.overrides)
    startup["Hydra compose"] = time.perf_counter() - t0
    experiment.validate_config(cfg)
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeat):
            breakdown(cfg, Path(tmp) / f"b{r}")
        rows = {**startup, **{k: v / args.repeat for k, v in TIMES.items()}}
        total = sum(rows.values())
        print(f"# one eval job, {' '.join(args.overrides)}; {platform.processor() or platform.machine()}, "
              f"{torch.get_num_threads()} torch thread(s), commit {git_commit()[:10]}")
        for name, sec in rows.items():
            print(f"{name:<48} {sec:8.2f} s  {100 * sec / total:5.1f} %")
        print(f"{'sum':<48} {total:8.2f} s")
        with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
            off = compose("config", overrides=[*args.overrides, "sweep.share_eval_mb=0"])
            clean = compose("config", overrides=[*args.overrides, "corruption=none"])
        plain = whole(off, Path(tmp) / "plain")
        SHARED.clear()
        first = whole(clean, Path(tmp) / "clean")
        shared = whole(cfg, Path(tmp) / "shared")
        store = SHARED.store
        print(f"experiment.evaluate of this cell: unshared {plain:.2f} s; after a clean cell of the same "
              f"model in the same process {shared:.2f} s (the clean cell itself: {first:.2f} s; "
              f"stream outputs kept {store.bytes / 2**20:.0f} MB, {store.hits} reused, {store.misses} run; "
              f"by part: {dict(store.hits_by)})")
        derive_s = derived(cfg, clean, Path(tmp) / "derived")
        print("derived from the clean cell's record: " + ("no (the corruption reaches a sensor the "
              "model reads)" if derive_s is None else f"{derive_s:.2f} s"))
        record("bench_suite_eval", {
            "overrides": " ".join(args.overrides),
            **{re.sub(r"\W+", "_", name.split(" (")[0]).strip("_") + "_s": sec for name, sec in rows.items()},
            "sum_s": total, "eval_unshared_s": plain, "eval_shared_s": shared, "eval_clean_s": first,
            "eval_derived_s": "" if derive_s is None else derive_s})

if __name__ == "__main__":
    main()
