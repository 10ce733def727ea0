"""The oracles of docs/history.md's velocity study: orientation and velocity survive the head's round trip through the
evaluator, the global training augmentation keeps every projection exact and moves yaw and
velocity with the boxes, the pillar features see the sweep times, and the error breakdown names
the kind of error."""

from __future__ import annotations

import json
from dataclasses import fields, replace

import numpy as np
import pytest
import torch

from fusionlab.data.batch import collate
from fusionlab.data.datamodule import FusionDataModule
from fusionlab.data.sample import Boxes, Sample
from fusionlab.data.synthetic import SyntheticReader
from fusionlab.data.transforms import GlobalAugmentation, transform_frame
from fusionlab.eval.errors import error_breakdown
from fusionlab.eval.geometry import box_corners
from fusionlab.grid import BEVGrid
from fusionlab.model.head import CenterHead
from fusionlab.model.lidar import PillarFeatureNet
from fusionlab.train.evaluation import NuScenesStyleEvaluator, gt_boxes_of
from fusionlab.viz import project_points

CLASSES = ["car", "truck", "pedestrian", "bicycle", "traffic_cone", "barrier"]
GRID = BEVGrid(-48, -48, 48, 48, -5, 3, 1.0)  # the default world's, at backbone=small's cells


def perfect_maps(head: CenterHead, boxes: list[torch.Tensor], labels: list[torch.Tensor]):
    """The head's targets written as if they were its outputs (logit heatmap, regression)."""
    t = head.targets(boxes, labels)
    g = head.grid
    logits = torch.logit(t["heatmap"].clamp(1e-6, 1 - 1e-6))
    reg = torch.zeros(len(boxes), 10, g.H * g.W)
    reg[t["batch"], :, t["cell"]] = t["reg"]
    return logits, reg.view(len(boxes), 10, g.H, g.W)


def round_trip(samples: list[Sample], classes: list[str], grid: BEVGrid) -> dict:
    """Ground truth -> targets -> decoded boxes -> the evaluator, as validation runs it."""
    head = CenterHead(8, grid, classes)
    batch = collate(samples)
    preds = head.decode_maps(*perfect_maps(head, batch.gt_boxes, batch.gt_labels))
    ev = NuScenesStyleEvaluator("synthetic48", classes)
    gt = {s.key: ev.gt_of(s) for s in samples}
    pred = {s.key: ev.pred_of(p) for s, p in zip(samples, preds)}
    return ev(gt, pred)


def lattice_sample(key: str = "lattice") -> Sample:
    """Every class on a 8 m lattice (one box per cell, far apart), yaws on both sides of +-pi."""
    rng = np.random.default_rng(0)
    xy = np.array([(x, y) for x in range(-28, 29, 8) for y in range(-28, 29, 8)], float) + 0.37
    n = len(xy)
    label = np.arange(n) % len(CLASSES)
    sizes = {0: (4.5, 1.9, 1.6), 1: (8.0, 2.6, 3.2), 2: (0.7, 0.7, 1.8), 3: (1.8, 0.6, 1.4),
             4: (0.4, 0.4, 0.8), 5: (2.0, 0.5, 1.0)}
    yaw = np.concatenate([[np.pi - 1e-3, -np.pi + 1e-3, np.pi, -np.pi / 2, 0.0],
                          rng.uniform(-np.pi, np.pi, n - 5)])
    velocity = rng.normal(0, 4, (n, 2))
    velocity[label >= 4] = 0.0  # cones and barriers stand still
    boxes = Boxes(np.c_[xy, np.full(n, -1.0)], np.array([sizes[i] for i in label]), yaw, velocity,
                  label, np.array([""] * n), np.full(n, 20))
    return Sample(key, (), np.zeros((1, 8, 8, 3), np.uint8), np.eye(3)[None], np.eye(4)[None], boxes)


def test_round_trip_is_exact_for_yaw_and_velocity_of_every_class():
    m = round_trip([lattice_sample()], CLASSES, GRID)
    assert m["mAP"] == pytest.approx(1.0)
    for cls in CLASSES:
        row = m["per_class"][cls]
        assert row["AP"] == pytest.approx(1.0), cls
        if cls != "traffic_cone":  # the devkit scores no orientation for cones
            assert row["AOE"] < 1e-5, (cls, row["AOE"])
        if cls not in ("traffic_cone", "barrier"):  # nor velocity for cones and barriers
            assert row["AVE"] < 1e-5, (cls, row["AVE"])


