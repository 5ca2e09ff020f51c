"""Throughput of the standard scene: particle-updates per second (particles × steps / s).

Scene: a free hypoelastic block (E = 1e4, ν = 0.3, ρ = 1) in a breathing motion, 2×2×2
particles per cell, linear hat functions; scheme USL by default. Timing is after warm-up
and compilation, synchronised: the faster of two timed windows of ``steps`` steps each. Prints
a table last and writes JSON with ``--json``.
Per row, ``setup s`` is the scene's construction, which builds its kernels (with
``--cold-cache`` the kernel cache starts empty, in a temporary folder, so the first row of each
kernel set includes code generation and compilation: the compile time), and ``first s`` the
first 4 steps (module loading, CUDA-graph capture).

    python benchmarks/throughput.py --device cpu --sizes 15 16 17
    python benchmarks/throughput.py --device cuda:0 --sizes 15 18 21 24 --precision float32 float64 --energy off on

``--contact``: the block cut in two halves along x (two bodies, half the particles each), in a
slow squeeze so that the halves press on each other, timed twice: in one shared field (no
contact) and with frictionless contact, one field per half (:mod:`warpmpm.contact`); the
``variant`` column says which.

``--bandwidth``: the device's copy bandwidth first (best of ten copies of 1 GiB between two
device arrays; 128 MiB on the CPU), then per row the particle floor, the bytes a particle a
step at least moves (:func:`particle_floor_bytes`: every particle array read once and written
once unless read-only), times the particle-updates per second, against that bandwidth: a lower
bound of the fraction of the device's bandwidth a step uses.
"""

from __future__ import annotations

import argparse
import json
import time

import warp as wp

import warpmpm as mpm
from warpmpm.warp_setup import quiet_warp
from materials import Hypoelastic


VARIANTS = {
    # every optimisation off: one kernel per stage, no sorting, no CUDA graphs
    "simple": dict(fuse=False, sort_interval=0, cuda_graph=False),
    # the defaults: fused stages, sorting by cell on CUDA, CUDA graphs, the warp-summed
    # scatter on CUDA (when sorted), the packed grid (float32)
    "optimised": dict(),
    "no-sort": dict(sort_interval=0),
    "atomic": dict(scatter="atomic"),
    # the atomic scatter with each cell's lanes summed by warp shuffles first
    "warp": dict(scatter="warp"),
    "no-fuse": dict(fuse=False),
    "sort-5": dict(sort_interval=5),
    # float32 node sums packed in vec4s (PerfConfig.packed_grid, float32's default): 2 vector
    # reductions a node sum instead of 7; explicitly, with the atomic and warp scatters
    "packed": dict(packed_grid=True),
    "unpacked": dict(packed_grid=False),  # the defaults with separate grid arrays
    "atomic-packed": dict(scatter="atomic", packed_grid=True),
    "warp-packed": dict(scatter="warp", packed_grid=True),
    # the defaults with each step's last particle pass fused with the next step's scatter
    # (PerfConfig.fuse_steps: --scheme USL or MUSL)
    "fused-steps": dict(fuse_steps=True),
    # Warp's deterministic mode for every kernel: the same bits run to run on CUDA
    "deterministic": dict(deterministic=True),
}
def block_scene(log2_particles: int, scheme: str, precision: str, device: str, energy: bool, material=None,
                variant: str = "optimised"):
    """Cube of k³ cells × 8 particles ≈ 2**log2_particles, in a grid with 2 cells of margin."""
    grid, bodies, cfg, _ = _scene(log2_particles, scheme, precision, device, energy, material, variant, None)
    return grid, bodies, cfg


def halves_scene(log2_particles: int, scheme: str, precision: str, device: str, energy: bool, material=None,
                 variant: str = "optimised", halves: str = "contact"):
    """The block as two bodies (halves along x) in a squeeze: (grid, bodies, config, contact),
    ``halves`` ``"one-field"`` (contact None) or ``"contact"`` (frictionless)."""
    return _scene(log2_particles, scheme, precision, device, energy, material, variant, halves)


