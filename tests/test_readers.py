"""Real-data readers, tested on tiny synthetic splits that fusionlab itself writes in each format.

Round trips: synthetic -> fusionlab.export -> NuScenesReader (through the devkit) / KittiReader
must give back the same points, calibration, boxes and keys. Plus the hand-checked KITTI
calibration chain, ring recovery, missing-file errors, truncated .bin handling and the index
cache that keeps the devkit (and its JSON parsing) out of later runs and worker pickles.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fusionlab.data import kitti as kitti_mod
from fusionlab.data.kitti import KittiReader, rings_from_scan_order
from fusionlab.data.nuscenes import CAMERAS, NuScenesReader
from fusionlab.data.realdata import BadSampleError, inv_rigid, rigid
from fusionlab.data.synthetic import SyntheticReader
from fusionlab.eval.geometry import box_corners, rot_z_deg
from fusionlab.export import (
    KITTI_TYPE,
    LIDAR_TRANSLATION,
    assign_channels,
    export_kitti,
    export_nuscenes,
    kitti_bbox,
)
from fusionlab.utils import split_keys

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def synth():
    return SyntheticReader(splits={"train": 3, "val": 2}, num_cameras=6, image_hw=[32, 88],
                           azimuth_res_deg=2.0)


@pytest.fixture(scope="module")
def exported(synth, tmp_path_factory):
    """Both formats of the same 5 synthetic samples, plus the samples themselves."""
    base = tmp_path_factory.mktemp("export")
    splits = split_keys(synth, None)
    nus = export_nuscenes(synth, splits, base / "nuscenes", progress=False)
    kit = export_kitti(synth, splits, base / "kitti", progress=False)
    samples = {k: synth.load(k) for ks in splits.values() for k in ks}
    return {"base": base, "splits": splits, "nus": nus, "kitti": kit, "samples": samples}


def nus_reader(root, **kw) -> NuScenesReader:
    kw.setdefault("classes", ["car", "truck", "pedestrian", "bicycle", "traffic_cone", "barrier"])
    return NuScenesReader(root, version="v1.0-mini", progress=False, **kw)


def copy_of(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


# ---------------------------------------------------------------------------------------------
# nuScenes


def test_nuscenes_round_trip_through_devkit(exported):
    from nuscenes import NuScenes
    from nuscenes.utils.splits import create_splits_scenes

    root = exported["base"] / "nuscenes"
    cams = exported["nus"]["cameras"]
    r = nus_reader(root, cameras=cams)
    assert r.keys("train") == exported["splits"]["train"]
    assert r.keys("val") == exported["splits"]["val"]
    nusc = r.devkit()
    assert isinstance(nusc, NuScenes)
    names = {s["name"] for s in nusc.scene}
    splits = create_splits_scenes()
    assert names <= set(splits["mini_train"]) | set(splits["mini_val"])
    for key, a in exported["samples"].items():
        b = r.load(key)
        assert b.key == key
        assert len(b.sweeps) == len(a.sweeps) == 3
        for sa, sb in zip(a.sweeps, b.sweeps):
            assert sb.points.dtype == np.float32 and sb.points.shape[1] == 5
            np.testing.assert_array_equal(sb.points, sa.points)
            np.testing.assert_allclose(sb.sensor2key, sa.sensor2key, atol=1e-9)
            assert sb.dt == sa.dt
        np.testing.assert_allclose(b.K, a.K, atol=1e-12)
        np.testing.assert_allclose(b.lidar2cam, a.lidar2cam, atol=1e-9)
        assert b.images.dtype == np.uint8 and b.images.shape == a.images.shape
        assert np.abs(b.images.astype(int) - a.images).mean() < 8  # JPEG
        np.testing.assert_allclose(b.merged_points(), a.merged_points(), atol=1e-4)
        ba, bb = a.boxes, b.boxes
        assert len(bb) == len(ba) > 0
        np.testing.assert_allclose(bb.center, ba.center, atol=1e-9)
        np.testing.assert_allclose(bb.size, ba.size, atol=1e-12)
        np.testing.assert_allclose(np.angle(np.exp(1j * (bb.yaw - ba.yaw))), 0, atol=1e-9)
        np.testing.assert_allclose(bb.velocity, ba.velocity, atol=1e-9)
        np.testing.assert_array_equal(bb.label, ba.label)
        np.testing.assert_array_equal(bb.attribute, ba.attribute)
        np.testing.assert_array_equal(bb.num_pts, ba.num_pts)
    moving = np.concatenate([s.boxes.velocity for s in exported["samples"].values()])
    assert np.abs(moving).max() > 0.5  # velocities were really carried


def test_nuscenes_devkit_sizes_are_wlh(exported):
    """The devkit stores (w, l, h): a car must come out longer than wide, as the source."""
    root = exported["base"] / "nuscenes"
    ann = json.loads((root / "v1.0-mini" / "sample_annotation.json").read_text())
    key = exported["splits"]["train"][0]
    a = exported["samples"][key].boxes
    sizes = np.array([x["size"] for x in ann if x["sample_token"] == key])
    np.testing.assert_allclose(sizes[:, [1, 0, 2]], a.size)
    r = nus_reader(root, cameras=exported["nus"]["cameras"])
    b = r.load(key).boxes
    car = b.label == 0
    assert (b.size[car, 0] > b.size[car, 1]).all()


def test_nuscenes_default_camera_order_and_class_list(exported):
    """The standard 6-camera order and the 10 detection classes: same data, re-indexed."""
    root = exported["base"] / "nuscenes"
    r = NuScenesReader(root, version="v1.0-mini", progress=False)
    assert r.cameras == CAMERAS and len(r.classes) == 10
    order = [exported["nus"]["cameras"].index(ch) for ch in CAMERAS]
    key = exported["splits"]["val"][1]
    a, b = exported["samples"][key], r.load(key)
    np.testing.assert_allclose(b.lidar2cam, a.lidar2cam[order], atol=1e-9)
    names = [r.classes[i] for i in b.boxes.label]
    assert names == [str(c) for c in np.array(["car", "truck", "pedestrian", "bicycle",
                                                "traffic_cone", "barrier"])[a.boxes.label]]


def test_channel_assignment_by_azimuth():
    assert assign_channels([0, 60, 120, 180, 240, 300]) == [
        "CAM_FRONT", "CAM_FRONT_LEFT", "CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT",
        "CAM_FRONT_RIGHT"]
    assert assign_channels([0, 180]) == ["CAM_FRONT", "CAM_BACK"]
    with pytest.raises(ValueError, match="6 cameras"):
        assign_channels(list(range(7)))


def test_nuscenes_lidar2cam_includes_ego_motion(exported, tmp_path):
    """Moving the ego pose of one camera's timestamp must move that camera's lidar2cam by
    exactly the ego motion (mmdet3d's lidar -> ego -> global -> ego(cam) -> cam chain)."""
    root = copy_of(exported["base"] / "nuscenes", tmp_path / "nus")
    key = exported["splits"]["train"][1]
    cams = exported["nus"]["cameras"]
    tables = root / "v1.0-mini"
    sd = json.loads((tables / "sample_data.json").read_text())
    rec = next(x for x in sd if x["sample_token"] == key and "CAM_FRONT/" in x["filename"])
    poses = json.loads((tables / "ego_pose.json").read_text())
    pose = next(p for p in poses if p["token"] == rec["ego_pose_token"])
    from fusionlab.data.realdata import matrix_to_quat
    from fusionlab.data.realdata import pose as to_matrix

    E = to_matrix(pose["rotation"], pose["translation"])
    delta = rigid(rot_z_deg(2.0), [1.0, 0.3, 0.0])  # ego motion in the ego frame
    E2 = E @ delta
    pose["rotation"], pose["translation"] = matrix_to_quat(E2[:3, :3]), list(E2[:3, 3])
    (tables / "ego_pose.json").write_text(json.dumps(poses))
    b = nus_reader(root, cameras=cams).load(key)
    a = exported["samples"][key]
    c = cams.index("CAM_FRONT")
    T = rigid(None, LIDAR_TRANSLATION)
    expect = a.lidar2cam[c] @ inv_rigid(T) @ inv_rigid(delta) @ T
    np.testing.assert_allclose(b.lidar2cam[c], expect, atol=1e-9)
    assert np.abs(b.lidar2cam[c] - a.lidar2cam[c]).max() > 0.1
    others = [i for i in range(len(cams)) if i != c]
    np.testing.assert_allclose(b.lidar2cam[others], a.lidar2cam[others], atol=1e-9)


def test_nuscenes_index_cache_skips_devkit_and_json(exported, tmp_path, monkeypatch):
    root = exported["base"] / "nuscenes"
    cams = exported["nus"]["cameras"]
    first = nus_reader(root, cameras=cams, index_dir=tmp_path / "idx")
    keys = first.keys("train")
    assert first._nusc is not None and len(list((tmp_path / "idx").glob("*.npz"))) == 1
    blob = pickle.dumps(first)
    assert pickle.loads(blob)._nusc is None  # the devkit never travels to workers

    def no_devkit(self):
        raise AssertionError("devkit (JSON parsing) used although the index is cached")

    monkeypatch.setattr(NuScenesReader, "devkit", no_devkit)
    monkeypatch.setattr(json, "load", lambda *a, **k: (_ for _ in ()).throw(AssertionError))
    second = nus_reader(root, cameras=cams, index_dir=tmp_path / "idx")
    assert second.fingerprint() == first.fingerprint()
    assert second.keys("train") == keys
    np.testing.assert_array_equal(second.load(keys[0]).sweeps[0].points,
                                  exported["samples"][keys[0]].sweeps[0].points)
    worker = pickle.loads(pickle.dumps(second))
    assert worker.load(keys[1]).key == keys[1]


def test_nuscenes_index_is_never_unpickled(exported, tmp_path):
    """The index lives in a shared cache folder: a planted pickle in its place is not loaded."""
    root = exported["base"] / "nuscenes"
    cams = exported["nus"]["cameras"]
    first = nus_reader(root, cameras=cams, index_dir=tmp_path / "idx")
    keys = first.keys("val")
    (path,) = (tmp_path / "idx").glob("*.npz")
    np.savez(path, tokens=np.array([object()], dtype=object))  # needs pickle to load
    with pytest.warns(RuntimeWarning, match=f"unreadable file {path}"):
        again = nus_reader(root, cameras=cams, index_dir=tmp_path / "idx")
        assert again.keys("val") == keys
    np.testing.assert_array_equal(again.load(keys[0]).K, first.load(keys[0]).K)


def test_fingerprint_follows_config_and_files(exported, tmp_path):
    root = copy_of(exported["base"] / "nuscenes", tmp_path / "nus")
    cams = exported["nus"]["cameras"]
    fp = nus_reader(root, cameras=cams).fingerprint()
    assert nus_reader(root, cameras=cams).fingerprint() == fp
    assert nus_reader(root, cameras=cams, num_sweeps=1).fingerprint() != fp
    assert nus_reader(root, cameras=cams, image_scale=0.5).fingerprint() != fp
    p = root / "v1.0-mini" / "sample.json"
    p.write_text(p.read_text() + " ")
    assert nus_reader(root, cameras=cams).fingerprint() != fp


def test_sample_cache_stores_reader_samples(exported, tmp_path, monkeypatch):
    from fusionlab.data.cache import SampleCache

    r = nus_reader(exported["base"] / "nuscenes", cameras=exported["nus"]["cameras"])
    cache = SampleCache(r, tmp_path / "cache")
    key = exported["splits"]["val"][0]
    a = cache.get(key)
    monkeypatch.setattr(r, "load", lambda k: (_ for _ in ()).throw(AssertionError("re-read")))
    b = SampleCache(r, tmp_path / "cache").get(key)
    np.testing.assert_array_equal(a.images, b.images)
    np.testing.assert_array_equal(a.sweeps[2].points, b.sweeps[2].points)
    assert (tmp_path / "cache" / r.fingerprint() / "reader.json").is_file()


def test_nuscenes_missing_paths_name_what_was_expected(exported, tmp_path):
    with pytest.raises(FileNotFoundError, match="nuScenes root.*nowhere"):
        NuScenesReader(tmp_path / "nowhere", version="v1.0-mini")
    root = copy_of(exported["base"] / "nuscenes", tmp_path / "nus")
    with pytest.raises(FileNotFoundError, match="version folder 'v1.0-trainval'.*v1.0-mini"):
        NuScenesReader(root, version="v1.0-trainval")
    (root / "v1.0-mini" / "sample_data.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"table sample_data\.json"):
        nus_reader(root)
    root2 = copy_of(exported["base"] / "nuscenes", tmp_path / "nus2")
    victim = sorted((root2 / "sweeps" / "LIDAR_TOP").glob("*.pcd.bin"))[0]
    victim.unlink()
    with pytest.raises(FileNotFoundError, match=victim.name):
        nus_reader(root2, cameras=exported["nus"]["cameras"]).keys("train")
    root3 = copy_of(exported["base"] / "nuscenes", tmp_path / "nus3")
    jpg = sorted((root3 / "samples" / "CAM_BACK").glob("*.jpg"))[0]
    jpg.unlink()
    with pytest.raises(FileNotFoundError, match="CAM_BACK image"):
        nus_reader(root3, cameras=exported["nus"]["cameras"]).keys("train")


@pytest.mark.parametrize("damage", ["truncated", "empty"])
def test_nuscenes_bad_lidar_file_skipped_or_refused(exported, tmp_path, damage):
    root = copy_of(exported["base"] / "nuscenes", tmp_path / "nus")
    cams = exported["nus"]["cameras"]
    bad = exported["splits"]["train"][1]
    sd = json.loads((root / "v1.0-mini" / "sample_data.json").read_text())
    rec = next(x for x in sd if x["sample_token"] == bad and x["is_key_frame"]
               and x["filename"].endswith(".pcd.bin"))
    path = root / rec["filename"]
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2 + 7] if damage == "truncated" else b"")
    why = "truncated" if damage == "truncated" else "no LiDAR points"
    with pytest.warns(UserWarning, match=f"{bad}: {why}"):
        keys = nus_reader(root, cameras=cams).keys("train")
    assert bad not in keys and len(keys) == 2
    strict = nus_reader(root, cameras=cams, on_bad_sample="raise")
    with pytest.raises(BadSampleError, match=f"{bad}: {why}"):
        strict.keys("train")
    with pytest.raises(BadSampleError, match=bad):
        strict.load(bad)
    assert strict.keys("val") == exported["splits"]["val"]


