"""The README says what the code is: its shape, its commands (each still runs, smoke-sized), its
results table (what the records give), its index of docs/, its layout and extension keys."""

from __future__ import annotations

import contextlib
import csv
import io
import re
import shlex
import shutil
import sys
from pathlib import Path

import pytest
import yaml
from conftest import run_cli
from hydra import compose, initialize_config_dir
from hydra.core.config_store import ConfigStore
from test_analysis_report import make_job

from fusionlab.analysis.labels import Method, method_label
from fusionlab.analysis.render import format_markdown
from fusionlab.analysis.study import Study, glance
from fusionlab.analysis.sweep import collect
from fusionlab.analysis.table import build_table, glance_markdown
from fusionlab.cli import CONFIG_DIR
from fusionlab.corrupt.config import LABEL_KEYS
from fusionlab.model import REPORT_KEYS

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()
SECTIONS = ["Quick start", "Using it", "Results at a glance", "Documentation", "Extending", "Layout",
            "How to cite"]
MY_PAGES = ["guide", "recipe", "model", "world", "statistics", "benchmarks", "history"]
SMOKE_SWEEP = {  # a grid's axes narrowed to two methods and two columns when the test runs it
    "misalignment_grid": "none,rot3", "robustness_grid": "none,layers4", "corruption_suite": "none,fog"}


def section(title: str) -> str:
    return README.split(f"## {title}\n", 1)[1].split("\n## ", 1)[0]


def code_block(text: str) -> list[str]:
    """The command lines of the first ``` block in ``text``, comments stripped."""
    block = text.split("```\n", 2)[1]
    return [line.split("  #", 1)[0].strip() for line in block.splitlines() if line.strip()]


def commands() -> list[list[str]]:
    return [shlex.split(line) for line in code_block(section("Using it"))]


# ---------------------------------------------------------------------------------------------
# shape


def test_readme_is_short_in_order_and_points_nowhere_outside():
    lines = README.splitlines()
    assert len(lines) < 300, len(lines)
    titles = [line[3:] for line in lines if line.startswith("## ")]
    assert titles == SECTIONS
    assert not re.findall(r"\b(?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}\b", README)  # hashes
    assert not re.search(r"\bissues? ?#?\d", README, re.IGNORECASE)
    for needed in (".venv/bin/python", "source .venv/bin/activate", "4.2 GB", "1.6 GB", "near\nzero"):
        assert needed in README, needed
    assert "docs/recipe.md" in README.split("## Quick start", 1)[0]  # the departures, linked


def test_quick_start_is_two_make_targets_without_timings():
    quick = code_block(section("Quick start"))
    assert [line.split()[:2] for line in quick] == [["make", "test"], ["make", "demo"]]
    makefile = (REPO / "Makefile").read_text()
    for line in quick:
        assert f"\n{line.split()[1]}:" in makefile
    assert not re.search(r"\d+ ?(s|min|minutes|hours?)\b", section("Quick start"))


def test_every_command_is_marked_with_its_cost():
    block = section("Using it").split("```\n", 2)[1]
    for line in block.splitlines():
        if line.startswith("python") and "tensorboard" not in line:
            assert re.search(r"# \[(s|min|h)\]", line), line


def test_documentation_index_has_one_line_per_docs_page_and_links_resolve():
    index = section("Documentation")
    pages = sorted(p.name for p in (REPO / "docs").glob("*.md"))
    listed = re.findall(r"^- \[docs/([\w.]+)\]\(docs/[\w.]+\)", index, re.MULTILINE)
    assert set(pages) <= set(listed), set(pages) - set(listed)
    assert len(listed) == len(set(listed))
    for target in re.findall(r"\]\(([^)#]+)\)", README):
        assert (REPO / target).exists(), target