def _scene(log2_particles, scheme, precision, device, energy, material, variant, halves):
    cells = max(2, round((2**log2_particles / 8) ** (1 / 3)))
    margin = 2
    n = cells + 2 * margin
    grid = mpm.Grid(cell_size=1.0, cells=(n, n, n))
    c = margin + cells / 2

    def velocity(x):
        return 1e-3 * (x - c)  # slow breathing: stays well inside its cells for the timing

    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, cfl=0.2, precision=precision),
                           run=mpm.RunConfig(energy=energy, ledger_chunk=256),
                           perf=mpm.PerfConfig(**VARIANTS[variant]), device=device)
    mat = material or Hypoelastic(E=1e4, nu=0.3)
    if halves is not None:
        def squeeze(x):
            return -1e-3 * (x - c)

        mid = margin + cells // 2
        bodies = [mpm.Body(mpm.Box((lo, margin, margin), (hi, margin + cells, margin + cells)), mat, density=1.0,
                           ppc=2, velocity=squeeze, name=name)
                  for lo, hi, name in ((margin, mid, "left"), (mid, margin + cells, "right"))]
        return grid, bodies, cfg, (mpm.Contact("frictionless") if halves == "contact" else None)
    body = mpm.Body(mpm.Box((margin,) * 3, (margin + cells,) * 3), mat, density=1.0, ppc=2, velocity=velocity)
    return grid, [body], cfg, None


def _short_name(name: str) -> str:
    # 'forward kernel make_p2g__locals__p2g_67e9541b' -> 'p2g'; memcpy/memset and builtins as Warp names them
    if name.startswith("forward kernel "):
        name = name.removeprefix("forward kernel ").split("__locals__")[-1]
        return name.rsplit("_", 1)[0] if "_" in name else name
    return name


def kernel_times(sim, steps: int = 10) -> dict[str, float]:
    """Milliseconds a step per kernel (and per copy/fill), from ``steps`` steps launched one by
    one (no CUDA graph) plus one sort where the scene sorts, that sort's time spread over its
    interval. CUDA: Warp's event timing (``wp.timing_begin``); CPU: a clock around each launch."""
    times: dict[str, float] = {}
    if sim.device.is_cuda:
        wp.timing_begin(cuda_filter=wp.TIMING_ALL)
    for _ in range(steps):
        for launch in sim.plan.steps[sim.state.parity]:  # one step, eagerly
            call, kernel = launch.call, launch.name.split("__locals__")[-1] if launch.kernel is not None else "fill"
            t0 = time.perf_counter()
            call()
            if not sim.device.is_cuda:
                times[kernel] = times.get(kernel, 0.0) + 1e3 * (time.perf_counter() - t0) / steps
        sim.state.parity ^= 1
    if sim.device.is_cuda:
        for r in wp.timing_end():
            key = _short_name(r.name)
            times[key] = times.get(key, 0.0) + r.elapsed / steps
    if sim.state.sorter is not None:
        # wall clock around the whole sort, synchronised: Warp's event timing does not see the
        # radix sort (a native call, not a kernel launch)
        wp.synchronize_device(sim.device)
        t0 = time.perf_counter()
        sim.state.sorter.sort(sim.state.parity)
        wp.synchronize_device(sim.device)
        times["sort (per step)"] = 1e3 * (time.perf_counter() - t0) / sim.model.sort_interval
    return times


# particle arrays a step reads without changing them (the masses, the loads' base forces and
# points of action, the sort's particle ids between sorts): read once, never written
_READ_ONLY = ("mass", "ids", "load_force_", "load_offset_")


def particle_floor_bytes(sim) -> float:
    """Bytes a particle a step at least moves: each particle array of the state (those a
    checkpoint keeps, so internal variables, APIC's matrices and per-particle energies count
    where the scene has them) read once, and written once unless it is read-only; the two
    position buffers once each (x⁰ read, x¹ written). Grid traffic and any second pass over the
    particles come on top, so floor × particle-updates/s is a lower bound of the bandwidth a
    step achieves."""
    n = sim.state.n
    total = 0
    for key, arr in sim.state._arrays():
        if arr.ndim == 0 or arr.shape[0] != n or arr.size == 0:
            continue  # per-node, per-step or empty
        once = key in ("x0", "x1") or key.startswith(_READ_ONLY)
        total += arr.capacity * (1 if once else 2)
    return total / n


