"""Bridge between samples/detections and the box-only evaluator in ``fusionlab.eval``."""

from __future__ import annotations

import numpy as np

from ..data.sample import Sample


def gt_boxes_of(sample: Sample, classes: list[str]) -> dict[str, np.ndarray]:
    """A sample's clean ground truth in the evaluator's per-sample format."""
    b = sample.boxes
    return {
        "center": b.center.astype(np.float64), "size": b.size.astype(np.float64),
        "yaw": b.yaw.astype(np.float64), "velocity": b.velocity.astype(np.float64),
        "name": np.array([classes[i] for i in b.label], dtype=object),
        "attribute": np.asarray(b.attribute, dtype=object), "num_pts": b.num_pts.astype(np.int64),
    }


def pred_boxes_of(pred: dict, classes: list[str]) -> dict[str, np.ndarray]:
    """The detector's decoded output (labels as indices) in the evaluator's format (names)."""
    out = {k: np.asarray(pred[k], dtype=np.float64) for k in ("center", "size", "yaw", "velocity", "score")}
    out["name"] = np.array([classes[int(i)] for i in pred["label"]], dtype=object)
    out["attribute"] = np.asarray(pred["attribute"], dtype=object)
    return out


def evaluate_boxes(gt: dict, pred: dict, preset: str) -> dict:
    """nuScenes-style mAP/NDS for a named preset (see ``fusionlab.eval.nuscenes.PRESETS``)."""
    from ..eval import nuscenes

    if preset not in nuscenes.PRESETS:
        raise ValueError(f"data.eval: unknown metric preset {preset!r}; known: {sorted(nuscenes.PRESETS)}")
    return nuscenes.evaluate(gt, pred, nuscenes.PRESETS[preset])
