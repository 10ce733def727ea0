"""fusionlab's nuScenes metrics against the official devkit (installed in the dev environment)."""

from __future__ import annotations

import json
import random

import numpy as np
import pytest

from fusionlab.eval.nuscenes import (
    NUSCENES_CLASSES,
    PRESETS,
    DetectionConfig,
    evaluate,
    format_table,
)

devkit = pytest.importorskip("nuscenes.eval.detection.algo", reason="nuscenes-devkit not installed")

from nuscenes.eval.common.utils import quaternion_yaw  # noqa: E402
from nuscenes.eval.detection.utils import detection_name_to_rel_attributes  # noqa: E402
from pyquaternion import Quaternion  # noqa: E402

from fusionlab.eval.devkit import (  # noqa: E402
    devkit_evaluate,
    devkit_evaluate_boxes,
    from_eval_boxes,
    max_abs_diff,
    to_eval_boxes,
)

TOL = 1e-9
RANGES = PRESETS["detection_cvpr_2019"].class_range


def _attr(rng, name):
    rel = detection_name_to_rel_attributes(name)
    if not rel or rng.random() < 0.05:
        return ""
    return rel[rng.integers(len(rel))]


def random_case(seed: int, n_samples: int = 150, classes=NUSCENES_CLASSES, no_gt=("trailer",)):
    """GT and predictions exercising every rule the devkit has (see the test names)."""
    rng = np.random.default_rng(seed)
    gt_classes = [c for c in classes if c not in no_gt]
    gt, pred = {}, {}
    for s in range(n_samples):
        m = int(rng.poisson(7))
        names = rng.choice(gt_classes, m).astype(object)
        # Centres on a 1/8 m grid, so offsets of exactly 0.5/1/2/4 m give exact distances.
        xy = np.round(rng.uniform(-58, 58, (m, 2)) * 8) / 8
        # Some boxes exactly on their class range (3-4-5 triangles: exact distances).
        edge = rng.random(m) < 0.08
        ranges = np.array([RANGES.get(n, 30.0) for n in names])
        xy[edge] = ranges[edge, None] * np.array([0.6, 0.8]) * rng.choice([-1, 1], (edge.sum(), 2))
        center = np.c_[xy, rng.normal(0, 1, m)]
        size = rng.uniform(0.2, 6.0, (m, 3))
        yaw = rng.uniform(-np.pi, np.pi, m)
        vel = rng.normal(0, 3, (m, 2))
        vel[rng.random(m) < 0.1] = np.nan
        attr = np.array([_attr(rng, n) for n in names], dtype=object)
        num_pts = rng.integers(0, 5, m)
        gt[f"tok{s:04d}"] = dict(center=center, size=size, yaw=yaw, velocity=vel, name=names,
                                 attribute=attr, num_pts=num_pts)

        rows = []
        for i in range(m):
            for _ in range(rng.choice([0, 1, 1, 1, 2])):  # misses and duplicates
                mode = rng.random()
                if mode < 0.25:  # exactly at a threshold, or a hair inside / outside
                    th = rng.choice([0.5, 1.0, 2.0, 4.0])
                    off = np.zeros(3)
                    off[rng.integers(2)] = th * rng.choice([-1, 1]) + rng.choice([0.0, 0.0, 1e-9, -1e-9])
                else:
                    off = np.r_[rng.normal(0, 0.8, 2), rng.normal(0, 0.2)]
                p_yaw = yaw[i] + rng.normal(0, 0.3)
                if names[i] in ("barrier", "pedestrian") and rng.random() < 0.4:
                    p_yaw += np.pi  # flipped: free for a barrier (period pi), AOE ~pi otherwise
                p_vel = vel[i] + rng.normal(0, 1, 2)
                if rng.random() < 0.1:
                    p_vel[:] = np.nan
                rows.append(dict(center=center[i] + off, size=size[i] * rng.lognormal(0, 0.2, 3),
                                 yaw=p_yaw, velocity=p_vel, name=names[i],
                                 attribute=attr[i] if rng.random() < 0.7 else _attr(rng, names[i])))
        for _ in range(int(rng.poisson(4))):  # false positives, also of the class without GT
            name = rng.choice(classes)
            fp_xy = rng.uniform(-55, 55, 2)
            if rng.random() < 0.1:
                fp_xy = RANGES.get(name, 30.0) * np.array([0.8, -0.6])
            rows.append(dict(center=np.r_[fp_xy, 0.0], size=rng.uniform(0.3, 5, 3),
                             yaw=rng.uniform(-np.pi, np.pi), velocity=rng.normal(0, 2, 2),
                             name=name, attribute=_attr(rng, name)))
        order = rng.permutation(len(rows))
        rows = [rows[j] for j in order]
        q = len(rows)
        # Scores on a coarse grid: many exact ties across and within samples.
        score = np.round(rng.random(q) * 20) / 20
        pred[f"tok{s:04d}"] = dict(
            center=np.array([r["center"] for r in rows]).reshape(q, 3),
            size=np.array([r["size"] for r in rows]).reshape(q, 3),
            yaw=np.array([r["yaw"] for r in rows], dtype=float),
            velocity=np.array([r["velocity"] for r in rows]).reshape(q, 2),
            name=np.array([r["name"] for r in rows], dtype=object),
            attribute=np.array([r["attribute"] for r in rows], dtype=object),
            score=score)
    keys = list(pred)
    random.Random(seed).shuffle(keys)  # prediction order differs from the GT order
    return gt, {k: pred[k] for k in keys}


