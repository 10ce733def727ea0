"""Content-addressed model cache: one entry per training-relevant config, trained once, and the
key (the part of the config that determines a trained model).

Entries are written into a work folder (``.<key>.resume``) and renamed into place when complete,
so a half-written entry is never used; an interrupted training leaves its folder, with the
checkpoint of its last epoch, and a rerun resumes from it. Concurrent jobs that need the same model
wait on a file lock.
Each entry records the size and SHA-256 of its files when it is published and is checked against
them when it is used: a damaged entry is moved aside and retrained, never loaded.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from filelock import FileLock, Timeout
from omegaconf import DictConfig, OmegaConf

from ..corrupt import build_augment
from ..utils import CONFIG_DIR

# Bumped whenever code changes what a given config trains into (features, targets, losses,
# augmentation), so cached models from older code retrain instead of being reused.
TRAINING_VERSION = 3
MODEL = "model.ckpt"
BEFORE_FINAL = "before_final.ckpt"
INFO = "train.json"
SUMS = "checksums.json"
STREAMS = ("lidar_only", "camera_only")  # the single-sensor models a fusion model starts from
# how samples are fetched or shown, not what they are, or what no model reads (``depth``, the
# camera fog's per-pixel depth): not part of a model's key
NOT_TRAINING_DATA_KEYS = (
    "num_workers", "progress", "verbose", "index_dir", "lidar_sensor", "depth", "val_during_training",
)
DECODING_ONLY_BACKBONE_KEYS = ("point_velocity",)
"""Backbone keys that act after the network, on its decoded boxes: they train nothing, so a change
reuses the trained model."""
VAL_SPLIT_IN_KEY = 100
"""What every key holds for ``splits.val``, whatever the config asks: the val split trains nothing,
and models trained while it was in the key (at its default, 100) keep their keys."""
LAST = "last.ckpt"
"""In a training's work folder: the checkpoint after its latest epoch, to resume from."""
# what tempfile.mkdtemp(prefix=f".{key}.") left behind when its training was killed (code before
# trainings resumed); not the work folder ``.<key>.resume`` of an interrupted training
_LEFTOVER = re.compile(r"^\.(?P<key>.+-[0-9a-f]{16})\.(?!resume$)[a-z0-9_]+$")

log = logging.getLogger("fusionlab")


