"""fusionlab.analysis.stats: the t quantile, the sign-flip test, the comparison rules, the bootstrap."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusionlab.analysis import stats
from fusionlab.analysis.rescore import mAP_draws
from fusionlab.eval.nuscenes import PRESETS, evaluate


@pytest.mark.parametrize("df, value", [(1, 12.706204736174698), (2, 4.302652729911275),
                                       (3, 3.182446305284263), (4, 2.7764451051977987),
                                       (30, 2.0422724563012373)])
def test_t_quantile_matches_tables(df, value):
    assert stats.t_quantile(0.95, df) == pytest.approx(value, abs=1e-9)


def test_sign_flip_is_exact():
    assert stats.sign_flip_p([1.0, 2.0, 3.0]) == 0.25  # only all-plus and all-minus reach it
    assert stats.sign_flip_p([1.0, -1.0]) == 1.0
    assert stats.sign_flip_p([1.0] * 6) == 2 / 64


def test_paired_one_seed_has_no_interval():
    c = stats.paired([1.3])
    assert c.side == 0 and c.interval is None and "one seed: no interval" in c.test


def test_compare_pairs_shared_seeds_only():
    a = {0: 50.0, 1: 53.0, 2: 47.0, 3: 60.0}
    b = {0: 49.0, 1: 52.0, 2: 46.0}   # seed 3 has no partner: left out of the pairs
    c = stats.compare(a, b, one_seed_threshold=1.0)
    assert c.paired and c.n == 3 and c.margin == pytest.approx(1.0) and c.side == 1
    d = stats.compare({5: 50.0}, {6: 48.0}, one_seed_threshold=1.0)
    assert not d.paired and d.side == 1 and "unpaired" in d.test
    assert stats.compare({5: 50.0}, {6: 49.5}, one_seed_threshold=1.0).side == 0


def test_a_seed_pairs_only_models_on_the_same_streams():
    R = stats.Replicate
    s, t = (("lidar_only", "aa"),), (("lidar_only", "bb"),)
    both = (("camera_only", "cc"), ("lidar_only", "aa"))
    assert R(0, s).pairs_with(R(0, both)) and R(0, both).pairs_with(R(0, s))  # agree on what both name
    assert R(0, s).pairs_with(R(0)) and not R(0, s).pairs_with(R(0, t)) and not R(0, s).pairs_with(R(1, s))
    # an unnamed row of seed 0 pairs with the named one only when no equal key is there to take it
    assert stats.pairs([R(0), R(0, s)], [R(0, s), R(0)]) == [(R(0), R(0)), (R(0, s), R(0, s))]
    assert stats.pairs([0], [R(0, s)]) == [(0, R(0, s))]
    a = {R(0, s): 50.0, R(1): 53.0, R(2): 47.0}
    b = {R(0, t): 43.0, R(1): 52.0, R(2): 46.0}  # seed 0 retrained on other streams: not a pair
    c = stats.compare(a, b, one_seed_threshold=1.0)
    assert c.paired and c.n == 2 and c.margin == pytest.approx(1.0) and "paired over 2 seeds:" in c.test
    twice = stats.compare({**a, R(0, t): 44.0}, b, one_seed_threshold=1.0)  # seed 0 on both stream sets
    assert twice.n == 3 and "paired over 3 seeds:" in twice.test  # seed 0 pairs once, on T
    again = stats.compare({**a, R(0, t): 44.0}, {**b, R(0, s): 49.0}, one_seed_threshold=1.0)
    assert again.n == 4 and "paired over 4 replicates of 3 seeds:" in again.test
    assert "smallest possible with 4 replicates: 0.125" in again.test
    d = stats.compare({R(0, s): 50.0}, {R(0, t): 48.0}, one_seed_threshold=1.0)
    assert not d.paired and "unpaired (seeds shared only on other streams)" in d.test


def _boxes(rng, n_samples: int, miss: float):
    """Hand-made gt (cars) and predictions: each gt box found with probability 1 - miss."""
    gt, pred = {}, {}
    for i in range(n_samples):
        k = int(rng.integers(1, 5))
        center = np.c_[rng.uniform(-20, 20, (k, 2)), np.zeros(k)]
        g = {"center": center, "size": np.tile([4.0, 2.0, 1.5], (k, 1)), "yaw": np.zeros(k),
             "velocity": np.zeros((k, 2)), "name": np.array(["car"] * k, dtype=object),
             "attribute": np.array([""] * k, dtype=object), "num_pts": np.full(k, 10)}
        found = rng.random(k) > miss
        p = {f: v[found] for f, v in g.items() if f != "num_pts"}
        p["center"] = p["center"] + rng.normal(0, 0.3, p["center"].shape)
        p["score"] = rng.random(int(found.sum()))
        gt[f"s{i}"], pred[f"s{i}"] = g, p
    return gt, pred


def test_bootstrap_is_seeded_and_brackets_the_value():
    gt, pred = _boxes(np.random.default_rng(0), 30, miss=0.4)
    score = mAP_draws(PRESETS["synthetic"])

    b = stats.bootstrap([(gt, pred)], score, resamples=200, seed=1)
    assert b.value == evaluate(gt, pred, "synthetic")["mAP"] and b.samples == 30 and b.resamples == 200
    assert b.interval.low < b.value < b.interval.high and b.half_width > 0
    assert stats.bootstrap([(gt, pred)], score, resamples=200, seed=1) == b
    # a key drawn twice counts twice: resampling all-identical picks is the sample scored alone
    one = stats.resample(gt, sorted(gt), np.zeros(3, dtype=int))
    assert sorted(one) == ["s0#0", "s0#1", "s0#2"]
    # two seeds of a cell: the statistic is their mean, on the same draws
    gt2, pred2 = _boxes(np.random.default_rng(0), 30, miss=0.1)
    pooled = stats.bootstrap([(gt, pred), (gt2, pred2)], score, resamples=50, seed=1)
    assert math.isclose(pooled.value, (evaluate(gt, pred, "synthetic")["mAP"]
                                       + evaluate(gt2, pred2, "synthetic")["mAP"]) / 2)
    with pytest.raises(ValueError, match="same val sample keys"):
        stats.bootstrap([(gt, pred), ({"x": gt["s0"]}, {"x": pred["s0"]})], score, resamples=5)


def _slow_draws(gt, pred, config, resamples, seed):
    """The bootstrap as it was: every resample's val set built (``resample``) and evaluated."""
    keys = sorted(gt)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(resamples):
        picks = rng.integers(0, len(keys), len(keys))
        out.append(evaluate(stats.resample(gt, keys, picks), stats.resample(pred, keys, picks),
                            config, truncate=True)["mAP"])
    return np.array(out)


@pytest.mark.parametrize("seed", [0, 4])
def test_bootstrap_draws_equal_evaluating_every_resample(seed):
    gt, pred = _boxes(np.random.default_rng(10 + seed), 25, miss=0.35)
    pred = {k: pred[k] for k in reversed(list(pred))}    # key order must not matter
    config = PRESETS["synthetic"]
    fast = stats.bootstrap_draws(gt, pred, mAP_draws(config), resamples=60, seed=seed)
    slow = _slow_draws(gt, pred, config, 60, seed)
    assert np.allclose(fast, slow, rtol=0, atol=1e-12)
    assert fast.std() > 0.003                             # the draws differ from one another
    assert np.array_equal(stats.draw_weights(25, 60, seed).sum(axis=1), np.full(60, 25))
