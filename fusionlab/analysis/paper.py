"""The paper's Table III (nuScenes mAP, %) and its relative drops beside the grid's, and the
same drops per distance band (does misalignment cost more far away, as its geometry says?).

Absolute mAP on nuScenes and on the synthetic world are not comparable; the relative drop under
each misalignment, (mAP_c - mAP_clean) / mAP_clean, is what the study reproduces.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from ..eval.nuscenes import RANGE_BANDS
from .claims import AUGMENTED, ONE_SEED_CLAIM_MARGIN, PooledSweeps
from .labels import CLEAN, Method
from .render import linked
from .stats import compare, relative_change, sample_std
from .sweep import range_key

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


def grid_drops(grid: PooledSweeps, fusion: str, augment: str, corruption: str,
               key: str = "mAP") -> list[float]:
    """Per seed, this grid's relative drop of ``key`` in % (seeds with both cells finished)."""
    return list(pooled_drops([grid], fusion, augment, corruption, key).values())


def _mean_std(values: list[float], fmt: str = "+.1f") -> str:
    if not values:
        return "–"
    if len(values) == 1:
        return f"{values[0]:{fmt}} (n=1)"
    return f"{sum(values) / len(values):{fmt}} ± {sample_std(values):.1f} (n={len(values)})"


def table_iii_section(mis: PooledSweeps | None, link=None) -> list[str]:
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
        cells = [f"{paper_drop(fusion, augment, c):+.1f} / {_mean_std(grid_drops(mis, fusion, augment, c))}"
                 for c in MISALIGNMENTS]
        out.append(f"| {linked(mis.label(method), link(method) if link else None)} | " + " | ".join(cells) + " |")
    out += ["", "Each cell: paper / here.", ""]
    return out


RANGE_CORRUPTIONS = ("rot3", "trans100")
GROWS = {1: "grows with range", -1: "shrinks with range", 0: "undecided"}
RANGE_METHODS = (("conv_se", "none"), ("ours", "none"), ("ours", AUGMENTED))


def pooled_cells(grids: Sequence[PooledSweeps | None], fusion: str, augment: str, corruption: str,
                 key: str = "mAP") -> dict[Any, float]:
    """replicate (``replicate_key``) -> ``key`` in points of (fusion, augment) at ``corruption``,
    from every grid's untagged row of it (the first grid's row, tagged or not, as its table finds
    it): the misalignment grid first, then the reference rows the ablations ran beside their
    variants; the first finished job of each replicate."""
    out: dict[Any, float] = {}
    for i, grid in enumerate(g for g in grids if g is not None and g.table is not None):
        want = grid.method(fusion, augment) if i == 0 else Method(fusion, augment)
        for replicate, value in grid.per_seed(want, corruption, key, per_replicate=True).items():
            out.setdefault(replicate, value)
    return out


def pooled_drops(grids: Sequence[PooledSweeps | None], fusion: str, augment: str, corruption: str,
                 key: str = "mAP") -> dict[Any, float]:
    """replicate -> relative change of ``key`` in % at ``corruption`` (replicates with both cells)."""
    return relative_change(pooled_cells(grids, fusion, augment, CLEAN, key),
                           pooled_cells(grids, fusion, augment, corruption, key))


def range_section(mis: PooledSweeps | None, others: Sequence[PooledSweeps | None] = (), link=None) -> list[str]:
    """Markdown: clean AP per distance band and its relative drop at rot3 and trans100, pooled
    over the misalignment grid and the reference rows of ``others`` (the ablations' grids).

    A rotation of 3 degrees moves a point 0.5 m at 10 m and 1.6 m at 30 m, a translation the same
    everywhere: if the camera matters, the rotation's cost grows with range and the
    translation's does not. The synthetic world ends at 32 m, nuScenes evaluates cars to 50 m.
    """
    out = ["## Misalignment by distance from the ego", "",
           "mAP per ego-distance band (GT and predictions filtered by BEV distance) on the clean "
           "val split, and its relative change at rot3 and trans100 in %, mean ± std over "
           "replicates: the misalignment grid's seeds, then the plain rows the ablations ran "
           "beside their variants (a seed on other streams than the grid's is another replicate). "
           "3° moves a point 0.5 m at 10 m and 1.6 m at 30 m; a translation moves it the same "
           "everywhere.", ""]
    if mis is None or mis.table is None:
        return out + ["No misalignment sweep was given.", ""]
    grids = [mis, *others]
    bands = [name for name, _, _ in RANGE_BANDS]
    if not any(r.get(range_key(b)) is not None for r in mis.rows for b in bands):
        return out + ["The job records hold no per-distance AP.", ""]
    out += ["| method | band | clean mAP | " + " | ".join(f"{c} change" for c in RANGE_CORRUPTIONS)
            + " |", "|---|---|---|" + "---|" * len(RANGE_CORRUPTIONS)]
    shown = [(f, a, m) for f, a in RANGE_METHODS if (m := mis.method(f, a)) is not None]
    for fusion, augment, method in shown:
        for band in bands:
            key = range_key(band)
            clean = list(pooled_cells(grids, fusion, augment, CLEAN, key).values())
            drops = [_mean_std(list(pooled_drops(grids, fusion, augment, c, key).values()))
                     for c in RANGE_CORRUPTIONS]
            name = linked(mis.label(method), link(method) if link else None)
            out.append(f"| {name} | {band} | {_mean_std(clean, '.2f')} | "
                       + " | ".join(drops) + " |")
    near, far = range_key(bands[0]), range_key(bands[-1])
    out += ["", f"Does the cost grow with range? Per replicate, the change in the nearest band "
            f"({bands[0]}) minus the farthest ({bands[-1]}), in points of %: > 0 when the far band "
            "loses more.", ""]
    for fusion, augment, method in shown:
        for c in RANGE_CORRUPTIONS:
            comp = compare(pooled_drops(grids, fusion, augment, c, near),
                           pooled_drops(grids, fusion, augment, c, far), ONE_SEED_CLAIM_MARGIN)
            word = GROWS[comp.side]
            out.append(f"- {mis.label(method)}, {c}: {comp.margin:+.2f} ({comp.test}): **{word}**")
    out.append("")
    return out
