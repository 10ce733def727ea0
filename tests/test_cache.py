"""The on-disk sample cache: exact round trip, atomic files, rebuilt corrupt files, workers."""

from __future__ import annotations

import pickle
import warnings

import numpy as np
import pytest

from fusionlab.data.cache import SampleCache
from fusionlab.data.synthetic import SyntheticReader


class CountingReader:
    """A small synthetic reader that counts how often it builds a sample."""

    def __init__(self, **kwargs):
        self.inner = SyntheticReader(image_hw=(24, 64), azimuth_res_deg=2.0, **kwargs)
        self.classes = self.inner.classes
        self.built = 0

    def keys(self, split):
        return self.inner.keys(split)

    def load(self, key):
        self.built += 1
        return self.inner.load(key)

    def fingerprint(self):
        return self.inner.fingerprint()

    def describe(self):
        return self.inner.describe()


def assert_same(a, b):
    assert a.key == b.key and a.applied == b.applied and len(a.sweeps) == len(b.sweeps)
    for x, y in [(a.images, b.images), (a.K, b.K), (a.lidar2cam, b.lidar2cam)]:
        assert x.dtype == y.dtype and np.array_equal(x, y)
    for s, t in zip(a.sweeps, b.sweeps):
        assert s.dt == t.dt and type(s.dt) is type(t.dt)
        assert s.points.dtype == t.points.dtype and np.array_equal(s.points, t.points)
        assert s.sensor2key.dtype == t.sensor2key.dtype and np.array_equal(
            s.sensor2key, t.sensor2key
        )
    for f in ("center", "size", "yaw", "velocity", "label", "attribute", "num_pts"):
        x, y = getattr(a.boxes, f), getattr(b.boxes, f)
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), f


@pytest.mark.parametrize("compress", [True, False])
def test_round_trip_is_exact_and_second_get_only_loads(tmp_path, compress):
    reader = CountingReader()
    key = "synthetic-val-000002"
    cache = SampleCache(reader, tmp_path, compress=compress)
    built = cache.get(key)
    path = tmp_path / reader.fingerprint() / f"{key}.npz"
    assert path.is_file() and reader.built == 1
    assert (tmp_path / reader.fingerprint() / "reader.json").is_file()
    loaded = SampleCache(reader, tmp_path, compress=compress).get(key)
    assert reader.built == 1
    assert_same(built, reader.inner.load(key))
    assert_same(loaded, built)
    assert not list(path.parent.glob("*.tmp"))


def test_changed_world_gets_its_own_folder(tmp_path):
    a, b = CountingReader(), CountingReader(num_sweeps=2)
    SampleCache(a, tmp_path).get("synthetic-val-000000")
    SampleCache(b, tmp_path).get("synthetic-val-000000")
    assert a.fingerprint() != b.fingerprint() and b.built == 1
    assert {p.name for p in tmp_path.iterdir()} == {a.fingerprint(), b.fingerprint()}


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty", "other_key"])
def test_corrupt_cache_file_is_rebuilt_with_a_warning_naming_it(tmp_path, damage):
    reader = CountingReader()
    key = "synthetic-val-000001"
    cache = SampleCache(reader, tmp_path)
    good = cache.get(key)
    path = cache.path(key)
    raw = path.read_bytes()
    if damage == "garbage":
        path.write_bytes(b"not an npz file at all")
    elif damage == "truncated":
        path.write_bytes(raw[: len(raw) // 2])
    elif damage == "empty":
        path.write_bytes(b"")
    else:  # a readable file that holds another sample
        cache.get("synthetic-val-000003")
        path.write_bytes(cache.path("synthetic-val-000003").read_bytes())
    with pytest.warns(RuntimeWarning, match=str(path)):
        again = SampleCache(reader, tmp_path).get(key)
    assert_same(again, good)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert_same(SampleCache(reader, tmp_path).get(key), good)  # rewritten, readable again


def test_bad_keys_are_refused(tmp_path):
    cache = SampleCache(CountingReader(), tmp_path)
    for key in ["", "../escape", "a/b", ".hidden"]:
        with pytest.raises(ValueError, match="cannot name a cache file"):
            cache.path(key)


def test_cache_pickles_and_prepare_builds_missing_samples_in_workers(tmp_path):
    reader = CountingReader()
    cache = SampleCache(reader, tmp_path)
    clone = pickle.loads(pickle.dumps(cache))
    assert clone.root == cache.root
    keys = reader.keys("val")[:5]
    cache.get(keys[0])
    assert cache.prepare(keys, workers=2, progress=False) == 4
    assert all(cache.path(k).is_file() for k in keys)
    assert cache.prepare(keys, workers=2, progress=False) == 0
    assert reader.built == 1  # the other four were built in the worker processes
    assert not list(cache.root.glob("*.tmp"))
    for k in keys:
        assert_same(clone.get(k), reader.inner.load(k))
    assert cache.prepare(reader.keys("train")[:2], workers=0, progress=True) == 2
