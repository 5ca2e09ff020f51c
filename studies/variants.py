"""Which MPM variant conserves energy best for its cost? Every scheme × shape function × transfer,
judged by the energy ledger (issue 9).

Scenes (float64, Δt = 0.1 Δx/c unless said otherwise):

* ``bar5``, ``bar10``: the paper's axial bar (Sec. 4.2; L = 25, Δx = 1, 2 points per cell per
  axis, fixed at x = 0, rollers on the sides, one cell thick) in modes 5 and 10, 10 periods;
* ``hard``: the cell-crossing hard case — the bar in mode 1 with v₀ = 0.1 on Δx = 0.25
  (``bar_scene(mode=1, cells=100)``): the free end moves ±0.64 cells, crossing nodes;
  1.3 periods (two node crossings of the free end);
* ``sphere``: 3D — a free elastic sphere (R = 2, Δx = 0.5, 2 points per cell per axis, E = 100,
  ν = 0.25, ρ = 1) in its fundamental radial (breathing) mode, u = A j₁(kr) r̂, whose exact
  frequency solves (λ + 2μ) ξ j₀(ξ) = 4μ j₁(ξ), ξ = kR, ω = k c_p (R from the particles' total
  volume); 3 periods.

Per run: period error P/P_exact − 1 (centre-of-mass velocity for the bars, the radial momentum
Σ m v·r̂ for the sphere; zero crossings), energy error ⟨E⟩_last/E₀ − 1 (total energy averaged over
the last exact period; negative = dissipated), max |E/E₀ − 1|, stability (``blew up``: the run
stopped with a SimulationError; ``unstable``: the energy more than doubled; else ``stable``)
and cost in particle-updates per second (particles × steps / wall time of ``Simulation.run``
over up to 200 steps of a second run with the ledger off, after compilation and warm-up).

    python3 studies/variants.py                      # every combination, all four scenes (~5 min on 2 CPU cores)
    python3 studies/variants.py --scenes bar5 hard --schemes USF USL --shapes linear quadratic --transfers FLIP APIC
    python3 studies/variants.py --quick              # a few steps of everything (smoke test)

Writes to ``--out`` (default ``out/variants``): ``results.json``, ``table.md`` (one table, a row per
combination and scene), ``pivot.md`` (a row per combination, the scenes side by side) and
``variants.png`` (energy and period error per scene as heat maps).
"""

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

try:
    import warpmpm  # noqa: F401
except ImportError:  # running from a source checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from warpmpm.warp_setup import quiet_warp  # noqa: E402

quiet_warp()

import warpmpm as mpm  # noqa: E402
from materials import Hypoelastic  # noqa: E402
from warpmpm.scenes import bar_scene  # noqa: E402

SCHEMES = ["USF", "USL", "MUSL", "USAVG"]
SHAPES = ["linear", "ugimp", "quadratic"]
TRANSFERS = {
    "FLIP": dict(transfer="FLIP"),
    "FLIP0.99": dict(transfer="FLIP", flip_fraction=0.99),
    "PIC": dict(transfer="PIC"),
    "APIC": dict(transfer="APIC"),
}
SCENES = ["bar5", "bar10", "hard", "sphere"]


def crossing_period(t, y):
    """Period from all zero crossings of y(t) (both directions, linearly interpolated):
    twice their mean spacing; nan with fewer than two crossings."""
    t, y = np.asarray(t), np.asarray(y)
    s = np.signbit(y)
    i = np.nonzero(s[1:] != s[:-1])[0]
    if len(i) < 2:
        return float("nan")
    tc = t[i] - y[i] * (t[i + 1] - t[i]) / (y[i + 1] - y[i])
    return 2.0 * float(np.mean(np.diff(tc)))


