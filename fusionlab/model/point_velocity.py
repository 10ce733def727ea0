"""Box velocities read from the sweeps: each detected box's keyframe points matched against the
earlier sweeps' points by a vote over displacements, in place of the head's regressed velocity.

Why: the head reads motion from BEV features on a 1 m grid, and for moving objects it stays off
by 1.7 m/s (cars) to 2.2 m/s (trucks) whatever was tried (docs/history.md, "Orientation and
velocity"), while the points themselves show it: an object's surface seen at time -dt sits
``velocity * dt`` behind where the keyframe sees it. For every keyframe point q inside a box
and every earlier point p near the box, ``(q - p) / dt`` is a candidate velocity; the velocity
that the most keyframe points agree on (each counted once, within ``tolerance`` metres) wins.
The vote runs in the box's frame, along and across its heading, over the class's speed range.
Not the paper's (BEVFusion regresses velocity in the head); ``backbone.point_velocity: null``
keeps the head's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F

MIN_POINTS = 3  # keyframe points a box needs for a vote; fewer keep the head's velocity
PLATEAU = 0.95  # share of the best vote that counts as the same peak


class PointVelocity:
    """``refine(points, boxes)``: the velocity of each box of a listed class from the sweeps.

    ``speeds`` maps a class name to its (along, across) speed range in m/s: the vote covers
    [-along, along] along the box's heading and [-across, across] across it (a heading a little
    off still finds the motion). ``step`` is the vote's bin (m/s), ``tolerance`` how far (m) an
    earlier point may lie from a keyframe point's predicted position, ``margin`` how far (m)
    around the box keyframe points are read, ``min_height`` how far (m) above the box's bottom
    (the ground's points match at any velocity along the road). ``max_points`` keyframe points
    per box vote (and 4x as many earlier points per sweep), drawn with a fixed seed so results
    repeat. Boxes scoring under ``min_score`` keep the head's velocity (on 100 synthetic val
    samples mAVE is the same within 0.002 at 0, 0.2 and 0.3, at half the cost at 0.2), and so do,
    with ``gated``, the boxes the head's moving gate decodes as still (0 m/s).
    """

    def __init__(
        self,
        speeds: Mapping[str, Sequence[float]],
        step: float = 0.2,
        tolerance: float = 0.15,
        margin: float = 0.3,
        min_height: float = 0.25,
        max_points: int = 64,
        gated: bool = True,
        min_score: float = 0.0,
    ):
        bad = {k: v for k, v in speeds.items() if len(v) != 2 or min(v) <= 0}
        if bad:
            raise ValueError(
                f"backbone.point_velocity.speeds needs [along, across] > 0 m/s per class, got {bad}"
            )
        for name, value in (("step", step), ("tolerance", tolerance), ("max_points", max_points)):
            if value <= 0:
                raise ValueError(f"backbone.point_velocity.{name} must be > 0, got {value}")
        self.speeds = {str(k): (float(v[0]), float(v[1])) for k, v in speeds.items()}
        self.step = float(step)
        self.tolerance = float(tolerance)
        self.margin = float(margin)
        self.min_height = float(min_height)
        self.max_points = int(max_points)
        self.gated = bool(gated)
        self.min_score = float(min_score)

    def refine(self, points: torch.Tensor, pred: dict, classes: Sequence[str]) -> dict:
        """``pred`` (one sample's decoded boxes, numpy) with the velocity of every box of a listed
        class replaced by the sweeps' vote, where it had one (``MIN_POINTS`` keyframe points and a
        match).

        points: (N, 5) [x, y, z, intensity, dt] of this sample, in the keyframe LiDAR frame.
        """
        names = [classes[int(i)] for i in pred["label"]]
        limits = torch.tensor([self.speeds.get(n, (0.0, 0.0)) for n in names], dtype=torch.float32)
        todo = (limits[:, 0] > 0) & (torch.as_tensor(pred["score"]) >= self.min_score)
        velocity = torch.as_tensor(pred["velocity"], dtype=torch.float32)
        if self.gated:
            todo &= velocity.abs().sum(1) > 0
        if not bool(todo.any()) or len(points) == 0:
            return pred
        idx = torch.nonzero(todo).squeeze(1)
        center = torch.as_tensor(pred["center"], dtype=torch.float32)[idx]
        size = torch.as_tensor(pred["size"], dtype=torch.float32)[idx]
        yaw = torch.as_tensor(pred["yaw"], dtype=torch.float32)[idx]
        found, ok = self.vote(points.float(), center, size, yaw, limits[idx])
        out = dict(pred)
        new = velocity.clone()
        new[idx[ok]] = found[ok]
        out["velocity"] = new.numpy().astype(pred["velocity"].dtype, copy=False)
        return out

    # ---------------------------------------------------------------- the vote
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

    def _peak(self, score, shortest_lag):
        """(K,) bins along and across of each box's best velocity, and its vote: the centre of the
        bins near the best one within ``PLATEAU`` of its vote (a hit widened by the tolerance
        makes a plateau whose centre is the velocity, where the plain argmax takes any bin of
        it)."""
        flat = score.flatten(1).argmax(1)
        nc = score.shape[2]
        ia, ic = flat // nc, flat % nc
        peak = score.flatten(1).gather(1, flat[:, None]).squeeze(1)
        r = 2 * max(1, int(round(self.tolerance / shortest_lag / self.step)))
        ga = torch.arange(score.shape[1])[None, :, None]
        gc = torch.arange(nc)[None, None, :]
        near = ((ga - ia[:, None, None]).abs() <= r) & ((gc - ic[:, None, None]).abs() <= r)
        tied = (near & (score >= PLATEAU * peak[:, None, None])).float()
        n = tied.sum((1, 2)).clamp(min=1)
        return (tied * ga).sum((1, 2)) / n, (tied * gc).sum((1, 2)) / n, peak
