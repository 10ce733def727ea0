"""KITTI AP_R40 / AP_R11: hand-checked cases, shapely overlaps, and a plain-loop reference."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import Polygon

from fusionlab.eval.kitti import (
    DIFFICULTIES,
    IOU_STRICT,
    evaluate_kitti,
    format_kitti_table,
    get_thresholds,
    pair_overlaps,
    parse_kitti_label,
)


def boxes(n, *, x=0.0, z=20.0, ry=0.0, score=None, name="Car", height=60.0, occluded=0,
          truncated=0.0, dims=(1.5, 1.8, 4.0), bbox_x=100.0):
    """n identical KITTI boxes (camera frame); ground truth unless a score is given."""
    d = dict(name=np.array([name] * n, object),
             bbox=np.tile([bbox_x, 100.0, bbox_x + 100.0, 100.0 + height], (n, 1)),
             dimensions=np.tile(dims, (n, 1)).astype(float), location=np.tile([x, 1.5, z], (n, 1)),
             rotation_y=np.full(n, ry), alpha=np.full(n, ry))
    if score is None:
        d.update(truncated=np.full(n, truncated), occluded=np.full(n, occluded, int))
    else:
        d["score"] = np.asarray(score, float) * np.ones(n)
    return d


def cat(*parts):
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def ap(res, cls="Car", metric="3d", diff="easy", kind="AP_R40"):
    return res[cls][metric][diff][kind]


def test_perfect_detections_give_100():
    n = 200  # >= 40 objects so every one of the 41 recall points is reached
    gt = {i: boxes(1) for i in range(n)}
    pred = {i: boxes(1, score=0.5 + i / 1000) for i in range(n)}
    res = evaluate_kitti(gt, pred)
    for metric in ("bbox", "bev", "3d", "aos"):
        for diff in DIFFICULTIES:
            assert ap(res, metric=metric, diff=diff) == pytest.approx(100.0)
            assert ap(res, metric=metric, diff=diff, kind="AP_R11") == pytest.approx(100.0)
    assert ap(res, "Pedestrian") == 0.0  # no pedestrians at all
    assert res["Car"]["num_gt"] == {"easy": n, "moderate": n, "hard": n}
    assert "Car" in format_kitti_table(res)


def test_single_false_positive_above_the_only_true_positive():
    gt = {0: boxes(1)}
    fp = boxes(1, x=10.0, score=0.9)
    res = evaluate_kitti(gt, {0: cat(boxes(1, score=0.5), fp)})
    # One threshold (the TP's score): precision 1/2 at index 0; R40 skips index 0.
    assert ap(res) == 0.0
    assert ap(res, kind="AP_R11") == pytest.approx(100 * 0.5 / 11)
    res = evaluate_kitti(gt, {0: cat(boxes(1, score=0.5), boxes(1, x=10.0, score=0.1))})
    assert ap(res, kind="AP_R11") == pytest.approx(100 / 11)  # FP below the threshold


def test_top_scored_false_positive_with_many_objects():
    n = 80
    gt = {i: boxes(1) for i in range(n)}
    pred = {i: boxes(1, score=0.5 + i / 1000) for i in range(n)}
    pred[0] = cat(pred[0], boxes(1, x=10.0, score=0.99))
    res = evaluate_kitti(gt, pred)
    # Precision n_k / (n_k + 1) rises with recall; the envelope makes it n / (n + 1) everywhere.
    assert ap(res) == pytest.approx(100 * n / (n + 1))
    assert ap(res, kind="AP_R11") == pytest.approx(100 * n / (n + 1))


def _kitti_bev_polygon(x, z, length, w, ry):
    """Corners by the KITTI tool's convention: length along (cos ry, -sin ry) in (x, z)."""
    c, s = np.cos(ry), np.sin(ry)
    pts = [(x + c * a + s * b, z - s * a + c * b) for a, b in
           ((-length / 2, -w / 2), (-length / 2, w / 2), (length / 2, w / 2), (length / 2, -w / 2))]
    return Polygon(pts)


