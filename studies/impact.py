"""Impact: two elastic spheres colliding head-on, the 3D version of Sulsky et al.'s disks.

Sulsky, Zhou & Schreyer (1995) collide two elastic disks (E = 1000, ν = 0.3, ρ = 1000,
radius 0.2, speed 0.1 each) on a grid of Δx = 0.05; MPM's single velocity field gives the
contact, and the disks rebound. Here the same in 3D (:func:`~warpmpm.scenes.colliding_spheres_scene`):
spheres 0.1 apart, meeting at t ≈ 0.5, run to t = 4 (well after they separate).

    PYTHONPATH=. python3 studies/impact.py                   # Δx = 0.05 and 0.025, USF/USL/MUSL (~1 min on CPU)
    PYTHONPATH=. python3 studies/impact.py --cells 0.05

Table 1 (printed last), per scheme and Δx: the time of the kinetic-energy minimum (largest
compression) and KE/E₀ there, the largest strain energy SE/E₀, then after the rebound (the
last 10 % of the run) KE/E₀, SE/E₀ (vibration left in the spheres) and total/E₀, max |E/E₀ − 1|
over the run, the restitution coefficient e = (v_right − v_left)_end / (v_left − v_right)_start
from the spheres' centre-of-mass velocities, and the largest drift of the total momentum over
M v₀ (M the total mass). Two cases: the classic symmetric one (right sphere at −0.1) and one
with the right sphere at −0.05, so that the total momentum is not zero by symmetry and the
contact moves across the grid. Table 2: the energy history E/E₀ (kinetic, strain, total) at a few times.
"""

import argparse
import sys

import numpy as np
from _common import markdown, run_chunked, short

from warpmpm import Simulation
from warpmpm.scenes import colliding_spheres_scene


def impact(scheme: str, cell_size: float, t_end: float, v_right: float, device=None) -> dict:
    sc = colliding_spheres_scene(scheme=scheme, cell_size=cell_size, v_right=v_right, device=device)
    sim = Simulation(sc.grid, sc.bodies, sc.config)
    p0 = sim.particles()
    m, body = p0["mass"].astype(np.float64), p0["body"]
    P0 = np.sum(m[:, None] * p0["v"], axis=0)
    vel = []

    def each(s):
        v = s.particles()["v"][:, 0]
        vel.append([s.time] + [np.sum(m[body == k] * v[body == k]) / np.sum(m[body == k]) for k in (0, 1)])

    outcome, wall = run_chunked(sim, int(round(t_end / sim.dt)), chunk=5, each=each)
    t = sim.ledger.terms()
    e0 = sim.ledger.energy_initial
    ke, se, tot = t["kinetic"] / e0, t["strain"] / e0, t["total"] / e0
    i_min = int(np.argmin(ke))
    tail = slice(int(0.9 * len(ke)), None)
    vel = np.array(vel)
    v_left0, v_right0 = sc.velocities
    e_rest = (vel[-1, 2] - vel[-1, 1]) / (v_left0 - v_right0)
    mom = np.stack([t["momentum_x"], t["momentum_y"], t["momentum_z"]], axis=1)
    drift = float(np.max(np.linalg.norm(mom - P0, axis=1)) / (np.sum(m) * abs(v_left0)))
    times = [0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, t_end]
    hist = []
    for tq in times:
        if len(ke) == 0 or tq > t["time"][-1] + 0.5 * sim.dt:
            break
        j = min(int(np.searchsorted(t["time"], tq)), len(ke) - 1)
        hist.append((t["time"][j], ke[j], se[j], tot[j]))
    return dict(scheme=scheme, dx=cell_size, n=sim.state.n, outcome=outcome, t_min=float(t["time"][i_min]),
                ke_min=float(ke[i_min]), se_max=float(np.max(se)), ke_end=float(np.mean(ke[tail])),
                se_end=float(np.mean(se[tail])), tot_end=float(np.mean(tot[tail])),
                e_dev=float(np.max(np.abs(tot - 1))), e_rest=float(e_rest), drift=drift, hist=hist, wall=wall,
                steps=sim.steps)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=float, nargs="+", default=[0.05, 0.025], help="cell sizes Δx")
    ap.add_argument("--t-end", type=float, default=4.0)
    ap.add_argument("--device", default=None)
    a = ap.parse_args(argv)
    rows, hist_rows = [], []
    cases = [(v_right, dx, scheme) for v_right in (-0.1, -0.05) for dx in a.cells for scheme in ("USF", "USL", "MUSL")]
    for v_right, dx, scheme in cases:
        r = impact(scheme, dx, a.t_end, v_right, a.device)
        rows.append([f"{v_right:g}", scheme, f"{dx:g}", r["n"], short(r["outcome"]), f"{r['t_min']:.3f}",
                     f"{r['ke_min']:.4f}", f"{r['se_max']:.4g}", f"{r['ke_end']:.4g}", f"{r['se_end']:.4g}",
                     f"{r['tot_end']:.4g}", f"{r['e_dev']:.4g}", f"{r['e_rest']:.4f}", f"{r['drift']:.1e}", r["steps"],
                     f"{r['wall']:.1f}"])
        print(" ".join(str(c) for c in rows[-1]), flush=True)
        for tq, ke, se, tot in r["hist"]:
            hist_rows.append([f"{v_right:g}", scheme, f"{dx:g}", f"{tq:.2f}", f"{ke:.4g}", f"{se:.4g}", f"{tot:.4g}"])
    print(f"\n## 1. Two spheres, radius 0.2, E = 1000, ν = 0.3, ρ = 1000, left sphere at +0.1, to t = {a.t_end:g}\n")
    print(markdown(["v right", "scheme", "Δx", "particles", "outcome", "t at min KE", "min KE/E0", "max SE/E0", "KE/E0 after",
                    "SE/E0 after", "total/E0 after", "max|E/E0-1|", "restitution e", "max|ΔP|/(M v0)", "steps",
                    "wall s"], rows))
    print("\n## 2. Energy history (E/E0)\n")
    print(markdown(["v right", "scheme", "Δx", "t", "kinetic", "strain", "total"], hist_rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
