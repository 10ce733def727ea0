"""Helpers shared by the real-data readers (nuScenes, KITTI) and the exporter.

Kept free of the nuScenes devkit so KITTI users do not need it. Everything here is about files
on disk: checking LiDAR binaries before reading them, loading images, rigid transforms and
quaternions in the (w, x, y, z) order the nuScenes tables use.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from pathlib import Path

import numpy as np

# Bumped whenever a reader changes what it produces, so cached samples and indexes are rebuilt.
READER_FORMAT_VERSION = 1
# Written by ``python -m fusionlab.export`` into the dataset folder it makes.
EXPORT_MANIFEST = "fusionlab_export.json"


def from_export(root, key: str, default):
    """The data config value ``key`` that an export in ``root`` records (its ``config`` section),
    else ``default``: ``${from_export:${data.root},version,v1.0-trainval}`` in conf/data, so
    ``data.root=EXPORT`` alone reads an export as it was written; explicit overrides still win."""
    try:
        manifest = json.loads((Path(str(root)).expanduser() / EXPORT_MANIFEST).read_text())
        return manifest["config"][key]
    except (OSError, ValueError, KeyError, TypeError):
        return default


def register_resolver() -> None:
    """Make ``${from_export:...}`` known to OmegaConf (idempotent)."""
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("from_export"):
        OmegaConf.register_new_resolver("from_export", from_export)


class BadSampleError(ValueError):
    """A sample whose data cannot be read faithfully (no LiDAR points, a truncated binary)."""


def require_path(path: str | os.PathLike, what: str) -> Path:
    """The path, or FileNotFoundError naming it and what was expected there."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"missing {what}: {p} does not exist")
    return p


def check_lidar_bin(path: str | os.PathLike, ncols: int) -> str | None:
    """Why a float32 LiDAR binary with ``ncols`` columns cannot be read, or None when it can.

    Reads only the file size, so whole datasets can be checked when their index is built.
    """
    p = Path(path)
    if not p.is_file():
        return f"missing file {p}"
    size = p.stat().st_size
    rec = 4 * ncols
    if size == 0:
        return f"no LiDAR points (empty file {p})"
    if size % rec:
        return (f"truncated LiDAR file {p}: {size} bytes is not a multiple of {rec} "
                f"({ncols} float32 columns per point)")
    return None


def read_lidar_bin(path: str | os.PathLike, ncols: int, who: str) -> np.ndarray:
    """(N, ncols) float32 points; BadSampleError naming ``who`` (token or id) when unreadable."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{who}: missing LiDAR file {p} (expected {ncols} float32 columns)")
    raw = np.fromfile(p, dtype="<f4")
    if raw.size == 0:
        raise BadSampleError(f"{who}: no LiDAR points (empty file {p})")
    if raw.size % ncols:
        raise BadSampleError(
            f"{who}: truncated LiDAR file {p}: {raw.size * 4} bytes is not a multiple of "
            f"{4 * ncols} ({ncols} float32 columns per point)")
    pts = raw.reshape(-1, ncols)
    if not np.isfinite(pts[:, :3]).all():
        raise BadSampleError(f"{who}: non-finite coordinates in LiDAR file {p}")
    return pts


def check_policy(on_bad_sample: str) -> str:
    if on_bad_sample not in ("skip", "raise"):
        raise ValueError(f"on_bad_sample must be 'skip' or 'raise', got {on_bad_sample!r}")
    return on_bad_sample


def apply_bad_policy(keys: list[str], bad: dict[str, str], policy: str, dataset: str) -> list[str]:
    """Drop (with one warning listing them) or refuse the keys that ``bad`` maps to a reason."""
    hit = [k for k in keys if k in bad]
    if not hit:
        return keys
    lines = "\n".join(f"  {k}: {bad[k]}" for k in hit[:20])
    more = f"\n  ... and {len(hit) - 20} more" if len(hit) > 20 else ""
    if policy == "raise":
        raise BadSampleError(f"{dataset}: {len(hit)} bad sample(s) (on_bad_sample=raise):\n"
                             f"{lines}{more}")
    warnings.warn(f"{dataset}: skipping {len(hit)} bad sample(s) (on_bad_sample=skip):\n"
                  f"{lines}{more}", stacklevel=3)
    return [k for k in keys if k not in bad]


def load_rgb(path: str | os.PathLike, who: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB image; FileNotFoundError naming the file and the sample when absent."""
    from PIL import Image

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{who}: missing image {p}")
    with Image.open(p) as im:
        return np.asarray(im.convert("RGB"), dtype=np.uint8)


