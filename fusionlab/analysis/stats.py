"""The analysis's one statistics module: seed statistics, paired and unpaired comparisons, and the
bootstrap over val samples.

Methods that share seeds share pretrained streams, so much of their seed noise is common: they are
compared by their per-seed differences. A seed pairs two models unless their records name
different weights for a stream both rest on (``Replicate``: the same seed retrained on another
host is another replicate). Only cells that share no pair fall back to the unpaired rule (twice
the pooled between-seed std). Evaluation noise is a bootstrap over the val samples of
the saved predictions, re-scored by the project's own evaluator: a resample is the count of each
sample's draws, and the score takes all the resamples' counts at once (``WeightedScore``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

CONFIDENCE = 0.95
EXACT_SIGN_FLIP_MAX = 20
"""Up to this many seeds the sign-flip test enumerates all 2^n flips; above, 2^16 seeded draws."""


def sample_std(values: Sequence[float]) -> float:
    """ddof 1; 0 for fewer than two values."""
    if len(values) < 2:
        return 0.0
    mu = sum(values) / len(values)
    return math.sqrt(sum((v - mu) ** 2 for v in values) / (len(values) - 1))


def relative_change(clean: Mapping[Any, float], hit: Mapping[Any, float]) -> dict[Any, float]:
    """seed (or replicate) -> (hit − clean) / clean in %, for the keys both hold with clean > 0:
    the per-seed relative mAP change that drops, fractions kept and Table III are made of."""
    return {k: 100.0 * (hit[k] - clean[k]) / clean[k] for k in clean if k in hit and clean[k] > 0}


def pooled_std(*stds: float) -> float:
    """sqrt(mean of variances): the noise of an unpaired comparison between cells."""
    return math.sqrt(sum(s * s for s in stds) / len(stds)) if stds else 0.0


def _t_central(t: float, df: int) -> float:
    """P(|T| < t) for Student's t with integer ``df`` (Abramowitz & Stegun 26.7.3-4, exact sums)."""
    theta = math.atan(t / math.sqrt(df))
    c2, s = math.cos(theta) ** 2, math.sin(theta)
    if df % 2 == 0:
        term = total = 1.0
        for k in range(1, df // 2):
            term *= c2 * (2 * k - 1) / (2 * k)
            total += term
        return s * total
    if df == 1:
        return 2 * theta / math.pi
    term = total = 1.0
    for k in range(1, (df - 1) // 2):
        term *= c2 * (2 * k) / (2 * k + 1)
        total += term
    return 2 / math.pi * (theta + s * math.cos(theta) * total)


def t_quantile(confidence: float, df: int) -> float:
    """The two-sided critical value: P(|T| < t) = confidence (bisection; no scipy needed)."""
    if df < 1:
        raise ValueError(f"t_quantile needs df >= 1, got {df}")
    lo, hi = 0.0, 1.0
    while _t_central(hi, df) < confidence:
        hi *= 2
    for _ in range(200):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if _t_central(mid, df) < confidence else (lo, mid)
    return (lo + hi) / 2


def sign_flip_p(diffs: Sequence[float], seed: int = 0) -> float:
    """Two-sided p of the sign-flip permutation test of mean(diffs) = 0: the share of sign
    patterns whose |mean| reaches the observed one (exact: all 2^n patterns, the observed included).

    Its smallest possible value is 2 / 2^n (0.25 at 3 seeds), so few seeds cannot reach 0.05.
    """
    d = np.asarray(diffs, dtype=np.float64)
    n = len(d)
    if n == 0:
        return math.nan
    if n <= EXACT_SIGN_FLIP_MAX:
        signs = ((np.arange(2 ** n)[:, None] >> np.arange(n)) & 1) * 2 - 1
    else:
        signs = np.random.default_rng(seed).choice([-1, 1], size=(2 ** 16, n))
    observed = abs(d.mean())
    means = np.abs(signs @ d) / n
    return float(np.mean(means >= observed - 1e-12 * max(1.0, observed)))


@dataclass(frozen=True)
class Replicate:
    """A seed and the weights of the pretrained streams its model rests on (stream -> SHA-256,
    from metrics.json ``lineage``; empty where the record names none or the model has no
    streams). The key of a per-seed value: equal keys are the same replicate."""

    seed: Any
    streams: tuple[tuple[str, str], ...] = ()

    def pairs_with(self, other: Replicate) -> bool:
        """Same seed, and the same weights for every stream both name (what is not named is
        taken to agree: records from before lineage paired by seed alone)."""
        theirs = dict(other.streams)
        return self.seed == other.seed and all(theirs.get(k, sha) == sha for k, sha in self.streams)

    def __str__(self) -> str:
        return str(self.seed)


def _replicate(key: Any) -> Replicate:
    return key if isinstance(key, Replicate) else Replicate(key)


def pairs(a: Sequence[Any], b: Sequence[Any]) -> list[tuple[Any, Any]]:
    """Keys of ``a`` and ``b`` (seeds or ``Replicate``) matched one to one: equal keys first, then
    any key of the same seed whose streams agree (``Replicate.pairs_with``), in order."""
    out, todo, left = [], list(a), list(b)
    for match in (lambda x, y: x == y, lambda x, y: _replicate(x).pairs_with(_replicate(y))):
        for ka in list(todo):
            kb = next((k for k in left if match(ka, k)), None)
            if kb is not None:
                out.append((ka, kb))
                todo.remove(ka)
                left.remove(kb)
    return out


@dataclass(frozen=True)
class Interval:
    low: float
    high: float

    @property
    def side(self) -> int:
        """+1 above zero, -1 below, 0 when it holds zero."""
        return 1 if self.low > 0 else -1 if self.high < 0 else 0

    def text(self, signed: bool = True) -> str:
        f = "{:+.2f}" if signed else "{:.2f}"
        return f"[{f.format(self.low)}, {f.format(self.high)}]"


@dataclass(frozen=True)
class Comparison:
    """a − b, decided by one named test: ``side`` +1 (a decisively larger), -1, or 0 (undecided)."""

    margin: float
    side: int
    n: int
    """Seeds behind it: the shared seeds (paired), else the smaller cell's count."""
    paired: bool
    test: str
    """The test and its numbers, in words (what a verdict shows)."""
    interval: Interval | None = None
    p_sign_flip: float | None = None


def paired(diffs: Sequence[float], confidence: float = CONFIDENCE, seeds: int | None = None) -> Comparison:
    """The paired comparison of per-seed differences: their mean and std, a t-interval (n >= 2,
    which decides) and the exact sign-flip p beside it; one seed has no interval and decides nothing.
    ``seeds``: how many distinct seeds the pairs come from, where fewer than the pairs (a seed
    retrained on other streams is a second pair of it): the text then counts replicates."""
    d = [float(x) for x in diffs]
    n = len(d)
    if n == 0:
        return Comparison(math.nan, 0, 0, True, "paired: no shared seed")
    mean = sum(d) / n
    if n == 1:
        return Comparison(mean, 0, 1, True, f"paired, one seed: no interval (difference {mean:+.2f})")
    std = sample_std(d)
    half = t_quantile(confidence, n - 1) * std / math.sqrt(n)
    interval = Interval(mean - half, mean + half)
    p = sign_flip_p(d)
    floor = 2.0 / 2 ** n
    unit = "seeds" if seeds is None or seeds >= n else "replicates"
    over = f"{n} {unit}" + (f" of {seeds} seed{'s' * (seeds != 1)}" if unit == "replicates" else "")
    test = (f"paired over {over}: mean difference {mean:+.2f}, std {std:.2f}, "
            f"{confidence:.0%} t-interval {interval.text()}; exact sign-flip test p = {p:.3g}"
            + (f" (smallest possible with {n} {unit}: {floor:.3g})" if floor > 1 - confidence else ""))
    return Comparison(mean, interval.side, n, True, test, interval, p)


def unpaired(a: Sequence[float], b: Sequence[float], one_seed_threshold: float,
             why: str = "no shared seed") -> Comparison:
    """Cells without a shared seed: mean(a) − mean(b) against 2 x their pooled seed std, or against
    ``one_seed_threshold`` when either has a single seed."""
    if not a or not b:
        return Comparison(math.nan, 0, 0, False, "a cell is empty")
    margin = sum(a) / len(a) - sum(b) / len(b)
    n = min(len(a), len(b))
    if n < 2:
        thr, how = one_seed_threshold, "one seed"
    else:
        thr, how = 2 * pooled_std(sample_std(a), sample_std(b)), f"2 x pooled seed std, n={n}"
    side = 0 if not math.isfinite(margin) or abs(margin) < thr else (1 if margin > 0 else -1)
    return Comparison(margin, side, n, False, f"unpaired ({why}): threshold {thr:.2f} ({how})")


def compare(a: Mapping[Any, float], b: Mapping[Any, float], one_seed_threshold: float,
            confidence: float = CONFIDENCE) -> Comparison:
    """a − b from seed (or ``Replicate``) -> value maps: paired over the pairs (``pairs``) when
    there are any, unpaired otherwise (the only case the pooled-std rule is left for)."""
    matched = pairs(list(a), list(b))
    if matched:
        return paired([a[ka] - b[kb] for ka, kb in matched], confidence,
                      seeds=len({_replicate(ka).seed for ka, _ in matched}))
    shared = {_replicate(k).seed for k in a} & {_replicate(k).seed for k in b}
    return unpaired(list(a.values()), list(b.values()), one_seed_threshold,
                    "seeds shared only on other streams" if shared else "no shared seed")


# ------------------------------------------------------------------------------------------------
# evaluation noise


@dataclass(frozen=True)
class Bootstrap:
    """A percentile bootstrap over val samples: the statistic on the samples as they are, and its
    interval over ``resamples`` draws of ``samples`` keys with replacement."""

    value: float
    interval: Interval
    resamples: int
    samples: int

    @property
    def half_width(self) -> float:
        return (self.interval.high - self.interval.low) / 2


WeightedScore = Callable[[Mapping, Mapping, np.ndarray], np.ndarray]
"""score(gt, pred, weights) -> one value per row of ``weights`` (R, n_samples): the statistic of the
val set in which sample j (``gt``'s key order) counts ``weights[r, j]`` times, e.g.
``fusionlab.eval.nuscenes.weighted_mAP``; one evaluation of R resamples instead of R evaluations."""


def resample(boxes: Mapping[str, Any], keys: Sequence[str], picks: np.ndarray) -> dict[str, Any]:
    """``boxes`` at the drawn keys; a key drawn twice becomes two samples (``key#i`` suffixes):
    the val set that one row of ``draw_weights`` counts."""
    return {f"{keys[j]}#{i}": boxes[keys[j]] for i, j in enumerate(picks)}


def draw_weights(n: int, resamples: int = 1000, seed: int = 0) -> np.ndarray:
    """(resamples, n) draw counts of n sample keys with replacement: row r counts the picks
    ``rng.integers(0, n, n)`` of the r-th call on ``default_rng(seed)``, so the draws are those of
    picking one resample at a time."""
    rng = np.random.default_rng(seed)
    out = np.empty((resamples, n), np.int64)
    for r in range(resamples):
        out[r] = np.bincount(rng.integers(0, n, n), minlength=n)
    return out


def bootstrap_draws(gt: Mapping, pred: Mapping, score: WeightedScore, resamples: int = 1000,
                    seed: int = 0) -> np.ndarray:
    """``score`` on ``resamples`` draws of the val sample keys with replacement. The draws depend
    only on ``seed`` and the sorted keys, so the jobs of a cell (same val split) get the same ones
    and can be computed, and cached, one job at a time."""
    keys = sorted(gt)
    if sorted(pred) != keys:
        raise ValueError("bootstrap: gt and pred hold different sample keys")
    weights = draw_weights(len(keys), resamples, seed)
    return np.asarray(score({k: gt[k] for k in keys}, {k: pred[k] for k in keys}, weights),
                      dtype=np.float64).reshape(resamples)


def score_once(gt: Mapping, pred: Mapping, score: WeightedScore) -> float:
    """A ``WeightedScore`` on the val set as it is (every sample once)."""
    keys = sorted(gt)
    return float(np.asarray(score({k: gt[k] for k in keys}, {k: pred[k] for k in keys},
                                  np.ones((1, len(keys)), np.int64))).reshape(1)[0])


def bootstrap_interval(values: Sequence[float], draws: Sequence[np.ndarray], samples: int,
                       confidence: float = CONFIDENCE) -> Bootstrap:
    """The percentile interval of the mean over jobs (``values`` as scored, ``draws`` per job)."""
    mean = np.mean(np.stack([np.asarray(d, dtype=np.float64) for d in draws]), axis=0)
    alpha = (1 - confidence) / 2
    low, high = np.quantile(mean, [alpha, 1 - alpha])
    return Bootstrap(float(np.mean(values)), Interval(float(low), float(high)), len(mean), samples)


def bootstrap(jobs: Sequence[tuple[Mapping, Mapping]], score: WeightedScore,
              resamples: int = 1000, seed: int = 0, confidence: float = CONFIDENCE) -> Bootstrap:
    """Percentile bootstrap of the mean of ``score(gt, pred)`` over ``jobs`` (the seeds of a cell):
    each draw picks the same val samples for every job, so the interval is the evaluation noise of
    the cell's mean. Deterministic for a given ``seed``."""
    if not jobs:
        raise ValueError("bootstrap needs at least one (gt, pred) pair")
    keys = sorted(jobs[0][0])
    if any(sorted(gt) != keys for gt, _ in jobs):
        raise ValueError("bootstrap: the jobs of a cell must hold the same val sample keys")
    return bootstrap_interval([score_once(gt, pred, score) for gt, pred in jobs],
                              [bootstrap_draws(gt, pred, score, resamples, seed) for gt, pred in jobs],
                              len(keys), confidence)
