"""Neo-Hookean cantilever under a ramped tip load: large deflection against beam theory
=====================================================================================

A beam of length L and square section h × h (L = 10 h) is clamped at x = 0 (every grid node on
the x− face fixed: no displacement and, through the first cell, no rotation) and free
elsewhere. A downward shear traction on its free end face, of total force P, is ramped in with
a smooth step over ``--ramp`` periods of the beam's first bending mode (slow against that
mode, so that the beam follows the load nearly statically and is left with little vibration)
and then held for ``--hold`` periods, with no damping. The tip deflection δ (the mean vertical
displacement of the end layer of particles) is recorded against time; its mean over the hold
is taken as the static deflection.

The load is given as the dimensionless k = P L² / (E I), I = h⁴/12. The small-deflection
Euler-Bernoulli value is δ_lin = P L³ / (3 E I) = k L / 3. The material is compressible
Neo-Hookean (:class:`materials.NeoHookean`: finite strain, the deformation gradient F carried per
particle, as its displacement gradient H = F − I), so the beam may deflect far and rotate without spurious stress. For a small load
δ → δ_lin, but under a large one the Neo-Hookean beam departs from the linear value, stiffer
than it: geometric stiffening. As the beam bends, its free end swings back towards the clamp,
so the lever arm of the load, and with it the bending moment, shrinks, and the tilted end
carries a growing part of the load along the beam's axis instead of across it. At the default
k = 2 the static deflection is about three quarters of δ_lin.

The exact large-deflection answer is the elastica of an inextensible Euler-Bernoulli beam
under a vertical end load (Bisshopp & Drucker, Q. Appl. Math. 3, 272 (1945)), printed beside
it: θ'' = −k cos θ along the arc, integrated here by shooting (:func:`elastica_tip`). The
strains stay small (the largest bending strain is about k h / (2 L), 0.1 at k = 2), so the
Neo-Hookean beam follows the elastica up to the error of the coarse grid (two cells across the
thickness: a few per cent, stiffer than the elastica under a small load and softer under a
large one) and the small shear and axial compliance that the elastica leaves out.

Units SI (m, kg, s, Pa): a soft solid, E = 1 MPa, ν = 0.3, ρ = 1000 kg/m³, L = 1 m (the number
of time steps per period depends on the shape and the grid only, not on E).
``python examples/cantilever_neo_hookean.py [--load 0.2 1 2] [--cells 2] [--out DIR]`` writes
the plot and the tip history (CSV) to ``--out``.
"""

import argparse
import math
import os
import sys
import time
import warnings

import numpy as np

import warpmpm as mpm
from materials import NeoHookean
from warpmpm.scenes.beams import euler_bernoulli_cantilever_omega
from warpmpm.warp_setup import quiet_warp

__all__ = ["elastica_tip", "bend", "plot_tip", "main"]


def elastica_tip(k, steps: int = 100):
    """Tip (δ / L, x_tip / L) of an inextensible elastica clamped at s = 0 under a vertical end
    load, k = P L² / (E I) (dimensionless; a number or an array, the results alike).

    Along the arc s ∈ [0, 1] (in units of L) the slope angle θ obeys E I θ' = M = P (x_tip − x),
    so θ'' = −k cos θ with θ(0) = 0 and θ'(1) = 0 (no moment at the free end). The curvature at
    the clamp m = θ'(0) ∈ [0, k] is found by bisection on θ'(1) (negative at m = 0, positive at
    m = k since x_tip < L); the arc is integrated by RK4 with ``steps`` steps.
    """
    k = np.asarray(k, dtype=np.float64)
    ds = 1.0 / steps

    def shoot(m):
        y = np.stack([np.zeros_like(m), m, np.zeros_like(m), np.zeros_like(m)])  # θ, θ', x/L, z/L

        def f(y):
            return np.stack([y[1], -k * np.cos(y[0]), np.cos(y[0]), np.sin(y[0])])

        for _ in range(steps):
            a = f(y)
            b = f(y + 0.5 * ds * a)
            c = f(y + 0.5 * ds * b)
            d = f(y + ds * c)
            y = y + ds / 6.0 * (a + 2.0 * b + 2.0 * c + d)
        return y

    lo, hi = np.zeros_like(k), k.copy()
    for _ in range(44):  # m to ~1e-13 k
        mid = 0.5 * (lo + hi)
        low = shoot(mid)[1] < 0
        lo, hi = np.where(low, mid, lo), np.where(low, hi, mid)
    y = shoot(0.5 * (lo + hi))
    return (float(y[3]), float(y[2])) if k.ndim == 0 else (y[3], y[2])


