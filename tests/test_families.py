"""The corruption suite's families (docs/recipe.md §4.5): seeded, monotone in severity, touching only their
own sensors, refused on bad values with one line naming the key, composable, visible in
``applied``; the synthetic previous keyframe; smoke jobs of the single-sensor references."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from omegaconf import OmegaConf

from fusionlab import experiment
from fusionlab.corrupt import build_corruption, summarize_applied, validate_corruption
from fusionlab.data.realdata import points_in_boxes
from fusionlab.data.synthetic import SyntheticReader
from fusionlab.utils import CONFIG_DIR

ROOT = pathlib.Path(__file__).resolve().parents[1]
FAMILY_DIR = pathlib.Path(CONFIG_DIR) / "corruption"
FAMILIES = sorted(p.stem for p in FAMILY_DIR.glob("*.yaml") if "effects" in OmegaConf.load(p))
LIDAR = ["beams_reducing", "points_reducing", "crosstalk", "fov_loss", "object_failure"]
CAMERA = ["brightness", "dark", "missing_camera"]
CALIBRATION = ["spatial_misalignment"]
DETERMINISTIC = ["beams_reducing", "fov_loss", "brightness"]  # nothing drawn


def family_cfg(name: str, severity: int = 2, **dotlist):
    cfg = OmegaConf.load(FAMILY_DIR / f"{name}.yaml")
    cfg.severity = severity
    return OmegaConf.merge(cfg, OmegaConf.from_dotlist([f"{k}={v}" for k, v in dotlist.items()]))


class Frames:
    """The previous keyframes of a reader, as the job's SampleCache serves them."""

    def __init__(self, reader):
        self.reader = reader

    def previous(self, key):
        prev = self.reader.previous_key(key)
        return None if prev is None else self.reader.load(prev)


def corrupt(name: str, sample, severity: int = 2, reader=None, **dotlist):
    c = build_corruption(family_cfg(name, severity, **dotlist))
    return c.with_frames(Frames(reader or READER))(sample)


READER = SyntheticReader(splits={"train": 1, "val": 4}, num_cameras=2, num_sweeps=2, image_hw=[48, 128])


@pytest.fixture(scope="module")
def world():
    return [READER.load(k) for k in READER.keys("val")]


def digest(sample) -> str:
    h = hashlib.sha256()
    for sw in sample.sweeps:
        h.update(np.ascontiguousarray(sw.points).tobytes())
    h.update(sample.images.tobytes())
    h.update(np.asarray(sample.lidar2cam).tobytes())
    h.update(json.dumps(sample.applied, sort_keys=True).encode())
    return h.hexdigest()


def test_every_family_is_one_yaml_with_a_ladder_and_labels():
    assert len(FAMILIES) == 13
    for name in FAMILIES:
        for s in (1, 2, 3):
            raw = OmegaConf.to_container(family_cfg(name, s), resolve=True)
            assert raw["name"] == f"{name}_s{s}" and raw["family"] == name and raw["severity"] == s
            assert {"label", "tex", "tick"} <= set(raw)
            c = validate_corruption(raw)
            assert [e.name for e in c.effects] == [name] and c.severity == s
            assert c.describe()["effects"][name]["params"]  # the resolved step, for metrics.json
        assert OmegaConf.load(FAMILY_DIR / f"{name}.yaml").severity == 2  # the default


