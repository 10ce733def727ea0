"""Write any reader's samples (default: the synthetic data) in nuScenes or KITTI's on-disk format.

    python -m fusionlab.export format=nuscenes out=DIR [data overrides]
    python -m fusionlab.export format=kitti out=DIR data.max_samples.train=8

The Hydra app composes ``conf/export.yaml`` (which is ``conf/config.yaml`` plus ``format``,
``out``, ``overwrite`` and a few format options), instantiates ``cfg.data.reader`` and exports its
'train' and 'val' keys (cut to ``cfg.data.max_samples``). The result reads back through
``fusionlab.data.nuscenes.NuScenesReader`` (and the devkit, mmdet3d, ...) or
``fusionlab.data.kitti.KittiReader``; docs/real_data.md describes the choices made here.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import shutil
from pathlib import Path

import numpy as np

from .data.realdata import (
    EXPORT_MANIFEST,
    inv_rigid,
    matrix_to_quat,
    register_resolver,
    rigid,
)
from .data.sample import RING, Sample
from .eval.geometry import box_corners, rot_x_rad, rot_y_rad, rot_z_rad
from .seeding import rng_for
from .utils import split_keys, track

MANIFEST = EXPORT_MANIFEST
register_resolver()  # conf/data reads an export's manifest when data.root holds one

# nuScenes camera channels and the nominal azimuth (deg, LiDAR frame) of their optical axes.
NUSCENES_CAMERA_AZIMUTH = {"CAM_FRONT": 0.0, "CAM_FRONT_LEFT": 55.0, "CAM_FRONT_RIGHT": -55.0,
                           "CAM_BACK_LEFT": 110.0, "CAM_BACK_RIGHT": -110.0, "CAM_BACK": 180.0}
# LIDAR_TOP mounting of the nuScenes car (translation only: the exported keyframe sensor frame is
# then the keyframe LiDAR frame itself, so every point is written bit for bit).
LIDAR_TRANSLATION = (0.943713, 0.0, 1.84023)
ATTRIBUTES = ["vehicle.moving", "vehicle.stopped", "vehicle.parked", "cycle.with_rider",
              "cycle.without_rider", "pedestrian.sitting_lying_down", "pedestrian.standing",
              "pedestrian.moving"]
VISIBILITY = [("1", "v0-40"), ("2", "v40-60"), ("3", "v60-80"), ("4", "v80-100")]
# Source class name -> KITTI type. Boxes of other classes are written as DontCare regions.
KITTI_TYPE = {"car": "Car", "pedestrian": "Pedestrian", "bicycle": "Cyclist",
              "Car": "Car", "Pedestrian": "Pedestrian", "Cyclist": "Cyclist", "Van": "Van",
              "Truck": "Truck", "Person_sitting": "Person_sitting", "Tram": "Tram",
              "Misc": "Misc"}


def _token(*parts) -> str:
    return hashlib.md5("/".join(str(p) for p in parts).encode()).hexdigest()


def _prepare_out(out: Path, overwrite: bool, ours: list[str]) -> None:
    """Refuse a non-empty folder unless it is an earlier export and ``overwrite`` is set."""
    if out.exists() and any(out.iterdir()):
        if not (out / MANIFEST).is_file():
            raise FileExistsError(f"export: {out} is not empty and holds no {MANIFEST}; "
                                  f"choose an empty or new out= folder")
        if not overwrite:
            raise FileExistsError(f"export: {out} holds an earlier export; pass overwrite=true "
                                  f"to replace it")
        for name in ours + [MANIFEST]:
            p = out / name
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
    out.mkdir(parents=True, exist_ok=True)


def _write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        json.dump(obj, f, indent=1, allow_nan=False)


def _orthonormal(R: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(R)
    out = u @ vt
    if np.linalg.det(out) < 0:
        raise ValueError("calibration rotation is a reflection, not a rotation")
    return out


def camera_azimuths(sample: Sample) -> np.ndarray:
    """Azimuth (deg) in the LiDAR frame of each camera's optical axis."""
    axes = np.einsum("cji,j->ci", sample.lidar2cam[:, :3, :3], np.array([0.0, 0.0, 1.0]))
    return np.degrees(np.arctan2(axes[:, 1], axes[:, 0]))


