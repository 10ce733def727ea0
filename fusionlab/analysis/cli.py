"""The command line of the analysis: ``report SWEEP_DIR`` (grid files), ``results --study
results/study.yaml`` (the results document and its provenance page, from the record store; or
from sweep folders: ``--misalignment ... --robustness ... [--suite ...]``), ``store add|list|prune``
(the record store), ``glance --study ...`` (the README's table), ``rescore JOB_DIR...`` (a job's
saved predictions scored again, with a bootstrap interval) and ``lineage SWEEP_DIR...`` (the
weights older records evaluated, from the model cache)."""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from .ablation import ABLATIONS
from .document import write_results
from .lineage import backfill
from .report import write_report
from .rescore import RESAMPLES, cell_bootstrap, metric_config, rescore
from .store import DEFAULT_ROOT, Store
from .study import Study, glance
from .suite import DEFAULT_BASELINE
from .sweep import _shown_path
from .world_check import write_world_check

PROG = "python -m fusionlab.analysis"
DEFAULT_OUT = Path("docs/results.md")


def _report_args(sub) -> None:
    p = sub.add_parser("report", help="grid.csv/md/tex/png from one sweep directory",
                       description="Tables (CSV, Markdown, LaTeX) and a plot from a fusionlab sweep directory.")
    p.add_argument("sweep_dir", type=Path, help="Hydra sweep root (one subdirectory per job)")
    p.add_argument("--delta", action="store_true", help="add a ΔmAP row (%% change against the clean column)")
    p.add_argument("--metrics", nargs="+", default=["mAP", "NDS"],
                   help="metrics shown as table rows and plot panels (default: mAP NDS)")
    p.add_argument("--no-plot", action="store_true", help="skip grid.png")
    p.add_argument("--quiet", action="store_true", help="do not print the Markdown table")
    p.add_argument("--force", action="store_true", help="replace grid files even when they hold more finished cells")
    p.add_argument("--bootstrap", type=int, default=0, metavar="N",
                   help="add each cell's bootstrap interval over val samples, N resamples (default 0: "
                        "none; 1000 take about 5 s per 800-sample job the first time, then are cached)")
    p.add_argument("--baseline", default=DEFAULT_BASELINE,
                   help="the corruption suite's baseline for RRA and CE (default: %(default)s)")


def _results_args(sub) -> None:
    p = sub.add_parser("results", help="docs/results.md from the real sweeps",
                       description="docs/results.md from the real sweeps: provenance, grids, plots, sensor "
                                   "checks and the paper's claims. Several sweeps of one kind (one per seed) "
                                   "are pooled.")
    p.add_argument("--study", type=Path, default=None, metavar="MANIFEST",
                   help="the record store's study manifest (results/study.yaml): its sweeps, by role, "
                        "instead of the sweep folders below")
    p.add_argument("--misalignment", nargs="+", type=Path, default=[], metavar="SWEEP_DIR",
                   help="experiment=misalignment_grid sweep directories (Table III)")
    p.add_argument("--robustness", nargs="+", type=Path, default=[], metavar="SWEEP_DIR",
                   help="experiment=robustness_grid sweep directories (Tables I and IV)")
    p.add_argument("--suite", nargs="+", type=Path, default=[], metavar="SWEEP_DIR",
                   help="experiment=corruption_suite sweep directories (robustness scores)")
    p.add_argument("--ablation", nargs="+", action="append", default=[], metavar=("NAME", "SWEEP_DIR"),
                   help=f"an ablation's sweeps, repeatable: NAME ({', '.join(ABLATIONS)}) then its "
                        "sweep directories; the misalignment sweeps give its reference rows")
    p.add_argument("--baseline", default=None,
                   help=f"the suite's baseline for RRA and CE (default: the manifest's, else {DEFAULT_BASELINE})")
    p.add_argument("--out", type=Path, default=None,
                   help="Markdown file to write (default: the manifest's, else docs/results.md)")
    p.add_argument("--img-dir", type=Path, default=None, help="where the plots go (default: img/ beside --out)")
    p.add_argument("--bootstrap", type=int, default=None, metavar="N",
                   help=f"bootstrap resamples per cell over val samples (default: the manifest's, else "
                        f"{RESAMPLES}; 0: none)")


def _glance_args(sub) -> None:
    p = sub.add_parser("glance", help="the 9 methods at clean, rot3 and trans100, one Markdown table",
                       description="Prints the README's results at a glance: the study's misalignment "
                                   "grid (augmentation aside) at clean, rot3 and trans100, mAP mean ± std "
                                   "over seeds and the relative drop, from the record store.")
    p.add_argument("--study", type=Path, required=True, metavar="MANIFEST")


