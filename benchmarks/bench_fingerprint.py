"""What fingerprinting every file a reader reads costs: one stat per file (``files_digest``).

A nuScenes trainval index lists about 34,149 samples x (11 LiDAR sweeps + 6 images) = 580,000
files. This creates ``--files`` empty files in a temporary folder and times the digest over them
(warm: the second pass, as on every run after the first), then scales to that count.

    python benchmarks/bench_fingerprint.py [--files 100000]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from fusionlab.data.realdata import files_digest

NUSCENES_TRAINVAL_FILES = 34149 * (11 + 6)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--files", type=int, default=100_000)
    n = parser.parse_args().files
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for i in range(n):
            d = Path(tmp) / f"{i // 1000:04d}"
            if i % 1000 == 0:
                d.mkdir()
            p = d / f"{i:07d}.bin"
            p.touch()
            paths.append(p)
        files_digest(paths)  # cold pass
        t0 = time.perf_counter()
        files_digest(paths)
        s = time.perf_counter() - t0
    per = s / n
    print(f"{n} files: {s:.3f} s ({per * 1e6:.2f} us per file); "
          f"a nuScenes trainval index ({NUSCENES_TRAINVAL_FILES} files): {per * NUSCENES_TRAINVAL_FILES:.2f} s")


if __name__ == "__main__":
    main()
