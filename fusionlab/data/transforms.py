"""Sample-level transforms that are not corruptions: resizing images to the model's input size."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch
import torch.nn.functional as F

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
    return replace(sample, images=images, K=K)
