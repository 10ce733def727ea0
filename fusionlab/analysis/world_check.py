"""The world check: does a sweep of the three references show the sensor balance of real data?

``experiment=world_check`` trains lidar_only, camera_only and conv_se at a reduced budget and
evaluates them clean and under trans100, rot3 and layers1; at the end of the sweep this module
prints one line per target (docs/world.md, "Calibrating the world") and writes
``world_check.json`` beside the grid files. It is the first thing to run after changing the
world, the streams or the protocol, before any long sweep is spent on them.

Targets are nuScenes' balance (BEVFusion-MIT: camera/LiDAR 0.51, fusion +3.7 mAP) and the
paper's misalignment losses (14-19 %), relaxed to what a smaller world can be asked for.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from .sweep import collect, finite

CAMERA_SHARE = 0.35
"""camera_only's clean mAP as a fraction of lidar_only's, at least (nuScenes 0.51)."""
FUSION_GAIN = 4.0
"""conv_se's clean mAP over lidar_only's, in mAP points, at least (nuScenes +3.7)."""
MISALIGNMENT_LOSS = 7.0
"""conv_se's loss at trans100 and at rot3, in % of its clean mAP, at least (paper 14.0, 18.9)."""
LAYERS1_KEEP = 0.25
"""lidar_only's mAP at layers1 as a fraction of its clean mAP, at most."""
MAX_MAOE, MAX_MAVE = 0.5, 0.6
"""Orientation and velocity errors the references must stay under (radians, m/s)."""
FAR_BAND = "mAP.20m+"
"""The far band, where fusion must help too."""

REFERENCES = ("lidar_only", "camera_only", "conv_se")


@dataclass
class Target:
    """One line of the check: its value (NaN when a cell is missing) against its threshold."""

    name: str
    value: float
    threshold: float
    at_least: bool
    unit: str = ""

    @property
    def passed(self) -> bool | None:
        if not math.isfinite(self.value):
            return None
        return self.value >= self.threshold if self.at_least else self.value <= self.threshold

    def line(self) -> str:
        verdict = {True: "PASS", False: "FAIL", None: "MISSING"}[self.passed]
        value = "missing" if not math.isfinite(self.value) else f"{self.value:+.2f}{self.unit}"
        sign = ">=" if self.at_least else "<="
        return f"{verdict:8s}{self.name:44s}{value:>10s}   target {sign} {self.threshold:g}{self.unit}"


def cell_means(rows: Iterable[dict[str, Any]]) -> dict[tuple[str, str], dict[str, float]]:
    """(fusion, corruption) -> the mean over its finished seeds of every metric the check reads
    (mAP, the far band, mAOE, mAVE), for plain (unaugmented) rows only."""
    sums: dict[tuple[str, str], dict[str, list[float]]] = {}
    for r in rows:
        if r.get("status") != "ok" or str(r.get("augment", "none")) != "none":
            continue
        cell = sums.setdefault((str(r.get("fusion")), str(r.get("corruption"))), {})
        for key in ("mAP", FAR_BAND, "mAOE", "mAVE"):
            if finite(r.get(key)):
                cell.setdefault(key, []).append(float(r[key]))
    return {k: {m: sum(v) / len(v) for m, v in cell.items()} for k, cell in sums.items()}


def targets(rows: Iterable[dict[str, Any]]) -> list[Target]:
    """The check's lines from a sweep's rows (mAP in [0, 1], as the records hold it)."""
    cells = cell_means(rows)

    def get(fusion: str, corruption: str, key: str = "mAP") -> float:
        return cells.get((fusion, corruption), {}).get(key, math.nan)

    lidar, camera, fused = (get(f, "none") for f in REFERENCES)
    out = [
        Target("camera_only / lidar_only (clean mAP)", camera / lidar if lidar else math.nan,
               CAMERA_SHARE, True),
        Target("conv_se - lidar_only (clean mAP points)", 100 * (fused - lidar), FUSION_GAIN, True),
        Target("conv_se - lidar_only, 20 m and beyond", 100 * (get("conv_se", "none", FAR_BAND)
               - get("lidar_only", "none", FAR_BAND)), 0.0, True),
    ]
    for corruption in ("trans100", "rot3"):
        loss = 100 * (1 - get("conv_se", corruption) / fused) if fused else math.nan
        out.append(Target(f"conv_se loss at {corruption} (% of clean)", loss, MISALIGNMENT_LOSS,
                          True, " %"))
    out.append(Target("lidar_only keeps at layers1 (fraction of clean)",
                      get("lidar_only", "layers1") / lidar if lidar else math.nan, LAYERS1_KEEP,
                      False))
    out.append(Target("conv_se keeps at layers1 minus lidar_only's",
                      (get("conv_se", "layers1") / fused if fused else math.nan)
                      - (get("lidar_only", "layers1") / lidar if lidar else math.nan), 0.0, True))
    for fusion in ("lidar_only", "conv_se"):
        out.append(Target(f"{fusion} mAOE", get(fusion, "none", "mAOE"), MAX_MAOE, False))
        out.append(Target(f"{fusion} mAVE", get(fusion, "none", "mAVE"), MAX_MAVE, False))
    return out


def summary(rows: list[dict[str, Any]]) -> str:
    """The check as printed text: the seeds and val samples it rests on, then one line per target."""
    seeds = sorted({str(r.get("seed")) for r in rows if r.get("status") == "ok"})
    samples = sorted({int(r["num_val_samples"]) for r in rows
                      if r.get("status") == "ok" and r.get("num_val_samples")})
    clean = {f: v["mAP"] for (f, c), v in cell_means(rows).items() if c == "none" and "mAP" in v}
    head = [f"world check: seed(s) {', '.join(seeds) or 'none'}, "
            f"{'/'.join(map(str, samples)) or '?'} val samples; clean mAP "
            + ", ".join(f"{f} {100 * clean[f]:.1f}" for f in REFERENCES if f in clean)]
    return "\n".join(head + [t.line() for t in targets(rows)])


def write_world_check(sweep_dir: str | Path, echo: bool = True) -> Path:
    """``world_check.json`` in the sweep root (and the summary on stdout)."""
    root = Path(sweep_dir)
    rows = collect(root)
    text = summary(rows)
    if echo:
        print(text)
    out = root / "world_check.json"
    out.write_text(json.dumps({"summary": text.splitlines(),
                               "targets": [{**asdict(t), "passed": t.passed,
                                            "value": t.value if math.isfinite(t.value) else None}
                                           for t in targets(rows)]},
                              indent=1) + "\n")
    return out
