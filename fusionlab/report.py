"""Sweep directory -> grid.csv, grid.md, grid.tex and grid.png (the paper's tables and figures).

A Hydra sweep leaves one directory per job holding ``metrics.json`` (absent if the job never
finished) and ``.hydra/``. This module reads them all, groups the jobs into cells
(method x corruption, seeds pooled), and writes the paper's layout: a row pair mAP / NDS per
method, one column per corruption in severity order, best bold and second underlined per column
and metric, mean ± std when a cell holds several seeds. Failed and missing cells are listed and
shown as ``failed`` / ``—`` instead of stopping the report.

Kept free of Hydra on purpose (DESIGN: only experiment and cli know about Hydra), so
``python -m fusionlab.report SWEEP_DIR`` works on any copy of a sweep directory.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import yaml

from .utils import CONFIG_DIR

CHOICE_KEYS = ("data", "backbone", "fusion", "corruption", "augment", "seed")
"""Keys of ``metrics.json["choices"]``; every other varying override splits methods too."""

TIMING_KEYS = ("train_s", "eval_s", "total_s", "started_at", "finished_at")
"""Seconds, then UNIX times of the job's start and end (they survive a git checkout; mtimes do not)."""

# Corruption families in the paper's order (SPEC section 6); the clean column comes first. What a
# single corruption shows (its labels, family and place) lives in its conf/corruption YAML.
CLEAN = "none"
FAMILY_ORDER = ("clean", "misalignment", "beams", "points")
"""Column groups in this order; other families follow alphabetically, ``other`` last."""
FAMILY_TITLES = {
    "misalignment": "Camera-LiDAR misalignment",
    "beams": "LiDAR layer removal",
    "points": "LiDAR point reduction",
    "other": "Other corruptions",
}
_TEX_GROUPS = {
    "clean": "Clean", "misalignment": "Misalignment", "beams": "LiDAR layers",
    "points": "LiDAR points", "other": "Other",
}

UNORDERED = 10**6
"""Table rank of a fusion step whose config gives no ``order``: after every step that does."""

AUGMENT_SHORT = {"last_epoch_noise": "aug"}
"""Short names in method labels: ``ours`` trained with ``last_epoch_noise`` reads ``ours + aug``."""

MISSING = "—"
FAILED = "failed"


# --------------------------------------------------------------------------------------------
# Collecting jobs
# --------------------------------------------------------------------------------------------


def _is_job_dir(path: Path) -> bool:
    return (path / "metrics.json").is_file() or (path / ".hydra").is_dir()


def _find_job_dirs(root: Path) -> list[Path]:
    """Every directory under ``root`` that holds metrics.json or .hydra/ (not below a job)."""
    if _is_job_dir(root) and not (root / "multirun.yaml").is_file():
        return [root]
    found: list[Path] = []
    stack = [root]
    while stack:
        here = stack.pop()
        for child in sorted(here.iterdir()):
            if not child.is_dir() or child.name.startswith("."):
                continue
            if _is_job_dir(child):
                found.append(child)
            else:
                stack.append(child)
    return found


def _job_sort_key(rel: str) -> tuple:
    """Hydra names jobs ``<num>_<overrides>``: sort by the number, then by name."""
    parts = []
    for part in Path(rel).parts:
        m = re.match(r"(\d+)", part)
        parts.append((int(m.group(1)) if m else math.inf, part))
    return tuple(parts)


def _parse_override(text: str) -> tuple[str, str] | None:
    """``+fusion=ours`` -> ("fusion", "ours"); deletions and malformed entries -> None."""
    text = str(text).strip()
    if text.startswith("~") or "=" not in text:
        return None
    key, value = text.split("=", 1)
    return key.lstrip("+"), value.strip()


def _read_yaml(path: Path) -> Any:
    with path.open() as f:
        return yaml.safe_load(f)


@cache
def _conf_node(group: str, name: str) -> dict:
    """``conf/<group>/<name>.yaml`` as a dict, {} when there is none (or it is unreadable)."""
    path = Path(CONFIG_DIR) / group / f"{name}.yaml"
    try:
        node = _read_yaml(path) if path.is_file() else {}
    except (OSError, yaml.YAMLError):
        node = {}
    return node if isinstance(node, dict) else {}


def fusion_info(name: Any, node: Mapping | None = None) -> dict[str, Any]:
    """A fusion step's ``label``, ``description`` and ``order`` for the reports.

    From the job record's config node when it carries them, else from ``conf/fusion/<name>.yaml``
    (records written before the labels lived in the configs), else the bare name, unordered.
    """
    name = str(name if name is not None else "?")
    own = dict(node) if isinstance(node, Mapping) and node.get("name") == name else {}
    conf = _conf_node("fusion", name)
    pick = {k: own.get(k, conf.get(k)) for k in ("label", "description", "order")}
    return {
        "label": str(pick["label"]) if pick["label"] is not None else name,
        "description": str(pick["description"] or ""),
        "order": int(pick["order"]) if isinstance(pick["order"], int) else UNORDERED,
    }


