"""Seconds per sample of each corruption family, on a nuScenes-sized sample (6 cameras of
1600 x 900, 10 sweeps of 34 000 points) built from noise, at severity 3.

    python benchmarks/bench_corruptions.py [--repeat 2]

Prints figures for this machine and appends them to benchmarks/results/ (``--no-record``: print
only); nothing is asserted (tests never time anything).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import platform
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from record import record, strip_record_flag  # noqa: E402

from fusionlab.corrupt import build_corruption  # noqa: E402
from fusionlab.data.sample import Boxes, Sample, Sweep  # noqa: E402

CONF = pathlib.Path(__file__).resolve().parents[1] / "conf" / "corruption"


def nuscenes_sized(key: str = "bench-000000") -> Sample:
    rng = np.random.default_rng(0)
    sweeps = []
    for j in range(10):
        n = 34_000
        az, el = rng.uniform(-np.pi, np.pi, n), rng.uniform(-0.53, 0.18, n)
        r = rng.uniform(1, 70, n)
        pts = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el),
                        rng.uniform(0, 255, n), rng.integers(0, 32, n)], 1).astype(np.float32)
        sweeps.append(Sweep(pts, np.eye(4), 0.05 * j))
    m = 40
    boxes = Boxes(rng.uniform(-40, 40, (m, 3)), np.tile([4.0, 2.0, 1.6], (m, 1)), rng.uniform(-3, 3, m),
                  rng.uniform(-5, 5, (m, 2)), np.zeros(m, np.int64), np.full(m, ""), np.full(m, 100))
    images = rng.integers(0, 255, (6, 900, 1600, 3), dtype=np.uint8)
    K = np.tile([[1266.4, 0, 816.3], [0, 1266.4, 491.5], [0, 0, 1]], (6, 1, 1))
    return Sample(key, tuple(sweeps), images, K, np.tile(np.eye(4), (6, 1, 1)), boxes)


class Previous:
    def __init__(self, sample):
        self.sample = sample

    def previous(self, key):
        return self.sample


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2, help="timed calls per family")
    args = ap.parse_args(strip_record_flag())
    sample = nuscenes_sized()
    print(f"{platform.processor() or platform.machine()}, OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}")
    for path in sorted(CONF.glob("*.yaml")):
        cfg = OmegaConf.load(path)
        if "effects" not in cfg:
            continue
        cfg.severity = 3
        c = build_corruption(cfg).with_frames(Previous(sample))
        t0 = time.perf_counter()
        for _ in range(args.repeat):
            c(sample)
        seconds = (time.perf_counter() - t0) / args.repeat
        print(f"{path.stem:24s} {seconds:7.2f} s / sample")
        record("bench_corruptions", {"family": path.stem, "severity": 3, "repeat": args.repeat,
                                     "s_per_sample": seconds})


if __name__ == "__main__":
    main()