def copy_bandwidth(device, nbytes: int = 1 << 30, repeats: int = 10) -> float:
    """The device's copy bandwidth (bytes read + written a second): the best of ``repeats``
    copies of ``nbytes`` between two arrays on the device."""
    n = nbytes // 4
    src = wp.zeros(n, dtype=wp.float32, device=device)
    dst = wp.empty(n, dtype=wp.float32, device=device)
    wp.copy(dst, src)
    wp.synchronize_device(device)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        wp.copy(dst, src)
        wp.synchronize_device(device)
        best = min(best, time.perf_counter() - t0)
    return 2.0 * n * 4 / best


def measure(log2n, scheme, precision, device, energy, steps, material=None, variant="optimised", material_name="hypoelastic",
            with_kernel_times=False, halves=None):
    t0 = time.perf_counter()
    grid, bodies, cfg, contact = _scene(log2n, scheme, precision, device, energy, material, variant, halves)
    sim = mpm.Simulation(grid, bodies, cfg, contact=contact)
    setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    sim.run(4)  # compile (cold cache), load, capture
    wp.synchronize_device(sim.device)
    first = time.perf_counter() - t0
    # two timed windows, the faster reported: the first window of a process on an H100 ran up
    # to 8x slower than the same row later (clocks and memory pools still warming up; the
    # first row of every benchmark process), which a single window cannot tell from a slow kernel
    walls = []
    for _ in range(2):
        t0 = time.perf_counter()
        sim.run(steps)
        wp.synchronize_device(sim.device)
        walls.append(time.perf_counter() - t0)
    wall = min(walls)
    n = sim.state.n
    return {
        "device": str(sim.device), "device_name": sim.device.name, "particles": n, "steps": steps,
        "scheme": scheme, "precision": precision, "energy": energy, "wall_s": wall, "wall_s_windows": walls,
        "setup_s": setup, "first_s": first,
        "variant": variant if halves is None else f"{variant}/{halves}", "material": material_name,
        "updates_per_s": n * steps / wall, "bytes_per_particle": sim.device_bytes() / n,
        "floor_bytes_per_particle_step": particle_floor_bytes(sim),
        "kernel_ms": kernel_times(sim) if with_kernel_times else None,
    }


def bench_material(name: str):
    """The material of a benchmark row: the standard hypoelastic block, or a built-in model."""
    if name == "hypoelastic":
        return Hypoelastic(E=1e4, nu=0.3)
    import materials

    if name == "j2":
        return materials.J2Plasticity(E=1e4, nu=0.3, yield_stress=5.0, isotropic_hardening=100.0)
    if name == "viscoelastic":
        return materials.Viscoelastic(E=1e4, nu=0.3, weights=(0.3, 0.2, 0.1), times=(0.1, 1.0, 10.0))
    if name == "neo-hookean":
        return materials.NeoHookean(E=1e4, nu=0.3)
    if name == "drucker-prager":
        return materials.DruckerPrager(E=1e4, nu=0.3, friction_angle=30.0, dilatancy_angle=5.0, cohesion=1.0)
    raise ValueError(f"unknown benchmark material {name!r}: hypoelastic, j2, viscoelastic, neo-hookean, drucker-prager")


