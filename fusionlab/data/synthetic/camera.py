"""The camera rig and renderer: pinhole cameras ray-cast the same primitives as the LiDAR, so a
LiDAR return on an object projects onto that object's pixels."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from .raycast import EDGES, GROUND, SKY, cast, corners, ragged_rects
from .surfaces import ground_material, shade_objects

if TYPE_CHECKING:
    from .params import WorldParams
    from .scene import Primitives, Scene


def camera_calibration(params: WorldParams):
    """True intrinsics (C, 3, 3) and extrinsics lidar2cam (C, 4, 4) of the configured rig.

    Pixel convention: integer pixel coordinates are pixel centres (as in OpenCV), so the
    principal point of a centred camera is ((W - 1) / 2, (H - 1) / 2).
    """
    H, W = params.image_hw
    f = (W / 2) / np.tan(np.radians(params.camera_hfov_deg) / 2)
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])
    Ks, l2c = [], []
    pitch = np.radians(params.camera_pitch_deg)
    for yaw_deg in params.camera_yaws_deg:
        yaw = np.radians(yaw_deg)
        fwd = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), -np.sin(pitch)])
        right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
        down = np.cross(fwd, right)
        R_c2l = np.stack([right, down, fwd], 1)
        pos = np.array(
            [
                params.camera_offset * np.cos(yaw),
                params.camera_offset * np.sin(yaw),
                params.camera_height - params.lidar_height,
            ]
        )
        T = np.eye(4)
        T[:3, :3] = R_c2l.T
        T[:3, 3] = -R_c2l.T @ pos
        Ks.append(K.copy())
        l2c.append(T)
    return np.array(Ks), np.array(l2c)


def render_cameras(scene: Scene, params: WorldParams, K, l2c, rng, t: float = 0.0, key2t=None):
    """Images (C, H, W, 3) uint8, owner ids (C, H, W) and ray lengths (C, H, W) at time t.

    ``key2t`` (4x4) maps the keyframe frame into the ego frame at time t (None: identity), so
    the rig moves with the ego; the objects are where they are at time t."""
    H, W = params.image_hw
    if key2t is not None:
        l2c = l2c @ key2t
    C = len(K)
    prims = scene.primitives
    images = np.empty((C, H, W, 3), np.uint8)
    owners = np.empty((C, H, W), np.int64)
    depth = np.empty((C, H, W), np.float32)
    for ci in range(C):
        col, hits, ground, sky = _shade_view(scene, K[ci], l2c[ci], (H, W), t)
        images[ci] = _expose(col, params.image_noise, rng).reshape(H, W, 3)
        own = np.where(ground, GROUND, SKY)
        own[hits.obj] = prims.owner[hits.prim]
        owners[ci] = own.reshape(H, W)
        depth[ci] = np.where(sky, np.inf, hits.t).reshape(H, W)
    return images, owners, depth


def _shade_view(scene: Scene, K, l2c, hw, t: float = 0.0):
    """Noise-free colour (H*W, 3) float32 of one camera's pixels, its hits and ground/sky masks."""
    H, W = hw
    prims = scene.primitives
    centers = prims.center if t == 0 else prims.at(t)
    sky_h, sky_z = scene.sky_horizon.astype(np.float32), scene.sky_zenith.astype(np.float32)
    origin, dirs, elev = _pixel_rays(K, l2c, (H, W))
    pair_ray, pair_prim = _camera_pairs(prims, centers, K, l2c, (H, W))
    hits = cast(prims, centers, origin, dirs, pair_ray, pair_prim, scene.ground_z)
    t, obj = hits.t, hits.obj
    ground = ~obj & np.isfinite(t)
    sky = ~obj & ~ground
    col = np.empty((H * W, 3), np.float32)
    e = elev[sky][:, None]
    col[sky] = sky_h * (1 - e) + sky_z * e
    if ground.any():
        tg = t[ground]
        g_col, _ = ground_material(
            scene, origin[0] + tg * dirs[0][ground], origin[1] + tg * dirs[1][ground]
        )
        fade = np.exp(-tg / 40.0)[:, None]  # far texture averages out instead of aliasing
        g_col = (g_col * fade + g_col.mean(0) * (1 - fade)) * (0.55 + 0.45 * scene.sun[2])
        col[ground] = _hazed(g_col.astype(np.float32), tg, scene.haze, sky_h)
    if obj.any():
        pr = hits.prim
        base = shade_objects(scene, pr, hits.local, hits.normal)
        cy, sy = np.cos(prims.yaw[pr]), np.sin(prims.yaw[pr])
        nl = hits.normal
        ndots = (
            (cy * nl[:, 0] - sy * nl[:, 1]) * scene.sun[0]
            + (sy * nl[:, 0] + cy * nl[:, 1]) * scene.sun[1]
            + nl[:, 2] * scene.sun[2]
        )
        shade = (0.45 + 0.55 * np.clip(ndots, 0, 1)).astype(np.float32)[:, None]
        col[obj] = _hazed(base.astype(np.float32) * shade, t[obj], scene.haze, sky_h)
    return col, hits, ground, sky


def _hazed(colour, t, haze, sky_horizon):
    """Colour seen through ``t`` metres of air: it fades to the horizon's."""
    f = (1 - np.exp(-t / haze)).astype(np.float32)[:, None]
    return colour * (1 - f) + sky_horizon * f


def _expose(col, image_noise, rng):
    """uint8 pixels of colours in [0, 1]: a random exposure plus sensor noise, uniform with the
    configured standard deviation (cheaper than Gaussian)."""
    img = rng.random(col.shape, np.float32)
    img -= np.float32(0.5)
    img *= np.float32(image_noise * math.sqrt(12))
    img += col * np.float32(255 * rng.uniform(0.92, 1.08)) + np.float32(0.5)
    np.clip(img, 0, 255, out=img)
    return img.astype(np.uint8)


def _camera_pairs(prims: Primitives, centers, K, l2c, hw, near=0.05):
    """Candidate (pixel, primitive) pairs: pixels inside each primitive's projected bounds
    (the bounding box clipped at the near plane), one pixel of margin."""
    H, W = hw
    cam = corners(prims, centers) @ l2c[:3, :3].T + l2c[:3, 3]
    za, zb = cam[:, EDGES[:, 0], 2], cam[:, EDGES[:, 1], 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (near - za) / (zb - za)
    cross = (za - near) * (zb - near) < 0
    xa, xb = cam[:, EDGES[:, 0]], cam[:, EDGES[:, 1]]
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
    pair_prim, row, col = ragged_rects(cv0, nr, cu0, nc)
    return row * W + col, pair_prim


# Pixel rays per camera (calibration and image size), cleared when it grows past 64 entries.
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
