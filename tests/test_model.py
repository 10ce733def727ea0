"""The detector at the tiny size: every fusion step trains and predicts, freezing, misalignment
reaching the camera stream only, the head's encode/decode round trip, streams and checkpoints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F  # noqa: N812
import yaml

from fusionlab.data.batch import collate
from fusionlab.data.sample import Boxes, Sample, Sweep
from fusionlab.grid import BEVGrid
from fusionlab.model import FUSION_STEPS, build_detector
from fusionlab.model.head import ATTRIBUTES, MOVING_CHANNEL, MOVING_SPEED
from fusionlab.model.lidar import PillarFeatureNet

ROOT = Path(__file__).resolve().parents[1]
CLASSES = ["car", "pedestrian", "traffic_cone"]
GRID = BEVGrid(-32, -32, 32, 32, -3, 5, 4.0)  # 16 x 16 cells, as backbone=tiny
HW = (32, 88)


def tiny_cfg(**over) -> dict:
    cfg = yaml.safe_load((ROOT / "conf" / "backbone" / "tiny.yaml").read_text())
    cfg.update(over)
    return cfg


def cameras(n: int, hw=HW, fov_deg: float = 100.0):
    """n pinhole cameras 1.5 m up on the LiDAR, looking outwards at yaw 2 pi i / n."""
    h, w = hw
    f = (w / 2) / np.tan(np.radians(fov_deg) / 2)
    k = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    l2c = []
    for i in range(n):
        a = 2 * np.pi * i / n
        fwd, right, down = [np.cos(a), np.sin(a), 0], [np.sin(a), -np.cos(a), 0], [0, 0, -1]
        r = np.array([right, down, fwd], float)  # rows: camera axes in the LiDAR frame
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = r, -r @ np.array([0, 0, 1.5])
        l2c.append(m)
    return np.tile(k, (n, 1, 1)), np.stack(l2c)


def make_sample(key: str, seed: int, ncam: int = 2, nbox: int = 3, npts: int = 1500) -> Sample:
    rng = np.random.default_rng(seed)
    k, l2c = cameras(ncam)
    centre = np.c_[rng.uniform(-24, 24, (nbox, 2)), rng.uniform(-1, 0.5, nbox)]
    size = np.c_[rng.uniform(3, 5, nbox), rng.uniform(1.5, 2.2, nbox), rng.uniform(1.4, 2, nbox)]
    boxes = Boxes(
        centre,
        size,
        rng.uniform(-np.pi, np.pi, nbox),
        rng.normal(0, 2, (nbox, 2)),
        rng.integers(0, len(CLASSES), nbox),
        np.array([""] * nbox),
        np.full(nbox, 10),
    )
    pts = np.c_[
        rng.uniform(-34, 34, (npts, 2)),
        rng.uniform(-3.5, 5.5, npts),
        rng.uniform(0, 1, npts),
        np.zeros(npts),
    ].astype(np.float32)
    sensor2key = np.eye(4)
    sensor2key[:3, 3] = [0.3, 0.0, 0.0]
    sweeps = (Sweep(pts, np.eye(4), 0.0), Sweep(pts[: npts // 2], sensor2key, 0.05))
    images = rng.integers(0, 256, (ncam, *HW, 3), dtype=np.uint8)
    return Sample(key, sweeps, images, k, l2c, boxes)


@pytest.fixture(scope="module")
def batch():
    return collate([make_sample("a", 0), make_sample("b", 1)])


def build(name: str, **over):
    torch.manual_seed(0)
    return build_detector(tiny_cfg(**over), name, GRID, CLASSES)


@pytest.mark.parametrize("name", sorted(FUSION_STEPS))
def test_every_fusion_step_trains_and_predicts(name, batch):
    det = build(name)
    det.train()
    losses = det(batch)
    assert set(losses) == {"heatmap", "offset", "z", "size", "yaw", "velocity", "total"}
    assert all(torch.isfinite(v) for v in losses.values())
    assert torch.allclose(losses["total"], sum(v for k, v in losses.items() if k != "total"))
    losses["total"].backward()
    for part in ("lidar", "camera", "fusion", "head"):
        mod = getattr(det, part)
        if mod is None:
            continue
        grads = [p.grad for p in mod.parameters()]
        if not grads:  # concat, lidar_only, camera_only have no parameters
            continue
        assert any(g is not None and g.abs().sum() > 0 for g in grads), (
            f"{name}: {part} got no gradient"
        )
    assert (det.lidar is None) == (name == "camera_only")
    assert (det.camera is None) == (name == "lidar_only")

    det.eval()
    preds = det.predict(batch, score_threshold=0.0)
    assert len(preds) == batch.size
    for p in preds:
        k = len(p["score"])
        assert k == det.head.max_detections
        shapes = {
            "center": (k, 3),
            "size": (k, 3),
            "yaw": (k,),
            "velocity": (k, 2),
            "label": (k,),
            "score": (k,),
            "attribute": (k,),
        }
        assert {key: v.shape for key, v in p.items()} == shapes
        assert all(isinstance(v, np.ndarray) for v in p.values())
        assert p["attribute"].dtype.kind == "U"
        assert np.all(np.diff(p["score"]) <= 0)

    feats = det.bev_features(batch)
    assert tuple(feats["fused"].shape) == (2, det.fusion.out_channels, GRID.H, GRID.W)
    for part, width in (("lidar", 24), ("camera", 16)):
        if part in feats:
            assert tuple(feats[part].shape) == (2, width, GRID.H, GRID.W)


def test_a_few_steps_reduce_the_loss(batch):
    det = build("conv_se").train()
    opt = torch.optim.Adam(det.parameters(), lr=3e-3)
    first = None
    for _ in range(8):
        loss = det(batch)["total"]
        first = float(loss.detach()) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        assert float(det(batch)["total"]) < 0.8 * first


def test_frozen_camera_gets_no_gradient_and_keeps_bn_statistics(batch):
    det = build("conv_se")
    det.freeze_camera()
    det.train()
    assert not det.camera.training and det.lidar.training and det.fusion.training
    bn_before = {k: v.clone() for k, v in det.camera.state_dict().items()}
    lidar_before = {k: v.clone() for k, v in det.lidar.state_dict().items() if "running_mean" in k}
    opt = torch.optim.AdamW([p for p in det.parameters() if p.requires_grad], lr=1e-2)
    loss = det(batch)["total"]
    opt.zero_grad()
    loss.backward()
    opt.step()
    assert all(p.grad is None and not p.requires_grad for p in det.camera.parameters())
    after = det.camera.state_dict()
    assert all(torch.equal(bn_before[k], after[k]) for k in bn_before)
    # ... while the trained LiDAR stream's statistics do move.
    assert any(not torch.equal(v, det.lidar.state_dict()[k]) for k, v in lidar_before.items())
    det.train(False)
    det.train(True)
    assert not det.camera.training
    with pytest.raises(ValueError, match="no camera stream"):
        build("lidar_only").freeze_camera()


def rotate_lidar2img(l2i: torch.Tensor, deg: float) -> torch.Tensor:
    """Right-multiply the rotation block by Rz(deg), as the paper's misalignment does."""
    a = np.radians(deg)
    rz = torch.tensor(
        [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]], dtype=l2i.dtype
    )
    out = l2i.clone()
    out[..., :3, :3] = out[..., :3, :3] @ rz
    return out


