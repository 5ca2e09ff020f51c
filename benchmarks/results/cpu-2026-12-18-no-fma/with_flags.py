"""benchmarks/throughput.py with CPU compiler flags appended to Warp's global ones: the first
argument is the flags ("default": none), the rest go to throughput.py. Only where the
solver's kernels take Warp's global flags (the commit before they carried their own)."""

import pathlib
import runpy
import sys

import warp as wp

extra = sys.argv.pop(1)
if extra != "default":
    wp.config.cpu_compiler_flags = (wp.config.cpu_compiler_flags or "-march=native") + " " + extra
sys.argv[0] = str(pathlib.Path(__file__).resolve().parents[2] / "throughput.py")
runpy.run_path(sys.argv[0], run_name="__main__")
