"""The record store: the study's job records kept as data, not as job folders.

A sweep folder holds, per job, ``metrics.json``, Hydra's yaml and the bootstrap cache; most of
that repeats what ``metrics.json`` already says. The store keeps what the analysis reads, in
three files of one folder (``results/`` by default):

- ``jobs.jsonl.xz``: one row per job, in sweep then job order: ``sweep``, ``job`` (its folder
  below the sweep), ``overrides`` (``.hydra/overrides.yaml``, None without one), ``asked`` (what
  Hydra says it was asked to run), ``record`` (its ``metrics.json``, a ``JobRecord``; None for a
  job that never wrote one) and ``mtime`` (only for a record too old to name its finish time);
- ``draws.jsonl.xz``: one row per job with cached bootstrap draws of its mAP (``rescore``), the
  draws as integers in units of ``DRAW_UNIT`` (the cache's 7 decimals, so they read back exactly);
- ``sweeps.jsonl``: the sweep index, one row per sweep: its name (no host: the machine is in
  the row), command, the part of multirun.yaml the analysis reads, commits, machines, world,
  seeds, job counts and times.

``Store.add`` puts a finished sweep folder in (again: its rows are replaced, the files come out
the same), refusing a sweep whose records are not ``JobRecord``s; ``Store.prune`` takes sweeps
out by name or by world; ``StoredSweep`` gives a ``Sweep`` that is row for row the one its
folder gives (``sweep.load_sweep``), so a document reads the same from either.
"""

from __future__ import annotations

import copy
import fnmatch
import json
import lzma
import re
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..records import FILENAME, JobRecord, RecordError
from ..train.cache import config_hash
from . import rescore
from .rescore import BOOTSTRAP_SEED, RESAMPLES, cached_draws
from .stats import CONFIDENCE, bootstrap_interval
from .sweep import (
    JobSource,
    Sweep,
    SweepRef,
    _multirun_hydra,
    build_sweep,
    collect_sources,
    find_job_dirs,
    job_source,
    multirun_mtime,
    sweep_hydra,
)

DEFAULT_ROOT = Path("results")
JOBS, DRAWS, SWEEPS = "jobs.jsonl.xz", "draws.jsonl.xz", "sweeps.jsonl"
DRAW_UNIT = 1e-7
"""The bootstrap cache writes draws rounded to 7 decimals; as integers of this unit they compress
to half and come back as the same floats."""

_SCALE = round(1 / DRAW_UNIT)
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


class StoreError(ValueError):
    """A sweep the store refuses, or a store file that is not one."""


def _one_line(text: Any) -> str:
    return " ".join(str(text).split())


# --------------------------------------------------------------------------------------------
# Files


def _read_lines(path: Path) -> list[dict]:
    """Rows of a JSON-lines file (xz-compressed when its name says so); [] when absent."""
    if not path.is_file():
        return []
    opener = lzma.open if path.suffix == ".xz" else open
    rows = []
    with opener(path, "rt", encoding="utf-8") as f:
        for num, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except ValueError as exc:
                raise StoreError(f"{path} line {num}: not JSON ({exc})") from None
            if not isinstance(row, dict) or not isinstance(row.get("sweep", row.get("name")), str):
                raise StoreError(f"{path} line {num}: not a store row (no sweep name)")
            rows.append(row)
    return rows


def _write_lines(path: Path, rows: Iterable[dict]) -> None:
    """Write atomically; xz files without a timestamp in them, so equal rows give equal bytes."""
    text = "".join(json.dumps(r, separators=(",", ":"), ensure_ascii=False, allow_nan=False) + "\n"
                   for r in rows).encode()
    if path.suffix == ".xz":
        text = lzma.compress(text, preset=9)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(text)
    tmp.replace(path)


# --------------------------------------------------------------------------------------------
# A sweep folder -> store rows


def world_of(config: Mapping | None) -> str | None:
    """A digest of the world a record's data came from: its data config, the splits' sizes left
    out (a suite evaluates fewer samples of the same world). A recalibrated generator writes other
    settings, so its sweeps carry another world, and ``prune --world`` drops the old ones."""
    data = (config or {}).get("data")
    if not isinstance(data, Mapping):
        return None

    def strip(node: Any) -> Any:
        if isinstance(node, Mapping):
            return {k: strip(v) for k, v in node.items() if k not in ("splits", "max_samples")}
        return node

    return f"{data.get('name', 'data')}-{config_hash(strip(data))[:8]}"