@pytest.mark.parametrize("page", MY_PAGES)
def test_topic_pages_link_only_to_what_exists_and_cite_nothing_outside(page):
    path = REPO / "docs" / f"{page}.md"
    text = path.read_text()
    for target in re.findall(r"\]\(([^)#]+)\)", text):
        if not target.startswith("http"):
            assert (path.parent / target).exists(), (page, target)
    assert not re.search(r"S[P]EC|DESIGN\.md|\bissues? \d", text), page


def test_recipe_names_every_departure_section_the_code_cites():
    recipe = (REPO / "docs" / "recipe.md").read_text()
    numbers = set(re.findall(r"^#{2,3} (\d+(?:\.\d+)?)\.? ", recipe, re.MULTILINE))
    assert {"1", "2", "3", "4", "5", "6", "7", "2.8", "3.3", "4.4"} <= numbers
    cited = set()
    for path in [*REPO.glob("fusionlab/**/*.py"), *REPO.glob("conf/**/*.yaml"), *REPO.glob("tests/*.py")]:
        cited |= set(re.findall(r"docs/recipe\.md §(\d+(?:\.\d+)?)", path.read_text()))
    assert cited and cited <= numbers, cited - numbers


# ---------------------------------------------------------------------------------------------
# results at a glance


def test_results_at_a_glance_is_what_the_record_store_gives():
    """The README's table is what ``python -m fusionlab.analysis glance --study results/study.yaml``
    prints (the command it names)."""
    block = README.split("<!-- glance:start -->\n", 1)[1].split("<!-- glance:end -->", 1)[0]
    assert "python -m fusionlab.analysis glance --study results/study.yaml" in section("Results at a glance")
    assert block == glance(Study.read(REPO / "results" / "study.yaml"))
    assert block.count("\n| ") == 9  # the nine methods, the augmented row aside


def test_glance_shows_mean_std_seeds_and_relative_drop(tmp_path):
    for seed, (clean, rot3) in enumerate([(0.60, 0.54), (0.62, 0.56)]):
        make_job(tmp_path, 2 * seed, "conv_se", "none", mAP=clean, seed=seed)
        make_job(tmp_path, 2 * seed + 1, "conv_se", "rot3", mAP=rot3, seed=seed)
    text = glance_markdown(build_table(collect(tmp_path)), ("none", "rot3", "trans100"))
    assert "| conv_se | 2 | 61.00 ± 1.41 | 55.00 ± 1.41 | -9.8 % | — | — |" in text


# ---------------------------------------------------------------------------------------------
# layout, extending, conf/method


def test_layout_names_every_package_and_nothing_that_is_not_there():
    layout = section("Layout")
    for pkg in (REPO / "fusionlab").iterdir():
        if (pkg / "__init__.py").is_file():
            assert f"fusionlab/{pkg.name}/" in layout, pkg.name
    for path in re.findall(r"^([\w/.]+/)\s", layout.split("```\n", 2)[1], re.MULTILINE):
        assert (REPO / path).is_dir(), path
    for path in re.findall(r"[\w/]+\.(?:md|py|yaml)\b", layout):
        assert (REPO / path).exists(), path


def test_extending_names_every_key_the_reports_read():
    extending = section("Extending")
    corruption = extending.split("- **A corruption**", 1)[1].split("\n- **", 1)[0]
    assert LABEL_KEYS <= set(re.findall(r"`(\w+)`", corruption))
    for key in ("_target_", "name", *REPORT_KEYS):
        assert f"\n  {key}:" in extending, key
    for path in (REPO / "conf" / "corruption").glob("*.yaml"):
        text = path.read_text()
        for key in ("family", "family_title", "family_tex", "family_order"):
            assert f"\n{key}:" in text, (path.name, key)
    assert method_label(Method("ours", "last_epoch_noise")) == "ours + aug"  # conf/augment's label


