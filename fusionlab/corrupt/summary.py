"""What the corruption actually did to an evaluation set, for metrics.json.

Clean samples carry no record, so a clean run (or a corruption that silently did nothing)
summarises to zero translation and rotation and a kept fraction of one.
"""

from __future__ import annotations

import numpy as np

PRESET_PARTS = ("misalign", "beams", "points")


def _fraction(applied: dict) -> float:
    """Fraction of this sample's points that survived all LiDAR corruptions (records with point
    counts, in the order they were applied)."""
    counted = [r for r in applied.values() if isinstance(r, dict) and "n_in" in r and "n_out" in r]
    if not counted:
        return 1.0
    return counted[-1]["n_out"] / counted[0]["n_in"] if counted[0]["n_in"] else 1.0


def _effects(applied_dicts: list[dict]) -> dict:
    """Per family: the mean over samples of every number it recorded (a list counts by its
    length, as ``<name>_count``), so a family that did nothing shows zeros, and the distinct
    values of every text it recorded (``<name>_values``, e.g. fog's camera model)."""
    values: dict[str, dict[str, list[float]]] = {}
    texts: dict[str, dict[str, set[str]]] = {}
    for applied in applied_dicts:
        for name, rec in applied.items():
            if name in PRESET_PARTS or not isinstance(rec, dict):
                continue
            fam, words = values.setdefault(name, {}), texts.setdefault(name, {})
            for k, v in rec.items():
                if isinstance(v, str):
                    words.setdefault(k, set()).add(v)
                elif isinstance(v, (int, float, list)) and not isinstance(v, bool):
                    k, v = (f"{k}_count", len(v)) if isinstance(v, list) else (k, v)
                    fam.setdefault(k, []).append(float(v))
    return {name: {"samples": max((len(v) for v in fam.values()), default=0),
                   **{f"{k}_mean": float(np.mean(v)) for k, v in fam.items()},
                   **{f"{k}_values": sorted(v) for k, v in texts[name].items()}}
            for name, fam in values.items()}


def summarize_applied(applied_dicts: list[dict]) -> dict:
    """Aggregate ``Sample.applied`` dicts of an evaluation run.

    Means are over every drawn camera (translation norm in metres in the camera frame, rotation
    angle in degrees) and over samples (fraction of points kept, beams then points). ``rings_kept``
    is the union of distinct ring-column values left by beam removal (None when none ran).
    ``effects`` holds, per corruption family, the mean of each number its records hold (points
    removed and added, false returns, cameras dropped, frames replaced, intensity or brightness
    change); see :func:`_effects`.
    """
    norms: list[float] = []
    rots: list[float] = []
    fractions: list[float] = []
    rings: set[int] = set()
    ran_beams = False
    n_mis = 0
    for applied in applied_dicts:
        mis = applied.get("misalign")
        if mis is not None:
            n_mis += 1
            norms.extend(mis["trans_norm_m"])
            rots.extend(mis["rot_deg"])
        fractions.append(_fraction(applied))
        if applied.get("beams") is not None:
            ran_beams = True
            rings.update(applied["beams"]["rings_kept"])

    def mean(v):
        return float(np.mean(v)) if v else 0.0

    return {
        "num_samples": len(applied_dicts),
        "misaligned_samples": n_mis,
        "trans_norm_mean_m": mean(norms),
        "trans_norm_max_m": float(max(norms)) if norms else 0.0,
        "rot_deg_mean": mean(rots),
        "rot_deg_max": float(max(rots)) if rots else 0.0,
        "points_fraction_kept_mean": mean(fractions) if fractions else 1.0,
        "rings_kept": sorted(rings) if ran_beams else None,
        "num_rings_kept": len(rings) if ran_beams else None,
        "effects": _effects(applied_dicts),
    }
