"""fusionlab.analysis.report: hand-made sweep directories -> grid.csv / .md / .tex / .png."""

from __future__ import annotations

import csv
import json
import logging
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from fusionlab.analysis import labels, report, sweep
from fusionlab.analysis.callback import ReportCallback
from fusionlab.analysis.labels import Method
from fusionlab.analysis.plot import plot_grid
from fusionlab.analysis.render import format_latex, format_markdown
from fusionlab.analysis.table import MISSING, build_table

REPO = Path(__file__).resolve().parents[1]

# The paper's Table III (mAP, NDS in %) with its marks: b = bold (best), u = underlined (second).
CORRS = ["none", "trans10", "trans100", "rot1", "rot3", "trans10_rot1"]
PAPER = {
    ("add", "none"): (
        "55.33 55.27 49.52 53.47 46.73u 53.37", "55.17 52.95 48.23 51.39 45.57 51.47"),
    ("concat", "none"): (
        "47.30 47.29 41.69 46.53 37.43 39.43", "45.34 45.70 41.55 44.80 38.36 40.32"),
    ("fc", "none"): (
        "54.30 53.39 45.82 51.05 43.40 49.97", "53.87 51.18 46.19 49.53 44.22 49.17"),
    ("conv", "none"): (
        "51.06 50.54 44.71 49.79 41.70 44.69", "49.68 48.99 44.79 48.34 42.79 43.91"),
    ("conv_encdec", "none"): (
        "48.72 48.50 41.73 46.75 37.74 47.20", "49.93 48.48 43.90 46.75 41.15 47.34"),
    ("conv_se", "none"): (
        "57.20b 56.23u 49.18 54.51u 46.40 54.08u", "56.65u 53.34u 48.40 52.15u 46.10 51.74u"),
    ("ours", "none"): (
        "55.75 55.08 49.55u 53.53 44.13 52.25", "55.24 52.32 49.00u 51.68 46.11u 50.59"),
    ("ours", "last_epoch_noise"): (
        "56.34u 57.14b 53.92b 55.89b 49.36b 56.15b", "57.02b 54.85b 53.31b 54.44b 51.56b 54.33b"),
}
PAPER_METHODS = ["add", "concat", "fc", "conv", "conv_encdec", "conv_se", "ours", "ours + aug"]


def make_job(root: Path, num: int, fusion: str, corruption: str, augment: str = "none",
             seed: int = 0, mAP: float | None = 0.5, NDS: float | None = 0.5,
             status: str = "ok", write_metrics: bool = True, extra: dict | None = None,
             method: str | None = None) -> Path:
    """One Hydra-like job dir: .hydra/overrides.yaml and (unless told not to) metrics.json.

    With ``method`` the overrides name a conf/method row (as the grids do) instead of
    fusion and augment.
    """
    picks = [f"method={method}"] if method else [f"fusion={fusion}", f"augment={augment}"]
    overrides = picks + [f"corruption={corruption}", f"seed={seed}"]
    job = root / f"{num}_{','.join(overrides)}"
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    if not write_metrics:
        return job
    doc = {
        "status": status,
        "choices": {"data": "synthetic", "backbone": "small", "fusion": fusion,
                    "corruption": corruption, "augment": augment, "seed": seed},
        "num_val_samples": 8,
        "timing": {"train_s": 1.5, "eval_s": 0.5, "total_s": 2.0},
        "config": {"fusion": {"name": fusion}},
        "git_commit": "abc123",
        "applied": {"kind": corruption, "mean_translation_m": 0.05, "keep_fraction": 1.0},
    }
    if status == "ok":
        doc["metrics"] = {"mAP": mAP, "NDS": NDS, "mATE": 0.3, "mASE": 0.2, "mAOE": 0.4,
                          "mAVE": 1.0, "mAAE": 1.0,
                          "per_class": {"car": {"AP": mAP, "ATE": 0.3}}}
    else:
        doc["error"] = "Traceback (most recent call last):\nRuntimeError: CUDA out of memory"
    doc.update(extra or {})
    (job / "metrics.json").write_text(json.dumps(doc))
    return job


def paper_sweep(root: Path) -> Path:
    num = 0
    for (fusion, augment), (maps, ndss) in PAPER.items():
        for corr, m, n in zip(CORRS, maps.split(), ndss.split()):
            make_job(root, num, fusion, corr, augment,
                     mAP=float(m.rstrip("bu")) / 100, NDS=float(n.rstrip("bu")) / 100)
            num += 1
    return root


