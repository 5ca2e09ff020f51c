"""``python -m warpmpm``: run the default scene, the paper's bar (Sec. 4.2) in mode 5.

Runs USF and USL for 10 exact periods on the default device (CUDA when present, else
CPU) and prints the period and energy figures of each.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import warp as wp


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m warpmpm", description=__doc__.splitlines()[0])
    ap.add_argument("--mode", type=int, default=5, help="bar mode n (default 5)")
    ap.add_argument("--periods", type=float, default=10.0, help="exact periods to run (default 10)")
    ap.add_argument("--device", default=None, help="Warp device (default: cuda:0 if present, else cpu)")
    ap.add_argument("--precision", default="float64", choices=["float32", "float64"])
    args = ap.parse_args(argv)

    wp.config.quiet = True
    from .analysis import mean_period
    from .scenes import bar_scene
    from .solver import Simulation

    print(f"warpmpm: the paper's bar (Sec. 4.2), mode {args.mode}, {args.periods:g} periods")
    print(f"{'scheme':6s} {'device':8s} {'period':>8s} {'exact':>8s} {'ratio':>7s} {'E_end/E0':>9s} "
          f"{'steps':>6s} {'wall s':>7s}")
    for scheme in ("USF", "USL"):
        sc = bar_scene(mode=args.mode, scheme=scheme, precision=args.precision, device=args.device)
        sim = Simulation(sc.grid, sc.bodies, sc.config)
        steps = int(round(args.periods * sc.period / sim.dt))
        t0 = time.perf_counter()
        sim.run(steps)
        wall = time.perf_counter() - t0
        t = sim.ledger.terms()
        mass = float(np.sum(sim.particles()["mass"]))
        period = mean_period(t["time"], t["momentum_x"] / mass)
        e_ratio = t["total"][-1] / sim.ledger.energy_initial
        print(f"{scheme:6s} {str(sim.device):8s} {period:8.4f} {sc.period:8.4f} {period / sc.period:7.4f} "
              f"{e_ratio:9.4f} {steps:6d} {wall:7.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
