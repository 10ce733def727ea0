"""Collate samples into the tensors the detector reads; the model never sees a ``Sample``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .sample import Sample


@dataclass
class Batch:
    """A collated batch.

    points: (P, 6) float32 [batch_index, x, y, z, intensity, dt] in each keyframe LiDAR frame.
    images: (B, C, 3, H, W) uint8 camera images (the model normalises them).
    lidar2img: (B, C, 4, 4) float32 REPORTED projection (possibly corrupted): the only calibration
        the camera view transform reads.
    gt_boxes: per sample (M, 9) float32 [x, y, z, l, w, h, yaw, vx, vy].
    gt_labels: per sample (M,) int64 class indices.
    samples: the source samples, kept on the CPU for evaluation and pictures.
    """

    points: torch.Tensor
    images: torch.Tensor
    lidar2img: torch.Tensor
    gt_boxes: list[torch.Tensor]
    gt_labels: list[torch.Tensor]
    samples: list[Sample]

    @property
    def size(self) -> int:
        return self.images.shape[0]

    @property
    def keys(self) -> list[str]:
        return [s.key for s in self.samples]

    def to(self, device, non_blocking: bool = False) -> Batch:
        """Move tensors (not the source samples); Lightning calls this through ``.to``."""
        mv = lambda t: t.to(device, non_blocking=non_blocking)  # noqa: E731
        return Batch(
            mv(self.points), mv(self.images), mv(self.lidar2img),
            [mv(b) for b in self.gt_boxes], [mv(lb) for lb in self.gt_labels], self.samples,
        )


def boxes_array(sample: Sample) -> np.ndarray:
    """(M, 9) float32 [x, y, z, l, w, h, yaw, vx, vy] of a sample's ground truth."""
    b = sample.boxes
    return np.hstack([b.center, b.size, b.yaw[:, None], b.velocity]).astype(np.float32).reshape(-1, 9)


def collate(samples: list[Sample]) -> Batch:
    """Stack samples; points of different counts are concatenated with a batch-index column."""
    pts = []
    for i, s in enumerate(samples):
        p = s.merged_points()
        pts.append(np.hstack([np.full((len(p), 1), i, np.float32), p]))
    return Batch(
        points=torch.from_numpy(np.concatenate(pts) if pts else np.zeros((0, 6), np.float32)),
        images=torch.from_numpy(np.stack([s.images for s in samples])).permute(0, 1, 4, 2, 3).contiguous(),
        lidar2img=torch.from_numpy(np.stack([s.lidar2img for s in samples]).astype(np.float32)),
        gt_boxes=[torch.from_numpy(boxes_array(s)) for s in samples],
        gt_labels=[torch.from_numpy(s.boxes.label.astype(np.int64)) for s in samples],
        samples=list(samples),
    )
