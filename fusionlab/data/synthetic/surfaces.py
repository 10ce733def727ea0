"""What surfaces look like: ground materials (colour for the camera, reflectivity for the
LiDAR) and the patterns painted on object parts (lamps, windows, stripes, faces)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .parts import Pattern

if TYPE_CHECKING:
    from .scene import Scene


class Material:
    """Ground materials, indices into a scene's ``ground_palette`` and the tables below."""

    ROAD, LOT, PAVING, GRASS, WALK, CURB, WHITE, YELLOW = range(8)


GROUND_REFLECTIVITY = np.array([0.08, 0.10, 0.22, 0.15, 0.25, 0.30, 0.60, 0.60])
GROUND_TEXTURE_AMPLITUDE = np.array([0.15, 0.12, 0.18, 0.30, 0.08, 0.05, 0.03, 0.03])
_GROUND_BEYOND = {"buildings": Material.PAVING, "lot": Material.LOT, "grass": Material.GRASS}

# Car lamps on the body's front and rear faces (headlights, tail lights), so a car's heading can
# be told from either end.
HEADLIGHT = np.array([0.97, 0.95, 0.80])
TAIL_LIGHT = np.array([0.80, 0.04, 0.03])


def ground_palette(rng):
    """The colour of each ground Material in one scene (asphalt and grass vary)."""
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


def float_mod(x, m: float):
    """x mod m for floats (faster than np.remainder, same result up to rounding)."""
    return x - m * np.floor(x * (1.0 / m))


def ground_material(scene: Scene, x, y):
    """Colour (N, 3) and LiDAR reflectivity (N,) of the ground at ego-frame (x, y)."""
    road = scene.road
    c, s = np.cos(road.yaw), np.sin(road.yaw)
    sa = c * x + s * y  # along the road
    d = -s * x + c * y + road.ego_lateral  # across, 0 = road centre
    ad = np.abs(d)
    left = d >= 0
    L, R = road.sides[1], road.sides[-1]
    curb = np.where(left, L.curb, R.curb)
    outer = np.where(left, L.outer, R.outer)
    beyond = np.where(left, _GROUND_BEYOND[L.beyond], _GROUND_BEYOND[R.beyond])
    road_half = road.half_width
    mat = np.where(ad < curb, Material.ROAD, np.where(ad < outer, Material.WALK, beyond))
    mat[(ad >= curb) & (ad < curb + 0.25)] = Material.CURB
    lot = mat == Material.LOT
    across = float_mod(ad - outer, 6.0)
    stall_line = (np.abs(float_mod(sa, 2.75) - 1.375) < 0.06) & (across > 0.5) & (across < 5.5)
    mat[lot & stall_line] = Material.WHITE
    on_road = ad < curb
    # lane marks: solid edge lines, dashed lane boundaries, a yellow centre line
    white = np.abs(ad - (road_half - 0.25)) < 0.08
    for k in range(1, road.lanes_per_side):
        white |= (np.abs(ad - k * road.lane_width) < 0.07) & (float_mod(sa, 9.0) < 3.0)
    mat[on_road & white] = Material.WHITE
    mat[on_road & (np.abs(ad - 0.12) < 0.06)] = Material.YELLOW
    tex = scene.texture[
        np.floor(sa * 4).astype(np.int64) & 255, np.floor(d * 4).astype(np.int64) & 255
    ]
    mult = 1 + GROUND_TEXTURE_AMPLITUDE[mat] * tex
    walk = mat == Material.WALK
    tile = (np.abs(float_mod(sa, 1.0) - 0.5) > 0.47) | (
        np.abs(float_mod(ad - curb, 1.0) - 0.5) > 0.47
    )
    mult[walk & tile] *= 0.8
    return scene.ground_palette[mat] * mult[:, None], GROUND_REFLECTIVITY[mat]


def shade_objects(scene: Scene, prim, local, normal_l):
    """Base surface colour of object hits from the primitive's pattern and local coordinates."""
    P = scene.primitives
    base, c2, pat, half = P.color[prim], P.second_color[prim], P.pattern[prim], P.half[prim]
    front = np.abs(normal_l[:, 0]) > 0.5
    top = normal_l[:, 2] > 0.5
    along = np.where(front, local[:, 1], local[:, 0])
    along_half = np.where(front, half[:, 1], half[:, 0])
    hz = (local[:, 2] / half[:, 2] + 1) / 2
    zabs = local[:, 2] + half[:, 2]
    tex = scene.texture[
        (np.floor(along * 20).astype(np.int64)) & 255, (np.floor(zabs * 20).astype(np.int64)) & 255
    ]
    col = base * (1 + 0.05 * tex[:, None])
    m = pat == Pattern.BODY
    col[m & (hz < 0.3)] = c2[m & (hz < 0.3)]
    lamp = m & front & (hz > 0.5) & (hz < 0.8) & (np.abs(along) > 0.55 * along_half)
    col[lamp & (normal_l[:, 0] > 0)] = HEADLIGHT
    col[lamp & (normal_l[:, 0] < 0)] = TAIL_LIGHT
    m = (pat == Pattern.HEAD) & ~(front & (normal_l[:, 0] > 0) & (hz < 0.8))
    col[m] = c2[m]
    m = (pat == Pattern.GLASS) & ~top & (np.abs(along) < 0.82 * along_half) & (hz > 0.12)
    col[m] = c2[m] + 0.12 * hz[m, None]
    m = (pat == Pattern.CAB) & ~top & (hz > 0.55) & (np.abs(along) < 0.85 * along_half)
    col[m] = c2[m] + 0.1 * hz[m, None]
    m = (pat == Pattern.CONE) & (((hz > 0.45) & (hz < 0.62)) | ((hz > 0.75) & (hz < 0.85)))
    col[m] = c2[m]
    m = (pat == Pattern.STRIPES) & ~top & (float_mod(along * 2.5 + zabs * 2.5, 1.0) < 0.5)
    col[m] = c2[m]
    m = pat == Pattern.FOLIAGE
    col[m] = base[m] * (0.7 + 0.45 * tex[m, None]) + 0.06 * np.abs(tex[m, None])
    m = (
        (pat == Pattern.FACADE)
        & ~top
        & (zabs > 1.0)
        & (float_mod(along, 3.2) > 0.9)
        & (float_mod(zabs, 3.2) > 1.0)
        & (float_mod(zabs, 3.2) < 2.4)
    )
    col[m] = c2[m] * (1 + 0.2 * tex[m, None])
    m = pat == Pattern.BARK
    col[m] = base[m] * (
        0.8 + 0.25 * scene.texture[(np.floor(along[m] * 30).astype(np.int64)) & 255, 7][:, None]
    )
    m = (pat == Pattern.CARGO) & ~top & (float_mod(along, 0.6) < 0.06)
    col[m] = c2[m]
    return np.clip(col, 0, 1)
