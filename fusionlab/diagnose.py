"""``python -m fusionlab.diagnose [overrides]``: what kind of errors a trained model makes.

For the cached model of the config (``fusion=``, ``seed=`` and the rest, as a job would use it;
nothing is trained here), per class: AP, AOE and AVE, and the error breakdown of
``fusionlab.eval.errors`` (front/back flips, velocity sign, axis swap, scale, still against
moving objects), on

- ``val``: the val split, clean (what every job scores);
- ``val_no_dt``: the same with every sweep's time offset set to 0 (what the LiDAR stream takes
  from the sweep times: if velocity is read from them, AVE rises);
- ``train``: the first ``+diagnose.train_samples=N`` (default 100) training samples, unaugmented
  (a gap to ``val`` is generalisation; the same errors on both are not): the train-set fit;
- for a fused model, ``val_no_camera`` and ``val_no_lidar``: the same val samples with that
  sensor's BEV map replaced by zeros before the fusion step (``zeroed``), so the drop from
  ``val`` is what the model takes from that sensor, per class and per distance band;
- for a model with a camera, ``camera_depth``: the view transform's expected depth against the
  nearest LiDAR return on labelled objects' pixels, per distance band (``camera_depth``).

``+diagnose.val_samples=N`` scores only the first N val samples (default all). Prints one table
per set and writes ``diagnose.json`` into the Hydra run directory.
"""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig

from .data.batch import collate
from .data.sample import Sample
from .data.transforms import resize_images
from .eval.errors import format_breakdown
from .utils import CONFIG_DIR


def without_sweep_times(sample: Sample) -> Sample:
    """The sample with every sweep's time offset set to 0 (points and poses unchanged)."""
    return replace(sample, sweeps=tuple(replace(sw, dt=0.0) for sw in sample.sweeps))


@contextmanager
def zeroed(detector, sensor: str):
    """Within the block, ``detector``'s ``sensor`` stream ("camera" or "lidar") outputs zeros of
    its BEV map's shape, so the fusion step sees the other sensor alone; a diagnostic only (a
    forward hook, removed on exit: no evaluation of a job ever runs under it)."""
    stream = getattr(detector, sensor, None)
    if stream is None:
        raise ValueError(f"fusion {detector.fusion.name!r} has no {sensor} stream to zero")
    handle = stream.register_forward_hook(lambda _module, _inputs, out: torch.zeros_like(out))
    try:
        yield detector
    finally:
        handle.remove()


def band_line(metrics: dict) -> str:
    """mAP per distance band, one line."""
    bands = metrics.get("by_range") or {}
    return "mAP by distance: " + ", ".join(f"{b} {v['mAP']:.4f}" for b, v in bands.items())


def score(ctx, detector, keys: list[str], transform=None, batch_size: int = 4) -> dict:
    """The evaluator's metrics (with ``errors``) of ``detector`` on ``keys``."""
    from .train.evaluation import make_evaluator

    evaluator = make_evaluator(str(ctx.cfg.data.eval), ctx.classes, ctx.reader)
    gt, pred = {}, {}
    detector.eval()
    for i in range(0, len(keys), batch_size):
        samples = [ctx.samples.get(k) for k in keys[i:i + batch_size]]
        if transform is not None:
            samples = [transform(s) for s in samples]
        samples = [resize_images(s, ctx.cfg.backbone.image_size) for s in samples]
        with torch.no_grad():
            preds = detector.predict(collate(samples))
        for s, p in zip(samples, preds):
            gt[s.key], pred[s.key] = evaluator.gt_of(s), evaluator.pred_of(p)
    return evaluator(gt, pred)


def diagnose(cfg: DictConfig, out_dir: Path) -> dict:
    from . import experiment
    from .corrupt import build_augment
    from .train.builders import new_detector
    from .train.cache import model_key

    ctx = experiment.make_context(cfg, out_dir)
    fusion = str(cfg.fusion.name)
    key = model_key(cfg, fusion, cfg.augment)
    if not ctx.models.has(key):
        raise FileNotFoundError(
            f"no cached model {key} for this config (fusion={fusion}, seed={cfg.seed}, "
            f"augment={build_augment(cfg.augment).name}); run `python -m fusionlab` with the same "
            f"overrides first")
    detector = new_detector(ctx, fusion)
    ckpt = experiment.load_checkpoint(ctx.models.entry(key) / "model.ckpt")
    detector.load_state_dict(experiment.detector_state(ckpt))
    opts = cfg.get("diagnose", {})
    n_train = int(opts.get("train_samples", 100))
    n_val = opts.get("val_samples")
    val_keys = ctx.val_keys if n_val is None else ctx.val_keys[: int(n_val)]
    sets = {"val": score(ctx, detector, val_keys),
            "val_no_dt": score(ctx, detector, val_keys, without_sweep_times),
            "train": score(ctx, detector, ctx.train_keys[:n_train])}
    if detector.camera is not None and detector.lidar is not None:
        for sensor in ("camera", "lidar"):
            with zeroed(detector, sensor):
                sets[f"val_no_{sensor}"] = score(ctx, detector, val_keys)
    kept = ("mAP", "NDS", "mAOE", "mAVE", "per_class", "errors", "by_range")
    out = {"model": key, **{name: {k: m[k] for k in kept if k in m} for name, m in sets.items()}}
    if detector.camera is not None:
        out["camera_depth"] = camera_depth(ctx, detector, val_keys)
    (out_dir / "diagnose.json").write_text(json.dumps(out, indent=1, default=float))
    for name, m in sets.items():
        print(format_breakdown(name, m), band_line(m), sep="\n", end="\n\n")
    if "camera_depth" in out:
        print(format_depth(out["camera_depth"]))
    return out