def default_steps(log2n: int, device: str) -> int:
    """Timed steps: ~4e6 particle-steps on the CPU (10..200); on CUDA ~6e8, in whole multiples
    of the default sort interval (20), 40..200, so each timed window holds whole sort periods."""
    if "cuda" in str(device):
        return 20 * int(min(10, max(2, round(6e8 / 2**log2n / 20))))
    return int(min(200, max(10, 4e6 / 2**log2n)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default=None)
    ap.add_argument("--sizes", type=int, nargs="+", default=[15, 16, 17], help="log2 of particle counts")
    ap.add_argument("--precision", nargs="+", default=["float32"])
    ap.add_argument("--energy", nargs="+", default=["off"], choices=["off", "on"])
    ap.add_argument("--scheme", default="USL")
    ap.add_argument("--steps", type=int, default=None, help="timed steps (default: see default_steps)")
    ap.add_argument("--variants", nargs="+", default=["optimised"], choices=list(VARIANTS))
    ap.add_argument("--materials", nargs="+", default=["hypoelastic"],
                    choices=["hypoelastic", "j2", "viscoelastic", "neo-hookean", "drucker-prager"],
                    help="the block's materials, each with bench_material's parameters (default hypoelastic)")
    ap.add_argument("--contact", action="store_true",
                    help="time the two-halves scene in one field and with contact instead of the block")
    ap.add_argument("--json", default=None)
    ap.add_argument("--kernel-times", action="store_true",
                    help="after each row's timing, print milliseconds a step per kernel (10 steps launched one by one)")
    ap.add_argument("--bandwidth", action="store_true",
                    help="measure the device's copy bandwidth first and give each row's particle floor "
                         "(bytes a particle a step at least moves) × particle-updates/s against it")
    ap.add_argument("--cold-cache", action="store_true",
                    help="start from an empty kernel cache (a temporary folder, removed at exit), so 'setup s' "
                         "includes code generation and compilation")
    args = ap.parse_args(argv)
    if args.cold_cache:  # before Warp initialises: it reads the cache path then
        import os
        import tempfile

        import atexit
        import shutil

        cold = tempfile.mkdtemp(prefix="warpmpm-cold-cache-")
        atexit.register(shutil.rmtree, cold, ignore_errors=True)
        os.environ["WARP_CACHE_PATH"] = cold
    quiet_warp()
    device = args.device or mpm.default_device()
    copy_bw = None
    if args.bandwidth:
        copy_bw = copy_bandwidth(device, (1 << 30) if wp.get_device(device).is_cuda else (1 << 27))
        print(f"copy bandwidth of {device}: {copy_bw / 1e9:.1f} GB/s (read + written)", flush=True)
    rows = []
    for mat_name in args.materials:
        material = bench_material(mat_name)
        for variant in args.variants:
            for prec in args.precision:
                for en in args.energy:
                    for s, halves in [(s, h) for s in args.sizes
                                      for h in (("one-field", "contact") if args.contact else (None,))]:
                        steps = args.steps or default_steps(s, device)
                        try:
                            rows.append(measure(s, args.scheme, prec, device, en == "on", steps, material, variant, mat_name,
                                                args.kernel_times, halves))
                        except Exception as exc:  # out of memory at the largest sizes: report and go on
                            print(f"  2^{s} {prec} ledger={en} {variant} {halves or ''}: failed: {exc}", flush=True)
                            continue
                        r = rows[-1]
                        if copy_bw is not None:
                            r["copy_bandwidth"] = copy_bw
                            r["floor_bandwidth"] = r["floor_bytes_per_particle_step"] * r["updates_per_s"]
                        print(f"  {r['particles']:>9d} particles {mat_name} {r['variant']} {prec} ledger={en}: "
                              f"{r['updates_per_s']:.3e} /s", flush=True)
                        if r["kernel_ms"]:
                            total = sum(r["kernel_ms"].values())
                            print("    ms a step: " + ", ".join(f"{k} {v:.3f}" for k, v in
                                                            sorted(r["kernel_ms"].items(), key=lambda kv: -kv[1]))
                                  + f" (sum {total:.3f})", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    print(f"\nthroughput, scheme {args.scheme}, device {rows[0]['device']} ({rows[0]['device_name']})")
    print(f"{'material':>12s} {'variant':>18s} {'particles':>10s} {'precision':>9s} {'ledger':>6s} {'steps':>6s} "
          f"{'updates/s':>11s} {'B/particle':>10s} {'setup s':>8s} {'first s':>8s}")
    for r in rows:
        print(f"{r['material']:>12s} {r['variant']:>18s} {r['particles']:>10d} {r['precision']:>9s} "
              f"{('on' if r['energy'] else 'off'):>6s} {r['steps']:>6d} "
              f"{r['updates_per_s']:>11.3e} {r['bytes_per_particle']:>10.1f} {r['setup_s']:>8.2f} {r['first_s']:>8.2f}")
    if copy_bw is not None:
        print(f"\nparticle floor (bytes a particle a step at least moves) × updates/s, against the copy "
              f"bandwidth {copy_bw / 1e9:.1f} GB/s")
        for r in rows:
            print(f"{r['material']:>12s} {r['variant']:>18s} {r['precision']:>9s} {('on' if r['energy'] else 'off'):>6s} "
                  f"{r['floor_bytes_per_particle_step']:7.1f} B  {r['floor_bandwidth'] / 1e9:8.1f} GB/s  "
                  f"{100 * r['floor_bandwidth'] / copy_bw:5.1f} %")


if __name__ == "__main__":
    main()