def _host_tokens(records: Iterable[dict]) -> set[str]:
    """Name parts that say where a sweep ran: the SIMD levels its records name (avx2, avx512)."""
    return {str(cap).lower() for r in records
            if isinstance(cap := (r.get("machine") or {}).get("cpu_capability"), str) and cap}


def default_name(folder: Path, records: Sequence[dict]) -> str:
    """The folder's name without the parts that name its machine (the row names the machine)."""
    hosts = _host_tokens(records)
    parts = [p for p in folder.name.split("_") if p.lower() not in hosts]
    return "_".join(parts) or folder.name


def _draw_row(sweep: str, job: str, entry: dict, resamples: int) -> dict:
    """A cached entry as a draws row; StoreError (naming the job) when its draws are not the
    cache's 7-decimal fractions, which would not read back as the same numbers."""
    draws = entry.get("draws")
    if not isinstance(draws, list) or len(draws) != resamples:
        raise StoreError(f"{sweep}/{job}: its cached bootstrap entry holds no {resamples} draws")
    ints = []
    for d in draws:
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not 0.0 <= d <= 1.0:
            raise StoreError(f"{sweep}/{job}: a cached bootstrap draw of {d!r}, not an mAP in [0, 1]")
        i = round(d / DRAW_UNIT)
        if i / _SCALE != d:
            raise StoreError(f"{sweep}/{job}: a cached bootstrap draw of {d!r} has more than 7 decimals")
        ints.append(i)
    meta = {k: v for k, v in entry.items() if k not in ("draws", "value")}
    return {"sweep": sweep, "job": job, **meta, "draws": ints}


def _entry(row: dict, value: float) -> dict:
    """A draws row back as ``cached_draws`` gives it."""
    entry = {k: v for k, v in row.items() if k not in ("sweep", "job", "draws")}
    return {**entry, "draws": [i / _SCALE for i in row["draws"]], "value": value}


def _read_record(sweep: str, job_dir: Path, job: str) -> dict | None:
    """The job's metrics.json as a dict (None without one); StoreError, one line naming the job,
    when it is not a ``JobRecord``."""
    path = job_dir / FILENAME
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise StoreError(f"refused: job {sweep}/{job}: {FILENAME} is unreadable ({_one_line(exc)})") from None
    try:
        JobRecord.from_json(doc)
    except RecordError as exc:
        raise StoreError(f"refused: job {sweep}/{job}: {FILENAME} is not a job record "
                         f"({_one_line(exc)})") from None
    return doc


def _job_draws(job_dir: Path, resamples: int) -> dict | None:
    """The job's cached draws by its own metric; computed first where its boxes are still there
    (they do not go into the store, so afterwards the cache is all there is)."""
    if resamples <= 0:
        return None
    try:
        rescore.job_draws(rescore.load_job(job_dir), resamples, BOOTSTRAP_SEED)
    except (OSError, ValueError):
        pass  # no boxes (or not the record's): the cache is what there is
    return cached_draws(job_dir, resamples, BOOTSTRAP_SEED)


def _index_row(name: str, hydra: dict, started_fallback: float | None, sweep: Sweep) -> dict:
    """The sweep index row: what the analysis reads (``hydra``), then what a reader looks up."""
    ok = [r for r in sweep.rows if r["status"] == "ok"]
    machines = Counter(json.dumps(m, sort_keys=True) for m in sweep.machines)
    worlds = Counter(w for r in ok if (w := world_of(r.get("_config"))))
    row: dict[str, Any] = {
        "name": name,
        "command": sweep.command,
        "cwd": sweep.cwd,
        "hydra": hydra,
        "commits": dict(Counter(str(r.get("git_commit")) for r in ok).most_common()),
        "machines": [{**json.loads(m), "jobs": n} for m, n in machines.most_common()],
        "worlds": dict(worlds.most_common()),
        "seeds": sweep.seeds,
        "jobs": len(sweep.rows), "ok": len(ok), "failed": sweep.count("failed"),
        "missing": sweep.count("missing"), "asked": sweep.expected_jobs,
        "started": sweep.started, "first_done": sweep.first_done, "last_done": sweep.last_done,
        "train_s": round(sweep.seconds("train_s"), 3), "eval_s": round(sweep.seconds("eval_s"), 3),
    }
    if started_fallback is not None:
        row["started_fallback"] = started_fallback
    return row