def test_same_key_same_output_in_another_process(world):
    sample = world[0]
    here = {name: digest(corrupt(name, sample, 3)) for name in FAMILIES}
    code = (
        "import json, sys; sys.path.insert(0, 'tests'); import test_families as t;"
        "s = t.READER.load(t.READER.keys('val')[0]);"
        "print(json.dumps({n: t.digest(t.corrupt(n, s, 3)) for n in t.FAMILIES}))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         check=True, env={"PYTHONHASHSEED": "123", "PATH": "", "OMP_NUM_THREADS": "1"})
    assert json.loads(out.stdout.strip().splitlines()[-1]) == here


def test_different_keys_give_different_draws(world):
    a = world[0]
    for name in FAMILIES:
        if name in DETERMINISTIC:
            continue
        # the same data under other keys: the draws (and so the outputs) differ
        outs = [corrupt(name, dataclasses.replace(a, key=f"{a.key}-{i}"), 3, reader=KeyedReader())
                for i in range(4)]
        assert len({digest(dataclasses.replace(o, key="", applied={})) for o in outs}) > 1, name


class KeyedReader:
    """The synthetic previous keyframe of the sample a key was derived from (``<key>-<i>``)."""

    def previous_key(self, key):
        return READER.previous_key(key.rsplit("-", 1)[0])

    def load(self, key):
        return READER.load(key)


# what grows with severity, from the family's own record (summed over the samples)
MEASURE = {
    "beams_reducing": "n_removed", "points_reducing": "n_removed", "fov_loss": "n_removed",
    "object_failure": "objects_failed", "crosstalk": "n_moved", "missing_camera": "n_cameras_dropped",
    "temporal_misalignment": "frames_replaced", "spatial_misalignment": "rot_deg_mean",
    "brightness": "brightness_change_mean", "snow": "n_early_returns",
}


def test_severity_is_monotone_in_the_familys_own_measure(world):
    for name in FAMILIES:
        recs = [[corrupt(name, s, sev).applied[name] for s in world] for sev in (1, 2, 3)]
        if name in MEASURE:
            totals = [sum(r[MEASURE[name]] for r in rs) for rs in recs]
        elif name == "fog":  # lower visibility, fewer points
            assert [rs[0]["visibility_m"] for rs in recs] == pytest.approx([150, 100, 50], rel=2e-3)
            totals = [-sum(r["n_out"] for r in rs) for rs in recs]
        elif name == "dark":
            totals = [-sum(r["brightness_change_mean"] for r in rs) for rs in recs]
        elif name == "motion_blur":
            totals = [sum(r["sigma_px"] + r["jitter_m"] for r in rs) for rs in recs]
        else:
            raise AssertionError(f"no measure for {name}")
        assert totals[0] < totals[1] < totals[2], (name, totals)
    # snow also loses more returns, fog makes more false returns
    lost = [sum(corrupt("snow", s, sev).applied["snow"]["n_removed"] for s in world) for sev in (1, 2, 3)]
    false = [sum(corrupt("fog", s, sev).applied["fog"]["n_false_returns"] for s in world) for sev in (1, 2, 3)]
    assert lost[0] < lost[1] < lost[2] and false[0] < false[1] < false[2]


def test_camera_families_leave_points_and_lidar_families_leave_images(world):
    sample = world[1]
    points = [sw.points.copy() for sw in sample.sweeps]
    images = sample.images.copy()
    for name in FAMILIES:
        out = corrupt(name, sample, 3)
        info = build_corruption(family_cfg(name)).effects[0].info
        same_points = all(np.array_equal(a.points, b.points) and a.points.dtype == b.points.dtype
                          for a, b in zip(out.sweeps, sample.sweeps))
        same = {"lidar": same_points, "camera": np.array_equal(out.images, sample.images),
                "calibration": np.array_equal(out.lidar2cam, sample.lidar2cam)}
        for sensor, unchanged in same.items():
            if sensor not in info.sensors:
                assert unchanged, (name, sensor)  # bit for bit
        if name in LIDAR + ["fog", "snow", "motion_blur", "brightness", "dark"]:
            assert not all(same[k] for k in info.sensors), name  # and it did change its own
        assert np.array_equal(out.boxes.num_pts, sample.boxes.num_pts)  # the clean count
    assert all(np.array_equal(a.points, b) for a, b in zip(sample.sweeps, points))  # input untouched
    assert np.array_equal(sample.images, images)
    assert {n for n in LIDAR} == {n for n in FAMILIES
                                  if build_corruption(family_cfg(n)).effects[0].info.sensors == {"lidar"}}
    assert {n for n in CAMERA} == {n for n in FAMILIES
                                   if build_corruption(family_cfg(n)).effects[0].info.sensors == {"camera"}}


def test_lidar_families_corrupt_every_sweep_not_only_the_keyframe(world):
    sample = world[0]
    assert len(sample.sweeps) > 1
    for name in [*LIDAR, "fog", "snow", "motion_blur"]:
        out = corrupt(name, sample, 3)
        for j, (a, b) in enumerate(zip(out.sweeps, sample.sweeps)):
            assert not np.array_equal(a.points, b.points), (name, j)
            assert np.array_equal(a.sensor2key, b.sensor2key) and a.dt == b.dt


def test_object_failure_removes_every_point_of_a_failed_box_in_every_sweep(world):
    def counts(sample):  # points in each box (moved back by velocity x dt), per sweep
        b = sample.boxes
        out = []
        for sw in sample.sweeps:
            xyz = sw.points[:, :3].astype(np.float64) @ sw.sensor2key[:3, :3].T + sw.sensor2key[:3, 3]
            centre = b.center.copy()
            centre[:, :2] -= b.velocity * sw.dt
            out.append(points_in_boxes(xyz, centre, b.size, b.yaw))
        return np.array(out)

    hit = 0
    for sample in world:
        out = corrupt("object_failure", sample, 3)
        failed = out.applied["object_failure"]["failed_boxes"]
        before, after = counts(sample), counts(out)
        assert np.all(after[:, failed] == 0)
        kept = np.setdiff1d(np.arange(len(sample.boxes)), failed)
        assert np.all(after[:, kept] <= before[:, kept])
        hit += int(before[:, failed].sum() > 0)
        assert np.array_equal(out.boxes.num_pts, sample.boxes.num_pts)
    assert hit > 0


def test_fov_loss_keeps_the_forward_wedge_of_every_sweep(world):
    out = corrupt("fov_loss", world[0], 3)
    xyz = out.merged_points()[:, :3]
    assert np.all(np.abs(np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0]))) <= 45 + 0.5)
    assert all(len(s.points) for s in out.sweeps)