def config_hash(payload: dict) -> str:
    """A short stable hash of a JSON-able dict."""
    blob = json.dumps(payload, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def model_epochs(schedule: DictConfig, fusion: str) -> int:
    """Epochs this model trains: a pretrained stream its own count, anything else ``epochs``."""
    if fusion in STREAMS and schedule.pretrain:
        return int(schedule.lidar_pretrain_epochs if fusion == "lidar_only" else schedule.camera_pretrain_epochs)
    return int(schedule.epochs)


def _fusion_identity(node: dict) -> dict:
    """What of a fusion node builds the model: all but the report keys, ``_target_`` as the class
    it imports (so a built-in name and its own class path are one step)."""
    from ..model import REPORT_KEYS, step_class

    out = {k: v for k, v in node.items() if k not in REPORT_KEYS}
    try:
        cls = step_class(out)
    except ValueError:  # not importable here: compared as written
        return out
    out["_target_"] = f"{cls.__module__}.{cls.__qualname__}"
    return out


def fusion_in_key(cfg: DictConfig, fusion: str) -> dict | None:
    """The job's fusion node where it builds another model than ``conf/fusion/<fusion>.yaml`` does
    (another class or arguments under the same name), else None: a step as its own file defines it
    keeps the key it had when keys held its name only."""
    if str(cfg.fusion.get("name")) != fusion:
        return None  # a step the job does not configure (the streams): built from its own file
    mine = _fusion_identity(OmegaConf.to_container(cfg.fusion, resolve=True))
    path = Path(CONFIG_DIR) / "fusion" / f"{fusion}.yaml"
    own = OmegaConf.to_container(OmegaConf.load(path), resolve=True) if path.is_file() else {"name": fusion}
    return None if mine == _fusion_identity(own) else mine


def _reads_camera(cfg: DictConfig, fusion: str) -> bool:
    """Whether the model ``fusion`` has a camera stream (True where its class does not import)."""
    from ..model import step_class

    own = str(cfg.fusion.get("name")) == fusion
    node = OmegaConf.to_container(cfg.fusion, resolve=True) if own else {"name": fusion}
    try:
        return bool(step_class(node).needs_camera)
    except ValueError:
        return True


def _default_camera_rig(data: dict, backbone: dict, backbone_name: str) -> None:
    """For a model without a camera: one fixed synthetic camera rig (``data.reader``'s camera
    fields, ``KEY_CAMERA_RIG``, and the backbone's own ``image_size``) in the key. The rig changes
    no LiDAR input, so a new rig reuses the trained LiDAR stream, and every key made before keeps
    its value."""
    from ..data.synthetic.params import KEY_CAMERA_RIG

    reader = data.get("reader") or {}
    if not str(reader.get("_target_", "")).endswith("SyntheticReader"):
        return
    for name, value in KEY_CAMERA_RIG.items():
        if name in reader:
            reader[name] = list(value) if isinstance(value, tuple) else value
    own = Path(CONFIG_DIR) / "backbone" / f"{backbone_name}.yaml"
    if "image_size" in backbone and own.is_file():
        backbone["image_size"] = list(OmegaConf.load(own).get("image_size", backbone["image_size"]))


def training_payload(cfg: DictConfig, fusion: str, augment: DictConfig | dict) -> dict:
    """The part of the config that determines a trained model (the cache key's content)."""
    data = OmegaConf.to_container(cfg.data, resolve=True)
    for key in NOT_TRAINING_DATA_KEYS:  # how samples are fetched or shown, not what they are
        data.pop(key, None)
        data.get("reader", {}).pop(key, None)
    data.get("max_samples", {}).pop("val", None)
    for node in (data, data.get("reader", {})):
        if isinstance(node.get("splits"), dict) and "val" in node["splits"]:
            node["splits"]["val"] = VAL_SPLIT_IN_KEY
    aug = build_augment(augment)
    aug = "none" if aug.is_identity else asdict(aug)
    if isinstance(aug, dict):
        if aug["lr"] is None:
            del aug["lr"]  # the schedule's lr, as before the key existed
        # before this, an augmented model that resumed the clean checkpoint trained its final
        # epoch without the noise: those models retrain, and no other model does
        aug["noise_on_resume"] = True
    schedule = OmegaConf.to_container(cfg.schedule, resolve=True)
    if fusion in STREAMS and schedule.get("pretrain"):
        # a pretrained stream depends on its own epoch count only, not on the other stream's,
        # the fusion model's or the camera freezing that applies after it
        own = model_epochs(cfg.schedule, fusion)
        for k in ("lidar_pretrain_epochs", "camera_pretrain_epochs", "freeze_camera"):
            schedule.pop(k, None)
        schedule["epochs"] = own
    backbone = OmegaConf.to_container(cfg.backbone, resolve=True)
    for key in DECODING_ONLY_BACKBONE_KEYS:
        backbone.pop(key, None)
    reads_camera = _reads_camera(cfg, fusion)
    if not reads_camera:
        _default_camera_rig(data, backbone, str(cfg.backbone.get("name")))
    camera = backbone.get("camera") or {}
    if not camera.get("depth_supervision") or not reads_camera:
        # a loss weight added after the keys: off (or a model without a camera) keeps its key
        camera.pop("depth_supervision", None)
    payload = {
        "data": data, "backbone": backbone, "fusion": fusion,
        "augment": aug, "schedule": schedule,
        "seed": int(cfg.seed), "precision": str(cfg.trainer.precision),
        "training_version": TRAINING_VERSION,
    }
    node = fusion_in_key(cfg, fusion)
    if node is not None:
        payload["fusion_node"] = node
    return payload


def model_key(cfg: DictConfig, fusion: str, augment) -> str:
    """The cache key of the model ``fusion`` trained with ``augment`` under ``cfg``."""
    return f"{fusion}-{config_hash(training_payload(cfg, fusion, augment))}"


def file_sum(path: Path) -> dict:
    """Size and SHA-256 of a file (read in chunks: checkpoints can be large)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return {"size": path.stat().st_size, "sha256": h.hexdigest()}


def published_sha(entry: Path, name: str = MODEL) -> str | None:
    """The SHA-256 ``checksums.json`` recorded for ``entry/name`` when the entry was published."""
    try:
        sums = json.loads((Path(entry) / SUMS).read_text())
    except (OSError, ValueError):
        return None
    sha = sums.get(name, {}).get("sha256") if isinstance(sums, dict) else None
    return sha if isinstance(sha, str) else None


def checkpoint_key(ckpt: dict) -> str | None:
    """The cache key a loaded checkpoint records (``hyper_parameters.cache_key``), None if none."""
    hp = ckpt.get("hyper_parameters") if isinstance(ckpt, dict) else None
    key = hp.get("cache_key") if isinstance(hp, dict) else None
    return key if isinstance(key, str) and key else None


def verify_checkpoint(ckpt: Path) -> None:
    """A checkpoint in a cache entry (``mode=eval ckpt=<entry>/model.ckpt``) must be the file its
    ``checksums.json`` recorded when the entry was published; one line naming it otherwise."""
    ckpt = Path(ckpt)
    want = None
    try:
        sums = json.loads((ckpt.parent / SUMS).read_text())
        want = sums.get(ckpt.name) if isinstance(sums, dict) else None
    except FileNotFoundError:
        return  # not an entry (or one from before checksums): nothing recorded to compare
    except (OSError, ValueError) as err:
        raise ValueError(f"ckpt={ckpt}: its entry's {SUMS} cannot be read ({type(err).__name__})") from None
    if not isinstance(want, dict):
        return
    if file_sum(ckpt) != {"size": want.get("size"), "sha256": want.get("sha256")}:
        raise ValueError(f"ckpt={ckpt} does not match the size and SHA-256 that {ckpt.parent / SUMS} "
                         f"recorded when the entry was published: it was replaced or damaged")


def _read_info(entry: Path) -> dict:
    try:
        info = json.loads((Path(entry) / INFO).read_text())
    except (OSError, ValueError):
        return {}
    return info if isinstance(info, dict) else {}


class ModelCache:
    """``root/<key>/`` holds model.ckpt, before_final.ckpt (if any), train.json and checksums.json."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    def entry(self, key: str) -> Path:
        return self.root / key

    def lineage(self, cfg: DictConfig, fusion: str, ckpt: Path) -> dict:
        """Which weights ``ckpt`` holds: its SHA-256 and the streams' it was trained from.

        A key names a recipe, not its outcome: the same key trains other weights on another SIMD
        level or thread count, so a pairing by seed is a pairing only where the streams agree.
        ``streams`` is {stream: SHA-256} (a stream's own; {} for a model trained from scratch),
        None where it cannot be established.
        """
        ckpt = Path(ckpt)
        inside = ckpt.parent.parent == self.root  # else a checkpoint from elsewhere (mode=eval)
        model = file_sum(ckpt)["sha256"]  # the file that ran, whatever its entry published
        if fusion in STREAMS:
            return {"model": model, "streams": {fusion: model}}
        return {"model": model, "streams": self.streams_of(cfg, ckpt.parent) if inside else None}

    def streams_of(self, cfg: DictConfig, entry: Path) -> dict | None:
        """{stream: SHA-256} a fusion model in this cache was trained from: as its train.json
        records them; for an augmented model that resumed a clean one, the clean one's; for an
        entry trained before train.json recorded them, the stream entries of its config that were
        published before its training began (entries are immutable once published, so those are
        the ones it loaded); None when that cannot be shown."""
        info = _read_info(entry)
        if "streams" in info:
            return info["streams"] if isinstance(info["streams"], dict) else None
        if not ((info.get("payload") or {}).get("schedule") or {}).get("pretrain", True):
            return {}  # trained from scratch: no streams
        if info.get("resumed_from"):
            return self.streams_of(cfg, self.entry(Path(str(info["resumed_from"])).parent.name))
        try:
            began = (Path(entry) / INFO).stat().st_mtime - float(info["train_s"])
        except (OSError, KeyError, TypeError, ValueError):
            return None
        found = {}
        for name in STREAMS:
            stream = self.entry(model_key(cfg, name, {"name": "none"}))
            sha = published_sha(stream)
            if sha is None or (stream / MODEL).stat().st_mtime >= began:
                return None
            found[name] = sha
        return found

    def has(self, key: str) -> bool:
        """An intact entry exists (every file as recorded when it was published)."""
        return self.problem(key) is None

    def problem(self, key: str) -> str | None:
        """Why the entry of ``key`` cannot be used (None when it can): missing or damaged files.

        An entry published before checksums were recorded is accepted when its checkpoints load,
        and its checksums are recorded then.
        """
        entry = self.entry(key)
        if not (entry / MODEL).is_file():
            return f"no {MODEL}"
        try:
            sums = json.loads((entry / SUMS).read_text())
        except FileNotFoundError:
            return self._adopt(entry)
        except (OSError, ValueError) as err:
            return f"unreadable {SUMS} ({type(err).__name__})"
        if not isinstance(sums, dict) or MODEL not in sums:
            return f"{SUMS} does not list {MODEL}"
        for name, want in sums.items():
            path = entry / name
            if not path.is_file():
                return f"{path} is missing"
            size = path.stat().st_size
            if size != want.get("size"):
                return f"{path} has {size} bytes, {want.get('size')} when it was published"
            if file_sum(path)["sha256"] != want.get("sha256"):
                return f"{path} does not match the SHA-256 recorded when it was published"
        return None

    def _adopt(self, entry: Path) -> str | None:
        """Check an entry without checksums by loading its checkpoints and reading the key each
        records (a file that loads may hold another key's model); record them if both hold."""
        import torch

        names = [n for n in (MODEL, BEFORE_FINAL, INFO) if (entry / n).is_file()]
        for name in names:
            if name.endswith(".ckpt"):
                try:
                    ckpt = torch.load(entry / name, map_location="cpu", weights_only=True)
                except Exception as err:  # noqa: BLE001 - any unreadable checkpoint is rebuilt
                    return f"{entry / name} cannot be loaded ({type(err).__name__})"
                recorded = checkpoint_key(ckpt)
                if recorded != entry.name:
                    return f"{entry / name} holds the model of cache key {recorded}, not {entry.name}"
        _write_sums(entry, names)
        return None

    def get_or_train(self, key: str, train: Callable[[Path], None], scratch: Path | None = None) -> Path:
        """Return the entry for ``key``; if missing or damaged, run ``train(tmp_dir)`` under a lock,
        then publish.

        ``scratch``: set on secondary DDP ranks, which train alongside rank 0 (which holds the lock
        and publishes) into this private directory and use it, publishing nothing.
        """
        self.root.mkdir(parents=True, exist_ok=True)
        if self.has(key):
            return self.entry(key)
        if scratch is not None:
            scratch.mkdir(parents=True, exist_ok=True)
            train(scratch)
            return scratch
        with FileLock(str(self.root / f"{key}.lock")):
            self._remove_leftovers(key)  # we hold the lock: nobody is training into them
            problem = self.problem(key)
            if problem is None:  # trained by a concurrent job while we waited
                return self.entry(key)
            final = self.entry(key)
            if final.exists():
                aside = self._aside_path(key)
                os.replace(final, aside)
                log.warning("model cache: %s; moved the entry aside to %s and retraining it",
                            problem, aside)
            tmp = self.work_dir(key)
            tmp.mkdir(exist_ok=True)
            for stray in tmp.glob(".*.tmp"):  # files being written when it was stopped
                stray.unlink(missing_ok=True)
            try:
                train(tmp)
                if not (tmp / MODEL).is_file():
                    raise RuntimeError(f"training for cache entry {key} wrote no {MODEL}")
                (tmp / LAST).unlink(missing_ok=True)  # the entry holds what its checksums list
                _write_sums(tmp, [n for n in (MODEL, BEFORE_FINAL, INFO) if (tmp / n).is_file()])
                os.replace(tmp, final)
            except OSError:  # a full disk, say: the epochs kept resume once it is fixed
                raise
            except Exception:  # a failed training's state is not resumed; an interrupted one's is
                shutil.rmtree(tmp, ignore_errors=True)
                raise
        return self.entry(key)

    def work_dir(self, key: str) -> Path:
        """Where the training of ``key`` writes until it is published: kept when the training is
        interrupted (a signal, killed outright, or a disk error), so a rerun resumes from its last
        epoch; removed when it fails otherwise."""
        return self.root / f".{key}.resume"

    def _aside_path(self, key: str) -> Path:
        """A free ``<key>.damaged-<time>[-n]`` name: a second damage within the same second (a
        retrained entry that is damaged again) must not collide with the first one's. The caller
        holds the key's lock, so no other process picks the same name."""
        stamp = time.strftime("%Y%m%d-%H%M%S")
        aside, n = self.root / f"{key}.damaged-{stamp}", 1
        while aside.exists():
            aside, n = self.root / f"{key}.damaged-{stamp}-{n}", n + 1
        return aside

    def _remove_leftovers(self, key: str) -> None:
        for path in self.root.glob(f".{key}.*"):
            if path.is_dir() and _LEFTOVER.match(path.name):
                log.info("model cache: removing %s, left by a training that did not finish", path)
                shutil.rmtree(path, ignore_errors=True)

    def clean_leftovers(self) -> None:
        """Remove the temporary folders of killed trainings, each only when its key's lock is free
        (a folder whose lock is held belongs to a training still running)."""
        if not self.root.is_dir():
            return
        keys = {m["key"] for p in self.root.iterdir() if (m := _LEFTOVER.match(p.name)) and p.is_dir()}
        for key in sorted(keys):
            lock = FileLock(str(self.root / f"{key}.lock"), timeout=0)
            try:
                with lock:
                    self._remove_leftovers(key)
            except Timeout:
                continue


def _write_sums(entry: Path, names: list[str]) -> None:
    """``checksums.json``: size and SHA-256 of each file, written atomically."""
    tmp = entry / f".{SUMS}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps({n: file_sum(entry / n) for n in names}, indent=1))
    os.replace(tmp, entry / SUMS)
