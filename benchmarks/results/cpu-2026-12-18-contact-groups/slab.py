"""Two boxes meeting head-on half a cell above a slab that neither touches (the scene of
tests/test_contact.py::test_a_body_that_touches_neither_of_two_colliding_bodies_leaves_their_contact_alone,
run longer): the boxes' rebound with and without the slab. Run with PYTHONPATH at a checkout."""
import sys

import numpy as np

import warpmpm as mpm
from materials import Hypoelastic
from warpmpm.config import PhysicsConfig, RunConfig


def run(shape, with_slab, steps=600):
    grid = mpm.Grid(0.1, (16, 6, 10))
    mat = Hypoelastic(E=100.0, nu=0.3)
    z0 = 0.25
    b = mpm.Body(mpm.Box((0.35, 0.2, z0), (0.75, 0.4, z0 + 0.2)), mat, density=1.0, velocity=(0.5, 0, 0), name="b")
    c = mpm.Body(mpm.Box((0.85, 0.2, z0), (1.25, 0.4, z0 + 0.2)), mat, density=1.0, velocity=(-0.5, 0, 0), name="c")
    a = mpm.Body(mpm.Box((0.2, 0.1, 0.0), (1.4, 0.5, 0.2)), mat, density=1.0, name="slab")
    cfg = mpm.SolverConfig(physics=PhysicsConfig(scheme="MUSL", precision="float64", dt=1e-3, gravity=(0, 0, 0),
                                                 shape_function=shape), run=RunConfig(energy=True), device="cpu")
    sim = mpm.Simulation(grid, [b, c, a] if with_slab else [b, c], cfg, contact=mpm.Contact("frictionless"))
    sim.run(steps)
    p = sim.particles()
    return p["x"][p["body"] < 2], p["v"][p["body"] == 0].mean(axis=0), p["v"][p["body"] == 1].mean(axis=0)


print(f"{'shape':10s} {'e alone':>8s} {'e slab':>8s} {'v_z of b (slab)':>16s} {'max |x_slab - x_alone|':>23s}")
for shape in sys.argv[1:] or ["linear", "quadratic", "ugimp"]:
    xa, vba, vca = run(shape, False)
    xs, vbs, vcs = run(shape, True)
    e = lambda vb, vc: (vc[0] - vb[0]) / 1.0  # closing speed 1
    print(f"{shape:10s} {e(vba, vca):8.4f} {e(vbs, vcs):8.4f} {vbs[2]:16.2e} {np.abs(xs - xa).max():23.2e}")
