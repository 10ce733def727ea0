"""nuScenes reader through the official devkit (``pip install fusionlab[nuscenes]``).

The devkit (``nuscenes.NuScenes``) is used once, to build a plain index of every sample of the
version (file paths, calibration, boxes); the index is kept under ``index_dir`` as plain arrays
(``.npz``, loaded without pickle: the folder may be shared) and the devkit object is never kept
in pickles, so DataLoader workers and later runs do not re-parse the JSON.

Frames. The *keyframe LiDAR frame* of a sample has its origin at the LIDAR_TOP sensor and the
axes of the keyframe's ego frame (x forward, y left, z up), as the fusionlab contract requires.
(The raw LIDAR_TOP frame is rotated by about -90 deg about z, x right / y forward, as mmdet3d
uses it; the BEV square [-50, 50]^2 and the sensor-relative z range are the same in both.)
Each sweep keeps its raw points [x, y, z, intensity, ring] in its own LIDAR_TOP frame, so beam
removal reads the true elevations; ``sensor2key`` = key<-global @ ego_pose(sweep) @ lidar2ego.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np

from ..utils import track
from .realdata import (
    READER_FORMAT_VERSION,
    BadSampleError,
    apply_bad_policy,
    check_lidar_bin,
    check_policy,
    files_digest,
    inv_rigid,
    load_rgb,
    pose,
    quat_to_matrix,
    read_lidar_bin,
    require_path,
    rigid,
    scale_image,
    short_hash,
    stat_signature,
    yaw_of,
)
from .sample import Boxes, Sample, Sweep

# Camera order of the paper's code (nuscenes_dataset.get_data_info) and of mmdet3d.
CAMERAS = ["CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT",
           "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT"]
# The 10 detection classes of the official detection preset, in mmdet3d's order.
DETECTION_CLASSES = ["car", "truck", "construction_vehicle", "bus", "trailer", "barrier",
                     "motorcycle", "bicycle", "pedestrian", "traffic_cone"]
EVAL_PRESET = "detection_cvpr_2019"
# Canonical nuScenes category written for each detection name (inverse of the devkit's
# category_to_detection_name, choosing one category per name); used by the exporter.
DETECTION_TO_CATEGORY = {
    "car": "vehicle.car", "truck": "vehicle.truck", "bus": "vehicle.bus.rigid",
    "trailer": "vehicle.trailer", "construction_vehicle": "vehicle.construction",
    "pedestrian": "human.pedestrian.adult", "motorcycle": "vehicle.motorcycle",
    "bicycle": "vehicle.bicycle", "traffic_cone": "movable_object.trafficcone",
    "barrier": "movable_object.barrier",
}
TABLES = ["category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor",
          "ego_pose", "log", "scene", "sample", "sample_data", "sample_annotation", "map"]
# Devkit split names per version: our 'train'/'val' -> create_splits_scenes() keys.
SPLITS = {"v1.0-mini": {"train": "mini_train", "val": "mini_val"},
          "v1.0-trainval": {"train": "train", "val": "val"},
          "v1.0-test": {"test": "test"}}
# Extension field of sample_annotation written by fusionlab.export: the exact global velocity
# (m/s, x y z), because single-keyframe instances give the devkit nothing to difference.
VELOCITY_FIELD = "fusionlab_velocity"
LIDAR = "LIDAR_TOP"
INDEX_VERSION = 2  # 2: each sample's previous sample token (temporal misalignment)


class NuScenesReader:
    """nuScenes samples: LIDAR_TOP keyframe + ``num_sweeps`` previous sweeps, cameras, boxes.

    root: the folder holding ``<version>/`` (JSON tables), ``samples/``, ``sweeps/``, ``maps/``.
    num_sweeps: previous LiDAR sweeps in addition to the keyframe (mmdet3d's ``sweeps_num``).
    split_names: optional override of the devkit split per fusionlab split, e.g.
        ``{train: mini_train, val: mini_val}``; names not predefined are read from
        ``<version>/splits.json`` by the devkit.
    image_scale: resize factor for the images (K is adapted exactly); 1 keeps 1600x900.
    on_bad_sample: 'skip' drops samples whose LiDAR files are empty or truncated (one warning
        lists them with their tokens), 'raise' refuses them.
    index_dir: where the index is kept between runs (None: rebuild per process).
    progress: show a progress bar while the index is built; verbose: the devkit's own prints.
    """

    def __init__(self, root: str, version: str = "v1.0-trainval", num_sweeps: int = 10,
                 cameras: list[str] | tuple[str, ...] = tuple(CAMERAS),
                 classes: list[str] | tuple[str, ...] = tuple(DETECTION_CLASSES),
                 on_bad_sample: str = "skip", image_scale: float = 1.0,
                 split_names: dict | None = None, index_dir: str | None = None,
                 progress: bool = True, verbose: bool = False) -> None:
        self.root = Path(os.path.abspath(os.path.expanduser(str(root))))
        self.version = str(version)
        self.num_sweeps = int(num_sweeps)
        if self.num_sweeps < 0:
            raise ValueError(f"num_sweeps must be >= 0, got {num_sweeps}")
        self.cameras = [str(c) for c in cameras]
        bad_cams = [c for c in self.cameras if not c.startswith("CAM_")]
        if bad_cams or len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"cameras must be distinct nuScenes CAM_* channels, got {self.cameras}")
        self.classes = [str(c) for c in classes]
        unknown = [c for c in self.classes if c not in DETECTION_CLASSES]
        if unknown:
            raise ValueError(f"classes {unknown} are not nuScenes detection names {DETECTION_CLASSES}")
        self.on_bad_sample = check_policy(on_bad_sample)
        self.image_scale = float(image_scale)
        if not self.image_scale > 0:
            raise ValueError(f"image_scale must be positive, got {image_scale}")
        if split_names is None:
            if self.version not in SPLITS:
                raise ValueError(f"no default splits for nuScenes version {self.version!r}; "
                                 f"known {sorted(SPLITS)}, or pass split_names")
            split_names = SPLITS[self.version]
        self.split_names = {str(k): str(v) for k, v in dict(split_names).items()}
        self.index_dir = None if index_dir is None else Path(str(index_dir))
        self.progress, self.verbose = bool(progress), bool(verbose)
        self._check_layout()
        self._fingerprint: str | None = None
        self._index: dict | None = None
        self._nusc = None  # devkit object: built lazily, never pickled

    # ---- Reader protocol ----

    def keys(self, split: str) -> list[str]:
        index = self._get_index()
        if split not in index["splits"]:
            raise KeyError(f"nuScenes {self.version} at {self.root} has no split {split!r}; "
                           f"available {sorted(index['splits'])}")
        return apply_bad_policy(list(index["splits"][split]), index["bad"], self.on_bad_sample,
                                f"nuScenes {self.version} ({split})")

    def load(self, key: str) -> Sample:
        index = self._get_index()
        rec = index["samples"].get(key)
        if rec is None:
            raise KeyError(f"nuScenes sample token {key!r} is not in {self.version} at {self.root}")
        who = f"nuScenes sample {key}"
        if key in index["bad"]:
            raise BadSampleError(f"{who}: {index['bad'][key]}")
        sweeps = tuple(
            Sweep(read_lidar_bin(self.root / s["path"], 5, who), s["sensor2key"], s["dt"])
            for s in rec["sweeps"])
        images, Ks = [], []
        for cam in rec["cams"]:
            img, K = scale_image(load_rgb(self.root / cam["path"], who), cam["K"], self.image_scale)
            images.append(img)
            Ks.append(K)
        if len({im.shape for im in images}) > 1:
            raise ValueError(f"{who}: camera images differ in size "
                             f"{[im.shape for im in images]}; all cameras must share one size")
        b = rec["boxes"]
        boxes = Boxes(b["center"].copy(), b["size"].copy(), b["yaw"].copy(),
                      b["velocity"].copy(), b["label"].copy(), b["attribute"].copy(),
                      b["num_pts"].copy())
        return Sample(key=key, sweeps=sweeps, images=np.stack(images), K=np.stack(Ks),
                      lidar2cam=np.stack([c["lidar2cam"] for c in rec["cams"]]), boxes=boxes)

    def previous_key(self, key: str) -> str | None:
        """The scene's previous sample (0.5 s earlier), None at a scene's first sample or when the
        previous one is a bad sample (its LiDAR files cannot be read)."""
        index = self._get_index()
        rec = index["samples"].get(key)
        if rec is None:
            raise KeyError(f"nuScenes sample token {key!r} is not in {self.version} at {self.root}")
        prev = rec.get("prev") or None
        return None if prev is None or prev in index["bad"] or prev not in index["samples"] else prev

    def _tables_key(self) -> str:
        """The config and the JSON tables' size and mtime: what the index is built from (its
        file's name; the LiDAR checks it holds are redone on loading it)."""
        vdir = self.root / self.version
        return short_hash({
            "reader": "nuscenes", "format": READER_FORMAT_VERSION, "root": str(self.root),
            "version": self.version, "num_sweeps": self.num_sweeps, "cameras": self.cameras,
            "classes": self.classes, "image_scale": self.image_scale,
            "splits": self.split_names,
            "tables": stat_signature([vdir / f"{t}.json" for t in TABLES]
                                     + [vdir / "splits.json"]),
        })

    def fingerprint(self) -> str:
        """The tables' key and the size and mtime of every LiDAR and camera file the index lists,
        so a file fixed or restored in place is read again (one stat per file)."""
        if self._fingerprint is None:
            index = self._get_index()
            root = str(self.root)
            files = [os.path.join(root, f["path"]) for rec in index["samples"].values()
                     for f in (*rec["sweeps"], *rec["cams"])]
            self._fingerprint = short_hash({"tables": self._tables_key(), "files": files_digest(files)})
        return self._fingerprint

    def describe(self) -> dict:
        """What the fingerprint stands for (written next to the sample cache)."""
        return {"root": str(self.root), "version": self.version, "num_sweeps": self.num_sweeps,
                "cameras": self.cameras, "classes": self.classes,
                "image_scale": self.image_scale, "splits": self.split_names,
                "format": READER_FORMAT_VERSION}

    # ---- pickling: keep the (picklable, plain) index, drop the devkit object ----

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_nusc"] = None
        return state

    # ---- index ----

    def _check_layout(self) -> None:
        """Fail early, naming the first missing folder or table and what it should hold."""
        require_path(self.root, "nuScenes root (the folder holding <version>/, samples/, sweeps/, "
                                "maps/)")
        vdir = require_path(self.root / self.version,
                            f"nuScenes version folder {self.version!r} (the JSON tables); "
                            f"found {sorted(p.name for p in self.root.glob('v1.0-*'))}")
        for t in TABLES:
            require_path(vdir / f"{t}.json", f"nuScenes table {t}.json of {self.version}")

    def _index_path(self) -> Path | None:
        if self.index_dir is None:
            return None
        return self.index_dir / f"nuscenes-{self.version}-{self._tables_key()}-i{INDEX_VERSION}.npz"

    def _get_index(self) -> dict:
        if self._index is not None:
            return self._index
        path = self._index_path()
        if path is not None and path.is_file():
            try:
                with np.load(path, allow_pickle=False) as f:
                    self._index = _index_from_arrays(f)
                self._recheck_bad(self._index)
                return self._index
            except Exception as err:  # noqa: BLE001 - any unreadable index is rebuilt
                warnings.warn(f"nuScenes index: unreadable file {path} ({type(err).__name__}: {err}); "
                              f"rebuilding it", RuntimeWarning, stacklevel=2)
        self._index = self._build_index()
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
            np.savez(tmp, **_index_to_arrays(self._index))
            os.replace(tmp, path)
        return self._index

    def _recheck_bad(self, index: dict) -> None:
        """The samples a stored index holds as bad, checked again: a LiDAR file restored since is
        read, and a refusal quotes the file as it is now (the tables did not change, the files may)."""
        for tok in list(index["bad"]):
            reasons = [check_lidar_bin(self.root / s["path"], 5) for s in index["samples"][tok]["sweeps"]]
            why = next((r for r in reasons if r), None)
            if why is None:
                del index["bad"][tok]
            else:
                index["bad"][tok] = why

    def _load_json(self, path: Path):
        """A table the reader parses itself, refused naming the file when it is not JSON."""
        try:
            with open(path) as f:
                return json.load(f)
        except ValueError as err:
            raise ValueError(f"nuScenes table {path} is not valid JSON (truncated or damaged?): {err}") from None

    def _broken_table(self, err: ValueError) -> ValueError:
        """The devkit refused a table without naming it: find the one that does not parse."""
        vdir = self.root / self.version
        for t in TABLES:
            try:
                self._load_json(vdir / f"{t}.json")
            except ValueError as named:
                return named
        return err

    def devkit(self):
        """The devkit's ``NuScenes`` object (loaded on first use; JSON parsing happens here)."""
        if self._nusc is None:
            import io
            from contextlib import redirect_stdout

            from nuscenes import NuScenes

            vdir = self.root / self.version
            for rec in self._load_json(vdir / "map.json"):
                require_path(self.root / rec["filename"],
                             f"nuScenes map mask listed in {vdir / 'map.json'}")
            try:
                if self.verbose:
                    self._nusc = NuScenes(version=self.version, dataroot=str(self.root), verbose=True)
                else:
                    with redirect_stdout(io.StringIO()):
                        self._nusc = NuScenes(version=self.version, dataroot=str(self.root),
                                              verbose=False)
            except json.JSONDecodeError as err:  # names no file
                raise self._broken_table(err) from None
        return self._nusc

    def _build_index(self) -> dict:
        from nuscenes.eval.detection.utils import category_to_detection_name
        from nuscenes.utils.splits import get_scenes_of_split

        nusc = self.devkit()
        scene_by_name = {s["name"]: s for s in nusc.scene}
        splits: dict[str, list[str]] = {}
        order: list[str] = []
        for ours, theirs in self.split_names.items():
            tokens = []
            for name in get_scenes_of_split(theirs, nusc):
                scene = scene_by_name.get(name)
                if scene is None:  # the split lists scenes of every version
                    continue
                tok = scene["first_sample_token"]
                while tok:
                    tokens.append(tok)
                    tok = nusc.get("sample", tok)["next"]
            splits[ours] = tokens
            order += tokens
        samples, bad = {}, {}
        cls_index = {c: i for i, c in enumerate(self.classes)}
        attr_name = {a["token"]: a["name"] for a in nusc.attribute}
        for tok in track(order, f"nuScenes {self.version} index", self.progress):
            if tok in samples:
                continue
            rec, reason = self._index_sample(nusc, tok, cls_index, attr_name,
                                             category_to_detection_name)
            samples[tok] = rec
            if reason:
                bad[tok] = reason
        return {"splits": splits, "samples": samples, "bad": bad}

    def _index_sample(self, nusc, token, cls_index, attr_name, cat2det):
        sample = nusc.get("sample", token)
        who = f"nuScenes sample {token}"
        if LIDAR not in sample["data"]:
            raise ValueError(f"{who} has no {LIDAR} keyframe in sample_data")
        sd = nusc.get("sample_data", sample["data"][LIDAR])
        cs0 = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        ego0 = nusc.get("ego_pose", sd["ego_pose_token"])
        key2global = pose(ego0["rotation"], ego0["translation"]) @ rigid(None, cs0["translation"])
        global2key = inv_rigid(key2global)
        t_key = sd["timestamp"]
        sweeps, reason = [], None
        for j in range(self.num_sweeps + 1):
            if j > 0:
                if not sd["prev"]:
                    break
                sd = nusc.get("sample_data", sd["prev"])
            cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
            ego = nusc.get("ego_pose", sd["ego_pose_token"])
            s2k = global2key @ pose(ego["rotation"], ego["translation"]) @ pose(
                cs["rotation"], cs["translation"])
            path = self.root / sd["filename"]
            why = check_lidar_bin(path, 5)
            if why and why.startswith("missing"):
                raise FileNotFoundError(f"{who}: {why} (LIDAR_TOP .pcd.bin, 5 float32 columns "
                                        f"x y z intensity ring; sample_data {sd['token']})")
            reason = reason or why
            sweeps.append({"path": sd["filename"], "sensor2key": s2k,
                           "dt": (t_key - sd["timestamp"]) / 1e6})
        cams = []
        for ch in self.cameras:
            if ch not in sample["data"]:
                raise ValueError(f"{who} has no keyframe image for camera {ch} "
                                 f"(has {sorted(k for k in sample['data'] if k.startswith('CAM'))})")
            cd = nusc.get("sample_data", sample["data"][ch])
            require_path(self.root / cd["filename"], f"{who}: {ch} image")
            cs = nusc.get("calibrated_sensor", cd["calibrated_sensor_token"])
            ego = nusc.get("ego_pose", cd["ego_pose_token"])
            # ego motion between the LiDAR and the camera timestamps, as mmdet3d does it
            cam2global = pose(ego["rotation"], ego["translation"]) @ pose(cs["rotation"],
                                                                          cs["translation"])
            cams.append({"path": cd["filename"], "K": np.asarray(cs["camera_intrinsic"], float),
                         "lidar2cam": inv_rigid(cam2global) @ key2global})
        return {"sweeps": sweeps, "cams": cams, "prev": sample["prev"] or "",
                "boxes": self._boxes(nusc, sample, global2key, cls_index, attr_name, cat2det)}, \
            reason

    def _boxes(self, nusc, sample, global2key, cls_index, attr_name, cat2det) -> dict:
        rows = []
        R = global2key[:3, :3]
        for at in sample["anns"]:
            ann = nusc.get("sample_annotation", at)
            name = cat2det(ann["category_name"])
            if name not in cls_index:
                continue
            c = R @ np.asarray(ann["translation"], float) + global2key[:3, 3]
            yaw = yaw_of(R @ quat_to_matrix(ann["rotation"]))
            wid, length, hgt = ann["size"]  # devkit order (w, l, h)
            if VELOCITY_FIELD in ann:
                v = np.asarray(ann[VELOCITY_FIELD], float)
            else:
                v = nusc.box_velocity(at)  # NaN where the devkit cannot estimate it
            v = R @ v
            attr = attr_name[ann["attribute_tokens"][0]] if ann["attribute_tokens"] else ""
            rows.append((c, (length, wid, hgt), yaw, v[:2], cls_index[name], attr, ann["num_lidar_pts"]))
        if not rows:
            e = Boxes.empty()
            return {f: getattr(e, f) for f in ("center", "size", "yaw", "velocity", "label",
                                               "attribute", "num_pts")}
        return {
            "center": np.array([r[0] for r in rows], float),
            "size": np.array([r[1] for r in rows], float),
            "yaw": np.array([r[2] for r in rows], float),
            "velocity": np.array([r[3] for r in rows], float),
            "label": np.array([r[4] for r in rows], np.int64),
            "attribute": np.array([r[5] for r in rows], dtype="<U32"),
            "num_pts": np.array([r[6] for r in rows], np.int64),
        }


_BOXES = ("center", "size", "yaw", "velocity", "label", "attribute", "num_pts")


def _index_to_arrays(index: dict) -> dict[str, np.ndarray]:
    """The index as flat arrays (no Python objects, so it loads with ``allow_pickle=False``)."""
    recs = list(index["samples"].values())
    sweeps = [s for r in recs for s in r["sweeps"]]
    cams = [c for r in recs for c in r["cams"]]
    out = {"tokens": np.array(list(index["samples"]), dtype=str),
           "prev": np.array([r.get("prev", "") for r in recs], dtype=str),
           "bad_keys": np.array(list(index["bad"]), dtype=str),
           "bad_reasons": np.array(list(index["bad"].values()), dtype=str),
           "split_names": np.array(list(index["splits"]), dtype=str),
           "sweeps_count": np.array([len(r["sweeps"]) for r in recs], np.int64),
           "sweeps_path": np.array([s["path"] for s in sweeps], dtype=str),
           "sweeps_sensor2key": np.array([s["sensor2key"] for s in sweeps], np.float64).reshape(-1, 4, 4),
           "sweeps_dt": np.array([s["dt"] for s in sweeps], np.float64),
           "cams_count": np.array([len(r["cams"]) for r in recs], np.int64),
           "cams_path": np.array([c["path"] for c in cams], dtype=str),
           "cams_K": np.array([c["K"] for c in cams], np.float64).reshape(-1, 3, 3),
           "cams_lidar2cam": np.array([c["lidar2cam"] for c in cams], np.float64).reshape(-1, 4, 4),
           "boxes_count": np.array([len(r["boxes"]["label"]) for r in recs], np.int64)}
    for i, keys in enumerate(index["splits"].values()):
        out[f"split_{i}"] = np.array(list(keys), dtype=str)
    for f in _BOXES:
        parts = [r["boxes"][f] for r in recs]
        out[f"boxes_{f}"] = np.concatenate(parts) if parts else np.zeros(0)
    return out


def _index_from_arrays(a) -> dict:
    """Inverse of :func:`_index_to_arrays`."""
    def starts(name):
        count = a[f"{name}_count"]
        return np.concatenate([[0], np.cumsum(count)]).astype(np.int64)

    sw, cm, bx = starts("sweeps"), starts("cams"), starts("boxes")
    sw_path, sw_s2k, sw_dt = a["sweeps_path"], a["sweeps_sensor2key"], a["sweeps_dt"]
    cm_path, cm_K, cm_l2c = a["cams_path"], a["cams_K"], a["cams_lidar2cam"]
    boxes = {f: a[f"boxes_{f}"] for f in _BOXES}
    prev = a["prev"]
    samples = {}
    for i, tok in enumerate(a["tokens"].tolist()):
        samples[tok] = {
            "sweeps": [{"path": str(sw_path[j]), "sensor2key": sw_s2k[j], "dt": float(sw_dt[j])}
                       for j in range(sw[i], sw[i + 1])],
            "cams": [{"path": str(cm_path[j]), "K": cm_K[j], "lidar2cam": cm_l2c[j]}
                     for j in range(cm[i], cm[i + 1])],
            "boxes": {f: v[bx[i]:bx[i + 1]] for f, v in boxes.items()},
            "prev": str(prev[i]),
        }
    splits = {name: a[f"split_{i}"].tolist() for i, name in enumerate(a["split_names"].tolist())}
    return {"splits": splits, "samples": samples,
            "bad": dict(zip(a["bad_keys"].tolist(), a["bad_reasons"].tolist()))}
