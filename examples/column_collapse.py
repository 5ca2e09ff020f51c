"""Granular column collapse: a Drucker-Prager column released on a rough base
===========================================================================

A quasi-2D column of initial length L₀ and height H = a L₀ (aspect ratio a) stands against a
smooth wall (the x− face, a roller: the symmetry plane of a column twice as long), between two
smooth side walls (y faces, rollers: one cell thick, plane strain), on a rough base (the z−
face fixed: no slip). Released under gravity from its geostatic stress
σ_zz = −ρ g (H − z), σ_xx = σ_yy = K₀ σ_zz, K₀ = ν/(1 − ν), it slumps and spreads to a final
length L∞. The run stops when the kinetic energy has fallen below ``--rest`` of its peak.

The material is cohesionless Drucker-Prager, the cone fitted to Mohr-Coulomb in plane strain
(:mod:`materials.drucker_prager`), friction angle φ = 30°, dilatancy 0. The normalised run-out
(L∞ − L₀)/L₀ is printed against the fits to quasi-2D experiments of Lube et al., Phys. Rev. E
72, 041301 (2005): ≈ 1.2 a for a ≲ 1.8 and ≈ 1.9 a^(2/3) for taller columns. They are
reported, not asserted: the default grid (8 cells across the column's smaller side) is coarse, a continuum
Drucker-Prager column with no rate dependence is only a model of dry sand, and the front is
taken as the outermost particle plus half a particle spacing (how L₀ is measured too).

``--animate DIR`` also records a frame every ``--frame-interval`` √(H/g) of simulated time and
writes, for each aspect ratio, a PyVista animation (``collapse_a<a>.gif``, and an ``.mp4`` beside
it when an ffmpeg writer is installed) and a picture of the deposit at rest
(``collapse_a<a>.png``), rendered off-screen (:mod:`warpmpm.viz`), the particles seen from
the side and coloured by the Drucker-Prager equivalent plastic strain (the material's
internal variable ``plastic_strain``). The colour scale is fixed over the animation, from
0 to the 99th percentile of the deposit's plastic strain (it only grows, so the deposit
bounds every frame): the few particles sheared most, along the base, would otherwise leave the
rest of the column in the lowest colour.

Units SI (m, kg, s, Pa). ``python examples/column_collapse.py [--aspect 0.5 2] [--cells 8]
[--animate DIR]``.
"""

import argparse
import math
import os
import sys
import time
from dataclasses import replace

import numpy as np

import warpmpm as mpm
from materials import DruckerPrager
from warpmpm.io import Recorder

__all__ = ["collapse", "lube_fit", "render_collapse", "main"]


def lube_fit(a: float) -> float:
    """Lube et al. (2005) fits of the normalised run-out (L∞ − L₀)/L₀ of quasi-2D columns."""
    return 1.2 * a if a < 1.8 else 1.9 * a ** (2.0 / 3.0)


