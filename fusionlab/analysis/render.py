"""Renderers of a ``Table`` and of job rows: Markdown, LaTeX (booktabs, the paper's Table III
layout) and CSV. Method labels are made here, from the records' configs."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Any

from ..records import TIMING_KEYS
from .labels import CLEAN, tex_escape
from .stats import CONFIDENCE
from .sweep import CHOICE_KEYS, label
from .table import FAILED, MISSING, Cell, Table


def _fmt_value(cell: Cell, metric: str, pm: str) -> str:
    text = f"{100.0 * cell.mean(metric):.2f}"
    if cell.n(metric) > 1:
        text += f"{pm}{100.0 * cell.std(metric):.2f}"
    return text


def _fmt_delta(value: float) -> str:
    return MISSING if not math.isfinite(value) else f"{value:+.1f}%".replace("+0.0%", "0.0%")


def cell_text(table: Table, method, corruption: str, metric: str) -> str:
    """Plain cell text: percentage with 2 decimals, ``mean ± std`` over several seeds."""
    cell = table.cell(method, corruption)
    if cell.n(metric):
        return _fmt_value(cell, metric, " ± ")
    return FAILED if cell.failed else MISSING


def linked(text: str, url: str | None) -> str:
    """``text`` as a Markdown link to ``url`` (as it is without one)."""
    return f"[{text}]({url})" if url else text


def format_markdown(table: Table, delta: bool = False, issues: bool = True, link=None,
                    notes: bool = True) -> str:
    """GitHub Markdown: **best**, <u>second</u>, one mAP/NDS (and ΔmAP) row group per method;
    ``issues`` lists failed and missing cells below it; ``link(method)``: where a row's label
    points (its sweeps); ``notes=False`` leaves out the notes a document states once."""
    head = ["Method", "Metric"] + [
        f"{c} ({lab})" if (lab := table.corruption(c)["label"]) is not None and c != CLEAN else c
        for c in table.corruptions
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * 2 + "---:|" * len(table.corruptions)]
    for method in table.methods:
        for i, metric in enumerate(table.metrics):
            cells = []
            for corruption in table.corruptions:
                text = cell_text(table, method, corruption, metric)
                mark = table.marks.get((method, corruption, metric))
                cells.append({"best": f"**{text}**", "second": f"<u>{text}</u>"}.get(mark, text))
            name = linked(table.label(method), link(method) if link else None) if i == 0 else ""
            lines.append("| " + " | ".join([name, metric] + cells) + " |")
        if delta:
            cells = ["" if c == CLEAN else _fmt_delta(table.delta(method, c)) for c in table.corruptions]
            lines.append("| " + " | ".join(["", "ΔmAP"] + cells) + " |")
    out = "\n".join(lines) + "\n"
    if notes:
        out += "\n".join(markdown_notes(table, delta)) + "\n"
    if issues and table.issues:
        out += "\n### Failed and missing cells\n\n" + "".join(f"- {i}\n" for i in table.issues)
    return out


def markdown_notes(table: Table, delta: bool = False) -> list[str]:
    """What ``format_markdown``'s cells mean."""
    notes = ["", "Values in %; **best** and <u>second</u> per column and metric."]
    if any(table.cell(m, c).n(met) > 1 for m in table.methods for c in table.corruptions
           for met in table.metrics):
        notes.append("Cells with several seeds show mean ± sample std over seeds.")
    if delta:
        notes.append("ΔmAP = (mAP − mAP_clean) / mAP_clean.")
    return notes


def format_noise(table: Table, noise: dict, link=None) -> str:
    """Markdown: each cell's mAP with its bootstrap interval over val samples (``rescore``), or
    n/a with the reason listed below the table."""
    head = ["Method"] + list(table.corruptions)
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * len(table.corruptions)]
    reasons: dict[str, int] = {}
    for method in table.methods:
        cells = []
        for corruption in table.corruptions:
            b = noise.get((method, corruption), "no finished job")
            if isinstance(b, str):
                reasons[b] = reasons.get(b, 0) + 1
                cells.append("n/a")
            else:
                cells.append(f"{b.value:.2f} {b.interval.text(signed=False)}")
        lines.append("| " + " | ".join([linked(table.label(method), link(method) if link else None)] + cells) + " |")
    shown = [b for b in noise.values() if not isinstance(b, str)]
    notes = [""]
    if shown:
        widths = [b.half_width for b in shown]
        notes.append(f"mAP in %, with its {CONFIDENCE:.0%} percentile bootstrap interval over the "
                     f"{shown[0].samples} val samples ({shown[0].resamples} resamples; a cell of "
                     f"several seeds: the interval of their mean, the same draws for every seed). "
                     f"Half-widths {min(widths):.2f} to {max(widths):.2f} points.")
    notes += [f"n/a ({n} cell{'s' * (n != 1)}): {why}." for why, n in sorted(reasons.items())]
    return "\n".join(lines + notes) + "\n"


