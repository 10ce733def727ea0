#!/usr/bin/env bash
# The GPU check (benchmarks/gpu_check.py): trainer=gpu at backbone=small and paper,
# one evaluation job, and a 2-process DDP job where two GPUs exist. Non-zero on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."
exec "${PYTHON:-python}" benchmarks/gpu_check.py "$@"
