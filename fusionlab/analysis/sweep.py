"""One reader of a sweep directory: job records in, one row per job out, plus the sweep's provenance.

A Hydra sweep leaves one directory per job holding ``metrics.json`` (absent if the job never
finished) and ``.hydra/``. Overrides, in the jobs and in ``multirun.yaml``, are read with Hydra's
own override parser, so ``range()`` and ``choice()`` sweeps expand as Hydra expands them.
"""

from __future__ import annotations

import json
import math
import re
import shlex
from abc import ABC, abstractmethod
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import HydraException
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from ..records import FILENAME, TIMING_KEYS, JobRecord, RecordError
from .labels import Method, conf_node, method_label
from .stats import Replicate

CHOICE_KEYS = ("data", "backbone", "fusion", "corruption", "augment", "seed")
"""Keys of a record's ``choices`` the reports use; every other varying override splits methods too."""

AXES = ("method", "fusion", "corruption", "augment")
"""The override keys that name a table's cells."""

_PARSER = OverridesParser.create()


def range_key(band: str) -> str:
    """The row key of a band's mAP (``mAP.0-10m``), a metric the tables can show."""
    return f"mAP.{band}"


# --------------------------------------------------------------------------------------------
# Overrides


def parse_override(text: Any) -> tuple[str, list[str] | str] | None:
    """``+fusion=ours`` -> ("fusion", "ours"); a sweep (``a,b``, ``range(0,3)``, ``choice(a,b)``)
    -> its values as a list; deletions and what Hydra cannot parse -> None."""
    try:
        ov = _PARSER.parse_override(str(text).strip())
    except HydraException:
        return None
    if ov.is_delete():
        return None
    if ov.is_sweep_override():
        try:
            return ov.key_or_group, list(ov.sweep_string_iterator())
        except HydraException:  # an interval: no values to list
            return None
    return ov.key_or_group, ov.input_line.split("=", 1)[1].strip()


def _read_yaml(path: Path) -> Any:
    with path.open() as f:
        return yaml.safe_load(f)


def _multirun_hydra(sweep_dir: Path) -> dict:
    """The ``hydra`` node of the sweep's multirun.yaml ({} when there is none); ValueError if unreadable."""
    path = sweep_dir / "multirun.yaml"
    if not path.is_file():
        return {}
    try:
        hydra = (_read_yaml(path) or {}).get("hydra") or {}
    except (OSError, yaml.YAMLError, AttributeError) as exc:
        raise ValueError(f"unreadable {path}: {exc}") from exc
    if not isinstance(hydra, dict):
        raise ValueError(f"unreadable {path}: hydra is not a mapping")
    return hydra


def swept_values(hydra: dict) -> dict[str, list[str] | str]:
    """Key -> values of every swept and overridden key: the sweeper's params, then the command
    line's overrides, which win as they do in Hydra's sweeper (``method=a,b`` narrows a grid)."""
    params = (hydra.get("sweeper") or {}).get("params") or {}
    items = [f"{k}={v}" for k, v in params.items()]
    items += [str(o) for o in (hydra.get("overrides") or {}).get("task") or []]
    out: dict[str, list[str] | str] = {}
    for item in items:
        parsed = parse_override(item)
        if parsed is not None:
            out[parsed[0]] = parsed[1]
    return out


def _as_list(value: list[str] | str | None) -> list[str] | None:
    return None if value is None else value if isinstance(value, list) else [value]


def corruption_name(choice: str, severity: Any = None) -> str:
    """The name a ``corruption=<choice>`` job records (``fog`` at severity 1 -> ``fog_s1``): the
    config's ``name`` resolved as Hydra resolves it, at ``severity`` (None: the config's own).
    A choice no config describes is its own name."""
    node = conf_node("corruption", str(choice))
    raw = node.get("name")
    if not isinstance(raw, str):
        return str(choice)
    try:
        return str(OmegaConf.create({"name": raw, "severity": node.get("severity") if severity is None
                                     else severity}).name)
    except OmegaConfBaseException:  # a name built from more than the severity
        return str(choice)


# --------------------------------------------------------------------------------------------
# Jobs


def _is_job_dir(path: Path) -> bool:
    return (path / FILENAME).is_file() or (path / ".hydra").is_dir()