# ---------------------------------------------------------------------------------------------
# KITTI


def kitti_sort(points: np.ndarray) -> np.ndarray:
    return points[np.lexsort((points[:, 2], points[:, 1], points[:, 0]))]


def test_kitti_round_trip(exported, synth):
    root = exported["base"] / "kitti"
    man = exported["kitti"]
    r = KittiReader(root, num_rings=32)
    ids = r.keys("train") + r.keys("val")
    assert r.keys("train") == ["000000", "000001", "000002"]
    assert [man["keys"][i] for i in ids] == exported["splits"]["train"] + exported["splits"]["val"]
    c = man["camera"]
    n_boxes = 0
    for fid in ids:
        a = exported["samples"][man["keys"][fid]]
        b = r.load(fid)
        assert b.key == fid and len(b.sweeps) == 1 and b.num_cameras == 1
        pa, pb = kitti_sort(a.sweeps[0].points), kitti_sort(b.sweeps[0].points)
        np.testing.assert_array_equal(pb[:, :4], pa[:, :4])
        np.testing.assert_array_equal(pb[:, 4], pa[:, 4])  # rings recovered, 0 = top
        np.testing.assert_array_equal(b.images[0], a.images[c])  # PNG: lossless
        np.testing.assert_allclose(b.K[0], a.K[c], atol=1e-9)
        np.testing.assert_allclose(b.lidar2cam[0], a.lidar2cam[c], atol=1e-9)
        # boxes: those the camera sees, of the classes KITTI has
        names = [synth.classes[i] for i in a.boxes.label]
        seen = [m for m in range(len(a.boxes))
                if kitti_bbox(box_corners(a.boxes.center[m], a.boxes.size[m], a.boxes.yaw[m]),
                              a.K[c], a.lidar2cam[c], a.images.shape[1:3]) is not None]
        kept = [m for m in seen if KITTI_TYPE.get(names[m]) in r.classes]
        assert len(b.boxes) == len(kept)
        for i, m in enumerate(kept):
            np.testing.assert_allclose(b.boxes.center[i], a.boxes.center[m], atol=1e-9)
            np.testing.assert_allclose(b.boxes.size[i], a.boxes.size[m], atol=1e-9)
            assert abs(np.angle(np.exp(1j * (b.boxes.yaw[i] - a.boxes.yaw[m])))) < 1e-9
            assert r.classes[b.boxes.label[i]] == KITTI_TYPE[names[m]]
            assert 0 <= b.boxes.num_pts[i] <= a.boxes.num_pts[m]  # keyframe only vs all sweeps
        assert np.isnan(b.boxes.velocity).all()
        ann = r.eval_annotations(fid)
        assert (ann["name"] == "DontCare").sum() == len(seen) - len(kept)
        n_boxes += len(kept)
    assert n_boxes > 5