def _store_args(sub) -> None:
    p = sub.add_parser("store", help="the record store: add a finished sweep, list, prune",
                       description="The record store (results/ by default): job records, bootstrap "
                                   "draws and the sweep index, kept as data.")
    actions = p.add_subparsers(dest="action", required=True)
    add = actions.add_parser("add", help="put finished sweep folders in (again: replaced, same files)")
    add.add_argument("sweep_dirs", nargs="+", type=Path, metavar="SWEEP_DIR")
    add.add_argument("--name", default=None,
                     help="the sweep's name in the store (one SWEEP_DIR; default: the folder's name "
                          "without the machine's SIMD level)")
    add.add_argument("--bootstrap", type=int, default=RESAMPLES, metavar="N",
                     help=f"bootstrap resamples to keep per job (default {RESAMPLES}; computed first "
                          "where the job's boxes are still there; 0: none)")
    listing = actions.add_parser("list", help="one line per sweep")
    prune = actions.add_parser("prune", help="take sweeps out, by name pattern or world")
    prune.add_argument("--sweep", nargs="+", default=[], metavar="PATTERN",
                       help="names or shell patterns (misalignment_*)")
    prune.add_argument("--world", nargs="+", default=[], metavar="WORLD",
                       help="worlds as `store list` shows them: every sweep holding a record of one goes")
    for q in (add, listing, prune):
        q.add_argument("--store", type=Path, default=DEFAULT_ROOT, metavar="DIR",
                       help="the store's folder (default: %(default)s)")


def _world_check_args(sub) -> None:
    p = sub.add_parser("world-check", help="the sensor-balance targets of an "
                       "experiment=world_check sweep (docs/world.md)")
    p.add_argument("sweep_dir", type=Path)


def _rescore_args(sub) -> None:
    p = sub.add_parser("rescore", help="score a job's saved predictions again, without the model",
                       description="Scores the predictions.json.gz saved beside a job's metrics.json "
                                   "(its own metric config unless --preset), prints the table and a "
                                   "bootstrap interval of mAP over the val samples.")
    p.add_argument("job_dirs", nargs="+", type=Path, metavar="JOB_DIR",
                   help="job directories; several (the seeds of one cell) give one interval of their mean")
    p.add_argument("--preset", default=None, help="another metric preset (fusionlab.eval.PRESETS)")
    p.add_argument("--class-range", nargs="+", default=[], metavar="CLASS=METRES",
                   help="replace these classes' ranges (e.g. car=20)")
    p.add_argument("--bootstrap", type=int, default=RESAMPLES, metavar="N",
                   help=f"bootstrap resamples of mAP (default {RESAMPLES}; 0: none)")


def _lineage_args(sub) -> None:
    p = sub.add_parser("lineage", help="name the evaluated weights in records from before `lineage`",
                       description="Adds to each finished metrics.json without `lineage` the SHA-256 of "
                                   "the model it evaluated and of the streams that model was trained from, "
                                   "read from the model cache where the job's checkpoint is still the "
                                   "entry it evaluated.")
    p.add_argument("sweep_dirs", nargs="+", type=Path, metavar="SWEEP_DIR")
    p.add_argument("--models", type=Path, default=None, metavar="DIR",
                   help="the model cache's models/ folder (default: each record's checkpoint folder)")


def _print_rescore(args) -> None:
    from ..eval import format_table

    config = None
    for job in args.job_dirs:
        metrics = rescore(job, args.preset, args.class_range)
        print(f"{job}:")
        print(format_table(metrics))
        config = metric_config(job, args.preset, args.class_range) \
            if args.preset or args.class_range else None
    if args.bootstrap > 0:
        b = cell_bootstrap(args.job_dirs, args.bootstrap, config=config)
        if isinstance(b, str):
            raise ValueError(f"bootstrap unavailable: {b}")
        print(f"mAP {b.value:.2f} %, 95 % bootstrap interval {b.interval.text(signed=False)} "
              f"(±{b.half_width:.2f}) over {b.samples} val samples, {b.resamples} resamples")