def find_job_dirs(root: Path) -> list[Path]:
    """Every directory under ``root`` that holds metrics.json or .hydra/ (not below a job)."""
    if _is_job_dir(root) and not (root / "multirun.yaml").is_file():
        return [root]
    found: list[Path] = []
    stack = [root]
    while stack:
        here = stack.pop()
        for child in sorted(here.iterdir()):
            if not child.is_dir() or child.name.startswith("."):
                continue
            (found if _is_job_dir(child) else stack).append(child)
    return found


def _job_sort_key(rel: str) -> tuple:
    """Hydra names jobs ``<num>_<overrides>``: sort by the number, then by name."""
    parts = []
    for part in Path(rel).parts:
        m = re.match(r"(\d+)", part)
        parts.append((int(m.group(1)) if m else math.inf, part))
    return tuple(parts)


def _coerce_seed(value: Any) -> Any:
    try:
        return int(value)
    except (TypeError, ValueError):
        return value


def _asked_choices(job_dir: Path, overrides: dict[str, str]) -> dict[str, Any]:
    """What a job was asked to run, from Hydra's own record, else its overrides."""
    choices: dict[str, Any] = {}
    try:
        runtime = (_read_yaml(job_dir / ".hydra" / "hydra.yaml") or {}).get("hydra", {}).get("runtime", {})
        choices.update({k: v for k, v in (runtime.get("choices") or {}).items() if k in CHOICE_KEYS})
    except (OSError, yaml.YAMLError, AttributeError):
        pass
    try:
        cfg = _read_yaml(job_dir / ".hydra" / "config.yaml") or {}
    except (OSError, yaml.YAMLError):
        cfg = {}
    cfg = cfg if isinstance(cfg, dict) else {}
    if "seed" not in choices and "seed" in cfg:
        choices["seed"] = cfg["seed"]
    choices.update({k: overrides[k] for k in CHOICE_KEYS if k in overrides})
    if "seed" in choices:
        choices["seed"] = _coerce_seed(choices["seed"])
    if "corruption" in choices:  # a group choice (fog): the name its record would have (fog_s2)
        node = cfg.get("corruption")
        severity = overrides.get("corruption.severity",
                                 node.get("severity") if isinstance(node, dict) else None)
        choices["corruption"] = corruption_name(choices["corruption"], severity)
    return choices


def _flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    """Scalars of a nested dict as ``prefix.a.b`` columns (lists become JSON text)."""
    if isinstance(value, dict):
        for key, sub in value.items():
            _flatten(f"{prefix}.{key}", sub, out)
    elif isinstance(value, (list, tuple)):
        out[prefix] = json.dumps(value)
    else:
        out[prefix] = value


_STATUS = {"ok": "ok", "running": "missing", "interrupted": "missing", "failed": "failed"}
"""A record's status -> the row's: a job still running or interrupted has no result yet."""


def _record_row(rec: JobRecord, row: dict[str, Any], fallback: dict[str, Any]) -> None:
    for key in CHOICE_KEYS:
        row[key] = rec.choices.get(key, fallback.get(key))
    row["seed"] = _coerce_seed(row["seed"])
    row["status"] = _STATUS[rec.status]
    if rec.status == "running":
        row["error"] = "metrics.json says running (job still running or was killed)"
    elif rec.status == "interrupted":
        row["error"] = f"{rec.error or 'interrupted'}; rerun the sweep to resume"
    elif rec.status == "failed":
        row["error"] = rec.error or "status 'failed'"
    if rec.checkpoint is not None:
        row["checkpoint"] = rec.checkpoint
    values = rec.metric_values()
    row.update(values)
    row["_metrics"] = [k for k, v in values.items()  # the names --metrics may give
                       if isinstance(v, (int, float, type(None))) and not isinstance(v, bool)]
    row.update({f"AP.{cls}": ap for cls, ap in rec.class_ap().items()})
    row.update({range_key(band): ap for band, ap in rec.range_ap().items()})
    row["num_val_samples"] = rec.num_val_samples
    row.update({key: (rec.timing or {}).get(key) for key in TIMING_KEYS})
    row["git_commit"] = rec.git_commit
    row["_config"] = rec.config
    row["_machine"] = rec.machine
    row["streams"] = streams_tag(rec.lineage)
    streams = (rec.lineage or {}).get("streams")
    row["_streams"] = tuple(sorted((str(k), str(v)) for k, v in streams.items())) if isinstance(streams, dict) else ()
    _flatten("applied", rec.applied or {}, row)


