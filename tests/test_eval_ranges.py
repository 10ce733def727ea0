"""Per-distance AP (``evaluate(..., ranges=RANGE_BANDS)``): hand-computed bands, the rest unchanged;
the weighted mAP over sample weightings (``weighted_mAP``) against ``evaluate`` on duplicated samples,
class ranges included."""

from __future__ import annotations

import numpy as np
import pytest

from fusionlab.eval.nuscenes import (
    NELEM,
    RANGE_BANDS,
    DetectionConfig,
    _precision_curves,
    evaluate,
    weighted_mAP,
)
from fusionlab.records import JobRecord
from fusionlab.train.evaluation import NuScenesStyleEvaluator

CFG = DetectionConfig(("car", "barrier"), {"car": 50.0, "barrier": 15.0}, name="two")


def boxes(rows, kind):
    """rows: (name, x, y[, score]) -> one sample's arrays."""
    n = len(rows)
    out = {"center": np.array([[r[1], r[2], 0.0] for r in rows]).reshape(n, 3),
           "size": np.ones((n, 3)), "yaw": np.zeros(n), "velocity": np.zeros((n, 2)),
           "name": np.array([r[0] for r in rows], dtype=object), "attribute": np.full(n, "", dtype=object)}
    if kind == "pred":
        out["score"] = np.array([r[3] for r in rows], float)
    else:
        out["num_pts"] = np.full(n, 5)
    return out


GT = {"s": boxes([("car", 5, 0), ("car", 0, 6), ("car", 15, 0), ("car", 25, 0), ("barrier", 3, 0)], "gt")}
PRED = {"s": boxes([("car", 5, 0, 0.9), ("car", 15, 0.5, 0.8), ("car", 25, 10, 0.95),
                    ("barrier", 3, 0, 0.5)], "pred")}


def test_banded_ap_by_hand():
    res = evaluate(GT, PRED, CFG, ranges=RANGE_BANDS)["by_range"]
    assert list(res) == ["0-10m", "10-20m", "20m+"]
    near, mid, far = res["0-10m"], res["10-20m"], res["20m+"]
    # 0-10 m: 2 cars, 1 found (precision 1 to recall 0.5): AP = 40 of 90 recall points = 0.4 / 0.9
    assert near["per_class"]["car"] == pytest.approx(0.4 / 0.9, abs=1e-12)
    assert near["per_class"]["barrier"] == pytest.approx(1.0)
    assert near["mAP"] == pytest.approx((0.4 / 0.9 + 1.0) / 2, abs=1e-12)
    assert (near["num_gt"], near["num_pred"]) == (3, 2)
    # 10-20 m: the car 0.5 m off is no match at the strict 0.5 m threshold, a match at 1, 2, 4 m;
    # no barrier there (AP 0, its class_range 15 m reaches into the band)
    assert mid["per_class"] == pytest.approx({"car": 0.75, "barrier": 0.0})
    assert mid["mAP"] == pytest.approx(0.375)
    # 20 m+: only a false positive; the barrier's range ends before the band, so it is not averaged
    assert far["per_class"] == {"car": 0.0}
    assert far["mAP"] == 0.0 and (far["min"], far["max"]) == (20.0, float("inf"))


def test_existing_metrics_unchanged():
    plain = evaluate(GT, PRED, CFG)
    banded = evaluate(GT, PRED, CFG, ranges=RANGE_BANDS)
    assert "by_range" not in plain
    assert {k: v for k, v in banded.items() if k != "by_range"} == plain


def test_evaluator_and_record_carry_bands():
    metrics = NuScenesStyleEvaluator(CFG, ["car", "barrier"])(GT, PRED)
    assert set(metrics["by_range"]) == {"0-10m", "10-20m", "20m+"}
    rec = JobRecord("ok", {}, "abc", {}, metrics=metrics)
    assert rec.range_ap() == {b: metrics["by_range"][b]["mAP"] for b in ("0-10m", "10-20m", "20m+")}
    assert JobRecord("ok", {}, "abc", {}, metrics={"mAP": 0.1}).range_ap() == {}


WCFG = DetectionConfig(("car", "truck", "pedestrian", "bicycle"),
                       {"car": 30.0, "truck": 25.0, "pedestrian": 12.0, "bicycle": 20.0},
                       max_boxes_per_sample=12, name="weighted")


def weighted_case(seed: int, n_samples: int = 14):
    """Random samples, some empty; truck has predictions but no GT, bicycle GT but no predictions;
    boxes beyond the class ranges, zero-point GT, and scores on a 0.05 grid (many exact ties)."""
    rng = np.random.default_rng(seed)
    gt, pred = {}, {}
    for s in range(n_samples):
        k = 0 if s % 5 == 2 else int(rng.integers(1, 7))
        names = rng.choice(["car", "pedestrian", "bicycle"], k)
        xy = rng.uniform(-28, 28, (k, 2))
        g = boxes([(n, x, y) for n, (x, y) in zip(names, xy)], "gt")
        g["num_pts"] = rng.integers(0, 4, k)
        found = (rng.random(k) < 0.7) & (names != "bicycle")
        m = int(rng.integers(0, 6)) if s % 5 != 2 else 0
        rows = [(n, x + rng.normal(0, 0.8), y + rng.normal(0, 0.8)) for n, (x, y) in
                zip(names[found], xy[found])]
        rows += [(str(rng.choice(["car", "truck", "pedestrian"])), *rng.uniform(-28, 28, 2)) for _ in range(m)]
        score = np.round(rng.random(len(rows)) * 20) / 20
        p = boxes([(*r, sc) for r, sc in zip(rows, score)], "pred")
        gt[f"k{s:02d}"], pred[f"k{s:02d}"] = g, p
    keys = list(gt)
    order = [keys[i] for i in rng.permutation(len(keys))]   # predictions in another order than gt
    return gt, {k: pred[k] for k in order}


