"""Streaming through the grid: a body filling a fully periodic grid, translating rigidly.

Every node carries the same mass and, in exact arithmetic, the same velocity, so the motion
stays a rigid translation for ever. In floating point the particles' positions relative to
the grid change every step, and with the FLIP transfer a round-off disturbance can grow: the
finite-grid ("ringing") instability of FLIP for material streaming through a grid (Brackbill
1988). Hypoelastic E = 10⁴, ν = 0.3, ρ = 1 (c = 116), a 4³ periodic grid of Δx = 0.1, 2
particles a cell and axis, velocity along (3, 2, 1), float32, the default CFL 0.5.

    PYTHONPATH=. python3 studies/streaming.py                 # ~2 min on a 2-core CPU
    PYTHONPATH=. python3 studies/streaming.py --steps 1500

Table (printed last): scheme, transfer (FLIP fraction), speed |v|/c, and E/E₀ every 500 steps
(or where the run was stopped).
"""

import argparse
import sys
import warnings

import numpy as np
from _common import energy_every, markdown

import warpmpm as mpm
from materials import Hypoelastic

CASES = [("MUSL", "FLIP", None, 0.32), ("MUSL", "FLIP", 0.99, 0.32), ("MUSL", "FLIP", 0.95, 0.32),
         ("MUSL", "PIC", None, 0.32), ("MUSL", "APIC", None, 0.32), ("USF", "FLIP", None, 0.32),
         ("USL", "FLIP", None, 0.32), ("MUSL", "FLIP", None, 0.032)]


def streaming(scheme, transfer, fraction, mach, steps, device=None, precision="float32"):
    material = Hypoelastic(E=1e4, nu=0.3)
    c = material.wave_speed(1.0)
    grid = mpm.Grid(0.1, (4, 4, 4), boundaries={f: "periodic" for f in ("x-", "x+", "y-", "y+", "z-", "z+")})
    u = np.array([3.0, 2.0, 1.0]) / np.sqrt(14.0) * mach * c
    body = mpm.Body(mpm.Box((0, 0, 0), (0.4, 0.4, 0.4)), material, density=1.0, ppc=2, velocity=tuple(u))
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, precision=precision, transfer=transfer,
                                                     flip_fraction=fraction),
                           run=mpm.RunConfig(energy=True, check_interval=100), device=device)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # USL's free-surface warning: here there is no free surface
        sim = mpm.Simulation(grid, [body], cfg)
    return energy_every(sim, steps, 500)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--device", default=None)
    args = ap.parse_args(argv)
    rows = []
    for scheme, transfer, fraction, mach in CASES:
        energies, outcome, steps = streaming(scheme, transfer, fraction, mach, args.steps, args.device)
        cells = " ".join(f"{e:.3f}" for e in energies)
        if outcome != "ok":
            cells += f" (stopped at step {steps}: {outcome.split(':')[0]})"
        rows.append([scheme, transfer + ("" if fraction is None else f" {fraction}"), f"{mach:g}", cells])
        print(*rows[-1], flush=True)
    print(markdown(["scheme", "transfer", "|v|/c", "E/E₀ every 500 steps"], rows))


if __name__ == "__main__":
    sys.exit(main())