def assert_same(ours: dict, ref: dict, tol: float = TOL):
    assert set(ours["per_class"]) == set(ref["per_class"])
    for name, row in ref["per_class"].items():
        for key, val in row.items():
            mine = ours["per_class"][name][key]
            if np.isnan(val):
                assert np.isnan(mine), (name, key)
            else:
                assert abs(mine - val) <= tol, (name, key, mine, val)
    for key in ("mAP", "NDS", "mATE", "mASE", "mAOE", "mAVE", "mAAE", "num_gt", "num_pred"):
        assert abs(ours[key] - ref[key]) <= tol, (key, ours[key], ref[key])
    assert max_abs_diff(ours, ref) <= tol


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_cases_equal_devkit(seed):
    gt, pred = random_case(seed)
    ours = evaluate(gt, pred, "detection_cvpr_2019")
    ref = devkit_evaluate(gt, pred, "detection_cvpr_2019")
    assert_same(ours, ref)
    # The case really exercises the rules: filtering, a class without GT, NaN AVE, flips.
    n_gt = sum(len(g["name"]) for g in gt.values())
    assert ours["num_gt"] < n_gt                       # range and zero-point filtering happened
    assert ours["per_class"]["trailer"]["AP"] == 0.0
    assert ours["per_class"]["trailer"]["ATE"] == 1.0
    assert 0 < ours["mAP"] < 1
    assert np.isnan(ours["per_class"]["traffic_cone"]["AOE"])
    assert np.isnan(ours["per_class"]["barrier"]["AVE"])


def test_same_floats_as_devkit_give_identical_metrics():
    """Fed the devkit's own boxes (yaw recovered by quaternion_yaw), every metric is bit-equal."""
    gt, pred = random_case(7, n_samples=60)
    keys = list(pred)
    gtb, prb = to_eval_boxes(gt, "gt", keys), to_eval_boxes(pred, "pred", keys)
    ours = evaluate(from_eval_boxes(gtb, "gt"), from_eval_boxes(prb, "pred"))
    ref = devkit_evaluate_boxes(gtb, prb)
    assert_same(ours, ref, tol=1e-12)