def collapse(aspect: float, cells: int = 8, length: float = 0.2, ppc: int = 2, density: float = 1600.0,
             E: float = 2.0e6, nu: float = 0.3, friction_angle: float = 30.0, rest: float = 1e-3,
             t_max: float | None = None, precision: str = "float32", shape_function: str = "ugimp",
             transfer: str = "APIC", quiet: bool = False, device: str | None = None,
             frame_interval: float | None = None) -> dict:
    """Run one collapse; returns the run-out, the time it took to come to rest and the run's size.

    Args:
        aspect: a = H / L₀.
        cells: cells across the column's smaller dimension (Δx = min(L₀, H) / cells).
        length: L₀ (m).
        E, nu: elastic moduli (Pa); E only sets the wave speed (and so the time step) as long
            as the elastic strains ρgH/E stay small (here ≈ 1e-3 for a = 2).
        rest: stop when the kinetic energy falls below this fraction of its peak, or when the
            front has moved less than this fraction of L₀ over √(H/g) (a short column keeps a
            small elastic vibration long after it has stopped spreading).
        shape_function, transfer: the defaults, uGIMP and APIC, run the collapse stably: with
            the linear hat, cell crossings of the fast, thin front make force noise that
            runs away (the runaway guard stops it), and FLIP's noise keeps the deposit
            creeping.
        t_max: time limit (s); default 10 √(H/g) (a column comes to rest in about 3 √(H/g)).
        frame_interval: record a :class:`~warpmpm.io.Frame` every this many √(H/g) of
            simulated time (and at the start and the end), returned as ``"frames"``, for
            :func:`render_collapse`; None (default) records nothing.
    """
    g = 9.81
    H = aspect * length
    dx = min(length, H) / cells
    nx = math.ceil((1.0 + 1.5 * lube_fit(aspect)) * length / dx) + 2
    nz = math.ceil(H / dx) + 2
    grid = mpm.Grid(cell_size=dx, cells=(nx, 1, nz),
                    boundaries={"x-": "roller", "y-": "roller", "y+": "roller", "z-": "fixed"})
    k0 = nu / (1 - nu)

    def geostatic(x):
        szz = -density * g * (H - x[:, 2])
        s = np.zeros((len(x), 3, 3))
        s[:, 0, 0] = s[:, 1, 1] = k0 * szz
        s[:, 2, 2] = szz
        return s

    material = DruckerPrager(E=E, nu=nu, friction_angle=friction_angle, dilatancy_angle=0.0, cohesion=0.0,
                             cone="plane_strain")
    body = mpm.Body(mpm.Box((0.0, 0.0, 0.0), (length, dx, H)), material, density=density, ppc=ppc,
                    stress=geostatic, name="column")
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(gravity=(0.0, 0.0, -g), precision=precision,
                                                        shape_function=shape_function, transfer=transfer),
                              run=mpm.RunConfig(check_interval=500, out_of_grid="remove"), device=device)
    sim = mpm.Simulation(grid, [body], config)
    half = 0.5 * dx / ppc
    t_max = 10.0 * math.sqrt(H / g) if t_max is None else t_max
    chunk = max(1, int(0.01 * math.sqrt(H / g) / sim.dt))
    peak, start, fronts = 0.0, time.perf_counter(), []
    window = max(1, round(math.sqrt(H / g) / (chunk * sim.dt)))
    recorder = None
    if frame_interval is not None:
        recorder = Recorder(sim, every=chunk)  # frames taken by hand below, on whole chunks
        frame_chunks = max(1, round(frame_interval * math.sqrt(H / g) / (chunk * sim.dt)))
    while sim.time < t_max:
        sim.run(chunk)
        p = sim.particles()
        ke = 0.5 * float(np.sum(p["mass"] * np.sum(p["v"].astype(np.float64) ** 2, axis=1)))
        fronts.append(float(np.max(p["x"][:, 0])))
        if recorder is not None and len(fronts) % frame_chunks == 0:
            recorder.record()
        peak = max(peak, ke)
        settled = len(fronts) > window and fronts[-1] - fronts[-1 - window] < rest * length
        if sim.time > 2.0 * math.sqrt(H / g) and (ke < rest * peak or settled):
            break
    p = sim.particles()
    front = float(np.max(p["x"][:, 0])) + half
    height = float(np.max(p["x"][:, 2])) + half
    q = sim.internal(0)
    out = {"aspect": aspect, "friction_angle": friction_angle, "runout": (front - length) / length,
           "fit": lube_fit(aspect), "height": height / H, "t_rest": sim.time / math.sqrt(H / g), "steps": sim.steps, "particles": len(p["x"]),
           "plastic_strain_max": float(np.max(q[:, 0])), "wall_s": time.perf_counter() - start}
    if recorder is not None:
        if recorder.frames[-1].step != sim.steps:
            recorder.record()
        out["frames"] = recorder.frames
    if not quiet:
        print(f"a = {aspect:4.2f}: (L∞ − L₀)/L₀ = {out['runout']:.2f}  (Lube et al. 2005 fit {out['fit']:.2f}), "
              f"H∞/H = {out['height']:.2f}, at rest after {out['t_rest']:.1f} √(H/g), {out['steps']} steps, "
              f"{out['particles']} particles, max plastic strain {out['plastic_strain_max']:.2f}, "
              f"{out['wall_s']:.1f} s", flush=True)
    return out


