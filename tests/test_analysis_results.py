"""fusionlab.analysis claims and document: hand-made sweeps (one per seed) -> checks, claims, results.md."""

from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from fusionlab.analysis import claims as judge
from fusionlab.analysis import document, report, stats
from fusionlab.analysis.claims import FAIL, INCONCLUSIVE, NOT_REPRODUCED, PASS, REPRODUCED, UNCLEAR
from fusionlab.analysis.sweep import sweep_command

REPO = Path(__file__).resolve().parents[1]

MIS_METHODS = ["add", "concat", "fc", "conv", "conv_encdec", "conv_se", "ours", "ours_aug"]
MIS_CORRS = ["none", "trans10", "trans100", "rot1", "rot3", "trans10_rot1"]
ROB_METHODS = ["lidar_only", "camera_only", "conv_se", "ours", "ours_aug"]
ROB_CORRS = ["none", "layers16", "layers4", "layers1", "points90", "points80", "points50"]
GRID_OF = {"misalignment": (MIS_METHODS, MIS_CORRS), "robustness": (ROB_METHODS, ROB_CORRS)}


def plain(text: str) -> str:
    """The document without its row links to the provenance page."""
    return re.sub(r"\[([^]]+)\]\(provenance\.md#[^)]+\)", r"\1", text)

# A world in which every sensor check passes and every claim holds (mAP points, seed offset 0).
CLEAN = {"add": 50.0, "concat": 45.0, "fc": 49.0, "conv": 48.0, "conv_encdec": 47.0,
         "conv_se": 55.0, "ours": 53.0, "ours_aug": 55.5, "lidar_only": 45.0,
         "camera_only": 30.0}
MIS_DROP = dict(zip(MIS_CORRS[1:], (0.02, 0.20, 0.05, 0.15, 0.06)))
MIS_SCALE = {"ours": 0.5, "ours_aug": 0.4}
ROB_KEEP = dict(zip(ROB_CORRS[1:], (0.9, 0.6, 0.5, 0.97, 0.93, 0.8)))
LAYERS1_KEEP = {"lidar_only": 0.2, "camera_only": 1.0, "conv_se": 0.5, "ours": 0.55,
                "ours_aug": 0.55}


def good_world() -> dict[str, dict[tuple[str, str], float]]:
    mis = {}
    for m in MIS_METHODS:
        mis[(m, "none")] = CLEAN[m]
        for c, d in MIS_DROP.items():
            mis[(m, c)] = CLEAN[m] * (1 - d * MIS_SCALE.get(m, 1.0))
    rob = {}
    for m in ROB_METHODS:
        rob[(m, "none")] = CLEAN[m]
        for c, k in ROB_KEEP.items():
            rob[(m, c)] = CLEAN[m] * (LAYERS1_KEEP[m] if c == "layers1" else k)
    return {"misalignment": mis, "robustness": rob}


def bad_world() -> dict[str, dict[tuple[str, str], float]]:
    """Every check fails and every claim is contradicted, by margins far above the noise."""
    w = good_world()
    mis, rob = w["misalignment"], w["robustness"]
    rob[("conv_se", "none")] = 46.0            # (a) only 1 point above lidar_only
    mis[("conv_se", "trans10")] = 55.0 - 4.0   # (b) trans10 loses more than trans100 ...
    mis[("conv_se", "trans100")] = 55.0 - 2.0  # ... which loses < 3
    rob[("lidar_only", "layers1")] = 0.4 * 45  # (c) LiDAR keeps 40 % with one layer
    mis[("ours", "none")] = 58.0               # ours best on clean, not conv_se ...
    for c, d in MIS_DROP.items():              # ... and drops the most
        mis[("ours", c)] = 58.0 * (1 - 1.5 * d)
    rob[("ours_aug", "points50")] = rob[("ours", "points50")] - 3.0  # augmentation hurts
    mis[("concat", "none")] = 52.0             # concat above add, fc and conv
    return w