def test_devkit_nd_score_oracle():
    """The devkit's own seeded test_nd_score, rebuilt with the same random draws."""
    random.seed(42)
    np.random.seed(42)
    gt = {str(s): [] for s in range(30)}
    pred = {str(s): [] for s in range(30)}

    def mock(store, n_per_sample, name, spread):
        for s in range(30):
            for _ in range(n_per_sample):
                xy = np.random.rand(2) * spread
                wlh = np.random.rand(3) * 4
                q = np.random.rand(4)
                vel = np.random.rand(3)[:2] * 4
                score = random.random()
                rel = detection_name_to_rel_attributes(name)
                attr = rel[np.random.randint(0, len(rel))] if rel else ""
                random.random()  # ego_translation draw (unused: boxes are within every range)
                store[str(s)].append((xy, wlh, quaternion_yaw(Quaternion(q)), vel, score, name, attr))

    for name in NUSCENES_CLASSES:
        mock(gt, 3, name, 15)
        mock(pred, 25, name, 10)

    def to_dict(store, kind):
        out = {}
        for k, rows in store.items():
            d = dict(center=np.array([[*r[0], 0.0] for r in rows]),
                     size=np.array([[r[1][1], r[1][0], r[1][2]] for r in rows]),
                     yaw=np.array([r[2] for r in rows]), velocity=np.array([r[3] for r in rows]),
                     name=np.array([r[5] for r in rows], dtype=object),
                     attribute=np.array([r[6] for r in rows], dtype=object))
            if kind == "pred":
                d["score"] = np.array([r[4] for r in rows])
            else:
                d["num_pts"] = np.full(len(rows), -1)
            out[k] = d
        return out

    # The oracle matches at 2 m for every "threshold" slot; one 2 m slot gives the same means.
    cfg = DetectionConfig(NUSCENES_CLASSES, PRESETS["detection_cvpr_2019"].class_range,
                          dist_ths=(2.0,), dist_th_tp=2.0)
    res = evaluate(to_dict(gt, "gt"), to_dict(pred, "pred"), cfg)
    assert res["NDS"] == pytest.approx(0.08606662159639042, abs=1e-15)


def _car(x, y, score=None, **kw):
    d = dict(center=[x, y, 1.0], size=[1.0, 1.0, 1.0], yaw=0.0, velocity=[0.0, 0.0],
             name="car", attribute="vehicle.parked")
    if score is not None:
        d["score"] = score
    d.update(kw)
    return d


def _stack(rows, kind):
    d = {k: np.array([r[k] for r in rows], dtype=object if k in ("name", "attribute") else float)
         for k in ("center", "size", "yaw", "velocity", "name", "attribute")}
    for k, shape in (("center", (-1, 3)), ("size", (-1, 3)), ("velocity", (-1, 2))):
        d[k] = d[k].reshape(shape)
    if kind == "pred":
        d["score"] = np.array([r["score"] for r in rows], float)
    else:
        d["num_pts"] = np.full(len(rows), 5)
    return d


def _ap(gts, preds, th=2.0):
    gt = {k: _stack(v, "gt") for k, v in gts.items()}
    pred = {k: _stack(v, "pred") for k, v in preds.items()}
    return evaluate(gt, pred)["per_class"]["car"][f"AP@{th!r}"]


def test_devkit_simple_ap_oracles():
    """TestAPSimple in the devkit's test_algo.py (its tolerance: 0.01)."""
    car1, car2 = _car(1, 1, 1.0), _car(3, 3, 0.7)
    assert _ap({"s": [car1]}, {"s": [car1]}) == pytest.approx(1.0, abs=0.01)
    assert _ap({"s": [car1, car2]}, {"s": [car1]}) == pytest.approx(0.4 / 0.9, abs=0.01)
    assert _ap({"s": [car1]}, {"s": [car1, car2]}) == pytest.approx(1.0, abs=0.01)
    assert _ap({"s": [car2]}, {"s": [car1, car2]}) == pytest.approx(0.8 * 0.4 / 2 / 0.81, abs=0.01)
    assert _ap({"s": [car1], "t": [car2]}, {"s": [car1], "t": []}) == pytest.approx(0.4 / 0.9, abs=0.01)
    assert _ap({"s": []}, {"s": [car1]}) == 0.0
    assert _ap({"s": [car1]}, {"s": []}) == 0.0


def test_strict_distance_threshold():
    """A prediction exactly 2 m away is no match at 2 m, but is at 4 m."""
    gt = {"s": [_car(0.0, 0.0)]}
    pred = {"s": [_car(2.0, 0.0, 0.9)]}
    assert _ap(gt, pred, 2.0) == 0.0
    assert _ap(gt, pred, 4.0) == pytest.approx(1.0)