def corruption_info(name: Any, node: Mapping | None = None) -> dict[str, Any]:
    """A corruption's ``label`` (Markdown), ``tex``, ``tick``, ``family``, ``severity``, ``clean_tick``.

    From the job record's config node when it carries them, else ``conf/corruption/<name>.yaml``
    (records written before the labels lived in the configs), else the bare name in family
    ``other``.
    """
    name = str(name)
    own = dict(node) if isinstance(node, Mapping) and node.get("name") == name else {}
    conf = _conf_node("corruption", name)
    keys = ("label", "tex", "tick", "family", "severity", "clean_tick")
    pick = {k: own.get(k, conf.get(k)) for k in keys}
    return {
        "label": None if pick["label"] is None else str(pick["label"]),
        "tex": tex_escape(name) if pick["tex"] is None else str(pick["tex"]),
        "tick": name if pick["tick"] is None else str(pick["tick"]),
        "family": str(pick["family"] or ("clean" if name == CLEAN else "other")),
        "severity": pick["severity"] if isinstance(pick["severity"], int) else None,
        "clean_tick": "none" if pick["clean_tick"] is None else str(pick["clean_tick"]),
    }


def _overrides_of(job_dir: Path) -> dict[str, str]:
    path = job_dir / ".hydra" / "overrides.yaml"
    if not path.is_file():
        return {}
    try:
        items = _read_yaml(path) or []
    except (OSError, yaml.YAMLError):
        return {}
    out: dict[str, str] = {}
    for item in items if isinstance(items, list) else []:
        parsed = _parse_override(item)
        if parsed is not None:
            out[parsed[0]] = parsed[1]
    return out


def _coerce_seed(value: Any) -> Any:
    try:
        return int(value)
    except (TypeError, ValueError):
        return value


def _choices_without_metrics(job_dir: Path, overrides: dict[str, str]) -> dict[str, Any]:
    """What a job without metrics.json was asked to run: Hydra's own record, else its overrides."""
    choices: dict[str, Any] = {}
    hydra_yaml = job_dir / ".hydra" / "hydra.yaml"
    if hydra_yaml.is_file():
        try:
            runtime = (_read_yaml(hydra_yaml) or {}).get("hydra", {}).get("runtime", {})
            for key, value in (runtime.get("choices") or {}).items():
                if key in CHOICE_KEYS:
                    choices[key] = value
        except (OSError, yaml.YAMLError, AttributeError):
            pass
    config_yaml = job_dir / ".hydra" / "config.yaml"
    if "seed" not in choices and config_yaml.is_file():
        try:
            cfg = _read_yaml(config_yaml) or {}
            if isinstance(cfg, dict) and "seed" in cfg:
                choices["seed"] = cfg["seed"]
        except (OSError, yaml.YAMLError):
            pass
    for key in CHOICE_KEYS:
        if key in overrides:
            choices[key] = overrides[key]
    if "seed" in choices:
        choices["seed"] = _coerce_seed(choices["seed"])
    return choices


def _flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    """Scalars of a nested dict as ``prefix.a.b`` columns (lists become JSON text)."""
    if isinstance(value, dict):
        for key, sub in value.items():
            _flatten(f"{prefix}.{key}", sub, out)
    elif isinstance(value, (list, tuple)):
        out[prefix] = json.dumps(value)
    else:
        out[prefix] = value


_HANDLED_KEYS = {
    "status", "error", "traceback", "choices", "metrics", "applied", "num_val_samples", "timing",
    "config", "git_commit",
}


def _read_job(root: Path, job_dir: Path) -> dict[str, Any]:
    rel = job_dir.relative_to(root).as_posix() if job_dir != root else "."
    overrides = _overrides_of(job_dir)
    row: dict[str, Any] = {
        "job": rel,
        "job_dir": str(job_dir.resolve()),
        "status": "missing",
        "error": "",
        "overrides": " ".join(f"{k}={v}" for k, v in overrides.items()),
        "_overrides": overrides,
        "_has_overrides": (job_dir / ".hydra" / "overrides.yaml").is_file(),
    }
    path = job_dir / "metrics.json"
    if not path.is_file():
        row["error"] = "no metrics.json (job did not finish)"
        row.update(_choices_without_metrics(job_dir, overrides))
        return row
    try:
        doc = json.loads(path.read_text())
        if not isinstance(doc, dict):
            raise ValueError("top level is not an object")
    except (OSError, ValueError) as exc:
        row["status"] = "failed"
        row["error"] = f"unreadable metrics.json: {exc}"
        row.update(_choices_without_metrics(job_dir, overrides))
        return row

    choices = doc.get("choices") or {}
    fallback = _choices_without_metrics(job_dir, overrides)
    for key in CHOICE_KEYS:
        row[key] = choices.get(key, fallback.get(key))
    row["seed"] = _coerce_seed(row["seed"])
    status = doc.get("status")
    row["status"] = {"ok": "ok", "running": "missing", "interrupted": "missing"}.get(status, "failed")
    if status == "running":
        row["error"] = "metrics.json says running (job still running or was killed)"
    elif status == "interrupted":
        row["error"] = f"{doc.get('error') or 'interrupted'}; rerun the sweep to resume"
    elif row["status"] == "failed":
        row["error"] = str(doc.get("error") or f"status {status!r} in {path}")
    for key, value in doc.items():  # other scalar records, e.g. trained, checkpoint
        if key not in _HANDLED_KEYS and not isinstance(value, (dict, list)):
            row.setdefault(key, value)
    row["_metrics"] = []  # the metric names this job records (what --metrics may name)
    for key, value in (doc.get("metrics") or {}).items():
        if key != "per_class" and not isinstance(value, dict):
            row[key] = value
            if isinstance(value, (int, float, type(None))) and not isinstance(value, bool):
                row["_metrics"].append(key)
    per_class = (doc.get("metrics") or {}).get("per_class") or {}
    for cls, vals in per_class.items():
        if isinstance(vals, dict) and "AP" in vals:
            row[f"AP.{cls}"] = vals["AP"]
    row["num_val_samples"] = doc.get("num_val_samples")
    timing = doc.get("timing") or {}
    for key in TIMING_KEYS:
        row[key] = timing.get(key)
    row["git_commit"] = doc.get("git_commit", "")
    row["_config"] = doc.get("config") if isinstance(doc.get("config"), dict) else {}
    _flatten("applied", doc.get("applied") or {}, row)
    return row