@pytest.mark.parametrize("over, key", [
    ({"severity": 4}, "corruption.severity"),
    ({"effects.missing_camera.ladder.p": "[0.2,0.4,1.5]"}, "corruption.effects.missing_camera.ladder.p[2]"),
    ({"effects.missing_camera.ladder.p": "[0.2,0.4]"}, "corruption.effects.missing_camera.ladder.p"),
    ({"effects.missing_camera.params.q": 1}, "corruption.effects.missing_camera.params.q"),
    ({"effects.missing_camera.fn": "os.path.join"}, "corruption.effects.missing_camera.fn"),
    ({"effects.missing_camera.fn": "nowhere.at_all"}, "corruption.effects.missing_camera.fn"),
    ({"effects.missing_camera.params.p": 0.5}, "corruption.effects.missing_camera.params.p: also in"),
])
def test_bad_values_give_one_line_naming_the_key(over, key):
    cfg = family_cfg("missing_camera", **over)
    with pytest.raises(ValueError, match=key.replace(".", r"\.").replace("[", r"\[")) as err:
        validate_corruption(cfg)
    assert "\n" not in str(err.value)


def test_a_parameter_without_default_given_nowhere_is_named():
    cfg = family_cfg("missing_camera")
    del cfg.effects.missing_camera.ladder["p"]
    with pytest.raises(ValueError, match=r"corruption\.effects\.missing_camera\.ladder\.p is required"):
        validate_corruption(cfg)


@pytest.mark.parametrize("name, over, key", [
    ("fog", {"effects.fog.ladder.alpha": "[0.02,-0.03,0.06]"}, "corruption.effects.fog.ladder.alpha[1]"),
    ("snow", {"effects.snow.ladder.velocity": "[1.2,0,0.4]"}, "corruption.effects.snow.ladder.velocity[1]"),
    ("beams_reducing", {"effects.beams_reducing.ladder.keep": "[16,8,3]"}, "corruption.effects.beams_reducing"),
    ("fov_loss", {"effects.fov_loss.ladder.half_angle": "[90,60,200]"}, "half_angle[2]"),
    ("dark", {"effects.dark.params.gamma": -1}, "corruption.effects.dark.params.gamma"),
])
def test_bad_family_values_name_the_key(name, over, key):
    with pytest.raises(ValueError, match=key.replace(".", r"\.").replace("[", r"\[")):
        validate_corruption(family_cfg(name, **over))


def test_families_compose_with_presets_and_each_other(compose_cfg, world):
    cfg = compose_cfg("experiment=smoke", "corruption=fog", "corruption.misalign.rot=1", "corruption.severity=1")
    c = build_corruption(cfg.corruption)
    out = c(world[0])
    assert {"fog", "misalign"} <= set(out.applied) and out.applied["fog"]["alpha"] == 0.02
    both = compose_cfg("experiment=smoke", "corruption=[fog,missing_camera]", "corruption.severity=3")
    c = build_corruption(both.corruption)
    assert [e.name for e in c.effects] == ["fog", "missing_camera"]
    out = c(world[0])
    assert out.applied["missing_camera"]["p"] == 0.6 and out.applied["fog"]["alpha"] == 0.06


