import sys, time, numpy as np, warnings
import warpmpm as mpm
from materials import Hypoelastic
warnings.simplefilter("ignore")
E, NU, RHO, G, H = 1e4, 0.3, 1.0, 10.0, 10.0
kind = sys.argv[1]
grid = mpm.Grid(cell_size=1.0, cells=(1, 1, int(H) + 2),
                boundaries={"z-": "fixed", "x-": "roller", "x+": "roller", "y-": "roller", "y+": "roller"})
col = mpm.Body(mpm.Box((0, 0, 0), (1, 1, H)), Hypoelastic(E=E, nu=NU), density=RHO, ppc=2, name="soil")
cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64", cfl=0.5, shape_function=sys.argv[2], gravity=(0, 0, -G)),
                       run=mpm.RunConfig(energy=True), device="cpu")
sim = mpm.Simulation(grid, [col], cfg, damping=mpm.LocalDamping(0.8) if kind == "local" else mpm.KineticDamping())
z0 = sim.particles()["x"][:, 2].copy()
t0 = time.time()
print(sim.settle(tol=1e-8, check_every=100), time.time() - t0)
p = sim.particles()
s = p["stress"]
exact = -RHO * G * (H - z0)
low = z0 < 0.8 * H
print("vert rel err max", np.max(np.abs(s[low, 2, 2] / exact[low] - 1)))
print("horiz/vert K0 err", np.max(np.abs(s[low, 0, 0] / s[low, 2, 2] / (NU / (1 - NU)) - 1)))
print("horiz err vs K0*exact", np.max(np.abs(s[low, 0, 0] / (NU/(1-NU)*exact[low]) - 1)))
t = sim.ledger.terms(); print("balance", np.max(np.abs(t["balance"])) / t["cum_work"][-1])
zc = np.floor(z0) + 0.5
print("cell-centre vert err", np.max(np.abs(s[low, 2, 2] / (-RHO * G * (H - zc[low])) - 1)))