def _fill_unanimous(rows: list[dict[str, Any]]) -> None:
    """A job without metrics.json inherits a choice every recorded job shares (a default)."""
    for key in CHOICE_KEYS:
        known = {repr(r.get(key)) for r in rows if r.get(key) is not None}
        values = [r[key] for r in rows if r.get(key) is not None]
        if len(known) == 1:
            for r in rows:
                if r.get(key) is None:
                    r[key] = values[0]


def _split_method_name(name: str) -> tuple[str, str]:
    """conf/method naming: ``ours_aug`` = fusion ``ours`` + ``last_epoch_noise``, else no augment."""
    if name.endswith("_aug"):
        return name[: -len("_aug")], "last_epoch_noise"
    return name, "none"


def _method_map(rows: list[dict[str, Any]]) -> dict[str, tuple[str, str]]:
    """``method`` override value -> (fusion, augment), as recorded by jobs that finished."""
    out: dict[str, tuple[str, str]] = {}
    for r in rows:
        name = r["_overrides"].get("method")
        if name and r.get("fusion") is not None and r.get("augment") is not None:
            out.setdefault(name, (str(r["fusion"]), str(r["augment"])))
    return out


def _fill_from_method(rows: list[dict[str, Any]]) -> None:
    """A job without a record of its fusion/augment gets them from its ``method=`` override."""
    known = _method_map(rows)
    for r in rows:
        name = r["_overrides"].get("method")
        if name and (r.get("fusion") is None or r.get("augment") is None):
            fusion, augment = known.get(name) or _split_method_name(name)
            r["fusion"] = fusion if r.get("fusion") is None else r["fusion"]
            r["augment"] = augment if r.get("augment") is None else r["augment"]


def _method_extras(rows: list[dict[str, Any]]) -> list[str]:
    """Override keys besides the choices whose value differs between jobs (they split methods)."""
    rows = [r for r in rows if r["_has_overrides"]]
    keys: dict[str, set[str]] = {}
    for r in rows:
        for key, value in r["_overrides"].items():
            keys.setdefault(key, set()).add(value)
    skip = set(CHOICE_KEYS) | {"experiment", "method"}  # method = fusion + augment
    extras = []
    for key, values in keys.items():
        if key in skip or key.startswith("hydra"):
            continue
        present_everywhere = all(key in r["_overrides"] for r in rows)
        if len(values) > 1 or not present_everywhere:
            extras.append(key)
    return sorted(extras)


def method_label(row: dict[str, Any], extras: Sequence[str] = (), data_backbone: bool = False) -> str:
    """``ours``, ``ours + aug``; with varying data/backbone or overrides appended in brackets.

    The fusion step's part is its ``label`` (``fusion_info``)."""
    label = fusion_info(row.get("fusion"), (row.get("_config") or {}).get("fusion"))["label"]
    augment = row.get("augment")
    if augment not in (None, "none", "null"):
        label += f" + {AUGMENT_SHORT.get(str(augment), str(augment))}"
    tags = []
    if data_backbone:
        tags.append(f"{row.get('data')}/{row.get('backbone')}")
    for key in extras:
        default = "default" if row.get("_has_overrides", True) else "?"
        tags.append(f"{key}={row['_overrides'].get(key, default)}")
    if tags:
        label += " [" + ", ".join(tags) + "]"
    return label


def collect(sweep_dir: str | Path) -> list[dict[str, Any]]:
    """One row per job in ``sweep_dir``: choices, top-level metrics, status, timings, job dir.

    Rows with status ``missing`` (no metrics.json) or ``failed`` carry an ``error`` text; a
    ``method`` label (fusion plus augment when not none) is added to every row.
    """
    root = Path(sweep_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"sweep directory not found: {root}")
    rows = [_read_job(root, d) for d in _find_job_dirs(root)]
    rows.sort(key=lambda r: _job_sort_key(r["job"]))
    _fill_from_method(rows)
    _fill_unanimous(rows)
    extras = _method_extras(rows)
    pairs = {(r.get("data"), r.get("backbone")) for r in rows}
    for r in rows:
        r["method"] = method_label(r, extras, data_backbone=len(pairs) > 1)
    return rows


