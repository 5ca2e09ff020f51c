#!/usr/bin/env bash
# One call's worth of GPU work, printing a short table last.
# Run from the repository root on the GPU machine, with Warp importable (PYTHONPATH) and, if
# pytest is missing there, wheels in .whl/. Writes everything to $OUT/gpu.log as well.
#   bash benchmarks/gpu_session.sh [rows|compare BASE|tests]
#     rows:         the standard scene at 2^23 (USL, hypoelastic): float32 ledger off and on, float64,
#                   with the defaults, then the CUDA tests (~4 min)
#     compare BASE: the same rows for this tree and for the tree at BASE (another checkout of the
#                   project, e.g. the commit before a change), alternating, then the CUDA tests (~7 min)
#     once BASE:    one round of compare and no tests (~3 min: when little device time is left)
#     new:          this tree's rows, the fused step's rows (fuse_steps) and the deterministic mode's,
#                   no tests (~6 min)
#     three:        the least device time: this tree's three rows and nothing else (~2.5 min)
#     short:        when little device time is left: this tree's three rows, the fused step and the
#                   deterministic mode at float32 with the ledger off, and the CUDA tests of test_deterministic.py
#                   and test_fused_step.py (~5 min)
#     extra:        the contact rows and the material rows (~4 min)
#     musl:         MUSL rows with the defaults and with the fused step (float32, ledger off and on;
#                   labels musl, muslfused), no tests (~4 min)
#     full BASE:    once, then the contact rows (2^23: one field, and two bodies of 2^22 in contact) and the large-deformation
#                   materials (2^23, float32), no tests (~6 min)
#     largest:      the largest free cube the GPU holds (benchmarks/largest_scene.py, float32, MUSL, ledger on,
#                   one period; at most 4.2e8 particles, which the host samples in ~5 min)
#     sve:          speed against error on CUDA with the defaults: bar mode 5 and the cantilever, float32 and
#                   float64 (benchmarks/speed_vs_error.py, tables and plots in $OUT/sve-*; ~8 min at most)
#     tests:        the CUDA tests of the core files only
#     suite:        every CUDA test of the suite (-k cuda, ~9 min at most)
#     multi:        a host of several GPUs, one rank a GPU (mpi4py and mpich from .whlmpi/): bar mode 5 and the
#                   free cube on 2 GPUs against one (float32 and float64, 200 steps), then strong scaling (2^24)
#                   and weak scaling (2^23 a GPU) on 1, 2, 4, 8 GPUs (as many as there are; ~9 min at most)
#     multilargest: the largest free cube the host's GPUs hold together, one rank a GPU (benchmarks/largest_scene.py
#                   under mpiexec; at most 2.1e9 particles, one period: ~10 min on 8 GPUs)
#     mpi:          decomposed runs on CUDA (2 ranks sharing the GPU, mpi4py and mpich from .whlmpi/; contact and walls too):
#                   agreement with one process, the halo transport chosen, staged against device (~3 min).
#                   .whlmpi (~14 MiB) does not fit a call's 64 MiB beside .wp2: carry it in a later call of its own
#                   (the warm machine keeps /tmp/site), as with multi and multilargest
set -u -o pipefail
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
mode=${1:-rows}
base=${2:-}
here=$PWD
export PYTHONPATH="/tmp/site:${PYTHONPATH:-}"  # where the wheels below go when the machine lacks them
python3 -c 'import pytest' 2>/dev/null || python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl

rows() {  # rows TREE LABEL: the three standard rows of the tree's throughput benchmark, JSON per row
  local tree=$1 label=$2
  for spec in "float32 off" "float32 on" "float64 off"; do
    set -- $spec
    (cd "$tree" && timeout 120 env PYTHONPATH="$tree:${PYTHONPATH:-}" python3 benchmarks/throughput.py --device cuda:0 \
        --sizes 23 --variants optimised --precision "$1" --energy "$2" --bandwidth --json "$OUT/$label-$1-$2.json" 2>&1 | tail -3) \
      || echo "!! $label $1 ledger $2 failed or timed out (exit $?)"
  done
}

tests() {
  timeout 300 python3 -m pytest -q -p no:cacheprovider tests/test_core.py tests/test_warp_scatter.py \
      tests/test_packed_grid.py tests/test_energy.py tests/test_deterministic.py tests/test_fused_step.py \
      tests/test_contact.py -k cuda 2>&1 | tail -8 || echo "!! the CUDA tests failed or timed out (exit $?)"
}