def _latex_header(table: Table) -> list[str]:
    """The family row with a cmidrule under each family, then the column labels."""
    lines = []
    groups = table.families()
    if len(groups) > 1 or groups and groups[0][0] != "clean":
        heads, rules, col = [], [], 3
        for _, members in groups:
            span, title = len(members), table.corruption(members[0])["family_tex"]
            heads.append(rf"\multicolumn{{{span}}}{{c}}{{\textbf{{{title}}}}}")
            rules.append(rf"\cmidrule(lr){{{col}-{col + span - 1}}}")
            col += span
        lines.append(" & & " + " & ".join(heads) + r" \\")
        lines.append(" ".join(rules))
    labels = [table.corruption(c)["tex"] for c in table.corruptions]
    lines.append(r"\textbf{Fusion step} & \textbf{Metric} & "
                 + " & ".join(rf"\multicolumn{{1}}{{c}}{{{lab}}}" for lab in labels) + r" \\")
    return lines


def _latex_cell(table: Table, method, corruption: str, metric: str) -> str:
    cell = table.cell(method, corruption)
    if cell.n(metric):
        text = _fmt_value(cell, metric, r" $\pm$ ")
    else:
        text = r"\textit{failed}" if cell.failed else "--"
    mark = table.marks.get((method, corruption, metric))
    return {"best": r"\textbf{" + text + "}", "second": r"\underline{" + text + "}"}.get(mark, text)


def format_latex(table: Table, delta: bool = False, caption: str | None = None) -> str:
    """booktabs table in the paper's Table III layout (\\textbf best, \\underline second)."""
    lines = ["% fusionlab.analysis: needs \\usepackage{booktabs}"]
    lines += [f"% {tex_escape(i)}" for i in table.issues]
    lines += [
        r"\begin{table*}[t]", r"\centering",
        r"\caption{" + (caption or "Detection results per fusion step and corruption "
                        r"(values in \%; best in \textbf{bold}, second \underline{underlined}).") + "}",
        r"\label{tab:fusionlab_grid}",
        r"\begin{tabular}{ll" + "r" * len(table.corruptions) + "}",
        r"\toprule",
    ]
    lines += _latex_header(table)
    lines.append(r"\midrule")
    for i, method in enumerate(table.methods):
        if i:
            lines.append(r"\midrule")
        desc = table.description(method)
        for j, metric in enumerate(table.metrics):
            cells = [_latex_cell(table, method, c, metric) for c in table.corruptions]
            if j == 0:
                name = tex_escape(table.label(method))
            elif j == 1 and desc:
                name = r"{\scriptsize\textit{" + tex_escape(desc) + "}}"
            else:
                name = ""
            lines.append(f"{name} & {tex_escape(metric)} & " + " & ".join(cells) + r" \\")
        if delta:
            cells = ["" if c == CLEAN else tex_escape(_fmt_delta(table.delta(method, c))).replace(MISSING, "--")
                     for c in table.corruptions]
            lines.append(r" & $\Delta$mAP & " + " & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table*}"]
    return "\n".join(lines) + "\n"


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
    """One line per job; ``method`` is its label."""
    path = Path(path)
    columns = csv_columns(rows)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            line = {k: ("" if r.get(k) is None else r.get(k)) for k in columns}
            writer.writerow({**line, "method": label(r)})
    return path


def image_link(alt: str, png: Path, out_dir: Path) -> str:
    """The Markdown image of ``png`` in a document written to ``out_dir``, linked relative to it
    so the document renders wherever the repository is checked out."""
    return f"![{alt}]({Path(os.path.relpath(png.resolve(), out_dir.resolve())).as_posix()})"
