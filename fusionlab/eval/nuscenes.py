"""nuScenes detection metrics (mAP, TP errors, NDS): the official devkit's algorithm, vectorised.

Reproduces ``nuscenes.eval.detection`` (devkit 1.2.0) operation by operation, so the numbers
agree with ``DetectionEval.evaluate`` to the last bit on the 10 nuScenes classes, and the same
algorithm runs on any class list (the devkit fixes its 10 classes):

- filtering: boxes with ego distance ``hypot(x, y) >= class_range`` are dropped (GT and
  predictions), GT with ``num_pts == 0`` is dropped; at most ``max_boxes_per_sample``
  predictions per sample (the devkit asserts; so do we, unless ``truncate=True``);
- matching per class and distance threshold: predictions by descending score (equal scores: the
  later box first), each takes the nearest untaken GT of its class in its sample (first GT wins a
  distance tie) if the xy centre distance is strictly below the threshold;
- precision/recall on 101 recall points by ``np.interp(..., right=0)`` (no envelope), AP = mean
  of ``max(p - min_precision, 0)`` over recall indices 11..100 divided by ``1 - min_precision``;
- TP errors at ``dist_th_tp``: NaN-aware cumulative means interpolated on the confidence grid,
  averaged over indices 11..max_recall_ind (1.0 if empty); traffic_cone has no AOE/AVE/AAE and
  barrier no AVE/AAE (NaN); barrier yaw has period pi; AP 0 and errors 1 without GT or matches;
- NDS = (w mAP + sum of max(0, 1 - mTP)) / (w + 5), w = ``mean_ap_weight``.

Input format (one dict per sample key, numpy arrays, boxes in the ego/LiDAR frame, x forward,
y left, z up, so the ego distance is ``hypot(x, y)``):
``center (N, 3)``, ``size (N, 3)`` as (l, w, h), ``yaw (N,)`` from +x towards +y,
``velocity (N, 2)`` m/s (NaN allowed), ``name (N,)`` class names, ``attribute (N,)`` str
('' = none); predictions add ``score (N,)``, ground truth adds ``num_pts (N,)`` int (negative =
unknown, kept; 0 = dropped).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from .geometry import scale_iou, yaw_diff
from .io import SHAPES, TEXT_FIELDS, sample_field

NUSCENES_CLASSES = (
    "car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian", "motorcycle",
    "bicycle", "traffic_cone", "barrier",
)
SYNTHETIC_CLASSES = ("car", "truck", "pedestrian", "bicycle", "traffic_cone", "barrier")

# (devkit metric name, fusionlab summary name), in the devkit's TP_METRICS order.
TP_METRICS = (("trans_err", "ATE"), ("scale_err", "ASE"), ("orient_err", "AOE"),
              ("vel_err", "AVE"), ("attr_err", "AAE"))
# Per-class TP metrics the devkit does not compute (set to NaN in DetectionEval.evaluate).
NAN_TP = {"traffic_cone": ("attr_err", "vel_err", "orient_err"), "barrier": ("attr_err", "vel_err")}
# Classes whose orientation is only defined up to 180 degrees.
HALF_PERIOD_YAW = ("barrier",)
NELEM = 101  # recall sampling points of DetectionMetricData
_REC_GRID = np.linspace(0, 1, NELEM)
# Ego-distance bands (name, from, to metres) of the per-distance AP: robustness differs with range.
RANGE_BANDS = (("0-10m", 0.0, 10.0), ("10-20m", 10.0, 20.0), ("20m+", 20.0, math.inf))


@dataclass(frozen=True)
class DetectionConfig:
    """What the devkit's ``DetectionConfig`` holds, for any class list (in the order given)."""

    classes: tuple[str, ...]
    class_range: dict[str, float]
    dist_ths: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    dist_th_tp: float = 2.0
    min_recall: float = 0.1
    min_precision: float = 0.1
    max_boxes_per_sample: int = 500
    mean_ap_weight: float = 5
    name: str = field(default="custom", compare=False)

    def __post_init__(self):
        object.__setattr__(self, "classes", tuple(str(c) for c in self.classes))
        object.__setattr__(self, "dist_ths", tuple(float(t) for t in self.dist_ths))
        object.__setattr__(self, "class_range", {str(k): float(v) for k, v in self.class_range.items()})
        if not self.classes or len(set(self.classes)) != len(self.classes):
            raise ValueError(f"DetectionConfig {self.name}: classes must be non-empty and unique, "
                             f"got {self.classes}")
        if set(self.class_range) != set(self.classes):
            raise ValueError(f"DetectionConfig {self.name}: class_range keys {sorted(self.class_range)} "
                             f"!= classes {sorted(self.classes)}")
        if not self.dist_ths or len(set(self.dist_ths)) != len(self.dist_ths):
            raise ValueError(f"DetectionConfig {self.name}: dist_ths must be non-empty and unique")
        if self.dist_th_tp not in self.dist_ths:
            raise ValueError(f"DetectionConfig {self.name}: dist_th_tp {self.dist_th_tp} not in "
                             f"dist_ths {self.dist_ths}")
        if not 0 <= self.min_precision < 1 or not 0 <= self.min_recall <= 1:
            raise ValueError(f"DetectionConfig {self.name}: need 0 <= min_precision < 1 and "
                             f"0 <= min_recall <= 1")
        if self.max_boxes_per_sample < 1:
            raise ValueError(f"DetectionConfig {self.name}: max_boxes_per_sample must be >= 1")

    @classmethod
    def from_dict(cls, d: Mapping) -> DetectionConfig:
        """From a plain mapping (e.g. a Hydra node); ``classes`` defaults to class_range's keys."""
        d = dict(d)
        d.setdefault("classes", tuple(d["class_range"]))
        return cls(**d)

    def to_dict(self) -> dict:
        return {"name": self.name, "classes": list(self.classes), "class_range": dict(self.class_range),
                "dist_ths": list(self.dist_ths), "dist_th_tp": self.dist_th_tp,
                "min_recall": self.min_recall, "min_precision": self.min_precision,
                "max_boxes_per_sample": self.max_boxes_per_sample,
                "mean_ap_weight": self.mean_ap_weight}