def assign_channels(azimuths) -> list[str]:
    """nuScenes channel per camera: the assignment with the least total azimuth difference."""
    names = list(NUSCENES_CAMERA_AZIMUTH)
    az = np.asarray(azimuths, float)
    if len(az) > len(names):
        raise ValueError(f"export: nuScenes has {len(names)} cameras, the source has {len(az)}")
    nominal = np.array([NUSCENES_CAMERA_AZIMUTH[n] for n in names])
    cost = np.abs((az[:, None] - nominal[None] + 180.0) % 360.0 - 180.0)
    best = min(itertools.permutations(range(len(names)), len(az)),
               key=lambda p: cost[np.arange(len(az)), list(p)].sum())
    return [names[i] for i in best]


def _class_names(reader) -> list[str]:
    return [str(c) for c in reader.classes]


# ---------------------------------------------------------------------------------------------
# nuScenes


def export_nuscenes(reader, splits: dict[str, list[str]], out, version: str = "v1.0-mini",
                    jpeg_quality: int = 95, overwrite: bool = False,
                    progress: bool = True, bev_range=None) -> dict:
    """Write the samples of ``splits`` ('train', 'val') as a nuScenes version the devkit loads.

    Splits: train samples fill the devkit's mini_train scenes (val: mini_val) in order, a
    contiguous chunk each, so ``create_splits_scenes()`` gives the same split with no extra file.
    Each sample keeps its own chain of sweeps (LiDAR ``prev`` ends at its oldest sweep), its
    token is the source key, and every box is its own instance; box velocities are written
    exactly in the ``fusionlab_velocity`` field of sample_annotation (global frame) because a
    single keyframe per instance gives the devkit's ``box_velocity`` nothing to difference.
    Returns the manifest (also written to ``out/fusionlab_export.json``); its ``config`` section
    holds the conf/data/nuscenes.yaml values that read the export back (version, cameras, images
    at scale 1, and ``bev_range``, the source's range, when given).
    """
    from .data.nuscenes import DETECTION_TO_CATEGORY, LIDAR, SPLITS, VELOCITY_FIELD

    classes = _nuscenes_classes(reader, splits, version)
    from nuscenes.utils.splits import create_splits_scenes

    out = Path(out)
    scene_names = create_splits_scenes()
    _prepare_out(out, overwrite, [version, "samples", "sweeps", "maps"])

    tables = _NuScenesTables()
    t, calibrated, ego_pose = tables.t, tables.calibrated, tables.ego_pose
    cat_token = {c: _token("category", DETECTION_TO_CATEGORY[c]) for c in classes}
    category = [{"token": cat_token[c], "name": DETECTION_TO_CATEGORY[c],
                 "description": f"fusionlab class {c}"} for c in classes]
    attr_names = list(ATTRIBUTES)
    map_token = _token("map", "fusionlab")
    manifest = {"format": "nuscenes", "version": version, "classes": classes, "keys": {},
                "scenes": {}, "cameras": None, "num_sweeps": 0,
                "source": {"reader": type(reader).__name__, "fingerprint": reader.fingerprint()}}

    t_lidar = np.asarray(LIDAR_TRANSLATION)
    scene_index = 0
    for split, keys in splits.items():
        names = scene_names[SPLITS[version][split]]
        if not keys:
            continue
        per_scene = -(-len(keys) // len(names))
        chunks = [keys[i:i + per_scene] for i in range(0, len(keys), per_scene)]
        for name, chunk in zip(names, chunks):
            scene_tok = _token("scene", name)
            log_tok = _token("log", name)
            log_name = f"fusionlab-{name}"
            t["log"].append({"token": log_tok, "logfile": log_name, "vehicle": "fusionlab",
                             "date_captured": "2018-08-01", "location": "singapore-onenorth"})
            sample_toks = list(chunk)
            time_us = 1533151600000000 + scene_index * 100_000_000
            scene_index += 1
            for i, key in enumerate(track(chunk, f"export nuScenes {split}", progress)):
                s = reader.load(key)
                if s.key != key:
                    raise ValueError(f"export: reader.load({key!r}) returned key {s.key!r}")
                if "/" in key or not key:
                    raise ValueError(f"export: key {key!r} cannot be a nuScenes token/file name")
                max_dt = max(sw.dt for sw in s.sweeps)
                if i > 0:
                    time_us += max(500_000, int(np.ceil((max_dt + 0.05) * 1e6)))
                manifest["keys"][key] = split
                manifest["scenes"][key] = name
                manifest["num_sweeps"] = max(manifest["num_sweeps"], len(s.sweeps) - 1)
                _export_nuscenes_sample(s, out, t, sample_toks, i, scene_tok, log_name, time_us,
                                        t_lidar, ego_pose, calibrated, classes, cat_token,
                                        attr_names, manifest, jpeg_quality, LIDAR,
                                        VELOCITY_FIELD)
            t["scene"].append({"token": scene_tok, "log_token": log_tok,
                               "nbr_samples": len(chunk), "first_sample_token": chunk[0],
                               "last_sample_token": chunk[-1], "name": name,
                               "description": f"fusionlab export ({split})"})

    _write_nuscenes_tables(out / version, out / "maps", t, category, attr_names, map_token)
    manifest["config"] = {"version": version, "reader.cameras": manifest["cameras"],
                          "reader.image_scale": 1.0}
    if bev_range is not None:
        manifest["config"]["bev_range"] = [float(v) for v in bev_range]
    _write_json(out / MANIFEST, manifest)
    return manifest


class _NuScenesTables:
    """The tables filled per sample, and the sensor and calibration records shared by samples."""

    def __init__(self):
        self.t = {name: [] for name in ("scene", "sample", "sample_data", "ego_pose", "calibrated_sensor",
                                        "sensor", "sample_annotation", "instance", "log")}
        self.sensors: dict[str, str] = {}
        self.calib_seen: dict[tuple, str] = {}

    def sensor(self, channel: str, modality: str) -> str:
        if channel not in self.sensors:
            self.sensors[channel] = _token("sensor", channel)
            self.t["sensor"].append({"token": self.sensors[channel], "channel": channel,
                                     "modality": modality})
        return self.sensors[channel]

    def calibrated(self, channel: str, modality: str, T: np.ndarray, K=None) -> str:
        R = _orthonormal(T[:3, :3])
        rec = {"sensor_token": self.sensor(channel, modality),
               "translation": [float(v) for v in T[:3, 3]], "rotation": matrix_to_quat(R),
               "camera_intrinsic": [] if K is None else [[float(v) for v in row] for row in K]}
        sig = (channel, json.dumps(rec, sort_keys=True))
        if sig not in self.calib_seen:
            self.calib_seen[sig] = _token("calibrated_sensor", len(self.calib_seen), channel)
            self.t["calibrated_sensor"].append({"token": self.calib_seen[sig], **rec})
        return self.calib_seen[sig]

    def ego_pose(self, token: str, timestamp: int, T: np.ndarray) -> str:
        self.t["ego_pose"].append({"token": token, "timestamp": int(timestamp),
                                   "rotation": matrix_to_quat(_orthonormal(T[:3, :3])),
                                   "translation": [float(v) for v in T[:3, 3]]})
        return token


def _nuscenes_classes(reader, splits: dict[str, list[str]], version: str) -> list[str]:
    """The reader's classes, once the version, the splits and the class names are known to fit."""
    from .data.nuscenes import DETECTION_TO_CATEGORY, SPLITS

    if version != "v1.0-mini":
        raise ValueError(f"export: only v1.0-mini is written (its mini_train/mini_val scene names "
                         f"define the splits), got {version!r}")
    unknown = [s for s in splits if s not in SPLITS[version]]
    if unknown:
        raise ValueError(f"export: nuScenes {version} has splits {sorted(SPLITS[version])}, "
                         f"not {unknown}")
    classes = _class_names(reader)
    missing = [c for c in classes if c not in DETECTION_TO_CATEGORY]
    if missing:
        raise ValueError(f"export: classes {missing} have no nuScenes category "
                         f"(known: {sorted(DETECTION_TO_CATEGORY)})")
    return classes


def _write_nuscenes_tables(vdir: Path, maps_dir: Path, t: dict, category: list, attr_names: list,
                           map_token: str) -> None:
    """The version's JSON tables: those filled per sample, plus categories, attributes,
    visibilities and a blank map (the devkit needs one per log)."""
    from PIL import Image

    attribute = [{"token": _token("attribute", a), "name": a, "description": a}
                 for a in attr_names]
    visibility = [{"token": tok, "level": lvl, "description": f"visibility {lvl}"}
                  for tok, lvl in VISIBILITY]
    maps_dir.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.zeros((8, 8), np.uint8)).save(maps_dir / f"{map_token}.png")
    maps = [{"category": "semantic_prior", "token": map_token,
             "filename": f"maps/{map_token}.png", "log_tokens": [r["token"] for r in t["log"]]}]
    tables = {**t, "category": category, "attribute": attribute, "visibility": visibility,
              "map": maps}
    for name, rows in tables.items():
        _write_json(vdir / f"{name}.json", rows)


