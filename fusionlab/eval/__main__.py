"""``python -m fusionlab.eval --gt GT.json --pred PRED.json [--preset synthetic]``: print metrics.

A job's saved ``gt.json.gz`` and ``predictions.json.gz`` are read as they are (gzip by the name).
``--errors`` adds the kind of yaw and velocity errors per class (``fusionlab.eval.errors``: flips,
sign, scale, still against moving objects), so a saved job can be diagnosed without its model.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from .errors import error_breakdown, format_breakdown
from .io import load_boxes
from .nuscenes import PRESETS, evaluate, format_table, with_ranges


def _strict(obj):
    """NaN (metrics the devkit skips for a class) -> null, so --out is strict JSON."""
    if isinstance(obj, dict):
        return {k: _strict(v) for k, v in obj.items()}
    if isinstance(obj, float) and math.isnan(obj):
        return None
    return obj


def check_writable(path: Path) -> None:
    """ValueError naming ``--out`` when it cannot be written, before any work is done."""
    if path.is_dir():
        raise ValueError(f"--out {path}: is a folder; give a file name")
    if not path.parent.is_dir():
        raise ValueError(f"--out {path}: folder {path.parent} does not exist")
    if not os.access(path.parent, os.W_OK):
        raise ValueError(f"--out {path}: folder {path.parent} is not writable")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fusionlab.eval", description=__doc__)
    ap.add_argument("--gt", required=True, help="ground-truth boxes (JSON, fusionlab.eval.io format)")
    ap.add_argument("--pred", required=True, help="predicted boxes (same format, with 'score')")
    ap.add_argument("--preset", default="detection_cvpr_2019",
                    help=f"nuScenes metric preset: {', '.join(PRESETS)} (default detection_cvpr_2019)")
    ap.add_argument("--class-range", nargs="+", default=[], metavar="CLASS=METRES",
                    help="replace the preset's range of these classes (e.g. car=20 pedestrian=15)")
    ap.add_argument("--kitti", action="store_true",
                    help="KITTI AP_R40/AP_R11 instead (boxes in the KITTI camera-frame fields)")
    ap.add_argument("--truncate", action="store_true",
                    help="keep the top max_boxes_per_sample predictions instead of failing")
    ap.add_argument("--errors", action="store_true",
                    help="also the yaw and velocity error breakdown per class (nuScenes-style only)")
    ap.add_argument("--out", help="also write the metrics as JSON here")
    args = ap.parse_args(argv)
    try:
        if args.out:
            check_writable(Path(args.out))
        if args.kitti and (args.class_range or args.errors):
            raise ValueError("--class-range and --errors are for the nuScenes-style metrics, "
                             "not --kitti")
        gt, pred = load_boxes(args.gt), load_boxes(args.pred)
        if args.kitti:
            from .kitti import evaluate_kitti, format_kitti_table

            metrics = evaluate_kitti(gt, pred)
            text = format_kitti_table(metrics)
        else:
            if args.preset not in PRESETS:
                raise ValueError(f"unknown preset {args.preset!r}; known: {', '.join(PRESETS)}")
            config = with_ranges(PRESETS[args.preset], args.class_range)
            metrics = evaluate(gt, pred, config, truncate=args.truncate)
            text = format_table(metrics)
            if args.errors:
                metrics["errors"] = error_breakdown(gt, pred, list(config.classes),
                                                    float(config.dist_th_tp))
                text += "\n\n" + format_breakdown(args.pred, metrics)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(text)
    if args.out:
        Path(args.out).write_text(json.dumps(_strict(metrics), indent=2, allow_nan=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
