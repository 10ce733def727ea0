"""Data-level tests of fusionlab.corrupt: misalignment, beam removal, point reduction, configs."""

from __future__ import annotations

import dataclasses
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from fusionlab.corrupt import (
    BEAM_TABLES,
    HDL32E_ELEVATIONS,
    apply_misalignment,
    build_augment,
    build_corruption,
    draw_misalignment,
    hdl32e_window,
    misalign,
    reduce_points,
    remove_beams,
    rotation_xyz,
    summarize_applied,
    validate_augment,
    validate_corruption,
)
from fusionlab.corrupt.config import LABEL_KEYS
from fusionlab.data.sample import RING, Boxes, Sample, Sweep
from fusionlab.seeding import rng_for

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
# nuScenes CAM_FRONT-like intrinsics (1600 x 900 images).
K_NUSC = np.array([[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]])
CAM_YAWS_DEG = (55.0, 0.0, -55.0, -110.0, 180.0, 110.0)  # FL, F, FR, BR, B, BL


def camera_extrinsic(yaw_deg: float, centre=(1.0, 0.0, 1.5)) -> np.ndarray:
    """lidar2cam of a camera looking horizontally along yaw (x right, y down, z forward)."""
    psi = np.deg2rad(yaw_deg)
    c, s = np.cos(psi), np.sin(psi)
    cam2lidar = np.array([[s, 0.0, c], [-c, 0.0, s], [0.0, -1.0, 0.0]])  # columns x, y, z
    rot = cam2lidar.T
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = -rot @ np.asarray(centre, float)
    return out


def ring_points(elevations, n_per_ring: int, seed: int, rings=None, jitter: float = 0.004):
    """(N, 5) float32 points on cones of the given elevations (rad), ring column = ring id."""
    rng = np.random.default_rng(seed)
    rings = range(len(elevations)) if rings is None else rings
    parts = []
    for ring, el in zip(rings, elevations):
        az = rng.uniform(-np.pi, np.pi, n_per_ring)
        r = rng.uniform(2.0, 60.0, n_per_ring)
        e = el + rng.uniform(-jitter, jitter, n_per_ring)
        parts.append(np.stack([r * np.cos(e) * np.cos(az), r * np.cos(e) * np.sin(az),
                               r * np.sin(e), rng.uniform(0, 255, n_per_ring),
                               np.full(n_per_ring, ring)], 1))
    return np.concatenate(parts).astype(np.float32)