def test_applied_summary_shows_what_each_family_did_and_zeros_for_a_no_op(world):
    outs = [corrupt("missing_camera", s, 3) for s in world]
    summ = summarize_applied([o.applied for o in outs])["effects"]["missing_camera"]
    assert summ["samples"] == len(world)
    assert summ["n_cameras_dropped_mean"] == np.mean([o.applied["missing_camera"]["n_cameras_dropped"] for o in outs])
    noop = [corrupt("object_failure", s, 3, **{"effects.object_failure.ladder": "{p: [0.0, 0.0, 0.0]}"})
            for s in world]
    summ = summarize_applied([o.applied for o in noop])
    fam = summ["effects"]["object_failure"]
    assert fam["n_removed_mean"] == 0 and fam["objects_failed_mean"] == 0 and fam["fraction_kept_mean"] == 1
    assert summ["points_fraction_kept_mean"] == 1
    fog = summarize_applied([corrupt("fog", s, 3).applied for s in world])
    assert fog["points_fraction_kept_mean"] < 1 and fog["effects"]["fog"]["n_false_returns_mean"] > 0
    assert fog["effects"]["fog"]["intensity_change_mean_mean"] < 0
    assert fog["effects"]["fog"]["camera_model_values"] == ["image_space"]


def test_synthetic_previous_keyframe_is_the_scene_half_a_second_earlier():
    key = READER.keys("val")[0]
    now, prev = READER.render(key), READER.render(READER.previous_key(key))
    assert prev.sample.key == key + "-prev" and len(prev.sample.boxes) == len(now.sample.boxes)
    b = prev.sample.boxes
    moving = np.linalg.norm(b.velocity, axis=1) > 0.5
    assert moving.any()
    # the previous keyframe's own returns of each object lie in that object's box of then
    pts = prev.sample.sweeps[0].points[:, :3]
    owner = prev.point_owner[0]
    for i in np.nonzero(moving)[0][:3]:
        mine = pts[(owner >= 0) & (prev.owner_box[np.maximum(owner, 0)] == i)]
        if len(mine):
            inside = points_in_boxes(mine.astype(np.float64), b.center[i:i + 1], b.size[i:i + 1] + 0.2,
                                     b.yaw[i:i + 1])
            assert inside[0] >= 0.9 * len(mine)
    assert not np.array_equal(prev.sample.images, now.sample.images)
    with pytest.raises(KeyError):
        READER.previous_key(key + "-prev")


def test_temporal_misalignment_replaces_frames_or_records_none(world):
    out = [corrupt("temporal_misalignment", s, 3) for s in world]
    for s, o in zip(world, out):
        rec = o.applied["temporal_misalignment"]
        prev = READER.load(READER.previous_key(s.key))
        assert rec["has_previous"] == 1
        if rec["lidar_replaced"]:
            assert all(np.array_equal(a.points, b.points) for a, b in zip(o.sweeps, prev.sweeps))
        for c in range(s.num_cameras):
            src = prev if c in rec["cameras_replaced"] else s
            assert np.array_equal(o.images[c], src.images[c])
        assert np.array_equal(o.lidar2cam, s.lidar2cam)  # calibration and labels stay current
    assert sum(o.applied["temporal_misalignment"]["frames_replaced"] for o in out) > 0

    class FirstSample:
        def previous(self, key):
            return None

    c = build_corruption(family_cfg("temporal_misalignment", 3)).with_frames(FirstSample())
    first = c(world[0])
    rec = first.applied["temporal_misalignment"]
    assert rec["has_previous"] == 0 and rec["frames_replaced"] == 0
    assert first.sweeps is world[0].sweeps and first.images is world[0].images
    with pytest.raises(ValueError, match="previous keyframe"):
        build_corruption(family_cfg("temporal_misalignment"))(world[0])  # no frames given


def test_kitti_refuses_temporal_misalignment_before_any_work(compose_cfg, tmp_path):
    cfg = compose_cfg("experiment=smoke", "data=kitti", f"data.root={tmp_path / 'nowhere'}",
                      "corruption=temporal_misalignment")
    with pytest.raises(ValueError, match="no sequences") as err:
        experiment.validate_config(cfg)
    assert "KittiReader" in str(err.value) and "\n" not in str(err.value)


def test_preview_draws_each_family(compose_cfg, tmp_path):
    from fusionlab.preview import write_previews

    for name in ("fog", "missing_camera"):
        cfg = compose_cfg("experiment=smoke", f"corruption={name}", "corruption.severity=3",
                          "+preview.samples=1")
        names = [p.name for p in write_previews(cfg, tmp_path / name)]
        key = cfg.corruption.name
        assert any(n.endswith(f"_bev_{key}.png") for n in names), names  # the BEV under it
        assert any(n.endswith(f"_cam0_{key}.png") for n in names), names  # clean above corrupted


