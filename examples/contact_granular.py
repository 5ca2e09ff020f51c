"""Granular-style pile: elastic grains dropped into a box with frictional contact
===============================================================================

A handful of elastic spheres ("grains", each its own body and velocity field) fall under
gravity into a box whose floor and walls are :class:`warpmpm.FrictionWall` objects, with
Coulomb friction between grains and walls (:class:`warpmpm.Contact`, Bardenhagen et al. 2000
treat a granular material this way, one field per grain). The grains are stacked in a slightly
staggered column so that they collide, slide off each other and spread on the floor.

Printed: the kinetic energy left over the potential energy released, the energy the contacts
and walls dissipated by friction and the rest of their work (the ledger's ``contact_friction``,
``wall_friction``, ``contact_work`` and ``wall_work``), and the ledger's balance. Writes
``contact_granular.png`` (the last frame, coloured by the ``contact`` field: particles
touching another grain or a wall) and an animation (unless ``--no-animation``) in ``--out``.

``python examples/contact_granular.py [--grains 6] [--mu 0.3]``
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

__all__ = ["pile", "main"]

G = 9.81


def pile(grains: int = 6, mu: float = 0.3, duration: float = 0.6, cells: int = 3, device=None, frames: int = 20):
    """Drop ``grains`` spheres (radius 0.1, ``cells`` cells across a radius) into a 0.6 × 0.6
    box; returns (figures, frames)."""
    r = 0.1
    dx = r / cells
    n_xy, n_z = int(round(0.6 / dx)), int(round((0.25 + 2.2 * r * grains) / dx))
    grid = mpm.Grid(dx, (n_xy, n_xy, n_z))
    rng = np.random.default_rng(1)
    mat = Hypoelastic(E=5e3, nu=0.3)
    bodies = []
    for k in range(grains):
        off = 0.06 * rng.uniform(-1, 1, 2)
        centre = (0.3 + off[0], 0.3 + off[1], 0.15 + r + 2.2 * r * k)
        bodies.append(mpm.Body(mpm.Sphere(centre, r), mat, density=1.0, name=f"grain{k}"))
    walls = [mpm.FrictionWall(face, mu=mu) for face in ("z-", "x-", "x+", "y-", "y+")]
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64", cfl=0.4, gravity=(0.0, 0.0, -G)),
                              run=mpm.RunConfig(energy=True), device=device)
    sim = mpm.Simulation(grid, bodies, config, boundaries=walls, contact=mpm.Contact("coulomb", mu=mu))
    steps = int(round(duration / sim.dt))
    rec = Recorder(sim, every=max(1, steps // max(frames, 1)))
    z0 = sim.particles()["x"][:, 2].astype(np.float64)
    rec.run(steps)
    p = sim.particles()
    m = p["mass"].astype(np.float64)
    released = float(np.sum(m * G * (z0 - p["x"][:, 2])))
    t = sim.ledger.terms()
    e0 = sim.ledger.energy_initial + float(np.sum(m * G * z0))  # scale of the energies involved
    out = {"particles": len(p["x"]), "steps": sim.steps, "kinetic": float(t["kinetic"][-1]), "released": released,
           "contact_friction": float(np.sum(t["contact_friction"])), "wall_friction": float(np.sum(t["wall_friction"])),
           "contact_work": float(np.sum(t["contact_work"])), "wall_work": float(np.sum(t["wall_work"])),
           "balance": float(np.max(np.abs(t["kinetic"] + t["strain"] - (sim.ledger.energy_initial + t["cum_work"]
                                                                           + t["cum_error"])))) / e0}
    return out, rec.frames


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grains", type=int, default=6, help="number of grains (default 6)")
    ap.add_argument("--mu", type=float, default=0.3, help="friction coefficient of grains and walls (default 0.3)")
    ap.add_argument("--cells", type=int, default=3, help="cells across a grain's radius (default 3)")
    ap.add_argument("--duration", type=float, default=0.6, help="simulated time (s, default 0.6)")
    ap.add_argument("--tiny", action="store_true", help="a short smoke run")
    ap.add_argument("--no-animation", action="store_true")
    ap.add_argument("--device", default=None)
    ap.add_argument("--out", default="contact_granular_out")
    args = ap.parse_args(argv)
    grains, duration, cells = (2, 0.02, 2) if args.tiny else (args.grains, args.duration, args.cells)
    out, frames = pile(grains, args.mu, duration, cells, args.device)
    print(f"{grains} grains, {out['particles']} particles, {out['steps']} steps: kinetic {out['kinetic']:.4g} of "
          f"{out['released']:.4g} J released; friction between grains {out['contact_friction']:.4g} J, on walls "
          f"{out['wall_friction']:.4g} J; contact work {out['contact_work']:.4g} J, wall work {out['wall_work']:.4g} J; "
          f"ledger balance {out['balance']:.1e}", flush=True)
    from warpmpm import viz

    os.makedirs(args.out, exist_ok=True)
    view = viz.View(field="contact", clim=(0.0, 1.0), cmap="coolwarm", style="points", view_vector=(1.0, -1.4, 0.6),
                    title=f"{grains} grains, mu = {args.mu:g}")
    path = os.path.join(args.out, "contact_granular.png")
    viz.render_frame(frames[-1], view, path)
    print(f"wrote {path}")
    if not args.no_animation:
        for written in viz.animate(frames, os.path.join(args.out, "contact_granular.gif"), view):
            print(f"wrote {written}")
    return 0


if __name__ == "__main__":
    status = main()
    if status:
        sys.exit(status)
