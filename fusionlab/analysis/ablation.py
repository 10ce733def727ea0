"""The issue-18 ablations: training variants of a fusion step, each compared with its reference
row by seed at the clean, rot3 and trans100 cells (does the variant keep more of its mAP?).

A variant is told apart by the values its jobs' records hold for the ablation's config keys
(``augment.epochs=3``), not by the sweep's overrides, so one ablation pools sweeps launched in
any way, and the misalignment grid's sweeps supply the reference rows (ours, ours + aug,
conv_se with the camera frozen) without being run again.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .claims import NOT_REPRODUCED, REPRODUCED, UNCLEAR, Grid, load_grid
from .labels import CLEAN, NO_AUGMENT, augment_label, fusion_info
from .stats import Comparison, compare, sample_std
from .sweep import finite

CELLS = (CLEAN, "rot3", "trans100")
CORRUPTED = CELLS[1:]
ONE_SEED_MARGIN = 1.0
"""Unpaired cells of one seed each: points (or points of relative drop) a difference must reach."""
ROBUST_WORDS = {REPRODUCED: "more robust", NOT_REPRODUCED: "less robust", UNCLEAR: "undecided"}


@dataclass(frozen=True)
class Ablation:
    """One ablation: the question, the config keys its variants differ in with their defaults (a
    label names only the keys off their default), the fusion steps it trains, which augments its
    rows may have (None: any), and what the reference row holds: no augment and, for keys outside
    ``augment.``, their defaults."""

    name: str
    title: str
    question: str
    defaults: tuple[tuple[str, Any], ...]
    fusions: tuple[str, ...]
    augments: tuple[str, ...] | None = None
    command: str = ""


ABLATIONS = {
    "augmentation": Ablation(
        "augmentation", "Ablation: the last-epoch augmentation",
        "Which noise schedule, if any, makes ours + aug more robust than ours at rot3 and trans100? "
        "Noise in the last 1 (the paper's protocol), 3 or 6 epochs; the noisy epoch at the "
        "stepped-down lr (1e-5) or at 1e-4; ±0.1 m / ±1° or ±0.3 m / ±3°.",
        defaults=(("augment.epochs", 1), ("augment.lr", None), ("augment.misalign.trans", 0.1),
                  ("augment.misalign.rot", 1.0)),
        fusions=("ours",),
        command=("python -m fusionlab -m method=ours_aug corruption=none,rot3,trans100 seed=0,1,2 "
                 "augment.epochs=3 (then augment.epochs=6; augment.lr=1e-4; "
                 "augment.misalign.trans=0.3 augment.misalign.rot=3), one sweep per variant"),
    ),
    "frozen_camera": Ablation(
        "frozen_camera", "Ablation: the frozen camera",
        "Does training the camera stream with the fusion step (schedule.freeze_camera=false) "
        "change its robustness to misalignment?",
        defaults=(("schedule.freeze_camera", True),), fusions=("conv_se", "ours"), augments=NO_AUGMENT,
        command=("python -m fusionlab -m method=conv_se,ours schedule.freeze_camera=false "
                 "corruption=none,rot3,trans100 seed=0,1,2"),
    ),
}


def config_value(config: Mapping | None, dotted: str) -> Any:
    """``config`` at ``a.b.c`` (None when any level is missing)."""
    node: Any = config or {}
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


@dataclass(frozen=True)
class Variant:
    """A row of an ablation: fusion step, augment and the values of the ablation's keys that are
    off their defaults (keys under ``augment.`` mean nothing without augmentation: left out)."""

    fusion: str
    augment: str
    changed: tuple[tuple[str, Any], ...]

    @property
    def augmented(self) -> bool:
        return self.augment not in NO_AUGMENT

    def label(self) -> str:
        text = fusion_info(self.fusion)["label"]
        if self.augmented:
            text += f" + {augment_label(self.augment)}"
        return text + (" (" + ", ".join(f"{k}={v}" for k, v in self.changed) + ")" if self.changed else "")


def variant_of(row: Mapping, ablation: Ablation) -> Variant:
    augment = str(row.get("augment"))
    changed = []
    for key, default in ablation.defaults:
        if augment in NO_AUGMENT and key.startswith("augment."):
            continue
        value = config_value(row.get("_config"), key)
        if value is not None and value != default:
            changed.append((key, value))
    return Variant(str(row.get("fusion")), augment, tuple(changed))


def _is_reference(v: Variant) -> bool:
    return not v.augmented and not v.changed


def per_seed(rows: Sequence[Mapping], ablation: Ablation) -> dict[Variant, dict[str, dict[Any, float]]]:
    """variant -> cell -> seed -> mAP points (the first finished job of each, as the grids count)."""
    out: dict[Variant, dict[str, dict[Any, float]]] = {}
    for r in rows:
        cell = str(r.get("corruption"))
        if (str(r.get("fusion")) not in ablation.fusions or cell not in CELLS or r["status"] != "ok"
                or not finite(r.get("mAP"))
                or (ablation.augments is not None and str(r.get("augment")) not in ablation.augments)):
            continue
        v = variant_of(r, ablation)
        out.setdefault(v, {}).setdefault(cell, {}).setdefault(r.get("seed"), 100.0 * float(r["mAP"]))
    return out


def drops(cells: Mapping[str, Mapping[Any, float]], corruption: str) -> dict[Any, float]:
    """seed -> relative mAP drop in % of the clean mAP at ``corruption`` (positive = lost)."""
    clean, hit = cells.get(CLEAN, {}), cells.get(corruption, {})
    return {s: 100.0 * (clean[s] - hit[s]) / clean[s] for s in clean if s in hit and clean[s] > 0}


def _stat(values: Mapping[Any, float], fmt: str = ".2f") -> str:
    v = list(values.values())
    if not v:
        return "–"
    mean = sum(v) / len(v)
    return f"{mean:{fmt}} (n=1)" if len(v) == 1 else f"{mean:{fmt}} ± {sample_std(v):.2f} (n={len(v)})"


def _decide(c: Comparison) -> str:
    return REPRODUCED if c.side > 0 else NOT_REPRODUCED if c.side < 0 else UNCLEAR


@dataclass(frozen=True)
class Finding:
    """A variant against its reference at one corrupted cell."""

    variant: Variant
    reference: Variant
    corruption: str
    mAP: Comparison
    """variant − reference mAP at the cell, points."""
    drop: Comparison
    """reference's relative drop − the variant's, points of %: > 0 = the variant keeps more."""

    @property
    def verdict(self) -> str:
        return _decide(self.drop)


def findings(table: Mapping[Variant, Mapping[str, Mapping[Any, float]]]) -> list[Finding]:
    """Every variant against the reference row of its fusion step, at each corrupted cell."""
    out = []
    references = {v.fusion: v for v in table if _is_reference(v)}
    for v in sorted(table, key=_order):
        ref = references.get(v.fusion)
        if ref is None or v == ref:
            continue
        for c in CORRUPTED:
            out.append(Finding(v, ref, c,
                               compare(table[v].get(c, {}), table[ref].get(c, {}), ONE_SEED_MARGIN),
                               compare(drops(table[ref], c), drops(table[v], c), ONE_SEED_MARGIN)))
    return out


def _order(v: Variant) -> tuple:
    return (fusion_info(v.fusion)["order"], v.fusion, v.augmented, bool(v.changed), repr(v.changed))


def _fmt(x: float) -> str:
    return f"{x:+.2f}" if math.isfinite(x) else "n/a"


def ablation_section(ablation: Ablation, grid: Grid | None, reference: Grid | None) -> list[str]:
    """Markdown: the ablation's variants (mean ± std over seeds), then each variant against its
    reference at rot3 and trans100, by the paired rule, and the answer to the question."""
    out = [f"## {ablation.title}", "", ablation.question, ""]
    if ablation.command:
        out += [f"Run as `{ablation.command}`; the reference rows come from the misalignment grid's "
                "sweeps where the ablation's own do not hold them.", ""]
    rows = [r for g in (grid, reference) if g is not None for r in g.rows]
    table = per_seed(rows, ablation)
    if grid is None or not any(not _is_reference(v) for v in table):
        return out + ["No sweep of this ablation was given (`--ablation "
                      f"{ablation.name} SWEEP_DIR...`), or its sweeps hold no variant yet.", ""]
    references = {v.fusion: v for v in table if _is_reference(v)}
    out += ["| variant | " + " | ".join(f"{'clean' if c == CLEAN else c} mAP" for c in CELLS) + " | "
            + " | ".join(f"{c} drop %" for c in CORRUPTED) + " |",
            "|---|" + "---:|" * (len(CELLS) + len(CORRUPTED))]
    for v in sorted(table, key=_order):
        cells = table[v]
        out.append(f"| {v.label()} | "
                   + " | ".join(_stat(cells.get(c, {})) for c in CELLS) + " | "
                   + " | ".join(_stat(drops(cells, c), ".1f") for c in CORRUPTED) + " |")
    out += ["", "Drop: (clean − corrupted) / clean mAP in %, per seed. Each variant against its "
            "reference (the row without the change): the difference of the drops, reference − "
            "variant (> 0: the variant keeps more of its mAP), decided by the paired rule below.", ""]
    found = findings(table)
    for f in found:
        ref = f.reference.label()
        out.append(f"- {f.variant.label()} vs {ref}, {f.corruption}: mAP "
                   f"{_fmt(f.mAP.margin)} ({f.mAP.test}); drop {_fmt(f.drop.margin)} "
                   f"({f.drop.test}): **{ROBUST_WORDS[f.verdict]}**")
    missing = [v.label() for v in table if not _is_reference(v) and v.fusion not in references]
    if missing:
        out.append(f"- no reference row for {', '.join(missing)}: not compared")
    verdicts: dict[Variant, list[str]] = {}
    for f in found:
        verdicts.setdefault(f.variant, []).append(f.verdict)
    both = " and ".join(CORRUPTED)
    winners = [v.label() for v, vs in verdicts.items() if all(x == REPRODUCED for x in vs)]
    losers = [v.label() for v, vs in verdicts.items() if NOT_REPRODUCED in vs]
    answer = (f"more robust than its reference at both {both}: {', '.join(winners)}" if winners
              else f"no variant is decisively more robust than its reference at both {both}")
    if losers:
        answer += f"; decisively less robust in at least one: {', '.join(losers)}"
    return out + ["", f"**Answer** (at this seed count): {answer}.", ""]


def load_ablations(given: Mapping[str, Sequence]) -> dict[str, Grid | None]:
    """``--ablation NAME SWEEP_DIR...`` pairs -> their pooled sweeps (unknown names refused)."""
    unknown = sorted(set(given) - set(ABLATIONS))
    if unknown:
        raise ValueError(f"unknown ablation {', '.join(unknown)}; known: {', '.join(ABLATIONS)}")
    return {name: load_grid(f"ablation {name}", dirs) for name, dirs in given.items()}
