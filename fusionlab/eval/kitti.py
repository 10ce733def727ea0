"""KITTI 3D object detection AP (AP_R40 and AP_R11) for 2D image boxes, BEV and 3D, on the CPU.

Follows the Python KITTI evaluation used by OpenPCDet / mmdet3d / second.pytorch
(``kitti_object_eval_python/eval.py``), vectorised with numpy:

- difficulty per GT (easy / moderate / hard): 2D box height > 40 / 25 / 25 px, occlusion
  <= 0 / 1 / 2, truncation <= 0.15 / 0.30 / 0.50; a GT of the class failing the level, and the
  neighbour class (Van for Car, Person_sitting for Pedestrian), is *ignored* (neither TP nor FN);
  detections whose 2D height is below the level's minimum are ignored (whatever their class);
  DontCare regions absorb unmatched detections in the 2D ``bbox`` metric only, as in the tool;
- matching per sample, GT by GT in label order: first pass (no score threshold) each GT takes
  the unassigned detection with the highest score and IoU > threshold, the TP scores choose 41
  score thresholds (``get_thresholds``); then at each threshold each GT takes the unassigned
  detection (score >= threshold) with the largest IoU > threshold, non-ignored ones first;
- precision per threshold, made monotone (max over higher recalls); AP_R40 = mean of
  precision at recall 1/40..1 (index 1..40), AP_R11 = mean at 0, 0.1, .., 1 (index 0, 4, .., 40);
  both x 100. AOS (``bbox`` metric only) uses (1 + cos(delta alpha)) / 2.

IoU thresholds ("strict", the official set): Car 0.7, Pedestrian 0.5, Cyclist 0.5 for bbox,
BEV and 3D (Van 0.7, Person_sitting 0.5, Truck 0.7); "loose": Car 0.7 / 0.5 / 0.5 and
Pedestrian, Cyclist 0.5 / 0.25 / 0.25 (bbox / BEV / 3D).

One difference from the tool: rotated overlaps are exact float64 polygon intersections, where
the tool uses a float32 CUDA kernel; results differ only for IoUs within ~1e-6 of a threshold.

Input: ``{sample_key: {field: array}}`` (same keys for gt and pred), in KITTI's camera frame
(x right, y down, z forward), fields as in the KITTI label files:
``name (N,)`` str ('Car', 'Van', 'Pedestrian', 'Person_sitting', 'Cyclist', 'DontCare', ...),
``bbox (N, 4)`` image box [x1, y1, x2, y2] px, ``dimensions (N, 3)`` as (h, w, l) m,
``location (N, 3)`` bottom centre of the box m, ``rotation_y (N,)`` rad about the camera y axis,
``alpha (N,)`` observation angle; ground truth adds ``truncated (N,)`` float in [0, 1] and
``occluded (N,)`` int 0..3; predictions add ``score (N,)`` (``alpha`` optional; AOS is computed
when present and not -10, as the tool decides). ``parse_kitti_label`` reads a label file.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from functools import partial
from pathlib import Path

import numpy as np

from .geometry import bev_intersection_pairs
from .io import sample_field

DIFFICULTIES = ("easy", "moderate", "hard")
MIN_HEIGHT = (40.0, 25.0, 25.0)
MAX_OCCLUSION = (0, 1, 2)
MAX_TRUNCATION = (0.15, 0.3, 0.5)
METRICS = ("bbox", "bev", "3d")
N_SAMPLE_PTS = 41
NO_DETECTION = -10000000.0

# (bbox, bev, 3d) minimum overlaps of the tool's two sets.
IOU_STRICT = {"car": (0.7, 0.7, 0.7), "pedestrian": (0.5, 0.5, 0.5), "cyclist": (0.5, 0.5, 0.5),
              "van": (0.7, 0.7, 0.7), "person_sitting": (0.5, 0.5, 0.5), "truck": (0.7, 0.7, 0.7)}
IOU_LOOSE = {"car": (0.7, 0.5, 0.5), "pedestrian": (0.5, 0.25, 0.25), "cyclist": (0.5, 0.25, 0.25),
             "van": (0.7, 0.5, 0.5), "person_sitting": (0.5, 0.25, 0.25), "truck": (0.7, 0.5, 0.5)}
# The neighbour class whose GT is ignored rather than missed.
NEIGHBOUR = {"car": "van", "pedestrian": "person_sitting"}

LABEL_COLUMNS = ("name", "truncated", "occluded", "alpha", "bbox", "dimensions", "location",
                 "rotation_y", "score")


def parse_kitti_label(text: str, source: str = "<label>") -> dict[str, np.ndarray]:
    """One KITTI label / result file's text -> the per-sample dict (score if a 16th column)."""
    rows = [line.split() for line in text.splitlines() if line.strip()]
    n = len(rows)
    for i, r in enumerate(rows):
        if len(r) not in (15, 16):
            raise ValueError(f"{source}: line {i + 1} has {len(r)} columns, expected 15 or 16")
    try:
        num = np.array([[float(x) for x in r[1:15]] for r in rows], dtype=np.float64).reshape(n, 14)
    except ValueError as err:
        raise ValueError(f"{source}: {err}") from None
    out = {"name": np.array([r[0] for r in rows], dtype=object), "truncated": num[:, 0],
           "occluded": num[:, 1].astype(np.int64), "alpha": num[:, 2], "bbox": num[:, 3:7],
           "dimensions": num[:, 7:10], "location": num[:, 10:13], "rotation_y": num[:, 13]}
    if n and all(len(r) == 16 for r in rows):
        out["score"] = np.array([float(r[15]) for r in rows])
    return out


