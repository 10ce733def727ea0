"""The synthetic dataset: determinism, the Sample contract, LiDAR geometry, camera agreement."""

from __future__ import annotations

import dataclasses
import hashlib
import math
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Polygon

from fusionlab.data.reader import Reader
from fusionlab.data.sample import RING
from fusionlab.data.synthetic import (
    CLASSES,
    RING_BIN_HI,
    RING_BIN_LO,
    SyntheticReader,
    WorldParams,
)
from fusionlab.eval.geometry import bev_corners
from fusionlab.viz import project_points

REPO = Path(__file__).resolve().parent.parent
KEYS = [f"synthetic-val-{i:06d}" for i in range(3)]
ATTRIBUTES = {
    "car": {"vehicle.moving", "vehicle.parked"},
    "truck": {"vehicle.moving", "vehicle.parked"},
    "pedestrian": {"pedestrian.moving", "pedestrian.standing"},
    "bicycle": {"cycle.with_rider", "cycle.without_rider"},
    "traffic_cone": {""},
    "barrier": {""},
}


FIRST_WORLD = {
    "bev_range": [-32, -32, 32, 32], "road_reach": 32.0, "lookalike_parts": 0.0,
    "num_cameras": 4, "camera_hfov_deg": 100.0,
}
"""The first world's values where the calibrated defaults differ (docs/world.md): the world of
every record made before the calibration."""


@pytest.fixture(scope="module")
def reader():
    return SyntheticReader()


@pytest.fixture(scope="module")
def renders(reader):
    return [reader.render(k) for k in KEYS]


@pytest.fixture(scope="module")
def first_renders():
    first = SyntheticReader(**FIRST_WORLD)
    return [first.render(k) for k in KEYS]


def arrays(sample) -> list[np.ndarray]:
    out = [sample.images, sample.K, sample.lidar2cam]
    for sw in sample.sweeps:
        out += [sw.points, sw.sensor2key, np.array(sw.dt)]
    b = sample.boxes
    return out + [b.center, b.size, b.yaw, b.velocity, b.label, b.attribute, b.num_pts]


CALIBRATION_DECIMALS = 12
"""The calibration matrices are products of rotations whose near-zero entries depend on the BLAS
kernel (OpenBLAS's AVX2 and AVX-512 kernels give 1e-17 or 0 in lidar2cam of a pitched camera):
they are hashed rounded to this many decimals; every other array bit for bit."""