def tilted_sensor2key(pitch_deg: float, z: float, x: float) -> np.ndarray:
    """A sweep pose that tilts the sensor: elevations computed after merging would be wrong."""
    out = np.eye(4)
    a = np.deg2rad(pitch_deg)
    out[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    out[:3, 3] = (x, 0.0, z)
    return out


def make_sample(key: str = "scene-0001/frame-007", n_per_ring: int = 60) -> Sample:
    """A 6-camera sample with 3 HDL-32E sweeps (one tilted), ring column = beam index."""
    sweeps = tuple(
        Sweep(ring_points(HDL32E_ELEVATIONS, n_per_ring + i, seed=i),
              tilted_sensor2key(6.0 * i, 0.3 * i, -2.0 * i), 0.05 * i)
        for i in range(3)
    )
    rng = np.random.default_rng(7)
    images = rng.integers(0, 255, (6, 18, 32, 3), dtype=np.uint8)
    boxes = Boxes(np.array([[10.0, 2.0, -1.0]]), np.array([[4.0, 2.0, 1.6]]), np.array([0.3]),
                  np.array([[1.0, 0.0]]), np.array([0]), np.array(["vehicle.moving"]),
                  np.array([42]))
    return Sample(key, sweeps, images, np.tile(K_NUSC, (6, 1, 1)),
                  np.stack([camera_extrinsic(y) for y in CAM_YAWS_DEG]), boxes)


def snapshot(sample: Sample) -> dict:
    """Deep copies of every array of a sample, to check inputs are never mutated."""
    return {
        "points": [s.points.copy() for s in sample.sweeps],
        "s2k": [s.sensor2key.copy() for s in sample.sweeps],
        "images": sample.images.copy(), "K": sample.K.copy(), "l2c": sample.lidar2cam.copy(),
        "boxes": [getattr(sample.boxes, f.name).copy() for f in dataclasses.fields(Boxes)],
    }


def assert_same_as(sample: Sample, snap: dict) -> None:
    for a, b in zip(sample.sweeps, snap["points"]):
        assert np.array_equal(a.points, b)
    for a, b in zip(sample.sweeps, snap["s2k"]):
        assert np.array_equal(a.sensor2key, b)
    assert np.array_equal(sample.images, snap["images"])
    assert np.array_equal(sample.K, snap["K"])
    assert np.array_equal(sample.lidar2cam, snap["l2c"])
    for f, b in zip(dataclasses.fields(Boxes), snap["boxes"]):
        assert np.array_equal(getattr(sample.boxes, f.name), b)


def project(lidar2img: np.ndarray, xyz) -> np.ndarray:
    h = lidar2img @ np.append(np.asarray(xyz, float), 1.0)
    return h[:2] / h[2]


# ------------------------------------------------------------------------------- misalignment


def test_zero_magnitude_is_bit_for_bit_identity():
    s = make_sample()
    snap = snapshot(s)
    assert misalign(s, 0.0, 0.0) is s
    out = build_corruption(OmegaConf.load(CONF / "corruption" / "none.yaml"))(s)
    assert build_corruption(None).is_identity
    assert out is s and out.applied == {}
    zero = build_corruption({"name": "z", "misalign": {"trans": 0.0, "rot": 0.0}})(s)
    assert_same_as(zero, snap)
    # One part off: that part of the calibration stays bit for bit.
    rot_only = misalign(s, 0.0, 2.0)
    assert np.array_equal(rot_only.lidar2cam[:, :3, 3], s.lidar2cam[:, :3, 3])
    assert not np.array_equal(rot_only.lidar2cam[:, :3, :3], s.lidar2cam[:, :3, :3])
    trans_only = misalign(s, 0.2, 0.0)
    assert np.array_equal(trans_only.lidar2cam[:, :3, :3], s.lidar2cam[:, :3, :3])
    assert_same_as(s, snap)


def test_misalignment_changes_only_the_reported_calibration():
    s = make_sample()
    snap = snapshot(s)
    out = build_corruption(OmegaConf.load(CONF / "corruption" / "trans10_rot1.yaml"))(s)
    assert_same_as(s, snap)  # input untouched
    for a, b in zip(out.sweeps, s.sweeps):
        assert a.points is b.points and a.sensor2key is b.sensor2key
    assert out.images is s.images and out.K is s.K and out.boxes is s.boxes
    assert np.array_equal(out.merged_points(), s.merged_points())
    assert not np.allclose(out.lidar2cam, s.lidar2cam)
    # Every camera gets its own draw.
    rec = out.applied["misalign"]
    assert len({tuple(np.round(a, 12)) for a in rec["angles_deg"]}) == 6
    assert len({tuple(np.round(t, 12)) for t in rec["trans_cam_m"]}) == 6
    for c in range(6):  # still a rigid transform
        r = out.lidar2cam[c, :3, :3]
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(r), 1.0)


def test_draw_stream_matches_authors_order():
    """Per camera: 3 translation draws then 3 angle draws; a disabled part draws nothing."""
    rng = rng_for("k", "misalign")
    stream = rng.uniform(-1, 1, size=6 * 6).reshape(6, 6)
    offsets, angles = draw_misalignment("k", 6, 0.1, 3.0)
    assert np.allclose(offsets, stream[:, :3] * 0.1, rtol=0, atol=1e-15)
    assert np.allclose(angles, stream[:, 3:] * 3.0, rtol=0, atol=1e-13)
    _, rot_only = draw_misalignment("k", 6, 0.0, 3.0)
    assert np.allclose(rot_only, rng_for("k", "misalign").uniform(-3, 3, size=(6, 3)))
    assert np.all(np.abs(angles) <= 3.0) and np.all(np.abs(offsets) <= 0.1)


