"""Real sweeps -> docs/results.md: provenance, the paper's grids, sensor checks, claim verdicts.

``python -m fusionlab.results --misalignment SWEEP [SWEEP ...] --robustness SWEEP [...]
--out docs/results.md [--img-dir docs/img]`` pools the sweeps of each kind (one per seed, say)
into one grid with mean ± std over seeds, and writes one Markdown document that says how the
numbers were made (commands, commits, machine, seeds, time), shows the Table III-shaped
(misalignment) and Table I/IV-shaped (robustness) grids with their plots, and judges issue 8's
sensor checks and the paper's four claims with explicit, stated rules. Missing sweeps or cells
are reported in the document instead of stopping it.

Kept free of Hydra (like fusionlab.report): multirun.yaml and .hydra/ are read as plain YAML.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import math
import os
import platform
import shlex
import sys
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from fusionlab import report
from fusionlab.train.cache import STREAMS

KINDS = ("misalignment", "robustness")
KIND_TITLES = {
    "misalignment": "Camera-LiDAR misalignment grid (the paper's Table III)",
    "robustness": "LiDAR degradation grid (the paper's Tables I and IV)",
}
SIMPLE_STEPS = ("add", "concat", "fc", "conv")
PAPER_STEPS = (*SIMPLE_STEPS, "conv_encdec", "conv_se", "ours")  # the steps a claim ranks
AUGMENTED = "last_epoch_noise"

# Verdict words (sensor checks, then paper claims).
PASS, FAIL, INCONCLUSIVE = "PASS", "FAIL", "INCONCLUSIVE"
REPRODUCED, NOT_REPRODUCED, UNCLEAR = "reproduced", "not reproduced", "inconclusive"
AUG_WORDS = {REPRODUCED: "helps", NOT_REPRODUCED: "hurts", UNCLEAR: "within noise"}

SENSOR_MARGIN = 3.0
"""mAP points that issue 8 asks for (fusion gain, misalignment loss)."""
LAYERS1_KEEP = 0.25
"""Largest fraction of its clean mAP that lidar_only may keep with one LiDAR layer."""
ONE_SEED_TOLERANCE = 0.5
"""Monotonicity slack in mAP points when only one seed exists (no std to go by)."""
ONE_SEED_CLAIM_MARGIN = 1.0
"""A claim's decisive margin must reach this many mAP points when only one seed exists."""

RULES_TEXT = f"""\
All numbers are mAP in points (percent), mean over the seeds of a cell. The *seed std* of a
comparison is the pooled sample std of the two cells compared, sqrt((s1² + s2²) / 2), with
n = the smaller of their seed counts.

**Sensor checks** (issue 8, item 1):

- (a) *fusion helps*: conv_se clean mAP minus lidar_only and minus camera_only (robustness grid,
  corruption none) must each be >= {SENSOR_MARGIN:g} points **and** > 2 x seed std. With one
  seed the std is unknown: INCONCLUSIVE if the {SENSOR_MARGIN:g}-point margins hold, FAIL if not.
- (b) *misalignment hurts*: conv_se loses >= {SENSOR_MARGIN:g} points (clean minus corrupted
  mean) at rot3 and at trans100 (misalignment grid), and the loss grows with severity:
  loss(trans10) <= loss(trans100) + tol and loss(rot1) <= loss(rot3) + tol, where tol = 2 x
  seed std of the two corrupted cells, or {ONE_SEED_TOLERANCE:g} points with one seed.
- (c) *LiDAR degradation hurts LiDAR*: lidar_only at layers1 keeps <= {LAYERS1_KEEP:.0%} of its
  clean mAP, and a fusion model keeps a larger fraction than lidar_only (conv_se and ours are
  each reported; PASS needs at least one of them).

A check whose cells are missing is INCONCLUSIVE.

**Paper claims**: each claim is decided by one *decisive margin* in its favour (positive) or
against it (negative). The claim is *inconclusive at this seed count* when |margin| < 2 x the
pooled seed std of the cells that decide it, or, when only one seed exists, when |margin| <
{ONE_SEED_CLAIM_MARGIN:g} mAP point; otherwise it is *reproduced* (margin > 0) or *not reproduced*
(margin < 0). Relative drops are in percent of the clean mAP; their seed std is taken over the
per-seed drops, and with one seed the {ONE_SEED_CLAIM_MARGIN:g}-point threshold is converted to
the relative scale of the claim's subject (100 x {ONE_SEED_CLAIM_MARGIN:g} / its clean mAP).
"""


# --------------------------------------------------------------------------------------------
# Sweeps
# --------------------------------------------------------------------------------------------


