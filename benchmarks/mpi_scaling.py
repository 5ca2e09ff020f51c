"""Strong scaling over MPI ranks on the CPU: particle-updates per second (particles × steps / s)
of the standard block (:func:`throughput.block_scene`: a free hypoelastic block in a slow
breathing motion, 2×2×2 particles per cell, linear hat, USL) split over the ranks of
``mpiexec``, with the share of the step spent in halo exchanges and migration (rank 0's host
time in them over the timed window), and the busiest rank's own CPU time (on a machine shared
with other work, wall time counts theirs too). Timing is after warm-up (kernels built, the
first steps run), between barriers: the faster of two windows of ``--steps`` steps.

    python benchmarks/mpi_scaling.py --size 16                  # one process, no MPI
    mpiexec -n 2 python benchmarks/mpi_scaling.py --size 16     # two ranks

Prints one line per size and writes JSON with ``--json`` (rank 0).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from throughput import block_scene  # noqa: E402

import warpmpm as mpm  # noqa: E402
from warpmpm.warp_setup import quiet_warp  # noqa: E402


def _max_op():
    from mpi4py import MPI

    return MPI.MAX


def measure(log2n: int, scheme: str, precision: str, energy: bool, steps: int, comm) -> dict:
    grid, bodies, cfg = block_scene(log2n, scheme, precision, "cpu", energy)
    sim = mpm.Simulation(grid, bodies, cfg, comm=comm)
    n = sim.model.n_particles
    sim.run(4)  # warm-up: modules loaded, first steps
    best = None
    for _ in range(2):
        c0 = sim.communication
        if comm is not None:
            comm.Barrier()
        t0, p0 = time.perf_counter(), time.process_time()
        sim.run(steps)
        cpu = time.process_time() - p0  # this rank's own CPU time: what it computed (and polled)
        if comm is not None:
            comm.Barrier()
            cpu = comm.allreduce(cpu, op=_max_op())
        dt = time.perf_counter() - t0
        c1 = sim.communication
        halo = c1["halo_seconds"] - c0["halo_seconds"]
        mig = c1["migration_seconds"] - c0["migration_seconds"]
        if best is None or dt < best[0]:
            best = (dt, halo, mig, cpu)
    dt, halo, mig, cpu = best
    return {"log2_particles": log2n, "particles": n, "ranks": 1 if comm is None else comm.size,
            "blocks": list(sim.domain.ranks) if sim.domain is not None else [1, 1, 1], "scheme": scheme,
            "precision": precision, "energy": energy, "steps": steps, "seconds": dt,
            "particle_updates_per_s": n * steps / dt,
            "cpu_seconds_max_rank": cpu, "load_average": os.getloadavg()[0], "halo_share": halo / dt, "migration_share": mig / dt,
            "migrated": sim.communication["migrated"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[16], help="log2 of the particle counts")
    ap.add_argument("--scheme", default="USL")
    ap.add_argument("--precision", default="float32")
    ap.add_argument("--energy", choices=["on", "off"], default="off")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--json", default=None, help="write the rows here (rank 0)")
    a = ap.parse_args(argv)
    quiet_warp()
    comm = None
    try:
        from mpi4py import MPI

        comm = MPI.COMM_WORLD if MPI.COMM_WORLD.size > 1 else None
    except ImportError:
        pass
    rows = [measure(k, a.scheme, a.precision, a.energy == "on", a.steps, comm) for k in a.sizes]
    if comm is None or comm.rank == 0:
        for r in rows:
            print(f"2^{r['log2_particles']} particles ({r['particles']}), {r['ranks']} rank(s) {r['blocks']}, "
                  f"{r['precision']}, {r['scheme']}, ledger {'on' if r['energy'] else 'off'}: "
                  f"{r['particle_updates_per_s']:.3e} particle-updates/s; halo {100 * r['halo_share']:.1f}%, "
                  f"migration {100 * r['migration_share']:.1f}% of the step; busiest rank's CPU time "
                  f"{r['cpu_seconds_max_rank']:.2f} s of {r['seconds']:.2f} s wall; load average "
                  f"{r['load_average']:.1f}", flush=True)
        if a.json:
            pathlib.Path(a.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