def test_yaw_moves_far_point_by_f_tan_b():
    b = 2.0
    s = make_sample()
    out = apply_misalignment(s, None, np.tile([0.0, 0.0, b], (6, 1)))
    far = (1.0e4, 0.0, 1.5)  # on the front camera's optical axis, far away
    u0, v0 = project(s.lidar2img[1], far)
    u1, v1 = project(out.lidar2img[1], far)
    f = K_NUSC[0, 0]
    # Positive yaw turns the scene left (+y) relative to the camera: the point moves left.
    assert abs((u1 - u0) - (-f * np.tan(np.deg2rad(b)))) < 0.5
    assert abs(v1 - v0) < 0.5
    assert np.isclose(out.applied["misalign"]["rot_deg"][1], b)
    # Rotation about the LiDAR origin in LiDAR axes: camera centre c' = M^T c.
    m = rotation_xyz([0.0, 0.0, b])
    for c in range(6):
        centre = -s.lidar2cam[c, :3, :3].T @ s.lidar2cam[c, :3, 3]
        centre2 = -out.lidar2cam[c, :3, :3].T @ out.lidar2cam[c, :3, 3]
        assert np.allclose(centre2, m.T @ centre, atol=1e-12)


def test_rotation_equals_authors_right_multiplication_of_lidar2img():
    s = make_sample()
    out = misalign(s, 0.0, 3.0)
    angles = out.applied["misalign"]["angles_deg"]
    for c in range(6):
        want = s.lidar2img[c].copy()
        want[:3, :3] = want[:3, :3] @ rotation_xyz(angles[c])
        assert np.allclose(out.lidar2img[c], want, rtol=1e-12, atol=1e-9)


def test_rotation_xyz_is_rx_ry_rz():
    a, b, c = np.deg2rad([10.0, -20.0, 30.0])
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    assert np.allclose(rotation_xyz([10.0, -20.0, 30.0]), rx @ ry @ rz)


def test_translation_spaces_follow_spec():
    s = make_sample()
    metric = misalign(s, 0.1, 0.0, space="metric")
    pix = misalign(s, 0.1, 0.0, space="lidar2img")
    offsets, _ = draw_misalignment(s.key, 6, 0.1, 0.0)
    for c in range(6):
        # metric: the camera frame is shifted by exactly t metres.
        assert np.allclose(metric.lidar2cam[c, :3, 3] - s.lidar2cam[c, :3, 3], offsets[c],
                           atol=1e-15)
        p = np.array([12.0, -3.0, 0.5, 1.0])
        shift = (metric.lidar2cam[c] @ p - s.lidar2cam[c] @ p)[:3]
        assert np.isclose(np.linalg.norm(shift), np.linalg.norm(offsets[c]))
        # lidar2img: t is added to the projection's translation column = K^-1 t camera shift.
        assert np.allclose(pix.lidar2img[c, :3, 3] - s.lidar2img[c, :3, 3], offsets[c],
                           atol=1e-9)
        assert np.allclose(pix.lidar2cam[c, :3, 3] - s.lidar2cam[c, :3, 3],
                           np.linalg.solve(K_NUSC, offsets[c]), atol=1e-15)
        assert np.allclose(pix.applied["misalign"]["trans_cam_m"][c],
                           np.linalg.solve(K_NUSC, offsets[c]))
    assert metric.applied["misalign"]["offset"] == pix.applied["misalign"]["offset"]
    # Same draws, but lidar2img's shift is tiny in x/y: about K^-1 (0, 0, dz) ~ (-0.64, -0.39, 1) dz.
    keys = [f"k{i}" for i in range(1500)]
    draws = np.concatenate([draw_misalignment(k, 6, 0.1, 0.0)[0] for k in keys])
    metric_norm = np.linalg.norm(draws, axis=1).mean()
    pix_norm = np.linalg.norm(np.linalg.solve(K_NUSC, draws.T).T, axis=1).mean()
    assert abs(metric_norm - 0.0961) < 0.002  # E|U(-a,a)^3| = 0.9605 a
    assert abs(pix_norm - 0.062) < 0.002  # docs/recipe.md §4.4: "about 6 cm on average"


