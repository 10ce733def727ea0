"""The embedded synthetic dataset: procedural driving scenes with a spinning LiDAR and cameras.

One scene per sample key, rebuilt bit for bit from ``rng_for(key, "synthesis.*")``. The world
is built so that both sensors matter: far and small objects get few LiDAR points but stay
visible in the images, box-shaped look-alikes resemble objects to the LiDAR but not to the
camera, and only the LiDAR measures depth directly.

Geometry, all in the keyframe LiDAR frame (x forward, y left, z up; sensor at the origin, ground
at ``z = -lidar_height``): labelled objects are unions of oriented boxes / vertical cylinders
("parts") sharing one owner id, distractors (buildings, walls, poles, trunks, look-alikes) are
unlabelled owners. Both sensors ray-cast the same primitives (vectorised numpy; each primitive
only meets the rays inside its angular or screen-space bound), so a LiDAR return on an object
projects onto that object's pixels. Sweeps are instantaneous: between sweeps the ego and the
moving objects move (constant velocity), within one sweep they do not.

LiDAR beam k (k = 0 at the top) fires at the centre of its bin of the SPEC 4.1 elevation table,
``(b[k] - 0.012, b[k-1] - 0.012)`` with ``b[-1] := b[0] + 0.023275`` for the top beam, plus a
small jitter that stays well inside the bin, so ``asin(z / |xyz|)`` in the sweep's own sensor
frame always falls in the bin of the point's ring. ``Boxes.num_pts`` counts the returns of the
keyframe AND of every sweep that hit the object (clean data; corruptions never recompute it).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import dataclass

import numpy as np

from ..seeding import rng_for
from .sample import Boxes, Sample, Sweep
from .sensors import HDL32E_ELEVATIONS, HDL32E_MARGIN

CLASSES = ("car", "truck", "pedestrian", "bicycle", "traffic_cone", "barrier")
# Bumped whenever the generator's output changes, so cached samples are rebuilt.
GENERATOR_VERSION = 4

# ----------------------------------------------------------------------------------------------
# SPEC 4.1 elevation table (radians, beam 0 = top).

_B = HDL32E_ELEVATIONS
RING_BIN_LO = _B - HDL32E_MARGIN
RING_BIN_HI = np.concatenate([[_B[0] + 0.023275], _B[:-1]]) - HDL32E_MARGIN
RING_ELEVATION = (RING_BIN_LO + RING_BIN_HI) / 2  # beam k fires at its bin centre
_RING_HALF = (RING_BIN_HI - RING_BIN_LO) / 2

# ----------------------------------------------------------------------------------------------
# primitive kinds and surface patterns

BOX, CYL = 0, 1
(
    P_PLAIN, P_BODY, P_GLASS, P_CAB, P_CONE, P_STRIPES, P_FOLIAGE, P_FACADE, P_BARK, P_CARGO, P_HEAD,
) = range(11)
# Car lamps on the body's front and rear faces (headlights, tail lights), so a car's heading can
# be told from either end; a person's face is skin, the rest of the head hair.
_HEADLIGHT = np.array([0.97, 0.95, 0.80])
_TAIL_LIGHT = np.array([0.80, 0.04, 0.03])
_HAIR = np.array([0.12, 0.08, 0.05])
SKY, GROUND = -2, -1  # owner ids of rays that hit nothing / the ground

_CAR_COLOURS = np.array(
    [
        [0.86, 0.86, 0.86],
        [0.07, 0.07, 0.08],
        [0.60, 0.62, 0.65],
        [0.34, 0.35, 0.37],
        [0.62, 0.08, 0.07],
        [0.10, 0.20, 0.52],
        [0.05, 0.08, 0.22],
        [0.70, 0.62, 0.46],
        [0.88, 0.70, 0.10],
    ]
)
_TRUCK_COLOURS = np.array(
    [
        [0.90, 0.90, 0.88],
        [0.85, 0.42, 0.08],
        [0.12, 0.25, 0.60],
        [0.65, 0.10, 0.08],
        [0.50, 0.50, 0.52],
    ]
)
_SHIRT_COLOURS = np.array(
    [
        [0.75, 0.10, 0.10],
        [0.15, 0.25, 0.65],
        [0.90, 0.90, 0.88],
        [0.08, 0.08, 0.08],
        [0.92, 0.80, 0.15],
        [0.50, 0.50, 0.50],
        [0.45, 0.28, 0.15],
        [0.90, 0.55, 0.65],
    ]
)
_PANTS_COLOURS = np.array(
    [[0.10, 0.12, 0.25], [0.06, 0.06, 0.06], [0.35, 0.35, 0.37], [0.60, 0.52, 0.38]]
)
_SKIN_COLOURS = np.array(
    [[0.93, 0.76, 0.62], [0.78, 0.57, 0.42], [0.55, 0.38, 0.26], [0.36, 0.24, 0.16]]
)
_FACADE_COLOURS = np.array(
    [
        [0.76, 0.70, 0.58],
        [0.55, 0.27, 0.20],
        [0.60, 0.60, 0.62],
        [0.85, 0.84, 0.80],
        [0.45, 0.40, 0.36],
    ]
)
# Look-alikes: colours no labelled class wears (foliage green, teal, violet).
_LOOKALIKE_COLOURS = np.array([[0.16, 0.42, 0.12], [0.08, 0.52, 0.52], [0.45, 0.20, 0.55]])

# Share of each class among the look-alikes (a third car-sized: one LiDAR beam slices a box and
# a car alike, the full LiDAR and the camera tell them apart).
_LOOKALIKE_SHARE = {
    "car": 0.35,
    "truck": 0.1,
    "pedestrian": 0.15,
    "bicycle": 0.13,
    "traffic_cone": 0.13,
    "barrier": 0.14,
}

# Class-typical sizes (l, w, h) and spreads, close to nuScenes' means.
_SIZE = {
    "car": ((4.6, 1.95, 1.70), (0.35, 0.10, 0.12)),
    "truck": ((7.5, 2.50, 3.00), (1.40, 0.15, 0.35)),
    "pedestrian": ((0.70, 0.65, 1.75), (0.08, 0.07, 0.10)),
    "bicycle": ((1.75, 0.60, 1.70), (0.10, 0.05, 0.08)),
    "traffic_cone": ((0.42, 0.42, 0.80), (0.05, 0.00, 0.12)),
    "barrier": ((2.20, 0.50, 1.00), (0.30, 0.06, 0.10)),
}
# LiDAR reflectivity by class (look-alikes copy the class they mimic).
_REFL = {
    "car": 0.45,
    "truck": 0.5,
    "pedestrian": 0.3,
    "bicycle": 0.35,
    "traffic_cone": 0.85,
    "barrier": 0.6,
}


# ----------------------------------------------------------------------------------------------
# parameters


@dataclass(frozen=True)
class WorldParams:
    """Everything that determines a sample (the cache fingerprint hashes it)."""

    classes: tuple[str, ...]
    bev_range: tuple[float, float, float, float]
    z_range: tuple[float, float]
    seed: int
    num_sweeps: int
    sweep_interval: float
    lidar_height: float
    azimuth_res_deg: float
    max_range: float
    min_range: float
    range_noise: float
    dropout: float
    range_dropout: float
    elevation_jitter: float
    num_cameras: int
    image_hw: tuple[int, int]
    camera_hfov_deg: float
    camera_height: float
    camera_offset: float
    camera_pitch_deg: float
    camera_yaws_deg: tuple[float, ...]
    image_noise: float
    density: float
    lookalikes: float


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


# ----------------------------------------------------------------------------------------------
# the reader


class SyntheticReader:
    """Procedural camera+LiDAR scenes, keys ``synthetic-<split>-<index:06d>``.

    Every argument is a plain value (Hydra instantiates it from ``conf/data/synthetic.yaml``);
    nonsense values raise ValueError naming the config key. Classes outside ``CLASSES`` are
    refused; known classes left out of ``classes`` still appear in the scenes, unlabelled.
    """

    def __init__(
        self,
        classes=CLASSES,
        bev_range=(-32.0, -32.0, 32.0, 32.0),
        z_range=(-5.0, 3.0),
        splits=None,
        seed: int = 0,
        num_sweeps: int = 3,
        sweep_interval: float = 0.225,
        lidar_height: float = 1.84,
        azimuth_res_deg: float = 0.4,
        max_range: float = 70.0,
        min_range: float = 1.0,
        range_noise: float = 0.02,
        dropout: float = 0.02,
        range_dropout: float = 1.5,
        elevation_jitter_deg: float = 0.05,
        num_cameras: int = 4,
        image_hw=(96, 256),
        camera_hfov_deg: float = 100.0,
        camera_height: float = 1.5,
        camera_offset: float = 0.5,
        camera_pitch_deg: float = 0.0,
        camera_yaws_deg=None,
        image_noise: float = 3.0,
        density: float = 1.0,
        lookalikes: float = 10.0,
    ):
        r = "data.reader"
        classes = tuple(str(c) for c in (classes or ()))
        _check(len(classes) > 0, "data.classes must list at least one class")
        bad = [c for c in classes if c not in CLASSES]
        _check(
            not bad,
            f"data.classes: unknown class(es) {bad} for the synthetic data (known: {list(CLASSES)})",
        )
        _check(len(set(classes)) == len(classes), f"data.classes has duplicates: {list(classes)}")
        bev = tuple(_num(v, "data.bev_range") for v in bev_range)
        _check(
            len(bev) == 4 and bev[2] > bev[0] and bev[3] > bev[1],
            f"data.bev_range must be [x_min, y_min, x_max, y_max] with max > min, got {list(bev)}",
        )
        _check(
            bev[0] < 0 < bev[2] and bev[1] < 0 < bev[3],
            f"data.bev_range must contain the ego (0, 0), got {list(bev)}",
        )
        zr = tuple(_num(v, "data.z_range") for v in z_range)
        _check(
            len(zr) == 2 and zr[1] > zr[0],
            f"data.z_range must be [z_min, z_max] with max > min, got {list(zr)}",
        )
        splits = dict(splits if splits is not None else {"train": 400, "val": 100})
        _check(len(splits) > 0, "data.splits must name at least one split")
        self.splits = {}
        for name, n in splits.items():
            _check(
                re.fullmatch(r"[a-z0-9_]+", str(name)) is not None,
                f"data.splits: bad split name {name!r}",
            )
            self.splits[str(name)] = _int(n, f"data.splits.{name}", 1)
        lidar_height = _num(lidar_height, f"{r}.lidar_height")
        _check(lidar_height > 0, f"{r}.lidar_height must be > 0, got {lidar_height}")
        _check(
            zr[0] < -lidar_height < zr[1],
            f"data.z_range {list(zr)} must contain the ground at z = -{lidar_height}",
        )
        max_range = _num(max_range, f"{r}.max_range")
        _check(max_range > 0, f"{r}.max_range must be > 0, got {max_range}")
        min_range = _num(min_range, f"{r}.min_range")
        _check(
            0 <= min_range < max_range, f"{r}.min_range must be in [0, max_range), got {min_range}"
        )
        az = _num(azimuth_res_deg, f"{r}.azimuth_res_deg")
        _check(0 < az <= 10, f"{r}.azimuth_res_deg must be in (0, 10], got {az}")
        interval = _num(sweep_interval, f"{r}.sweep_interval")
        _check(interval >= 0, f"{r}.sweep_interval must be >= 0, got {interval}")
        noise = _num(range_noise, f"{r}.range_noise")
        _check(noise >= 0, f"{r}.range_noise must be >= 0, got {noise}")
        drop = _num(dropout, f"{r}.dropout")
        _check(0 <= drop < 1, f"{r}.dropout must be in [0, 1), got {drop}")
        range_drop = _num(range_dropout, f"{r}.range_dropout")
        _check(range_drop >= 0, f"{r}.range_dropout must be >= 0, got {range_drop}")
        jit = math.radians(_num(elevation_jitter_deg, f"{r}.elevation_jitter_deg"))
        _check(
            0 <= jit <= 0.5 * _RING_HALF.min(),
            f"{r}.elevation_jitter_deg must be in [0, {math.degrees(0.5 * _RING_HALF.min()):.3f}] "
            f"(half a beam bin), got {elevation_jitter_deg}",
        )
        if (
            isinstance(num_cameras, bool)
            or not isinstance(num_cameras, int | np.integer)
            or num_cameras < 1
        ):
            raise ValueError(f"{r}.num_cameras must be >= 1, got {num_cameras!r}")
        ncam = int(num_cameras)
        hw = tuple(image_hw)
        _check(
            len(hw) == 2
            and all(
                isinstance(v, int | np.integer) and not isinstance(v, bool) and v >= 8 for v in hw
            ),
            f"{r}.image_hw must be two integers [H, W], each >= 8, got {list(hw)}",
        )
        hfov = _num(camera_hfov_deg, f"{r}.camera_hfov_deg")
        _check(0 < hfov < 170, f"{r}.camera_hfov_deg must be in (0, 170), got {hfov}")
        cam_h = _num(camera_height, f"{r}.camera_height")
        _check(cam_h > 0, f"{r}.camera_height must be > 0, got {cam_h}")
        cam_off = _num(camera_offset, f"{r}.camera_offset")
        _check(
            0 <= cam_off <= 1.2,
            f"{r}.camera_offset must be in [0, 1.2] m (inside the ego), got {cam_off}",
        )
        pitch = _num(camera_pitch_deg, f"{r}.camera_pitch_deg")
        _check(abs(pitch) < 60, f"{r}.camera_pitch_deg must be in (-60, 60), got {pitch}")
        if camera_yaws_deg is None:
            yaws = tuple(360.0 * i / ncam for i in range(ncam))
        else:
            yaws = tuple(_num(v, f"{r}.camera_yaws_deg") for v in camera_yaws_deg)
            _check(
                len(yaws) == ncam,
                f"{r}.camera_yaws_deg must have num_cameras = {ncam} entries, got {len(yaws)}",
            )
        img_noise = _num(image_noise, f"{r}.image_noise")
        _check(img_noise >= 0, f"{r}.image_noise must be >= 0, got {img_noise}")
        dens = _num(density, f"{r}.density")
        _check(dens > 0, f"{r}.density must be > 0, got {dens}")
        look = _num(lookalikes, f"{r}.lookalikes")
        _check(look >= 0, f"{r}.lookalikes must be >= 0, got {look}")
        self.params = WorldParams(
            classes=classes,
            bev_range=bev,
            z_range=zr,
            seed=_int(seed, "data.reader.seed", 0),
            num_sweeps=_int(num_sweeps, f"{r}.num_sweeps", 1),
            sweep_interval=interval,
            lidar_height=lidar_height,
            azimuth_res_deg=az,
            max_range=max_range,
            min_range=min_range,
            range_noise=noise,
            dropout=drop,
            range_dropout=range_drop,
            elevation_jitter=jit,
            num_cameras=ncam,
            image_hw=(int(hw[0]), int(hw[1])),
            camera_hfov_deg=hfov,
            camera_height=cam_h,
            camera_offset=cam_off,
            camera_pitch_deg=pitch,
            camera_yaws_deg=yaws,
            image_noise=img_noise,
            density=dens,
            lookalikes=look,
        )
        self.classes = list(classes)
        self._fingerprint = None

    # --- Reader protocol ---------------------------------------------------------------------

    def keys(self, split: str) -> list[str]:
        """``synthetic-<split>-000000`` ... in index order; ValueError for an unknown split."""
        if split not in self.splits:
            raise ValueError(
                f"synthetic data has no split {split!r} (data.splits: {sorted(self.splits)})"
            )
        return [f"synthetic-{split}-{i:06d}" for i in range(self.splits[split])]

    def load(self, key: str) -> Sample:
        """The clean sample of ``key`` (identical arrays every time)."""
        return self.render(key).sample

    def fingerprint(self) -> str:
        """Hash of the generator version and every world parameter (split sizes excluded)."""
        if self._fingerprint is None:
            payload = json.dumps(
                {"version": GENERATOR_VERSION, **self.params.__dict__}, sort_keys=True
            )
            self._fingerprint = "synthetic-" + hashlib.sha256(payload.encode()).hexdigest()[:16]
        return self._fingerprint

    # --- extras --------------------------------------------------------------------------------

    def describe(self) -> dict:
        """The world parameters as plain JSON values (written next to the cache)."""
        return {
            "generator_version": GENERATOR_VERSION,
            **json.loads(json.dumps(self.params.__dict__)),
        }

    def render(self, key: str) -> Render:
        """Sample plus the ground-truth id maps (which owner every LiDAR point / pixel shows)."""
        if not isinstance(key, str) or re.fullmatch(r"synthetic-[a-z0-9_]+-\d{6}", key) is None:
            raise KeyError(
                f"not a synthetic sample key: {key!r} (expected e.g. 'synthetic-val-000003')"
            )
        return _render(key, self.params)

    def __repr__(self) -> str:
        return f"SyntheticReader({self.fingerprint()}, splits={self.splits})"


# ----------------------------------------------------------------------------------------------
# scene description


@dataclass
class Render:
    """A sample and what generated it: per-point and per-pixel owner ids (``SKY``, ``GROUND``,
    or an owner index), ``owner_box[o]`` = the box index of owner o (-1 for distractors),
    ``cam_depth`` = ray length (m) of every pixel's hit (inf for sky)."""

    sample: Sample
    point_owner: tuple[np.ndarray, ...]
    cam_owner: np.ndarray
    cam_depth: np.ndarray
    owner_box: np.ndarray
    owner_kind: list[str]