_CVPR_RANGE = {"car": 50, "truck": 50, "bus": 50, "trailer": 50, "construction_vehicle": 50,
               "pedestrian": 40, "motorcycle": 40, "bicycle": 40, "traffic_cone": 30, "barrier": 30}
_SYNTH_RANGE = {"car": 32, "truck": 32, "pedestrian": 28, "bicycle": 28, "traffic_cone": 24,
                "barrier": 24}
_SYNTH48_RANGE = {name: metres * 1.5 for name, metres in _SYNTH_RANGE.items()}
# KITTI's front area: cars to 70 m (the x range of the usual KITTI detectors, 69.12 m),
# pedestrians and cyclists to 50 m (they are labelled and seen at shorter range).
KITTI_CLASSES = ("Car", "Pedestrian", "Cyclist")
_KITTI_RANGE = {"Car": 70, "Pedestrian": 50, "Cyclist": 50}

PRESETS: dict[str, DetectionConfig] = {
    # The devkit's detection_cvpr_2019.json.
    "detection_cvpr_2019": DetectionConfig(NUSCENES_CLASSES, _CVPR_RANGE, name="detection_cvpr_2019"),
    # The synthetic world covers [-32, 32] m; ranges scaled down like the nuScenes ones.
    "synthetic": DetectionConfig(SYNTHETIC_CLASSES, _SYNTH_RANGE, name="synthetic"),
    # The same ranges 1.5 times as far, for a world of data.bev_range [-48, 48] m (docs/world.md).
    "synthetic48": DetectionConfig(SYNTHETIC_CLASSES, _SYNTH48_RANGE, name="synthetic48"),
    # The nuScenes-style part of KITTI evaluation (NDS, TP errors; fusionlab.train.evaluation).
    "kitti": DetectionConfig(KITTI_CLASSES, _KITTI_RANGE, name="kitti"),
}


def get_config(config: DetectionConfig | str | Mapping | None) -> DetectionConfig:
    """A DetectionConfig from an instance, a preset name or a mapping (None = cvpr_2019)."""
    if config is None:
        return PRESETS["detection_cvpr_2019"]
    if isinstance(config, DetectionConfig):
        return config
    if isinstance(config, str):
        if config not in PRESETS:
            raise ValueError(f"unknown metric preset {config!r}; known: {sorted(PRESETS)}")
        return PRESETS[config]
    if isinstance(config, Mapping):
        return DetectionConfig.from_dict(config)
    raise ValueError(f"config must be a DetectionConfig, preset name or mapping, got {type(config)}")


def with_ranges(config: DetectionConfig | str | Mapping | None, ranges: Sequence[str]) -> DetectionConfig:
    """``config`` with some class ranges replaced, from ``CLASS=METRES`` words (the CLIs'
    ``--class-range``), to re-score saved predictions over another area."""
    config = get_config(config)
    new = dict(config.class_range)
    for word in ranges:
        cls, sep, value = str(word).partition("=")
        if not sep or cls not in new:
            raise ValueError(f"--class-range {word!r}: expected CLASS=METRES with CLASS one of "
                             f"{', '.join(config.classes)}")
        try:
            new[cls] = float(value)
        except ValueError:
            raise ValueError(f"--class-range {word!r}: {value!r} is not a number") from None
        if not new[cls] > 0:
            raise ValueError(f"--class-range {word!r}: the range must be positive")
    return replace(config, class_range=new, name=f"{config.name}, ranges changed") if ranges else config


# ------------------------------------------------------------------------------------------
# input validation and flattening


