"""The corruption suite's report: robustness scores per method and family (RA, RRA, CE, RR and
mRA, mRRA, mCE, mRR, on NDS and mAP, mean ± std over seeds) as Markdown, LaTeX and a heat map,
and the AP per ego-distance band of every cell. The formulas are ``fusionlab.eval.robustness``'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..eval.nuscenes import RANGE_BANDS
from ..eval.robustness import CLEAN as SCORE_CLEAN
from ..eval.robustness import DEFAULT_BASELINE, FAMILY_SCORES, MEAN_SCORES, robustness_by_metric
from .claims import ONE_SEED_CLAIM_MARGIN, PooledSweeps, fmt_margin, misalignment_drop
from .labels import CLEAN, Method, conf_node, tex_escape
from .render import format_latex, format_markdown, image_link, linked
from .stats import CONFIDENCE, Replicate, compare
from .sweep import conf_method, finite, range_key, replicate_key
from .table import MISSING, Table, build_table

METRICS = ("NDS", "mAP")
RANGE_METRICS = tuple(range_key(name) for name, _, _ in RANGE_BANDS)
SCORE_TEXT = {
    "RA": "RA_c = mean_s M_{c,s} / M_clean",
    "RRA": "RRA_c = Σ_s M_{c,s} / Σ_s M^base_{c,s} − 1",
    "CE": "CE_c = Σ_s (1 − M_{c,s}) / Σ_s (1 − M^base_{c,s})",
    "RR": "RR_c = Σ_s M_{c,s} / (3 M_clean)",
}
SCORE_TEX = {"RA": r"RA$_c$", "RRA": r"RRA$_c$", "CE": r"CE$_c$", "RR": r"RR$_c$"}


@dataclass
class Suite:
    """The suite's scores and what labels them: ``scores[metric][method][family | "mean"][score]``
    is ``{"mean", "std", "n"}`` as ``robustness_scores`` returns it."""

    table: Table
    """The NDS/mAP grid of the suite's cells (method order and labels, family titles)."""
    methods: list[Method]
    families: list[str]
    titles: dict[str, tuple[str, str]]
    """family -> (Markdown title, LaTeX title)."""
    scores: dict[str, dict]
    baseline: str
    baseline_method: Method | None
    notes: list[str] = field(default_factory=list)
    ranges: Table | None = None
    """The per-distance AP of every suite cell, None when no record holds ``by_range``."""


def is_suite_family(family: str, node: Any = None) -> bool:
    """A family of the corruption suite: its YAML composes ``effects`` (the paper's presets do not)."""
    effects = node.get("effects") if isinstance(node, dict) else None
    return bool(effects or conf_node("corruption", family).get("effects"))


def resolve_baseline(name: str, methods: list[Method]) -> Method | None:
    """The row a baseline name means: a fusion step, or a conf/method row (``ours_aug``)."""
    fusion, augment = conf_method(name)
    return next((m for m in methods if (m.fusion, m.augment) == (fusion, augment) and not m.tags), None)


def build_suite(rows: list[dict[str, Any]], baseline: str = DEFAULT_BASELINE) -> Suite | None:
    """The suite's scores from a sweep's rows; None when the sweep has no suite cell."""
    table = build_table(rows, METRICS)
    families = [fam for fam, members in table.families(clean=False)
                if any(is_suite_family(fam, (r.get("_config") or {}).get("corruption"))
                       for r in rows if str(r.get("corruption")) in members)]
    if not families:
        return None
    members = {c for fam, cols in table.families(clean=False) if fam in families for c in cols}
    notes: list[str] = []
    flat, seen = [], set()
    for r in rows:
        corruption = str(r.get("corruption"))
        if r["status"] != "ok" or (corruption != CLEAN and corruption not in members) \
                or not all(finite(r.get(m)) for m in METRICS):
            continue  # a job without both values counts as not finished
        info = table.corruption(corruption)
        if corruption != CLEAN and not isinstance(info["severity"], int):
            continue  # not a step of a ladder (a composed corruption): no place in a family's scores
        key = (r["method"], r.get("seed"), corruption)
        if key in seen:
            continue  # the suite evaluates clean once per severity: the same model, the same value
        seen.add(key)
        flat.append({"method": r["method"], "seed": replicate_key(r),  # pairs only on the same streams
                     "family": SCORE_CLEAN if corruption == CLEAN else info["family"],
                     "severity": info["severity"], **{m: r.get(m) for m in METRICS}})
    flat = _complete(flat, table, notes)
    scored = {r["method"] for r in flat}
    base = resolve_baseline(baseline, [m for m in table.methods if m in scored])
    if base is None:
        notes.append(f"The baseline `{baseline}` is not among this sweep's scored methods, so RRA and CE "
                     f"(relative to it) are missing (—); choose another with `--baseline` or `hydra.callbacks.report.baseline`.")
    scores = robustness_by_metric(flat, METRICS, baseline=base if base is not None else baseline,
                                  pairs=Replicate.pairs_with)
    methods = [m for m in table.methods if m in scores[METRICS[0]]]
    titles = {fam: (table.corruption(cols[0])["family_title"], table.corruption(cols[0])["family_tex"])
              for fam, cols in table.families(clean=False) if fam in families}
    suite_rows = [r for r in rows if str(r.get("corruption")) in members | {CLEAN}]
    ranges = None
    if any(r.get(k) is not None for r in suite_rows for k in RANGE_METRICS):
        ranges = build_table(suite_rows, RANGE_METRICS)
    return Suite(table, methods, families, titles, scores, baseline, base, notes, ranges)