def _expected_cells(root: Path, rows: list[dict[str, Any]]) -> set[tuple[str, str]]:
    """(method, corruption) cells the sweep asked for, from multirun.yaml; empty if unreadable.

    Only the plain forms ``key=a,b,c`` and ``key=value`` are expanded; anything fancier
    (range(), choice(), quoting) makes this return nothing rather than guess.
    """
    path = root / "multirun.yaml"
    if not path.is_file():
        return set()
    try:
        cfg = _read_yaml(path) or {}
        hydra = cfg.get("hydra", {})
        items = [f"{k}={v}" for k, v in (hydra.get("sweeper", {}).get("params") or {}).items()]
        items += list((hydra.get("overrides", {}) or {}).get("task") or [])
    except (OSError, yaml.YAMLError, AttributeError):
        return set()
    axes: dict[str, list[str]] = {}
    for item in items:
        parsed = _parse_override(item)
        if parsed is None:
            continue
        key, value = parsed
        if key not in ("method", "fusion", "corruption", "augment"):
            continue
        if re.search(r"[()\[\]{}'\"$]", value):
            return set()
        axes[key] = [v.strip() for v in value.split(",") if v.strip()]
    if not axes.keys() & {"method", "fusion", "corruption"}:
        return set()
    if any(r["method"] != method_label(r) for r in rows):
        return set()  # methods split by extra keys: cannot name the expected ones safely

    def default(key: str) -> list[Any] | None:
        seen = {r.get(key) for r in rows if r.get(key) is not None}
        return [seen.pop()] if len(seen) == 1 else None

    corruptions = axes.get("corruption") or default("corruption")
    if "method" in axes:
        known = _method_map(rows)
        pairs = [known.get(m) or _split_method_name(m) for m in axes["method"]]
    else:
        fusions, augments = axes.get("fusion") or default("fusion"), (
            axes.get("augment") or default("augment") or ["none"])
        if fusions is None:
            return set()
        pairs = [(f, a) for f in fusions for a in augments]
    if corruptions is None:
        return set()
    nodes = {}  # a step's config node from a job record, so the label is the recorded one
    for r in rows:
        node = (r.get("_config") or {}).get("fusion")
        if isinstance(node, Mapping):
            nodes.setdefault(str(node.get("name")), node)
    return {
        (method_label({"fusion": f, "augment": a, "_config": {"fusion": nodes.get(f)}}), c)
        for f, a in pairs for c in corruptions
    }


def expected_cells(sweep_dir: str | Path, rows: list[dict[str, Any]]) -> set[tuple[str, str]]:
    """(method, corruption) cells ``sweep_dir``'s multirun.yaml asked for (empty if unknown).

    Public for callers that pool several sweeps (fusionlab.results) and need each one's grid.
    """
    return _expected_cells(Path(sweep_dir), rows)


# --------------------------------------------------------------------------------------------
# The table
# --------------------------------------------------------------------------------------------


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@dataclass
class Cell:
    """One (method, corruption) cell: metric values over its seeds, and its failed/missing jobs."""

    values: dict[str, list[float]] = field(default_factory=dict)
    seeds: list[Any] = field(default_factory=list)
    failed: list[dict[str, Any]] = field(default_factory=list)
    missing: list[dict[str, Any]] = field(default_factory=list)

    def n(self, metric: str) -> int:
        return len(self.values.get(metric, []))

    def mean(self, metric: str) -> float:
        vals = self.values.get(metric, [])
        return sum(vals) / len(vals) if vals else math.nan

    def std(self, metric: str) -> float:
        """Sample standard deviation (ddof 1) over seeds; 0 for a single run."""
        vals = self.values.get(metric, [])
        if len(vals) < 2:
            return 0.0
        mu = sum(vals) / len(vals)
        return math.sqrt(sum((v - mu) ** 2 for v in vals) / (len(vals) - 1))


@dataclass
class Table:
    """The aggregated grid: ordered methods and corruptions, cells, marks and listed problems."""

    methods: list[str]
    corruptions: list[str]
    metrics: tuple[str, ...]
    cells: dict[tuple[str, str], Cell]
    marks: dict[tuple[str, str, str], str]
    """(method, corruption, metric) -> "best" | "second"."""
    issues: list[str]
    fusion_of: dict[str, str]
    descriptions: dict[str, str] = field(default_factory=dict)
    """method -> its fusion step's one-line description (from the job records)."""
    corruption_infos: dict[str, dict] = field(default_factory=dict)
    """corruption -> its ``corruption_info`` (from the job records)."""

    def corruption(self, name: str) -> dict[str, Any]:
        """The labels, family and severity of column ``name``."""
        return self.corruption_infos.get(name) or corruption_info(name)

    def cell(self, method: str, corruption: str) -> Cell:
        return self.cells.get((method, corruption), Cell())

    def text(self, method: str, corruption: str, metric: str) -> str:
        """Plain cell text: percentage with 2 decimals, ``mean ± std`` over several seeds."""
        cell = self.cell(method, corruption)
        if cell.n(metric):
            return _fmt_value(cell, metric, " ± ")
        return FAILED if cell.failed else MISSING

    def delta(self, method: str, corruption: str) -> float:
        """ΔmAP in % against this method's clean column: (mAP - mAP_clean) / mAP_clean."""
        clean = self.cell(method, CLEAN).mean("mAP")
        value = self.cell(method, corruption).mean("mAP")
        if not (math.isfinite(clean) and math.isfinite(value)) or clean == 0:
            return math.nan
        return 100.0 * (value - clean) / clean


