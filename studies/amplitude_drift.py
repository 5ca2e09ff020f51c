"""Energy drift of a vibrating bar whose free end crosses cells, over many periods.

A bar 0.8 long on Δx = 0.1 (2 × 2 cells across, 2 particles a cell and axis), fixed at x = 0,
free at its other end, starts in its first axial mode with v₀ = 0.05 c: the free end's
amplitude is about Δx/4, so its last particles cross cells every period (the cell-crossing
study's threshold for USL). Hypoelastic E = 10⁴, ν = 0.3, ρ = 1, float64, linear hat.

    PYTHONPATH=. python3 studies/amplitude_drift.py                 # ~4 min on a 2-core CPU
    PYTHONPATH=. python3 studies/amplitude_drift.py --steps 27000   # the long version

Table (printed last): scheme, CFL, E/E₀ every 3000 steps (3000 steps are ~45 periods at
CFL 0.5), or where the run was stopped.
"""

import argparse
import sys

import numpy as np
from _common import energy_every, markdown

import warpmpm as mpm
from materials import Hypoelastic

CASES = [("USF", 0.5), ("USF", 0.25), ("MUSL", 0.5)]


def drift(scheme, cfl, steps, device=None):
    material = Hypoelastic(E=1e4, nu=0.3)
    v0 = 0.05 * material.wave_speed(1.0)
    grid = mpm.Grid(cell_size=0.1, cells=(10, 4, 4), boundaries={"x-": "fixed"})
    body = mpm.Body(mpm.Box((0.0, 0.1, 0.1), (0.8, 0.3, 0.3)), material, density=1.0, ppc=2,
                    velocity=lambda x: np.c_[v0 * np.sin(np.pi * x[:, 0] / 1.6), 0 * x[:, :2]])
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, precision="float64", cfl=cfl),
                           run=mpm.RunConfig(energy=True, check_interval=500), device=device)
    sim = mpm.Simulation(grid, [body], cfg)
    return energy_every(sim, steps, 3000)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=9000)
    ap.add_argument("--device", default=None)
    args = ap.parse_args(argv)
    rows = []
    for scheme, cfl in CASES:
        energies, outcome, steps = drift(scheme, cfl, args.steps, args.device)
        cells = " ".join(f"{e:.3f}" for e in energies)
        if outcome != "ok":
            cells += f" (stopped at step {steps}: {outcome.split(':')[0]})"
        rows.append([scheme, f"{cfl:g}", cells])
        print(*rows[-1], flush=True)
    print(markdown(["scheme", "CFL", "E/E₀ every 3000 steps"], rows))


if __name__ == "__main__":
    sys.exit(main())
