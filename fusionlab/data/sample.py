"""The one record every reader produces and every corruption transforms.

A ``Sample`` is plain numpy: readers (synthetic, nuScenes, KITTI) build it, ``fusionlab.corrupt``
maps ``Sample -> Sample`` (via ``dataclasses.replace``), the DataModule collates it into tensors.
Frames: LiDAR frame = ego frame, x forward, y left, z up; yaw from +x towards +y; sizes (l, w, h).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Columns of Sweep.points.
X, Y, Z, INTENSITY, RING = range(5)


@dataclass(frozen=True)
class Sweep:
    """One LiDAR revolution, kept in its own sensor frame so beam removal can read elevations.

    points: (N, 5) float32 [x, y, z, intensity, ring] in this sweep's sensor frame.
    sensor2key: (4, 4) float64, maps this sweep's sensor frame into the keyframe LiDAR frame.
    dt: time lag in seconds behind the keyframe (0 for the keyframe itself).
    """

    points: np.ndarray
    sensor2key: np.ndarray
    dt: float


@dataclass(frozen=True)
class Boxes:
    """Ground-truth boxes in the keyframe LiDAR frame.

    center (M, 3), size (M, 3) as (l, w, h), yaw (M,), velocity (M, 2) m/s in x/y,
    label (M,) int index into the dataset's class list, attribute (M,) str ('' if none),
    num_pts (M,) int: clean LiDAR points inside the box (never recomputed under corruption).
    """

    center: np.ndarray
    size: np.ndarray
    yaw: np.ndarray
    velocity: np.ndarray
    label: np.ndarray
    attribute: np.ndarray
    num_pts: np.ndarray

    def __len__(self) -> int:
        return len(self.yaw)

    @classmethod
    def empty(cls) -> Boxes:
        return cls(
            np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 2)),
            np.zeros(0, np.int64), np.zeros(0, dtype="<U32"), np.zeros(0, np.int64),
        )


@dataclass(frozen=True)
class Sample:
    """One keyframe: LiDAR sweeps, camera images, the REPORTED calibration and ground truth.

    images: (C, H, W, 3) uint8, one per camera, in a fixed camera order.
    K: (C, 3, 3) float64 intrinsics in the pixels of ``images``.
    lidar2cam: (C, 4, 4) float64 extrinsics (keyframe LiDAR -> camera, camera z forward).
    applied: what corruptions did to this sample (e.g. drawn translations, points kept); empty when clean.
    depth: optional (C, H, W) float32 ray length (m) of every pixel's hit (inf for sky), from a
        reader that knows it (the synthetic one with ``depth=True``); only corruptions read it
        (fog's depth-based blend), never the model.
    """

    key: str
    sweeps: tuple[Sweep, ...]
    images: np.ndarray
    K: np.ndarray
    lidar2cam: np.ndarray
    boxes: Boxes
    applied: dict = field(default_factory=dict)
    depth: np.ndarray | None = None

    @property
    def lidar2img(self) -> np.ndarray:
        """(C, 4, 4) projection from LiDAR to homogeneous pixels: viewpad(K) @ lidar2cam."""
        k4 = np.tile(np.eye(4), (len(self.K), 1, 1))
        k4[:, :3, :3] = self.K
        return k4 @ self.lidar2cam

    def merged_points(self) -> np.ndarray:
        """(N, 5) float32 [x, y, z, intensity, dt] of all sweeps in the keyframe LiDAR frame."""
        parts = []
        for sweep in self.sweeps:
            p = sweep.points
            xyz = p[:, :3].astype(np.float64) @ sweep.sensor2key[:3, :3].T + sweep.sensor2key[:3, 3]
            dt = np.full((len(p), 1), sweep.dt, np.float32)
            parts.append(np.hstack([xyz.astype(np.float32), p[:, INTENSITY:INTENSITY + 1], dt]))
        if not parts:
            return np.zeros((0, 5), np.float32)
        return np.concatenate(parts).astype(np.float32, copy=False)

    @property
    def num_cameras(self) -> int:
        return len(self.K)
