"""The robustness scores of fusionlab.eval.robustness against hand-computed cases."""

from __future__ import annotations

import math

import pytest

from fusionlab.eval.robustness import (
    corruption_error,
    family_scores,
    model_scores,
    relative_resilience,
    resilience,
    resilience_family,
    resilience_rate,
    robustness_scores,
)

# a model and the baseline: clean, then fog and dark at severities 1, 2, 3
MODEL = {"clean": 0.6, "fog": [0.5, 0.4, 0.3], "dark": [0.6, 0.6, 0.6]}
BASE = {"clean": 0.5, "fog": [0.45, 0.3, 0.15], "dark": [0.5, 0.4, 0.3]}


def test_single_scores_by_hand():
    assert resilience(0.3, 0.6) == pytest.approx(0.5)
    assert resilience_family([0.5, 0.4, 0.3], 0.6) == pytest.approx((5 / 6 + 4 / 6 + 3 / 6) / 3)
    assert relative_resilience([0.5, 0.4, 0.3], [0.45, 0.3, 0.15]) == pytest.approx(1.2 / 0.9 - 1)
    assert corruption_error([0.5, 0.4, 0.3], [0.45, 0.3, 0.15]) == pytest.approx(1.8 / 2.1)
    assert resilience_rate([0.5, 0.4, 0.3], 0.6) == pytest.approx(1.2 / 1.8)
    # the baseline against itself: RRA 0, CE 1
    assert relative_resilience(BASE["fog"], BASE["fog"]) == 0 and corruption_error(BASE["fog"], BASE["fog"]) == 1


def test_undefined_ratios_are_nan_not_errors():
    assert math.isnan(resilience(0.3, 0.0))
    assert math.isnan(corruption_error([0.5], [1.0]))  # a perfect baseline makes no errors
    assert math.isnan(relative_resilience([0.1], [0.0]))
    s = family_scores([0.5, 0.4, 0.3], 0.6, None)
    assert math.isnan(s["RRA"]) and math.isnan(s["CE"]) and s["RR"] == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="severities"):
        family_scores([0.5, 0.4, 0.3], 0.6, [0.1, 0.2])


def test_model_scores_and_their_means_by_hand():
    s = model_scores({k: v for k, v in MODEL.items() if k != "clean"}, MODEL["clean"],
                     {k: v for k, v in BASE.items() if k != "clean"})
    assert s["fog"] == pytest.approx({"RA": 2 / 3, "RRA": 1 / 3, "CE": 6 / 7, "RR": 2 / 3})
    assert s["dark"] == pytest.approx({"RA": 1.0, "RRA": 0.5, "CE": 2 / 3, "RR": 1.0})
    assert s["mean"] == pytest.approx({"mRA": 5 / 6, "mRRA": 5 / 12, "mCE": (6 / 7 + 2 / 3) / 2, "mRR": 5 / 6})


def rows(method, seed, table):
    out = [{"method": method, "seed": seed, "family": "clean", "severity": 0, "value": table["clean"]}]
    for fam, values in table.items():
        if fam != "clean":
            out += [{"method": method, "seed": seed, "family": fam, "severity": s + 1, "value": v}
                    for s, v in enumerate(values)]
    return out


def test_scores_over_seeds_pair_the_baseline_by_seed():
    seed1 = {"clean": 0.5, "fog": [0.5, 0.4, 0.3], "dark": [0.5, 0.5, 0.5]}
    base1 = {"clean": 0.5, "fog": [0.4, 0.4, 0.4], "dark": [0.5, 0.4, 0.3]}
    data = rows("ours", 0, MODEL) + rows("ours", 1, seed1) + rows("conv_se", 0, BASE) + rows("conv_se", 1, base1)
    out = robustness_scores(data)
    ra = out["ours"]["fog"]["RA"]
    assert ra["n"] == 2 and ra["mean"] == pytest.approx((2 / 3 + 0.8) / 2)
    assert ra["std"] == pytest.approx(abs(0.8 - 2 / 3) / math.sqrt(2))
    # seed 1 against the baseline's seed 1: RRA = 1.2 / 1.2 - 1 = 0
    assert out["ours"]["fog"]["RRA"]["mean"] == pytest.approx((1 / 3 + 0.0) / 2)
    assert out["conv_se"]["fog"]["CE"] == {"mean": 1.0, "std": 0.0, "n": 2, "seeds": {0: 1.0, 1: 1.0}}
    assert out["ours"]["fog"]["RA"]["seeds"] == pytest.approx({0: 2 / 3, 1: 0.8})  # for paired comparisons
    assert out["conv_se"]["mean"]["mRRA"]["mean"] == 0
    assert out["ours"]["mean"]["mRA"]["mean"] == pytest.approx(((2 / 3 + 1) / 2 + (0.8 + 1) / 2) / 2)


def test_configurable_baseline_and_a_seed_the_baseline_lacks():
    data = rows("ours", 0, MODEL) + rows("ours", 5, MODEL) + rows("add", 0, BASE)
    out = robustness_scores(data, baseline="add")
    assert out["ours"]["fog"]["CE"]["mean"] == pytest.approx(6 / 7)  # seed 5: the baseline's mean
    assert out["ours"]["fog"]["CE"]["n"] == 2
    alone = robustness_scores(rows("ours", 0, MODEL), baseline="conv_se")  # no baseline at all
    assert math.isnan(alone["ours"]["fog"]["CE"]["mean"]) and alone["ours"]["fog"]["RA"]["mean"] == pytest.approx(2 / 3)


def test_bad_rows_are_refused():
    data = rows("ours", 0, MODEL)
    with pytest.raises(ValueError, match="two values"):
        robustness_scores(data + data[1:2])
    with pytest.raises(ValueError, match="no clean value"):
        robustness_scores(data[1:])


def test_scores_on_nds_and_map_at_once():
    from fusionlab.eval.robustness import robustness_by_metric

    data = [{**r, "NDS": r["value"], "mAP": r["value"] / 2} for r in rows("ours", 0, MODEL) + rows("conv_se", 0, BASE)]
    out = robustness_by_metric(data)
    assert out["NDS"]["ours"]["fog"]["RA"]["mean"] == pytest.approx(2 / 3)
    assert out["mAP"]["ours"]["fog"]["RA"]["mean"] == pytest.approx(2 / 3)  # ratios do not scale
    assert out["mAP"]["ours"]["fog"]["CE"]["mean"] == pytest.approx((0.75 + 0.8 + 0.85) / (0.775 + 0.85 + 0.925))