# --------------------------------------------------------------------------------------------
# The store


@dataclass
class Store:
    """The record store in ``root``: read once, written whole on each change."""

    root: Path = DEFAULT_ROOT

    def __post_init__(self) -> None:
        self.root = Path(self.root)
        self._jobs: list[dict] | None = None
        self._draws: list[dict] | None = None
        self._index: list[dict] | None = None

    # reading

    def _load(self) -> None:
        if self._index is None:
            self._index = _read_lines(self.root / SWEEPS)
            self._jobs = _read_lines(self.root / JOBS)
            self._draws = _read_lines(self.root / DRAWS)

    @property
    def index(self) -> list[dict]:
        """The sweep index rows, in the order the sweeps were added."""
        self._load()
        return list(self._index)

    def names(self) -> list[str]:
        return [r["name"] for r in self.index]

    def sweep_row(self, name: str) -> dict:
        for r in self.index:
            if r["name"] == name:
                return r
        raise StoreError(f"no sweep {name!r} in the record store {self.root}")

    def job_rows(self, name: str) -> list[dict]:
        self._load()
        return [r for r in self._jobs if r["sweep"] == name]

    def load(self, name: str) -> Sweep:
        """The sweep as ``sweep.load_sweep`` reads its folder: the same rows and provenance."""
        index = self.sweep_row(name)
        jobs = [copy.deepcopy(r) for r in self.job_rows(name)]
        sources = [JobSource(r["job"], f"{name}/{r['job']}", r.get("overrides"), r.get("asked") or {},
                             r.get("record"), None, r.get("mtime")) for r in jobs]
        rows = collect_sources(sources)
        draws = {r["job"]: r for r in self._draws if r["sweep"] == name}
        for row in rows:
            found = draws.get(row["job"])
            row["_draws"] = None if found is None or row["status"] != "ok" \
                else _entry(found, float(row["mAP"]))
        return build_sweep(self.root / SWEEPS, name, index.get("hydra") or {}, rows,
                           index.get("started_fallback"))

    def ref(self, name: str) -> StoredSweep:
        self.sweep_row(name)
        return StoredSweep(self, name)

    # writing

    def add(self, folder: str | Path, name: str | None = None, resamples: int = RESAMPLES,
            save: bool = True) -> str:
        """Put a finished sweep folder in under ``name`` (default: its folder's name without the
        machine); a sweep already there under that name is replaced. Returns what it did, in
        one line; StoreError (one line, naming the job) for a record that is not a JobRecord.
        ``save=False`` leaves the files to one ``save()`` after several sweeps (compressing the
        store takes seconds)."""
        folder = Path(folder)
        if not folder.is_dir():
            raise StoreError(f"sweep folder not found: {folder}")
        job_dirs = find_job_dirs(folder)
        if not job_dirs:
            raise StoreError(f"{folder}: no job folders (metrics.json or .hydra/) in it")
        records = {d: _read_record(name or folder.name, d, _rel(folder, d)) for d in job_dirs}
        name = name or default_name(folder, [r for r in records.values() if r])
        if not _NAME.match(name):
            raise StoreError(f"sweep name {name!r}: letters, digits, '_', '-' and '.' only")
        try:
            hydra = sweep_hydra(_multirun_hydra(folder))
        except ValueError as exc:
            raise StoreError(_one_line(exc)) from None
        jobs, draws = [], []
        for d in job_dirs:
            src = job_source(folder, d)
            record = records[d]
            jobs.append({"sweep": name, "job": src.job, "overrides": src.overrides, "asked": src.asked,
                         "record": record, **({"mtime": src.mtime} if src.mtime is not None else {})})
            entry = _job_draws(d, resamples) if record is not None and record.get("status") == "ok" else None
            if entry is not None:
                draws.append(_draw_row(name, src.job, entry, resamples))
        rows = collect_sources([JobSource(j["job"], f"{name}/{j['job']}", j["overrides"], j["asked"],
                                          j["record"], None, j.get("mtime")) for j in jobs])
        starts = [r for r in rows if isinstance(r.get("started_at"), (int, float))]
        fallback = None if starts else multirun_mtime(folder)
        sweep = build_sweep(folder, name, hydra, rows, fallback)
        index = _index_row(name, hydra, fallback, sweep)
        return self._put(name, index, jobs, draws, save)

    def _put(self, name: str, index: dict, jobs: list[dict], draws: list[dict], save: bool) -> str:
        self._load()
        before = next((r for r in self._index if r["name"] == name), None)
        if before is not None and before.get("command") != index.get("command"):
            raise StoreError(f"the store already holds another sweep named {name!r} (launched as "
                             f"{before.get('command')!r}); give this one another --name")
        same = (before == index and [r for r in self._jobs if r["sweep"] == name] == jobs
                and [r for r in self._draws if r["sweep"] == name] == draws)
        if same:
            return f"{name}: unchanged ({len(jobs)} jobs)"
        at = [r["name"] for r in self._index].index(name) if before else len(self._index)
        self._index = [r for r in self._index if r["name"] != name]
        self._index.insert(at, index)
        order = {n: i for i, n in enumerate(r["name"] for r in self._index)}
        self._jobs = _ordered([r for r in self._jobs if r["sweep"] != name] + jobs, order)
        self._draws = _ordered([r for r in self._draws if r["sweep"] != name] + draws, order)
        if save:
            self.save()
        return (f"{name}: {'replaced' if before else 'added'} ({len(jobs)} jobs, {index['ok']} ok, "
                f"{len(draws)} with bootstrap draws)")

    def prune(self, names: Sequence[str] = (), worlds: Sequence[str] = ()) -> list[str]:
        """Take out the sweeps matching a name pattern (``misalignment_*``) or holding a record
        of one of ``worlds``; returns their names."""
        self._load()

        def gone(row: dict) -> bool:
            return (any(fnmatch.fnmatchcase(row["name"], p) for p in names)
                    or bool(set(row.get("worlds") or {}) & set(worlds)))

        out = [r["name"] for r in self._index if gone(r)]
        if out:
            self._index = [r for r in self._index if r["name"] not in out]
            self._jobs = [r for r in self._jobs if r["sweep"] not in out]
            self._draws = [r for r in self._draws if r["sweep"] not in out]
            self.save()
        return out

    def save(self) -> None:
        """Write the three files (whole, atomically each)."""
        self._load()
        self.root.mkdir(parents=True, exist_ok=True)
        _write_lines(self.root / SWEEPS, self._index)
        _write_lines(self.root / JOBS, self._jobs)
        _write_lines(self.root / DRAWS, self._draws)