@dataclass
class _Prims:
    center: np.ndarray  # (P, 3) at t = 0
    half: np.ndarray  # (P, 3) half extents; cylinders (r, r, h/2)
    yaw: np.ndarray  # (P,)
    kind: np.ndarray  # (P,) BOX / CYL
    owner: np.ndarray  # (P,)
    color: np.ndarray  # (P, 3) base colour
    color2: np.ndarray  # (P, 3) secondary colour (stripes, glass, windows)
    pattern: np.ndarray  # (P,)
    refl: np.ndarray  # (P,) LiDAR reflectivity
    vel: np.ndarray  # (P, 2) m/s
    n_box: int = 0  # primitives are sorted: boxes [0, n_box), then cylinders

    def at(self, t: float) -> np.ndarray:
        """Centres at time t (moving owners move at constant velocity)."""
        c = self.center.copy()
        c[:, :2] += self.vel * t
        return c


@dataclass
class _Scene:
    prims: _Prims
    owner_box: np.ndarray
    owner_kind: list[str]
    boxes: Boxes
    road_yaw: float
    d_ego: float
    lane_w: float
    n_lanes: int
    sides: dict  # +1 / -1 -> dict(curb, outer, park, beyond, wall)
    ego_speed: float
    ego_yaw_rate: float
    sun: np.ndarray
    sky_horizon: np.ndarray
    sky_zenith: np.ndarray
    ground_palette: np.ndarray  # (8, 3) colours of the _G_* materials
    tex: np.ndarray
    haze: float
    ground_z: float