@dataclass
class _Table:
    """All boxes of one kind, concatenated over samples (sample order = prediction dict order)."""

    sample: np.ndarray   # (N,) int sample index
    cls: np.ndarray      # (N,) int class index
    xy: np.ndarray       # (N, 2)
    size: np.ndarray     # (N, 3) (l, w, h)
    yaw: np.ndarray
    vel: np.ndarray      # (N, 2)
    attr: np.ndarray     # (N,) str
    score: np.ndarray    # (N,) predictions only
    num_pts: np.ndarray  # (N,) ground truth only

    def take(self, idx: np.ndarray) -> _Table:
        return _Table(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))


def _flatten(boxes: Mapping, keys: Sequence, kind: str, cfg: DetectionConfig, truncate: bool) -> _Table:
    """Concatenate the samples' arrays; shapes per sample, values checked in bulk."""
    fields = ["center", "size", "yaw", "velocity", "name", "attribute",
              "score" if kind == "pred" else "num_pts"]
    parts: dict[str, list] = {f: [] for f in fields}
    counts = np.zeros(len(keys), np.int64)
    for s, key in enumerate(keys):
        b = boxes[key]
        if not isinstance(b, Mapping):
            raise ValueError(f"{kind} sample {key!r}: expected a dict of arrays, got {type(b).__name__}")
        n = None
        for name in fields:
            if name == "attribute" and name not in b:
                arr = np.full(n, "", dtype=object)
            else:
                arr = sample_field(b, key, name, kind, SHAPES.get(name, ()),
                                   dtype=object if name in TEXT_FIELDS else np.float64)
            if n is None:
                n = len(arr)
            elif len(arr) != n:
                raise ValueError(f"{kind} sample {key!r}: field {name!r} has {len(arr)} rows, "
                                 f"'center' has {n}")
            parts[name].append(arr)
        counts[s] = n
    sample = np.repeat(np.arange(len(keys)), counts)
    if not keys:
        cat = {f: np.zeros((0, *SHAPES.get(f, ())), dtype=object if f in TEXT_FIELDS else float)
               for f in fields}
    else:
        cat = {f: np.concatenate(v) for f, v in parts.items()}

    def fail(bad_rows: np.ndarray, field_name: str, what: str):
        if bad_rows.ndim > 1:
            bad_rows = bad_rows.any(axis=tuple(range(1, bad_rows.ndim)))
        if bad_rows.any():
            key = keys[sample[np.argmax(bad_rows)]]
            raise ValueError(f"{kind} sample {key!r}: field {field_name!r} {what}")

    for name in ("center", "size", "yaw", "score"):
        if name in cat:
            fail(~np.isfinite(cat[name]), name, "has NaN or inf")
    fail(cat["size"] <= 0, "size", "has non-positive entries")
    fail(np.isinf(cat["velocity"]), "velocity", "has inf (NaN is allowed)")
    if kind == "gt":
        raw = cat["num_pts"]
        fail(~np.isfinite(raw) | (raw != np.round(raw)), "num_pts", "must hold integers")
        num_pts = raw.astype(np.int64)
        score = np.full(len(sample), -1.0)
    else:
        score = cat["score"]
        num_pts = np.full(len(sample), -1, np.int64)
    index = {c: i for i, c in enumerate(cfg.classes)}
    names = cat["name"].tolist()
    cls = np.fromiter((index.get(x, -1) if isinstance(x, str) else -1 for x in names), np.int64,
                      count=len(names))
    if np.any(cls < 0):
        row = int(np.argmax(cls < 0))
        raise ValueError(f"{kind} sample {keys[sample[row]]!r}: field 'name' has unknown class "
                         f"{names[row]!r}; config {cfg.name} knows {list(cfg.classes)}")
    attr = cat["attribute"]
    if not all(isinstance(x, str) for x in attr.tolist()):
        attr = attr.astype(str).astype(object)
    table = _Table(sample, cls, cat["center"][:, :2], cat["size"], cat["yaw"], cat["velocity"],
                   attr, score, num_pts)
    over = np.nonzero(counts > cfg.max_boxes_per_sample)[0]
    if kind == "pred" and len(over):
        if not truncate:
            raise ValueError(f"pred sample {keys[over[0]]!r}: {counts[over[0]]} predictions > "
                             f"max_boxes_per_sample={cfg.max_boxes_per_sample} (the devkit refuses "
                             f"this too); keep the top-scoring ones or call evaluate(..., truncate=True)")
        idx = np.arange(len(sample))
        order = np.lexsort((idx, -score, sample))        # per sample: score desc, earlier first
        start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        rank = np.empty(len(sample), np.int64)
        rank[order] = idx - start[sample[order]]
        table = table.take(np.nonzero(rank < cfg.max_boxes_per_sample)[0])
    return table