def test_kitti_calibration_and_label_by_hand(tmp_path):
    """A hand-made frame in the usual KITTI convention (cam x = -y_velo, y = -z, z = x)."""
    d = tmp_path / "training"
    for f in ("velodyne", "image_2", "calib", "label_2"):
        (d / f).mkdir(parents=True)
    (tmp_path / "ImageSets").mkdir()
    (tmp_path / "ImageSets" / "train.txt").write_text("7\n")
    (tmp_path / "ImageSets" / "val.txt").write_text("")
    K = np.array([[721.5, 0, 609.6], [0, 721.5, 172.9], [0, 0, 1.0]])
    t2 = np.array([0.06, 0.0, 0.003])
    P2 = np.hstack([K, (K @ t2)[:, None]])
    R0 = np.eye(3)
    tr = np.array([[0, -1, 0, 0.0], [0, 0, -1, -0.08], [1, 0, 0, -0.27]])
    fmt = lambda m: " ".join(f"{v:.12e}" for v in np.ravel(m))  # noqa: E731
    (d / "calib" / "000007.txt").write_text(
        f"P0: {fmt(np.hstack([K, np.zeros((3, 1))]))}\nP1: {fmt(P2)}\nP2: {fmt(P2)}\n"
        f"P3: {fmt(P2)}\nR0_rect: {fmt(R0)}\nTr_velo_to_cam: {fmt(tr)}\n"
        f"Tr_imu_to_velo: {fmt(np.eye(4)[:3])}\n")
    (d / "label_2" / "000007.txt").write_text(
        "Car 0.00 0 -1.57 600.0 150.0 700.0 250.0 1.50 1.60 4.00 1.00 1.58 10.00 0.00\n"
        "Van 0.00 0 0.00 0 0 10 10 2.0 2.0 5.0 -3.0 1.6 20.0 1.0\n"
        "DontCare -1 -1 -10 500.0 140.0 520.0 160.0 -1 -1 -1 -1000 -1000 -1000 -10\n")
    pts = np.array([[10.27, -1.0, -0.9, 0.5], [30.0, 5.0, 1.0, 0.1]], np.float32)
    pts.tofile(d / "velodyne" / "000007.bin")
    from PIL import Image

    Image.fromarray(np.full((375, 1242, 3), 90, np.uint8)).save(d / "image_2" / "000007.png")
    r = KittiReader(tmp_path, image_size=[376, 1248], ring_from="elevation", num_rings=2)
    s = r.load("000007")
    assert s.images.shape == (1, 376, 1248, 3) and s.images[0, 375].max() == 0  # padded
    full = np.eye(4)
    full[:3] = P2 @ np.vstack([np.hstack([R0, np.zeros((3, 1))]), [0, 0, 0, 1]]) @ \
        np.vstack([tr, [0, 0, 0, 1]])
    np.testing.assert_allclose(s.lidar2img[0][:3], full[:3], atol=1e-9)
    np.testing.assert_allclose(s.K[0], K)
    np.testing.assert_allclose(s.lidar2cam[0][:3, 3], tr[:, 3] + t2, atol=1e-12)
    # Car: bottom centre (1, 1.58, 10) in camera 0, h 1.5 -> centre (1, 0.83, 10) in camera 0
    # -> velo x = z + 0.27, y = -x, z = -(y + 0.08); ry = 0 -> heading camera +x = velo -y
    assert len(s.boxes) == 1 and r.classes[s.boxes.label[0]] == "Car"
    np.testing.assert_allclose(s.boxes.center[0], [10.27, -1.0, -0.91], atol=1e-9)
    np.testing.assert_allclose(s.boxes.size[0], [4.0, 1.6, 1.5])
    np.testing.assert_allclose(s.boxes.yaw[0], -np.pi / 2, atol=1e-12)
    assert s.boxes.num_pts[0] == 1
    ann = r.eval_annotations("000007")
    assert list(ann["name"]) == ["Car", "Van", "DontCare"]
    np.testing.assert_allclose(ann["dimensions"][0], [4.0, 1.5, 1.6])
    assert s.sweeps[0].points.shape == (2, 5)
    np.testing.assert_array_equal(s.sweeps[0].points[:, 4], [1, 0])  # higher point: ring 0