def _rot2(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


class _Builder:
    """Places owners without overlap (SAT on BEV footprints) and collects their parts."""

    def __init__(self, p: WorldParams, rng: np.random.Generator):
        self.p, self.rng = p, rng
        self.ground_z = -p.lidar_height
        self.parts: list[tuple] = []
        self._fp = np.zeros((256, 6))  # footprints: x, y, half l, half w, yaw, circumradius
        self._n = 0
        self.owner_kind: list[str] = []
        self.owner_box: list[int] = []
        self.box_rows: list[tuple] = []
        # The ego's own footprint (cameras and the sensor live inside it); sweeps move it back.
        self._add_fp(np.array([0.3, 0.0]), np.array([2.6, 1.3]), 0.0)

    # road frame <-> ego frame
    def setup_road(self, road_yaw: float, d_ego: float):
        self.road_yaw, self.d_ego = road_yaw, d_ego
        self.R = _rot2(road_yaw)

    def xy(self, s, d):
        return self.R @ np.array([s, d - self.d_ego])

    def _add_fp(self, c, h, yaw):
        n = self._n
        if n == len(self._fp):
            self._fp = np.concatenate([self._fp, np.zeros_like(self._fp)])
        self._fp[n] = (c[0], c[1], h[0], h[1], yaw, math.hypot(h[0], h[1]))
        self._n = n + 1

    def free(self, c, h, yaw, margin=0.25) -> bool:
        """True when the rectangle (centre, half sizes, yaw) keeps ``margin`` from every footprint
        placed so far (bounding circles first, then the separating-axis test)."""
        fp = self._fp[: self._n]
        r = math.hypot(h[0], h[1]) + margin
        near = np.nonzero((fp[:, 0] - c[0]) ** 2 + (fp[:, 1] - c[1]) ** 2 < (fp[:, 5] + r) ** 2)[0]
        hl, hw = h[0] + margin / 2, h[1] + margin / 2
        ca, sa = math.cos(yaw), math.sin(yaw)
        for i in near:
            x, y, ol, ow, oyaw, _ = fp[i]
            ol, ow = ol + margin / 2, ow + margin / 2
            cb, sb = math.cos(oyaw), math.sin(oyaw)
            dx, dy = x - c[0], y - c[1]
            overlap = True
            for ax, ay in ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb)):
                ra = hl * abs(ax * ca + ay * sa) + hw * abs(-ax * sa + ay * ca)
                rb = ol * abs(ax * cb + ay * sb) + ow * abs(-ax * sb + ay * cb)
                if abs(ax * dx + ay * dy) > ra + rb:
                    overlap = False
                    break
            if overlap:
                return False
        return True

    def inside(self, c, margin=0.3) -> bool:
        x0, y0, x1, y1 = self.p.bev_range
        return x0 + margin <= c[0] <= x1 - margin and y0 + margin <= c[1] <= y1 - margin

    def add_owner(
        self,
        kind: str,
        c,
        size,
        yaw,
        parts,
        vel=(0.0, 0.0),
        attribute: str = "",
        labelled: bool = True,
        check_inside: bool = True,
    ) -> bool:
        """Add one owner (its parts in its box frame) if its footprint is free; True if added."""
        c = np.asarray(c, float)
        size = np.asarray(size, float)
        if labelled and check_inside and not self.inside(c):
            return False
        if not self.free(c, size[:2] / 2, yaw):
            return False
        self._add_fp(c, size[:2] / 2, yaw)
        owner = len(self.owner_kind)
        label = self.p.classes.index(kind) if labelled and kind in self.p.classes else -1
        self.owner_kind.append(kind)
        if label >= 0:
            self.owner_box.append(len(self.box_rows))
            cz = self.ground_z + size[2] / 2
            self.box_rows.append(
                (c[0], c[1], cz, *size, _wrap(yaw), vel[0], vel[1], label, attribute)
            )
        else:
            self.owner_box.append(-1)
        R = _rot2(yaw)
        for off, half, kind_, pattern, col, col2, refl in parts:
            off = np.asarray(off, float)
            pc = np.empty(3)
            pc[:2] = c + R @ off[:2]
            pc[2] = self.ground_z + size[2] / 2 + off[2]
            self.parts.append(
                (
                    pc,
                    np.asarray(half, float),
                    yaw,
                    kind_,
                    owner,
                    np.asarray(col, float),
                    np.asarray(col2, float),
                    pattern,
                    refl,
                    np.asarray(vel, float),
                )
            )
        return True

    def prims(self) -> _Prims:
        parts = sorted(self.parts, key=lambda part: part[3])  # boxes first (stable)
        cols = list(zip(*parts))
        return _Prims(
            center=np.array(cols[0]),
            half=np.array(cols[1]),
            yaw=np.array(cols[2], float),
            kind=np.array(cols[3], np.int64),
            owner=np.array(cols[4], np.int64),
            color=np.clip(np.array(cols[5]), 0, 1),
            color2=np.clip(np.array(cols[6]), 0, 1),
            pattern=np.array(cols[7], np.int64),
            refl=np.array(cols[8], float),
            vel=np.array(cols[9]),
            n_box=sum(1 for part in parts if part[3] == BOX),
        )

    def boxes(self) -> Boxes:
        if not self.box_rows:
            return Boxes.empty()
        rows = list(zip(*self.box_rows))
        f = lambda i: np.array(rows[i], np.float64)  # noqa: E731
        return Boxes(
            center=np.stack([f(0), f(1), f(2)], 1),
            size=np.stack([f(3), f(4), f(5)], 1),
            yaw=f(6),
            velocity=np.stack([f(7), f(8)], 1),
            label=np.array(rows[9], np.int64),
            attribute=np.array(rows[10], dtype="<U32"),
            num_pts=np.zeros(len(rows[0]), np.int64),
        )


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


# --- per-class parts (offsets from the box centre in the box frame; z relative to box centre) --


def _jitter(rng, col, amount=0.06):
    return np.clip(
        col * (1 + rng.uniform(-amount, amount)) + rng.uniform(-amount / 2, amount / 2, 3), 0, 1
    )


def _class_size(rng, kind: str):
    mean, std = _SIZE[kind]
    s = np.asarray(mean) + rng.normal(0, 1, 3) * np.asarray(std)
    s = np.maximum(s, np.asarray(mean) * 0.6)
    if kind == "traffic_cone":
        s[1] = s[0]
    return s


def _parts_for(rng, kind: str, size, rider: bool = True):
    L, W, H = size
    refl = _REFL[kind] * rng.uniform(0.85, 1.15)
    if kind == "car":
        col = _jitter(rng, _CAR_COLOURS[rng.integers(len(_CAR_COLOURS))])
        glass = np.array([0.10, 0.12, 0.15])
        body_h = H * rng.uniform(0.52, 0.6)
        cab_l = L * rng.uniform(0.5, 0.62)
        return [
            (
                (0, 0, -H / 2 + body_h / 2),
                (L / 2, W / 2, body_h / 2),
                BOX,
                P_BODY,
                col,
                col * 0.35,
                refl,
            ),
            (
                (-0.15 * L, 0, -H / 2 + body_h + (H - body_h) / 2),
                (cab_l / 2, W * 0.44, (H - body_h) / 2),
                BOX,
                P_GLASS,
                col,
                glass,
                refl * 0.6,
            ),
        ]
    if kind == "truck":
        col = _jitter(rng, _TRUCK_COLOURS[rng.integers(len(_TRUCK_COLOURS))])
        cargo = _jitter(rng, _TRUCK_COLOURS[rng.integers(len(_TRUCK_COLOURS))])
        cab_l = min(2.2, 0.3 * L)
        cab_h = H * rng.uniform(0.7, 0.85)
        chassis = 0.18 * H
        cargo_l = L - cab_l - 0.15
        dark = np.array([0.08, 0.08, 0.08])
        return [
            (
                (L / 2 - cab_l / 2, 0, -H / 2 + cab_h / 2),
                (cab_l / 2, W / 2, cab_h / 2),
                BOX,
                P_CAB,
                col,
                np.array([0.10, 0.12, 0.15]),
                refl,
            ),
            (
                (-L / 2 + cargo_l / 2, 0, -H / 2 + chassis + (H - chassis) / 2),
                (cargo_l / 2, W / 2, (H - chassis) / 2),
                BOX,
                P_CARGO,
                cargo,
                cargo * 0.8,
                refl,
            ),
            (
                (-L / 2 + cargo_l / 2, 0, -H / 2 + chassis / 2),
                (cargo_l / 2, W * 0.42, chassis / 2),
                BOX,
                P_PLAIN,
                dark,
                dark,
                0.2,
            ),
        ]
    if kind == "pedestrian":
        shirt = _jitter(rng, _SHIRT_COLOURS[rng.integers(len(_SHIRT_COLOURS))])
        pants = _jitter(rng, _PANTS_COLOURS[rng.integers(len(_PANTS_COLOURS))])
        skin = _SKIN_COLOURS[rng.integers(len(_SKIN_COLOURS))]
        leg_h, torso_h = 0.47 * H, 0.38 * H
        head_h = H - leg_h - torso_h
        return [
            (
                (0, 0, -H / 2 + leg_h / 2),
                (L * 0.3, W * 0.36, leg_h / 2),
                BOX,
                P_PLAIN,
                pants,
                pants,
                refl,
            ),
            (
                (0, 0, -H / 2 + leg_h + torso_h / 2),
                (L / 2, W / 2, torso_h / 2),
                BOX,
                P_PLAIN,
                shirt,
                shirt,
                refl,
            ),
            (
                (0, 0, H / 2 - head_h / 2),
                (L * 0.22, W * 0.24, head_h / 2),
                BOX,
                P_HEAD,
                skin,
                _HAIR,
                refl,
            ),
        ]
    if kind == "bicycle":
        frame = _jitter(
            rng,
            np.array([[0.08, 0.08, 0.08], [0.6, 0.1, 0.1], [0.1, 0.2, 0.6], [0.7, 0.7, 0.7]])[
                rng.integers(4)
            ],
        )
        if rider:
            shirt = _jitter(rng, _SHIRT_COLOURS[rng.integers(len(_SHIRT_COLOURS))])
            skin = _SKIN_COLOURS[rng.integers(len(_SKIN_COLOURS))]
            wheel_h = 0.42 * H
            torso_h = 0.4 * H
            head_h = H - wheel_h - torso_h
            return [
                (
                    (0, 0, -H / 2 + wheel_h / 2),
                    (L / 2, 0.1, wheel_h / 2),
                    BOX,
                    P_PLAIN,
                    frame,
                    frame,
                    refl,
                ),
                (
                    (-0.08 * L, 0, -H / 2 + wheel_h + torso_h / 2),
                    (0.2 * L, W / 2, torso_h / 2),
                    BOX,
                    P_PLAIN,
                    shirt,
                    shirt,
                    0.3,
                ),
                (
                    (-0.04 * L, 0, H / 2 - head_h / 2),
                    (0.09 * L, 0.13, head_h / 2),
                    BOX,
                    P_PLAIN,
                    skin,
                    skin,
                    0.3,
                ),
            ]
        bar_h = 0.15
        return [
            (
                (0, 0, -H / 2 + (H - bar_h) / 2),
                (L / 2, 0.1, (H - bar_h) / 2),
                BOX,
                P_PLAIN,
                frame,
                frame,
                refl,
            ),
            (
                (0.38 * L, 0, H / 2 - bar_h / 2),
                (0.05, W / 2, bar_h / 2),
                BOX,
                P_PLAIN,
                frame,
                frame,
                refl,
            ),
        ]
    if kind == "traffic_cone":
        col = _jitter(rng, np.array([0.95, 0.36, 0.05]), 0.04)
        return [
            ((0, 0, 0), (L / 2, L / 2, H / 2), CYL, P_CONE, col, np.array([0.92, 0.92, 0.9]), refl)
        ]
    if kind == "barrier":
        if rng.random() < 0.6:
            return [
                (
                    (0, 0, 0),
                    (L / 2, W / 2, H / 2),
                    BOX,
                    P_STRIPES,
                    _jitter(rng, np.array([0.75, 0.08, 0.06])),
                    np.array([0.92, 0.92, 0.9]),
                    refl,
                )
            ]
        return [
            (
                (0, 0, 0),
                (L / 2, W / 2, H / 2),
                BOX,
                P_STRIPES,
                _jitter(rng, np.array([0.62, 0.62, 0.6])),
                np.array([0.95, 0.75, 0.1]),
                refl,
            )
        ]
    raise ValueError(kind)


