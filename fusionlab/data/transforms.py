"""Sample-level transforms that are not corruptions: resizing images to the model's input size and
the global training-data augmentation (calibration stays exact in both)."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
import torch
import torch.nn.functional as F

from ..eval.geometry import rot_z_rad
from ..seeding import rng_for
from .sample import Sample


def resize_images(sample: Sample, size_hw: tuple[int, int]) -> Sample:
    """Resize every camera image to (H, W) and scale the intrinsics with it (calibration stays exact)."""
    h, w = int(size_hw[0]), int(size_hw[1])
    c, h0, w0, _ = sample.images.shape
    if (h0, w0) == (h, w):
        return sample
    img = torch.from_numpy(sample.images).permute(0, 3, 1, 2).float()
    img = F.interpolate(img, size=(h, w), mode="bilinear", antialias=True, align_corners=False)
    images = img.round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).contiguous().numpy()
    scale = np.diag([w / w0, h / h0, 1.0])
    # Pixel centres: u' + 0.5 = (u + 0.5) * sx, so the principal point shifts by 0.5 (sx - 1).
    shift = np.array([[0, 0, 0.5 * (w / w0 - 1)], [0, 0, 0.5 * (h / h0 - 1)], [0, 0, 0]])
    K = np.einsum("ij,cjk->cik", scale, sample.K) + shift @ sample.K
    depth = sample.depth
    if depth is not None:  # nearest pixel centre, so depths are never blended across edges
        rows = np.minimum(((np.arange(h) + 0.5) * h0 / h).astype(np.int64), h0 - 1)
        cols = np.minimum(((np.arange(w) + 0.5) * w0 / w).astype(np.int64), w0 - 1)
        depth = depth[:, rows][:, :, cols]
    return replace(sample, images=images, K=K, depth=depth)


# ---------------------------------------------------------------------------------------------
# training-data augmentation (docs/recipe.md §3.4): one global BEV transform per sample and epoch


@dataclass(frozen=True)
class GlobalAugmentation:
    """The global BEV transform of mmdet3d's training pipeline: rotation about z, scaling, flips.

    Not a corruption: the calibration stays exact. Drawn per sample and epoch from the sample key
    (``seeding.rng_for``), so every fusion step and worker sees the same draws.
    rotation_deg: half-width b of U(-b, b); scale: (lo, hi) of U(lo, hi); flip_prob: probability
    of each flip (x -> -x and y -> -y independently). ``enabled=False`` is the identity.
    """

    enabled: bool = True
    rotation_deg: float = 22.5
    scale: tuple[float, float] = (0.95, 1.05)
    flip_prob: float = 0.5

    def __post_init__(self) -> None:
        where = "schedule.global_augmentation"
        if not 0 <= self.rotation_deg <= 180:
            raise ValueError(f"{where}.rotation_deg must be in [0, 180], got {self.rotation_deg}")
        lo, hi = self.scale
        if not 0 < lo <= hi:
            raise ValueError(f"{where}.scale must be [lo, hi] with 0 < lo <= hi, got {list(self.scale)}")
        if not 0 <= self.flip_prob <= 1:
            raise ValueError(f"{where}.flip_prob must be in [0, 1], got {self.flip_prob}")

    @classmethod
    def from_config(cls, node) -> GlobalAugmentation:
        """From ``schedule.global_augmentation`` (None or absent: disabled)."""
        if node is None:
            return cls(enabled=False)
        node = dict(node)
        unknown = sorted(set(node) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"unknown key(s) {[f'schedule.global_augmentation.{k}' for k in unknown]}")
        if "scale" in node:
            node["scale"] = tuple(float(v) for v in node["scale"])
        return cls(**node)

    def matrix(self, key: str, epoch: int) -> np.ndarray:
        """The (4, 4) LiDAR-frame transform for one sample and epoch: flips @ scale @ rot_z."""
        rng = rng_for(key, "global_augmentation", epoch)
        angle = np.deg2rad(rng.uniform(-self.rotation_deg, self.rotation_deg))
        scale = rng.uniform(*self.scale)
        flip_x, flip_y = rng.random(2) < self.flip_prob
        m = np.eye(4)
        m[:3, :3] = rot_z_rad(angle)
        m[:3, :3] *= scale
        m[:3, :3] = np.diag([-1.0 if flip_x else 1.0, -1.0 if flip_y else 1.0, 1.0]) @ m[:3, :3]
        return m

    def __call__(self, sample: Sample, epoch: int) -> Sample:
        if not self.enabled:
            return sample
        return transform_frame(sample, self.matrix(sample.key, epoch))


def transform_frame(sample: Sample, m: np.ndarray) -> Sample:
    """The same scene in the LiDAR frame ``x' = m x`` (m: rotation about z, uniform scale, flips).

    Points stay in each sweep's sensor frame (beam tables read their elevations) and
    ``sensor2key`` carries the transform; boxes move with it (centre, size, yaw, velocity); the
    extrinsics become ``lidar2cam @ m^-1``, so every point still projects onto the same pixel.
    """
    lin = m[:3, :3]
    scale = abs(np.linalg.det(lin)) ** (1 / 3)
    b = sample.boxes
    heading = np.stack([np.cos(b.yaw), np.sin(b.yaw)], 1) @ lin[:2, :2].T
    boxes = replace(
        b,
        center=b.center @ lin.T + m[:3, 3],
        size=b.size * scale,
        yaw=np.arctan2(heading[:, 1], heading[:, 0]),
        velocity=b.velocity @ lin[:2, :2].T,
    )
    sweeps = tuple(replace(sw, sensor2key=m @ sw.sensor2key) for sw in sample.sweeps)
    lidar2cam = sample.lidar2cam @ np.linalg.inv(m)
    return replace(sample, sweeps=sweeps, boxes=boxes, lidar2cam=lidar2cam)