@dataclass
class SweepInfo:
    """One sweep directory: how it was launched, its jobs, seeds and time."""

    path: Path
    label: str
    command: str | None
    cwd: str | None
    sweeper_params: dict[str, str]
    rows: list[dict[str, Any]]
    machines: list[dict[str, Any]]
    started: float | None
    """Earliest recorded job start; for older records the mtime of multirun.yaml."""
    first_done: float | None
    last_done: float | None
    """Earliest and latest job finish (recorded, or metrics.json mtime for older records)."""
    expected_jobs: int | None = None
    """Jobs the sweep asked for (expected cells x seeds asked), None when unknown."""

    def count(self, status: str) -> int:
        return sum(r["status"] == status for r in self.rows)

    @property
    def seeds(self) -> list[Any]:
        return _sorted_seeds(r.get("seed") for r in self.rows)

    def seconds(self, key: str) -> float:
        return sum(float(r[key]) for r in self.rows if report._finite(r.get(key)))


def _sorted_seeds(values) -> list[Any]:
    seen = {v for v in values if v is not None}
    return sorted(seen, key=lambda s: (not isinstance(s, int), str(s) if not isinstance(s, int)
                                       else s))


def _read_yaml(path: Path) -> Any:
    with path.open() as f:
        return yaml.safe_load(f)


def _swept_values(hydra: dict) -> dict[str, str]:
    """Key -> value of every swept and overridden key: the sweeper's params, then the command
    line's overrides, which win as they do in Hydra's sweeper (``method=a,b`` narrows a grid)."""
    values = {str(k): str(v) for k, v in ((hydra.get("sweeper") or {}).get("params") or {}).items()}
    for item in (hydra.get("overrides") or {}).get("task") or []:
        key, _, value = str(item).partition("=")
        values[key.lstrip("+")] = value
    return values


def _seeds_asked(sweep_dir: Path) -> int:
    """How many seeds multirun.yaml sweeps (``seed=0,1,2`` -> 3); 1 when seed is not swept."""
    try:
        hydra = (_read_yaml(sweep_dir / "multirun.yaml") or {}).get("hydra") or {}
        seeds = _swept_values(hydra).get("seed")
    except (OSError, yaml.YAMLError, AttributeError):
        return 1
    return len([v for v in seeds.split(",") if v.strip()]) if seeds is not None else 1


def sweep_command(sweep_dir: str | Path) -> tuple[str | None, str | None, dict[str, str]]:
    """(``python -m fusionlab -m <overrides>``, cwd, sweeper params) from multirun.yaml.

    ``hydra.mode=MULTIRUN`` is what ``-m`` sets, so it is not repeated. Without a readable
    multirun.yaml the command is None: the jobs' own overrides hold the swept values, not the
    command line that asked for them.
    """
    path = Path(sweep_dir) / "multirun.yaml"
    if not path.is_file():
        return None, None, {}
    try:
        hydra = (_read_yaml(path) or {}).get("hydra") or {}
        overrides = hydra.get("overrides") or {}
        task = [str(o) for o in overrides.get("task") or []]
        hyd = [str(o) for o in overrides.get("hydra") or [] if str(o) != "hydra.mode=MULTIRUN"]
        swept = _swept_values(hydra)
        params = {str(k): swept[str(k)] for k in (hydra.get("sweeper") or {}).get("params") or {}}
        cwd = (hydra.get("runtime") or {}).get("cwd")
    except (OSError, yaml.YAMLError, AttributeError) as exc:
        raise ValueError(f"unreadable {path}: {exc}") from exc
    command = " ".join(["python", "-m", "fusionlab", "-m"] + [shlex.quote(o) for o in task + hyd])
    return command, (str(cwd) if cwd else None), params