def bend(k: float, cells: int = 2, ppc: int = 2, slenderness: float = 10.0, length: float = 1.0,
         E: float = 1.0e6, nu: float = 0.3, density: float = 1000.0, ramp: float = 3.0, hold: float = 1.0,
         shape_function: str = "ugimp", precision: str = "float64", device: str | None = None,
         quiet: bool = False) -> dict:
    """Bend the cantilever under the end load k = P L² / (E I); returns the tip history and its
    static deflection against beam theory.

    Args:
        k: dimensionless end load.
        cells: grid cells across the thickness h (Δx = h / cells); ppc: particles per cell per axis.
        slenderness: L / h (a whole number of cells along the beam); length: L (m).
        E, nu, density: Young's modulus (Pa), Poisson's ratio, density (kg/m³).
        ramp, hold: the load's smooth rise and its hold, in first-mode periods (Euler-Bernoulli).
        shape_function: uGIMP by default: the linear hat runs stably too, but with it the coarse
            bent beam comes out markedly softer (cell-crossing errors of the bending particles).
    """
    L = float(length)
    h = L / slenderness
    dx = h / cells
    n_long = round(slenderness * cells)
    A, I = h * h, h**4 / 12.0
    P = k * E * I / L**2
    period = 2.0 * math.pi / euler_bernoulli_cantilever_omega(E, density, L, A, I)
    d_lin = P * L**3 / (3.0 * E * I)
    d_ela, _ = elastica_tip(k)
    d_ela *= L
    # room below the beam for its deflection and a little overshoot, two free cells above it and
    # beyond its end, one at each side (the section widens and narrows only by Poisson's ratio)
    below = math.ceil((1.2 * d_ela + 0.1 * h) / dx) + 2
    grid = mpm.Grid(cell_size=dx, cells=(n_long + 2, cells + 2, below + cells + 2), origin=(0.0, -dx, -below * dx),
                    boundaries={"x-": "fixed"})
    body = mpm.Body(mpm.Box((0.0, 0.0, 0.0), (L, h, h)), NeoHookean(E=E, nu=nu), density=density, ppc=ppc,
                    name="beam")
    load = mpm.Traction("beam", "x+", (0.0, 0.0, -P / A), time=mpm.TimeFunction("smooth", ramp * period))
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="MUSL", precision=precision,
                                                        shape_function=shape_function),
                              device=device)
    with warnings.catch_warnings():
        warnings.simplefilter("error", mpm.StabilityWarning)  # a scene known to run away is a mistake here
        sim = mpm.Simulation(grid, [body], config, loads=[load])
    x0 = sim.particles()["x"]
    tip = x0[:, 0] > L - dx / ppc  # the end layer of particles
    t_end = (ramp + hold) * period
    chunk = max(1, round(period / 40 / sim.dt))
    start = time.perf_counter()
    times, tips = [0.0], [0.0]
    while sim.time < t_end:
        sim.run(chunk)
        times.append(sim.time)
        tips.append(-float(np.mean(sim.particles()["x"][tip, 2] - x0[tip, 2])))
    t, d = np.array(times), np.array(tips)
    held = t >= ramp * period
    out = {"k": k, "P": P, "period": period, "ramp": ramp * period, "t": t, "deflection": d,
           "static": float(np.mean(d[held])), "amplitude": float(0.5 * (d[held].max() - d[held].min())),
           "linear": d_lin, "elastica": d_ela, "length": L, "steps": sim.steps, "particles": len(x0),
           "wall_s": time.perf_counter() - start}
    out["ratio"] = out["static"] / d_lin
    if not quiet:
        print(f"k = P L²/(E I) = {k:g} (P = {P:.4g} N): tip deflection δ = {out['static']:.4g} m "
              f"(± {out['amplitude']:.2g} m residual vibration), linear P L³/(3 E I) = {d_lin:.4g} m, "
              f"δ/δ_lin = {out['ratio']:.3f}, elastica {d_ela:.4g} m (δ/δ_elastica = {out['static'] / d_ela:.3f}); "
              f"{out['steps']} steps, {out['particles']} particles, {out['wall_s']:.1f} s", flush=True)
    return out