def _export_nuscenes_sample(s: Sample, out: Path, t: dict, sample_toks: list[str], i: int,
                            scene_tok: str, log_name: str, time_us: int, t_lidar: np.ndarray,
                            ego_pose, calibrated, classes, cat_token, attr_names, manifest,
                            jpeg_quality: int, LIDAR: str, VELOCITY_FIELD: str) -> None:
    from PIL import Image

    key = s.key
    rng = rng_for(key, "export.nuscenes.pose")
    yaw = rng.uniform(-np.pi, np.pi)
    ego0 = rigid(rot_z_rad(yaw), [rng.uniform(300, 1500), rng.uniform(600, 1800), 0.0])
    key2global = ego0 @ rigid(None, t_lidar)  # keyframe LiDAR frame: ego axes, LiDAR origin
    t["sample"].append({"token": key, "timestamp": int(time_us),
                        "prev": sample_toks[i - 1] if i > 0 else "",
                        "next": sample_toks[i + 1] if i + 1 < len(sample_toks) else "",
                        "scene_token": scene_tok})
    # LiDAR: keyframe and sweeps, one prev/next chain per sample.
    s0 = s.sweeps[0].sensor2key
    if np.allclose(s0[:3, 3], 0.0, atol=0.0):
        lidar2ego = rigid(s0[:3, :3], t_lidar)   # points written as they are
        key_points = s.sweeps[0].points
    else:  # a keyframe sensor away from the LiDAR origin: write its points in the LiDAR frame
        lidar2ego = rigid(None, t_lidar)
        p = s.sweeps[0].points.copy()
        p[:, :3] = (p[:, :3].astype(np.float64) @ s0[:3, :3].T + s0[:3, 3]).astype(np.float32)
        key_points = p
    cs_lidar = calibrated(LIDAR, "lidar", lidar2ego)
    sd_toks = [_token("sample_data", key, LIDAR, j) for j in range(len(s.sweeps))]
    for j, sw in enumerate(s.sweeps):
        ts = int(time_us - round(sw.dt * 1e6))
        folder = "samples" if j == 0 else "sweeps"
        fname = f"{folder}/{LIDAR}/{log_name}__{LIDAR}__{ts}.pcd.bin"
        path = out / fname
        path.parent.mkdir(parents=True, exist_ok=True)
        pts = key_points if j == 0 else sw.points
        if pts.shape[1] != 5:
            raise ValueError(f"export: sample {key} sweep {j} has {pts.shape[1]} columns, "
                             f"expected 5 (x y z intensity ring)")
        np.ascontiguousarray(pts, dtype="<f4").tofile(path)
        ego_j = ego0 if j == 0 else (key2global @ sw.sensor2key @ inv_rigid(lidar2ego))
        ego_tok = ego_pose(_token("ego_pose", key, LIDAR, j), ts, ego_j)
        t["sample_data"].append({
            "token": sd_toks[j], "sample_token": key, "ego_pose_token": ego_tok,
            "calibrated_sensor_token": cs_lidar, "timestamp": ts, "fileformat": "pcd",
            "is_key_frame": j == 0, "height": 0, "width": 0, "filename": fname,
            "prev": sd_toks[j + 1] if j + 1 < len(s.sweeps) else "",
            "next": sd_toks[j - 1] if j > 0 else ""})
    # Cameras at the keyframe time (same ego pose as the LiDAR keyframe).
    channels = assign_channels(camera_azimuths(s))
    if manifest["cameras"] is None:
        manifest["cameras"] = channels
    elif manifest["cameras"] != channels:
        raise ValueError(f"export: sample {key} maps its cameras to {channels}, earlier samples "
                         f"to {manifest['cameras']}; one camera rig per export")
    for c, ch in enumerate(channels):
        cam2ego = rigid(None, t_lidar) @ inv_rigid(s.lidar2cam[c])
        cs = calibrated(ch, "camera", cam2ego, s.K[c])
        fname = f"samples/{ch}/{log_name}__{ch}__{time_us}.jpg"
        (out / fname).parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(s.images[c]).save(out / fname, quality=int(jpeg_quality))
        tok = _token("sample_data", key, ch)
        ego_tok = ego_pose(_token("ego_pose", key, ch), time_us, ego0)
        h, w = s.images[c].shape[:2]
        t["sample_data"].append({
            "token": tok, "sample_token": key, "ego_pose_token": ego_tok,
            "calibrated_sensor_token": cs, "timestamp": int(time_us), "fileformat": "jpg",
            "is_key_frame": True, "height": int(h), "width": int(w), "filename": fname,
            "prev": "", "next": ""})
    # Boxes: one instance each; sizes to the devkit's (w, l, h).
    b = s.boxes
    R = key2global[:3, :3]
    for m in range(len(b)):
        ann = _token("sample_annotation", key, m)
        inst = _token("instance", key, m)
        name = classes[int(b.label[m])]
        attr = str(b.attribute[m])
        if attr and attr not in attr_names:
            attr_names.append(attr)
        rec = {
            "token": ann, "sample_token": key, "instance_token": inst,
            "visibility_token": "4",
            "attribute_tokens": [_token("attribute", attr)] if attr else [],
            "translation": [float(v) for v in key2global[:3, :3] @ b.center[m]
                            + key2global[:3, 3]],
            "size": [float(b.size[m, 1]), float(b.size[m, 0]), float(b.size[m, 2])],
            "rotation": matrix_to_quat(R @ rot_z_rad(float(b.yaw[m]))),
            "prev": "", "next": "",
            "num_lidar_pts": int(b.num_pts[m]), "num_radar_pts": 0,
        }
        v = np.array([b.velocity[m, 0], b.velocity[m, 1], 0.0])
        if np.isfinite(v).all():
            rec[VELOCITY_FIELD] = [float(x) for x in R @ v]
        t["sample_annotation"].append(rec)
        t["instance"].append({"token": inst, "category_token": cat_token[name],
                              "nbr_annotations": 1, "first_annotation_token": ann,
                              "last_annotation_token": ann})