fused() {  # the standard rows with the fused step, labelled "fused"
  for spec in "float32 off" "float32 on" "float64 off"; do
    set -- $spec
    timeout 120 python3 benchmarks/throughput.py --device cuda:0 --sizes 23 --variants fused-steps --precision "$1" \
        --energy "$2" --json "$OUT/fused-$1-$2.json" 2>&1 | tail -2 || echo "!! fused $1 ledger $2 failed (exit $?)"
  done
  for energy in off on; do  # Warp's deterministic mode: its cost
    timeout 120 python3 benchmarks/throughput.py --device cuda:0 --sizes 23 --variants deterministic --precision float32 \
        --energy $energy --json "$OUT/determ-float32-$energy.json" 2>&1 | tail -2 || echo "!! deterministic failed (exit $?)"
  done
}

musl() {  # MUSL with the defaults and with the fused step, on the same machine, labelled "musl", "muslfused"
  for energy in off on; do
    for v in "optimised musl" "fused-steps muslfused"; do
      set -- $v
      timeout 120 python3 benchmarks/throughput.py --device cuda:0 --sizes 23 --scheme MUSL --variants "$1" \
          --precision float32 --energy $energy --json "$OUT/$2-float32-$energy.json" 2>&1 | tail -2 \
        || echo "!! MUSL $1 ledger $energy failed (exit $?)"
    done
  done
}

extra() {  # the contact and material rows, printed by throughput.py's own table
  timeout 150 python3 benchmarks/throughput.py --device cuda:0 --sizes 23 --contact --json "$OUT/contact.json" 2>&1 | tail -4 \
    || echo "!! the contact rows failed or timed out (exit $?)"
  timeout 150 python3 benchmarks/throughput.py --device cuda:0 --sizes 23 --materials hypoelastic neo-hookean drucker-prager \
      --json "$OUT/materials.json" 2>&1 | tail -5 || echo "!! the material rows failed or timed out (exit $?)"
}

