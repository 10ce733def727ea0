"""Box geometry for the metrics: yaw differences, size-aligned IoU, rotated BEV and 3D IoU.

Everything is vectorised numpy on the CPU. Rotated overlaps use an exact convex-polygon
intersection (corners of each box inside the other plus edge-edge crossings, ordered by angle,
shoelace area), so no GPU kernel and no float32 rounding as in the KITTI GPU code.

BEV boxes are ``(cx, cy, l, w, yaw)`` in any right-handed plane; yaw turns the length axis from
+x towards +y. 3D boxes are ``(x, y, z, l, w, h, yaw)`` with z up and z the box centre.

The project's one home for box corners (one corner order, used by ``viz``, ``eval``, ``export``
and ``train``) and for rotation matrices (the unit in each name).
"""

from __future__ import annotations

import numpy as np

# Inclusion tolerance (metres) for points on a shared boundary; far below any box size.
_EPS = 1e-9


def angle_diff(x: np.ndarray, y: np.ndarray, period: float | np.ndarray) -> np.ndarray:
    """Signed smallest angle from ``y`` to ``x`` with the given period (the devkit's formula)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    period = np.asarray(period, dtype=np.float64)
    diff = (x - y + period / 2) % period - period / 2
    return np.where(diff > np.pi, diff - 2 * np.pi, diff)


def yaw_diff(yaw_gt: np.ndarray, yaw_pred: np.ndarray, period: float | np.ndarray = 2 * np.pi
             ) -> np.ndarray:
    """|angle_diff| in [0, pi]; period pi for symmetric objects (nuScenes barrier)."""
    return np.abs(angle_diff(yaw_gt, yaw_pred, period))


def scale_iou(size_a: np.ndarray, size_b: np.ndarray) -> np.ndarray:
    """IoU of boxes aligned at the same centre and orientation (devkit ``scale_iou``).

    size_a, size_b: (..., 3) sizes in the same axis order (the result does not depend on which
    order, as long as both use it). All sizes must be > 0.
    """
    a = np.asarray(size_a, dtype=np.float64)
    b = np.asarray(size_b, dtype=np.float64)
    if np.any(a <= 0) or np.any(b <= 0):
        raise ValueError("scale_iou: all sizes must be > 0")
    m = np.minimum(a, b)
    inter = m[..., 0] * m[..., 1] * m[..., 2]
    union = a[..., 0] * a[..., 1] * a[..., 2] + b[..., 0] * b[..., 1] * b[..., 2] - inter
    return inter / union


# ---------------------------------------------------------------------------------------------
# rotations: radians inside the code, degrees where the paper gives them


def rot_x_rad(a: float) -> np.ndarray:
    """3x3 rotation about x by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y_rad(a: float) -> np.ndarray:
    """3x3 rotation about y by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z_rad(a: float) -> np.ndarray:
    """3x3 rotation about z by ``a`` radians (a heading: from +x towards +y)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x_deg(deg: float) -> np.ndarray:
    return rot_x_rad(np.deg2rad(deg))


def rot_y_deg(deg: float) -> np.ndarray:
    return rot_y_rad(np.deg2rad(deg))


def rot_z_deg(deg: float) -> np.ndarray:
    return rot_z_rad(np.deg2rad(deg))


def rot_2d_rad(a):
    """2x2 rotation by ``a`` radians (from +x towards +y)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s], [s, c]])


# ---------------------------------------------------------------------------------------------
# corners: one order. In BEV front-left, rear-left, rear-right, front-right (counter-clockwise for
# positive l, w); in 3D those four on the top face (z + h/2), then the same four on the bottom.

_BEV_SIGNS = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
_HALF_SIGNS = 0.5 * np.concatenate([np.c_[_BEV_SIGNS, np.ones(4)], np.c_[_BEV_SIGNS, -np.ones(4)]])
# the 12 edges of a box in that order: top ring, bottom ring, verticals
BOX_EDGES = np.array([(i, (i + 1) % 4) for i in range(4)] + [(4 + i, 4 + (i + 1) % 4) for i in range(4)]
                     + [(i, i + 4) for i in range(4)])


def points_in_box(xyz: np.ndarray, center, size, yaw) -> np.ndarray:
    """(N,) mask of the points inside one upright box (size l, w, h; yaw about z)."""
    d = xyz - center
    c, s = np.cos(yaw), np.sin(yaw)
    lx, ly = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    return (np.abs(lx) <= size[0] / 2) & (np.abs(ly) <= size[1] / 2) & (np.abs(d[:, 2]) <= size[2] / 2)


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """(N, 5) BEV boxes -> (N, 4, 2) corners in the order above."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    c, s = np.cos(b[:, 4]), np.sin(b[:, 4])
    hl, hw = b[:, 2] / 2, b[:, 3] / 2
    lx = np.stack([hl, -hl, -hl, hl], axis=1)
    ly = np.stack([hw, hw, -hw, -hw], axis=1)
    x = b[:, None, 0] + lx * c[:, None] - ly * s[:, None]
    y = b[:, None, 1] + lx * s[:, None] + ly * c[:, None]
    return np.stack([x, y], axis=-1)