def streams_tag(lineage: dict | None) -> str | None:
    """The streams a job's model was trained from, as ``name=sha[:12]`` words ("" for a model
    trained from scratch; None where the record does not establish them, as in records before
    metrics.json carried ``lineage``)."""
    streams = (lineage or {}).get("streams")
    if not isinstance(streams, dict):
        return None
    return " ".join(f"{name}={str(sha)[:12]}" for name, sha in sorted(streams.items()))


def replicate_key(row: dict[str, Any]) -> Replicate:
    """Which replicate a row is: its seed, and the streams its model was trained from where the
    record names them. The same seed retrained on another host (or thread count) gives other
    streams, so such rows are another replicate, and ``stats.compare`` does not pair them."""
    return Replicate(row.get("seed"), row.get("_streams", ()))


def _shown_path(path: Path) -> str:
    """``path`` relative to the working directory (the repository root, for committed records)
    when it lies below it, else absolute: grid.csv must not carry the machine's paths."""
    full = path.resolve()
    try:
        return full.relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return str(full)


@dataclass
class JobSource:
    """What a job left that its row is made of, wherever it is kept: a job folder
    (``job_source``) or the record store (``store``), so both give the same row."""

    job: str
    """The job's folder below its sweep (``0_corruption=none,...``)."""
    job_dir: str
    """Where it is shown as being (a folder, or ``<sweep>/<job>`` in the store)."""
    overrides: list[str] | None
    """``.hydra/overrides.yaml`` as written; None without one."""
    asked: dict[str, Any]
    """What it was asked to run (``_asked_choices``), for a record that lacks a choice."""
    record: dict | None = None
    """The parsed metrics.json; None without one."""
    error: str | None = None
    """Why metrics.json is not a record (then ``record`` is None)."""
    mtime: float | None = None
    """metrics.json's mtime, the finish time of a record from before it recorded one."""


def job_source(root: Path, job_dir: Path) -> JobSource:
    """The materials of one job folder."""
    rel = job_dir.relative_to(root).as_posix() if job_dir != root else "."
    overrides_path = job_dir / ".hydra" / "overrides.yaml"
    overrides: list[str] | None = None
    if overrides_path.is_file():
        try:
            items = _read_yaml(overrides_path) or []
        except (OSError, yaml.YAMLError):
            items = []
        overrides = [str(i) for i in items] if isinstance(items, list) else []
    src = JobSource(rel, _shown_path(job_dir), overrides, _asked_choices(job_dir, _parse_overrides(overrides)))
    path = job_dir / FILENAME
    if not path.is_file():
        return src
    try:
        JobRecord.read(job_dir)  # its own words for what is wrong
        src.record = json.loads(path.read_text())
    except RecordError as exc:
        src.error = str(exc)
    if not finite(((src.record or {}).get("timing") or {}).get("finished_at")):
        src.mtime = path.stat().st_mtime  # a checkout resets it: only for records without the time
    return src


def _parse_overrides(items: list[str] | None) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items or []:
        parsed = parse_override(item)
        if parsed is not None and isinstance(parsed[1], str):
            out[parsed[0]] = parsed[1]
    return out


def job_row(src: JobSource) -> dict[str, Any]:
    """One row: choices, status (ok / failed / missing) and error, scalar metrics, timings."""
    overrides = _parse_overrides(src.overrides)
    row: dict[str, Any] = {
        "job": src.job, "job_dir": src.job_dir, "status": "missing", "error": "",
        "overrides": " ".join(f"{k}={v}" for k, v in overrides.items()),
        "_overrides": overrides, "_has_overrides": src.overrides is not None,
        "_config": {}, "_mtime": src.mtime,
    }
    asked = dict(src.asked)
    if src.record is None and src.error is None:
        row["error"] = "no metrics.json (job did not finish)"
        row.update(asked)
        return row
    try:
        if src.record is None:
            raise RecordError(src.error)
        rec = JobRecord.from_json(src.record)
    except RecordError as exc:
        row.update(asked, status="failed", error=f"unreadable metrics.json: {exc}")
        return row
    _record_row(rec, row, asked)
    return row