def sphere_xi(lam: float, mu: float) -> float:
    """First root ξ > 0 of (λ + 2μ) ξ j₀(ξ) − 4μ j₁(ξ) = 0 (free sphere, radial mode)."""
    def f(x):
        j0 = math.sin(x) / x
        j1 = math.sin(x) / x**2 - math.cos(x) / x
        return (lam + 2 * mu) * x * j0 - 4 * mu * j1

    xs = np.linspace(0.5, 6.0, 2000)
    vals = [f(x) for x in xs]
    k = next(i for i in range(len(xs) - 1) if vals[i] * vals[i + 1] < 0)
    a, b = xs[k], xs[k + 1]
    for _ in range(80):
        m = 0.5 * (a + b)
        if f(a) * f(m) <= 0:
            b = m
        else:
            a = m
    return 0.5 * (a + b)


def scene(name, scheme, device):
    """(grid, bodies, base SolverConfig, exact period, periods to run, signal kind)."""
    if name in ("bar5", "bar10", "hard"):
        mode, cells, periods = {"bar5": (5, 25, 10.0), "bar10": (10, 25, 10.0), "hard": (1, 100, 1.3)}[name]
        sc = bar_scene(mode=mode, cells=cells, scheme=scheme, device=device)
        return sc.grid, sc.bodies, sc.config, sc.period, periods, "com"
    # the free sphere's breathing mode
    E, nu, rho, R, dx, v0 = 100.0, 0.25, 1.0, 2.0, 0.5, 0.1
    mat = Hypoelastic(E=E, nu=nu)
    lam, mu = mat.lame
    c = math.sqrt((lam + 2 * mu) / rho)
    centre = np.array([3.0, 3.0, 3.0])
    shape = mpm.Sphere(tuple(centre), R)
    x, vol = mpm.geometry.fill(shape, dx, 2, (0.0, 0.0, 0.0))
    r_eff = (3 * len(x) * vol[0] / (4 * math.pi)) ** (1 / 3)
    xi = sphere_xi(lam, mu)
    k = xi / r_eff

    def velocity(x):
        d = x - centre
        r = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
        z = k * r
        j1 = np.sin(z) / z**2 - np.cos(z) / z
        return (v0 * j1 / r)[:, None] * d

    body = mpm.Body(shape, mat, density=rho, ppc=2, velocity=velocity, name="sphere")
    grid = mpm.Grid(cell_size=dx, cells=(12, 12, 12))
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, dt=0.1 * dx / c, precision="float64"),
                           run=mpm.RunConfig(energy=True), device=device)
    return grid, [body], cfg, 2 * math.pi / (k * c), 3.0, "radial"


def signal(sim, kind, centre=np.array([3.0, 3.0, 3.0])):
    p = sim.particles()
    if kind == "com":
        return float(np.sum(p["mass"] * p["v"][:, 0]) / np.sum(p["mass"]))
    d = p["x"] - centre
    rhat = d / np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None]
    return float(np.sum(p["mass"] * np.sum(p["v"] * rhat, axis=1)))


def run_one(name, scheme, shape, transfer, device, quick=False):
    grid, bodies, cfg, period, periods, kind = scene(name, scheme, device)
    cfg = dataclasses.replace(cfg, physics=dataclasses.replace(
        cfg.physics, **{"shape_function": shape, "flip_fraction": None, **TRANSFERS[transfer]}))
    row = dict(scene=name, scheme=scheme, shape=shape, transfer=transfer, exact_period=period)
    sim = mpm.Simulation(grid, bodies, cfg)
    n = sim.state.n
    steps = int(round(periods * period / sim.dt))
    if quick:
        steps = min(steps, 40)
    chunk = 4 if kind == "radial" else steps  # the sphere's signal is read from the particles
    times, values = [0.0], [signal(sim, kind)]
    status = "stable"
    try:
        done = 0
        while done < steps:
            k = min(chunk, steps - done)
            sim.run(k)
            done += k
            if kind == "radial":
                times.append(sim.time)
                values.append(signal(sim, kind))
    except mpm.SimulationError as e:
        status = "blew up"
        row["message"] = str(e).split(":")[0]
    t = sim.ledger.terms()
    e0 = sim.ledger.energy_initial
    total = t["total"] / e0
    if kind == "com":
        times, values = t["time"], t["momentum_x"] / float(np.sum(sim.particles()["mass"]))
    last = t["time"] > t["time"][-1] - period
    finite = np.all(np.isfinite(total))
    if status == "stable" and (not finite or np.max(total) > 2.0):
        status = "unstable"
    ok = status == "stable"
    p_num = crossing_period(times, values) if ok else float("nan")
    row.update(
        steps=int(sim.steps), particles=n, status=status,
        period_error=p_num / period - 1.0,
        energy_error=float(np.mean(total[last]) - 1.0) if finite and status != "blew up" else float("nan"),
        max_energy_dev=float(np.nanmax(np.abs(total - 1.0))),
        interpolation=float(t["cum_interpolation"][-1] / e0), algorithm=float(t["cum_algorithm"][-1] / e0),
        updates_per_s=timing(grid, bodies, cfg, min(steps, 200)),
    )
    return row


