"""The synthetic dataset as a Reader: sample keys per split, and each key's sample rendered
from its scene by the LiDAR and the cameras."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from dataclasses import dataclass

import numpy as np

from ...eval.geometry import rot_2d_rad
from ...seeding import rng_for
from ..sample import Boxes, Sample, Sweep
from .camera import camera_calibration, render_cameras
from .layout import build_scene
from .lidar import ego_pose, lidar_sweep
from .params import WORLD_FIELDS, WorldParams, check_splits

# Bumped whenever the generator's output changes, so cached samples are rebuilt.
GENERATOR_VERSION = 4
KEYFRAME_INTERVAL = 0.5  # s between keyframes (nuScenes' 2 Hz annotation rate)
PREVIOUS = "-prev"  # key suffix of a keyframe's previous keyframe (the same scene 0.5 s earlier)


@dataclass
class Render:
    """A sample and what generated it: per-point and per-pixel owner ids (``SKY``, ``GROUND``,
    or an owner index), ``owner_box[o]`` = the box index of owner o (-1 for distractors),
    ``cam_depth`` = ray length (m) of every pixel's hit (inf for sky)."""

    sample: Sample
    point_owner: tuple[np.ndarray, ...]
    cam_owner: np.ndarray
    cam_depth: np.ndarray
    owner_box: np.ndarray
    owner_kind: list[str]


class SyntheticReader:
    """Procedural camera+LiDAR scenes, keys ``synthetic-<split>-<index:06d>``.

    ``splits`` gives the samples per split; ``depth=True`` gives each sample its per-pixel depth
    (``Sample.depth``, read by fog's depth-based blend); every other keyword is a ``WorldParams``
    field, a plain value (Hydra instantiates it from ``conf/data/synthetic.yaml``). Unknown
    keywords and nonsense values raise errors naming the config key. Classes outside ``CLASSES``
    are refused; known classes left out of ``classes`` still appear in the scenes, unlabelled.
    """

    def __init__(self, *, splits=None, depth: bool = False, **world):
        unknown = [name for name in world if name not in WORLD_FIELDS]
        if unknown:
            raise TypeError(
                f"data.reader.{unknown[0]} is not a parameter of the synthetic world "
                f"(known: splits, {', '.join(WORLD_FIELDS)})"
            )
        self.params = WorldParams(**world)
        self.splits = check_splits(splits)
        if not isinstance(depth, bool):
            raise TypeError(f"data.reader.depth must be true or false, got {depth!r}")
        self.depth = depth
        self.classes = list(self.params.classes)
        self._fingerprint = None

    # --- Reader protocol ---------------------------------------------------------------------

    def keys(self, split: str) -> list[str]:
        """``synthetic-<split>-000000`` ... in index order; ValueError for an unknown split."""
        if split not in self.splits:
            raise ValueError(
                f"synthetic data has no split {split!r} (data.splits: {sorted(self.splits)})"
            )
        return [f"synthetic-{split}-{i:06d}" for i in range(self.splits[split])]

    def load(self, key: str) -> Sample:
        """The clean sample of ``key`` (identical arrays every time)."""
        r = self.render(key)
        return dataclasses.replace(r.sample, depth=r.cam_depth) if self.depth else r.sample

    def previous_key(self, key: str) -> str | None:
        """The key of the previous keyframe: the same scene rendered 0.5 s earlier, in the ego
        frame of that moment, objects moved back by their velocities (never None: every scene
        runs back in time)."""
        if key.endswith(PREVIOUS):
            raise KeyError(f"{key!r} is already a previous keyframe; fusionlab keeps one step back")
        return key + PREVIOUS

    def fingerprint(self) -> str:
        """Hash of the generator version and every world parameter (split sizes excluded)."""
        if self._fingerprint is None:
            extra = {"depth": True} if self.depth else {}  # unchanged for the default
            payload = json.dumps(
                {"version": GENERATOR_VERSION, **self.params.record(), **extra}, sort_keys=True
            )
            self._fingerprint = "synthetic-" + hashlib.sha256(payload.encode()).hexdigest()[:16]
        return self._fingerprint

    # --- extras --------------------------------------------------------------------------------

    def describe(self) -> dict:
        """The world parameters as plain JSON values (written next to the cache)."""
        return {
            "generator_version": GENERATOR_VERSION,
            **json.loads(json.dumps(self.params.record())),
            **({"depth": True} if self.depth else {}),
        }

    def render(self, key: str) -> Render:
        """Sample plus the ground-truth id maps (which owner every LiDAR point / pixel shows)."""
        if not isinstance(key, str) or re.fullmatch(
            r"synthetic-[a-z0-9_]+-\d{6}(" + PREVIOUS + ")?", key
        ) is None:
            raise KeyError(
                f"not a synthetic sample key: {key!r} (expected e.g. 'synthetic-val-000003')"
            )
        if key.endswith(PREVIOUS):
            return render_sample(key, self.params, scene_key=key[: -len(PREVIOUS)],
                                 t0=-KEYFRAME_INTERVAL)
        return render_sample(key, self.params)

    def __repr__(self) -> str:
        return f"SyntheticReader({self.fingerprint()}, splits={self.splits})"


