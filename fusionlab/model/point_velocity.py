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

MIN_POINTS = 3  # keyframe points a box needs for a vote; fewer keep the head's velocity
PLATEAU = 0.95  # share of the best vote that counts as the same peak
CELLS_PER_M = 2  # the grid that finds the points near a box: 0.5 m cells (1 m and 0.25 m: slower)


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
    def vote(self, points, center, size, yaw, limits, chunk: int = 64):
        """(K, 2) velocities in the keyframe frame and (K,) whether each box had a vote.

        Every box's points are selected at once per sweep, and the boxes of one speed range vote
        at once over all sweeps, ``chunk`` at a time (which bounds the vote's memory). The
        results do not depend on the chunks: each point's draw key comes from one generator per
        sample, and a box's votes from its own points.
        """
        vel, ok = torch.zeros(len(center), 2), torch.zeros(len(center), dtype=torch.bool)
        dt = points[:, 4]
        key_dt = dt.min()
        keyframe = points[dt <= key_dt + 1e-4]
        lags = _distinct(dt[dt > key_dt + 1e-4])
        earlier = [(lag - float(key_dt), points[dt == lag]) for lag in lags]
        if not earlier:  # a keyframe alone shows no motion
            return vel, ok
        # the draw keys: the keyframe's, then each earlier sweep's, from one seeded generator
        gen = torch.Generator().manual_seed(0)
        keys = [torch.rand(len(pts), generator=gen) for pts in (keyframe, *(p for _, p in earlier))]
        half = size[:, :2] / 2 + self.margin
        bottom = center[:, 2] - size[:, 2] / 2 + self.min_height
        new, new_ok = self._select(keyframe, keys[0], center, yaw, half, bottom, self.max_points)
        olds = [
            self._select(pts, key, center, yaw, half + limits * lag, bottom, 4 * self.max_points)
            for (lag, pts), key in zip(earlier, keys[1:])
        ]
        # bins each side of 0, along and across, per box
        bins = torch.tensor([[int(math.ceil(v / self.step - 1e-6)) for v in row]
                             for row in limits.tolist()])
        shortest = min(lag for lag, _ in earlier)
        # boxes of one speed range together (one grid: walkers' is small), ``chunk`` at a time
        parts = [p for g in torch.unique(bins, dim=0) for p in
                 torch.nonzero((bins == g).all(1)).squeeze(1).split(chunk)]
        for part in parts:
            a, c = bins[part, 0], bins[part, 1]
            na, nc = 2 * int(a.max()) + 1, 2 * int(c.max()) + 1
            # a box's selected points fill its row from the start: the columns past the
            # fullest row hold none
            m = max(1, int(new_ok[part].sum(1).max()))
            hits = []
            for (lag, _), (old, old_ok) in zip(earlier, olds):
                w = max(1, int(old_ok[part].sum(1).max()))
                hits.append(self._hits(new[part, :m], new_ok[part, :m], old[part, :w],
                                       old_ok[part, :w], lag, a, c))
            score = self._count_marks(hits, len(part), m, na, nc)
            score *= (torch.arange(na)[:, None] < (2 * a + 1)[:, None, None]) \
                & (torch.arange(nc) < (2 * c + 1)[:, None, None])  # the box's own grid only
            ia, ic, peak = self._peak(score, shortest)
            along = (ia - a) * self.step
            across = (ic - c) * self.step
            cy, sy = torch.cos(yaw[part]), torch.sin(yaw[part])
            vel[part] = torch.stack([along * cy - across * sy, along * sy + across * cy], 1)
            ok[part] = (new_ok[part].sum(1) >= MIN_POINTS) & (peak > 0)
        return vel, ok

    @staticmethod
    def _select(pts, keys, center, yaw, half, bottom, count):
        """Up to ``count`` points per box within ``half`` (K, 2) of its centre along/across its
        heading and above ``bottom``, in the box frame: (K, count, 3) and their validity; a box
        keeps its points of highest ``keys``, first in its row (the invalid ones after them).

        Only the points near a box are tested, as (box, point) pairs: the points grouped by
        cell once (``CELLS_PER_M``), each box reads the runs of the cells its axis-aligned extent
        reaches, one run per column, so the cost follows the points near the boxes, not boxes x
        points."""
        k = len(center)
        local = torch.zeros(k, count, 3)
        ok = torch.zeros(k, count, dtype=torch.bool)
        if len(pts) == 0 or k == 0:
            return local, ok
        cy, sy = torch.cos(yaw), torch.sin(yaw)
        # the box's extent in x and y, widened so that rounding never drops a point inside it
        ex = (half[:, 0] * cy.abs() + half[:, 1] * sy.abs()) * (1 + 1e-5) + 1e-4
        ey = (half[:, 0] * sy.abs() + half[:, 1] * cy.abs()) * (1 + 1e-5) + 1e-4
        pts, keys, cell, (i0, j0, i1, j1, ny) = _near_boxes(pts, keys, center, ex, ey)
        if len(pts) == 0:
            return local, ok
        # the points by cell (x column-major), and where each cell's run starts
        order = torch.argsort(cell)
        start = torch.zeros(int(i1.max()) * ny + 1, dtype=torch.long)
        start[1:] = torch.cumsum(torch.bincount(cell, minlength=len(start) - 1), 0)[: len(start) - 1]
        runs = i1 - i0  # columns per box
        qbox = torch.repeat_interleave(torch.arange(k), runs)
        qcol = i0[qbox] + torch.arange(len(qbox)) - (torch.cumsum(runs, 0) - runs)[qbox]
        lo = start.index_select(0, qcol * ny + j0[qbox])
        hi = start.index_select(0, qcol * ny + j1[qbox])
        n = hi - lo
        box = torch.repeat_interleave(qbox, n)
        at = torch.arange(len(box)) + torch.repeat_interleave(lo - (torch.cumsum(n, 0) - n), n)
        pid = order.index_select(0, at)
        # one gather per side (index_select: advanced indexing cost more than the rest)
        per_box = torch.cat([center, half, bottom[:, None], cy[:, None], sy[:, None]], 1)
        p, b = pts.index_select(0, pid), per_box.index_select(0, box)
        d0, d1 = p[:, 0] - b[:, 0], p[:, 1] - b[:, 1]
        cy, sy = b[:, 6], b[:, 7]
        u = d0 * cy + d1 * sy
        w = -d0 * sy + d1 * cy
        z = p[:, 2]
        keep = torch.nonzero((u.abs() < b[:, 3]) & (w.abs() < b[:, 4]) & (z > b[:, 5])).squeeze(1)
        box, pid = box.index_select(0, keep), pid.index_select(0, keep)
        uwz = torch.stack([u, w, z], 1).index_select(0, keep)
        # per box, its points in a row (padded with key -1), then the highest keys of each row
        counts = torch.bincount(box, minlength=k)
        slot = torch.arange(len(box)) - (torch.cumsum(counts, 0) - counts).index_select(0, box)
        width = max(int(counts.max()) if len(box) else 0, count)
        flat = box * width + slot
        table = torch.full((k * width,), -1.0).index_copy_(0, flat, keys.index_select(0, pid))
        at = torch.full((k * width,), -1, dtype=torch.long)
        at.index_copy_(0, flat, torch.arange(len(box)))
        top = at.view(k, width).gather(1, table.view(k, width).topk(count, dim=1).indices)
        ok = top >= 0
        if len(box):
            local = uwz.index_select(0, top.clamp(min=0).view(-1)).view(k, count, 3)
        return local, ok

    def _hits(self, new, new_ok, old, old_ok, lag, a, c):
        """Where this earlier sweep explains a keyframe point: (box, keyframe point, along bin,
        across bin) per pair of a keyframe point and an earlier point at about the same height
        whose displacement over ``lag`` falls in the box's velocity bins (``a``, ``c`` (K,) each
        side of 0), and ``r``: how many bins the tolerance makes at this lag."""
        k, m = new.shape[:2]
        dz = new[:, :, None, 2] - old[:, None, :, 2]
        pair = torch.nonzero(new_ok[:, :, None] & old_ok[:, None, :] & (dz.abs() < self.tolerance))
        box, kp, op = pair.unbind(1)
        rows = box * m + kp
        # keyframe - earlier (index_select: advanced indexing cost more than the rest of the vote)
        d = new.view(-1, 3).index_select(0, rows)[:, :2] \
            - old.view(-1, 3).index_select(0, box * old.shape[1] + op)[:, :2]
        a, c = a.index_select(0, box), c.index_select(0, box)
        ia = torch.round(d[:, 0] / lag / self.step).long() + a
        ic = torch.round(d[:, 1] / lag / self.step).long() + c
        inside = torch.nonzero((ia >= 0) & (ia <= 2 * a) & (ic >= 0) & (ic <= 2 * c)).squeeze(1)
        r = max(1, int(round(self.tolerance / lag / self.step)))
        return (box.index_select(0, inside), kp.index_select(0, inside), ia.index_select(0, inside),
                ic.index_select(0, inside), r)

    @staticmethod
    def _count_marks(hits, k, m, na, nc):
        """(K, na, nc): per box and bin, summed over the sweeps' ``hits`` (``_hits``), how many of
        its keyframe points have a hit within r bins (along and across) of it: a point within
        the tolerance of its predicted position counts, and a keyframe point counts once per bin
        and sweep however many hits mark it.

        The keyframe points are bits: per box, sweep and bin, int64 words whose bit i says
        whether point i marks it (64 points a word). Widening the marks by r is then 2r + 1
        shifted ORs along and across, and the count per bin a popcount (integers: exact)."""
        words, sweeps = -(-m // 64), len(hits)
        big = max(r for *_, r in hits)
        pa, pc = na + 2 * big, nc + 2 * big
        # each mark as (word, bit), once: the word of its sweep, box, bin and 64 keyframe points
        key = torch.cat([((((s * k + box) * words + (kp >> 6)) * pa + ia + big) * pc + ic + big) * 64
                         + (kp & 63) for s, (box, kp, ia, ic, _) in enumerate(hits)])
        key = torch.unique(key)
        marks = torch.zeros(sweeps * k * words * pa * pc, dtype=torch.long).index_add_(
            0, key >> 6, _BIT.index_select(0, key & 63))  # distinct bits: their sum is their OR
        marks = marks.view(sweeps, k * words, pa, pc)
        score = torch.zeros(k, na, nc)
        for s, (*_, r) in enumerate(hits):
            across = torch.zeros(k * words, pa, nc, dtype=torch.long)
            for o in range(big - r, big + r + 1):
                across |= marks[s, :, :, o:o + nc]
            wide = torch.zeros(k * words, na, nc, dtype=torch.long)
            for o in range(big - r, big + r + 1):
                wide |= across[:, o:o + na]
            score += _popcount(wide).view(k, words, na, nc).sum(1)
        return score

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


_BIT = torch.tensor([1 << i for i in range(63)] + [-(1 << 63)])
"""Bit i of an int64, by i (bit 63 is the sign)."""


def _popcount(x: torch.Tensor) -> torch.Tensor:
    """Set bits per int64 (SWAR; the masks clear what an arithmetic shift fills in)."""
    x = x - ((x >> 1) & 0x5555555555555555)
    x = (x & 0x3333333333333333) + ((x >> 2) & 0x3333333333333333)
    x = (x + (x >> 4)) & 0x0F0F0F0F0F0F0F0F
    x = x + (x >> 8)
    x = x + (x >> 16)
    x = x + (x >> 32)
    return x & 0x7F


def _distinct(values: torch.Tensor, most: int = 64) -> list[float]:
    """``torch.unique(values).tolist()``: a sweep's points share one dt, so a few passes for the
    smallest left find them without sorting every point; past ``most`` values, the sort."""
    out = []
    while len(values) and len(out) < most:
        low = values.min()
        out.append(float(low))
        values = values[values != low]
    return out + (torch.unique(values).tolist() if len(values) else [])


def _near_boxes(pts, keys, center, ex, ey):
    """The points (and their keys) in the cells that some box's extent (``ex``, ``ey`` each side
    of its centre) reaches, so every point within a box's extent is among them; with each kept
    point's cell (x-major over the boxes' bounding grid) and each box's cells: first column and
    row, and one past its last, and the grid's rows."""
    first = torch.floor(torch.stack([center[:, 0] - ex, center[:, 1] - ey], 1) * CELLS_PER_M).long()
    last = torch.floor(torch.stack([center[:, 0] + ex, center[:, 1] + ey], 1) * CELLS_PER_M).long()
    lo, hi = first.amin(0), last.amax(0)
    nx, ny = (hi - lo + 1).tolist()
    # each box's cells by a 2-D difference array (+1 and -1 at its corners, then two cumsums)
    edges = torch.zeros(nx + 1, ny + 1, dtype=torch.long)
    i0, j0 = (first - lo).unbind(1)
    i1, j1 = (last - lo + 1).unbind(1)
    one = torch.ones_like(i0)
    for i, j, sign in ((i0, j0, 1), (i1, j0, -1), (i0, j1, -1), (i1, j1, 1)):
        edges.index_put_((i, j), sign * one, accumulate=True)
    covered = edges.cumsum(0).cumsum(1)[:nx, :ny] > 0
    i = torch.floor(pts[:, 0] * CELLS_PER_M).long() - lo[0]
    j = torch.floor(pts[:, 1] * CELLS_PER_M).long() - lo[1]
    inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
    cell = i.clamp(0, nx - 1) * ny + j.clamp(0, ny - 1)
    inside &= covered.view(-1).index_select(0, cell)
    keep = torch.nonzero(inside).squeeze(1)
    return (pts.index_select(0, keep), keys.index_select(0, keep), cell.index_select(0, keep),
            (i0, j0, i1, j1, ny))
