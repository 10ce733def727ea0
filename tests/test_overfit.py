"""The detector can learn: two fixed synthetic scenes are fitted to a high training mAP, with
headings and velocities (they once were not learned even there: docs/history.md)."""

from __future__ import annotations

import pytest
import torch

from fusionlab import experiment
from fusionlab.data.batch import collate
from fusionlab.data.transforms import resize_images
from fusionlab.train.builders import new_detector
from fusionlab.train.evaluation import evaluate_boxes, gt_boxes_of, pred_boxes_of


def settle_batch_norm(model: torch.nn.Module, batch, passes: int = 3) -> None:
    """Replace the BN running statistics by the batch's own (a cumulative average over a few
    passes), so evaluation mode sees what training saw: with momentum 0.01 and 300 steps the
    running statistics still lag the weights, and the test is about the head, not BN lag."""
    norms = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None
    model.train()
    with torch.no_grad():
        for _ in range(passes):
            model(batch)
    model.eval()


@pytest.mark.slow
def test_overfit_two_scenes(compose_cfg, tmp_path):
    # tiny channels but the small model's 1 m cells, so cones and pedestrians get their own cells;
    # the first world's 32 m square, where two scenes fit the tiny model in 300 steps
    cfg = compose_cfg("experiment=smoke", "backbone.bev_cell=1.0", "data.max_samples.train=2",
                      "data.bev_range=[-32,-32,32,32]", "data.reader.road_reach=32.0",
                      "data.eval=synthetic")
    ctx = experiment.make_context(cfg, tmp_path)
    torch.manual_seed(0)
    det = new_detector(ctx, "lidar_only")
    samples = [resize_images(ctx.samples.get(k), cfg.backbone.image_size) for k in ctx.train_keys]
    batch = collate(samples)
    opt = torch.optim.AdamW(det.parameters(), lr=5e-3, weight_decay=0.0)
    det.train()
    for step in range(300):
        if step == 200:
            for group in opt.param_groups:
                group["lr"] *= 0.1
        loss = det(batch)["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    settle_batch_norm(det, batch)
    with torch.no_grad():
        preds = det.predict(batch)
    gt = {s.key: gt_boxes_of(s, ctx.classes) for s in samples}
    pred = {s.key: pred_boxes_of(p, ctx.classes) for s, p in zip(samples, preds)}
    metrics = evaluate_boxes(gt, pred, "synthetic")
    assert metrics["mAP"] >= 0.5, metrics["per_class"]
    assert metrics["mAOE"] < 0.3, metrics["per_class"]
    assert metrics["mAVE"] < 0.5, metrics["per_class"]