def digest(sample) -> str:
    h = hashlib.sha256()
    calibration = {id(sample.K), id(sample.lidar2cam), *(id(sw.sensor2key) for sw in sample.sweeps)}
    for a in arrays(sample):
        if id(a) in calibration:
            a = np.round(a, CALIBRATION_DECIMALS) + 0.0  # + 0.0: -0.0 hashes as 0.0
        h.update(str(a.dtype).encode() + str(a.shape).encode() + np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def render_digest(render) -> str:
    """``digest`` of the sample plus every owner map the generator returns with it."""
    h = hashlib.sha256(digest(render.sample).encode())
    for a in [*render.point_owner, render.cam_owner, render.cam_depth, render.owner_box]:
        h.update(str(a.dtype).encode() + str(a.shape).encode() + np.ascontiguousarray(a).tobytes())
    h.update(repr(render.owner_kind).encode())
    return h.hexdigest()


# A handful of samples of the default (calibrated) world, of the first world and of two others
# built on the first (more cameras and objects, no look-alikes; few cameras at set yaws and
# pitch, no noise, fewer classes), as generated at GENERATOR_VERSION 4. Any change to
# generation changes these: bump GENERATOR_VERSION then (the cache keys on it) and record the
# new digests. Recorded with numpy 1.26 on x86-64, the same
# under OpenBLAS's AVX2 (Haswell, Zen) and AVX-512 (SkylakeX, SapphireRapids) kernels
# (OPENBLAS_CORETYPE) once the calibration is rounded (``digest``); another numpy may round some
# float differently.
GOLDEN_WORLDS = {
    "default": ({}, KEYS),
    "first": (FIRST_WORLD, KEYS),
    "six_cameras": (
        {**FIRST_WORLD, "num_cameras": 6, "density": 2.0, "lookalikes": 0, "seed": 3},
        ["synthetic-train-000001"],
    ),
    "three_cameras": (
        {
            **FIRST_WORLD, "seed": 7, "num_sweeps": 2, "sweep_interval": 0.3, "range_noise": 0.0,
            "image_noise": 0.0, "num_cameras": 3, "camera_yaws_deg": [10.0, 100.0, 200.0],
            "camera_pitch_deg": 4.0, "image_hw": [40, 120], "azimuth_res_deg": 1.0,
            "density": 0.4, "lookalikes": 3.0, "elevation_jitter_deg": 0.0,
            "classes": ["car", "pedestrian", "barrier"],
        },
        ["synthetic-val-000007"],
    ),
}
GOLDEN_DIGESTS = {
    ("default", "synthetic-val-000000"):
        "bdbdca79de73e96029e0010e5d6e2792756a232c72cb6e1b02e513de1ac47ff2",
    ("default", "synthetic-val-000001"):
        "d02c62ae2f7a859c77716090e037865e80495e74168958193edea19b97371da9",
    ("default", "synthetic-val-000002"):
        "5fa3febd5a7009420f38644476c290c96e19e90e9ebbbcaafcf7d8c580aff38a",
    ("first", "synthetic-val-000000"):
        "1bef7f1674e029806f68eaa84b7081913cf3b17e699643263bee92a6c0da6d6e",
    ("first", "synthetic-val-000001"):
        "fc44252cdb77f381f7b013d1a44c992ed5a364714053fa33fe0eaca253a82cae",
    ("first", "synthetic-val-000002"):
        "c1a44dcd1a2cb6f421b25db521b7a9bba6ab8ba6bbc7e3c280d5858fdf975fee",
    ("six_cameras", "synthetic-train-000001"):
        "74a1fadef74725be040a6b8bd3bc762b02266fcf13065d3fcf2eac95529b3f94",
    ("three_cameras", "synthetic-val-000007"):
        "eadec21c6c86210172e472f7a861ca5bd4ceebd04e3a1e8e899d6773e1731eaf",
}


def test_samples_hash_as_recorded(renders, first_renders):
    got = {("default", r.sample.key): render_digest(r) for r in renders}
    got.update({("first", r.sample.key): render_digest(r) for r in first_renders})
    for name, (kwargs, keys) in GOLDEN_WORLDS.items():
        if name not in ("default", "first"):
            reader = SyntheticReader(**kwargs)
            got.update({(name, k): render_digest(reader.render(k)) for k in keys})
    assert set(got) == set(GOLDEN_DIGESTS)
    changed = sorted(k for k in GOLDEN_DIGESTS if got[k] != GOLDEN_DIGESTS[k])
    assert not changed, f"generated samples changed: {changed}"
    # The cache keys of the default and the first world (version and parameters), so cached
    # samples stay valid; the first's also says that fields added since, at their off values,
    # hash as before they existed.
    assert SyntheticReader().fingerprint() == "synthetic-7f2177d8752328e1"
    assert SyntheticReader(**FIRST_WORLD).fingerprint() == "synthetic-a949db211414021b"


def test_same_key_gives_identical_arrays_other_keys_differ(reader, renders):
    again = SyntheticReader().load(KEYS[0])
    first = renders[0].sample
    assert len(arrays(first)) == len(arrays(again))
    for a, b in zip(arrays(first), arrays(again)):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    other = renders[1].sample
    assert not np.array_equal(first.images, other.images)
    assert not np.array_equal(first.boxes.center[:3], other.boxes.center[:3])
    assert (
        reader.load("synthetic-train-000000").boxes.center.tolist() != first.boxes.center.tolist()
    )
    # A fresh process (no caches, other hash seeds) rebuilds the same bits.
    tests = str(REPO / "tests")
    code = (
        f"import sys; sys.path.insert(0, {tests!r}); from test_synthetic import digest; "
        "from fusionlab.data.synthetic import SyntheticReader; "
        f"print(digest(SyntheticReader().load({KEYS[0]!r})))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=REPO,
        env={"PYTHONHASHSEED": "123", "OMP_NUM_THREADS": "1", "PATH": ""},
        check=True,
    )
    assert out.stdout.strip() == digest(first)
    # A different world seed gives a different world for the same key.
    assert not np.array_equal(SyntheticReader(seed=1).load(KEYS[0]).images, first.images)


def test_sample_follows_the_contract(reader, renders):
    assert isinstance(reader, Reader)
    assert reader.classes == list(CLASSES)
    assert reader.keys("train")[17] == "synthetic-train-000017"
    assert len(reader.keys("train")) == 1600 and len(reader.keys("val")) == 800
    with pytest.raises(ValueError, match="no split 'test'"):
        reader.keys("test")
    with pytest.raises(KeyError, match="not a synthetic sample key"):
        reader.load("nuscenes-123")
    for r in renders:
        s = r.sample
        assert s.images.shape == (6, 96, 256, 3) and s.images.dtype == np.uint8
        assert s.K.shape == (6, 3, 3) and s.lidar2cam.shape == (6, 4, 4) and s.K.dtype == np.float64
        assert [sw.dt for sw in s.sweeps] == [0.0, 0.225, 0.45]
        assert np.array_equal(s.sweeps[0].sensor2key, np.eye(4))
        for sw in s.sweeps:
            assert (
                sw.points.dtype == np.float32 and sw.points.shape[1] == 5 and len(sw.points) > 5000
            )
            assert sw.sensor2key.shape == (4, 4) and sw.sensor2key.dtype == np.float64
        b = s.boxes
        assert 8 <= len(b) <= 60
        assert b.label.dtype == np.int64 and b.num_pts.dtype == np.int64
        assert np.all((b.center[:, :2] > -48) & (b.center[:, :2] < 48))
        assert np.allclose(b.center[:, 2] - b.size[:, 2] / 2, -1.84)  # standing on the ground
        assert np.all(b.center[:, 2] + b.size[:, 2] / 2 < 3)
        assert np.all(np.abs(b.yaw) <= np.pi)
        for label, attr, vel in zip(b.label, b.attribute, b.velocity):
            cls = CLASSES[label]
            assert attr in ATTRIBUTES[cls], (cls, attr)
            speed = np.hypot(*vel)
            if attr in ("vehicle.moving", "pedestrian.moving"):
                assert speed > 0.5
            if attr in ("vehicle.parked", "pedestrian.standing", "cycle.without_rider", ""):
                assert speed == 0
    # Over a few scenes every class and both states of the vehicles occur.
    labels = np.concatenate([r.sample.boxes.label for r in renders])
    attrs = set(np.concatenate([r.sample.boxes.attribute for r in renders]))
    assert {"car", "pedestrian"} <= {CLASSES[i] for i in labels}
    assert {"vehicle.moving", "vehicle.parked"} <= attrs


def test_ring_elevations_fall_in_their_spec_bins(renders):
    # docs/recipe.md §4.2, written out independently of the generator.
    b = [0.1862]
    for _ in range(30):
        b.append(b[-1] - 0.023275)
    b.append(-0.5353)
    b = np.array(b)
    assert np.allclose(RING_BIN_LO, b - 0.012)
    assert np.allclose(RING_BIN_HI[1:], b[:-1] - 0.012)
    for r in renders:
        for sw in r.sample.sweeps:
            p = sw.points.astype(np.float64)
            theta = np.arcsin(p[:, 2] / np.linalg.norm(p[:, :3], axis=1))
            ring = p[:, RING].astype(np.int64)
            assert np.array_equal(ring, p[:, RING])
            assert set(np.unique(ring)) <= set(range(32)) and len(np.unique(ring)) >= 28
            for k in (1, 31):
                assert (
                    (ring == k) & (theta > b[k] - 0.012) & (theta < b[k - 1] - 0.012)
                ).sum() == (ring == k).sum()
            assert np.all((theta > RING_BIN_LO[ring]) & (theta < RING_BIN_HI[ring]))


def test_lidar_hits_project_onto_the_hit_objects_pixels(renders):
    exact = total = 0
    for r in renders:
        s = r.sample
        H, W = s.images.shape[1:3]
        pts = s.sweeps[0].points[:, :3].astype(np.float64)  # keyframe: sensor frame = LiDAR frame
        owner = r.point_owner[0]
        labelled = (owner >= 0) & (r.owner_box[np.maximum(owner, 0)] >= 0)
        for c in range(s.num_cameras):
            uv, _, inside = project_points(pts, s.lidar2img[c], (H, W))
            sel = inside & labelled
            ij = np.rint(uv[sel][:, ::-1]).astype(np.int64)
            own = owner[sel]
            centre = -s.lidar2cam[c, :3, :3].T @ s.lidar2cam[c, :3, 3]
            dist = np.linalg.norm(pts[sel] - centre, axis=1)
            hit = r.cam_owner[c][ij[:, 0], ij[:, 1]] == own
            near = np.zeros(len(own), bool)  # a silhouette pixel next door
            hidden = np.zeros(len(own), bool)  # parallax: something nearer covers it in this camera
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    ii, jj = np.clip(ij[:, 0] + dy, 0, H - 1), np.clip(ij[:, 1] + dx, 0, W - 1)
                    near |= r.cam_owner[c][ii, jj] == own
                    hidden |= r.cam_depth[c][ii, jj] < dist - 0.1
            assert np.all(hit | near | hidden)
            exact += hit.sum()
            total += len(own)
    assert total > 3000 and exact / total > 0.85
    # A wrong calibration breaks the agreement (the test can fail).
    r = renders[0]
    s = r.sample
    shifted = s.lidar2img[0].copy()
    shifted[:3, 3] += s.K[0] @ np.array([0.0, 1.0, 0.0])  # camera moved 1 m
    pts = s.sweeps[0].points[:, :3]
    own = r.point_owner[0]
    uv, _, inside = project_points(pts, shifted, s.images.shape[1:3])
    sel = inside & (own >= 0)
    ij = np.rint(uv[sel][:, ::-1]).astype(np.int64)
    assert (r.cam_owner[0][ij[:, 0], ij[:, 1]] == own[sel]).mean() < exact / total - 0.2


def test_num_pts_counts_the_points_hitting_each_box(renders):
    for r in renders:
        b = r.sample.boxes
        owners = np.concatenate(r.point_owner)
        box_of = r.owner_box[owners[owners >= 0]]
        assert np.array_equal(b.num_pts, np.bincount(box_of[box_of >= 0], minlength=len(b)))
        assert (b.num_pts > 0).mean() > 0.6
        # ... and those points lie inside their box (in the keyframe frame, for still objects).
        pts = r.sample.sweeps[0].points
        own = r.point_owner[0]
        for i in np.nonzero((b.num_pts > 20) & (np.hypot(*b.velocity.T) == 0))[0][:5]:
            p = pts[(own >= 0) & (r.owner_box[np.maximum(own, 0)] == i)][:, :3]
            assert np.all(_inside(p, b.center[i], b.size[i], b.yaw[i]))


def _inside(p, center, size, yaw, tol=0.1):
    d = p - center
    lx = np.cos(yaw) * d[:, 0] + np.sin(yaw) * d[:, 1]
    ly = -np.sin(yaw) * d[:, 0] + np.cos(yaw) * d[:, 1]
    return (
        (np.abs(lx) <= size[0] / 2 + tol)
        & (np.abs(ly) <= size[1] / 2 + tol)
        & (np.abs(d[:, 2]) <= size[2] / 2 + tol)
    )


def test_moving_objects_and_ego_move_between_sweeps(renders):
    in_back = in_key = total = 0
    for r in renders:
        s = r.sample
        b = s.boxes
        last = s.sweeps[-1]
        own = r.point_owner[-1]
        xyz = (
            last.points[:, :3].astype(np.float64) @ last.sensor2key[:3, :3].T
            + last.sensor2key[:3, 3]
        )
        for i in np.nonzero(np.hypot(*b.velocity.T) > 3)[0]:
            p = xyz[(own >= 0) & (r.owner_box[np.maximum(own, 0)] == i)]
            # The earlier sweep saw the object where it was dt seconds before: centre - v dt.
            back = b.center[i].copy()
            back[:2] -= b.velocity[i] * last.dt
            in_back += _inside(p, back, b.size[i], b.yaw[i]).sum()
            in_key += _inside(p, b.center[i], b.size[i], b.yaw[i]).sum()
            total += len(p)
    assert total > 100 and in_back == total and in_key < 0.9 * total
    shifts = [np.linalg.norm(r.sample.sweeps[-1].sensor2key[:2, 3]) for r in renders]
    assert max(shifts) > 0.5  # the ego drove ~v * 0.45 s


def test_walking_pedestrians_move_between_sweeps(first_renders):
    """Slow movers too (pedestrian velocity went unlearned: docs/history.md): the centroid of a walking
    pedestrian's points in the key sweep sits v * 0.45 s (0.3-0.8 m) ahead of the earliest's (the
    first world's keys, where the walkers are near and unoccluded enough to show it)."""
    ped = CLASSES.index("pedestrian")
    errors = []
    for r in first_renders:
        s = r.sample
        b = s.boxes
        key, last = s.sweeps[0], s.sweeps[-1]
        xyz = [sw.points[:, :3].astype(np.float64) @ sw.sensor2key[:3, :3].T + sw.sensor2key[:3, 3]
               for sw in (key, last)]
        owners = [r.point_owner[0], r.point_owner[-1]]
        for i in np.nonzero((b.label == ped) & (np.hypot(*b.velocity.T) > 0.5))[0]:
            mine = [p[(o >= 0) & (r.owner_box[np.maximum(o, 0)] == i)] for p, o in zip(xyz, owners)]
            if min(len(m) for m in mine) > 5:
                moved = mine[0][:, :2].mean(0) - mine[1][:, :2].mean(0)
                errors.append(np.linalg.norm(moved - b.velocity[i] * (last.dt - key.dt)))
    assert len(errors) >= 3 and np.median(errors) < 0.1, errors


def test_boxes_do_not_overlap_and_the_cameras_see_all_of_them(renders):
    for r in renders:
        s = r.sample
        polys = [
            Polygon(c)
            for c in bev_corners(
                np.hstack([s.boxes.center[:, :2], s.boxes.size[:, :2], s.boxes.yaw[:, None]])
            )
        ]
        for i in range(len(polys)):
            for j in range(i + 1, len(polys)):
                assert polys[i].intersection(polys[j]).area < 1e-6
        # The cameras cover the detection area: box centres beyond the ego's corners project
        # into some image (whether something nearer hides them is another matter).
        seen = np.zeros(len(s.boxes), bool)
        for c in range(s.num_cameras):
            seen |= project_points(s.boxes.center, s.lidar2img[c], s.images.shape[1:3])[2]
        far = np.hypot(*s.boxes.center[:, :2].T) > 6
        assert seen[far].all()


def test_far_small_objects_get_few_points_but_stay_visible_and_lookalikes_exist(renders):
    near, far = [], []
    visible_far = 0
    lookalike_pts = 0
    for r in renders:
        b = r.sample.boxes
        d = np.hypot(*b.center[:, :2].T)
        cam_pixels = np.bincount(
            np.maximum(r.cam_owner.ravel(), 0) * (r.cam_owner.ravel() >= 0),
            minlength=len(r.owner_box),
        )
        box_pixels = np.zeros(len(b), np.int64)
        for o, bi in enumerate(r.owner_box):
            if bi >= 0:
                box_pixels[bi] = cam_pixels[o]
        small = np.isin(
            b.label,
            [CLASSES.index("pedestrian"), CLASSES.index("traffic_cone"), CLASSES.index("bicycle")],
        )
        near += list(b.num_pts[small & (d < 12)])
        far += list(b.num_pts[small & (d > 22)])
        visible_far += int(((d > 22) & (box_pixels > 0)).sum())
        owners = np.concatenate(r.point_owner)
        look = [o for o, k in enumerate(r.owner_kind) if k.startswith("lookalike_")]
        assert all(r.owner_box[o] == -1 for o in look)
        lookalike_pts += int(np.isin(owners, look).sum())
    assert near and far and np.median(far) * 5 < np.median(near)
    assert visible_far > 0 and lookalike_pts > 0


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({"num_cameras": 0}, "data.reader.num_cameras must be >= 1"),
        ({"max_range": -5.0}, "data.reader.max_range must be > 0"),
        ({"splits": {"train": 0, "val": 10}}, "data.splits.train"),
        ({"splits": {}}, "data.splits"),
        ({"image_hw": [0, 256]}, "data.reader.image_hw"),
        ({"azimuth_res_deg": 0}, "data.reader.azimuth_res_deg"),
        ({"classes": ["car", "bus"]}, "data.classes"),
        ({"bev_range": [10, -32, -10, 32]}, "data.bev_range"),
        ({"num_sweeps": 0}, "data.reader.num_sweeps"),
        ({"range_dropout": -0.5}, "data.reader.range_dropout must be >= 0"),
        ({"road_reach": 0}, "data.reader.road_reach must be > 0"),
    ],
)
def test_bad_values_raise_naming_the_key(kwargs, key):
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        SyntheticReader(**kwargs)


