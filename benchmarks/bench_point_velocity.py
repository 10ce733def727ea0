"""The cost and accuracy of reading velocities from the sweeps (``backbone.point_velocity``), and
its share of a lidar_only evaluation.

    .venv/bin/python benchmarks/bench_point_velocity.py [--samples 50] [--threads 1] [--note TEXT]

Hands ``PointVelocity.refine`` (the ``backbone=small`` settings) the labelled boxes of the first
synthetic val samples as if they were decoded ones, every box of a listed class voting (score 1,
none gated still), which is more boxes than a detector's decoded set sends (those scoring under
``min_score`` or decoded still keep the head's velocity); and times it again with the boxes that
the labels say stand still (<= 0.2 m/s) gated as a trained head's moving gate would (the
"gated" figures; the errors are the ungated run's). Times, on the same samples, the
lidar_only forward that a cell's evaluation runs besides (``backbone=small``, batches of the
schedule's 4, fresh weights: the network's cost does not depend on them; decoding included,
the vote not). Prints the time per sample and per box, the vote's share of forward + vote, and
the velocity error per class for moving (> 1 m/s) and still (<= 0.2 m/s) boxes; appends the
figures and the machine to ``benchmarks/results/bench_point_velocity.csv`` (``--no-record``:
don't).
Times are CPU seconds of this process, so another job on the other cores counts less.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
import yaml
from record import record, strip_record_flag

from fusionlab.data.batch import collate
from fusionlab.data.synthetic import SyntheticReader
from fusionlab.data.transforms import resize_images
from fusionlab.grid import BEVGrid
from fusionlab.model import build_detector
from fusionlab.model.point_velocity import PointVelocity

ROOT = Path(__file__).resolve().parents[1]
BATCH = 4


def simd_flags() -> str:
    """The CPU's AVX flags (kernels differ by SIMD level)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = line.split(":", 1)[1].split()
                return " ".join(sorted(f for f in flags if f.startswith("avx")))
    except OSError:
        pass
    return ""


def forward_seconds(samples, classes, backbone: dict) -> float:
    """CPU seconds of the lidar_only forward and decoding (no vote) over ``samples``."""
    data = yaml.safe_load((ROOT / "conf" / "data" / "synthetic.yaml").read_text())
    grid = BEVGrid.from_config(data["bev_range"], data["z_range"], backbone["bev_cell"])
    detector = build_detector({**backbone, "point_velocity": None}, "lidar_only", grid, classes)
    detector.eval()
    batches = [collate([resize_images(s, backbone["image_size"]) for s in samples[i:i + BATCH]])
               for i in range(0, len(samples), BATCH)]
    with torch.inference_mode():
        detector.predict(batches[0])  # first-call allocations out of the timing
        t0 = time.process_time()
        for batch in batches:
            detector.predict(batch)
        return time.process_time() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=50)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--note", default="", help="recorded with the row (what else ran, say)")
    args = ap.parse_args(strip_record_flag())
    torch.set_num_threads(args.threads)
    backbone = yaml.safe_load((ROOT / "conf" / "backbone" / "small.yaml").read_text())
    pv = PointVelocity(**backbone["point_velocity"])
    reader = SyntheticReader(splits={"val": args.samples})
    samples = [reader.load(k) for k in reader.keys("val")]
    classes = reader.classes
    seconds = gated_seconds = boxes = gated_boxes = 0.0
    errors: dict[tuple[str, str], list[float]] = {}
    for s in samples:
        b = s.boxes
        pred = {
            "center": b.center, "size": b.size, "yaw": b.yaw, "label": b.label,
            "velocity": np.ones((len(b), 2), np.float32), "score": np.ones(len(b), np.float32),
        }
        points = torch.from_numpy(s.merged_points())
        t0 = time.process_time()
        out = pv.refine(points, pred, classes)
        seconds += time.process_time() - t0
        names = np.array(classes)[b.label]
        listed = np.isin(names, list(pv.speeds))
        boxes += int(listed.sum())
        speed = np.hypot(*b.velocity.T)
        moving = speed > 0.2
        gated = {**pred, "velocity": np.where(moving[:, None], pred["velocity"], 0).astype(np.float32)}
        t0 = time.process_time()
        pv.refine(points, gated, classes)
        gated_seconds += time.process_time() - t0
        gated_boxes += int((listed & moving).sum())
        err = np.linalg.norm(out["velocity"] - b.velocity, axis=1)
        for i in np.nonzero(listed & ((speed > 1) | (speed <= 0.2)))[0]:
            errors.setdefault((names[i], "moving" if speed[i] > 1 else "still"), []).append(err[i])
    forward = forward_seconds(samples, classes, backbone)
    n = len(samples)
    vote_ms, forward_ms = 1e3 * seconds / n, 1e3 * forward / n
    gated_ms = 1e3 * gated_seconds / n
    share, gated_share = vote_ms / (vote_ms + forward_ms), gated_ms / (gated_ms + forward_ms)
    per_box = 1e3 * seconds / max(boxes, 1)
    print(f"{n} samples, {boxes / n:.1f} voting boxes per sample ({gated_boxes / n:.1f} gated), "
          f"{args.threads} thread(s)")
    print(f"vote: {vote_ms:.1f} ms per sample, {per_box:.2f} ms per box; gated: {gated_ms:.1f} ms")
    print(f"lidar_only forward + decoding: {forward_ms:.1f} ms per sample (batches of {BATCH})")
    print(f"the vote's share of forward + vote: {100 * share:.1f} %, gated {100 * gated_share:.1f} % "
          f"(target: at most 25 %)")
    print("| class | kind | boxes | median error (m/s) | mean error (m/s) |")
    print("|---|---|---:|---:|---:|")
    for (name, kind), e in sorted(errors.items()):
        print(f"| {name} | {kind} | {len(e)} | {np.median(e):.2f} | {np.mean(e):.2f} |")
    moving = [e for (_, kind), v in errors.items() if kind == "moving" for e in v]
    record("bench_point_velocity", {
        "samples": n, "voting_boxes_per_sample": round(boxes / n, 2),
        "gated_boxes_per_sample": round(gated_boxes / n, 2), "vote_ms_per_sample": round(vote_ms, 2),
        "vote_ms_per_box": round(per_box, 3), "gated_vote_ms_per_sample": round(gated_ms, 2),
        "forward_ms_per_sample": round(forward_ms, 2), "vote_share": round(share, 4),
        "gated_vote_share": round(gated_share, 4),
        "moving_median_error_mps": round(float(np.median(moving)), 4) if moving else "",
        "simd_flags": simd_flags(), "notes": args.note,
    })

if __name__ == "__main__":
    main()
