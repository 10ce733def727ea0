"""Real sweeps -> docs/results.md (the paper's grids and plots, checks and claims) and beside
it docs/provenance.md (the sweeps behind each row, their commands, commits, machines and times).

The sweeps of each kind (one per seed, say) are pooled into one grid with mean ± std over seeds.
Missing sweeps or cells are reported in the document instead of stopping it. The results open with
their tables; what every table shares is said once above them.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import re
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from ..records import this_machine
from ..train.cache import STREAMS
from .ablation import ABLATIONS, ablation_section, load_ablations
from .claims import RULES_TEXT, PooledSweeps, Verdict, load_grid, paper_claims, sensor_checks
from .labels import Method
from .paper import range_section, table_iii_section
from .plot import plot_grid
from .render import format_markdown, format_noise, image_link
from .rescore import RESAMPLES
from .store import grid_noise
from .suite import DEFAULT_BASELINE, document_section, listed_issues
from .sweep import Sweep, sorted_seeds

PROVENANCE = "provenance.md"
"""The provenance page, written beside the results document."""

KIND_TITLES = {
    "misalignment": "Camera-LiDAR misalignment grid (the paper's Table III)",
    "robustness": "LiDAR degradation grid (the paper's Tables I and IV)",
}


def _when(ts: float | None) -> str:
    if ts is None:
        return "n/a"
    return dt.datetime.fromtimestamp(ts, dt.UTC).strftime("%Y-%m-%d %H:%M UTC")


def _hours(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "n/a"
    return f"{seconds / 3600:.2f} h ({seconds:.0f} s)"


def anchor(*parts: str) -> str:
    """An HTML id from words (``misalignment``, ``conv_se``): lower case, runs of other
    characters as one dash."""
    return re.sub(r"[^a-z0-9]+", "-", " ".join(parts).lower()).strip("-")


def row_anchor(kind: str, method: Method) -> str:
    """The id of a grid row's entry on the provenance page (from the method, not its label)."""
    return anchor(kind, method.fusion, method.augment, *method.tags)


def _unique_sweeps(grids: dict[str, PooledSweeps | None]) -> list[tuple[list[str], Sweep]]:
    """Each sweep once (by label), with the kinds that read it, in the order they come."""
    found: dict[str, tuple[list[str], Sweep]] = {}
    for kind, g in grids.items():
        for sw in g.sweeps if g else ():
            found.setdefault(sw.label, ([], sw))[0].append(kind)
    return list(found.values())


def _sweep_link(sw: Sweep) -> str:
    return f"[`{sw.label}`](#{anchor('sweep', sw.label)})"


def _rows_and_sweeps(grids: dict[str, PooledSweeps | None]) -> list[str]:
    """Per grid, each row with the seeds and sweeps behind it: where the results' row labels
    point."""
    out = ["## Rows and their sweeps", "",
           "Each row label in the results links here: the seeds and the sweeps its jobs come from.", ""]
    for kind, g in grids.items():
        if g is None or g.table is None:
            continue
        out += [f'### <a id="{anchor(kind)}"></a>{kind}', "", "| Row | Seeds | Sweeps |", "|---|---|---|"]
        for m in g.table.methods:
            rows = [r for r in g.rows if r["method"] == m]
            seeds = ", ".join(str(x) for x in sorted_seeds(r.get("seed") for r in rows if r["status"] == "ok"))
            names = list(dict.fromkeys(r["job"].split("/", 1)[0] for r in rows))
            by_label = {sw.label: sw for sw in g.sweeps}
            links = ", ".join(_sweep_link(by_label[n]) if n in by_label else f"`{n}`" for n in names)
            out.append(f'| <a id="{row_anchor(kind, m)}"></a>{g.label(m)} | {seeds or "none"} | {links} |')
        out.append("")
    return out


