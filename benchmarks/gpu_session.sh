#!/usr/bin/env bash
# One call's worth of GPU work: CUDA tests, throughput table, materials rows.
# Run from the repository root on the GPU machine, with Warp importable (PYTHONPATH) and,
# if pytest is missing there, wheels in .whl/. Writes everything to $OUT/gpu.log as well.
#   bash benchmarks/gpu_session.sh [lean]      (lean: fewer rows, for a short device budget)
set -u
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
log="$OUT/gpu.log"
lean=${1:-}
{
  echo "== device"; nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
  python3 -c "import warp as wp; wp.init(); print('warp', wp.__version__, [str(d) for d in wp.get_devices()])"
  echo "== tests on cuda:0 (cpu/cuda agreement, conservation, paper claims, ledger identities)"
  if [ -n "$lean" ]; then tests="tests/test_core.py"; else
    tests="tests/test_core.py tests/test_energy.py tests/test_run_control.py tests/test_footprint.py"; fi
  timeout 150 python3 -m pytest -q -x -p no:cacheprovider $tests -k cuda 2>&1 | tail -8
  echo "== throughput"
  if [ -n "$lean" ]; then
    timeout 150 python3 benchmarks/throughput.py --device cuda:0 --sizes 21 23 --precision float32 float64 \
        --energy off on --variants optimised --json "$OUT/throughput.json" 2>&1 | tail -14
    timeout 60 python3 benchmarks/throughput.py --device cuda:0 --sizes 23 --variants simple \
        --json "$OUT/simple.json" 2>&1 | tail -3
  else
    timeout 260 python3 benchmarks/throughput.py --device cuda:0 --sizes 15 18 21 24 \
        --precision float32 float64 --energy off on --variants simple optimised --json "$OUT/throughput.json" 2>&1 | tail -40
    echo "== materials (2^21 particles, float32, ledger off)"
    timeout 60 python3 benchmarks/throughput.py --device cuda:0 --sizes 21 --materials hypoelastic j2 viscoelastic \
        --json "$OUT/materials.json" 2>&1 | tail -6
  fi
} 2>&1 | tee "$log"