def _sample_keys(gt: Mapping, pred: Mapping) -> list:
    if not isinstance(gt, Mapping) or not isinstance(pred, Mapping):
        raise ValueError("gt and pred must be dicts {sample_key: {field: array}}")
    gk, pk = set(gt), set(pred)
    if gk != pk:
        missing = sorted(map(str, gk - pk))[:5]
        extra = sorted(map(str, pk - gk))[:5]
        raise ValueError(f"gt and pred sample sets differ: {len(gk - pk)} samples without "
                         f"predictions (e.g. {missing}), {len(pk - gk)} prediction samples without "
                         f"ground truth (e.g. {extra}); give every sample, possibly with no boxes")
    return list(pred)  # the devkit iterates predictions in the result file's order


def _norm2(v: np.ndarray) -> np.ndarray:
    """Row-wise L2 norm of (..., 2) exactly as ``np.linalg.norm`` of each 2-vector (BLAS dot)."""
    v = np.ascontiguousarray(v, dtype=np.float64)
    if v.size == 0:
        return np.zeros(v.shape[:-1])
    return np.sqrt(np.matmul(v[..., None, :], v[..., :, None])[..., 0, 0])


# ------------------------------------------------------------------------------------------
# matching


def _match(gt: _Table, pred: _Table, n_samples: int, n_classes: int, ths: np.ndarray,
           budget: int = 1 << 21) -> np.ndarray:
    """Greedy matching for every threshold at once: (T, n_pred) matched GT row or -1.

    Groups = (class, sample). Within a group the predictions are visited in the devkit's order;
    groups are independent, so step k handles the k-th prediction of every group together.
    """
    n_th = len(ths)
    out = np.full((n_th, len(pred.cls)), -1, np.int64)
    if len(pred.cls) == 0 or len(gt.cls) == 0:
        return out
    n_groups = n_classes * n_samples
    pg = pred.cls * n_samples + pred.sample
    gg = gt.cls * n_samples + gt.sample
    pidx = np.arange(len(pg))
    p_order = np.lexsort((-pidx, -pred.score, pg))  # group, then score desc, later box first
    g_order = np.argsort(gg, kind="stable")
    p_cnt = np.bincount(pg, minlength=n_groups)
    g_cnt = np.bincount(gg, minlength=n_groups)
    p_start = np.concatenate([[0], np.cumsum(p_cnt)[:-1]])
    g_start = np.concatenate([[0], np.cumsum(g_cnt)[:-1]])
    groups = np.nonzero((p_cnt > 0) & (g_cnt > 0))[0]
    groups = groups[np.lexsort((-p_cnt[groups], g_cnt[groups]))]

    # Chunks of groups whose padded (B, Pmax, Gmax) distance tensor stays within the budget.
    chunks, cur, pmax = [], [], 0
    for g in groups.tolist():
        new_pmax = max(pmax, int(p_cnt[g]))
        if cur and (len(cur) + 1) * new_pmax * int(g_cnt[g]) > budget:
            chunks.append(cur)
            cur, new_pmax = [], int(p_cnt[g])
        cur.append(g)
        pmax = new_pmax
    if cur:
        chunks.append(cur)

    for chunk in chunks:
        ch = np.array(chunk)
        ch = ch[np.argsort(-p_cnt[ch], kind="stable")]  # active groups form a prefix at each step
        npc, ngc = p_cnt[ch], g_cnt[ch]
        b_n, p_max, g_max = len(ch), int(npc.max()), int(ngc.max())
        # Prediction rows (B, Pmax) and GT rows (B, Gmax) of the chunk, -1 = padding.
        prow = np.full((b_n, p_max), -1, np.int64)
        bi = np.repeat(np.arange(b_n), npc)
        ki = np.arange(bi.size) - np.repeat(np.cumsum(npc) - npc, npc)
        prow[bi, ki] = p_order[np.repeat(p_start[ch], npc) + ki]
        grow = np.full((b_n, g_max), -1, np.int64)
        bj = np.repeat(np.arange(b_n), ngc)
        ji = np.arange(bj.size) - np.repeat(np.cumsum(ngc) - ngc, ngc)
        grow[bj, ji] = g_order[np.repeat(g_start[ch], ngc) + ji]
        dist = np.full((b_n, p_max, g_max), np.inf)
        valid = (prow[:, :, None] >= 0) & (grow[:, None, :] >= 0)
        vb, vk, vj = np.nonzero(valid)
        dist[vb, vk, vj] = _norm2(pred.xy[prow[vb, vk]] - gt.xy[grow[vb, vj]])
        taken = np.zeros((n_th, b_n, g_max), bool)
        # Number of groups with more than k predictions (npc is descending).
        n_active = b_n - np.searchsorted(npc[::-1], np.arange(p_max), side="right")
        for k in range(p_max):
            nb = int(n_active[k])
            cand = np.where(taken[:, :nb], np.inf, dist[None, :nb, k, :])   # (T, nb, Gmax)
            j = cand.argmin(axis=2)
            best = np.take_along_axis(cand, j[..., None], axis=2)[..., 0]
            hit = best < ths[:, None]
            t_i, b_i = np.nonzero(hit)
            j_i = j[t_i, b_i]
            taken[t_i, b_i, j_i] = True
            out[t_i, prow[b_i, k]] = grow[b_i, j_i]
    return out


