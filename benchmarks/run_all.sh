#!/usr/bin/env bash
# Every benchmark, then the report: docs/BENCHMARKS.md from benchmarks/results/.
# Needs the shipped weights (models/weights/, including the depth-only baseline
# depth-lite-mono-8m) and the KITTI odometry 04 excerpt in ../shared/data (see
# docs/MODEL_CARD.md). Adaptation runs are one thread each, the two lines side by side
# (2-core CPU); each writes one JSON per run to benchmarks/results/adaptation/.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python}
BASELINE=${BASELINE:-models/weights/depth-lite-mono-8m.safetensors}
export OMP_NUM_THREADS=2
$PY benchmarks/base_model_comparison.py models/weights/gfm-*.safetensors "$BASELINE"
$PY benchmarks/pose_benchmark.py
OMP_NUM_THREADS=1 $PY benchmarks/adaptation_benchmark.py --targets kitti --baseline "$BASELINE" \
    --seeds 0 1 2 --steps 100 &
kitti=$!
OMP_NUM_THREADS=1 $PY benchmarks/adaptation_benchmark.py --targets low-pitched-bumpy high-wide-potholes \
    --seeds 0 1 2 --steps 100 &
synthetic=$!
wait "$kitti"
wait "$synthetic"
$PY benchmarks/speed_benchmark.py
$PY benchmarks/bench_service_latency.py
$PY benchmarks/bench_load_faults.py --seconds 40
$PY benchmarks/write_report.py
