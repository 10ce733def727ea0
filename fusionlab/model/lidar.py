"""LiDAR stream (PointPillars): pillar feature net, dense scatter, SECOND backbone, SECOND-FPN neck.

Points come from ``Batch.points`` (P, 6) [batch_index, x, y, z, intensity, dt]. Pillars are
``grid.pillar`` = cell/2 metres, so the pillar canvas is 2H x 2W and SECOND's first stride 2 brings
it to the output grid H x W; the FPN brings every stage back to H x W and concatenates them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

from ..grid import BEVGrid
from .fusion import BN_EPS, BN_MOMENTUM, deconv_bn_relu, init_weights, second_stage

MOTION_SCALE = 2.0  # m/s that count as 1 in the motion cue
MOTION_CLIP = 5.0  # |cue| limit (10 m/s): a car's cells mix its parts, not its speed
MIN_TIME_SPREAD = 1e-3  # s^2 summed: below it a cell's points come from one sweep (no slope)
SWEEP_TOLERANCE = 0.01  # s: points within this of a sample's newest (oldest) dt are that sweep's


def sweep_correlation(
    new: torch.Tensor, old: torch.Tensor, radius: int, window: int = 3
) -> torch.Tensor:
    """(B, 1, H, W) occupancy of the newest and the oldest sweep -> (B, (2r+1)^2, H, W) matches.

    Channel (i, j), row-major, is the displacement d = (i - r, j - r) cells (rows = y, columns =
    x): the share of the newest sweep's occupancy in a ``window`` x ``window`` neighbourhood that
    the oldest sweep holds at the same cells minus d, i.e. what an object moved by d explains.
    A cost volume, as optical flow's: a cell inside a moving car is covered at every sweep, so a
    per-cell slope cannot read a vehicle's motion, but a match of the two sweeps' shapes can.
    """
    k = 2 * radius + 1
    b, _, h, w = new.shape
    # unfold's channel (i, j) holds old at (y + i - r, x + j - r); flipped, at (y - (i - r), ...)
    shifted = F.unfold(F.pad(old, (radius,) * 4), k).view(b, k * k, h, w).flip(1)
    matched = _window_mean(new * shifted, window)
    present = _window_mean(new, window)
    return matched / present.clamp_min(1e-6) * (present > 0)


def _window_mean(x: torch.Tensor, window: int) -> torch.Tensor:
    """``avg_pool2d(x, window, 1, window // 2, count_include_pad=True)`` as a depthwise conv with
    ones, faster on CPU than the pool's kernel: the window sums of occupancies (multiples of 1/16 here) are exact
    in any order, so the mean is the pool's bit for bit (``tests/test_model.py``). Autocast is
    off: the pool it replaces ran in the input's precision, and so does this."""
    ones = x.new_ones(x.shape[1], 1, window, window)
    with torch.autocast(x.device.type, enabled=False):
        return F.conv2d(x, ones, padding=window // 2, groups=x.shape[1]) / (window * window)


class _PillarMax(torch.autograd.Function):
    """Max of point features per pillar: (P, C) values, (P,) pillar ids -> (n, C), -inf if empty.

    torch's own ``scatter_reduce('amax')`` backward costs ~10x its forward on CPU (it counts ties);
    here the gradient goes to every point equal to its pillar's max (exact ties are rare).
    """

    @staticmethod
    def forward(ctx, h: torch.Tensor, pid: torch.Tensor, n: int) -> torch.Tensor:
        out = h.new_full((n, h.shape[1]), float("-inf"))
        out.scatter_reduce_(0, pid[:, None].expand(-1, h.shape[1]), h, "amax")
        ctx.save_for_backward(h, pid, out)
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        h, pid, out = ctx.saved_tensors
        # index_select: the same gather as grad[pid], whose advanced indexing took 31 ms per
        # (262k, 32) gather in a profiled training step (bench_train.py --profile). The gathered
        # gradient overwrites the gathered maxima and is zeroed off the max in place: one (P, C)
        # buffer instead of three, each value that of where(h == max, grad, 0) (NaN included)
        gathered = out.index_select(0, pid)
        off_max = h != gathered
        torch.index_select(grad, 0, pid, out=gathered)
        return gathered.masked_fill_(off_max, 0.0), None, None


POINT_BLOCK = 8192
"""Rows per matrix product in ``_PointLinear``: a block's inputs and outputs stay in cache."""
POINT_BLOCK_MIN = 16
"""Fewer rows than this join the block before them: a product of 1-3 rows takes another kernel,
whose sums round differently from the same rows' in a larger product."""


def _point_blocks(n: int) -> list[slice]:
    """Row blocks of ``POINT_BLOCK`` covering ``n`` rows, the last at least ``POINT_BLOCK_MIN``
    long unless ``n`` is."""
    starts = list(range(0, n, POINT_BLOCK))
    if len(starts) > 1 and n - starts[-1] < POINT_BLOCK_MIN:
        starts.pop()
    return [slice(a, b) for a, b in zip(starts, [*starts[1:], n])]


class _PointLinear(torch.autograd.Function):
    """``F.linear(x, w)`` without bias for (P, K) point features with P in the 100,000s and K ~10.

    The same products, arranged for the CPU: one (P, K) x (K, C) product took some 10x longer than
    the same rows in blocks of ``POINT_BLOCK`` (each output row is one K-long dot product either
    way, so the forward is bit for bit ``F.linear``'s), and the weight's gradient as
    ``x^T`` times the gradient some 10x less than ``grad^T x`` (``benchmarks/
    bench_train.py --profile`` lists ``aten::mm``). Under autocast the layer takes ``F.linear``.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        out = x.new_empty(x.shape[0], w.shape[0])
        wt = w.t()
        for rows in _point_blocks(x.shape[0]):
            torch.mm(x[rows], wt, out=out[rows])
        ctx.save_for_backward(x, w)
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        x, w = ctx.saved_tensors
        grad_x = grad_w = None
        if ctx.needs_input_grad[0]:
            grad_x = grad.new_empty(x.shape)
            for rows in _point_blocks(x.shape[0]):
                torch.mm(grad[rows], w, out=grad_x[rows])
        if ctx.needs_input_grad[1]:
            grad_w = (x.t() @ grad.contiguous()).t()
        return grad_x, grad_w


def point_linear(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """(P, K) x (C, K) weight -> (P, C), as ``F.linear(x, w)`` (``_PointLinear``)."""
    if torch.is_autocast_enabled(x.device.type):
        return F.linear(x, w)
    return _PointLinear.apply(x, w)


class PillarFeatureNet(nn.Module):
    """Per point: features -> Linear + BN1d + ReLU; per pillar: max over its points, dense canvas.

    Point features are (x, y, z, dt) [+ intensity if ``use_intensity``], the offsets to the mean of
    the pillar's points (3) and to the pillar's centre (3; z centre = middle of the z range), as
    the paper's HardVFE. Each is divided by a fixed scale so all are of order 1 (x, y, z by half the
    grid's extent, dt by ``dt_scale`` seconds, offsets by the pillar size): raw, dt (< 0.5 s) and
    the offsets (< 0.25 m) were some 100x smaller than x and y (metres) and barely reached the
    features through one linear layer in a few thousand steps, so velocity and sub-cell offsets
    went unlearned (docs/history.md). Everything is vectorised: pillar ids are flat canvas indices, means come
    from ``index_add_`` and the max from ``scatter_reduce('amax')``; no loop over pillars or points.

    ``time_bins`` T > 1 takes the max separately over the points of each of T equal time bins of
    [0, ``dt_scale``) and stacks them (C per bin, T * C channels): with one max over all sweeps an
    object that moves less than a pillar between sweeps (a pedestrian: 0.3-0.8 m in 0.45 s) shows
    its motion only through a correlation of dt and offset that one max barely keeps; per bin, the
    convolutions see where each sweep's points lie (tried: docs/history.md). T = 1 is the paper's HardVFE.

    ``shift_windows`` (window sizes in m, odd multiples of the pillar) adds 3 channels per window:
    the displacement of the points' mean between the oldest and the newest sweep in a window
    sliding over the pillars (``_shift``), as a velocity, and where it is valid.

    ``correlation`` (a list of {cell: m, radius: cells}) adds ``correlation_channels`` channels:
    per pillar, which pillars the newest sweep's points above the ground occupy, matched against
    the oldest sweep's at every displacement up to ``radius`` cells of ``cell`` metres
    (``sweep_correlation``), through a learned 1x1 conv per entry, summed, BN and ReLU. The motion
    cue reads a slope inside one cell, which a vehicle's cells do not show (docs/model.md).

    ``max_points_per_pillar``: None keeps every point (the default for small grids: nothing is
    thrown away and no sort is needed); an int keeps the first N points of each pillar in input
    order (the paper's 64), found with one stable sort. Unlike hard voxelisation there is no cap on
    the number of pillars, and BN statistics are taken over real points only (no zero padding).
    """

    def __init__(
        self,
        grid: BEVGrid,
        out_channels: int,
        use_intensity: bool = False,
        max_points_per_pillar: int | None = None,
        dt_scale: float = 0.5,
        time_bins: int = 1,
        motion_cells: Sequence[float] = (),
        motion_min_height: float = 0.3,
        shift_windows: Sequence[float] = (),
        correlation: Sequence[Mapping] = (),
        correlation_channels: int = 16,
    ):
        super().__init__()
        self.grid = grid
        self.shift_windows = []  # odd numbers of pillars
        for w in shift_windows or ():
            k = self._stride(w, "backbone.lidar.shift_windows")
            if k % 2 == 0:
                raise ValueError(
                    f"backbone.lidar.shift_windows: {w} m must be an odd number of "
                    f"{grid.pillar:g} m pillars (the window is centred on its pillar)"
                )
            self.shift_windows.append(k)
        self.motion_strides = [
            self._stride(c, "backbone.lidar.motion_cells") for c in motion_cells or ()
        ]
        self.correlation = []  # (stride in pillars, radius in cells of that stride)
        for i, c in enumerate(correlation or ()):
            key = f"backbone.lidar.correlation[{i}]"
            if set(c) != {"cell", "radius"}:
                raise ValueError(
                    f"{key} must have exactly the keys cell (m) and radius (cells), got {dict(c)}"
                )
            if not (int(c["radius"]) == c["radius"] and int(c["radius"]) >= 1):
                raise ValueError(
                    f"{key}.radius must be a whole number of cells >= 1, got {c['radius']}"
                )
            self.correlation.append((self._stride(c["cell"], f"{key}.cell"), int(c["radius"])))
        if self.correlation and int(correlation_channels) < 1:
            raise ValueError(
                f"backbone.lidar.correlation_channels must be >= 1, got {correlation_channels}"
            )
        self.correlation_channels = int(correlation_channels) if self.correlation else 0
        if not motion_min_height >= 0:
            raise ValueError(
                f"backbone.lidar.motion_min_height must be >= 0 (m), got {motion_min_height}"
            )
        self.motion_min_height = float(motion_min_height)
        if int(time_bins) < 1:
            raise ValueError(f"backbone.lidar.time_bins must be >= 1, got {time_bins}")
        self.time_bins = int(time_bins)
        if not dt_scale > 0:
            raise ValueError(f"backbone.lidar.dt_scale must be positive (seconds), got {dt_scale}")
        self.dt_scale = float(dt_scale)
        if max_points_per_pillar is not None and max_points_per_pillar < 1:
            raise ValueError(
                f"backbone.lidar.max_points_per_pillar must be >= 1 or null, got "
                f"{max_points_per_pillar}"
            )
        self.use_intensity = bool(use_intensity)
        self.max_points = max_points_per_pillar
        self.in_features = (5 if use_intensity else 4) + 6
        self.out_channels = (
            int(out_channels) * self.time_bins + 3 * len(self.motion_strides)
            + 3 * len(self.shift_windows) + self.correlation_channels
        )
        # each stride's matches -> correlation_channels by a 1x1 conv, summed on the pillar canvas
        self.correlation_convs = nn.ModuleList(
            nn.Conv2d((2 * r + 1) ** 2, self.correlation_channels, 1, bias=False)
            for _, r in self.correlation
        )
        self.correlation_norm = (
            nn.BatchNorm2d(self.correlation_channels, eps=BN_EPS, momentum=BN_MOMENTUM)
            if self.correlation else None
        )
        self.linear = nn.Linear(self.in_features, out_channels, bias=False)
        self.norm = nn.BatchNorm1d(out_channels, eps=BN_EPS, momentum=BN_MOMENTUM)
        self.canvas_hw = (2 * grid.H, 2 * grid.W)
        half = [(grid.x_max - grid.x_min) / 2, (grid.y_max - grid.y_min) / 2, (grid.z_max - grid.z_min) / 2]
        own = [*half, 1.0, self.dt_scale] if use_intensity else [*half, self.dt_scale]
        scale = torch.tensor(own + [grid.pillar] * 6)
        self.register_buffer("feature_scale", 1.0 / scale, persistent=False)

    def _stride(self, cell: float, key: str) -> int:
        """A cell size in metres as a whole number of pillars; else an error naming ``key``."""
        stride = float(cell) / self.grid.pillar
        if not (stride >= 1 and abs(stride - round(stride)) < 1e-6):
            raise ValueError(
                f"{key}: {cell} m is not a whole number of {self.grid.pillar:g} m pillars"
            )
        return int(round(stride))

    def _cap(self, pid: torch.Tensor) -> torch.Tensor:
        """Mask keeping the first ``max_points`` points (input order) of every pillar."""
        order = torch.argsort(pid, stable=True)
        _, counts = torch.unique_consecutive(pid[order], return_counts=True)
        starts = torch.cumsum(counts, 0) - counts
        rank_sorted = torch.arange(len(pid), device=pid.device) - torch.repeat_interleave(
            starts, counts
        )
        rank = torch.empty_like(rank_sorted)
        rank[order] = rank_sorted
        return rank < self.max_points

    def forward(self, points: torch.Tensor, batch_size: int) -> torch.Tensor:
        """(P, 6) points -> (B, C, 2H, 2W) pillar canvas (channels-last memory layout)."""
        if points.ndim != 2 or points.shape[1] != 6:
            raise ValueError(
                f"Batch.points must be (P, 6) [b, x, y, z, intensity, dt], got "
                f"{tuple(points.shape)}"
            )
        g = self.grid
        hp, wp = self.canvas_hw
        b = points[:, 0]
        xyz = points[:, 1:4]
        keep = (
            torch.isfinite(points).all(1)
            & (b >= 0)
            & (b < batch_size)
            & (xyz[:, 0] >= g.x_min)
            & (xyz[:, 0] < g.x_max)
            & (xyz[:, 1] >= g.y_min)
            & (xyz[:, 1] < g.y_max)
            & (xyz[:, 2] >= g.z_min)
            & (xyz[:, 2] < g.z_max)
        )
        points = points[keep]
        b, xyz = points[:, 0].long(), points[:, 1:4]
        px = ((xyz[:, 0] - g.x_min) / g.pillar).long().clamp_(0, wp - 1)
        py = ((xyz[:, 1] - g.y_min) / g.pillar).long().clamp_(0, hp - 1)
        pid = (b * hp + py) * wp + px
        if self.max_points is not None and len(pid):
            m = self._cap(pid)
            points, b, xyz, px, py, pid = points[m], b[m], xyz[m], px[m], py[m], pid[m]

        n = batch_size * hp * wp
        counts = torch.zeros(n, device=points.device, dtype=xyz.dtype).index_add_(
            0, pid, torch.ones_like(pid, dtype=xyz.dtype)
        )
        sums = torch.zeros(n, 3, device=points.device, dtype=xyz.dtype).index_add_(0, pid, xyz)
        mean = sums.index_select(0, pid) / counts.index_select(0, pid)[:, None]
        centre = torch.stack(
            [
                (px.to(xyz.dtype) + 0.5) * g.pillar + g.x_min,
                (py.to(xyz.dtype) + 0.5) * g.pillar + g.y_min,
                torch.full_like(xyz[:, 0], (g.z_min + g.z_max) / 2),
            ],
            1,
        )
        own = [xyz, points[:, 4:5], points[:, 5:6]] if self.use_intensity else [xyz, points[:, 5:6]]
        feats = torch.cat([*own, xyz - mean, xyz - centre], 1) * self.feature_scale.to(xyz.dtype)

        h = point_linear(feats, self.linear.weight)
        if self.training and len(h) < 2:
            # BN cannot take batch statistics of fewer than two points; use the running ones.
            h = F.batch_norm(
                h,
                self.norm.running_mean,
                self.norm.running_var,
                self.norm.weight,
                self.norm.bias,
                False,
                0.0,
                self.norm.eps,
            )
        else:
            h = self.norm(h)
        # max over points of ReLU(h) = ReLU(max over points of h): take the max first (empty
        # pillars give -inf -> 0), so the ReLU runs on the canvas, not on every point.
        binned = pid
        if self.time_bins > 1:
            t = (points[:, 5] / self.dt_scale * self.time_bins).floor().long()
            binned = pid * self.time_bins + t.clamp_(0, self.time_bins - 1)
        canvas = F.relu(_PillarMax.apply(h, binned, n * self.time_bins))
        canvas = canvas.view(batch_size, hp, wp, -1)
        # each cue's points above the ground, one scatter per cell size however many cues read it
        cell = round(self.grid.cell / self.grid.pillar)  # the sweep cues' ground cell
        sweep_cues = bool(self.shift_windows or self.correlation)
        with torch.no_grad():
            highs = {s: self._high(points, b, px, py, batch_size, s)
                     for s in {*self.motion_strides, *([cell] if sweep_cues else [])}}
            ends = self._end_sweeps(points, b, batch_size, highs[cell][1]) if sweep_cues else None
        if self.motion_strides:
            with torch.no_grad():
                motion = [self._motion(points, px, py, batch_size, s, *highs[s])
                          for s in self.motion_strides]
            canvas = torch.cat([canvas, *[m.to(canvas.dtype) for m in motion]], -1)
        canvas = canvas.permute(0, 3, 1, 2)  # channels-last in memory
        # the cues joined in the canvas's layout: a cat of mixed layouts comes out contiguous,
        # and its conversion to channels-last took 2.5 times the cat (a microbenchmark)
        cues = []
        if self.shift_windows:
            with torch.no_grad():
                cues.append(self._shift(points, pid, batch_size, ends))
        if self.correlation:
            cues.append(self._correlation(points, pid, batch_size, ends))
        if cues:
            canvas = torch.cat(
                [canvas, *(c.to(canvas.dtype).contiguous(memory_format=torch.channels_last)
                           for c in cues)], 1)
        return canvas

    def _high(self, points, b, px, py, batch_size: int, stride: int):
        """Cell ids of ``stride``-pillar cells and the mask of points ``motion_min_height`` above
        their cell's lowest point (the ground's points would match themselves, as if static)."""
        hp, wp = self.canvas_hw
        hc, wc = -(-hp // stride), -(-wp // stride)
        cx, cy = px // stride, py // stride
        cid = (b * hc + cy) * wc + cx
        z = points[:, 3].double()
        zmin = z.new_full((batch_size * hc * wc,), float("inf")).scatter_reduce_(0, cid, z, "amin")
        return cid, z > zmin[cid] + self.motion_min_height

    def _end_sweeps(self, points, b, batch_size: int, high: torch.Tensor):
        """Masks of the points above the ground (``high``: ``_high`` at the BEV cell) of each
        sample's newest and oldest sweep, and (B,) the time between them (0 where a sample has
        one)."""
        dt = points[:, 5]
        lo = dt.new_full((batch_size,), float("inf")).scatter_reduce_(0, b, dt, "amin")
        hi = dt.new_full((batch_size,), float("-inf")).scatter_reduce_(0, b, dt, "amax")
        span = torch.where(hi - lo > SWEEP_TOLERANCE, hi - lo, torch.zeros_like(hi))
        newest = high & (dt <= lo[b] + SWEEP_TOLERANCE)
        oldest = high & (dt >= hi[b] - SWEEP_TOLERANCE)
        return newest, oldest, span

    def _shift(self, points, pid, batch_size: int, ends) -> torch.Tensor:
        """(B, 3 * len(shift_windows), 2H, 2W): per pillar and window, the mean x, y of the newest
        sweep's points above the ground in the window around it minus the oldest sweep's, over
        the time between them (MOTION_SCALE m/s = 1), and 1 where both sweeps have points there.

        A window centred on a small object holds all its points in both sweeps, so this is its
        displacement, where a fixed cell (the motion cue) splits a walker at the cell's edges."""
        hp, wp = self.canvas_hw
        newest, oldest, span = ends
        xy = points[:, 1:3].double()
        sums = []
        for sweep in (newest, oldest):
            terms = torch.cat([torch.ones_like(xy[sweep, :1]), xy[sweep]], 1)
            m = xy.new_zeros(batch_size * hp * wp, 3).index_add_(0, pid[sweep], terms)
            sums.append(m.view(batch_size, hp, wp, 3).permute(0, 3, 1, 2))
        out = []
        for k in self.shift_windows:
            (n1, x1, y1), (n2, x2, y2) = (
                (F.avg_pool2d(m, k, 1, k // 2, count_include_pad=True) * k * k).unbind(1)
                for m in sums
            )
            valid = (n1 > 0.5) & (n2 > 0.5) & (span > 0).view(-1, 1, 1)
            rate = 1.0 / (span.clamp_min(SWEEP_TOLERANCE) * MOTION_SCALE)
            vx = (x1 / n1.clamp_min(1) - x2 / n2.clamp_min(1)) * rate.view(-1, 1, 1)
            vy = (y1 / n1.clamp_min(1) - y2 / n2.clamp_min(1)) * rate.view(-1, 1, 1)
            v = torch.stack([vx, vy], 1).clamp_(-MOTION_CLIP, MOTION_CLIP) * valid[:, None]
            out += [v, valid[:, None].to(v.dtype)]
        return torch.cat(out, 1).float()

    def _correlation(self, points, pid, batch_size: int, ends) -> torch.Tensor:
        """(B, correlation_channels, 2H, 2W): the newest sweep's occupancy (points above the
        ground, per pillar) matched against the oldest's (``sweep_correlation``) at each
        configured cell size and radius, through a learned 1x1 conv; zero where a sample has one
        sweep (nothing to match)."""
        hp, wp = self.canvas_hw
        newest, oldest, span = ends
        with torch.no_grad():
            spread = (span > 0).to(points.dtype).view(batch_size, 1, 1, 1)
            occupancy = []
            for sweep in (newest, oldest):
                occ = points.new_zeros(batch_size * hp * wp).index_fill_(0, pid[sweep], 1.0)
                occupancy.append(occ.view(batch_size, 1, hp, wp) * spread)
        out = 0
        for (stride, radius), conv in zip(self.correlation, self.correlation_convs):
            with torch.no_grad():
                new, old = (F.avg_pool2d(o, stride, ceil_mode=True) for o in occupancy)
                matches = sweep_correlation(new, old, radius)
            y = conv(matches.to(conv.weight.dtype))
            if stride > 1:
                y = y.repeat_interleave(stride, 2).repeat_interleave(stride, 3)[:, :, :hp, :wp]
            out = out + y
        return F.relu(self.correlation_norm(out))

    def _motion(self, points, px, py, batch_size: int, stride: int, cid, high) -> torch.Tensor:
        """(B, 2H, 2W, 3) motion cue of ``stride`` x ``stride``-pillar cells (see the class);
        ``cid``, ``high``: ``_high`` at that stride."""
        hp, wp = self.canvas_hw
        hc, wc = -(-hp // stride), -(-wp // stride)
        cx, cy = px // stride, py // stride
        nc = batch_size * hc * wc
        # moments about the cell's centre keep the sums well conditioned
        size = stride * self.grid.pillar
        kept = points[high].double()
        x = kept[:, 1] - ((cx[high] + 0.5) * size + self.grid.x_min)
        y = kept[:, 2] - ((cy[high] + 0.5) * size + self.grid.y_min)
        cid, t = cid[high], kept[:, 5]
        terms = torch.stack([torch.ones_like(t), t, t * t, x, y, x * t, y * t], 1)
        m = torch.zeros(nc, 7, dtype=terms.dtype, device=terms.device).index_add_(0, cid, terms)
        n, st, stt, sx, sy, sxt, syt = m.unbind(1)
        nn_ = n.clamp_min(1)
        var_t = stt - st * st / nn_
        valid = var_t > MIN_TIME_SPREAD
        denom = torch.where(valid, var_t, torch.ones_like(var_t))
        vx = -(sxt - sx * st / nn_) / denom
        vy = -(syt - sy * st / nn_) / denom
        cell = torch.stack([vx, vy], 1).div_(MOTION_SCALE).clamp_(-MOTION_CLIP, MOTION_CLIP)
        cell = torch.cat([cell * valid[:, None], valid[:, None].to(cell.dtype)], 1)
        cell = cell.view(batch_size, hc, wc, 3)
        cell = cell.repeat_interleave(stride, 1).repeat_interleave(stride, 2)
        return cell[:, :hp, :wp].float()


class SECOND(nn.Module):
    """SECOND 2D backbone: stages of one strided 3x3 CBR + ``layers[i]`` 3x3 CBRs, in a chain."""

    def __init__(
        self,
        in_channels: int,
        channels: Sequence[int],
        layers: Sequence[int],
        strides: Sequence[int],
    ):
        super().__init__()
        if not (len(channels) == len(layers) == len(strides)):
            raise ValueError(
                f"backbone.lidar.second_channels/second_layers/second_strides must have equal "
                f"lengths, got {list(channels)}, {list(layers)}, {list(strides)}"
            )
        cins = [in_channels, *channels[:-1]]
        self.stages = nn.ModuleList(
            second_stage(ci, co, s, n) for ci, co, s, n in zip(cins, channels, strides, layers)
        )

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        outs = []
        for stage in self.stages:
            x = stage(x)
            outs.append(x)
        return outs


class SECONDFPN(nn.Module):
    """SECOND-FPN neck: ConvTranspose(k = s, stride s) + BN + ReLU per stage, then concatenation."""

    def __init__(
        self, in_channels: Sequence[int], channels: Sequence[int], upsample: Sequence[int]
    ):
        super().__init__()
        if not (len(in_channels) == len(channels) == len(upsample)):
            raise ValueError(
                f"backbone.lidar.fpn_channels/fpn_upsample must match the SECOND stages, got "
                f"{list(channels)}, {list(upsample)} for {len(in_channels)} stages"
            )
        self.blocks = nn.ModuleList(
            deconv_bn_relu(ci, co, s) for ci, co, s in zip(in_channels, channels, upsample)
        )
        self.out_channels = int(sum(channels))

    def forward(self, feats: list[torch.Tensor]) -> torch.Tensor:
        ups = [blk(f) for blk, f in zip(self.blocks, feats)]
        h, w = ups[0].shape[-2:]
        return torch.cat([u[..., :h, :w] for u in ups], 1)


class LidarStream(nn.Module):
    """Points -> LiDAR BEV (B, Cl, H, W) on the shared grid; Cl = sum of the FPN widths."""

    reads = frozenset({"lidar"})
    """The sensors (``fusionlab.corrupt.family.SENSORS``) whose data it reads: the points."""

    def __init__(
        self,
        grid: BEVGrid,
        pfn_channels: int = 64,
        second_channels: Sequence[int] = (64, 128, 256),
        second_layers: Sequence[int] = (3, 5, 5),
        second_strides: Sequence[int] = (2, 2, 2),
        fpn_channels: Sequence[int] = (128, 128, 128),
        fpn_upsample: Sequence[int] = (1, 2, 4),
        use_intensity: bool = False,
        max_points_per_pillar: int | None = None,
        dt_scale: float = 0.5,
        time_bins: int = 1,
        motion_cells: Sequence[float] = (),
        motion_min_height: float = 0.3,
        shift_windows: Sequence[float] = (),
        correlation: Sequence[Mapping] = (),
        correlation_channels: int = 16,
        channels_last: bool = False,
    ):
        super().__init__()
        total = 1
        for i, (s, u) in enumerate(zip(second_strides, fpn_upsample)):
            total *= s
            if total != 2 * u:
                raise ValueError(
                    f"backbone.lidar: stage {i} is at stride {total} of the pillar canvas (2x the "
                    f"BEV grid) so fpn_upsample[{i}] must be {total / 2:g}, got {u}"
                )
        if grid.H % (total // 2) or grid.W % (total // 2):
            raise ValueError(
                f"BEV grid {grid.H}x{grid.W} must be divisible by {total // 2} for the SECOND "
                f"strides "
                f"{list(second_strides)} (choose data.bev_range / backbone.bev_cell accordingly)"
            )
        self.grid = grid
        self.channels_last = channels_last
        self.pfn = PillarFeatureNet(
            grid, pfn_channels, use_intensity, max_points_per_pillar, dt_scale, time_bins,
            motion_cells, motion_min_height, shift_windows, correlation, correlation_channels,
        )
        self.backbone = SECOND(
            self.pfn.out_channels, list(second_channels), list(second_layers), list(second_strides)
        )
        self.neck = SECONDFPN(list(second_channels), list(fpn_channels), list(fpn_upsample))
        self.out_channels = self.neck.out_channels
        init_weights(self)

    def forward(self, points: torch.Tensor, batch_size: int) -> torch.Tensor:
        canvas = self.pfn(points, batch_size)
        canvas = canvas.contiguous(
            memory_format=torch.channels_last if self.channels_last else torch.contiguous_format
        )
        return self.neck(self.backbone(canvas))
