"""The corruption suite's report (fusionlab.analysis.suite) on hand-made sweeps."""

from __future__ import annotations

import json
from statistics import mean, stdev

import pytest

from fusionlab.analysis import cli, report, sweep
from fusionlab.analysis.labels import Method
from fusionlab.analysis.suite import build_suite, format_suite_latex, format_suite_markdown
from tests.test_analysis_report import make_job

FAMILIES = {"fog": "Fog", "snow": "Snow"}
# NDS per (method, seed): clean, then per family its severities 1..3; mAP = NDS - 0.1
NDS = {
    ("conv_se", 0): (0.60, {"fog": (0.54, 0.48, 0.42), "snow": (0.57, 0.51, 0.45)}),
    ("conv_se", 1): (0.62, {"fog": (0.56, 0.50, 0.40), "snow": (0.58, 0.52, 0.44)}),
    ("ours", 0): (0.50, {"fog": (0.50, 0.45, 0.40), "snow": (0.49, 0.47, 0.30)}),
    ("ours", 1): (0.52, {"fog": (0.50, 0.46, 0.44), "snow": (0.50, 0.45, 0.35)}),
}


def corruption_node(name: str, family: str | None, severity: int | None) -> dict:
    if family is None:
        return {"name": "none", "family": "clean", "severity": None, "family_order": 0}
    return {"name": name, "family": family, "severity": severity, "label": f"{FAMILIES[family]} {severity}",
            "tex": f"{FAMILIES[family]} {severity}", "tick": f"S{severity}",
            "family_title": FAMILIES[family], "family_tex": FAMILIES[family] + r" \& co",
            "family_order": 12 + list(FAMILIES).index(family),
            "effects": {family: {"fn": f"fusionlab.corrupt.weather.{family}"}}}


def suite_job(root, num, fusion, corruption, seed, nds, family=None, severity=None, bands=None):
    job = make_job(root, num, fusion, corruption, seed=seed, NDS=nds, mAP=nds - 0.1,
                   extra={"config": {"fusion": {"name": fusion},
                                     "corruption": corruption_node(corruption, family, severity)}})
    if bands is not None:
        doc = json.loads((job / "metrics.json").read_text())
        doc["metrics"]["by_range"] = {b: {"mAP": v} for b, v in bands.items()}
        (job / "metrics.json").write_text(json.dumps(doc))
    return job


def suite_sweep(root, methods=("conv_se", "ours"), bands=False):
    num = 0
    for (fusion, seed), (clean, fams) in NDS.items():
        if fusion not in methods:
            continue
        for _ in range(3):  # the suite evaluates clean once per severity
            suite_job(root, num, fusion, "none", seed, clean,
                      bands={"0-10m": clean, "10-20m": clean / 2, "20m+": 0.1 * seed} if bands else None)
            num += 1
        for fam, values in fams.items():
            for sev, v in enumerate(values, 1):
                suite_job(root, num, fusion, f"{fam}_s{sev}", seed, v, fam, sev,
                          bands={"0-10m": v, "10-20m": v / 2, "20m+": 0.1 * seed} if bands else None)
                num += 1
    return root


def by_hand(method, fam, metric, baseline="conv_se"):
    """RA, RRA, CE, RR of one method and family per seed, from the formulas in the issue."""
    shift = 0.1 if metric == "mAP" else 0.0
    out = {"RA": [], "RRA": [], "CE": [], "RR": []}
    for seed in (0, 1):
        clean, fams = NDS[(method, seed)]
        m = [v - shift for v in fams[fam]]
        b = [v - shift for v in NDS[(baseline, seed)][1][fam]]
        c = clean - shift
        out["RA"].append((m[0] / c + m[1] / c + m[2] / c) / 3)
        out["RRA"].append((m[0] + m[1] + m[2]) / (b[0] + b[1] + b[2]) - 1)
        out["CE"].append(((1 - m[0]) + (1 - m[1]) + (1 - m[2])) / ((1 - b[0]) + (1 - b[1]) + (1 - b[2])))
        out["RR"].append((m[0] + m[1] + m[2]) / (3 * c))
    return out


