"""Job rows -> the grid: (method, corruption) cells pooled over seeds, best and second marked.

A cell holds its values per seed, their mean and sample std (``stats``); comparisons between cells
are made in ``stats`` and ``claims``. Renderers and claims read only the ``Table``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from .labels import (
    CLEAN,
    Method,
    corruption_info,
    corruption_order,
    fusion_info,
    method_label,
    method_order,
)
from .stats import sample_std
from .sweep import describe, finite

MISSING = "—"
FAILED = "failed"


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
        return sample_std(self.values.get(metric, []))


@dataclass
class Stat:
    """A cell's mAP in points: mean and sample std over its n seeds (std 0 for one seed)."""

    mean: float
    std: float
    n: int

    @classmethod
    def of(cls, values: Iterable[float]) -> Stat:
        """The Stat of per-seed values already in points (one or more)."""
        v = list(values)
        return cls(sum(v) / len(v), sample_std(v), len(v))

    def text(self) -> str:
        if self.n > 1:
            return f"{self.mean:.2f} ± {self.std:.2f} (n={self.n})"
        return f"{self.mean:.2f} (n={self.n})"


@dataclass
class Table:
    """The aggregated grid: ordered methods and corruptions, cells, marks and listed problems."""

    methods: list[Method]
    corruptions: list[str]
    metrics: tuple[str, ...]
    cells: dict[tuple[Method, str], Cell]
    marks: dict[tuple[Method, str, str], str]
    """(method, corruption, metric) -> "best" | "second"."""
    issues: list[str]
    configs: dict[Method, dict] = field(default_factory=dict)
    """method -> the config of its first job record (where its labels come from)."""
    corruption_infos: dict[str, dict] = field(default_factory=dict)
    """corruption -> its ``corruption_info`` (from the job records)."""

    def label(self, method: Method) -> str:
        return method_label(method, self.configs.get(method))

    def description(self, method: Method) -> str:
        """The fusion step's one-line description."""
        return fusion_info(method.fusion, (self.configs.get(method) or {}).get("fusion"))["description"]

    def find(self, fusion: str, augment: str = "none") -> Method | None:
        """The first row of step ``fusion`` trained with ``augment``, None if the grid lacks it."""
        return next((m for m in self.methods if m.fusion == fusion and m.augment == augment), None)

    def corruption(self, name: str) -> dict[str, Any]:
        """The labels, family and severity of column ``name``."""
        return self.corruption_infos.get(name) or corruption_info(name)

    def families(self, clean: bool = True) -> list[tuple[str, list[str]]]:
        """The columns grouped by family, in column order: the unit of a figure panel, a LaTeX
        column group, or a per-family score."""
        groups: list[tuple[str, list[str]]] = []
        for c in self.corruptions:
            fam = self.corruption(c)["family"]
            if fam == "clean" and not clean:
                continue
            if groups and groups[-1][0] == fam:
                groups[-1][1].append(c)
            else:
                groups.append((fam, [c]))
        return groups

    def cell(self, method: Method | None, corruption: str) -> Cell:
        return self.cells.get((method, corruption), Cell())

    def stat(self, method: Method | None, corruption: str, metric: str = "mAP") -> Stat | None:
        """A cell's metric in points, None when it holds no finished seed."""
        cell = self.cell(method, corruption)
        if method is None or not cell.n(metric):
            return None
        return Stat(100.0 * cell.mean(metric), 100.0 * cell.std(metric), cell.n(metric))

    def delta(self, method: Method, corruption: str) -> float:
        """ΔmAP in % against this method's clean column: (mAP - mAP_clean) / mAP_clean."""
        clean = self.cell(method, CLEAN).mean("mAP")
        value = self.cell(method, corruption).mean("mAP")
        if not (math.isfinite(clean) and math.isfinite(value)) or clean == 0:
            return math.nan
        return 100.0 * (value - clean) / clean