def _tree_parts(rng, r: float, h: float):
    """A trunk (cylinder) and, mostly, a foliage crown well above head height."""
    bark = _jitter(rng, np.array([0.33, 0.24, 0.15]))
    parts = [((0, 0, 0), (r, r, h / 2), CYL, P_BARK, bark, bark * 0.6, 0.3)]
    if rng.random() < 0.7:
        crown_w, crown_h = rng.uniform(2.0, 4.0), rng.uniform(1.5, 3.0)
        leaves = _jitter(rng, np.array([0.18, 0.36, 0.12]))
        parts.append(
            (
                (0, 0, h / 2 + crown_h / 2 - 0.3),
                (crown_w / 2, crown_w / 2, crown_h / 2),
                BOX,
                P_FOLIAGE,
                leaves,
                leaves,
                0.25,
            )
        )
    return parts


def _build_scene(key: str, p: WorldParams) -> _Scene:
    rng = rng_for(key, "synthesis.scene", p.seed)
    b = _Builder(p, rng)
    dens = p.density

    lane_w = rng.uniform(3.2, 3.7)
    n_lanes = int(rng.choice([1, 2], p=[0.35, 0.65]))
    road_half = n_lanes * lane_w
    d_ego = -(int(rng.integers(n_lanes)) + 0.5) * lane_w
    road_yaw = rng.uniform(-0.06, 0.06)
    b.setup_road(road_yaw, d_ego)
    ego_speed = 0.0 if rng.random() < 0.2 else rng.uniform(3.0, 13.0)
    ego_yaw_rate = rng.normal(0, 0.03)

    sides = {}
    for side in (1, -1):
        park = 2.4 if rng.random() < 0.6 else 0.0
        curb = road_half + park
        outer = curb + rng.uniform(2.0, 4.0)
        beyond = str(rng.choice(["buildings", "lot", "grass"], p=[0.5, 0.25, 0.25]))
        sides[side] = {
            "park": park,
            "curb": curb,
            "outer": outer,
            "beyond": beyond,
            "far": outer
            + (rng.uniform(0.5, 4.0) if beyond == "buildings" else rng.uniform(14, 24)),
        }

    def along(d_road):
        return road_yaw if d_road < 0 else road_yaw + np.pi  # traffic direction of that side

    # --- infrastructure: buildings, walls, poles, trunks (unlabelled) --------------------------
    for side, sd in sides.items():
        if sd["beyond"] == "buildings":
            s = rng.uniform(-80, -60)
            while s < 80:
                length = rng.uniform(8, 30)
                depth, height = rng.uniform(8, 20), rng.uniform(4, 18)
                d = side * (sd["far"] + depth / 2)
                col = _jitter(rng, _FACADE_COLOURS[rng.integers(len(_FACADE_COLOURS))])
                glass = np.array([0.15, 0.2, 0.28]) * rng.uniform(0.7, 1.3)
                b.add_owner(
                    "building",
                    b.xy(s + length / 2, d),
                    (length, depth, height),
                    road_yaw,
                    [
                        (
                            (0, 0, 0),
                            (length / 2, depth / 2, height / 2),
                            BOX,
                            P_FACADE,
                            col,
                            glass,
                            0.35,
                        )
                    ],
                    labelled=False,
                )
                s += length + (rng.uniform(0, 3) if rng.random() < 0.7 else rng.uniform(6, 14))
        else:
            # a wall at the far edge of the lot / grass, with gaps
            s = rng.uniform(-70, -50)
            while s < 70:
                length, height = rng.uniform(10, 40), rng.uniform(1.2, 3.0)
                if rng.random() < 0.75:
                    col = _jitter(rng, np.array([0.58, 0.57, 0.54]))
                    b.add_owner(
                        "wall",
                        b.xy(s + length / 2, side * sd["far"]),
                        (length, 0.3, height),
                        road_yaw,
                        [((0, 0, 0), (length / 2, 0.15, height / 2), BOX, P_PLAIN, col, col, 0.4)],
                        labelled=False,
                    )
                s += length + rng.uniform(3, 10)
        # poles and tree trunks along the sidewalk's outer edge
        s = rng.uniform(-60, -45)
        while s < 60:
            d = side * (sd["outer"] - 0.5)
            if rng.random() < 0.5:
                r, h = rng.uniform(0.08, 0.16), rng.uniform(4.5, 8.0)
                col = _jitter(rng, np.array([0.45, 0.45, 0.48]))
                b.add_owner(
                    "pole",
                    b.xy(s, d),
                    (2 * r, 2 * r, h),
                    0.0,
                    [((0, 0, 0), (r, r, h / 2), CYL, P_PLAIN, col, col, 0.5)],
                    labelled=False,
                )
            else:
                r, h = rng.uniform(0.12, 0.3), rng.uniform(3.6, 5.5)
                b.add_owner(
                    "trunk",
                    b.xy(s, d),
                    (2 * r, 2 * r, h),
                    0.0,
                    _tree_parts(rng, r, h),
                    labelled=False,
                )
            s += rng.uniform(8, 22)
        if sd["beyond"] == "grass":
            for _ in range(rng.poisson(6)):
                r, h = rng.uniform(0.15, 0.4), rng.uniform(3.6, 5.5)
                d = side * rng.uniform(sd["outer"] + 1, sd["far"] - 1)
                b.add_owner(
                    "trunk",
                    b.xy(rng.uniform(-45, 45), d),
                    (2 * r, 2 * r, h),
                    0.0,
                    _tree_parts(rng, r, h),
                    labelled=False,
                )

    def place(
        kind, s, d, yaw, vel=(0.0, 0.0), attribute="", rider=True, tries=1, jitter=(0.0, 0.0)
    ):
        for _ in range(tries):
            ss = s + rng.uniform(-jitter[0], jitter[0])
            dd = d + rng.uniform(-jitter[1], jitter[1])
            size = _class_size(rng, kind)
            if kind == "bicycle" and not rider:
                size[2] = rng.uniform(1.0, 1.2)
            if b.add_owner(
                kind, b.xy(ss, dd), size, yaw, _parts_for(rng, kind, size, rider), vel, attribute
            ):
                return size
        return None

    def vel_of(yaw, speed):
        return (speed * np.cos(yaw), speed * np.sin(yaw))

    # --- construction zone: cones in a row, barriers ----------------------------------------
    if rng.random() < 0.4 * min(dens, 2):
        side = int(rng.choice([1, -1]))
        lane_edge = side * (road_half - rng.uniform(0.3, lane_w - 0.3))
        s0 = rng.uniform(-30, 15)
        for i in range(int(rng.integers(4, 9))):
            place("traffic_cone", s0 + i * rng.uniform(1.8, 3.2), lane_edge, 0.0, attribute="")
        if rng.random() < 0.7:
            sb = s0 + rng.uniform(-2, 6)
            for _ in range(int(rng.integers(2, 6))):
                size = place(
                    "barrier",
                    sb,
                    lane_edge + side * 1.2,
                    road_yaw + rng.normal(0, 0.05),
                    attribute="",
                )
                sb += (size[0] if size is not None else 2.2) + rng.uniform(0.2, 1.5)

    # --- vehicles in lanes (moving) and parked --------------------------------------------------
    for lane in range(-n_lanes, n_lanes):
        d = (lane + 0.5) * lane_w
        yaw_l = along(d)
        lane_speed = rng.uniform(4, 14)
        s = rng.uniform(-45, -30)
        while s < 45:
            kind = "truck" if rng.random() < 0.12 else "car"
            yaw = yaw_l + rng.normal(0, 0.03)
            speed = max(1.0, lane_speed + rng.normal(0, 1.0))
            size = place(
                kind, s, d + rng.normal(0, 0.25), yaw, vel_of(yaw, speed), "vehicle.moving"
            )
            s += (size[0] if size is not None else 4.5) + rng.uniform(10, 45) / dens
    for side, sd in sides.items():
        if sd["park"] > 0:
            d = side * (road_half + sd["park"] / 2)
            s = rng.uniform(-40, -32)
            while s < 40:
                if rng.random() < 0.3 * min(dens, 3):
                    kind = "truck" if rng.random() < 0.1 else "car"
                    yaw = (
                        along(side * -1.0)
                        + rng.normal(0, 0.04)
                        + (np.pi if rng.random() < 0.15 else 0.0)
                    )
                    size = place(kind, s, d + rng.normal(0, 0.15), yaw, attribute="vehicle.parked")
                    s += (size[0] if size is not None else 4.5) + rng.uniform(0.8, 3.0)
                elif rng.random() < 0.15:
                    place(
                        "bicycle",
                        s,
                        d + side * 0.6,
                        road_yaw + rng.normal(0, 0.3),
                        attribute="cycle.without_rider",
                        rider=False,
                    )
                    s += 2.5
                else:
                    s += rng.uniform(3, 8)
        if sd["beyond"] == "lot":
            # rows of stalls perpendicular to the road
            for row_d in np.arange(sd["outer"] + 3.0, sd["far"] - 2.5, 6.0)[:2]:
                s = rng.uniform(-36, -30)
                while s < 36:
                    if rng.random() < 0.12 * min(dens, 8):
                        yaw = road_yaw + np.pi / 2 * rng.choice([1, -1]) + rng.normal(0, 0.04)
                        place("car", s, side * row_d, yaw, attribute="vehicle.parked")
                    s += rng.uniform(2.6, 2.9)

    # --- cyclists, pedestrians -----------------------------------------------------------------
    for _ in range(rng.poisson(1.0 * dens)):
        side = int(rng.choice([1, -1]))
        d = side * (road_half - 0.7)
        yaw = along(d) + rng.normal(0, 0.05)
        moving = rng.random() < 0.8
        place(
            "bicycle",
            rng.uniform(-32, 32),
            d,
            yaw,
            vel_of(yaw, rng.uniform(2, 6) if moving else 0.0),
            "cycle.with_rider",
            rider=True,
            tries=3,
            jitter=(3, 0.2),
        )
    for side, sd in sides.items():
        for _ in range(rng.poisson(2.5 * dens)):
            d = side * rng.uniform(sd["curb"] + 0.5, sd["outer"] - 0.5)
            if rng.random() < 0.65:
                yaw = road_yaw + (0 if rng.random() < 0.5 else np.pi) + rng.normal(0, 0.1)
                place(
                    "pedestrian",
                    rng.uniform(-32, 32),
                    d,
                    yaw,
                    vel_of(yaw, rng.uniform(0.7, 1.8)),
                    "pedestrian.moving",
                    tries=3,
                    jitter=(2, 0.3),
                )
            else:
                place(
                    "pedestrian",
                    rng.uniform(-32, 32),
                    d,
                    rng.uniform(-np.pi, np.pi),
                    attribute="pedestrian.standing",
                    tries=3,
                    jitter=(2, 0.3),
                )
        if rng.random() < 0.3:
            place(
                "bicycle",
                rng.uniform(-32, 32),
                side * (sd["outer"] - 1.2),
                road_yaw + np.pi / 2 + rng.normal(0, 0.2),
                attribute="cycle.without_rider",
                rider=False,
                tries=3,
                jitter=(3, 0.2),
            )
        if sd["beyond"] in ("lot", "grass"):
            for _ in range(rng.poisson(1.5 * dens)):
                yaw = rng.uniform(-np.pi, np.pi)
                moving = rng.random() < 0.6
                place(
                    "pedestrian",
                    rng.uniform(-32, 32),
                    side * rng.uniform(sd["outer"] + 1, sd["far"] - 1),
                    yaw,
                    vel_of(yaw, rng.uniform(0.6, 1.6) if moving else 0.0),
                    "pedestrian.moving" if moving else "pedestrian.standing",
                    tries=3,
                )
    for _ in range(rng.poisson(0.6 * dens)):  # crossing the road
        yaw = road_yaw + np.pi / 2 * rng.choice([1, -1]) + rng.normal(0, 0.1)
        place(
            "pedestrian",
            rng.uniform(-30, 30),
            rng.uniform(-road_half, road_half),
            yaw,
            vel_of(yaw, rng.uniform(0.8, 1.6)),
            "pedestrian.moving",
            tries=3,
        )

    # --- scattered cones and barriers on road edges / sidewalks ------------------------------
    for _ in range(rng.poisson(1.2 * dens)):
        side = int(rng.choice([1, -1]))
        place(
            "traffic_cone",
            rng.uniform(-32, 32),
            side * (sides[side]["curb"] + rng.uniform(0.3, 1.0)),
            0.0,
            tries=3,
        )
    for _ in range(rng.poisson(0.8 * dens)):
        side = int(rng.choice([1, -1]))
        place(
            "barrier",
            rng.uniform(-32, 32),
            side * (sides[side]["curb"] + 0.4),
            road_yaw + rng.normal(0, 0.05),
            tries=3,
        )

    # --- look-alikes: class-sized boxes that no class looks like in the image ---------------
    # Every class has look-alikes, placed where that class stands, so only the image tells a
    # far, sparsely hit object from its look-alike.
    n_look = rng.poisson(p.lookalikes) if p.lookalikes > 0 else 0
    for _ in range(n_look):
        mimic = str(rng.choice(list(_LOOKALIKE_SHARE), p=list(_LOOKALIKE_SHARE.values())))
        side = int(rng.choice([1, -1]))
        sd = sides[side]
        size = _class_size(rng, mimic)
        yaw_spread = 0.05  # along the road; sidewalk look-alikes stand less neatly
        if mimic in ("car", "truck"):
            d = side * (
                road_half + sd["park"] / 2
                if sd["park"] > 0
                else rng.uniform(sd["curb"] + 1.2, sd["far"] - 1.5)
            )
        elif mimic in ("traffic_cone", "barrier"):
            d = side * (sd["curb"] + rng.uniform(0.3, 1.0))
        elif mimic == "bicycle" and rng.random() < 0.5:
            d = side * (road_half - 0.7)
        else:
            d = side * rng.uniform(sd["curb"] + 0.5, sd["outer"] - 0.4)
            yaw_spread = 0.1
        yaw = road_yaw + rng.normal(0, yaw_spread)
        ci = int(rng.integers(len(_LOOKALIKE_COLOURS)))
        col = _jitter(rng, _LOOKALIKE_COLOURS[ci])
        pattern = P_FOLIAGE if ci == 0 else P_PLAIN
        for _t in range(3):
            c = b.xy(rng.uniform(-32, 32), d)
            if b.inside(c, 0.0) and b.add_owner(
                f"lookalike_{mimic}",
                c,
                size,
                yaw,
                [
                    (
                        (0, 0, 0),
                        tuple(size / 2),
                        BOX,
                        pattern,
                        col,
                        col * 0.7,
                        _REFL[mimic] * rng.uniform(0.85, 1.15),
                    )
                ],
                labelled=False,
            ):
                break

    prims = b.prims()
    sun_el, sun_az = rng.uniform(0.4, 1.2), rng.uniform(-np.pi, np.pi)
    sun = np.array(
        [np.cos(sun_el) * np.cos(sun_az), np.cos(sun_el) * np.sin(sun_az), np.sin(sun_el)]
    )
    tex = rng.uniform(-1, 1, (256, 256))
    coarse = rng.uniform(-1, 1, (32, 32))
    tex = 0.5 * tex + 0.5 * np.kron(coarse, np.ones((8, 8)))
    return _Scene(
        prims=prims,
        owner_box=np.array(b.owner_box, np.int64),
        owner_kind=b.owner_kind,
        boxes=b.boxes(),
        road_yaw=road_yaw,
        d_ego=d_ego,
        lane_w=lane_w,
        n_lanes=n_lanes,
        sides=sides,
        ego_speed=ego_speed,
        ego_yaw_rate=ego_yaw_rate,
        sun=sun,
        sky_horizon=np.clip(np.array([0.78, 0.84, 0.90]) + rng.uniform(-0.06, 0.06, 3), 0, 1),
        sky_zenith=np.clip(np.array([0.35, 0.55, 0.86]) + rng.uniform(-0.08, 0.08, 3), 0, 1),
        ground_palette=_ground_palette(rng),
        tex=tex,
        haze=rng.uniform(120, 260),
        ground_z=-p.lidar_height,
    )


