"""Pure drawing helpers (array in, array out): points on camera images and bird's-eye views.

Shared by the preview pictures, TensorBoard images and the corruption preview, so nothing here
reads files, keeps state or touches global matplotlib state (colour maps are read only).

Conventions: pixel coordinates put pixel centres at integers (OpenCV style; pixel (row i, col j)
covers u in [j - 0.5, j + 0.5)), as the synthetic cameras and ``transforms.resize_images`` do.
BEV pictures show x (forward) to the right and y (left) up, i.e. a BEV tensor (H along y, W
along x) flipped vertically: overlay a (H, W) map with ``np.flipud(map)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw

from .eval.geometry import bev_corners

# the outline is drawn clockwise from the front-left corner (PIL's pixels follow the vertex order)
_DRAW_ORDER = [0, 3, 2, 1]

GT_COLOUR = (40, 230, 80)
PRED_COLOUR = (255, 70, 40)


def _colormap(values: np.ndarray, name: str) -> np.ndarray:
    """(N,) values in [0, 1] -> (N, 3) uint8 colours of a matplotlib colour map."""
    from matplotlib import colormaps

    return (colormaps[name](np.clip(values, 0, 1))[:, :3] * 255).astype(np.uint8)


def project_points(points_xyz, lidar2img, image_hw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project LiDAR-frame points through one camera's 4x4 ``lidar2img``.

    Returns ``uv`` (N, 2) pixel coordinates (NaN behind the camera), ``depth`` (N,) along the
    camera's optical axis, and ``mask`` (N,) True where the point is in front of the camera and
    inside an image of size ``image_hw`` = (H, W).
    """
    xyz = np.asarray(points_xyz, np.float64)
    if xyz.ndim != 2 or xyz.shape[1] < 3:
        raise ValueError(
            f"project_points: points need x, y, z columns, got shape {np.shape(points_xyz)}"
        )
    m = np.asarray(lidar2img, np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"project_points: lidar2img must be 4x4, got {m.shape}")
    hom = xyz[:, :3] @ m[:3, :3].T + m[:3, 3]
    depth = hom[:, 2]
    front = depth > 1e-3
    uv = np.full((len(xyz), 2), np.nan)
    uv[front] = hom[front, :2] / depth[front, None]
    H, W = int(image_hw[0]), int(image_hw[1])
    with np.errstate(invalid="ignore"):
        mask = (
            front
            & (uv[:, 0] >= -0.5)
            & (uv[:, 0] < W - 0.5)
            & (uv[:, 1] >= -0.5)
            & (uv[:, 1] < H - 0.5)
        )
    return uv, depth, mask


def draw_camera(
    image, points_xyz, lidar2img, radius: int = 1, max_depth: float = 50.0, cmap: str = "turbo"
) -> np.ndarray:
    """A copy of ``image`` (H, W, 3) uint8 with the points drawn as dots coloured by depth
    (near = blue, ``max_depth`` and beyond = red); nearer points are drawn over farther ones."""
    img = np.array(image, dtype=np.uint8, copy=True)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"draw_camera: image must be (H, W, 3), got {img.shape}")
    H, W = img.shape[:2]
    uv, depth, mask = project_points(points_xyz, lidar2img, (H, W))
    if not mask.any():
        return img
    uv, depth = uv[mask], depth[mask]
    colours = _colormap(depth / max_depth, cmap)
    ij = np.rint(uv[:, ::-1]).astype(np.int64)  # (row, col)
    offs = np.array(
        [
            (dy, dx)
            for dy in range(-radius, radius + 1)
            for dx in range(-radius, radius + 1)
            if dy * dy + dx * dx <= radius * radius
        ]
    )
    pix = (ij[:, None, :] + offs[None]).reshape(-1, 2)
    dep = np.repeat(depth, len(offs))
    col = np.repeat(colours, len(offs), axis=0)
    ok = (pix[:, 0] >= 0) & (pix[:, 0] < H) & (pix[:, 1] >= 0) & (pix[:, 1] < W)
    pix, dep, col = pix[ok], dep[ok], col[ok]
    flat = pix[:, 0] * W + pix[:, 1]
    order = np.argsort(dep, kind="stable")
    _, first = np.unique(flat[order], return_index=True)  # the nearest point per pixel
    win = order[first]
    img.reshape(-1, 3)[flat[win]] = col[win]
    return img


def _as_box_array(boxes) -> np.ndarray:
    """(M, >=7) [x, y, z, l, w, h, yaw, ...] from a ``Boxes`` record, an array or None."""
    if boxes is None:
        return np.zeros((0, 7))
    if hasattr(boxes, "center") and hasattr(boxes, "yaw"):
        return np.hstack([boxes.center, boxes.size, np.asarray(boxes.yaw)[:, None]]).reshape(-1, 7)
    arr = np.asarray(boxes, np.float64)
    if arr.size == 0:
        return np.zeros((0, 7))
    if arr.ndim != 2 or arr.shape[1] < 7:
        raise ValueError(
            f"draw_bev: boxes must be (M, >=7) [x, y, z, l, w, h, yaw, ...], got {arr.shape}"
        )
    return arr


