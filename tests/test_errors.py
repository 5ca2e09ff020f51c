"""Bad input stops with a clear error that says what is wrong."""

import pytest

import warpmpm as mpm
from helpers import solver_config
from materials import Hypoelastic
from warpmpm.scenes import bar_scene


def small_scene(**cfg):
    grid = mpm.Grid(cell_size=1.0, cells=(4, 4, 4))
    body = mpm.Body(mpm.Box((1, 1, 1), (3, 3, 3)), Hypoelastic(E=1.0, nu=0.2), density=1.0)
    return grid, [body], solver_config(device="cpu", **cfg)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="XYZ")), "unknown scheme"),
        (lambda: mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float16")), "unknown precision"),
        (lambda: mpm.SolverConfig(physics=mpm.PhysicsConfig(dt=-1.0)), "dt must be a positive"),
        (lambda: mpm.SolverConfig(physics=mpm.PhysicsConfig(cfl=2.0)), "cfl must lie"),
        (lambda: mpm.Grid(cell_size=0.0, cells=(1, 1, 1)), "cell_size"),
        (lambda: mpm.Grid(cell_size=1.0, cells=(0, 1, 1)), "cells"),
        (lambda: mpm.Grid(cell_size=1.0, cells=(1, 1, 1), boundaries={"w+": "fixed"}), "unknown grid face"),
        (lambda: mpm.Grid(cell_size=1.0, cells=(1, 1, 1), boundaries={"x+": "sticky"}), "unknown boundary kind"),
        (lambda: Hypoelastic(E=-1.0), "E must be > 0"),
        (lambda: Hypoelastic(E=1.0, nu=0.5), "nu must lie"),
        (lambda: mpm.Box((0, 0, 0), (0, 1, 1)), "Box.hi must exceed"),
        (lambda: mpm.Sphere((0, 0, 0), -1.0), "radius"),
        (lambda: mpm.Body(mpm.Box((0, 0, 0), (1, 1, 1)), Hypoelastic(E=1.0), density=0.0), "density"),
    ],
)
def test_bad_parameters_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_time_step_above_limit_raises():
    grid, bodies, _ = small_scene()
    with pytest.raises(ValueError, match="exceeds the stable limit"):
        mpm.Simulation(grid, bodies, mpm.SolverConfig(physics=mpm.PhysicsConfig(dt=10.0), device="cpu"))


def test_body_outside_grid_raises():
    grid = mpm.Grid(cell_size=1.0, cells=(2, 2, 2))
    body = mpm.Body(mpm.Box((1, 1, 1), (3, 3, 3)), Hypoelastic(E=1.0), density=1.0)
    with pytest.raises(ValueError, match="outside the grid"):
        mpm.Simulation(grid, [body], mpm.SolverConfig(device="cpu"))


def test_particles_leaving_grid_stop_the_run():
    grid = mpm.Grid(cell_size=1.0, cells=(4, 4, 4))
    body = mpm.Body(mpm.Box((2, 1, 1), (3, 3, 3)), Hypoelastic(E=1.0), density=1.0, velocity=(0.5, 0, 0))
    sim = mpm.Simulation(grid, [body], mpm.SolverConfig(physics=mpm.PhysicsConfig(cfl=0.9), device="cpu"))
    with pytest.raises(mpm.SimulationError, match="left the grid"):
        sim.run(100)


def test_a_body_launched_faster_than_its_waves_that_leaves_the_grid_is_told_to_enlarge_it():
    """A body thrown at twice its wave speed leaves the grid at about that speed: the advice is
    a larger grid, not a smaller step; only a particle faster than the waves and than half
    again the set-up speeds reads as thrown out by an instability."""
    grid = mpm.Grid(cell_size=0.5, cells=(8, 4, 4))
    material = Hypoelastic(E=1.0)
    c = material.wave_speed(1.0)
    body = mpm.Body(mpm.Box((2.5, 0.5, 0.5), (3.5, 1.5, 1.5)), material, density=1.0, velocity=(2.0 * c, 0, 0))
    sim = mpm.Simulation(grid, [body], mpm.SolverConfig(physics=mpm.PhysicsConfig(cfl=0.5), device="cpu"))
    with pytest.raises(mpm.SimulationError, match="left the grid") as err:
        sim.run(200)
    assert "enlarge Grid.cells" in str(err.value) and "unstable" not in str(err.value)
    assert "gone unstable" in sim._out_of_grid_hint(3.1 * c)  # faster than 1.5 × 2c and than c
    assert "enlarge Grid.cells" in sim._out_of_grid_hint(2.9 * c)
    at_rest = mpm.Simulation(grid, [mpm.Body(mpm.Box((2.5, 0.5, 0.5), (3.5, 1.5, 1.5)), material, density=1.0)],
                             mpm.SolverConfig(device="cpu"))
    assert "gone unstable" in at_rest._out_of_grid_hint(1.1 * c)
    assert "enlarge Grid.cells" in at_rest._out_of_grid_hint(0.9 * c)


def test_ledger_off_allocates_and_launches_nothing_for_it():
    sc = bar_scene(mode=1, device="cpu", energy=False)
    off = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    sc_on = bar_scene(mode=1, device="cpu", energy=True)
    on = mpm.Simulation(sc_on.grid, sc_on.bodies, sc_on.config)
    assert off.ledger is None and off.state.ledger_rows is None and off.state.ledger_totals is None
    assert on.device_bytes() > off.device_bytes()
    from warpmpm import stages as K

    P = off.precision
    assert K.make_clock(P, with_ledger=False, adaptive=False) in off.kernels
    assert K.make_clock(P, with_ledger=True, adaptive=False) in on.kernels
    assert K.make_clock(P, with_ledger=True, adaptive=False) not in off.kernels
    assert K.make_grid_update(P, has_bc=True, with_ledger=True) in on.kernels
    assert K.make_grid_update(P, has_bc=True, with_ledger=True) not in off.kernels
    # the ledger-free kernels are shared, the ledger variants never launched without it
    assert K.make_ledger_reduce() in on.kernels and K.make_ledger_reduce() not in off.kernels
    assert len(off.kernels) == len(on.kernels) - 1  # the bucket reduction is the only extra launch
    with pytest.raises(RuntimeError, match="ledger is off"):
        off.ledger_totals()