# ----------------------------------------------------------------------------------------------
# ray casting


def _ground_palette(rng):
    asphalt = np.array([0.24, 0.24, 0.25]) * rng.uniform(0.8, 1.2)
    return np.array(
        [
            asphalt,
            asphalt * 1.1,
            [0.55, 0.53, 0.50],
            np.array([0.26, 0.42, 0.15]) * rng.uniform(0.85, 1.15),
            [0.62, 0.60, 0.57],
            [0.72, 0.72, 0.72],
            [0.88, 0.88, 0.86],
            [0.90, 0.72, 0.20],
        ]
    )


def _ragged_rects(r0, nr, c0, nc):
    """Concatenated (prim, row, col) of per-primitive rectangles rows r0..r0+nr, cols c0..c0+nc."""
    n = nr * nc
    total = int(n.sum())
    prim = np.repeat(np.arange(len(n)), n)
    local = np.arange(total) - np.repeat(np.cumsum(n) - n, n)
    ncp = nc[prim]
    return prim, r0[prim] + local // ncp, c0[prim] + local % ncp


def _pair_rays(prims: _Prims, centers, origin, dirs, pair_ray, pair_prim):
    """Per (ray, primitive) pair: ray origin and direction components in the primitive's frame."""
    c, s = np.cos(prims.yaw), np.sin(prims.yaw)
    rx, ry, rz = origin[0] - centers[:, 0], origin[1] - centers[:, 1], origin[2] - centers[:, 2]
    ox, oy, oz = (c * rx + s * ry)[pair_prim], (c * ry - s * rx)[pair_prim], rz[pair_prim]
    dx, dy, dz = dirs[0][pair_ray], dirs[1][pair_ray], dirs[2][pair_ray]
    cp, sp = c[pair_prim], s[pair_prim]
    return (ox, oy, oz), (cp * dx + sp * dy, cp * dy - sp * dx, dz)


