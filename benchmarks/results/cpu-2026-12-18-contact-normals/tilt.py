"""Block gliding down a base tilted by 30 deg (rotated lattices as Points), no gravity,
frictionless: any loss of the block's speed along the incline is the exchange's doing."""
import sys, numpy as np, warpmpm as mpm
from materials import Hypoelastic
shape = sys.argv[1]; theta = np.radians(float(sys.argv[2]) if len(sys.argv) > 2 else 30.0)
dx = 0.1; s = dx / 2
def lattice(lx, ly, lz, org):
    i = np.arange(int(round(lx / s))) + 0.5; j = np.arange(int(round(ly / s))) + 0.5; k = np.arange(int(round(lz / s))) + 0.5
    I, J, K = np.meshgrid(i, j, k, indexing="ij")
    p = np.stack([I.ravel() * s, J.ravel() * s, K.ravel() * s], 1)
    c, sn = np.cos(theta), np.sin(theta)
    R = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]])
    return p @ R.T + org
org = np.array([0.3, 0.3, 0.1])
base = lattice(2.0, 0.3, 0.4, org)
blk = lattice(0.4, 0.2, 0.2, org + np.array([1.2 * np.cos(theta) - 0.3 * np.sin(theta), 1.2 * np.sin(theta) + 0.3 * np.cos(theta), 0.1]))
t = np.array([np.cos(theta), np.sin(theta), 0.0]); v0 = -1.0 * t
grid = mpm.Grid(dx, (26, 20, 6))
B = mpm.Body(mpm.Points(base, s ** 3), Hypoelastic(E=2e5, nu=0.3), density=10.0, name="base")
K = mpm.Body(mpm.Points(blk, s ** 3), Hypoelastic(E=2e4, nu=0.3), density=1.0, name="block", velocity=tuple(v0))
cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="MUSL", precision="float64", cfl=0.3, shape_function=shape),
                       run=mpm.RunConfig(energy=True), device="cpu")
sim = mpm.Simulation(grid, [B, K], cfg, contact=mpm.Contact("frictionless"))
sel = sim.particles()["body"] == 1
steps = int(round(0.3 / sim.dt)); sim.run(steps)
p = sim.particles(); v = p["v"][sel].mean(0)
tt = sim.ledger.terms()
print(f"{shape:9s} theta={np.degrees(theta):.0f} v_along/v0 {np.dot(v, t) / -1.0:.4f} v_normal {np.dot(v, [-t[1], t[0], 0]):+.4f} "
      f"contact work {tt['cum_contact'][-1]:+.3e} KE0 {0.5*p['mass'][sel].sum():.3e}")
