"""A block (E = 2e4) sliding down a base (E = 2e5) on a plane tilted by 30°, MUSL, float64:
its mean slide after 0.3 s against ½ g (sinθ − μ cosθ) t²."""
import sys, numpy as np, warpmpm as mpm
from materials import Hypoelastic
shape, mu = sys.argv[1], float(sys.argv[2])
G, THETA = 10.0, np.pi / 6
def slab(top):
    def stress(x):
        h = top - x[:, 1]; out = np.zeros((len(x), 3, 3))
        out[:, 1, 1] = -G * np.cos(THETA) * h
        out[:, 0, 1] = out[:, 1, 0] = G * min(mu, np.tan(THETA)) * np.cos(THETA) * h
        return out
    return stress
grid = mpm.Grid(0.1, (16, 6, 4), boundaries={"y-": "fixed"})
base = mpm.Body(mpm.Box((0.0, 0.0, 0.0), (1.6, 0.2, 0.4)), Hypoelastic(E=2e5, nu=0.3), density=1.0, name="base")
block = mpm.Body(mpm.Box((0.2, 0.2, 0.1), (0.6, 0.4, 0.3)), Hypoelastic(E=2e4, nu=0.3), density=1.0, name="block", stress=slab(0.4))
cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="MUSL", precision="float64", cfl=0.3, shape_function=shape,
                                                 gravity=(G * np.sin(THETA), -G * np.cos(THETA), 0.0)),
                       run=mpm.RunConfig(energy=True), device="cpu")
contact = mpm.Contact("coulomb", mu=mu) if mu > 0 else mpm.Contact("frictionless")
sim = mpm.Simulation(grid, [base, block], cfg, contact=contact)
p0 = sim.particles(); sel = p0["body"] == 1
sim.run(int(round(0.3 / sim.dt)))
got = float(np.mean(sim.particles()["x"][sel, 0] - p0["x"][sel, 0]))
exact = 0.5 * G * max(np.sin(THETA) - mu * np.cos(THETA), 0.0) * sim.time ** 2
t = sim.ledger.terms()
print(f"{shape:9s} mu={mu:.1f} slide {got:.4f} exact {exact:.4f} ratio {got / exact if exact else float('nan'):.4f} "
      f"contact work {t['cum_contact'][-1]:+.3e} friction {t['cum_friction'][-1]:+.3e}")