def render_sample(key: str, params: WorldParams, scene_key: str | None = None,
                  t0: float = 0.0) -> Render:
    """Build the scene of ``scene_key`` (default ``key``), sweep the LiDAR through it and render
    the cameras at time ``t0`` (0: the keyframe), in the ego frame of ``t0``.

    Sweeps are instantaneous: between sweeps the ego and the moving objects move (constant
    velocity), within one sweep they do not. The reported calibration is a copy of the truth
    (clean data; corruptions replace it).
    """
    scene = build_scene(scene_key or key, params)
    lidar_rng = rng_for(key, "synthesis.lidar", params.seed)
    key2t = None if t0 == 0 else np.linalg.inv(ego_matrix(scene, t0))
    sweeps, owners = [], []
    for j in range(params.num_sweeps):
        dt = j * params.sweep_interval
        t = -dt if t0 == 0 else t0 - dt  # -dt exactly as before (0.0 - 0.0 is +0.0, not -0.0)
        pts, own, s2k = lidar_sweep(scene, params, t, lidar_rng)
        sweeps.append(Sweep(points=pts, sensor2key=s2k if key2t is None else key2t @ s2k,
                            dt=float(dt)))
        owners.append(own)
    boxes = _with_point_counts(scene.boxes if key2t is None else _boxes_at(scene.boxes, t0, key2t),
                               scene.owner_box, owners)
    K, l2c = camera_calibration(params)
    images, cam_owner, cam_depth = render_cameras(
        scene, params, K, l2c, rng_for(key, "synthesis.camera", params.seed), t0, key2t
    )
    sample = Sample(
        key=key, sweeps=tuple(sweeps), images=images, K=K.copy(), lidar2cam=l2c.copy(), boxes=boxes
    )
    return Render(
        sample=sample,
        point_owner=tuple(owners),
        cam_owner=cam_owner,
        cam_depth=cam_depth,
        owner_box=scene.owner_box,
        owner_kind=list(scene.owner_kind),
    )


def ego_matrix(scene, t: float) -> np.ndarray:
    """4x4 pose of the ego at time t in the keyframe frame (what a sweep's sensor2key holds)."""
    pos, yaw = ego_pose(scene, t)
    out = np.eye(4)
    out[:2, :2] = rot_2d_rad(yaw)
    out[:2, 3] = pos
    return out


def _boxes_at(boxes: Boxes, t: float, key2t: np.ndarray) -> Boxes:
    """``boxes`` at time t (moved by their velocities) in the ego frame of t."""
    center = boxes.center.copy()
    center[:, :2] += boxes.velocity * t
    center = center @ key2t[:3, :3].T + key2t[:3, 3]
    dyaw = float(np.arctan2(key2t[1, 0], key2t[0, 0]))
    velocity = boxes.velocity @ key2t[:2, :2].T
    return Boxes(center, boxes.size, boxes.yaw + dyaw, velocity, boxes.label, boxes.attribute,
                 boxes.num_pts)


def _with_point_counts(boxes: Boxes, owner_box, point_owners) -> Boxes:
    """``boxes`` with ``num_pts``: the returns of the keyframe AND of every sweep that hit each
    box's owner (clean data; corruptions never recompute it)."""
    if not len(boxes):
        return boxes
    all_own = np.concatenate(point_owners)
    box_of = owner_box[all_own[all_own >= 0]]
    counts = np.bincount(box_of[box_of >= 0], minlength=len(boxes)).astype(np.int64)
    return Boxes(
        boxes.center, boxes.size, boxes.yaw, boxes.velocity, boxes.label, boxes.attribute, counts
    )