# ------------------------------------------------------------------------------- smoke jobs


def _metrics(compose_cfg, tmp_path, fusion, corruption):
    rec = experiment.run(compose_cfg("experiment=smoke", f"fusion={fusion}", f"corruption={corruption}",
                                     "corruption.severity=3"), tmp_path / f"{fusion}-{corruption}")
    assert rec["status"] == "ok", rec.get("error")
    return rec


@pytest.mark.slow
def test_camera_only_ignores_lidar_families(compose_cfg, tmp_path):
    recs = {c: _metrics(compose_cfg, tmp_path, "camera_only", c) for c in ["none", *LIDAR]}
    assert all(r["metrics"] == recs["none"]["metrics"] for r in recs.values())
    assert all(recs[c]["applied"]["effects"][c]["n_removed_mean"] + recs[c]["applied"]["effects"][c]
               .get("n_moved_mean", 0) > 0 for c in LIDAR)  # each family did run


@pytest.mark.slow
def test_lidar_only_ignores_camera_families(compose_cfg, tmp_path):
    recs = {c: _metrics(compose_cfg, tmp_path, "lidar_only", c) for c in ["none", *CAMERA, *CALIBRATION]}
    assert all(r["metrics"] == recs["none"]["metrics"] for r in recs.values())
    assert recs["missing_camera"]["applied"]["effects"]["missing_camera"]["n_cameras_dropped_mean"] > 0
    assert recs["dark"]["applied"]["effects"]["dark"]["brightness_change_mean_mean"] < 0


def test_presets_keep_their_five_fields_so_model_cache_keys_stay():
    from dataclasses import asdict

    from fusionlab.corrupt import build_augment

    aug = asdict(build_augment(OmegaConf.load(ROOT / "conf" / "augment" / "last_epoch_noise.yaml")))
    assert set(aug["corruption"]) == {"name", "misalign", "beams", "sensor", "points"}
    plain = build_corruption(OmegaConf.load(FAMILY_DIR / "rot3.yaml"))
    assert plain.with_frames(object()) is plain and not plain.effects


def test_fog_blends_by_depth_where_the_sample_carries_it(tmp_path):
    from fusionlab.data.cache import SampleCache
    from fusionlab.data.transforms import resize_images

    reader = SyntheticReader(splits={"train": 1, "val": 1}, num_cameras=2, num_sweeps=2,
                             image_hw=[48, 128], depth=True)
    assert reader.fingerprint() != READER.fingerprint()
    key = reader.keys("val")[0]
    sample = SampleCache(reader, tmp_path).get(key)
    sample = SampleCache(reader, tmp_path).get(key)  # from the file: the depth survives the cache
    assert np.array_equal(sample.depth, reader.render(key).cam_depth)
    assert READER.load(key).depth is None  # the default reader: no depth, cache unchanged
    assert resize_images(sample, (24, 64)).depth.shape == (2, 24, 64)
    sky = ~np.isfinite(sample.depth)
    near = sample.depth < 10
    assert sky.any() and near.any()
    gaps = []
    for sev in (1, 2, 3):
        out = corrupt("fog", sample, sev)
        assert out.applied["fog"]["camera_model"] == "depth"
        x = out.images.astype(float) / 255
        assert np.allclose(x[sky], 0.8, atol=1 / 255)  # the sky is all airlight
        gaps.append(np.abs(x[near] - sample.images[near] / 255).mean())
    assert 0 < gaps[0] < gaps[1] < gaps[2]  # near pixels fade more as visibility drops
    plain = corrupt("fog", dataclasses.replace(sample, depth=None), 2)
    assert plain.applied["fog"]["camera_model"] == "image_space"


def test_brightness_is_the_hsv_value_shift():
    import colorsys

    from fusionlab.corrupt import brightness

    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (1, 8, 8, 3), dtype=np.uint8)
    img[0, 0, 0] = 0  # a black pixel becomes grey
    sample = READER.load(READER.keys("val")[0])
    out = brightness(dataclasses.replace(sample, images=img), 0.6).images[0].astype(int)
    for y, x in np.ndindex(8, 8):
        h, s, v = colorsys.rgb_to_hsv(*(img[0, y, x] / 255))
        want = np.array(colorsys.hsv_to_rgb(h, s, min(v + 0.6, 1.0))) * 255
        assert np.abs(out[y, x] - want).max() <= 0.5 + 1e-9, (y, x)
