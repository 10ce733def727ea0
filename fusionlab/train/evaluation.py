"""Bridge between samples/detections and the box-only evaluators in ``fusionlab.eval``.

``make_evaluator(cfg.data.eval, classes, reader)`` picks the metric for a dataset:

- ``synthetic``, ``detection_cvpr_2019`` (or any other name in ``fusionlab.eval.nuscenes.PRESETS``):
  nuScenes-style mAP/NDS on the LiDAR-frame boxes (``NuScenesStyleEvaluator``);
- ``kitti``: KITTI AP_R40 (``fusionlab.eval.kitti``) against the reader's full labels
  (``eval_annotations``: DontCare, truncation, occlusion, 2-D boxes), with the predictions moved
  into KITTI's rectified camera frame, plus the nuScenes-style metrics of the ``kitti`` preset on
  the same boxes for NDS and the TP errors (``KittiEvaluator``).

Every evaluator keeps the same top-level schema (``mAP``, ``NDS``, ``mATE`` .. ``mAAE``,
``per_class: {cls: {"AP": ..}}``), so training logs, metrics.json and reports read any dataset
alike. Predictions are capped at the preset's ``max_boxes_per_sample`` (the top scores, earlier
box first on ties), because the devkit refuses samples with more.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..data.sample import Sample
from ..eval.geometry import BOX_EDGES, box_corners

# ---------------------------------------------------------------------------------------------
# per-sample records


def gt_boxes_of(sample: Sample, classes: list[str]) -> dict[str, np.ndarray]:
    """A sample's clean ground truth in the nuScenes-style evaluator's per-sample format."""
    b = sample.boxes
    return {
        "center": b.center.astype(np.float64), "size": b.size.astype(np.float64),
        "yaw": b.yaw.astype(np.float64), "velocity": b.velocity.astype(np.float64),
        "name": np.array([classes[i] for i in b.label], dtype=object),
        "attribute": np.asarray(b.attribute, dtype=object), "num_pts": b.num_pts.astype(np.int64),
    }


def pred_boxes_of(pred: dict, classes: list[str], max_boxes: int | None = None) -> dict[str, np.ndarray]:
    """The detector's decoded output (labels as indices) in the evaluator's format (names),
    keeping at most ``max_boxes`` boxes: the highest scores, the earlier box on ties."""
    out = {k: np.asarray(pred[k], dtype=np.float64) for k in ("center", "size", "yaw", "velocity", "score")}
    out["name"] = np.array([classes[int(i)] for i in pred["label"]], dtype=object)
    out["attribute"] = np.asarray(pred["attribute"], dtype=object)
    n = len(out["score"])
    if max_boxes is not None and n > max_boxes:
        keep = np.sort(np.lexsort((np.arange(n), -out["score"]))[:max_boxes])
        out = {k: v[keep] for k, v in out.items()}
    return out


def evaluate_boxes(gt: dict, pred: dict, preset: str) -> dict:
    """nuScenes-style mAP/NDS for a named preset (see ``fusionlab.eval.nuscenes.PRESETS``);
    more than ``max_boxes_per_sample`` predictions in a sample keep the top-scoring ones."""
    from ..eval import nuscenes

    return nuscenes.evaluate(gt, pred, _preset(preset), truncate=True)


def _preset(name: str):
    from ..eval import nuscenes

    if name not in nuscenes.PRESETS:
        raise ValueError(f"data.eval: unknown metric {name!r}; known: kitti, "
                         f"{', '.join(sorted(nuscenes.PRESETS))}")
    return nuscenes.PRESETS[name]


# ---------------------------------------------------------------------------------------------
# evaluators: gt_of(sample) and pred_of(pred) per sample during validation, then __call__


class NuScenesStyleEvaluator:
    """nuScenes-style metrics on LiDAR-frame boxes for one preset (synthetic, nuScenes) or
    ``DetectionConfig``."""

    def __init__(self, preset, classes: list[str]):
        from ..eval.nuscenes import DetectionConfig

        # a wrong data.eval fails here, before any training
        self.config = preset if isinstance(preset, DetectionConfig) else _preset(str(preset))
        self.classes = list(classes)
        self.max_boxes = int(self.config.max_boxes_per_sample)

    def gt_of(self, sample: Sample) -> dict:
        return gt_boxes_of(sample, self.classes)

    def pred_of(self, pred: dict) -> dict:
        return pred_boxes_of(pred, self.classes, self.max_boxes)

    box_mAP_key = "mAP"
    """The metrics.json key that re-scoring the saved boxes with ``config`` reproduces."""

    def box_gt(self, gt: dict) -> dict:
        """The ground truth in ``fusionlab.eval.io``'s box format (what a job saves)."""
        return gt

    def __call__(self, gt: dict, pred: dict) -> dict:
        """The preset's metrics plus ``errors``: what kind of yaw and velocity errors the true
        positives have, per class (``fusionlab.eval.errors``), and ``by_range``: AP per ego-distance
        band (``nuscenes.RANGE_BANDS``), since robustness differs with range."""
        from ..eval import nuscenes
        from ..eval.errors import error_breakdown

        metrics = nuscenes.evaluate(gt, pred, self.config, truncate=True, ranges=nuscenes.RANGE_BANDS)
        metrics["errors"] = error_breakdown(gt, pred, list(self.config.classes),
                                            float(self.config.dist_th_tp))
        return metrics