def test_rotated_overlaps_match_shapely():
    rng = np.random.default_rng(0)
    n = 400
    gt = dict(dimensions=np.c_[rng.uniform(1, 2, n), rng.uniform(0.5, 2, n), rng.uniform(0.5, 5, n)],
              location=np.c_[rng.uniform(-1, 1, n), rng.uniform(1, 2, n), rng.uniform(19, 21, n)],
              rotation_y=rng.uniform(-np.pi, np.pi, n))
    dt = {k: v.copy() for k, v in gt.items()}
    dt["location"] += rng.normal(0, 0.7, (n, 3))
    dt["rotation_y"] += rng.normal(0, 0.8, n)
    dt["dimensions"] *= rng.lognormal(0, 0.2, (n, 3))
    idx = np.arange(n)
    bev = pair_overlaps(dt, gt, idx, idx, "bev")
    d3 = pair_overlaps(dt, gt, idx, idx, "3d")
    for i in range(n):
        (hd, wd, ld), (hg, wg, lg) = dt["dimensions"][i], gt["dimensions"][i]
        pd = _kitti_bev_polygon(dt["location"][i, 0], dt["location"][i, 2], ld, wd, dt["rotation_y"][i])
        pg = _kitti_bev_polygon(gt["location"][i, 0], gt["location"][i, 2], lg, wg, gt["rotation_y"][i])
        inter = pd.intersection(pg).area
        assert bev[i] == pytest.approx(inter / (pd.area + pg.area - inter), abs=1e-9)
        yd, yg = dt["location"][i, 1], gt["location"][i, 1]
        ih = max(0.0, min(yd, yg) - max(yd - hd, yg - hg))
        vi = inter * ih
        assert d3[i] == pytest.approx(vi / (pd.area * hd + pg.area * hg - vi), abs=1e-9)
    assert (bev > 0.5).any() and (bev < 0.5).any() and (d3 > 0).any()


def test_rotation_decides_the_match_at_each_iou_threshold():
    # Same centre, rotated by 30 degrees: BEV IoU ~ 0.58 -> a miss at 0.7, a hit at 0.5.
    ry = np.deg2rad(30)
    iou = _kitti_bev_polygon(0, 20, 4.0, 1.8, 0).intersection(_kitti_bev_polygon(0, 20, 4.0, 1.8, ry)).area
    iou /= 2 * 4.0 * 1.8 - iou
    assert 0.5 < iou < 0.7
    n = 200
    gt = {i: boxes(1) for i in range(n)}
    pred = {i: boxes(1, ry=ry, score=0.5 + i / 1000) for i in range(n)}
    strict = evaluate_kitti(gt, pred)
    loose = evaluate_kitti(gt, pred, iou="loose")
    assert ap(strict, metric="bev") == 0.0 and ap(strict, metric="3d") == 0.0
    assert ap(loose, metric="bev") == pytest.approx(100.0)
    assert ap(loose, metric="bbox") == pytest.approx(100.0)  # 2D boxes are identical


def test_difficulty_neighbour_class_and_small_detections_are_ignored():
    n = 200
    gt = {i: cat(boxes(1), boxes(1, x=8.0, occluded=2, bbox_x=400.0), boxes(1, x=-8.0, name="Van",
                                                                          bbox_x=700.0))
          for i in range(n)}
    pred = {i: cat(boxes(1, score=0.9), boxes(1, x=8.0, score=0.95, bbox_x=400.0),
                   boxes(1, x=-8.0, score=0.97, bbox_x=700.0),
                   boxes(1, x=14.0, score=0.99, height=20.0, bbox_x=900.0))  # too small: ignored
            for i in range(n)}
    res = evaluate_kitti(gt, pred)
    # Easy/moderate: the occluded car and the van are ignored, their detections are no FP.
    assert ap(res, diff="easy") == pytest.approx(100.0)
    assert ap(res, diff="moderate") == pytest.approx(100.0)
    assert ap(res, diff="hard") == pytest.approx(100.0)
    assert res["Car"]["num_gt"] == {"easy": n, "moderate": n, "hard": 2 * n}


