"""Helpers the families share: per-sweep mapping with its counts, range/ray geometry, the
per-sweep and per-camera generators, and the image <-> [0, 1] float conversions."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from ..data.sample import INTENSITY, Sample, Sweep
from ..seeding import rng_for


def sweep_rng(key: str, purpose: str, j: int) -> np.random.Generator:
    """The generator of sweep ``j`` (its own stream, so sweeps are corrupted independently)."""
    return rng_for(key, f"{purpose}.sweep", j)


def camera_rng(key: str, purpose: str, c: int) -> np.random.Generator:
    return rng_for(key, f"{purpose}.camera", c)


def map_sweeps(sample: Sample, name: str, fn: Callable[[int, Sweep], tuple[np.ndarray, dict]],
               extra: dict | None = None) -> Sample:
    """Replace every sweep's points by ``fn(j, sweep) -> (points, counts)`` and record
    ``applied[name]``: n_in, n_out, n_removed, n_added, fraction_kept, the mean intensity change
    of the points, the summed ``counts`` and ``extra`` (the settings)."""
    sweeps, totals = [], {}
    n_in = n_out = 0
    i_in = i_out = 0.0
    for j, sweep in enumerate(sample.sweeps):
        pts, counts = fn(j, sweep)
        pts = np.ascontiguousarray(pts, dtype=np.float32)
        n_in, n_out = n_in + len(sweep.points), n_out + len(pts)
        i_in += float(sweep.points[:, INTENSITY].astype(np.float64).sum())
        i_out += float(pts[:, INTENSITY].astype(np.float64).sum())
        for k, v in counts.items():
            totals[k] = totals.get(k, 0) + v
        sweeps.append(dataclasses.replace(sweep, points=pts))
    removed = totals.pop("n_removed", max(n_in - n_out, 0))
    added = totals.pop("n_added", max(n_out - n_in, 0))
    mean_in = i_in / n_in if n_in else 0.0
    mean_out = i_out / n_out if n_out else 0.0
    record = {**(extra or {}), "n_in": n_in, "n_out": n_out, "n_removed": int(removed),
              "n_added": int(added), "fraction_kept": n_out / n_in if n_in else 1.0,
              "intensity_change_mean": mean_out - mean_in, **totals}
    return dataclasses.replace(sample, sweeps=tuple(sweeps), applied={**sample.applied, name: record})


def ranges(points: np.ndarray) -> np.ndarray:
    """(N,) float64 distance of each point from its sweep's sensor."""
    return np.linalg.norm(points[:, :3].astype(np.float64), axis=1)


def at_range(points: np.ndarray, r_old: np.ndarray, r_new: np.ndarray) -> np.ndarray:
    """Copies of ``points`` moved along their rays from range ``r_old`` to ``r_new``."""
    out = points.copy()
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(r_old > 0, r_new / r_old, 1.0)
    out[:, :3] = (points[:, :3].astype(np.float64) * scale[:, None]).astype(np.float32)
    return out


def intensity_scale(points: np.ndarray) -> float:
    """The sweep's bright-return intensity (99th percentile, 1 if none), so thresholds do not
    depend on the reader's intensity units (0..255 for nuScenes, 0..1 for KITTI)."""
    if not len(points):
        return 1.0
    s = float(np.percentile(points[:, INTENSITY], 99))
    return s if s > 0 else 1.0


def to_unit(images: np.ndarray) -> np.ndarray:
    """uint8 -> float32 in [0, 1] (float32: six 1600 x 900 images stay fast)."""
    return images.astype(np.float32) * np.float32(1 / 255)


def from_unit(x: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(x * np.float32(255)), 0, 255).astype(np.uint8)


def camera_record(before: np.ndarray, after: np.ndarray, **extra) -> dict:
    """The mean brightness change of the images, in [0, 1] units (a no-op gives 0)."""
    change = (after.astype(np.float64).mean() - before.astype(np.float64).mean()) / 255.0
    return {**extra, "brightness_change_mean": float(change)}


def with_images(sample: Sample, name: str, images: np.ndarray, **extra) -> Sample:
    """``sample`` with new images and ``applied[name]`` (the brightness change and ``extra``,
    added to a record a LiDAR part of the same family already wrote)."""
    record = {**sample.applied.get(name, {}), **camera_record(sample.images, images, **extra)}
    return dataclasses.replace(sample, images=images, applied={**sample.applied, name: record})