DEPTH_BANDS = ((0.0, 10.0), (10.0, 20.0), (20.0, 32.0), (32.0, float("inf")))
"""Ego-distance bands (m) of the depth report."""


def camera_depth(ctx, detector, keys: list[str], batch_size: int = 4) -> dict:
    """The camera's depth: per distance band of the LiDAR returns inside labelled boxes, the
    view transform's expected depth (sum of bin centre x probability) and its most likely bin at
    the feature cell the return projects into, against the nearest such return's camera depth.
    Returns per band the cells, the expected depth's mean error (bias), mean absolute error and
    share within one depth bin, and the most likely bin's mean absolute error and share."""
    lss = detector.camera.lss
    centres = lss.d_min + (torch.arange(lss.num_depth, dtype=torch.float32) + 0.5) * lss.d_step
    captured: list[torch.Tensor] = []
    hook = lss.depth_net.register_forward_hook(
        lambda _m, _i, out: captured.append(out[:, : lss.num_depth].softmax(1)))
    errors: dict[int, list[float]] = {i: [] for i in range(len(DEPTH_BANDS))}
    mode_errors: dict[int, list[float]] = {i: [] for i in range(len(DEPTH_BANDS))}
    detector.eval()
    try:
        for i in range(0, len(keys), batch_size):
            samples = [resize_images(ctx.samples.get(k), ctx.cfg.backbone.image_size)
                       for k in keys[i:i + batch_size]]
            batch = collate(samples)
            captured.clear()
            with torch.no_grad():
                detector.camera(batch.images, batch.lidar2img)
            expected = (captured[0] * centres.view(1, -1, 1, 1)).sum(1)  # (B*C, fh, fw)
            mode = centres[captured[0].argmax(1)]  # the most likely bin's centre
            ncam = batch.images.shape[1]
            ih, iw = batch.images.shape[-2:]
            for b, s in enumerate(samples):
                for depth_map, into in ((expected, errors), (mode, mode_errors)):
                    for band, err in _depth_errors(s, batch.lidar2img[b].double(),
                                                   depth_map[b * ncam:(b + 1) * ncam], (ih, iw)):
                        into[band].append(err)
    finally:
        hook.remove()
    out = {}
    for band, (lo, hi) in enumerate(DEPTH_BANDS):
        e = torch.tensor(errors[band], dtype=torch.float64)
        m = torch.tensor(mode_errors[band], dtype=torch.float64)
        name = f"{lo:g}-{hi:g}m" if hi != float("inf") else f"{lo:g}m+"
        nan = float("nan")
        out[name] = {"cells": len(e),
                     "bias": float(e.mean()) if len(e) else nan,
                     "abs": float(e.abs().mean()) if len(e) else nan,
                     "within_bin": float((e.abs() <= lss.d_step).double().mean()) if len(e) else nan,
                     "mode_abs": float(m.abs().mean()) if len(m) else nan,
                     "mode_within_bin": float((m.abs() <= lss.d_step).double().mean())
                     if len(m) else nan}
    return out


def _depth_errors(sample: Sample, lidar2img: torch.Tensor, expected: torch.Tensor, image_hw):
    """(band, expected - LiDAR depth) per feature cell hit by a keyframe return inside a box."""
    from .eval.geometry import points_in_box
    from .model.camera import project_to_cells

    xyz = sample.sweeps[0].points[:, :3].astype(np.float64)
    boxes = sample.boxes
    if not len(boxes) or not len(xyz):
        return []
    inside = np.zeros(len(xyz), bool)
    for center, size, yaw in zip(boxes.center, boxes.size, boxes.yaw):
        inside |= points_in_box(xyz, center, size, yaw)
    pts = torch.as_tensor(xyz[inside])
    ncam, fh, fw = expected.shape
    dist = torch.linalg.norm(pts[:, :2], dim=1)
    cells, depths = project_to_cells(pts, lidar2img, image_hw, (fh, fw))
    out = []
    for c in range(ncam):
        ok = cells[c] < fh * fw
        cell = cells[c][ok]
        if not len(cell):
            continue
        zc, dc = depths[c][ok], dist[ok]
        order = torch.argsort(zc, descending=True)  # the nearest return per cell is written last
        nearest = torch.full((fh * fw,), float("nan"), dtype=torch.float64)
        band_of = torch.zeros(fh * fw, dtype=torch.long)
        nearest[cell[order]] = zc[order]
        band_of[cell[order]] = torch.bucketize(dc[order], torch.tensor(
            [hi for _, hi in DEPTH_BANDS[:-1]], dtype=torch.float64), right=True)
        hit = ~torch.isnan(nearest)
        err = expected[c].reshape(-1).double()[hit] - nearest[hit]
        out += list(zip(band_of[hit].tolist(), err.tolist()))
    return out


def format_depth(depth: dict) -> str:
    """The depth report as one Markdown table."""
    lines = ["### camera_depth: expected depth minus the nearest LiDAR return on objects", "",
             "| band | cells | bias (m) | mean abs (m) | within one bin | mode: mean abs (m) | "
             "mode: within one bin |", "|---|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {b} | {v['cells']} | {v['bias']:.2f} | {v['abs']:.2f} | {v['within_bin']:.2f} | "
              f"{v['mode_abs']:.2f} | {v['mode_within_bin']:.2f} |" for b, v in depth.items()]
    return "\n".join(lines)


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def main(cfg: DictConfig) -> None:
    """A missing model or a bad value ends in one line naming it (exit 2), not a traceback."""
    from hydra.core.hydra_config import HydraConfig

    try:
        diagnose(cfg, Path(HydraConfig.get().runtime.output_dir))
    except (FileNotFoundError, ValueError) as err:
        print(f"fusionlab.diagnose: {err}", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
