"""The sensor checks (does the world behave like real data?) and the paper's four claims, each
decided by a stated rule.

A verdict names its test: cells that share seeds are compared by their per-seed differences (a
paired t-interval, with the exact sign-flip p beside it); only cells sharing no seed fall back to
twice the pooled seed std (``stats``; ``RULES_TEXT`` says it in words).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..train.cache import STREAMS
from .labels import CLEAN, Method, family_members, method_label
from .stats import CONFIDENCE, Comparison, Replicate, compare, relative_change, sample_std
from .sweep import Sweep, finite, load_sweeps, replicate_key, sorted_seeds
from .table import Stat, Table, build_table
from .world_check import CAMERA_SHARE, FUSION_GAIN, LAYERS1_KEEP, MISALIGNMENT_LOSS

SIMPLE_STEPS = ("add", "concat", "fc", "conv")
PAPER_STEPS = (*SIMPLE_STEPS, "conv_encdec", "conv_se", "ours")  # the steps a claim ranks
AUGMENTED = "last_epoch_noise"

# Verdict words (sensor checks, then paper claims).
PASS, FAIL, INCONCLUSIVE = "PASS", "FAIL", "INCONCLUSIVE"
REPRODUCED, NOT_REPRODUCED, UNCLEAR = "reproduced", "not reproduced", "inconclusive"
AUG_WORDS = {REPRODUCED: "helps", NOT_REPRODUCED: "hurts", UNCLEAR: "undecided"}

ONE_SEED_TOLERANCE = 0.5
"""Monotonicity slack in mAP points when only one seed exists (no interval to go by)."""
ONE_SEED_CLAIM_MARGIN = 1.0
"""Unpaired cells of one seed each (no seed shared): the margin must reach this many mAP points."""

RULES_TEXT = f"""\
All numbers are mAP in points (percent), mean over the seeds of a cell.