def test_flipped_barrier_and_pedestrian_and_cone_rules():
    def box(name, yaw, score=None):
        return dict(center=np.array([[5.0, 5.0, 0.0]]), size=np.array([[1.0, 0.5, 1.0]]),
                    yaw=np.array([yaw]), velocity=np.array([[0.0, 0.0]]), name=np.array([name]),
                    attribute=np.array([""]),
                    **({"score": np.array([score])} if score is not None else {"num_pts": np.array([3])}))

    for name, expected in (("barrier", 0.1), ("pedestrian", np.pi - 0.1)):
        res = evaluate({"s": box(name, 0.0)}, {"s": box(name, np.pi + 0.1, 0.5)})
        assert res["per_class"][name]["AOE"] == pytest.approx(expected)
        assert res["per_class"][name]["AP"] == pytest.approx(1.0)
    res = evaluate({"s": box("traffic_cone", 0.0)}, {"s": box("traffic_cone", 1.0, 0.5)})
    row = res["per_class"]["traffic_cone"]
    assert np.isnan(row["AOE"]) and np.isnan(row["AVE"]) and np.isnan(row["AAE"])
    assert row["ATE"] == pytest.approx(0.0)
    # mAOE averages 9 classes (no cone), mAVE/mAAE 8 (no cone, no barrier); absent classes give 1.
    assert res["mAOE"] == pytest.approx(1.0)
    assert res["mATE"] == pytest.approx(0.9)


def test_range_and_zero_point_filtering():
    near, far = _car(10.0, 0.0, 0.9), _car(49.0, 10.0, 0.9)  # far: hypot = 50.01 > 50
    gt = {"s": _stack([_car(10.0, 0.0), _car(49.0, 10.0)], "gt")}
    pred = {"s": _stack([near, far], "pred")}
    res = evaluate(gt, pred)
    assert res["num_gt"] == 1 and res["num_pred"] == 1
    assert res["per_class"]["car"]["AP"] == pytest.approx(1.0)
    gt["s"]["num_pts"][:] = 0
    res = evaluate(gt, pred)
    assert res["num_gt"] == 0 and res["per_class"]["car"]["AP"] == 0.0


def test_synthetic_preset_equals_devkit_per_class():
    """The synthetic class list runs the same algorithm: its per-class numbers are the devkit's
    for a devkit config with the synthetic ranges (the other 4 classes absent)."""
    syn = PRESETS["synthetic"]
    gt, pred = random_case(3, n_samples=80, classes=syn.classes, no_gt=())
    ours = evaluate(gt, pred, "synthetic")
    wide = {**PRESETS["detection_cvpr_2019"].class_range, **syn.class_range}
    ref = devkit_evaluate(gt, pred, DetectionConfig(NUSCENES_CLASSES, wide))
    for name in syn.classes:
        for key, val in ref["per_class"][name].items():
            mine = ours["per_class"][name][key]
            assert (np.isnan(val) and np.isnan(mine)) or abs(mine - val) <= TOL, (name, key)
    assert ours["mAP"] == pytest.approx(np.mean([ours["per_class"][c]["AP"] for c in syn.classes]))
    scores = [max(0.0, 1 - ours[k]) for k in ("mATE", "mASE", "mAOE", "mAVE", "mAAE")]
    assert ours["NDS"] == pytest.approx((5 * ours["mAP"] + sum(scores)) / 10)
    assert set(ours["per_class"]) == set(syn.classes)
    assert syn.class_range == {"car": 32, "truck": 32, "pedestrian": 28, "bicycle": 28,
                               "traffic_cone": 24, "barrier": 24}


def test_truncate_keeps_top_scores():
    rng = np.random.default_rng(5)
    n = 520
    pred = {"s": dict(center=np.c_[rng.uniform(-20, 20, (n, 2)), np.zeros(n)], size=np.ones((n, 3)),
                      yaw=np.zeros(n), velocity=np.zeros((n, 2)), name=np.array(["car"] * n, object),
                      attribute=np.array([""] * n, object), score=rng.random(n))}
    gt = {"s": dict(center=pred["s"]["center"][:50], size=np.ones((50, 3)), yaw=np.zeros(50),
                    velocity=np.zeros((50, 2)), name=np.array(["car"] * 50, object),
                    attribute=np.array([""] * 50, object), num_pts=np.ones(50, int))}
    with pytest.raises(ValueError, match="'s'.*520 predictions"):
        evaluate(gt, pred)
    keep = np.sort(np.argsort(-pred["s"]["score"])[:500])
    capped = {"s": {k: v[keep] for k, v in pred["s"].items()}}
    assert evaluate(gt, pred, truncate=True) == evaluate(gt, capped)


