"""The paper's Table III (nuScenes mAP, %) and its relative drops beside the grid's.

Absolute mAP on nuScenes and on the synthetic world are not comparable; the relative drop under
each misalignment, (mAP_c - mAP_clean) / mAP_clean, is what the study reproduces.
"""

from __future__ import annotations

from .claims import AUGMENTED, Grid
from .labels import CLEAN
from .stats import sample_std

MISALIGNMENTS = ("trans10", "trans100", "rot1", "rot3", "trans10_rot1")

TABLE_III_MAP = {  # (fusion, augment) -> mAP % per column: none, then MISALIGNMENTS
    ("add", "none"): (55.33, 55.27, 49.52, 53.47, 46.73, 53.37),
    ("concat", "none"): (47.30, 47.29, 41.69, 46.53, 37.43, 39.43),
    ("fc", "none"): (54.30, 53.39, 45.82, 51.05, 43.40, 49.97),
    ("conv", "none"): (51.06, 50.54, 44.71, 49.79, 41.70, 44.69),
    ("conv_encdec", "none"): (48.72, 48.50, 41.73, 46.75, 37.74, 47.20),
    ("conv_se", "none"): (57.20, 56.23, 49.18, 54.51, 46.40, 54.08),
    ("ours", "none"): (55.75, 55.08, 49.55, 53.53, 44.13, 52.25),
    ("ours", AUGMENTED): (56.34, 57.14, 53.92, 55.89, 49.36, 56.15),
}
"""Transcribed from the paper's Table III (tab:fusion_step_mis_alg_opt_results), mAP rows."""


def paper_drop(fusion: str, augment: str, corruption: str) -> float | None:
    """The paper's relative mAP drop in % at ``corruption`` (None if the table lacks it)."""
    row = TABLE_III_MAP.get((fusion, augment))
    if row is None or corruption not in MISALIGNMENTS:
        return None
    clean, value = row[0], row[1 + MISALIGNMENTS.index(corruption)]
    return 100.0 * (value - clean) / clean


def grid_drops(grid: Grid, fusion: str, augment: str, corruption: str) -> list[float]:
    """Per seed, this grid's relative mAP drop in % (seeds with both cells finished)."""
    method = grid.method(fusion, augment)
    if method is None:
        return []
    clean, cell = grid.per_seed(method, CLEAN), grid.per_seed(method, corruption)
    return [100.0 * (cell[s] - clean[s]) / clean[s] for s in clean if s in cell and clean[s]]


def table_iii_section(mis: Grid | None) -> list[str]:
    """Markdown: per method and misalignment, the paper's drop and this grid's (mean ± std)."""
    out = ["## The paper's Table III beside this grid", "",
           "Relative mAP change under each misalignment, (mAP - mAP clean) / mAP clean, in %: "
           "the paper's on nuScenes, then this grid's as mean ± std over seeds (n seeds). The "
           "absolute mAPs of the two datasets are not comparable; the drops are.", ""]
    if mis is None or mis.table is None:
        return out + ["No misalignment sweep was given, so there is nothing to compare.", ""]
    out += ["| method | " + " | ".join(MISALIGNMENTS) + " |",
            "|---|" + "---|" * len(MISALIGNMENTS)]
    for fusion, augment in TABLE_III_MAP:
        method = mis.method(fusion, augment)
        if method is None:
            continue
        cells = []
        for c in MISALIGNMENTS:
            drops = grid_drops(mis, fusion, augment, c)
            here = "–"
            if len(drops) > 1:
                here = f"{sum(drops) / len(drops):+.1f} ± {sample_std(drops):.1f} (n={len(drops)})"
            elif drops:
                here = f"{drops[0]:+.1f} (n=1)"
            cells.append(f"{paper_drop(fusion, augment, c):+.1f} / {here}")
        out.append(f"| {mis.label(method)} | " + " | ".join(cells) + " |")
    out += ["", "Each cell: paper / here.", ""]
    return out