{
  echo "== device"; nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
  python3 -c "import warp as wp; wp.init(); print('warp', wp.__version__, [str(d) for d in wp.get_devices()])"
  case "$mode" in
    rows) rows "$here" new ;;
    compare)
      for round in 1 2; do
        echo "== round $round: $base"; rows "$base" "base$round"
        echo "== round $round: this tree"; rows "$here" "new$round"
      done ;;
    once|full) echo "== $base"; rows "$base" base1; echo "== this tree"; rows "$here" new1 ;;
    new) echo "== this tree"; rows "$here" new1; echo "== the fused step"; fused ;;
    three) echo "== this tree"; rows "$here" new1 ;;
    short) echo "== this tree"; rows "$here" new1
      for v in "fused-steps fused" "deterministic determ"; do
        set -- $v
        timeout 100 python3 benchmarks/throughput.py --device cuda:0 --sizes 23 --variants "$1" --precision float32 \
            --energy off --json "$OUT/$2-float32-off.json" 2>&1 | tail -2 || echo "!! $1 failed (exit $?)"
      done
      timeout 120 python3 -m pytest -q -p no:cacheprovider tests/test_deterministic.py tests/test_fused_step.py -k cuda 2>&1 \
        | tail -4 || echo "!! the deterministic and fused-step CUDA tests failed (exit $?)" ;;
    musl) echo "== MUSL, unfused and fused step"; musl ;;
    sve) echo "== speed against error on CUDA"
      for scene in bar cantilever; do for prec in float32 float64; do
        timeout 140 python3 benchmarks/speed_vs_error.py --device cuda:0 --scene $scene --precision $prec \
            --out "$OUT/sve-$scene-$prec" 2>&1 | tail -12 || echo "!! speed against error $scene $prec failed (exit $?)"
      done; done ;;
    largest) echo "== the largest scene"
      timeout 570 python3 benchmarks/largest_scene.py --device cuda:0 --max-particles 4.2e8 --json "$OUT/largest.json" 2>&1 \
        | tail -3 || echo "!! the largest scene failed or timed out (exit $?)" ;;
    mpi) echo "== decomposed runs on CUDA"
      python3 -c 'import mpi4py' 2>/dev/null || { ls .whlmpi/*.whl >/dev/null 2>&1 \
        || echo "!! no mpi4py here and no wheels in .whlmpi/: carry .whlmpi in this call"; \
        python3 -m pip install -q --no-index --no-deps --target /tmp/site .whlmpi/*.whl; }
      export PATH=/tmp/site/bin:$PATH
      python3 -c 'from warpmpm.halo import cuda_aware_mpi; print("CUDA-aware MPI:", cuda_aware_mpi())'
      cases="bar:USL:linear:200 bar:MUSL:linear:200 cube:MUSL:linear:60 translate:MUSL:quadratic:60 translate_f32:USL:quadratic:60 translate_traction:MUSL:ugimp:40 spheres:MUSL:linear:60 spheres_groups:MUSL:linear:150 sliding:MUSL:linear:150"
      (cd tests && WARPMPM_TEST_DEVICE=cuda:0 timeout 300 mpiexec -n 2 python3 mpi_scene.py compare $cases 2>&1 | tail -8) \
        || echo "!! the decomposed CUDA runs failed or timed out (exit $?)"
      (cd tests && WARPMPM_TEST_DEVICE=cuda:0 timeout 200 mpiexec -n 2 python3 mpi_scene.py transports translate:MUSL:quadratic:40 \
        translate_f32:USL:quadratic:40 2>&1 | tail -3) || echo "!! the transport comparison failed (exit $?)" ;;
    multi) echo "== one rank a GPU"
      python3 -c 'import mpi4py' 2>/dev/null || python3 -m pip install -q --no-index --no-deps --target /tmp/site .whlmpi/*.whl
      export PATH=/tmp/site/bin:$PATH
      gpus=$(nvidia-smi -L | wc -l)
      python3 -c 'from warpmpm.halo import cuda_aware_mpi; print("CUDA-aware MPI:", cuda_aware_mpi())'
      cases="bar:USL:linear:200 bar_f32:USL:linear:200 cube:MUSL:linear:200 cube_f32:MUSL:linear:200"
      (cd tests && WARPMPM_TEST_DEVICE=cuda timeout 200 mpiexec -n 2 python3 mpi_scene.py compare $cases 2>&1 \
        | tee "$OUT/multi-agreement.jsonl" | tail -4) || echo "!! the 2-GPU agreement runs failed (exit $?)"
      counts=$(for n in 2 4 8; do [ "$n" -le "$gpus" ] && echo $n; done)
      timeout 200 python3 benchmarks/scaling.py --device cuda --ranks $counts --mode strong --log2n 24 --steps 40 \
          --json "$OUT/multi-strong.json" --markdown "$OUT/multi-strong.md" 2>&1 | tail -6 \
        || echo "!! strong scaling failed or timed out (exit $?)"
      timeout 200 python3 benchmarks/scaling.py --device cuda --ranks $counts --mode weak --log2n-per-rank 23 \
          --steps 40 --json "$OUT/multi-weak.json" --markdown "$OUT/multi-weak.md" 2>&1 | tail -6 \
        || echo "!! weak scaling failed or timed out (exit $?)" ;;
    multilargest) echo "== the largest scene on every GPU"
      python3 -c 'import mpi4py' 2>/dev/null || python3 -m pip install -q --no-index --no-deps --target /tmp/site .whlmpi/*.whl
      export PATH=/tmp/site/bin:$PATH
      timeout 585 mpiexec -n "$(nvidia-smi -L | wc -l)" python3 benchmarks/largest_scene.py --device cuda \
          --max-particles 2.1e9 --json "$OUT/multi-largest.json" 2>&1 | tail -3 \
        || echo "!! the largest scene on every GPU failed or timed out (exit $?)" ;;
    suite) echo "== every CUDA test"
      timeout 560 python3 -m pytest -q -p no:cacheprovider tests -k cuda -m "not slow" 2>&1 | tail -15 \
        || echo "!! some CUDA tests failed or timed out (exit $?)" ;;
  esac
  case "$mode" in full|extra) echo "== contact and materials"; extra ;; esac
  case "$mode" in rows|compare|tests) echo "== CUDA tests"; tests ;; esac
  echo "== table (particle-updates/s, 2^23, USL unless labelled musl, hypoelastic; the faster of each row's two windows)"
  python3 - "$OUT" <<'PY'
import glob, json, os, sys
rows = {}
for f in sorted(glob.glob(os.path.join(sys.argv[1], "*-*-*.json"))):
    label, prec, energy = os.path.basename(f)[:-5].split("-")
    for r in json.load(open(f)):
        rows.setdefault((prec, energy), {})[label] = r["updates_per_s"]
labels = sorted({l for v in rows.values() for l in v})
print(f"{'precision':>9} {'ledger':>6} " + " ".join(f"{l:>9}" for l in labels))
for (prec, energy), v in sorted(rows.items()):
    print(f"{prec:>9} {energy:>6} " + " ".join(f"{v.get(l, float('nan')):9.3e}" for l in labels))
PY
} 2>&1 | tee "$OUT/gpu.log"
