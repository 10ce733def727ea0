"""Run the official nuScenes devkit on fusionlab's box format (the reference for tests/benchmarks).

Needs the ``nuscenes`` extra (``nuscenes-devkit``, which pins numpy < 2). Nothing here is used
by ``fusionlab.eval.evaluate``; it exists to prove that fusionlab's numbers are the devkit's.
The devkit is driven without dataset files: boxes are built in memory, filtered by the devkit's
own ``filter_eval_boxes`` (with a stand-in for the NuScenes object that has no bike racks) and
scored by an unmodified ``DetectionEval.evaluate`` on an object made with ``__new__``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .nuscenes import NUSCENES_CLASSES, TP_METRICS, DetectionConfig, get_config


def _require():
    try:
        from nuscenes.eval.common.data_classes import EvalBoxes
        from nuscenes.eval.detection.data_classes import DetectionBox
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError("the nuScenes devkit is not installed: pip install 'fusionlab[nuscenes]'"
                          ) from err
    return EvalBoxes, DetectionBox


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a rotation by ``yaw`` about +z."""
    return (float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2)))


def to_eval_boxes(boxes: Mapping, kind: str, keys=None):
    """fusionlab per-sample dicts -> devkit ``EvalBoxes`` of ``DetectionBox`` (ego frame = global).

    kind: 'gt' or 'pred'. Sizes go from (l, w, h) to the devkit's (w, l, h); ``ego_translation``
    is the centre (boxes are already in the ego frame).
    """
    eval_boxes_cls, box_cls = _require()
    out = eval_boxes_cls()
    for key in (keys if keys is not None else list(boxes)):
        b = boxes[key]
        n = len(b["center"])
        attr = b.get("attribute", [""] * n)
        items = []
        for i in range(n):
            c = [float(x) for x in b["center"][i]]
            length, width, height = (float(x) for x in b["size"][i])
            items.append(box_cls(
                sample_token=str(key), translation=tuple(c), size=(width, length, height),
                rotation=yaw_to_quaternion(float(b["yaw"][i])),
                velocity=tuple(float(x) for x in b["velocity"][i]), ego_translation=tuple(c),
                num_pts=int(b["num_pts"][i]) if kind == "gt" else -1,
                detection_name=str(b["name"][i]),
                detection_score=float(b["score"][i]) if kind == "pred" else -1.0,
                attribute_name=str(attr[i])))
        out.add_boxes(str(key), items)
    return out


def from_eval_boxes(eval_boxes, kind: str) -> dict:
    """devkit ``EvalBoxes`` -> fusionlab per-sample dicts, yaw by the devkit's ``quaternion_yaw``.

    Translations are taken as ego-frame centres (true when they came from ``to_eval_boxes``).
    """
    from nuscenes.eval.common.utils import quaternion_yaw
    from pyquaternion import Quaternion

    out = {}
    for key in eval_boxes.sample_tokens:
        bs = eval_boxes[key]
        d = {
            "center": np.array([b.translation for b in bs], np.float64).reshape(-1, 3),
            "size": np.array([(b.size[1], b.size[0], b.size[2]) for b in bs], np.float64).reshape(-1, 3),
            "yaw": np.array([quaternion_yaw(Quaternion(b.rotation)) for b in bs], np.float64),
            "velocity": np.array([b.velocity for b in bs], np.float64).reshape(-1, 2),
            "name": np.array([b.detection_name for b in bs], dtype=object),
            "attribute": np.array([b.attribute_name for b in bs], dtype=object),
        }
        if kind == "pred":
            d["score"] = np.array([b.detection_score for b in bs], np.float64)
        else:
            d["num_pts"] = np.array([b.num_pts for b in bs], np.int64)
        out[key] = d
    return out


class _NoBikeRacks:
    """Stand-in for ``NuScenes`` in ``filter_eval_boxes``: every sample has no annotations."""

    def get(self, table: str, token: str) -> dict:
        if table == "sample":
            return {"anns": []}
        raise KeyError(f"{table}/{token}")