def timing(grid, bodies, cfg, steps):
    """Particle-updates per second with the ledger off, after compilation and two warm-up steps."""
    sim = mpm.Simulation(grid, bodies, dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, energy=False)))
    try:
        sim.run(2)
        wp.synchronize_device(sim.device)
        t0 = time.perf_counter()
        sim.run(steps)
        wp.synchronize_device(sim.device)
        return sim.state.n * steps / (time.perf_counter() - t0)
    except mpm.SimulationError:
        return float("nan")


def fmt(x, spec):
    return "—" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def write_table(rows, path):
    head = ("| scene | scheme | shape | transfer | period err | energy err | max \\|E/E0−1\\| | interp. | "
            "algorithm | stability | Mupd/s |")
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        lines.append(
            f"| {r['scene']} | {r['scheme']} | {r['shape']} | {r['transfer']} | {fmt(r['period_error'], '+.4f')} | "
            f"{fmt(r['energy_error'], '+.4f')} | {fmt(r['max_energy_dev'], '.3g')} | {fmt(r['interpolation'], '.3g')} | "
            f"{fmt(r['algorithm'], '+.3g')} | {r['status']} | {fmt(r['updates_per_s'] / 1e6, '.2f')} |")
    Path(path).write_text("\n".join(lines) + "\n")
    return lines


def write_pivot(rows, path, scenes):
    """One row per combination: period and energy error per scene (X: blew up or unstable) and
    the cost on the largest scene run."""
    cost_scene = "sphere" if "sphere" in scenes else scenes[-1]
    cols = []
    for sc in scenes:
        cols += [f"{sc} P err", f"{sc} E err"]
    head = "| scheme | shape | transfer | " + " | ".join(cols) + f" | Mupd/s ({cost_scene}) |"
    lines = [head, "|" + "---|" * (4 + len(cols))]
    by = {(r["scene"], r["scheme"], r["shape"], r["transfer"]): r for r in rows}
    for scheme in SCHEMES:
        for transfer in TRANSFERS:
            for shape in SHAPES:
                if not any(k[1:] == (scheme, shape, transfer) for k in by):
                    continue
                cells = []
                for sc in scenes:
                    r = by.get((sc, scheme, shape, transfer))
                    if r is None:
                        cells += ["", ""]
                    elif r["status"] != "stable":
                        cells += ["X", "X"]
                    else:
                        cells += [fmt(r["period_error"], "+.3f"), fmt(r["energy_error"], "+.3f")]
                rc = by.get((cost_scene, scheme, shape, transfer))
                cost = fmt(rc["updates_per_s"] / 1e6, ".2f") if rc else ""
                lines.append(f"| {scheme} | {shape} | {transfer} | " + " | ".join(cells) + f" | {cost} |")
    Path(path).write_text("\n".join(lines) + "\n")
    return lines