def test_a_table_of_your_own_as_extending_describes_it(tmp_path):
    for num, corruption in enumerate(["none", "rot1", "rot3", "layers4"]):
        make_job(tmp_path, num, "conv_se", corruption, mAP=0.5 - num / 20)
    table = build_table(collect(tmp_path))
    assert table.families() == [("clean", ["none"]), ("misalignment", ["rot1", "rot3"]),
                                ("beams", ["layers4"])]
    assert table.families(clean=False)[0] == ("misalignment", ["rot1", "rot3"])
    assert table.corruption("rot1")["family_title"] == "Camera-LiDAR misalignment"
    assert "| conv_se | mAP | 50.00 | 45.00 | 40.00 | 35.00 |" in format_markdown(table)


def test_conf_method_readme_lists_the_generated_group():
    """conf/method/README.md's table is what fusionlab.cli registers plus the files beside it."""
    text = (REPO / "conf" / "method" / "README.md").read_text()
    rows = re.findall(r"^\| `(\w+)` \| (generated|`\w+\.yaml`) \| `(\w+)` \| `(\w+)` \|$", text, re.MULTILINE)
    generated = {name for name in ConfigStore.instance().repo["method"] if name.endswith(".yaml")}
    files = {p.name for p in (REPO / "conf" / "method").glob("*.yaml")}
    assert {f"{n}.yaml" for n, kind, _, _ in rows if kind == "generated"} == generated
    assert {kind.strip("`") for _, kind, _, _ in rows if kind != "generated"} == files
    for name, kind, fusion, augment in rows:
        if kind != "generated":
            node = yaml.safe_load((REPO / "conf" / "method" / kind.strip("`")).read_text())
            assert {"override /fusion": fusion} in node["defaults"], name
            assert {"override /augment": augment} in node["defaults"], name
        else:
            assert (fusion, augment) == (name, "none")


# ---------------------------------------------------------------------------------------------
# benchmarks: figures as data


def test_benchmarks_page_is_rendered_from_the_results_rows():
    sys.path.insert(0, str(REPO / "benchmarks"))
    import record

    assert (REPO / "docs" / "benchmarks.md").read_text() == record.render(), \
        "docs/benchmarks.md is stale: run python benchmarks/record.py"