# ------------------------------------------------------------------------------------------
# metric data (DetectionMetricData), AP and TP errors


def _cummean(x: np.ndarray) -> np.ndarray:
    """The devkit's NaN-aware cumulative mean (all NaN -> ones)."""
    if np.isnan(x).sum() == len(x):
        return np.ones(len(x))
    sum_vals = np.nancumsum(x.astype(float))
    count_vals = np.cumsum(~np.isnan(x))
    return np.divide(sum_vals, count_vals, out=np.zeros_like(sum_vals), where=count_vals != 0)


def _no_predictions() -> dict:
    z, o = np.zeros(NELEM), np.ones(NELEM)
    return {"precision": z, "confidence": z, **{m: o for m, _ in TP_METRICS}}


def _metric_data(is_tp: np.ndarray, conf: np.ndarray, npos: int, errors: dict | None) -> dict:
    """The devkit's ``accumulate`` after the matching loop, for one class and threshold."""
    if npos == 0 or not is_tp.any():
        return _no_predictions()
    tp = np.cumsum(is_tp).astype(float)
    rec = tp / float(npos)
    rec_interp = np.linspace(0, 1, NELEM)
    n = len(is_tp)
    md = {"precision": _precision_curves(is_tp, np.arange(n), np.ones((n, 1), np.int64),
                                         np.array([npos]))[0],
          "confidence": np.interp(rec_interp, rec, conf, right=0)}
    if errors is not None:
        match_conf = conf[is_tp]
        for m, _ in TP_METRICS:
            tmp = _cummean(errors[m])
            md[m] = np.interp(md["confidence"][::-1], match_conf[::-1], tmp[::-1])[::-1]
    return md


