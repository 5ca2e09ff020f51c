#!/usr/bin/env bash
# One call's worth of GPU work: throughput tables first (the figures that matter most), then
# the CUDA tests.
# Run from the repository root on the GPU machine, with Warp importable (PYTHONPATH) and,
# if pytest is missing there, wheels in .whl/. Writes everything to $OUT/gpu.log as well.
#   bash benchmarks/gpu_session.sh [quick|auto|min|lean|extra]
#     quick: the defaults (warp-summed, packed), unpacked, tile/native block and atomic at 2^23, ledger on
#            and float64 with the fastest,
#            the CUDA scatter tests, ~3 min
#     auto:  the scatters at 2^23 (plain and packed grid), then ledger/float64, sizes and materials with
#            the fastest, the CUDA packed-grid, core and scatter tests, ~7 min
#     min:   2^23: the scatter variants, the ledger and float64 rows, the cpu/cuda agreement tests, ~4 min
#     lean:  the target rows, the scatter variants and the core CUDA tests, ~4.5 min
#     extra: for a later call on the same warm machine: speed against error on cuda:0 (bar mode 5,
#            float32 and float64, PNGs and JSON in $OUT) and the materials_speed table, ~5 min
set -u -o pipefail
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
log="$OUT/gpu.log"
lean=${1:-}
tp="python3 benchmarks/throughput.py --device cuda:0"
python3 -c 'import pytest' 2>/dev/null || python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl
{
  echo "== device"; nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
  python3 -c "import warp as wp; wp.init(); print('warp', wp.__version__, [str(d) for d in wp.get_devices()])"
  if [ "$lean" = extra ]; then
    for prec in float32 float64; do
      echo "== speed against error, bar mode 5, cuda:0, $prec"
      timeout 200 python3 benchmarks/speed_vs_error.py --device cuda:0 --precision $prec --out "$OUT/sve_$prec" 2>&1 | tail -32 \
        || echo "!! the command above failed or timed out (exit $?)"
    done
    echo "== materials_speed, cuda:0"
    timeout 100 python3 benchmarks/materials_speed.py --device cuda:0 --log2n 21 2>&1 | tail -8 || echo "!! the command above failed or timed out (exit $?)"
    exit 0
  fi
  if [ "$lean" = quick ]; then  # the least device time that answers the targets (~3 min)
    echo "== 2^23 particles, USL, float32, ledger off: the scatters"
    timeout 100 $tp --sizes 23 --variants optimised unpacked block block-native atomic --kernel-times \
        --json "$OUT/scatters.json" 2>&1 | tail -12 || echo "!! the command above failed or timed out (exit $?)"
    best=$(python3 -c "import json; r = json.load(open('$OUT/scatters.json')); print(max(r, key=lambda x: x['updates_per_s'])['variant'])" 2>/dev/null || echo optimised)
    best64=$(python3 -c "import json; r = [x for x in json.load(open('$OUT/scatters.json')) if x['variant'] in ('optimised', 'unpacked', 'block', 'block-native', 'atomic', 'atomic-rotated', 'simple')]; print(max(r, key=lambda x: x['updates_per_s'])['variant'])" 2>/dev/null || echo optimised)
    echo "== fastest: $best (float64: $best64); ledger on, float64"
    timeout 40 $tp --sizes 23 --variants $best --precision float32 --energy on \
        --kernel-times --json "$OUT/ledger.json" 2>&1 | tail -5 || echo "!! the command above failed or timed out (exit $?)"
    timeout 50 $tp --sizes 23 --variants $best64 --precision float64 --energy off on \
        --kernel-times --json "$OUT/f64.json" 2>&1 | tail -4 || echo "!! the command above failed or timed out (exit $?)"
    timeout 60 python3 -m pytest -q -x -p no:cacheprovider tests/test_block_scatter.py tests/test_packed_grid.py -k "cuda and (native or segment or packed or (matches_atomic and linear))" \
        2>&1 | tail -4 || echo "!! the command above failed or timed out (exit $?)"
    exit 0
  fi
  if [ "$lean" = auto ]; then  # one call: the scatters, then every other row with the fastest (~6 min)
    echo "== 2^23 particles, USL, float32, ledger off: the scatters"
    timeout 160 $tp --sizes 23 --variants optimised unpacked block block-native block-native-packed atomic-rotated \
        atomic-packed simple --kernel-times --json "$OUT/scatters.json" 2>&1 | tail -20 || echo "!! the command above failed or timed out (exit $?)"
    best=$(python3 -c "import json; r = json.load(open('$OUT/scatters.json')); print(max(r, key=lambda x: x['updates_per_s'])['variant'])" 2>/dev/null || echo optimised)
    # float64 has no packed grid: the fastest of the others
    best64=$(python3 -c "import json; r = [x for x in json.load(open('$OUT/scatters.json')) if x['variant'] in ('optimised', 'unpacked', 'block', 'block-native', 'atomic', 'atomic-rotated', 'simple')]; print(max(r, key=lambda x: x['updates_per_s'])['variant'])" 2>/dev/null || echo optimised)
    echo "== fastest: $best (float64: $best64); ledger on/off, float32/float64, and the tile block (the old default)"
    timeout 100 $tp --sizes 23 --variants $(printf "%s\n" $best block | sort -u) --precision float32 --energy on \
        --kernel-times --json "$OUT/ledger.json" 2>&1 | tail -8 || echo "!! the command above failed or timed out (exit $?)"
    timeout 80 $tp --sizes 23 --variants $best64 --precision float64 --energy off on \
        --kernel-times --json "$OUT/f64.json" 2>&1 | tail -8 || echo "!! the command above failed or timed out (exit $?)"
    echo "== sizes and materials, $best"
    timeout 70 $tp --sizes 15 18 21 24 --variants $best --json "$OUT/sizes.json" 2>&1 | tail -6 \
        || echo "!! the command above failed or timed out (exit $?)"
    timeout 60 $tp --sizes 21 --variants $best --materials hypoelastic j2 viscoelastic --energy off on \
        --json "$OUT/materials.json" 2>&1 | tail -8 || echo "!! the command above failed or timed out (exit $?)"
    echo "== tests on cuda:0: cpu/cuda agreement, block, native and warp scatters"
    timeout 90 python3 -m pytest -q -x -p no:cacheprovider tests/test_packed_grid.py tests/test_core.py tests/test_block_scatter.py \
        -k cuda 2>&1 | tail -6 || echo "!! the command above failed or timed out (exit $?)"
    exit 0
  fi
  if [ "$lean" = min ]; then  # the least that answers the targets and the scatter choice (~4 min)
    echo "== 2^23 particles, USL, float32, ledger off: the scatters"
    timeout 110 $tp --sizes 23 --variants optimised block-rotated block-native block-native-plain warp atomic-rotated \
        --kernel-times --json "$OUT/min.json" 2>&1 | tail -16 || echo "!! the command above failed or timed out (exit $?)"
    timeout 80 $tp --sizes 23 --variants optimised block-native warp --precision float32 float64 --energy on \
        --json "$OUT/min_ledger.json" 2>&1 | tail -8 || echo "!! the command above failed or timed out (exit $?)"
    timeout 50 $tp --sizes 23 --variants optimised block-native warp --precision float64 --energy off \
        --json "$OUT/min64.json" 2>&1 | tail -5 || echo "!! the command above failed or timed out (exit $?)"
    timeout 60 python3 -m pytest -q -x -p no:cacheprovider tests/test_core.py tests/test_block_scatter.py \
        -k "cuda and (agree or matches)" 2>&1 | tail -4 || echo "!! the command above failed or timed out (exit $?)"
    exit 0
  fi
  if [ "$lean" = lean ]; then  # the target rows, what rotation and warp sums give, the core CUDA tests (~4.5 min)
    echo "== 2^23 particles, USL, float32, ledger off: the scatters"
    timeout 100 $tp --sizes 23 --variants optimised block-rotated atomic-rotated warp --kernel-times \
        --json "$OUT/variants.json" 2>&1 | tail -18 || echo "!! the command above failed or timed out (exit $?)"
    echo "== ledger on/off, float32/float64"
    timeout 110 $tp --sizes 23 --precision float32 float64 --energy off on --variants optimised warp --kernel-times \
        --json "$OUT/precision.json" 2>&1 | tail -26 || echo "!! the command above failed or timed out (exit $?)"
    echo "== tests on cuda:0: cpu/cuda agreement, conservation, block and warp scatter"
    timeout 75 python3 -m pytest -q -x -p no:cacheprovider tests/test_core.py tests/test_block_scatter.py -k cuda 2>&1 | tail -6 || echo "!! the command above failed or timed out (exit $?)"
    exit 0
  fi
  echo "== throughput at 2^23 particles, USL, float32, ledger off: what each optimisation gives"
  timeout 150 $tp --sizes 23 --variants simple optimised block-rotated atomic atomic-rotated warp --kernel-times \
      --json "$OUT/variants.json" 2>&1 | tail -28 || echo "!! the command above failed or timed out (exit $?)"
  echo "== ledger on, float64"
  timeout 130 $tp --sizes 23 --precision float32 float64 --energy off on --variants optimised warp --kernel-times \
      --json "$OUT/precision.json" 2>&1 | tail -26 || echo "!! the command above failed or timed out (exit $?)"
  echo "== tests on cuda:0 (cpu/cuda agreement, conservation, block and warp scatter, ledger identities)"
  tests="tests/test_core.py tests/test_block_scatter.py tests/test_energy.py tests/test_periodic.py tests/test_footprint.py"
  timeout 150 python3 -m pytest -q -x -p no:cacheprovider $tests -k cuda 2>&1 | tail -8 || echo "!! the command above failed or timed out (exit $?)"
  [ "$lean" = sizes ] && timeout 60 $tp --sizes 24 --variants optimised warp --json "$OUT/sizes.json" 2>&1 | tail -5
} 2>&1 | tee "$log"