def md_rows(text: str, metric: str) -> dict[tuple[str, str], list[str]]:
    """(score, method) -> cells of the ``### On <metric>`` table."""
    part = text.split(f"### On {metric}")[1].split("###")[0].split("## ")[0]
    rows, score = {}, None
    for line in part.splitlines():
        if line.startswith("| ") and not line.startswith("| Score"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            score = cells[0] or score
            rows[(score, cells[1])] = cells[2:]
    return rows


def test_scores_equal_hand_computed(tmp_path):
    suite = build_suite(sweep.collect(suite_sweep(tmp_path)))
    assert suite is not None and suite.families == ["fog", "snow"]
    assert [suite.table.label(m) for m in suite.methods] == ["conv_se", "ours"]
    ours = Method("ours")
    for metric in ("NDS", "mAP"):
        fam_means = {}
        for fam in FAMILIES:
            hand = by_hand("ours", fam, metric)
            got = suite.scores[metric][ours][fam]
            for score, per_seed in hand.items():
                assert got[score]["mean"] == pytest.approx(mean(per_seed), abs=1e-12)
                assert got[score]["std"] == pytest.approx(stdev(per_seed), abs=1e-12)
                assert got[score]["n"] == 2
            fam_means[fam] = hand
        # mRA etc.: per seed the mean over the families, then mean ± std over seeds
        for score, name in (("RA", "mRA"), ("RRA", "mRRA"), ("CE", "mCE"), ("RR", "mRR")):
            per_seed = [(fam_means["fog"][score][s] + fam_means["snow"][score][s]) / 2 for s in (0, 1)]
            assert suite.scores[metric][ours]["mean"][name]["mean"] == pytest.approx(mean(per_seed), abs=1e-12)
            assert suite.scores[metric][ours]["mean"][name]["std"] == pytest.approx(stdev(per_seed), abs=1e-12)
    # the baseline against itself: RRA 0, CE 1
    base = suite.scores["NDS"][Method("conv_se")]["fog"]
    assert base["RRA"]["mean"] == pytest.approx(0.0) and base["CE"]["mean"] == pytest.approx(1.0)
    # the Markdown shows them in %, mean ± std
    rows = md_rows(format_suite_markdown(suite), "NDS")
    ra = by_hand("ours", "fog", "NDS")["RA"]
    assert rows[("RA", "ours")][0] == f"{100 * mean(ra):.2f} ± {100 * stdev(ra):.2f}"
    ce = by_hand("ours", "snow", "NDS")["CE"]
    assert rows[("CE", "ours")][1] == f"{100 * mean(ce):.2f} ± {100 * stdev(ce):.2f}"
    assert len(rows) == 8  # 4 scores x 2 methods


def test_report_writes_suite_files(tmp_path):
    paths = report.write_report(suite_sweep(tmp_path, bands=True), echo=False)
    for key, name in (("suite_md", "robustness.md"), ("suite_tex", "robustness.tex"),
                      ("suite_png", "robustness.png")):
        assert paths[key] == tmp_path / name
    assert (tmp_path / "robustness.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (tmp_path / "robustness.md").read_text()
    assert "the baseline is `conv_se`" in md and "## AP by distance from the ego" in md
    # per-distance AP per cell: ours / fog_s1, mean ± std over its two seeds
    line = next(ln for ln in md.split("## AP by distance")[1].splitlines()
                if ln.startswith("| ") and "mAP.20m+" in ln)
    assert "5.00 ± 7.07" in line  # 0.1 * seed over seeds 0 and 1, in %


def test_missing_baseline_is_a_note_not_a_crash(tmp_path):
    suite_sweep(tmp_path, methods=("ours",))
    assert cli.main(["report", str(tmp_path), "--quiet", "--no-plot", "--baseline", "conv_se"]) == 0
    md = (tmp_path / "robustness.md").read_text()
    assert "The baseline `conv_se` is not among this sweep's scored methods" in md
    rows = md_rows(md, "NDS")
    assert rows[("RRA", "ours")] == ["—", "—", "—"] and rows[("CE", "ours")] == ["—", "—", "—"]
    assert rows[("RA", "ours")][0] != "—"
    assert "missing" in (tmp_path / "robustness.tex").read_text()


def test_configurable_baseline(tmp_path):
    suite_sweep(tmp_path)
    report.write_report(tmp_path, echo=False, plot=False, baseline="ours")
    rows = md_rows((tmp_path / "robustness.md").read_text(), "NDS")
    assert rows[("RRA", "ours")][:2] == ["0.00 ± 0.00"] * 2  # itself: 0 at both seeds
    assert rows[("CE", "ours")][:2] == ["100.00 ± 0.00"] * 2


def test_latex_booktabs_and_escaped(tmp_path):
    suite = build_suite(sweep.collect(suite_sweep(tmp_path)))
    tex = format_suite_latex(suite)
    assert r"\toprule" in tex and r"\bottomrule" in tex and r"\midrule" in tex
    assert r"conv\_se" in tex and "conv_se" not in tex.replace(r"conv\_se", "")
    assert r"Fog \& co" in tex and r"RA$_c$" in tex
    assert tex.count(r"\begin{table*}") == tex.count(r"\end{table*}") == 2


def test_no_suite_cells_no_suite_files(tmp_path):
    make_job(tmp_path, 0, "ours", "none")
    make_job(tmp_path, 1, "ours", "rot3")
    paths = report.write_report(tmp_path, echo=False, plot=False)
    assert "suite_md" not in paths and not (tmp_path / "robustness.md").exists()


def test_incomplete_family_left_out_with_a_note(tmp_path):
    suite_sweep(tmp_path)
    for job in tmp_path.glob("*corruption=fog_s3,seed=1"):
        if "fusion=ours" in job.name:
            (job / "metrics.json").unlink()
    suite = build_suite(sweep.collect(tmp_path))
    assert suite.scores["NDS"][Method("ours")]["fog"]["RA"]["n"] == 1
    assert any("ours / fog (seed 1): not every severity finished" in n for n in suite.notes)


def test_callback_takes_the_baseline_from_its_config(tmp_path):
    from omegaconf import OmegaConf

    from fusionlab.analysis.callback import ReportCallback
    from fusionlab.utils import CONFIG_DIR

    conf = OmegaConf.load(f"{CONFIG_DIR}/config.yaml").hydra.callbacks.report
    assert conf.baseline == "conv_se"
    suite_sweep(tmp_path)
    cb = ReportCallback(plot=False, baseline="ours")
    cb.on_multirun_end(OmegaConf.create({"hydra": {"sweep": {"dir": str(tmp_path)}},
                                         "sweep": {"allow_failures": True}}))
    assert "the baseline is `ours`" in (tmp_path / "robustness.md").read_text()


def test_results_document_suite_section(tmp_path):
    root = suite_sweep(tmp_path / "suite_seed01", bands=True)
    (root / "multirun.yaml").write_text(json.dumps({"hydra": {
        "sweeper": {"params": {"corruption.severity": "1,2,3"}},
        "overrides": {"hydra": ["hydra.mode=MULTIRUN"],
                      "task": ["experiment=corruption_suite", "seed=0,1"]}}}))
    out = tmp_path / "docs" / "results.md"
    assert cli.main(["results", "--suite", str(root), "--out", str(out)]) == 0
    text = out.read_text()
    section = text.split("## Corruption suite: robustness scores")[1].split("\n## ")[0]
    assert "python -m fusionlab -m experiment=corruption_suite seed=0,1" in \
        (out.parent / "provenance.md").read_text()  # the commands are on the provenance page
    assert "### Robustness scores (corruption suite)" in section and "#### On mAP" in section
    assert "### AP by distance from the ego" in section
    assert "![RA_c per method and family on NDS and mAP](img/suite.png)" in section
    assert (tmp_path / "docs" / "img" / "suite.png").is_file()
    assert f"--suite {root}" in text  # the regenerating command
    failed = text.split("## Failed and missing cells")[1]
    assert "suite:" not in failed  # the clean column's repeats are by design, not listed


def test_baseline_without_clean_is_missing_and_nothing_crashes(tmp_path):
    suite_sweep(tmp_path)
    for job in tmp_path.glob("*fusion=conv_se*corruption=none*"):
        (job / "metrics.json").unlink()
    paths = report.write_report(tmp_path, echo=False)
    md = paths["suite_md"].read_text()
    assert "Left out of the scores: conv_se (seed 0): no clean value." in md
    assert "The baseline `conv_se` is not among this sweep's scored methods" in md
    assert md_rows(md, "NDS")[("RRA", "ours")] == ["—", "—", "—"]
    assert paths["suite_png"].is_file()


def test_a_cell_without_a_value_counts_as_not_finished(tmp_path):
    suite_sweep(tmp_path)
    job = next(tmp_path.glob("*fusion=ours*corruption=snow_s2,seed=0"))
    doc = json.loads((job / "metrics.json").read_text())
    doc["metrics"]["NDS"] = None
    (job / "metrics.json").write_text(json.dumps(doc))
    suite = build_suite(sweep.collect(tmp_path))
    assert suite.scores["NDS"][Method("ours")]["snow"]["RA"]["n"] == 1
    assert suite.scores["NDS"][Method("ours")]["fog"]["RA"]["n"] == 2
    # seed 0 has no mean over all families: mRA is seed 1's alone
    assert suite.scores["NDS"][Method("ours")]["mean"]["mRA"]["n"] == 1
    hand = by_hand("ours", "fog", "NDS")["RA"][1], by_hand("ours", "snow", "NDS")["RA"][1]
    assert suite.scores["NDS"][Method("ours")]["mean"]["mRA"]["mean"] == pytest.approx(mean(hand), abs=1e-12)


def test_most_robust_step_per_family_and_ours_rank_against_the_misalignment_grid(tmp_path):
    from fusionlab.analysis.claims import load_grid
    from fusionlab.analysis.labels import family_members
    from fusionlab.analysis.suite import ranking_section
    from tests.test_analysis_report import make_job

    suite = build_suite(sweep.collect(suite_sweep(tmp_path / "suite")))
    # misalignment grid: conv_se drops 2 % of its clean mAP everywhere, ours 10 %
    mis_root, num = tmp_path / "mis", 0
    for fusion, kept in (("conv_se", 0.49), ("ours", 0.45)):
        for corruption in ["none", *family_members("misalignment")]:
            make_job(mis_root, num, fusion, corruption, mAP=0.5 if corruption == "none" else kept)
            num += 1
    text = "\n".join(ranking_section(suite, load_grid("misalignment", [mis_root]), metric="mAP"))
    rows = {r.split(" | ")[0].lstrip("| "): r.split(" | ")[1:] for r in text.splitlines() if r.startswith("| ")}
    # fog on mAP, by hand: ours RA 0.875 and 0.873 at seeds 0 and 1, conv_se 0.760 and 0.744:
    # paired differences 11.5 and 12.9 points, whose 95 % t-interval (1 dof) excludes zero
    fog = rows["Fog"]
    assert fog[0].startswith("ours 87.") and fog[1].startswith("conv_se 75.")
    assert "paired, 2 seeds" in fog[2] and fog[2].endswith("**separated**")
    assert fog[3].startswith("conv_se 0.00")  # RRA: conv_se keeps more mAP itself (ours −7.9 %)
    assert fog[4] == "1st of 2 / 2nd of 2 |"
    # ours has the higher mRA here but the larger drop on the misalignment grid
    assert "ours ranks 1st by mRA on mAP here and 2nd by its mean relative mAP drop" in text
    assert "a better rank here" in text
    # without a misalignment grid the section still ranks, and says what it cannot compare
    assert "No misalignment grid was given" in "\n".join(ranking_section(suite, None))


def test_a_seed_on_other_streams_is_scored_against_the_baselines_mean_not_its_seed(tmp_path):
    """At seed 1 ours was retrained on other streams than conv_se's (records' lineage): its RRA
    at seed 1 takes the baseline's seed-mean, as for a seed the baseline lacks; seed 0 (unnamed)
    still pairs with conv_se's seed 0."""
    root = suite_sweep(tmp_path)
    named = {"conv_se": {"lidar_only": "aa" * 32}, "ours": {"lidar_only": "bb" * 32}}
    for path in root.glob("*/metrics.json"):
        doc = json.loads(path.read_text())
        if doc["choices"]["seed"] == 1:
            doc["lineage"] = {"model": "m", "streams": named[doc["choices"]["fusion"]]}
            path.write_text(json.dumps(doc))
    suite = build_suite(sweep.collect(root))
    got = suite.scores["NDS"][Method("ours")]["fog"]["RRA"]
    m = [NDS[("ours", s)][1]["fog"] for s in (0, 1)]
    b = [NDS[("conv_se", s)][1]["fog"] for s in (0, 1)]
    seed_mean = [(x + y) / 2 for x, y in zip(*b)]
    want = [sum(m[0]) / sum(b[0]) - 1, sum(m[1]) / sum(seed_mean) - 1]
    assert got["mean"] == pytest.approx(mean(want), abs=1e-12)
    assert sum(m[1]) / sum(b[1]) - 1 != pytest.approx(want[1])  # the test can tell the two apart