def read_kitti_label(path: str | Path) -> dict[str, np.ndarray]:
    """Read a KITTI label (or detection result) .txt file."""
    path = Path(path)
    return parse_kitti_label(path.read_text(), str(path))


# ------------------------------------------------------------------------------------------
# input


def _flatten(boxes: Mapping, keys: list, kind: str) -> dict[str, np.ndarray]:
    parts: dict[str, list] = {}
    label = f"kitti {kind}"
    for s, key in enumerate(keys):
        b = boxes[key]
        if not isinstance(b, Mapping):
            raise ValueError(f"{label} sample {key!r}: expected a dict of arrays")
        name = sample_field(b, key, "name", label, dtype=object)
        n = len(name)
        get = partial(sample_field, b, key, kind=label, n=n, finite=True)
        row = {"sample": np.full(n, s, np.int64),
               "name": np.array([str(x).lower() for x in name], dtype=object),
               "dontcare": np.array([str(x) == "DontCare" for x in name], dtype=bool),
               "bbox": get("bbox", tail=(4,)), "dimensions": get("dimensions", tail=(3,)),
               "location": get("location", tail=(3,)), "rotation_y": get("rotation_y"),
               "alpha": get("alpha", default=-10.0)}
        if kind == "gt":
            row["truncated"] = get("truncated")
            row["occluded"] = get("occluded")
            row["score"] = np.zeros(n)
        else:
            row["score"] = get("score")
        live = ~row["dontcare"]
        if np.any(row["dimensions"][live] <= 0):
            raise ValueError(f"{label} sample {key!r}: field 'dimensions' has non-positive entries")
        for f, v in row.items():
            parts.setdefault(f, []).append(v)
    if not parts:
        raise ValueError("kitti: no samples")
    return {f: np.concatenate(v) for f, v in parts.items()}


# ------------------------------------------------------------------------------------------
# overlaps


def _pairs(ds: np.ndarray, gs: np.ndarray, n_samples: int):
    """All (det, gt) index pairs within the same sample, ordered by sample, det, gt."""
    d_order = np.argsort(ds, kind="stable")
    g_order = np.argsort(gs, kind="stable")
    d_cnt = np.bincount(ds, minlength=n_samples)
    g_cnt = np.bincount(gs, minlength=n_samples)
    g_start = np.concatenate([[0], np.cumsum(g_cnt)[:-1]])
    reps = g_cnt[ds[d_order]]
    det = np.repeat(d_order, reps)
    local = np.arange(det.size) - np.repeat(np.cumsum(reps) - reps, reps)
    gt = g_order[np.repeat(g_start[ds[d_order]], reps) + local]
    return det, gt, d_cnt, g_cnt


def _box2d_overlap(a: np.ndarray, b: np.ndarray, criterion: int) -> np.ndarray:
    """The tool's ``image_box_overlap`` on pairs (no +1 pixel)."""
    iw = np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0])
    ih = np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1])
    ok = (iw > 0) & (ih > 0)
    inter = np.where(ok, iw * ih, 0.0)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    ua = area_a + area_b - inter if criterion == -1 else area_a
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ok, inter / ua, 0.0)


