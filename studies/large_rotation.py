"""Large rotation: a free elastic cube spinning several full turns, Jaumann rate or none.

:func:`~warpmpm.scenes.spinning_cube_scene`: a unit cube (E = 10⁴, ν = 0.3, ρ = 1, c ≈ 116),
stress-free, given the rigid-rotation velocity v = ω e_z × (x − c) with ω = 2π (one turn per
time unit, corner speed 4.4), float64, no boundary conditions, Δt = 0.5 Δx/(c + |v|_max).

    PYTHONPATH=. python3 studies/large_rotation.py                 # ~1 min on CPU
    PYTHONPATH=. python3 studies/large_rotation.py --turns 2 --fine-turns 0

Table 1, per stress rate, scheme and cells per edge, after each of the first and the last
turn: angular momentum L_z / L_z(0) about the axis, the largest von Mises stress over the
centrifugal stress scale ρω²R² (R = side/√2), the strain energy SE/E₀ and the total energy
E/E₀ (the ledger's energy error is E/E₀ − 1; no work is done on the cube).

Table 2: the material alone (:class:`materials.driver.PointDriver`) under the same rigid spin from
the uniaxial stress σ = e_x ⊗ e_x, 1000 increments a turn: σ_yy after a quarter turn (1 if the
stress turned with the material) and |σ| after each turn (1 if the invariants are kept).

Table 3: the rate under imposed motion, :func:`~warpmpm.scenes.simple_shear_scene` (a layer,
periodic along x, sheared by a moving lid, MUSL, 4 cells across): the mean stress against each
rate's closed form, the spread of the stress over the particles (0 for homogeneous shear), and
the ledger's stored energy against its closed form and the lid's work.

Why the free cube cannot show unbounded spurious growth: for the isotropic hypoelastic update
the rate of the complementary energy ½σ:C⁻¹:σ is σ:D with either rate (the Jaumann terms
Wσ − σW are traceless and σ:(Wσ − σW) = 0), and the ledger closes for both, so a free body's
stored energy stays below its initial energy whatever the rate: the non-objective error shows
as wrongly oriented stress that the body's own dynamics re-equilibrates, bounded. Growth needs
work done on the body, as the lid does in simple shear.
"""

import argparse
import math
import sys

import numpy as np
from _common import markdown, run_chunked, short

from materials import Hypoelastic
from materials.driver import PointDriver
from warpmpm import Simulation
from warpmpm.scenes import angular_momentum, simple_shear_scene, spinning_cube_scene


def von_mises(s: np.ndarray) -> np.ndarray:
    dev = s - np.trace(s, axis1=1, axis2=2)[:, None, None] * np.eye(3) / 3
    return np.sqrt(1.5 * np.sum(dev * dev, axis=(1, 2)))