def hdl64_scan(seed=0):
    """An HDL-64E-like scan stored laser by laser (top first), clockwise from the front, each
    laser with its own azimuth offset, 20 % of the returns missing."""
    rng = np.random.default_rng(seed)
    elev = np.radians(np.concatenate([np.linspace(2, -8.33, 32), np.linspace(-8.83, -24.33, 32)]))
    pts, ring = [], []
    for k, e in enumerate(elev):
        az = rng.uniform(-0.03, 0.03) - np.linspace(0, 2 * np.pi, 1000, endpoint=False)
        az = az[rng.random(1000) > 0.2]
        r = rng.uniform(3, 60, len(az))
        pts.append(np.stack([r * np.cos(e) * np.cos(az), r * np.cos(e) * np.sin(az),
                             r * np.sin(e), np.zeros_like(r)], 1))
        ring.append(np.full(len(az), k))
    return np.concatenate(pts).astype(np.float32), np.concatenate(ring)


def test_kitti_rings_from_scan_order_and_elevation(tmp_path):
    pts, ring = hdl64_scan()
    rec, n = rings_from_scan_order(pts[:, :3])
    assert n == 64
    (tmp_path / "ImageSets").mkdir()
    r = KittiReader(tmp_path)
    got = r.rings(pts)
    assert (got == ring).mean() > 0.99
    shuffled = np.random.default_rng(1).permutation(len(pts))
    assert rings_from_scan_order(pts[shuffled, :3])[1] != 64  # order lost ...
    np.testing.assert_array_equal(r.rings(pts[shuffled]), ring[shuffled])  # ... elevation
    with pytest.raises(BadSampleError, match="scan order gives"):
        KittiReader(tmp_path, ring_from="scan_order").rings(pts[shuffled], "frame x")