def _bev_boxes(t: dict, idx: np.ndarray) -> np.ndarray:
    """Camera-frame boxes as BEV (x, z, l, w, -ry): the tool's corner convention."""
    loc, dim = t["location"][idx], t["dimensions"][idx]
    return np.c_[loc[:, 0], loc[:, 2], dim[:, 2], dim[:, 1], -t["rotation_y"][idx]]


def pair_overlaps(dt: dict, gt: dict, det: np.ndarray, g: np.ndarray, metric: str) -> np.ndarray:
    """Overlap of detection det[i] with ground truth g[i] for one metric."""
    if metric == "bbox":
        return _box2d_overlap(dt["bbox"][det], gt["bbox"][g], -1)
    bd, bg = _bev_boxes(dt, det), _bev_boxes(gt, g)
    inter = bev_intersection_pairs(bd, bg)
    if metric == "bev":
        union = bd[:, 2] * bd[:, 3] + bg[:, 2] * bg[:, 3] - inter
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(union > 0, inter / union, 0.0)
    if metric != "3d":
        raise ValueError(f"kitti: unknown metric {metric!r}; known: {METRICS}")
    yd, yg = dt["location"][det, 1], gt["location"][g, 1]
    hd, hg = dt["dimensions"][det, 0], gt["dimensions"][g, 0]
    iw = np.minimum(yd, yg) - np.maximum(yd - hd, yg - hg)
    inc = iw * inter
    vol_d = dt["dimensions"][det].prod(axis=1)
    vol_g = gt["dimensions"][g].prod(axis=1)
    ok = (inter > 0) & (iw > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ok, inc / (vol_d + vol_g - inc), 0.0)


# ------------------------------------------------------------------------------------------
# matching


def get_thresholds(scores: np.ndarray, num_gt: int, num_sample_pts: int = N_SAMPLE_PTS) -> list:
    """The tool's score thresholds: TP scores sampled so recall steps by 1/(pts - 1)."""
    scores = np.sort(np.asarray(scores, dtype=np.float64))[::-1]
    current_recall = 0.0
    out = []
    n = len(scores)
    for i, score in enumerate(scores.tolist()):
        l_recall = (i + 1) / num_gt
        r_recall = (i + 2) / num_gt if i < n - 1 else l_recall
        if (r_recall - current_recall) < (current_recall - l_recall) and i < n - 1:
            continue
        out.append(score)
        current_recall += 1 / (num_sample_pts - 1.0)
    return out


class _Chunk:
    """Padded per-sample tensors of the relevant boxes for one class and difficulty."""

    def __init__(self, d_rows, g_rows, ig_dt, ig_gt, dt, gt, ov_lookup):
        s_d = d_rows  # (S, Dm) flat det rows, -1 = padding
        s_g = g_rows  # (S, Gm) flat gt rows, -1 = padding
        self.dvalid = s_d >= 0
        self.gvalid = s_g >= 0
        dr, gr = np.where(self.dvalid, s_d, 0), np.where(self.gvalid, s_g, 0)
        self.ig_dt = np.where(self.dvalid, ig_dt[dr], -1)
        self.ig_gt = np.where(self.gvalid, ig_gt[gr], -1)
        self.score = np.where(self.dvalid, dt["score"][dr], -np.inf)
        self.d_alpha = dt["alpha"][dr]
        self.g_alpha = gt["alpha"][gr]
        self.dc_max = np.where(self.dvalid, dt["dc_max"][dr], 0.0)
        both = self.dvalid[:, :, None] & self.gvalid[:, None, :]
        ov = np.zeros(both.shape)
        bi, bj, bk = np.nonzero(both)
        ov[bi, bj, bk] = ov_lookup(s_d[bi, bj], s_g[bi, bk])
        self.ov = ov


def _first_pass(ch: _Chunk, min_ov: float) -> np.ndarray:
    """TP scores without a score threshold (``compute_statistics_jit`` with compute_fp=False)."""
    s_n, d_n = ch.ig_dt.shape
    assigned = np.zeros((s_n, d_n), bool)
    rows = np.arange(s_n)
    out = []
    usable = (ch.ig_dt != -1) & (ch.score > NO_DETECTION)
    for k in range(ch.ig_gt.shape[1]):
        g_ig = ch.ig_gt[:, k]
        cand = usable & ~assigned & (ch.ov[:, :, k] > min_ov)
        j = np.where(cand, ch.score, -np.inf).argmax(axis=1)
        has = cand.any(axis=1) & (g_ig != -1)
        tp = has & (g_ig == 0) & (ch.ig_dt[rows, j] == 0)
        out.append(ch.score[rows[tp], j[tp]])
        assigned[rows[has], j[has]] = True
    return np.concatenate(out) if out else np.zeros(0)


