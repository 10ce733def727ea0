"""The world parameters: every value that determines a synthetic sample, with its default.

``WorldParams`` is the one list of them: ``SyntheticReader(**kwargs)`` builds it from the
``data.reader`` keys of ``conf/data/synthetic.yaml``, and it normalises and checks itself on
construction, raising ValueError that names the config key of a nonsense value.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, fields

import numpy as np

from .lidar import RING_HALF_WIDTH

CLASSES = ("car", "truck", "pedestrian", "bicycle", "traffic_cone", "barrier")
_KEY = "data.reader"  # where the YAML sets these (classes and the ranges come from data.*)


@dataclass(frozen=True)
class WorldParams:
    """Everything that determines a sample (the cache fingerprint hashes ``record()``)."""

    # The defaults are the calibrated world; docs/world.md, *The calibrated world*, lists the
    # first world's values, with which every record before it was made.
    classes: tuple[str, ...] = CLASSES
    bev_range: tuple[float, float, float, float] = (-48.0, -48.0, 48.0, 48.0)
    z_range: tuple[float, float] = (-5.0, 3.0)
    seed: int = 0
    num_sweeps: int = 3
    sweep_interval: float = 0.225
    lidar_height: float = 1.84
    azimuth_res_deg: float = 0.4
    max_range: float = 70.0
    min_range: float = 1.0
    range_noise: float = 0.02
    dropout: float = 0.02
    range_dropout: float = 1.5
    elevation_jitter_deg: float = 0.05
    num_cameras: int = 6
    image_hw: tuple[int, int] = (96, 256)
    camera_hfov_deg: float = 70.0
    camera_height: float = 1.5
    camera_offset: float = 0.5
    camera_pitch_deg: float = 0.0
    camera_yaws_deg: tuple[float, ...] | None = None  # None: evenly spaced, the first forward
    image_noise: float = 3.0
    density: float = 1.0
    lookalikes: float = 10.0
    lookalike_parts: float = 1.0
    road_reach: float = 48.0  # m of road each way of the ego that the scene's content fills

    def __post_init__(self):
        self._check_frame()
        self._check_lidar()
        self._check_cameras()
        self._check_scene()

    @property
    def elevation_jitter(self) -> float:
        """The elevation jitter in radians."""
        return math.radians(self.elevation_jitter_deg)

    def record(self) -> dict:
        """The values in field order, as the cache fingerprint has always hashed them: the
        elevation jitter in radians under the name ``elevation_jitter``."""
        out = {}
        for f in fields(self):
            if f.name in _ADDED_OFF and getattr(self, f.name) == _ADDED_OFF[f.name]:
                continue  # a later field at its off value: older worlds keep their fingerprint
            if f.name == "elevation_jitter_deg":
                out["elevation_jitter"] = self.elevation_jitter
            else:
                out[f.name] = getattr(self, f.name)
        return out

    def _set(self, name: str, value) -> None:
        object.__setattr__(self, name, value)  # normalising a frozen instance, once

    def _check_frame(self) -> None:
        """Classes, the BEV and height ranges, and the ground inside them."""
        classes = tuple(str(c) for c in (self.classes or ()))
        _check(len(classes) > 0, "data.classes must list at least one class")
        bad = [c for c in classes if c not in CLASSES]
        _check(
            not bad,
            f"data.classes: unknown class(es) {bad} for the synthetic data (known: {list(CLASSES)})",
        )
        _check(len(set(classes)) == len(classes), f"data.classes has duplicates: {list(classes)}")
        bev = tuple(_num(v, "data.bev_range") for v in self.bev_range)
        _check(
            len(bev) == 4 and bev[2] > bev[0] and bev[3] > bev[1],
            f"data.bev_range must be [x_min, y_min, x_max, y_max] with max > min, got {list(bev)}",
        )
        _check(
            bev[0] < 0 < bev[2] and bev[1] < 0 < bev[3],
            f"data.bev_range must contain the ego (0, 0), got {list(bev)}",
        )
        zr = tuple(_num(v, "data.z_range") for v in self.z_range)
        _check(
            len(zr) == 2 and zr[1] > zr[0],
            f"data.z_range must be [z_min, z_max] with max > min, got {list(zr)}",
        )
        lidar_height = _num(self.lidar_height, f"{_KEY}.lidar_height")
        _check(lidar_height > 0, f"{_KEY}.lidar_height must be > 0, got {lidar_height}")
        _check(
            zr[0] < -lidar_height < zr[1],
            f"data.z_range {list(zr)} must contain the ground at z = -{lidar_height}",
        )
        self._set("classes", classes)
        self._set("bev_range", bev)
        self._set("z_range", zr)
        self._set("lidar_height", lidar_height)

    def _check_lidar(self) -> None:
        """The world seed, the sweeps and the LiDAR's range, resolution, noise and dropouts."""
        r = _KEY
        self._set("seed", _int(self.seed, f"{r}.seed", 0))
        self._set("num_sweeps", _int(self.num_sweeps, f"{r}.num_sweeps", 1))
        max_range = _num(self.max_range, f"{r}.max_range")
        _check(max_range > 0, f"{r}.max_range must be > 0, got {max_range}")
        min_range = _num(self.min_range, f"{r}.min_range")
        _check(
            0 <= min_range < max_range, f"{r}.min_range must be in [0, max_range), got {min_range}"
        )
        az = _num(self.azimuth_res_deg, f"{r}.azimuth_res_deg")
        _check(0 < az <= 10, f"{r}.azimuth_res_deg must be in (0, 10], got {az}")
        interval = _num(self.sweep_interval, f"{r}.sweep_interval")
        _check(interval >= 0, f"{r}.sweep_interval must be >= 0, got {interval}")
        noise = _num(self.range_noise, f"{r}.range_noise")
        _check(noise >= 0, f"{r}.range_noise must be >= 0, got {noise}")
        drop = _num(self.dropout, f"{r}.dropout")
        _check(0 <= drop < 1, f"{r}.dropout must be in [0, 1), got {drop}")
        range_drop = _num(self.range_dropout, f"{r}.range_dropout")
        _check(range_drop >= 0, f"{r}.range_dropout must be >= 0, got {range_drop}")
        jitter_deg = _num(self.elevation_jitter_deg, f"{r}.elevation_jitter_deg")
        half_bin = 0.5 * RING_HALF_WIDTH.min()
        _check(
            0 <= math.radians(jitter_deg) <= half_bin,
            f"{r}.elevation_jitter_deg must be in [0, {math.degrees(half_bin):.3f}] "
            f"(half a beam bin), got {self.elevation_jitter_deg}",
        )
        for name, value in [
            ("max_range", max_range), ("min_range", min_range), ("azimuth_res_deg", az),
            ("sweep_interval", interval), ("range_noise", noise), ("dropout", drop),
            ("range_dropout", range_drop), ("elevation_jitter_deg", jitter_deg),
        ]:
            self._set(name, value)

    def _check_cameras(self) -> None:
        """The camera rig: count, image size, field of view, mounting, yaws and noise."""
        r = _KEY
        ncam = self.num_cameras
        if isinstance(ncam, bool) or not isinstance(ncam, int | np.integer) or ncam < 1:
            raise ValueError(f"{r}.num_cameras must be >= 1, got {ncam!r}")
        ncam = int(ncam)
        hw = tuple(self.image_hw)
        _check(
            len(hw) == 2
            and all(
                isinstance(v, int | np.integer) and not isinstance(v, bool) and v >= 8 for v in hw
            ),
            f"{r}.image_hw must be two integers [H, W], each >= 8, got {list(hw)}",
        )
        hfov = _num(self.camera_hfov_deg, f"{r}.camera_hfov_deg")
        _check(0 < hfov < 170, f"{r}.camera_hfov_deg must be in (0, 170), got {hfov}")
        cam_h = _num(self.camera_height, f"{r}.camera_height")
        _check(cam_h > 0, f"{r}.camera_height must be > 0, got {cam_h}")
        cam_off = _num(self.camera_offset, f"{r}.camera_offset")
        _check(
            0 <= cam_off <= 1.2,
            f"{r}.camera_offset must be in [0, 1.2] m (inside the ego), got {cam_off}",
        )
        pitch = _num(self.camera_pitch_deg, f"{r}.camera_pitch_deg")
        _check(abs(pitch) < 60, f"{r}.camera_pitch_deg must be in (-60, 60), got {pitch}")
        if self.camera_yaws_deg is None:
            yaws = tuple(360.0 * i / ncam for i in range(ncam))
        else:
            yaws = tuple(_num(v, f"{r}.camera_yaws_deg") for v in self.camera_yaws_deg)
            _check(
                len(yaws) == ncam,
                f"{r}.camera_yaws_deg must have num_cameras = {ncam} entries, got {len(yaws)}",
            )
        img_noise = _num(self.image_noise, f"{r}.image_noise")
        _check(img_noise >= 0, f"{r}.image_noise must be >= 0, got {img_noise}")
        for name, value in [
            ("num_cameras", ncam), ("image_hw", (int(hw[0]), int(hw[1]))),
            ("camera_hfov_deg", hfov), ("camera_height", cam_h), ("camera_offset", cam_off),
            ("camera_pitch_deg", pitch), ("camera_yaws_deg", yaws), ("image_noise", img_noise),
        ]:
            self._set(name, value)

    def _check_scene(self) -> None:
        """How many objects and look-alikes the scenes hold."""
        density = _num(self.density, f"{_KEY}.density")
        _check(density > 0, f"{_KEY}.density must be > 0, got {density}")
        lookalikes = _num(self.lookalikes, f"{_KEY}.lookalikes")
        _check(lookalikes >= 0, f"{_KEY}.lookalikes must be >= 0, got {lookalikes}")
        parts = _num(self.lookalike_parts, f"{_KEY}.lookalike_parts")
        _check(0 <= parts <= 1, f"{_KEY}.lookalike_parts must be in [0, 1], got {parts}")
        self._set("density", density)
        self._set("lookalikes", lookalikes)
        self._set("lookalike_parts", parts)
        reach = _num(self.road_reach, f"{_KEY}.road_reach")
        _check(reach > 0, f"{_KEY}.road_reach must be > 0 (m), got {reach}")
        self._set("road_reach", reach)

    @property
    def reach_scale(self) -> float:
        """``road_reach`` over the first world's 32 m: every along-road extent of the layout and
        every per-scene count is multiplied by it, so content per metre of road is the same at
        every reach (and exactly 1.0, every draw unchanged, at the default)."""
        return self.road_reach / 32.0