def spin(rate: str, scheme: str, cells: int, turns: int, device=None) -> dict:
    sc = spinning_cube_scene(rate=rate, scheme=scheme, cells=cells, device=device)
    sim = Simulation(sc.grid, sc.bodies, sc.config)
    L0 = angular_momentum(sim.particles(), sc.centre)[2]
    e0 = sim.ledger.energy_initial
    scale = sc.bodies[0].density * sc.omega**2 * sc.side**2 / 2  # ρω²R², R² = side²/2
    per_turn = []
    outcome, wall = "ok", 0.0
    for k in range(1, turns + 1):
        outcome, w = run_chunked(sim, sc.steps_for(k, sim.dt), chunk=100)
        wall += w
        if outcome != "ok":
            break
        p = sim.particles()
        t = sim.ledger.terms()
        per_turn.append((k, angular_momentum(p, sc.centre)[2] / L0, float(np.max(von_mises(p["stress"]))) / scale,
                         t["strain"][-1] / e0, t["total"][-1] / e0))
    return dict(outcome=outcome, steps=sim.steps, turns=per_turn, wall=wall, n=sim.state.n)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--turns", type=int, default=5, help="turns on 4 cells per edge (default 5)")
    ap.add_argument("--fine-turns", type=int, default=2, help="turns on 8 cells per edge (default 2; 0 skips)")
    ap.add_argument("--device", default=None)
    a = ap.parse_args(argv)
    cases = [(rate, scheme, 4, a.turns) for rate in ("jaumann", "none") for scheme in ("USF", "USL", "MUSL")]
    if a.fine_turns:
        cases += [(rate, "MUSL", 8, a.fine_turns) for rate in ("jaumann", "none")]
    rows = []
    for rate, scheme, cells, turns in cases:
        r = spin(rate, scheme, cells, turns, a.device)
        for k, L, vm, se, tot in (r["turns"][:1] + r["turns"][-1:] if len(r["turns"]) > 1 else r["turns"]):
            rows.append([rate, scheme, cells, r["n"], short(r["outcome"]), k, f"{L:.4f}", f"{vm:.3g}", f"{se:.4f}",
                         f"{tot:.4f}", f"{r['wall']:.1f}"])
        if not r["turns"]:
            rows.append([rate, scheme, cells, r["n"], short(r["outcome"]) + f" at step {r['steps']}", "—", "—", "—",
                         "—", "—", f"{r['wall']:.1f}"])
        print(" ".join(str(c) for c in rows[-1]), flush=True)

    mat_rows = []
    n = 1000
    dspin = np.zeros((5 * n, 3, 3))
    dspin[:, 1, 0], dspin[:, 0, 1] = 2 * math.pi / n, -2 * math.pi / n  # ΔW = W Δt, ω = 2π, Δt = 1/n
    for rate in ("jaumann", "none"):
        s0 = np.diag([1.0, 0.0, 0.0])
        out = PointDriver(Hypoelastic(E=100.0, nu=0.3, rate=rate)).run(np.zeros_like(dspin), dspin, 1.0 / n, s0)
        h = np.concatenate([s0[None], out.sigma])
        norms = [np.linalg.norm(h[k * n]) for k in range(1, 6)]
        mat_rows.append([rate, f"{h[n // 4][1, 1]:.4f}", f"{h[n // 4][0, 0]:.4f}"] + [f"{x:.4f}" for x in norms])

    shear_rows = []
    for rate in ("jaumann", "none"):
        sc = simple_shear_scene(rate=rate, device=a.device)
        sim = Simulation(sc.grid, sc.bodies, sc.config)
        mu, vol = sc.shear_modulus, sc.volume
        for gamma in (math.pi / 8, math.pi / 4, 3 * math.pi / 8, math.pi / 2, 3 * math.pi / 4, math.pi):
            outcome, _ = run_chunked(sim, sc.steps_for(gamma, sim.dt), chunk=100)
            g = sc.shear_rate * sim.time
            st = sim.particles()["stress"]
            s = st.mean(axis=0) / mu
            exact = sc.closed_form(g, rate, 1.0)
            t = sim.ledger.terms()
            work = float(np.sum(t["work"]))
            shear_rows.append([rate, f"{g:.3f}", f"{s[0, 1]:.4f} ({exact[0, 1]:.4f})", f"{s[0, 0]:.4f} ({exact[0, 0]:.4f})",
                               f"{np.max(np.ptp(st, axis=0)) / mu:.1e}",
                               f"{t['strain'][-1] / (mu * vol):.4f} ({sc.stored_energy(g, rate, 1.0):.4f})",
                               f"{work / (mu * vol):.4f}", f"{t['kinetic'][-1] / (mu * vol):.5f}", short(outcome)])
            if outcome != "ok":
                break

    print("\n## 1. Spinning cube, ω = 2π, E = 1e4, ν = 0.3, float64 (first and last turn)\n")
    print(markdown(["rate", "scheme", "cells/edge", "particles", "outcome", "turn", "Lz/Lz0", "max σ_vm/ρω²R²",
                    "SE/E0", "E/E0", "wall s"], rows))
    print("\n## 2. The material alone under the rigid spin, 1000 increments a turn, from σ = e_x ⊗ e_x\n")
    print(markdown(["rate", "σ_yy at 1/4 turn", "σ_xx at 1/4 turn"] + [f"|σ| after {k} turn(s)" for k in range(1, 6)],
                   mat_rows))
    print("\n## 3. Simple shear by a moving lid, layer periodic along x, 4 cells across (mean stress; closed form)\n")
    print(markdown(["rate", "γ", "σ_xy/μ", "σ_xx/μ", "spread/μ", "SE/μV (closed form)", "lid work/μV", "KE/μV",
                    "outcome"], shear_rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
