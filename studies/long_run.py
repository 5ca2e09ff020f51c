"""Long run: 100,000 steps of the paper's bar (Sec. 4.2) in mode 1 with USF, float64 and float32.

The paper's grid (25 cells, Δx = 1, 2 points per cell, Δt = 0.1 Δx/c = 0.01): 100,000 steps
are 1000 time units, 100 periods of mode 1. Mode 1 is resolved, so the paper's energy
errors are negligible there; what is left over a long run is the drift of the total
energy from round-off. The ledger always sums in float64; the precision is that of the
particle and grid arrays.

    PYTHONPATH=. python3 studies/long_run.py                  # 100,000 steps each (~1 min on CPU)
    PYTHONPATH=. python3 studies/long_run.py --steps 20000

Table (printed last), per precision: E_end/E₀, max |E/E₀ − 1| over the run, the mean of
E/E₀ over the first and the last 10 periods and their difference (the drift), the period
ratio, the centre-of-mass velocity amplitude in the last period over v₀/(β₁L) (Eq. 68),
and the wall time; then the largest step-by-step difference between the float32 and the
float64 histories (energy and centre-of-mass velocity).
"""

import argparse
import sys

import numpy as np
from _common import markdown, run_chunked, short

from warpmpm import Simulation
from warpmpm.analysis import mean_period
from warpmpm.scenes import bar_scene


def long_run(precision: str, steps: int, scheme: str = "USF", device=None) -> dict:
    sc = bar_scene(mode=1, scheme=scheme, precision=precision, device=device)
    sim = Simulation(sc.grid, sc.bodies, sc.config)
    outcome, wall = run_chunked(sim, steps, chunk=10_000)
    t = sim.ledger.terms()
    e = t["total"] / sim.ledger.energy_initial
    per = int(round(sc.period / sim.dt))  # steps per period
    window = min(10 * per, len(e) // 2)
    mass = float(np.sum(sim.particles()["mass"], dtype=np.float64))
    vcom = t["momentum_x"] / mass
    amp = 0.5 * (np.max(vcom[-per:]) - np.min(vcom[-per:])) / (sc.v0 / (sc.beta * sc.length))
    return dict(precision=precision, scheme=scheme, outcome=outcome, steps=sim.steps, e_end=e[-1],
                e_dev=float(np.max(np.abs(e - 1))), first=float(np.mean(e[:window])), last=float(np.mean(e[-window:])),
                period=mean_period(t["time"], vcom) / sc.period, amp=amp, wall=wall, device=str(sim.device),
                energy=e, vcom=vcom / (sc.v0 / (sc.beta * sc.length)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--scheme", default="USF")
    ap.add_argument("--device", default=None)
    a = ap.parse_args(argv)
    rows, runs = [], []
    for precision in ("float64", "float32"):
        r = long_run(precision, a.steps, a.scheme, a.device)
        runs.append(r)
        rows.append([r["precision"], short(r["outcome"]), r["steps"], f"{r['e_end']:.6f}", f"{r['e_dev']:.2e}",
                     f"{r['first']:.6f}", f"{r['last']:.6f}", f"{r['last'] - r['first']:+.2e}", f"{r['period']:.5f}",
                     f"{r['amp']:.5f}", f"{r['wall']:.1f}", r["device"]])
        print(" ".join(str(c) for c in rows[-1]), flush=True)
    print(f"\n## Bar mode 1, {a.scheme}, Δx = 1, Δt = 0.1 Δx/c, {a.steps} steps\n")
    print(markdown(["precision", "outcome", "steps", "E_end/E0", "max|E/E0-1|", "<E/E0> first 10 periods",
                    "<E/E0> last 10 periods", "drift", "period/exact", "CoM amplitude/exact", "wall s", "device"],
                   rows))
    r64, r32 = runs
    n = min(len(r64["energy"]), len(r32["energy"]))
    d_e = np.abs(r32["energy"][:n] - r64["energy"][:n])
    d_v = np.abs(r32["vcom"][:n] - r64["vcom"][:n])
    print(f"\nfloat32 against float64, step by step over {n} steps: max |E32 − E64|/E0 = {np.max(d_e):.2e} "
          f"(last 10 % of the run: {np.max(d_e[int(0.9 * n):]):.2e}); max |v32 − v64| of the centre of mass over "
          f"its exact amplitude = {np.max(d_v):.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
