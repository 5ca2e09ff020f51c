"""Two elastic spheres in a head-on collision: per-body fields let them bounce apart
==================================================================================

Two equal elastic spheres (radius R, E = 100, ν = 0.3, ρ = 1) approach each other at ±v₀ = 0.5
along x. With contact on (:class:`warpmpm.Contact`, frictionless; Bardenhagen et al. 2000,
2001) each sphere has its own velocity field, and they separate after the impact. With one
shared field (``--shared``, the behaviour without contact) the nodes they share give them one
velocity while their stencils overlap: head-on they part too, since nothing holds the spheres
together once no node is shared (the shared field is a no-slip contact with free separation),
but they could not slide on each other (``contact_incline.py --on-body`` shows the difference).
The contact's normal exchange is inelastic at each node and step, so its restitution is below
the shared field's at coarse resolution and rises towards it as the grid is refined.

Printed per resolution (cells across a radius): the total momentum error (it starts at zero),
the time their fields stop sharing nodes after the first contact (the separation time), the
coefficient of restitution e = (v_b − v_a)/(2 v₀) after the impact, the ledger's balance
kinetic + strain − (E₀ + W + cumulative error) over E₀ (round-off), the contact's work and the
total and interpolation errors (Eqs. 17, 18) over E₀.
Writes ``contact_spheres.png`` (and an animation unless ``--no-animation``) in ``--out``.

``python examples/contact_spheres.py [--cells 3 5 7] [--shared]``
"""

import argparse
import os
import sys

import numpy as np

try:
    import warpmpm as mpm
except ImportError:  # running from a source checkout without installing
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
    import warpmpm as mpm
from warpmpm.warp_setup import quiet_warp

quiet_warp()
from materials import Hypoelastic  # noqa: E402
from warpmpm.io import Recorder  # noqa: E402

__all__ = ["collide", "main"]


def collide(cells: int = 3, shared: bool = False, duration: float = 1.2, device=None, precision="float64",
            frames: int = 0):
    """Run one collision with ``cells`` cells across a sphere's radius (R = 0.3); returns a
    dict of the figures, and the Recorder's frames when ``frames`` > 0."""
    r, v0 = 0.3, 0.5
    dx = r / cells
    n = int(np.ceil(2.4 / dx))
    grid = mpm.Grid(dx, (n, n // 2, n // 2))
    c = 0.5 * dx * (n // 2)
    mat = Hypoelastic(E=100.0, nu=0.3)
    a = mpm.Body(mpm.Sphere((1.2 - r - 0.15, c, c), r), mat, density=1.0, velocity=(v0, 0, 0), name="a")
    b = mpm.Body(mpm.Sphere((1.2 + r + 0.15, c, c), r), mat, density=1.0, velocity=(-v0, 0, 0), name="b")
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(precision=precision, cfl=0.3),
                              run=mpm.RunConfig(energy=True), device=device)
    sim = mpm.Simulation(grid, [a, b], config, contact=None if shared else mpm.Contact("frictionless"))
    steps = int(round(duration / sim.dt))
    rec = Recorder(sim, every=max(1, steps // frames)) if frames else None
    if rec is not None:
        rec.run(steps)
    else:
        sim.run(steps)
    p = sim.particles()
    ia, ib = p["body"] == 0, p["body"] == 1
    va, vb = float(p["v"][ia, 0].mean()), float(p["v"][ib, 0].mean())
    t = sim.ledger.terms()
    e0 = sim.ledger.energy_initial
    mass = float(np.sum(p["mass"][ia]))
    mom = np.stack([t["momentum_x"], t["momentum_y"], t["momentum_z"]], axis=1)
    out = {"cells": cells, "particles": len(p["x"]), "steps": sim.steps, "restitution": (vb - va) / (2 * v0),
           "momentum_error": float(np.max(np.abs(mom))) / (mass * v0),
           "balance": float(np.max(np.abs(t["kinetic"] + t["strain"] - (e0 + t["cum_work"] + t["cum_error"])))) / e0,
           "contact_work": float(t["cum_contact"][-1]) / e0, "error": float(t["cum_error"][-1]) / e0,
           "interpolation": float(t["cum_interpolation"][-1]) / e0}
    if not shared:
        f = np.abs(sim.contact_forces()[:, 0, 0])
        on = np.flatnonzero(f > 0)
        out["t_contact"] = float(t["time"][on[0]]) if len(on) else float("nan")
        out["t_separation"] = float(t["time"][on[-1]]) if len(on) else float("nan")
    return out, (rec.frames if rec is not None else [])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, nargs="+", default=[3], help="cells across a radius, one run each (default 3)")
    ap.add_argument("--shared", action="store_true", help="one shared field (no contact): they do not separate")
    ap.add_argument("--duration", type=float, default=1.2, help="simulated time (default 1.2)")
    ap.add_argument("--tiny", action="store_true", help="a short smoke run")
    ap.add_argument("--no-animation", action="store_true", help="write the picture only")
    ap.add_argument("--no-picture", action="store_true", help="write no picture")
    ap.add_argument("--device", default=None)
    ap.add_argument("--out", default="contact_spheres_out")
    args = ap.parse_args(argv)
    duration = 0.1 if args.tiny else args.duration
    frames = []
    for cells in args.cells:
        want = 0 if args.no_picture else 24
        out, frames = collide(cells, args.shared, duration, args.device, frames=want)
        line = (f"{cells} cells/R, {out['particles']} particles, {out['steps']} steps: restitution "
                f"{out['restitution']:.3f}, momentum error {out['momentum_error']:.1e} (of m v0), "
                f"ledger balance {out['balance']:.1e} E0, contact work {out['contact_work']:+.3f} E0, "
                f"total error {out['error']:+.3f} E0 (interpolation {out['interpolation']:+.3f} E0)")
        if "t_contact" in out:
            line += f", contact from t = {out['t_contact']:.3f} to {out['t_separation']:.3f}"
        print(line, flush=True)
    if frames:
        from warpmpm import viz

        os.makedirs(args.out, exist_ok=True)
        view = viz.View(field="velocity", component="x", symmetric=True, cmap="coolwarm", style="points",
                        view_vector=(0.0, -1.0, 0.6), title="two spheres, contact" + (" off" if args.shared else " on"))
        path = os.path.join(args.out, "contact_spheres.png")
        viz.render_frame(frames[len(frames) // 2], view, path)
        print(f"wrote {path}")
        if not args.no_animation:
            for written in viz.animate(frames, os.path.join(args.out, "contact_spheres.gif"), view):
                print(f"wrote {written}")
    return 0


if __name__ == "__main__":
    status = main()
    if status:
        sys.exit(status)