def devkit_config(cfg: DetectionConfig):
    """The devkit's DetectionConfig for a fusionlab config over the 10 nuScenes classes."""
    from nuscenes.eval.detection.data_classes import DetectionConfig as DevkitConfig

    if set(cfg.classes) != set(NUSCENES_CLASSES):
        raise ValueError(f"the devkit only evaluates the 10 nuScenes classes; config {cfg.name} "
                         f"has {list(cfg.classes)}")
    return DevkitConfig(class_range={c: cfg.class_range[c] for c in NUSCENES_CLASSES},
                        dist_fcn="center_distance", dist_ths=list(cfg.dist_ths),
                        dist_th_tp=cfg.dist_th_tp, min_recall=cfg.min_recall,
                        min_precision=cfg.min_precision,
                        max_boxes_per_sample=cfg.max_boxes_per_sample,
                        mean_ap_weight=cfg.mean_ap_weight)


def devkit_evaluate_boxes(gt_boxes, pred_boxes, cfg: DetectionConfig | str | None = None) -> dict:
    """Filter and evaluate devkit ``EvalBoxes`` with the devkit; result in ``evaluate``'s format."""
    from nuscenes.eval.common.loaders import filter_eval_boxes
    from nuscenes.eval.detection.evaluate import DetectionEval

    cfg = get_config(cfg)
    dcfg = devkit_config(cfg)
    for key in pred_boxes.sample_tokens:  # what load_prediction asserts
        if len(pred_boxes[key]) > dcfg.max_boxes_per_sample:
            raise ValueError(f"pred sample {key!r}: more than {dcfg.max_boxes_per_sample} boxes")
    if set(gt_boxes.sample_tokens) != set(pred_boxes.sample_tokens):
        raise ValueError("gt and pred sample sets differ")
    nusc = _NoBikeRacks()
    gt_boxes = filter_eval_boxes(nusc, gt_boxes, dcfg.class_range)
    pred_boxes = filter_eval_boxes(nusc, pred_boxes, dcfg.class_range)
    ev = DetectionEval.__new__(DetectionEval)
    ev.cfg, ev.gt_boxes, ev.pred_boxes, ev.verbose = dcfg, gt_boxes, pred_boxes, False
    metrics, _ = ev.evaluate()
    return metrics_to_dict(metrics, cfg, len(gt_boxes.all), len(pred_boxes.all))


def metrics_to_dict(metrics, cfg: DetectionConfig, num_gt: int, num_pred: int) -> dict:
    """A devkit ``DetectionMetrics`` in the format of ``fusionlab.eval.nuscenes.evaluate``."""
    per_class = {}
    mean_dist_aps = metrics.mean_dist_aps
    for name in cfg.classes:
        per_class[name] = {"AP": float(mean_dist_aps[name]),
                           **{f"AP@{th!r}": float(metrics.get_label_ap(name, th)) for th in cfg.dist_ths},
                           **{short: float(metrics.get_label_tp(name, m)) for m, short in TP_METRICS}}
    errs = metrics.tp_errors
    return {"mAP": float(metrics.mean_ap), "NDS": float(metrics.nd_score),
            **{f"m{short}": float(errs[m]) for m, short in TP_METRICS},
            "per_class": per_class, "num_gt": num_gt, "num_pred": num_pred, "config": cfg.name}


def devkit_evaluate(gt: Mapping, pred: Mapping, cfg: DetectionConfig | str | None = None) -> dict:
    """The devkit's metrics for fusionlab-format boxes (same keys as ``evaluate``)."""
    keys = list(pred)
    return devkit_evaluate_boxes(to_eval_boxes(gt, "gt", keys), to_eval_boxes(pred, "pred", keys), cfg)


def max_abs_diff(a: Mapping, b: Mapping) -> float:
    """Largest absolute difference over every metric of two ``evaluate`` results (NaN == NaN)."""
    worst = 0.0

    def walk(x, y, path):
        nonlocal worst
        if isinstance(x, Mapping):
            if set(x) != set(y):
                raise ValueError(f"{path}: keys differ {sorted(set(x) ^ set(y))}")
            for k in x:
                walk(x[k], y[k], f"{path}/{k}")
        elif isinstance(x, (int, float)) and isinstance(y, (int, float)):
            if np.isnan(x) and np.isnan(y):
                return
            if np.isnan(x) or np.isnan(y):
                worst = float("inf")
                return
            worst = max(worst, abs(float(x) - float(y)))

    walk({k: v for k, v in a.items() if k != "config"}, {k: v for k, v in b.items() if k != "config"}, "")
    return worst
