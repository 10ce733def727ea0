"""Weather on both sensors: fog and snow (MultiCorrupt's ladders; simplified physics, see
docs/corruptions.md for what is simplified against LiDAR-fog-sim and LiDAR-snow-sim)."""

from __future__ import annotations

import numpy as np

from ..data.sample import INTENSITY, Sample
from .common import (
    at_range,
    camera_rng,
    from_unit,
    intensity_scale,
    map_sweeps,
    ranges,
    sweep_rng,
    to_unit,
    with_images,
)
from .family import family, nonnegative, positive, probability

VISIBILITY_CONTRAST = 0.05  # Koschmieder: visibility = -ln(0.05) / alpha ~ 3 / alpha


def visibility_m(alpha: float) -> float:
    """Meteorological visibility (m) of extinction ``alpha`` (1/m): 150 / 100 / 50 m for the ladder."""
    return float(-np.log(VISIBILITY_CONTRAST) / alpha)


# --- camera helpers -----------------------------------------------------------------------------


def plasma_fractal(rng: np.random.Generator, mapsize: int = 256, wibbledecay: float = 3.0) -> np.ndarray:
    """ImageNet-C's diamond-square height map in [0, 1], (mapsize, mapsize), drawn from ``rng``."""
    m = np.zeros((mapsize, mapsize))
    step, wibble = mapsize, 100.0

    def wibbled(a):
        return a / 4 + wibble * rng.uniform(-wibble, wibble, a.shape)

    while step >= 2:
        h = step // 2
        corners = m[0:mapsize:step, 0:mapsize:step]
        sq = corners + np.roll(corners, -1, axis=0)
        sq = sq + np.roll(sq, -1, axis=1)
        m[h:mapsize:step, h:mapsize:step] = wibbled(sq)
        dr = m[h:mapsize:step, h:mapsize:step]
        ul = m[0:mapsize:step, 0:mapsize:step]
        lt = dr + np.roll(dr, 1, axis=0) + ul + np.roll(ul, -1, axis=1)
        m[0:mapsize:step, h:mapsize:step] = wibbled(lt)
        tt = dr + np.roll(dr, 1, axis=1) + ul + np.roll(ul, -1, axis=0)
        m[h:mapsize:step, 0:mapsize:step] = wibbled(tt)
        step //= 2
        wibble /= wibbledecay
    m -= m.min()
    return m / m.max()


