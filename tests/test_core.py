"""Core solver: conservation, the paper's single point and mode-1 bar."""

import math

import numpy as np
import pytest

import warpmpm as mpm
from materials import Hypoelastic
from warpmpm.scenes import bar_scene, single_point_scene

from helpers import com_period, com_velocity, solver_config

SCHEMES = ["USF", "USL", "MUSL", "USAVG"]


def random_block(device, scheme, precision, seed=0, energy=False, **cfg):
    """A free body of randomly placed particles (each uniformly at random in the middle of
    its own eighth of a cell), translating, spinning and breathing slowly enough that no
    particle leaves the body's cells: a particle entering an empty cell makes a node of
    tiny mass, where USL is unstable (paper, after Eq. 14; a hard case of its own)."""
    rng = np.random.default_rng(seed)
    k = 2
    lattice = np.stack(np.meshgrid(*[np.arange(2.0, 6.0, 1.0 / k)] * 3, indexing="ij"), -1).reshape(-1, 3)
    x = lattice + rng.uniform(0.1, 0.4, size=lattice.shape)
    n = len(x)
    c = np.array([4.0, 4.0, 4.0])

    def velocity(x):
        r = x - c
        return np.array([0.005, -0.002, 0.001]) + 0.004 * r + np.cross([0.0, 0.0, 0.003], r)

    body = mpm.Body(mpm.Points(x, 4.0**3 / n), Hypoelastic(E=50.0, nu=0.3), density=2.0, velocity=velocity)
    grid = mpm.Grid(cell_size=1.0, cells=(8, 8, 8))
    cfg = solver_config(mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, cfl=0.2, precision=precision),
                                         run=mpm.RunConfig(energy=energy), device=device), **cfg)
    return mpm.Simulation(grid, [body], cfg)


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_mass_and_momentum_conserved(device, scheme, precision):
    sim = random_block(device, scheme, precision)
    before = sim.particles()
    p0 = np.sum(before["mass"][:, None].astype(np.float64) * before["v"], axis=0)
    sim.run(100)
    after = sim.particles()
    p1 = np.sum(after["mass"][:, None].astype(np.float64) * after["v"], axis=0)
    # grid mass after the last scatter equals the particle mass (Eq. 4, Eq. 3)
    grid_mass = float(np.sum(sim.state.grid_m.numpy(), dtype=np.float64))
    eps = np.finfo(precision).eps
    total_mass = float(np.sum(after["mass"], dtype=np.float64))
    assert abs(grid_mass - total_mass) <= 50 * eps * total_mass
    assert np.array_equal(before["mass"], after["mass"])
    # momentum: the internal forces sum to zero node-wise in total (Σ_v ∇S_v = 0)
    scale = np.sum(after["mass"] * np.linalg.norm(after["v"], axis=1), dtype=np.float64)
    assert np.all(np.abs(p1 - p0) <= 200 * eps * scale), (p0, p1)
    # and the motion is not trivial: the pre-stress did change velocities
    assert np.max(np.abs(after["v"] - before["v"])) > 1e-3


@pytest.mark.parametrize("scheme", ["USF", "USL"])
def test_single_point_period_and_energy(device, scheme):
    sc = single_point_scene(scheme=scheme, device=device)
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    steps = int(round(10 * sc.period / sim.dt))
    sim.run(steps)
    t, v = com_velocity(sim)
    period = com_period(sim)
    assert abs(period - 1.0) < 0.01, period
    total = sim.ledger.terms()["total"]
    last = t > t[-1] - sc.period
    if scheme == "USL":
        assert total[-1] < 0.01 * sc.energy, total[-1]  # strongly dissipative
    else:
        assert abs(np.mean(total[last]) / sc.energy - 1.0) < 0.01, np.mean(total[last])


@pytest.mark.parametrize("scheme", SCHEMES)
def test_bar_mode1_period(device, scheme):
    sc = bar_scene(mode=1, scheme=scheme, device=device)
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    sim.run(int(round(3 * sc.period / sim.dt)))
    period = com_period(sim)
    assert abs(period / sc.period - 1.0) < 0.01, period
    # the centre-of-mass velocity follows Eq. 68
    t, v = com_velocity(sim)
    assert np.max(np.abs(v - sc.exact_com_velocity(t))) < 0.05 * sc.v0 / (sc.beta * sc.length)


