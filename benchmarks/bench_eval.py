"""fusionlab's nuScenes metrics vs the official devkit on the same boxes: time and agreement.

    .venv/bin/python benchmarks/bench_eval.py [--samples 500] [--boxes 40] [--seed 0]

Builds one random set of ground truth and predictions (all 10 classes, misses, duplicates,
false positives, score ties, NaN velocities, boxes beyond range, zero-point GT), hands the
devkit its ``DetectionBox``/``EvalBoxes`` and fusionlab the same boxes read back from them (so
both see identical floats, yaw included), and times
- devkit: ``filter_eval_boxes`` (range, points) + ``DetectionEval.evaluate``;
- fusionlab: ``fusionlab.eval.evaluate`` (validation, filtering, matching, metrics).
Prints both times, their ratio and the largest absolute difference over every metric. Each run appends a
row to benchmarks/results/bench_eval.csv (``--no-record``: print only).

    .venv/bin/python benchmarks/bench_eval.py --bootstrap [--samples 800] [--resamples 1000]

times the bootstrap of mAP over val samples on a job the size of a synthetic ``backbone=small``
evaluation (800 samples, 6 classes, ~26 GT and 200 predictions per sample, float32 scores):
the old way, ``evaluate`` on every resample's duplicated-key val set (timed on ``--old-resamples``
and extrapolated), against ``weighted_mAP`` on all resamples at once, and their largest difference.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from record import record, strip_record_flag

from fusionlab.analysis.stats import draw_weights, resample
from fusionlab.eval.devkit import (
    devkit_evaluate_boxes,
    from_eval_boxes,
    max_abs_diff,
    to_eval_boxes,
)
from fusionlab.eval.nuscenes import NUSCENES_CLASSES, SYNTHETIC_CLASSES, evaluate, weighted_mAP

ATTRS = {"car": "vehicle", "truck": "vehicle", "bus": "vehicle", "trailer": "vehicle",
         "construction_vehicle": "vehicle", "pedestrian": "pedestrian", "motorcycle": "cycle",
         "bicycle": "cycle"}
ATTR_VALUES = {"vehicle": ("vehicle.moving", "vehicle.parked", "vehicle.stopped"),
               "pedestrian": ("pedestrian.moving", "pedestrian.standing", "pedestrian.sitting_lying_down"),
               "cycle": ("cycle.with_rider", "cycle.without_rider")}


def _attr(rng, names):
    out = []
    for n in names:
        vals = ATTR_VALUES.get(ATTRS.get(n, ""), ())
        out.append(vals[rng.integers(len(vals))] if vals else "")
    return np.array(out, dtype=object)


def make_case(n_samples: int, n_boxes: int, seed: int, classes=NUSCENES_CLASSES, n_pred: int | None = None,
              extent: float = 55.0, decimals: int | None = 3):
    """~n_boxes GT and ~n_pred (default n_boxes) predictions per sample within +-extent m; scores
    rounded to ``decimals`` (None: float32 scores, as a model's)."""
    rng = np.random.default_rng(seed)
    gt, pred = {}, {}
    n_pred = n_boxes if n_pred is None else n_pred
    for s in range(n_samples):
        m = int(rng.poisson(n_boxes))
        names = rng.choice(classes, m)
        center = np.c_[rng.uniform(-extent, extent, (m, 2)), rng.normal(0, 1, m)]
        size = rng.uniform(0.3, 8.0, (m, 3))
        yaw = rng.uniform(-np.pi, np.pi, m)
        vel = rng.normal(0, 3, (m, 2))
        vel[rng.random(m) < 0.05] = np.nan
        key = f"sample{s:05d}"
        gt[key] = dict(center=center, size=size, yaw=yaw, velocity=vel, name=names.astype(object),
                       attribute=_attr(rng, names), num_pts=rng.integers(0, 20, m))
        hit = rng.random(m) < 0.8
        k = int(hit.sum())
        n_fp = max(0, int(rng.poisson(n_pred)) - k)
        fp_names = rng.choice(classes, n_fp)
        p_names = np.r_[names[hit], fp_names]
        p_center = np.r_[center[hit] + np.c_[rng.normal(0, 1.0, (k, 2)), rng.normal(0, 0.3, k)],
                         np.c_[rng.uniform(-extent, extent, (n_fp, 2)), np.zeros(n_fp)]]
        p_vel = np.r_[vel[hit] + rng.normal(0, 1, (k, 2)), rng.normal(0, 3, (n_fp, 2))]
        p_vel[rng.random(len(p_vel)) < 0.05] = np.nan
        n = len(p_names)
        order = rng.permutation(n)
        pred[key] = dict(
            center=p_center[order],
            size=np.r_[size[hit] * rng.lognormal(0, 0.15, (k, 3)), rng.uniform(0.3, 8, (n_fp, 3))][order],
            yaw=np.r_[yaw[hit] + rng.normal(0, 0.4, k), rng.uniform(-np.pi, np.pi, n_fp)][order],
            velocity=p_vel[order], name=p_names[order].astype(object),
            attribute=_attr(rng, p_names[order]),
            score=np.round(rng.random(n), decimals) if decimals is not None  # 3: plenty of exact ties
            else rng.random(n).astype(np.float32).astype(float))
    return gt, pred


def bench_bootstrap(args) -> None:
    """Old (every resample evaluated) vs new (weighted_mAP) bootstrap of mAP, synthetic preset."""
    gt, pred = make_case(args.samples, 26, args.seed, SYNTHETIC_CLASSES, n_pred=200, extent=32.0,
                         decimals=None)
    keys = sorted(gt)
    gt, pred = {k: gt[k] for k in keys}, {k: pred[k] for k in keys}
    n_gt = sum(len(v["name"]) for v in gt.values())
    n_pred = sum(len(v["name"]) for v in pred.values())
    print(f"{args.samples} samples, {n_gt} GT boxes, {n_pred} predictions, synthetic preset, "
          f"{args.resamples} resamples")
    weights = draw_weights(len(keys), args.resamples, args.seed)
    rng = np.random.default_rng(args.seed)   # the same draws, one resample at a time
    t0 = time.perf_counter()
    old = []
    for _ in range(args.old_resamples):
        picks = rng.integers(0, len(keys), len(keys))
        old.append(evaluate(resample(gt, keys, picks), resample(pred, keys, picks), "synthetic",
                            truncate=True)["mAP"])
    t_old = (time.perf_counter() - t0) / args.old_resamples * args.resamples
    t0 = time.perf_counter()
    new = weighted_mAP(gt, pred, weights, "synthetic", truncate=True)
    t_new = time.perf_counter() - t0
    diff = np.max(np.abs(new[:args.old_resamples] - np.array(old)))
    print(f"old (evaluate per resample): {t_old:8.1f} s   (extrapolated from {args.old_resamples} "
          f"resamples to {args.resamples})")
    print(f"new (weighted_mAP)         : {t_new:8.1f} s   (all {args.resamples} resamples)")
    print(f"speed-up                   : {t_old / t_new:8.1f} x")
    adjacent = [f"{k}#{c}" for k, n in zip(keys, weights[0]) for c in range(n)]
    exact = evaluate({a: gt[a.rsplit("#", 1)[0]] for a in adjacent},
                     {a: pred[a.rsplit("#", 1)[0]] for a in adjacent}, "synthetic", truncate=True)["mAP"]
    print(f"max |mAP difference| over the first {args.old_resamples} resamples: {diff:.3g} (equal "
          f"scores mixing a true and a false positive: the old way orders them by pick position)")
    print(f"|mAP difference| to evaluate on resample 0 with each sample's copies adjacent: "
          f"{abs(new[0] - exact):.3g}")
    record("bench_eval", {"mode": "bootstrap", "samples": args.samples, "gt_boxes": n_gt,
                          "predictions": n_pred, "resamples": args.resamples,
                          "baseline_s": t_old, "fusionlab_s": t_new, "speed_up": t_old / t_new,
                          "max_diff": float(diff)})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=None, help="val samples (default 500)")
    ap.add_argument("--boxes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=5, help="fusionlab runs (the best time counts)")
    ap.add_argument("--devkit-repeat", type=int, default=2, help="devkit runs (the best counts)")
    ap.add_argument("--bootstrap", action="store_true",
                    help="time the bootstrap of mAP instead (default --samples 800)")
    ap.add_argument("--resamples", type=int, default=1000, help="bootstrap resamples")
    ap.add_argument("--old-resamples", type=int, default=20,
                    help="resamples the old way is timed on (then extrapolated)")
    args = ap.parse_args(strip_record_flag())
    if args.bootstrap:
        args.samples = 800 if args.samples is None else args.samples
        bench_bootstrap(args)
        return
    args.samples = 500 if args.samples is None else args.samples

    gt, pred = make_case(args.samples, args.boxes, args.seed)
    keys = list(pred)
    gtb, prb = to_eval_boxes(gt, "gt", keys), to_eval_boxes(pred, "pred", keys)
    gt_f, pred_f = from_eval_boxes(gtb, "gt"), from_eval_boxes(prb, "pred")
    n_gt = sum(len(v["name"]) for v in gt_f.values())
    n_pred = sum(len(v["name"]) for v in pred_f.values())
    print(f"{args.samples} samples, {n_gt} GT boxes ({n_gt / args.samples:.1f}/sample), "
          f"{n_pred} predictions ({n_pred / args.samples:.1f}/sample), 10 classes")

    t_dev = np.inf
    for i in range(max(1, args.devkit_repeat)):
        if i:  # filter_eval_boxes filters in place: start each run from fresh boxes
            gtb, prb = to_eval_boxes(gt, "gt", keys), to_eval_boxes(pred, "pred", keys)
        t0 = time.perf_counter()
        ref = devkit_evaluate_boxes(gtb, prb, "detection_cvpr_2019")
        t_dev = min(t_dev, time.perf_counter() - t0)

    t_fl = np.inf
    for _ in range(max(1, args.repeat)):
        t0 = time.perf_counter()
        ours = evaluate(gt_f, pred_f, "detection_cvpr_2019")
        t_fl = min(t_fl, time.perf_counter() - t0)

    diff = max_abs_diff(ours, ref)
    diff_own_yaw = max_abs_diff(evaluate(gt, pred, "detection_cvpr_2019"), ref)
    print(f"boxes evaluated after filtering: {ours['num_gt']} GT, {ours['num_pred']} predictions")
    print(f"mAP {ours['mAP']:.6f} (devkit {ref['mAP']:.6f})  NDS {ours['NDS']:.6f} (devkit {ref['NDS']:.6f})")
    print(f"devkit    : {t_dev:8.3f} s   (best of {args.devkit_repeat})")
    print(f"fusionlab : {t_fl:8.3f} s   (best of {args.repeat})")
    print(f"speed-up  : {t_dev / t_fl:8.1f} x")
    print(f"max |metric difference| : {diff:.3g}  (same floats as the devkit's boxes)")
    print(f"max |metric difference| : {diff_own_yaw:.3g}  (fusionlab's own yaw, before the quaternion "
          f"round trip)")
    record("bench_eval", {"mode": "devkit", "samples": args.samples, "gt_boxes": n_gt,
                          "predictions": n_pred, "baseline_s": t_dev, "fusionlab_s": t_fl,
                          "speed_up": t_dev / t_fl, "max_diff": float(diff)})


if __name__ == "__main__":
    main()