def test_kitti_missing_paths_and_bad_scans(exported, tmp_path):
    with pytest.raises(FileNotFoundError, match="KITTI root"):
        KittiReader(tmp_path / "nowhere")
    root = copy_of(exported["base"] / "kitti", tmp_path / "k")
    (root / "ImageSets" / "val.txt").unlink()
    with pytest.raises(FileNotFoundError, match=r"split file for 'val'.*val\.txt"):
        KittiReader(root).keys("val")
    with pytest.raises(KeyError, match="not configured"):
        KittiReader(root).keys("trainval")
    (root / "training" / "calib" / "000001.txt").unlink()
    with pytest.raises(FileNotFoundError, match=r"calib file of frame 000001.*000001\.txt"):
        KittiReader(root).keys("train")
    root = copy_of(exported["base"] / "kitti", tmp_path / "k2")
    binf = root / "training" / "velodyne" / "000002.bin"
    binf.write_bytes(binf.read_bytes()[:-6])
    (root / "training" / "velodyne" / "000000.bin").write_bytes(b"")
    with pytest.warns(UserWarning, match=r"000000: no LiDAR points.*\n.*000002: truncated"):
        assert KittiReader(root).keys("train") == ["000001"]
    strict = KittiReader(root, on_bad_sample="raise")
    with pytest.raises(BadSampleError, match="000002"):
        strict.keys("train")
    with pytest.raises(BadSampleError, match="000002: truncated"):
        strict.load("000002")
    assert kitti_mod.read_labels(root / "training" / "label_2" / "000001.txt") is not None
    bad_label = root / "training" / "label_2" / "000003.txt"
    bad_label.write_text("Car 0 0\n")
    with pytest.raises(ValueError, match=r"000003\.txt:1: expected 15 fields"):
        strict.load("000003")


