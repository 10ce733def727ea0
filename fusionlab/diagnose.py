"""``python -m fusionlab.diagnose [overrides]``: what kind of errors a trained model makes.

For the cached model of the config (``fusion=``, ``seed=`` and the rest, as a job would use it;
nothing is trained here), per class: AP, AOE and AVE, and the error breakdown of
``fusionlab.eval.errors`` (front/back flips, velocity sign, axis swap, scale, still against
moving objects), on

- ``val``: the val split, clean (what every job scores);
- ``val_no_dt``: the same with every sweep's time offset set to 0 (what the LiDAR stream takes
  from the sweep times: if velocity is read from them, AVE rises);
- ``train``: the first ``+diagnose.train_samples=N`` (default 100) training samples, unaugmented
  (a gap to ``val`` is generalisation; the same errors on both are not).

Prints one table per set and writes ``diagnose.json`` into the Hydra run directory.
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import hydra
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
    n_train = int(cfg.get("diagnose", {}).get("train_samples", 100))
    sets = {"val": score(ctx, detector, ctx.val_keys),
            "val_no_dt": score(ctx, detector, ctx.val_keys, without_sweep_times),
            "train": score(ctx, detector, ctx.train_keys[:n_train])}
    out = {"model": key, **{name: {k: m[k] for k in ("mAP", "NDS", "mAOE", "mAVE", "per_class", "errors")}
                            for name, m in sets.items()}}
    (out_dir / "diagnose.json").write_text(json.dumps(out, indent=1, default=float))
    for name, m in sets.items():
        print(format_breakdown(name, m), end="\n\n")
    return out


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