def scale_image(img: np.ndarray, K: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Resize by ``scale`` and adapt K exactly (pixel centres map as u' + .5 = s (u + .5))."""
    if scale == 1.0:
        return img, K
    from PIL import Image

    h, w = img.shape[:2]
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    out = np.asarray(Image.fromarray(img).resize(size, Image.BILINEAR), dtype=np.uint8)
    sx, sy = size[0] / w, size[1] / h
    K = K.copy()
    K[0, :] *= sx
    K[1, :] *= sy
    K[0, 2] += 0.5 * (sx - 1.0)
    K[1, 2] += 0.5 * (sy - 1.0)
    return out, K


def pad_or_crop(img: np.ndarray, size: tuple[int, int] | None) -> np.ndarray:
    """Pad with zeros or crop at the bottom/right to (H, W); K is unchanged by construction."""
    if size is None:
        return img
    H, W = int(size[0]), int(size[1])
    out = np.zeros((H, W, 3), np.uint8)
    h, w = min(H, img.shape[0]), min(W, img.shape[1])
    out[:h, :w] = img[:h, :w]
    return out


# ---- rigid transforms and quaternions (w, x, y, z), as in the nuScenes tables ----

def quat_to_matrix(q) -> np.ndarray:
    """3x3 rotation of a (w, x, y, z) quaternion (normalised first)."""
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(R: np.ndarray) -> list[float]:
    """(w, x, y, z) with w >= 0 of a 3x3 rotation (Shepperd's method, numerically stable)."""
    R = np.asarray(R, np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.asarray(q) / np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    return [float(v) for v in q]


def rigid(R: np.ndarray | None = None, t=None) -> np.ndarray:
    """4x4 homogeneous transform from a rotation and a translation."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = np.asarray(t, np.float64)
    return T


def pose(rotation, translation) -> np.ndarray:
    """4x4 from a nuScenes record's (w, x, y, z) rotation and translation."""
    return rigid(quat_to_matrix(rotation), translation)


def inv_rigid(T: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform without a general matrix inverse."""
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def yaw_of(R: np.ndarray) -> float:
    """Heading (from +x towards +y) of a rotation's x axis."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def points_in_boxes(xyz: np.ndarray, center: np.ndarray, size: np.ndarray,
                    yaw: np.ndarray) -> np.ndarray:
    """(M,) number of points inside each upright box (sizes l, w, h; yaw about z)."""
    out = np.zeros(len(yaw), np.int64)
    for i in range(len(yaw)):
        d = xyz - center[i]
        c, s = np.cos(yaw[i]), np.sin(yaw[i])
        lx = c * d[:, 0] + s * d[:, 1]
        ly = -s * d[:, 0] + c * d[:, 1]
        inside = ((np.abs(lx) <= size[i, 0] / 2) & (np.abs(ly) <= size[i, 1] / 2)
                  & (np.abs(d[:, 2]) <= size[i, 2] / 2))
        out[i] = int(inside.sum())
    return out


def stat_signature(paths: list[str | os.PathLike]) -> list:
    """(name, size, mtime_ns) of files, for fingerprints that change when data is rewritten."""
    sig = []
    for p in paths:
        p = Path(p)
        if p.exists():
            st = p.stat()
            sig.append([str(p), st.st_size, st.st_mtime_ns])
        else:
            sig.append([str(p), None, None])
    return sig


def files_digest(paths) -> str:
    """SHA-256 over (path, size, mtime_ns) of every file a reader reads, so a file fixed or
    restored in place changes its fingerprint; one stat per file, nothing read."""
    h = hashlib.sha256()
    for p in paths:
        try:
            st = os.stat(p)
            h.update(f"{p}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
        except FileNotFoundError:
            h.update(f"{p}\0-\n".encode())
    return h.hexdigest()[:16]


def short_hash(obj) -> str:
    """16 hex digits of the SHA-256 of a JSON-serialisable object."""
    blob = json.dumps(obj, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