def _rel(root: Path, job_dir: Path) -> str:
    return job_dir.relative_to(root).as_posix() if job_dir != root else "."


def _ordered(rows: list[dict], order: Mapping[str, int]) -> list[dict]:
    """Rows grouped by sweep in index order, each sweep's rows kept in their own order."""
    return sorted(rows, key=lambda r: order[r["sweep"]])


@dataclass
class StoredSweep(SweepRef):
    """A sweep of the store, to pool in a grid (``claims.load_grid``) as a folder is."""

    store: Store
    label: str

    def load(self) -> Sweep:
        return self.store.load(self.label)


# --------------------------------------------------------------------------------------------
# Evaluation noise from stored draws


def grid_noise(rows: Sequence[dict[str, Any]], resamples: int = RESAMPLES,
               seed: int = BOOTSTRAP_SEED) -> dict[tuple[Any, str], Any]:
    """``rescore.grid_noise`` for rows of the store too: a stored row brings its draws
    (``_draws``), a folder row its cache file; the interval is the one ``rescore.cell_bootstrap``
    gives from cached draws."""
    if not any("_draws" in r for r in rows):
        return rescore.grid_noise(rows, resamples, seed)
    cells: dict[tuple[Any, str], dict[Any, dict]] = {}
    for r in rows:
        if r["status"] == "ok":
            cells.setdefault((r["method"], str(r.get("corruption"))), {}).setdefault(r.get("seed"), r)
    return {cell: _cell(list(by_seed.values()), resamples, seed) for cell, by_seed in cells.items()}


def _cell(rows: list[dict], resamples: int, seed: int) -> Any:
    entries = []
    for r in rows:
        entry = r["_draws"] if "_draws" in r else cached_draws(r["job_dir"], resamples, seed)
        if entry is None or entry.get("resamples") != resamples or entry.get("seed") != seed:
            return "no saved predictions"
        entries.append(entry)
    if len({e["keys"] for e in entries}) > 1:
        return "its jobs were evaluated on different val samples"
    return bootstrap_interval([100.0 * e["value"] for e in entries],
                              [100.0 * np.asarray(e["draws"], dtype=np.float64) for e in entries],
                              int(entries[0]["samples"]), CONFIDENCE)

