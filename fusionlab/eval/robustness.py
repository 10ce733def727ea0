"""Robustness scores of a corruption suite: MultiCorrupt's RA / mRA and RRA / mRRA, Robo3D's
CE / mCE and RR / mRR. Pure functions of metric values (NDS or mAP, as fractions), so the
analysis package can call them on whatever it read from the job records.

Notation: ``M[c][s]`` is the metric of a model under family c at severity s, ``M_clean`` its
clean metric, ``B`` the baseline model's (default ``conv_se``, the paper's baseline).

- RA_{c,s} = M_{c,s} / M_clean; RA_c = mean_s RA_{c,s}; mRA = mean_c RA_c      (MultiCorrupt)
- RRA_c = sum_s M_{c,s} / sum_s B_{c,s} - 1; mRRA = mean_c RRA_c               (MultiCorrupt)
- CE_c = sum_s (1 - M_{c,s}) / sum_s (1 - B_{c,s}); mCE = mean_c CE_c          (Robo3D)
- RR_c = sum_s M_{c,s} / (S M_clean) with S severities; mRR = mean_c RR_c       (Robo3D)

Robo3D reports CE and RR in percent; these functions return fractions. An undefined ratio
(a zero denominator) is NaN, never an error, so one broken cell does not hide the others.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np

CLEAN = "clean"
DEFAULT_BASELINE = "conv_se"
FAMILY_SCORES = ("RA", "RRA", "CE", "RR")
MEAN_SCORES = {"RA": "mRA", "RRA": "mRRA", "CE": "mCE", "RR": "mRR"}


def _ratio(num: float, den: float) -> float:
    return float(num) / float(den) if den != 0 and math.isfinite(den) else math.nan


def resilience(m: float, clean: float) -> float:
    """RA_{c,s} = M_{c,s} / M_clean."""
    return _ratio(m, clean)


def resilience_family(m: Sequence[float], clean: float) -> float:
    """RA_c: the mean over severities of RA_{c,s}."""
    return float(np.mean([resilience(v, clean) for v in m])) if len(m) else math.nan


def relative_resilience(m: Sequence[float], base: Sequence[float]) -> float:
    """RRA_c = sum_s M_{c,s} / sum_s B_{c,s} - 1 (0: as robust as the baseline)."""
    return _ratio(sum(m), sum(base)) - 1.0


def corruption_error(m: Sequence[float], base: Sequence[float]) -> float:
    """CE_c = sum_s (1 - M_{c,s}) / sum_s (1 - B_{c,s}) (below 1: fewer errors than the baseline)."""
    return _ratio(sum(1.0 - v for v in m), sum(1.0 - v for v in base))


def resilience_rate(m: Sequence[float], clean: float) -> float:
    """RR_c = sum_s M_{c,s} / (S M_clean), S the number of severities."""
    return _ratio(sum(m), len(m) * clean) if len(m) else math.nan


def family_scores(m: Sequence[float], clean: float, base: Sequence[float] | None) -> dict[str, float]:
    """RA, RRA, CE and RR of one family (``m`` and ``base`` in severity order; ``base`` None:
    no baseline, RRA and CE are NaN)."""
    if base is not None and len(base) != len(m):
        raise ValueError(f"baseline has {len(base)} severities, the model {len(m)}")
    no_base = base is None
    return {"RA": resilience_family(m, clean),
            "RRA": math.nan if no_base else relative_resilience(m, base),
            "CE": math.nan if no_base else corruption_error(m, base),
            "RR": resilience_rate(m, clean)}


def model_scores(m: Mapping[str, Sequence[float]], clean: float,
                 base: Mapping[str, Sequence[float]] | None) -> dict[str, dict[str, float]]:
    """Per family (``m``: family -> values by severity) the family scores, and under ``"mean"``
    mRA, mRRA, mCE and mRR, the means over the families."""
    out = {c: family_scores(v, clean, None if base is None else base.get(c)) for c, v in m.items()}
    out["mean"] = {MEAN_SCORES[k]: float(np.mean([out[c][k] for c in m])) if m else math.nan
                   for k in FAMILY_SCORES}
    return out


def _grid(rows: Iterable[Mapping]) -> dict:
    """(method, seed) -> {"clean": value, family: {severity: value}} from flat rows."""
    grid: dict = {}
    for r in rows:
        cell = grid.setdefault((r["method"], r.get("seed")), {})
        fam, value = str(r["family"]), float(r["value"])
        if fam == CLEAN:
            cell[CLEAN] = value
        else:
            sev = cell.setdefault(fam, {})
            if int(r["severity"]) in sev:
                raise ValueError(f"two values for {r['method']} / {fam} severity {r['severity']} "
                                 f"(seed {r.get('seed')})")
            sev[int(r["severity"])] = value
    return grid


def _by_severity(cell: dict) -> dict[str, list[float]]:
    return {f: [v[s] for s in sorted(v)] for f, v in cell.items() if f != CLEAN}


def _mean_std(per_seed: Mapping) -> dict:
    """Mean, sample standard deviation (ddof 1; 0 for one seed) and count of the finite values,
    and those values by seed (what a paired comparison of two methods needs)."""
    seeds = {s: float(x) for s, x in per_seed.items() if math.isfinite(x)}
    v = list(seeds.values())
    if not v:
        return {"mean": math.nan, "std": math.nan, "n": 0, "seeds": {}}
    return {"mean": float(np.mean(v)), "std": float(np.std(v, ddof=1)) if len(v) > 1 else 0.0,
            "n": len(v), "seeds": seeds}


def robustness_scores(rows: Iterable[Mapping], baseline: str = DEFAULT_BASELINE,
                      pairs: Callable[[Any, Any], bool] | None = None) -> dict:
    """Scores per method and family, mean +- std over seeds, from flat rows
    ``{"method", "seed", "family", "severity", "value"}`` (family ``"clean"`` for the clean run).

    Each seed's scores use that seed's clean value and, for RRA and CE, the baseline's values of
    the same seed where it has them (the equal seed key, else one that ``pairs(seed, key)``
    accepts: the analysis pairs a seed only on the same streams), else the baseline's seed-mean
    per severity.
    Returns ``{method: {family | "mean": {score: {"mean", "std", "n", "seeds"}}}}``, ``seeds``
    mapping each seed to its finite value.
    """
    grid = _grid(rows)
    base_runs = [_by_severity(c) for (m, _), c in grid.items() if m == baseline]
    base_mean = None
    if base_runs:
        fams = set.intersection(*(set(b) for b in base_runs))
        base_mean = {f: list(np.mean([b[f] for b in base_runs], axis=0)) for f in fams}
    per_method: dict[str, dict[Any, dict]] = {}
    for (method, seed), cell in grid.items():
        if CLEAN not in cell:
            raise ValueError(f"{method} (seed {seed}) has no clean value")
        own_base = grid.get((baseline, seed))
        if own_base is None and pairs is not None:
            own_base = next((c for (m, k), c in grid.items() if m == baseline and pairs(seed, k)), None)
        base = _by_severity(own_base) if own_base is not None else base_mean
        per_method.setdefault(method, {})[seed] = model_scores(_by_severity(cell), cell[CLEAN], base)
    out = {}
    for method, runs in per_method.items():
        first = next(iter(runs.values()))
        out[method] = {fam: {k: _mean_std({s: r[fam][k] for s, r in runs.items() if fam in r})
                             for k in first[fam]} for fam in first}
    return out


def robustness_by_metric(rows: Iterable[Mapping], metrics: Sequence[str] = ("NDS", "mAP"),
                         baseline: str = DEFAULT_BASELINE,
                         pairs: Callable[[Any, Any], bool] | None = None) -> dict:
    """``{metric: robustness_scores(...)}`` from rows holding each metric under its own key
    (``{"method", "seed", "family", "severity", "NDS": ..., "mAP": ...}``)."""
    rows = list(rows)
    return {m: robustness_scores([{**r, "value": r[m]} for r in rows], baseline, pairs) for m in metrics}