# ---------------------------------------------------------------------------------------------
# KITTI

# Fixed rectification and camera-2 baseline of the exported calibration (close to KITTI's own),
# so the P2 / R0_rect / Tr_velo_to_cam chain is exercised, not just an identity.
_KITTI_T2 = np.array([0.0597, -0.0003, 0.0025])


def _kitti_r0() -> np.ndarray:
    a, b = np.radians(0.4), np.radians(-0.3)
    return rot_x_rad(a) @ rot_y_rad(b)


def front_camera(sample: Sample) -> int:
    """Index of the camera whose optical axis is closest to the LiDAR's +x."""
    return int(np.argmin(np.abs(camera_azimuths(sample))))


def kitti_bbox(corners_lidar, K, lidar2cam, hw) -> tuple[list[float], float] | None:
    """2-D box of the projected corners clipped to the image and the truncation, or None when
    the box is not in front of the camera or misses the image."""
    cam = corners_lidar @ lidar2cam[:3, :3].T + lidar2cam[:3, 3]
    if (cam[:, 2] <= 0.1).any():
        return None
    uv = cam @ K.T
    uv = uv[:, :2] / uv[:, 2:3]
    x0, y0 = uv.min(0)
    x1, y1 = uv.max(0)
    H, W = hw
    cx0, cy0, cx1, cy1 = max(x0, 0.0), max(y0, 0.0), min(x1, W - 1.0), min(y1, H - 1.0)
    if cx1 <= cx0 or cy1 <= cy0:
        return None
    area = (x1 - x0) * (y1 - y0)
    trunc = 1.0 - (cx1 - cx0) * (cy1 - cy0) / area if area > 0 else 0.0
    return [cx0, cy0, cx1, cy1], float(np.clip(trunc, 0.0, 1.0))