def _second_pass(ch: _Chunk, min_ov: float, thresholds: np.ndarray, dontcare: bool) -> np.ndarray:
    """(T, 4) [tp, fp, fn, similarity] summed over the chunk's samples at each threshold."""
    t_n = len(thresholds)
    s_n, d_n = ch.ig_dt.shape
    below = ch.score[None] < thresholds[:, None, None]                  # (T, S, D)
    base = (ch.ig_dt != -1)[None] & ~below
    is0 = (ch.ig_dt == 0)[None]
    is1 = (ch.ig_dt == 1)[None]
    assigned = np.zeros((t_n, s_n, d_n), bool)
    tp = np.zeros(t_n)
    fn = np.zeros(t_n)
    sim = np.zeros(t_n)
    ti, si = np.meshgrid(np.arange(t_n), np.arange(s_n), indexing="ij")
    for k in range(ch.ig_gt.shape[1]):
        g_ig = ch.ig_gt[:, k][None]                                       # (1, S)
        ov = ch.ov[:, :, k][None]                                         # (1, S, D)
        cand = base & ~assigned & (ov > min_ov)
        c0, c1 = cand & is0, cand & is1
        h0, h1 = c0.any(axis=2), c1.any(axis=2)
        j0 = np.where(c0, ov, -np.inf).argmax(axis=2)
        j1 = c1.argmax(axis=2)
        j = np.where(h0, j0, j1)
        found = h0 | h1
        fn += (~found & (g_ig == 0)).sum(axis=1)
        has = found & (g_ig != -1)
        is_tp = h0 & (g_ig == 0)
        tp += is_tp.sum(axis=1)
        delta = ch.g_alpha[None, :, k] - ch.d_alpha[si, j]
        sim += np.where(is_tp, (1.0 + np.cos(delta)) / 2.0, 0.0).sum(axis=1)
        assigned[ti[has], si[has], j[has]] = True
    free = ~assigned & is0 & ~below
    fp = free.sum(axis=(1, 2)).astype(float)
    if dontcare:
        fp -= (free & (ch.dc_max > min_ov)[None]).sum(axis=(1, 2))
    return np.stack([tp, fp, fn, sim], axis=1)


def _ap(prec: np.ndarray) -> tuple[float, float]:
    """(AP_R40, AP_R11) of a 41-point monotone precision curve, as the tool sums them."""
    s40 = 0
    for i in range(1, prec.shape[-1]):
        s40 = s40 + prec[i]
    s11 = 0
    for i in range(0, prec.shape[-1], 4):
        s11 = s11 + prec[i]
    return float(s40 / 40 * 100), float(s11 / 11 * 100)


def _envelope(values: np.ndarray, n: int) -> np.ndarray:
    out = values.copy()
    for i in range(n):
        out[i] = np.max(out[i:])
    return out