@dataclass(frozen=True)
class KittiCalib:
    """What converting a LiDAR-frame box into a KITTI result line needs, from the dataset's own
    (clean) calibration file: ``velo2rect = R0_rect @ Tr_velo_to_cam`` (4, 4), ``P2`` (3, 4)
    projecting the rectified camera-0 frame into image_2 pixels, and the image size (H, W)."""

    velo2rect: np.ndarray
    P2: np.ndarray
    image_hw: tuple[int, int]


def kitti_frame_calibration(reader, key: str) -> KittiCalib:
    """The clean calibration and image size of a KITTI frame, read from the reader's files.

    Read from disk rather than from the evaluated sample: under misalignment the sample carries
    a corrupted calibration, and its K is rescaled by ``image_scale`` while the labels' 2-D boxes
    are in the original pixels.
    """
    from PIL import Image

    from ..data.kitti import read_calib, velo_to_rect

    sub, fid = ("testing", key[len("testing-"):]) if key.startswith("testing-") else ("training", key)
    root = Path(os.fspath(reader.root)) / sub
    calib = read_calib(root / "calib" / f"{fid}.txt")
    img = root / "image_2" / f"{fid}.png"
    if not img.is_file():
        raise FileNotFoundError(f"KITTI frame {key}: missing image {img} (needed for its size)")
    with Image.open(img) as im:
        w, h = im.size
    return KittiCalib(velo_to_rect(calib), calib["P2"], (int(h), int(w)))


class KittiEvaluator:
    """KITTI AP_R40 (headline ``mAP``) plus nuScenes-style NDS/TP errors (preset ``kitti``).

    source: the KITTI reader, or anything with ``eval_annotations(key)`` (the full label, see
    ``KittiReader.eval_annotations``) and ``root`` (for ``kitti_frame_calibration``); a
    ``calibration(key) -> KittiCalib`` method on it is used instead when present.
    """

    def __init__(self, classes: list[str], source, preset: str = "kitti", iou: str = "strict"):
        from ..eval.kitti import IOU_STRICT

        if not hasattr(source, "eval_annotations"):
            raise ValueError(f"data.eval=kitti needs a reader with eval_annotations(key) "
                             f"(data=kitti); {type(source).__name__} has none")
        self.classes = list(classes)
        unknown = [c for c in self.classes if c.lower() not in IOU_STRICT]
        if unknown:
            raise ValueError(f"data.eval=kitti: classes {unknown} have no KITTI IoU thresholds "
                             f"(known: Car, Pedestrian, Cyclist, Van, Person_sitting, Truck)")
        self.source, self.iou = source, iou
        base = _preset(preset)
        missing = [c for c in self.classes if c not in base.classes]
        if missing:
            raise ValueError(f"data.eval=kitti: classes {missing} are not in the nuScenes-style "
                             f"preset {preset!r} {list(base.classes)}")
        # the preset's ranges for exactly data.classes, so a Car-only run is not averaged with
        # classes it never predicts
        sub = replace(base, classes=tuple(self.classes),
                      class_range={c: base.class_range[c] for c in self.classes})
        self.nus = NuScenesStyleEvaluator(sub, self.classes)

    def _calibration(self, key: str) -> KittiCalib:
        if hasattr(self.source, "calibration"):
            return self.source.calibration(key)
        return kitti_frame_calibration(self.source, key)

    def gt_of(self, sample: Sample) -> dict:
        """LiDAR-frame GT (nuScenes-style part), the full KITTI label and the clean calibration."""
        return {"lidar": self.nus.gt_of(sample), "kitti": kitti_gt(self.source.eval_annotations(sample.key)),
                "calib": self._calibration(sample.key)}

    def pred_of(self, pred: dict) -> dict:
        return self.nus.pred_of(pred)

    box_mAP_key = "mAP_center"
    """Re-scoring the saved LiDAR-frame boxes gives the nuScenes-style part, not the KITTI AP."""

    @property
    def config(self):
        return self.nus.config

    def box_gt(self, gt: dict) -> dict:
        """The LiDAR-frame part (the KITTI labels and calibration stay with the reader)."""
        return {k: g["lidar"] for k, g in gt.items()}

    def __call__(self, gt: dict, pred: dict) -> dict:
        from ..eval.kitti import evaluate_kitti

        nus = self.nus({k: g["lidar"] for k, g in gt.items()}, pred)
        kpred, dropped = {}, 0
        for key, p in pred.items():
            if key not in gt:
                raise ValueError(f"kitti: prediction for sample {key!r} without ground truth")
            kpred[key], d = lidar_to_kitti(p, gt[key]["calib"])
            dropped += d
        table = evaluate_kitti({k: gt[k]["kitti"] for k in pred}, kpred, classes=self.classes,
                               iou=self.iou)
        table["num_pred_outside_image"] = dropped
        return kitti_metrics(table, nus, self.classes)