def kitti_scan_order(points: np.ndarray) -> np.ndarray:
    """Indices that store a cloud laser by laser (ring 0 first), each turn clockwise from the
    front as the HDL-64E does, so KittiReader recovers the rings from the scan order."""
    az = np.mod(-np.arctan2(points[:, 1], points[:, 0]), 2 * np.pi)
    return np.lexsort((az, np.rint(points[:, RING])))


def _fmt(v: float) -> str:
    return f"{float(v):.15g}"


def export_kitti(reader, splits: dict[str, list[str]], out, camera: int | str = "auto",
                 overwrite: bool = False, progress: bool = True, bev_range=None) -> dict:
    """Write the samples as the KITTI object layout (training/, ImageSets/).

    Frame ids run 000000.. over the splits in order (``fusionlab_export.json`` maps them to the
    source keys). Only the keyframe sweep is written (KITTI holds one scan), in the LiDAR frame,
    laser by laser; the ring column itself is not stored (4 columns) and is recovered by the
    reader. One camera (``camera``: index, or 'auto' = the one facing +x) becomes image_2 (PNG,
    lossless). Labels: the boxes seen by that camera (in front of it, overlapping the image),
    classes via KITTI_TYPE (car -> Car, pedestrian -> Pedestrian, bicycle -> Cyclist); boxes of
    other classes become DontCare regions. Occlusion is written as 0 (not known). The manifest's
    ``config`` section holds the conf/data/kitti.yaml values that read it back: the number of
    rings, and the front half of ``bev_range`` (KITTI labels what the camera sees) when given.
    """
    out = Path(out)
    classes = _class_names(reader)
    _prepare_out(out, overwrite, ["training", "ImageSets"])
    d = out / "training"
    for f in ("velodyne", "image_2", "calib", "label_2"):
        (d / f).mkdir(parents=True, exist_ok=True)
    (out / "ImageSets").mkdir(parents=True, exist_ok=True)
    from PIL import Image

    manifest = {"format": "kitti", "classes": classes, "keys": {}, "split": {}, "camera": None,
                "source": {"reader": type(reader).__name__, "fingerprint": reader.fingerprint()}}
    R0 = _kitti_r0()
    n = 0
    rings = 0
    for split, keys in splits.items():
        ids = []
        for key in track(keys, f"export KITTI {split}", progress):
            s = reader.load(key)
            fid = f"{n:06d}"
            n += 1
            ids.append(fid)
            manifest["keys"][fid] = key
            manifest["split"][fid] = split
            c = front_camera(s) if camera == "auto" else int(camera)
            if not 0 <= c < s.num_cameras:
                raise ValueError(f"export: camera {camera} does not exist in sample {key} "
                                 f"({s.num_cameras} cameras)")
            manifest["camera"] = c
            # points: keyframe in the LiDAR frame, in scan order
            sw = s.sweeps[0]
            p = sw.points.astype(np.float32, copy=True)
            if not np.array_equal(sw.sensor2key, np.eye(4)):
                p[:, :3] = (p[:, :3].astype(np.float64) @ sw.sensor2key[:3, :3].T
                            + sw.sensor2key[:3, 3]).astype(np.float32)
            p = p[kitti_scan_order(p)]
            rings = max(rings, int(np.rint(p[:, RING].max())) + 1 if len(p) else 0)
            np.ascontiguousarray(p[:, :4], dtype="<f4").tofile(d / "velodyne" / f"{fid}.bin")
            Image.fromarray(s.images[c]).save(d / "image_2" / f"{fid}.png")
            # calibration: lidar2cam = [I | t2] R0 Tr  =>  Tr = R0^T [I | -t2] lidar2cam
            K = s.K[c]
            M = s.lidar2cam[c]
            Tr = rigid(R0.T) @ rigid(None, -_KITTI_T2) @ M
            P = {i: np.hstack([K, (K @ t)[:, None]]) for i, t in (
                (0, np.zeros(3)), (1, np.array([-0.5372, 0.0, 0.0])), (2, _KITTI_T2),
                (3, np.array([-0.4731, 0.0024, 0.0027])))}
            lines = [f"P{i}: " + " ".join(_fmt(v) for v in P[i].ravel()) for i in range(4)]
            lines.append("R0_rect: " + " ".join(_fmt(v) for v in R0.ravel()))
            lines.append("Tr_velo_to_cam: " + " ".join(_fmt(v) for v in Tr[:3].ravel()))
            lines.append("Tr_imu_to_velo: " + " ".join(_fmt(v) for v in np.eye(4)[:3].ravel()))
            (d / "calib" / f"{fid}.txt").write_text("\n".join(lines) + "\n")
            (d / "label_2" / f"{fid}.txt").write_text(
                _kitti_labels(s, c, classes, rigid(R0) @ Tr))
        (out / "ImageSets" / f"{split}.txt").write_text("".join(f"{i}\n" for i in ids))
    manifest["config"] = {"reader.num_rings": rings}
    if bev_range is not None:
        x0, y0, x1, y1 = (float(v) for v in bev_range)
        manifest["config"]["bev_range"] = [max(x0, 0.0), y0, x1, y1]
    _write_json(out / MANIFEST, manifest)
    return manifest