def _results_command(args) -> str:
    """The command line that regenerates the document, as the document shows it: with a study,
    the manifest says where it goes, so wherever this run wrote it the command is the same."""
    words = [*PROG.split(), "results"]
    if args.study is not None:  # as the repository root sees it, wherever it was typed from
        words += ["--study", _shown_path(args.study)]
        return shlex.join(words + (["--bootstrap", str(args.bootstrap)] if args.bootstrap is not None else []))
    for flag, dirs in (("--misalignment", args.misalignment), ("--robustness", args.robustness),
                       ("--suite", args.suite)):
        if dirs:
            words += [flag] + [str(d) for d in dirs]
    for name, *dirs in args.ablation:
        words += ["--ablation", name, *dirs]
    if args.suite and args.baseline not in (None, DEFAULT_BASELINE):
        words += ["--baseline", args.baseline]
    words += ["--out", str(args.out or DEFAULT_OUT)] + (["--img-dir", str(args.img_dir)] if args.img_dir else [])
    return shlex.join(words + (["--bootstrap", str(args.bootstrap)]
                               if args.bootstrap not in (None, RESAMPLES) else []))


def _write_results(args) -> Path:
    """``results``: from a study manifest's store, or from the sweep folders given."""
    command = _results_command(args)
    if args.study is None:
        return write_results(args.misalignment, args.robustness, args.out or DEFAULT_OUT, args.img_dir,
                             command=command, resamples=RESAMPLES if args.bootstrap is None else args.bootstrap,
                             suite=args.suite, baseline=args.baseline or DEFAULT_BASELINE,
                             ablations=_ablations(args.ablation))
    if args.misalignment or args.robustness or args.suite or args.ablation:
        raise ValueError("--study names the sweeps: give no --misalignment, --robustness, --suite "
                         "or --ablation with it")
    study = Study.read(args.study)
    return write_results(study.refs("misalignment"), study.refs("robustness"), args.out or study.out,
                         args.img_dir or study.img_dir, command=command,
                         resamples=study.bootstrap if args.bootstrap is None else args.bootstrap,
                         suite=study.refs("suite"), baseline=args.baseline or study.baseline,
                         ablations=study.ablation_refs())


def _store(args) -> None:
    store = Store(args.store)
    if args.action == "add":
        if args.name and len(args.sweep_dirs) > 1:
            raise ValueError("--name names one sweep: give one SWEEP_DIR with it")
        lines = [store.add(d, args.name, args.bootstrap, save=False) for d in args.sweep_dirs]
        store.save()
        print("\n".join(lines))
    elif args.action == "list":
        for row in store.index:
            machines = ", ".join(sorted({str(m.get("cpu_capability") or m.get("cpu")) for m in row["machines"]}))
            print(f"{row['name']}: {row['ok']}/{row['jobs']} ok, seeds "
                  f"{', '.join(map(str, row['seeds'])) or 'none'}, world {', '.join(row['worlds']) or '?'}, "
                  f"on {machines or '?'}")
    else:
        if not args.sweep and not args.world:
            raise ValueError("give --sweep PATTERN... and/or --world WORLD...")
        gone = store.prune(args.sweep, args.world)
        print(f"pruned {len(gone)} sweep{'s' * (len(gone) != 1)}" + (f": {', '.join(gone)}" if gone else ""))


def _ablations(given: list[list[str]]) -> dict[str, list[Path]]:
    """``--ablation NAME DIR...`` (repeatable) -> name -> its directories, pooled per name."""
    out: dict[str, list[Path]] = {}
    for name, *dirs in given:
        if not dirs:
            raise ValueError(f"--ablation {name}: give its sweep directories after the name")
        out.setdefault(name, []).extend(Path(d) for d in dirs)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description="Tables, plots and documents from fusionlab sweeps.")
    sub = parser.add_subparsers(dest="command", required=True)
    _report_args(sub)
    _results_args(sub)
    _rescore_args(sub)
    _lineage_args(sub)
    _world_check_args(sub)
    _glance_args(sub)
    _store_args(sub)
    args = parser.parse_args(argv)
    try:
        if args.command == "report":
            write_report(args.sweep_dir, metrics=args.metrics, delta=args.delta, plot=not args.no_plot,
                         echo=not args.quiet, force=args.force, bootstrap=args.bootstrap,
                         baseline=args.baseline)
        elif args.command == "rescore":
            _print_rescore(args)
        elif args.command == "world-check":
            write_world_check(args.sweep_dir)
        elif args.command == "lineage":
            for sweep in args.sweep_dirs:
                print("\n".join(backfill(sweep, args.models)))
        elif args.command == "store":
            _store(args)
        elif args.command == "glance":
            print(glance(Study.read(args.study)), end="")
        else:
            print(f"wrote {_write_results(args)}")
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