def _resize(field: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """Bilinear resize of a 2-D float field to (H, W) (the fractal is drawn at 256 px)."""
    h, w = hw
    ys = np.linspace(0, field.shape[0] - 1, h)
    xs = np.linspace(0, field.shape[1] - 1, w)
    y0, x0 = np.floor(ys).astype(int), np.floor(xs).astype(int)
    y1, x1 = np.minimum(y0 + 1, field.shape[0] - 1), np.minimum(x0 + 1, field.shape[1] - 1)
    fy, fx = (ys - y0)[:, None], (xs - x0)[None, :]
    top = field[y0][:, x0] * (1 - fx) + field[y0][:, x1] * fx
    bottom = field[y1][:, x0] * (1 - fx) + field[y1][:, x1] * fx
    return top * (1 - fy) + bottom * fy


def gaussian_blur(x: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur of a 2-D field (edges padded by reflection)."""
    r = max(1, int(np.ceil(3 * sigma)))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k = (k / k.sum()).astype(np.float32)
    for axis in (0, 1):
        pad = [(0, 0), (0, 0)]
        pad[axis] = (r, r)
        xp = np.pad(x, pad, mode="reflect")
        n = x.shape[axis]
        x = sum(k[i] * np.take(xp, np.arange(i, i + n), axis=axis) for i in range(2 * r + 1))
    return x


# --- fog ----------------------------------------------------------------------------------------


def _fog_sweep(points, rng, alpha, noise_floor, scatter, range_noise):
    """(points, counts) of one sweep in fog: false returns, attenuation and cut, range noise."""
    n = len(points)
    r = ranges(points)
    scale = intensity_scale(points)
    false = rng.random(n) < 1 - np.exp(-scatter * alpha * r)   # backscatter beats the hit
    r_false = r * rng.random(n)                                 # somewhere before the hit
    att = np.exp(-2 * alpha * r)                                # two-way extinction
    rho = np.clip(points[:, INTENSITY] / scale, 0, 1)
    keep = false | (rho * att >= noise_floor)
    r_new = np.where(false, r_false, r) + rng.normal(0, range_noise * alpha, n)
    out = at_range(points, r, np.maximum(r_new, 0.1))
    out[:, INTENSITY] = np.where(false, noise_floor * scale, points[:, INTENSITY] * att)
    counts = {"n_false_returns": int(false.sum()), "n_removed": int((~keep).sum()), "n_added": 0}
    return out[keep], counts


def fog_image(img: np.ndarray, rng, thickness: float, decay: float) -> np.ndarray:
    """ImageNet-C / MultiCorrupt fog on one (H, W, 3) uint8 image: a plasma-fractal veil."""
    x = to_unit(img)
    top = x.max()
    veil = _resize(plasma_fractal(rng, 256, decay), img.shape[:2]).astype(np.float32)
    x = x + thickness * veil[..., None]
    return from_unit(x * top / (top + thickness))


def fog_depth_image(img: np.ndarray, depth: np.ndarray, alpha: float, airlight: float) -> np.ndarray:
    """Koschmieder's law on one image with per-pixel depth d (m, inf for sky):
    x' = x t + airlight (1 - t), t = exp(-alpha d)."""
    t = np.exp(-alpha * depth.astype(np.float32))[..., None]
    return from_unit(to_unit(img) * t + airlight * (1 - t))


def _has_depth(sample: Sample) -> bool:
    return sample.depth is not None and sample.depth.shape == sample.images.shape[:3]


@family(("lidar", "camera"), alpha=positive, noise_floor=probability, scatter=nonnegative,
        range_noise=nonnegative, thickness=nonnegative, decay=positive, airlight=probability)
def fog(sample: Sample, alpha: float, thickness: float, decay: float, noise_floor: float = 0.05,
        scatter: float = 0.2, range_noise: float = 2.0, airlight: float = 0.8) -> Sample:
    """Fog of extinction ``alpha`` (1/m) on both sensors.

    LiDAR, every sweep: a return turns into a false return at U(0, r) with probability
    1 - exp(-scatter alpha r); the others keep intensity I exp(-2 alpha r) and are lost when
    (I / I_99) exp(-2 alpha r) < noise_floor; ranges get N(0, (range_noise alpha)^2) noise.
    Camera: the depth-based blend (``fog_depth_image``, same alpha) where the sample carries
    depth, else the image-space veil (``fog_image``); ``camera_model`` records which.
    """
    out = map_sweeps(sample, "fog", lambda j, sw: _fog_sweep(
        sw.points, sweep_rng(sample.key, "fog", j), alpha, noise_floor, scatter, range_noise),
        {"alpha": float(alpha), "visibility_m": visibility_m(alpha)})
    if not len(sample.images):
        return with_images(out, "fog", sample.images, camera_model="none")
    if _has_depth(sample):
        images = np.stack([fog_depth_image(im, d, alpha, airlight)
                           for im, d in zip(sample.images, sample.depth)])
        return with_images(out, "fog", images, camera_model="depth")
    images = np.stack([fog_image(im, camera_rng(sample.key, "fog", c), thickness, decay)
                       for c, im in enumerate(sample.images)])
    return with_images(out, "fog", images, camera_model="image_space")


# --- snow ---------------------------------------------------------------------------------------


def _snow_sweep(points, rng, density, hit_coeff, loss_coeff, particle_intensity):
    """(points, counts) of one sweep in snow: early returns off flakes, lost returns."""
    n = len(points)
    r = ranges(points)
    lam = hit_coeff * density                                   # flakes met per metre of beam
    early = rng.random(n) < 1 - np.exp(-lam * r)
    u = rng.random(n)
    with np.errstate(divide="ignore", invalid="ignore"):        # first flake: truncated exponential
        d = -np.log1p(-u * (1 - np.exp(-lam * r))) / lam
    lost = ~early & (rng.random(n) < 1 - np.exp(-2 * loss_coeff * density * r))
    out = at_range(points, r, np.where(early, np.maximum(d, 0.1), r))
    out[early, INTENSITY] = particle_intensity * intensity_scale(points)
    counts = {"n_early_returns": int(early.sum()), "n_removed": int(lost.sum()), "n_added": 0}
    return out[~lost], counts


def snow_image(img: np.ndarray, rng, density: float, flakes: float) -> np.ndarray:
    """A flake layer on one (H, W, 3) uint8 image: ``flakes x density`` flakes per 10^4 pixels,
    Gaussian blobs (sigma ~ width / 800 px) of opacity U(0.5, 1), plus a light whitening."""
    h, w = img.shape[:2]
    sigma = max(0.7, w / 800)
    n = rng.poisson(flakes * density * h * w / 1e4)
    spots = np.zeros((h, w), np.float32)
    np.add.at(spots, (rng.integers(0, h, n), rng.integers(0, w, n)),
              rng.uniform(0.5, 1.0, n) * 2 * np.pi * sigma ** 2)
    a = np.clip(gaussian_blur(spots, sigma), 0, 1)[..., None]
    x = to_unit(img)
    white = 1 - np.exp(-0.1 * density)
    gray = x.mean(-1, keepdims=True)
    x = x * (1 - white) + white * np.maximum(x, gray * 1.5 + 0.5)
    return from_unit(x * (1 - a) + a)


def _check_snow(values: dict) -> str | None:
    return None if values["velocity"] > 0 else f"velocity must be > 0 m/s, got {values['velocity']!r}"


@family(("lidar", "camera"), check_all=_check_snow, rate=positive, velocity=positive,
        hit_coeff=nonnegative, loss_coeff=nonnegative, particle_intensity=probability,
        flakes=nonnegative)
def snow(sample: Sample, rate: float, velocity: float, hit_coeff: float = 0.002,
         loss_coeff: float = 0.002, particle_intensity: float = 0.1, flakes: float = 20.0) -> Sample:
    """Snowfall ``rate`` (mm/h) with terminal ``velocity`` (m/s) on both sensors.

    The flake density along a beam grows with rate / velocity. LiDAR, every sweep: a return
    hits a flake first with probability 1 - exp(-hit_coeff rate/velocity r) (an early return at
    the first flake, low intensity), else is lost with probability
    1 - exp(-2 loss_coeff rate/velocity r). Camera: ``snow_image``.
    """
    density = float(rate) / float(velocity)
    out = map_sweeps(sample, "snow", lambda j, sw: _snow_sweep(
        sw.points, sweep_rng(sample.key, "snow", j), density, hit_coeff, loss_coeff,
        particle_intensity), {"rate": float(rate), "velocity": float(velocity), "density": density})
    images = np.stack([snow_image(im, camera_rng(sample.key, "snow", c), density, flakes)
                       for c, im in enumerate(sample.images)]) if len(sample.images) else sample.images
    return with_images(out, "snow", images)
