"""Real-data formats end to end: a tiny synthetic split exported as nuScenes and as KITTI, then
``python -m fusionlab experiment=smoke data=nuscenes|kitti data.root=EXPORT`` trains and
evaluates (KITTI with AP_R40 against the full labels), plus the KITTI evaluation bridge itself:
LiDAR-frame boxes -> KITTI camera-frame results, checked against the exported labels and by hand.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli

from fusionlab.data.kitti import KittiReader
from fusionlab.data.sample import Boxes, Sample, Sweep
from fusionlab.train.evaluation import (
    KittiCalib,
    KittiEvaluator,
    NuScenesStyleEvaluator,
    kitti_gt,
    lidar_to_kitti,
    make_evaluator,
    pred_boxes_of,
)

SPLIT = ["data.max_samples.train=8", "data.max_samples.val=4"]
# One forward camera with KITTI-like optics and twice the default image size, so many labels are
# taller than the 25 px the moderate level needs (at 96 x 256 almost every box is ignored).
KITTI_CAMERA = ["data.reader.num_cameras=1", "data.reader.image_hw=[188,620]",
                "data.reader.camera_hfov_deg=80"]


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("realdata_e2e")


@pytest.fixture(scope="module")
def nus_root(work) -> Path:
    root = work / "nus"
    run_cli(["format=nuscenes", f"out={root}", "data.reader.num_cameras=6", "progress=false", *SPLIT],
            work / "out", module="fusionlab.export")
    return root


@pytest.fixture(scope="module")
def kitti_root(work) -> Path:
    root = work / "kit"
    run_cli(["format=kitti", f"out={root}", "progress=false", *SPLIT, *KITTI_CAMERA], work / "out",
            module="fusionlab.export")
    return root


def run_job(work: Path, name: str, args: list[str], check: bool = True) -> dict:
    run_dir = work / "runs" / name
    run_cli(["experiment=smoke", *args, f"hydra.run.dir={run_dir}"], work / "out", check=check)
    return json.loads((run_dir / "metrics.json").read_text())


def assert_ok(record: dict) -> dict:
    assert record["status"] == "ok", record.get("error")
    m = record["metrics"]
    assert math.isfinite(m["mAP"]) and 0.0 <= m["mAP"] <= 1.0
    assert math.isfinite(m["NDS"]) and 0.0 <= m["NDS"] <= 1.0
    for k in ("mATE", "mASE", "mAOE", "mAVE", "mAAE"):
        assert k in m
    assert record["num_val_samples"] == 4
    return m


# ---------------------------------------------------------------------------------------------
# end to end through the CLI


@pytest.mark.slow
def test_nuscenes_export_trains_and_evaluates(work, nus_root):
    rec = run_job(work, "nus", ["data=nuscenes", f"data.root={nus_root}", "data.version=v1.0-mini",
                                "data.reader.image_scale=1.0", "data.bev_range=[-32,-32,32,32]"])
    m = assert_ok(rec)
    assert m["config"] == "detection_cvpr_2019"
    assert sorted(m["per_class"]) == sorted(rec["config"]["data"]["classes"])
    assert [k.split("-")[0] for k in rec["trained"]] == ["lidar_only", "camera_only", "conv_se"]
    assert m["num_gt"] > 0


@pytest.fixture(scope="module")
def kitti_clean(work, kitti_root) -> dict:
    """The clean KITTI job (it trains the models the corruption job then reuses)."""
    # no data.reader.num_rings=32: the export's manifest gives its ring count (and range)
    rec = run_job(work, "kitti", ["data=kitti", f"data.root={kitti_root}"])
    assert rec["config"]["data"]["reader"]["num_rings"] == 32
    return rec


@pytest.mark.slow
def test_kitti_export_trains_and_evaluates_with_ap_r40(kitti_clean):
    rec = kitti_clean
    m = assert_ok(rec)
    assert m["config"] == "kitti"
    classes = ["Car", "Pedestrian", "Cyclist"]
    assert sorted(m["per_class"]) == sorted(classes)
    table = m["kitti"]
    for c in classes:
        assert m["per_class"][c]["AP"] == pytest.approx(table[c]["3d"]["moderate"]["AP_R40"] / 100)
        assert set(table[c]) >= {"bbox", "bev", "3d", "num_gt", "iou"}
    assert m["mAP"] == pytest.approx(np.mean([m["per_class"][c]["AP"] for c in classes]))
    assert table["Car"]["num_gt"]["moderate"] > 0  # the difficulty levels had boxes to judge
    assert table["Car"]["iou"]["3d"] == 0.7 and table["Pedestrian"]["iou"]["3d"] == 0.5


@pytest.mark.slow
def test_kitti_beam_removal_with_ring64_reuses_the_models(work, kitti_root, kitti_clean):
    base = ["data=kitti", f"data.root={kitti_root}", "corruption=layers4"]
    rec = run_job(work, "kitti_layers4", base)  # the beam table follows data.lidar_sensor
    assert_ok(rec)
    assert rec["trained"] == []  # the clean job's models, from the cache
    assert rec["applied"]["rings_kept"] == [1, 9, 17, 25]
    assert 0 < rec["applied"]["points_fraction_kept_mean"] < 0.5
    # the 32-beam elevation table forced onto a ring64 dataset is refused, naming the fix
    bad = run_job(work, "kitti_layers4_wrong_table", [*base, "corruption.beams.sensor=hdl32e_elevation"],
                  check=False)
    assert bad["status"] == "failed" and "corruption.beams.sensor=ring64" in bad["error"]


# ---------------------------------------------------------------------------------------------
# the KITTI bridge


def predictions_from_boxes(b: Boxes, classes, score=None) -> dict:
    n = len(b)
    return {"center": b.center, "size": b.size, "yaw": b.yaw, "velocity": np.zeros((n, 2)),
            "score": np.linspace(1.0, 0.5, n) if score is None else score, "label": b.label,
            "attribute": np.full(n, "", dtype=object)}


def test_perfect_predictions_give_the_tools_ap_and_the_labels_back(kitti_root):
    r = KittiReader(kitti_root, num_rings=32)
    ev = KittiEvaluator(r.classes, r)
    gt, pred, shifted = {}, {}, {}
    for key in r.keys("train") + r.keys("val"):
        s = r.load(key)
        gt[key] = ev.gt_of(s)
        pred[key] = ev.pred_of(predictions_from_boxes(s.boxes, r.classes))
        res, dropped = lidar_to_kitti(pred[key], gt[key]["calib"])
        label = gt[key]["kitti"]
        live = label["name"] != "DontCare"
        assert dropped == 0 and list(res["name"]) == list(label["name"][live])
        for f in ("bbox", "dimensions", "location"):
            np.testing.assert_allclose(res[f], label[f][live], atol=1e-6, err_msg=f"{key} {f}")
        for f in ("rotation_y", "alpha"):
            assert np.abs(np.angle(np.exp(1j * (res[f] - label[f][live])))).max(initial=0) < 1e-6
        # 1.5 m along the heading: still a centre-distance match, no longer a 0.7 3-D IoU for a car
        heading = np.c_[np.cos(s.boxes.yaw), np.sin(s.boxes.yaw), np.zeros(len(s.boxes))]
        moved = Boxes(s.boxes.center + 1.5 * heading, *[getattr(s.boxes, f) for f in
                      ("size", "yaw", "velocity", "label", "attribute", "num_pts")])
        shifted[key] = ev.pred_of(predictions_from_boxes(moved, r.classes))
    m = ev(gt, pred)
    for c in r.classes:
        n = m["kitti"][c]["num_gt"]["moderate"]
        assert 0 < n <= 40
        # The tool's R40 precision is indexed by score threshold, one per TP: with n <= 40 ground
        # truths even a perfect detector reaches (n - 1) / 40.
        assert m["per_class"][c]["AP"] == pytest.approx((n - 1) / 40)
        assert m["per_class"][c]["AP_bev"] == pytest.approx((n - 1) / 40)
    assert m["kitti"]["num_pred_outside_image"] == 0
    moved = ev(gt, shifted)
    assert moved["per_class"]["Car"]["AP"] == 0.0
    assert moved["per_class"]["Car"]["AP_center"] > 0.3  # matched at the 2 and 4 m thresholds


def usual_calib(hw=(375, 1242)) -> KittiCalib:
    """KITTI's usual axes (camera x = -y_velo, y = -z_velo, z = x_velo), no offsets."""
    velo2rect = np.eye(4)
    velo2rect[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]
    K = np.array([[721.5, 0, 609.6], [0, 721.5, 172.9], [0, 0, 1.0]])
    return KittiCalib(velo2rect, np.hstack([K, np.zeros((3, 1))]), hw)