def make_sweep(root: Path, kind: str, values: dict[tuple[str, str], float], seed: int,
               offset: float = 0.0, skip: tuple = (), fail: tuple = (), extra: dict | None = None,
               commit: str = "abc123", machine: dict | None = None,
               train_s: float = 100.0, streams: dict[str, dict] | None = None) -> Path:
    """A sweep dir as ``python -m fusionlab -m experiment=<kind>_grid seed=S`` leaves it;
    ``extra`` adds points to single (method, corruption) cells of this seed; ``streams[method]``:
    the streams its records' lineage names (records without it name none)."""
    methods, corrs = GRID_OF[kind]
    root.mkdir(parents=True)
    (root / "multirun.yaml").write_text(json.dumps({"hydra": {
        "sweeper": {"params": {"method": ",".join(methods), "corruption": ",".join(corrs)}},
        "overrides": {"hydra": [f"hydra.sweep.dir={root}", "hydra.mode=MULTIRUN"],
                      "task": [f"experiment={kind}_grid", f"seed={seed}"]},
        "runtime": {"cwd": "/somewhere"},
    }}))  # JSON is YAML
    num = 0
    for method in methods:
        fusion, augment = (method[:-4], "last_epoch_noise") if method.endswith("_aug") \
            else (method, "none")
        for corruption in corrs:
            overrides = [f"method={method}", f"corruption={corruption}",
                         f"experiment={kind}_grid", f"seed={seed}"]
            job = root / f"{num}_{','.join(sorted(overrides))}"
            num += 1
            (job / ".hydra").mkdir(parents=True)
            (job / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
            if (method, corruption) in skip:
                continue
            doc = {"status": "ok", "git_commit": commit, "config": {},
                   "choices": {"data": "synthetic", "backbone": "small", "fusion": fusion,
                               "corruption": corruption, "augment": augment, "seed": seed},
                   "timing": {"train_s": train_s if corruption == "none" else 0.0,
                              "eval_s": 2.0, "total_s": 3.0}}
            if machine:
                doc["machine"] = machine
            if method in (streams or {}):
                doc["lineage"] = {"model": f"{method}{seed}", "streams": streams[method]}
            if (method, corruption) in fail:
                doc.update(status="failed", error="RuntimeError: boom")
            else:
                mAP = (values[(method, corruption)] + offset
                       + (extra or {}).get((method, corruption), 0.0)) / 100.0
                doc["metrics"] = {"mAP": mAP, "NDS": mAP}
            (job / "metrics.json").write_text(json.dumps(doc))
    return root


def make_world(tmp: Path, world, offsets=(-0.5, 0.0, 0.5), kinds=("misalignment", "robustness"),
               extras=None, **kw) -> dict[str, list[Path]]:
    """One sweep per kind and seed; seed s adds offsets[s] points everywhere (seed noise shared by
    every method, as shared pretrained streams give) and ``extras[s]`` to single cells."""
    dirs: dict[str, list[Path]] = {}
    for kind in kinds:
        for seed, off in enumerate(offsets):
            extra = extras[seed] if extras else None
            dirs.setdefault(kind, []).append(
                make_sweep(tmp / f"{kind}_seed{seed}", kind, world[kind], seed, off, extra=extra, **kw))
    return dirs


def grids(dirs):
    return (judge.load_grid("misalignment", dirs.get("misalignment", [])),
            judge.load_grid("robustness", dirs.get("robustness", [])))


def verdicts(items) -> dict[str, str]:
    return {v.key: v.verdict for v in items}


def test_good_world_passes_everything_with_mean_std(tmp_path):
    mis, rob = grids(make_world(tmp_path, good_world()))
    assert mis.seeds == [0, 1, 2] and rob.seeds == [0, 1, 2]
    s = mis.stat(mis.method("conv_se"), "none")
    assert (round(s.mean, 6), round(s.std, 6), s.n) == (55.0, 0.5, 3)
    assert verdicts(judge.sensor_checks(mis, rob)) == {"a": PASS, "b": PASS, "c": PASS}
    claims = verdicts(judge.paper_claims(mis, rob))
    assert claims == {"clean": REPRODUCED, "robust": REPRODUCED, "aug": REPRODUCED,
                      "concat": REPRODUCED}
    text = plain(document.render(mis, rob, tmp_path / "img", tmp_path / "results.md"))
    assert "| conv_se | mAP | <u>55.00 ± 0.50</u> |" in text  # second to ours + aug 55.50
    assert "ΔmAP" in text and "a cell of several seeds shows the mean ± sample std" in text
    assert "Seeds: misalignment grid 0, 1, 2; robustness grid 0, 1, 2." in text
    # the first table comes before line 40; its rows link to their sweeps on the provenance page
    first = next(i for i, ln in enumerate(text.splitlines()) if ln.startswith("|"))
    assert first < 40
    raw = document.render(mis, rob, tmp_path / "img", tmp_path / "results.md")
    assert "| [conv_se](provenance.md#misalignment-conv-se-none) | mAP |" in raw
    prov = document.render_provenance(mis, rob)
    assert '| <a id="misalignment-conv-se-none"></a>conv_se | 0, 1, 2 | ' in prov
    assert "[`misalignment_seed0`](#sweep-misalignment-seed0)" in prov
    assert '<a id="sweep-misalignment-seed0"></a>' in prov
    assert "None: every expected cell has a finished job" in text


def test_bad_world_fails_everything(tmp_path):
    mis, rob = grids(make_world(tmp_path, bad_world()))
    checks = {v.key: v for v in judge.sensor_checks(mis, rob)}
    assert {k: v.verdict for k, v in checks.items()} == {"a": FAIL, "b": FAIL, "c": FAIL}
    b = "\n".join(checks["b"].lines)
    assert "loss at trans100: 55.00 − 53.00 = 2.00 points, 3.6 % of clean" in b and "too small" in b
    assert ("loss(trans10) = 4.00 vs loss(trans100) = 2.00, not decisively larger (paired over 3 "
            "seeds: mean difference +2.00, std 0.00, 95% t-interval [+2.00, +2.00]") in b
    assert "violated" in b and "loss(rot1)" in b and b.count("violated") == 1
    assert "lidar_only: 18.00 / 45.00 = 40.0% kept" in checks["c"].lines[0]
    claims = {v.key: v for v in judge.paper_claims(mis, rob)}
    assert {k: v.verdict for k, v in claims.items()} == {
        "clean": NOT_REPRODUCED, "robust": NOT_REPRODUCED, "aug": NOT_REPRODUCED,
        "concat": NOT_REPRODUCED}
    assert "margin -3.00 points: conv_se 55.00 vs next best ours 58.00" in claims["clean"].summary
    assert "smallest gain -3.00 points at robustness/points50" in claims["aug"].summary
    assert "margin -4.00 points: concat 52.00 vs next worst conv 48.00" in claims["concat"].summary


def test_sensor_checks_ask_for_the_balance_of_real_data(tmp_path):
    """A world the old margins (3 points each) passed: the camera at 0.3 of the LiDAR, fusion
    +3.5 points and conv_se losing 6 % at trans100 fail (a) and (b) now."""
    w = good_world()
    mis, rob = w["misalignment"], w["robustness"]
    rob[("camera_only", "none")] = 13.5          # 0.30 of lidar_only's 45
    rob[("conv_se", "none")] = 48.5              # +3.5 over lidar_only, +35 over camera_only
    mis[("conv_se", "trans100")] = 55.0 * 0.94   # 3.3 points, 6 % of clean
    mis_grid, rob_grid = grids(make_world(tmp_path, w))
    checks = {v.key: v for v in judge.sensor_checks(mis_grid, rob_grid)}
    assert checks["a"].verdict == FAIL and checks["b"].verdict == FAIL
    assert "below 4 points" in checks["a"].summary and "0.30 of the LiDAR" in checks["a"].summary
    assert "loss at trans100 6.0 % < 7 %" in checks["b"].summary
    assert "loss at rot3" not in checks["b"].summary  # 15 % of clean, decisive: it holds


def test_one_seed_rules(tmp_path):
    w = good_world()
    mis_v = w["misalignment"]
    mis_v[("ours", "none")] = 54.5       # conv_se ahead by 0.5 < 1 point: inconclusive
    mis_v[("conv_se", "trans10")] = 55.0 - 11.4  # loss 11.4 vs trans100's 11.0: within 0.5
    mis, rob = grids(make_world(tmp_path, w, offsets=(0.0,)))
    checks = {v.key: v for v in judge.sensor_checks(mis, rob)}
    assert checks["a"].verdict == INCONCLUSIVE and "one seed" in checks["a"].summary
    assert checks["b"].verdict == PASS
    assert "one seed: no interval (difference +0.40); tolerance 0.5): ok" in "\n".join(checks["b"].lines)
    claims = {v.key: v for v in judge.paper_claims(mis, rob)}
    # one shared seed: no interval, so even concat's 3-point gap decides nothing
    assert {v.verdict for v in claims.values()} == {UNCLEAR}
    assert "paired, one seed: no interval (difference +0.50)" in claims["clean"].summary
    assert "no interval (difference +3.00)" in claims["concat"].summary

    worse = good_world()
    worse["robustness"][("conv_se", "none")] = 47.0  # 2 points over lidar_only
    worse["misalignment"][("conv_se", "trans10")] = 55.0 - 11.6  # 0.6 over: violated
    mis, rob = grids(make_world(tmp_path / "worse", worse, offsets=(0.0,)))
    assert verdicts(judge.sensor_checks(mis, rob))["a"] == FAIL
    assert verdicts(judge.sensor_checks(mis, rob))["b"] == FAIL


def test_unpaired_rule_only_for_cells_without_a_shared_seed(tmp_path):
    # conv_se ran at seed 1 only, every other step at seed 0 only: nothing to pair
    w = good_world()["misalignment"]
    conv_se = [("conv_se", c) for c in MIS_CORRS]
    others = [(m, c) for m in MIS_METHODS if m != "conv_se" for c in MIS_CORRS]
    dirs = [make_sweep(tmp_path / "s0", "misalignment", w, 0, skip=conv_se),
            make_sweep(tmp_path / "s1", "misalignment", w, 1, skip=others)]
    clean = judge.claim_conv_se_best_clean(judge.load_grid("misalignment", dirs))
    assert clean.verdict == REPRODUCED  # 5 points > the one-seed threshold of 1 point
    assert "unpaired (no shared seed): threshold 1.00 (one seed)" in clean.summary


def test_margins_over_shared_seeds_say_so(tmp_path):
    # add and ours + aug at seed 0 only, the rest at seeds 0-2 (offsets -0.5, 0, +0.5): the
    # verdicts pair seed 0 alone, and the text must give that seed's difference, not the
    # difference of means over other seed sets
    w = good_world()["misalignment"]
    w[("add", "none")] = 60.0  # add leads conv_se on clean, and only at seed 0
    late = [(m, c) for m in ("add", "ours_aug") for c in MIS_CORRS]
    dirs = [make_sweep(tmp_path / f"s{s}", "misalignment", w, s, off, skip=late if s else ())
            for s, off in enumerate((-0.5, 0.0, 0.5))]
    mis = judge.load_grid("misalignment", dirs)
    clean = judge.claim_conv_se_best_clean(mis)
    assert clean.summary.startswith(
        "margin -5.00 points over the 1 shared seed: conv_se 55.00 vs next best add 59.50")
    aug = judge.claim_augmentation_helps(mis, None)
    line = next(x for x in aug.lines if x.startswith("misalignment / none:"))
    assert line.startswith("misalignment / none: ours + aug 55.00 (n=1), ours 53.00 ± 0.50 (n=3): "
                           "difference +2.50 over the 1 shared seed: ")  # not 55.00 − 53.00 = +2.00
    assert "smallest gain +2.50 points at misalignment/none" in aug.summary


def test_shared_seed_noise_cancels_in_pairs(tmp_path):
    # offsets -3, 0, 3 shared by every method: each cell's std is 3, so the unpaired rule
    # (2 x pooled std = 6) would call margins of 2-4 points noise; the per-seed differences do not
    # move, so the paired rule decides them.
    w = good_world()
    w["robustness"][("lidar_only", "none")] = 51.0  # conv_se 4 ahead at every seed
    mis, rob = grids(make_world(tmp_path, w, offsets=(-3.0, 0.0, 3.0)))
    a = judge.check_fusion_helps(rob)
    assert a.verdict == PASS and "paired over 3 seeds: mean difference +4.00" in a.lines[0]
    claims = {v.key: v for v in judge.paper_claims(mis, rob)}
    assert claims["clean"].verdict == REPRODUCED  # 2 points at every seed
    assert claims["concat"].verdict == REPRODUCED and claims["aug"].verdict == REPRODUCED
    lead = [55.0 + o for o in (-3.0, 0.0, 3.0)], [50.0 + o for o in (-3.0, 0.0, 3.0)]
    assert stats.unpaired(*lead, one_seed_threshold=1.0).side == 0  # 5 points < 6: inconclusive


def test_a_seed_retrained_on_other_streams_is_not_a_pair(tmp_path):
    # conv_se 2 ahead of ours at every seed; at seed 0 ours was retrained elsewhere (streams T,
    # conv_se's are S) and lost 6 more points, and lidar_only's seed-0 model is not conv_se's stream
    w = good_world()
    w["robustness"][("lidar_only", "none")] = 51.0
    s = {"lidar_only": "aa" * 32, "camera_only": "bb" * 32}
    named = {"conv_se": s, "ours": {"lidar_only": "cc" * 32, "camera_only": "dd" * 32},
             "lidar_only": {"lidar_only": "ee" * 32}, "camera_only": {"camera_only": "bb" * 32}}
    dirs = {kind: [make_sweep(tmp_path / f"{kind}{seed}", kind, w[kind], seed, off,
                              extra={("ours", c): -6.0 for c in MIS_CORRS} if seed == 0 else None,
                              streams=named if seed == 0 else None)
                   for seed, off in enumerate((-3.0, 0.0, 3.0))] for kind in ("misalignment", "robustness")}
    mis, rob = grids(dirs)
    clean = judge.claim_conv_se_best_clean(mis)
    assert "paired over 2 seeds: mean difference +2.00, std 0.00" in clean.summary, clean.summary
    a = judge.check_fusion_helps(rob)
    assert "paired over 2 seeds: mean difference +4.00" in a.lines[0]  # lidar_only: seed 0 left out
    assert "paired over 3 seeds" in a.lines[1]  # camera_only: its seed-0 model is conv_se's stream


def test_issue_example_paired_decisive_unpaired_inconclusive(tmp_path):
    # the issue's records: conv_se beat ours at every seed by +1.30, +2.41, +1.67 clean mAP, on
    # top of seed noise of ±3 points that both share
    w = good_world()
    w["misalignment"][("ours", "none")] = 55.0
    extras = [{("ours", "none"): -d} for d in (1.30, 2.41, 1.67)]
    mis, _ = grids(make_world(tmp_path, w, offsets=(-3.0, 0.0, 3.0), kinds=("misalignment",),
                              extras=extras))
    clean = judge.claim_conv_se_best_clean(mis)
    assert clean.verdict == REPRODUCED
    assert "mean difference +1.79, std 0.57, 95% t-interval [+0.39, +3.20]" in clean.summary
    assert "exact sign-flip test p = 0.25 (smallest possible with 3 seeds: 0.25)" in clean.summary
    seeds = {m: list(mis.per_seed(mis.method(m), "none").values()) for m in ("conv_se", "ours")}
    unp = stats.unpaired(seeds["conv_se"], seeds["ours"], one_seed_threshold=1.0)
    assert unp.side == 0 and "threshold 5.87" in unp.test  # about 6 points, as the issue says


def test_independent_noise_leaves_a_claim_inconclusive(tmp_path):
    # conv_se ahead of ours at two seeds, behind at the third: the interval holds zero
    w = good_world()
    w["misalignment"][("ours", "none")] = 55.0
    extras = [{("ours", "none"): -d} for d in (2.0, 1.5, -2.5)]
    mis, _ = grids(make_world(tmp_path, w, kinds=("misalignment",), extras=extras))
    clean = judge.claim_conv_se_best_clean(mis)
    assert clean.verdict == UNCLEAR and "t-interval [-" in clean.summary


def test_check_c_reports_each_fusion_model(tmp_path):
    w = good_world()
    w["robustness"][("conv_se", "layers1")] = 0.1 * 55.0  # conv_se keeps less than lidar_only
    mis, rob = grids(make_world(tmp_path, w, kinds=("robustness",)))
    c = judge.check_lidar_degradation(rob)
    assert c.verdict == PASS and "ours keep more" in c.summary
    assert any(line.startswith("conv_se:") and "<= lidar_only" in line for line in c.lines)
    assert any(line.startswith("ours:") and "> lidar_only" in line for line in c.lines)
    w["robustness"][("ours", "layers1")] = 0.1 * 53.0
    mis, rob = grids(make_world(tmp_path / "both", w, kinds=("robustness",)))
    c = judge.check_lidar_degradation(rob)
    assert c.verdict == FAIL and "no fusion model keeps more" in c.summary


def test_check_c_is_paired_over_seeds(tmp_path):
    # ours keeps more of its mAP than lidar_only on the means (conv_se less at every seed), but
    # at one seed of three it keeps less: the per-seed fractions do not decide it
    w = good_world()
    w["robustness"][("conv_se", "layers1")] = 0.1 * 55.0
    w["robustness"][("ours", "layers1")] = 0.25 * 53.0
    extras = [{("ours", "layers1"): d} for d in (3.0, 2.0, -4.0)]
    _, rob = grids(make_world(tmp_path, w, kinds=("robustness",), extras=extras))
    c = judge.check_lidar_degradation(rob)
    assert c.verdict == INCONCLUSIVE and "decisively" in c.summary
    assert any(line.startswith("ours:") and "not decisively more" in line
               and "t-interval [-" in line for line in c.lines)
    # the same fractions at one seed are read as they are
    _, rob = grids(make_world(tmp_path / "one", w, kinds=("robustness",), offsets=(0.0,),
                              extras=extras[:1]))
    assert judge.check_lidar_degradation(rob).verdict == PASS


def test_augmentation_claim_judges_the_clean_column_once(tmp_path):
    mis, rob = grids(make_world(tmp_path, good_world()))
    aug = judge.claim_augmentation_helps(mis, rob)
    columns = len(MIS_CORRS) + len(ROB_CORRS) - 1
    assert aug.summary.startswith(f"{columns} columns: {columns} helped")
    assert "robustness / none: the clean column, judged once above" in aug.lines
    # the robustness grid alone still judges its clean column
    _, rob_only = grids(make_world(tmp_path / "rob", good_world(), kinds=("robustness",)))
    alone = judge.claim_augmentation_helps(None, rob_only)
    assert any(line.startswith("robustness / none: ours + aug") for line in alone.lines)


def test_augmentation_clean_column_pools_the_seeds_of_both_grids(tmp_path):
    # seed 3 of ours and ours + aug only in the robustness grid: the clean column, judged once,
    # counts it (the same models on the same clean split), so 4 seeds, not the first grid's 3
    dirs = make_world(tmp_path, good_world())
    dirs["robustness"].append(make_sweep(tmp_path / "robustness_seed3", "robustness",
                                         good_world()["robustness"], 3, 1.0))
    mis, rob = grids(dirs)
    aug = judge.claim_augmentation_helps(mis, rob)
    line = next(x for x in aug.lines if "/ none: ours + aug" in x)
    assert line.startswith("misalignment + robustness / none: ours + aug 55.75 − ours 53.25 = +2.50")
    assert "paired over 4 seeds" in line
    assert "paired over 3 seeds" in next(x for x in aug.lines if x.startswith("misalignment / trans10:"))
    assert "paired over 4 seeds" in next(x for x in aug.lines if x.startswith("robustness / layers1:"))


def test_missing_grid_and_cells_are_reported_not_fatal(tmp_path):
    dirs = make_world(tmp_path, good_world(), kinds=("misalignment",),
                      skip=(("ours_aug", "rot3"),), fail=(("fc", "trans10"),))
    mis, rob = grids(dirs)
    assert rob is None
    checks = verdicts(judge.sensor_checks(mis, rob))
    assert checks == {"a": INCONCLUSIVE, "b": PASS, "c": INCONCLUSIVE}
    claims = {v.key: v for v in judge.paper_claims(mis, rob)}
    # Every misalignment column supports augmentation, but rot3 and the robustness grid
    # are not there to judge.
    assert claims["aug"].verdict == UNCLEAR
    assert "misalignment/rot3 missing" in claims["aug"].summary
    assert "no robustness grid" in claims["aug"].summary
    assert claims["robust"].verdict == UNCLEAR  # fc left out: it might be the most robust
    out = tmp_path / "docs" / "results.md"
    document.write_results(dirs["misalignment"], [], out)
    text = out.read_text()
    assert "No robustness sweep was given (`--robustness`)" in text
    assert "- robustness: no sweep given" in text
    assert re.search(r"- misalignment: failed: fc / trans10 \(seed 0\) in misalignment_seed0/"
                     r"\S+: RuntimeError: boom", text)
    assert "missing: ours + aug / rot3 (seed 2)" in text
    assert "`misalignment_seed0` | misalignment | 0 | 46 / 1 / 1 (of 48) |" in \
        (out.parent / "provenance.md").read_text()
    assert (out.parent / "img" / "misalignment.png").is_file()


def test_empty_sweep_and_no_sweep(tmp_path):
    (tmp_path / "empty").mkdir()
    mis = judge.load_grid("misalignment", [tmp_path / "empty"])
    assert mis.table is None
    text = document.render(mis, None, tmp_path / "img", tmp_path / "r.md")
    assert "hold no job yet" in text and "- misalignment: no job found" in text
    assert {v.verdict for v in judge.paper_claims(mis, None)} == {UNCLEAR}
    with pytest.raises(ValueError, match="at least one sweep"):
        document.write_results([], [], tmp_path / "r.md")
    with pytest.raises(FileNotFoundError, match="sweep directory not found"):
        judge.load_grid("robustness", [tmp_path / "nope"])


def test_provenance_header(tmp_path):
    dirs = make_world(tmp_path, good_world(), offsets=(0.0, 0.1), kinds=("misalignment",),
                      commit="deadbeef-dirty")
    for i, sweep in enumerate(dirs["misalignment"]):
        jobs = sorted(sweep.glob("*/metrics.json"))
        for k, path in enumerate(jobs):  # seed i: metrics.json written over 47 * 10 s
            os.utime(path, (1_000_000 + 10 * k + 5000 * i,) * 2)
        os.utime(sweep / "multirun.yaml", (1_000_000 - 600 + 5000 * i,) * 2)
    mis, _ = grids(dirs)
    assert "```\nCMD\n```" in document.render(mis, None, tmp_path / "img", tmp_path / "results.md",
                                           command="CMD")
    text = document.render_provenance(mis, None, command="CMD")
    assert "```\nCMD\n```" in text
    for seed in (0, 1):
        assert (f"python -m fusionlab -m experiment=misalignment_grid seed={seed} "
                f"hydra.sweep.dir={tmp_path}/misalignment_seed{seed}\n") in text
    assert "(cwd /somewhere)" in text and "Swept: method: add,concat," in text
    assert "- `deadbeef-dirty`: 96 finished jobs" in text and "uncommitted changes" in text
    # 8 trainings x 100 s and 48 evaluations x 2 s per seed; 470 s between first and last
    # metrics.json, 1070 s from multirun.yaml to the last one.
    row = next(ln for ln in text.splitlines() if "`misalignment_seed1` |" in ln)
    assert row == ('| <a id="sweep-misalignment-seed1"></a>`misalignment_seed1` | misalignment | 1 | '
                   "48 / 0 / 0 (of 48) | 0.22 h (800 s) | 0.03 h (96 s) | 0.13 h (470 s) | 0.30 h (1070 s) |")
    assert "Total over all jobs: training 0.44 h (1600 s), evaluation 0.05 h (192 s)" in text
    assert "Seeds in the misalignment grid: 0, 1." in text
    assert "**Machine that generated this report**" in text and "torch threads" in text

    recorded = make_sweep(tmp_path / "rec", "misalignment", good_world()["misalignment"], 0,
                          machine={"cpu": "TestCPU 9000", "cpu_count": 2})
    text = document.render_provenance(judge.load_grid("misalignment", [recorded]), None)
    assert "Recorded by the jobs themselves" in text
    assert "- 48 jobs: cpu TestCPU 9000, cpu_count 2" in text
    assert "Machine that generated this report" not in text


def test_wall_time_from_recorded_timestamps_not_mtimes(tmp_path):
    """A git checkout resets mtimes; the start/finish times in metrics.json are what counts."""
    sweep = make_sweep(tmp_path / "misalignment_seed0", "misalignment",
                       good_world()["misalignment"], 0)
    for k, path in enumerate(sorted(sweep.glob("*/metrics.json"))):
        doc = json.loads(path.read_text())
        doc["timing"].update(started_at=2_000_000 + 10 * k - 3, finished_at=2_000_000 + 10 * k)
        path.write_text(json.dumps(doc))
        os.utime(path, (9_000_000,) * 2)  # as if just checked out
    os.utime(sweep / "multirun.yaml", (9_000_000,) * 2)
    text = document.render_provenance(judge.load_grid("misalignment", [sweep]), None)
    row = next(ln for ln in text.splitlines() if "`misalignment_seed0` |" in ln)
    # 48 jobs finish 10 s apart: 470 s first to last, 473 s from the first job's start.
    assert row.endswith("| 0.13 h (470 s) | 0.13 h (473 s) |"), row
    csv_path = report.write_report(sweep, plot=False, echo=False)["csv"]
    with csv_path.open() as f:
        first = next(csv.DictReader(f))
    assert float(first["started_at"]) == 1_999_997 and float(first["finished_at"]) == 2_000_000


def test_duplicate_seed_across_pooled_sweeps_counted_once(tmp_path):
    w = good_world()["misalignment"]
    a = make_sweep(tmp_path / "a" / "sweep", "misalignment", w, 0)
    b = make_sweep(tmp_path / "b" / "sweep", "misalignment", w, 0, offset=5.0)
    mis = judge.load_grid("misalignment", [a, b])
    s = mis.stat(mis.method("conv_se"), "none")
    assert (round(s.mean, 6), s.n) == (55.0, 1)
    assert any(i.startswith("duplicate: conv_se / none (seed 0)") for i in mis.table.issues)


def test_cli_writes_document_and_images(tmp_path):
    dirs = make_world(tmp_path, good_world())
    out = tmp_path / "docs" / "results.md"
    env = dict(os.environ, OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    args = [sys.executable, "-m", "fusionlab.analysis", "results", "--misalignment",
            *map(str, dirs["misalignment"]), "--robustness", *map(str, dirs["robustness"]),
            "--out", str(out), "--img-dir", str(tmp_path / "docs" / "figs")]
    proc = subprocess.run(args, capture_output=True, text=True, cwd=REPO, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    text = out.read_text()
    links = re.findall(r"!\[[^]]*\]\(([^)]+)\)", text)
    # the robustness grid holds the single-sensor references, so its fusion steps get their own
    # figure too (the misalignment world here has no reference to squeeze them)
    assert links == ["figs/misalignment.png", "figs/robustness.png", "figs/robustness_fusion.png"]
    for link in links:
        assert (out.parent / link).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    figs = out.parent / "figs"
    assert (figs / "robustness.png").read_bytes() != (figs / "robustness_fusion.png").read_bytes()
    assert "python -m fusionlab.analysis results --misalignment" in text
    assert text.count("**PASS**") == 3 and text.count("**reproduced**") == 4
    assert "torch threads 1 (OMP_NUM_THREADS=1)" in (out.parent / "provenance.md").read_text()
    # a missing sweep directory is one line and exit 2
    bad = subprocess.run([sys.executable, "-m", "fusionlab.analysis", "results", "--robustness",
                          str(tmp_path / "nope"), "--out", str(tmp_path / "x.md")],
                         capture_output=True, text=True, cwd=REPO, env=env, timeout=120)
    assert bad.returncode == 2 and "sweep directory not found" in bad.stderr
    none = subprocess.run([sys.executable, "-m", "fusionlab.analysis", "results", "--out",
                           str(tmp_path / "x.md")],
                          capture_output=True, text=True, cwd=REPO, env=env, timeout=120)
    assert none.returncode == 2 and "at least one sweep" in none.stderr
    assert not (tmp_path / "x.md").exists()


def test_command_line_value_of_a_swept_key_is_what_was_swept(tmp_path):
    # ``method=lidar_only,conv_se`` on the command line replaces the experiment's method list.
    narrow = tmp_path / "narrow"
    narrow.mkdir()
    (narrow / "multirun.yaml").write_text(json.dumps({"hydra": {
        "sweeper": {"params": {"method": "add,concat,conv_se", "corruption": "none,rot3"}},
        "overrides": {"hydra": ["hydra.mode=MULTIRUN"],
                      "task": ["experiment=misalignment_grid", "method=lidar_only,conv_se"]},
    }}))
    command, _, params = sweep_command(narrow)
    assert command == "python -m fusionlab -m experiment=misalignment_grid method=lidar_only,conv_se"
    assert params == {"method": "lidar_only,conv_se", "corruption": "none,rot3"}


def test_best_step_is_not_claimed_when_paper_steps_are_missing(tmp_path):
    # Only conv_se and ours ran: conv_se leads them, but an absent step could still beat it.
    others = [m for m in MIS_METHODS if m not in ("conv_se", "ours")]
    skip = tuple((m, c) for m in others for c in MIS_CORRS)
    dirs = make_world(tmp_path, good_world(), kinds=("misalignment",), skip=skip)
    mis, _ = grids(dirs)
    clean = judge.claim_conv_se_best_clean(mis)
    assert clean.verdict == UNCLEAR
    assert "not in the grid: add, concat, fc, conv, conv_encdec" in clean.summary


def test_bootstrap_per_cell_from_saved_predictions(tmp_path):
    import numpy as np
    from test_stats import _boxes

    from fusionlab.eval.nuscenes import PRESETS, evaluate
    from fusionlab.records import JobRecord, save_predictions

    dirs = make_world(tmp_path, good_world(), offsets=(0.0,), kinds=("robustness",))
    rob = judge.load_grid("robustness", dirs["robustness"])
    text = document.render(None, rob, tmp_path / "img", tmp_path / "results.md", resamples=50)
    assert "Bootstrap over val samples unavailable: no job of this grid saved" in text
    # conv_se's jobs saved their boxes (hand-made, fewer found under heavier corruption)
    rng = np.random.default_rng(3)
    for row in rob.rows:
        if row["method"].fusion == "conv_se" and row["method"].augment == "none":
            job = Path(row["job_dir"])
            gt, pred = _boxes(rng, 12, miss=0.3)
            rec = JobRecord.read(job)
            rec.metrics["mAP"] = evaluate(gt, pred, "synthetic")["mAP"]
            rec.predictions = save_predictions(job, gt, pred, PRESETS["synthetic"].to_dict())
            rec.write(job)
    rob = judge.load_grid("robustness", dirs["robustness"])
    text = plain(document.render(None, rob, tmp_path / "img", tmp_path / "results.md", resamples=50))
    section = text.split("### Evaluation noise (robustness)")[1].split("## ")[0]
    row = next(line for line in section.splitlines() if line.startswith("| conv_se |"))
    assert "n/a" not in row and row.count("[") == len(ROB_CORRS)
    assert "percentile bootstrap interval over the 12 val samples (50 resamples" in section
    assert "n/a (28 cells): no saved predictions." in section
    job = next(Path(r["job_dir"]) for r in rob.rows if r["method"].fusion == "conv_se")
    cached = json.loads((job / "bootstrap.json").read_text())
    assert [len(v["draws"]) for v in cached.values()] == [50]
    assert plain(document.render(None, rob, tmp_path / "img", tmp_path / "results.md", resamples=50)) == text


def test_table_iii_drops_beside_the_paper(tmp_path):
    """The paper's drops come from its Table III; the grid's are per seed, then mean ± std."""
    from fusionlab.analysis.paper import grid_drops, paper_drop, table_iii_section

    assert paper_drop("conv_se", "none", "rot3") == pytest.approx(100 * (46.40 - 57.20) / 57.20)
    assert paper_drop("ours", "last_epoch_noise", "trans100") == pytest.approx(
        100 * (53.92 - 56.34) / 56.34)
    assert paper_drop("lidar_only", "none", "rot3") is None
    w = good_world()["misalignment"]
    # seed 1 loses 1 point more at rot3: its drop is -(0.15 * 55 + 1) / 56 of its clean 56
    sweeps = [make_sweep(tmp_path / "s0", "misalignment", w, 0),
              make_sweep(tmp_path / "s1", "misalignment", w, 1, offset=1.0,
                         extra={("conv_se", "rot3"): -1.0})]
    grid = judge.load_grid("misalignment", sweeps)
    drops = grid_drops(grid, "conv_se", "none", "rot3")
    assert sorted(drops) == pytest.approx(sorted([-15.0, 100 * (-0.15 * 55 - 1) / 56]))
    text = "\n".join(table_iii_section(grid))
    mean = sum(drops) / 2
    std = stats.sample_std(drops)
    assert "| conv_se | " in text and f"-18.9 / {mean:+.1f} ± {std:.1f} (n=2)" in text
    assert "No misalignment sweep" in "\n".join(table_iii_section(None))


def test_range_section_gives_each_band_its_drop(tmp_path):
    from fusionlab.analysis.paper import range_section

    w = good_world()["misalignment"]
    root = make_sweep(tmp_path / "s0", "misalignment", w, 0)
    for job in root.iterdir():  # bands: clean 60 / 50 / 40, rot3 loses 1 / 2 / 4 points
        if not (job / "metrics.json").is_file():
            continue
        doc = json.loads((job / "metrics.json").read_text())
        rot3 = doc["choices"]["corruption"] == "rot3"
        doc["metrics"]["by_range"] = {
            band: {"mAP": (clean - (loss if rot3 else 0.0)) / 100.0}
            for band, clean, loss in (("0-10m", 60, 1), ("10-20m", 50, 2), ("20m+", 40, 4))}
        (job / "metrics.json").write_text(json.dumps(doc))
    text = "\n".join(range_section(judge.load_grid("misalignment", [root])))
    assert "| conv_se | 0-10m | 60.00 (n=1) | -1.7 (n=1) | +0.0 (n=1) |" in text
    assert "| conv_se | 20m+ | 40.00 (n=1) | -10.0 (n=1) | +0.0 (n=1) |" in text
    assert "no per-distance AP" in "\n".join(
        range_section(judge.load_grid("misalignment", [make_sweep(tmp_path / "s1", "misalignment", w, 1)])))