def read_job(root: Path, job_dir: Path) -> dict[str, Any]:
    """One job folder's row (``job_row``)."""
    return job_row(job_source(root, job_dir))


def _fill_unanimous(rows: list[dict[str, Any]]) -> None:
    """A job without metrics.json inherits a choice every recorded job shares (a default)."""
    for key in CHOICE_KEYS:
        values = [r[key] for r in rows if r.get(key) is not None]
        if len({repr(v) for v in values}) == 1:
            for r in rows:
                if r.get(key) is None:
                    r[key] = values[0]


def method_map(rows: Iterable[dict[str, Any]]) -> dict[str, tuple[str, str]]:
    """``method`` override value -> (fusion, augment), as recorded by jobs that finished."""
    out: dict[str, tuple[str, str]] = {}
    for r in rows:
        name = r["_overrides"].get("method")
        if name and r.get("fusion") is not None and r.get("augment") is not None:
            out.setdefault(name, (str(r["fusion"]), str(r["augment"])))
    return out


def conf_method(name: str) -> tuple[str, str]:
    """A ``method=`` value no finished job explains: conf/method/<name>.yaml's fusion and
    augment overrides, else a plain step of that name."""
    picks = {"fusion": name, "augment": "none"}
    for item in conf_node("method", name).get("defaults") or []:
        for key, value in (item.items() if isinstance(item, dict) else ()):
            group = str(key).removeprefix("override ").strip("/")
            if group in picks:
                picks[group] = str(value)
    return picks["fusion"], picks["augment"]


def _fill_from_method(rows: list[dict[str, Any]]) -> None:
    """A job without a record of its fusion/augment gets them from its ``method=`` override."""
    known = method_map(rows)
    for r in rows:
        name = r["_overrides"].get("method")
        if name and (r.get("fusion") is None or r.get("augment") is None):
            fusion, augment = known.get(name) or conf_method(name)
            r["fusion"] = fusion if r.get("fusion") is None else r["fusion"]
            r["augment"] = augment if r.get("augment") is None else r["augment"]


def _method_extras(rows: list[dict[str, Any]]) -> list[str]:
    """Override keys besides the choices whose value differs between jobs (they split methods)."""
    rows = [r for r in rows if r["_has_overrides"]]
    keys: dict[str, set[str]] = {}
    for r in rows:
        for key, value in r["_overrides"].items():
            keys.setdefault(key, set()).add(value)
    # method = fusion + augment; a swept severity is part of the corruption's name (fog_s1)
    skip = set(CHOICE_KEYS) | {"experiment", "method", "corruption.severity"}
    return sorted(k for k, values in keys.items() if k not in skip and not k.startswith("hydra")
                  and (len(values) > 1 or not all(k in r["_overrides"] for r in rows)))


def collect(sweep_dir: str | Path) -> list[dict[str, Any]]:
    """One row per job in ``sweep_dir``; ``method`` is the row's ``Method`` key."""
    root = Path(sweep_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"sweep directory not found: {root}")
    return collect_sources([job_source(root, d) for d in find_job_dirs(root)])


def collect_sources(sources: Iterable[JobSource]) -> list[dict[str, Any]]:
    """The rows of one sweep's jobs, in job order, their methods named (``collect``)."""
    rows = [job_row(src) for src in sources]
    rows.sort(key=lambda r: _job_sort_key(r["job"]))
    _fill_from_method(rows)
    _fill_unanimous(rows)
    extras = _method_extras(rows)
    several = len({(r.get("data"), r.get("backbone")) for r in rows}) > 1
    for r in rows:
        tags = [f"{r.get('data')}/{r.get('backbone')}"] if several else []
        default = "default" if r["_has_overrides"] else "?"
        tags += [f"{k}={r['_overrides'].get(k, default)}" for k in extras]
        r["method"] = Method(str(r.get("fusion")), str(r.get("augment")), tuple(tags))
    return rows


def label(row: dict[str, Any]) -> str:
    """The row's method label, from its own record's config."""
    return method_label(row["method"], row.get("_config"))


def describe(row: dict[str, Any]) -> str:
    """One line naming a job that failed or did not finish, and why."""
    what = "missing" if row["status"] == "missing" else "failed"
    lines = str(row.get("error") or "").strip().splitlines()
    reason = lines[-1] if lines else ""
    return (f"{what}: {label(row)} / {row.get('corruption')} (seed {row.get('seed')}) "
            f"in {row['job']}: {reason}")