def test_misalignment_moves_camera_bev_only(batch):
    det = build("conv_se").eval()
    moved = collate(batch.samples)
    moved.lidar2img = rotate_lidar2img(batch.lidar2img, 3.0)
    with torch.no_grad():
        a, b = det.bev_features(batch), det.bev_features(moved)
    assert torch.equal(a["lidar"], b["lidar"])
    assert (a["camera"] - b["camera"]).abs().max() > 1e-3
    assert (a["fused"] - b["fused"]).abs().max() > 1e-3


def test_view_transform_lifts_pixels_through_the_reported_calibration(batch):
    """Frustum samples land in the voxel of the 3D point that projects to them (numpy solve)."""
    lss = build("camera_only").camera.lss
    l2i = rotate_lidar2img(batch.lidar2img, 10.0)
    fh, fw = HW[0] // 8, HW[1] // 8
    idx = lss.voxel_index(l2i, HW, (fh, fw))  # (B, C, D * fh * fw)
    frustum = lss.frustum(HW, (fh, fw), "cpu", torch.float32).double().numpy()
    rng = np.random.default_rng(0)
    dump = 2 * GRID.H * GRID.W * lss.z_bins
    checked = 0
    for n in rng.choice(len(frustum), 60, replace=False):
        for b in range(2):
            for c in range(l2i.shape[1]):
                p = np.linalg.solve(l2i[b, c].double().numpy(), frustum[n])[:3]
                ix = int(np.floor((p[0] - GRID.x_min) / GRID.cell))
                iy = int(np.floor((p[1] - GRID.y_min) / GRID.cell))
                iz = int(np.floor((p[2] - GRID.z_min) / ((GRID.z_max - GRID.z_min) / lss.z_bins)))
                inside = 0 <= ix < GRID.W and 0 <= iy < GRID.H and 0 <= iz < lss.z_bins
                want = ((b * GRID.H + iy) * GRID.W + ix) * lss.z_bins + iz if inside else dump
                assert int(idx[b, c, n]) == want
                checked += inside
    assert checked > 20