_EPS = 1e-6


def _t_box(o, d, h):
    """Slab test: ray parameter of the entry point, inf on a miss (or a ray starting inside)."""
    tnear = np.full(len(o[0]), -np.inf)
    tfar = np.full(len(o[0]), np.inf)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for a in range(3):
            inv = 1.0 / d[a]
            t1 = (-h[a] - o[a]) * inv
            t2 = (h[a] - o[a]) * inv
            np.maximum(tnear, np.minimum(t1, t2), out=tnear)
            np.minimum(tfar, np.maximum(t1, t2), out=tfar)
    return np.where((tnear <= tfar) & (tnear > _EPS), tnear, np.inf)


def _t_cyl(o, d, h):
    """Vertical capped cylinder (radius h[0], half height h[2]): first hit, inf on a miss."""
    r, hz = h[0], h[2]
    a = d[0] ** 2 + d[1] ** 2
    bq = o[0] * d[0] + o[1] * d[1]
    cq = o[0] ** 2 + o[1] ** 2 - r**2
    disc = bq**2 - a * cq
    with np.errstate(invalid="ignore", divide="ignore"):
        ts = (-bq - np.sqrt(np.maximum(disc, 0))) / a
        side = (disc >= 0) & (a > 1e-12) & (ts > _EPS) & (np.abs(o[2] + ts * d[2]) <= hz) & (cq > 0)
        tc = (np.where(o[2] > 0, hz, -hz) - o[2]) / d[2]
        cap = (
            (np.abs(o[2]) > hz)
            & (tc > _EPS)
            & ((o[0] + tc * d[0]) ** 2 + (o[1] + tc * d[1]) ** 2 <= r**2)
        )
    return np.minimum(np.where(side, ts, np.inf), np.where(cap, tc, np.inf))


def _normals(local, half, kind):
    """Local outward normal at a hit point: the face whose normalised coordinate is largest."""
    n = np.zeros_like(local)
    q = np.abs(local) / half
    box = kind == BOX
    ax = q.argmax(1)
    rows = np.nonzero(box)[0]
    n[rows, ax[rows]] = np.sign(local[rows, ax[rows]])
    rows = np.nonzero(~box)[0]
    if len(rows):
        rho = np.hypot(local[rows, 0], local[rows, 1])
        cap = q[rows, 2] >= rho / half[rows, 0]
        n[rows, 0] = np.where(cap, 0, local[rows, 0] / np.maximum(rho, 1e-9))
        n[rows, 1] = np.where(cap, 0, local[rows, 1] / np.maximum(rho, 1e-9))
        n[rows, 2] = np.where(cap, np.sign(local[rows, 2]), 0)
    return n


def _nearest(t_pair, pair_ray, n_rays):
    """Per ray: smallest t over its pairs and the index of the pair that gave it (-1 if none)."""
    best = np.full(n_rays, np.inf)
    np.minimum.at(best, pair_ray, t_pair)
    win = np.nonzero(np.isfinite(t_pair) & (t_pair == best[pair_ray]))[0]
    rays, first = np.unique(pair_ray[win], return_index=True)
    which = np.full(n_rays, -1, np.int64)
    which[rays] = win[first]
    return best, which


@dataclass
class _Hits:
    """Nearest hit per ray: t (inf = nothing), obj mask, and for object hits (in ray order of
    ``obj``): primitive, local hit point and local normal."""

    t: np.ndarray
    obj: np.ndarray
    prim: np.ndarray
    local: np.ndarray
    normal: np.ndarray


def _cast(prims: _Prims, centers, origin, dirs, pair_ray, pair_prim, ground_z) -> _Hits:
    """Nearest hit per ray among the candidate pairs (sorted by primitive) and the ground plane."""
    n = len(dirs[0])
    o, d = _pair_rays(prims, centers, origin, dirs, pair_ray, pair_prim)
    split = int(np.searchsorted(pair_prim, prims.n_box))  # boxes come first
    half = prims.half
    t_pair = np.empty(len(pair_ray))
    pb = pair_prim[:split]
    t_pair[:split] = _t_box(
        [a[:split] for a in o], [a[:split] for a in d], [half[pb, k] for k in range(3)]
    )
    if split < len(pair_ray):
        pc = pair_prim[split:]
        t_pair[split:] = _t_cyl(
            [a[split:] for a in o], [a[split:] for a in d], [half[pc, k] for k in range(3)]
        )
    t_obj, which = _nearest(t_pair, pair_ray, n)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(dirs[2] < -1e-9, (ground_z - origin[2]) / dirs[2], np.inf)
    obj = t_obj < t_ground
    t = np.where(obj, t_obj, t_ground)
    sel = which[obj]
    tt = t_obj[obj]
    local = np.stack([o[k][sel] + tt * d[k][sel] for k in range(3)], 1)
    prim = pair_prim[sel]
    return _Hits(t, obj, prim, local, _normals(local, half[prim], prims.kind[prim]))


_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
_EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1])


def _corners(prims: _Prims, centers):
    """(P, 8, 3) corners of every primitive's bounding box at the given centres."""
    c, s = np.cos(prims.yaw), np.sin(prims.yaw)
    loc = _CORNERS[None] * prims.half[:, None, :]
    out = np.empty_like(loc)
    out[..., 0] = c[:, None] * loc[..., 0] - s[:, None] * loc[..., 1]
    out[..., 1] = s[:, None] * loc[..., 0] + c[:, None] * loc[..., 1]
    out[..., 2] = loc[..., 2]
    return out + centers[:, None, :]


# ----------------------------------------------------------------------------------------------
# ground and surface appearance


# ground materials: colour, LiDAR reflectivity, texture amplitude
_G_ROAD, _G_LOT, _G_PAVING, _G_GRASS, _G_WALK, _G_CURB, _G_WHITE, _G_YELLOW = range(8)
_G_REFL = np.array([0.08, 0.10, 0.22, 0.15, 0.25, 0.30, 0.60, 0.60])
_G_TEX = np.array([0.15, 0.12, 0.18, 0.30, 0.08, 0.05, 0.03, 0.03])


def _fmod(x, m: float):
    """x mod m for floats (faster than np.remainder, same result up to rounding)."""
    return x - m * np.floor(x * (1.0 / m))


def _ground_material(scene: _Scene, x, y):
    """Colour (N, 3) and LiDAR reflectivity (N,) of the ground at ego-frame (x, y)."""
    c, s = np.cos(scene.road_yaw), np.sin(scene.road_yaw)
    sa = c * x + s * y  # along the road
    d = -s * x + c * y + scene.d_ego  # across, 0 = road centre
    ad = np.abs(d)
    left = d >= 0
    L, R = scene.sides[1], scene.sides[-1]
    curb = np.where(left, L["curb"], R["curb"])
    outer = np.where(left, L["outer"], R["outer"])
    beyond = np.where(left, _G_BEYOND[L["beyond"]], _G_BEYOND[R["beyond"]])
    road_half = scene.n_lanes * scene.lane_w
    mat = np.where(ad < curb, _G_ROAD, np.where(ad < outer, _G_WALK, beyond))
    mat[(ad >= curb) & (ad < curb + 0.25)] = _G_CURB
    lot = mat == _G_LOT
    across = _fmod(ad - outer, 6.0)
    mat[lot & (np.abs(_fmod(sa, 2.75) - 1.375) < 0.06) & (across > 0.5) & (across < 5.5)] = _G_WHITE
    road = ad < curb
    # lane marks: solid edge lines, dashed lane boundaries, a yellow centre line
    white = np.abs(ad - (road_half - 0.25)) < 0.08
    for k in range(1, scene.n_lanes):
        white |= (np.abs(ad - k * scene.lane_w) < 0.07) & (_fmod(sa, 9.0) < 3.0)
    mat[road & white] = _G_WHITE
    mat[road & (np.abs(ad - 0.12) < 0.06)] = _G_YELLOW
    tex = scene.tex[np.floor(sa * 4).astype(np.int64) & 255, np.floor(d * 4).astype(np.int64) & 255]
    mult = 1 + _G_TEX[mat] * tex
    walk = mat == _G_WALK
    tile = (np.abs(_fmod(sa, 1.0) - 0.5) > 0.47) | (np.abs(_fmod(ad - curb, 1.0) - 0.5) > 0.47)
    mult[walk & tile] *= 0.8
    return scene.ground_palette[mat] * mult[:, None], _G_REFL[mat]