def test_composition_with_hydra_overrides():
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF / "corruption"), version_base="1.3"):
        cfg = compose(config_name="layers4", overrides=["misalign.rot=1"])
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        full = compose(config_name="config", overrides=[
            "corruption=layers4", "corruption.misalign.rot=1", "corruption.points.keep=0.5",
        ]) if (CONF / "data" / "synthetic.yaml").exists() else None
    c = build_corruption(cfg)
    assert c.beams == 4 and c.misalign.rot == 1.0 and c.misalign.trans == 0.0 and c.points is None
    s = make_sample()
    out = c(s)
    assert set(out.applied) == {"beams", "misalign"}
    assert sorted(out.applied["beams"]["rings_kept"]) == [7, 9, 11, 13]
    assert np.allclose(out.lidar2cam[:, :3, 3], s.lidar2cam[:, :3, 3])
    if full is not None:
        c2 = build_corruption(full.corruption)
        assert (c2.beams, c2.points, c2.misalign.rot) == (4, 0.5, 1.0)
        out2 = c2(s)
        # Beams first, then points: points acts on the beam-reduced cloud.
        assert out2.applied["points"]["n_in"] == out2.applied["beams"]["n_out"]


# -------------------------------------------------------------------------------- determinism

_CHILD = """
import json, sys
sys.path.insert(0, {tests!r})
from test_corrupt import make_sample
from fusionlab.corrupt import build_corruption
cfg = {{"name": "x", "misalign": {{"trans": 0.1, "rot": 1.0}}, "points": {{"keep": 0.8}}}}
out = build_corruption(cfg)(make_sample("{key}"))
print(json.dumps({{"l2c": out.lidar2cam.tolist(),
                  "pts": [s.points[:5].tolist() for s in out.sweeps]}}))
"""


def _fingerprint(sample: Sample) -> dict:
    return {"l2c": sample.lidar2cam.tolist(), "pts": [s.points[:5].tolist() for s in sample.sweeps]}


CFG_MIXED = {"name": "x", "misalign": {"trans": 0.1, "rot": 1.0}, "points": {"keep": 0.8}}


def test_draws_identical_in_another_process():
    key = "scene-0042/frame-003"
    code = _CHILD.format(tests=str(ROOT / "tests"), key=key)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=ROOT, env={"PYTHONHASHSEED": "123", "OMP_NUM_THREADS": "1",
                                        "PATH": "/usr/bin:/bin"})
    child = json.loads(res.stdout)
    here = json.loads(json.dumps(_fingerprint(build_corruption(CFG_MIXED)(make_sample(key)))))
    assert child == here


class _Corrupted(torch.utils.data.Dataset):
    def __init__(self, keys, corruption):
        self.keys, self.corruption = keys, corruption

    def __len__(self):
        return len(self.keys)

    def __getitem__(self, i):
        out = self.corruption(make_sample(self.keys[i], n_per_ring=8))
        return torch.from_numpy(out.lidar2cam), torch.from_numpy(out.sweeps[0].points)


def test_draws_identical_across_workers_and_order():
    keys = [f"scene-{i:04d}" for i in range(6)]
    corruption = build_corruption(CFG_MIXED)
    ref = {k: corruption(make_sample(k, n_per_ring=8)) for k in keys}
    loader = torch.utils.data.DataLoader(_Corrupted(keys, corruption), batch_size=None,
                                         num_workers=2)
    for k, (l2c, pts) in zip(keys, loader):
        assert np.array_equal(l2c.numpy(), ref[k].lidar2cam)
        assert np.array_equal(pts.numpy(), ref[k].sweeps[0].points)
    # Reverse order, after unrelated draws from the global generators: same results.
    np.random.seed(5)
    np.random.rand(10)
    torch.manual_seed(3)
    for k in reversed(keys):
        again = corruption(make_sample(k, n_per_ring=8))
        assert np.array_equal(again.lidar2cam, ref[k].lidar2cam)
    # Different keys draw differently.
    assert not np.allclose(ref[keys[0]].lidar2cam, ref[keys[1]].lidar2cam)


