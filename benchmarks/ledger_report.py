"""The energy-ledger figures of the paper's problems, and the ledger's cost.

Prints, for the single material point (Sec. 4.1) and the bar in mode 5 (Sec. 4.2), per
scheme: the period, the final energy ratio, the cumulative interpolation, algorithm and
total errors over E₀, and the largest step-wise disagreement of the paper's identities
(Eq. 24 vs Eq. 18, Eq. 34 vs Eq. 20, tangent form vs Eq. 19); then the ratio of USL's
energy loss at Δt and Δt/2; then the throughput with the ledger off and on.

    python benchmarks/ledger_report.py --device cpu
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import warp as wp

import warpmpm as mpm
from warpmpm.warp_setup import quiet_warp
from warpmpm.analysis import mean_period
from warpmpm.scenes import bar_scene, single_point_scene


def run(sc, periods=10.0):
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    sim.run(int(round(periods * sc.period / sim.dt)))
    return sim


def figures(sim, sc):
    t = sim.ledger.terms()
    e0 = sim.ledger.energy_initial
    mass = float(np.sum(sim.particles()["mass"], dtype=np.float64))
    return {
        "period_ratio": mean_period(t["time"], t["momentum_x"] / mass) / sc.period,
        "energy_ratio": t["total"][-1] / e0,
        "interp": t["cum_interpolation"][-1] / e0,
        "alg": t["cum_algorithm"][-1] / e0,
        "error": t["cum_error"][-1] / e0,
        "eq24_vs_18": np.max(np.abs(t["interpolation_eq24"] - t["interpolation"])) / e0,
        "eq34_vs_20": np.max(np.abs(t["dke_grid_eq34"] + t["work"] - t["dke_grid"])) / e0,
        "tangent_vs_19": np.max(np.abs(t["algorithm_tangent"] - t["algorithm"])) / e0,
        "min_interp": np.min(t["interpolation_eq24"]) / e0,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default=None)
    args = ap.parse_args(argv)
    quiet_warp()
    rows = []
    for problem in ("single point", "bar mode 5"):
        for scheme in ("USF", "USL", "MUSL"):
            if problem == "single point":
                sc = single_point_scene(scheme=scheme, device=args.device)
            else:
                sc = bar_scene(mode=5, scheme=scheme, device=args.device, update_volume=False)
            sim = run(sc)
            rows.append((problem, scheme, str(sim.device), figures(sim, sc)))
    loss = []
    for frac in (0.1, 0.05):
        sc = bar_scene(mode=5, scheme="USL", dt_fraction=frac, device=args.device)
        sim = run(sc)
        loss.append(sim.ledger.energy_initial - sim.ledger.terms()["total"][-1])
    speed = []
    for energy in (False, True):
        # v0 = 0.01: at 400 cells the paper's v0 = 0.1 moves the free end by more than Δx/4, where
        # USL runs away (docs/stability.md, cell crossing); the cost does not depend on the amplitude
        sc = bar_scene(mode=5, scheme="USL", cells=400, ppc=2, device=args.device, energy=energy,
                       precision="float32", v0=0.01)
        sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
        sim.run(20)
        wp.synchronize_device(sim.device)
        t0 = time.perf_counter()
        sim.run(2000)
        wp.synchronize_device(sim.device)
        speed.append(sim.state.n * 2000 / (time.perf_counter() - t0))

    print("\nenergy ledger, float64, 10 exact periods (bar: volumes held fixed); errors over E0")
    print(f"{'problem':>12s} {'scheme':>6s} {'device':>7s} {'T/T_ex':>7s} {'E/E0':>7s} {'Σinterp':>9s} "
          f"{'Σalg':>9s} {'Σerror':>9s} {'|24-18|':>8s} {'|34-20|':>8s} {'|L-19|':>8s} {'min int':>9s}")
    for problem, scheme, dev, f in rows:
        print(f"{problem:>12s} {scheme:>6s} {dev:>7s} {f['period_ratio']:7.4f} {f['energy_ratio']:7.4f} "
              f"{f['interp']:9.2e} {f['alg']:9.2e} {f['error']:9.2e} {f['eq24_vs_18']:8.1e} "
              f"{f['eq34_vs_20']:8.1e} {f['tangent_vs_19']:8.1e} {f['min_interp']:9.1e}")
    print(f"USL energy loss in 10 periods of mode 5, dt=0.1 dx/c over dt=0.05 dx/c: {loss[0] / loss[1]:.3f}")
    print(f"ledger cost (bar of 400 cells x 8 particles, float32, USL): off {speed[0]:.3e}, "
          f"on {speed[1]:.3e} particle-updates/s ({speed[1] / speed[0]:.2f}x)")


if __name__ == "__main__":
    main()
