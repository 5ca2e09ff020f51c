"""The largest scene one device holds: the free cube of :mod:`warpmpm.scenes.cube` (hypoelastic,
Jaumann rate, every face free) in pure torsional vibration, run for one period, with its
throughput, device bytes a particle and energy ledger.

Without ``--cells`` the cube's size comes from the device's free memory: three small probe
scenes (two that differ only in their empty margin, and a larger cube) give the fixed device
bytes and the bytes a particle and a grid node of this configuration (``Simulation.device_bytes``:
particle, grid and ledger arrays), and the largest edge whose particles and grid take at most
``--fill`` of the free memory is run. The margin is the torsion's displacement amplitude
(``twist_speed`` × period / 2π) plus three cells, so the grid holds little more than the cube:
the spin and drift of the gallery's cube are off here (they would need a margin of tens of cells
at this resolution). Prints one table row and, with ``--json``, writes it.

    python3 benchmarks/largest_scene.py --device cuda:0                 # fill the GPU
    python3 benchmarks/largest_scene.py --device cpu --cells 12 --periods 0.2   # a quick check
    mpiexec -n 8 python3 benchmarks/largest_scene.py --device cuda              # one rank a GPU

Under ``mpiexec -n N`` the cube is split between N ranks, each on a device of its own
(``--device cuda``: ``cuda:<the rank's index on its host>``), and sized from the smallest free
memory of any rank's device, N times over; rank 0 prints the row. Each rank samples only its own
particles and its share of the scene's set-up scan (:func:`warpmpm.sampling.split_scan`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from warpmpm.warp_setup import init_warp  # noqa: E402

PPC = 2  # particles per cell along each axis (8 a cell), as the gallery's cube


def _scene(cells: int, margin: int, precision: str, device: str, energy: bool, scheme: str,
           side: float = 0.2, E: float = 1e6, nu: float = 0.3, density: float = 1000.0, twist_speed: float = 0.5):
    """(grid, bodies, config, period): the gallery cube's torsional mode alone, in SI units, its
    velocity field written for the torsion (a scene of 1e8 particles spends its set-up in numpy)."""
    import warpmpm as mpm
    from materials import Hypoelastic

    dx = side / cells
    n = cells + 2 * margin
    grid = mpm.Grid(cell_size=dx, cells=(n, n, n), origin=(0.0, 0.0, 0.0))
    lo = np.full(3, margin * dx)
    c = lo + side / 2
    tau = twist_speed / (side / 2 * side / np.sqrt(2))  # the corners' speed is twist_speed

    def torsion(x):
        # v = τ (z − z_c) ẑ × (x − c): opposite twists of the top and bottom halves
        r = x - c
        v = np.empty_like(x)
        v[:, 0] = -tau * r[:, 2] * r[:, 1]
        v[:, 1] = tau * r[:, 2] * r[:, 0]
        v[:, 2] = 0.0
        return v

    body = mpm.Body(mpm.Box(tuple(lo), tuple(lo + side)), Hypoelastic(E=E, nu=nu, rate="jaumann"),
                    density=density, ppc=PPC, velocity=torsion, name="cube")
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, dt=None, cfl=0.5, precision=precision),
                              run=mpm.RunConfig(energy=energy), device=device)
    period = 2 * side / np.sqrt(E / (2 * (1 + nu)) / density)  # the cube scene's estimate 2a / c_s
    return grid, [body], config, float(period)


def _margin(cells: int, twist_speed: float = 0.5, side: float = 0.2) -> int:
    """Empty cells around the cube: the torsion's displacement amplitude plus three."""
    period = _scene(2, 1, "float64", "cpu", False, "MUSL")[3]
    amplitude = twist_speed * period / (2 * math.pi)
    return int(math.ceil(amplitude / (side / cells))) + 3


def _simulation(sc, comm=None):
    import warpmpm as mpm

    return mpm.Simulation(*sc[:3], comm=comm)


def bytes_model(precision: str, device: str, energy: bool, scheme: str) -> tuple[float, float, float]:
    """(fixed bytes, bytes a particle, bytes a grid node) of the device arrays, from three small
    probes: two of 8 cells whose margins differ (same particles, more nodes) and one of 12 cells
    (the ledger's buckets and the like are a fixed size)."""
    rows, held = [], []
    for cells, margin in ((8, 2), (8, 6), (12, 2)):
        sc = _scene(cells, margin, precision, device, energy, scheme)
        sim = _simulation(sc)
        rows.append((1.0, sim.n_particles, float(np.prod(sc[0].nodes))))
        held.append(float(sim.device_bytes()))
        del sim
    fixed, per_particle, per_node = np.linalg.solve(np.array(rows), np.array(held))
    return float(fixed), float(per_particle), float(per_node)


def free_bytes(device: str) -> int:
    import warp as wp

    d = wp.get_device(device)
    if d.is_cuda:
        return int(d.free_memory)
    return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))