def parse_md(text: str) -> tuple[list[str], dict[tuple[str, str], list[str]]]:
    """Markdown grid -> (header, {(method, metric): cells})."""
    lines = [ln for ln in text.splitlines() if ln.startswith("| ")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    body: dict[tuple[str, str], list[str]] = {}
    method = None
    for ln in lines[1:]:
        cells = [c.strip() for c in ln.strip().strip("|").split("|")]
        method = cells[0] or method
        body[(method, cells[1])] = cells[2:]
    return header, body


def parse_tex(text: str) -> dict[tuple[str, str], list[str]]:
    body = text.split(r"\midrule", 1)[1].split(r"\bottomrule")[0]
    out: dict[tuple[str, str], list[str]] = {}
    method = None
    for ln in body.splitlines():
        if " & " not in ln:
            continue
        cells = [c.strip() for c in ln.rstrip().removesuffix(r"\\").split(" & ")]
        if cells[0] and not cells[0].startswith("{"):
            method = cells[0].replace(r"\_", "_")
        out[(method, cells[1])] = cells[2:]
    return out


def mark_of(md_cell: str) -> str:
    if md_cell.startswith("**"):
        return "b"
    if md_cell.startswith("<u>"):
        return "u"
    return ""


def test_paper_table_layout_and_marks(tmp_path):
    rows = sweep.collect(paper_sweep(tmp_path))
    table = build_table(rows)
    assert [table.label(m) for m in table.methods] == PAPER_METHODS
    assert table.methods[-1] == Method("ours", "last_epoch_noise")  # a key, not a parsed label
    assert table.corruptions == CORRS
    header, body = parse_md(format_markdown(table))
    assert header[:3] == ["Method", "Metric", "none"]
    assert [h.split()[0] for h in header[2:]] == CORRS
    assert list(body) == [(m, k) for m in PAPER_METHODS for k in ("mAP", "NDS")]
    tex = parse_tex(format_latex(table))
    assert list(tex) == list(body)
    for (fusion, augment), (maps, ndss) in PAPER.items():
        method = fusion if augment == "none" else f"{fusion} + aug"
        for metric, expected in (("mAP", maps), ("NDS", ndss)):
            want = expected.split()
            got = body[(method, metric)]
            assert [mark_of(c) for c in got] == [w[-1] if w[-1] in "bu" else "" for w in want]
            assert [c.strip("*").removeprefix("<u>").removesuffix("</u>") for c in got] == [
                w.rstrip("bu") for w in want]
            for t, w in zip(tex[(method, metric)], want):
                value = w.rstrip("bu")
                assert t == {"b": rf"\textbf{{{value}}}", "u": rf"\underline{{{value}}}"}.get(
                    w[-1], value)


def test_latex_is_booktabs_and_escaped(tmp_path):
    table = build_table(sweep.collect(paper_sweep(tmp_path)))
    tex = format_latex(table, delta=True)
    for token in (r"\toprule", r"\midrule", r"\bottomrule", r"\begin{tabular}{ll" + "r" * 6 + "}"):
        assert token in tex
    assert r"conv\_se &" in tex and "conv_se &" not in tex
    assert tex.count(r"\textbf{") >= 12 and r"$\Delta$mAP" in tex
    # Each body row has exactly 2 + 6 cells; braces balance on every line.
    for ln in tex.split(r"\midrule", 1)[1].split(r"\bottomrule")[0].splitlines():
        if " & " in ln:
            assert ln.count(" & ") == 7, ln
    for ln in tex.splitlines():
        if not ln.startswith("%"):
            assert ln.replace(r"\{", "").count("{") == ln.replace(r"\}", "").count("}"), ln


def test_latex_family_header_spans_all_columns(tmp_path):
    for num, corr in enumerate(["none", "rot3", "layers4", "points50", "custom"]):
        make_job(tmp_path, num, "ours", corr)
    tex = format_latex(build_table(sweep.collect(tmp_path)))
    lines = tex.splitlines()
    top = lines.index(r"\toprule")
    spans = [int(n) for n in re.findall(r"\\multicolumn\{(\d+)\}", lines[top + 1])]
    assert lines[top + 1].startswith(" & & ") and sum(spans) == 5
    assert "Clean" in lines[top + 1] and "Other" in lines[top + 1]
    rules = re.findall(r"cmidrule\(lr\)\{(\d+)-(\d+)\}", lines[top + 2])
    assert rules == [("3", "3"), ("4", "4"), ("5", "5"), ("6", "6"), ("7", "7")]


def test_corruption_order_known_then_unknown():
    names = ["zebra", "points50", "rot3", "layers1", "none", "alpha", "trans10", "layers16"]
    assert labels.corruption_order(names) == [
        "none", "trans10", "rot3", "layers16", "layers1", "points50", "alpha", "zebra"]


def test_labels_come_from_the_job_records(tmp_path):
    """A step and a corruption known to no file in conf/: the records' config nodes name them."""
    fog = {"name": "fog2", "label": "fog 2", "tex": r"fog$_2$", "tick": "f2", "family": "weather",
           "severity": 2, "clean_tick": "clear"}
    step = {"name": "gated", "label": "gated sum", "description": "a gated sum", "order": 3}
    for num, (fusion, corruption) in enumerate([("gated", "none"), ("gated", "fog2"),
                                                ("conv_se", "none"), ("conv_se", "fog2")]):
        config = {"fusion": step if fusion == "gated" else {"name": fusion},
                  "corruption": fog if corruption == "fog2" else {"name": "none"}}
        make_job(tmp_path, num, fusion, corruption, extra={"config": config})
    table = build_table(sweep.collect(tmp_path))
    assert [table.label(m) for m in table.methods] == ["gated sum", "conv_se"]  # order 3 before conv_se's 7
    assert table.corruptions == ["none", "fog2"] and table.corruption("fog2")["family"] == "weather"
    assert "fog2 (fog 2)" in format_markdown(table).splitlines()[0]
    tex = format_latex(table)
    assert "a gated sum" in tex and r"fog$_2$" in tex and r"\textbf{weather}" in tex
    plot_grid(table, tmp_path / "grid.png")
    assert labels.family_members("misalignment") == ["trans10", "trans100", "rot1", "rot3", "trans10_rot1"]


def test_mean_std_over_three_seeds(tmp_path):
    for seed, (m, n) in enumerate([(0.50, 0.60), (0.52, 0.61), (0.54, 0.62)]):
        make_job(tmp_path, seed, "ours", "none", seed=seed, mAP=m, NDS=n)
        make_job(tmp_path, 10 + seed, "conv_se", "none", seed=seed, mAP=0.40 + seed / 100, NDS=0.5)
    make_job(tmp_path, 20, "ours", "rot3", seed=0, mAP=0.45, NDS=0.55)  # one seed only
    table = build_table(sweep.collect(tmp_path))
    _, body = parse_md(format_markdown(table))
    assert body[("ours", "mAP")] == ["**52.00 ± 2.00**", "45.00"]
    assert body[("ours", "NDS")] == ["**61.00 ± 1.00**", "55.00"]
    assert body[("conv_se", "mAP")][0] == "<u>41.00 ± 1.00</u>"
    assert body[("conv_se", "NDS")][0] == "<u>50.00 ± 0.00</u>"
    # rot3 has a single method: nothing to rank, no marks; conv_se has no job there.
    assert body[("conv_se", "mAP")][1] == MISSING
    assert any("conv_se / rot3: no job" in i for i in table.issues)
    assert r"52.00 $\pm$ 2.00" in format_latex(table)


def test_duplicate_seed_counted_once(tmp_path):
    make_job(tmp_path, 0, "ours", "none", seed=0, mAP=0.5)
    job = make_job(tmp_path, 1, "ours", "none", seed=1, mAP=0.7)
    # Same choices (seed 0) again in another dir, e.g. a rerun into the same sweep.
    (job / "metrics.json").write_text(
        (job / "metrics.json").read_text().replace('"seed": 1', '"seed": 0'))
    table = build_table(sweep.collect(tmp_path))
    assert table.cell(Method("ours"), "none").n("mAP") == 1
    assert any(i.startswith("duplicate:") for i in table.issues)


def test_failed_and_missing_cells_are_marked(tmp_path, capsys):
    make_job(tmp_path, 0, "conv_se", "none", mAP=0.5, NDS=0.6)
    make_job(tmp_path, 1, "conv_se", "rot3", status="failed")
    make_job(tmp_path, 2, "ours", "none", mAP=0.55, NDS=0.62)
    make_job(tmp_path, 3, "ours", "rot3", write_metrics=False)  # killed before metrics.json
    bad = make_job(tmp_path, 4, "add", "none")
    (bad / "metrics.json").write_text('{"status": "ok", "metr')  # half-written
    paths = report.write_report(tmp_path)
    out = capsys.readouterr().out
    _, body = parse_md(paths["md"].read_text())
    assert body[("conv_se", "mAP")][1] == "failed"
    assert body[("ours", "mAP")][1] == MISSING
    assert body[("ours", "NDS")][1] == MISSING
    assert body[("add", "mAP")] == ["failed", MISSING]
    md = paths["md"].read_text()
    assert "### Failed and missing cells" in md
    assert "failed: conv_se / rot3 (seed 0) in 1_" in md and "CUDA out of memory" in md
    assert "missing: ours / rot3 (seed 0) in 3_" in md
    assert "unreadable metrics.json" in md
    assert "conv_se / rot3" in out  # the printed table lists them too
    tex = parse_tex(paths["tex"].read_text())
    assert tex[("conv_se", "mAP")][1] == r"\textit{failed}"
    assert tex[("ours", "mAP")][1] == "--"
    rows = list(csv.DictReader(paths["csv"].open()))
    assert [r["status"] for r in rows] == ["ok", "failed", "ok", "missing", "failed"]
    assert rows[3]["fusion"] == "ours" and rows[3]["corruption"] == "rot3"
    assert rows[3]["data"] == "synthetic"  # a shared default filled in from the other jobs
    assert paths["png"].stat().st_size > 0


def test_missing_job_inferred_from_hydra_records(tmp_path):
    make_job(tmp_path, 0, "conv_se", "none")
    job = tmp_path / "1_custom"
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text("[]\n")
    (job / ".hydra" / "hydra.yaml").write_text(
        "hydra:\n  runtime:\n    choices:\n      fusion: ours\n      corruption: trans10\n"
        "      augment: last_epoch_noise\n      hydra/launcher: basic\n")
    (job / ".hydra" / "config.yaml").write_text("seed: 2\n")
    row = next(r for r in sweep.collect(tmp_path) if r["job"] == "1_custom")
    assert (row["status"], sweep.label(row), row["corruption"], row["seed"]) == (
        "missing", "ours + aug", "trans10", 2)


def test_expected_cells_from_multirun_yaml(tmp_path):
    (tmp_path / "multirun.yaml").write_text(textwrap.dedent("""\
        hydra:
          sweeper:
            params:
              fusion: conv_se,ours
          overrides:
            task:
            - corruption=none,rot3
            - hydra/launcher=basic
        """))
    make_job(tmp_path, 0, "conv_se", "none")
    make_job(tmp_path, 1, "conv_se", "rot3")
    make_job(tmp_path, 2, "ours", "none")  # job 3 (ours, rot3) never started
    table = build_table(sweep.collect(tmp_path),
                               expected=sweep.expected_cells(tmp_path, sweep.collect(tmp_path)))
    assert table.corruptions == ["none", "rot3"]
    assert "missing: ours / rot3: no job in the sweep" in table.issues


def test_method_overrides_as_in_the_grid_configs(tmp_path):
    """The grids sweep ``method=`` (fusion + training variant); it must not split rows."""
    (tmp_path / "multirun.yaml").write_text(textwrap.dedent("""\
        hydra:
          sweeper:
            params:
              method: conv_se,ours,ours_aug
              corruption: none,rot3
          overrides:
            task:
            - experiment=misalignment_grid
            - scale=smoke
        """))
    make_job(tmp_path, 0, "conv_se", "none", method="conv_se", mAP=0.57)
    make_job(tmp_path, 1, "conv_se", "rot3", method="conv_se", mAP=0.46)
    make_job(tmp_path, 2, "ours", "none", "last_epoch_noise", method="ours_aug", mAP=0.56)
    make_job(tmp_path, 3, "ours", "rot3", "last_epoch_noise", method="ours_aug",
             write_metrics=False)
    make_job(tmp_path, 4, "conv_se", "rot3", method="ours", write_metrics=False)
    rows = sweep.collect(tmp_path)
    assert [sweep.label(r) for r in rows] == ["conv_se", "conv_se", "ours + aug", "ours + aug",
                                           "ours"]
    assert rows[4]["fusion"] == "ours" and rows[4]["augment"] == "none"
    table = build_table(rows, expected=sweep.expected_cells(tmp_path, rows))
    assert [table.label(m) for m in table.methods] == ["conv_se", "ours", "ours + aug"]
    _, body = parse_md(format_markdown(table))
    assert body[("ours + aug", "mAP")] == ["<u>56.00</u>", MISSING]
    assert body[("ours", "mAP")] == [MISSING, MISSING]
    assert "missing: ours / none: no job in the sweep" in table.issues


def test_a_swept_severity_names_the_expected_cells_as_the_jobs_do(tmp_path):
    """A suite sweeps ``corruption.severity``: its cells are fog_s1, fog_s2 (the records' names),
    not the group choice ``fog``, and a job that never finished is named the same way."""
    (tmp_path / "multirun.yaml").write_text(textwrap.dedent("""\
        hydra:
          sweeper:
            params:
              method: conv_se
              corruption: none,fog
              corruption.severity: 1,2
        """))
    jobs = [("none", "1", True), ("none", "2", True), ("fog", "1", True), ("fog", "2", False)]
    for num, (choice, severity, finished) in enumerate(jobs):
        name = sweep.corruption_name(choice, severity)
        job = make_job(tmp_path, num, "conv_se", name, method="conv_se", write_metrics=finished)
        (job / ".hydra" / "overrides.yaml").write_text(
            f"- method=conv_se\n- corruption={choice}\n- corruption.severity={severity}\n- seed=0\n")
    rows = sweep.collect(tmp_path)
    assert [r["corruption"] for r in rows] == ["none", "none", "fog_s1", "fog_s2"]
    assert sweep.expected_cells(tmp_path, rows) == {
        (Method("conv_se"), c) for c in ("none", "fog_s1", "fog_s2")}
    table = build_table(rows, expected=sweep.expected_cells(tmp_path, rows))
    assert table.corruptions == ["none", "fog_s1", "fog_s2"]
    assert not [i for i in table.issues if i.startswith("missing: conv_se / fog")
                and "no job in the sweep" in i]
    assert any(i.startswith("missing: conv_se / fog_s2 (seed 0)") for i in table.issues)
    assert sweep.load_sweep(tmp_path).expected_jobs == 4  # 2 corruptions x 2 severities
    assert sweep.corruption_name("fog") == "fog_s2"  # the config's own severity
    assert sweep.corruption_name("rot3", "3") == "rot3" == sweep.corruption_name("rot3")
    assert sweep.corruption_name("not_a_config") == "not_a_config"


def test_varying_extra_override_splits_methods(tmp_path):
    for num, lr in enumerate(["0.001", "0.01"]):
        job = make_job(tmp_path, num, "ours", "none", mAP=0.5 + num / 10)
        ov = job / ".hydra" / "overrides.yaml"
        ov.write_text(ov.read_text() + f"- schedule.lr={lr}\n")
    table = build_table(sweep.collect(tmp_path))
    assert [table.label(m) for m in table.methods] == ["ours [schedule.lr=0.001]", "ours [schedule.lr=0.01]"]


def test_swept_severity_does_not_split_methods(tmp_path):
    """The suite sweeps corruption.severity; the severity is part of the corruption (fog_s1)."""
    for num, sev in enumerate(["1", "2"]):
        job = make_job(tmp_path, num, "ours", f"fog_s{sev}", mAP=0.5 + num / 10)
        ov = job / ".hydra" / "overrides.yaml"
        ov.write_text(ov.read_text() + f"- corruption.severity={sev}\n")
    table = build_table(sweep.collect(tmp_path))
    assert [table.label(m) for m in table.methods] == ["ours"]


def test_delta_row(tmp_path):
    make_job(tmp_path, 0, "conv_se", "none", mAP=0.5400)
    make_job(tmp_path, 1, "conv_se", "layers16", mAP=0.4752)
    make_job(tmp_path, 2, "conv_se", "points90", mAP=0.5400)
    table = build_table(sweep.collect(tmp_path))
    assert table.corruptions == ["none", "layers16", "points90"]
    assert table.delta(Method("conv_se"), "layers16") == pytest.approx(-12.0)
    _, body = parse_md(format_markdown(table, delta=True))
    assert body[("conv_se", "ΔmAP")] == ["", "-12.0%", "0.0%"]
    assert ("conv_se", "ΔmAP") not in parse_md(format_markdown(table))[1]


def test_grid_csv_columns(tmp_path):
    make_job(tmp_path, 0, "ours", "none")
    make_job(tmp_path, 1, "ours", "rot3", status="failed")
    path = report.write_report(tmp_path, plot=False, echo=False)["csv"]
    with path.open() as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        columns = reader.fieldnames
    for col in ("job", "job_dir", "status", "error", "method", "data", "backbone", "fusion",
                "corruption", "augment", "seed", "mAP", "NDS", "mATE", "mASE", "mAOE", "mAVE",
                "mAAE", "num_val_samples", "train_s", "eval_s", "total_s", "git_commit",
                "AP.car", "applied.kind", "applied.mean_translation_m"):
        assert col in columns, col
    assert "per_class" not in columns and "_overrides" not in columns
    assert len(rows) == 2
    assert float(rows[0]["mAP"]) == 0.5 and rows[0]["status"] == "ok"
    assert rows[1]["mAP"] == "" and "CUDA out of memory" in rows[1]["error"]
    assert Path(rows[0]["job_dir"]).is_dir()


def test_job_dir_is_relative_below_the_working_directory(tmp_path, monkeypatch):
    """Committed records name their jobs from the repository root, never the machine's path."""
    job = make_job(tmp_path / "repo" / "sweeps" / "s", 0, "ours", "none")
    monkeypatch.chdir(tmp_path / "repo")
    row = sweep.collect(Path("sweeps/s"))[0]
    assert row["job_dir"] == f"sweeps/s/{job.name}"
    assert (Path(row["job_dir"]) / "metrics.json").is_file()
    monkeypatch.chdir(tmp_path / "repo" / "sweeps" / "s" / job.name / ".hydra")
    assert sweep.collect(tmp_path / "repo" / "sweeps" / "s")[0]["job_dir"] == str(job.resolve())


def test_cli_writes_all_four_files(tmp_path):
    paper_sweep(tmp_path / "sweep")
    env = dict(os.environ, OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    proc = subprocess.run(
        [sys.executable, "-m", "fusionlab.analysis", "report", str(tmp_path / "sweep"), "--delta"],
        capture_output=True, text=True, cwd=REPO, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    for name in ("grid.csv", "grid.md", "grid.tex", "grid.png"):
        assert (tmp_path / "sweep" / name).stat().st_size > 0, name
    assert (tmp_path / "sweep" / "grid.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| conv_se | mAP | **57.20** |" in proc.stdout and "ΔmAP" in proc.stdout
    # a missing sweep directory is one line and exit 2
    empty = subprocess.run([sys.executable, "-m", "fusionlab.analysis", "report", str(tmp_path / "nope")],
                           capture_output=True, text=True, cwd=REPO, env=env, timeout=120)
    assert empty.returncode == 2 and "sweep directory not found" in empty.stderr


def test_callback_writes_report_and_never_raises(tmp_path, caplog):
    make_job(tmp_path, 0, "ours", "none")
    cb = ReportCallback(delta=True, metrics=OmegaConf.create(["mAP"]), plot=False)
    cb.on_multirun_end(OmegaConf.create({"hydra": {"sweep": {"dir": str(tmp_path)}}}))
    assert (tmp_path / "grid.md").is_file() and "ΔmAP" in (tmp_path / "grid.md").read_text()
    with caplog.at_level(logging.ERROR):
        cb.on_multirun_end(OmegaConf.create({"hydra": {"sweep": {"dir": str(tmp_path / "x")}}}))
        cb.on_multirun_end(OmegaConf.create({}))
    assert sum("sweep report failed" in r.message for r in caplog.records) == 2


def test_callback_in_a_real_hydra_multirun(tmp_path):
    """Hydra calls on_multirun_end with ``${now:}`` in sweep.dir: the callback finds the dir."""
    app = tmp_path / "app.py"
    app.write_text(textwrap.dedent("""\
        import hydra
        from hydra.core.hydra_config import HydraConfig

        from fusionlab.records import JobRecord

        @hydra.main(version_base=None, config_path=None)
        def main(cfg):
            out = HydraConfig.get().runtime.output_dir
            choices = {"data": "synthetic", "backbone": "small", "fusion": cfg.fusion,
                       "corruption": cfg.corruption, "augment": "none", "seed": 0}
            m = {"mAP": 0.5 if cfg.fusion == "ours" else 0.4, "NDS": 0.5}
            JobRecord("ok", choices, "abc123", {}, metrics=m).write(out)

        main()
        """))
    args = [sys.executable, str(app), "-m", "+fusion=ours,conv_se", "+corruption=none,rot3",
            f"hydra.sweep.dir={tmp_path}/sweeps/${{now:%H-%M-%S-%f}}",
            "+hydra.callbacks.report._target_=fusionlab.analysis.callback.ReportCallback"]
    env = dict(os.environ, OMP_NUM_THREADS="1", MPLBACKEND="Agg", PYTHONPATH=str(REPO))
    proc = subprocess.run(args, capture_output=True, text=True, cwd=tmp_path, env=env,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    (sweep,) = (tmp_path / "sweeps").iterdir()
    for name in ("grid.csv", "grid.md", "grid.tex", "grid.png"):
        assert (sweep / name).is_file(), (name, proc.stdout, proc.stderr)
    _, body = parse_md((sweep / "grid.md").read_text())
    assert body[("ours", "mAP")] == ["**50.00**", "**50.00**"]


def test_no_jobs_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no job directories"):
        report.write_report(tmp_path)


def test_rows_hold_what_the_record_schema_reads(tmp_path):
    make_job(tmp_path, 0, "ours", "none", extra={"trained": ["ours-1"], "checkpoint": "/c/model.ckpt",
                                                 "not_in_schema": 7})
    make_job(tmp_path, 1, "ours", "rot3", status="running")
    make_job(tmp_path, 2, "ours", "trans10", extra={"num_val_samples": "eight"})
    rows = sweep.collect(tmp_path)
    assert rows[0]["checkpoint"] == "/c/model.ckpt" and "not_in_schema" not in rows[0]
    assert "trained" not in rows[0]  # a list: in the record, not a grid.csv column
    assert rows[1]["status"] == "missing" and "running" in rows[1]["error"]
    assert "config" not in rows[0] and "traceback" not in rows[1]
    assert rows[2]["status"] == "failed" and "num_val_samples" in rows[2]["error"]


def test_range_and_choice_sweeps_expand_as_hydra_does(tmp_path):
    (tmp_path / "multirun.yaml").write_text(textwrap.dedent("""\
        hydra:
          sweeper:
            params:
              fusion: choice(conv_se,ours)
              seed: range(0,2)
          overrides:
            task:
            - corruption=none,rot3
        """))
    make_job(tmp_path, 0, "conv_se", "none")
    rows = sweep.collect(tmp_path)
    assert sweep.expected_cells(tmp_path, rows) == {
        (Method(f), c) for f in ("conv_se", "ours") for c in ("none", "rot3")}
    assert sweep.load_sweep(tmp_path).expected_jobs == 8  # 4 cells x 2 seeds
    assert sweep.parse_override("+schedule.lr=1e-3") == ("schedule.lr", "1e-3")  # as typed
    assert sweep.parse_override("~seed") is None and sweep.parse_override("a=(") is None


def test_a_conf_method_without_a_finished_job_is_read_from_its_yaml(tmp_path):
    make_job(tmp_path, 0, "ours", "none", method="ours_aug", write_metrics=False)
    (row,) = sweep.collect(tmp_path)
    assert row["method"] == Method("ours", "last_epoch_noise") and sweep.label(row) == "ours + aug"


def test_report_bootstrap_and_rescore_cli(tmp_path):
    import numpy as np
    from test_stats import _boxes

    from fusionlab.eval.nuscenes import PRESETS, evaluate
    from fusionlab.records import JobRecord, save_predictions

    saved = make_job(tmp_path / "sweep", 0, "conv_se", "none")
    make_job(tmp_path / "sweep", 1, "conv_se", "rot3")   # an old record: no predictions
    gt, pred = _boxes(np.random.default_rng(5), 10, miss=0.2)
    rec = JobRecord.read(saved)
    rec.metrics["mAP"] = evaluate(gt, pred, "synthetic")["mAP"]
    rec.predictions = save_predictions(saved, gt, pred, PRESETS["synthetic"].to_dict())
    rec.write(saved)
    paths = report.write_report(tmp_path / "sweep", plot=False, echo=False, bootstrap=40)
    md = paths["md"].read_text()
    assert "### Evaluation noise" in md and "(40 resamples" in md
    assert f"| conv_se | {100 * rec.metrics['mAP']:.2f} [" in md and "| n/a |" in md
    assert "n/a (1 cell): no saved predictions." in md
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-m", "fusionlab.analysis", "rescore", str(saved),
                           "--bootstrap", "40"], capture_output=True, text=True, cwd=REPO, env=env,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert f"mAP {100 * rec.metrics['mAP']:.2f} %, 95 % bootstrap interval [" in proc.stdout
    old = subprocess.run([sys.executable, "-m", "fusionlab.analysis", "rescore",
                          str(tmp_path / "sweep" / "1_fusion=conv_se,augment=none,corruption=rot3,seed=0")],
                         capture_output=True, text=True, cwd=REPO, env=env, timeout=120)
    assert old.returncode == 2 and "no saved predictions" in old.stderr


def test_bootstrap_cache_is_keyed_by_version(tmp_path, monkeypatch):
    """Draws cached by another version of the bootstrap are recomputed, not returned."""
    import numpy as np
    from test_stats import _boxes

    from fusionlab.analysis import rescore
    from fusionlab.eval.nuscenes import PRESETS
    from fusionlab.records import JobRecord, save_predictions

    saved = make_job(tmp_path, 0, "conv_se", "none")
    gt, pred = _boxes(np.random.default_rng(2), 8, miss=0.3)
    rec = JobRecord.read(saved)
    rec.predictions = save_predictions(saved, gt, pred, PRESETS["synthetic"].to_dict())
    rec.write(saved)
    fresh = rescore.job_draws(rescore.load_job(saved), resamples=20)
    cache = saved / rescore.CACHE
    (key,) = json.loads(cache.read_text())
    entry = json.loads(cache.read_text())[key]
    cache.write_text(json.dumps({key: {**entry, "draws": [0.7] * 20}}))  # trusted under its own key
    assert list(rescore.job_draws(rescore.load_job(saved), resamples=20)) == [0.7] * 20
    monkeypatch.setattr(rescore, "CACHE_VERSION", rescore.CACHE_VERSION + 1)
    again = rescore.job_draws(rescore.load_job(saved), resamples=20)
    assert np.array_equal(again, fresh) and len(json.loads(cache.read_text())) == 2


def test_cached_draws_stand_in_for_boxes_not_committed(tmp_path):
    """A committed record keeps metrics.json and bootstrap.json, not the boxes: its cell's interval
    is the same as with the boxes; a record whose mAP changed since the draws gets none."""
    import numpy as np
    from test_stats import _boxes

    from fusionlab.analysis import rescore
    from fusionlab.eval.nuscenes import PRESETS, evaluate
    from fusionlab.records import GROUND_TRUTH, PREDICTIONS, JobRecord, save_predictions

    jobs = []
    for seed in (0, 1):
        job = make_job(tmp_path, seed, "conv_se", "none", seed=seed)
        gt, pred = _boxes(np.random.default_rng(seed), 12, miss=0.2)
        rec = JobRecord.read(job)
        rec.metrics["mAP"] = evaluate(gt, pred, "synthetic")["mAP"]
        rec.predictions = save_predictions(job, gt, pred, PRESETS["synthetic"].to_dict())
        rec.write(job)
        jobs.append(job)
    with_boxes = rescore.cell_bootstrap(jobs, resamples=30)
    (jobs[1] / PREDICTIONS).unlink()
    (jobs[1] / GROUND_TRUTH).unlink()
    assert rescore.cell_bootstrap(jobs, resamples=30) == with_boxes
    assert rescore.cell_bootstrap(jobs, resamples=40) == "no saved predictions"  # never drawn
    rec = JobRecord.read(jobs[1])
    rec.metrics["mAP"] += 0.01
    rec.write(jobs[1])
    assert rescore.cell_bootstrap(jobs, resamples=30) == "no saved predictions"