# ---------------------------------------------------------------------------------- beams


def test_hdl32e_table_matches_spec():
    b = HDL32E_ELEVATIONS
    assert b[0] == 0.1862 and b[31] == -0.5353
    assert np.allclose(np.diff(b[:31]), -0.023275)
    lo, hi = np.rad2deg(hdl32e_window(1))
    assert np.isclose(lo, 8.647, atol=1e-3) and np.isclose(hi, 9.981, atol=1e-3)
    lo, hi = np.rad2deg(hdl32e_window(9))
    assert np.isclose(lo, -2.021, atol=1e-3) and np.isclose(hi, -0.688, atol=1e-3)
    with pytest.raises(ValueError, match="beam id"):
        hdl32e_window(0)


@pytest.mark.parametrize("count, rings", [
    (16, list(range(1, 32, 2))), (4, [7, 9, 11, 13]), (1, [9]), (32, list(range(32))),
])
def test_beam_removal_keeps_the_specified_rings(count, rings):
    s = make_sample()
    snap = snapshot(s)
    out = remove_beams(s, count)
    assert_same_as(s, snap)
    for sweep in out.sweeps:
        got = sorted(np.unique(sweep.points[:, RING]).astype(int).tolist())
        assert got == rings  # per sweep, in its own (tilted) sensor frame
    rec = out.applied["beams"]
    assert rec["rings_kept"] == rings and len(rings) == count
    n_in = sum(len(x.points) for x in s.sweeps)
    kept = sum(int(np.isin(x.points[:, RING], rings).sum()) for x in s.sweeps)
    assert rec["n_out"] == kept and np.isclose(rec["fraction_kept"], kept / n_in)
    # Whole points survive, all five columns, nothing else touched.
    assert out.images is s.images and out.lidar2cam is s.lidar2cam and out.boxes is s.boxes
    for a, b in zip(out.sweeps, s.sweeps):
        assert a.sensor2key is b.sensor2key and a.dt == b.dt
        assert np.array_equal(a.points, b.points[np.isin(b.points[:, RING], rings)])


def test_beam_removal_uses_elevation_not_ring_column():
    s = make_sample()
    shuffled = []
    for sweep in s.sweeps:
        p = sweep.points.copy()
        p[:, RING] = 31 - p[:, RING]  # a reversed ring numbering must not matter
        shuffled.append(dataclasses.replace(sweep, points=p))
    out = remove_beams(dataclasses.replace(s, sweeps=tuple(shuffled)), 1)
    assert out.applied["beams"]["rings_kept"] == [31 - 9]
    # Elevations computed on the merged (keyframe) cloud would give a different set.
    merged = s.merged_points()
    theta = np.arcsin(merged[:, 2] / np.linalg.norm(merged[:, :3], axis=1))
    lo, hi = hdl32e_window(9)
    assert ((theta > lo) & (theta < hi)).sum() != out.applied["beams"]["n_out"]


def test_ring64_table():
    pts = ring_points(np.linspace(0.035, -0.43, 64), 20, seed=3)
    s = dataclasses.replace(make_sample(), sweeps=(Sweep(pts, np.eye(4), 0.0),))
    for count, rings in [(16, list(range(1, 64, 4))), (8, list(range(1, 64, 8))), (4, [1, 9, 17, 25]),
                         (1, [9])]:
        out = remove_beams(s, count, table="ring64")
        assert np.unique(out.sweeps[0].points[:, RING]).astype(int).tolist() == rings
        assert out.applied["beams"]["rings_kept"] == rings
    with pytest.raises(ValueError, match="no 2-beam"):
        remove_beams(s, 2, table="ring64")
    assert set(BEAM_TABLES) == {"hdl32e_elevation", "ring64"}