def test_a_benchmark_run_appends_one_row_with_its_machine(tmp_path):
    sys.path.insert(0, str(REPO / "benchmarks"))
    import record

    assert record.record("bench_x", {"a": 1.23456}, argv=["--no-record"], results=tmp_path) is None
    record.record("bench_x", {"a": 1.23456}, argv=["--n", "3"], results=tmp_path)
    record.record("bench_x", {"a": 2.0, "b": 5}, argv=[], results=tmp_path)
    with (tmp_path / "bench_x.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["a"] for r in rows] == ["1.235", "2"] and [r["b"] for r in rows] == ["", "5"]
    assert rows[0]["command"] == "python benchmarks/bench_x.py --n 3"
    assert rows[0]["cpu"] and rows[0]["commit"] and rows[0]["date"]
    assert "## `benchmarks/results/bench_x.csv`" in record.render(tmp_path)


# ---------------------------------------------------------------------------------------------
# every command in "Using it": composes (fast), and runs smoke-sized (slow)


def _overrides(args: list[str]) -> list[str]:
    """The overrides of one job of the command: a swept list gives its first value."""
    out = []
    for arg in args:
        key, eq, value = arg.partition("=")
        out.append(f"{key}={value.split(',')[0]}" if eq and "," in value and "[" not in value else arg)
    return out


def test_every_command_composes_or_parses():
    """Every option and key the README's commands name exists (no job is run)."""
    for argv in commands():
        if argv[0] == "tensorboard":
            assert shutil.which("tensorboard", path=str(Path(sys.executable).parent)) or shutil.which(
                "tensorboard"), "tensorboard is not installed"
            continue
        assert argv[:2] == ["python", "-m"], argv
        module, args = argv[2], [a for a in argv[3:] if a != "-m"]
        if module in ("fusionlab", "fusionlab.preview"):
            with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
                compose(config_name="config", overrides=_overrides(args), return_hydra_config=True)
        else:
            main = {"fusionlab.analysis": "fusionlab.analysis.cli", "fusionlab.eval": "fusionlab.eval.__main__"}[module]
            mod = __import__(main, fromlist=["main"])
            sub = [args[0]] if module == "fusionlab.analysis" else []
            out = io.StringIO()
            with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as done:
                mod.main([*sub, "--help"])
            assert done.value.code == 0, argv
            for flag in (a for a in args if a.startswith("--")):
                assert flag in out.getvalue(), (argv, flag)


def _smoke(args: list[str], multirun: bool, out: Path) -> list[str] | None:
    """The command at smoke size; None for what needs data or a cluster this machine lacks."""
    if any(a.startswith(("data=nuscenes", "data=kitti", "hydra/launcher=submitit_slurm")) for a in args):
        return None
    keys = {a.partition("=")[0] for a in args}
    if not multirun:
        return [*args, *([] if keys & {"experiment", "scale"} else ["experiment=smoke"]),
                f"hydra.run.dir={out}"]
    narrowed = []
    for arg in args:
        key, _, value = arg.partition("=")
        values = value.split(",")
        narrowed.append(f"{key}={values[0]}" if key == "seed" else f"{key}={','.join(values[:2])}")
    experiment = next((a.partition("=")[2] for a in args if a.startswith("experiment=")), None)
    extra = [] if "scale" in keys else ["scale=smoke"]
    if experiment in SMOKE_SWEEP:
        extra += [] if keys & {"method", "fusion"} else ["method=lidar_only,conv_se"]
        extra += [] if "corruption" in keys else [f"corruption={SMOKE_SWEEP[experiment]}"]
        extra += ["corruption.severity=2"] if experiment == "corruption_suite" else []
    return ["-m", *narrowed, *extra, f"hydra.sweep.dir={out}", "hydra/job_logging=disabled"]


@pytest.mark.slow
def test_every_command_runs_smoke_sized(session_outputs, tmp_path):
    """Each command of "Using it" runs, smoke-sized: a single job with experiment=smoke, a grid
    with scale=smoke narrowed to two methods and two columns. The analysis and eval commands run
    on the boxes those jobs saved. Real data and SLURM only compose (the test above)."""
    runs, sweeps, jobs, later, seen = [], [], [], [], set()
    for num, argv in enumerate(commands()):
        if argv[0] == "tensorboard":
            continue
        module, args = argv[2], argv[3:]
        if module not in ("fusionlab", "fusionlab.preview"):
            later.append((module, args))
            continue
        multirun = "-m" in args
        out = tmp_path / f"cmd{num}"
        smoke = _smoke([a for a in args if a != "-m"], multirun, out)
        if smoke is None:
            continue
        if module == "fusionlab.preview":
            smoke = [*smoke, "+preview.samples=1"]
        if any(a.startswith("ckpt=") for a in smoke):
            runs.append((module, smoke))  # after a job has written a checkpoint
            continue
        key = tuple(a for a in smoke if not a.startswith("hydra."))
        if key in seen:
            continue
        seen.add(key)
        run_cli(smoke, session_outputs, module=module)
        (sweeps if multirun else jobs).append(out)
    assert sweeps and jobs
    job = next(p.parent for root in jobs + sweeps for p in sorted(root.rglob("predictions.json.gz")))
    ckpt = __import__("json").loads((job / "metrics.json").read_text())["checkpoint"]
    for module, smoke in runs:
        run_cli([f"ckpt={ckpt}" if a.startswith("ckpt=") else a for a in smoke], session_outputs, module=module)
    places = {"outputs/sweeps/NAME": str(sweeps[0]), "JOB_DIR": str(job), "PATH": str(Path(ckpt).parent)}
    for module, args in later:
        filled = []
        for arg in args:
            for name, value in places.items():
                arg = arg.replace(name, value)
            filled.append(arg)
        if filled[0] == "results" and "--out" not in filled:  # the document goes to tmp, not docs/
            filled += ["--out", str(tmp_path / "results.md"), "--bootstrap", "0"]
        run_cli(filled, session_outputs, module=module)