def _provenance(grids: dict[str, PooledSweeps | None]) -> list[str]:
    """The provenance page's body: rows and their sweeps, the sweep index (seeds, jobs, time),
    code, machines, streams and the commands."""
    sweeps = _unique_sweeps(grids)
    if not sweeps:
        return ["No sweep was given.", ""]
    out = _rows_and_sweeps(grids)
    out += ["## Sweeps", "",
            "| Sweep | Read by | Seeds | Jobs ok / failed / not finished (of asked) | Σ train_s "
            "| Σ eval_s "
            "| metrics.json first → last | sweep start → last metrics.json |",
            "|---|---|---|---:|---:|---:|---:|---:|"]
    totals = {"train_s": 0.0, "eval_s": 0.0}
    for kinds, sw in sweeps:
        span = (sw.last_done - sw.first_done) if sw.first_done is not None else None
        since = (sw.last_done - sw.started) if sw.started and sw.last_done else None
        for key in totals:
            totals[key] += sw.seconds(key)
        seeds = ", ".join(str(s) for s in sw.seeds) or "none"
        ok, failed = sw.count("ok"), sw.count("failed")
        if sw.expected_jobs is not None and sw.expected_jobs >= len(sw.rows):
            jobs = f"{ok} / {failed} / {sw.expected_jobs - ok - failed} (of {sw.expected_jobs})"
        else:
            jobs = f"{ok} / {failed} / {sw.count('missing')} (of ?)"
        out.append(f'| <a id="{anchor("sweep", sw.label)}"></a>`{sw.label}` | {", ".join(kinds)} | {seeds} | '
                   f"{jobs} | {_hours(sw.seconds('train_s'))} | "
                   f"{_hours(sw.seconds('eval_s'))} | {_hours(span)} | {_hours(since)} |")
    out += ["", f"Total over all jobs: training {_hours(totals['train_s'])}, evaluation "
            f"{_hours(totals['eval_s'])}, together {_hours(sum(totals.values()))}. "
            "`train_s` counts only models a job trained itself (models are cached and shared "
            "across a sweep's corruptions, so most jobs train nothing); the wall-time columns "
            "run from the earliest to the latest finished job of the sweep, and from the "
            "sweep's first job start to its last finish (times recorded in metrics.json; "
            "records without them fall back to file mtimes, which a git checkout resets). "
            f"Last metrics.json: {_when(max((sw.last_done or 0) for _, sw in sweeps) or None)}.",
            ""]
    for kind, g in grids.items():
        if g is not None:
            out.append(f"Seeds in the {kind} grid: {', '.join(map(str, g.seeds)) or 'none'}.")
    out.append("")
    out += _stream_sets([(kinds[0], sw) for kinds, sw in sweeps])
    commits: Counter = Counter()
    for _, sw in sweeps:
        for r in sw.rows:
            if r["status"] == "ok":
                commits[str(r.get("git_commit") or "(not recorded)")] += 1
    out += ["## Code", ""]
    if commits:
        out += [f"- `{c}`: {n} finished job{'s' * (n != 1)}" for c, n in commits.most_common()]
        if any(c.endswith("-dirty") for c in commits):
            out.append("")
            out.append("A `-dirty` commit means the working tree had uncommitted changes when the "
                       "job ran.")
    else:
        out.append("No finished job, so no commit recorded.")
    out += ["", "## Machines", ""]
    recorded = [m for _, sw in sweeps for m in sw.machines]
    if recorded:
        kinds = Counter(json.dumps(m, sort_keys=True) for m in recorded)
        out.append("Recorded by the jobs themselves (metrics.json `machine`):")
        out.append("")
        for text, n in kinds.most_common():
            m = json.loads(text)
            out.append(f"- {n} job{'s' * (n != 1)}: "
                       + ", ".join(f"{k} {v}" for k, v in m.items()))
    else:
        out.append("The jobs did not record their machine. **Machine that generated this "
                   "report** (the process running `fusionlab.analysis results`, which may differ from the "
                   "one that ran the sweeps):")
        out.append("")
        m = this_machine()
        out.append(f"- platform: {m['platform']}; CPU: {m['cpu']}, {m['cpu_count']} logical "
                   f"CPUs; Python {m['python']}")
        out.append(f"- torch {m['torch']}, torch threads {m.get('torch_threads', 'n/a')} "
                   f"(OMP_NUM_THREADS={m['OMP_NUM_THREADS']})")
    out += ["", "## Commands", "",
            "Each sweep was launched as below (from its multirun.yaml), in the directory shown:", ""]
    for kinds, sw in sweeps:
        where = f" (cwd {sw.cwd})" if sw.cwd else ""
        out.append(f"- {_sweep_link(sw)}, {', '.join(kinds)}{where}:")
        out.append("")
        out.append("  ```")
        out.append(f"  {sw.command or '(unknown: no readable multirun.yaml in the sweep)'}")
        out.append("  ```")
        if sw.sweeper_params:
            params = "; ".join(f"{k}: {v}" for k, v in sw.sweeper_params.items())
            out.append(f"  Swept: {params}.")
        out.append("")
    return out


def _stream_sets(sweeps) -> list[str]:
    """Per seed, the stream sets the fusion models rest on, where records name them: a seed
    retrained elsewhere has others, and the comparisons pair it only with models on its own."""
    found: dict = {}
    for _, sw in sweeps:
        for r in sw.rows:
            if r["status"] == "ok" and r.get("fusion") not in STREAMS:
                tag = r.get("streams") or ("from scratch" if r.get("streams") == "" else "not named")
                found.setdefault(r.get("seed"), {}).setdefault(tag, set()).add(str(r.get("fusion")))
    named = {seed: sets for seed, sets in found.items() if set(sets) - {"not named"}}
    if not named:
        return []
    out = ["Streams under the fusion models (metrics.json `lineage`; records from before it name none): "
           "a comparison pairs two models of a seed only where the streams both name agree; a record "
           "that names none pairs by seed alone.", ""]
    for seed in sorted_seeds(named):
        out.append(f"- seed {seed}: " + "; ".join(
            f"{'`' + tag + '`' if tag != 'not named' else tag} ({', '.join(sorted(fusions))})"
            for tag, fusions in sorted(named[seed].items())))
    return out + [""]