def test_beam_removal_on_synthetic_reader():
    synthetic = pytest.importorskip("fusionlab.data.synthetic")
    reader_cls = getattr(synthetic, "SyntheticReader", None)
    if reader_cls is None:
        pytest.skip("fusionlab.data.synthetic.SyntheticReader not there yet")
    try:
        reader = reader_cls()
    except TypeError:
        pytest.skip("SyntheticReader needs arguments this test does not know")
    sample = reader.load(reader.keys("val")[0])
    for count, rings in [(16, list(range(1, 32, 2))), (4, [7, 9, 11, 13]), (1, [9])]:
        out = build_corruption({"name": "b", "beams": {"keep": count}})(sample)
        assert out.applied["beams"]["rings_kept"] == rings
        assert out.applied["beams"]["n_out"] > 0


# --------------------------------------------------------------------------------- points


def test_point_reduction_counts_and_repeatability():
    s = make_sample()
    snap = snapshot(s)
    for p in (0.9, 0.8, 0.5):
        out = reduce_points(s, p)
        again = reduce_points(s, p)
        for a, b, src in zip(out.sweeps, again.sweeps, s.sweeps):
            n = len(src.points)
            assert len(a.points) == round(n * p)
            assert np.array_equal(a.points, b.points)
            # Uniform without replacement: distinct rows, all from the source sweep.
            assert len(np.unique(a.points, axis=0)) == len(a.points)
            src_rows = {r.tobytes() for r in src.points}
            assert all(r.tobytes() in src_rows for r in a.points)
            assert a.sensor2key is src.sensor2key
        rec = out.applied["points"]
        assert rec["n_out"] == sum(round(len(x.points) * p) for x in s.sweeps)
    assert_same_as(s, snap)
    # Each sweep is re-seeded with the same per-sample seed: equal-sized sweeps keep equal indices.
    p0 = s.sweeps[0].points
    twin = dataclasses.replace(s, sweeps=(s.sweeps[0], Sweep(p0[::-1].copy(), np.eye(4), 0.1)))
    out = reduce_points(twin, 0.5)
    perm = rng_for(s.key, "points").permutation(len(p0))[: round(len(p0) * 0.5)]
    assert np.array_equal(out.sweeps[0].points, p0[perm])
    assert np.array_equal(out.sweeps[1].points, p0[::-1][perm])
    # A different key keeps different points.
    other = reduce_points(dataclasses.replace(s, key="another"), 0.5)
    assert not np.array_equal(other.sweeps[0].points, reduce_points(s, 0.5).sweeps[0].points)


def test_keep_count_rounds_like_the_authors():
    from fusionlab.corrupt.lidar import keep_count

    # round(N * (100 - p) / 100) with Python's half-to-even rounding.
    for n in range(0, 400):
        for removed in (10, 20, 50):
            assert keep_count(n, (100 - removed) / 100) == round(n * (100 - removed) / 100)
    assert keep_count(5, 0.9) == 4 and keep_count(15, 0.9) == 14 and keep_count(7, 1.0) == 7


def test_beams_then_points_then_misalignment():
    s = make_sample()
    out = build_corruption({"name": "all", "beams": {"keep": 16}, "points": {"keep": 0.5},
                            "misalign": {"trans": 0.1, "rot": 1.0}})(s)
    beams_only = remove_beams(s, 16)
    want = reduce_points(beams_only, 0.5)
    for a, b in zip(out.sweeps, want.sweeps):
        assert np.array_equal(a.points, b.points)
    assert np.array_equal(out.lidar2cam, misalign(s, 0.1, 1.0).lidar2cam)
    summary = summarize_applied([out.applied])
    assert summary["rings_kept"] == list(range(1, 32, 2))
    assert np.isclose(summary["points_fraction_kept_mean"],
                      out.applied["points"]["n_out"] / sum(len(x.points) for x in s.sweeps))


# -------------------------------------------------------------------------------- summary


