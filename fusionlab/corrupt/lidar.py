"""LiDAR corruptions: beam (layer) removal and random point reduction, per sweep.

Both act on every ``Sweep`` separately, in the sweep's own sensor frame, before the sweeps are
merged (as the authors' loading pipeline does for the keyframe and each sweep). Beams first, then
points (``fusionlab.corrupt.build_corruption`` composes them in that order).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from ..data.sample import RING, Sample, Sweep
from ..data.sensors import HDL32E_ELEVATIONS, HDL32E_MARGIN
from ..eval.geometry import points_in_box
from ..seeding import rng_for
from .common import at_range, map_sweeps, ranges, sweep_rng
from .family import degrees_half_fov, family, positive, probability

# --- HDL-32E elevation bins (MIT BEVFusion / bevf `reduce_LiDAR_beams`) -----------------------
# 32 nominal beams counted from the top: b[0] = 0.1862 rad, b[k] = b[k-1] - 0.023275, b[31] set
# explicitly to -0.5353. Beam k (k >= 1) holds b[k] - 0.012 < theta < b[k-1] - 0.012 (strict).
# Beam 0's window in that code is b[0] - 0.012 < theta < b[-1] - 0.012, i.e. empty; no preset
# keeps it, and we refuse to select it rather than copy an empty bin.


def hdl32e_window(k: int) -> tuple[float, float]:
    """Open elevation interval (radians) of beam k (1..31) in the HDL-32E table."""
    if not 1 <= k <= 31:
        raise ValueError(f"hdl32e_elevation: beam id must be in 1..31, got {k}")
    return (HDL32E_ELEVATIONS[k] - HDL32E_MARGIN, HDL32E_ELEVATIONS[k - 1] - HDL32E_MARGIN)


@dataclass(frozen=True)
class BeamTable:
    """Which beams a sensor keeps for each target count, and how a point's beam is found.

    kind "elevation": beams are elevation bins of the HDL-32E table (ring column not read);
    kind "ring": beams are values of the ring column (``Sweep.points[:, RING]``).
    ``full`` is the sensor's own count; asking for it keeps everything.
    """

    name: str
    kind: str
    full: int
    keep: dict[int, tuple[int, ...]]

    def counts(self) -> list[int]:
        return sorted([*self.keep, self.full], reverse=True)

    def beam_ids(self, count: int) -> tuple[int, ...]:
        if count == self.full:
            return tuple(range(self.full))
        if count not in self.keep:
            raise ValueError(f"beam table {self.name!r} has no {count}-beam setting "
                             f"(allowed: {self.counts()})")
        return self.keep[count]

    def mask(self, points: np.ndarray, count: int) -> np.ndarray:
        """Boolean mask of the points (sensor frame) that lie on the kept beams."""
        ids = self.beam_ids(count)
        if count == self.full:
            return np.ones(len(points), bool)
        if self.kind == "ring":
            ring = np.rint(points[:, RING]).astype(np.int64)
            return np.isin(ring, np.asarray(ids, np.int64))
        xyz = points[:, :3].astype(np.float64)
        r = np.linalg.norm(xyz, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            theta = np.arcsin(xyz[:, 2] / r)  # r == 0 gives nan: in no bin, removed
        keep = np.zeros(len(points), bool)
        for k in ids:
            lo, hi = hdl32e_window(k)
            keep |= (theta > lo) & (theta < hi)
        return keep


BEAM_TABLES: dict[str, BeamTable] = {
    # nuScenes HDL-32E by elevation, exactly the authors' (= MIT BEVFusion's) table.
    "hdl32e_elevation": BeamTable(
        "hdl32e_elevation", "elevation", 32,
        {16: tuple(range(1, 32, 2)), 8: tuple(range(1, 32, 4)), 4: (7, 9, 11, 13), 1: (9,)},
    ),
    # 64-ring sensor (KITTI HDL-64E) by ring index, ring 0 = top laser (an assumption the
    # reader must meet). Upper block lasers are ~1/3 deg apart from +2 deg, so rings 1, 9, 17, 25
    # sit near +1.7, -1.0, -3.7, -6.3 deg: the same band as the 32-beam {7, 9, 11, 13}
    # (+1.3, -1.3, -4.0, -6.7 deg), and ring 9 (-1.0 deg) stands in for the single -1.3 deg beam.
    # 16 keeps every fourth ring with the same offset 1, as 32 -> 16 keeps every second.
    # 8 (the beams_reducing family's middle step) keeps every 8th (every 4th of 32), offset 1.
    "ring64": BeamTable(
        "ring64", "ring", 64,
        {16: tuple(range(1, 64, 4)), 8: tuple(range(1, 64, 8)), 4: (1, 9, 17, 25), 1: (9,)},
    ),
}


def beam_table(name: str) -> BeamTable:
    if name not in BEAM_TABLES:
        raise ValueError(f"unknown beam table {name!r} (known: {sorted(BEAM_TABLES)})")
    return BEAM_TABLES[name]


def remove_beams(sample: Sample, beams: int, table: str = "hdl32e_elevation") -> Sample:
    """Keep only the points of the table's kept beams, in every sweep (sensor frame).

    Records ``applied["beams"]``: counts in/out, fraction kept, the table's beam ids and the
    distinct ring-column values among the kept points.
    """
    tab = beam_table(table)
    ids = tab.beam_ids(beams)
    new_sweeps = []
    n_in = n_out = 0
    rings: set[int] = set()
    for sweep in sample.sweeps:
        keep = tab.mask(sweep.points, beams)
        pts = sweep.points[keep]
        n_in += len(sweep.points)
        n_out += len(pts)
        rings.update(np.unique(np.rint(pts[:, RING]).astype(np.int64)).tolist())
        new_sweeps.append(dataclasses.replace(sweep, points=pts))
    record = {
        "table": table, "keep": int(beams), "beam_ids": list(ids),
        "n_in": n_in, "n_out": n_out, "fraction_kept": n_out / n_in if n_in else 1.0,
        "rings_kept": sorted(rings),
    }
    return dataclasses.replace(sample, sweeps=tuple(new_sweeps),
                               applied={**sample.applied, "beams": record})


def keep_count(n: int, fraction: float) -> int:
    """round(n * p) with p read as the decimal it was written as, half to even (Python round)."""
    return int(round(Fraction(n) * Fraction(repr(float(fraction)))))


def reduce_sweep(sweep: Sweep, fraction: float, key: str, purpose: str = "points") -> Sweep:
    """Keep round(N p) points drawn uniformly without replacement; the generator is re-seeded
    from (key, purpose) for every sweep, like the authors' code, and the kept points come out
    in the permuted order (as ``pts[randperm(N)[:n_keep]]``)."""
    n = len(sweep.points)
    perm = rng_for(key, purpose).permutation(n)
    return dataclasses.replace(sweep, points=sweep.points[perm[:keep_count(n, fraction)]])


def reduce_points(sample: Sample, fraction: float, purpose: str = "points") -> Sample:
    """Random point reduction per sweep; records ``applied["points"]`` (counts, fraction kept)."""
    if not 0 < fraction <= 1:
        raise ValueError(f"reduce_points: fraction must be in (0, 1], got {fraction}")
    new_sweeps = tuple(reduce_sweep(s, fraction, sample.key, purpose) for s in sample.sweeps)
    n_in = sum(len(s.points) for s in sample.sweeps)
    n_out = sum(len(s.points) for s in new_sweeps)
    record = {"keep": float(fraction), "n_in": n_in, "n_out": n_out,
              "fraction_kept": n_out / n_in if n_in else 1.0}
    return dataclasses.replace(sample, sweeps=new_sweeps,
                               applied={**sample.applied, "points": record})


# --- families (MultiCorrupt, Dong et al., Yu et al.; docs/corruptions.md) -----------------------


def _check_beams(values: dict) -> str | None:
    table, keep = values.get("table", "hdl32e_elevation"), values["keep"]
    if table not in BEAM_TABLES:
        return f"unknown beam table {table!r} (known: {sorted(BEAM_TABLES)})"
    if isinstance(keep, bool) or keep not in BEAM_TABLES[table].counts():
        return f"table {table!r} has no {keep!r}-beam setting (allowed: {BEAM_TABLES[table].counts()})"
    return None


@family(("lidar",), check_all=_check_beams)
def beams_reducing(sample: Sample, keep: int, table: str = "hdl32e_elevation") -> Sample:
    """Keep ``keep`` beams of the table in every sweep (``remove_beams``), recorded as a family."""
    out = remove_beams(sample, int(keep), table)
    rec = out.applied["beams"]
    record = {**rec, "n_removed": rec["n_in"] - rec["n_out"], "n_added": 0}
    return dataclasses.replace(out, applied={**sample.applied, "beams_reducing": record})


@family(("lidar",), drop=lambda v: probability(v) or (None if v < 1 else "must be < 1, got 1"))
def points_reducing(sample: Sample, drop: float) -> Sample:
    """Drop the fraction ``drop`` of every sweep's points, uniformly (``reduce_points``)."""
    out = reduce_points(sample, round(1.0 - float(drop), 12), purpose="points_reducing")
    rec = out.applied["points"]
    record = {"drop": float(drop), **rec, "n_removed": rec["n_in"] - rec["n_out"], "n_added": 0}
    return dataclasses.replace(out, applied={**sample.applied, "points_reducing": record})