def _complete(flat: list[dict], table: Table, notes: list[str]) -> list[dict]:
    """Score a (method, seed)'s family only when it has every severity the sweep has for that
    family (else its values become NaN, so that family and the seed's m-scores are left out of
    mean ± std rather than averaged over fewer severities or families), and only with a clean run."""
    sev: dict[str, list] = {}
    have: dict[tuple, set] = {}
    clean = {(r["method"], r["seed"]) for r in flat if r["family"] == SCORE_CLEAN}
    for r in flat:
        if r["family"] != SCORE_CLEAN:
            sev.setdefault(r["family"], []).append(r["severity"])
            have.setdefault((r["method"], r["seed"], r["family"]), set()).add(r["severity"])
    keep, dropped = [], set()
    for r in flat:
        ms = (r["method"], r["seed"])
        if ms not in clean:
            dropped.add(f"{table.label(r['method'])} (seed {r['seed']}): no clean value")
        elif r["family"] == SCORE_CLEAN or have[(*ms, r["family"])] == set(sev[r["family"]]):
            keep.append(r)
    for method, seed in sorted(clean, key=lambda ms: (table.methods.index(ms[0]), str(ms[1]))):
        for fam, levels in sev.items():
            if have.get((method, seed, fam), set()) != set(levels):
                dropped.add(f"{table.label(method)} / {fam} (seed {seed}): not every severity finished")
                keep += [{"method": method, "seed": seed, "family": fam, "severity": s,
                          **dict.fromkeys(METRICS, math.nan)} for s in sorted(set(levels))]
    notes += [f"Left out of the scores: {d}." for d in sorted(dropped)]
    return keep


# --------------------------------------------------------------------------------------------
# Rendering


def _stat(s: dict | None, pm: str) -> str:
    """A score in % (RRA signed), ``mean ± std`` over several seeds; — when undefined."""
    if not s or not s["n"] or not math.isfinite(s["mean"]):
        return MISSING
    text = f"{100.0 * s['mean']:.2f}"
    return text + (f"{pm}{100.0 * s['std']:.2f}" if s["n"] > 1 else "")


def _value(suite: Suite, metric: str, method: Method, family: str, score: str) -> dict | None:
    fam = suite.scores[metric].get(method, {}).get(family) or {}
    return fam.get(MEAN_SCORES[score] if family == "mean" else score)


def _grid_rows(suite: Suite, metric: str, pm: str, label) -> list[list[str]]:
    """(score, method label, values per family, the mean) rows of one metric's table."""
    out = []
    for score in FAMILY_SCORES:
        for i, method in enumerate(suite.methods):
            values = [_stat(_value(suite, metric, method, f, score), pm) for f in [*suite.families, "mean"]]
            out.append([score if i == 0 else "", label(method), *values])
    return out


def _notes(suite: Suite) -> list[str]:
    base = (f"the baseline is `{suite.baseline}`" if suite.baseline_method is not None
            else f"the baseline `{suite.baseline}` is missing")
    return [f"Scores in % (mean ± sample std over seeds where there are several; n = "
            f"{_seed_counts(suite)}); {base}. "
            + "; ".join(SCORE_TEXT.values()) + "; the last column is their mean over the families "
            "(mRA, mRRA, mCE, mRR). Higher is better except CE. With one clean value per run, "
            "RA_c and RR_c are the same number (MultiCorrupt's and Robo3D's names for it)."] + suite.notes