def expand(boxes_, keys, counts):
    """Each sample ``counts[i]`` times, its copies keyed consecutively (``key#c``)."""
    return {f"{k}#{c}": boxes_[k] for k, n in zip(keys, counts) for c in range(int(n))}


@pytest.mark.parametrize("seed", range(6))
def test_weighted_mAP_equals_evaluate_on_duplicated_samples(seed):
    gt, pred = weighted_case(seed)
    keys = list(pred)
    rng = np.random.default_rng(100 + seed)
    w = rng.integers(0, 4, (10, len(keys)))
    w[0] = 1
    w[1] = np.bincount(rng.integers(0, len(keys), len(keys)), minlength=len(keys))  # a bootstrap draw
    w[2, ::2] = 0
    got = weighted_mAP(gt, pred, w, WCFG, truncate=True)
    assert got[0] == evaluate(gt, pred, WCFG, truncate=True)["mAP"]
    for r in range(1, len(w)):
        ref = evaluate(expand(gt, keys, w[r]), expand(pred, keys, w[r]), WCFG, truncate=True)
        assert ref["per_class"]["truck"]["AP"] == 0 and ref["per_class"]["bicycle"]["AP"] == 0
        assert got[r] == pytest.approx(ref["mAP"], abs=1e-12), r
    assert len(set(np.round(got, 12))) > 3          # the weights change the mAP
    # another class range re-scores another area: the filter applies to every copy
    near = DetectionConfig(WCFG.classes, {**WCFG.class_range, "car": 10.0}, max_boxes_per_sample=12)
    ref = evaluate(expand(gt, keys, w[3]), expand(pred, keys, w[3]), near, truncate=True)["mAP"]
    assert weighted_mAP(gt, pred, w[3:4], near, truncate=True)[0] == pytest.approx(ref, abs=1e-12)
    assert ref != pytest.approx(got[3], abs=1e-6)


def test_weighted_mAP_memory_chunks_and_edge_weights():
    gt, pred = weighted_case(7)
    keys = list(pred)
    w = np.random.default_rng(0).integers(0, 3, (9, len(keys)))
    w[4] = 0                                          # nothing drawn: AP 0 everywhere
    whole = weighted_mAP(gt, pred, w, WCFG, truncate=True)
    assert np.array_equal(weighted_mAP(gt, pred, w, WCFG, truncate=True, budget=1), whole)
    assert whole[4] == 0.0
    empty = {k: boxes([], "pred") for k in keys}
    assert np.array_equal(weighted_mAP(gt, empty, w, WCFG), np.zeros(len(w)))
    with pytest.raises(ValueError, match="weights must be"):
        weighted_mAP(gt, pred, w[:, 1:], WCFG, truncate=True)


def test_weighted_mAP_keeps_the_devkit_tie_order_of_adjacent_copies():
    """Equal scores order the later row first: sample a's false positive, then its true positive.
    Adjacent copies of a repeat that pattern (FP TP FP TP), which the weights reproduce; a
    different order of the copies among equal scores (the pick order of ``stats.resample``) can
    change the AP, and only then does it differ."""
    gt = {"a": boxes([("car", 5, 0), ("car", 8, 0)], "gt"), "b": boxes([("car", -5, 0)], "gt")}
    pred = {"a": boxes([("car", 5, 0, 0.5), ("car", 20, 0, 0.5)], "pred"),
            "b": boxes([("car", -5, 0, 0.5)], "pred")}
    keys = list(pred)
    w = np.array([[3, 1], [1, 2], [2, 0], [1, 1]])
    got = weighted_mAP(gt, pred, w, CFG)
    for r in range(len(w)):
        ref = evaluate(expand(gt, keys, w[r]), expand(pred, keys, w[r]), CFG)["mAP"]
        assert got[r] == ref, r
    # keys a, b: b's row first among equal scores, TP, then a's FP, TP; keys b, a: FP, TP, TP
    swapped = evaluate({"b#0": gt["b"], "a#1": gt["a"]}, {"b#0": pred["b"], "a#1": pred["a"]}, CFG)["mAP"]
    assert swapped != pytest.approx(got[3], abs=1e-3)


def test_precision_curves_equal_np_interp_on_the_repeated_list():
    """The devkit's curve, np.interp over the explicitly repeated TP/FP list, bit for bit."""
    rng = np.random.default_rng(0)
    for _ in range(300):
        n = int(rng.integers(1, 40))
        is_tp = rng.random(n) < rng.random()
        starts = np.r_[0, np.sort(rng.choice(np.arange(1, n), int(rng.integers(0, n)), replace=False))
                       ].astype(int) if n > 1 else np.array([0])
        w = rng.integers(0, 4, (3, len(starts)))
        npos = rng.integers(0, 25, 3)
        got = _precision_curves(is_tp, starts, w.T, npos)
        for r in range(3):
            seq = np.concatenate([np.tile(is_tp[s:e], k) for s, e, k in zip(starts, np.r_[starts[1:], n], w[r])])
            ref = np.zeros(NELEM)
            if npos[r] > 0 and seq.any():
                tp, fp = np.cumsum(seq).astype(float), np.cumsum(~seq).astype(float)
                ref = np.interp(np.linspace(0, 1, NELEM), tp / float(npos[r]), tp / (fp + tp), right=0)
            assert np.array_equal(got[r], ref)
