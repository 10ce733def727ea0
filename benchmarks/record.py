"""Benchmark figures as data: one CSV row per run and machine, rendered into docs/benchmarks.md.

Each script calls ``record(name, figures)`` after printing its figures; the row lands in
``benchmarks/results/<name>.csv`` with the date, the commit, the machine and the threads beside
the figures. ``--no-record`` on a script's command line skips it (a trial run).

    python benchmarks/record.py            # rewrite docs/benchmarks.md from benchmarks/results/
    python benchmarks/record.py --check    # exit 1 if docs/benchmarks.md is not up to date
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import os
import sys
from collections.abc import Mapping
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"
DOC = REPO / "docs" / "benchmarks.md"
PROVENANCE = ["date", "commit", "cpu", "cpu_count", "cpu_capability", "torch", "threads", "load", "command"]

INTRO = """# Benchmarks

Speed figures of the `benchmarks/` scripts, one row per run and machine. Each script appends its
row to `benchmarks/results/<script>.csv` when it finishes (`--no-record` skips that); this page
is generated from those files by `python benchmarks/record.py` (`--check` tells whether it is up
to date; `tests/test_readme.py` checks it). Tests never time anything: speed is measured here.
`threads` is the process's torch threads, `load` the 1-minute load average when the run ended
(the cores are often shared, so compare rows of one machine and one load only). Figures measured
before the scripts wrote rows are in [history.md](history.md), *Benchmark history*.

| script | what it measures |
|---|---|
| `bench_data.py` | synthetic samples per second: generation, generation + cache write with workers, cached loads |
| `bench_eval.py` | nuScenes mAP/NDS against `nuscenes-devkit`; `--bootstrap`: 1000 bootstrap resamples of mAP |
| `bench_train.py` | training samples/s, FLOPs and the matmul ratio per fusion step; `--bf16`, `--modes` |
| `bench_fit.py` | a whole fit per model in each speed mode |
| `bench_suite_eval.py` | one corruption-suite evaluation job, stage by stage |
| `bench_point_velocity.py` | the velocity vote per sample and per box |
| `bench_corruptions.py` | the corruptions per sample |
| `bench_val_size.py` | the bootstrap interval of mAP against the number of val samples |
| `gpu_check.py` | samples/s and peak memory on one GPU, a smoke job, DDP |
"""


def machine() -> dict[str, object]:
    """Where this run ran: CPU model, cores, torch's SIMD level and threads, torch version."""
    from fusionlab.records import this_machine

    info = this_machine()
    try:
        load = f"{os.getloadavg()[0]:.1f}"
    except OSError:
        load = ""
    return {"cpu": info.get("cpu"), "cpu_count": info.get("cpu_count"),
            "cpu_capability": info.get("cpu_capability", ""), "torch": info.get("torch"),
            "threads": info.get("torch_threads", ""), "load": load}


def _read(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    if not path.is_file():
        return [], []
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        return list(reader.fieldnames or []), list(reader)


def record(name: str, figures: Mapping[str, object], argv: list[str] | None = None,
           results: Path = RESULTS) -> Path | None:
    """Append one row (provenance + ``figures``) to ``results/<name>.csv``; None with --no-record.

    A figure the file has no column for adds the column (earlier rows leave it empty)."""
    argv = sys.argv[1:] if argv is None else argv
    if "--no-record" in argv:
        return None
    from fusionlab.utils import git_commit

    command = " ".join(["python", f"benchmarks/{name}.py", *[a for a in argv if a != "--no-record"]])
    commit = git_commit()
    commit = commit[:12] + ("-dirty" if commit.endswith("-dirty") else "")
    row = {"date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d"), "commit": commit,
           **machine(), "command": command}
    row.update({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in figures.items()})
    path = results / f"{name}.csv"
    fields, rows = _read(path)
    fields = fields or list(PROVENANCE)
    fields += [k for k in row if k not in fields]
    results.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields)
        writer.writeheader()
        writer.writerows([*rows, row])
    print(f"recorded: {path.relative_to(REPO) if path.is_relative_to(REPO) else path}")
    return path


def strip_record_flag(argv: list[str] | None = None) -> list[str]:
    """The script's arguments without ``--no-record`` (for its own argparse)."""
    return [a for a in (sys.argv[1:] if argv is None else argv) if a != "--no-record"]


def render(results: Path = RESULTS) -> str:
    """docs/benchmarks.md: the introduction, then one table per CSV file (any script may write
    one), rows in file order."""
    out = [INTRO.rstrip(), ""]
    for path in sorted(results.glob("*.csv")):
        fields, rows = _read(path)
        out += [f"## `benchmarks/results/{path.name}`", ""]
        shown = fields
        out.append("| " + " | ".join(shown) + " |")
        out.append("|" + "|".join("---" for _ in shown) + "|")
        for row in rows:
            out.append("| " + " | ".join((row.get(f) or "").replace("|", "/") for f in shown) + " |")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if docs/benchmarks.md is stale")
    args = ap.parse_args()
    text = render()
    if args.check:
        if DOC.read_text() != text:
            print("docs/benchmarks.md is stale: run python benchmarks/record.py", file=sys.stderr)
            return 1
        return 0
    DOC.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