def test_half_turn_classes_get_one_yaw_target_for_both_ends():
    """A barrier turned by pi is the same barrier (the devkit scores it modulo pi): both get the
    same (sin, cos) target; a car turned by pi is another heading and keeps its own."""
    head = CenterHead(8, GRID, CLASSES)
    yaw = 2.5
    boxes = torch.tensor([[-10.3, 0.2, -1, 2.0, 0.5, 1.0, yaw, 0, 0],
                          [10.3, 0.2, -1, 2.0, 0.5, 1.0, yaw - np.pi, 0, 0],
                          [-10.3, 20.2, -1, 4.5, 1.9, 1.6, yaw, 0, 0],
                          [10.3, 20.2, -1, 4.5, 1.9, 1.6, yaw - np.pi, 0, 0]], dtype=torch.float32)
    labels = torch.tensor([CLASSES.index("barrier")] * 2 + [CLASSES.index("car")] * 2)
    reg = head.targets([boxes], [labels])["reg"][:, 6:8]
    torch.testing.assert_close(reg[0], reg[1])
    torch.testing.assert_close(reg[2], -reg[3])


def test_round_trip_on_the_worlds_samples(compose_cfg):
    """The real frames, axis order and wrapping: only boxes sharing a 1 m cell can be lost. The
    boxes are those the metric scores: a box that no LiDAR point hits is no ground truth, and a
    perfect prediction of it would count as a false positive."""
    reader = SyntheticReader()
    samples = []
    for i in range(4):  # every class has ground truth in these four (none would score 0 AP)
        s = reader.load(f"synthetic-train-{i:06d}")
        hit = s.boxes.num_pts > 0
        samples.append(replace(s, boxes=Boxes(*(getattr(s.boxes, f.name)[hit] for f in fields(Boxes)))))
    m = round_trip(samples, list(reader.classes), GRID)
    assert m["mAP"] > 0.9
    assert m["mAOE"] < 1e-4 and m["mAVE"] < 1e-4 and m["mATE"] < 1e-4


# ---------------------------------------------------------------------------------------------
# global training augmentation


@pytest.fixture(scope="module")
def world_sample() -> Sample:
    return SyntheticReader().load("synthetic-train-000003")


