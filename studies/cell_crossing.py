"""Cell crossing with tiny node masses: the paper's bar (Sec. 4.2) in mode 1 on fine grids.

With v₀ = 0.1 the free end of the bar moves by up to v₀/ω₁ = 0.159 (ω₁ = πc/2L). On
Δx = 1 (the paper's grid) its last particle, Δx/4 from the end of the bar with 2 points per
cell, never leaves its cell; on Δx = 0.5 and 0.25 it crosses into the empty cell beyond the
free end, whose nodes then carry a tiny mass. USL takes its strain increment from the node
velocities v¹ = v⁰ + (f/m)Δt, which are huge at such nodes (f does not vanish with m), and
blows up; USF (strain from v⁰ = p/m) and MUSL (strain from re-mapped particle velocities)
stay bounded.

    PYTHONPATH=. python3 studies/cell_crossing.py               # the three tables (~2 min on 2 CPU cores)
    PYTHONPATH=. python3 studies/cell_crossing.py --periods 2   # quicker

Tables (printed last):
1. each scheme on Δx = 0.5 and 0.25 for ``--periods`` periods, run in chunks of 100 steps
   (device status checked every 100 steps): outcome, steps, E_end/E₀, max E/E₀, period ratio,
   smallest volume ratio V/V₀ and largest |σ_xx| over ρ c v₀;
2. USL's threshold: v₀ just below and above ω₁Δx/4 (the end particle's distance to the
   empty cell) on Δx = 1, 0.5, 0.25;
3. USL on Δx = 0.5 with a larger tiny-mass guard (``PhysicsConfig.mass_tolerance``).

"Unstable" means E/E₀ exceeded 1.5 somewhere; runs the solver stopped say so.
"""

import argparse
import dataclasses
import math
import sys

import numpy as np
from _common import markdown, run_chunked, short

from warpmpm import Simulation
from warpmpm.analysis import mean_period
from warpmpm.scenes import bar_scene


def run_bar(scheme: str, cells: int, v0: float, periods: float, device=None, mass_tolerance=None) -> dict:
    sc = bar_scene(mode=1, scheme=scheme, cells=cells, ppc=2, length=25.0, v0=v0, device=device)
    cfg = dataclasses.replace(sc.config, run=dataclasses.replace(sc.config.run, check_interval=100))
    if mass_tolerance is not None:
        cfg = dataclasses.replace(cfg, physics=dataclasses.replace(cfg.physics, mass_tolerance=mass_tolerance))
    sim = Simulation(sc.grid, sc.bodies, cfg)
    vol0 = sim.particles()["volume"].copy()
    steps = int(round(periods * sc.period / sim.dt))
    worst = {"j_min": 1.0, "s_max": 0.0}

    def each(s):
        p = s.particles()
        worst["j_min"] = min(worst["j_min"], float(np.min(p["volume"] / vol0)))
        worst["s_max"] = max(worst["s_max"], float(np.max(np.abs(p["stress"][:, 0, 0]))))

    outcome, wall = run_chunked(sim, steps, 100, each)
    t = sim.ledger.terms()
    e0 = sim.ledger.energy_initial
    total = t["total"] / e0
    mass = float(np.sum(sim.particles()["mass"]))
    period = mean_period(t["time"], t["momentum_x"] / mass) / sc.period if outcome == "ok" else math.nan
    stress_scale = sc.density * math.sqrt(sc.E / sc.density) * v0  # ρ c v₀: the mode's stress amplitude
    return dict(scheme=scheme, dx=sc.length / cells, v0=v0, outcome=outcome, steps=sim.steps, planned=steps,
                e_end=total[-1] if len(total) else math.nan, e_max=float(np.max(total)) if len(total) else math.nan,
                period=period, j_min=worst["j_min"], s_max=worst["s_max"] / stress_scale, wall=wall,
                unstable=outcome != "ok" or (len(total) and np.max(total) > 1.5))


def verdict(r: dict) -> str:
    if r["outcome"] != "ok":
        return short(r["outcome"]) + f" at step {r['steps']}"
    return "UNSTABLE, not stopped" if r["unstable"] else "stable"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=float, default=10.0, help="exact periods per run (default 10)")
    ap.add_argument("--device", default=None)
    a = ap.parse_args(argv)

    rows = []
    for cells in (50, 100):
        for scheme in ("USF", "USL", "MUSL"):
            r = run_bar(scheme, cells, 0.1, a.periods, a.device)
            rows.append([scheme, f"{r['dx']:g}", verdict(r), f"{r['steps']}/{r['planned']}", f"{r['e_end']:.4f}",
                         f"{r['e_max']:.4f}", f"{r['period']:.4f}", f"{r['j_min']:.3f}", f"{r['s_max']:.3g}",
                         f"{r['wall']:.1f}"])
            print(" ".join(rows[-1]), flush=True)
    t1 = markdown(["scheme", "Δx", "outcome", "steps", "E_end/E0", "max E/E0", "period/exact", "min V/V0",
                   "max|σxx|/ρcv0", "wall s"], rows)

    rows = []
    omega = math.pi * 10.0 / (2 * 25.0)
    for cells in (25, 50, 100):
        dx = 25.0 / cells
        v_cross = omega * dx / 4
        for v0 in (0.95 * v_cross, 1.05 * v_cross):
            r = run_bar("USL", cells, round(v0, 4), a.periods, a.device)
            rows.append([f"{dx:g}", f"{r['v0']:.4f}", f"{r['v0'] / omega:.4f}", f"{dx / 4:g}", verdict(r),
                         f"{r['e_max']:.4g}", f"{r['wall']:.1f}"])
            print(" ".join(rows[-1]), flush=True)
    t2 = markdown(["Δx", "v0", "end amplitude v0/ω", "end particle to empty cell Δx/4", "USL outcome",
                   "max E/E0", "wall s"], rows)

    rows = []
    for tol in (1e-10, 1e-4, 1e-3, 1e-2, 1e-1):
        r = run_bar("USL", 50, 0.1, a.periods, a.device, mass_tolerance=tol)
        rows.append([f"{tol:g}", verdict(r), f"{r['e_end']:.4f}", f"{r['e_max']:.4g}", f"{r['wall']:.1f}"])
        print(" ".join(rows[-1]), flush=True)
    t3 = markdown(["mass_tolerance", "USL outcome, Δx = 0.5", "E_end/E0", "max E/E0", "wall s"], rows)

    print(f"\n## 1. Bar mode 1, v0 = 0.1, 2 points per cell, Δt = 0.1 Δx/c, {a.periods:g} periods\n")
    print(t1)
    print(f"\n## 2. USL: threshold of the blow-up (free end crossing into the empty cell), {a.periods:g} periods\n")
    print(t2)
    print("\n## 3. USL on Δx = 0.5, v0 = 0.1: the tiny-mass guard\n")
    print(t3)
    return 0


if __name__ == "__main__":
    sys.exit(main())