def _kitti_labels(s: Sample, c: int, classes: list[str], velo2rect: np.ndarray) -> str:
    b = s.boxes
    hw = s.images.shape[1:3]
    lines = []
    R = velo2rect[:3, :3]
    for m in range(len(b)):
        corners = box_corners(b.center[m], b.size[m], b.yaw[m])
        bb = kitti_bbox(corners, s.K[c], s.lidar2cam[c], hw)
        if bb is None:
            continue
        box2d, trunc = bb
        name = classes[int(b.label[m])]
        kind = KITTI_TYPE.get(name, "DontCare")
        if kind == "DontCare":
            lines.append("DontCare -1 -1 -10 " + " ".join(_fmt(v) for v in box2d)
                         + " -1 -1 -1 -1000 -1000 -1000 -10")
            continue
        length, w, h = b.size[m]
        centre = R @ b.center[m] + velo2rect[:3, 3]
        loc = centre + np.array([0.0, h / 2, 0.0])  # rect y points down: bottom centre
        head = R @ np.array([np.cos(b.yaw[m]), np.sin(b.yaw[m]), 0.0])
        ry = -np.arctan2(head[2], head[0])
        alpha = (ry - np.arctan2(loc[0], loc[2]) + np.pi) % (2 * np.pi) - np.pi
        vals = [trunc, 0, alpha, *box2d, h, w, length, *loc, ry]
        lines.append(kind + " " + " ".join(_fmt(v) for v in vals))
    return "".join(line + "\n" for line in lines)