def box_pred(center, size, yaw, name="Car", score=0.9) -> dict:
    n = len(center)
    return {"center": np.asarray(center, float), "size": np.asarray(size, float),
            "yaw": np.asarray(yaw, float), "score": np.full(n, score),
            "name": np.array([name] * n, dtype=object)}


def test_lidar_to_kitti_by_hand():
    cal = usual_calib()
    res, dropped = lidar_to_kitti(box_pred([[10.0, 0.0, -0.8], [20.0, 5.0, -0.8]], [[4.0, 1.6, 1.5]] * 2,
                                           [0.0, np.pi / 2]), cal)
    assert dropped == 0
    # centre (10, 0, -0.8) -> camera (0, 0.8, 10); bottom centre 0.75 lower (camera y is down)
    np.testing.assert_allclose(res["location"][0], [0.0, 1.55, 10.0])
    np.testing.assert_allclose(res["dimensions"][0], [1.5, 1.6, 4.0])  # (h, w, l)
    # yaw 0 = facing +x_velo = camera +z: (cos ry, 0, -sin ry) = (0, 0, 1) -> ry = -pi/2
    assert res["rotation_y"][0] == pytest.approx(-np.pi / 2)
    assert res["alpha"][0] == pytest.approx(-np.pi / 2)  # straight ahead: alpha = ry
    # yaw +90 deg = facing left = camera -x -> ry = +-pi; alpha = ry - atan2(x, z) at x = -5
    assert abs(abs(res["rotation_y"][1]) - np.pi) < 1e-9
    want_alpha = np.angle(np.exp(1j * (res["rotation_y"][1] - np.arctan2(-5.0, 20.0))))
    assert res["alpha"][1] == pytest.approx(want_alpha)
    # 2-D box: the projected corners; the car ahead is centred on the principal point column
    x1, y1, x2, y2 = res["bbox"][0]
    assert (x1 + x2) / 2 == pytest.approx(609.6)
    near_half_w = 0.8 / 8.0 * 721.5  # the nearest face is 2 m closer, 1.6 m wide
    assert x2 - x1 == pytest.approx(2 * near_half_w)
    assert y2 == pytest.approx(172.9 + (0.8 + 0.75) / 8.0 * 721.5)