def _fmt_value(cell: Cell, metric: str, pm: str) -> str:
    text = f"{100.0 * cell.mean(metric):.2f}"
    if cell.n(metric) > 1:
        text += f"{pm}{100.0 * cell.std(metric):.2f}"
    return text


def corruption_order(names: Iterable[str], info: Mapping[str, dict] | None = None) -> list[str]:
    """Clean first, then by family (``FAMILY_ORDER``) and severity; the rest alphabetically.

    ``info`` maps a name to its ``corruption_info`` (from the job records); others are looked up.
    """
    infos = {n: (info or {}).get(n) or corruption_info(n) for n in set(names)}

    def key(name: str) -> tuple:
        fam = infos[name]["family"]
        rank = FAMILY_ORDER.index(fam) if fam in FAMILY_ORDER else len(FAMILY_ORDER) + (fam == "other")
        severity = infos[name]["severity"]
        return (rank, fam, UNORDERED if severity is None else severity, name)

    return sorted(infos, key=key)


def family_members(family: str) -> list[str]:
    """The corruptions of ``family`` that conf/corruption/ defines, in column order."""
    names = [p.stem for p in (Path(CONFIG_DIR) / "corruption").glob("*.yaml")]
    return [n for n in corruption_order(names) if corruption_info(n)["family"] == family]


def _method_sort_key(row: dict[str, Any]) -> tuple:
    fusion = str(row.get("fusion"))
    rank = fusion_info(fusion, (row.get("_config") or {}).get("fusion"))["order"]
    augment = str(row.get("augment"))
    return (rank, fusion, augment not in ("none", "None", "null"), augment, row["method"])


def _describe(row: dict[str, Any]) -> str:
    if row["status"] == "missing":
        what = "missing"
    else:
        what = "failed"
    seed = row.get("seed")
    first = str(row.get("error") or "").strip().splitlines()
    reason = first[-1] if first else ""
    return f"{what}: {row['method']} / {row.get('corruption')} (seed {seed}) in {row['job']}: {reason}"


def build_table(
    rows: list[dict[str, Any]],
    metrics: Sequence[str] = ("mAP", "NDS"),
    expected: Iterable[tuple[str, str]] = (),
) -> Table:
    """Group rows into (method, corruption) cells, pool seeds, mark best and second per column."""
    metrics = tuple(metrics)
    cells: dict[tuple[str, str], Cell] = {}
    issues: list[str] = []
    seen: dict[tuple[str, str, Any], str] = {}
    order: dict[str, tuple] = {}
    fusion_of: dict[str, str] = {}
    descriptions: dict[str, str] = {}
    infos: dict[str, dict] = {}
    for row in rows:
        method, corruption = row["method"], str(row.get("corruption"))
        order.setdefault(method, _method_sort_key(row))
        fusion_of.setdefault(method, str(row.get("fusion")))
        if corruption not in infos:
            infos[corruption] = corruption_info(corruption, (row.get("_config") or {}).get("corruption"))
        if method not in descriptions:
            info = fusion_info(row.get("fusion"), (row.get("_config") or {}).get("fusion"))
            descriptions[method] = info["description"]
        cell = cells.setdefault((method, corruption), Cell())
        if row["status"] != "ok":
            (cell.missing if row["status"] == "missing" else cell.failed).append(row)
            issues.append(_describe(row))
            continue
        key = (method, corruption, row.get("seed"))
        if key in seen:
            # A repeated seed would be counted twice in mean ± std: keep the first, say so.
            issues.append(
                f"duplicate: {method} / {corruption} (seed {row.get('seed')}) in {row['job']}"
                f" repeats {seen[key]}; ignored"
            )
            continue
        seen[key] = row["job"]
        cell.seeds.append(row.get("seed"))
        for metric in set(metrics) | {"mAP"}:
            value = row.get(metric)
            if _finite(value):
                cell.values.setdefault(metric, []).append(float(value))
            elif metric in metrics:
                issues.append(
                    f"no value: {metric} of {method} / {corruption} (seed {row.get('seed')})"
                    f" in {row['job']} is {value!r}"
                )
    for method, corruption in expected:
        if (method, corruption) not in cells:
            cells[(method, corruption)] = Cell()
            order.setdefault(method, (UNORDERED + 1, method))
    methods = sorted(order, key=lambda m: order[m])
    corruptions = corruption_order((c for _, c in cells), infos)
    for method in methods:
        holes = [
            c for c in corruptions
            if not ((cell := cells.get((method, c))) and (cell.seeds or cell.failed or cell.missing))
        ]
        if holes:
            issues.append(f"missing: {method} / {', '.join(holes)}: no job in the sweep")
    marks: dict[tuple[str, str, str], str] = {}
    for corruption in corruptions:
        for metric in metrics:
            ranked = {
                m: round(100.0 * cells[(m, corruption)].mean(metric), 2)
                for m in methods
                if (m, corruption) in cells and cells[(m, corruption)].n(metric)
            }
            if len(ranked) < 2:
                continue  # a lone value is neither best nor second of anything
            distinct = sorted(set(ranked.values()), reverse=True)
            for m, v in ranked.items():
                if v == distinct[0]:
                    marks[(m, corruption, metric)] = "best"
                elif len(distinct) > 1 and v == distinct[1]:
                    marks[(m, corruption, metric)] = "second"
    return Table(methods, corruptions, metrics, cells, marks, issues, fusion_of, descriptions, infos)