@family(("lidar",), fraction=probability, sigma=positive)
def crosstalk(sample: Sample, fraction: float, sigma: float = 3.0) -> Sample:
    """Crosstalk from another LiDAR: ``fraction`` of each sweep's points get a wrong time of
    flight, their range moved by N(0, sigma^2) metres along the ray (kept >= 0.1 m)."""
    def sweep(j, sw):
        rng = sweep_rng(sample.key, "crosstalk", j)
        n = len(sw.points)
        idx = rng.permutation(n)[:keep_count(n, fraction)]
        r = ranges(sw.points[idx])
        r_new = np.maximum(r + rng.normal(0.0, sigma, len(idx)), 0.1)
        pts = sw.points.copy()
        pts[idx] = at_range(sw.points[idx], r, r_new)
        return pts, {"n_moved": len(idx), "range_shift_abs_sum_m": float(np.abs(r_new - r).sum())}

    out = map_sweeps(sample, "crosstalk", sweep, {"fraction": float(fraction), "sigma": float(sigma)})
    rec = out.applied["crosstalk"]
    rec["range_shift_abs_mean_m"] = rec.pop("range_shift_abs_sum_m") / max(rec["n_moved"], 1)
    return out


def _azimuth_key(sweep: Sweep) -> np.ndarray:
    """Azimuth (rad, from +x towards +y) of each point in the keyframe LiDAR frame."""
    xy = sweep.points[:, :3].astype(np.float64) @ sweep.sensor2key[:2, :3].T + sweep.sensor2key[:2, 3]
    return np.arctan2(xy[:, 1], xy[:, 0])