def test_unknown_keys_are_refused_naming_the_key():
    with pytest.raises(TypeError, match=r"data\.reader\.max_rnage is not a parameter"):
        SyntheticReader(max_rnage=50.0)


def test_world_params_check_and_normalise_themselves():
    """WorldParams is the one list of world values: it refuses nonsense by itself, stores plain
    floats / ints / tuples whatever the YAML gave, and pickles (DataLoader workers)."""
    with pytest.raises(ValueError, match=r"data\.reader\.lookalikes must be >= 0"):
        WorldParams(lookalikes=-1)
    with pytest.raises(ValueError, match=r"data\.reader\.elevation_jitter_deg must be in"):
        WorldParams(elevation_jitter_deg=1.0)
    p = WorldParams(bev_range=[-32, -32, 32, 32], image_hw=[96, 256], num_cameras=3, max_range=70)
    assert p.bev_range == (-32.0, -32.0, 32.0, 32.0) and type(p.max_range) is float
    assert p.image_hw == (96, 256) and p.camera_yaws_deg == (0.0, 120.0, 240.0)
    assert p.record()["elevation_jitter"] == math.radians(p.elevation_jitter_deg)
    reader = SyntheticReader(bev_range=[-32, -32, 32, 32], num_cameras=3)
    assert reader.params == p and pickle.loads(pickle.dumps(reader)).params == p


