"""Samples/s of the synthetic data: generation (1 process and N workers) and cached loading.

    python benchmarks/bench_data.py [--n 40] [--workers 2]

Prints figures for this machine and appends them to benchmarks/results/bench_data.csv
(``--no-record``: print only); nothing is asserted (tests never time anything).
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

from record import record, strip_record_flag  # noqa: E402

from fusionlab.data.cache import SampleCache  # noqa: E402
from fusionlab.data.synthetic import SyntheticReader  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40, help="samples per measurement")
    ap.add_argument("--workers", type=int, default=2, help="processes for the parallel build")
    args = ap.parse_args(strip_record_flag())
    figures: dict[str, object] = {"samples": args.n, "workers": args.workers}
    reader = SyntheticReader()
    keys = reader.keys("train")[: args.n]
    reader.load(keys[0])  # warm caches (pixel rays) and imports
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
        f"default world: 4 cameras {reader.params.image_hw}, 32 beams, {reader.params.num_sweeps} sweeps"
    )

    t = time.perf_counter()
    pts = boxes = 0
    for k in keys:
        s = reader.load(k)
        pts += sum(len(sw.points) for sw in s.sweeps)
        boxes += len(s.boxes)
    dt = time.perf_counter() - t
    figures["generate_per_s"] = args.n / dt
    print(
        f"generate, 1 process:        {args.n / dt:6.1f} samples/s  "
        f"({1000 * dt / args.n:.0f} ms each; {pts / args.n:.0f} points, {boxes / args.n:.1f} boxes per sample)"
    )

    with tempfile.TemporaryDirectory() as tmp:
        cache = SampleCache(reader, tmp)  # the default: uncompressed .npz
        t = time.perf_counter()
        cache.prepare(keys, workers=args.workers, progress=False)
        dt = time.perf_counter() - t
        figures["generate_write_workers_per_s"] = args.n / dt
        print(
            f"generate + write, {args.workers} workers: {args.n / dt:6.1f} samples/s  "
            "(includes process start-up)"
        )
        for label, c in (("uncompressed", cache), ("compressed", None)):
            if c is None:
                c = SampleCache(reader, os.path.join(tmp, "zip"), compress=True)
                c.prepare(keys, workers=0, progress=False)
            size = sum(f.stat().st_size for f in c.root.glob("*.npz")) / args.n
            t = time.perf_counter()
            for k in keys:
                c.get(k)
            dt = time.perf_counter() - t
            figures[f"load_{label}_per_s"] = args.n / dt
            figures[f"{label}_mb_per_sample"] = size / 1e6
            print(
                f"cached load ({label}):{' ' * (13 - len(label))}{args.n / dt:6.1f} samples/s  "
                f"({size / 1e6:.2f} MB per sample on disk)"
            )
    record("bench_data", figures)


if __name__ == "__main__":
    main()