def test_result_is_plain_json_and_table_prints():
    gt, pred = random_case(11, n_samples=20)
    res = evaluate(gt, pred, return_curves=True)
    text = json.dumps(res)
    assert json.loads(text)["NDS"] == pytest.approx(res["NDS"])
    assert all(type(v) is float for v in res["per_class"]["car"].values())
    assert len(res["curves"]["car"]["2.0"]) == 101
    table = format_table(res)
    assert "NDS" in table and "traffic_cone" in table


def test_save_load_roundtrip_and_cli(tmp_path):
    import subprocess
    import sys

    from fusionlab.eval.io import load_boxes, save_boxes

    gt, pred = random_case(5, n_samples=15)
    pred[next(iter(pred))]["velocity"][:] = np.nan
    empty = next(iter(gt))
    gt[empty] = {k: v[:0] for k, v in gt[empty].items()}
    save_boxes(tmp_path / "gt.json", gt)
    save_boxes(tmp_path / "pred.json", pred)
    assert "NaN" not in (tmp_path / "pred.json").read_text()  # strict JSON: NaN -> null
    gt2, pred2 = load_boxes(tmp_path / "gt.json"), load_boxes(tmp_path / "pred.json")
    assert gt2[empty]["center"].shape == (0, 3)
    assert max_abs_diff(evaluate(gt2, pred2), evaluate(gt, pred)) == 0
    proc = subprocess.run([sys.executable, "-m", "fusionlab.eval", "--gt", str(tmp_path / "gt.json"),
                           "--pred", str(tmp_path / "pred.json"), "--out", str(tmp_path / "m.json")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "NDS" in proc.stdout and "pedestrian" in proc.stdout
    assert json.loads((tmp_path / "m.json").read_text())["NDS"] == pytest.approx(evaluate(gt, pred)["NDS"])
    proc = subprocess.run([sys.executable, "-m", "fusionlab.eval", "--gt", str(tmp_path / "gt.json"),
                           "--pred", str(tmp_path / "pred.json"), "--preset", "synthetic"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "unknown class" in proc.stderr


def test_gzip_boxes_roundtrip_and_class_ranges(tmp_path):
    from fusionlab.eval.io import load_boxes, save_boxes
    from fusionlab.eval.nuscenes import with_ranges

    gt, pred = random_case(7, n_samples=10)
    save_boxes(tmp_path / "gt.json.gz", gt)
    save_boxes(tmp_path / "pred.json.gz", pred)
    assert (tmp_path / "pred.json.gz").read_bytes()[:2] == b"\x1f\x8b"  # gzip
    gt2, pred2 = load_boxes(tmp_path / "gt.json.gz"), load_boxes(tmp_path / "pred.json.gz")
    assert evaluate(gt2, pred2) == evaluate(gt, pred)  # bit for bit through the file
    cut = tmp_path / "cut.json.gz"
    cut.write_bytes((tmp_path / "pred.json.gz").read_bytes()[:50])
    with pytest.raises(ValueError, match="cut.json.gz: cannot be read"):
        load_boxes(cut)
    near = with_ranges("detection_cvpr_2019", ["car=10"])
    assert near.class_range["car"] == 10 and near.class_range["truck"] == 50
    assert evaluate(gt, pred, near)["num_gt"] < evaluate(gt, pred)["num_gt"]
    for bad, msg in (["bus"], "expected CLASS=METRES"), (["plane=3"], "expected CLASS"), \
                    (["car=x"], "not a number"), (["car=0"], "positive"):
        with pytest.raises(ValueError, match=msg):
            with_ranges("detection_cvpr_2019", bad)
