"""Cost of the materials: particle-updates per second (particles × steps / s) of one scene
made of hypoelastic, J2 and viscoelastic material.

Scene: a free block of k³ cells × 8 particles (E = 1e4, ν = 0.3, ρ = 1), linear hat
functions, scheme USL, float32, energy ledger off, moving with a slow breathing plus
simple-shear velocity field so that every particle deforms deviatorically. Materials:

* ``hypoelastic``, and with the Jaumann rate;
* ``J2 elastic``: J2 with yield_stress = inf (the elastic branch of the return mapping);
* ``J2 plastic``: J2 with a tiny yield stress and hardening, so that every particle takes the
  plastic branch (radial return + consistent tangent) every step;
* ``visco 1-term`` and ``visco 3-term``: generalized Maxwell with 1 and 3 Prony terms.

Timing is after compilation and warm-up, synchronised; the table is printed last::

    PYTHONPATH=. python3 benchmarks/materials_speed.py                 # cpu, 2**15 particles
    PYTHONPATH=. python3 benchmarks/materials_speed.py --device cuda:0 --log2n 21
"""

import argparse
import math
import time

import numpy as np
import warp as wp

import warpmpm as mpm
from warpmpm.warp_setup import quiet_warp
from materials import Hypoelastic, J2Plasticity, Viscoelastic

E, NU = 1e4, 0.3


def materials():
    return {
        "hypoelastic": Hypoelastic(E=E, nu=NU),
        "hypoelastic jaumann": Hypoelastic(E=E, nu=NU, rate="jaumann"),
        "J2 elastic": J2Plasticity(E=E, nu=NU, yield_stress=math.inf),
        "J2 plastic": J2Plasticity(E=E, nu=NU, yield_stress=1e-9 * E, isotropic_hardening=0.01 * E,
                                   kinematic_hardening=0.01 * E),
        "visco 1-term": Viscoelastic(E=E, nu=NU, weights=[0.5], times=[0.1]),
        "visco 3-term": Viscoelastic(E=E, nu=NU, weights=[0.2, 0.2, 0.2], times=[0.01, 0.1, 1.0]),
    }


def block_scene(material, log2n: int, precision: str, device: str, scheme: str):
    cells = max(2, round((2**log2n / 8) ** (1 / 3)))
    margin = 2
    n = cells + 2 * margin
    grid = mpm.Grid(cell_size=1.0, cells=(n, n, n))
    c = margin + cells / 2

    def velocity(x):
        v = 1e-3 * (x - c)  # breathing
        v[:, 0] += 1e-3 * (x[:, 1] - c)  # simple shear: deviatoric strain every step
        return v

    body = mpm.Body(mpm.Box((margin,) * 3, (margin + cells,) * 3), material, density=1.0, ppc=2, velocity=velocity)
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, cfl=0.2, precision=precision),
                           run=mpm.RunConfig(energy=False),
                           device=device)
    return mpm.Simulation(grid, [body], cfg)


def measure(name, material, log2n, precision, device, scheme, steps, repeats):
    t0 = time.perf_counter()
    sim = block_scene(material, log2n, precision, device, scheme)
    sim.run(4)  # compile, load, capture
    wp.synchronize_device(sim.device)
    setup = time.perf_counter() - t0
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sim.run(steps)
        wp.synchronize_device(sim.device)
        walls.append(time.perf_counter() - t0)
    wall = min(walls)
    plastic = None
    if isinstance(material, J2Plasticity):
        plastic = float(np.mean(sim.internal(0)[:, 6] > 0))
    return {"material": name, "particles": sim.state.n, "steps": steps, "wall_s": wall, "setup_s": setup,
            "updates_per_s": sim.state.n * steps / wall, "internal": material.n_internal, "plastic": plastic,
            "device": f"{sim.device} ({sim.device.name})"}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu", help="Warp device: cpu (default), cuda:0, ...")
    ap.add_argument("--log2n", type=int, default=15, help="log2 of the particle count (default 15)")
    ap.add_argument("--precision", default="float32", choices=["float32", "float64"])
    ap.add_argument("--scheme", default="USL")
    ap.add_argument("--steps", type=int, default=None, help="timed steps per repeat (default: by size and device)")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats; the best is reported")
    ap.add_argument("--only", nargs="+", default=None, help="subset of materials by name")
    args = ap.parse_args(argv)
    quiet_warp()
    mats = materials()
    names = args.only or list(mats)
    for n in names:
        if n not in mats:
            raise SystemExit(f"unknown material {n!r}: choose from {list(mats)}")
    steps = args.steps or int(min(400, max(10, (2e9 if "cuda" in args.device else 2e6) / 2**args.log2n)))
    rows = []
    for name in names:
        r = measure(name, mats[name], args.log2n, args.precision, args.device, args.scheme, steps, args.repeats)
        rows.append(r)
        print(f"  {name:<20s} {r['updates_per_s']:.3e} particle-updates/s", flush=True)
    base = next((r["updates_per_s"] for r in rows if r["material"] == "hypoelastic"), rows[0]["updates_per_s"])
    print(f"\nmaterials speed: {rows[0]['particles']} particles, {steps} steps x best of {args.repeats}, "
          f"{args.scheme}, {args.precision}, ledger off, device {rows[0]['device']}")
    print(f"{'material':<20s} {'n_internal':>10s} {'plastic':>8s} {'updates/s':>11s} {'vs hypo':>8s} {'setup s':>8s}")
    for r in rows:
        plastic = "-" if r["plastic"] is None else f"{r['plastic'] * 100:.0f}%"
        print(f"{r['material']:<20s} {r['internal']:>10d} {plastic:>8s} {r['updates_per_s']:>11.3e} "
              f"{r['updates_per_s'] / base:>8.2f} {r['setup_s']:>8.2f}")
    return rows


if __name__ == "__main__":
    main()
