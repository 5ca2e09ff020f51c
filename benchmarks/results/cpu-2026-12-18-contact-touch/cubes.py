import sys, warpmpm as mpm
from materials import Hypoelastic
speed = float(sys.argv[1]); touch = sys.argv[2] == "touch"
grid = mpm.Grid(0.1, (16, 6, 6))
mat = Hypoelastic(E=2e4, nu=0.3)
a = mpm.Body(mpm.Box((0.2, 0.1, 0.1), (0.6, 0.5, 0.5)), mat, density=1.0, name="a", velocity=(speed, 0, 0))
b = mpm.Body(mpm.Box((0.65, 0.1, 0.1), (1.05, 0.5, 0.5)), mat, density=1.0, name="b", velocity=(-speed, 0, 0))
cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="MUSL", precision="float64", cfl=0.3, shape_function="quadratic"), run=mpm.RunConfig(energy=True), device="cpu")
sim = mpm.Simulation(grid, [a, b], cfg, contact=mpm.Contact("frictionless", touch=touch))
body = sim.particles()["body"]
worst = -1e9
try:
    for s in range(300):
        sim.run(1)
        x = sim.particles()["x"][:, 0]
        worst = max(worst, x[body == 0].max() - x[body == 1].min())
    p = sim.particles(); v = p["v"][:, 0]
    va, vb = v[body == 0].mean(), v[body == 1].mean()
    print(sys.argv[1:], "max centre overlap %.3f cells" % (worst / 0.1), "restitution %.3f" % ((vb - va) / (2 * speed)))
except Exception as e:
    print(sys.argv[1:], "FAILED", type(e).__name__, "overlap so far %.3f" % (worst / 0.1))
