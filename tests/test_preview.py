"""Drawing helpers (pure arrays) and the ``python -m fusionlab.preview`` pictures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from fusionlab.viz import draw_bev, draw_camera, project_points

K = np.array([[100.0, 0, 63.5], [0, 100.0, 31.5], [0, 0, 1]])


def front_camera() -> np.ndarray:
    """lidar2img of a camera at the LiDAR origin looking along +x (z forward, x right, y down)."""
    l2c = np.eye(4)
    l2c[:3, :3] = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], float)
    pad = np.eye(4)
    pad[:3, :3] = K
    return pad @ l2c


def test_project_points_pixels_depth_and_mask():
    pts = np.array([[10.0, 0, 0], [10.0, 1.0, 0.5], [-5.0, 0, 0], [10.0, 20.0, 0]])
    uv, depth, mask = project_points(pts, front_camera(), (64, 128))
    assert np.allclose(uv[0], [63.5, 31.5]) and depth[0] == 10
    assert np.allclose(uv[1], [63.5 - 10, 31.5 - 5])  # left of centre (y left), above (z up)
    assert mask.tolist() == [True, True, False, False]
    assert np.isnan(uv[2]).all()  # behind the camera
    with pytest.raises(ValueError, match="4x4"):
        project_points(pts, np.eye(3), (64, 128))


def test_draw_camera_colours_points_by_depth_without_touching_the_input():
    img = np.zeros((64, 128, 3), np.uint8)
    near, far = [5.0, 0.5, 0.0], [40.0, -8.0, 0.0]
    out = draw_camera(img, np.array([near, far]), front_camera(), radius=1)
    assert img.max() == 0 and out.shape == img.shape and out.dtype == np.uint8
    (u0, v0), (u1, v1) = np.rint(
        project_points(np.array([near, far]), front_camera(), (64, 128))[0]
    ).astype(int)
    assert out[v0, u0].any() and out[v1, u1].any() and not np.array_equal(out[v0, u0], out[v1, u1])
    assert out[v0 - 1, u0].any() and not out[v0 - 3, u0].any()  # radius 1
    # The nearer of two points on the same pixel wins.
    both = draw_camera(img, np.array([[10.0, 0, 0], [30.0, 0, 0]]), front_camera(), radius=0)
    alone = draw_camera(img, np.array([[10.0, 0, 0]]), front_camera(), radius=0)
    assert np.array_equal(both, alone)


def test_draw_bev_puts_x_right_y_up_and_draws_boxes():
    pts = np.array([[20.0, 0.0, 0.0], [0.0, 20.0, 0.0]])
    img = draw_bev(pts, (-32, -32, 32, 32), size=64)  # 1 m per pixel
    assert img.shape == (64, 64, 3)
    assert img[32, 52].sum() > img[10, 10].sum()  # x = +20 -> column 52, row 32
    assert img[12, 32].sum() > img[10, 10].sum()  # y = +20 -> row 12 (up)
    box = np.array([[10.0, -10.0, 0.0, 8.0, 4.0, 2.0, 0.0]])
    gt = draw_bev(np.zeros((0, 3)), (-32, -32, 32, 32), gt_boxes=box, size=64)
    pred = draw_bev(np.zeros((0, 3)), (-32, -32, 32, 32), pred_boxes=box, size=64)
    # Outline around (x 6..14, y -12..-8): rows 40..44, columns 38..46.
    assert gt[40, 42, 1] > 200 and pred[40, 42, 0] > 200 and gt[41, 40, 1] < 100
    assert gt[42, 45, 1] > 200 and gt[42, 39, 1] < 100  # heading line towards +x only
    with pytest.raises(ValueError, match="range"):
        draw_bev(pts, (1, 2, 0, 3))


def pngs(folder: Path) -> dict[str, np.ndarray]:
    return {p.name: np.asarray(Image.open(p)) for p in sorted(folder.glob("*.png"))}


def test_preview_cli_writes_pictures(tmp_path):
    from conftest import run_cli

    proc = run_cli(["experiment=smoke", "+preview.samples=2"], tmp_path, module="fusionlab.preview")
    printed = [Path(line) for line in proc.stdout.split() if line.endswith(".png")]
    assert len(printed) == 2 * 8 and all(p.is_file() for p in printed)  # 6 cameras, mosaic, BEV
    folder = printed[0].parent
    pics = pngs(folder)
    cam = pics["synthetic-val-000000_cam0.png"]
    assert cam.shape == (96 * 3, 256 * 3, 3)
    assert pics["synthetic-val-000000_cameras.png"].shape == (3 * 96 * 3, 2 * 256 * 3, 3)
    assert pics["synthetic-val-000001_bev.png"].shape == (640, 640, 3)
    assert not any("rot3" in name for name in pics)


def test_preview_shows_the_corrupted_calibration_next_to_the_clean_one(compose_cfg, tmp_path):
    from fusionlab.preview import write_previews

    cfg = compose_cfg("experiment=smoke", "corruption=rot3", "+preview.samples=1")
    paths = write_previews(cfg, tmp_path)
    names = {p.name for p in paths}
    assert (
        "synthetic-val-000000_cam0_rot3.png" in names
        and "synthetic-val-000000_bev_rot3.png" in names
    )
    pair = np.asarray(Image.open(tmp_path / "synthetic-val-000000_cam0_rot3.png"))
    top, bottom = pair[: 96 * 3, :, :], pair[96 * 3 :, :, :]
    assert top.shape == bottom.shape
    assert np.abs(top[20:].astype(int) - bottom[20:].astype(int)).sum() > 1000  # the points moved
    # A LiDAR corruption keeps fewer points in the BEV picture.
    cfg = compose_cfg("experiment=smoke", "corruption=layers1", "+preview.samples=1")
    out = tmp_path / "layers"
    write_previews(cfg, out)
    clean = np.asarray(Image.open(out / "synthetic-val-000000_bev.png"))
    kept = np.asarray(Image.open(out / "synthetic-val-000000_bev_layers1.png"))
    assert (kept.max(-1) > 100).sum() < (clean.max(-1) > 100).sum()