def _seed_counts(suite: Suite) -> str:
    ns = {s["n"] for met in suite.scores.values() for fams in met.values()
          for fam in fams.values() for s in fam.values() if s["n"]}
    return ", ".join(map(str, sorted(ns))) or "0"


def format_suite_markdown(suite: Suite, level: int = 2, link=None) -> str:
    """One table per metric (rows: score x method, columns: families and the mean), then the
    per-distance AP grid; ``level``: the heading level of the two parts; ``link(method)``: where a
    row's label points (its sweeps)."""
    h = "#" * level

    def label(method: Method) -> str:
        return linked(suite.table.label(method), link(method) if link else None)

    out = [f"{h} Robustness scores (corruption suite)", ""]
    for metric in METRICS:
        head = ["Score", "Method", *(suite.titles[f][0] for f in suite.families), "mean"]
        out += [f"{h}# On {metric}", "", "| " + " | ".join(head) + " |",
                "|---|---|" + "---:|" * (len(head) - 2)]
        out += ["| " + " | ".join(r) + " |" for r in _grid_rows(suite, metric, " ± ", label)]
        out.append("")
    for note in _notes(suite):
        out += [note, ""]
    out += [f"{h} AP by distance from the ego", ""]
    if suite.ranges is None:
        out.append("The job records hold no `by_range` AP (written before it was recorded).")
    else:
        out.append(format_markdown(suite.ranges, issues=False, link=link).rstrip())
        out.append(f"Rows: the mAP of the boxes {', '.join(n for n, _, _ in RANGE_BANDS)} from the ego "
                   "(GT and predictions filtered by BEV distance, as the class_range filter).")
    return "\n".join(out).rstrip() + "\n"


def _ordinal(n: int) -> str:
    return f"{n}{'th' if 10 <= n % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(n % 10, 'th')}"


def _ranked(suite: Suite, metric: str, family: str, score: str, steps: list[Method]) -> list[tuple[Method, dict]]:
    """The steps with a finite ``score`` on ``family``, highest first."""
    have = [(m, _value(suite, metric, m, family, score)) for m in steps]
    have = [(m, v) for m, v in have if v and v["n"] and math.isfinite(v["mean"])]
    return sorted(have, key=lambda mv: -mv[1]["mean"])


def _separation(first: dict, second: dict) -> str:
    """first − second in score points, decided by the document's rule (paired over shared seeds)."""
    c = compare({s: 100.0 * v for s, v in first["seeds"].items()},
                {s: 100.0 * v for s, v in second["seeds"].items()}, ONE_SEED_CLAIM_MARGIN)
    if c.interval is not None:
        how = f"paired, {c.n} seeds, {CONFIDENCE:.0%} t-interval {c.interval.text()}"
    else:
        how = "one shared seed" if c.paired else c.test
    return f"{fmt_margin(c.margin)} ({how}): {'**separated**' if c.side > 0 else 'not separated'}"


def ranking_section(suite: Suite, mis: PooledSweeps | None = None, metric: str = "mAP", level: int = 3) -> list[str]:
    """Which fusion step is most robust per family (the single-sensor references left out):
    the highest RA and the next, whether the seeds separate them, the highest RRA (the most
    ``metric`` kept, relative to the baseline), and where ``ours`` ranks; then ``ours``' rank
    by mRA here against its rank by mean relative mAP drop on the misalignment grid ``mis``."""
    steps = [m for m in suite.methods if not m.single_sensor]
    h = "#" * level
    out = [f"{h} Most robust fusion step per family (on {metric})", ""]
    if len(steps) < 2:
        return out + ["Fewer than two fusion steps were scored: nothing to rank.", ""]
    label = suite.table.label
    ours = resolve_baseline("ours", steps)
    out += ["| Family | highest RA | next | RA: first − next | highest RRA | ours' rank by RA / RRA |",
            "|---|---|---|---|---|---|"]
    for fam in [*suite.families, "mean"]:
        title = suite.titles[fam][0] if fam != "mean" else "**mean** (mRA, mRRA)"
        ra, rra = _ranked(suite, metric, fam, "RA", steps), _ranked(suite, metric, fam, "RRA", steps)
        if len(ra) < 2:
            out.append(f"| {title} | {MISSING} | {MISSING} | {MISSING} | {MISSING} | {MISSING} |")
            continue
        (m1, v1), (m2, v2) = ra[0], ra[1]
        best_rra = f"{label(rra[0][0])} {_stat(rra[0][1], ' ± ')}" if rra else MISSING
        where = [m for m, _ in ra], [m for m, _ in rra]
        rank = " / ".join(f"{_ordinal(w.index(ours) + 1)} of {len(w)}" if ours in w else MISSING
                          for w in where)
        out.append(f"| {title} | {label(m1)} {_stat(v1, ' ± ')} | {label(m2)} {_stat(v2, ' ± ')} | "
                   f"{_separation(v1, v2)} | {best_rra} | {rank} |")
    out += ["", f"RA and RRA in % on {metric} (mean ± std over seeds). RA is relative to the step's "
            "own clean value, so a weak clean model can rank high; RRA ranks by the corrupted values "
            f"themselves (relative to `{suite.baseline}`). *Separated*: the first is decisively above the "
            "next by the rule of the comparisons below (a t-interval over the shared seeds that "
            "excludes zero; one shared seed decides nothing). The difference is taken over the seeds "
            "both steps hold, so where their means cover different seeds it can be negative.", ""]
    out += _misalignment_rank(suite, mis, metric, steps, ours) + [""]
    return out