_G_BEYOND = {"buildings": _G_PAVING, "lot": _G_LOT, "grass": _G_GRASS}


def _shade_objects(scene: _Scene, prim, local, normal_l):
    """Base surface colour of object hits from the primitive's pattern and local coordinates."""
    P = scene.prims
    base, c2, pat, half = P.color[prim], P.color2[prim], P.pattern[prim], P.half[prim]
    front = np.abs(normal_l[:, 0]) > 0.5
    top = normal_l[:, 2] > 0.5
    along = np.where(front, local[:, 1], local[:, 0])
    along_half = np.where(front, half[:, 1], half[:, 0])
    hz = (local[:, 2] / half[:, 2] + 1) / 2
    zabs = local[:, 2] + half[:, 2]
    tex = scene.tex[
        (np.floor(along * 20).astype(np.int64)) & 255, (np.floor(zabs * 20).astype(np.int64)) & 255
    ]
    col = base * (1 + 0.05 * tex[:, None])
    m = pat == P_BODY
    col[m & (hz < 0.3)] = c2[m & (hz < 0.3)]
    lamp = m & front & (hz > 0.5) & (hz < 0.8) & (np.abs(along) > 0.55 * along_half)
    col[lamp & (normal_l[:, 0] > 0)] = _HEADLIGHT
    col[lamp & (normal_l[:, 0] < 0)] = _TAIL_LIGHT
    m = (pat == P_HEAD) & ~(front & (normal_l[:, 0] > 0) & (hz < 0.8))
    col[m] = c2[m]
    m = (pat == P_GLASS) & ~top & (np.abs(along) < 0.82 * along_half) & (hz > 0.12)
    col[m] = c2[m] + 0.12 * hz[m, None]
    m = (pat == P_CAB) & ~top & (hz > 0.55) & (np.abs(along) < 0.85 * along_half)
    col[m] = c2[m] + 0.1 * hz[m, None]
    m = (pat == P_CONE) & (((hz > 0.45) & (hz < 0.62)) | ((hz > 0.75) & (hz < 0.85)))
    col[m] = c2[m]
    m = (pat == P_STRIPES) & ~top & (_fmod(along * 2.5 + zabs * 2.5, 1.0) < 0.5)
    col[m] = c2[m]
    m = pat == P_FOLIAGE
    col[m] = base[m] * (0.7 + 0.45 * tex[m, None]) + 0.06 * np.abs(tex[m, None])
    m = (
        (pat == P_FACADE)
        & ~top
        & (zabs > 1.0)
        & (_fmod(along, 3.2) > 0.9)
        & (_fmod(zabs, 3.2) > 1.0)
        & (_fmod(zabs, 3.2) < 2.4)
    )
    col[m] = c2[m] * (1 + 0.2 * tex[m, None])
    m = pat == P_BARK
    col[m] = base[m] * (
        0.8 + 0.25 * scene.tex[(np.floor(along[m] * 30).astype(np.int64)) & 255, 7][:, None]
    )
    m = (pat == P_CARGO) & ~top & (_fmod(along, 0.6) < 0.06)
    col[m] = c2[m]
    return np.clip(col, 0, 1)


# ----------------------------------------------------------------------------------------------
# sensors


def _ego_pose(scene: _Scene, t: float):
    """Ego position (x, y) and yaw at time t in the keyframe frame (constant speed and yaw rate)."""
    w, v = scene.ego_yaw_rate, scene.ego_speed
    yaw = w * t
    if abs(w) < 1e-9:
        return np.array([v * t, 0.0]), yaw
    return np.array([v * np.sin(w * t) / w, v * (1 - np.cos(w * t)) / w]), yaw


def _lidar_sweep(scene: _Scene, p: WorldParams, t: float, rng):
    """One instantaneous revolution at time t: (points (N, 5) sensor frame, owner (N,), sensor2key)."""
    pos, yaw = _ego_pose(scene, t)
    origin = np.array([pos[0], pos[1], 0.0])
    n_az = int(round(360.0 / p.azimuth_res_deg))
    step = 2 * np.pi / n_az
    phase = rng.uniform(0, step)
    az = phase + step * np.arange(n_az)
    jitter = rng.random((32, n_az), np.float32) * np.float32(2 * p.elevation_jitter)
    el = (RING_ELEVATION[:, None] + (jitter - np.float32(p.elevation_jitter))).ravel()
    ce, se = np.cos(el), np.sin(el)
    d_s = (ce * np.tile(np.cos(az), 32), ce * np.tile(np.sin(az), 32), se)  # sensor frame
    cy, sy = np.cos(yaw), np.sin(yaw)
    dirs = (cy * d_s[0] - sy * d_s[1], sy * d_s[0] + cy * d_s[1], d_s[2])

    prims = scene.prims
    centers = prims.at(t)
    # candidate columns from the footprint corners' azimuths, rows from the elevation bounds
    corners = _corners(prims, centers)
    rel = corners[:, ::2, :2] - origin[None, None, :2]  # the 4 footprint corners
    ang = np.arctan2(rel[..., 1], rel[..., 0]) - yaw
    mid = np.arctan2(centers[:, 1] - origin[1], centers[:, 0] - origin[0]) - yaw
    drel = _wrap(ang - mid[:, None])
    a0, a1 = mid + drel.min(1), mid + drel.max(1)
    cc, ss = np.cos(prims.yaw), np.sin(prims.yaw)
    ox, oy = origin[0] - centers[:, 0], origin[1] - centers[:, 1]
    lx, ly = np.abs(cc * ox + ss * oy), np.abs(-ss * ox + cc * oy)
    dmin = np.hypot(np.maximum(lx - prims.half[:, 0], 0), np.maximum(ly - prims.half[:, 1], 0))
    dmax = np.hypot(lx + prims.half[:, 0], ly + prims.half[:, 1])
    ztop = centers[:, 2] + prims.half[:, 2]
    zbot = centers[:, 2] - prims.half[:, 2]
    el_hi = np.arctan2(ztop, np.where(ztop > 0, dmin, dmax))
    el_lo = np.arctan2(zbot, np.where(zbot < 0, dmin, dmax))
    jit = p.elevation_jitter + 1e-9
    neg = -RING_ELEVATION  # ascending
    r0 = np.searchsorted(neg, -(el_hi + jit), "left")
    r1 = np.searchsorted(neg, -(el_lo - jit), "right")
    c0 = np.ceil((a0 - phase) / step).astype(np.int64) - 1
    c1 = np.floor((a1 - phase) / step).astype(np.int64) + 1
    nc = np.minimum(c1 - c0 + 1, n_az)
    nc[dmin <= 1e-6] = n_az  # the sensor above / inside a footprint: every column
    nr = np.maximum(r1 - r0, 0)
    ok = (dmin < p.max_range) & (nr > 0)
    nr, nc = np.where(ok, nr, 0), np.where(ok, nc, 0)
    pair_prim, row, col = _ragged_rects(r0, nr, c0, nc)
    pair_ray = row * n_az + (col % n_az)
    hits = _cast(prims, centers, origin, dirs, pair_ray, pair_prim, scene.ground_z)
    t_hit, obj = hits.t, hits.obj
    n = len(t_hit)

    # reflectivity and incidence of every hit (objects: primitive; ground: its material)
    refl = np.zeros(n)
    cos_inc = np.abs(dirs[2]).copy()
    refl[obj] = prims.refl[hits.prim]
    yaw_p = prims.yaw[hits.prim]
    nl = hits.normal
    cos_inc[obj] = np.abs(
        (np.cos(yaw_p) * nl[:, 0] - np.sin(yaw_p) * nl[:, 1]) * dirs[0][obj]
        + (np.sin(yaw_p) * nl[:, 0] + np.cos(yaw_p) * nl[:, 1]) * dirs[1][obj]
        + nl[:, 2] * dirs[2][obj]
    )
    ground = ~obj & (t_hit <= p.max_range)
    gx = origin[0] + t_hit[ground] * dirs[0][ground]
    gy = origin[1] + t_hit[ground] * dirs[1][ground]
    refl[ground] = _ground_material(scene, gx, gy)[1]
    # range noise along the ray keeps each point's elevation; dropouts rise with range
    r = (
        t_hit + p.range_noise * rng.standard_normal(n, np.float32)
        if p.range_noise > 0
        else t_hit.copy()
    )
    with np.errstate(invalid="ignore"):
        p_drop = p.dropout + p.range_dropout * (1 - refl) * np.clip(t_hit / p.max_range, 0, 1) ** 2
    u = rng.random(n)
    keep = (t_hit <= p.max_range) & (r >= p.min_range) & (u >= p_drop)
    intensity = np.clip(
        np.round(255 * refl * (0.25 + 0.75 * cos_inc) + 7.0 * (rng.random(n, np.float32) - 0.5)),
        0,
        255,
    )
    owner = np.full(n, GROUND, np.int64)
    owner[obj] = prims.owner[hits.prim]
    idx = np.nonzero(keep)[0]
    pts = np.empty((len(idx), 5), np.float32)
    for k in range(3):
        pts[:, k] = r[idx] * d_s[k][idx]
    pts[:, 3] = intensity[idx]
    pts[:, 4] = idx // n_az  # ring: rays are laid out ring-major
    s2k = np.eye(4)
    s2k[:2, :2] = _rot2(yaw)
    s2k[:2, 3] = pos
    return pts, owner[idx], s2k