def _grid_section(kind: str, grid: PooledSweeps | None, img_dir: Path, out_dir: Path,
                  resamples: int = RESAMPLES) -> list[str]:
    out = [f"## {KIND_TITLES[kind]}", ""]
    link = _row_links(kind)
    if grid is None:
        return out + [f"No {kind} sweep was given (`--{kind}`), so this grid is not shown.", ""]
    if grid.table is None:
        return out + [f"The {kind} sweep{'s' * (len(grid.sweeps) > 1)} "
                      f"({', '.join(f'`{s.label}`' for s in grid.sweeps)}) hold no job yet.", ""]
    # issues: their own section; what the cells mean: the common settings
    out.append(format_markdown(grid.table, delta=True, issues=False, link=link, notes=False))
    img_dir.mkdir(parents=True, exist_ok=True)
    names = {str(r.get("data")) for r in grid.rows}
    data_name = names.pop() if len(names) == 1 else None
    png = plot_grid(grid.table, img_dir / f"{kind}.png", data_name)
    out += [image_link(f"{kind} grid: mAP and NDS against severity", png, out_dir), ""]
    fusions = [m for m in grid.table.methods if not m.single_sensor]
    if fusions and len(fusions) < len(grid.table.methods):
        # a single-sensor reference far from the fusion steps squeezes their lines together
        png = plot_grid(grid.table, img_dir / f"{kind}_fusion.png", data_name, methods=fusions)
        out += ["The fusion steps alone, on their own scale:", "",
                image_link(f"{kind} grid, fusion steps only", png, out_dir), ""]
    out += [f"### Evaluation noise ({kind})", ""]
    noise = grid_noise(grid.rows, resamples) if resamples > 0 else {}
    if resamples <= 0:
        out += ["Not computed (`--bootstrap 0`).", ""]
    elif not any(not isinstance(b, str) for b in noise.values()):
        out += ["Bootstrap over val samples unavailable: no job of this grid saved its predictions "
                "(records from before jobs saved `predictions.json.gz`).", ""]
    else:
        out += [format_noise(grid.table, noise, link)]
    return out


def _verdict_section(title: str, verdicts: list[Verdict]) -> list[str]:
    out = [title, ""]
    for v in verdicts:
        out.append(f"- **{v.verdict}**: {v.title} — {v.summary}.")
        out += [f"  - {line}" for line in v.lines]
    out.append("")
    return out


def _row_links(kind: str):
    """method -> its entry on the provenance page (the sweeps behind the row)."""
    return lambda method: f"{PROVENANCE}#{row_anchor(kind, method)}"


def _settings(grids: dict[str, PooledSweeps | None]) -> list[str]:
    """The settings every table shares, said once."""
    data = sorted({str(r.get("data")) for g in grids.values() if g for r in g.rows if r.get("data")})
    samples = []
    for kind, g in grids.items():
        counts = sorted({r["num_val_samples"] for r in (g.rows if g else ()) if r.get("num_val_samples")})
        if counts:
            samples.append((kind, ", ".join(map(str, counts))))
    common = Counter(n for _, n in samples).most_common(1)
    usual = common[0][0] if common else None
    other = [f"{kind}: {n}" for kind, n in samples if n != usual]
    seeds = [f"{kind} grid {', '.join(map(str, g.seeds))}" for kind, g in grids.items()
             if g is not None and kind in KIND_TITLES and g.seeds]
    text = (f"**Common settings.** Data: {', '.join(data) or 'n/a'}, "
            + (f"{usual} val samples per job" if usual else "val samples not recorded")
            + (f" ({'; '.join(other)})" if other else "") + ". "
            "Values are mAP and NDS in %; **best** and <u>second</u> per column and metric; a cell "
            "of several seeds shows the mean ± sample std over its seeds; ΔmAP = (mAP − mAP_clean) / "
            "mAP_clean. " + (f"Seeds: {'; '.join(seeds)}. " if seeds else "")
            + "How the checks and claims decide: [Rules behind the verdicts](#rules-behind-the-verdicts).")
    return [text, ""]


