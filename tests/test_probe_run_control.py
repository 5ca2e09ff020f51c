"""Adversarial probes of run control: ``run(steps)`` with bad step counts, and what a refused
call leaves behind. One tiny Simulation per device serves every probe."""

import math

import numpy as np
import pytest

import warpmpm as mpm
from materials import Hypoelastic


@pytest.fixture(scope="module")
def sims():
    made = {}

    def get(device):
        if device not in made:
            grid = mpm.Grid(cell_size=1.0, cells=(4, 4, 4))
            body = mpm.Body(mpm.Box((1, 1, 1), (3, 3, 3)), Hypoelastic(E=1.0, nu=0.2), density=1.0,
                            velocity=(0.01, 0.0, 0.0))
            made[device] = mpm.Simulation(grid, [body], mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64"),
                                                                         run=mpm.RunConfig(energy=True),
                                                                         device=device))
        return made[device]

    return get


BAD_STEPS = [True, False, "10", None, -1, 2.5, math.nan, math.inf, 1 + 0j, [3], np.float64(3.0), np.array([2])]


@pytest.mark.parametrize("steps", BAD_STEPS, ids=[repr(s) for s in BAD_STEPS])
def test_bad_step_count_is_refused_and_changes_nothing(sims, device, steps):
    sim = sims(device)
    before = (sim.steps, sim.time, len(sim.ledger.terms()["time"]))
    with pytest.raises(ValueError, match=r"steps must be an integer >= 0"):
        sim.run(steps)
    assert (sim.steps, sim.time, len(sim.ledger.terms()["time"])) == before


GOOD_STEPS = [0, 1, np.int64(2), np.int32(1), np.uint8(1)]


@pytest.mark.parametrize("steps", GOOD_STEPS, ids=[f"{type(s).__name__}({s})" for s in GOOD_STEPS])
def test_integer_step_counts_of_any_type_run(sims, device, steps):
    sim = sims(device)
    n0 = sim.steps
    sim.run(steps)
    assert sim.steps == n0 + int(steps)
    assert len(sim.ledger.terms()["time"]) == sim.steps
    assert sim.time == pytest.approx(sim.steps * sim.dt, rel=1e-12)


def test_run_returns_the_simulation_for_chaining(sims, device):
    sim = sims(device)
    assert sim.run(0) is sim


def test_dt_above_the_stable_limit_is_refused_naming_both():
    grid = mpm.Grid(cell_size=1.0, cells=(4, 4, 4))
    body = mpm.Body(mpm.Box((1, 1, 1), (3, 3, 3)), Hypoelastic(E=1.0, nu=0.2), density=1.0)
    with pytest.raises(ValueError, match=r"time step dt=10 exceeds the stable limit"):
        mpm.Simulation(grid, [body], mpm.SolverConfig(physics=mpm.PhysicsConfig(dt=10.0), device="cpu"))
