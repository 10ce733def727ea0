"""Camera families: brightness, dark, missing cameras, and motion blur (which also jitters the
LiDAR). Images are (C, H, W, 3) uint8; every draw is per camera from the sample key."""

from __future__ import annotations

import numpy as np

from ..data.sample import Sample
from ..seeding import rng_for
from .common import camera_rng, from_unit, map_sweeps, sweep_rng, with_images
from .family import family, nonnegative, positive, probability

NUSCENES_WIDTH = 1600  # motion_blur's sigma is given at nuScenes' image width


@family(("camera",), delta=nonnegative)
def brightness(sample: Sample, delta: float) -> Sample:
    """HSV value + ``delta`` (clipped to 1), hue and saturation kept, as ImageNet-C does.

    With H and S fixed, RGB scales linearly with V = max(R, G, B), so the new pixel is
    rgb * V' / V (a black pixel, V = 0, becomes the grey V'). Exact as a table over the
    (V, channel) pairs of uint8 pixels."""
    v = np.arange(256, dtype=np.float64)[:, None]
    c = np.arange(256, dtype=np.float64)[None, :]
    v_new = np.minimum(v / 255 + delta, 1.0) * 255
    table = np.where(v > 0, c * v_new / np.maximum(v, 1), v_new)
    table = np.clip(np.rint(table), 0, 255).astype(np.uint8)
    images = table[sample.images.max(-1, keepdims=True), sample.images]
    return with_images(sample, "brightness", images, delta=float(delta))


@family(("camera",), max_value=lambda v: probability(v) or (None if v > 0 else f"must be > 0, got {v!r}"),
        gamma=positive, poisson=positive, gauss=nonnegative)
def dark(sample: Sample, max_value: float, poisson: float, gauss: float, gamma: float = 1.5) -> Sample:
    """Low light: x' = max_value * x^gamma, photon noise Poisson(x' poisson) / poisson, then
    N(0, gauss^2) read noise, clipped to [0, 1]."""
    out = []
    for c, img in enumerate(sample.images):
        rng = camera_rng(sample.key, "dark", c)
        x = (max_value * (np.arange(256) / 255.0) ** gamma)[img]  # a table over the 256 values
        x = rng.poisson(x * poisson).astype(np.float32) / np.float32(poisson)
        out.append(from_unit(x + np.float32(gauss) * rng.standard_normal(x.shape, dtype=np.float32)))
    images = np.stack(out) if out else sample.images
    return with_images(sample, "dark", images, max_value=float(max_value))


@family(("camera",), p=probability)
def missing_camera(sample: Sample, p: float) -> Sample:
    """Each view is blacked out with probability ``p``; ``applied`` lists the views gone."""
    gone = np.nonzero(rng_for(sample.key, "missing_camera").random(sample.num_cameras) < p)[0]
    images = sample.images.copy()
    images[gone] = 0
    return with_images(sample, "missing_camera", images, p=float(p),
                       cameras_dropped=[int(c) for c in gone], n_cameras_dropped=len(gone))


def line_kernel(sigma: float, angle: float) -> list[tuple[int, int, float]]:
    """ImageNet-C's motion kernel: Gaussian weights exp(-t^2 / 2 sigma^2), t = 0..ceil(3 sigma),
    along direction ``angle`` (rad); (dy, dx, weight) with the weights summing to 1."""
    t = np.arange(int(np.ceil(3 * sigma)) + 1)
    w = np.exp(-0.5 * (t / sigma) ** 2)
    w /= w.sum()
    dy, dx = np.rint(t * np.sin(angle)).astype(int), np.rint(t * np.cos(angle)).astype(int)
    return list(zip(dy.tolist(), dx.tolist(), w.tolist()))


def blur_image(img: np.ndarray, sigma: float, angle: float) -> np.ndarray:
    """Smear one (H, W, 3) image along ``line_kernel`` (edge pixels repeated; taps that round to
    the same pixel are merged)."""
    h, w = img.shape[:2]
    r = int(np.ceil(3 * sigma)) + 1
    xp = np.pad(img.astype(np.float32), ((r, r), (r, r), (0, 0)), mode="edge")
    taps: dict[tuple[int, int], float] = {}
    for dy, dx, wt in line_kernel(sigma, angle):
        taps[(dy, dx)] = taps.get((dy, dx), 0.0) + wt
    out = np.zeros((h, w, 3), np.float32)
    for (dy, dx), wt in taps.items():
        out += np.float32(wt) * xp[r - dy:r - dy + h, r - dx:r - dx + w]
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


@family(("camera", "lidar"), sigma=positive, jitter=nonnegative)
def motion_blur(sample: Sample, sigma: float, jitter: float) -> Sample:
    """Camera: a line kernel of ``sigma`` px at 1600 px width (scaled to the image width), at a
    direction U(-45, 45) deg per camera. LiDAR: N(0, jitter^2) m on x, y, z of every point."""
    width = sample.images.shape[2] if sample.images.ndim == 4 else NUSCENES_WIDTH
    s_px = float(sigma) * width / NUSCENES_WIDTH
    images = sample.images
    if len(images):
        images = np.stack([blur_image(im, s_px, np.deg2rad(camera_rng(sample.key, "motion_blur", c)
                                                            .uniform(-45, 45)))
                           for c, im in enumerate(sample.images)])

    def sweep(j, sw):
        pts = sw.points.copy()
        rng = sweep_rng(sample.key, "motion_blur", j)
        pts[:, :3] = pts[:, :3] + rng.normal(0.0, jitter, (len(pts), 3)).astype(np.float32)
        return pts, {}

    out = map_sweeps(sample, "motion_blur", sweep, {"sigma_px_1600": float(sigma),
                                                     "sigma_px": s_px, "jitter_m": float(jitter)})
    return with_images(out, "motion_blur", images)