def test_summary_clean_is_zeros_and_ones_and_reports_draws():
    clean = summarize_applied([make_sample(f"k{i}").applied for i in range(3)])
    assert clean["trans_norm_mean_m"] == 0.0 and clean["rot_deg_mean"] == 0.0
    assert clean["points_fraction_kept_mean"] == 1.0 and clean["rings_kept"] is None
    assert clean["misaligned_samples"] == 0 and clean["num_samples"] == 3
    c = build_corruption(OmegaConf.load(CONF / "corruption" / "trans100.yaml"))
    outs = [c(make_sample(f"k{i}", n_per_ring=4)) for i in range(40)]
    summ = summarize_applied([o.applied for o in outs])
    assert summ["misaligned_samples"] == 40
    assert abs(summ["trans_norm_mean_m"] - 0.96) < 0.1 and summ["trans_norm_max_m"] <= 3 ** 0.5
    assert summ["rot_deg_mean"] == 0.0
    r = build_corruption(OmegaConf.load(CONF / "corruption" / "rot3.yaml"))
    summ = summarize_applied([r(make_sample(f"k{i}", n_per_ring=4)).applied for i in range(40)])
    assert 1.5 < summ["rot_deg_mean"] < 4.5 and summ["rot_deg_max"] <= 3 * 3 ** 0.5
    json.dumps(summ)  # goes into metrics.json


# -------------------------------------------------------------------------------- configs

PRESETS = ["none", "trans10", "trans100", "rot1", "rot3", "trans10_rot1", "layers16", "layers4",
           "layers1", "points90", "points80", "points50"]
FAMILIES = ["beams_reducing", "points_reducing", "fog", "snow", "motion_blur", "brightness", "dark",
            "missing_camera", "temporal_misalignment", "spatial_misalignment", "crosstalk", "fov_loss",
            "object_failure"]


def test_every_preset_exists_with_one_schema():
    files = sorted(p.stem for p in (CONF / "corruption").glob("*.yaml"))
    assert files == sorted(PRESETS + FAMILIES)  # the families: tests/test_families.py
    want = {
        "none": (0, 0, None, None), "trans10": (0.1, 0, None, None),
        "trans100": (1.0, 0, None, None), "rot1": (0, 1.0, None, None),
        "rot3": (0, 3.0, None, None), "trans10_rot1": (0.1, 1.0, None, None),
        "layers16": (0, 0, 16, None), "layers4": (0, 0, 4, None), "layers1": (0, 0, 1, None),
        "points90": (0, 0, None, 0.9), "points80": (0, 0, None, 0.8),
        "points50": (0, 0, None, 0.5),
    }
    for name in PRESETS:
        raw = OmegaConf.to_container(OmegaConf.load(CONF / "corruption" / f"{name}.yaml"), resolve=True)
        assert set(raw) - LABEL_KEYS == {"name", "misalign", "beams", "points"} and raw["name"] == name
        assert {"label", "tex", "family"} <= set(raw)  # what the reports show lives here
        assert set(raw["misalign"]) == {"trans", "rot", "space"}
        assert set(raw["beams"]) == {"keep", "sensor"} and set(raw["points"]) == {"keep"}
        c = build_corruption(raw)
        assert (c.misalign.trans, c.misalign.rot, c.beams, c.points) == want[name]
        assert c.is_identity == (name == "none")
        assert c.misalign.space == "metric"


def test_augment_configs():
    none = build_augment(OmegaConf.load(CONF / "augment" / "none.yaml"))
    assert none.is_identity and not any(none.active(e, 6) for e in range(6))
    aug = build_augment(OmegaConf.load(CONF / "augment" / "last_epoch_noise.yaml"))
    assert not aug.is_identity and aug.epochs == 1
    assert [aug.active(e, 6) for e in range(6)] == [False] * 5 + [True]
    assert (aug.corruption.misalign.trans, aug.corruption.misalign.rot) == (0.1, 1.0)
    # purpose 'misalign' -> exactly the noise evaluation under trans10_rot1 draws.
    s = make_sample()
    ev = build_corruption(OmegaConf.load(CONF / "corruption" / "trans10_rot1.yaml"))
    assert np.array_equal(aug(s).lidar2cam, ev(s).lidar2cam)
    other = validate_augment({"name": "a", "epochs": 2, "purpose": "train_noise",
                              "misalign": {"trans": 0.1, "rot": 1.0}})
    assert not np.allclose(other(s).lidar2cam, ev(s).lidar2cam)
    assert [other.active(e, 6) for e in range(6)] == [False] * 4 + [True] * 2


