"""The figure of a ``Table``: metric against severity, one line per method, one panel per family."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from .labels import CLEAN, OTHER, OTHER_FAMILY, Method
from .table import Table

_STYLE = {
    "font.family": "serif", "font.size": 9, "axes.grid": True, "grid.alpha": 0.3,
    "grid.linestyle": "--", "axes.spines.top": False, "axes.spines.right": False,
    "legend.frameon": False,
}
_MARKERS = "osD^v<>PX*h"


def _ticks(table: Table, family: str, members: list[str], data_name: str | None) -> list[str]:
    infos = [table.corruption(c) for c in members]
    ticks = [infos[0]["clean_tick"] if infos else "none"] + [i["tick"] for i in infos]
    if family == "beams" and data_name and "kitti" in data_name.lower():
        ticks[0] = "64"  # KITTI's sensor has 64 beams
    return ticks


def plot_grid(table: Table, path: str | Path, data_name: str | None = None,
              methods: list[Method] | None = None) -> Path:
    """Write the figure (Agg, no GUI) of ``methods`` (default: all the table's). The legend gets
    about 1.1 columns per inch of figure width, so it is never clipped; an augmented variant
    shares its step's colour, dashed; a step's colour comes from the whole table, so it is the
    same in a figure of a subset."""
    from matplotlib import rc_context
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    families = table.families(clean=False) or [(OTHER, [])]  # clean only: one lone clean point
    metrics = table.metrics
    fusions = list(dict.fromkeys(m.fusion for m in table.methods))
    color = {f: f"C{i % 10}" for i, f in enumerate(fusions)}
    marker = {m: _MARKERS[k % len(_MARKERS)] for k, m in enumerate(table.methods)}
    drawn = table.methods if methods is None else [m for m in table.methods if m in methods]
    handles: dict[Any, Any] = {}
    with rc_context(_STYLE):
        fig = Figure(figsize=(3.2 * len(families) + 0.6, 2.6 * len(metrics) + 0.6))
        FigureCanvasAgg(fig)
        axes = fig.subplots(len(metrics), len(families), squeeze=False)
        for col, (fam, members) in enumerate(families):
            xs = [CLEAN] + members
            for row, metric in enumerate(metrics):
                ax = axes[row][col]
                for method in drawn:
                    ys = [100.0 * table.cell(method, c).mean(metric) for c in xs]
                    es = [100.0 * table.cell(method, c).std(metric) for c in xs]
                    if members and all(math.isnan(y) for y in ys[1:]):
                        continue  # a lone clean point says nothing about this family
                    if all(math.isnan(y) for y in ys):
                        continue
                    line = ax.errorbar(
                        range(len(xs)), ys, yerr=es if any(es) else None, color=color[method.fusion],
                        marker=marker[method], markersize=4, linewidth=1.3,
                        linestyle="--" if method.augmented else "-", capsize=2, label=table.label(method),
                    )
                    handles.setdefault(method, line)
                ax.set_xticks(range(len(xs)))
                ax.set_xticklabels(_ticks(table, fam, members, data_name))
                ax.set_xlim(-0.3, len(xs) - 0.7)
                ax.set_ylabel(f"{metric} (%)")
                if row == 0:
                    ax.set_title(table.corruption(members[0])["family_title"] if members else OTHER_FAMILY["title"])
        shown = [m for m in drawn if m in handles]
        ncol = max(1, min(len(shown), int(fig.get_figwidth() / 1.1)))
        if shown:
            fig.legend([handles[m] for m in shown], [table.label(m) for m in shown], loc="lower center",
                       ncol=ncol, fontsize=8, bbox_to_anchor=(0.5, 0.0))
        legend_rows = math.ceil(len(shown) / ncol) if shown else 0
        fig.tight_layout(rect=(0, 0.3 * legend_rows / fig.get_figheight(), 1, 1))
        fig.savefig(path, dpi=150)
    return path
