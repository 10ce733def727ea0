"""Camera-LiDAR misalignment: only the REPORTED calibration (``Sample.lidar2cam``) changes.

The paper's code perturbs ``lidar2img = viewpad(K) @ lidar2cam`` per camera, in camera order, with
``t ~ U(-a, a)^3`` (added to ``lidar2img[:3, 3]``) then ``(r1, r2, r3) ~ U(-b, b)^3`` degrees
(``lidar2img[:3, :3] <- lidar2img[:3, :3] @ Rx(r1) Ry(r2) Rz(r3)``); a disabled part draws
nothing. Right-multiplying the 3x3 block of ``K [R | t]`` equals ``R <- R M``: the camera pose is
rotated about the LiDAR origin in LiDAR axes. We express both parts on ``lidar2cam``:

- ``space="metric"`` (default, the paper's description): ``lidar2cam[:3, 3] += t``, a true shift
  of ``t`` metres in the camera frame (the camera centre moves by ``-R'^T t`` in the LiDAR frame).
- ``space="lidar2img"`` (the authors' code): ``lidar2img[:3, 3] += t``, i.e.
  ``lidar2cam[:3, 3] += K^-1 t``, mostly a shift along the ray through the top-left corner.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..data.sample import Sample
from ..eval.geometry import rot_x_deg, rot_y_deg, rot_z_deg
from ..seeding import rng_for
from .family import family, nonnegative, probability

SPACES = ("metric", "lidar2img")


def rotation_xyz(angles_deg) -> np.ndarray:
    """``Rx(r1) @ Ry(r2) @ Rz(r3)`` for angles in degrees (the authors' ``rotation_matrix``)."""
    r1, r2, r3 = (float(v) for v in angles_deg)
    return rot_x_deg(r1) @ rot_y_deg(r2) @ rot_z_deg(r3)


def rotation_angle_deg(rot: np.ndarray) -> float:
    """Magnitude of a rotation (axis-angle angle) in degrees."""
    cos = np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0)
    # arccos loses precision near 0; the sine from the skew part keeps small angles exact.
    sin = 0.5 * np.linalg.norm([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    return float(np.rad2deg(np.arctan2(sin, cos)))


def draw_misalignment(key: str, num_cameras: int, trans: float, rot: float,
                      purpose: str = "misalign") -> tuple[np.ndarray, np.ndarray]:
    """The raw draws: (C, 3) translation offsets and (C, 3) angles in degrees.

    One stream per sample key and purpose; per camera, translation first then angles, and a
    disabled part (magnitude 0) draws nothing, exactly like the authors' RNG stream.
    """
    rng = rng_for(key, purpose)
    offsets = np.zeros((num_cameras, 3))
    angles = np.zeros((num_cameras, 3))
    for c in range(num_cameras):
        if trans > 0:
            offsets[c] = rng.uniform(-trans, trans, size=3)
        if rot > 0:
            angles[c] = rng.uniform(-rot, rot, size=3)
    return offsets, angles


def misalign(sample: Sample, trans: float, rot: float, space: str = "metric",
             purpose: str = "misalign") -> Sample:
    """A copy of ``sample`` with a perturbed ``lidar2cam`` per camera; nothing else changes.

    trans: a in metres (``space="metric"``) or in lidar2img units (``space="lidar2img"``);
    rot: b in degrees. With both zero the very same sample is returned (bit-for-bit unchanged).
    Records in ``applied["misalign"]`` per camera: the camera-frame translation in metres and
    its norm, the three angles and the rotation's angle.
    """
    if space not in SPACES:
        raise ValueError(f"misalign: space must be one of {SPACES}, got {space!r}")
    if not (trans >= 0 and rot >= 0):
        raise ValueError(f"misalign: magnitudes must be >= 0, got trans={trans}, rot={rot}")
    if trans == 0 and rot == 0:
        return sample
    offsets, angles = draw_misalignment(sample.key, sample.num_cameras, trans, rot, purpose)
    out = apply_misalignment(sample, offsets if trans > 0 else None,
                             angles if rot > 0 else None, space)
    record = {"trans": float(trans), "rot": float(rot), "purpose": purpose,
              **out.applied["misalign"]}
    return dataclasses.replace(out, applied={**out.applied, "misalign": record})


def apply_misalignment(sample: Sample, offsets: np.ndarray | None, angles: np.ndarray | None,
                       space: str = "metric") -> Sample:
    """Apply given per-camera draws: (C, 3) translation offsets and (C, 3) angles in degrees
    (None = that part off, left bit for bit as it was)."""
    if space not in SPACES:
        raise ValueError(f"misalign: space must be one of {SPACES}, got {space!r}")
    num = sample.num_cameras
    lidar2cam = np.array(sample.lidar2cam, dtype=np.float64, copy=True)
    trans_cam = np.zeros((num, 3))
    rot_deg = np.zeros(num)
    for c in range(num):
        if offsets is not None:
            if space == "metric":
                trans_cam[c] = offsets[c]
            else:
                trans_cam[c] = np.linalg.solve(np.asarray(sample.K[c], np.float64), offsets[c])
            lidar2cam[c, :3, 3] = lidar2cam[c, :3, 3] + trans_cam[c]
        if angles is not None:
            m = rotation_xyz(angles[c])
            lidar2cam[c, :3, :3] = lidar2cam[c, :3, :3] @ m
            rot_deg[c] = rotation_angle_deg(m)
    zeros = np.zeros((num, 3))
    record = {
        "space": space,
        "offset": (zeros if offsets is None else np.asarray(offsets, float)).tolist(),
        "trans_cam_m": trans_cam.tolist(),
        "trans_norm_m": np.linalg.norm(trans_cam, axis=1).tolist(),
        "angles_deg": (zeros if angles is None else np.asarray(angles, float)).tolist(),
        "rot_deg": rot_deg.tolist(),
    }
    return dataclasses.replace(sample, lidar2cam=lidar2cam,
                               applied={**sample.applied, "misalign": record})


@family(("calibration",), rot=nonnegative, p=probability, trans=nonnegative,
        space=lambda v: None if v in SPACES else f"must be one of {SPACES}, got {v!r}")
def spatial_misalignment(sample: Sample, rot: float, p: float, trans: float = 0.0,
                         space: str = "metric") -> Sample:
    """MultiCorrupt's spatial misalignment: each camera, with probability ``p``, gets the
    draws of ``misalign`` (angles U(-rot, rot)^3 degrees, translation U(-trans, trans)^3); the
    others keep their calibration. Records the cameras hit."""
    offsets, angles = draw_misalignment(sample.key, sample.num_cameras, trans, rot,
                                        "spatial_misalignment")
    hit = rng_for(sample.key, "spatial_misalignment.cameras").random(sample.num_cameras) < p
    offsets[~hit], angles[~hit] = 0.0, 0.0
    out = apply_misalignment(sample, offsets if trans > 0 else None, angles if rot > 0 else None, space)
    record = {"rot": float(rot), "trans": float(trans), "p": float(p),
              "cameras_misaligned": np.nonzero(hit)[0].tolist(), "n_cameras_misaligned": int(hit.sum()),
              "rot_deg_mean": float(np.mean(out.applied["misalign"]["rot_deg"])),
              "trans_norm_mean_m": float(np.mean(out.applied["misalign"]["trans_norm_m"]))}
    applied = {k: v for k, v in out.applied.items() if k != "misalign"}
    if "misalign" in sample.applied:
        applied["misalign"] = sample.applied["misalign"]
    return dataclasses.replace(out, applied={**applied, "spatial_misalignment": record})