# --------------------------------------------------------------------------------------------
# Markdown and LaTeX
# --------------------------------------------------------------------------------------------


def _fmt_delta(value: float) -> str:
    return MISSING if not math.isfinite(value) else f"{value:+.1f}%".replace("+0.0%", "0.0%")


def format_markdown(table: Table, delta: bool = False) -> str:
    """GitHub Markdown: **best**, <u>second</u>, one mAP/NDS (and ΔmAP) row group per method."""
    head = ["Method", "Metric"] + [
        f"{c} ({label})" if (label := table.corruption(c)["label"]) is not None and c != CLEAN else c
        for c in table.corruptions
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * 2 + "---:|" * len(table.corruptions)]
    for method in table.methods:
        first = True
        for metric in table.metrics:
            cells = []
            for corruption in table.corruptions:
                text = table.text(method, corruption, metric)
                mark = table.marks.get((method, corruption, metric))
                if mark == "best":
                    text = f"**{text}**"
                elif mark == "second":
                    text = f"<u>{text}</u>"
                cells.append(text)
            name = method if first else ""
            first = False
            lines.append("| " + " | ".join([name, metric] + cells) + " |")
        if delta:
            cells = [
                "" if c == CLEAN else _fmt_delta(table.delta(method, c)) for c in table.corruptions
            ]
            lines.append("| " + " | ".join(["", "ΔmAP"] + cells) + " |")
    out = "\n".join(lines) + "\n"
    notes = ["", "Values in %; **best** and <u>second</u> per column and metric."]
    if any(table.cell(m, c).n(met) > 1 for m in table.methods for c in table.corruptions
           for met in table.metrics):
        notes.append("Cells with several seeds show mean ± sample std over seeds.")
    if delta:
        notes.append("ΔmAP = (mAP − mAP_clean) / mAP_clean.")
    out += "\n".join(notes) + "\n"
    if table.issues:
        out += "\n### Failed and missing cells\n\n" + "".join(f"- {i}\n" for i in table.issues)
    return out


_TEX_ESCAPE = {
    "\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
    "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
}


def tex_escape(text: str) -> str:
    """Escape LaTeX specials (method names such as ``conv_se`` carry underscores)."""
    return "".join(_TEX_ESCAPE.get(ch, ch) for ch in str(text))


def format_latex(table: Table, delta: bool = False, caption: str | None = None) -> str:
    """booktabs table in the paper's Table III layout (\\textbf best, \\underline second)."""
    ncol = len(table.corruptions)
    lines = [
        "% fusionlab.report: needs \\usepackage{booktabs}",
    ]
    lines += [f"% {tex_escape(i)}" for i in table.issues]
    lines += [
        r"\begin{table*}[t]",
        r"\centering",
        r"\caption{" + (caption or "Detection results per fusion step and corruption "
                        r"(values in \%; best in \textbf{bold}, second \underline{underlined}).")
        + "}",
        r"\label{tab:fusionlab_grid}",
        r"\begin{tabular}{ll" + "r" * ncol + "}",
        r"\toprule",
    ]
    # Family header row, with a cmidrule under each family.
    groups: list[tuple[str, int]] = []
    for c in table.corruptions:
        fam = table.corruption(c)["family"]
        if groups and groups[-1][0] == fam:
            groups[-1] = (fam, groups[-1][1] + 1)
        else:
            groups.append((fam, 1))
    if len(groups) > 1 or groups and groups[0][0] != "clean":
        heads, rules, col = [], [], 3
        for fam, span in groups:
            heads.append(rf"\multicolumn{{{span}}}{{c}}{{\textbf{{{_TEX_GROUPS.get(fam, tex_escape(fam))}}}}}")
            rules.append(rf"\cmidrule(lr){{{col}-{col + span - 1}}}")
            col += span
        lines.append(" & & " + " & ".join(heads) + r" \\")
        lines.append(" ".join(rules))
    labels = [table.corruption(c)["tex"] for c in table.corruptions]
    lines.append(
        r"\textbf{Fusion step} & \textbf{Metric} & "
        + " & ".join(rf"\multicolumn{{1}}{{c}}{{{lab}}}" for lab in labels) + r" \\"
    )
    lines.append(r"\midrule")
    for i, method in enumerate(table.methods):
        if i:
            lines.append(r"\midrule")
        desc = table.descriptions.get(method)
        if desc is None:
            desc = fusion_info(table.fusion_of.get(method, ""))["description"]
        for j, metric in enumerate(table.metrics):
            cells = []
            for corruption in table.corruptions:
                cell = table.cell(method, corruption)
                if cell.n(metric):
                    text = _fmt_value(cell, metric, r" $\pm$ ")
                else:
                    text = r"\textit{failed}" if cell.failed else "--"
                mark = table.marks.get((method, corruption, metric))
                if mark == "best":
                    text = r"\textbf{" + text + "}"
                elif mark == "second":
                    text = r"\underline{" + text + "}"
                cells.append(text)
            if j == 0:
                name = tex_escape(method)
            elif j == 1 and desc:
                name = r"{\scriptsize\textit{" + tex_escape(desc) + "}}"
            else:
                name = ""
            lines.append(f"{name} & {tex_escape(metric)} & " + " & ".join(cells) + r" \\")
        if delta:
            cells = [
                "" if c == CLEAN else tex_escape(_fmt_delta(table.delta(method, c))).replace(
                    MISSING, "--")
                for c in table.corruptions
            ]
            lines.append(r" & $\Delta$mAP & " + " & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table*}"]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# The figure