@pytest.mark.parametrize("cfg, key", [
    ({"name": "x", "misalgin": {}}, "corruption.misalgin"),
    ({"name": "x", "misalign": {"trans": 0.1, "rotation": 1}}, "corruption.misalign.rotation"),
    ({"name": "x", "misalign": {"trans": -0.1}}, "corruption.misalign.trans"),
    ({"name": "x", "misalign": {"rot": -1}}, "corruption.misalign.rot"),
    ({"name": "x", "misalign": {"rot": "three"}}, "corruption.misalign.rot"),
    ({"name": "x", "misalign": {"trans": float("nan")}}, "corruption.misalign.trans"),
    ({"name": "x", "misalign": {"trans": 0.1, "space": "pixels"}}, "corruption.misalign.space"),
    ({"name": "x", "beams": {"keep": 2}}, "corruption.beams.keep"),
    ({"name": "x", "beams": {"keep": 4, "sensor": None}}, "corruption.beams.keep"),
    ({"name": "x", "beams": {"keep": 4, "sensor": "vlp16"}}, "corruption.beams.sensor"),
    ({"name": "x", "beams": {"keep": -1}}, "corruption.beams.keep"),
    ({"name": "x", "beams": {"keep": 4.0}}, "corruption.beams.keep"),
    ({"name": "x", "beams": {"count": 4}}, "corruption.beams.count"),
    ({"name": "x", "points": {"keep": 0.0}}, "corruption.points.keep"),
    ({"name": "x", "points": {"keep": 1.5}}, "corruption.points.keep"),
    ({"name": "x", "points": {"keep": -0.5}}, "corruption.points.keep"),
    ({"name": "x", "points": {"fraction": 0.5}}, "corruption.points.fraction"),
    ({"name": ""}, "corruption.name"),
])
def test_corruption_config_errors_name_the_key(cfg, key):
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        validate_corruption(cfg)


def test_corruption_config_errors_from_command_line_overrides():
    base = OmegaConf.load(CONF / "corruption" / "layers4.yaml")
    bad = OmegaConf.merge(base, OmegaConf.from_dotlist(["beams.keep=3"]))
    with pytest.raises(ValueError, match=r"corruption\.beams\.keep"):
        build_corruption(bad)
    bad = OmegaConf.merge(OmegaConf.load(CONF / "corruption" / "rot3.yaml"),
                          OmegaConf.from_dotlist(["misalign.rot=-3"]))
    with pytest.raises(ValueError, match=r"corruption\.misalign\.rot"):
        build_corruption(bad)
    assert build_corruption(OmegaConf.merge(base, OmegaConf.from_dotlist(["beams.keep=16"]))).beams == 16
    # Edges of the allowed ranges are accepted.
    assert validate_corruption({"name": "x", "points": {"keep": 1.0}}).points == 1.0
    assert validate_corruption({"name": "x", "beams": {"keep": 64, "sensor": "ring64"}}).beams == 64


@pytest.mark.parametrize("cfg, key", [
    ({"name": "a", "epoch": 1}, "augment.epoch"),
    ({"name": "a", "epochs": -1}, "augment.epochs"),
    ({"name": "a", "epochs": 1.5}, "augment.epochs"),
    ({"name": "a", "misalign": {"trans": -0.1}}, "augment.misalign.trans"),
    ({"name": "a", "misalign": {"space": "cam"}}, "augment.misalign.space"),
    ({"name": "a", "misalign": {"yaw": 1}}, "augment.misalign.yaw"),
    ({"name": "a", "purpose": ""}, "augment.purpose"),
])
def test_augment_config_errors_name_the_key(cfg, key):
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        validate_augment(cfg)


def test_function_level_errors():
    s = make_sample()
    with pytest.raises(ValueError, match="space"):
        misalign(s, 0.1, 0.0, space="pixels")
    with pytest.raises(ValueError, match=">= 0"):
        misalign(s, -0.1, 0.0)
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        reduce_points(s, 0.0)
    with pytest.raises(ValueError, match="no 2-beam"):
        remove_beams(s, 2)
    with pytest.raises(ValueError, match="unknown beam table"):
        remove_beams(s, 4, table="vlp16")