# ---------------------------------------------------------------------------------------------
# the Hydra app

def run(cfg) -> dict:
    """Export ``cfg.data.reader``'s samples per ``cfg.format`` into ``cfg.out``."""
    from hydra.utils import instantiate

    fmt = str(cfg.format)
    if fmt not in ("nuscenes", "kitti"):
        raise ValueError(f"format must be nuscenes or kitti, got {fmt!r}")
    reader = instantiate(cfg.data.reader)
    splits = split_keys(reader, cfg.data.get("max_samples"))
    out = Path(str(cfg.out)).expanduser().resolve()
    progress = bool(cfg.get("progress", True))
    bev_range = list(cfg.data.bev_range)
    if fmt == "nuscenes":
        manifest = export_nuscenes(reader, splits, out, version=str(cfg.nuscenes_version),
                                   jpeg_quality=int(cfg.jpeg_quality),
                                   overwrite=bool(cfg.overwrite), progress=progress,
                                   bev_range=bev_range)
    else:
        manifest = export_kitti(reader, splits, out, camera=cfg.kitti_camera,
                                overwrite=bool(cfg.overwrite), progress=progress,
                                bev_range=bev_range)
    counts = {s: len(k) for s, k in splits.items()}
    print(f"exported {counts} samples as {fmt} to {out}")
    print(f"train on it: python -m fusionlab data={fmt} data.root={out}")
    return manifest


def _hydra_main():
    import hydra

    conf = str(Path(__file__).resolve().parent.parent / "conf")

    @hydra.main(version_base="1.3", config_path=conf, config_name="export")
    def main(cfg) -> None:
        from .errors import refused_in_one_line, require_values

        with refused_in_one_line("fusionlab.export"):
            require_values(cfg)
            run(cfg)

    main()


if __name__ == "__main__":
    _hydra_main()
