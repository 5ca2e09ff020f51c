import sys, numpy as np, warpmpm as mpm
from materials import Hypoelastic
scheme, steps, contact = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "contact"
bcs = {"x-": "roller", "x+": "roller", "z-": "roller", "z+": "roller", "y-": "fixed"}
grid = mpm.Grid(0.1, (2, 14, 2), boundaries=bcs)
base = mpm.Body(mpm.Box((0.0, 0.0, 0.0), (0.2, 0.2, 0.2)), Hypoelastic(E=2e5, nu=0.0), density=1.0, name="base")
bar = mpm.Body(mpm.Box((0.0, 0.2, 0.0), (0.2, 1.0, 0.2)), Hypoelastic(E=2e3, nu=0.0), density=1.0, name="bar")
cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, precision="float64", cfl=0.3, gravity=(0.0, -10.0, 0.0)),
                       run=mpm.RunConfig(energy=True), device="cpu")
sim = mpm.Simulation(grid, [base, bar], cfg, contact=mpm.Contact("coulomb", mu=0.5) if contact else None)
p0 = sim.particles(); sel = p0["body"] == 1; y0 = p0["x"][sel, 1]
for k in range(4):
    sim.run(steps // 4)
    y = sim.particles()["x"][sel, 1]
    t = sim.ledger.terms()
    print(scheme, "contact" if contact else "one-field", sim.steps, "bar rise %+.5f cells, bottom %+.5f" % (np.mean(y - y0) / 0.1, (y.min() - y0.min()) / 0.1), "cum_err %.2e contact %.2e" % (t["cum_error"][-1], t["cum_contact"][-1]))