def _misalignment_rank(suite: Suite, mis: PooledSweeps | None, metric: str, steps: list[Method],
                       ours: Method | None) -> list[str]:
    """One sentence: ours' rank by mRA here against its rank on the misalignment grid, over the
    fusion steps both hold."""
    if ours is None:
        return ["`ours` was not scored in the suite, so its rank cannot be compared."]
    if mis is None or mis.table is None:
        return ["No misalignment grid was given, so ours' rank there cannot be compared."]
    pairs = []
    for m in steps:
        there = mis.method(m.fusion, m.augment)
        drop = misalignment_drop(mis, there) if there is not None else math.nan
        ra = _value(suite, metric, m, "mean", "RA")
        if math.isfinite(drop) and ra and ra["n"] and math.isfinite(ra["mean"]):
            pairs.append((m, ra["mean"], drop))
    if ours not in [m for m, _, _ in pairs]:
        return ["ours lacks a complete misalignment row or an mRA, so its ranks cannot be compared."]
    here = [m for m, _, _ in sorted(pairs, key=lambda p: -p[1])]
    there = [m for m, _, _ in sorted(pairs, key=lambda p: p[2])]
    a, b = here.index(ours) + 1, there.index(ours) + 1
    verdict = "the same rank" if a == b else f"a {'better' if a < b else 'worse'} rank here"
    return [f"Among the {len(pairs)} fusion steps both hold ({', '.join(suite.table.label(m) for m in here)}, "
            f"by mRA), ours ranks {_ordinal(a)} by mRA on {metric} here and {_ordinal(b)} by its mean "
            "relative mAP drop over the misalignment grid's corruptions (the smallest drop first): "
            f"{verdict}. Both measure a drop relative to the step's own clean value."]


def format_suite_latex(suite: Suite) -> str:
    """booktabs tables (one per metric, then the per-distance AP), names escaped."""
    lines = ["% fusionlab.analysis: needs \\usepackage{booktabs}"]
    lines += [f"% {tex_escape(n)}" for n in suite.notes]
    cols = len(suite.families) + 1
    for metric in METRICS:
        lines += [r"\begin{table*}[t]", r"\centering",
                  r"\caption{Robustness scores on " + tex_escape(metric) + r" (in \%, mean $\pm$ std over "
                  r"seeds; baseline " + tex_escape(suite.baseline)
                  + ("" if suite.baseline_method is not None else r" missing: RRA and CE not shown") + ").}",
                  rf"\label{{tab:fusionlab_suite_{metric}}}",
                  r"\begin{tabular}{ll" + "r" * cols + "}", r"\toprule",
                  r"\textbf{Score} & \textbf{Fusion step} & "
                  + " & ".join(rf"\multicolumn{{1}}{{c}}{{{suite.titles[f][1]}}}" for f in suite.families)
                  + r" & \multicolumn{1}{c}{mean} \\", r"\midrule"]
        for i, row in enumerate(_grid_rows(suite, metric, r" $\pm$ ", lambda m: tex_escape(suite.table.label(m)))):
            if i and row[0]:
                lines.append(r"\midrule")
            if row[0]:
                row[0] = SCORE_TEX[row[0]]
            lines.append(" & ".join(c.replace(MISSING, "--") for c in row) + r" \\")
        lines += [r"\bottomrule", r"\end{tabular}", r"\end{table*}", ""]
    if suite.ranges is not None:
        lines.append(format_latex(suite.ranges, caption=r"mAP by distance from the ego per cell (in \%)."))
    return "\n".join(lines).rstrip() + "\n"