def test_dontcare_absorbs_false_positives_in_2d_only():
    n = 200
    dc = boxes(1, name="DontCare", bbox_x=600.0)
    dc["dimensions"][:] = -1
    dc["location"][:] = -1000
    gt = {i: cat(boxes(1), dc) for i in range(n)}
    fp = boxes(1, x=12.0, score=0.99, bbox_x=610.0)  # image box inside the DontCare region
    pred = {i: cat(boxes(1, score=0.5 + i / 1000), fp) for i in range(n)}
    res = evaluate_kitti(gt, pred)
    assert ap(res, metric="bbox") == pytest.approx(100.0)
    assert ap(res, metric="3d") < 60.0
    assert ap(res, metric="bev") == pytest.approx(ap(res, metric="3d"))


def test_parse_label_file():
    text = ("Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n"
            "DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10\n")
    lab = parse_kitti_label(text)
    assert list(lab["name"]) == ["Car", "DontCare"]
    assert lab["dimensions"][0].tolist() == [1.65, 1.67, 3.64]
    assert lab["occluded"].dtype == np.int64 and "score" not in lab
    det = parse_kitti_label(text.splitlines()[0] + " 0.93\n")
    assert det["score"].tolist() == [0.93]
    with pytest.raises(ValueError, match="line 1 has 3 columns"):
        parse_kitti_label("Car 1 2\n", "x.txt")


# ------------------------------------------------------------------------------------------
# an independent plain-loop reference of the tool's procedure (per sample, per GT, per det)

MIN_H, MAX_OCC, MAX_TR = (40, 25, 25), (0, 1, 2), (0.15, 0.3, 0.5)


def _ref_overlap(dt, gt, metric):
    nd, ng = len(dt["name"]), len(gt["name"])
    out = np.zeros((nd, ng))
    for j in range(nd):
        for i in range(ng):
            if gt["name"][i] == "DontCare":
                continue
            if metric == "bbox":
                a, b = dt["bbox"][j], gt["bbox"][i]
                iw, ih = min(a[2], b[2]) - max(a[0], b[0]), min(a[3], b[3]) - max(a[1], b[1])
                if iw > 0 and ih > 0:
                    inter = iw * ih
                    out[j, i] = inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)
                continue
            (hd, wd, ld), (hg, wg, lg) = dt["dimensions"][j], gt["dimensions"][i]
            pd = _kitti_bev_polygon(dt["location"][j, 0], dt["location"][j, 2], ld, wd, dt["rotation_y"][j])
            pg = _kitti_bev_polygon(gt["location"][i, 0], gt["location"][i, 2], lg, wg, gt["rotation_y"][i])
            inter = pd.intersection(pg).area
            if metric == "bev":
                out[j, i] = inter / (pd.area + pg.area - inter)
            else:
                yd, yg = dt["location"][j, 1], gt["location"][i, 1]
                ih = min(yd, yg) - max(yd - hd, yg - hg)
                if inter > 0 and ih > 0:
                    out[j, i] = inter * ih / (ld * wd * hd + lg * wg * hg - inter * ih)
    return out


def _ref_flags(gt, dt, cls, li):
    neighbour = {"car": "van", "pedestrian": "person_sitting"}.get(cls)
    ig_gt = []
    for i in range(len(gt["name"])):
        nm = gt["name"][i].lower()
        valid = 1 if nm == cls else 0 if nm == neighbour else -1
        h = gt["bbox"][i, 3] - gt["bbox"][i, 1]
        hard = gt["occluded"][i] > MAX_OCC[li] or gt["truncated"][i] > MAX_TR[li] or h <= MIN_H[li]
        ig_gt.append(0 if valid == 1 and not hard else 1 if valid == 0 or (hard and valid == 1) else -1)
    ig_dt = []
    for j in range(len(dt["name"])):
        h = abs(dt["bbox"][j, 3] - dt["bbox"][j, 1])
        ig_dt.append(1 if h < MIN_H[li] else 0 if dt["name"][j].lower() == cls else -1)
    dc = [gt["bbox"][i] for i in range(len(gt["name"])) if gt["name"][i] == "DontCare"]
    return ig_gt, ig_dt, dc