# ---------------------------------------------------------------------------------------------
# the exporter app


def test_export_refuses_foreign_or_existing_folders(synth, tmp_path):
    splits = {"train": synth.keys("train")[:1], "val": synth.keys("val")[:1]}
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "data.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="not empty"):
        export_kitti(synth, splits, tmp_path / "busy", progress=False)
    export_kitti(synth, splits, tmp_path / "k", progress=False)
    with pytest.raises(FileExistsError, match="overwrite=true"):
        export_kitti(synth, splits, tmp_path / "k", progress=False)
    export_kitti(synth, {"train": splits["train"], "val": []}, tmp_path / "k", overwrite=True,
                 progress=False)
    assert KittiReader(tmp_path / "k", num_rings=32).keys("val") == []
    assert (tmp_path / "busy" / "data.txt").read_text() == "mine"


def test_export_cli_kitti(tmp_path):
    out = tmp_path / "kitti"
    cmd = [sys.executable, "-m", "fusionlab.export", "format=kitti", f"out={out}",
           "data.splits.train=2", "data.splits.val=1", "data.max_samples.train=1",
           "data.reader.image_hw=[32,88]", "data.reader.azimuth_res_deg=3.0", "progress=false",
           f"paths.output_dir={tmp_path / 'outputs'}"]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr[-2000:]
    r = KittiReader(out, num_rings=32)
    assert r.keys("train") == ["000000"] and r.keys("val") == ["000001"]
    man = json.loads((out / "fusionlab_export.json").read_text())
    assert man["keys"] == {"000000": "synthetic-train-000000", "000001": "synthetic-val-000000"}