# --------------------------------------------------------------------------------------------


def plot_grid(table: Table, path: str | Path, data_name: str | None = None) -> Path:
    """Metric vs severity, one line per method, one panel per corruption family (Agg, no GUI).

    The legend gets about 1.1 columns per inch of figure width, so it is never clipped.
    """
    from matplotlib import rc_context
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    families: list[tuple[str, list[str]]] = []  # table.corruptions come grouped by family
    for c in table.corruptions:
        fam = table.corruption(c)["family"]
        if fam == "clean":
            continue
        if families and families[-1][0] == fam:
            families[-1][1].append(c)
        else:
            families.append((fam, [c]))
    if not families:  # clean only: one panel with the single clean point
        families = [("other", [])]
    metrics = table.metrics
    style = {
        "font.family": "serif", "font.size": 9, "axes.grid": True, "grid.alpha": 0.3,
        "grid.linestyle": "--", "axes.spines.top": False, "axes.spines.right": False,
        "legend.frameon": False,
    }
    markers = "osD^v<>PX*h"
    # One colour per fusion step (an augmented variant shares it, dashed), fixed across panels.
    fusions = list(dict.fromkeys(table.fusion_of.get(m, m) for m in table.methods))
    palette = [f"C{i}" for i in range(10)]
    color = {f: palette[i % len(palette)] for i, f in enumerate(fusions)}
    handles: dict[str, Any] = {}
    with rc_context(style):
        fig = Figure(figsize=(3.2 * len(families) + 0.6, 2.6 * len(metrics) + 0.6))
        FigureCanvasAgg(fig)
        axes = fig.subplots(len(metrics), len(families), squeeze=False)
        for col, (fam, members) in enumerate(families):
            xs = [CLEAN] + members
            infos = [table.corruption(c) for c in members]
            ticks = [infos[0]["clean_tick"] if infos else "none"] + [i["tick"] for i in infos]
            if fam == "beams" and data_name and "kitti" in data_name.lower():
                ticks[0] = "64"
            for row, metric in enumerate(metrics):
                ax = axes[row][col]
                for k, method in enumerate(table.methods):
                    ys = [100.0 * table.cell(method, c).mean(metric) for c in xs]
                    es = [100.0 * table.cell(method, c).std(metric) for c in xs]
                    if members and all(math.isnan(y) for y in ys[1:]):
                        continue  # a lone clean point says nothing about this family
                    if all(math.isnan(y) for y in ys):
                        continue
                    dashed = " + " in method  # augmented variants dashed
                    line = ax.errorbar(
                        range(len(xs)), ys, yerr=es if any(es) else None,
                        color=color[table.fusion_of.get(method, method)],
                        marker=markers[k % len(markers)], markersize=4, linewidth=1.3,
                        linestyle="--" if dashed else "-", capsize=2, label=method,
                    )
                    handles.setdefault(method, line)
                ax.set_xticks(range(len(xs)))
                ax.set_xticklabels(ticks)
                ax.set_xlim(-0.3, len(xs) - 0.7)
                ax.set_ylabel(f"{metric} (%)")
                if row == 0:
                    ax.set_title(FAMILY_TITLES.get(fam, fam))
        labels = [m for m in table.methods if m in handles]
        ncol = max(1, min(len(labels), int(fig.get_figwidth() / 1.1)))
        if labels:
            fig.legend([handles[m] for m in labels], labels, loc="lower center", ncol=ncol,
                       fontsize=8, bbox_to_anchor=(0.5, 0.0))
        legend_rows = math.ceil(len(labels) / ncol) if labels else 0
        fig.tight_layout(rect=(0, 0.3 * legend_rows / fig.get_figheight(), 1, 1))
        fig.savefig(path, dpi=150)
    return path


