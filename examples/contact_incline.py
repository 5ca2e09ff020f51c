"""A block sliding down an incline: Coulomb friction on a friction wall or on a second body
==========================================================================================

The incline is the frame of the plane: gravity is tilted by θ (g sinθ along x, −g cosθ along
y) and the block rests on the plane y = 0, either a :class:`warpmpm.FrictionWall` on the grid's
y− face or (``--on-body``) a second, fixed body with Coulomb contact between them
(:class:`warpmpm.Contact`). The block starts in the stress state of its steady motion
(σ_yy = −ρ g cosθ (h − y), σ_xy = ρ g μ_eff cosθ (h − y), μ_eff = min(μ, tanθ)), so no settling
wave disturbs the normal force. Its mean displacement after time t is compared with the rigid
block's x(t) = ½ g (sinθ − μ cosθ) t² (zero once μ ≥ tanθ: it sticks).

Writes ``contact_incline.png`` (the block coloured by its speed at the end of the last run) in
``--out`` unless ``--no-picture``.

``python examples/contact_incline.py [--theta 30] [--mu 0 0.2 0.4 0.7] [--on-body]``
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

__all__ = ["slide", "main"]

G = 9.81


def slide(mu: float, theta_deg: float = 30.0, on_body: bool = False, duration: float = 0.3, cells: int = 2,
          device=None):
    """Run one slide; returns (measured displacement, exact, the last frame)."""
    theta = np.radians(theta_deg)
    dx = 0.2 / cells
    mat = Hypoelastic(E=2e4, nu=0.3)
    mu_eff = min(mu, np.tan(theta))

    def stress_below(top):
        def stress(x):
            h = top - x[:, 1]
            s = np.zeros((len(x), 3, 3))
            s[:, 1, 1] = -G * np.cos(theta) * h
            s[:, 0, 1] = s[:, 1, 0] = G * mu_eff * np.cos(theta) * h
            return s
        return stress

    nx, nz = int(round(1.6 / dx)), int(round(0.4 / dx))
    if on_body:
        grid = mpm.Grid(dx, (nx, int(round(0.6 / dx)), nz), boundaries={"y-": "fixed"})
        # ten times stiffer than the block: a "fixed" body whose settling leaves the normal force steady
        base = mpm.Body(mpm.Box((0.0, 0.0, 0.0), (1.6, 0.2, 0.4)), Hypoelastic(E=2e5, nu=0.3), density=1.0,
                        name="base")
        block = mpm.Body(mpm.Box((0.2, 0.2, 0.1), (0.6, 0.4, 0.3)), mat, density=1.0, name="block",
                         stress=stress_below(0.4))
        bodies, walls = [base, block], []
        contact = mpm.Contact("coulomb", mu=mu) if mu > 0 else mpm.Contact("frictionless")
    else:
        grid = mpm.Grid(dx, (nx, int(round(0.4 / dx)), nz))
        block = mpm.Body(mpm.Box((0.2, 0.0, 0.1), (0.6, 0.2, 0.3)), mat, density=1.0, name="block",
                         stress=stress_below(0.2))
        bodies, walls, contact = [block], [mpm.FrictionWall("y-", mu=mu)], None
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64", cfl=0.3,
                                                        gravity=(G * np.sin(theta), -G * np.cos(theta), 0.0)),
                              run=mpm.RunConfig(energy=True), device=device)
    sim = mpm.Simulation(grid, bodies, config, boundaries=walls, contact=contact)
    rec = Recorder(sim, every=int(round(duration / sim.dt)))
    p0 = sim.particles()
    sel = p0["body"] == len(bodies) - 1
    rec.run(int(round(duration / sim.dt)))
    x = sim.particles()["x"]
    t = sim.time
    exact = 0.5 * G * max(np.sin(theta) - mu * np.cos(theta), 0.0) * t * t
    return float(np.mean(x[sel, 0] - p0["x"][sel, 0])), exact, rec.frames[-1], sim


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--theta", type=float, default=30.0, help="incline angle (degrees, default 30)")
    ap.add_argument("--mu", type=float, nargs="+", default=[0.0, 0.2, 0.4, 0.7], help="friction coefficients")
    ap.add_argument("--on-body", action="store_true", help="slide on a second, fixed body instead of a wall")
    ap.add_argument("--duration", type=float, default=0.3, help="simulated time (s, default 0.3)")
    ap.add_argument("--tiny", action="store_true", help="a short smoke run")
    ap.add_argument("--no-picture", action="store_true")
    ap.add_argument("--no-animation", action="store_true", help="(no animation is made; accepted for symmetry)")
    ap.add_argument("--device", default=None)
    ap.add_argument("--out", default="contact_incline_out")
    args = ap.parse_args(argv)
    duration = 0.02 if args.tiny else args.duration
    print(f"theta = {args.theta:g}°, {'on a second body' if args.on_body else 'on a friction wall'}, t = {duration:g}")
    print("   mu   measured x    exact x    rel. error")
    frame = sim = None
    for mu in args.mu:
        got, exact, frame, sim = slide(mu, args.theta, args.on_body, duration, device=args.device)
        rel = (got - exact) / exact if exact > 0 else float("nan")
        print(f"{mu:5.2f}  {got:11.5f}  {exact:11.5f}  {rel:+10.4f}" + ("  (sticks)" if exact == 0 else ""), flush=True)
    if frame is not None and not args.no_picture:
        from warpmpm import viz

        os.makedirs(args.out, exist_ok=True)
        path = os.path.join(args.out, "contact_incline.png")
        viz.render_frame(frame, viz.View(field="speed", title=f"incline, mu = {args.mu[-1]:g}",
                                         view_vector=(0.3, 0.4, 1.0), view_up=(0.0, 1.0, 0.0)), path)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    status = main()
    if status:
        sys.exit(status)
