"""Velocities read from the sweeps (``fusionlab.model.point_velocity``): hand-made moving boxes
are recovered, still and unlisted boxes keep what the head said, the world's moving vehicles
are read at their labelled speed, and the setting stays out of the model key (the detector's use
of it: tests/test_model.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from fusionlab.data.synthetic import SyntheticReader
from fusionlab.model.point_velocity import PointVelocity
from fusionlab.train.cache import model_key

ROOT = Path(__file__).resolve().parents[1]
SPEEDS = {"car": [16.0, 2.5], "pedestrian": [3.0, 3.0]}
CLASSES = ["car", "pedestrian", "traffic_cone"]
LAGS = (0.0, 0.225, 0.45)


def box_surface(center, size, yaw, spacing=0.1):
    """Points on the four sides of a box (horizontal rows, as LiDAR rings draw them)."""
    length, w, h = size
    rows = np.arange(center[2] - h / 2 + 0.1, center[2] + h / 2, 0.3)
    sides = []
    for u in np.arange(-length / 2, length / 2 + 1e-9, spacing):
        sides += [(u, -w / 2), (u, w / 2)]
    for v in np.arange(-w / 2, w / 2 + 1e-9, spacing):
        sides += [(-length / 2, v), (length / 2, v)]
    uv = np.array(sides)
    c, s = np.cos(yaw), np.sin(yaw)
    xy = center[:2] + uv @ np.array([[c, s], [-s, c]])
    return np.array([[x, y, z] for x, y in xy for z in rows])


def cloud(objects, ground=True):
    """(N, 5) [x, y, z, intensity, dt] of boxes moving at constant velocity, seen at LAGS."""
    parts = []
    for lag in LAGS:
        for center, size, yaw, vel in objects:
            c = np.array(center, float)
            c[:2] -= np.array(vel) * lag
            xyz = box_surface(c, size, yaw)
            parts.append(np.c_[xyz, np.zeros(len(xyz)), np.full(len(xyz), lag)])
        if ground:
            g = np.stack(np.meshgrid(np.arange(-20, 20, 0.5), np.arange(-20, 20, 0.5)), -1)
            g = g.reshape(-1, 2)
            parts.append(np.c_[g, np.full(len(g), -1.8), np.zeros(len(g)), np.full(len(g), lag)])
    return torch.tensor(np.concatenate(parts), dtype=torch.float32)


def decoded(objects, labels, head_velocity, score=0.9):
    return {
        "center": np.array([o[0] for o in objects], np.float32),
        "size": np.array([o[1] for o in objects], np.float32),
        "yaw": np.array([o[2] for o in objects], np.float32),
        "velocity": np.array(head_velocity, np.float32),
        "label": np.array(labels),
        "score": np.full(len(objects), score, np.float32),
    }


CAR = ([5.0, 3.0, -0.9], [4.5, 1.8, 1.6], 0.6)  # centre, size, yaw
WALKER = ([-4.0, 6.0, -1.0], [0.7, 0.7, 1.7], 2.0)


def test_moving_boxes_are_read_at_their_velocity_and_still_ones_at_zero():
    objects = [
        (*CAR, (7.0 * np.cos(0.6) + 0.3, 7.0 * np.sin(0.6))),  # a little off its heading
        ([-8.0, -6.0, -0.9], [4.5, 1.8, 1.6], -1.2, (0.0, 0.0)),  # parked, yet gated moving
        (*WALKER, (-0.8, 1.0)),  # walking across its heading
    ]
    pred = decoded(objects, [0, 0, 1], [[1.0, 1.0], [1.0, 1.0], [0.1, 0.1]])
    out = PointVelocity(SPEEDS).refine(cloud(objects), pred, CLASSES)
    for got, (*_, want) in zip(out["velocity"], objects):
        np.testing.assert_allclose(got, want, atol=0.2)
    assert pred["velocity"][0, 0] == 1.0  # the input is left as it was


def test_still_gated_unlisted_low_scoring_and_pointless_boxes_keep_the_heads_velocity():
    moving = (*CAR, (6.0, 4.0))
    cone = ([2.0, -5.0, -1.4], [0.4, 0.4, 0.8], 0.0, (0.0, 0.0))
    far = ([30.0, 30.0, -0.9], [4.5, 1.8, 1.6], 0.0, (5.0, 0.0))  # no points there
    points = cloud([moving, cone])
    pred = decoded([moving, cone, far], [0, 2, 0], [[0.0, 0.0], [0.5, 0.5], [2.0, 0.0]])
    out = PointVelocity(SPEEDS).refine(points, pred, CLASSES)
    np.testing.assert_array_equal(out["velocity"], pred["velocity"])  # gate, unlisted, no points
    ungated = PointVelocity(SPEEDS, gated=False).refine(points, pred, CLASSES)
    np.testing.assert_allclose(ungated["velocity"][0], (6.0, 4.0), atol=0.2)
    low = decoded([moving], [0], [[2.0, 0.0]], score=0.1)
    kept = PointVelocity(SPEEDS, min_score=0.2).refine(points, low, CLASSES)
    np.testing.assert_array_equal(kept["velocity"], low["velocity"])


def test_bad_settings_name_the_key():
    with pytest.raises(ValueError, match="backbone.point_velocity.speeds"):
        PointVelocity({"car": [16.0]})
    with pytest.raises(ValueError, match="backbone.point_velocity.tolerance"):
        PointVelocity(SPEEDS, tolerance=0)


def test_the_worlds_moving_vehicles_are_read_at_their_labelled_speed():
    """With the labelled boxes as the decoded ones, moving cars and trucks seen by 50 or more
    points get their velocity from the sweeps within a few tenths of a m/s (median)."""
    reader = SyntheticReader()
    classes = reader.classes
    node = yaml.safe_load((ROOT / "conf" / "backbone" / "small.yaml").read_text())["point_velocity"]
    pv = PointVelocity(**node)
    errors = []
    for i in range(12):
        s = reader.load(f"synthetic-val-{i:06d}")
        b = s.boxes
        pred = {
            "center": b.center, "size": b.size, "yaw": b.yaw, "label": b.label,
            "velocity": np.ones((len(b), 2), np.float32), "score": np.ones(len(b)),
        }
        out = pv.refine(torch.from_numpy(s.merged_points()), pred, classes)
        names = np.array(classes)[b.label]
        pick = np.isin(names, ["car", "truck"]) & (np.hypot(*b.velocity.T) > 1) & (b.num_pts >= 50)
        errors += list(np.linalg.norm(out["velocity"][pick] - b.velocity[pick], axis=1))
    assert len(errors) >= 20
    errors = np.array(errors)
    # a few boxes find another object's points (a queue, a neighbour): most are within 1 m/s
    assert np.median(errors) < 0.3 and np.mean(errors < 1.0) > 0.85, np.sort(errors).round(2)


def test_point_velocity_is_not_part_of_the_model_key(compose_cfg):
    """It acts on decoded boxes only: changing it reuses the trained model."""
    on = compose_cfg("fusion=lidar_only")
    off = compose_cfg("fusion=lidar_only", "backbone.point_velocity=null")
    other = compose_cfg("fusion=lidar_only", "backbone.head.channels=16")
    key = model_key(on, "lidar_only", on.augment)
    assert key == model_key(off, "lidar_only", off.augment)
    assert key != model_key(other, "lidar_only", other.augment)
