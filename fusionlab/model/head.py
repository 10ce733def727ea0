"""Centre-heatmap detection head (CenterPoint-style): targets, losses and decoding on the BEV grid.

The paper's code uses an anchor head; fusionlab uses a centre head because it needs no anchor
tuning per dataset and decodes without NMS. Per class a Gaussian heatmap marks object centres
(penalty-reduced focal loss, CenterNet); at each object's centre cell the head regresses the
sub-cell offset, z, log size, yaw as (sin, cos) (L1) and velocity (smooth L1), and with
``moving_gate`` whether the object moves. Decoding keeps 3x3 max-pool peaks, takes the top k over
classes and cells and drops scores below a threshold.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

from ..grid import BEVGrid
from .fusion import cbr, init_weights

# Regression channels, in order.
REG_SLICES = {
    "offset": slice(0, 2),
    "z": slice(2, 3),
    "size": slice(3, 6),
    "yaw": slice(6, 8),
    "velocity": slice(8, 10),
}
REG_CHANNELS = 10
# With ``moving_gate`` the regression has one more channel, the logit that the object moves.
MOVING_CHANNEL = REG_CHANNELS
LOSS_TERMS = ("heatmap", "offset", "z", "size", "yaw", "velocity", "moving")
# CenterPoint's weighting: heatmap 1, box regression 0.25 per term. CenterPoint also scales
# velocity by 0.2 (0.05 in all); at this training length (a few thousand steps) that left the
# velocity term unlearned even on 2 overfitted scenes (tests/test_overfit.py), so it weighs like the others.
# Velocity is a smooth L1 (Huber) loss, the other terms L1: most objects stand still, and L1's
# constant pull of every static object towards exactly 0 (the median) held the prediction at 0
# for every object, moving or not, even while memorising 40 training scenes (docs/history.md, "Orientation and velocity").
VELOCITY_BETA = 2.0  # m/s: the Huber loss is quadratic below this error
DEFAULT_WEIGHTS = {
    "heatmap": 1.0,
    "offset": 0.25,
    "z": 0.25,
    "size": 0.25,
    "yaw": 0.25,
    "velocity": 0.25,
    "moving": 0.25,  # binary cross-entropy, only with moving_gate
}

# Attributes from predicted speed, as nuScenes methods (mmdet3d's CenterPoint/PointPillars export)
# do: an object faster than MOVING_SPEED m/s is moving. Vehicles: vehicle.moving / vehicle.parked
# (bus: vehicle.moving / vehicle.stopped); cycles: cycle.with_rider / cycle.without_rider;
# pedestrians: pedestrian.moving / pedestrian.standing; cones, barriers, classes not listed: ''.
MOVING_SPEED = 0.2
ATTRIBUTES = {  # class: (moving, still)
    "car": ("vehicle.moving", "vehicle.parked"),
    "truck": ("vehicle.moving", "vehicle.parked"),
    "trailer": ("vehicle.moving", "vehicle.parked"),
    "construction_vehicle": ("vehicle.moving", "vehicle.parked"),
    "bus": ("vehicle.moving", "vehicle.stopped"),
    "bicycle": ("cycle.with_rider", "cycle.without_rider"),
    "motorcycle": ("cycle.with_rider", "cycle.without_rider"),
    "pedestrian": ("pedestrian.moving", "pedestrian.standing"),
}


def attributes_for(labels: np.ndarray, velocity: np.ndarray, classes: Sequence[str]) -> np.ndarray:
    """(K,) attribute strings from class labels and (K, 2) predicted velocities (MOVING_SPEED)."""
    speed = np.hypot(velocity[:, 0], velocity[:, 1]) if len(velocity) else np.zeros(0)
    out = np.full(len(labels), "", dtype="<U32")
    for i, (lab, s) in enumerate(zip(labels, speed)):
        pair = ATTRIBUTES.get(classes[int(lab)])
        if pair is not None:
            out[i] = pair[0] if s > MOVING_SPEED else pair[1]
    return out


def gaussian_radius(length: torch.Tensor, width: torch.Tensor, min_overlap: float) -> torch.Tensor:
    """CenterNet's radius rule (the form CenterNet and CenterPoint ship), sizes in cells.

    The smallest of the three radii for which a box whose corners are shifted by the radius still
    overlaps the true box by ``min_overlap`` IoU (cases: both corners out, both in, one each).
    """
    h, w, m = length, width, min_overlap
    b1 = h + w
    c1 = w * h * (1 - m) / (1 + m)
    r1 = (b1 + torch.sqrt(b1**2 - 4 * c1)) / 2
    b2 = 2 * (h + w)
    c2 = (1 - m) * w * h
    r2 = (b2 + torch.sqrt(b2**2 - 16 * c2)) / 2
    b3 = -2 * m * (h + w)
    c3 = (m - 1) * w * h
    r3 = (b3 + torch.sqrt(b3**2 - 16 * m * c3)) / 2
    return torch.minimum(torch.minimum(r1, r2), r3)


class CenterHead(nn.Module):
    """Fused BEV (B, in_channels, H, W) -> heatmap logits (B, K, H, W) and regression
    (B, reg_channels, H, W): REG_SLICES' 10, and the moving logit with ``moving_gate``.

    Layers: a shared 3x3 CBR, then one 3x3 CBR + 1x1 conv per output (heatmap, regression);
    with ``separate_regression`` one such branch per regression term (CenterPoint's SeparateHead).
    """

    def __init__(
        self,
        in_channels: int,
        grid: BEVGrid,
        classes: Sequence[str],
        channels: int = 64,
        min_radius: int = 2,
        min_overlap: float = 0.1,
        max_detections: int = 500,
        score_threshold: float = 0.05,
        weights: Mapping[str, float] | None = None,
        half_turn_classes: Sequence[str] = ("barrier",),
        regression_radius: int = 0,
        velocity_unit: float = 1.0,
        separate_regression: bool = False,
        moving_gate: bool = False,
    ):
        super().__init__()
        if not classes:
            raise ValueError("head: the dataset's class list is empty")
        unknown = set(weights or {}) - set(LOSS_TERMS)
        if unknown:
            raise ValueError(
                f"backbone.head.weights: unknown terms {sorted(unknown)}; known {LOSS_TERMS}"
            )
        self.in_channels = int(in_channels)
        self.grid = grid
        self.classes = list(classes)
        self.min_radius = int(min_radius)
        self.min_overlap = float(min_overlap)
        self.max_detections = int(max_detections)
        self.score_threshold = float(score_threshold)
        if int(regression_radius) < 0:
            raise ValueError(
                f"backbone.head.regression_radius must be >= 0 cells, got {regression_radius}"
            )
        self.regression_radius = int(regression_radius)
        if not float(velocity_unit) > 0:
            raise ValueError(f"backbone.head.velocity_unit must be > 0 (m/s), got {velocity_unit}")
        # The velocity channels predict in units of velocity_unit m/s: targets reach 14 m/s where
        # every other target is about 1, and Adam moves an output weight by about lr per step,
        # so a unit of u m/s reaches a speed with 1/u of the weight. Alone (u = 4) it
        # lowered mAVE early in training, hardly at the end; backbone=small uses it beside the
        # sweep correlation (docs/history.md, "Orientation and velocity"); the default stays 1.
        self.velocity_unit = float(velocity_unit)
        self.separate_regression = bool(separate_regression)
        # The moving gate (not CenterPoint's): a logit per object that it moves faster than
        # MOVING_SPEED, trained with binary cross-entropy; the velocity is regressed for moving
        # objects only and decoded as 0 where the gate says still. Without it one regression
        # serves a mixture of still objects (most parked cars and bicycles, standing people) and
        # moving ones, and it predicted 0.15-0.5 m/s for still objects of every class, cones and
        # barriers included (docs/history.md, "Orientation and velocity").
        self.moving_gate = bool(moving_gate)
        self.reg_channels = REG_CHANNELS + int(self.moving_gate)
        self.weights = {**DEFAULT_WEIGHTS, **dict(weights or {})}
        # Classes that look the same turned by pi (the devkit scores barrier yaw modulo pi): their
        # yaw target is folded into [-pi/2, pi/2), else a flipped copy of the same barrier asks
        # for the opposite (sin, cos) and the regression learns their average (docs/model.md).
        self.register_buffer(
            "half_turn", torch.tensor([c in set(half_turn_classes) for c in self.classes]),
            persistent=False,
        )
        k = len(self.classes)
        self.shared = cbr(in_channels, channels, 3)
        self.heatmap = nn.Sequential(cbr(channels, channels, 3), nn.Conv2d(channels, k, 1))
        if self.separate_regression:
            # CenterPoint's SeparateHead: a branch per regression term, so the terms do not
            # compete for one branch's channels
            self.regression = nn.ModuleDict({
                name: nn.Sequential(cbr(channels, channels, 3),
                                    nn.Conv2d(channels, sl.stop - sl.start, 1))
                for name, sl in REG_SLICES.items()
            })
            if self.moving_gate:
                self.regression["moving"] = nn.Sequential(cbr(channels, channels, 3),
                                                          nn.Conv2d(channels, 1, 1))
            outputs = [branch[-1] for branch in self.regression.values()]
        else:
            self.regression = nn.Sequential(
                cbr(channels, channels, 3), nn.Conv2d(channels, self.reg_channels, 1)
            )
            outputs = [self.regression[-1]]
        init_weights(self)
        # Near-zero output layers: every cell starts at p = 0.1 (CenterNet's prior) and every box
        # at offset 0, size e^0 = 1 m, so the first steps' losses are moderate whatever the input.
        for conv in (self.heatmap[-1], *outputs):
            nn.init.normal_(conv.weight, std=0.01)
            nn.init.zeros_(conv.bias)
        nn.init.constant_(self.heatmap[-1].bias, -math.log((1 - 0.1) / 0.1))

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if features.shape[1] != self.in_channels:
            raise ValueError(
                f"head expects {self.in_channels} channels (the fusion step's out_channels), got "
                f"{features.shape[1]}"
            )
        x = self.shared(features)
        if self.separate_regression:
            reg = torch.cat([branch(x) for branch in self.regression.values()], 1)
        else:
            reg = self.regression(x)
        if self.velocity_unit != 1.0:
            v = REG_SLICES["velocity"]
            reg = torch.cat([reg[:, :v.start], reg[:, v] * self.velocity_unit, reg[:, v.stop:]], 1)
        return self.heatmap(x), reg

    # ---------------------------------------------------------------- targets
    def targets(self, gt_boxes: Sequence[torch.Tensor], gt_labels: Sequence[torch.Tensor]) -> dict:
        """Training targets for a batch, vectorised over all boxes of all samples.

        Returns heatmap (B, K, H, W); and per kept object (centre inside the grid, known label):
        ``batch`` (N,), ``cell`` (N,) flat y * W + x index, ``label`` (N,), ``reg`` (N, 10) targets
        [dx, dy, z, log l, log w, log h, sin yaw, cos yaw, vx, vy], ``vel_ok`` (N,) (finite
        velocity; nuScenes has NaN velocities) and ``moving`` (N,) (faster than MOVING_SPEED).
        """
        g = self.grid
        k = len(self.classes)
        bsz = len(gt_boxes)
        dev = gt_boxes[0].device if bsz else torch.device("cpu")
        for i, (bx, lb) in enumerate(zip(gt_boxes, gt_labels)):
            if bx.ndim != 2 or bx.shape[1] != 9 or len(lb) != len(bx):
                raise ValueError(
                    f"gt_boxes[{i}] must be (M, 9) with M labels, got {tuple(bx.shape)} and "
                    f"{tuple(lb.shape)}"
                )
        boxes = (
            torch.cat([b.to(dev, torch.float32) for b in gt_boxes]) if bsz else torch.zeros(0, 9)
        )
        labels = (
            torch.cat([lb.to(dev).long() for lb in gt_labels])
            if bsz
            else torch.zeros(0, dtype=torch.long)
        )
        batch = (
            torch.cat(
                [
                    torch.full((len(b),), i, dtype=torch.long, device=dev)
                    for i, b in enumerate(gt_boxes)
                ]
            )
            if bsz
            else labels
        )

        fx = (boxes[:, 0] - g.x_min) / g.cell
        fy = (boxes[:, 1] - g.y_min) / g.cell
        ix, iy = torch.floor(fx).long(), torch.floor(fy).long()
        keep = (
            (ix >= 0)
            & (ix < g.W)
            & (iy >= 0)
            & (iy < g.H)
            & (labels >= 0)
            & (labels < k)
            & torch.isfinite(boxes[:, :7]).all(1)
            & (boxes[:, 3:6] > 0).all(1)
        )
        boxes, labels, batch, fx, fy, ix, iy = (
            t[keep] for t in (boxes, labels, batch, fx, fy, ix, iy)
        )

        heat = self._heatmap(boxes, labels, batch, ix, iy, bsz, dev)

        yaw = boxes[:, 6]
        half = self.half_turn[labels]
        yaw = torch.where(half, torch.remainder(yaw + math.pi / 2, math.pi) - math.pi / 2, yaw)
        reg = (
            torch.stack(
                [
                    fx - ix,
                    fy - iy,
                    boxes[:, 2],
                    torch.log(boxes[:, 3]),
                    torch.log(boxes[:, 4]),
                    torch.log(boxes[:, 5]),
                    torch.sin(yaw),
                    torch.cos(yaw),
                    torch.nan_to_num(boxes[:, 7]),
                    torch.nan_to_num(boxes[:, 8]),
                ],
                1,
            )
            if len(boxes)
            else torch.zeros(0, REG_CHANNELS, device=dev)
        )
        vel_ok = torch.isfinite(boxes[:, 7:9]).all(1)
        return {
            "heatmap": heat,
            "batch": batch,
            "cell": iy * g.W + ix,
            "label": labels,
            "reg": reg,
            "vel_ok": vel_ok,
            "moving": vel_ok & (torch.hypot(reg[:, 8], reg[:, 9]) > MOVING_SPEED),
        }

    def _heatmap(self, boxes, labels, batch, ix, iy, bsz: int, dev) -> torch.Tensor:
        """(B, K, H, W) targets: a Gaussian per object at its centre cell, CenterPoint's radius
        from the box size (at least ``min_radius`` cells), the max where objects overlap."""
        g = self.grid
        k = len(self.classes)
        heat = torch.zeros(bsz * k * g.H * g.W, device=dev)
        if len(boxes):
            radius = gaussian_radius(boxes[:, 3] / g.cell, boxes[:, 4] / g.cell, self.min_overlap)
            radius = torch.clamp(torch.floor(radius).long(), min=self.min_radius)
            rmax = int(radius.max())
            off = torch.arange(-rmax, rmax + 1, device=dev)
            dy, dx = torch.meshgrid(off, off, indexing="ij")
            dy, dx = dy.reshape(1, -1), dx.reshape(1, -1)
            sigma = (2 * radius + 1).float().unsqueeze(1) / 6
            val = torch.exp(-(dx**2 + dy**2).float() / (2 * sigma**2))
            cx, cy = ix.unsqueeze(1) + dx, iy.unsqueeze(1) + dy
            r = radius.unsqueeze(1)
            ok = (dx.abs() <= r) & (dy.abs() <= r) & (cx >= 0) & (cx < g.W) & (cy >= 0) & (cy < g.H)
            flat = ((batch * k + labels).unsqueeze(1) * g.H + cy) * g.W + cx
            heat.scatter_reduce_(0, flat[ok], val[ok], "amax")
        return heat.view(bsz, k, g.H, g.W)

    # ---------------------------------------------------------------- losses
    def regression_rows(self, targets: dict, bsz: int, h: int, w: int) -> dict[str, torch.Tensor]:
        """The cells the box regression is supervised at, with their weights.

        ``regression_radius`` 0 is CenterPoint's: each object's centre cell only, weight 1.
        With radius R, every cell within R cells (Chebyshev) of the centre also regresses the
        object's box (its offset target measured from that cell), weighted exp(-d^2 / 2R^2): a
        few thousand training steps see (2R + 1)^2 times as many yaw and velocity targets, and
        decoding, which reads the peak cell, tolerates a peak one cell off. A cell two objects
        claim goes to the nearer box centre.
        """
        n = len(targets["batch"])
        dev = targets["reg"].device
        r = self.regression_radius
        if r == 0 or n == 0:
            return {**targets, "weight": torch.ones(n, device=dev)}
        off = torch.arange(-r, r + 1, device=dev)
        dy, dx = (t.reshape(1, -1) for t in torch.meshgrid(off, off, indexing="ij"))
        ix, iy = targets["cell"] % w, targets["cell"] // w
        cx, cy = ix.unsqueeze(1) + dx, iy.unsqueeze(1) + dy  # (N, S)
        weight = torch.exp(-(dx**2 + dy**2).float() / (2.0 * r * r)).expand(n, -1)
        ok = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
        # squared distance from each cell's middle to the box centre, in cells
        fx = ix + targets["reg"][:, 0]
        fy = iy + targets["reg"][:, 1]
        dist = (cx + 0.5 - fx.unsqueeze(1)) ** 2 + (cy + 0.5 - fy.unsqueeze(1)) ** 2
        obj = torch.arange(n, device=dev).unsqueeze(1).expand_as(cx)[ok]
        cell, weight, dist = (cy * w + cx)[ok], weight[ok], dist[ok]
        batch = targets["batch"][obj]
        # a cell within two windows regresses the box whose centre is nearer
        slot = batch * h * w + cell
        nearest = torch.full((bsz * h * w,), math.inf, device=dev)
        nearest = nearest.scatter_reduce(0, slot, dist, "amin")
        keep = dist <= nearest[slot]
        obj, cell, weight, batch = obj[keep], cell[keep], weight[keep], batch[keep]
        reg = targets["reg"][obj].clone()
        reg[:, 0] -= (cell % w - ix[obj]).to(reg.dtype)
        reg[:, 1] -= (cell // w - iy[obj]).to(reg.dtype)
        return {
            "batch": batch,
            "cell": cell,
            "reg": reg,
            "vel_ok": targets["vel_ok"][obj],
            "moving": targets["moving"][obj],
            "weight": weight,
        }

    def loss_maps(
        self, heat_logits: torch.Tensor, reg: torch.Tensor, targets: dict
    ) -> dict[str, torch.Tensor]:
        """Weighted loss terms (LOSS_TERMS) from the head's maps and ``targets()``."""
        w = self.weights
        bsz, k, h, wd = heat_logits.shape
        # in the targets' (contiguous) layout: elementwise ops between a channels-last and a
        # contiguous tensor run some 20x slower on CPU; each element's value is the same
        p = heat_logits.float().contiguous().sigmoid().clamp(1e-4, 1 - 1e-4)
        t = targets["heatmap"]
        pos = torch.zeros(p.numel(), dtype=torch.bool, device=p.device)
        pos[((targets["batch"] * k + targets["label"]) * h * wd + targets["cell"])] = True
        pos = pos.view(p.shape)
        num_pos = pos.sum().clamp(min=1)  # a tensor: no host sync (the same quotient as an int)
        pos_term = torch.log(p) * (1 - p) ** 2
        neg_term = torch.log(1 - p) * p**2 * (1 - t) ** 4
        if torch.compiler.is_compiling():
            # boolean indexing has a data-dependent size (a graph break); where-sums do not, and
            # equal the masked sums up to summation order
            pos_loss = torch.where(pos, pos_term, 0.0).sum()
            neg_loss = torch.where(pos, 0.0, neg_term).sum()
        else:  # eager keeps the masked sums bit for bit (the cached models were trained with them)
            pos_loss = pos_term[pos].sum()
            neg_loss = neg_term[~pos].sum()
        out = {"heatmap": w["heatmap"] * -(pos_loss + neg_loss) / num_pos}

        rows = self.regression_rows(targets, bsz, h, wd)
        weight = rows["weight"]
        flat = reg.float().permute(0, 2, 3, 1).reshape(bsz * h * wd, self.reg_channels)
        pred = flat[rows["batch"] * h * wd + rows["cell"]]  # (R, reg_channels)
        err = (pred[:, :REG_CHANNELS] - rows["reg"]).abs()
        terms = {name: err[:, sl].sum(1) for name, sl in REG_SLICES.items()}
        v = REG_SLICES["velocity"]
        vel_ok = rows["vel_ok"].to(err.dtype)
        terms["velocity"] = vel_ok * F.smooth_l1_loss(
            pred[:, v], rows["reg"][:, v], reduction="none", beta=VELOCITY_BETA).sum(1)
        if self.moving_gate:
            moving = rows["moving"].to(err.dtype)
            terms["velocity"] = terms["velocity"] * moving  # still objects: the gate's alone
            terms["moving"] = vel_ok * F.binary_cross_entropy_with_logits(
                pred[:, MOVING_CHANNEL], moving, reduction="none")
        for name, e in terms.items():
            # `+ 0 * reg.sum()` keeps the graph connected when a batch has no objects.
            out[name] = w[name] * (weight * e).sum() / weight.sum().clamp(min=1.0) + 0.0 * reg.sum()
        return out

    def loss(self, features: torch.Tensor, batch) -> dict[str, torch.Tensor]:
        """Weighted loss terms for a ``Batch`` (reads only ``gt_boxes`` and ``gt_labels``)."""
        heat, reg = self(features)
        return self.loss_maps(heat, reg, self.targets(batch.gt_boxes, batch.gt_labels))

    # ---------------------------------------------------------------- decoding
    @torch.no_grad()
    def decode_maps(
        self,
        heat_logits: torch.Tensor,
        reg: torch.Tensor,
        score_threshold: float | None = None,
        max_detections: int | None = None,
    ) -> list[dict]:
        """Boxes per sample from the maps: 3x3 max-pool peaks, top-k, score threshold.

        Each dict holds numpy arrays center (K, 3), size (K, 3) l/w/h, yaw (K,), velocity (K, 2),
        label (K,), score (K,), attribute (K,) str, in the LiDAR frame.
        """
        g = self.grid
        thr = self.score_threshold if score_threshold is None else float(score_threshold)
        kmax = self.max_detections if max_detections is None else int(max_detections)
        bsz, k, h, w = heat_logits.shape
        heat = heat_logits.float().sigmoid()
        peaks = heat * (F.max_pool2d(heat, 3, stride=1, padding=1) == heat)
        scores, idx = peaks.reshape(bsz, -1).topk(min(kmax, k * h * w), dim=1)
        label, cell = idx // (h * w), idx % (h * w)
        c = self.reg_channels
        r = reg.float().reshape(bsz, c, h * w).gather(2, cell.unsqueeze(1).expand(-1, c, -1))
        # (B, reg_channels, K)
        cx = ((cell % w).float() + r[:, 0]) * g.cell + g.x_min
        cy = ((cell // w).float() + r[:, 1]) * g.cell + g.y_min
        center = torch.stack([cx, cy, r[:, 2]], -1)
        size = torch.exp(r[:, 3:6].clamp(max=10)).permute(0, 2, 1)
        yaw = torch.atan2(r[:, 6], r[:, 7])
        vel = r[:, 8:10].permute(0, 2, 1)
        if self.moving_gate:  # still where the gate's logit is not above 0 (p <= 0.5)
            vel = vel * (r[:, MOVING_CHANNEL] > 0).unsqueeze(-1).to(vel.dtype)
        out = []
        for i in range(bsz):
            m = scores[i] >= thr
            d = {
                "center": center[i][m].cpu().numpy(),
                "size": size[i][m].cpu().numpy(),
                "yaw": yaw[i][m].cpu().numpy(),
                "velocity": vel[i][m].cpu().numpy(),
                "label": label[i][m].cpu().numpy(),
                "score": scores[i][m].cpu().numpy(),
            }
            d["attribute"] = attributes_for(d["label"], d["velocity"], self.classes)
            out.append(d)
        return out

    def decode(self, features: torch.Tensor, **kw) -> list[dict]:
        heat, reg = self(features)
        return self.decode_maps(heat, reg, **kw)