def kitti_metrics(table: dict, nus: dict, classes: list[str]) -> dict:
    """The common schema from a KITTI table (AP in percent, as the tool) and nuScenes-style
    metrics of the same boxes: ``mAP`` = mean over classes of moderate 3-D AP_R40 as a fraction,
    ``mAP_bev`` likewise on BEV, ``NDS``/``mTP``, ``mAP_center`` and ``by_range`` (centre-distance AP
    per band) from the nuScenes-style part."""
    per_class = {}
    for c in classes:
        row = table[c]
        per_class[c] = {"AP": row["3d"]["moderate"]["AP_R40"] / 100.0,
                        "AP_bev": row["bev"]["moderate"]["AP_R40"] / 100.0,
                        "AP_center": nus["per_class"][c]["AP"],
                        **{k: nus["per_class"][c][k] for k in ("ATE", "ASE", "AOE", "AVE", "AAE")}}
    out = {"mAP": float(np.mean([per_class[c]["AP"] for c in classes])),
           "mAP_bev": float(np.mean([per_class[c]["AP_bev"] for c in classes])),
           "mAP_center": nus["mAP"], "NDS": nus["NDS"],
           **{k: nus[k] for k in ("mATE", "mASE", "mAOE", "mAVE", "mAAE")},
           "per_class": per_class, "num_gt": nus["num_gt"], "num_pred": nus["num_pred"],
           "config": "kitti", "kitti": table, "errors": nus["errors"]}
    if "by_range" in nus:
        out["by_range"] = nus["by_range"]
    return out


# ---------------------------------------------------------------------------------------------
# KITTI conversions