def _bev_range(grid_or_range) -> tuple[float, float, float, float]:
    if hasattr(grid_or_range, "x_min"):
        g = grid_or_range
        return float(g.x_min), float(g.y_min), float(g.x_max), float(g.y_max)
    r = [float(v) for v in grid_or_range]
    if len(r) != 4 or r[2] <= r[0] or r[3] <= r[1]:
        raise ValueError(
            f"draw_bev: range must be (x_min, y_min, x_max, y_max), got {grid_or_range!r}"
        )
    return r[0], r[1], r[2], r[3]


def draw_bev(
    points,
    grid_or_range,
    gt_boxes=None,
    pred_boxes=None,
    size: int = 512,
    z_range: Sequence[float] = (-2.0, 0.5),
    cmap: str = "turbo",
    point_size: int = 1,
) -> np.ndarray:
    """A BEV picture (H, W, 3) uint8: points coloured by height (``point_size`` pixels square),
    ground-truth boxes green and
    predicted boxes red, each with a line to its front; 10 m grid lines, the ego as a white box.

    ``points``: (N, >=3) in the LiDAR frame; ``grid_or_range``: a ``BEVGrid`` or (x_min, y_min,
    x_max, y_max); boxes: ``Boxes`` or (M, >=7) arrays [x, y, z, l, w, h, yaw, ...].
    """
    x0, y0, x1, y1 = _bev_range(grid_or_range)
    res = max(x1 - x0, y1 - y0) / int(size)
    W, H = max(1, round((x1 - x0) / res)), max(1, round((y1 - y0) / res))

    def to_px(x, y):
        return (np.asarray(x) - x0) / res, (y1 - np.asarray(y)) / res  # (col, row), continuous

    img = np.full((H, W, 3), 18, np.uint8)
    for v in np.arange(np.ceil(x0 / 10) * 10, x1 + 1e-9, 10.0):
        col = int(round(to_px(v, 0)[0]))
        if 0 <= col < W:
            img[:, col] = 60 if abs(v) < 1e-9 else 38
    for v in np.arange(np.ceil(y0 / 10) * 10, y1 + 1e-9, 10.0):
        row = int(round(to_px(0, v)[1]))
        if 0 <= row < H:
            img[row, :] = 60 if abs(v) < 1e-9 else 38
    pts = np.asarray(points, np.float64)
    if pts.size:
        pts = pts.reshape(-1, pts.shape[-1])
        cols, rows = to_px(pts[:, 0], pts[:, 1])
        ci, ri = np.floor(cols).astype(np.int64), np.floor(rows).astype(np.int64)
        ok = (ci >= 0) & (ci < W) & (ri >= 0) & (ri < H)
        z = pts[ok, 2]
        colours = _colormap((z - z_range[0]) / (z_range[1] - z_range[0]), cmap)
        k = max(1, int(point_size))
        dr, dc = np.divmod(np.arange(k * k), k)
        r = np.clip(ri[ok][None, :] - dr[:, None], 0, H - 1).ravel()
        c = np.clip(ci[ok][None, :] + dc[:, None], 0, W - 1).ravel()
        order = np.argsort(np.tile(z, k * k), kind="stable")  # higher points drawn last (on top)
        img[r[order], c[order]] = np.tile(colours, (k * k, 1))[order]
    pil = Image.fromarray(img)
    draw = ImageDraw.Draw(pil)
    ego = bev_corners(np.array([[0.0, 0.0, 4.5, 1.9, 0.0]]))[0, _DRAW_ORDER]
    draw.polygon(
        [tuple(p) for p in np.stack(to_px(ego[:, 0], ego[:, 1]), -1)], outline=(235, 235, 235)
    )
    for boxes, colour in ((gt_boxes, GT_COLOUR), (pred_boxes, PRED_COLOUR)):
        arr = _as_box_array(boxes)
        if not len(arr):
            continue
        corners = bev_corners(arr[:, [0, 1, 3, 4, 6]])[:, _DRAW_ORDER]
        for box, cor in zip(arr, corners):
            px = np.stack(to_px(cor[:, 0], cor[:, 1]), -1)
            draw.polygon([tuple(p) for p in px], outline=colour)
            front = (px[0] + px[1]) / 2  # front-left and front-right
            centre = np.array(to_px(box[0], box[1]))
            draw.line([tuple(centre), tuple(front)], fill=colour)
    return np.asarray(pil).copy()


__all__ = [
    "project_points",
    "draw_camera",
    "draw_bev",
    "GT_COLOUR",
    "PRED_COLOUR",
]