def expected_cells(sweep_dir: str | Path, rows: list[dict[str, Any]]) -> set[tuple[Method, str]]:
    """(method, corruption) cells the sweep's multirun.yaml asked for; empty when unknown."""
    try:
        hydra = _multirun_hydra(Path(sweep_dir))
    except ValueError:
        return set()
    return cells_asked(hydra, rows)


def cells_asked(hydra: dict, rows: list[dict[str, Any]]) -> set[tuple[Method, str]]:
    """``expected_cells`` from the ``hydra`` node of a multirun.yaml."""
    swept = swept_values(hydra)
    axes = {k: v for k, v in swept.items() if k in AXES}
    if not axes.keys() & {"method", "fusion", "corruption"}:
        return set()
    if any(r["method"].tags for r in rows):
        return set()  # methods split by extra keys: cannot name the expected ones safely

    def default(key: str) -> list[Any] | None:
        seen = {r.get(key) for r in rows if r.get(key) is not None}
        return [str(seen.pop())] if len(seen) == 1 else None

    corruptions = _as_list(axes.get("corruption")) or default("corruption")
    if "method" in axes:
        known = method_map(rows)
        pairs = [known.get(m) or conf_method(m) for m in _as_list(axes["method"])]
    else:
        fusions = _as_list(axes.get("fusion")) or default("fusion")
        augments = _as_list(axes.get("augment")) or default("augment") or ["none"]
        if fusions is None:
            return set()
        pairs = [(f, a) for f in fusions for a in augments]
    if corruptions is None:
        return set()
    # a swept severity is part of each family's name (fog_s1, fog_s2); clean's name ignores it
    severities = _as_list(swept.get("corruption.severity")) or [None]
    names = {corruption_name(c, s) for c in corruptions for s in severities}
    return {(Method(f, a), n) for f, a in pairs for n in names}


# --------------------------------------------------------------------------------------------
# A sweep and its provenance


def sweep_command(sweep_dir: str | Path) -> tuple[str | None, str | None, dict[str, str]]:
    """(``python -m fusionlab -m <overrides>``, cwd, swept params) from multirun.yaml.

    ``hydra.mode=MULTIRUN`` is what ``-m`` sets, so it is not repeated. Without multirun.yaml the
    command is None: the jobs' own overrides hold the swept values, not the command that asked.
    """
    return command_of(_multirun_hydra(Path(sweep_dir)))


def command_of(hydra: dict) -> tuple[str | None, str | None, dict[str, str]]:
    """``sweep_command`` from the ``hydra`` node of a multirun.yaml ({}: none)."""
    if not hydra:
        return None, None, {}
    overrides = hydra.get("overrides") or {}
    task = [str(o) for o in overrides.get("task") or []]
    hyd = [str(o) for o in overrides.get("hydra") or [] if str(o) != "hydra.mode=MULTIRUN"]
    raw = {str(k): str(v) for k, v in ((hydra.get("sweeper") or {}).get("params") or {}).items()}
    for item in task:  # what the command line gave wins, as text
        key, _, value = item.partition("=")
        if key.lstrip("+") in raw:
            raw[key.lstrip("+")] = value
    cwd = (hydra.get("runtime") or {}).get("cwd")
    command = " ".join(["python", "-m", "fusionlab", "-m"] + [shlex.quote(o) for o in task + hyd])
    return command, (str(cwd) if cwd else None), raw


def jobs_asked(hydra: dict) -> int | None:
    """How many jobs a multirun.yaml's sweep launches: the product of its swept value lists, as
    Hydra's basic sweeper expands them (a suite's three severities of ``none`` are three jobs,
    one cell); None without one."""
    if not hydra:
        return None
    return math.prod(len(v) for v in swept_values(hydra).values() if isinstance(v, list))


def sweep_hydra(hydra: dict) -> dict:
    """What the analysis reads of a multirun.yaml's ``hydra`` node: the sweeper's params, the
    overrides and the cwd (the rest is Hydra's own defaults)."""
    if not hydra:
        return {}
    overrides = hydra.get("overrides") or {}
    out: dict[str, Any] = {
        "sweeper": {"params": dict((hydra.get("sweeper") or {}).get("params") or {})},
        "overrides": {k: list(overrides.get(k) or []) for k in ("task", "hydra")},
    }
    cwd = (hydra.get("runtime") or {}).get("cwd")
    if cwd:
        out["runtime"] = {"cwd": cwd}
    return out