def camera_calibration(p: WorldParams):
    """True intrinsics (C, 3, 3) and extrinsics lidar2cam (C, 4, 4) of the configured rig.

    Pixel convention: integer pixel coordinates are pixel centres (as in OpenCV), so the
    principal point of a centred camera is ((W - 1) / 2, (H - 1) / 2).
    """
    H, W = p.image_hw
    f = (W / 2) / np.tan(np.radians(p.camera_hfov_deg) / 2)
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])
    Ks, l2c = [], []
    pitch = np.radians(p.camera_pitch_deg)
    for yaw_deg in p.camera_yaws_deg:
        yaw = np.radians(yaw_deg)
        fwd = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), -np.sin(pitch)])
        right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
        down = np.cross(fwd, right)
        R_c2l = np.stack([right, down, fwd], 1)
        pos = np.array(
            [
                p.camera_offset * np.cos(yaw),
                p.camera_offset * np.sin(yaw),
                p.camera_height - p.lidar_height,
            ]
        )
        T = np.eye(4)
        T[:3, :3] = R_c2l.T
        T[:3, 3] = -R_c2l.T @ pos
        Ks.append(K.copy())
        l2c.append(T)
    return np.array(Ks), np.array(l2c)


def _camera_pairs(prims: _Prims, centers, K, l2c, hw, near=0.05):
    """Candidate (pixel, primitive) pairs: pixels inside each primitive's projected bounds
    (the bounding box clipped at the near plane), one pixel of margin."""
    H, W = hw
    cam = _corners(prims, centers) @ l2c[:3, :3].T + l2c[:3, 3]
    za, zb = cam[:, _EDGES[:, 0], 2], cam[:, _EDGES[:, 1], 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (near - za) / (zb - za)
    cross = (za - near) * (zb - near) < 0
    xa, xb = cam[:, _EDGES[:, 0]], cam[:, _EDGES[:, 1]]
    xc = xa + np.where(cross, s, 0)[..., None] * (xb - xa)
    pts = np.concatenate([cam, xc], 1)
    valid = np.concatenate([cam[..., 2] > near, cross], 1)
    z = np.maximum(pts[..., 2], near)
    u = K[0, 0] * pts[..., 0] / z + K[0, 2]
    v = K[1, 1] * pts[..., 1] / z + K[1, 2]
    seen = valid.any(1)
    u0 = np.where(valid, u, np.inf).min(1)
    u1 = np.where(valid, u, -np.inf).max(1)
    v0 = np.where(valid, v, np.inf).min(1)
    v1 = np.where(valid, v, -np.inf).max(1)
    cu0 = np.clip(np.floor(np.where(seen, u0, 0)) - 1, 0, W).astype(np.int64)
    cu1 = np.clip(np.ceil(np.where(seen, u1, -1)) + 1, -1, W - 1).astype(np.int64)
    cv0 = np.clip(np.floor(np.where(seen, v0, 0)) - 1, 0, H).astype(np.int64)
    cv1 = np.clip(np.ceil(np.where(seen, v1, -1)) + 1, -1, H - 1).astype(np.int64)
    nc = np.where(seen, np.maximum(cu1 - cu0 + 1, 0), 0)
    nr = np.where(seen, np.maximum(cv1 - cv0 + 1, 0), 0)
    pair_prim, row, col = _ragged_rects(cv0, nr, cu0, nc)
    return row * W + col, pair_prim


_PIXEL_RAYS: dict = {}


def _pixel_rays(K, l2c, hw):
    """Camera centre and unit ray directions of every pixel (centre), in the LiDAR frame; cached."""
    key = (K.tobytes(), l2c.tobytes(), tuple(hw))
    if key not in _PIXEL_RAYS:
        H, W = hw
        vv, uu = np.mgrid[0:H, 0:W].astype(float)
        d = np.stack(
            [(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], -1
        ).reshape(-1, 3)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        R_c2l = l2c[:3, :3].T
        dirs = d @ R_c2l.T
        if len(_PIXEL_RAYS) > 64:
            _PIXEL_RAYS.clear()
        elev = (np.clip(dirs[:, 2], 0, 1) ** 0.6).astype(np.float32)  # sky gradient weight
        _PIXEL_RAYS[key] = (
            R_c2l @ -l2c[:3, 3],
            tuple(np.ascontiguousarray(dirs[:, k]) for k in range(3)),
            elev,
        )
    return _PIXEL_RAYS[key]


def _render_cameras(scene: _Scene, p: WorldParams, K, l2c, rng):
    """Images (C, H, W, 3) uint8, owner ids (C, H, W) and ray lengths (C, H, W) at t = 0."""
    H, W = p.image_hw
    C = len(K)
    prims = scene.prims
    centers = prims.center
    images = np.empty((C, H, W, 3), np.uint8)
    owners = np.empty((C, H, W), np.int64)
    depth = np.empty((C, H, W), np.float32)
    sky_h, sky_z = scene.sky_horizon.astype(np.float32), scene.sky_zenith.astype(np.float32)

    def hazed(colour, t):
        f = (1 - np.exp(-t / scene.haze)).astype(np.float32)[:, None]
        return colour * (1 - f) + sky_h * f

    for ci in range(C):
        origin, dirs, elev = _pixel_rays(K[ci], l2c[ci], (H, W))
        pair_ray, pair_prim = _camera_pairs(prims, centers, K[ci], l2c[ci], (H, W))
        hits = _cast(prims, centers, origin, dirs, pair_ray, pair_prim, scene.ground_z)
        t, obj = hits.t, hits.obj
        ground = ~obj & np.isfinite(t)
        sky = ~obj & ~ground
        col = np.empty((H * W, 3), np.float32)
        e = elev[sky][:, None]
        col[sky] = sky_h * (1 - e) + sky_z * e
        if ground.any():
            tg = t[ground]
            g_col, _ = _ground_material(
                scene, origin[0] + tg * dirs[0][ground], origin[1] + tg * dirs[1][ground]
            )
            fade = np.exp(-tg / 40.0)[:, None]  # far texture averages out instead of aliasing
            g_col = (g_col * fade + g_col.mean(0) * (1 - fade)) * (0.55 + 0.45 * scene.sun[2])
            col[ground] = hazed(g_col.astype(np.float32), tg)
        if obj.any():
            pr = hits.prim
            base = _shade_objects(scene, pr, hits.local, hits.normal)
            cy, sy = np.cos(prims.yaw[pr]), np.sin(prims.yaw[pr])
            nl = hits.normal
            ndots = (
                (cy * nl[:, 0] - sy * nl[:, 1]) * scene.sun[0]
                + (sy * nl[:, 0] + cy * nl[:, 1]) * scene.sun[1]
                + nl[:, 2] * scene.sun[2]
            )
            shade = (0.45 + 0.55 * np.clip(ndots, 0, 1)).astype(np.float32)[:, None]
            col[obj] = hazed(base.astype(np.float32) * shade, t[obj])
        # sensor noise: uniform with the configured standard deviation (cheaper than Gaussian)
        img = rng.random((H * W, 3), np.float32)
        img -= np.float32(0.5)
        img *= np.float32(p.image_noise * math.sqrt(12))
        img += col * np.float32(255 * rng.uniform(0.92, 1.08)) + np.float32(0.5)
        np.clip(img, 0, 255, out=img)
        images[ci] = img.astype(np.uint8).reshape(H, W, 3)
        own = np.where(ground, GROUND, SKY)
        own[obj] = prims.owner[hits.prim]
        owners[ci] = own.reshape(H, W)
        depth[ci] = np.where(sky, np.inf, t).reshape(H, W)
    return images, owners, depth


def _render(key: str, p: WorldParams) -> Render:
    scene = _build_scene(key, p)
    lrng = rng_for(key, "synthesis.lidar", p.seed)
    sweeps, owners = [], []
    for j in range(p.num_sweeps):
        dt = j * p.sweep_interval
        pts, own, s2k = _lidar_sweep(scene, p, -dt, lrng)
        sweeps.append(Sweep(points=pts, sensor2key=s2k, dt=float(dt)))
        owners.append(own)
    boxes = scene.boxes
    if len(boxes):
        all_own = np.concatenate(owners)
        box_of = scene.owner_box[all_own[all_own >= 0]]
        counts = np.bincount(box_of[box_of >= 0], minlength=len(boxes)).astype(np.int64)
        boxes = Boxes(
            boxes.center,
            boxes.size,
            boxes.yaw,
            boxes.velocity,
            boxes.label,
            boxes.attribute,
            counts,
        )
    K, l2c = camera_calibration(p)
    images, cam_owner, cam_depth = _render_cameras(
        scene, p, K, l2c, rng_for(key, "synthesis.camera", p.seed)
    )
    # The reported calibration is a copy of the truth for clean data; corruptions replace it.
    sample = Sample(
        key=key, sweeps=tuple(sweeps), images=images, K=K.copy(), lidar2cam=l2c.copy(), boxes=boxes
    )
    return Render(
        sample=sample,
        point_owner=tuple(owners),
        cam_owner=cam_owner,
        cam_depth=cam_depth,
        owner_box=scene.owner_box,
        owner_kind=list(scene.owner_kind),
    )


__all__ = [
    "CLASSES",
    "RING_BIN_HI",
    "RING_BIN_LO",
    "RING_ELEVATION",
    "Render",
    "SyntheticReader",
    "WorldParams",
    "camera_calibration",
]