@family(("lidar",), half_angle=degrees_half_fov)
def fov_loss(sample: Sample, half_angle: float) -> Sample:
    """Keep the points within +-``half_angle`` degrees of azimuth about the forward (+x) axis of
    the keyframe frame, in every sweep (a LiDAR whose view is partly blocked)."""
    lim = np.deg2rad(float(half_angle))

    def sweep(j, sw):
        return sw.points[np.abs(_azimuth_key(sw)) <= lim], {}

    return map_sweeps(sample, "fov_loss", sweep, {"half_angle_deg": float(half_angle)})





@family(("lidar",), p=probability)
def object_failure(sample: Sample, p: float) -> Sample:
    """Each labelled object fails with probability ``p``: every point inside its box is removed
    from every sweep (the box moved back by velocity x dt for older sweeps). ``num_pts`` keeps the
    clean count, as the devkit does."""
    b = sample.boxes
    failed = np.nonzero(rng_for(sample.key, "object_failure").random(len(b)) < p)[0]

    def sweep(j, sw):
        xyz = sw.points[:, :3].astype(np.float64) @ sw.sensor2key[:3, :3].T + sw.sensor2key[:3, 3]
        gone = np.zeros(len(xyz), bool)
        for i in failed:
            centre = b.center[i].astype(np.float64).copy()
            centre[:2] -= np.nan_to_num(b.velocity[i]) * sw.dt
            gone |= points_in_box(xyz, centre, b.size[i], b.yaw[i])
        return sw.points[~gone], {}

    return map_sweeps(sample, "object_failure", sweep,
                      {"p": float(p), "objects_failed": len(failed), "num_objects": len(b),
                       "failed_boxes": failed.tolist()})