# --------------------------------------------------------------------------------------------
# Files and command line
# --------------------------------------------------------------------------------------------


_FIRST_COLUMNS = ("job", "status", "method") + CHOICE_KEYS + (
    "mAP", "NDS", "mATE", "mASE", "mAOE", "mAVE", "mAAE", "num_val_samples",
) + TIMING_KEYS + ("git_commit", "error", "overrides", "job_dir")


def csv_columns(rows: list[dict[str, Any]]) -> list[str]:
    """Fixed leading columns, then other metrics, per-class AP, and applied.* sorted."""
    keys = {k for r in rows for k in r if not k.startswith("_")}
    rest = sorted(keys - set(_FIRST_COLUMNS),
                  key=lambda k: (k.startswith("AP."), k.startswith("applied."), k))
    return list(_FIRST_COLUMNS) + rest


def write_csv(rows: list[dict[str, Any]], path: str | Path) -> Path:
    path = Path(path)
    columns = csv_columns(rows)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            writer.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in columns})
    return path


def check_metrics(rows: list[dict[str, Any]], metrics: Sequence[str], where: Path) -> None:
    """ValueError listing the valid names when a metric is not one the finished jobs record."""
    known = {m for r in rows if r["status"] == "ok" for m in r.get("_metrics", ())}
    unknown = [m for m in metrics if m not in known]
    if known and unknown:
        raise ValueError(f"unknown metric(s) {', '.join(unknown)}: the jobs in {where} record "
                         f"{', '.join(sorted(known))}")


def finished_cells(rows: list[dict[str, Any]]) -> set[tuple[str, str]]:
    """(method, corruption) cells with at least one finished job."""
    return {(str(r.get("method")), str(r.get("corruption"))) for r in rows if r.get("status") == "ok"}


def _cells_on_disk(path: Path) -> set[tuple[str, str]]:
    """The finished cells an earlier grid.csv holds (empty when there is none or it is unreadable)."""
    try:
        with path.open(newline="") as f:
            return finished_cells(list(csv.DictReader(f)))
    except (OSError, csv.Error, UnicodeDecodeError):
        return set()


def write_report(
    sweep_dir: str | Path,
    metrics: Sequence[str] = ("mAP", "NDS"),
    delta: bool = False,
    plot: bool = True,
    echo: bool = True,
    force: bool = False,
) -> dict[str, Path]:
    """Write grid.csv, grid.md, grid.tex (and grid.png) into ``sweep_dir``; return their paths.

    ``delta`` adds a ΔmAP row per method; ``echo`` prints the Markdown table to stdout. Refuses
    (ValueError) a metric no finished job records, and to replace grid files that hold more
    finished cells than this report would, unless ``force``.
    """
    root = Path(sweep_dir)
    rows = collect(root)
    if not rows:
        raise FileNotFoundError(f"no job directories (metrics.json or .hydra/) under {root}")
    check_metrics(rows, metrics, root)
    before, now = _cells_on_disk(root / "grid.csv"), finished_cells(rows)
    if len(now) < len(before) and not force:
        lost = sorted(before - now)[:5]
        raise ValueError(f"{root / 'grid.csv'} holds {len(before)} finished cells, this report only "
                         f"{len(now)} (e.g. no finished job for {', '.join(f'{m} / {c}' for m, c in lost)}); "
                         f"not replacing the grid files (--force replaces them)")
    table = build_table(rows, metrics, expected=_expected_cells(root, rows))
    paths = {"csv": write_csv(rows, root / "grid.csv")}
    md = format_markdown(table, delta=delta)
    paths["md"] = root / "grid.md"
    paths["md"].write_text(md)
    paths["tex"] = root / "grid.tex"
    paths["tex"].write_text(format_latex(table, delta=delta))
    if plot:
        names = {str(r.get("data")) for r in rows}
        paths["png"] = plot_grid(table, root / "grid.png", names.pop() if len(names) == 1 else None)
    if echo:
        print(md, end="")
        print(f"\nwrote {', '.join(str(p) for p in paths.values())}")
    return paths


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m fusionlab.report",
        description="Tables (CSV, Markdown, LaTeX) and a plot from a fusionlab sweep directory.",
    )
    parser.add_argument("sweep_dir", type=Path, help="Hydra sweep root (one subdirectory per job)")
    parser.add_argument("--delta", action="store_true",
                        help="add a ΔmAP row (%% change against the clean column)")
    parser.add_argument("--metrics", nargs="+", default=["mAP", "NDS"],
                        help="metrics shown as table rows and plot panels (default: mAP NDS)")
    parser.add_argument("--no-plot", action="store_true", help="skip grid.png")
    parser.add_argument("--quiet", action="store_true", help="do not print the Markdown table")
    parser.add_argument("--force", action="store_true",
                        help="replace grid files even when they hold more finished cells")
    args = parser.parse_args(argv)
    try:
        write_report(args.sweep_dir, metrics=args.metrics, delta=args.delta,
                     plot=not args.no_plot, echo=not args.quiet, force=args.force)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
