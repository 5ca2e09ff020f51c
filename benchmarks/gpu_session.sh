#!/usr/bin/env bash
# One call's worth of GPU work: CUDA tests, throughput table, ledger figures, materials rows.
# Run from the repository root on the GPU machine, with Warp importable (PYTHONPATH) and,
# if pytest is missing there, wheels in .whl/. Writes everything to $OUT/gpu.log as well.
# Prints the short tables last.
set -u
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
log="$OUT/gpu.log"
{
  echo "== device"; nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
  python3 -c "import warp as wp; wp.init(); print('warp', wp.__version__, [str(d) for d in wp.get_devices()])"
  echo "== tests on cuda:0 (cpu/cuda agreement, conservation, paper claims, ledger identities)"
  timeout 200 python3 -m pytest -q -x -p no:cacheprovider tests/test_core.py tests/test_energy.py \
      tests/test_run_control.py tests/test_footprint.py -k cuda 2>&1 | tail -15
  echo "== throughput"
  timeout 260 python3 benchmarks/throughput.py --device cuda:0 --sizes 15 18 21 24 \
      --precision float32 float64 --energy off on --variants simple optimised --json "$OUT/throughput.json" 2>&1 | tail -40
  echo "== materials (2^21 particles, float32, ledger off)"
  timeout 60 python3 benchmarks/throughput.py --device cuda:0 --sizes 21 --materials hypoelastic j2 viscoelastic \
      --json "$OUT/materials.json" 2>&1 | tail -6
  echo "== ledger figures on cuda:0"
  timeout 60 python3 benchmarks/ledger_report.py --device cuda:0 2>&1 | tail -11
} 2>&1 | tee "$log"
