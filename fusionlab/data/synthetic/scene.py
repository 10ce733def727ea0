"""What a scene is: the road, the primitives both sensors ray-cast, and the builder that places
owners without overlap and collects their parts and ground-truth boxes.

Two frames: the ego frame (x forward, y left, the LiDAR at the origin) and the road frame
(s along the road, d across it from the centre line, positive to the left).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from ...eval.geometry import rot_2d_rad
from ..sample import Boxes
from .parts import BOX

if TYPE_CHECKING:
    from .params import WorldParams


def wrap_angle(a):
    """Angle(s) in [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


@dataclass
class Primitives:
    """Every box and cylinder of a scene, one row each; boxes first, then cylinders."""

    center: np.ndarray  # (P, 3) at t = 0
    half: np.ndarray  # (P, 3) half extents; cylinders (r, r, h/2)
    yaw: np.ndarray  # (P,)
    shape: np.ndarray  # (P,) BOX / CYLINDER
    owner: np.ndarray  # (P,)
    color: np.ndarray  # (P, 3) base colour
    second_color: np.ndarray  # (P, 3) secondary colour (stripes, glass, windows)
    pattern: np.ndarray  # (P,)
    reflectivity: np.ndarray  # (P,) LiDAR reflectivity
    velocity: np.ndarray  # (P, 2) m/s
    num_boxes: int = 0  # rows [0, num_boxes) are boxes, the rest cylinders

    def at(self, t: float) -> np.ndarray:
        """Centres at time t (moving owners move at constant velocity)."""
        c = self.center.copy()
        c[:, :2] += self.velocity * t
        return c


@dataclass
class Roadside:
    """One side of the road, as distances |d| from the centre line (m)."""

    parking: float  # width of the parking strip beside the lanes (0: none)
    curb: float  # the curb: lanes plus parking strip
    outer: float  # outer edge of the sidewalk
    beyond: str  # what lies beyond the sidewalk: "buildings", "lot" or "grass"
    far: float  # where the buildings or the far wall begin


@dataclass
class Road:
    """A straight road through the ego position, ``lanes_per_side`` lanes each way."""

    yaw: float  # heading of the road in the ego frame
    lane_width: float
    lanes_per_side: int
    ego_lateral: float  # the ego's d (it drives in one of the right-hand lanes, d < 0)
    sides: dict[int, Roadside]  # +1: left side (d > 0), -1: right side

    @property
    def half_width(self):
        """|d| of the outer edge of the outermost lane."""
        return self.lanes_per_side * self.lane_width

    def traffic_yaw(self, d):
        """Heading of the traffic at lateral position d (right-hand traffic)."""
        return self.yaw if d < 0 else self.yaw + np.pi


@dataclass
class Scene:
    """Everything both sensors see of one sample, in the keyframe LiDAR frame."""

    primitives: Primitives
    owner_box: np.ndarray  # box index of every owner, -1 for unlabelled ones
    owner_kind: list[str]
    boxes: Boxes
    road: Road
    ego_speed: float  # m/s, constant
    ego_yaw_rate: float  # rad/s, constant
    sun: np.ndarray  # unit vector towards the sun
    sky_horizon: np.ndarray  # sky colour at the horizon
    sky_zenith: np.ndarray  # ... and straight up
    ground_palette: np.ndarray  # (8, 3) colours of the ground materials (surfaces.Material)
    texture: np.ndarray  # (256, 256) noise in [-1, 1] that both ground and objects sample
    haze: float  # m: distance over which colours fade to the horizon's
    ground_z: float


class PlacedPart(NamedTuple):
    """A part of an owner, placed in the ego frame."""

    center: np.ndarray
    half: np.ndarray
    yaw: float
    shape: int
    owner: int
    color: np.ndarray
    second_color: np.ndarray
    pattern: int
    reflectivity: float
    velocity: np.ndarray


class SceneBuilder:
    """Places owners without overlap (SAT on BEV footprints) and collects their parts."""

    def __init__(self, params: WorldParams, rng: np.random.Generator, road: Road):
        self.params, self.rng, self.road = params, rng, road
        self.ground_z = -params.lidar_height
        self.parts: list[PlacedPart] = []
        self._footprints = np.zeros((256, 6))  # x, y, half l, half w, yaw, circumradius
        self._num_footprints = 0
        self.owner_kind: list[str] = []
        self.owner_box: list[int] = []
        self.box_rows: list[tuple] = []
        self._road_to_ego = rot_2d_rad(road.yaw)
        # The ego's own footprint (cameras and the sensor live inside it); sweeps move it back.
        self._add_footprint(np.array([0.3, 0.0]), np.array([2.6, 1.3]), 0.0)

    def xy(self, s, d):
        """Ego-frame (x, y) of road-frame (s, d)."""
        return self._road_to_ego @ np.array([s, d - self.road.ego_lateral])

    def _add_footprint(self, c, h, yaw):
        n = self._num_footprints
        if n == len(self._footprints):
            self._footprints = np.concatenate([self._footprints, np.zeros_like(self._footprints)])
        self._footprints[n] = (c[0], c[1], h[0], h[1], yaw, math.hypot(h[0], h[1]))
        self._num_footprints = n + 1

    def free(self, c, h, yaw, margin=0.25) -> bool:
        """True when the rectangle (centre, half sizes, yaw) keeps ``margin`` from every footprint
        placed so far (bounding circles first, then the separating-axis test)."""
        fp = self._footprints[: self._num_footprints]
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
        """True when ego-frame point c lies in the BEV range, ``margin`` from its edges."""
        x0, y0, x1, y1 = self.params.bev_range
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
        self._add_footprint(c, size[:2] / 2, yaw)
        owner = len(self.owner_kind)
        classes = self.params.classes
        label = classes.index(kind) if labelled and kind in classes else -1
        self.owner_kind.append(kind)
        if label >= 0:
            self.owner_box.append(len(self.box_rows))
            cz = self.ground_z + size[2] / 2
            self.box_rows.append(
                (c[0], c[1], cz, *size, wrap_angle(yaw), vel[0], vel[1], label, attribute)
            )
        else:
            self.owner_box.append(-1)
        to_ego = rot_2d_rad(yaw)
        for part in parts:
            off = np.asarray(part.offset, float)
            pc = np.empty(3)
            pc[:2] = c + to_ego @ off[:2]
            pc[2] = self.ground_z + size[2] / 2 + off[2]
            self.parts.append(
                PlacedPart(
                    center=pc,
                    half=np.asarray(part.half, float),
                    yaw=yaw,
                    shape=part.shape,
                    owner=owner,
                    color=np.asarray(part.color, float),
                    second_color=np.asarray(part.second_color, float),
                    pattern=part.pattern,
                    reflectivity=part.reflectivity,
                    velocity=np.asarray(vel, float),
                )
            )
        return True

    def primitives(self) -> Primitives:
        """The parts placed so far as arrays, boxes first (stable order otherwise)."""
        parts = sorted(self.parts, key=lambda part: part.shape)

        def column(name, dtype=None):
            values = [getattr(part, name) for part in parts]
            return np.array(values) if dtype is None else np.array(values, dtype)

        return Primitives(
            center=column("center"),
            half=column("half"),
            yaw=column("yaw", float),
            shape=column("shape", np.int64),
            owner=column("owner", np.int64),
            color=np.clip(column("color"), 0, 1),
            second_color=np.clip(column("second_color"), 0, 1),
            pattern=column("pattern", np.int64),
            reflectivity=column("reflectivity", float),
            velocity=column("velocity"),
            num_boxes=sum(1 for part in parts if part.shape == BOX),
        )

    def boxes(self) -> Boxes:
        """The labelled owners' boxes (``num_pts`` still zero: the LiDAR counts them)."""
        if not self.box_rows:
            return Boxes.empty()
        rows = list(zip(*self.box_rows))

        def column(i):
            return np.array(rows[i], np.float64)

        return Boxes(
            center=np.stack([column(0), column(1), column(2)], 1),
            size=np.stack([column(3), column(4), column(5)], 1),
            yaw=column(6),
            velocity=np.stack([column(7), column(8)], 1),
            label=np.array(rows[9], np.int64),
            attribute=np.array(rows[10], dtype="<U32"),
            num_pts=np.zeros(len(rows[0]), np.int64),
        )