def box_corners(center, size, yaw) -> np.ndarray:
    """(..., 8, 3) corners of upright boxes: centre (..., 3), size (l, w, h) (..., 3), heading yaw
    (...), in the order above; keeps the inputs' float precision."""
    center, size, yaw = np.asarray(center), np.asarray(size), np.asarray(yaw)
    local = _HALF_SIGNS * size[..., None, :]             # (..., 8, 3)
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return np.stack([x, y, local[..., 2]], -1) + center[..., None, :]


def _inside(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(K, P, 2) points vs (K, 5) boxes -> (K, P) bool, boundary included."""
    rel = points - boxes[:, None, :2]
    c, s = np.cos(boxes[:, 4])[:, None], np.sin(boxes[:, 4])[:, None]
    lx = rel[..., 0] * c + rel[..., 1] * s
    ly = -rel[..., 0] * s + rel[..., 1] * c
    return (np.abs(lx) <= boxes[:, None, 2] / 2 + _EPS) & (np.abs(ly) <= boxes[:, None, 3] / 2 + _EPS)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _intersection_exact(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection areas of K box pairs (all assumed possibly overlapping)."""
    k = len(a)
    ca, cb = bev_corners(a), bev_corners(b)
    in_a = _inside(cb, a)                      # corners of b inside a
    in_b = _inside(ca, b)                      # corners of a inside b
    # Edge-edge crossings: edge i of a (p -> p + r) against edge j of b (q -> q + s).
    p = ca[:, :, None, :]
    r = (np.roll(ca, -1, axis=1) - ca)[:, :, None, :]
    q = cb[:, None, :, :]
    s = (np.roll(cb, -1, axis=1) - cb)[:, None, :, :]
    denom = _cross(r, s)
    qp = q - p
    parallel = np.abs(denom) < 1e-12
    safe = np.where(parallel, 1.0, denom)
    t = _cross(qp, s) / safe
    u = _cross(qp, r) / safe
    tol = 1e-12
    hit = ~parallel & (t >= -tol) & (t <= 1 + tol) & (u >= -tol) & (u <= 1 + tol)
    xpts = (p + t[..., None] * r).reshape(k, 16, 2)
    pts = np.concatenate([ca, cb, xpts], axis=1)                      # (K, 24, 2)
    valid = np.concatenate([in_b, in_a, hit.reshape(k, 16)], axis=1)  # (K, 24)
    n = valid.sum(axis=1)
    centre = (pts * valid[..., None]).sum(axis=1) / np.maximum(n, 1)[:, None]
    rel = pts - centre[:, None, :]
    ang = np.where(valid, np.arctan2(rel[..., 1], rel[..., 0]), np.inf)
    order = np.argsort(ang, axis=1)
    rel = np.take_along_axis(rel, order[..., None], axis=1)
    valid = np.take_along_axis(valid, order, axis=1)
    # Pad with the first vertex: repeated points add zero area to the shoelace sum.
    rel = np.where(valid[..., None], rel, rel[:, :1, :])
    area = 0.5 * np.abs(_cross(rel, np.roll(rel, -1, axis=1)).sum(axis=1))
    return np.where(n >= 3, area, 0.0)


def bev_intersection_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection area of box a[i] with box b[i], (K, 5) each -> (K,)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 5)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 5)
    if a.shape != b.shape:
        raise ValueError(f"bev_intersection_pairs: shapes differ {a.shape} vs {b.shape}")
    out = np.zeros(len(a))
    # Cheap rejection: centres farther apart than the sum of the half diagonals cannot overlap.
    reach = 0.5 * (np.hypot(a[:, 2], a[:, 3]) + np.hypot(b[:, 2], b[:, 3]))
    near = np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1]) <= reach + _EPS
    idx = np.nonzero(near)[0]
    for start in range(0, len(idx), 65536):  # bounded memory for very large inputs
        part = idx[start:start + 65536]
        out[part] = _intersection_exact(a[part], b[part])
    return out


def bev_intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise intersection areas, (N, 5) x (M, 5) -> (N, M)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 5)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 5)
    ia, ib = np.meshgrid(np.arange(len(a)), np.arange(len(b)), indexing="ij")
    return bev_intersection_pairs(a[ia.ravel()], b[ib.ravel()]).reshape(len(a), len(b))


def bev_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise rotated BEV IoU, (N, 5) x (M, 5) -> (N, M)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 5)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 5)
    inter = bev_intersection(a, b)
    union = (a[:, 2] * a[:, 3])[:, None] + (b[:, 2] * b[:, 3])[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def iou_3d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise 3D IoU of yaw-rotated boxes, (N, 7) x (M, 7) -> (N, M); z up, z = centre."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 7)
    inter_bev = bev_intersection(a[:, [0, 1, 3, 4, 6]], b[:, [0, 1, 3, 4, 6]])
    top = np.minimum((a[:, 2] + a[:, 5] / 2)[:, None], (b[:, 2] + b[:, 5] / 2)[None, :])
    bottom = np.maximum((a[:, 2] - a[:, 5] / 2)[:, None], (b[:, 2] - b[:, 5] / 2)[None, :])
    inter = inter_bev * np.clip(top - bottom, 0.0, None)
    vol_a = a[:, 3] * a[:, 4] * a[:, 5]
    vol_b = b[:, 3] * b[:, 4] * b[:, 5]
    union = vol_a[:, None] + vol_b[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