def _add_row(row: dict[str, Any], cell: Cell, metrics: tuple[str, ...], seen: dict, issues: list[str]) -> None:
    method, corruption = row["method"], str(row.get("corruption"))
    what = f"{method_label(method, row.get('_config'))} / {corruption} (seed {row.get('seed')}) in {row['job']}"
    if row["status"] != "ok":
        (cell.missing if row["status"] == "missing" else cell.failed).append(row)
        issues.append(describe(row))
        return
    key = (method, corruption, row.get("seed"))
    if key in seen:
        # A repeated seed would be counted twice in mean ± std: keep the first, say so.
        issues.append(f"duplicate: {what} repeats {seen[key]}; ignored")
        return
    seen[key] = row["job"]
    cell.seeds.append(row.get("seed"))
    for metric in set(metrics) | {"mAP"}:
        value = row.get(metric)
        if finite(value):
            cell.values.setdefault(metric, []).append(float(value))
        elif metric in metrics:
            issues.append(f"no value: {metric} of {what} is {value!r}")


def _marks(cells: Mapping, methods: list[Method], corruptions: list[str], metrics: Sequence[str]) -> dict:
    """Best and second per column and metric, on the values as shown (2 decimals of a percent)."""
    marks: dict[tuple[Method, str, str], str] = {}
    for corruption in corruptions:
        for metric in metrics:
            ranked = {m: round(100.0 * cells[(m, corruption)].mean(metric), 2) for m in methods
                      if (m, corruption) in cells and cells[(m, corruption)].n(metric)}
            if len(ranked) < 2:
                continue  # a lone value is neither best nor second of anything
            distinct = sorted(set(ranked.values()), reverse=True)
            for m, v in ranked.items():
                if v == distinct[0]:
                    marks[(m, corruption, metric)] = "best"
                elif len(distinct) > 1 and v == distinct[1]:
                    marks[(m, corruption, metric)] = "second"
    return marks


def build_table(
    rows: list[dict[str, Any]],
    metrics: Sequence[str] = ("mAP", "NDS"),
    expected: Iterable[tuple[Method, str]] = (),
) -> Table:
    """Group rows into (method, corruption) cells, pool seeds, mark best and second per column."""
    metrics = tuple(metrics)
    cells: dict[tuple[Method, str], Cell] = {}
    issues: list[str] = []
    seen: dict[tuple[Method, str, Any], str] = {}
    configs: dict[Method, dict] = {}
    infos: dict[str, dict] = {}
    for row in rows:
        method, corruption = row["method"], str(row.get("corruption"))
        configs.setdefault(method, row.get("_config") or {})
        if corruption not in infos:
            infos[corruption] = corruption_info(corruption, (row.get("_config") or {}).get("corruption"))
        _add_row(row, cells.setdefault((method, corruption), Cell()), metrics, seen, issues)
    for method, corruption in expected:
        cells.setdefault((method, corruption), Cell())
    order = {m: method_order(m, configs.get(m)) for m, _ in cells}
    methods = sorted(order, key=lambda m: order[m])
    corruptions = corruption_order((c for _, c in cells), infos)
    for method in methods:
        holes = [c for c in corruptions
                 if not ((cell := cells.get((method, c))) and (cell.seeds or cell.failed or cell.missing))]
        if holes:
            issues.append(f"missing: {method_label(method, configs.get(method))} / {', '.join(holes)}: "
                          "no job in the sweep")
    return Table(methods, corruptions, metrics, cells, _marks(cells, methods, corruptions, metrics),
                 issues, configs, infos)



GLANCE_COLUMNS = ("none", "rot3", "trans100")


def glance_markdown(table: Table, corruptions: Sequence[str] = GLANCE_COLUMNS,
                    augmented: bool = False) -> str:
    """The README's "Results at a glance": one row per method (trained without a training variant
    unless ``augmented``), its seed count, mAP as mean ± std over seeds at each column, and beside
    each corrupted column the relative drop ΔmAP."""
    head = ["method", "seeds"]
    for c in corruptions:
        head += ["clean mAP"] if c == CLEAN else [f"{c} mAP", f"{c} ΔmAP"]
    lines = ["| " + " | ".join(head) + " |", "|---|---:|" + "---:|" * (len(head) - 2)]
    for method in table.methods:
        if method.augment != "none" and not augmented:
            continue
        cells = [table.label(method), str(table.cell(method, CLEAN).n("mAP"))]
        for c in corruptions:
            stat = table.stat(method, c)
            text = MISSING if stat is None else (
                f"{stat.mean:.2f} ± {stat.std:.2f}" if stat.n > 1 else f"{stat.mean:.2f}")
            cells.append(text)
            if c != CLEAN:
                d = table.delta(method, c)
                cells.append(MISSING if not math.isfinite(d) else f"{d:+.1f} %")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