def test_the_config_sets_every_world_parameter(compose_cfg):
    """``conf/data/synthetic.yaml`` lists each WorldParams field once, with its default."""
    from omegaconf import OmegaConf

    node = OmegaConf.to_container(compose_cfg().data.reader, resolve=True)
    world = {k: v for k, v in node.items() if k not in ("_target_", "_convert_", "splits")}
    assert list(world) == [f.name for f in dataclasses.fields(WorldParams)]
    assert WorldParams(**world) == WorldParams()


def test_config_builds_the_default_reader_and_rejects_nonsense(compose_cfg):
    from hydra.utils import instantiate

    cfg = compose_cfg()
    assert cfg.data.name == "synthetic" and list(cfg.data.classes) == list(CLASSES)
    reader = instantiate(cfg.data.reader)
    assert reader.fingerprint() == SyntheticReader().fingerprint()
    assert reader.fingerprint() != SyntheticReader(num_sweeps=2).fingerprint()
    with pytest.raises(Exception, match=r"data\.reader\.num_cameras must be >= 1"):
        instantiate(compose_cfg("data.reader.num_cameras=0").data.reader)
    with pytest.raises(Exception, match=r"data\.splits\.val"):
        instantiate(compose_cfg("data.splits.val=0").data.reader)


def test_range_dropout_thins_far_returns_only():
    """More range dropout loses far points (dark, far surfaces), and barely any near ones."""
    def ranges(rd):
        r = SyntheticReader(range_dropout=rd, splits={"train": 2, "val": 1})
        pts = r.load(r.keys("val")[0]).sweeps[0].points
        return np.hypot(pts[:, 0], pts[:, 1])

    low, high = ranges(0.0), ranges(3.0)
    assert (high > 40).sum() < 0.7 * (low > 40).sum()
    assert (high < 10).sum() > 0.95 * (low < 10).sum()


