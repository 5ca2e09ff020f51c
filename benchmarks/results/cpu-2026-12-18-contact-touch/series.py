import sys, numpy as np, warpmpm as mpm
sys.path.insert(0, __import__("os").path.dirname(__import__("os").path.abspath(__file__)))
from rest import bar, cube
make = {"bar": bar, "cube": cube}[sys.argv[1]]; scheme = sys.argv[2]; wall = sys.argv[3] == "wall"; steps = int(sys.argv[4])
grid, bodies, walls, g = make(scheme, steps, wall)
ax = 1 if make is bar else 2
gravity = [0.0]*3; gravity[ax] = -g
cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, precision="float64", cfl=0.3, gravity=tuple(gravity)),
                       run=mpm.RunConfig(energy=True), device="cpu")
sim = mpm.Simulation(grid, bodies, cfg, boundaries=walls)
p0 = sim.particles(); m = p0["mass"]; y0 = p0["x"][:, ax]
pe0 = float(np.sum(m*g*y0))
for k in range(10):
    sim.run(steps // 10)
    p = sim.particles(); y = p["x"][:, ax]; t = sim.ledger.terms()
    print(f"{sim.steps:6d} rise {np.mean(y-y0)/grid.cell_size:+.5f} KE {t['kinetic'][-1]:.3e} SE {t['strain'][-1]:.3e} PE-PE0 {np.sum(m*g*y)-pe0:+.3e} gain {t['kinetic'][-1]+t['strain'][-1]+np.sum(m*g*y)-pe0:+.3e} wall {np.sum(t['wall_work']):+.3e} err {t['cum_error'][-1]:+.3e}")