WORLD_FIELDS = tuple(f.name for f in fields(WorldParams))
KEY_CAMERA_RIG = {
    "num_cameras": 4, "image_hw": (96, 256), "camera_hfov_deg": 100.0, "camera_height": 1.5,
    "camera_offset": 0.5, "camera_pitch_deg": 0.0, "camera_yaws_deg": None, "image_noise": 3.0,
}
"""The camera rig's fields, which change the images only, never a LiDAR point, box or draw of
any other field (tests/test_synthetic.py). A model without a camera keys on these values (the
first world's rig) whatever the rig is, so every rig reuses its trained LiDAR stream, and the
keys made before the calibrated world's six cameras keep their values."""
CAMERA_FIELDS = tuple(KEY_CAMERA_RIG)
_ADDED_OFF = {"lookalike_parts": 0.0, "road_reach": 32.0}
"""Fields added after the first world, with the value that generates as before they existed."""


def check_splits(splits) -> dict[str, int]:
    """Samples per split (``data.splits``): named in lower case, at least one sample each."""
    splits = dict(splits if splits is not None else {"train": 1600, "val": 800})
    _check(len(splits) > 0, "data.splits must name at least one split")
    out = {}
    for name, n in splits.items():
        _check(
            re.fullmatch(r"[a-z0-9_]+", str(name)) is not None,
            f"data.splits: bad split name {name!r}",
        )
        out[str(name)] = _int(n, f"data.splits.{name}", 1)
    return out


def _num(value, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{path} must be a finite number, got {value!r}")
    return float(value)


def _int(value, path: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"{path} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ValueError(message)