def test_narrow_roadsides_without_parking_place_their_lookalikes():
    """Two keys whose car look-alike had no room between curb and buildings raised
    ``high - low < 0``; they load now (and every other sample keeps its digest above)."""
    reader = SyntheticReader(splits={"train": 2700})
    for key in ("synthetic-train-000519", "synthetic-train-002699"):
        assert len(reader.load(key).boxes) > 0


def test_lookalikes_built_from_class_parts_have_the_class_shape_in_other_paint():
    from fusionlab.data.synthetic.layout import build_scene
    from fusionlab.data.synthetic.params import WorldParams

    def lookalike_parts(params, key):
        scene = build_scene(key, params)
        prims = scene.primitives
        out = {}
        for o, kind in enumerate(scene.owner_kind):
            if kind.startswith("lookalike_"):
                out.setdefault(kind, []).append(int((prims.owner == o).sum()))
        return out

    keys = [f"synthetic-train-{i:06d}" for i in range(6)]
    boxes = [lookalike_parts(WorldParams(lookalike_parts=0.0), k) for k in keys]
    shaped = [lookalike_parts(WorldParams(lookalike_parts=1.0), k) for k in keys]
    assert all(n == 1 for d in boxes for ns in d.values() for n in ns)  # one box each
    cars = [n for d in shaped for n in d.get("lookalike_car", [])]
    assert cars and all(n == 2 for n in cars)  # a car's body and cab
    assert any(n > 2 for d in shaped for n in d.get("lookalike_pedestrian", []))
    with pytest.raises(ValueError, match="data.reader.lookalike_parts"):
        WorldParams(lookalike_parts=1.5)


