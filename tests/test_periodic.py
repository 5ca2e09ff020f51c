"""Periodic faces (Grid boundaries "periodic" on both faces of an axis): the upper face's nodes
are images of the lower face's, particles wrap around. A body filling a periodic box must move
as in an infinite medium: momentum to round-off, the ledger's identities, a wave's period."""

import math

import numpy as np
import pytest

import warpmpm as mpm
from materials import Hypoelastic

L = 4.0
PERIODIC_X = {"x-": "periodic", "x+": "periodic", "y-": "roller", "y+": "roller", "z-": "roller", "z+": "roller"}


def periodic_bar(device, scheme, v_mean=0.3, amplitude=0.01, cells=16, **cfg):
    """A bar filling a box periodic along x (rollers across, ν = 0: a 1D bar, c = 10), drifting
    at ``v_mean`` with a standing wave of one wavelength L on top."""
    grid = mpm.Grid(L / cells, (cells, 2, 2), boundaries=PERIODIC_X)
    k = 2 * math.pi / L

    def velocity(x):
        return np.c_[v_mean + amplitude * np.sin(k * x[:, 0]), np.zeros(len(x)), np.zeros(len(x))]

    body = mpm.Body(mpm.Box((0, 0, 0), (L, 2 * L / cells, 2 * L / cells)), Hypoelastic(E=100.0, nu=0.0), 1.0, ppc=2,
                    velocity=velocity)
    config = mpm.SolverConfig(scheme=scheme, precision="float64", energy=True, device=device, **cfg)
    return mpm.Simulation(grid, [body], config)


@pytest.mark.parametrize("scheme", ["USF", "USL", "MUSL"])
def test_periodic_bar_conserves_momentum_and_keeps_the_ledger_identities(device, scheme):
    """The bar drifts across the periodic faces (its last columns of particles wrap): total
    momentum is conserved to round-off, the particles stay in [0, L), the interpolation error
    in node form (Eq. 18) equals its particle form (Eq. 24) to round-off at every step, and the
    energy stays within 0.1 % of E₀ over three wave periods."""
    sim = periodic_bar(device, scheme)
    p0 = sim.particles()
    P0 = np.sum(p0["mass"][:, None] * p0["v"], axis=0)
    period = L / 10.0
    sim.run(int(round(3 * period / sim.dt)))
    p = sim.particles()
    assert np.all(p["x"][:, 0] >= 0) and np.all(p["x"][:, 0] < L)
    drift = np.mod(p["x"][:, 0] - p0["x"][:, 0], L)
    assert np.all(drift > 0.3)  # everyone moved on by ~0.36 (and the last column wrapped)
    P = np.sum(p["mass"][:, None] * p["v"], axis=0)
    mass = float(np.sum(p["mass"]))
    assert np.max(np.abs(P - P0)) < 1e-13 * mass
    t = sim.ledger.terms()
    e0 = sim.ledger.energy_initial
    assert np.max(np.abs(t["interpolation"] - t["interpolation_eq24"])) < 1e-13 * e0
    assert np.max(np.abs(t["total"] / e0 - 1)) < 1e-3


def wave_period(sim, periods=5):
    """Period of the standing wave from the minima of the kinetic energy (twice the wave's
    frequency), over ``periods`` periods L/c."""
    sim.run(int(round(periods * L / 10.0 / sim.dt)))
    t = sim.ledger.terms()
    ke = t["kinetic"]
    i = np.nonzero((ke[1:-1] < ke[:-2]) & (ke[1:-1] <= ke[2:]))[0] + 1
    return 2 * (t["time"][i[-1]] - t["time"][i[0]]) / (len(i) - 1)


def test_periodic_bar_has_the_period_of_an_infinite_bar(device):
    """A standing wave of wavelength L on a bar with no ends (USF): its period converges to
    L/c at least at second order in Δx, from above (the lumped-mass grid is dispersive). Measured:
    T c/L = 1.0198 at 16 cells a wavelength, 1.0025 at 32 (errors 8× apart)."""
    errors = []
    for cells in (16, 32):
        T = wave_period(periodic_bar(device, "USF", v_mean=0.0, cells=cells))
        errors.append(T / (L / 10.0) - 1)
    assert 0 < errors[1] < errors[0] < 0.03
    assert errors[0] / errors[1] > 3.0  # at least second order


def test_periodic_block_scatter_matches_atomic(device):
    out = []
    for scatter in ("atomic", "block"):
        sim = periodic_bar(device, "USL", scatter=scatter, block_dim=32, sort_interval=5)
        sim.run(200)
        out.append(sim.particles())
    for key in ("x", "v", "stress"):
        assert np.max(np.abs(out[0][key] - out[1][key])) <= 1e-12 * max(1e-30, np.max(np.abs(out[0][key]))), key


@pytest.mark.parametrize("faces,match", [
    ({"x-": "periodic"}, "pairs"),
    ({"x-": "periodic", "x+": "fixed"}, "pairs"),
    ({"y-": "free", "y+": "periodic"}, "pairs"),
])
def test_periodic_faces_come_in_pairs(faces, match):
    with pytest.raises(ValueError, match=match):
        mpm.Grid(1.0, (4, 4, 4), boundaries=faces)


def test_periodic_face_prescribes_no_velocity():
    with pytest.raises(ValueError, match="prescribes no velocity"):
        mpm.BoundaryCondition("periodic", 1.0)


@pytest.mark.parametrize("shape", ["ugimp", "quadratic"])
def test_periodic_faces_need_the_linear_hat(shape):
    with pytest.raises(ValueError, match="periodic faces work with shape_function='linear'"):
        periodic_bar("cpu", "USL", shape_function=shape)
