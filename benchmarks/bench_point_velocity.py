"""The cost and accuracy of reading velocities from the sweeps (``backbone.point_velocity``).

    .venv/bin/python benchmarks/bench_point_velocity.py [--samples 50] [--threads 1]

Hands ``PointVelocity.refine`` (the ``backbone=small`` settings) the labelled boxes of the first
synthetic val samples as if they were decoded ones, every box of a listed class voting (score 1,
none gated still), which is more boxes than a detector's decoded set sends (those scoring under
``min_score`` or decoded still keep the head's velocity). Prints the time per sample and per
box, and the velocity error per class for moving (> 1 m/s) and still (<= 0.2 m/s) boxes.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from fusionlab.data.synthetic import SyntheticReader
from fusionlab.model.point_velocity import PointVelocity

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=50)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    node = yaml.safe_load((ROOT / "conf" / "backbone" / "small.yaml").read_text())["point_velocity"]
    pv = PointVelocity(**node)
    reader = SyntheticReader(splits={"val": args.samples})
    samples = [reader.load(k) for k in reader.keys("val")]
    classes = reader.classes
    seconds = boxes = 0.0
    errors: dict[tuple[str, str], list[float]] = {}
    for s in samples:
        b = s.boxes
        pred = {
            "center": b.center, "size": b.size, "yaw": b.yaw, "label": b.label,
            "velocity": np.ones((len(b), 2), np.float32), "score": np.ones(len(b), np.float32),
        }
        points = torch.from_numpy(s.merged_points())
        t0 = time.perf_counter()
        out = pv.refine(points, pred, classes)
        seconds += time.perf_counter() - t0
        names = np.array(classes)[b.label]
        listed = np.isin(names, list(pv.speeds))
        boxes += int(listed.sum())
        speed = np.hypot(*b.velocity.T)
        err = np.linalg.norm(out["velocity"] - b.velocity, axis=1)
        for i in np.nonzero(listed & ((speed > 1) | (speed <= 0.2)))[0]:
            errors.setdefault((names[i], "moving" if speed[i] > 1 else "still"), []).append(err[i])
    n = len(samples)
    print(f"{n} samples, {boxes / n:.1f} voting boxes per sample, {args.threads} thread(s)")
    per_box = 1e3 * seconds / max(boxes, 1)
    print(f"time: {1e3 * seconds / n:.1f} ms per sample, {per_box:.2f} ms per box")
    print("| class | kind | boxes | median error (m/s) | mean error (m/s) |")
    print("|---|---|---:|---:|---:|")
    for (name, kind), e in sorted(errors.items()):
        print(f"| {name} | {kind} | {len(e)} | {np.median(e):.2f} | {np.mean(e):.2f} |")


if __name__ == "__main__":
    main()