def _ref_sample(ov, ig_gt, ig_dt, scores, dc, dt_bbox, min_ov, thr, with_fp, dontcare, alphas=None):
    nd = len(ig_dt)
    sim = 0.0
    assigned = [False] * nd
    below = [with_fp and scores[j] < thr for j in range(nd)]
    tp = fp = fn = 0
    tp_scores = []
    for i in range(len(ig_gt)):
        if ig_gt[i] == -1:
            continue
        best, best_val, best_ign = -1, None, False
        for j in range(nd):
            if ig_dt[j] == -1 or assigned[j] or below[j] or not ov[j, i] > min_ov:
                continue
            if not with_fp:
                if best_val is None or scores[j] > best_val:
                    best, best_val = j, scores[j]
            elif ig_dt[j] == 0 and (best_val is None or best_ign or ov[j, i] > best_val):
                best, best_val, best_ign = j, ov[j, i], False
            elif ig_dt[j] == 1 and best_val is None:
                best, best_val, best_ign = j, -1.0, True
        if best < 0:
            fn += ig_gt[i] == 0
        elif ig_gt[i] == 1 or ig_dt[best] == 1:
            assigned[best] = True
        else:
            tp += 1
            tp_scores.append(scores[best])
            if alphas is not None:
                sim += (1 + np.cos(alphas[0][i] - alphas[1][best])) / 2
            assigned[best] = True
    if with_fp:
        free = [j for j in range(nd) if not assigned[j] and ig_dt[j] == 0 and not below[j]]
        fp = len(free)
        if dontcare:
            for j in free:
                a = dt_bbox[j]
                for b in dc:
                    iw, ih = min(a[2], b[2]) - max(a[0], b[0]), min(a[3], b[3]) - max(a[1], b[1])
                    if iw > 0 and ih > 0 and iw * ih / ((a[2] - a[0]) * (a[3] - a[1])) > min_ov:
                        fp -= 1
                        break
    return tp, fp, fn, tp_scores, sim


def reference_ap(gt, pred, cls, metric, li):
    cls = cls.lower()
    min_ov = IOU_STRICT[cls][("bbox", "bev", "3d").index(metric)]
    keys = list(gt)
    data = []
    for k in keys:
        ig_gt, ig_dt, dc = _ref_flags(gt[k], pred[k], cls, li)
        data.append((_ref_overlap(pred[k], gt[k], metric), ig_gt, ig_dt, pred[k]["score"], dc,
                     pred[k]["bbox"], (gt[k]["alpha"], pred[k]["alpha"])))
    scores = []
    for ov, ig_gt, ig_dt, sc, dc, bb, _ in data:
        scores += _ref_sample(ov, ig_gt, ig_dt, sc, dc, bb, min_ov, 0.0, False, False)[3]
    n_valid = sum(sum(1 for x in d[1] if x == 0) for d in data)
    thresholds = get_thresholds(np.array(scores), n_valid) if n_valid else []
    prec, aos = np.zeros(41), np.zeros(41)
    for t, thr in enumerate(thresholds):
        tp = fp = sim = 0
        for ov, ig_gt, ig_dt, sc, dc, bb, al in data:
            a, b, _, _, c = _ref_sample(ov, ig_gt, ig_dt, sc, dc, bb, min_ov, thr, True,
                                        metric == "bbox", al)
            tp, fp, sim = tp + a, fp + b, sim + c
        prec[t] = tp / (tp + fp)
        aos[t] = sim / (tp + fp)
    for t in range(len(thresholds)):
        prec[t] = prec[t:].max()
        aos[t] = aos[t:].max()
    return [(v[1:].sum() / 40 * 100, v[::4].sum() / 11 * 100) for v in (prec, aos)]