def plot_suite(suite: Suite, path: str | Path, score: str = "RA") -> Path:
    """Heat map method x family of ``score`` (and its mean), one panel per metric, values written in."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    fams = [*suite.families, "mean"]
    fig = Figure(figsize=(0.7 * len(fams) + 2.5, (0.35 * len(suite.methods) + 1.4) * len(METRICS)))
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(METRICS), 1, squeeze=False)
    for ax, metric in zip(axes[:, 0], METRICS):
        grid = np.array([[100.0 * ((_value(suite, metric, m, f, score) or {}).get("mean", math.nan))
                          for f in fams] for m in suite.methods], dtype=float)
        im = ax.imshow(np.ma.masked_invalid(grid), cmap="viridis", aspect="auto")
        mid = float(np.nanmean(grid)) if np.isfinite(grid).any() else 0.0
        for (i, j), v in np.ndenumerate(grid):
            ax.text(j, i, "—" if math.isnan(v) else f"{v:.0f}", ha="center", va="center", fontsize=7,
                    color="white" if math.isnan(v) or v < mid else "black")
        ax.set_xticks(range(len(fams)))
        ax.set_xticklabels([suite.titles[f][0] for f in suite.families] + [MEAN_SCORES[score]],
                           rotation=40, ha="right", fontsize=7)
        ax.set_yticks(range(len(suite.methods)))
        ax.set_yticklabels([suite.table.label(m) for m in suite.methods], fontsize=7)
        ax.set_title(f"{score}_c on {metric} (%)", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.03)
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    return path


def write_suite(rows: list[dict[str, Any]], root: Path, baseline: str = DEFAULT_BASELINE,
                plot: bool = True) -> dict[str, Path]:
    """robustness.md / .tex (/ .png) into ``root`` when the sweep has suite cells; {} otherwise."""
    suite = build_suite(rows, baseline)
    if suite is None:
        return {}
    paths = {"suite_md": root / "robustness.md", "suite_tex": root / "robustness.tex"}
    paths["suite_md"].write_text(format_suite_markdown(suite))
    paths["suite_tex"].write_text(format_suite_latex(suite))
    if plot and suite.methods:
        paths["suite_png"] = plot_suite(suite, root / "robustness.png")
    return paths


def document_section(grid: PooledSweeps, img_dir: Path, out_dir: Path, baseline: str = DEFAULT_BASELINE,
                     mis: PooledSweeps | None = None, link=None, commands: bool = True) -> list[str]:
    """The results document's suite section from the pooled suite sweeps: the commands that made
    them (unless ``commands=False``: a provenance page lists them), the score tables, the heat
    map, the per-distance AP, and the most robust step per family with ours' rank against the
    misalignment grid ``mis``; ``link(method)``: where a row's label points."""
    out = ["## Corruption suite: robustness scores", ""]
    if grid.table is None:
        return out + [f"The suite sweep{'s' * (len(grid.sweeps) > 1)} "
                      f"({', '.join(f'`{s.label}`' for s in grid.sweeps)}) hold no job yet.", ""]
    if commands:
        out += ["Made by:", "", "```"]
        out += [sw.command or f"(unknown: no readable multirun.yaml in {sw.label})" for sw in grid.sweeps]
        out += ["```", ""]
    suite = build_suite(grid.rows, baseline)
    if suite is None:
        return out + ["These sweeps hold no cell of a corruption-suite family.", ""]
    out.append(format_suite_markdown(suite, level=3, link=link).rstrip())
    if not suite.methods:
        return out + [""]
    img_dir.mkdir(parents=True, exist_ok=True)
    png = plot_suite(suite, img_dir / "suite.png")
    return out + ["", image_link("RA_c per method and family on NDS and mAP", png, out_dir), ""] + ranking_section(suite, mis)


def listed_issues(issues: list[str]) -> list[str]:
    """A suite grid's issues without the clean column's repeats (the sweep evaluates clean once
    per severity by design)."""
    return [i for i in issues if not (i.startswith("duplicate: ") and f" / {CLEAN} (seed " in i)]
