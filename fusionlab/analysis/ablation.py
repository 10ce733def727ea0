"""Training variants of a model, each compared with its reference row by seed: the
ablations (does the variant keep more of its mAP at rot3 and trans100?) and the precision
check (is bf16's mAP that of fp32 within the seed noise?).

A variant is told apart by the values its jobs' records hold for the ablation's config keys
(``augment.epochs=3``), not by the sweep's overrides, so one ablation pools sweeps launched in
any way, and the grids' sweeps supply the reference rows (ours, ours + aug, conv_se with the
camera frozen, every fp32 cell) without being run again.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .claims import NOT_REPRODUCED, REPRODUCED, UNCLEAR, PooledSweeps, decide, fmt_margin, load_grid
from .labels import CLEAN, NO_AUGMENT, Method, augment_label, fusion_info
from .render import linked
from .stats import Comparison, compare, relative_change, sample_std
from .sweep import finite, replicate_key

CELLS = (CLEAN, "rot3", "trans100")
ONE_SEED_MARGIN = 1.0
"""Unpaired cells of one seed each: points (or points of relative drop) a difference must reach."""
ROBUSTNESS, EQUALITY = "robustness", "equality"
"""What an ablation asks: whether a variant drops less under a corruption than its reference
(paired rule on the relative drops), or whether its mAP equals the reference's in every cell
within the between-seed noise (the reference cell's seed std)."""
ROBUST_WORDS = {REPRODUCED: "more robust", NOT_REPRODUCED: "less robust", UNCLEAR: "undecided"}
CLEAN_WORDS = {REPRODUCED: "higher clean mAP", NOT_REPRODUCED: "lower clean mAP", UNCLEAR: "undecided"}
"""A robustness ablation's clean cell: what the variant gains or costs before any corruption
(the paired rule on its mAP), beside the question it answers."""
EQUAL, DIFFERS = "equal within the seed noise", "differs by more than the seed noise"
NO_NOISE = "undecided (one seed: no seed noise to compare with)"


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
    """A command that runs one variant (or all of them)."""
    others: str = ""
    """How the other variants differ from ``command``, in words."""
    cells: tuple[str, ...] = CELLS
    """The clean cell first, then the corrupted ones."""
    test: str = ROBUSTNESS
    variant_streams: bool = False
    """Whether a variant trains its own streams (bf16 streams for a bf16 model): then a variant
    pairs with its reference by seed alone; otherwise only where both rest on the same streams."""

    def holds(self, method: Method, cell: str) -> bool:
        """Whether the ablation compares this (method, cell): its steps, augments and cells."""
        return (method.fusion in self.fusions and cell in self.cells
                and (self.augments is None or method.augment in self.augments))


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
                 "augment.epochs=3"),
        others=("then the same with `augment.epochs=6`, with `augment.lr=1e-4` and with "
                "`augment.misalign.trans=0.3 augment.misalign.rot=3`, one sweep per variant"),
    ),
    "frozen_camera": Ablation(
        "frozen_camera", "Ablation: the frozen camera",
        "Does training the camera stream with the fusion step (schedule.freeze_camera=false) "
        "change its robustness to misalignment?",
        defaults=(("schedule.freeze_camera", True),), fusions=("conv_se", "ours"), augments=NO_AUGMENT,
        command=("python -m fusionlab -m method=conv_se,ours schedule.freeze_camera=false "
                 "corruption=none,rot3,trans100 seed=0,1,2"),
    ),
    "precision": Ablation(
        "precision", "Ablation: bf16 against fp32",
        "Does training and evaluating in bf16 autocast (trainer.precision=bf16-mixed) give fp32's "
        "mAP? The default moves to bf16 only if no paired difference exceeds the between-seed "
        "noise (the fp32 cell's std over seeds).",
        defaults=(("trainer.precision", "32-true"),),
        fusions=("lidar_only", "camera_only", "conv_se", "ours"), augments=NO_AUGMENT,
        cells=(CLEAN, "rot3", "layers4"), test=EQUALITY, variant_streams=True,
        command=("python -m fusionlab -m method=lidar_only,camera_only,conv_se,ours "
                 "corruption=none,rot3,layers4 seed=0,1,2 trainer.precision=bf16-mixed"),
        others="and the same without the precision for the fp32 seeds the grids lack",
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


def replicate(row: Mapping, ablation: Ablation) -> Any:
    """What pairs a variant's row with its reference's (``replicate_key``); the seed alone where
    the variant trains its own streams."""
    return row.get("seed") if ablation.variant_streams else replicate_key(row)


def per_seed(rows: Sequence[Mapping], ablation: Ablation) -> dict[Variant, dict[str, dict[Any, float]]]:
    """variant -> cell -> replicate (``replicate``: the seed, with the streams where known) ->
    mAP points (the first finished job of each, as the grids count)."""
    out: dict[Variant, dict[str, dict[Any, float]]] = {}
    for r in rows:
        cell = str(r.get("corruption"))
        if not ablation.holds(r["method"], cell) or r["status"] != "ok" or not finite(r.get("mAP")):
            continue
        v = variant_of(r, ablation)
        out.setdefault(v, {}).setdefault(cell, {}).setdefault(replicate(r, ablation), 100.0 * float(r["mAP"]))
    return out


def drops(cells: Mapping[str, Mapping[Any, float]], corruption: str) -> dict[Any, float]:
    """seed -> relative mAP drop in % of the clean mAP at ``corruption`` (positive = lost)."""
    return {s: -c for s, c in relative_change(cells.get(CLEAN, {}), cells.get(corruption, {})).items()}


def _stat(values: Mapping[Any, float], fmt: str = ".2f") -> str:
    v = list(values.values())
    if not v:
        return "–"
    mean = sum(v) / len(v)
    return f"{mean:{fmt}} (n=1)" if len(v) == 1 else f"{mean:{fmt}} ± {sample_std(v):.2f} (n={len(v)})"


@dataclass(frozen=True)
class Finding:
    """A variant against its reference at one cell."""

    variant: Variant
    reference: Variant
    corruption: str
    test: str
    mAP: Comparison
    """variant − reference mAP at the cell, points."""
    noise: float
    """The reference cell's std over seeds, points: what an equality check holds the gap to (nan
    below 2 seeds, and for a robustness ablation, which decides by its intervals instead)."""
    drop: Comparison | None = None
    """reference's relative drop − the variant's, points of %: > 0 = the variant keeps more
    (corrupted cells only)."""

    @property
    def verdict(self) -> str:
        if self.test == ROBUSTNESS:
            return CLEAN_WORDS[decide(self.mAP)] if self.corruption == CLEAN else ROBUST_WORDS[decide(self.drop)]
        if not math.isfinite(self.noise) or self.mAP.n < 1:
            return NO_NOISE
        return EQUAL if abs(self.mAP.margin) <= self.noise else DIFFERS


def findings(table: Mapping[Variant, Mapping[str, Mapping[Any, float]]], ablation: Ablation) -> list[Finding]:
    """Every variant against the reference row of its fusion step at every cell: by the drops at
    each corrupted cell and by mAP at the clean one (a robustness ablation), or by mAP against the
    seed noise (an equality check)."""
    out = []
    references = {v.fusion: v for v in table if _is_reference(v)}
    for v in sorted(table, key=_order):
        ref = references.get(v.fusion)
        if ref is None or v == ref:
            continue
        for c in ablation.cells:
            if not table[v].get(c) or not table[ref].get(c):
                continue  # the section lists it as not compared
            robustness = ablation.test == ROBUSTNESS
            seeds = list(table[ref][c].values())
            noise = sample_std(seeds) if len(seeds) > 1 and not robustness else math.nan
            drop = (compare(drops(table[ref], c), drops(table[v], c), ONE_SEED_MARGIN)
                    if robustness and c != CLEAN else None)
            out.append(Finding(v, ref, c, ablation.test,
                               compare(table[v].get(c, {}), table[ref].get(c, {}), ONE_SEED_MARGIN),
                               noise, drop))
    return out


def _order(v: Variant) -> tuple:
    return (fusion_info(v.fusion)["order"], v.fusion, v.augmented, bool(v.changed), repr(v.changed))


def _answer(found: list[Finding], ablation: Ablation) -> str:
    if ablation.test == EQUALITY:
        differ = sorted({f"{f.variant.label()} at {f.corruption}" for f in found if f.verdict == DIFFERS})
        open_ = sorted({f.variant.label() for f in found if f.verdict == NO_NOISE})
        if differ:
            return f"not equal: {', '.join(differ)} differ by more than the seed noise"
        if open_:
            return f"no cell differs by more than the seed noise, but {', '.join(open_)} lack seeds to tell"
        return "every cell is equal within the seed noise"
    both = " and ".join(ablation.cells[1:])
    robust: dict[Variant, list[str]] = {}  # the corrupted cells: the question asked
    for f in found:
        if f.corruption != CLEAN:
            robust.setdefault(f.variant, []).append(f.verdict)
    winners = [v.label() for v, vs in robust.items() if all(x == ROBUST_WORDS[REPRODUCED] for x in vs)]
    losers = [v.label() for v, vs in robust.items() if ROBUST_WORDS[NOT_REPRODUCED] in vs]
    answer = (f"more robust than its reference at both {both}: {', '.join(winners)}" if winners
              else f"no variant is decisively more robust than its reference at both {both}")
    if losers:
        answer += f"; decisively less robust in at least one: {', '.join(losers)}"
    for word in (CLEAN_WORDS[REPRODUCED], CLEAN_WORDS[NOT_REPRODUCED]):
        named = [f.variant.label() for f in found if f.corruption == CLEAN and f.verdict == word]
        if named:
            answer += f"; decisively {word}: {', '.join(named)}"
    return answer


def ablation_section(ablation: Ablation, grid: PooledSweeps | None, references: Sequence[PooledSweeps | None],
                     link: str | None = None) -> list[str]:
    """Markdown: the ablation's variants (mean ± std over seeds), then each variant against its
    reference row by seed, and the answer to the question. ``references``: the grids whose rows
    may be reference rows (or variants) too; ``link``: where the rows' labels point (the sweeps)."""
    out = [f"## {ablation.title}", "", ablation.question, ""]
    if ablation.command:
        others = f", {ablation.others}" if ablation.others else ""
        out += [f"Run as `{ablation.command}`{others}; the reference rows come from the grids' "
                "sweeps where the ablation's own do not hold them.", ""]
    rows = [r for g in (grid, *references) if g is not None for r in g.rows]
    table = per_seed(rows, ablation)
    if grid is None or not any(not _is_reference(v) for v in table):
        return out + ["No sweep of this ablation was given (`--ablation "
                      f"{ablation.name} SWEEP_DIR...`), or its sweeps hold no variant yet.", ""]
    corrupted = ablation.cells[1:]
    robustness = ablation.test == ROBUSTNESS
    shown = corrupted if robustness else ()
    out += ["| variant | " + " | ".join(f"{'clean' if c == CLEAN else c} mAP" for c in ablation.cells)
            + "".join(f" | {c} drop %" for c in shown) + " |",
            "|---|" + "---:|" * (len(ablation.cells) + len(shown))]
    for v in sorted(table, key=_order):
        cells = table[v]
        out.append(f"| {linked(v.label(), link)} | " + " | ".join(_stat(cells.get(c, {})) for c in ablation.cells)
                   + "".join(f" | {_stat(drops(cells, c), '.1f')}" for c in shown) + " |")
    if robustness:
        out += ["", "Drop: (clean − corrupted) / clean mAP in %, per seed. Each variant against its "
                "reference (the row without the change): the difference of the drops, reference − "
                "variant (> 0: the variant keeps more of its mAP), decided by the paired rule; at the clean "
                "cell, the paired difference of mAP, variant − reference.", ""]
    else:
        out += ["", "Each variant against its reference (the row without the change), per cell: the "
                "paired difference of mAP, variant − reference, against the reference cell's std "
                "over seeds (the between-seed noise).", ""]
    if not ablation.variant_streams:
        out += ["Rows pair by seed and, where their records name them (metrics.json `lineage`), by the "
                "streams they were trained from: a seed retrained on other streams is another "
                "replicate, not a pair, and n counts replicates.", ""]
    found = findings(table, ablation)
    for f in found:
        what = f"- {f.variant.label()} vs {f.reference.label()}, {f.corruption}: mAP {fmt_margin(f.mAP.margin)} ({f.mAP.test})"
        if f.drop is not None:
            what += f"; drop {fmt_margin(f.drop.margin)} ({f.drop.test})"
        elif not robustness and math.isfinite(f.noise):
            what += f"; seed noise {f.noise:.2f}"
        out.append(f"{what}: **{f.verdict}**")
    references_of = {v.fusion for v in table if _is_reference(v)}
    missing = [v.label() for v in table if not _is_reference(v) and v.fusion not in references_of]
    if missing:
        out.append(f"- no reference row for {', '.join(missing)}: not compared")
    asked = ablation.cells[1:] if robustness else ablation.cells
    done = {(f.variant, f.corruption) for f in found}
    gaps = [f"{v.label()} at {c}" for v in sorted(table, key=_order)
            if not _is_reference(v) and v.fusion in references_of for c in asked if (v, c) not in done]
    if gaps:
        out.append(f"- not compared (the variant or its reference lacks the cell): {', '.join(gaps)}")
    return out + ["", f"**Answer** (at this seed count): {_answer(found, ablation)}.", ""]


def load_ablations(given: Mapping[str, Sequence]) -> dict[str, PooledSweeps | None]:
    """``--ablation NAME SWEEP_DIR...`` pairs -> their pooled sweeps (unknown names refused)."""
    unknown = sorted(set(given) - set(ABLATIONS))
    if unknown:
        raise ValueError(f"unknown ablation {', '.join(unknown)}; known: {', '.join(ABLATIONS)}")
    return {name: load_grid(f"ablation {name}", dirs, _variant_tags(ABLATIONS[name]), ABLATIONS[name].holds)
            for name, dirs in given.items()}


def _variant_tags(ablation: Ablation):
    """Row -> its variant's ``key=value`` tags: bf16 and fp32 of one seed are two variants in
    the pooled grid, not a seed run twice."""
    return lambda row: tuple(f"{k}={v}" for k, v in variant_of(row, ablation).changed)
