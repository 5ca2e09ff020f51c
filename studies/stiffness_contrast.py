"""Stiffness contrast: two blocks whose moduli differ ``contrast``-fold, stacked on a fixed floor.

:func:`~warpmpm.scenes.stacked_blocks_scene`: blocks 0.5 × 0.5 × 0.5 of density 1, the stiff
one E = 10⁶, the soft one E = 10⁶/contrast, ν = 0.3, resting one on the other on a fixed
floor, gravity 10 switched on at t = 0; Δx = 0.125, 2 points per cell. The solver's default
Δt is cfl × Δx / c_max, with c_max the stiff block's wave speed, about 30 × (contrast = 1000)
smaller than the soft block alone would allow; the run lasts ``--periods`` periods 4h/c₀
(c₀ = √(E/ρ), the bar-wave speed) of the soft block's fundamental axial mode, the slowest
time scale of the stack.

    PYTHONPATH=. python3 studies/stiffness_contrast.py            # ~1 min on CPU
    PYTHONPATH=. python3 studies/stiffness_contrast.py --periods 2

Table (printed last), per arrangement, contrast, scheme and cfl: outcome, steps, Δt over
the soft block's own limit, the volume-mean vertical stress of each block averaged over whole
oscillations (between the first and the last upward crossing of the soft block's stress about
its mean; sampled every 4 steps) over its static value (equilibrium: −ρg(h + h/2) below,
−ρgh/2 above; the blocks oscillate about it without damping), the largest
|cumulative energy error| over the largest work done by gravity, and the largest kinetic
energy over that work.
"""

import argparse
import sys

import numpy as np
from _common import markdown, run_chunked, short

from warpmpm import Simulation
from warpmpm.analysis import upward_zero_crossings
from warpmpm.scenes import stacked_blocks_scene


def stack(soft_on_top: bool, contrast: float, scheme: str, cfl: float, periods: float, device=None) -> dict:
    sc = stacked_blocks_scene(soft_on_top=soft_on_top, contrast=contrast, scheme=scheme, cfl=cfl, device=device)
    sim = Simulation(sc.grid, sc.bodies, sc.config)
    body = sim.particles()["body"]
    means = []

    def each(s):
        p = s.particles()
        szz, vol = p["stress"][:, 2, 2], p["volume"]
        means.append([np.sum(szz[body == k] * vol[body == k]) / np.sum(vol[body == k]) for k in (0, 1)])

    steps = int(round(periods * sc.slow_period / sim.dt))
    outcome, wall = run_chunked(sim, steps, chunk=4, each=each)
    t = sim.ledger.terms()
    work = float(np.max(np.abs(t["cum_work"])))
    means = np.array(means)
    soft = 1 if soft_on_top else 0
    tc = upward_zero_crossings(np.arange(len(means)), means[:, soft] - np.mean(means[:, soft])) if len(means) else []
    if len(tc) >= 2:
        window = means[int(np.ceil(tc[0])):int(np.floor(tc[-1])) + 1]
        ratio = np.mean(window, axis=0) / np.array(sc.static_mean_stress())
    else:
        ratio = [np.nan, np.nan]
    dx = sc.grid.cell_size
    soft_limit = dx / min(sc.wave_speeds)
    return dict(outcome=outcome, steps=sim.steps, dt_ratio=sim.dt / soft_limit, lower=ratio[0], upper=ratio[1],
                err=float(np.max(np.abs(t["cum_error"]))) / work, ke=float(np.max(t["kinetic"])) / work, wall=wall)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=float, default=3.0)
    ap.add_argument("--device", default=None)
    a = ap.parse_args(argv)
    rows = []
    cases = [(top, 1000.0, s, 0.5) for top in (True, False) for s in ("USF", "USL", "MUSL")]
    cases += [(True, 1000.0, "USF", 0.9), (True, 1.0e4, "USF", 0.5), (True, 1.0, "USF", 0.5)]
    for top, contrast, scheme, cfl in cases:
        # a stiff block on the soft one (or a uniform column of twice the height) oscillates about
        # twice as slowly as the soft block on a rigid base: run twice as many periods
        periods = a.periods * (2 if (not top or contrast == 1) else 1)
        r = stack(top, contrast, scheme, cfl, periods, a.device)
        rows.append(["soft on stiff" if top else "stiff on soft", f"{contrast:g}", scheme, f"{cfl:g}",
                     short(r["outcome"]), r["steps"], f"{r['dt_ratio']:.4f}", f"{r['lower']:.4f}", f"{r['upper']:.4f}",
                     f"{r['err']:.2e}", f"{r['ke']:.3f}", f"{r['wall']:.1f}"])
        print(" ".join(str(c) for c in rows[-1]), flush=True)
    print(f"\n## Stacked blocks under gravity, {a.periods:g} periods 4h/c0 of the soft block's fundamental mode "
          f"({2 * a.periods:g} for stiff on soft and for contrast 1)\n")
    print(markdown(["arrangement", "contrast", "scheme", "cfl", "outcome", "steps", "Δt / soft block's Δx/c",
                    "<σzz> lower / static", "<σzz> upper / static", "max|cum error| / max work",
                    "max KE / max work", "wall s"], rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
