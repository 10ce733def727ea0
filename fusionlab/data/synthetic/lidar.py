"""The spinning 32-beam LiDAR: one instantaneous revolution per sweep, with range noise,
reflectivity- and range-dependent dropouts and intensities.

Beam k (k = 0 at the top) fires at the centre of its bin of the elevation table of docs/recipe.md §4.2,
``(b[k] - 0.012, b[k-1] - 0.012)`` with ``b[-1] := b[0] + 0.023275`` for the top beam, plus a
small jitter that stays well inside the bin, so ``asin(z / |xyz|)`` in the sweep's own sensor
frame always falls in the bin of the point's ring.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ...eval.geometry import rot_2d_rad
from ..sensors import HDL32E_ELEVATIONS, HDL32E_MARGIN
from .raycast import GROUND, cast, corners, ragged_rects
from .scene import wrap_angle
from .surfaces import ground_material

if TYPE_CHECKING:
    from .params import WorldParams
    from .scene import Primitives, Scene

# The elevation bins of docs/recipe.md §4.2 (radians, beam 0 = top).
RING_BIN_LO = HDL32E_ELEVATIONS - HDL32E_MARGIN
_BIN_TOPS = np.concatenate([[HDL32E_ELEVATIONS[0] + 0.023275], HDL32E_ELEVATIONS[:-1]])
RING_BIN_HI = _BIN_TOPS - HDL32E_MARGIN
RING_ELEVATION = (RING_BIN_LO + RING_BIN_HI) / 2  # beam k fires at its bin centre
RING_HALF_WIDTH = (RING_BIN_HI - RING_BIN_LO) / 2


def ego_pose(scene: Scene, t: float):
    """Ego position (x, y) and yaw at time t in the keyframe frame (constant speed and yaw rate)."""
    w, v = scene.ego_yaw_rate, scene.ego_speed
    yaw = w * t
    if abs(w) < 1e-9:
        return np.array([v * t, 0.0]), yaw
    return np.array([v * np.sin(w * t) / w, v * (1 - np.cos(w * t)) / w]), yaw


def lidar_sweep(scene: Scene, params: WorldParams, t: float, rng):
    """One instantaneous revolution at time t: points (N, 5) in the sensor frame, their owners
    (N,) and sensor2key."""
    pos, yaw = ego_pose(scene, t)
    origin = np.array([pos[0], pos[1], 0.0])
    n_az, step, phase, d_s, dirs = _sweep_rays(params, yaw, rng)
    prims = scene.primitives
    centers = prims.at(t)
    pair_ray, pair_prim = _candidate_pairs(prims, centers, origin, yaw, phase, step, n_az, params)
    hits = cast(prims, centers, origin, dirs, pair_ray, pair_prim, scene.ground_z)
    r, intensity, keep = _returns(scene, params, origin, dirs, hits, rng)
    owner = np.full(len(hits.t), GROUND, np.int64)
    owner[hits.obj] = prims.owner[hits.prim]
    idx = np.nonzero(keep)[0]
    pts = np.empty((len(idx), 5), np.float32)
    for k in range(3):
        pts[:, k] = r[idx] * d_s[k][idx]
    pts[:, 3] = intensity[idx]
    pts[:, 4] = idx // n_az  # ring: rays are laid out ring-major
    s2k = np.eye(4)
    s2k[:2, :2] = rot_2d_rad(yaw)
    s2k[:2, 3] = pos
    return pts, owner[idx], s2k


def _sweep_rays(params: WorldParams, yaw, rng):
    """Ray directions of one revolution, ring-major: in the sensor frame and in the keyframe's.

    Returns (columns, column step, phase of column 0, sensor-frame dirs, keyframe dirs).
    """
    n_az = int(round(360.0 / params.azimuth_res_deg))
    step = 2 * np.pi / n_az
    phase = rng.uniform(0, step)
    az = phase + step * np.arange(n_az)
    jitter = rng.random((32, n_az), np.float32) * np.float32(2 * params.elevation_jitter)
    el = (RING_ELEVATION[:, None] + (jitter - np.float32(params.elevation_jitter))).ravel()
    ce, se = np.cos(el), np.sin(el)
    d_s = (ce * np.tile(np.cos(az), 32), ce * np.tile(np.sin(az), 32), se)  # sensor frame
    cy, sy = np.cos(yaw), np.sin(yaw)
    dirs = (cy * d_s[0] - sy * d_s[1], sy * d_s[0] + cy * d_s[1], d_s[2])
    return n_az, step, phase, d_s, dirs


def _candidate_pairs(prims: Primitives, centers, origin, yaw, phase, step, n_az, params):
    """(ray, primitive) pairs worth intersecting: columns from the footprint corners' azimuths,
    rows from the elevation bounds of each primitive as seen from the sensor."""
    rel = corners(prims, centers)[:, ::2, :2] - origin[None, None, :2]  # the 4 footprint corners
    ang = np.arctan2(rel[..., 1], rel[..., 0]) - yaw
    mid = np.arctan2(centers[:, 1] - origin[1], centers[:, 0] - origin[0]) - yaw
    drel = wrap_angle(ang - mid[:, None])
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
    jit = params.elevation_jitter + 1e-9
    neg = -RING_ELEVATION  # ascending
    r0 = np.searchsorted(neg, -(el_hi + jit), "left")
    r1 = np.searchsorted(neg, -(el_lo - jit), "right")
    c0 = np.ceil((a0 - phase) / step).astype(np.int64) - 1
    c1 = np.floor((a1 - phase) / step).astype(np.int64) + 1
    nc = np.minimum(c1 - c0 + 1, n_az)
    nc[dmin <= 1e-6] = n_az  # the sensor above / inside a footprint: every column
    nr = np.maximum(r1 - r0, 0)
    ok = (dmin < params.max_range) & (nr > 0)
    nr, nc = np.where(ok, nr, 0), np.where(ok, nc, 0)
    pair_prim, row, col = ragged_rects(r0, nr, c0, nc)
    return row * n_az + (col % n_az), pair_prim


def _returns(scene: Scene, params: WorldParams, origin, dirs, hits, rng):
    """What comes back of every ray: noisy range, intensity, and whether it is kept at all."""
    prims = scene.primitives
    t_hit, obj = hits.t, hits.obj
    n = len(t_hit)
    # reflectivity and incidence of every hit (objects: primitive; ground: its material)
    refl = np.zeros(n)
    cos_inc = np.abs(dirs[2]).copy()
    refl[obj] = prims.reflectivity[hits.prim]
    yaw_p = prims.yaw[hits.prim]
    nl = hits.normal
    cos_inc[obj] = np.abs(
        (np.cos(yaw_p) * nl[:, 0] - np.sin(yaw_p) * nl[:, 1]) * dirs[0][obj]
        + (np.sin(yaw_p) * nl[:, 0] + np.cos(yaw_p) * nl[:, 1]) * dirs[1][obj]
        + nl[:, 2] * dirs[2][obj]
    )
    ground = ~obj & (t_hit <= params.max_range)
    gx = origin[0] + t_hit[ground] * dirs[0][ground]
    gy = origin[1] + t_hit[ground] * dirs[1][ground]
    refl[ground] = ground_material(scene, gx, gy)[1]
    # range noise along the ray keeps each point's elevation; dropouts rise with range
    r = (
        t_hit + params.range_noise * rng.standard_normal(n, np.float32)
        if params.range_noise > 0
        else t_hit.copy()
    )
    with np.errstate(invalid="ignore"):
        p_drop = (
            params.dropout
            + params.range_dropout * (1 - refl) * np.clip(t_hit / params.max_range, 0, 1) ** 2
        )
    u = rng.random(n)
    keep = (t_hit <= params.max_range) & (r >= params.min_range) & (u >= p_drop)
    intensity = np.clip(
        np.round(255 * refl * (0.25 + 0.75 * cos_inc) + 7.0 * (rng.random(n, np.float32) - 0.5)),
        0,
        255,
    )
    return r, intensity, keep
