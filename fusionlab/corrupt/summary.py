"""What the corruption actually did to an evaluation set, for metrics.json.

Clean samples carry no record, so a clean run (or a corruption that silently did nothing)
summarises to zero translation and rotation and a kept fraction of one.
"""

from __future__ import annotations

import numpy as np


def _fraction(applied: dict) -> float:
    """Fraction of this sample's points that survived all LiDAR corruptions."""
    first = applied.get("beams") or applied.get("points")
    last = applied.get("points") or applied.get("beams")
    if first is None:
        return 1.0
    return last["n_out"] / first["n_in"] if first["n_in"] else 1.0


def summarize_applied(applied_dicts: list[dict]) -> dict:
    """Aggregate ``Sample.applied`` dicts of an evaluation run.

    Means are over every drawn camera (translation norm in metres in the camera frame, rotation
    angle in degrees) and over samples (fraction of points kept, beams then points). ``rings_kept``
    is the union of distinct ring-column values left by beam removal (None when none ran).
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
    }