def sorted_seeds(values: Iterable[Any]) -> list[Any]:
    seen = {v for v in values if v is not None}
    return sorted(seen, key=lambda s: (not isinstance(s, int), s if isinstance(s, int) else str(s)))


def finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@dataclass
class Sweep:
    """One sweep directory: how it was launched, its job rows, seeds and time."""

    path: Path
    label: str
    command: str | None
    cwd: str | None
    sweeper_params: dict[str, str]
    rows: list[dict[str, Any]]
    started: float | None
    """Earliest recorded job start; for older records the mtime of multirun.yaml."""
    first_done: float | None
    last_done: float | None
    """Earliest and latest job finish (recorded, or metrics.json mtime for older records)."""
    expected: set[tuple[Method, str]]
    expected_jobs: int | None = None
    """Jobs the sweep asked for (the product of its swept values), None when unknown."""

    def count(self, status: str) -> int:
        return sum(r["status"] == status for r in self.rows)

    @property
    def seeds(self) -> list[Any]:
        return sorted_seeds(r.get("seed") for r in self.rows)

    @property
    def machines(self) -> list[dict[str, Any]]:
        """What the finished jobs recorded about their machine."""
        return [r["_machine"] for r in self.rows if r["status"] == "ok" and r.get("_machine")]

    def seconds(self, key: str) -> float:
        return sum(float(r[key]) for r in self.rows if finite(r.get(key)))


def _finished_at(row: dict[str, Any]) -> float | None:
    """When a job wrote metrics.json: its recorded finish time, else (older records) the mtime."""
    if finite(row.get("finished_at")):
        return float(row["finished_at"])
    return row.get("_mtime")


def multirun_mtime(sweep_dir: Path) -> float | None:
    path = Path(sweep_dir) / "multirun.yaml"
    return path.stat().st_mtime if path.is_file() else None


def load_sweep(sweep_dir: str | Path, label: str | None = None) -> Sweep:
    """Collect one sweep folder and its provenance; job names get ``label/`` prefixed."""
    root = Path(sweep_dir)
    rows = collect(root)
    return build_sweep(root, label or root.name, _multirun_hydra(root), rows, multirun_mtime(root))


def build_sweep(path: Path, label: str, hydra: dict, rows: list[dict[str, Any]],
                started_fallback: float | None = None) -> Sweep:
    """A ``Sweep`` from its rows (``collect_sources``) and its multirun.yaml's ``hydra`` node;
    ``started_fallback`` (multirun.yaml's mtime) stands in for a start no record names."""
    cells = cells_asked(hydra, rows)
    for r in rows:
        r["job"] = f"{label}/{r['job']}"
    command, cwd, params = command_of(hydra)
    done = [t for r in rows if (t := _finished_at(r)) is not None]
    starts = [float(r["started_at"]) for r in rows if finite(r.get("started_at"))]
    start = min(starts) if starts else started_fallback  # records from before timestamps
    return Sweep(path, label, command, cwd, params, rows, start, min(done) if done else None,
                 max(done) if done else None, cells, jobs_asked(hydra))


class SweepRef(ABC):
    """A sweep to load by name (the record store's, or a folder under another label); each
    ``load`` gives fresh rows, since pooling tags them."""

    label: str

    @abstractmethod
    def load(self) -> Sweep:
        """The sweep, its rows new."""


@dataclass
class FolderSweep(SweepRef):
    """A sweep folder shown under ``label`` (the name the store gives it)."""

    path: Path
    label: str

    def load(self) -> Sweep:
        return load_sweep(self.path, self.label)


def load_sweeps(sweep_dirs: Sequence[str | Path | SweepRef]) -> list[Sweep]:
    """Several sweeps: folders labelled by folder name (the whole path where two names clash),
    ``SweepRef``s by their own label."""
    names = [Path(d).name for d in sweep_dirs if not isinstance(d, SweepRef)]
    return [d.load() if isinstance(d, SweepRef)
            else load_sweep(d, Path(d).name if names.count(Path(d).name) == 1 else str(d))
            for d in sweep_dirs]