def _precision_curves(is_tp: np.ndarray, starts: np.ndarray, weights_t: np.ndarray,
                      npos: np.ndarray, cum_len: np.ndarray | None = None) -> np.ndarray:
    """The devkit's 101-point precision ``np.interp(linspace(0, 1, 101), rec, prec, right=0)``
    for many weightings of one prediction list at once, without building the weighted lists.

    is_tp (n,): the predictions in the devkit's order. They form blocks, runs ``starts[b]`` to
    ``starts[b + 1]``; weighting r repeats block b ``weights_t[b, r]`` times in place (the block's
    pattern, then the pattern again), against ``npos[r]`` ground truth boxes. ``cum_len``: the
    cumulative weighted block lengths (nb, R), if already computed. Returns (R, 101).

    The curve of a list depends only on F(t), the false positives before its (t+1)-th true
    positive (all of them for the last): np.interp at recall x uses the last prediction with
    recall <= x, which ends the t-th true positive's run (t/npos, t/(t + F(t))), and the next one,
    the (t+1)-th true positive ((t+1)/npos, (t+1)/(t+1 + F(t))). F(t) comes from cumulative sums
    over blocks (along the block axis, which is fast), so the cost is the blocks', not the
    repeated list's; the arithmetic is np.interp's, so weights of ones give its values bit for bit.
    """
    weights_t = np.asarray(weights_t, np.int64)
    npos = np.asarray(npos, np.int64)
    n_rows = weights_t.shape[1]
    out = np.zeros((n_rows, NELEM))
    n = len(is_tp)
    if n == 0 or n_rows == 0 or not is_tp.any():
        return out
    starts = np.asarray(starts, np.int64)
    lengths = np.diff(starts, append=n)
    tp_i = is_tp.astype(np.int64)
    a = np.add.reduceat(tp_i, starts)               # true positives per block pattern
    if len(starts) == n:                            # one prediction per block: none before it
        f = np.zeros(int(a.sum()), np.int64)
    else:
        fp_excl = np.cumsum(1 - tp_i) - (1 - tp_i)  # false positives before each prediction
        block_of = np.repeat(np.arange(len(starts)), lengths)
        f = (fp_excl - fp_excl[starts][block_of])[is_tp]   # ... within its block, per true positive
    tb = np.nonzero(a > 0)[0]                       # the blocks holding true positives
    a_tb, len_tb = a[tb], lengths[tb]
    b_tb = len_tb - a_tb
    f_start = np.cumsum(a_tb) - a_tb                # index in f of a block's first true positive
    if cum_len is None:
        cum_len = np.cumsum(weights_t * lengths[:, None], axis=0)
    w_tb = weights_t[tb]                            # (ntb, R)
    ctp = np.cumsum(w_tb * a_tb[:, None], axis=0)   # true positives up to each block, inclusive
    total_tp = ctp[-1]
    total_fp = cum_len[-1] - total_tp
    live = (npos > 0) & (total_tp > 0)
    npf = np.maximum(npos, 1).astype(float)[:, None]
    x = _REC_GRID[None, :]
    # t = the largest level with t / npos <= x (floor, corrected for rounding both ways)
    t = np.floor(x * npf).astype(np.int64)
    t = t + ((t + 1) / npf <= x)
    t = t - ((t > 0) & (t / npf > x))
    rec0 = t / npf
    eq = rec0 == x
    inside = (t < total_tp[:, None]) | ((t == total_tp[:, None]) & eq)
    # the block holding the (t+1)-th true positive: one searchsorted over all rows, row r offset
    ntb = len(tb)
    span = int(total_tp.max()) + 2
    offs = np.arange(n_rows, dtype=np.int64) * span
    flat = (ctp.T + offs[:, None]).ravel()
    q = np.minimum(t, total_tp[:, None]) + 1 + offs[:, None]
    beta = np.searchsorted(flat, q.ravel(), side="left").reshape(t.shape) - (np.arange(n_rows) * ntb)[:, None]
    end = beta >= ntb
    bb = np.minimum(beta, ntb - 1)
    rows = np.arange(n_rows)[None, :].T
    wb, ab, bk = w_tb[bb, rows], a_tb[bb], b_tb[bb]
    tp_before = ctp[bb, rows] - wb * ab
    fp_before = cum_len[tb[bb], rows] - wb * len_tb[bb] - tp_before
    u = t - tp_before                               # the wanted true positive, 0-based in its block
    fval = fp_before + (u // ab) * bk + f[np.minimum(f_start[bb] + u % ab, len(f) - 1)]
    F = np.where(end, total_fp[:, None], fval).astype(float)
    tf = t.astype(float)
    with np.errstate(divide="ignore", invalid="ignore"):
        y0 = tf / (F + tf)
        y1 = (tf + 1) / (F + tf + 1)
        slope = (y1 - y0) / ((tf + 1) / npf - rec0)
        val = np.where(eq, y0, slope * (x - rec0) + y0)
    val = np.where((t == 0) & (F == 0), y1, val)    # below the first point: np.interp's left
    out[:] = np.where(inside & live[:, None], val, 0.0)
    return out


def calc_ap(precision: np.ndarray, min_recall: float, min_precision: float) -> float | np.ndarray:
    """The devkit's ``calc_ap`` on a 101-point precision curve (or on the last axis of curves)."""
    prec = np.copy(precision)[..., round(100 * min_recall) + 1:]
    prec -= min_precision
    prec[prec < 0] = 0
    ap = np.mean(prec, axis=-1) / (1.0 - min_precision)
    return float(ap) if np.ndim(ap) == 0 else ap


def calc_tp(curve: np.ndarray, confidence: np.ndarray, min_recall: float) -> float:
    """The devkit's ``calc_tp``: mean error from recall index 11 up to the max achieved recall."""
    first = round(100 * min_recall) + 1
    nz = np.nonzero(confidence)[0]
    last = nz[-1] if len(nz) else 0
    if last < first:
        return 1.0
    return float(np.mean(curve[first:last + 1]))


def _errors(gt: _Table, pred: _Table, p_rows: np.ndarray, g_rows: np.ndarray, cls_name: str) -> dict:
    """Per-match TP errors in descending-score order (devkit ``accumulate`` match_data)."""
    period = np.pi if cls_name in HALF_PERIOD_YAW else 2 * np.pi
    g_attr = gt.attr[g_rows]
    acc = np.where(g_attr == "", np.nan, (g_attr == pred.attr[p_rows]).astype(float))
    # devkit DetectionBox sizes are (w, l, h); reorder so the floating-point products match.
    return {
        "trans_err": _norm2(pred.xy[p_rows] - gt.xy[g_rows]),
        "vel_err": _norm2(pred.vel[p_rows] - gt.vel[g_rows]),
        "scale_err": 1 - scale_iou(gt.size[g_rows][:, [1, 0, 2]], pred.size[p_rows][:, [1, 0, 2]]),
        "orient_err": yaw_diff(gt.yaw[g_rows], pred.yaw[p_rows], period),
        "attr_err": 1 - acc,
    }


def _ego_dist(xy: np.ndarray) -> np.ndarray:
    """EvalBox.ego_dist: sqrt(x**2 + y**2) (not hypot, to match the devkit bit for bit)."""
    return np.sqrt(xy[:, 0] ** 2 + xy[:, 1] ** 2)


def evaluate(gt: Mapping, pred: Mapping, config: DetectionConfig | str | Mapping | None = None, *,
             truncate: bool = False, return_curves: bool = False,
             ranges: Sequence[tuple[str, float, float]] | None = None) -> dict:
    """nuScenes-style detection metrics of ``pred`` against ``gt`` (see the module docstring).

    gt, pred: ``{sample_key: {field: array}}`` with the same keys. config: a DetectionConfig or
    a preset name (default ``detection_cvpr_2019``). truncate: keep the top
    ``max_boxes_per_sample`` predictions of a sample instead of raising.
    Returns plain floats: ``mAP, NDS, mATE, mASE, mAOE, mAVE, mAAE``, ``per_class`` {name: {AP,
    AP@<th> per threshold, ATE, ASE, AOE, AVE, AAE}} (NaN where the devkit skips a metric),
    ``num_gt`` / ``num_pred`` (boxes left after filtering), ``config``; with ``return_curves``
    also ``curves`` {name: {th: 101-point precision list}}; with ``ranges`` (e.g. ``RANGE_BANDS``)
    also ``by_range`` {band: {min, max, mAP, per_class {name: AP}, num_gt, num_pred}}.
    Raises ValueError naming the sample and field for malformed input.
    """
    cfg, keys, g, p = _prepare(gt, pred, config, truncate)
    out = _scores(g, p, len(keys), cfg, return_curves)
    if ranges:
        out["by_range"] = _by_range(g, p, len(keys), cfg, ranges)
    return out


def _prepare(gt: Mapping, pred: Mapping, config, truncate: bool):
    """Validated, flattened and range/point filtered boxes: (config, sample keys, gt, pred)."""
    cfg = get_config(config)
    keys = _sample_keys(gt, pred)
    g = _flatten(gt, keys, "gt", cfg, truncate)
    p = _flatten(pred, keys, "pred", cfg, truncate)
    rng = np.array([cfg.class_range[c] for c in cfg.classes])
    g = g.take(np.nonzero((_ego_dist(g.xy) < rng[g.cls]) & (g.num_pts != 0))[0])
    p = p.take(np.nonzero(_ego_dist(p.xy) < rng[p.cls])[0])
    return cfg, keys, g, p


def _class_order(p: _Table, c: int) -> np.ndarray:
    """Rows of class ``c`` in the devkit's order: score descending, equal scores the later row first."""
    rows = np.nonzero(p.cls == c)[0]
    return rows[np.lexsort((rows, p.score[rows]))[::-1]]


def weighted_mAP(gt: Mapping, pred: Mapping, weights: np.ndarray,
                 config: DetectionConfig | str | Mapping | None = None, *, truncate: bool = False,
                 budget: int = 1 << 21) -> np.ndarray:
    """``evaluate``'s mAP for each row of ``weights`` (R, n_samples) at once: row r scores the val
    set in which sample i (``list(pred)`` order) appears ``weights[r, i]`` times, its copies
    adjacent, e.g. a bootstrap resample (weights = counts of the drawn samples).

    Exact because matching is per sample: each copy of a sample matches as the sample does, so the
    matching runs once and only the weighted precision curves (``_precision_curves``) and AP
    (``calc_ap``) are computed per row, ``budget`` (rows x blocks) at a time. Equal to
    ``evaluate(expanded gt, expanded pred)["mAP"]`` when the copies of sample i are keyed
    consecutively in the expanded dicts (equal scores then keep the devkit's order); another order
    of the copies changes a result only where equal scores mix a true and a false positive.
    """
    cfg, keys, g, p = _prepare(gt, pred, config, truncate)
    w = np.asarray(weights, np.int64)
    if w.ndim != 2 or w.shape[1] != len(keys) or (w < 0).any():
        raise ValueError(f"weights must be non-negative integers of shape (R, {len(keys)}), "
                         f"got shape {w.shape}")
    n_cls, n_s = len(cfg.classes), len(keys)
    matched = _match(g, p, n_s, n_cls, np.array(cfg.dist_ths))
    npos = w @ np.bincount(g.cls * n_s + g.sample, minlength=n_cls * n_s).reshape(n_cls, n_s).T
    per_class = []
    for c in range(n_cls):
        order = _class_order(p, c)
        sample, score = p.sample[order], p.score[order]
        # blocks: runs of one sample at one score, repeated as a whole by the sample's weight
        starts = np.nonzero(np.r_[len(order) > 0, (sample[1:] != sample[:-1]) | (score[1:] != score[:-1])])[0]
        per_class.append((order, starts, sample[starts]))
    step = max(1, budget // max(1, max(len(st) for _, st, _ in per_class)))
    out = np.empty(len(w))
    for r0 in range(0, len(w), step):
        rows = slice(r0, r0 + step)
        w_t = np.ascontiguousarray(w[rows].T)         # (n_samples, R): blocks gather rows
        aps = np.empty((w_t.shape[1], n_cls, len(cfg.dist_ths)))
        for c, (order, starts, block_sample) in enumerate(per_class):
            wb = w_t[block_sample]
            cum_len = np.cumsum(wb * np.diff(np.r_[starts, len(order)])[:, None], axis=0)
            for t in range(len(cfg.dist_ths)):
                prec = _precision_curves(matched[t, order] >= 0, starts, wb, npos[rows, c], cum_len)
                aps[:, c, t] = calc_ap(prec, cfg.min_recall, cfg.min_precision)
        out[rows] = np.mean(np.mean(aps, axis=2), axis=1)
    return out


def _by_range(g: _Table, p: _Table, n_samples: int, cfg: DetectionConfig, ranges) -> dict:
    """AP per ego-distance band: GT and predictions kept when ``lo <= dist < hi``, as the
    class_range filter keeps them, so a box is matched only within its band. The band's mAP
    averages the classes whose class_range reaches into it."""
    out = {}
    gd, pd = _ego_dist(g.xy), _ego_dist(p.xy)
    for name, lo, hi in ranges:
        band = _scores(g.take(np.nonzero((gd >= lo) & (gd < hi))[0]),
                       p.take(np.nonzero((pd >= lo) & (pd < hi))[0]), n_samples, cfg, False)
        aps = {c: band["per_class"][c]["AP"] for c in cfg.classes if cfg.class_range[c] > lo}
        out[name] = {"min": float(lo), "max": float(hi),
                     "mAP": float(np.mean(list(aps.values()))) if aps else math.nan,
                     "per_class": aps, "num_gt": band["num_gt"], "num_pred": band["num_pred"]}
    return out


def _scores(g: _Table, p: _Table, n_samples: int, cfg: DetectionConfig, return_curves: bool) -> dict:
    """Matching, AP, TP errors and NDS of filtered boxes (the body of ``evaluate``)."""
    ths = np.array(cfg.dist_ths)
    matched = _match(g, p, n_samples, len(cfg.classes), ths)
    t_tp = cfg.dist_ths.index(cfg.dist_th_tp)
    npos_all = np.bincount(g.cls, minlength=len(cfg.classes))
    per_class, curves, label_tp = {}, {}, {}
    mean_dist_aps = []
    for c, name in enumerate(cfg.classes):
        order = _class_order(p, c)
        conf = p.score[order]
        npos = int(npos_all[c])
        aps, mds = [], {}
        for t, th in enumerate(cfg.dist_ths):
            m = matched[t, order]
            is_tp = m >= 0
            errors = None
            if t == t_tp and npos > 0 and is_tp.any():
                errors = _errors(g, p, order[is_tp], m[is_tp], name)
            mds[th] = _metric_data(is_tp, conf, npos, errors)
            aps.append(calc_ap(mds[th]["precision"], cfg.min_recall, cfg.min_precision))
        md = mds[cfg.dist_th_tp]
        tps = {}
        for metric, _ in TP_METRICS:
            if metric in NAN_TP.get(name, ()):
                tps[metric] = np.nan
            else:
                tps[metric] = calc_tp(md[metric], md["confidence"], cfg.min_recall)
        label_tp[name] = tps
        mean_ap_c = np.mean(aps)
        mean_dist_aps.append(mean_ap_c)
        per_class[name] = {"AP": float(mean_ap_c),
                           **{f"AP@{th!r}": float(a) for th, a in zip(cfg.dist_ths, aps)},
                           **{short: float(tps[metric]) for metric, short in TP_METRICS}}
        if return_curves:
            curves[name] = {repr(th): mds[th]["precision"].tolist() for th in cfg.dist_ths}

    mean_ap = float(np.mean(mean_dist_aps))
    tp_errors, tp_scores = {}, []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN column -> NaN, as the devkit
        for metric, short in TP_METRICS:
            tp_errors[short] = float(np.nanmean([label_tp[n][metric] for n in cfg.classes]))
    for _, short in TP_METRICS:
        tp_scores.append(max(0.0, 1.0 - tp_errors[short]))
    nds = float(cfg.mean_ap_weight * mean_ap + np.sum(tp_scores))
    nds = nds / float(cfg.mean_ap_weight + len(tp_scores))
    out = {"mAP": mean_ap, "NDS": nds, **{f"m{k}": v for k, v in tp_errors.items()},
           "per_class": per_class, "num_gt": int(len(g.cls)), "num_pred": int(len(p.cls)),
           "config": cfg.name}
    if return_curves:
        out["curves"] = curves
    return out


def format_table(metrics: Mapping) -> str:
    """A plain-text table of ``evaluate``'s result, like the devkit's summary printout."""
    lines = []
    pc = metrics["per_class"]
    th_keys = [k for k in next(iter(pc.values())) if k.startswith("AP@")] if pc else []
    head = f"{'class':<22}" + "".join(f"{k:>9}" for k in ["AP", *th_keys]) + \
        "".join(f"{s:>8}" for _, s in TP_METRICS)
    lines.append(head)
    lines.append("-" * len(head))
    for name, row in pc.items():
        vals = "".join(f"{row[k]:9.4f}" for k in ["AP", *th_keys])
        errs = "".join(f"{row[s]:8.4f}" if not math.isnan(row[s]) else f"{'nan':>8}"
                       for _, s in TP_METRICS)
        lines.append(f"{name:<22}{vals}{errs}")
    lines.append("-" * len(head))
    lines.append(f"mAP:  {metrics['mAP']:.4f}")
    for _, s in TP_METRICS:
        lines.append(f"m{s}: {metrics['m' + s]:.4f}")
    lines.append(f"NDS:  {metrics['NDS']:.4f}")
    lines.append(f"boxes evaluated: {metrics['num_gt']} ground truth, {metrics['num_pred']} predictions")
    return "\n".join(lines)
