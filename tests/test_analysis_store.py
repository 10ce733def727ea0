"""The record store: committed sweep folders (tests/data/sweeps) in, the same document out."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fusionlab.analysis import store as store_mod
from fusionlab.analysis.cli import main as analysis_main
from fusionlab.analysis.document import write_results
from fusionlab.analysis.store import DRAWS, JOBS, SWEEPS, Store, StoreError
from fusionlab.analysis.study import Study
from fusionlab.analysis.sweep import FolderSweep, load_sweep

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "tests" / "data" / "sweeps"
FOLDERS = ("misalignment_v4_seed3_avx512_conv_se", "misalignment_v4_seed4_avx512_conv_se")
NAMES = ("misalignment_v4_seed3_conv_se", "misalignment_v4_seed4_conv_se")
COMMAND = "python -m fusionlab.analysis results --study results/study.yaml"


@pytest.fixture
def sweeps(tmp_path) -> Path:
    """A copy of the committed sample: two real sweeps, conv_se at seeds 3 and 4, six cells each."""
    out = tmp_path / "sweeps"
    shutil.copytree(SAMPLE, out)
    return out


def _files(root: Path) -> dict[str, bytes]:
    return {n: (root / n).read_bytes() for n in (JOBS, DRAWS, SWEEPS)}


def _manifest(root: Path, names=NAMES) -> Path:
    path = root / "study.yaml"
    path.write_text("store: .\nout: ../docs/results.md\nmisalignment:\n"
                    + "".join(f"  - {n}\n" for n in names))
    return path


def _strip(rows):
    """Rows without what says where they are kept."""
    return [{k: v for k, v in r.items() if k not in ("job_dir", "_draws")} for r in rows]


def test_results_from_the_store_are_byte_identical_to_results_from_the_folders(sweeps, tmp_path):
    store = Store(tmp_path / "results")
    assert [store.add(sweeps / f, save=False) for f in FOLDERS] == [
        f"{n}: added (6 jobs, 6 ok, 6 with bootstrap draws)" for n in NAMES]
    store.save()
    study = _manifest(store.root)
    env = dict(os.environ, OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    out = tmp_path / "from_store" / "results.md"
    proc = subprocess.run([sys.executable, "-m", "fusionlab.analysis", "results", "--study", str(study),
                           "--out", str(out)], capture_output=True, text=True, cwd=REPO, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    folders = tmp_path / "from_folders" / "results.md"
    write_results([FolderSweep(sweeps / f, n) for f, n in zip(FOLDERS, NAMES)], out=folders,
                  command=f"python -m fusionlab.analysis results --study {study}")
    text = out.read_text()
    assert out.read_bytes() == folders.read_bytes()
    assert (out.parent / "provenance.md").read_bytes() == (folders.parent / "provenance.md").read_bytes()
    for png in sorted((out.parent / "img").iterdir()):
        assert png.read_bytes() == (folders.parent / "img" / png.name).read_bytes(), png.name
    # the draws came through: the noise table has intervals, and the stored sweeps their names
    noise = text.split("### Evaluation noise (misalignment)", 1)[1]
    row = next(ln for ln in noise.splitlines() if ln.startswith("| [conv_se](provenance.md#"))
    assert len(re.findall(r"\d \[\d", row)) == 6 and "n/a" not in row
    assert COMMAND.replace("results/study.yaml", str(study)) in text
    assert "[`misalignment_v4_seed3_conv_se`](#sweep-misalignment-v4-seed3-conv-se)" in \
        (out.parent / "provenance.md").read_text()


def test_stored_rows_are_the_folders_rows(sweeps, tmp_path):
    # one job never wrote metrics.json; another is a record from before it named its finish time
    unfinished = next((sweeps / FOLDERS[0]).glob("5_*"))
    (unfinished / "metrics.json").unlink()
    (unfinished / "bootstrap.json").unlink()
    old = next((sweeps / FOLDERS[0]).glob("2_*")) / "metrics.json"
    doc = json.loads(old.read_text())
    del doc["timing"]["finished_at"]
    old.write_text(json.dumps(doc))
    os.utime(old, (2_000_000_000,) * 2)
    store = Store(tmp_path / "results")
    store.add(sweeps / FOLDERS[0])
    stored, folder = Store(store.root).load(NAMES[0]), load_sweep(sweeps / FOLDERS[0], NAMES[0])
    assert _strip(stored.rows) == _strip(folder.rows)
    assert [r["status"] for r in stored.rows].count("missing") == 1
    assert stored.last_done == folder.last_done == 2_000_000_000
    assert (stored.command, stored.started, stored.expected, stored.expected_jobs) == \
        (folder.command, folder.started, folder.expected, folder.expected_jobs)
    index = store.sweep_row(NAMES[0])
    assert index["machines"][0]["cpu_capability"] == "AVX512" and index["seeds"] == [3]
    assert (index["ok"], index["missing"], index["asked"]) == (5, 1, 6)


def test_adding_a_sweep_again_is_idempotent(sweeps, tmp_path):
    root = tmp_path / "results"
    argv = ["store", "add", str(sweeps / FOLDERS[0]), "--store", str(root)]
    assert analysis_main(argv) == 0
    first = _files(root)
    assert analysis_main(argv) == 0
    assert _files(root) == first
    assert Store(root).add(sweeps / FOLDERS[0]) == f"{NAMES[0]}: unchanged (6 jobs)"


def test_a_resumed_sweep_replaces_its_rows_in_its_place(sweeps, tmp_path):
    job = next((sweeps / FOLDERS[0]).glob("4_*"))
    kept = (job / "metrics.json").read_bytes()
    (job / "metrics.json").unlink()
    store = Store(tmp_path / "results")
    for f in FOLDERS:
        store.add(sweeps / f, save=False)
    store.save()
    assert store.sweep_row(NAMES[0])["missing"] == 1
    (job / "metrics.json").write_bytes(kept)  # the job ran again and finished
    assert Store(store.root).add(sweeps / FOLDERS[0]) == \
        f"{NAMES[0]}: replaced (6 jobs, 6 ok, 6 with bootstrap draws)"
    again = Store(store.root)
    assert again.names() == list(NAMES) and again.sweep_row(NAMES[0])["ok"] == 6
    rows = again.load(NAMES[0]).rows
    assert rows[4]["status"] == "ok" and rows[4]["mAP"] == json.loads(kept)["metrics"]["mAP"]
    assert [r["sweep"] for r in again.job_rows(NAMES[0])] == [NAMES[0]] * 6


def test_a_record_that_is_not_a_job_record_is_refused_naming_the_job(sweeps, tmp_path, capsys):
    bad = next((sweeps / FOLDERS[1]).glob("3_*"))
    doc = json.loads((bad / "metrics.json").read_text())
    doc["choices"] = ["conv_se"]
    (bad / "metrics.json").write_text(json.dumps(doc))
    root = tmp_path / "results"
    assert analysis_main(["store", "add", str(sweeps / FOLDERS[0]), "--store", str(root)]) == 0
    before = _files(root)
    capsys.readouterr()
    assert analysis_main(["store", "add", str(sweeps / FOLDERS[1]), "--store", str(root)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{FOLDERS[1]}/{bad.name}" in err and "'choices'" in err
    assert _files(root) == before  # nothing of the refused sweep went in
    (bad / "metrics.json").write_text("{not json")
    with pytest.raises(StoreError, match=f"job {FOLDERS[1]}/{bad.name}: metrics.json is unreadable"):
        Store(root).add(sweeps / FOLDERS[1])


def test_another_sweep_under_a_name_taken_is_refused(sweeps, tmp_path):
    store = Store(tmp_path / "results")
    store.add(sweeps / FOLDERS[0], "one")
    with pytest.raises(StoreError, match="already holds another sweep named 'one'"):
        store.add(sweeps / FOLDERS[1], "one")
    with pytest.raises(StoreError, match="letters, digits"):
        store.add(sweeps / FOLDERS[1], "../two")


def test_prune_by_name_and_by_world(sweeps, tmp_path):
    store = Store(tmp_path / "results")
    for f in FOLDERS:
        store.add(sweeps / f, save=False)
    store.save()
    world = next(iter(store.sweep_row(NAMES[0])["worlds"]))
    assert world.startswith("synthetic-")
    assert store.prune(names=["*seed4*"]) == [NAMES[1]]
    assert Store(store.root).names() == [NAMES[0]]
    assert store.prune(worlds=["synthetic-00000000"]) == []
    assert store.prune(worlds=[world]) == [NAMES[0]]
    reread = Store(store.root)
    assert reread.names() == [] and reread.job_rows(NAMES[0]) == []


def test_study_manifest_errors_name_the_file_and_key(sweeps, tmp_path):
    store = Store(tmp_path / "results")
    store.add(sweeps / FOLDERS[0])
    path = _manifest(store.root, names=[NAMES[0], "nowhere"])
    with pytest.raises(ValueError, match=r"study.yaml: misalignment: no sweep 'nowhere' in the record store"):
        Study.read(path)
    path.write_text("misalignmnet: []\n")
    with pytest.raises(ValueError, match=r"study.yaml: unknown key 'misalignmnet'"):
        Study.read(path)
    path.write_text("suite: conv_se\n")
    with pytest.raises(ValueError, match=r"'suite' must be a list of sweep names"):
        Study.read(path)
    path.write_text(f"ablations:\n  precison: [{NAMES[0]}]\n")
    with pytest.raises(ValueError, match=r"study.yaml: ablations.precison: no such ablation \(known: "):
        Study.read(path)


def test_glance_is_the_grid_at_clean_rot3_and_trans100(sweeps, tmp_path, capsys):
    store = Store(tmp_path / "results")
    for f in FOLDERS:
        store.add(sweeps / f, save=False)
    store.save()
    assert analysis_main(["glance", "--study", str(_manifest(store.root))]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "| method | seeds | clean mAP | rot3 mAP | rot3 ΔmAP | trans100 mAP | trans100 ΔmAP |"
    clean = [json.loads(p.read_text())["metrics"]["mAP"] for f in FOLDERS
             for p in (sweeps / f).glob("0_*/metrics.json")]
    assert len(lines) == 3 and lines[2].startswith(f"| conv_se | 2 | {50 * sum(clean):.2f} ± ")


def test_draws_outside_the_cache_rounding_are_refused():
    entry = {"draws": [0.5] * 3, "resamples": 3, "seed": 0, "keys": "k", "samples": 4}
    assert store_mod._draw_row("s", "j", entry, 3)["draws"] == [5_000_000] * 3
    with pytest.raises(StoreError, match="more than 7 decimals"):
        store_mod._draw_row("s", "j", {**entry, "draws": [0.123456789] * 3}, 3)
    with pytest.raises(StoreError, match="not an mAP"):
        store_mod._draw_row("s", "j", {**entry, "draws": [1.5] * 3}, 3)


def test_the_committed_results_regenerate_from_the_committed_store(tmp_path):
    """docs/results.md and docs/provenance.md are what the store and its manifest give, and the
    results open with their tables: the first within 40 lines, no heading naming an issue, at
    most 600 lines."""
    out = tmp_path / "docs" / "results.md"
    env = dict(os.environ, OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-m", "fusionlab.analysis", "results", "--study",
                           "results/study.yaml", "--out", str(out)],
                          capture_output=True, text=True, cwd=REPO, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert out.read_text() == (REPO / "docs" / "results.md").read_text()
    assert (out.parent / "provenance.md").read_text() == (REPO / "docs" / "provenance.md").read_text()
    lines = out.read_text().splitlines()
    assert len(lines) <= 600
    assert next(i for i, ln in enumerate(lines) if ln.startswith("|")) < 40
    assert not [ln for ln in lines if ln.startswith("#") and re.search(r"\bissue\b", ln, re.I)]


def test_store_list_and_prune_from_the_command_line(sweeps, tmp_path, capsys):
    root = str(tmp_path / "results")
    assert analysis_main(["store", "add", *(str(sweeps / f) for f in FOLDERS), "--store", root]) == 0
    assert capsys.readouterr().out.splitlines() == [
        f"{n}: added (6 jobs, 6 ok, 6 with bootstrap draws)" for n in NAMES]
    assert analysis_main(["store", "list", "--store", root]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert [ln.split(":")[0] for ln in listed] == list(NAMES)
    assert listed[0].startswith(f"{NAMES[0]}: 6/6 ok, seeds 3, world synthetic-") and listed[0].endswith("on AVX512")
    assert analysis_main(["store", "prune", "--store", root]) == 2  # nothing named: refused
    assert analysis_main(["store", "prune", "--sweep", "*seed3*", "--store", root]) == 0
    assert capsys.readouterr().out == f"pruned 1 sweep: {NAMES[0]}\n"
    assert Store(Path(root)).names() == [NAMES[1]]
    assert analysis_main(["store", "add", str(sweeps / FOLDERS[0]), str(sweeps / FOLDERS[1]),
                          "--name", "x", "--store", root]) == 2


def test_results_take_a_study_or_folders_not_both(sweeps, tmp_path, capsys):
    store = Store(tmp_path / "results")
    store.add(sweeps / FOLDERS[0])
    study = _manifest(store.root, names=[NAMES[0]])
    assert analysis_main(["results", "--study", str(study), "--misalignment", str(sweeps / FOLDERS[1])]) == 2
    assert "--study names the sweeps" in capsys.readouterr().err
    assert analysis_main(["results", "--study", str(tmp_path / "nope.yaml")]) == 2
    assert "study manifest" in capsys.readouterr().err