def flip_scale_rotate() -> np.ndarray:
    """A transform with every part at once: rotation, scale and one flip (det < 0)."""
    a = np.deg2rad(17.0)
    m = np.eye(4)
    m[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    m[:3, :3] *= 1.04
    m[:3, :3] = np.diag([1.0, -1.0, 1.0]) @ m[:3, :3]
    return m


def test_augmentation_keeps_every_projection_exact(world_sample):
    s = world_sample
    m = flip_scale_rotate()
    t = transform_frame(s, m)
    b, bt = s.boxes, t.boxes
    corners = box_corners(b.center, b.size, b.yaw).reshape(-1, 3)
    corners_t = box_corners(bt.center, bt.size, bt.yaw).reshape(-1, 3)
    # the augmented boxes are the original boxes moved by m (corners as sets per box)
    moved = (corners @ m[:3, :3].T + m[:3, 3]).reshape(len(b), 8, 3)
    for i in range(len(b)):
        a = np.array(sorted(map(tuple, np.round(moved[i], 6))))
        c = np.array(sorted(map(tuple, np.round(corners_t.reshape(len(b), 8, 3)[i], 6))))
        np.testing.assert_allclose(a, c, atol=1e-5)
    # and a moved corner lands on the same pixel in every camera
    hw = s.images.shape[1:3]
    for cam in range(s.num_cameras):
        uv, _, ok = project_points(corners, s.lidar2img[cam], hw)
        uv_t, _, ok_t = project_points(moved.reshape(-1, 3), t.lidar2img[cam], hw)
        assert ok.sum() > 0
        np.testing.assert_array_equal(ok, ok_t)
        np.testing.assert_allclose(uv_t[ok], uv[ok], atol=1e-6)
    # points go with the scene; the images and the sweeps' own points do not change
    p, pt = s.merged_points(), t.merged_points()
    np.testing.assert_allclose(pt[:, :3], p[:, :3] @ m[:3, :3].T.astype(np.float32), atol=1e-3)
    np.testing.assert_array_equal(pt[:, 3:], p[:, 3:])
    assert t.images is s.images
    for sw, swt in zip(s.sweeps, t.sweeps):
        assert swt.points is sw.points


def test_augmentation_turns_and_flips_yaw_and_velocity_with_the_boxes(world_sample):
    s = world_sample
    m = flip_scale_rotate()
    b, bt = s.boxes, transform_frame(s, m).boxes
    lin = m[:2, :2]
    heading = np.c_[np.cos(b.yaw), np.sin(b.yaw)] @ lin.T
    heading /= np.linalg.norm(heading, axis=1, keepdims=True)
    np.testing.assert_allclose(np.c_[np.cos(bt.yaw), np.sin(bt.yaw)], heading, atol=1e-9)
    np.testing.assert_allclose(bt.velocity, b.velocity @ lin.T, atol=1e-9)
    np.testing.assert_allclose(bt.size, b.size * 1.04, atol=1e-9)
    # a flip about x (y -> -y) mirrors the heading: yaw -> -(yaw + 17 deg) up to 2 pi
    expected = -(b.yaw + np.deg2rad(17.0))
    np.testing.assert_allclose(np.cos(bt.yaw - expected), 1.0, atol=1e-9)
    assert np.abs(bt.velocity).max() > 1.0  # the sample has moving boxes to check


def test_augmentation_draws_per_sample_and_epoch_and_only_for_training(compose_cfg, tmp_path):
    aug = GlobalAugmentation()
    assert np.array_equal(aug.matrix("a", 0), aug.matrix("a", 0))
    assert not np.allclose(aug.matrix("a", 0), aug.matrix("a", 1))
    assert not np.allclose(aug.matrix("a", 0), aug.matrix("b", 0))
    draws = [aug.matrix(f"k{i}", 0) for i in range(400)]
    dets = np.array([np.linalg.det(d[:3, :3]) for d in draws])
    assert (dets < 0).any() and (dets > 0).any()  # flips happen, both ways
    assert 0.95**3 - 1e-9 <= np.abs(dets).min() and np.abs(dets).max() <= 1.05**3 + 1e-9
    s = lattice_sample()
    assert GlobalAugmentation(enabled=False)(s, 0) is s

    from fusionlab import experiment
    from fusionlab.train.builders import global_augmentation

    cfg = compose_cfg("experiment=smoke")
    assert cfg.schedule.global_augmentation.enabled  # on by default
    assert compose_cfg("experiment=smoke", "schedule=scratch").schedule.global_augmentation.enabled
    ctx = experiment.make_context(cfg, tmp_path)
    dm = FusionDataModule(ctx.samples, ctx.train_keys, ctx.val_keys, cfg.backbone.image_size, 2,
                          augmentation=global_augmentation(cfg))
    key = ctx.train_keys[0]
    clean = ctx.samples.get(key)
    first = dm.train_set[0]
    dm.set_train_epoch(1)
    second = dm.train_set[0]
    assert not np.allclose(first.boxes.center, clean.boxes.center)
    assert not np.allclose(first.boxes.center, second.boxes.center)
    np.testing.assert_array_equal(dm.val_set[0].boxes.center, ctx.samples.get(ctx.val_keys[0]).boxes.center)
    assert np.array_equal(dm.val_set[0].lidar2cam, ctx.samples.get(ctx.val_keys[0]).lidar2cam)


@pytest.mark.parametrize("key, value", [("rotation_deg", -1.0), ("scale", [1.1, 0.9]),
                                        ("flip_prob", 1.5), ("shear", 0.1)])
def test_bad_augmentation_values_name_the_key(compose_cfg, key, value):
    from fusionlab import experiment

    cfg = compose_cfg("experiment=smoke", f"+schedule.global_augmentation.{key}={value}"
                      if key == "shear" else f"schedule.global_augmentation.{key}={value}")
    with pytest.raises(ValueError, match=f"schedule.global_augmentation.{key}"):
        experiment.validate_config(cfg)


# ---------------------------------------------------------------------------------------------
# what the LiDAR stream sees of time


def test_pillar_features_see_the_sweep_time():
    """Zeroing dt must change the features of the filled pillars by a good part of their size
    (about a third here); with raw features (dt < 0.5 s beside x, y in metres) it was 1 %."""
    torch.manual_seed(0)
    pfn = PillarFeatureNet(GRID, 16).eval()
    n = 4000
    pts = torch.cat([torch.zeros(n, 1), torch.rand(n, 2) * 60 - 30, torch.rand(n, 1) * 2 - 2,
                     torch.zeros(n, 1), (torch.randint(0, 3, (n, 1)) * 0.225)], 1)
    no_dt = pts.clone()
    no_dt[:, 5] = 0
    with torch.no_grad():
        base, without = pfn(pts, 1), pfn(no_dt, 1)
    filled = base.abs().sum(1) > 0
    change = (without - base).abs().sum(1)[filled].mean() / base.abs().sum(1)[filled].mean()
    assert change > 0.1


# ---------------------------------------------------------------------------------------------
# the error breakdown


def _records(yaw_pred, vel_pred):
    s = lattice_sample()
    gt = {s.key: gt_boxes_of(s, CLASSES)}
    p = {k: v.copy() for k, v in gt[s.key].items()}
    p["yaw"], p["velocity"] = yaw_pred(p["yaw"]), vel_pred(p["velocity"])
    p["score"] = np.linspace(1, 0.5, len(p["yaw"]))
    return gt, {s.key: p}


def test_error_breakdown_names_flips_signs_swaps_and_shrinkage():
    gt, pred = _records(lambda y: y + np.pi, lambda v: -v)
    car = error_breakdown(gt, pred, CLASSES)["car"]
    assert car["yaw_flip"] == 1.0 and car["yaw_good"] == 0.0
    assert car["vel_slope"] == pytest.approx(-1.0) and car["vel_err_negated"] == pytest.approx(0.0)
    assert car["moving_opposite"] == 1.0

    gt, pred = _records(lambda y: y, lambda v: v[:, ::-1].copy())
    car = error_breakdown(gt, pred, CLASSES)["car"]
    assert car["yaw_flip"] == 0.0 and car["yaw_good"] == 1.0
    assert car["vel_err_swapped"] == pytest.approx(0.0) and car["vel_err"] > 1.0

    gt, pred = _records(lambda y: y, lambda v: 0.3 * v)
    car = error_breakdown(gt, pred, CLASSES)["car"]
    assert car["vel_slope"] == pytest.approx(0.3)
    assert car["vel_err"] < car["vel_err_zero"]


def test_eval_cli_errors_breaks_down_a_saved_jobs_boxes(tmp_path, capsys):
    """``python -m fusionlab.eval --errors`` adds the breakdown of saved boxes, printed and in
    ``--out``, the same as the evaluator's."""
    from fusionlab.eval.__main__ import main
    from fusionlab.eval.io import save_boxes

    gt, pred = _records(lambda y: y + np.pi, lambda v: 0.5 * v)
    save_boxes(tmp_path / "gt.json.gz", gt)
    save_boxes(tmp_path / "pred.json.gz", pred)
    args = ["--gt", str(tmp_path / "gt.json.gz"), "--pred", str(tmp_path / "pred.json.gz"),
            "--preset", "synthetic"]
    assert main([*args, "--errors", "--out", str(tmp_path / "m.json")]) == 0
    assert "still share" in capsys.readouterr().out
    got = json.loads((tmp_path / "m.json").read_text())["errors"]["car"]
    want = error_breakdown(gt, pred, CLASSES)["car"]
    assert got["n"] == want["n"] and got["yaw_flip"] == 1.0
    assert got["vel_slope"] == pytest.approx(0.5) and got["vel_err"] == pytest.approx(want["vel_err"])
    assert main([*args, "--errors", "--kitti"]) == 2
    assert "--errors" in capsys.readouterr().err


def test_error_breakdown_separates_a_floor_on_still_objects_from_the_moving_error():
    """A prediction right for moving objects and 0.5 m/s for still ones: the moving error is 0,
    the still error and the still objects' median predicted speed 0.5."""
    gt, pred = _records(lambda y: y, lambda v: v)
    (key,) = gt
    cars = np.flatnonzero(np.asarray(gt[key]["name"]) == "car")
    still = cars[::2]
    gt[key]["velocity"][still] = 0.0
    pred[key]["velocity"] = gt[key]["velocity"].copy()
    pred[key]["velocity"][still] = [0.3, 0.4]
    car = error_breakdown(gt, pred, CLASSES)["car"]
    assert car["still_share"] == pytest.approx(len(still) / len(cars))
    assert car["vel_err_still"] == pytest.approx(0.5)
    assert car["still_speed_median"] == pytest.approx(0.5)
    assert car["vel_err_moving"] == pytest.approx(0.0, abs=1e-9)
    assert car["vel_err"] == pytest.approx(0.5 * len(still) / len(cars))


def test_error_breakdown_counts_flips_among_still_and_moving_objects_apart():
    """Every still car flipped, every moving one right: all still flips, no moving ones."""
    gt, pred = _records(lambda y: y, lambda v: v)
    (key,) = gt
    cars = np.flatnonzero(np.asarray(gt[key]["name"]) == "car")
    still = cars[::2]
    gt[key]["velocity"][cars] = [3.0, 0.0]
    gt[key]["velocity"][still] = 0.0
    pred[key]["yaw"][still] += np.pi
    car = error_breakdown(gt, pred, CLASSES)["car"]
    assert car["yaw_flip_still"] == 1.0 and car["yaw_flip_moving"] == 0.0
    assert car["yaw_flip"] == pytest.approx(len(still) / len(cars))


def test_dense_regression_rows_point_at_the_same_box_and_nearer_centre_wins():
    """With regression_radius 1 every cell of the 3x3 window regresses the object's own box: its
    offset target puts the decoded centre where the box is, whichever of the cells the peak is
    in; a cell between two objects goes to the nearer centre; radius 0 is the centre cell only."""
    g = BEVGrid(-16, -16, 16, 16, -5, 3, 1.0)
    boxes = torch.tensor([[-5.7, 2.4, 0.5, 4.5, 1.9, 1.6, 0.3, 3.0, -1.0],
                          [-3.2, 2.4, 0.5, 4.5, 1.9, 1.6, 2.0, 0.0, 0.0]])
    labels = torch.tensor([0, 0])
    dense = CenterHead(8, g, CLASSES, regression_radius=1)
    t = dense.targets([boxes], [labels])
    rows = dense.regression_rows(t, 1, g.H, g.W)
    fx = (boxes[:, 0] - g.x_min) / g.cell
    fy = (boxes[:, 1] - g.y_min) / g.cell
    cx, cy = rows["cell"] % g.W, rows["cell"] // g.W
    owner = [int(torch.argmin((fx - x - 0.5) ** 2 + (fy - y - 0.5) ** 2)) for x, y in zip(cx, cy)]
    for i in range(len(rows["cell"])):
        o = owner[i]
        assert cx[i] + rows["reg"][i, 0] == pytest.approx(float(fx[o]), abs=1e-5)
        assert cy[i] + rows["reg"][i, 1] == pytest.approx(float(fy[o]), abs=1e-5)
        assert torch.equal(rows["reg"][i, 2:], t["reg"][o, 2:])
    assert len(set(rows["cell"].tolist())) == len(rows["cell"])  # no cell regresses two boxes here
    assert len(rows["cell"]) == 15  # two 3x3 windows share a column of 3 cells (nearer: the first)
    assert owner.count(0) == 9 and owner.count(1) == 6
    assert float(rows["weight"].max()) == 1.0 and float(rows["weight"].min()) == pytest.approx(np.exp(-1))

    centre = CenterHead(8, g, CLASSES).regression_rows(t, 1, g.H, g.W)
    assert torch.equal(centre["cell"], t["cell"]) and torch.equal(centre["weight"], torch.ones(2))
    with pytest.raises(ValueError, match="backbone.head.regression_radius"):
        CenterHead(8, g, CLASSES, regression_radius=-1)
