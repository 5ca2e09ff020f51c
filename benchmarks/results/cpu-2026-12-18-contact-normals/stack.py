"""A bar 8 cells tall (E = 2000) on a base 2 cells tall (E = 2e5) on the grid's fixed floor,
rollers on the sides, Coulomb contact μ = 0.5, MUSL, float64: the bar's mean rise (cells) in
windows of 2000 steps, and the exchange's cumulative work."""
import sys, numpy as np, warpmpm as mpm
from materials import Hypoelastic
shape, steps = sys.argv[1], int(sys.argv[2])
bcs = {"x-": "roller", "x+": "roller", "z-": "roller", "z+": "roller", "y-": "fixed"}
grid = mpm.Grid(0.1, (2, 14, 2), boundaries=bcs)
base = mpm.Body(mpm.Box((0.0, 0.0, 0.0), (0.2, 0.2, 0.2)), Hypoelastic(E=2e5, nu=0.0), density=1.0, name="base")
bar = mpm.Body(mpm.Box((0.0, 0.2, 0.0), (0.2, 1.0, 0.2)), Hypoelastic(E=2e3, nu=0.0), density=1.0, name="bar")
cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="MUSL", precision="float64", cfl=0.3, gravity=(0.0, -10.0, 0.0),
                                                 shape_function=shape), run=mpm.RunConfig(energy=True), device="cpu")
sim = mpm.Simulation(grid, [base, bar], cfg, contact=mpm.Contact("coulomb", mu=0.5))
p0 = sim.particles(); sel = p0["body"] == 1; y0 = p0["x"][sel, 1]
rise = []
for _ in range(steps // 100):
    sim.run(100)
    rise.append(float(np.mean(sim.particles()["x"][sel, 1] - y0)) / 0.1)
w = np.array(rise).reshape(-1, 20).mean(axis=1)
t = sim.ledger.terms()
print(f"{shape:9s} windows " + " ".join(f"{x:+.4f}" for x in w) + f"  max {max(rise):+.4f}  contact work {t['cum_contact'][-1]:+.3e}")