def fit_cells(fixed: float, per_particle: float, per_node: float, budget: float, max_particles: float = math.inf) -> int:
    """The largest cube edge (cells) whose particles and grid fit ``budget`` bytes, with at most
    ``max_particles`` particles."""
    cells = 8
    while True:
        c = cells + 1
        n = (c * PPC) ** 3
        nodes = (c + 2 * _margin(c) + 1) ** 3
        if fixed + per_particle * n + per_node * nodes > budget or n > max_particles:
            return cells
        cells = c


def _min_op():
    from mpi4py import MPI

    return MPI.MIN


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default=None, help="default: cuda:0 when present, else cpu")
    ap.add_argument("--cells", type=int, default=None, help="cube edge in cells (default: the largest that fits)")
    ap.add_argument("--fill", type=float, default=0.8, help="fraction of the free memory the fitted cube may take")
    ap.add_argument("--max-particles", type=float, default=math.inf,
                    help="without --cells, at most this many (the host samples the particles at ~1 µs each)")
    ap.add_argument("--precision", default="float32", choices=["float32", "float64"])
    ap.add_argument("--scheme", default="MUSL")
    ap.add_argument("--energy", default="on", choices=["on", "off"])
    ap.add_argument("--periods", type=float, default=1.0)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if not 0.0 < a.fill <= 0.95:
        raise SystemExit(f"--fill must be in (0, 0.95], got {a.fill}")
    if a.periods <= 0:
        raise SystemExit(f"--periods must be positive, got {a.periods}")
    init_warp()
    import warp as wp

    from warpmpm.io import energy_balance

    from warpmpm.decomposition import launched_world

    comm = launched_world()  # under mpiexec -n N: one rank a device, the cube split between them
    size = 1 if comm is None else comm.size
    cuda = wp.get_cuda_device_count() > 0
    device = a.device or ("cuda:0" if cuda else "cpu")
    probe = device  # where this process measures its bytes and free memory: its own GPU on a rank
    if comm is not None and device == "cuda":
        from mpi4py import MPI

        probe = f"cuda:{comm.Split_type(MPI.COMM_TYPE_SHARED).Get_rank() % wp.get_cuda_device_count()}"
    energy = a.energy == "on"
    fixed, per_particle, per_node = bytes_model(a.precision, probe, energy, a.scheme)
    free = free_bytes(probe) if comm is None else comm.allreduce(free_bytes(probe), op=_min_op())
    # N ranks hold the cube's particles and grid between them, each its fixed part
    cells = a.cells if a.cells is not None else fit_cells(size * fixed, per_particle, per_node, size * a.fill * free,
                                                          a.max_particles)
    margin = _margin(cells)
    t0 = time.perf_counter()
    sc = _scene(cells, margin, a.precision, device, energy, a.scheme)
    sim = _simulation(sc, comm)
    setup = time.perf_counter() - t0
    n = sim.n_particles
    steps = max(int(math.ceil(a.periods * sc[3] / sim.dt)), 4)  # two to warm up, at least two timed
    sim.run(2)  # compile, load, capture
    wp.synchronize_device(sim.device)
    if comm is not None:
        comm.Barrier()
    t0 = time.perf_counter()
    sim.run(steps - 2)
    wp.synchronize_device(sim.device)
    if comm is not None:
        comm.Barrier()
    wall = time.perf_counter() - t0
    held = sim.device_bytes() if comm is None else comm.allreduce(sim.device_bytes())
    if energy:  # the ledger's closing figure (Eq. 17 over E₀), read on every rank alike
        t = sim.ledger.terms()
        energy_error = float(t["cum_error"][-1] / sim.ledger.energy_initial)
    if comm is not None and comm.rank != 0:
        return None
    row = {"device": str(sim.device), "device_name": sim.device.name, "warp": wp.__version__, "ranks": size,
           "precision": a.precision, "scheme": a.scheme, "energy": energy, "cells": cells, "margin": margin,
           "particles": n, "nodes": int(np.prod(sc[0].nodes)), "steps": steps, "period_s": sc[3],
           "dt": sim.dt, "setup_s": setup, "wall_s": wall, "updates_per_s": n * (steps - 2) / wall,
           "bytes_per_particle": held / n, "model_bytes_fixed": fixed, "model_bytes_per_particle": per_particle,
           "model_bytes_per_node": per_node, "device_bytes": held, "free_bytes_before": free}
    if energy:
        row["energy_relative_error"] = energy_error
        if comm is None:  # the same books from the particles themselves (gathered: one process only)
            row["energy_relative_error_particles"] = energy_balance(sim)["relative_error"]
    print(f"{'device':>10} {'ranks':>5} {'particles':>12} {'cells':>5} {'steps':>6} {'updates/s':>10} {'B/particle':>10} "
          f"{'GB held':>8} {'setup s':>8} {'energy err':>10}")
    print(f"{row['device_name'][:10]:>10} {size:5d} {n:12,d} {cells:5d} {steps:6d} {row['updates_per_s']:10.3e} "
          f"{row['bytes_per_particle']:10.1f} {row['device_bytes'] / 1e9:8.2f} {setup:8.1f} "
          f"{row.get('energy_relative_error', float('nan')):+10.2e}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(row, f, indent=1)
    return row


if __name__ == "__main__":
    main()