def kitti_gt(ann: dict) -> dict:
    """``KittiReader.eval_annotations`` -> ``evaluate_kitti`` ground truth: the reader gives
    dimensions as (l, h, w) (OpenPCDet's order), the evaluator reads the label file's (h, w, l)."""
    dims = np.asarray(ann["dimensions"], np.float64).reshape(-1, 3)
    return {"name": np.asarray(ann["name"], dtype=object),
            "truncated": np.asarray(ann["truncated"], np.float64),
            "occluded": np.asarray(ann["occluded"], np.int64),
            "alpha": np.asarray(ann["alpha"], np.float64),
            "bbox": np.asarray(ann["bbox"], np.float64).reshape(-1, 4),
            "dimensions": dims[:, [1, 2, 0]],
            "location": np.asarray(ann["location"], np.float64).reshape(-1, 3),
            "rotation_y": np.asarray(ann["rotation_y"], np.float64)}


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def image_boxes(corners: np.ndarray, P: np.ndarray, image_hw, near: float = 0.1):
    """2-D boxes [x1, y1, x2, y2] of 3-D boxes projected by ``P`` (3, 4) and clipped to the
    image, and a mask of the boxes that reach the image at all.

    Each box is cut at the plane ``depth = near`` first (its edges that cross the plane add their
    crossing points), so a box partly behind the camera gets the extent of its visible part
    rather than the wrapped-around projection of its hidden corners.
    """
    n = len(corners)
    if n == 0:
        return np.zeros((0, 4)), np.zeros(0, bool)
    uvw = corners @ P[:, :3].T + P[:, 3]                 # (N, 8, 3), linear in the 3-D point
    a, b = uvw[:, BOX_EDGES[:, 0]], uvw[:, BOX_EDGES[:, 1]]    # (N, 12, 3)
    wa, wb = a[..., 2], b[..., 2]
    cross = (wa > near) != (wb > near)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(cross, (near - wa) / (wb - wa), 0.0)
    cut = a + t[..., None] * (b - a)
    pts = np.concatenate([uvw, cut], 1)                  # (N, 20, 3)
    ok = np.concatenate([uvw[..., 2] > near, cross], 1)
    w = np.where(ok, pts[..., 2], 1.0)
    u, v = pts[..., 0] / w, pts[..., 1] / w
    inf = np.inf
    x1, x2 = np.where(ok, u, inf).min(1), np.where(ok, u, -inf).max(1)
    y1, y2 = np.where(ok, v, inf).min(1), np.where(ok, v, -inf).max(1)
    H, W = image_hw
    box = np.stack([np.clip(x1, 0, W - 1), np.clip(y1, 0, H - 1),
                    np.clip(x2, 0, W - 1), np.clip(y2, 0, H - 1)], 1)
    seen = ok.any(1) & (box[:, 2] > box[:, 0]) & (box[:, 3] > box[:, 1])
    return np.where(seen[:, None], box, 0.0), seen


def lidar_to_kitti(pred: dict, calib: KittiCalib) -> tuple[dict, int]:
    """LiDAR-frame predictions (center, size (l, w, h), yaw, score, name) -> KITTI results in
    the rectified camera-0 frame: ``location`` bottom centre, ``dimensions`` (h, w, l),
    ``rotation_y``, ``alpha``, ``bbox`` from the projected corners clipped to the image.

    Boxes that do not reach the image are dropped (KITTI labels only the camera's view, so the
    tool would count them as false positives of objects nobody annotated); returns the results
    and how many were dropped. The inverse of ``KittiReader``'s label conversion.
    """
    center = np.asarray(pred["center"], np.float64).reshape(-1, 3)
    size = np.asarray(pred["size"], np.float64).reshape(-1, 3)
    yaw = np.asarray(pred["yaw"], np.float64).reshape(-1)
    T = np.asarray(calib.velo2rect, np.float64)
    R = T[:3, :3]
    rect = center @ R.T + T[:3, 3]
    loc = rect + np.c_[np.zeros(len(size)), size[:, 2] / 2, np.zeros(len(size))]  # y points down
    head = np.c_[np.cos(yaw), np.sin(yaw), np.zeros(len(yaw))] @ R.T
    ry = -np.arctan2(head[:, 2], head[:, 0])
    alpha = _wrap(ry - np.arctan2(loc[:, 0], loc[:, 2]))
    P = np.asarray(calib.P2, np.float64) @ T             # LiDAR -> image_2 pixels
    bbox, seen = image_boxes(box_corners(center, size, yaw), P, calib.image_hw)
    out = {"name": np.asarray(pred["name"], dtype=object)[seen], "score": np.asarray(pred["score"], np.float64)[seen],
           "bbox": bbox[seen], "dimensions": size[seen][:, [2, 1, 0]], "location": loc[seen],
           "rotation_y": ry[seen], "alpha": alpha[seen]}
    return out, int((~seen).sum())


# ---------------------------------------------------------------------------------------------


def make_evaluator(name: str, classes: list[str], reader=None):
    """The evaluator for ``cfg.data.eval``: ``kitti`` -> KittiEvaluator over the reader's labels,
    any nuScenes-style preset name -> NuScenesStyleEvaluator."""
    name = str(name)
    if name == "kitti":
        if reader is None:
            raise ValueError("data.eval=kitti needs the KITTI reader (its eval_annotations and calib files)")
        return KittiEvaluator(classes, reader)
    return NuScenesStyleEvaluator(name, classes)