def naive_pillars(pfn: PillarFeatureNet, points: torch.Tensor, batch_size: int) -> torch.Tensor:
    """Loop reference of the pillar feature net (eval mode): one pillar at a time."""
    g = pfn.grid
    hp, wp = pfn.canvas_hw
    out = torch.zeros(batch_size, pfn.out_channels, hp, wp)
    groups: dict[tuple, list] = {}
    for p in points.tolist():
        b, x, y, z = int(p[0]), p[1], p[2], p[3]
        if not (g.x_min <= x < g.x_max and g.y_min <= y < g.y_max and g.z_min <= z < g.z_max):
            continue
        key = (b, int((y - g.y_min) // g.pillar), int((x - g.x_min) // g.pillar))
        if pfn.max_points is None or len(groups.get(key, [])) < pfn.max_points:
            groups.setdefault(key, []).append(p)
    for (b, py, px), pts in groups.items():
        t = torch.tensor(pts)
        xyz = t[:, 1:4]
        centre = torch.tensor(
            [
                (px + 0.5) * g.pillar + g.x_min,
                (py + 0.5) * g.pillar + g.y_min,
                (g.z_min + g.z_max) / 2,
            ]
        )
        own = [xyz, t[:, 4:5], t[:, 5:6]] if pfn.use_intensity else [xyz, t[:, 5:6]]
        f = torch.cat([*own, xyz - xyz.mean(0), xyz - centre], 1)
        # every feature on a scale of 1: half the grid's extent, seconds / dt_scale, pillars
        half = [(g.x_max - g.x_min) / 2, (g.y_max - g.y_min) / 2, (g.z_max - g.z_min) / 2]
        scale = [*half, 1.0, pfn.dt_scale] if pfn.use_intensity else [*half, pfn.dt_scale]
        f = f / torch.tensor(scale + [g.pillar] * 6)
        h = torch.relu(pfn.norm(pfn.linear(f)))
        # time bins: one max per equal bin of [0, dt_scale), stacked along the channels
        tbin = (t[:, 5] / pfn.dt_scale * pfn.time_bins).floor().clamp(0, pfn.time_bins - 1)
        c = h.shape[1]
        for k in range(pfn.time_bins):
            if (tbin == k).any():
                out[b, k * c:(k + 1) * c, py, px] = h[tbin == k].max(0).values
    return out


@pytest.mark.parametrize(
    "cap, intensity, bins", [(None, False, 1), (2, False, 1), (None, True, 1), (None, False, 3)]
)
def test_vectorised_pillars_match_a_loop(cap, intensity, bins):
    torch.manual_seed(0)
    grid = BEVGrid(-4, -4, 4, 4, -2, 2, 2.0)  # 8 x 8 pillars of 1 m
    pfn = PillarFeatureNet(
        grid, 5, use_intensity=intensity, max_points_per_pillar=cap, time_bins=bins
    ).eval()
    pfn.norm.running_mean.uniform_(-0.5, 0.5)
    pfn.norm.running_var.uniform_(0.5, 2)
    n = 1000  # ~4 points per pillar, so a cap of 2 drops points
    pts = torch.cat(
        [
            torch.randint(0, 2, (n, 1)).float(),
            torch.rand(n, 3) * 10 - 5,
            torch.rand(n, 1),
            torch.rand(n, 1) * 0.6,  # dt up to past dt_scale (0.5 s): the last bin takes it
        ],
        1,
    )
    with torch.no_grad():
        got = pfn(pts, 2)
    assert got.shape[1] == 5 * bins
    assert torch.allclose(got, naive_pillars(pfn, pts, 2), atol=1e-5)


def test_motion_cue_measures_a_moving_cluster_and_ignores_the_ground():
    """backbone.lidar.motion_cells: the cue of a 2 m cell is the velocity of the points above its
    ground (exact for a rigid cluster seen the same in every sweep), 0 for a static one, and
    invalid where the points come from one sweep or are all ground."""
    from fusionlab.model.lidar import MOTION_SCALE

    grid = BEVGrid(-8, -8, 8, 8, -3, 3, 1.0)  # 0.5 m pillars: a 2 m cell is 4 x 4 of them
    pfn = PillarFeatureNet(grid, 4, motion_cells=[2.0]).eval()
    rng = np.random.default_rng(0)
    shape = rng.uniform(-0.25, 0.25, (15, 3))
    v = np.array([1.2, -0.6, 0.0])
    rows = []

    def add(b, centre, velocity, dts, z=-1.0):
        flat = shape * [1, 1, z > -1.5]  # the ground is flat, a cluster 0.5 m tall
        for dt in dts:
            xyz = flat + np.array([*centre, z]) - velocity * dt
            rows.append(np.c_[np.full(15, b), xyz, np.zeros(15), np.full(15, dt)])

    sweeps = (0.0, 0.225, 0.45)
    add(0, (1.0, 3.0), v, sweeps)  # moving, in the cell x [0, 2), y [2, 4)
    add(0, (1.0, 3.0), 0 * v, sweeps, z=-1.8)  # its ground: ignored, or it would dilute v
    add(0, (-5.0, -5.0), 0 * v, sweeps)  # static
    add(1, (1.0, 3.0), v, (0.225,))  # one sweep only: no slope
    add(1, (5.0, 5.0), 0 * v, sweeps, z=-1.8)  # ground only: nothing counts
    with torch.no_grad():
        cue = pfn(torch.tensor(np.concatenate(rows), dtype=torch.float32), 2)[:, -3:]

    def at(b, x, y):  # the cue at the pillar holding (x, y)
        return cue[b, :, int((y + 8) / 0.5), int((x + 8) / 0.5)]

    expected = torch.tensor([1.2 / MOTION_SCALE, -0.6 / MOTION_SCALE, 1.0])
    assert torch.allclose(at(0, 1.0, 3.0), expected, atol=1e-4)
    assert torch.allclose(at(0, 0.1, 2.1), expected, atol=1e-4)  # every pillar of the cell
    assert torch.allclose(at(0, -5.0, -5.0), torch.tensor([0.0, 0.0, 1.0]), atol=1e-4)
    assert torch.equal(at(1, 1.0, 3.0), torch.zeros(3))
    assert torch.equal(at(1, 5.0, 5.0), torch.zeros(3))
    assert torch.equal(at(0, 5.0, -5.0), torch.zeros(3))  # empty
    # a cap on the points per pillar (backbone=tiny): the cue reads the points kept, the same
    # cue where the cap drops nothing
    for cap in (64, 4):
        capped = PillarFeatureNet(grid, 4, max_points_per_pillar=cap, motion_cells=[2.0]).eval()
        with torch.no_grad():
            got = capped(torch.tensor(np.concatenate(rows), dtype=torch.float32), 2)[:, -3:]
        assert got.shape == cue.shape and torch.isfinite(got).all()
        assert cap != 64 or torch.equal(got, cue)
    with pytest.raises(ValueError, match="backbone.lidar.motion_cells"):
        PillarFeatureNet(grid, 4, motion_cells=[0.7])



def moving_cluster_points(v: np.ndarray) -> np.ndarray:
    """Batch.points of two samples: in sample 0 an L of points 0.8 m above its static ground,
    corner at (1, 1) in the newest of three sweeps 0.225 s apart and moving at ``v``, and a
    static copy at (-6, -6); in sample 1 the moving one in one sweep only."""
    shape = np.array([[0, 0], [0.5, 0], [1.0, 0], [1.5, 0], [0, 0.5], [0, 1.0]]) + 0.25
    steps = np.arange(-1.5, 3, 0.5)
    ground = np.stack(np.meshgrid(steps, steps), -1).reshape(-1, 2)
    rows = []

    def add(b, corner, velocity, dts):
        for dt in dts:
            for z, xy in ((-1.0, shape + corner - velocity * dt), (-1.8, ground + corner + 0.25)):
                rows.append(np.c_[np.full(len(xy), b), xy, np.full(len(xy), z),
                                  np.zeros(len(xy)), np.full(len(xy), dt)])

    add(0, (1.0, 1.0), v, (0.0, 0.225, 0.45))
    add(0, (-6.0, -6.0), 0 * v, (0.0, 0.225, 0.45))
    add(1, (1.0, 1.0), v, (0.225,))
    return np.concatenate(rows)


def test_shift_window_reads_a_moving_cluster_and_ignores_the_ground():
    """backbone.lidar.shift_windows: in a window holding all of a rigid cluster's points in the
    newest and the oldest sweep, the shift of their mean over the 0.45 s is its velocity (the
    static ground left out); 0 and valid for a static one; nothing where one sweep or none."""
    from fusionlab.model.lidar import MOTION_SCALE

    grid = BEVGrid(-8, -8, 8, 8, -3, 3, 1.0)  # 0.5 m pillars: a 3.5 m window is 7 of them
    pfn = PillarFeatureNet(grid, 4, shift_windows=[3.5]).eval()
    v = np.array([1.0 / 0.45, -0.5 / 0.45])
    with torch.no_grad():
        cue = pfn(torch.tensor(moving_cluster_points(v), dtype=torch.float32), 2)[:, -3:]

    def at(b, x, y):
        return cue[b, :, int((y + 8) / 0.5), int((x + 8) / 0.5)]

    expected = torch.tensor([*(v / MOTION_SCALE), 1.0], dtype=torch.float32)
    assert torch.allclose(at(0, 1.7, 1.7), expected, atol=1e-5)
    assert torch.allclose(at(0, -5.0, -5.0), torch.tensor([0.0, 0.0, 1.0]), atol=1e-5)
    assert torch.equal(at(1, 1.7, 1.7), torch.zeros(3))
    assert torch.equal(at(0, 6.0, -6.0), torch.zeros(3))
    with pytest.raises(ValueError, match="odd number"):
        PillarFeatureNet(grid, 4, shift_windows=[1.0])


def test_sweep_correlation_peaks_at_the_displacement():
    """A shape seen at x in the oldest sweep and at x + (dy, dx) in the newest: at every cell of
    the newest shape the whole window is explained by channel (dy + r, dx + r) and by no other."""
    from fusionlab.model.lidar import sweep_correlation

    old = torch.zeros(1, 1, 24, 24)
    old[0, 0, 8, 6:10] = 1  # an L: its ends make the match unique
    old[0, 0, 9:11, 6] = 1
    new = torch.roll(old, shifts=(2, -3), dims=(2, 3))
    r = 4
    matches = sweep_correlation(new, old, r)
    assert matches.shape == (1, (2 * r + 1) ** 2, 24, 24)
    best = (2 + r) * (2 * r + 1) + (-3 + r)
    for y, x in new[0, 0].nonzero().tolist():
        assert matches[0, :, y, x].argmax() == best
        assert matches[0, best, y, x] == pytest.approx(1.0)
    assert torch.equal(matches[0, :, 0, 20], torch.zeros((2 * r + 1) ** 2))  # nothing new there


@pytest.mark.parametrize("stride, radius", [(2, 7), (1, 2)])
def test_sweep_correlation_is_the_pooled_formula_bit_for_bit(stride, radius):
    """The window means come from a depthwise conv, not avg_pool2d: on occupancies as the PFN
    makes them (0/1 per pillar, averaged over stride x stride cells) the two agree exactly, so
    the trained models' features did not change."""
    import torch.nn.functional as F

    from fusionlab.model.lidar import sweep_correlation

    g = torch.Generator().manual_seed(stride)
    new, old = (F.avg_pool2d((torch.rand(2, 1, 64, 64, generator=g) < 0.2).float(), stride, ceil_mode=True)
                for _ in range(2))
    k = 2 * radius + 1
    shifted = F.unfold(F.pad(old, (radius,) * 4), k).view(2, k * k, *new.shape[2:]).flip(1)
    matched = F.avg_pool2d(new * shifted, 3, 1, 1, count_include_pad=True)
    present = F.avg_pool2d(new, 3, 1, 1, count_include_pad=True)
    expected = matched / present.clamp_min(1e-6) * (present > 0)
    assert torch.equal(sweep_correlation(new, old, radius), expected)
    with torch.autocast("cpu", dtype=torch.bfloat16):  # trainer.precision=bf16-mixed
        assert torch.equal(sweep_correlation(new, old, radius), expected)


def test_correlation_reads_a_moving_cluster_and_ignores_the_ground():
    """backbone.lidar.correlation: with the 1x1 conv the identity, the PFN's correlation channels
    are the matches themselves, in the canvas's channels-last layout; a cluster moving 2 pillars in +x and 1 in -y over the sweeps'
    0.45 s peaks at that displacement (its static ground, which would peak at 0, is left out), a
    static one at 0, and a sample with one sweep has none."""
    grid = BEVGrid(-8, -8, 8, 8, -3, 3, 1.0)  # 0.5 m pillars
    r = 3
    pfn = PillarFeatureNet(
        grid, 4, correlation=[{"cell": 0.5, "radius": r}], correlation_channels=(2 * r + 1) ** 2
    ).eval()
    with torch.no_grad():
        pfn.correlation_convs[0].weight.copy_(torch.eye((2 * r + 1) ** 2)[:, :, None, None])
    v = np.array([1.0 / 0.45, -0.5 / 0.45])  # (+1 m, -0.5 m) in 0.45 s: 2 pillars, -1 pillar
    with torch.no_grad():
        out = pfn(torch.tensor(moving_cluster_points(v), dtype=torch.float32), 2)
    # the cues join the canvas in its channels-last layout: no conversion before SECOND
    assert out.is_contiguous(memory_format=torch.channels_last)
    out = out[:, -(2 * r + 1) ** 2:]

    def best(b, x, y):  # (dy, dx) in pillars of the strongest match at the pillar of (x, y)
        i = int(out[b, :, int((y + 8) / 0.5), int((x + 8) / 0.5)].argmax())
        return i // (2 * r + 1) - r, i % (2 * r + 1) - r

    assert best(0, 1.3, 1.3) == (-1, 2)
    assert best(0, -5.7, -5.7) == (0, 0)
    assert torch.equal(out[1], torch.zeros_like(out[1]))
    for bad, match in (
        ([{"cell": 0.7, "radius": 2}], r"correlation\[0\].cell"),
        ([{"cell": 0.5, "radius": 0}], r"correlation\[0\].radius"),
        ([{"cell": 0.5}], r"correlation\[0\] must have"),
    ):
        with pytest.raises(ValueError, match=match):
            PillarFeatureNet(grid, 4, correlation=bad)

def test_pillar_gradient_reaches_the_points():
    grid = BEVGrid(-4, -4, 4, 4, -2, 2, 2.0)
    pfn = PillarFeatureNet(grid, 4).train()
    pts = torch.cat([torch.zeros(50, 1), torch.rand(50, 3) * 6 - 3, torch.rand(50, 2)], 1)
    pfn(pts, 1).sum().backward()
    assert pfn.linear.weight.grad.abs().sum() > 0


def separated_boxes() -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    # [x, y, z, l, w, h, yaw, vx, vy]
    b0 = torch.tensor(
        [
            [-20.3, 10.7, -0.4, 4.2, 1.8, 1.6, 0.3, 5.0, -1.0],
            [6.1, -13.9, 0.2, 0.6, 0.7, 1.8, -2.5, 0.05, 0.0],
            [21.0, 21.9, -1.0, 0.4, 0.4, 0.9, 1.2, 0.0, 0.0],
        ]
    )
    b1 = torch.tensor(
        [
            [1.5, 2.5, -0.5, 4.6, 2.0, 1.7, -1.4, 0.1, 0.1],
            [40.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0, 0.0, 0.0],
        ]
    )  # outside the grid
    return [b0, b1], [torch.tensor([0, 1, 2]), torch.tensor([0, 0])]


def test_head_targets_decode_round_trip():
    """Encode ground truth as perfect head outputs, decode them, get the ground truth back."""
    head = build("conv_se").head
    boxes, labels = separated_boxes()
    t = head.targets(boxes, labels)
    assert len(t["batch"]) == 4  # the box outside the grid is dropped
    heat = t["heatmap"]
    assert heat.shape == (2, len(CLASSES), GRID.H, GRID.W)
    assert int((heat == 1).sum()) == 4 and float(heat.max()) == 1.0
    logits = torch.logit(heat.clamp(1e-6, 1 - 1e-6))
    reg = torch.zeros(2, 10, GRID.H * GRID.W)
    reg[t["batch"], :, t["cell"]] = t["reg"]
    preds = head.decode_maps(logits, reg.view(2, 10, GRID.H, GRID.W), score_threshold=0.5)
    for p, b, lab in zip(preds, boxes, labels):
        inside = (b[:, 0].abs() < 32) & (b[:, 1].abs() < 32)
        b, lab = b[inside].numpy(), lab[inside].numpy()
        assert len(p["score"]) == len(b)
        order = np.argsort(p["center"][:, 0])
        ref = np.argsort(b[:, 0])
        np.testing.assert_allclose(p["center"][order], b[ref, :3], atol=1e-4)
        np.testing.assert_allclose(p["size"][order], b[ref, 3:6], rtol=1e-5)
        np.testing.assert_allclose(np.cos(p["yaw"][order] - b[ref, 6]), 1.0, atol=1e-6)
        np.testing.assert_allclose(p["velocity"][order], b[ref, 7:9], atol=1e-5)
        np.testing.assert_array_equal(p["label"][order], lab[ref])
        assert np.all(p["score"] > 0.99)
    assert list(preds[0]["attribute"][np.argsort(preds[0]["center"][:, 0])]) == [
        "vehicle.moving",
        "pedestrian.standing",
        "",
    ]
    # Perfect maps score far lower than the initial head's on the same targets.
    perfect = head.loss_maps(logits, reg.view(2, 10, GRID.H, GRID.W), t)
    with torch.no_grad():
        initial = head.loss_maps(*head(torch.randn(2, head.in_channels, GRID.H, GRID.W)), t)
    for term in ("heatmap", "offset", "size", "yaw", "velocity"):
        assert float(perfect[term].detach()) < 0.2 * float(initial[term]), term


def test_velocity_unit_scales_only_the_velocity_output_and_round_trips():
    """``velocity_unit`` u multiplies the velocity channels by u (so they learn in u m/s) and
    nothing else; targets, loss and decoding stay in m/s."""
    head_cfg = tiny_cfg()["head"]
    plain = build("lidar_only").head
    scaled = build("lidar_only", head={**head_cfg, "velocity_unit": 4.0}).head
    x = torch.randn(2, plain.in_channels, GRID.H, GRID.W)
    plain.eval(), scaled.eval()
    (h1, r1), (h2, r2) = plain(x), scaled(x)
    torch.testing.assert_close(h1, h2)
    torch.testing.assert_close(r1[:, :8], r2[:, :8])
    torch.testing.assert_close(r2[:, 8:10], 4.0 * r1[:, 8:10])
    with pytest.raises(ValueError, match="backbone.head.velocity_unit"):
        build("lidar_only", head={**head_cfg, "velocity_unit": 0.0})


@pytest.mark.parametrize("separate", [False, True])
def test_moving_gate_decodes_still_objects_at_zero_and_trains_velocity_on_movers_only(separate):
    """With ``moving_gate`` the head has an 11th channel, the moving logit: its target is speed >
    MOVING_SPEED, decoding zeroes the velocity where the logit is not above 0, and the velocity
    loss ignores still objects (the gate's cross-entropy is theirs)."""
    head_cfg = {**tiny_cfg()["head"], "moving_gate": True, "separate_regression": separate}
    head = build("conv_se", head=head_cfg).head
    boxes, labels = separated_boxes()
    t = head.targets(boxes, labels)
    speed = torch.hypot(t["reg"][:, 8], t["reg"][:, 9])
    torch.testing.assert_close(t["moving"], speed > MOVING_SPEED)
    assert t["moving"].any() and not t["moving"].all()
    logits = torch.logit(t["heatmap"].clamp(1e-6, 1 - 1e-6))
    reg = torch.zeros(2, 11, GRID.H * GRID.W)
    reg[t["batch"], :10, t["cell"]] = t["reg"]
    # the still objects' velocity channels hold a wrong speed the gate must hide
    reg[t["batch"], 8, t["cell"]] = torch.where(t["moving"], t["reg"][:, 8], 3.0)
    reg[t["batch"], MOVING_CHANNEL, t["cell"]] = torch.where(t["moving"], 5.0, -5.0)
    reg = reg.view(2, 11, GRID.H, GRID.W)
    for p, b in zip(head.decode_maps(logits, reg, score_threshold=0.5), boxes):
        b = b[(b[:, 0].abs() < 32) & (b[:, 1].abs() < 32)].numpy()
        still = np.hypot(b[:, 7], b[:, 8]) <= MOVING_SPEED
        want = np.where(still[:, None], 0.0, b[:, 7:9])
        np.testing.assert_allclose(p["velocity"][np.argsort(p["center"][:, 0])],
                                   want[np.argsort(b[:, 0])], atol=1e-5)
    perfect = head.loss_maps(logits, reg, t)
    assert float(perfect["velocity"]) < 1e-6  # the still objects' wrong 3 m/s is not a loss
    assert float(perfect["moving"]) < 0.01
    flipped = reg.clone()
    flipped[:, MOVING_CHANNEL] *= -1
    assert float(head.loss_maps(logits, flipped, t)["moving"]) > 1.0
    hm, out = head(torch.randn(2, head.in_channels, GRID.H, GRID.W))
    assert out.shape[1] == 11
    assert set(head.loss_maps(hm, out, t)) == {"heatmap", "offset", "z", "size", "yaw",
                                               "velocity", "moving"}


def test_moving_gate_trains_and_predicts_in_the_detector(batch):
    """The whole detector with the gate: its loss term is in the total and reaches the weights,
    and predictions come out with (B, 2) velocities."""
    det = build("conv_se", head={**tiny_cfg()["head"], "moving_gate": True})
    det.train()
    losses = det(batch)
    assert "moving" in losses and torch.isfinite(losses["moving"])
    torch.testing.assert_close(losses["total"], sum(v for k, v in losses.items() if k != "total"))
    losses["moving"].backward()
    assert float(det.head.regression[-1].weight.grad[MOVING_CHANNEL].abs().sum()) > 0
    preds = det.eval().predict(batch)
    assert len(preds) == batch.size and preds[0]["velocity"].shape[1:] == (2,)


def test_the_detector_reads_velocities_from_the_sweeps_only_with_lidar(batch):
    """``backbone.point_velocity``: predict hands every sample's own points and decoded boxes to
    ``PointVelocity.refine`` and returns what it gives; camera_only gets none."""
    node = {"speeds": {"car": [16.0, 2.5]}, "min_score": 0.0}
    det = build("lidar_only", point_velocity=node).eval()
    plain = build("lidar_only").eval()
    plain.load_state_dict(det.state_dict())
    seen = []

    def refine(points, pred, classes):
        seen.append(points.clone())
        return {**pred, "velocity": np.full_like(pred["velocity"], len(seen))}

    det.point_velocity.refine = refine
    got = det.predict(batch)
    pts = batch.points
    for i, (g, h) in enumerate(zip(got, plain.predict(batch))):
        torch.testing.assert_close(seen[i], pts[pts[:, 0] == i, 1:])
        assert (g["velocity"] == i + 1).all()
        np.testing.assert_array_equal(g["center"], h["center"])
    assert build("camera_only", point_velocity=node).point_velocity is None
    cam = build("camera_only")
    with pytest.raises(ValueError, match="point_velocity"):
        type(det)(None, cam.camera, cam.fusion, cam.head, det.point_velocity)


def test_separate_regression_gives_each_term_its_own_branch(batch):
    """With ``separate_regression`` a term's loss trains its own branch and no other term's."""
    det = build("lidar_only", head={**tiny_cfg()["head"], "separate_regression": True})
    det.train()
    losses = det(batch)
    assert all(torch.isfinite(v) for v in losses.values())
    losses["velocity"].backward()
    branches = det.head.regression
    assert set(branches) == {"offset", "z", "size", "yaw", "velocity"}
    grad = {name: sum(float(p.grad.abs().sum()) if p.grad is not None else 0.0
                      for p in branch.parameters()) for name, branch in branches.items()}
    assert grad["velocity"] > 0
    assert all(g == 0 for name, g in grad.items() if name != "velocity"), grad
    preds = det.eval().predict(batch)
    assert len(preds) == batch.size and preds[0]["velocity"].shape[1:] == (2,)


def test_attributes_follow_speed():
    from fusionlab.model.head import attributes_for

    labels = np.array([0, 0, 1, 2])
    vel = np.array([[MOVING_SPEED * 2, 0], [0, MOVING_SPEED / 2], [0, 1.0], [3.0, 0]])
    assert list(attributes_for(labels, vel, CLASSES)) == [
        ATTRIBUTES["car"][0],
        ATTRIBUTES["car"][1],
        "pedestrian.moving",
        "",
    ]


def test_empty_scene_and_nan_velocity(batch):
    det = build("conv_se").train()
    b = collate(batch.samples)
    b.gt_boxes = [torch.zeros(0, 9), batch.gt_boxes[1].clone()]
    b.gt_labels = [torch.zeros(0, dtype=torch.long), batch.gt_labels[1]]
    b.gt_boxes[1][:, 7:9] = float("nan")
    losses = det(b)
    assert all(torch.isfinite(v) for v in losses.values())
    assert float(losses["velocity"].detach()) == 0.0
    losses["total"].backward()


def test_load_streams_from_single_sensor_detectors(batch):
    lid = build("lidar_only")
    cam = build("camera_only")
    for m in (lid, cam):  # make the pretrained weights distinguishable from a fresh init
        with torch.no_grad():
            for p in m.parameters():
                p.add_(0.5)
    det = build("ours")
    report = det.load_streams(lid.state_dict(), cam.state_dict())
    for k, v in lid.lidar.state_dict().items():
        assert torch.equal(det.lidar.state_dict()[k], v)
    for k, v in cam.camera.state_dict().items():
        assert torch.equal(det.camera.state_dict()[k], v)
    # ours gives 2 Cl channels: the head's first conv does not fit and starts fresh.
    assert "head.shared.0.weight" in "".join(report["skipped"])
    assert "head.heatmap.1.weight" in report["loaded"]
    assert not torch.equal(det.head.shared[0].weight, lid.head.shared[0].weight)
    fits = build("conv_se")
    report = fits.load_streams(lid.state_dict(), None)
    assert not [s for s in report["skipped"] if s.startswith("head.")]
    with pytest.raises(ValueError, match="another backbone size|does not hold"):
        other = build_detector(
            tiny_cfg(lidar={**tiny_cfg()["lidar"], "pfn_channels": 4}), "lidar_only", GRID, CLASSES
        )
        fits.load_streams(other.state_dict(), None)


def test_checkpoint_signature(tmp_path):
    det = build("conv_se")
    path = tmp_path / "ckpt.pt"
    torch.save({"state_dict": det.state_dict(), "signature": det.signature()}, path)
    saved = torch.load(path, weights_only=True)
    fresh = build("conv_se")
    fresh.check_compatible(saved["signature"])
    fresh.load_state_dict(saved["state_dict"])
    with pytest.raises(ValueError, match="fusion: checkpoint 'conv_se' vs model 'ours'"):
        build("ours").check_compatible(saved["signature"])
    bigger = build_detector(
        tiny_cfg(head={**tiny_cfg()["head"], "channels": 16}), "conv_se", GRID, CLASSES
    )
    with pytest.raises(ValueError, match="layout"):
        bigger.check_compatible(saved["signature"])
    with pytest.raises(ValueError, match="classes"):
        build_detector(tiny_cfg(), "conv_se", GRID, ["car"]).check_compatible(saved["signature"])
    with pytest.raises(ValueError, match="no model signature"):
        fresh.check_compatible(None)


def test_channels_last_gives_the_same_model(batch):
    a, b = build("ours"), build("ours", channels_last=True)
    b.load_state_dict(a.state_dict())
    a.eval()
    b.eval()
    with torch.no_grad():
        fa, fb = a.bev_features(batch)["fused"], b.bev_features(batch)["fused"]
    assert fb.is_contiguous(memory_format=torch.channels_last)
    assert torch.allclose(fa, fb, atol=1e-4, rtol=1e-4)


def test_bad_input_and_config_raise_clear_errors(batch):
    with pytest.raises(ValueError, match="backbone.lidar.second_chanels"):
        build_detector(
            tiny_cfg(lidar={**tiny_cfg()["lidar"], "second_chanels": [1]}), "conv", GRID, CLASSES
        )
    with pytest.raises(ValueError, match="backbone.bev_cell"):
        build_detector(tiny_cfg(bev_cell=1.0), "conv", GRID, CLASSES)
    with pytest.raises(ValueError, match="fusion.name='sum'"):
        build_detector(tiny_cfg(), {"name": "sum"}, GRID, CLASSES)
    det = build("lidar_only")
    with pytest.raises(ValueError, match=r"Batch.points must be \(P, 6\)"):
        det.lidar(batch.points[:, :5], 2)
    cam = build("camera_only")
    with pytest.raises(ValueError, match="Batch.lidar2img"):
        cam.camera(batch.images, batch.lidar2img[:, :1])


def test_pillar_max_gradient_goes_to_each_pillars_max_point():
    """The pillar max's own backward (torch's scatter_reduce amax backward is slow on CPU): each
    pillar's gradient reaches the point holding its max, per channel, and no other point."""
    from fusionlab.model.lidar import _PillarMax

    g = torch.Generator().manual_seed(0)
    h = torch.randn(50, 4, generator=g, requires_grad=True)  # no ties: random floats
    pid = torch.randint(0, 7, (50,), generator=g)
    out = _PillarMax.apply(h, pid, 9)
    upstream = torch.randn(9, 4, generator=g)
    (out * upstream).sum().backward()
    expected = torch.zeros(50, 4)
    for p in range(9):
        rows = (pid == p).nonzero().squeeze(1)
        if len(rows):
            best = rows[h.detach()[rows].argmax(0)]
            expected[best, torch.arange(4)] = upstream[p]
    assert torch.equal(h.grad, expected)
    assert torch.isinf(out[7:]).all() and (out[7:] < 0).all()  # empty pillars: -inf


@pytest.mark.parametrize("rows", [3, 5000, 8193, 8192 * 2 + 15])
def test_the_point_linear_is_f_linear(rows):
    """The pillar net's blocked linear layer gives F.linear's outputs and input gradients bit for
    bit (a remainder of 1-3 rows would take another kernel: it joins the block before it), and
    its weight gradient as exactly as F.linear's (the sum over points is taken in another order)."""
    from fusionlab.model.lidar import point_linear

    g = torch.Generator().manual_seed(0)
    x = torch.randn(rows, 10, generator=g, requires_grad=True)
    w = torch.randn(32, 10, generator=g, requires_grad=True)
    upstream = torch.randn(rows, 32, generator=g)
    grads = []
    for f in (F.linear, point_linear):
        out = f(x, w)
        out.backward(upstream)
        grads.append((out.detach(), x.grad, w.grad))
        x.grad = w.grad = None
    (ref, ref_x, ref_w), (got, got_x, got_w) = grads
    assert torch.equal(got, ref) and torch.equal(got_x, ref_x)
    exact = (upstream.double().t() @ x.detach().double()).float()
    worst = (ref_w - exact).abs().max()  # F.linear's own rounding of the sum over points
    assert (got_w - exact).abs().max() <= 2 * worst + 1e-6


def depth_supervised(name: str, weight: float = 1.0):
    return build(name, camera={**tiny_cfg()["camera"], "depth_supervision": weight})


def test_depth_targets_are_the_nearest_keyframe_return_per_feature_cell():
    """Hand-placed returns in front of camera 0: each cell's target is the bin of its nearest
    keyframe return; an earlier sweep's return, one past the depth range and empty cells give
    none."""
    cam = depth_supervised("camera_only").camera
    lss = cam.lss
    k, l2c = cameras(2)
    l2i = torch.from_numpy(np.stack([k[i] @ l2c[i][:3] for i in range(2)])).float()
    l2i = torch.cat([l2i, torch.tensor([0, 0, 0, 1.0]).expand(2, 1, 4)], 1).unsqueeze(0)
    fh, fw = HW[0] // 8, HW[1] // 8
    # camera 0 looks along +x from 1.5 m up: a point (d, 0, 1.5) is at depth d on its axis
    rows = [[0, 10.0, 0, 1.5, 0, 0.0],   # the nearest in its cell: it gives the target
            [0, 30.0, 0, 1.5, 0, 0.0],   # behind it in the same cell
            [0, 6.0, 0, 1.5, 0, 0.05],   # nearer, but an earlier sweep
            [0, 20.0, 15.0, 1.5, 0, 0.0],  # another cell
            [0, 90.0, -60.0, 1.5, 0, 0.0]]  # past the depth range (68.2 m)
    target = cam.depth_targets(torch.tensor(rows), l2i, HW, (fh, fw))
    assert target.shape == (2, fh * fw)
    from fusionlab.model.camera import project_to_cells

    cells, depth = project_to_cells(torch.tensor(rows)[:, 1:4], l2i[0], HW, (fh, fw))
    centre, side, far = int(cells[0, 0]), int(cells[0, 3]), int(cells[0, 4])
    assert int(cells[0, 1]) == centre and len({centre, side, far}) == 3 and far < fh * fw
    assert torch.allclose(depth[0, [0, 1, 3]], torch.tensor([10.0, 30.0, 20.0]))
    assert int(target[0, centre]) == int((10.0 - lss.d_min) // lss.d_step)
    assert int(target[0, side]) == int((20.0 - lss.d_min) // lss.d_step)
    assert int(target[0, far]) == -1
    assert int((target >= 0).sum()) == 2  # camera 1 looks away from every point


def test_depth_supervision_trains_the_depth_net_and_only_while_the_camera_trains(batch):
    plain = build("camera_only").train()
    assert "depth" not in plain(batch)
    det = depth_supervised("camera_only", 2.0).train()
    losses = det(batch)
    assert float(losses["depth"]) > 0
    assert torch.allclose(losses["total"], sum(v for k, v in losses.items() if k != "total"))
    det.zero_grad()
    losses["depth"].backward()
    assert det.camera.lss.depth_net.weight.grad.abs().sum() > 0
    assert det.head.heatmap[-1].weight.grad is None  # the depth term reaches the camera only
    assert "depth" not in det.eval()(batch)

    def refuse(*_args):
        raise AssertionError("depth targets read at evaluation")

    det.camera.depth_targets = refuse  # evaluation never reads the LiDAR for the camera
    det.predict(batch)
    fused = depth_supervised("conv_se")
    fused.freeze_camera()
    assert "depth" not in fused.train()(batch)
    with pytest.raises(ValueError, match="backbone.camera.depth_supervision"):
        depth_supervised("camera_only", -1.0)


def test_a_depth_supervised_camera_evaluates_through_the_shared_evaluations_wrapper(batch):
    """The shared evaluation wraps a stream it reuses (``MemoStream``); a depth-supervised
    camera's plain call must pass through it unchanged."""
    from fusionlab.train.shared_eval import MemoStream, OutputStore

    det = depth_supervised("conv_se").eval()
    store = OutputStore(max_bytes=1 << 30)
    store.admit = True
    with torch.inference_mode():
        want = det.bev_features(batch)["fused"]
        det.camera = MemoStream(det.camera, "camera", store)
        assert torch.equal(det.bev_features(batch)["fused"], want)
        assert store.bytes > 0  # the camera's output was kept for the next cell


def test_depth_supervision_is_in_the_key_of_camera_models_only(compose_cfg):
    from fusionlab.train.cache import model_key

    keys = {}
    for extra in ([], ["++backbone.camera.depth_supervision=0"],
                  ["++backbone.camera.depth_supervision=1.0"]):
        cfg = compose_cfg("experiment=smoke", *extra)
        keys[len(keys)] = {f: model_key(cfg, f, cfg.augment)
                           for f in ("lidar_only", "camera_only", "conv_se")}
    off, zero, on = keys.values()
    assert off == zero  # 0 is the default: every model keeps its key
    assert on["lidar_only"] == off["lidar_only"]
    assert on["camera_only"] != off["camera_only"] and on["conv_se"] != off["conv_se"]
