#!/usr/bin/env bash
# Runs the CUDA tests and every benchmark on cuda:0, writing logs and JSON lines into OUTDIR.
#   usage: bash benchmarks/run_gpu.sh OUTDIR
set -uo pipefail
out=${1:?usage: run_gpu.sh OUTDIR}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/card.txt"
python -m pytest -m gpu -q tests/softsim/test_arm_gpu.py tests/softsim/test_fish.py tests/softsim/test_cockroach.py \
  tests/control/test_node.py tests/control/test_controller.py 2>&1 | tee "$out/gpu_tests.log" | tail -n 25
timeout 200 python benchmarks/rod_throughput.py --device cuda:0 --no-peer 2>&1 | tee "$out/rod_gpu.jsonl"
timeout 150 python benchmarks/fish_cockroach_throughput.py --device cuda:0 --seconds 0.5 2>&1 | tee "$out/fish_cockroach_gpu.jsonl"
timeout 200 python benchmarks/controller_latency.py --devices cuda:0 --steps 30 --warmup 5 2>&1 | tee "$out/controller_gpu.jsonl"
