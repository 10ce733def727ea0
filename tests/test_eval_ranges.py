"""Per-distance AP (``evaluate(..., ranges=RANGE_BANDS)``): hand-computed bands, the rest unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from fusionlab.eval.nuscenes import RANGE_BANDS, DetectionConfig, evaluate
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