def test_boxes_behind_or_beside_the_camera():
    cal = usual_calib()
    # straddling the image plane (half behind the camera), entirely behind, and far to the side
    res, dropped = lidar_to_kitti(box_pred([[0.5, 0.0, -0.8], [-10.0, 0.0, -0.8], [2.0, 30.0, -0.8]],
                                           [[4.0, 1.6, 1.5]] * 3, [0.0, 0.0, 0.0]), cal)
    assert dropped == 2 and len(res["bbox"]) == 1
    x1, y1, x2, y2 = res["bbox"][0]
    assert 0 <= x1 < x2 <= 1241 and 0 <= y1 < y2 <= 374  # the visible part, clipped to the image
    assert y2 == 374 and x1 == 0 and x2 == 1241  # its near end fills the view


def test_predictions_are_capped_at_max_boxes_per_sample():
    ev = NuScenesStyleEvaluator("synthetic", ["car", "truck"])
    n = 600
    rng = np.random.default_rng(0)
    score = rng.random(n)
    pred = {"center": rng.uniform(-20, 20, (n, 3)), "size": np.full((n, 3), 2.0), "yaw": np.zeros(n),
            "velocity": np.zeros((n, 2)), "score": score, "label": np.zeros(n, int),
            "attribute": np.full(n, "", dtype=object)}
    p = ev.pred_of(pred)
    assert len(p["score"]) == 500 and p["score"].min() >= np.sort(score)[-500]
    sample = Sample("s0", (Sweep(np.zeros((0, 5), np.float32), np.eye(4), 0.0),),
                    np.zeros((1, 4, 4, 3), np.uint8), np.eye(3)[None], np.eye(4)[None], Boxes.empty())
    m = ev({"s0": ev.gt_of(sample)}, {"s0": pred_boxes_of(pred, ["car", "truck"])})  # uncapped input
    assert m["num_pred"] == 500 and m["mAP"] == 0.0


