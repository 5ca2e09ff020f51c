import sys, time
import numpy as np, warnings
import warpmpm as mpm
from materials import Hypoelastic
warnings.simplefilter("ignore")
E, L, RHO, T = 100.0, 20.0, 1.0, 0.5
kind = sys.argv[1] if len(sys.argv) > 1 else "local"
scheme = sys.argv[2] if len(sys.argv) > 2 else "MUSL"
shape = sys.argv[3] if len(sys.argv) > 3 else "linear"
grid = mpm.Grid(cell_size=1.0, cells=(int(L) + 4, 1, 1),
                boundaries={"x-": "fixed", "y-": "roller", "y+": "roller", "z-": "roller", "z+": "roller"})
bar = mpm.Body(mpm.Box((0, 0, 0), (L, 1, 1)), Hypoelastic(E=E, nu=0.0), density=RHO, ppc=2, name="bar")
period = 4 * L / np.sqrt(E / RHO)
config = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, precision="float64", cfl=0.5, shape_function=shape),
                          run=mpm.RunConfig(energy=True), device="cpu")
damp = mpm.LocalDamping(0.8) if kind == "local" else mpm.KineticDamping()
load = mpm.Traction("bar", "x+", (T, 0, 0), time=mpm.TimeFunction("ramp", period))
sim = mpm.Simulation(grid, [bar], config, loads=[load], damping=damp)
x0 = sim.particles()["x"].copy()
t0 = time.time()
rep = sim.settle(tol=1e-8, max_steps=200000, check_every=200)
print(kind, scheme, shape, rep, f"{time.time()-t0:.1f}s")
p = sim.particles()
u = p["x"][:, 0] - x0[:, 0]
tip = np.argmax(x0[:, 0])
print("tip u", u[tip], "exact T*x/E", T * x0[tip, 0] / E, "rel", u[tip] / (T * x0[tip, 0] / E) - 1)
print("tip u vs TL/E", u[tip] / (T * L / E) - 1)
slope = np.polyfit(x0[:, 0], u, 1)
print("slope", slope[0] / (T / E) - 1, "intercept", slope[1])
print("sigma_xx", p["stress"][:, 0, 0].min() / T - 1, p["stress"][:, 0, 0].max() / T - 1)
t = sim.ledger.terms()
print("W", t["cum_work"][-1], "strain", t["strain"][-1], "damped", t["damped"][-1], "KE", t["kinetic"][-1])
print("balance max", np.max(np.abs(t["balance"])) / t["cum_work"][-1])
print("W - SE - damped - KE", (t["cum_work"][-1] - t["strain"][-1] - t["damped"][-1] - t["kinetic"][-1]) / t["cum_work"][-1])
print("static: W_static = T A u_tip... ", T * u[tip], "SE static 0.5 T^2/E L", 0.5 * T**2 / E * L)
print("cum_error", t["cum_error"][-1] / t["cum_work"][-1])
o = np.argsort(x0[:, 0])
xs = x0[o, 0]; us = u[o]
for i in range(0, len(xs), 4):
    print(f"{xs[i]:6.2f} u/(Tx/E)-1 = {us[i]/(T*xs[i]/E)-1:+.4e}  sxx/T-1={p['stress'][o[i],0,0]/T-1:+.3e}")