def _machine_of(job_dir: Path) -> dict[str, Any] | None:
    """A machine record the job wrote into metrics.json (``machine`` object), if any."""
    try:
        doc = json.loads((job_dir / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    machine = doc.get("machine") if isinstance(doc, dict) else None
    return machine if isinstance(machine, dict) and machine else None


def load_sweep(sweep_dir: str | Path, label: str | None = None) -> SweepInfo:
    """Collect one sweep (report.collect) and its provenance; job names get ``label/`` prefixed."""
    root = Path(sweep_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"sweep directory not found: {root}")
    rows = report.collect(root)
    label = label or root.name
    for r in rows:
        r["job"] = f"{label}/{r['job']}"
    command, cwd, params = sweep_command(root)
    machines = []
    done = [t for r in rows if (t := _finished_at(r)) is not None]
    for r in rows:
        if r["status"] == "ok" and (m := _machine_of(Path(r["job_dir"]))) is not None:
            machines.append(m)
    starts = [float(r["started_at"]) for r in rows if report._finite(r.get("started_at"))]
    if starts:
        start = min(starts)
    else:  # records written before metrics.json had timestamps
        start = (root / "multirun.yaml").stat().st_mtime if (root / "multirun.yaml").is_file() else None
    cells = report.expected_cells(root, rows)
    expected = len(cells) * _seeds_asked(root) if cells else None
    return SweepInfo(root, label, command, cwd, params, rows, machines, start,
                     min(done) if done else None, max(done) if done else None, expected)


def _finished_at(row: dict[str, Any]) -> float | None:
    """When a job wrote metrics.json: its recorded finish time, else (older records) the mtime."""
    if report._finite(row.get("finished_at")):
        return float(row["finished_at"])
    path = Path(row["job_dir"]) / "metrics.json"
    return path.stat().st_mtime if path.is_file() else None


# --------------------------------------------------------------------------------------------
# Pooled grids
# --------------------------------------------------------------------------------------------


@dataclass
class Stat:
    """A cell's mAP in points: mean and sample std over its n seeds (std 0 for one seed)."""

    mean: float
    std: float
    n: int

    def text(self) -> str:
        if self.n > 1:
            return f"{self.mean:.2f} ± {self.std:.2f} (n={self.n})"
        return f"{self.mean:.2f} (n={self.n})"


@dataclass
class Grid:
    """The sweeps of one kind pooled: rows, the report.Table, and per-seed values."""

    kind: str
    sweeps: list[SweepInfo]
    rows: list[dict[str, Any]]
    table: report.Table | None
    augment_of: dict[str, str] = field(default_factory=dict)

    @property
    def seeds(self) -> list[Any]:
        return _sorted_seeds(s for sw in self.sweeps for s in sw.seeds)

    def method(self, fusion: str, augment: str = "none") -> str | None:
        """The table's method label for (fusion, augment), or None if the grid lacks it."""
        if self.table is None:
            return None
        for m in self.table.methods:
            if self.table.fusion_of.get(m) == fusion and self.augment_of.get(m, "none") == augment:
                return m
        return None

    def stat(self, method: str | None, corruption: str) -> Stat | None:
        """mAP points of a cell, None when it holds no finished seed."""
        if self.table is None or method is None:
            return None
        cell = self.table.cell(method, corruption)
        if not cell.n("mAP"):
            return None
        return Stat(100.0 * cell.mean("mAP"), 100.0 * cell.std("mAP"), cell.n("mAP"))

    def per_seed(self, method: str | None, corruption: str) -> dict[Any, float]:
        """seed -> mAP points, first finished job per seed (build_table's duplicate rule)."""
        out: dict[Any, float] = {}
        for r in self.rows:
            if (r["method"] == method and str(r.get("corruption")) == corruption
                    and r["status"] == "ok" and report._finite(r.get("mAP"))):
                out.setdefault(r.get("seed"), 100.0 * float(r["mAP"]))
        return out


def load_grid(kind: str, sweep_dirs: Sequence[str | Path]) -> Grid | None:
    """Pool the sweeps of one kind (None when none given); seeds of a cell become mean ± std."""
    if not sweep_dirs:
        return None
    names = [Path(d).name for d in sweep_dirs]
    sweeps = [load_sweep(d, Path(d).name if names.count(Path(d).name) == 1 else str(d))
              for d in sweep_dirs]
    rows = [r for sw in sweeps for r in sw.rows]
    if not rows:
        return Grid(kind, sweeps, rows, None)
    expected = set()
    for sw in sweeps:
        expected |= report.expected_cells(sw.path, sw.rows)
    table = report.build_table(rows, ("mAP", "NDS"), expected=expected)
    augment_of: dict[str, str] = {}
    for r in rows:
        if r.get("augment") is not None:
            augment_of.setdefault(r["method"], str(r["augment"]))
    for m in table.methods:  # expected-only methods: "ours + aug" names its augment
        augment_of.setdefault(m, AUGMENTED if m.endswith(" + aug") else "none")
        if m not in table.fusion_of:
            table.fusion_of[m] = m.split(" + ")[0]
    return Grid(kind, sweeps, rows, table, augment_of)


# --------------------------------------------------------------------------------------------
# Checks and claims
# --------------------------------------------------------------------------------------------


@dataclass
class Verdict:
    """One check or claim: its verdict word, a one-line summary and the numbers behind it."""

    key: str
    title: str
    verdict: str
    summary: str
    lines: list[str] = field(default_factory=list)


def pooled_std(*stds: float) -> float:
    """sqrt(mean of variances): the noise of a comparison between cells."""
    return math.sqrt(sum(s * s for s in stds) / len(stds)) if stds else 0.0


def _missing(grid: Grid | None, what: str) -> str:
    if grid is None:
        return f"no {what} sweep was given"
    return f"missing in the {what} grid"


def _fmt(x: float) -> str:
    return f"{x:+.2f}" if math.isfinite(x) else "n/a"


def check_fusion_helps(rob: Grid | None) -> Verdict:
    """Issue 8 (a): conv_se clean beats both single-sensor references by >= 3 and > 2 std."""
    title = "(a) Fusion helps: conv_se clean mAP vs lidar_only and camera_only"
    if rob is None:
        return Verdict("a", title, INCONCLUSIVE, "no robustness sweep was given")
    fused = rob.stat(rob.method("conv_se"), report.CLEAN)
    refs = {f: rob.stat(rob.method(f), report.CLEAN) for f in STREAMS}
    absent = [n for n, s in [("conv_se", fused)] + list(refs.items()) if s is None]
    if absent:
        return Verdict("a", title, INCONCLUSIVE,
                       f"clean cell {', '.join(absent)} {_missing(rob, 'robustness')}")
    lines, ok_margin, ok_noise, one_seed = [], True, True, False
    for name, ref in refs.items():
        margin = fused.mean - ref.mean
        n = min(fused.n, ref.n)
        sigma = pooled_std(fused.std, ref.std)
        if n < 2:
            one_seed = True
            noise = "seed std unknown (one seed)"
        else:
            noise = f"2 x seed std = {2 * sigma:.2f}"
            ok_noise &= margin > 2 * sigma
        ok_margin &= margin >= SENSOR_MARGIN
        lines.append(f"conv_se {fused.text()} − {name} {ref.text()} = {_fmt(margin)} points "
                     f"(needs >= {SENSOR_MARGIN:g}; {noise})")
    if not ok_margin:
        verdict = FAIL
    elif one_seed:
        verdict = INCONCLUSIVE
    else:
        verdict = PASS if ok_noise else FAIL
    summary = {PASS: "both margins >= 3 points and > 2 x seed std",
               INCONCLUSIVE: "both margins >= 3 points, but one seed gives no std",
               FAIL: "a margin is below 3 points" if not ok_margin
               else "a margin is within 2 x seed std"}[verdict]
    return Verdict("a", title, verdict, summary, lines)


def check_misalignment_hurts(mis: Grid | None) -> Verdict:
    """Issue 8 (b): conv_se loses >= 3 at rot3 and trans100; losses grow with severity."""
    title = "(b) Misalignment hurts: conv_se mAP loss against its clean mAP"
    if mis is None:
        return Verdict("b", title, INCONCLUSIVE, "no misalignment sweep was given")
    m = mis.method("conv_se")
    need = (report.CLEAN, "trans10", "trans100", "rot1", "rot3")
    stats = {c: mis.stat(m, c) for c in need}
    absent = [c for c, s in stats.items() if s is None]
    if absent:
        return Verdict("b", title, INCONCLUSIVE,
                       f"conv_se / {', '.join(absent)} {_missing(mis, 'misalignment')}")
    clean = stats[report.CLEAN]
    loss = {c: clean.mean - stats[c].mean for c in need[1:]}
    lines, fails = [f"conv_se clean {clean.text()}"], []
    for c in ("rot3", "trans100"):
        ok = loss[c] >= SENSOR_MARGIN
        fails += [] if ok else [f"loss at {c} < {SENSOR_MARGIN:g}"]
        lines.append(f"loss at {c}: {clean.mean:.2f} − {stats[c].mean:.2f} = {loss[c]:.2f} points "
                     f"(needs >= {SENSOR_MARGIN:g}): {'ok' if ok else 'too small'}")
    for mild, severe in (("trans10", "trans100"), ("rot1", "rot3")):
        a, b = stats[mild], stats[severe]
        if min(a.n, b.n) < 2:
            tol, how = ONE_SEED_TOLERANCE, "one seed"
        else:
            tol, how = 2 * pooled_std(a.std, b.std), "2 x seed std"
        ok = loss[mild] <= loss[severe] + tol
        fails += [] if ok else [f"loss({mild}) > loss({severe}) + tol"]
        lines.append(f"loss({mild}) = {loss[mild]:.2f} <= loss({severe}) = {loss[severe]:.2f} "
                     f"+ tol {tol:.2f} ({how}): {'ok' if ok else 'violated'}")
    verdict = FAIL if fails else PASS
    summary = "; ".join(fails) if fails else (
        f"loses {loss['rot3']:.2f} at rot3 and {loss['trans100']:.2f} at trans100; "
        "losses grow with severity within tolerance")
    return Verdict("b", title, verdict, summary, lines)


def check_lidar_degradation(rob: Grid | None) -> Verdict:
    """Issue 8 (c): lidar_only keeps <= 25 % at layers1, a fusion model keeps more."""
    title = "(c) LiDAR degradation hurts LiDAR: fraction of clean mAP kept at layers1"
    if rob is None:
        return Verdict("c", title, INCONCLUSIVE, "no robustness sweep was given")

    def kept(fusion: str) -> tuple[float, str] | None:
        m = rob.method(fusion)
        clean, worst = rob.stat(m, report.CLEAN), rob.stat(m, "layers1")
        if clean is None or worst is None or clean.mean <= 0:
            return None
        frac = worst.mean / clean.mean
        return frac, f"{fusion}: {worst.mean:.2f} / {clean.mean:.2f} = {frac:.1%} kept"

    lidar = kept("lidar_only")
    if lidar is None:
        return Verdict("c", title, INCONCLUSIVE,
                       f"lidar_only clean or layers1 {_missing(rob, 'robustness')}")
    lines = [lidar[1] + f" (needs <= {LAYERS1_KEEP:.0%}): "
             + ("ok" if lidar[0] <= LAYERS1_KEEP else "too much")]
    better = []
    for fusion in ("conv_se", "ours"):
        k = kept(fusion)
        if k is None:
            lines.append(f"{fusion}: clean or layers1 {_missing(rob, 'robustness')}")
            continue
        more = k[0] > lidar[0]
        better += [fusion] if more else []
        lines.append(k[1] + (" > lidar_only" if more else " <= lidar_only"))
    fused_known = any(kept(f) for f in ("conv_se", "ours"))
    if lidar[0] > LAYERS1_KEEP:
        verdict, summary = FAIL, f"lidar_only keeps {lidar[0]:.1%} > {LAYERS1_KEEP:.0%}"
    elif better:
        verdict, summary = PASS, (f"lidar_only keeps {lidar[0]:.1%}; "
                                  f"{' and '.join(better)} keep more")
    elif fused_known:
        verdict, summary = FAIL, "no fusion model keeps more than lidar_only"
    else:
        verdict, summary = INCONCLUSIVE, "no fusion model has clean and layers1 cells"
    return Verdict("c", title, verdict, summary, lines)


def sensor_checks(mis: Grid | None, rob: Grid | None) -> list[Verdict]:
    """Issue 8 item 1, checks (a)-(c)."""
    return [check_fusion_helps(rob), check_misalignment_hurts(mis), check_lidar_degradation(rob)]


def _decide(margin: float, sigma: float, n: int, one_seed_thr: float) -> tuple[str, str]:
    """The stated rule: |margin| below 2 x pooled std (or the one-seed threshold) is unclear."""
    if n < 2:
        thr, how = one_seed_thr, "one seed"
    else:
        thr, how = 2 * sigma, f"2 x pooled seed std, n={n}"
    rule = f"threshold {thr:.2f} ({how})"
    if not math.isfinite(margin) or abs(margin) < thr:
        return UNCLEAR, rule
    return (REPRODUCED if margin > 0 else NOT_REPRODUCED), rule


def _steps(grid: Grid, augment: str = "none") -> list[str]:
    """Fusion-step methods of a grid (single-sensor references left out) with that augment."""
    if grid.table is None:
        return []
    return [m for m in grid.table.methods if grid.augment_of.get(m, "none") == augment
            and grid.table.fusion_of.get(m) not in STREAMS]


def _rank_claim(grid: Grid | None, key: str, title: str, subject: str, pool: Sequence[str] | None,
                highest: bool) -> Verdict:
    """``subject`` has the highest (or lowest) clean mAP among ``pool`` (None: all steps)."""
    if grid is None or grid.table is None:
        return Verdict(key, title, UNCLEAR, "no misalignment sweep was given" if grid is None
                       else "the misalignment sweep holds no jobs")
    methods = _steps(grid) if pool is None else [grid.method(f) for f in pool]
    stats = {m: grid.stat(m, report.CLEAN) for m in methods if m is not None}
    target = grid.method(subject)
    lines = [f"{m}: {s.text()}" if s else f"{m}: missing" for m, s in stats.items()]
    absent = [f for f in (pool or PAPER_STEPS)
              if grid.method(f) is None or stats.get(grid.method(f)) is None]
    if target not in stats or stats[target] is None:
        return Verdict(key, title, UNCLEAR, f"{subject} clean cell is missing", lines)
    rivals = {m: s for m, s in stats.items() if m != target and s is not None}
    if not rivals:
        return Verdict(key, title, UNCLEAR, "no other step to compare with", lines)
    me = stats[target]
    pick = max if highest else min
    rival = pick(rivals, key=lambda m: rivals[m].mean)
    margin = (me.mean - rivals[rival].mean) * (1 if highest else -1)
    verdict, rule = _decide(margin, pooled_std(me.std, rivals[rival].std),
                            min(me.n, rivals[rival].n), ONE_SEED_CLAIM_MARGIN)
    summary = (f"margin {_fmt(margin)} points: {subject} {me.mean:.2f} vs "
               f"{'next best' if highest else 'next worst'} {rival} {rivals[rival].mean:.2f}; "
               f"{rule}")
    if absent:
        summary += f"; not in the grid: {', '.join(absent)}"
        if verdict == REPRODUCED:
            verdict = UNCLEAR  # an absent rival could still beat it
    return Verdict(key, title, verdict, summary, lines)


def claim_conv_se_best_clean(mis: Grid | None) -> Verdict:
    return _rank_claim(mis, "clean", "conv_se is the best fusion step on clean data",
                       "conv_se", None, highest=True)


def claim_concat_worst(mis: Grid | None) -> Verdict:
    return _rank_claim(mis, "concat", "Concatenation is the worst of the simple steps "
                       f"({', '.join(SIMPLE_STEPS)}) on clean data", "concat", SIMPLE_STEPS,
                       highest=False)


def claim_ours_most_robust(mis: Grid | None) -> Verdict:
    """Smallest mean relative mAP drop over the 5 misalignment corruptions, non-augmented."""
    title = "ours is the most robust to misalignment (smallest mean relative mAP drop)"
    if mis is None or mis.table is None:
        return Verdict("robust", title, UNCLEAR, "no misalignment sweep was given" if mis is None
                       else "the misalignment sweep holds no jobs")
    corrs = report.family_members("misalignment")
    drops: dict[str, float] = {}
    spread: dict[str, tuple[float, int]] = {}
    lines, skipped = [], []
    for m in _steps(mis):
        deltas = [mis.table.delta(m, c) for c in corrs]
        if not all(math.isfinite(d) for d in deltas):
            skipped.append(m)
            lines.append(f"{m}: left out (clean or a misalignment cell missing)")
            continue
        drops[m] = -sum(deltas) / len(deltas)
        clean = mis.per_seed(m, report.CLEAN)
        per = []
        for seed, c0 in clean.items():
            vals = [mis.per_seed(m, c).get(seed) for c in corrs]
            if c0 > 0 and all(v is not None for v in vals):
                per.append(100.0 * sum((c0 - v) / c0 for v in vals) / len(vals))
        std = 0.0
        if len(per) > 1:
            mu = sum(per) / len(per)
            std = math.sqrt(sum((p - mu) ** 2 for p in per) / (len(per) - 1))
        spread[m] = (std, len(per))
        lines.append(f"{m}: mean drop {drops[m]:.2f} %"
                     + (f" (per-seed std {std:.2f}, n={len(per)})" if len(per) > 1
                        else f" (n={len(per)})"))
    target = mis.method("ours")
    if target not in drops:
        return Verdict("robust", title, UNCLEAR, "ours lacks clean or misalignment cells", lines)
    rivals = {m: d for m, d in drops.items() if m != target}
    if not rivals:
        return Verdict("robust", title, UNCLEAR, "no other step to compare with", lines)
    rival = min(rivals, key=rivals.get)
    margin = rivals[rival] - drops[target]
    clean_ours = mis.stat(target, report.CLEAN).mean
    one_seed_thr = 100.0 * ONE_SEED_CLAIM_MARGIN / clean_ours if clean_ours > 0 else math.inf
    verdict, rule = _decide(margin, pooled_std(spread[target][0], spread[rival][0]),
                            min(spread[target][1], spread[rival][1]), one_seed_thr)
    summary = (f"margin {_fmt(margin)} points of relative drop: ours drops "
               f"{drops[target]:.2f} % of its clean mAP, "
               f"the least-dropping other step {rival} {rivals[rival]:.2f} %; {rule}")
    if skipped and verdict == REPRODUCED:
        verdict = UNCLEAR
        summary += f"; left out: {', '.join(skipped)}"
    return Verdict("robust", title, verdict, summary, lines)


def claim_augmentation_helps(mis: Grid | None, rob: Grid | None) -> Verdict:
    """ours + aug >= ours in every corruption column of both grids."""
    title = "Last-epoch augmentation helps in every setting (ours + aug vs ours, every column)"
    lines: list[str] = []
    decided: list[str] = []
    worst: tuple[float, str] | None = None
    gaps = []
    for grid, name in ((mis, "misalignment"), (rob, "robustness")):
        if grid is None or grid.table is None:
            gaps.append(f"no {name} grid")
            continue
        plain, aug = grid.method("ours"), grid.method("ours", AUGMENTED)
        if plain is None or aug is None:
            gaps.append(f"{name} grid lacks ours or ours + aug")
            continue
        for c in grid.table.corruptions:
            a, b = grid.stat(aug, c), grid.stat(plain, c)
            if a is None or b is None:
                gaps.append(f"{name}/{c} missing")
                continue
            diff = a.mean - b.mean
            verdict, rule = _decide(diff, pooled_std(a.std, b.std), min(a.n, b.n),
                                    ONE_SEED_CLAIM_MARGIN)
            decided.append(verdict)
            if worst is None or diff < worst[0]:
                worst = (diff, f"{name}/{c}")
            lines.append(f"{name} / {c}: ours + aug {a.mean:.2f} − ours {b.mean:.2f} = "
                         f"{_fmt(diff)}: {AUG_WORDS[verdict]} ({rule})")
    if not decided:
        return Verdict("aug", title, UNCLEAR, "; ".join(gaps) or "no columns", lines)
    if NOT_REPRODUCED in decided:
        verdict = NOT_REPRODUCED
    elif all(v == REPRODUCED for v in decided) and not gaps:
        verdict = REPRODUCED
    else:
        verdict = UNCLEAR
    counts = Counter(decided)
    summary = (f"{len(decided)} columns: {counts[REPRODUCED]} helped, "
               f"{counts[NOT_REPRODUCED]} hurt, {counts[UNCLEAR]} within noise; "
               f"smallest gain {_fmt(worst[0])} points at {worst[1]}")
    if gaps:
        summary += f"; not judged: {', '.join(gaps)}"
    return Verdict("aug", title, verdict, summary, lines)


def paper_claims(mis: Grid | None, rob: Grid | None) -> list[Verdict]:
    """The paper's four findings, each with its verdict at this seed count."""
    return [claim_conv_se_best_clean(mis), claim_ours_most_robust(mis),
            claim_augmentation_helps(mis, rob), claim_concat_worst(mis)]


# --------------------------------------------------------------------------------------------
# The document
# --------------------------------------------------------------------------------------------


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def this_machine() -> dict[str, Any]:
    """The generating process's machine: platform, CPUs, torch version and threads."""
    info: dict[str, Any] = {
        "platform": platform.platform(), "cpu": _cpu_model(), "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "(unset)"),
    }
    try:
        import torch

        info["torch"] = torch.__version__
        info["torch_threads"] = torch.get_num_threads()
    except ImportError:
        info["torch"] = "not installed"
    return info


def _when(ts: float | None) -> str:
    if ts is None:
        return "n/a"
    return dt.datetime.fromtimestamp(ts, dt.UTC).strftime("%Y-%m-%d %H:%M UTC")


def _hours(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "n/a"
    return f"{seconds / 3600:.2f} h ({seconds:.0f} s)"


def _provenance(grids: dict[str, Grid | None]) -> list[str]:
    out = ["## How these numbers were made", ""]
    sweeps = [(k, sw) for k, g in grids.items() if g for sw in g.sweeps]
    if not sweeps:
        return out + ["No sweep was given.", ""]
    out += ["### Commands", "",
            "Each sweep was launched as below (from its multirun.yaml), in the directory shown:", ""]
    for kind, sw in sweeps:
        where = f" (cwd {sw.cwd})" if sw.cwd else ""
        out.append(f"- {kind}, `{sw.path}`{where}:")
        out.append("")
        out.append("  ```")
        out.append(f"  {sw.command or '(unknown: no readable multirun.yaml in the sweep)'}")
        out.append("  ```")
        if sw.sweeper_params:
            params = "; ".join(f"{k}: {v}" for k, v in sw.sweeper_params.items())
            out.append(f"  Swept: {params}.")
        out.append("")
    commits: Counter = Counter()
    for _, sw in sweeps:
        for r in sw.rows:
            if r["status"] == "ok":
                commits[str(r.get("git_commit") or "(not recorded)")] += 1
    out += ["### Code", ""]
    if commits:
        out += [f"- `{c}`: {n} finished job{'s' * (n != 1)}" for c, n in commits.most_common()]
        if any(c.endswith("-dirty") for c in commits):
            out.append("")
            out.append("A `-dirty` commit means the working tree had uncommitted changes when the "
                       "job ran.")
    else:
        out.append("No finished job, so no commit recorded.")
    out += ["", "### Machine", ""]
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
                   "report** (the process running `fusionlab.results`, which may differ from the "
                   "one that ran the sweeps):")
        out.append("")
        m = this_machine()
        out.append(f"- platform: {m['platform']}; CPU: {m['cpu']}, {m['cpu_count']} logical "
                   f"CPUs; Python {m['python']}")
        out.append(f"- torch {m['torch']}, torch threads {m.get('torch_threads', 'n/a')} "
                   f"(OMP_NUM_THREADS={m['OMP_NUM_THREADS']})")
    out += ["", "### Seeds, jobs and time", "",
            "| Kind | Sweep | Seeds | Jobs ok / failed / not finished (of asked) | Σ train_s "
            "| Σ eval_s "
            "| metrics.json first → last | sweep start → last metrics.json |",
            "|---|---|---|---:|---:|---:|---:|---:|"]
    totals = {"train_s": 0.0, "eval_s": 0.0}
    for kind, sw in sweeps:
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
        out.append(f"| {kind} | `{sw.label}` | {seeds} | {jobs} | {_hours(sw.seconds('train_s'))} | "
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
    return out


def _grid_section(kind: str, grid: Grid | None, img_dir: Path, out_dir: Path) -> list[str]:
    out = [f"## {KIND_TITLES[kind]}", ""]
    if grid is None:
        return out + [f"No {kind} sweep was given (`--{kind}`), so this grid is not shown.", ""]
    if grid.table is None:
        return out + [f"The {kind} sweep{'s' * (len(grid.sweeps) > 1)} "
                      f"({', '.join(f'`{s.path}`' for s in grid.sweeps)}) hold no job yet.", ""]
    quiet = dataclasses.replace(grid.table, issues=[])  # listed in their own section
    out.append(report.format_markdown(quiet, delta=True))
    img_dir.mkdir(parents=True, exist_ok=True)
    names = {str(r.get("data")) for r in grid.rows}
    png = report.plot_grid(grid.table, img_dir / f"{kind}.png",
                           names.pop() if len(names) == 1 else None)
    rel = Path(os.path.relpath(png.resolve(), out_dir.resolve())).as_posix()
    out += [f"![{kind} grid: mAP and NDS against severity]({rel})", ""]
    return out


def _verdict_section(title: str, verdicts: list[Verdict]) -> list[str]:
    out = [title, ""]
    for v in verdicts:
        out.append(f"- **{v.verdict}**: {v.title} — {v.summary}.")
        out += [f"  - {line}" for line in v.lines]
    out.append("")
    return out


def render(mis: Grid | None, rob: Grid | None, img_dir: Path, out_path: Path,
           command: str | None = None) -> str:
    """The whole Markdown document (writes the plot PNGs into ``img_dir``)."""
    grids = {"misalignment": mis, "robustness": rob}
    out = ["# Results", "",
           "Generated by `fusionlab.results` from the sweep directories below; regenerate with:",
           "", "```", command or "python -m fusionlab.results ...", "```", ""]
    out += _provenance(grids)
    for kind, grid in grids.items():
        out += _grid_section(kind, grid, img_dir, out_path.parent)
    out += ["## Rules used below", "", RULES_TEXT]
    out += _verdict_section("## Sensor checks (issue 8)", sensor_checks(mis, rob))
    out += _verdict_section("## The paper's claims at this seed count", paper_claims(mis, rob))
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
            for issue in grid.table.issues:
                out.append(f"- {kind}: {issue}")
                listed = True
    if not listed:
        out.append("None: every expected cell has a finished job for every seed found.")
    return "\n".join(out).rstrip() + "\n"


def write_results(misalignment: Sequence[str | Path] = (), robustness: Sequence[str | Path] = (),
                  out: str | Path = "docs/results.md", img_dir: str | Path | None = None,
                  command: str | None = None) -> Path:
    """Pool the sweeps, write ``out`` and the plots (``img_dir``, default ``<out dir>/img``)."""
    if not misalignment and not robustness:
        raise ValueError("give at least one sweep (--misalignment and/or --robustness)")
    out = Path(out)
    img = Path(img_dir) if img_dir is not None else out.parent / "img"
    mis, rob = load_grid("misalignment", misalignment), load_grid("robustness", robustness)
    out.parent.mkdir(parents=True, exist_ok=True)
    text = render(mis, rob, img, out, command)
    out.write_text(text)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m fusionlab.results",
        description="docs/results.md from the real sweeps: provenance, grids, plots, sensor checks "
                    "and the paper's claims. Several sweeps of one kind (one per seed) are pooled.",
    )
    parser.add_argument("--misalignment", nargs="+", type=Path, default=[], metavar="SWEEP_DIR",
                        help="experiment=misalignment_grid sweep directories (Table III)")
    parser.add_argument("--robustness", nargs="+", type=Path, default=[], metavar="SWEEP_DIR",
                        help="experiment=robustness_grid sweep directories (Tables I and IV)")
    parser.add_argument("--out", type=Path, default=Path("docs/results.md"),
                        help="Markdown file to write (default docs/results.md)")
    parser.add_argument("--img-dir", type=Path, default=None,
                        help="where the plots go (default: img/ beside --out)")
    args = parser.parse_args(argv)
    words = ["python", "-m", "fusionlab.results"]
    for flag, dirs in (("--misalignment", args.misalignment), ("--robustness", args.robustness)):
        if dirs:
            words += [flag] + [str(d) for d in dirs]
    words += ["--out", str(args.out)] + (["--img-dir", str(args.img_dir)] if args.img_dir else [])
    try:
        path = write_results(args.misalignment, args.robustness, args.out, args.img_dir,
                             command=shlex.join(words))
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
