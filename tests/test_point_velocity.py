"""Velocities read from the sweeps (``fusionlab.model.point_velocity``): hand-made moving boxes
are recovered, still and unlisted boxes keep what the head said, the world's moving vehicles
are read at their labelled speed, the vectorised vote gives the velocities of the per-chunk one
it replaced bit for bit, and the setting stays out of the model key (the detector's use of it:
tests/test_model.py)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F  # noqa: N812
import yaml

from fusionlab.data.synthetic import SyntheticReader
from fusionlab.model.point_velocity import MIN_POINTS, PointVelocity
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

class ChunkedVote(PointVelocity):
    """The vote as it was before it was vectorised (boxes of one speed range in chunks of 16,
    one sweep at a time, a dense grid of marks per keyframe point): the reference the faster
    vote must reproduce bit for bit. Slow; kept here only."""

    def vote(self, points, center, size, yaw, limits, chunk: int = 16):
        """(K, 2) velocities in the keyframe frame and (K,) whether each box had a vote (boxes in
        chunks, which bounds the vote's memory). The points are split by sweep once here."""
        vel, ok = torch.zeros(len(center), 2), torch.zeros(len(center), dtype=torch.bool)
        dt = points[:, 4]
        key_dt = dt.min()
        keyframe = points[dt <= key_dt + 1e-4]
        earlier = [
            (lag - float(key_dt), points[dt == lag])
            for lag in torch.unique(dt[dt > key_dt + 1e-4]).tolist()
        ]
        if not earlier:  # a keyframe alone shows no motion
            return vel, ok
        for lim in torch.unique(limits, dim=0):  # one grid per speed range: walkers' is small
            group = torch.nonzero((limits == lim).all(1)).squeeze(1)
            # neighbours in x share a chunk, so its points fall in a narrow strip (``_select``)
            group = group[torch.argsort(center[group, 0], stable=True)]
            for part in group.split(chunk):
                vel[part], ok[part] = self._vote(
                    keyframe, earlier, center[part], size[part], yaw[part], lim
                )
        return vel, ok

    def _vote(self, keyframe, earlier, center, size, yaw, limit):
        """``vote`` for boxes sharing one speed range ``limit`` (along, across); ``earlier`` holds
        (lag in s, points) per earlier sweep."""
        gen = torch.Generator().manual_seed(0)
        half = size[:, :2] / 2 + self.margin
        bottom = center[:, 2] - size[:, 2] / 2 + self.min_height
        new, new_ok = self._select(keyframe, center, yaw, half, bottom, self.max_points, gen)
        a, c = (int(math.ceil(float(v) / self.step - 1e-6)) for v in limit)  # bins each side of 0
        score = torch.zeros(len(center), 2 * a + 1, 2 * c + 1)
        for lag, pts in earlier:
            reach = half + limit * lag
            old, old_ok = self._select(pts, center, yaw, reach, bottom, 4 * self.max_points, gen)
            score += self._sweep_votes(new, new_ok, old, old_ok, lag, a, c)
        ia, ic, peak = self._peak(score, min(lag for lag, _ in earlier))
        along = (ia - a) * self.step
        across = (ic - c) * self.step
        cy, sy = torch.cos(yaw), torch.sin(yaw)
        vel = torch.stack([along * cy - across * sy, along * sy + across * cy], 1)
        ok = (new_ok.sum(1) >= MIN_POINTS) & (peak > 0)
        return vel, ok

    @staticmethod
    def _select(pts, center, yaw, half, bottom, count, gen):
        """Up to ``count`` points per box within ``half`` (K, 2) of its centre along/across its
        heading and above ``bottom``, in the box frame: (K, count, 3) and their validity. Each
        point's draw key comes from ``gen`` over all of ``pts``, so which points a box keeps does
        not depend on the other boxes of its chunk."""
        k = len(center)
        keys = torch.rand(len(pts), generator=gen)
        # only the points in the chunk's bounding square can lie in one of its boxes
        radius = half.norm(dim=1)
        lo = (center[:, :2] - radius[:, None]).amin(0)
        hi = (center[:, :2] + radius[:, None]).amax(0)
        near = ((pts[:, :2] >= lo) & (pts[:, :2] <= hi)).all(1)
        pts, keys = pts[near], keys[near]
        if len(pts) == 0:
            return torch.zeros(k, count, 3), torch.zeros(k, count, dtype=torch.bool)
        d = pts[None, :, :2] - center[:, None, :2]
        cy, sy = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
        u = d[..., 0] * cy + d[..., 1] * sy
        w = -d[..., 0] * sy + d[..., 1] * cy
        mask = (u.abs() < half[:, :1]) & (w.abs() < half[:, 1:]) & (pts[None, :, 2] > bottom[:, None])
        take = min(count, len(pts))
        order = torch.where(mask, keys[None], torch.full_like(u, -1.0)).topk(take, dim=1).indices
        z = pts[:, 2][order]
        local = torch.stack([u.gather(1, order), w.gather(1, order), z], -1)
        ok = mask.gather(1, order)
        if take < count:
            local = F.pad(local, (0, 0, 0, count - take))
            ok = F.pad(ok, (0, count - take))
        return local, ok

    def _sweep_votes(self, new, new_ok, old, old_ok, lag, a, c):
        """(K, 2a + 1, 2c + 1): per box, how many keyframe points some point of this earlier
        sweep explains at each velocity bin (each keyframe point counted once per bin)."""
        na, nc = 2 * a + 1, 2 * c + 1
        k, m = new.shape[:2]
        # pairs (box, keyframe point, earlier point) at about the same height, then their bins
        dz = new[:, :, None, 2] - old[:, None, :, 2]
        pair = torch.nonzero(new_ok[:, :, None] & old_ok[:, None, :] & (dz.abs() < self.tolerance))
        box, kp, op = pair.unbind(1)
        d = new[box, kp, :2] - old[box, op, :2]  # keyframe - earlier
        ia = torch.round(d[:, 0] / lag / self.step).long() + a
        ic = torch.round(d[:, 1] / lag / self.step).long() + c
        inside = (ia >= 0) & (ia < na) & (ic >= 0) & (ic < nc)
        rows, ia, ic = (box * m + kp)[inside], ia[inside], ic[inside]
        used, row = torch.unique(rows, return_inverse=True)  # only keyframe points with a hit
        # a point within the tolerance of the predicted position counts: each hit marks every
        # bin within r of it (marking twice is marking once, so a keyframe point counts once),
        # on a grid padded by r so that no mark needs a bounds check
        r = max(1, int(round(self.tolerance / lag / self.step)))
        pa, pc = na + 2 * r, nc + 2 * r
        off = torch.arange(2 * r + 1)
        cell = (row * pa + ia)[:, None, None] + off[:, None]  # (hits, 2r + 1, 1): padded rows
        cell = cell * pc + (ic[:, None, None] + off)  # (hits, 2r + 1, 2r + 1): padded bins
        hit = torch.zeros(len(used), pa, pc)
        hit.view(-1)[cell.view(-1)] = 1.0
        votes = torch.zeros(k, pa, pc).index_add_(0, used // m, hit)
        return votes[:, r:r + na, r:r + nc]


def _labelled(sample):
    b = sample.boxes
    return {"center": b.center, "size": b.size, "yaw": b.yaw, "label": b.label,
            "velocity": np.ones((len(b), 2), np.float32), "score": np.ones(len(b), np.float32)}


@pytest.mark.parametrize("settings", [{}, {"max_points": 80, "tolerance": 0.3}, {"step": 0.25}])
def test_the_vectorised_vote_gives_the_chunked_votes_velocities_bit_for_bit(settings):
    """On the world's samples (every labelled box voting, as bench_point_velocity.py), with the
    ``backbone=small`` settings and with wider point sets (two words of keyframe points), a
    wider tolerance and other bins, and in chunks of 5 boxes: the same velocities, bit for bit,
    and the same boxes keep the head's."""
    node = yaml.safe_load((ROOT / "conf" / "backbone" / "small.yaml").read_text())["point_velocity"]
    node = {**node, "gated": False, "min_score": 0.0, **settings}
    new, old = PointVelocity(**node), ChunkedVote(**node)
    reader = SyntheticReader()
    voted = 0
    for i in range(4):
        s = reader.load(f"synthetic-val-{i:06d}")
        points, pred = torch.from_numpy(s.merged_points()), _labelled(s)
        want = old.refine(points, pred, reader.classes)["velocity"]
        np.testing.assert_array_equal(new.refine(points, pred, reader.classes)["velocity"], want)
        limits = torch.tensor([new.speeds[reader.classes[i]] for i in s.boxes.label
                               if reader.classes[i] in new.speeds])
        pick = np.isin(np.array(reader.classes)[s.boxes.label], list(new.speeds))
        args = [torch.as_tensor(pred[k], dtype=torch.float32)[pick] for k in ("center", "size", "yaw")]
        vel, ok = new.vote(points, *args, limits, chunk=5)
        ref_vel, ref_ok = old.vote(points, *args, limits)
        assert torch.equal(ok, ref_ok) and torch.equal(vel[ok], ref_vel[ok])
        voted += int(ok.sum())
    assert voted >= 40  # most boxes did vote, so the comparison reads the vote itself
