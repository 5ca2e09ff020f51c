import sys, warpmpm as mpm
from materials import Hypoelastic
speed = float(sys.argv[1]); shape = sys.argv[2]
grid = mpm.Grid(0.1, (6, 6, 12))
body = mpm.Body(mpm.Box((0.1, 0.1, 0.2), (0.5, 0.5, 0.6)), Hypoelastic(E=2e4, nu=0.3), density=1.0, velocity=(0, 0, -speed))
cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="MUSL", precision="float64", cfl=0.3, shape_function=shape), run=mpm.RunConfig(energy=True), device="cpu")
sim = mpm.Simulation(grid, [body], cfg, boundaries=[mpm.FrictionWall("z-", mu=0.0)])
sim.run(int(round((0.2 / speed + 0.15) / sim.dt)))
v = sim.particles()["v"][:, 2].mean()
print(sys.argv[1:], "restitution %.3f" % (v / speed))
