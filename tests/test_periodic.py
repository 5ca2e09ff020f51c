"""Periodic faces (Grid boundaries "periodic" on both faces of an axis): the upper face's nodes
are images of the lower face's, particles wrap around. A body filling a periodic box must move
as in an infinite medium: momentum to round-off, the ledger's identities, a wave's period."""

import math

import numpy as np
import pytest

import warpmpm as mpm
from helpers import solver_config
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
    config = solver_config(mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, precision="float64"),
                                            run=mpm.RunConfig(energy=True), device=device), **cfg)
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


def test_periodic_warp_scatter_matches_atomic(device):
    """The warp-summed scatter (CUDA's default when sorted) through periodic faces gives the
    atomic scatter's particles (on the CPU it is the atomic scatter)."""
    out = []
    for scatter in ("atomic", "warp"):
        sim = periodic_bar(device, "USL", scatter=scatter, sort_interval=5)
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


def test_periodic_faces_keep_particles_under_the_remove_policy(device):
    """With out_of_grid="remove", a particle crossing a periodic face wraps around: nothing is
    removed and the mass stays."""
    sim = periodic_bar(device, "USL", out_of_grid="remove")
    mass = float(np.sum(sim.particles()["mass"]))
    sim.run(200)  # the bar drifts 0.3 a time unit: its last columns cross the faces
    assert sim.removed == 0
    assert float(np.sum(sim.particles()["mass"])) == pytest.approx(mass, rel=1e-12)


@pytest.mark.parametrize("lower,dx,cells", [(0.5, 1 / 16, 16), (0.3, 0.1, 10), (0.0, 0.1, 10)])
def test_wrapped_float32_positions_stay_inside_the_grid(lower, dx, cells):
    """Positions a few ulps past either face, wrapped in float32 (the default precision), land
    where the next scatter finds them inside the grid (lower + u may round onto the upper face)."""
    from warpmpm import stages as K
    from warpmpm.precision import get_precision
    from warpmpm.shape import get_shape_function
    import warp as wp

    P = get_precision("float32")
    f32 = np.float32
    L = dx * cells
    xs = []
    for start in (f32(lower), f32(lower + L)):
        c = start
        for _ in range(40):
            c = np.nextafter(c, f32(-1e9))
            xs.append(c)
    for start in (f32(lower + L),):
        c = start
        for _ in range(40):
            xs.append(c)
            c = np.nextafter(c, f32(1e9))
    n = len(xs)
    pos = np.zeros((n, 3), dtype=f32)
    pos[:, 0] = xs
    pos[:, 1:] = f32(0.5 * dx)
    x = wp.array(pos, dtype=P.vec3, device="cpu")
    wp.launch(K.make_wrap_positions(P, (True, False, False)), n,
              [x, P.vec3(lower, 0.0, 0.0), P.vec3(L, dx, dx), P.scalar(1.0 / dx), P.vec3(cells, 1, 1)], device="cpu")
    nodes = (cells + 1, 2, 2)
    g = [wp.zeros(nodes, dtype=P.scalar), wp.zeros(nodes, dtype=P.vec3), wp.zeros(nodes, dtype=P.vec3)]
    status = wp.zeros(K.STATUS_SIZE, dtype=wp.int32)
    arr = lambda a, t: wp.array(a, dtype=t, device="cpu")
    wp.launch(K.make_p2g(P, get_shape_function("linear", P), with_mass=True), n,
              [K.particles_bundle(P, x, arr(np.zeros((n, 3)), P.vec3), arr(np.ones(n), P.scalar)),
               K.grid_view(P, *[a.flatten() for a in g], (lower, 0.0, 0.0), 1.0 / dx, nodes),
               K.step_context(P, status)], device="cpu")
    assert status.numpy()[K.STATUS_OUT_OF_GRID] == 0
    assert float(np.sum(g[0].numpy())) == pytest.approx(n, rel=1e-6)


@pytest.mark.parametrize("axes,scheme", [((True, True, False), "USL"), ((True, True, True), "USL"),
                                         ((True, True, True), "MUSL")])
def test_periodic_box_is_invariant_under_a_shift_by_whole_cells(axes, scheme):
    """Two and three periodic axes (the folds compose at edges and corners): a velocity field
    and the same field shifted by whole cells give the same motion, shifted, to round-off; the
    ledger's Eq. 18 = Eq. 24 holds; with three periodic axes momentum is conserved."""
    n, dx = (8, 8, 6), 0.25
    Lv = np.array(n) * dx
    k = 2 * math.pi / Lv

    def run(shift):
        def v(x):
            y = x - shift
            out = np.zeros_like(x)
            out[:, 0] = 0.2 + 0.02 * np.sin(k[1] * y[:, 1]) + 0.01 * np.sin(k[0] * y[:, 0])
            out[:, 1] = 0.15 + 0.02 * np.sin(k[2] * y[:, 2]) * axes[2] + 0.01 * np.cos(k[0] * y[:, 0])
            out[:, 2] = (-0.1 + 0.02 * np.sin(k[0] * y[:, 0]) * np.cos(k[1] * y[:, 1])) * axes[2]
            return out

        faces = {}
        for a, name in enumerate("xyz"):
            faces[name + "-"] = faces[name + "+"] = "periodic" if axes[a] else "roller"
        body = mpm.Body(mpm.Box((0, 0, 0), tuple(Lv)), Hypoelastic(E=10.0, nu=0.3), 1.0, ppc=2, velocity=v)
        sim = mpm.Simulation(mpm.Grid(dx, n, boundaries=faces), [body],
                             mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, precision="float64"),
                                              run=mpm.RunConfig(energy=True),
                                              device="cpu"))
        X0 = sim.particles()["x"]
        p0 = sim.particles()
        sim.run(150)
        return X0, p0, sim.particles(), sim.ledger

    s = np.array([3, 5, 2 if axes[2] else 0]) * dx
    XA, pa0, pa, ledger = run(np.zeros(3))
    XB, _, pb, _ = run(s)
    key = {tuple(np.round(np.mod(x, Lv) / dx * 4).astype(int)): i for i, x in enumerate(XA)}
    idx = np.array([key[tuple(np.round(np.mod(x - s, Lv) / dx * 4).astype(int))] for x in XB])
    assert np.max(np.abs(np.mod(pb["x"] - s - pa["x"][idx] + Lv / 2, Lv) - Lv / 2)) < 1e-12
    assert np.max(np.abs(pb["v"] - pa["v"][idx])) < 1e-12
    assert np.max(np.abs(pb["stress"] - pa["stress"][idx])) < 1e-10 * np.max(np.abs(pa["stress"]))
    t = ledger.terms()
    assert np.max(np.abs(t["interpolation"] - t["interpolation_eq24"])) < 1e-13 * ledger.energy_initial
    if all(axes):
        P0 = np.sum(pa0["mass"][:, None] * pa0["v"], axis=0)
        P1 = np.sum(pa["mass"][:, None] * pa["v"], axis=0)
        assert np.max(np.abs(P1 - P0)) < 1e-12 * np.sum(pa["mass"])
