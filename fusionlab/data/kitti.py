"""KITTI 3D object reader (object-detection layout), no extra dependency.

Layout under ``root``::

    training/velodyne/000000.bin   float32 x y z reflectance (4 columns)
    training/image_2/000000.png    left colour camera
    training/calib/000000.txt      P0..P3, R0_rect, Tr_velo_to_cam, Tr_imu_to_velo
    training/label_2/000000.txt    type trunc occ alpha bbox(4) h w l x y z rotation_y
    ImageSets/train.txt, val.txt   frame ids, one a line   (testing/ likewise, without labels)

Frames. The LiDAR frame is the Velodyne frame (x forward, y left, z up). Camera: the rectified
camera-2 image with ``K = P2[:, :3]``; P2's fourth column ``K t2`` (the baseline from the
reference camera 0) is folded into the extrinsic, ``lidar2cam = [I | t2] R0_rect Tr_velo_to_cam``,
so ``viewpad(K) @ lidar2cam == P2 @ R0_rect @ Tr_velo_to_cam`` exactly. Labels are upright boxes
in the rectified camera-0 frame with their bottom-centre location; the centre is lifted by h/2
along the camera's -y there and mapped to the Velodyne frame, the heading vector
(cos ry, 0, -sin ry) likewise (yaw = -(ry + pi/2) for the usual calibration), sizes become (l, w, h).

Classes: Car, Pedestrian, Cyclist become ``Boxes``; every other type (Van, Truck, Person_sitting,
Tram, Misc, DontCare) is left out of ``Boxes`` and kept, with the full label, in
``eval_annotations(key)`` for the KITTI evaluator (DontCare regions, difficulty from bbox height,
occlusion and truncation). KITTI has no velocity (NaN) and no attributes (''). ``num_pts`` counts
the scan's points inside each box.

Rings. KITTI has no ring column. The HDL-64E scan is stored laser by laser, each a full turn, so
the ring is recovered from scan order: the azimuth swept from the first point grows by one turn
per laser, and the cut where the turns start is the azimuth that makes every ring's elevation
most uniform (``rings_from_scan_order``). If that does not give exactly ``num_rings`` rings (a
laser without returns, sparse lasers whose turns cannot be told apart, a cropped or shuffled
cloud) the reader falls back to elevation: 1-D clustering of asin(z / r) into ``num_rings``
clusters (widest gaps, then k-means). Either way rings are then numbered by descending mean
elevation, ring 0 = top laser, which the ``ring64`` beam table of ``fusionlab.corrupt``
expects; the index is written into the ring column (``Sweep.points[:, 4]``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .realdata import (
    READER_FORMAT_VERSION,
    BadSampleError,
    apply_bad_policy,
    check_lidar_bin,
    check_policy,
    files_digest,
    load_rgb,
    pad_or_crop,
    points_in_boxes,
    read_lidar_bin,
    require_path,
    rigid,
    scale_image,
    short_hash,
    stat_signature,
)
from .sample import Boxes, Sample, Sweep

CLASSES = ["Car", "Pedestrian", "Cyclist"]
EVAL_PRESET = "kitti"
KITTI_TYPES = ["Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc",
               "DontCare"]
DEFAULT_SPLITS = {"train": "ImageSets/train.txt", "val": "ImageSets/val.txt"}
DEFAULT_IMAGE_SIZE = (376, 1248)  # every KITTI image fits (max 376 x 1242); divisible by 8


class KittiReader:
    """KITTI object samples: one Velodyne scan, the left colour camera, Car/Pedestrian/Cyclist.

    split_files: split name -> ImageSets file relative to ``root`` (split 'test' reads
        ``testing/``, every other split ``training/``).
    image_size: (H, W) every image is padded (zeros) or cropped to at the bottom/right, which
        leaves K unchanged (KITTI images differ by a few pixels; DEFAULT_IMAGE_SIZE fits them
        all). None keeps each size: the DataModule resizes to the model's input anyway.
    ring_from: 'auto' (scan order, else elevation), 'scan_order' or 'elevation'.
    on_bad_sample: 'skip' or 'raise' for scans that are empty or truncated.
    """

    def __init__(self, root: str, split_files: dict | None = None,
                 classes: list[str] | tuple[str, ...] = tuple(CLASSES),
                 image_size: list[int] | tuple[int, int] | None = None,
                 image_scale: float = 1.0, num_rings: int = 64, ring_from: str = "auto",
                 on_bad_sample: str = "skip") -> None:
        self.root = Path(os.path.abspath(os.path.expanduser(str(root))))
        self.split_files = {str(k): str(v) for k, v in dict(split_files or DEFAULT_SPLITS).items()}
        self.classes = [str(c) for c in classes]
        unknown = [c for c in self.classes if c not in KITTI_TYPES or c == "DontCare"]
        if unknown:
            raise ValueError(f"classes {unknown} are not KITTI object types {KITTI_TYPES[:-1]}")
        self.image_size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        self.image_scale = float(image_scale)
        self.num_rings = int(num_rings)
        if ring_from not in ("auto", "scan_order", "elevation"):
            raise ValueError(f"ring_from must be auto, scan_order or elevation, got {ring_from!r}")
        self.ring_from = ring_from
        self.on_bad_sample = check_policy(on_bad_sample)
        require_path(self.root, "KITTI root (the folder holding training/ and ImageSets/)")
        self._keys: dict[str, list[str]] = {}
        self._bad: dict[str, str] = {}
        self._fingerprint: str | None = None

    # ---- Reader protocol ----

    def keys(self, split: str) -> list[str]:
        if split not in self._keys:
            if split not in self.split_files:
                raise KeyError(f"KITTI split {split!r} is not configured; split_files has "
                               f"{sorted(self.split_files)}")
            self._keys[split] = self._scan_split(split)
        return apply_bad_policy(self._keys[split], self._bad, self.on_bad_sample,
                                f"KITTI {self.root} ({split})")

    def load(self, key: str) -> Sample:
        sub, fid = self._locate(key)
        who = f"KITTI frame {key}"
        d = self.root / sub
        pts4 = read_lidar_bin(d / "velodyne" / f"{fid}.bin", 4, who)
        calib = read_calib(d / "calib" / f"{fid}.txt")
        K, lidar2cam = camera_from_calib(calib)
        img, K = scale_image(load_rgb(d / "image_2" / f"{fid}.png", who), K, self.image_scale)
        img = pad_or_crop(img, self.image_size)
        ring = self.rings(pts4, who)
        points = np.hstack([pts4, ring[:, None].astype(np.float32)])
        if sub == "testing":
            boxes = Boxes.empty()
        else:
            labels = read_labels(d / "label_2" / f"{fid}.txt")
            boxes = self._boxes(labels, calib, pts4[:, :3])
        return Sample(key=key, sweeps=(Sweep(points, np.eye(4), 0.0),), images=img[None],
                      K=K[None], lidar2cam=lidar2cam[None], boxes=boxes)

    def fingerprint(self) -> str:
        """The config, the split files and the size and mtime of every frame file the splits list
        (scan, image, calibration, labels): a file edited in place is read again, which a folder's
        mtime does not show. One stat per file."""
        if self._fingerprint is None:  # once per reader: the cache folder a run writes into
            sets = [self.root / p for p in self.split_files.values()]
            self._fingerprint = short_hash({
                "reader": "kitti", "format": READER_FORMAT_VERSION, "root": str(self.root),
                "splits": self.split_files, "classes": self.classes,
                "image_size": self.image_size, "image_scale": self.image_scale,
                "num_rings": self.num_rings, "ring_from": self.ring_from,
                "files": stat_signature(sets), "frames": files_digest(self._frame_files()),
            })
        return self._fingerprint

    def _frame_files(self) -> list[Path]:
        """Every file ``load`` reads for the frames of the configured split files."""
        out = []
        for split, rel in sorted(self.split_files.items()):
            path = self.root / rel
            if not path.is_file():
                continue  # keys() refuses it, naming the file
            sub = "testing" if split == "test" else "training"
            d = self.root / sub
            for line in path.read_text().splitlines():
                fid = line.strip()
                if not fid.isdigit():
                    continue
                fid = f"{int(fid):06d}"
                out += [d / "velodyne" / f"{fid}.bin", d / "image_2" / f"{fid}.png", d / "calib" / f"{fid}.txt"]
                if sub == "training":
                    out.append(d / "label_2" / f"{fid}.txt")
        return out

    def describe(self) -> dict:
        """What the fingerprint stands for (written next to the sample cache)."""
        return {"root": str(self.root), "split_files": self.split_files, "classes": self.classes,
                "image_size": self.image_size, "image_scale": self.image_scale,
                "num_rings": self.num_rings, "ring_from": self.ring_from,
                "format": READER_FORMAT_VERSION}

    # ---- evaluator side ----

    def eval_annotations(self, key: str) -> dict:
        """The full label (every type, DontCare included) as arrays, for KITTI AP.

        Keys: name, truncated, occluded, alpha, bbox (M, 4), dimensions (M, 3) as l h w (the
        KITTI evaluators' order), location (M, 3) camera frame, rotation_y.
        """
        sub, fid = self._locate(key)
        if sub == "testing":
            raise ValueError(f"KITTI frame {key} is a testing frame: it has no labels")
        labels = read_labels(self.root / sub / "label_2" / f"{fid}.txt")
        return {
            "name": np.array([lb["type"] for lb in labels], dtype="<U16"),
            "truncated": np.array([lb["truncated"] for lb in labels], float),
            "occluded": np.array([lb["occluded"] for lb in labels], np.int64),
            "alpha": np.array([lb["alpha"] for lb in labels], float),
            "bbox": np.array([lb["bbox"] for lb in labels], float).reshape(-1, 4),
            "dimensions": np.array([[lb["l"], lb["h"], lb["w"]] for lb in labels],
                                   float).reshape(-1, 3),
            "location": np.array([lb["location"] for lb in labels], float).reshape(-1, 3),
            "rotation_y": np.array([lb["rotation_y"] for lb in labels], float),
        }

    # ---- internals ----

    def _locate(self, key: str) -> tuple[str, str]:
        sub, fid = ("testing", key[len("testing-"):]) if key.startswith("testing-") \
            else ("training", key)
        if not (fid.isdigit() and len(fid) == 6):
            raise KeyError(f"KITTI key {key!r} is not a 6-digit frame id (or testing-<id>)")
        return sub, fid

    def _scan_split(self, split: str) -> list[str]:
        path = require_path(self.root / self.split_files[split],
                            f"KITTI split file for {split!r} (frame ids, one a line)")
        sub = "testing" if split == "test" else "training"
        d = require_path(self.root / sub, f"KITTI {sub}/ folder")
        needed = ["velodyne", "image_2", "calib"] + ([] if sub == "testing" else ["label_2"])
        for f in needed:
            require_path(d / f, f"KITTI {sub}/{f}/ folder")
        keys = []
        for n, line in enumerate(path.read_text().splitlines(), 1):
            fid = line.strip()
            if not fid:
                continue
            if not fid.isdigit():
                raise ValueError(f"{path}:{n}: {fid!r} is not a frame id")
            fid = f"{int(fid):06d}"
            key = fid if sub == "training" else f"testing-{fid}"
            for f, ext in (("image_2", "png"), ("calib", "txt"), ("label_2", "txt")):
                if f in needed:
                    require_path(d / f / f"{fid}.{ext}", f"KITTI {f} file of frame {key}")
            why = check_lidar_bin(d / "velodyne" / f"{fid}.bin", 4)
            if why and why.startswith("missing"):
                raise FileNotFoundError(f"KITTI frame {key}: {why} (float32 x y z reflectance)")
            if why:
                self._bad[key] = why
            keys.append(key)
        return keys

    def rings(self, pts: np.ndarray, who: str = "") -> np.ndarray:
        """(N,) ring index per point, 0 = top laser (see the module docstring)."""
        ring = None
        if self.ring_from in ("auto", "scan_order"):
            ring, n = rings_from_scan_order(pts[:, :3])
            if n != self.num_rings:
                if self.ring_from == "scan_order":
                    raise BadSampleError(f"{who}: scan order gives {n} rings, expected "
                                         f"{self.num_rings} (use ring_from=elevation)")
                ring = None
        if ring is None:
            ring = rings_from_elevation(pts[:, :3], self.num_rings)
        return order_rings_by_elevation(pts[:, :3], ring)

    def _boxes(self, labels: list[dict], calib: dict, xyz: np.ndarray) -> Boxes:
        keep = [lb for lb in labels if lb["type"] in self.classes]
        if not keep:
            return Boxes.empty()
        rect2velo = np.linalg.inv(velo_to_rect(calib))
        R = rect2velo[:3, :3]
        center, size, yaw = [], [], []
        for lb in keep:
            c_rect = np.asarray(lb["location"]) + np.array([0.0, -lb["h"] / 2, 0.0])
            center.append(R @ c_rect + rect2velo[:3, 3])
            ry = lb["rotation_y"]
            head = R @ np.array([np.cos(ry), 0.0, -np.sin(ry)])
            yaw.append(np.arctan2(head[1], head[0]))
            size.append((lb["l"], lb["w"], lb["h"]))
        center, size, yaw = np.array(center), np.array(size, float), np.array(yaw)
        m = len(keep)
        return Boxes(center, size, yaw, np.full((m, 2), np.nan),
                     np.array([self.classes.index(lb["type"]) for lb in keep], np.int64),
                     np.full(m, "", dtype="<U32"), points_in_boxes(xyz, center, size, yaw))


# ---- file formats ----

def read_calib(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The calibration matrices of one frame: P0..P3 (3x4), R0_rect (3x3), Tr_velo_to_cam (3x4)."""
    p = require_path(path, "KITTI calibration file (P0..P3, R0_rect, Tr_velo_to_cam)")
    out = {}
    for n, line in enumerate(p.read_text().splitlines(), 1):
        if ":" not in line:
            continue
        name, vals = line.split(":", 1)
        try:
            out[name.strip()] = np.array([float(v) for v in vals.split()])
        except ValueError as e:
            raise ValueError(f"{p}:{n}: bad number in {name.strip()}: {e}") from None
    aliases = {"R0_rect": ("R0_rect", "R_rect"), "Tr_velo_to_cam": ("Tr_velo_to_cam", "Tr_velo_cam")}
    calib = {}
    for name, shape in (("P2", (3, 4)), ("R0_rect", (3, 3)), ("Tr_velo_to_cam", (3, 4))):
        found = next((out[a] for a in aliases.get(name, (name,)) if a in out), None)
        if found is None or found.size != shape[0] * shape[1]:
            raise ValueError(f"{p}: missing or malformed {name} (expected {shape[0] * shape[1]} "
                             f"numbers)")
        calib[name] = found.reshape(shape)
    for name in ("P0", "P1", "P3"):
        if name in out and out[name].size == 12:
            calib[name] = out[name].reshape(3, 4)
    return calib


def velo_to_rect(calib: dict) -> np.ndarray:
    """4x4 Velodyne -> rectified camera-0 frame: R0_rect @ Tr_velo_to_cam."""
    tr = np.eye(4)
    tr[:3] = calib["Tr_velo_to_cam"]
    return rigid(calib["R0_rect"]) @ tr


def camera_from_calib(calib: dict) -> tuple[np.ndarray, np.ndarray]:
    """(K, lidar2cam) of camera 2 with P2's translation column folded into the extrinsic."""
    P2 = calib["P2"]
    K = P2[:, :3].copy()
    t2 = np.linalg.solve(K, P2[:, 3])
    return K, rigid(None, t2) @ velo_to_rect(calib)


def read_labels(path: str | os.PathLike) -> list[dict]:
    """Parsed label lines (15 fields, a 16th score is ignored); errors name the file and line."""
    p = require_path(path, "KITTI label file (type trunc occ alpha bbox h w l x y z ry)")
    labels = []
    for n, line in enumerate(p.read_text().splitlines(), 1):
        f = line.split()
        if not f:
            continue
        if len(f) not in (15, 16) or f[0] not in KITTI_TYPES:
            raise ValueError(f"{p}:{n}: expected 15 fields starting with a KITTI type "
                             f"{KITTI_TYPES}, got {line!r}")
        try:
            v = [float(x) for x in f[1:15]]
        except ValueError:
            raise ValueError(f"{p}:{n}: non-numeric field in {line!r}") from None
        labels.append({"type": f[0], "truncated": v[0], "occluded": int(v[1]), "alpha": v[2],
                       "bbox": v[3:7], "h": v[7], "w": v[8], "l": v[9], "location": v[10:13],
                       "rotation_y": v[13]})
    return labels


# ---- rings ----

def rings_from_scan_order(xyz: np.ndarray, tolerance_deg: float = 10.0,
                          merge_deg: float = 0.1) -> tuple[np.ndarray, int]:
    """Ring per point from a laser-by-laser scan order, and the number of rings found.

    Consecutive points move forward in azimuth (steps back of up to ``tolerance_deg`` are laser
    offset jitter), so the swept angle U, summed from the first point, grows by one turn per
    laser and ``ring = floor((U + phase of the first point past the cut) / 2 pi)``. The cut (the
    azimuth where every laser starts its turn) is the one that makes the rings' elevations most
    uniform: a wrong cut splits each ring between two lasers.
    """
    n = len(xyz)
    if n < 2:
        return np.zeros(n, np.int64), 1
    two_pi = 2 * np.pi
    az = np.arctan2(xyz[:, 1], xyz[:, 0])
    step = np.angle(np.exp(1j * np.diff(az)))
    a = az if np.median(step) >= 0 else -az
    tol = np.radians(tolerance_deg)
    u = np.concatenate([[0.0], np.cumsum(np.mod(np.diff(a) + tol, two_pi) - tol)])
    r = np.linalg.norm(xyz, axis=1)
    theta = np.arcsin(np.clip(xyz[:, 2] / np.maximum(r, 1e-9), -1, 1))
    sub = slice(None, None, max(1, n // 30000))  # the cut is scored on a subsample

    def rings(cut: float) -> np.ndarray:
        ring = np.floor((u + np.mod(a[0] - cut, two_pi)) / two_pi).astype(np.int64)
        return ring - ring[0]

    def spread(cut: float) -> float:
        ring, th = rings(cut)[sub], theta[sub]
        cnt = np.bincount(ring)
        mean = np.bincount(ring, th) / np.maximum(cnt, 1)
        return float(((th - mean[ring]) ** 2).sum())

    coarse = np.radians(np.arange(0.0, 360.0, 5.0))
    best = coarse[int(np.argmin([spread(c) for c in coarse]))]
    fine = best + np.radians(np.arange(-5.0, 5.01, 0.25))
    best = fine[int(np.argmin([spread(c) for c in fine]))]
    ring = rings(best)
    # Lasers start their turns a few degrees apart, so the points between a laser's own start and
    # the common cut land in the neighbouring ring: near the cut, take the nearest of the rings
    # k-1, k, k+1 by mean elevation; consecutive rings whose mean elevations differ by less than
    # ``merge_deg`` (a third of the HDL-64E's finest spacing) are one laser and merge.
    near = np.abs(np.angle(np.exp(1j * (a - best)))) < tol
    for _ in range(2):
        cnt = np.bincount(ring)
        mean = np.bincount(ring, theta) / np.maximum(cnt, 1)
        mean[cnt == 0] = np.inf
        idx = np.flatnonzero(near)
        cand = np.clip(ring[idx, None] + np.array([-1, 0, 1]), 0, len(cnt) - 1)
        pick = np.argmin(np.abs(mean[cand] - theta[idx, None]), axis=1)
        ring[idx] = cand[np.arange(len(idx)), pick]
        ring = np.unique(ring, return_inverse=True)[1]
        # neighbours at the same elevation are one laser split at the cut
        cnt = np.bincount(ring)
        mean = np.bincount(ring, theta) / cnt
        same = np.abs(np.diff(mean)) < np.radians(merge_deg)
        ring = np.concatenate([[0], np.cumsum(~same)])[ring]
    return ring, int(ring.max()) + 1


def rings_from_elevation(xyz: np.ndarray, num_rings: int, iters: int = 30) -> np.ndarray:
    """Ring per point by 1-D clustering of the elevation asin(z / r): start from the
    ``num_rings - 1`` widest gaps between sorted elevations (each laser has one elevation, so
    lasers are separated by gaps however few points they have), then k-means iterations."""
    r = np.linalg.norm(xyz, axis=1)
    theta = np.arcsin(np.clip(xyz[:, 2] / np.maximum(r, 1e-9), -1, 1))
    srt = np.sort(theta)
    k = min(num_rings, len(np.unique(srt)))
    if k <= 1:
        return np.zeros(len(xyz), np.int64)
    cut = np.sort(np.argsort(np.diff(srt))[-(k - 1):])
    edges = (srt[cut] + srt[cut + 1]) / 2
    for _ in range(iters):
        lab = np.searchsorted(edges, theta)
        cnt = np.bincount(lab, minlength=k)
        cent = np.bincount(lab, theta, k) / np.maximum(cnt, 1)
        keep = cnt > 0
        cent = cent[keep]
        new = (cent[1:] + cent[:-1]) / 2
        if len(new) == len(edges) and np.allclose(new, edges, atol=1e-9):
            break
        edges = new
    return np.searchsorted(edges, theta)


def order_rings_by_elevation(xyz: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Renumber rings 0.. by descending mean elevation (ring 0 = top laser)."""
    r = np.linalg.norm(xyz, axis=1)
    theta = np.arcsin(np.clip(xyz[:, 2] / np.maximum(r, 1e-9), -1, 1))
    ids, inv = np.unique(ring, return_inverse=True)
    mean = np.bincount(inv, theta) / np.bincount(inv)
    rank = np.empty(len(ids), np.int64)
    rank[np.argsort(-mean, kind="stable")] = np.arange(len(ids))
    return rank[inv]