**Comparisons.** Every comparison of two cells that share seeds (at a seed, the fusion models
start from the same pretrained streams) uses the per-seed differences over the shared seeds
(a seed whose two models' records name different streams is not shared: it was retrained elsewhere):
their mean, their std and a {CONFIDENCE:.0%} t-interval (*paired t-interval*), which decides;
beside it the two-sided *exact sign-flip permutation test* over the same differences (its
smallest possible p is 2 / 2^n: 0.25 at 3 seeds, so below 6 seeds it cannot reach 0.05 on its
own). With one shared seed there is no interval and the comparison decides nothing. Only cells
that share no seed are compared *unpaired*: the difference of their means against 2 x their
pooled seed std sqrt((s1² + s2²) / 2), or against {ONE_SEED_CLAIM_MARGIN:g} point when either has
one seed.

**Sensor checks** (the balance of real data the world must show, docs/world.md):

- (a) *fusion helps*: conv_se clean mAP minus lidar_only and minus camera_only (robustness grid,
  corruption none) must each be >= {FUSION_GAIN:g} points **and** decisively positive (the
  comparison's interval above zero), and camera_only must reach {CAMERA_SHARE:g} of lidar_only's
  clean mAP (nuScenes: 0.51). With one seed: INCONCLUSIVE if the margins and the share hold,
  FAIL if not.
- (b) *misalignment hurts*: conv_se loses >= {MISALIGNMENT_LOSS:g} % of its clean mAP (clean
  minus corrupted mean) at rot3 and at trans100 (misalignment grid), each loss decisively
  positive by the paired comparison of clean and corrupted cells, and the loss grows with
  severity: the milder corruption's loss (trans10, rot1) is not decisively larger than the
  severer one's (trans100, rot3), by the paired comparison of the two corrupted cells; with one
  seed, not larger by more than {ONE_SEED_TOLERANCE:g} points.
- (c) *LiDAR degradation hurts LiDAR*: lidar_only at layers1 keeps <= {LAYERS1_KEEP:.0%} of its
  clean mAP, and a fusion model keeps a decisively larger fraction than lidar_only: the paired
  comparison of the per-seed fractions kept, its interval above zero (conv_se and ours are each
  reported; PASS needs at least one of them, INCONCLUSIVE where none is decided either way); with
  one seed, a larger fraction.

A check whose cells are missing is INCONCLUSIVE.

**Paper claims**: each claim is decided by one comparison in its favour (positive) or against
it (negative): *reproduced* when the interval lies above zero, *not reproduced* when it lies
below, *inconclusive at this seed count* otherwise (and always with one seed). Relative drops
are in percent of the clean mAP, compared per seed; for the unpaired one-seed case the
{ONE_SEED_CLAIM_MARGIN:g}-point threshold is converted to the relative scale of the claim's subject
(100 x {ONE_SEED_CLAIM_MARGIN:g} / its clean mAP).

**Evaluation noise**: each cell's {CONFIDENCE:.0%} interval over val samples is a percentile bootstrap
(the val sample keys drawn with replacement, the same draw for every seed of the cell, re-scored
by `fusionlab.eval` from the saved predictions); it is not part of the rules above.
"""


@dataclass
class PooledSweeps:
    """The sweeps of one kind pooled: their rows and one ``Table``, seeds as mean ± std."""

    kind: str
    sweeps: list[Sweep]
    rows: list[dict[str, Any]]
    table: Table | None

    @property
    def seeds(self) -> list[Any]:
        return sorted_seeds(s for sw in self.sweeps for s in sw.seeds)

    def method(self, fusion: str, augment: str = "none") -> Method | None:
        """The row of (fusion, augment), or None if the grid lacks it."""
        return None if self.table is None else self.table.find(fusion, augment)

    def label(self, method: Method) -> str:
        return self.table.label(method) if self.table is not None else method_label(method)

    def stat(self, method: Method | None, corruption: str) -> Stat | None:
        """mAP points of a cell, None when it holds no finished seed."""
        return None if self.table is None else self.table.stat(method, corruption)

    def per_seed(self, method: Method | None, corruption: str, key: str = "mAP",
                 per_replicate: bool = False) -> dict[Replicate, float]:
        """replicate (``replicate_key``: the seed and the streams the model rests on, so that
        ``compare`` pairs only models on the same streams) -> ``key`` (mAP, a band's mAP, ...) in
        points: the first finished job per seed (build_table's duplicate rule), or per replicate."""
        out: dict[Replicate, float] = {}
        taken: set = set()
        for r in self.rows:
            if (r["method"] == method and str(r.get("corruption")) == corruption
                    and r["status"] == "ok" and finite(r.get(key))):
                replicate = replicate_key(r)
                one = replicate if per_replicate else replicate.seed
                if one not in taken:
                    taken.add(one)
                    out[replicate] = 100.0 * float(r[key])
        return out


def _split_rows(sw: Sweep, tags: Callable[[dict[str, Any]], tuple[str, ...]]) -> None:
    """Add ``tags(row)`` (``key=value``) to each row's method, so rows that only pooling sweeps
    tells apart (an ablation's variants, each its own sweep) are separate methods, not duplicate
    seeds; an expected cell takes the tags its sweep's rows of that method share."""
    for r in sw.rows:
        have = {t.split("=", 1)[0] for t in r["method"].tags}
        extra = tuple(t for t in tags(r) if t.split("=", 1)[0] not in have)
        r["method"] = replace(r["method"], tags=r["method"].tags + extra)
    tagged: dict[Method, set[Method]] = {}
    for r in sw.rows:
        tagged.setdefault(replace(r["method"], tags=()), set()).add(r["method"])
    sw.expected = {(next(iter(found)) if len(found := tagged.get(m, set())) == 1 else m, c)
                   for m, c in sw.expected}


def load_grid(kind: str, sweep_dirs: Sequence[str | Path],
              tags: Callable[[dict[str, Any]], tuple[str, ...]] | None = None,
              holds: Callable[[Method, str], bool] | None = None) -> PooledSweeps | None:
    """Pool the sweeps of one kind (None when none given); ``tags`` splits rows into methods
    by what only the pooled sweeps tell apart (``_split_rows``); ``holds(method, corruption)``
    keeps only the cells the grid is about (an ablation pools reference sweeps of other cells).
    The sweeps keep every row: their job counts and times stay whole."""
    if not sweep_dirs:
        return None
    sweeps = load_sweeps(sweep_dirs)
    if tags is not None:
        for sw in sweeps:
            _split_rows(sw, tags)
    held = holds or (lambda method, corruption: True)
    rows = [r for sw in sweeps for r in sw.rows if held(r["method"], str(r.get("corruption")))]
    if not rows:
        return PooledSweeps(kind, sweeps, rows, None)
    expected = {(m, c) for sw in sweeps for m, c in sw.expected if held(m, c)}
    return PooledSweeps(kind, sweeps, rows, build_table(rows, ("mAP", "NDS"), expected=expected))



@dataclass
class Verdict:
    """One check or claim: its verdict word, a one-line summary and the numbers behind it."""

    key: str
    title: str
    verdict: str
    summary: str
    lines: list[str] = field(default_factory=list)


def _missing(grid: PooledSweeps | None, what: str) -> str:
    if grid is None:
        return f"no {what} sweep was given"
    return f"missing in the {what} grid"


def fmt_margin(x: float) -> str:
    return f"{x:+.2f}" if math.isfinite(x) else "n/a"


def check_fusion_helps(rob: PooledSweeps | None) -> Verdict:
    """(a) conv_se clean beats both references by >= FUSION_GAIN points, decisively, and the
    camera reaches CAMERA_SHARE of the LiDAR (nuScenes' balance, docs/world.md)."""
    title = "(a) Fusion helps: conv_se clean mAP vs lidar_only and camera_only"
    if rob is None:
        return Verdict("a", title, INCONCLUSIVE, "no robustness sweep was given")
    fused = rob.stat(rob.method("conv_se"), CLEAN)
    refs = {f: rob.stat(rob.method(f), CLEAN) for f in STREAMS}
    absent = [n for n, s in [("conv_se", fused)] + list(refs.items()) if s is None]
    if absent:
        return Verdict("a", title, INCONCLUSIVE,
                       f"clean cell {', '.join(absent)} {_missing(rob, 'robustness')}")
    lines, ok_margin, ok_noise, one_seed = [], True, True, False
    for name, ref in refs.items():
        c = compare(rob.per_seed(rob.method("conv_se"), CLEAN), rob.per_seed(rob.method(name), CLEAN),
                    math.inf)
        one_seed |= c.n < 2
        ok_noise &= c.side > 0
        ok_margin &= c.margin >= FUSION_GAIN
        lines.append(f"conv_se {fused.text()} − {name} {ref.text()}: {fmt_margin(c.margin)} points "
                     f"(needs >= {FUSION_GAIN:g}); {c.test}")
    lidar, camera = refs["lidar_only"].mean, refs["camera_only"].mean
    share = camera / lidar if lidar else math.nan
    ok_share = share >= CAMERA_SHARE
    lines.append(f"camera_only / lidar_only: {share:.2f} (needs >= {CAMERA_SHARE:g})")
    if not (ok_margin and ok_share):
        verdict = FAIL
    elif one_seed:
        verdict = INCONCLUSIVE
    else:
        verdict = PASS if ok_noise else FAIL
    why = [f"a margin is below {FUSION_GAIN:g} points"] * (not ok_margin) + \
        [f"the camera reaches {share:.2f} of the LiDAR, under {CAMERA_SHARE:g}"] * (not ok_share)
    summary = {PASS: f"both margins >= {FUSION_GAIN:g} points and decisively positive; camera / "
                     f"LiDAR {share:.2f}",
               INCONCLUSIVE: f"both margins >= {FUSION_GAIN:g} points and camera / LiDAR "
                             f"{share:.2f}, but one seed gives no interval",
               FAIL: "; ".join(why) or "a margin is not decisively positive"}[verdict]
    return Verdict("a", title, verdict, summary, lines)


def check_misalignment_hurts(mis: PooledSweeps | None) -> Verdict:
    """(b) conv_se loses >= MISALIGNMENT_LOSS % at rot3 and trans100, decisively; losses grow
    with severity."""
    title = "(b) Misalignment hurts: conv_se mAP loss against its clean mAP"
    if mis is None:
        return Verdict("b", title, INCONCLUSIVE, "no misalignment sweep was given")
    m = mis.method("conv_se")
    need = (CLEAN, "trans10", "trans100", "rot1", "rot3")
    stats = {c: mis.stat(m, c) for c in need}
    absent = [c for c, s in stats.items() if s is None]
    if absent:
        return Verdict("b", title, INCONCLUSIVE,
                       f"conv_se / {', '.join(absent)} {_missing(mis, 'misalignment')}")
    clean = stats[CLEAN]
    loss = {c: clean.mean - stats[c].mean for c in need[1:]}
    rel = {c: 100 * v / clean.mean if clean.mean else math.nan for c, v in loss.items()}
    lines, fails = [f"conv_se clean {clean.text()}"], []
    for c in ("rot3", "trans100"):
        paired = compare(mis.per_seed(m, CLEAN), mis.per_seed(m, c), ONE_SEED_TOLERANCE)
        decided = paired.n < 2 or paired.side > 0  # one seed: no interval to ask for
        ok = rel[c] >= MISALIGNMENT_LOSS and decided
        fails += [] if ok else [f"loss at {c} {rel[c]:.1f} % < {MISALIGNMENT_LOSS:g} %"
                                if rel[c] < MISALIGNMENT_LOSS else f"loss at {c} not decisive"]
        lines.append(f"loss at {c}: {clean.mean:.2f} − {stats[c].mean:.2f} = {loss[c]:.2f} points, "
                     f"{rel[c]:.1f} % of clean (needs >= {MISALIGNMENT_LOSS:g} %, its interval "
                     f"above zero; {paired.test}): {'ok' if ok else 'too small'}")
    for mild, severe in (("trans10", "trans100"), ("rot1", "rot3")):
        # loss(mild) - loss(severe) = mAP(severe) - mAP(mild), seed by seed
        c = compare(mis.per_seed(m, severe), mis.per_seed(m, mild), ONE_SEED_TOLERANCE)
        if c.n < 2:
            ok = loss[mild] <= loss[severe] + ONE_SEED_TOLERANCE
            how = f"{c.test}; tolerance {ONE_SEED_TOLERANCE:g}"
        else:
            ok, how = c.side <= 0, c.test
        fails += [] if ok else [f"loss({mild}) > loss({severe})"]
        lines.append(f"loss({mild}) = {loss[mild]:.2f} vs loss({severe}) = {loss[severe]:.2f}, "
                     f"not decisively larger ({how}): {'ok' if ok else 'violated'}")
    verdict = FAIL if fails else PASS
    summary = "; ".join(fails) if fails else (
        f"loses {rel['rot3']:.1f} % at rot3 and {rel['trans100']:.1f} % at trans100; "
        "losses grow with severity within tolerance")
    return Verdict("b", title, verdict, summary, lines)


def check_lidar_degradation(rob: PooledSweeps | None) -> Verdict:
    """Sensor check (c): lidar_only keeps <= 25 % at layers1, a fusion model keeps decisively more."""
    title = "(c) LiDAR degradation hurts LiDAR: fraction of clean mAP kept at layers1"
    if rob is None:
        return Verdict("c", title, INCONCLUSIVE, "no robustness sweep was given")

    def kept(fusion: str) -> tuple[float, str, dict[Replicate, float]] | None:
        """Mean fraction kept (of the cell means), its line, and the relative change per
        replicate in % (fraction kept − 100, so differences of it are those of the fractions)."""
        m = rob.method(fusion)
        clean, worst = rob.stat(m, CLEAN), rob.stat(m, "layers1")
        if clean is None or worst is None or clean.mean <= 0:
            return None
        frac = worst.mean / clean.mean
        change = relative_change(rob.per_seed(m, CLEAN), rob.per_seed(m, "layers1"))
        return frac, f"{fusion}: {worst.mean:.2f} / {clean.mean:.2f} = {frac:.1%} kept", change

    lidar = kept("lidar_only")
    if lidar is None:
        return Verdict("c", title, INCONCLUSIVE,
                       f"lidar_only clean or layers1 {_missing(rob, 'robustness')}")
    lines = [lidar[1] + f" (needs <= {LAYERS1_KEEP:.0%}): "
             + ("ok" if lidar[0] <= LAYERS1_KEEP else "too much")]
    sides: dict[str, int] = {}
    for fusion in ("conv_se", "ours"):
        k = kept(fusion)
        if k is None:
            lines.append(f"{fusion}: clean or layers1 {_missing(rob, 'robustness')}")
            continue
        # points of % kept, fusion − lidar_only; one seed: the fractions as they are
        c = compare(k[2], lidar[2], 0.0)
        side = sides[fusion] = c.side if c.n >= 2 else (1 if k[0] > lidar[0] else -1)
        word = {1: "> lidar_only", -1: "<= lidar_only", 0: "not decisively more than lidar_only"}
        lines.append(f"{k[1]} {word[side]} (fraction kept, points of %: {c.test})")
    if lidar[0] > LAYERS1_KEEP:
        verdict, summary = FAIL, f"lidar_only keeps {lidar[0]:.1%} > {LAYERS1_KEEP:.0%}"
    elif better := [f for f, side in sides.items() if side > 0]:
        verdict, summary = PASS, (f"lidar_only keeps {lidar[0]:.1%}; "
                                  f"{' and '.join(better)} keep more")
    elif sides and all(side < 0 for side in sides.values()):
        verdict, summary = FAIL, "no fusion model keeps more than lidar_only"
    elif sides:
        verdict, summary = INCONCLUSIVE, "no fusion model keeps decisively more than lidar_only"
    else:
        verdict, summary = INCONCLUSIVE, "no fusion model has clean and layers1 cells"
    return Verdict("c", title, verdict, summary, lines)


def sensor_checks(mis: PooledSweeps | None, rob: PooledSweeps | None) -> list[Verdict]:
    """The sensor checks (a)-(c)."""
    return [check_fusion_helps(rob), check_misalignment_hurts(mis), check_lidar_degradation(rob)]


def decide(c: Comparison) -> str:
    """The stated rule: the comparison's side of zero, inconclusive when it has none."""
    return {1: REPRODUCED, -1: NOT_REPRODUCED}.get(c.side, UNCLEAR)


def _steps(grid: PooledSweeps, augment: str = "none") -> list[Method]:
    """Fusion-step methods of a grid (single-sensor references left out) with that augment."""
    if grid.table is None:
        return []
    return [m for m in grid.table.methods if m.augment == augment and not m.single_sensor]


def _over_shared(c: Comparison, *cells: Stat) -> str:
    """Words for a margin that is not the difference of the shown means: the comparison pairs
    only the seeds both cells hold, and the means are each over its own seeds."""
    if c.paired and any(s.n != c.n for s in cells):
        return f" over the {c.n} shared seed{'s' * (c.n != 1)}"
    return ""


def _rank_claim(grid: PooledSweeps | None, key: str, title: str, subject: str, pool: Sequence[str] | None,
                highest: bool) -> Verdict:
    """``subject`` has the highest (or lowest) clean mAP among ``pool`` (None: all steps)."""
    if grid is None or grid.table is None:
        return Verdict(key, title, UNCLEAR, "no misalignment sweep was given" if grid is None
                       else "the misalignment sweep holds no jobs")
    methods = _steps(grid) if pool is None else [grid.method(f) for f in pool]
    stats = {m: grid.stat(m, CLEAN) for m in methods if m is not None}
    target = grid.method(subject)
    lines = [f"{grid.label(m)}: {s.text() if s else 'missing'}" for m, s in stats.items()]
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
    mine, theirs = grid.per_seed(target, CLEAN), grid.per_seed(rival, CLEAN)
    c = compare(mine, theirs, ONE_SEED_CLAIM_MARGIN) if highest else \
        compare(theirs, mine, ONE_SEED_CLAIM_MARGIN)
    verdict = decide(c)
    summary = (f"margin {fmt_margin(c.margin)} points{_over_shared(c, me, rivals[rival])}: "
               f"{subject} {me.mean:.2f} vs "
               f"{'next best' if highest else 'next worst'} {grid.label(rival)} {rivals[rival].mean:.2f}; "
               f"{c.test}")
    if absent:
        summary += f"; not in the grid: {', '.join(absent)}"
        if verdict == REPRODUCED:
            verdict = UNCLEAR  # an absent rival could still beat it
    return Verdict(key, title, verdict, summary, lines)


def claim_conv_se_best_clean(mis: PooledSweeps | None) -> Verdict:
    return _rank_claim(mis, "clean", "conv_se is the best fusion step on clean data",
                       "conv_se", None, highest=True)


def claim_concat_worst(mis: PooledSweeps | None) -> Verdict:
    return _rank_claim(mis, "concat", "Concatenation is the worst of the simple steps "
                       f"({', '.join(SIMPLE_STEPS)}) on clean data", "concat", SIMPLE_STEPS,
                       highest=False)


def misalignment_drop(mis: PooledSweeps, method: Method) -> float:
    """The method's mean relative mAP drop, in % of its clean mAP, over the misalignment family's
    corruptions (the paper's robustness measure); NaN when clean or any of them is missing."""
    deltas = [mis.table.delta(method, c) for c in family_members("misalignment")]
    return -sum(deltas) / len(deltas) if deltas and all(math.isfinite(d) for d in deltas) else math.nan


def claim_ours_most_robust(mis: PooledSweeps | None) -> Verdict:
    """Smallest mean relative mAP drop over the 5 misalignment corruptions, non-augmented."""
    title = "ours is the most robust to misalignment (smallest mean relative mAP drop)"
    if mis is None or mis.table is None:
        return Verdict("robust", title, UNCLEAR, "no misalignment sweep was given" if mis is None
                       else "the misalignment sweep holds no jobs")
    corrs = family_members("misalignment")
    drops: dict[str, float] = {}
    per_seed: dict[Method, dict[Replicate, float]] = {}
    lines, skipped = [], []
    for m in _steps(mis):
        drop = misalignment_drop(mis, m)
        if not math.isfinite(drop):
            skipped.append(mis.label(m))
            lines.append(f"{mis.label(m)}: left out (clean or a misalignment cell missing)")
            continue
        drops[m] = drop
        per = {}
        for rep, c0 in mis.per_seed(m, CLEAN).items():
            vals = [mis.per_seed(m, c).get(rep) for c in corrs]
            if c0 > 0 and all(v is not None for v in vals):
                per[rep] = 100.0 * sum((c0 - v) / c0 for v in vals) / len(vals)
        per_seed[m] = per
        lines.append(f"{mis.label(m)}: mean drop {drops[m]:.2f} %"
                     + (f" (per-seed std {sample_std(list(per.values())):.2f}, n={len(per)})"
                        if len(per) > 1 else f" (n={len(per)})"))
    target = mis.method("ours")
    if target not in drops:
        return Verdict("robust", title, UNCLEAR, "ours lacks clean or misalignment cells", lines)
    rivals = {m: d for m, d in drops.items() if m != target}
    if not rivals:
        return Verdict("robust", title, UNCLEAR, "no other step to compare with", lines)
    rival = min(rivals, key=rivals.get)
    clean_ours = mis.stat(target, CLEAN).mean
    one_seed_thr = 100.0 * ONE_SEED_CLAIM_MARGIN / clean_ours if clean_ours > 0 else math.inf
    c = compare(per_seed[rival], per_seed[target], one_seed_thr)
    verdict = decide(c)
    summary = (f"margin {fmt_margin(c.margin)} points of relative drop: ours drops "
               f"{drops[target]:.2f} % of its clean mAP, "
               f"the least-dropping other step {mis.label(rival)} {rivals[rival]:.2f} %; {c.test}")
    if skipped and verdict == REPRODUCED:
        verdict = UNCLEAR
        summary += f"; left out: {', '.join(skipped)}"
    return Verdict("robust", title, verdict, summary, lines)


def _clean_over_grids(grids: Sequence[PooledSweeps], augment: str) -> dict[Replicate, float]:
    """ours (with ``augment``) clean mAP per seed over every grid that holds it, each seed once:
    both grids evaluate the same models on the same clean val split, so a seed one grid lacks
    still counts."""
    out: dict[Replicate, float] = {}
    for grid in grids:
        for replicate, value in grid.per_seed(grid.method("ours", augment), CLEAN).items():
            if all(r.seed != replicate.seed for r in out):
                out[replicate] = value
    return out


def claim_augmentation_helps(mis: PooledSweeps | None, rob: PooledSweeps | None) -> Verdict:
    """ours + aug >= ours in every corruption column of both grids; the clean column once, over
    the seeds of both (they evaluate the same models on the same clean val split)."""
    title = "Last-epoch augmentation helps in every setting (ours + aug vs ours, every column)"
    lines: list[str] = []
    decided: list[str] = []
    worst: tuple[float, str] | None = None
    gaps = []
    clean_judged = False
    holding = [g for g in (mis, rob) if g is not None and g.table is not None
               and g.method("ours") is not None and g.method("ours", AUGMENTED) is not None]
    clean = {AUGMENTED: _clean_over_grids(holding, AUGMENTED), "none": _clean_over_grids(holding, "none")}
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
            if c == CLEAN and clean_judged:
                lines.append(f"{name} / {c}: the clean column, judged once above")
                continue
            where = name
            if c == CLEAN:
                clean_judged = True
                where = " + ".join(g.kind for g in holding)
                a, b = Stat.of(clean[AUGMENTED].values()), Stat.of(clean["none"].values())
                comp = compare(clean[AUGMENTED], clean["none"], ONE_SEED_CLAIM_MARGIN)
            else:
                comp = compare(grid.per_seed(aug, c), grid.per_seed(plain, c), ONE_SEED_CLAIM_MARGIN)
            diff = comp.margin  # over the shared seeds where there are any, as the verdict
            verdict = decide(comp)
            decided.append(verdict)
            if worst is None or diff < worst[0]:
                worst = (diff, f"{where}/{c}")
            shared = _over_shared(comp, a, b)
            means = (f"ours + aug {a.text()}, ours {b.text()}: difference" if shared
                     else f"ours + aug {a.mean:.2f} − ours {b.mean:.2f} =")
            lines.append(f"{where} / {c}: {means} {fmt_margin(diff)}{shared}: "
                         f"{AUG_WORDS[verdict]} ({comp.test})")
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
               f"{counts[NOT_REPRODUCED]} hurt, {counts[UNCLEAR]} undecided; "
               f"smallest gain {fmt_margin(worst[0])} points at {worst[1]}")
    if gaps:
        summary += f"; not judged: {', '.join(gaps)}"
    return Verdict("aug", title, verdict, summary, lines)


def paper_claims(mis: PooledSweeps | None, rob: PooledSweeps | None) -> list[Verdict]:
    """The paper's four findings, each with its verdict at this seed count."""
    return [claim_conv_se_best_clean(mis), claim_ours_most_robust(mis),
            claim_augmentation_helps(mis, rob), claim_concat_worst(mis)]
