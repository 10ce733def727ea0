"""The command line of the analysis: ``report SWEEP_DIR`` (grid files) and ``results --misalignment
... --robustness ... [--suite ...] --out docs/results.md`` (the results document)."""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from .document import write_results
from .report import write_report
from .suite import DEFAULT_BASELINE

PROG = "python -m fusionlab.analysis"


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
    p.add_argument("--baseline", default=DEFAULT_BASELINE,
                   help="the corruption suite's baseline for RRA and CE (default: %(default)s)")


def _results_args(sub) -> None:
    p = sub.add_parser("results", help="docs/results.md from the real sweeps",
                       description="docs/results.md from the real sweeps: provenance, grids, plots, sensor "
                                   "checks and the paper's claims. Several sweeps of one kind (one per seed) "
                                   "are pooled.")
    p.add_argument("--misalignment", nargs="+", type=Path, default=[], metavar="SWEEP_DIR",
                   help="experiment=misalignment_grid sweep directories (Table III)")
    p.add_argument("--robustness", nargs="+", type=Path, default=[], metavar="SWEEP_DIR",
                   help="experiment=robustness_grid sweep directories (Tables I and IV)")
    p.add_argument("--suite", nargs="+", type=Path, default=[], metavar="SWEEP_DIR",
                   help="experiment=corruption_suite sweep directories (robustness scores)")
    p.add_argument("--baseline", default=DEFAULT_BASELINE,
                   help="the suite's baseline for RRA and CE (default: %(default)s)")
    p.add_argument("--out", type=Path, default=Path("docs/results.md"),
                   help="Markdown file to write (default docs/results.md)")
    p.add_argument("--img-dir", type=Path, default=None, help="where the plots go (default: img/ beside --out)")


def _results_command(args) -> str:
    """The command line that regenerates the document, as the document shows it."""
    words = [*PROG.split(), "results"]
    for flag, dirs in (("--misalignment", args.misalignment), ("--robustness", args.robustness),
                       ("--suite", args.suite)):
        if dirs:
            words += [flag] + [str(d) for d in dirs]
    if args.suite and args.baseline != DEFAULT_BASELINE:
        words += ["--baseline", args.baseline]
    return shlex.join(words + ["--out", str(args.out)] + (["--img-dir", str(args.img_dir)] if args.img_dir else []))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description="Tables, plots and documents from fusionlab sweeps.")
    sub = parser.add_subparsers(dest="command", required=True)
    _report_args(sub)
    _results_args(sub)
    args = parser.parse_args(argv)
    try:
        if args.command == "report":
            write_report(args.sweep_dir, metrics=args.metrics, delta=args.delta, plot=not args.no_plot,
                         echo=not args.quiet, force=args.force, baseline=args.baseline)
        else:
            path = write_results(args.misalignment, args.robustness, args.out, args.img_dir,
                                 command=_results_command(args), suite=args.suite, baseline=args.baseline)
            print(f"wrote {path}")
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