def test_eval_routing():
    assert isinstance(make_evaluator("synthetic", ["car"]), NuScenesStyleEvaluator)
    nus = make_evaluator("detection_cvpr_2019", ["car", "truck"])
    assert nus.config.name == "detection_cvpr_2019" and nus.max_boxes == 500
    with pytest.raises(ValueError, match="data.eval: unknown metric 'bogus'"):
        make_evaluator("bogus", ["car"])
    with pytest.raises(ValueError, match="needs the KITTI reader"):
        make_evaluator("kitti", ["Car"])
    with pytest.raises(ValueError, match="eval_annotations"):
        make_evaluator("kitti", ["Car"], reader=object())


def test_kitti_gt_reorders_the_readers_dimensions():
    ann = {"name": np.array(["Car"]), "truncated": np.zeros(1), "occluded": np.zeros(1, int),
           "alpha": np.zeros(1), "bbox": np.array([[0, 0, 10, 50.0]]),
           "dimensions": np.array([[4.0, 1.5, 1.6]]), "location": np.array([[0, 1.5, 10.0]]),
           "rotation_y": np.zeros(1)}
    np.testing.assert_array_equal(kitti_gt(ann)["dimensions"], [[1.5, 1.6, 4.0]])  # l h w -> h w l


def test_kitti_nds_part_covers_exactly_the_configured_classes(kitti_root):
    r = KittiReader(kitti_root, num_rings=32, classes=["Car"])
    ev = make_evaluator("kitti", ["Car"], r)
    assert ev.nus.config.classes == ("Car",) and ev.nus.config.class_range == {"Car": 70.0}
    key = r.keys("val")[0]
    s = r.load(key)
    m = ev({key: ev.gt_of(s)}, {key: ev.pred_of(predictions_from_boxes(s.boxes, ["Car"]))})
    assert list(m["per_class"]) == ["Car"] and m["mAP_center"] == m["per_class"]["Car"]["AP_center"]
    with pytest.raises(ValueError, match="not in the nuScenes-style preset"):
        KittiEvaluator(["Van"], r)


# ---------------------------------------------------------------------------------------------
# the corruption suite's families on the exported formats (no training)


def test_every_family_runs_at_every_severity_on_the_exports(nus_root, kitti_root, tmp_path):
    from test_families import FAMILIES, family_cfg

    from fusionlab.corrupt import build_corruption
    from fusionlab.data.cache import SampleCache
    from fusionlab.data.nuscenes import NuScenesReader

    nus = NuScenesReader(nus_root, version="v1.0-mini", progress=False)
    kitti = KittiReader(kitti_root, num_rings=32)
    for reader, table in ((nus, "hdl32e_elevation"), (kitti, "ring64")):
        cache = SampleCache(reader, tmp_path / type(reader).__name__)
        key = reader.keys("val")[0]
        sample = cache.get(key)
        for name in FAMILIES:
            if name == "temporal_misalignment" and reader is kitti:
                with pytest.raises(ValueError, match="no sequences"):
                    cache.previous(key)
                continue
            over = {"effects.beams_reducing.params.table": table} if name == "beams_reducing" else {}
            for severity in (1, 2, 3):
                out = build_corruption(family_cfg(name, severity, **over)).with_frames(cache)(sample)
                assert name in out.applied, (type(reader).__name__, name)
                assert out.images.shape == sample.images.shape and out.images.dtype == np.uint8
                assert all(s.points.dtype == np.float32 and s.points.shape[1] == 5 for s in out.sweeps)
    # nuScenes: the scene's previous sample; at a scene's first sample the data is unchanged, recorded
    cache = SampleCache(nus, tmp_path / "nus")
    corruption = build_corruption(family_cfg("temporal_misalignment", 3)).with_frames(cache)
    seen = set()
    for key in nus.keys("train") + nus.keys("val"):
        prev = nus.previous_key(key)
        assert prev == (nus.devkit().get("sample", key)["prev"] or None)
        out = corruption(cache.get(key))
        rec = out.applied["temporal_misalignment"]
        assert rec["has_previous"] == int(prev is not None)
        if prev is None:
            assert rec["frames_replaced"] == 0
        elif rec["lidar_replaced"]:
            assert [len(s.points) for s in out.sweeps] == [len(s.points) for s in cache.get(prev).sweeps]
        seen.add(prev is None)
    assert seen == {True, False}