def test_export_config_composes_for_both_formats(tmp_path):
    from hydra import compose, initialize_config_dir

    from fusionlab import export

    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("export", overrides=[
            "format=nuscenes", f"out={tmp_path / 'nus'}", "data.splits.train=1",
            "data.splits.val=1", "data.reader.image_hw=[32,88]",
            "data.reader.azimuth_res_deg=3.0", "progress=false"])
        man = export.run(cfg)
        assert man["keys"] == {"synthetic-train-000000": "train", "synthetic-val-000000": "val"}
        assert man["cameras"] == ["CAM_FRONT", "CAM_FRONT_LEFT", "CAM_BACK_LEFT", "CAM_BACK",
                                  "CAM_BACK_RIGHT", "CAM_FRONT_RIGHT"]
        r = nus_reader(tmp_path / "nus", cameras=man["cameras"])
        assert r.keys("val") == ["synthetic-val-000000"]
        for data in ("nuscenes", "kitti"):
            cfg = compose("config", overrides=[f"data={data}", "data.root=/somewhere"])
            assert set(cfg.data) >= {"name", "classes", "bev_range", "z_range", "eval",
                                     "max_samples", "num_workers", "reader", "root"}
            assert cfg.data.reader.root == "/somewhere"
        with pytest.raises(ValueError, match="format must be"):
            export.run(compose("export", overrides=["format=waymo", f"out={tmp_path}/w"]))
