"""``python -m fusionlab.preview [overrides]``: PNG pictures of a few validation samples.

For each sample: every camera image with the keyframe LiDAR points projected through the
sample's reported calibration (coloured by depth), a mosaic of all cameras, and a BEV picture of
all sweeps' points with the ground-truth boxes. When ``corruption`` is not the clean one, each
camera also gets a picture with the clean projection above the corrupted one (the corrupted
calibration and the kept points), and a BEV of the kept points. Files go to the Hydra job
directory; their paths are printed. ``+preview.samples=N`` picks how many (default 3).
"""

from __future__ import annotations

from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig
from PIL import Image, ImageDraw

from .data.realdata import register_resolver
from .errors import refused_in_one_line, require_values
from .utils import CONFIG_DIR, split_keys
from .viz import draw_bev, draw_camera

register_resolver()  # ${from_export:...} in conf/data
UPSCALE = 3  # the 96 x 256 default images are small; pictures are drawn 3x larger


def scaled_lidar2img(K: np.ndarray, lidar2cam: np.ndarray, scale: int) -> np.ndarray:
    """4x4 projection into an image upscaled ``scale`` times (pixel centres at integers)."""
    s = float(scale)
    K2 = np.diag([s, s, 1.0]) @ K
    K2[:2, 2] += (s - 1) / 2
    pad = np.eye(4)
    pad[:3, :3] = K2
    return pad @ lidar2cam


def _upscale(img: np.ndarray, scale: int) -> np.ndarray:
    return np.repeat(np.repeat(img, scale, 0), scale, 1)


def _caption(img: np.ndarray, text: str) -> np.ndarray:
    pil = Image.fromarray(img)
    draw = ImageDraw.Draw(pil)
    draw.rectangle([0, 0, 7 * len(text) + 6, 14], fill=(0, 0, 0))
    draw.text((3, 1), text, fill=(255, 255, 255))
    return np.asarray(pil).copy()


def camera_picture(
    sample, cam: int, scale: int = UPSCALE, caption: str | None = None
) -> np.ndarray:
    """Camera ``cam`` of ``sample`` upscaled, with its keyframe points through its calibration."""
    pts = sample.sweeps[0].points[:, :3] if sample.sweeps else np.zeros((0, 3))
    if sample.sweeps and not np.allclose(sample.sweeps[0].sensor2key, np.eye(4)):
        s2k = sample.sweeps[0].sensor2key
        pts = pts.astype(np.float64) @ s2k[:3, :3].T + s2k[:3, 3]
    img = draw_camera(
        _upscale(sample.images[cam], scale),
        pts,
        scaled_lidar2img(sample.K[cam], sample.lidar2cam[cam], scale),
    )
    return _caption(img, caption) if caption else img


def mosaic(pictures: list[np.ndarray], cols: int = 2) -> np.ndarray:
    """Pictures of one size in a grid (row-major), black where the grid is not full."""
    h, w = pictures[0].shape[:2]
    rows = -(-len(pictures) // cols)
    out = np.zeros((rows * h, cols * w, 3), np.uint8)
    for i, p in enumerate(pictures):
        r, c = divmod(i, cols)
        out[r * h : (r + 1) * h, c * w : (c + 1) * w] = p
    return out


def sample_pictures(
    sample,
    bev_range,
    corrupted=None,
    corruption_name: str = "corrupted",
    cam_names: list[str] | None = None,
) -> dict[str, np.ndarray]:
    """Name -> RGB picture for one sample (and its corrupted copy, if given)."""
    names = cam_names or [f"cam{c}" for c in range(sample.num_cameras)]
    out: dict[str, np.ndarray] = {}
    cams = []
    for c in range(sample.num_cameras):
        pic = camera_picture(sample, c, caption=f"{sample.key} {names[c]}")
        out[names[c]] = pic
        cams.append(pic)
    out["cameras"] = mosaic(cams)
    out["bev"] = _caption(
        draw_bev(sample.merged_points(), bev_range, gt_boxes=sample.boxes, size=640, point_size=2),
        f"{sample.key} BEV: all sweeps, ground truth",
    )
    if corrupted is not None:
        for c in range(sample.num_cameras):
            clean = camera_picture(sample, c, caption=f"{names[c]} clean")
            bad = camera_picture(corrupted, c, caption=f"{names[c]} {corruption_name}")
            out[f"{names[c]}_{corruption_name}"] = np.concatenate([clean, bad], 0)
        out[f"bev_{corruption_name}"] = _caption(
            draw_bev(
                corrupted.merged_points(),
                bev_range,
                gt_boxes=corrupted.boxes,
                size=640,
                point_size=2,
            ),
            f"{sample.key} BEV: points under {corruption_name}",
        )
    return out


def _is_identity(corruption, sample, corrupted) -> bool:
    flag = getattr(corruption, "is_identity", None)
    if flag is not None:
        return bool(flag)
    return corrupted is sample or (
        np.array_equal(corrupted.lidar2cam, sample.lidar2cam)
        and np.array_equal(corrupted.K, sample.K)
        and len(corrupted.sweeps) == len(sample.sweeps)
        and all(np.array_equal(a.points, b.points) for a, b in zip(corrupted.sweeps, sample.sweeps))
    )


def write_previews(cfg: DictConfig, out_dir: str | Path) -> list[Path]:
    """Write the preview PNGs of ``cfg`` into ``out_dir``; returns their paths."""
    from hydra.utils import instantiate

    from .corrupt import build_corruption
    from .data.cache import SampleCache

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    reader = instantiate(cfg.data.reader)
    keys = split_keys(reader, cfg.data.get("max_samples"), ("val",))["val"]
    preview = cfg.get("preview") or {}
    n = int(preview.get("samples", 3))
    if not keys:
        raise ValueError(
            "preview: the val split is empty (check data.splits.val / data.max_samples.val)"
        )
    cache = SampleCache(reader, Path(str(cfg.paths.cache_dir)) / "data")
    corruption = build_corruption(cfg.corruption).with_frames(cache)
    name = str(cfg.corruption.get("name", "corrupted"))
    paths = []
    for key in keys[:n]:
        sample = cache.get(key)
        corrupted = corruption(sample)
        if _is_identity(corruption, sample, corrupted):
            corrupted = None
        for pic_name, pic in sample_pictures(sample, cfg.data.bev_range, corrupted, name).items():
            path = out_dir / f"{key}_{pic_name}.png"
            Image.fromarray(pic).save(path)
            paths.append(path)
    return paths


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    with refused_in_one_line("fusionlab.preview"):
        require_values(cfg)
        paths = write_previews(cfg, HydraConfig.get().runtime.output_dir)
    for path in paths:
        print(path)


if __name__ == "__main__":
    main()
