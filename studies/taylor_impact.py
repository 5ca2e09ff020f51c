"""Study: Taylor impact of a J2 bar on a rigid frictionless wall (issue 8, hard case 7).

For each impact speed: run until the kinetic energy falls below 1% of the initial, then
report the final length against Taylor's estimate, the plastic work accumulated by the
material against the ledger's dissipation, and the energy balance.

    python studies/taylor_impact.py --device cpu
"""

import argparse

import numpy as np

from _common import run_chunked  # noqa: F401  (sets Warp's log level, finds the package)
from warpmpm import Simulation
from warpmpm.scenes.taylor import taylor_scene


def run(speed, cell_size, scheme, device):
    sc = taylor_scene(speed=speed, cell_size=cell_size, scheme=scheme, device=device)
    sim = Simulation(sc.grid, sc.bodies, sc.config)
    e0 = sim.ledger.energy_initial
    while sim.steps < 6000:
        sim.run(100)
        if sim.ledger.terms()["kinetic"][-1] < 0.01 * e0:
            break
    t = sim.ledger.terms()
    p, q = sim.particles(), sim.internal(0)
    plastic_work = float(np.sum(p["volume"] * q[:, 7]))
    return {
        "speed": speed, "dx": cell_size, "scheme": scheme, "steps": sim.steps, "time": sim.time,
        "length_ratio": float(np.max(p["x"][:, 0]) / sc.length), "taylor": sc.taylor_ratio,
        "dissipation": t["cum_dissipation"][-1] / e0, "plastic_work": plastic_work / e0,
        "kinetic": t["kinetic"][-1] / e0, "stored": t["stored"][-1] / e0, "error": t["cum_error"][-1] / e0,
        "max_plastic_strain": float(np.max(q[:, 6])),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default=None)
    ap.add_argument("--speeds", type=float, nargs="+", default=[0.3, 0.45, 0.7])
    ap.add_argument("--cell-sizes", type=float, nargs="+", default=[0.1, 0.05])
    ap.add_argument("--scheme", default="MUSL")
    args = ap.parse_args(argv)
    rows = [run(v, h, args.scheme, args.device) for h in args.cell_sizes for v in args.speeds]
    print("\nTaylor impact (J2, E = 200, ν = 0.3, σ_y = 0.5, ρ = 1; energies over E0)")
    print("| v0 | Δx | steps | L1/L0 | Taylor exp(-ρv²/2σy) | dissipation (ledger) | plastic work (material) "
          "| kinetic | stored | Σ error | max ᾱ |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['speed']:g} | {r['dx']:g} | {r['steps']} | {r['length_ratio']:.4f} | {r['taylor']:.4f} | "
              f"{r['dissipation']:.4f} | {r['plastic_work']:.4f} | {r['kinetic']:.4f} | {r['stored']:.4f} | "
              f"{r['error']:+.4f} | {r['max_plastic_strain']:.3f} |")


if __name__ == "__main__":
    main()
