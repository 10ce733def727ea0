"""A sweep directory -> grid.csv, grid.md, grid.tex and grid.png in its root.

Failed and missing cells are listed and shown as ``failed`` / ``—`` instead of stopping the
report; a report that would hold fewer finished cells than the grid files already there is
refused, so a sweep folder that lost jobs never overwrites a fuller grid.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from .plot import plot_grid
from .render import format_latex, format_markdown, format_noise, write_csv
from .rescore import grid_noise
from .suite import DEFAULT_BASELINE, write_suite
from .sweep import collect, expected_cells, label
from .table import build_table


def check_metrics(rows: list[dict[str, Any]], metrics: Sequence[str], where: Path) -> None:
    """ValueError listing the valid names when a metric is not one the finished jobs record."""
    known = {m for r in rows if r["status"] == "ok" for m in r.get("_metrics", ())}
    unknown = [m for m in metrics if m not in known]
    if known and unknown:
        raise ValueError(f"unknown metric(s) {', '.join(unknown)}: the jobs in {where} record "
                         f"{', '.join(sorted(known))}")


def finished_cells(pairs: Iterable[tuple[str, str, str]]) -> set[tuple[str, str]]:
    """(method label, corruption) of the (status, method label, corruption) triples that finished."""
    return {(m, c) for status, m, c in pairs if status == "ok"}


def _cells_on_disk(path: Path) -> set[tuple[str, str]]:
    """The finished cells an earlier grid.csv holds (empty when there is none or it is unreadable)."""
    try:
        with path.open(newline="") as f:
            return finished_cells((r.get("status"), str(r.get("method")), str(r.get("corruption")))
                                  for r in csv.DictReader(f))
    except (OSError, csv.Error, UnicodeDecodeError):
        return set()


def write_report(
    sweep_dir: str | Path,
    metrics: Sequence[str] = ("mAP", "NDS"),
    delta: bool = False,
    plot: bool = True,
    echo: bool = True,
    force: bool = False,
    bootstrap: int = 0,
    baseline: str = DEFAULT_BASELINE,
) -> dict[str, Path]:
    """Write grid.csv, grid.md, grid.tex (and grid.png) into ``sweep_dir``; return their paths.
    A sweep with corruption-suite cells also gets robustness.md/.tex/.png (``baseline``: the
    method RRA and CE compare with).

    ``delta`` adds a ΔmAP row per method; ``bootstrap`` > 0 adds each cell's bootstrap interval
    over val samples to grid.md (0 by default: a sweep's end stays quick); ``echo`` prints the
    Markdown table to stdout. Refuses
    (ValueError) a metric no finished job records, and to replace grid files that hold more
    finished cells than this report would, unless ``force``.
    """
    root = Path(sweep_dir)
    rows = collect(root)
    if not rows:
        raise FileNotFoundError(f"no job directories (metrics.json or .hydra/) under {root}")
    check_metrics(rows, metrics, root)
    before = _cells_on_disk(root / "grid.csv")
    now = finished_cells((r["status"], label(r), str(r.get("corruption"))) for r in rows)
    if len(now) < len(before) and not force:
        lost = sorted(before - now)[:5]
        raise ValueError(f"{root / 'grid.csv'} holds {len(before)} finished cells, this report only "
                         f"{len(now)} (e.g. no finished job for {', '.join(f'{m} / {c}' for m, c in lost)}); "
                         f"not replacing the grid files (--force replaces them)")
    table = build_table(rows, metrics, expected=expected_cells(root, rows))
    md = format_markdown(table, delta=delta)
    if bootstrap > 0:
        md += "\n### Evaluation noise\n\n" + format_noise(table, grid_noise(rows, bootstrap))
    try:  # a read-only or full sweep folder: one line naming it, not a traceback
        paths = {"csv": write_csv(rows, root / "grid.csv")}
        paths["md"] = root / "grid.md"
        paths["md"].write_text(md)
        paths["tex"] = root / "grid.tex"
        paths["tex"].write_text(format_latex(table, delta=delta))
        if plot:
            names = {str(r.get("data")) for r in rows}
            paths["png"] = plot_grid(table, root / "grid.png", names.pop() if len(names) == 1 else None)
        paths.update(write_suite(rows, root, baseline, plot))
    except OSError as err:
        raise ValueError(f"cannot write the grid files in {root}: {err.strerror or err}") from None
    if echo:
        print(md, end="")
        print(f"\nwrote {', '.join(str(p) for p in paths.values())}")
    return paths
