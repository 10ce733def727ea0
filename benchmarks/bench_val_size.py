"""How the val split size sets the evaluation noise: the bootstrap interval of mAP on the first N
val samples of one evaluated job, for several N (the synthetic keys are index-ordered, so the
first N samples of a large val split are the val split of size N).

    python -m fusionlab mode=eval ckpt=PATH/model.ckpt data.splits.val=1200 hydra.run.dir=JOB
    .venv/bin/python benchmarks/bench_val_size.py JOB [--sizes 100 400 1000 1200] [--resamples 1000]

Prints, per N, the mAP, its 95 % percentile bootstrap interval and half-width, and the seconds
the resamples took (``fusionlab.analysis.stats.bootstrap`` with the job's own metric config);
one row per N in benchmarks/results/bench_val_size.csv (``--no-record``: print only).
"""

from __future__ import annotations

import argparse
import time

from record import record, strip_record_flag

from fusionlab.analysis.rescore import load_job, mAP_draws
from fusionlab.analysis.stats import bootstrap


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("job_dir")
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 400, 1000, 1200])
    ap.add_argument("--resamples", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(strip_record_flag())
    job = load_job(args.job_dir)
    keys = sorted(job.gt)
    score = mAP_draws(job.config)
    print(f"{args.job_dir}: {job.record.choices.get('fusion')}, {len(keys)} val samples, "
          f"metrics.json mAP {100 * job.record.metrics['mAP']:.2f}")
    print(f"{'N':>6} {'mAP':>7} {'95 % interval':>17} {'half-width':>10} {'seconds':>8}")
    for n in args.sizes:
        if n > len(keys):
            print(f"{n:>6} (the job has only {len(keys)} val samples)")
            continue
        sub = keys[:n]
        gt, pred = {k: job.gt[k] for k in sub}, {k: job.pred[k] for k in sub}
        t0 = time.perf_counter()
        b = bootstrap([(gt, pred)], score, args.resamples, args.seed)
        interval = f"[{100 * b.interval.low:.2f}, {100 * b.interval.high:.2f}]"
        seconds = time.perf_counter() - t0
        print(f"{n:>6} {100 * b.value:7.2f} {interval:>17} "
              f"{100 * b.half_width:10.2f} {seconds:8.1f}")
        record("bench_val_size", {"fusion": job.record.choices.get("fusion"), "val_samples": n,
                                  "resamples": args.resamples, "mAP": 100 * b.value,
                                  "low": 100 * b.interval.low, "high": 100 * b.interval.high,
                                  "half_width": 100 * b.half_width, "bootstrap_s": seconds})


if __name__ == "__main__":
    main()