def render(mis: PooledSweeps | None, rob: PooledSweeps | None, img_dir: Path, out_path: Path,
           command: str | None = None, resamples: int = RESAMPLES, suite: PooledSweeps | None = None,
           baseline: str = DEFAULT_BASELINE, ablations: dict[str, PooledSweeps | None] | None = None) -> str:
    """The results document (writes the plot PNGs into ``img_dir``): the grids first, then the
    checks, the claims, the paper's table, the ablations (those not given say so) and the suite
    (only when given); row labels link to the provenance page (``render_provenance``)."""
    grids = _grids(mis, rob, suite, ablations)
    ablations = ablations or {}
    out = ["# Results", "",
           f"The study's grids, checks and claims, from its job records. Each row label links to "
           f"the sweeps behind it; commands, commits, machines and times are in "
           f"[{PROVENANCE}]({PROVENANCE}). Regenerate both pages with:",
           "", "```", command or "python -m fusionlab.analysis results ...", "```", ""]
    out += _settings(grids)
    for kind in ("misalignment", "robustness"):
        out += _grid_section(kind, grids[kind], img_dir, out_path.parent, resamples)
    out += _verdict_section("## Sensor checks", sensor_checks(mis, rob))
    out += _verdict_section("## The paper's claims at this seed count", paper_claims(mis, rob))
    link = _row_links("misalignment")
    out += table_iii_section(mis, link) + range_section(mis, list(ablations.values()), link)
    for name, ablation in ABLATIONS.items():
        out += ablation_section(ablation, ablations.get(name), (mis, rob),
                                f"{PROVENANCE}#{anchor(f'ablation {name}')}")
    if suite is not None:
        out += document_section(suite, img_dir, out_path.parent, baseline, mis, _row_links("suite"),
                                commands=False)
    out += ["## Rules behind the verdicts", "", RULES_TEXT]
    out += ["## Failed and missing cells", ""]
    listed = False
    for kind, grid in grids.items():
        if grid is None:
            out.append(f"- {kind}: no sweep given")
            listed = True
        elif grid.table is None:
            out.append(f"- {kind}: no job found")
            listed = True
        else:
            for issue in (listed_issues(grid.table.issues) if kind == "suite" else grid.table.issues):
                out.append(f"- {kind}: {issue}")
                listed = True
    if not listed:
        out.append("None: every expected cell has a finished job for every seed found.")
    return "\n".join(out).rstrip() + "\n"


def render_provenance(mis: PooledSweeps | None, rob: PooledSweeps | None, command: str | None = None,
                      suite: PooledSweeps | None = None, ablations: dict[str, PooledSweeps | None] | None = None,
                      results: str = "results.md") -> str:
    """The provenance page of the results document ``results``: each row's sweeps, the sweep
    index (seeds, jobs, time), code, machines and commands."""
    out = ["# Provenance of the results", "",
           f"Where each number of [{results}]({results}) comes from. Generated with it by:", "",
           "```", command or "python -m fusionlab.analysis results ...", "```", ""]
    out += _provenance(_grids(mis, rob, suite, ablations))
    return "\n".join(out).rstrip() + "\n"


def _grids(mis: PooledSweeps | None, rob: PooledSweeps | None, suite: PooledSweeps | None,
           ablations: dict[str, PooledSweeps | None] | None) -> dict[str, PooledSweeps | None]:
    grids = {"misalignment": mis, "robustness": rob}
    if suite is not None:
        grids["suite"] = suite
    grids.update({f"ablation {name}": g for name, g in (ablations or {}).items()})
    return grids


def write_results(misalignment: Sequence[str | Path] = (), robustness: Sequence[str | Path] = (),
                  out: str | Path = "docs/results.md", img_dir: str | Path | None = None,
                  command: str | None = None, resamples: int = RESAMPLES,
                  suite: Sequence[str | Path] = (), baseline: str = DEFAULT_BASELINE,
                  ablations: dict[str, Sequence[str | Path]] | None = None) -> Path:
    """Pool the sweeps, write ``out`` and the plots (``img_dir``, default ``<out dir>/img``);
    ``resamples`` bootstrap draws per cell with saved predictions (0: none); ``suite``:
    experiment=corruption_suite sweeps, scored against ``baseline``; ``ablations``: name ->
    its sweeps (``fusionlab.analysis.ablation.ABLATIONS``)."""
    if not misalignment and not robustness and not suite:
        raise ValueError("give at least one sweep (--misalignment, --robustness and/or --suite)")
    out = Path(out)
    img = Path(img_dir) if img_dir is not None else out.parent / "img"
    mis, rob = load_grid("misalignment", misalignment), load_grid("robustness", robustness)
    suite_grid, ablation_grids = load_grid("suite", suite), load_ablations(ablations or {})
    out.parent.mkdir(parents=True, exist_ok=True)
    text = render(mis, rob, img, out, command, resamples, suite_grid, baseline, ablation_grids)
    out.write_text(text)
    (out.parent / PROVENANCE).write_text(
        render_provenance(mis, rob, command, suite_grid, ablation_grids, out.name))
    return out