def test_road_reach_fills_a_wider_range_at_the_same_density_and_far_objects_get_fewer_points():
    """road_reach 48 with a [-48, 48] m range labels objects out to 48 m, about 1.5 times as
    many per scene as the 32 m world (the same content per metre of road), and the LiDAR's
    returns per object keep falling with distance there (the calibrated world against the same
    world at 32 m)."""
    keys = [f"synthetic-train-{i:06d}" for i in range(8)]
    near, far = SyntheticReader(bev_range=[-32, -32, 32, 32], road_reach=32.0), SyntheticReader()
    assert far.params.road_reach == 48.0 and far.params.bev_range == (-48.0, -48.0, 48.0, 48.0)
    assert SyntheticReader(road_reach=32.0).fingerprint() != far.fingerprint()
    n_near = sum(len(near.load(k).boxes) for k in keys)
    dist, pts = [], []
    for k in keys:
        b = far.load(k).boxes
        dist += list(np.hypot(b.center[:, 0], b.center[:, 1]))
        pts += list(b.num_pts)
    dist, pts = np.array(dist), np.array(pts)
    assert 1.35 * n_near < len(dist) < 1.7 * n_near
    beyond = np.abs(np.array([c for k in keys for c in far.load(k).boxes.center[:, 0]])) > 34
    assert beyond.sum() >= 6 * len(keys)  # the road's content reaches past the old range
    bands = [np.median(pts[(dist >= lo) & (dist < hi)]) for lo, hi in ((0, 16), (16, 32), (32, 48))]
    assert bands[0] > bands[1] > bands[2] > 0


def test_the_camera_rig_changes_the_images_only():
    """CAMERA_FIELDS change no LiDAR point and no box (the LiDAR stream's cache key leaves them
    out), and they do change the images."""
    from fusionlab.data.synthetic.params import CAMERA_FIELDS, WORLD_FIELDS

    assert set(CAMERA_FIELDS) <= set(WORLD_FIELDS)
    rig = {"num_cameras": 3, "camera_hfov_deg": 130.0, "image_hw": [64, 192], "camera_height": 1.7,
           "camera_offset": 0.3, "camera_pitch_deg": 2.0, "camera_yaws_deg": [0.0, 120.0, 240.0],
           "image_noise": 0.0}
    assert set(rig) == set(CAMERA_FIELDS)
    key = "synthetic-train-000003"
    a, b = SyntheticReader().load(key), SyntheticReader(**rig).load(key)
    assert len(a.sweeps) == len(b.sweeps)
    assert all(np.array_equal(x.points, y.points) for x, y in zip(a.sweeps, b.sweeps))
    for field in ("center", "size", "yaw", "velocity", "label", "num_pts"):
        assert np.array_equal(getattr(a.boxes, field), getattr(b.boxes, field))
    assert a.images.shape != b.images.shape
