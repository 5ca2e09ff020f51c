"""Compile time of the standard scene's kernels, for the CPU and for CUDA, on any machine.

Every row builds the standard scene (``throughput.block_scene``: hypoelastic block, USL,
linear hat) with an empty kernel cache (a temporary folder, removed at exit) and records every
kernel its first steps launch. ``cpu s``: code generation and compilation for the CPU (the
scene's construction and first step, as a user waits for them). ``cuda s``: code generation
and NVRTC compilation of the same kernels to sm_90 machine code (H100/H200), which Warp can do
without a GPU or a driver, so the figure is measured here; on a GPU machine the first launch
pays it (plus loading). Rows run in one process in order, so a kernel shared with an earlier
row (the clock, the grid update) is not compiled twice: ``modules`` counts the new ones. The first
row also pays Warp's one-time start-up (a few seconds).

    python benchmarks/compile_time.py
    python benchmarks/compile_time.py --variants optimised simple --precision float32 float64 --energy off on
"""

import argparse
import atexit
import os
import shutil
import sys
import tempfile
import time

COLD = tempfile.mkdtemp(prefix="warpmpm-compile-time-")
atexit.register(shutil.rmtree, COLD, ignore_errors=True)
os.environ["WARP_CACHE_PATH"] = COLD  # before Warp initialises: it reads the cache path then

import warpmpm as mpm  # noqa: E402
from warpmpm.warp_setup import quiet_warp  # noqa: E402
from warpmpm.cuda_codegen import compile_for_cuda, nvrtc_available, recording_launches  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from throughput import VARIANTS, block_scene  # noqa: E402

ARCH = 90


def measure(variant: str, precision: str, energy: bool, seen: set, cuda_dir: str) -> dict:
    with recording_launches() as launched:
        t0 = time.perf_counter()
        sim = mpm.Simulation(*block_scene(12, "USL", precision, "cpu", energy, variant=variant))
        sim.run(1)
        cpu_s = time.perf_counter() - t0
    modules = [(m, bd) for key, (m, bd) in {(id(k.module), bd): (k.module, bd) for k, bd in launched}.items()
               if key not in seen]
    seen.update((id(m), bd) for m, bd in modules)
    cuda_s = float("nan")
    if nvrtc_available(ARCH):
        t0 = time.perf_counter()
        for m, bd in modules:
            compile_for_cuda(m, bd, ARCH, cuda_dir, use_ptx=False)  # machine code, as a GPU run builds
        cuda_s = time.perf_counter() - t0
    return {"variant": variant, "precision": precision, "energy": energy, "modules": len(modules),
            "cpu_s": cpu_s, "cuda_s": cuda_s}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="+", default=["optimised", "simple"], choices=list(VARIANTS))
    ap.add_argument("--precision", nargs="+", default=["float32", "float64"])
    ap.add_argument("--energy", nargs="+", default=["off", "on"], choices=["off", "on"])
    args = ap.parse_args(argv)
    quiet_warp()
    cuda_dir = os.path.join(COLD, f"sm{ARCH}")
    seen, rows = set(), []
    for variant in args.variants:
        for precision in args.precision:
            for en in args.energy:
                rows.append(measure(variant, precision, en == "on", seen, cuda_dir))
    print(f"\ncompile time, standard scene (USL, linear hat), empty kernel cache; CUDA: NVRTC to sm_{ARCH}"
          + ("" if nvrtc_available(ARCH) else " (not available in this Warp build)"))
    print(f"{'variant':>9s} {'precision':>9s} {'ledger':>6s} {'modules':>7s} {'cpu s':>7s} {'cuda s':>7s}")
    for r in rows:
        print(f"{r['variant']:>9s} {r['precision']:>9s} {('on' if r['energy'] else 'off'):>6s} {r['modules']:>7d} "
              f"{r['cpu_s']:>7.2f} {r['cuda_s']:>7.2f}")
    print(f"{'total':>9s} {'':>9s} {'':>6s} {sum(r['modules'] for r in rows):>7d} "
          f"{sum(r['cpu_s'] for r in rows):>7.2f} {sum(r['cuda_s'] for r in rows):>7.2f}")


if __name__ == "__main__":
    main()
