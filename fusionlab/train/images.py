"""TensorBoard pictures of an evaluation: BEV with points/GT/predictions, cameras, BEV features."""

from __future__ import annotations

import numpy as np
import torch

from ..data.batch import collate
from ..data.transforms import resize_images
from ..grid import BEVGrid


def _feature_image(feat: torch.Tensor) -> np.ndarray:
    """(C, H, W) -> (H, W, 3) uint8: channel-mean magnitude, min-max scaled, y up."""
    m = feat.float().abs().mean(0)
    m = (m - m.min()) / (m.max() - m.min() + 1e-9)
    img = (m.flip(0).numpy() * 255).astype(np.uint8)
    return np.repeat(img[..., None], 3, axis=2)


@torch.no_grad()
def log_eval_images(writer, detector, datamodule, grid: BEVGrid, index: int = 0, step: int = 0) -> None:
    """Write one val sample's pictures to a SummaryWriter (tags bev/, camera/, features/).

    Cameras show the LiDAR points projected through the calibration the model was given (the
    corrupted one under misalignment) next to the clean projection.
    """
    from .. import viz

    val = datamodule.val_set
    clean = val.cache.get(val.keys[index])
    sample = val[index]  # corrupted (if any) and resized, exactly as the model saw it
    batch = collate([sample])
    was_training = detector.training
    detector.eval()
    pred = detector.predict(batch)[0]
    feats = detector.bev_features(batch)
    detector.train(was_training)
    pts = sample.merged_points()
    pred_boxes = np.hstack([pred["center"], pred["size"], np.asarray(pred["yaw"])[:, None]])
    bev = viz.draw_bev(pts, grid, gt_boxes=sample.boxes, pred_boxes=pred_boxes)
    writer.add_image("bev/points_gt_pred", bev, step, dataformats="HWC")
    if detector.camera is not None:
        clean_small = resize_images(clean, val.image_size)
        for c in range(sample.num_cameras):
            seen = viz.draw_camera(sample.images[c], pts[:, :3], sample.lidar2img[c])
            truth = viz.draw_camera(clean_small.images[c], pts[:, :3], clean_small.lidar2img[c])
            writer.add_image(f"camera/{c}_given_vs_clean", np.concatenate([seen, truth], axis=1), step,
                             dataformats="HWC")
    for name in ("camera", "lidar", "fused"):
        if feats.get(name) is not None:
            writer.add_image(f"features/{name}_bev", _feature_image(feats[name][0]), step, dataformats="HWC")