def plot_tip(runs: list, path) -> str:
    """Tip deflection δ/L against time (in first-mode periods) for each load, with the
    quasi-static linear and elastica deflections under the load of the moment, P g(t); a PNG
    at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    for i, r in enumerate(runs):
        c = f"C{i}"
        L, T = r["length"], r["period"]
        s = r["t"] / T
        g = mpm.TimeFunction("smooth", r["ramp"])
        share = np.array([g(t) for t in r["t"]])
        ax.plot(s, r["deflection"] / L, color=c, lw=1.8, label=f"MPM, Neo-Hookean, k = {r['k']:g}")
        ax.plot(s, share * r["linear"] / L, color=c, ls="--", lw=1)
        ax.plot(s, elastica_tip(r["k"] * share)[0], color=c, ls=":", lw=1.5)
    ax.plot([], [], color="gray", ls="--", lw=1, label="linear P L³/(3EI), quasi-static")
    ax.plot([], [], color="gray", ls=":", lw=1.5, label="elastica, quasi-static")
    ax.axvline(runs[0]["ramp"] / runs[0]["period"], color="gray", lw=0.5)
    ax.set_xlabel("time / first-mode period (load ramped in, then held)")
    ax.set_ylabel("tip deflection δ / L")
    ax.set_title("Neo-Hookean cantilever under a ramped end load, k = P L² / (E I)")
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return str(path)


def _positive(text: str) -> float:
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def _count(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text}")
    return v


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--load", type=_positive, nargs="+", default=[2.0],
                    help="end loads k = P L²/(E I) (dimensionless), run one after another (default 2)")
    ap.add_argument("--cells", type=_count, default=2, help="grid cells across the thickness (default 2)")
    ap.add_argument("--ppc", type=_count, default=2, help="particles per cell per axis (default 2)")
    ap.add_argument("--ramp", type=_positive, default=3.0,
                    help="rise time of the load, in first-mode periods (default 3)")
    ap.add_argument("--hold", type=_positive, default=1.0,
                    help="hold after the rise, in first-mode periods (default 1)")
    ap.add_argument("--shape-function", choices=["ugimp", "quadratic", "linear"], default="ugimp")
    ap.add_argument("--precision", choices=["float64", "float32"], default="float64")
    ap.add_argument("--device", default=None, help="Warp device (default: cuda:0 when present, else cpu)")
    ap.add_argument("--out", default="warpmpm-out/cantilever-neo-hookean",
                    help="output folder: tip_deflection.png and .csv (default warpmpm-out/cantilever-neo-hookean)")
    args = ap.parse_args(argv)
    quiet_warp()
    runs = [bend(k, cells=args.cells, ppc=args.ppc, ramp=args.ramp, hold=args.hold,
                 shape_function=args.shape_function, precision=args.precision, device=args.device)
            for k in args.load]
    print("\n     k   δ/L (MPM)  linear k/3  δ/δ_lin  elastica  δ/δ_elastica")
    for r in runs:
        L = r["length"]
        print(f"{r['k']:6.2f}  {r['static'] / L:9.4f}  {r['linear'] / L:10.4f}  {r['ratio']:7.3f}  "
              f"{r['elastica'] / L:8.4f}  {r['static'] / r['elastica']:12.3f}")
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "tip_deflection.csv"), "w") as f:
        f.write("k,time_s,tip_deflection_m\n")
        for r in runs:
            f.writelines(f"{r['k']:g},{t:.9g},{d:.9g}\n" for t, d in zip(r["t"], r["deflection"]))
    print(f"tip deflection against time: {plot_tip(runs, os.path.join(args.out, 'tip_deflection.png'))} "
          f"(and tip_deflection.csv)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