def evaluate_kitti(gt: Mapping, pred: Mapping, classes=("Car", "Pedestrian", "Cyclist"),
                   metrics=METRICS, iou: str | Mapping = "strict", compute_aos: bool | None = None,
                   budget: int = 1 << 22) -> dict:
    """KITTI AP_R40 / AP_R11 per class, metric and difficulty (see the module docstring).

    iou: "strict" (official), "loose", or {class: (bbox, bev, 3d)} minimum overlaps.
    compute_aos: None = as the tool (predictions carry a real alpha); AOS goes with ``bbox``.
    Returns ``{class: {"iou": {metric: thr}, metric: {difficulty: {"AP_R40", "AP_R11"}},
    "num_gt": {difficulty: n}}}`` plus ``"summary"`` {"Car_3d_moderate_R40": ..} as plain floats.
    """
    _check_inputs(gt, pred, metrics)
    table = IOU_STRICT if iou == "strict" else IOU_LOOSE if iou == "loose" else \
        {str(k).lower(): tuple(v) for k, v in dict(iou).items()}
    keys = list(gt)
    n_s = len(keys)
    g = _flatten(gt, keys, "gt")
    d = _flatten(pred, keys, "pred")
    if compute_aos is None:
        compute_aos = False
        for key in keys:  # the tool: decided by the first non-empty prediction sample
            a = pred[key].get("alpha")
            if len(pred[key]["name"]):
                compute_aos = a is not None and float(np.asarray(a)[0]) != -10
                break

    det, gtr, _, _ = _pairs(d["sample"], g["sample"], n_s)
    # DontCare absorption (bbox metric): max over the sample's DontCare boxes of inter / det area.
    dcm = g["dontcare"][gtr]
    d["dc_max"] = np.zeros(len(d["score"]))
    if dcm.any():
        ovdc = _box2d_overlap(d["bbox"][det[dcm]], g["bbox"][gtr[dcm]], 0)
        np.maximum.at(d["dc_max"], det[dcm], ovdc)
    g_height = g["bbox"][:, 3] - g["bbox"][:, 1]
    d_height = np.abs(d["bbox"][:, 3] - d["bbox"][:, 1])

    # Overlaps of all same-sample pairs, looked up by (det row, gt row).
    n_g = len(g["score"])
    pair_key = det * max(n_g, 1) + gtr
    order = np.argsort(pair_key)
    pair_key = pair_key[order]
    overlaps = {}
    for m in metrics:
        live = ~g["dontcare"][gtr]
        vals = np.zeros(len(det))
        if live.any():
            vals[live] = pair_overlaps(d, g, det[live], gtr[live], m)
        overlaps[m] = vals[order]

    result: dict = {}
    summary: dict = {}
    for cls in classes:
        c = str(cls).lower()
        if c not in table:
            raise ValueError(f"kitti: no IoU thresholds for class {cls!r}; known: {sorted(table)}")
        valid_gt = np.where(g["name"] == c, 1, np.where(g["name"] == NEIGHBOUR.get(c, "\0"), 0, -1))
        cres: dict = {"iou": {m: table[c][METRICS.index(m)] for m in metrics}, "num_gt": {}}
        for m in metrics:
            cres[m] = {}
        if compute_aos and "bbox" in metrics:
            cres["aos"] = {}
        for li, diff in enumerate(DIFFICULTIES):
            ignore = ((g["occluded"] > MAX_OCCLUSION[li]) | (g["truncated"] > MAX_TRUNCATION[li])
                      | (g_height <= MIN_HEIGHT[li]))
            ig_gt = np.where((valid_gt == 1) & ~ignore, 0,
                             np.where((valid_gt == 0) | (ignore & (valid_gt == 1)), 1, -1))
            ig_dt = np.where(d_height < MIN_HEIGHT[li], 1, np.where(d["name"] == c, 0, -1))
            num_valid = int((ig_gt == 0).sum())
            cres["num_gt"][diff] = num_valid
            for m in metrics:
                min_ov = table[c][METRICS.index(m)]
                chunks = _chunks(d, g, ig_dt, ig_gt, n_s, overlaps[m], pair_key, n_g, budget)
                scores = np.concatenate([_first_pass(ch, min_ov) for ch in chunks] or [np.zeros(0)])
                thresholds = np.array(get_thresholds(scores, num_valid)) if num_valid else np.zeros(0)
                thresholds = thresholds[:N_SAMPLE_PTS]
                pr = np.zeros((len(thresholds), 4))
                for ch in chunks:
                    if len(thresholds):
                        pr += _second_pass(ch, min_ov, thresholds, dontcare=(m == "bbox"))
                prec, aos = _curves(pr)
                r40, r11 = _ap(prec)
                cres[m][diff] = {"AP_R40": r40, "AP_R11": r11}
                summary[f"{cls}_{m}_{diff}_R40"] = r40
                summary[f"{cls}_{m}_{diff}_R11"] = r11
                if m == "bbox" and compute_aos:
                    a40, a11 = _ap(aos)
                    cres["aos"][diff] = {"AP_R40": a40, "AP_R11": a11}
                    summary[f"{cls}_aos_{diff}_R40"] = a40
                    summary[f"{cls}_aos_{diff}_R11"] = a11
        result[str(cls)] = cres
    result["summary"] = summary
    return result


def _check_inputs(gt: Mapping, pred: Mapping, metrics) -> None:
    """ValueError unless gt and pred are dicts over the same samples and the metrics are known."""
    if not isinstance(gt, Mapping) or not isinstance(pred, Mapping):
        raise ValueError("kitti: gt and pred must be dicts {sample_key: {field: array}}")
    if set(gt) != set(pred):
        missing = sorted(map(str, set(gt) - set(pred)))[:5]
        extra = sorted(map(str, set(pred) - set(gt)))[:5]
        raise ValueError(f"kitti: gt and pred sample sets differ (missing predictions e.g. {missing}, "
                         f"predictions without ground truth e.g. {extra})")
    for m in metrics:
        if m not in METRICS:
            raise ValueError(f"kitti: unknown metric {m!r}; known: {METRICS}")


