"""Malformed evaluator input raises ValueError naming the sample key and the field."""

from __future__ import annotations

import numpy as np
import pytest

from fusionlab.eval import DetectionConfig, evaluate, get_config
from fusionlab.eval.io import load_boxes


def _gt(n=2):
    return dict(center=np.tile([1.0, 2.0, 0.0], (n, 1)), size=np.tile([4.0, 2.0, 1.5], (n, 1)),
                yaw=np.zeros(n), velocity=np.zeros((n, 2)), name=np.array(["car"] * n, object),
                attribute=np.array(["vehicle.parked"] * n, object), num_pts=np.full(n, 3))


def _pred(n=2):
    d = _gt(n)
    del d["num_pts"]
    d["score"] = np.linspace(0.9, 0.5, n)
    return d


def _check(gt_mod=None, pred_mod=None, match=""):
    gt, pred = {"a": _gt(), "b": _gt()}, {"a": _pred(), "b": _pred()}
    if gt_mod:
        gt_mod(gt["b"])
    if pred_mod:
        pred_mod(pred["b"])
    with pytest.raises(ValueError, match=match):
        evaluate(gt, pred)


def test_valid_input_evaluates():
    res = evaluate({"a": _gt(), "b": _gt()}, {"a": _pred(), "b": _pred()})
    assert res["per_class"]["car"]["AP"] > 0.5


def test_mismatched_sample_sets():
    with pytest.raises(ValueError, match=r"sample sets differ.*\['c'\]"):
        evaluate({"a": _gt(), "c": _gt()}, {"a": _pred()})
    with pytest.raises(ValueError, match=r"prediction samples without ground truth \(e\.g\. \['z'\]"):
        evaluate({"a": _gt()}, {"a": _pred(), "z": _pred()})


@pytest.mark.parametrize("field", ["center", "size"])
def test_nan_in_gt_geometry(field):
    _check(gt_mod=lambda d: d[field].__setitem__((1, 0), np.nan),
           match=rf"gt sample 'b': field '{field}' has NaN")


@pytest.mark.parametrize("field", ["center", "size", "score", "yaw"])
def test_nan_in_predictions(field):
    def mod(d):
        d[field] = d[field].astype(float)
        d[field].reshape(-1)[0] = np.nan
    _check(pred_mod=mod, match=rf"pred sample 'b': field '{field}' has NaN")


def test_nan_velocity_is_allowed_but_inf_is_not():
    gt, pred = {"a": _gt()}, {"a": _pred()}
    gt["a"]["velocity"][0] = np.nan
    pred["a"]["velocity"][1] = np.nan
    assert not np.isnan(evaluate(gt, pred)["per_class"]["car"]["AVE"])
    pred["a"]["velocity"][1] = np.inf
    with pytest.raises(ValueError, match="pred sample 'a': field 'velocity' has inf"):
        evaluate(gt, pred)


@pytest.mark.parametrize("value", [0.0, -1.0])
def test_non_positive_size(value):
    _check(pred_mod=lambda d: d["size"].__setitem__((0, 2), value),
           match="pred sample 'b': field 'size' has non-positive")
    _check(gt_mod=lambda d: d["size"].__setitem__((1, 1), value),
           match="gt sample 'b': field 'size' has non-positive")


def test_unknown_class_name():
    _check(pred_mod=lambda d: d["name"].__setitem__(1, "spaceship"),
           match="pred sample 'b': field 'name' has unknown class 'spaceship'")
    _check(gt_mod=lambda d: d["name"].__setitem__(0, "Car"),
           match="gt sample 'b': field 'name' has unknown class 'Car'")


def test_missing_field_wrong_shape_and_length():
    _check(pred_mod=lambda d: d.pop("score"), match="pred sample 'b': missing field 'score'")
    _check(gt_mod=lambda d: d.pop("num_pts"), match="gt sample 'b': missing field 'num_pts'")
    _check(pred_mod=lambda d: d.__setitem__("center", np.zeros((2, 2))),
           match=r"pred sample 'b': field 'center' has shape \(2, 2\), expected \(N, 3\)")
    _check(pred_mod=lambda d: d.__setitem__("yaw", np.zeros(3)),
           match="pred sample 'b': field 'yaw' has 3 rows, 'center' has 2")
    _check(gt_mod=lambda d: d.__setitem__("num_pts", np.array([1.5, 2.0])),
           match="gt sample 'b': field 'num_pts' must hold integers")
    _check(pred_mod=lambda d: d.__setitem__("score", np.array(["high", "low"])),
           match="pred sample 'b': field 'score' is not float64")


def test_too_many_predictions_names_the_sample():
    gt, pred = {"a": _gt()}, {"a": _pred(501)}
    with pytest.raises(ValueError, match="pred sample 'a': 501 predictions > max_boxes_per_sample=500"):
        evaluate(gt, pred)


def test_bad_config():
    with pytest.raises(ValueError, match="unknown metric preset 'nope'"):
        get_config("nope")
    with pytest.raises(ValueError, match="class_range keys"):
        DetectionConfig(("car",), {"truck": 50})
    with pytest.raises(ValueError, match="dist_th_tp 3.0 not in dist_ths"):
        DetectionConfig(("car",), {"car": 50}, dist_th_tp=3.0)


def test_bad_files(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        load_boxes(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="bad.json: not valid JSON"):
        load_boxes(bad)
    bad.write_text('{"s1": {"center": [[1, 2, "x"]]}}')
    with pytest.raises(ValueError, match="sample 's1' field 'center'"):
        load_boxes(bad)