def render_collapse(result: dict, directory: str, fps: float = 12.0) -> list[str]:
    """Animate the frames of a :func:`collapse` run with ``frame_interval`` set, and picture
    its last frame: the particles seen from the side (looking along +y), coloured by the
    equivalent plastic strain. Writes ``collapse_a<a>.gif`` (and ``.mp4`` when ffmpeg is
    installed) and ``collapse_a<a>.png`` in ``directory``; returns their paths."""
    from warpmpm.viz import View, animate, render_frame

    frames = result["frames"]
    a = result["aspect"]
    final = frames[-1].scalar("plastic_strain")
    top = float(np.percentile(final, 99)) if final.size else 0.0
    clim = (0.0, top if top > 0 else 1.0)
    view = View(field="plastic_strain", view_vector=(0.0, -1.0, 0.0), view_up=(0.0, 0.0, 1.0),
                window_size=(640, 320), zoom=1.35,
                title=f"Drucker-Prager column collapse, a = {a:g}, friction angle {result['friction_angle']:g}°")
    name = os.path.join(directory, f"collapse_a{a:.2f}")
    files = animate(frames, name + ".gif", view, fps=fps, clim=clim, colors=64)
    render_frame(frames[-1], replace(view, window_size=(960, 480)), path=name + ".png", clim=clim)
    return [*files, name + ".png"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--aspect", type=float, nargs="+", default=[0.5, 2.0], help="aspect ratios a = H/L0")
    ap.add_argument("--cells", type=int, default=8, help="cells across min(L0, H) (default 8)")
    ap.add_argument("--ppc", type=int, default=2, help="particles per cell per axis (default 2)")
    ap.add_argument("--friction-angle", type=float, default=30.0, help="degrees (default 30)")
    ap.add_argument("--precision", choices=["float32", "float64"], default="float32")
    ap.add_argument("--device", default=None, help="Warp device (default: cuda:0 when present, else cpu)")
    ap.add_argument("--animate", metavar="DIR", default=None,
                    help="write a GIF animation and a final picture of each collapse, coloured by plastic "
                         "strain, to DIR (rendered off-screen with PyVista; default: none)")
    ap.add_argument("--frame-interval", type=float, default=0.1,
                    help="with --animate: simulated time between frames, in √(H/g) (default 0.1)")
    ap.add_argument("--fps", type=float, default=12.0, help="with --animate: frames per second (default 12)")
    ap.add_argument("--rest", type=float, default=1e-3,
                    help="stop when the kinetic energy falls below this fraction of its peak (default 1e-3)")
    args = ap.parse_args(argv)
    if not (args.frame_interval > 0 and args.fps > 0):
        ap.error("--frame-interval and --fps must be > 0")
    if not 0.0 < args.rest < 1.0:
        ap.error("--rest must lie in (0, 1)")
    rows = []
    for a in args.aspect:
        r = collapse(a, cells=args.cells, ppc=args.ppc, friction_angle=args.friction_angle, precision=args.precision,
                     device=args.device, rest=args.rest, frame_interval=args.frame_interval if args.animate else None)
        if args.animate:
            files = render_collapse(r, args.animate, fps=args.fps)
            print(f"  {len(r.pop('frames'))} frames: {', '.join(files)}", flush=True)
        rows.append(r)
    print("\n   a   run-out  Lube fit")
    for r in rows:
        print(f"{r['aspect']:5.2f}  {r['runout']:7.2f}  {r['fit']:8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