def _curves(pr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Precision and orientation similarity at the sample points from the (tp, fp, fn, similarity)
    counts per threshold, each made non-increasing as the tool does."""
    prec = np.zeros(N_SAMPLE_PTS)
    aos = np.zeros(N_SAMPLE_PTS)
    n_t = len(pr)
    with np.errstate(divide="ignore", invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        prec[:n_t] = pr[:, 0] / (pr[:, 0] + pr[:, 1])
        aos[:n_t] = pr[:, 3] / (pr[:, 0] + pr[:, 1])
        prec = _envelope(prec, n_t)
        aos = _envelope(aos, n_t)
    return prec, aos


def _chunks(d, g, ig_dt, ig_gt, n_s, ov_sorted, pair_key, n_g, budget) -> list[_Chunk]:
    """Samples with relevant boxes, grouped so each padded (41, S, D) tensor fits the budget."""
    d_rel = np.nonzero(ig_dt != -1)[0]
    g_rel = np.nonzero(ig_gt != -1)[0]
    d_cnt = np.bincount(d["sample"][d_rel], minlength=n_s)
    g_cnt = np.bincount(g["sample"][g_rel], minlength=n_s)
    samples = np.nonzero((d_cnt > 0) | (g_cnt > 0))[0]
    if not len(samples):
        return []
    samples = samples[np.lexsort((g_cnt[samples], -d_cnt[samples]))]
    d_start = np.concatenate([[0], np.cumsum(d_cnt)[:-1]])
    g_start = np.concatenate([[0], np.cumsum(g_cnt)[:-1]])
    d_sorted = d_rel[np.argsort(d["sample"][d_rel], kind="stable")]  # rows by sample, label order
    g_sorted = g_rel[np.argsort(g["sample"][g_rel], kind="stable")]

    def lookup(dr, gr):
        k = dr * max(n_g, 1) + gr
        return ov_sorted[np.searchsorted(pair_key, k)]

    out, cur = [], []
    dmax = gmax = 0
    for s in samples.tolist():
        nd, ng = max(dmax, int(d_cnt[s])), max(gmax, int(g_cnt[s]))
        if cur and (len(cur) + 1) * max(nd, 1) * max(N_SAMPLE_PTS, ng) > budget:
            out.append((cur, dmax, gmax))
            cur, nd, ng = [], int(d_cnt[s]), int(g_cnt[s])
        cur.append(s)
        dmax, gmax = nd, ng
    out.append((cur, dmax, gmax))
    chunks = []
    for ss, dm, gm in out:
        ss = np.array(ss)
        d_rows = np.full((len(ss), max(dm, 1)), -1, np.int64)
        g_rows = np.full((len(ss), max(gm, 1)), -1, np.int64)
        for rows, cnt, start, src in ((d_rows, d_cnt, d_start, d_sorted), (g_rows, g_cnt, g_start, g_sorted)):
            c = cnt[ss]
            bi = np.repeat(np.arange(len(ss)), c)
            ki = np.arange(bi.size) - np.repeat(np.cumsum(c) - c, c)
            rows[bi, ki] = src[np.repeat(start[ss], c) + ki]
        chunks.append(_Chunk(d_rows, g_rows, ig_dt, ig_gt, d, g, lookup))
    return chunks


def format_kitti_table(result: Mapping) -> str:
    """Plain-text table: per class, metric and difficulty, AP_R40 (AP_R11)."""
    lines = [f"{'class':<16}{'metric':<7}{'IoU':>5}" + "".join(f"{d:>22}" for d in DIFFICULTIES)]
    for cls, cres in result.items():
        if cls == "summary":
            continue
        for m in (*METRICS, "aos"):
            if m not in cres:
                continue
            thr = cres["iou"].get(m if m != "aos" else "bbox", math.nan)
            vals = "".join(f"{cres[m][d]['AP_R40']:>12.2f} ({cres[m][d]['AP_R11']:6.2f})"
                           for d in DIFFICULTIES)
            lines.append(f"{cls:<16}{m:<7}{thr:>5.2f}{vals}")
    lines.append("values: AP_R40 (AP_R11), x100")
    return "\n".join(lines)