def test_uniaxial_bar_stays_one_dimensional(device):
    """Rollers on the sides: no lateral motion, so the 3D bar is the paper's 1D bar."""
    sc = bar_scene(mode=5, scheme="USL", device=device, energy=False)
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    sim.run(200)
    p = sim.particles()
    assert np.max(np.abs(p["v"][:, 1:])) == 0.0
    assert np.max(np.abs(p["x"][:, 1:] - np.round(p["x"][:, 1:] * 4) / 4)) < 1e-12


@pytest.mark.skipif("cuda:0" not in __import__("conftest").DEVICES, reason="needs a CUDA device")
@pytest.mark.parametrize("scheme", SCHEMES)
def test_cpu_and_cuda_agree(scheme):
    out = {}
    for device in ("cpu", "cuda:0"):
        sc = bar_scene(mode=5, scheme=scheme, device=device, precision="float32", energy=False)
        sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
        sim.run(500)
        out[device] = sim.particles()
    for key in ("x", "v", "stress"):
        a, b = out["cpu"][key].astype(np.float64), out["cuda:0"][key].astype(np.float64)
        scale = np.max(np.abs(a)) + 1e-30
        assert np.max(np.abs(a - b)) <= 1e-4 * scale, key


@pytest.mark.skipif("cuda:0" not in __import__("conftest").DEVICES, reason="needs a CUDA device")
@pytest.mark.parametrize("scheme", SCHEMES)
def test_cpu_and_cuda_agree_to_1e10_in_float64(scheme):
    """The paper's bar in float64 with the ledger: CUDA's sums run in another order than the
    CPU's, so the two differ by round-off only, 1e-10 of each field's scale, ledger included."""
    out = {}
    for device in ("cpu", "cuda:0"):
        sc = bar_scene(mode=5, scheme=scheme, device=device, precision="float64", energy=True)
        sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
        sim.run(500)
        out[device] = dict(sim.particles(), ledger=sim.ledger_totals())
    for key in ("x", "v", "stress", "ledger"):
        a, b = out["cpu"][key], out["cuda:0"][key]
        assert np.max(np.abs(a - b)) <= 1e-10 * (np.max(np.abs(a)) + 1e-300), key


def test_cfl_time_step():
    sc = bar_scene(mode=1, device="cpu", energy=False)
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="USL", cfl=0.5), device="cpu")
    sim = mpm.Simulation(sc.grid, sc.bodies, cfg)
    c = 10.0
    v_max = np.max(np.linalg.norm(sim.particles()["v"], axis=1))
    assert math.isclose(sim.critical_dt, 1.0 / (c + v_max), rel_tol=1e-6)
    assert math.isclose(sim.dt, 0.5 * sim.critical_dt)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_fused_stages_match_separate_stages(device, scheme):
    """Stage fusion (force into p2g, gather with the USL stress update) changes no result."""
    out = []
    for fuse in (True, False):
        sc = bar_scene(mode=5, scheme=scheme, device=device, energy=True)
        cfg = solver_config(sc.config, fuse=fuse)
        sim = mpm.Simulation(sc.grid, sc.bodies, cfg)
        sim.run(300)
        out.append((sim.particles(), sim.ledger.terms(), len(sim.plan.steps[0])))
    (p_f, t_f, n_f), (p_s, t_s, n_s) = out
    if scheme != "USF":
        assert n_f < n_s  # fewer launches
    for key in ("x", "v", "stress", "volume"):
        np.testing.assert_allclose(p_f[key], p_s[key], rtol=0, atol=1e-13 * max(1.0, np.max(np.abs(p_s[key]))))
    np.testing.assert_allclose(t_f["total"], t_s["total"], rtol=1e-12)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_sorting_by_cell_changes_only_round_off(device, scheme):
    """Particles sorted by cell every few steps give the same motion (to round-off), read
    back in the original particle order."""
    out = []
    for interval in (0, 3):
        sim = random_block(device, scheme, "float64")
        sim = mpm.Simulation(sim.grid, sim.bodies, solver_config(sim.config, sort_interval=interval))
        sim.run(50)
        out.append(sim.particles())
    assert not np.array_equal(sim.state.ids.numpy(), np.arange(sim.state.n))  # it did reorder
    for key in ("x", "v", "stress", "volume", "mass"):
        scale = max(1e-30, np.max(np.abs(out[0][key])))
        assert np.max(np.abs(out[0][key] - out[1][key])) <= 1e-12 * scale, key