def random_kitti(seed, n_samples=40):
    rng = np.random.default_rng(seed)
    gt, pred = {}, {}
    names = ["Car", "Car", "Van", "Pedestrian", "Person_sitting", "Cyclist", "DontCare"]
    for s in range(n_samples):
        n = int(rng.integers(1, 8))
        nm = rng.choice(names, n).astype(object)
        x1, y1 = rng.uniform(0, 1100, n), rng.uniform(50, 250, n)
        h = rng.choice([20.0, 30.0, 40.0, 60.0, 90.0], n) + rng.choice([0.0, 0.0, 0.5], n)
        bbox = np.c_[x1, y1, x1 + rng.uniform(20, 150, n), y1 + h]
        dims = np.c_[rng.uniform(1.4, 1.9, n), rng.uniform(0.6, 2.0, n), rng.uniform(0.8, 4.5, n)]
        loc = np.c_[rng.uniform(-15, 15, n), rng.uniform(1.4, 1.8, n), rng.uniform(5, 50, n)]
        if rng.random() < 0.5:  # a crowd: boxes overlap their neighbours, detections compete
            loc[:, [0, 2]] = loc[0, [0, 2]] + rng.normal(0, 0.5, (n, 2))
            bbox[:, [0, 2]] = bbox[:, [0, 2]] - x1[:, None] + x1[0] + rng.normal(0, 10, (n, 1))
        ry = rng.uniform(-np.pi, np.pi, n)
        gt[s] = dict(name=nm, bbox=bbox, dimensions=dims, location=loc, rotation_y=ry, alpha=ry,
                     truncated=rng.choice([0.0, 0.1, 0.2, 0.4, 0.6], n), occluded=rng.integers(0, 4, n))
        rows = []
        for i in range(n):
            for _ in range(rng.choice([0, 1, 1, 2, 3])):  # misses and competing duplicates
                dn = nm[i] if nm[i] != "DontCare" else rng.choice(["Car", "Pedestrian"])
                if dn == "Van" and rng.random() < 0.5:
                    dn = "Car"
                if rng.random() < 0.25:
                    dn = rng.choice(["Car", "Pedestrian", "Cyclist"])
                b = bbox[i] + rng.normal(0, 4, 4)
                if rng.random() < 0.3:  # too small for some levels: an ignored detection
                    b[3] = b[1] + rng.choice([15.0, 30.0])
                rows.append((dn, b, dims[i] * rng.lognormal(0, 0.08, 3),
                             loc[i] + rng.normal(0, 0.25, 3), ry[i] + rng.normal(0, 0.15)))
        for _ in range(int(rng.integers(0, 3))):
            j = rng.integers(n)
            rows.append((rng.choice(["Car", "Pedestrian", "Cyclist"]), bbox[j] + rng.normal(0, 30, 4),
                         dims[j], loc[j] + rng.normal(0, 2, 3), rng.uniform(-np.pi, np.pi)))
        m = len(rows)
        pred[s] = dict(name=np.array([r[0] for r in rows], object),
                       bbox=np.array([r[1] for r in rows]).reshape(m, 4),
                       dimensions=np.array([r[2] for r in rows]).reshape(m, 3),
                       location=np.array([r[3] for r in rows]).reshape(m, 3),
                       rotation_y=np.array([r[4] for r in rows]), alpha=np.array([r[4] for r in rows]),
                       score=np.round(rng.random(m) * 10) / 10)  # ties
    return gt, pred


