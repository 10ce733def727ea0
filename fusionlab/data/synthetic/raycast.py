"""Ray casting shared by the LiDAR and the cameras: nearest hit of many rays against the scene's
boxes, cylinders and the ground plane (vectorised numpy).

Each sensor first pairs every primitive with the rays inside its angular or screen-space bound
(``ragged_rects``); only those (ray, primitive) pairs are intersected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .parts import BOX
from .scene import Primitives

_EPS = 1e-6
SKY, GROUND = -2, -1  # owner ids of rays that hit nothing / the ground

# The 8 corners of a unit box (signs of x, y, z) and its 12 edges (corner index pairs).
_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1])


def ragged_rects(r0, nr, c0, nc):
    """Concatenated (prim, row, col) of per-primitive rectangles rows r0..r0+nr, cols c0..c0+nc."""
    n = nr * nc
    total = int(n.sum())
    prim = np.repeat(np.arange(len(n)), n)
    local = np.arange(total) - np.repeat(np.cumsum(n) - n, n)
    ncp = nc[prim]
    return prim, r0[prim] + local // ncp, c0[prim] + local % ncp


def corners(prims: Primitives, centers):
    """(P, 8, 3) corners of every primitive's bounding box at the given centres."""
    c, s = np.cos(prims.yaw), np.sin(prims.yaw)
    loc = _CORNERS[None] * prims.half[:, None, :]
    out = np.empty_like(loc)
    out[..., 0] = c[:, None] * loc[..., 0] - s[:, None] * loc[..., 1]
    out[..., 1] = s[:, None] * loc[..., 0] + c[:, None] * loc[..., 1]
    out[..., 2] = loc[..., 2]
    return out + centers[:, None, :]


def _rays_in_primitive_frames(prims: Primitives, centers, origin, dirs, pair_ray, pair_prim):
    """Per (ray, primitive) pair: ray origin and direction components in the primitive's frame."""
    c, s = np.cos(prims.yaw), np.sin(prims.yaw)
    rx, ry, rz = origin[0] - centers[:, 0], origin[1] - centers[:, 1], origin[2] - centers[:, 2]
    ox, oy, oz = (c * rx + s * ry)[pair_prim], (c * ry - s * rx)[pair_prim], rz[pair_prim]
    dx, dy, dz = dirs[0][pair_ray], dirs[1][pair_ray], dirs[2][pair_ray]
    cp, sp = c[pair_prim], s[pair_prim]
    return (ox, oy, oz), (cp * dx + sp * dy, cp * dy - sp * dx, dz)


def _hit_box(o, d, h):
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


def _hit_cylinder(o, d, h):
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


def _normals(local, half, shape):
    """Local outward normal at a hit point: the face whose normalised coordinate is largest."""
    n = np.zeros_like(local)
    q = np.abs(local) / half
    box = shape == BOX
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
class Hits:
    """Nearest hit per ray: t (inf = nothing), obj mask, and for object hits (in ray order of
    ``obj``): primitive, local hit point and local normal."""

    t: np.ndarray
    obj: np.ndarray
    prim: np.ndarray
    local: np.ndarray
    normal: np.ndarray


def cast(prims: Primitives, centers, origin, dirs, pair_ray, pair_prim, ground_z) -> Hits:
    """Nearest hit per ray among the candidate pairs (sorted by primitive) and the ground plane."""
    n = len(dirs[0])
    o, d = _rays_in_primitive_frames(prims, centers, origin, dirs, pair_ray, pair_prim)
    split = int(np.searchsorted(pair_prim, prims.num_boxes))  # boxes come first
    half = prims.half
    t_pair = np.empty(len(pair_ray))
    pb = pair_prim[:split]
    t_pair[:split] = _hit_box(
        [a[:split] for a in o], [a[:split] for a in d], [half[pb, k] for k in range(3)]
    )
    if split < len(pair_ray):
        pc = pair_prim[split:]
        t_pair[split:] = _hit_cylinder(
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
    return Hits(t, obj, prim, local, _normals(local, half[prim], prims.shape[prim]))
