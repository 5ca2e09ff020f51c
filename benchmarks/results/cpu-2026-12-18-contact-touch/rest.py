"""Bodies at rest on a friction wall under gravity: rise (cells) and mechanical-energy gain."""
import sys, json, time
import numpy as np
import warpmpm as mpm
from materials import Hypoelastic

def bar(scheme, steps, wall=True, mu=0.5):
    bcs = {"x-": "roller", "x+": "roller", "z-": "roller", "z+": "roller"}
    if not wall:
        bcs["y-"] = "roller"
    grid = mpm.Grid(0.1, (2, 12, 2), boundaries=bcs)
    body = mpm.Body(mpm.Box((0.0, 0.0, 0.0), (0.2, 0.8, 0.2)), Hypoelastic(E=2e3, nu=0.0), density=1.0)
    return grid, [body], ([mpm.FrictionWall("y-", mu=mu)] if wall else []), 10.0

def cube(scheme, steps, wall=True, mu=0.5):
    grid = mpm.Grid(0.1, (8, 8, 8), boundaries={} if wall else {"z-": "roller"})
    body = mpm.Body(mpm.Box((0.2, 0.2, 0.0), (0.6, 0.6, 0.4)), Hypoelastic(E=2e3, nu=0.3), density=1.0)
    return grid, [body], ([mpm.FrictionWall("z-", mu=mu)] if wall else []), 10.0

def run(make, scheme, steps, wall=True):
    grid, bodies, walls, g = make(scheme, steps, wall)
    ax = 1 if make is bar else 2
    gravity = [0.0, 0.0, 0.0]; gravity[ax] = -g
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, precision="float64", cfl=0.3, gravity=tuple(gravity)),
                           run=mpm.RunConfig(energy=True), device="cpu")
    sim = mpm.Simulation(grid, bodies, cfg, boundaries=walls)
    p0 = sim.particles(); y0 = p0["x"][:, ax]; m = p0["mass"]
    t0 = time.time(); sim.run(steps)
    p = sim.particles(); y = p["x"][:, ax]
    t = sim.ledger.terms()
    mech = lambda T, yy: T + float(np.sum(m * g * yy))
    e0 = mech(0.0, y0)  # starts at rest, unstressed
    e1 = mech(t["kinetic"][-1] + t["strain"][-1], y)
    h = grid.cell_size
    return dict(make=make.__name__, scheme=scheme, steps=steps, wall=wall, rise_mean=float(np.mean(y - y0) / h),
                rise_min=float((y.min() - y0.min()) / h), gain=float(e1 - e0), weight_work=float(np.sum(m) * g * h),
                balance=float(np.max(np.abs(t["balance"]))), wall_s=time.time() - t0)

if __name__ == "__main__":
    out = []
    for make, steps in ((bar, 2000), (cube, 1500)):
        for scheme in ("MUSL", "USF", "USL"):
            for wall in (True, False):
                r = run(make, scheme, steps, wall); out.append(r); print(json.dumps(r), flush=True)
    json.dump(out, open(sys.argv[1], "w"), indent=1)