@pytest.mark.parametrize("seed", [3, 22])
def test_random_cases_equal_plain_loop_reference(seed):
    gt, pred = random_kitti(seed)
    classes = ("Car", "Pedestrian", "Cyclist")
    res = evaluate_kitti(gt, pred, classes=classes)
    checked = 0
    for cls in classes:
        for metric in ("bbox", "bev", "3d"):
            for li, diff in enumerate(DIFFICULTIES):
                (r40, r11), (a40, a11) = reference_ap(gt, pred, cls, metric, li)
                got = res[cls][metric][diff]
                assert got["AP_R40"] == pytest.approx(r40, abs=1e-9), (cls, metric, diff)
                assert got["AP_R11"] == pytest.approx(r11, abs=1e-9), (cls, metric, diff)
                if metric == "bbox":
                    assert res[cls]["aos"][diff]["AP_R40"] == pytest.approx(a40, abs=1e-9)
                    assert res[cls]["aos"][diff]["AP_R11"] == pytest.approx(a11, abs=1e-9)
                checked += r11 > 0
    assert checked >= 6  # the case is not trivially all zeros


def test_bad_kitti_input():
    gt = {0: boxes(1)}
    with pytest.raises(ValueError, match="sample sets differ"):
        evaluate_kitti(gt, {1: boxes(1, score=0.5)})
    bad = boxes(1, score=0.5)
    bad["score"][0] = np.nan
    with pytest.raises(ValueError, match=r"sample 0.*'score'"):
        evaluate_kitti(gt, {0: bad})
    bad = boxes(1, score=0.5)
    del bad["location"]
    with pytest.raises(ValueError, match=r"sample 0.*'location'"):
        evaluate_kitti(gt, {0: bad})


# ------------------------------------------------------------------------------------------
# geometry


def test_geometry_hand_cases_and_shapely():
    from fusionlab.eval.geometry import bev_corners, bev_iou, iou_3d, scale_iou, yaw_diff

    a = np.array([[0.0, 0.0, 2.0, 1.0, 0.0]])
    assert bev_iou(a, a)[0, 0] == pytest.approx(1.0)
    assert bev_iou(a, a + [0, 0, 0, 0, np.pi])[0, 0] == pytest.approx(1.0)
    assert bev_iou(a, a + [0, 0, 0, 0, np.pi / 2])[0, 0] == pytest.approx(1 / 3)  # 1 / (2 + 2 - 1)
    assert bev_iou(a, a + [5.0, 0, 0, 0, 0])[0, 0] == 0.0
    assert bev_iou(a, a + [1.0, 0, 0, 0, 0])[0, 0] == pytest.approx(1 / 3)       # touching halves
    rng = np.random.default_rng(4)
    b3 = np.c_[rng.uniform(-1, 1, (30, 3)), rng.uniform(0.5, 4, (30, 3)), rng.uniform(-3, 3, 30)]
    q3 = np.c_[rng.uniform(-1, 1, (20, 3)), rng.uniform(0.5, 4, (20, 3)), rng.uniform(-3, 3, 20)]
    got = iou_3d(b3, q3)
    ca, cb = bev_corners(b3[:, [0, 1, 3, 4, 6]]), bev_corners(q3[:, [0, 1, 3, 4, 6]])
    for i in range(30):
        for j in range(20):
            inter = Polygon(ca[i]).intersection(Polygon(cb[j])).area
            dz = max(0.0, min(b3[i, 2] + b3[i, 5] / 2, q3[j, 2] + q3[j, 5] / 2)
                     - max(b3[i, 2] - b3[i, 5] / 2, q3[j, 2] - q3[j, 5] / 2))
            v = inter * dz
            assert got[i, j] == pytest.approx(v / (b3[i, 3:6].prod() + q3[j, 3:6].prod() - v), abs=1e-9)
    assert (got > 0).mean() > 0.3
    assert scale_iou(np.array([[2.0, 1.0, 1.0]]), np.array([[1.0, 2.0, 1.0]]))[0] == pytest.approx(1 / 3)
    assert yaw_diff(0.0, np.pi + 0.1, np.pi) == pytest.approx(0.1)
    assert yaw_diff(0.0, np.pi + 0.1) == pytest.approx(np.pi - 0.1)
    assert yaw_diff(3.0, -3.0) == pytest.approx(2 * np.pi - 6.0)
    with pytest.raises(ValueError, match="sizes must be > 0"):
        scale_iou(np.array([[1.0, 0.0, 1.0]]), np.array([[1.0, 1.0, 1.0]]))