def plot(rows, path, scenes):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    combos = [(s, t) for s in SCHEMES for t in TRANSFERS]
    combos = [c for c in combos if any(r["scheme"] == c[0] and r["transfer"] == c[1] for r in rows)]
    shapes = [s for s in SHAPES if any(r["shape"] == s for r in rows)]
    fig, axes = plt.subplots(2, len(scenes), figsize=(3.0 * len(scenes) + 1.5, 0.3 * len(combos) * 2 + 1.5),
                             squeeze=False, constrained_layout=True)
    for j, sc in enumerate(scenes):
        for i, (key, label, lim) in enumerate((("energy_error", "energy error ⟨E⟩/E₀ − 1", 0.25),
                                                ("period_error", "period error P/P_exact − 1", 0.25))):
            ax = axes[i, j]
            data = np.full((len(combos), len(shapes)), np.nan)
            txt = [["" for _ in shapes] for _ in combos]
            for r in rows:
                if r["scene"] != sc or (r["scheme"], r["transfer"]) not in combos or r["shape"] not in shapes:
                    continue
                a, b = combos.index((r["scheme"], r["transfer"])), shapes.index(r["shape"])
                if r["status"] != "stable":
                    txt[a][b] = "X"
                    continue
                data[a, b] = r[key]
                txt[a][b] = f"{r[key]:+.3f}" if math.isfinite(r[key]) else "—"
            im = ax.imshow(np.clip(data, -lim, lim), cmap="RdBu", vmin=-lim, vmax=lim, aspect="auto")
            for a in range(len(combos)):
                for b in range(len(shapes)):
                    ax.text(b, a, txt[a][b], ha="center", va="center", fontsize=6,
                            color="red" if txt[a][b] == "X" else "black")
            ax.set_xticks(range(len(shapes)), shapes, fontsize=7)
            ax.set_yticks(range(len(combos)), [f"{s} {t}" for s, t in combos] if j == 0 else [], fontsize=7)
            ax.set_title(f"{sc}: {label}", fontsize=8)
        fig.colorbar(im, ax=axes[:, j], shrink=0.5)
    fig.suptitle("scheme × transfer (rows) × shape function (columns); X: blew up or energy > 2E₀", fontsize=9)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", nargs="+", choices=SCENES, default=SCENES)
    ap.add_argument("--schemes", nargs="+", type=str.upper, choices=SCHEMES, default=SCHEMES)
    ap.add_argument("--shapes", nargs="+", choices=SHAPES, default=SHAPES)
    ap.add_argument("--transfers", nargs="+", choices=list(TRANSFERS), default=list(TRANSFERS))
    ap.add_argument("--device", default="cpu", help="Warp device (default cpu)")
    ap.add_argument("--quick", action="store_true", help="at most 40 steps per run (smoke test)")
    ap.add_argument("--out", default="out/variants", help="output folder (default out/variants)")
    ap.add_argument("--from-json", default=None, help="re-make the tables and plot from a results.json")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    t_start = time.perf_counter()
    if args.from_json:
        rows = json.loads(Path(args.from_json).read_text())["rows"]
        args.scenes = [sc for sc in SCENES if any(r["scene"] == sc for r in rows)]
    for sc in ([] if args.from_json else args.scenes):
        for scheme in args.schemes:
            for transfer in args.transfers:
                for shape in args.shapes:
                    r = run_one(sc, scheme, shape, transfer, args.device, args.quick)
                    rows.append(r)
                    print(f"{sc:6s} {scheme:5s} {shape:9s} {transfer:8s} period {fmt(r['period_error'], '+.4f'):>8s} "
                          f"energy {fmt(r['energy_error'], '+.4f'):>8s} {r['status']:8s} "
                          f"{fmt(r['updates_per_s'] / 1e6, '.2f')} Mupd/s", flush=True)
    if not args.from_json:
        (out / "results.json").write_text(json.dumps(dict(device=args.device, rows=rows), indent=1))
    lines = write_table(rows, out / "table.md")
    write_pivot(rows, out / "pivot.md", args.scenes)
    plot(rows, out / "variants.png", args.scenes)
    print("\n".join(lines))
    print(f"wrote {out}/table.md, results.json, variants.png in {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
