"""README "Layout" and "Extending" say what the code is: every module named, every key read."""

from __future__ import annotations

import re
from pathlib import Path

from test_analysis_report import make_job

from fusionlab.analysis.labels import Method, method_label
from fusionlab.analysis.render import format_markdown
from fusionlab.analysis.sweep import collect
from fusionlab.analysis.table import build_table
from fusionlab.corrupt.config import LABEL_KEYS
from fusionlab.model import REPORT_KEYS

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()


def section(title: str) -> str:
    return README.split(f"## {title}\n", 1)[1].split("\n## ", 1)[0]


def test_layout_names_every_module_and_nothing_that_is_not_there():
    layout = section("Layout")
    pkg = REPO / "fusionlab"
    modules = [p for p in pkg.glob("*.py") if p.stem not in ("__init__", "__main__")]
    packages = [p for p in pkg.iterdir() if (p / "__init__.py").is_file()]
    for path in modules:
        assert path.name in layout, path.name
    for path in packages:
        assert f"fusionlab/{path.name}/" in layout, path.name
    for path in (pkg / "analysis").glob("*.py"):
        assert path.stem in ("__init__", "__main__") or path.name in layout, path.name
    named = set(re.findall(r"([a-z_]+\.py)\b", layout))
    existing = {p.name for p in pkg.rglob("*.py")}
    assert named <= existing, named - existing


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
