"""Quasi-static starts: damping brings a loaded body to its static state, the ledger books what
the damping takes, and the dynamic run that follows is undamped. Static states are checked
against closed forms: a bar under an end traction (u = T x / E), a laterally confined soil
column under gravity (σ_zz = −ρ g (H − z), σ_xx = ν/(1 − ν) σ_zz); follower pressures against
Nanson's formula."""

import numpy as np
import pytest

import warpmpm as mpm
from materials import Hypoelastic, NeoHookean

E, L, RHO, T = 100.0, 20.0, 1.0, 0.5
PERIOD = 4 * L / np.sqrt(E / RHO)  # the bar's first period


def _config(device="cpu", energy=True, particle_error=False, **physics):
    return mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64", cfl=0.5, **physics),
                            run=mpm.RunConfig(energy=energy, particle_error=particle_error), device=device)


def _bar(damping, device="cpu", scheme="MUSL", energy=True, load_time=mpm.TimeFunction("ramp", PERIOD), traction=T,
         particle_error=False, **physics):
    """The paper's bar, fixed at x = 0 with rollers on its sides (ν = 0: uniaxial stress), pulled
    at x = L by a traction ramped in over one period."""
    grid = mpm.Grid(cell_size=1.0, cells=(int(L) + 4, 1, 1),
                    boundaries={"x-": "fixed", "y-": "roller", "y+": "roller", "z-": "roller", "z+": "roller"})
    bar = mpm.Body(mpm.Box((0, 0, 0), (L, 1, 1)), Hypoelastic(E=E, nu=0.0), density=RHO, ppc=2, name="bar")
    load = mpm.Traction("bar", "x+", (traction, 0.0, 0.0), time=load_time)
    return mpm.Simulation(grid, [bar], _config(device, energy, particle_error, scheme=scheme, **physics),
                          loads=[load], damping=damping)


@pytest.mark.parametrize("damping", [mpm.LocalDamping(0.8), mpm.KineticDamping()], ids=["local", "kinetic"])
def test_a_bar_settles_to_its_static_elongation_and_the_ledger_books_the_damping(damping, device):
    sim = _bar(damping, device)
    x0 = sim.particles()["x"][:, 0].copy()
    report = sim.settle(tol=1e-8, check_every=200)
    assert not sim.damping_active and report.kinetic <= 1e-8 * report.scale
    u = sim.particles()["x"][:, 0] - x0
    tip = int(np.argmax(x0))
    # the static elongation F L / (E A) at the end particle, x = L − h/2
    assert abs(u[tip] / (T * x0[tip] / E) - 1) < 5e-3
    slope = np.polyfit(x0, u, 1)[0]
    assert abs(slope / (T / E) - 1) < 5e-3
    t = sim.ledger.terms()
    work = t["cum_work"][-1]
    assert t["damped"][-1] > 0.1 * work  # the damping took the waves' energy
    # kinetic + strain + damped = E₀ + work + the paper's error terms, every step
    assert np.max(np.abs(t["balance"])) < 1e-12 * work
    # the dynamic run that follows starts at rest, undamped, and stays there
    sim.run(400)
    t = sim.ledger.terms()
    assert t["damped"][-1] == t["damped"][-401]
    u2 = sim.particles()["x"][:, 0] - x0
    assert np.max(np.abs(u2 - u)) < 1e-3 * np.max(u)


@pytest.mark.parametrize("scheme", ["USF", "USL", "MUSL", "USAVG"])
def test_local_damping_keeps_the_ledger_identities(scheme):
    """Local damping is a force of the node update: the paper's identities still hold to
    round-off with it, Eq. 19's algorithm error against its tangent form (volumes fixed, so
    that the two are equal for a hypoelastic material)."""
    sim = _bar(mpm.LocalDamping(0.6), scheme=scheme, update_volume=False, load_time=mpm.TimeFunction("smooth", PERIOD))
    sim.run(300)
    t = sim.ledger.terms()
    scale = t["cum_work"][-1]
    assert t["damped"][-1] > 0
    assert np.max(np.abs(t["algorithm"] - t["algorithm_tangent"])) < 1e-12 * scale
    assert np.max(np.abs(t["interpolation"] - t["interpolation_eq24"])) < 1e-12 * scale
    assert np.max(np.abs(t["balance"])) < 1e-12 * scale


def test_zero_local_damping_is_bit_for_bit_no_damping():
    a = _bar(None).run(200)
    b = _bar(mpm.LocalDamping(0.0)).run(200)
    for key, value in a.particles().items():
        assert np.array_equal(value, b.particles()[key]), key
    ra, rb = a.ledger.raw(), b.ledger.raw()
    for key in ra:
        assert np.array_equal(ra[key], rb[key]), key


@pytest.mark.parametrize("shape", ["linear", "quadratic"])
def test_a_soil_column_settles_to_the_geostatic_stress(shape, device):
    """A column on a fixed base between rollers (K₀ conditions) under gravity. Linear hats give
    a stress constant in each cell, exact at the cell's centre; the quadratic B-spline's is
    compared at the particles."""
    E_soil, nu, g, H = 1e4, 0.3, 10.0, 10.0
    grid = mpm.Grid(cell_size=1.0, cells=(1, 1, int(H) + 2),
                    boundaries={"z-": "fixed", "x-": "roller", "x+": "roller", "y-": "roller", "y+": "roller"})
    col = mpm.Body(mpm.Box((0, 0, 0), (1, 1, H)), Hypoelastic(E=E_soil, nu=nu), density=RHO, ppc=2, name="soil")
    sim = mpm.Simulation(grid, [col], _config(device, gravity=(0.0, 0.0, -g), shape_function=shape),
                         damping=mpm.LocalDamping(0.8))
    z0 = sim.particles()["x"][:, 2].copy()
    sim.settle(tol=1e-8)
    s = sim.particles()["stress"]
    depth_at = np.floor(z0) + 0.5 if shape == "linear" else z0
    lower = z0 < 0.8 * H
    vertical = -RHO * g * (H - depth_at[lower])
    assert np.max(np.abs(s[lower, 2, 2] / vertical - 1)) < 0.02
    k0 = nu / (1 - nu)
    for axis in (0, 1):
        assert np.max(np.abs(s[lower, axis, axis] / (k0 * s[lower, 2, 2]) - 1)) < 1e-10


def test_follower_pressure_turns_and_stretches_with_the_surface():
    """Nanson's formula: the force of a follower pressure on the x+ face is −p J F⁻ᵀ N A₀, its
    sum over the face what reaches the nodes (the loads' node forces after one step)."""
    grid = mpm.Grid(cell_size=0.5, cells=(8, 8, 8))
    p = 2.0
    block = mpm.Body(mpm.Box((1.0, 1.0, 1.0), (3.0, 3.0, 3.0)), NeoHookean(E=100.0, nu=0.3), density=1.0, ppc=2,
                     name="block")
    c, s = np.cos(0.4), np.sin(0.4)
    cases = {"turned": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]), "stretched along y": np.diag([1.0, 2.0, 1.0]),
             "stretched along x": np.diag([2.0, 1.0, 1.0])}
    area = 4.0  # the face's 2 × 2
    for name, F in cases.items():
        sim = mpm.Simulation(grid, [block], _config(energy=False, gravity=(0.0, 0.0, 0.0)),
                             loads=[mpm.Pressure("block", "x+", pressure=p, follower=True)])
        q = sim.state.internal[0]
        q.assign(np.tile(NeoHookean.internal_of(F), (q.shape[0], 1)))
        sim.run(1)
        total = sim.state.grid_fext.numpy().reshape(-1, 3).sum(axis=0)
        want = -p * area * np.linalg.det(F) * np.linalg.inv(F).T @ np.array([1.0, 0.0, 0.0])
        np.testing.assert_allclose(total, want, rtol=1e-12, atol=1e-12, err_msg=name)


def test_a_follower_load_on_a_material_without_F_is_refused():
    grid = mpm.Grid(cell_size=1.0, cells=(4, 4, 4))
    body = mpm.Body(mpm.Box((1, 1, 1), (3, 3, 3)), Hypoelastic(E=1.0, nu=0.2), density=1.0, name="b")
    with pytest.raises(ValueError, match="deformation gradient"):
        mpm.Simulation(grid, [body], _config(), loads=[mpm.Pressure("b", "x+", pressure=1.0, follower=True)])


@pytest.mark.parametrize("make,match", [
    (lambda: mpm.LocalDamping(1.0), "alpha"),
    (lambda: mpm.LocalDamping(-0.1), "alpha"),
    (lambda: mpm.LocalDamping("0.5"), "alpha"),
    (lambda: _bar(mpm.KineticDamping(), energy=False), "RunConfig\\(energy=True\\)"),
    (lambda: _bar(mpm.LocalDamping(0.5), particle_error=True), "particle_error"),
    (lambda: _bar("local"), "damping must be"),
    (lambda: _bar(None).settle(), "needs damping"),
    (lambda: _bar(mpm.LocalDamping(0.8)).settle(tol=0.0), "tol"),
    (lambda: _bar(mpm.LocalDamping(0.8)).settle(max_steps=0), "max_steps"),
    (lambda: _bar(mpm.LocalDamping(0.8)).damping_off().settle(), "off already"),
    (lambda: mpm.Pressure("bar", "x+", pressure=1.0, follower="yes"), "follower"),
])
def test_bad_damping_input_is_refused_naming_what_is_wrong(make, match):
    with pytest.raises((TypeError, ValueError), match=match):
        make()


def test_settle_that_runs_out_of_steps_says_so_and_keeps_the_state():
    sim = _bar(mpm.LocalDamping(0.1))
    with pytest.raises(mpm.SimulationError, match="still on"):
        sim.settle(tol=1e-12, max_steps=300, check_every=100)
    assert sim.steps == 300 and sim.damping_active


def test_settle_without_the_ledger_measures_the_kinetic_energy_itself():
    sim = _bar(mpm.LocalDamping(0.8), energy=False)
    x0 = sim.particles()["x"][:, 0].copy()
    sim.settle(tol=1e-8, check_every=200)
    u = sim.particles()["x"][:, 0] - x0
    tip = int(np.argmax(x0))
    assert abs(u[tip] / (T * x0[tip] / E) - 1) < 5e-3 and not sim.damping_active


def test_a_sphere_under_external_pressure_settles_to_uniform_hydrostatic_stress():
    """Lamé's solid sphere: a pressure p on the surface gives σ = −p I everywhere inside. The
    surface's particles share its area 4πR² equally, their forces pointing inward. A residual
    surface wave of ~10⁻³ of the work keeps going under local damping on this coarse sphere (8
    cells across), so the test settles to tol 5·10⁻³ and allows the deviatoric stress it leaves."""
    p, R = 1.0, 1.0
    grid = mpm.Grid(cell_size=0.25, cells=(12, 12, 12))
    ball = mpm.Body(mpm.Sphere((1.5, 1.5, 1.5), R), Hypoelastic(E=1e3, nu=0.25), density=1.0, ppc=2, name="ball")
    load = mpm.Pressure("ball", "surface", pressure=p, time=mpm.TimeFunction("smooth", 0.5))
    sim = mpm.Simulation(grid, [ball], _config(gravity=(0.0, 0.0, 0.0)), loads=[load], damping=mpm.LocalDamping(0.8))
    f = sim.model.load_forces[0]
    x0 = sim.particles()["x"]
    r = x0 - 1.5
    assert np.sum(np.linalg.norm(f, axis=1)) == pytest.approx(4 * np.pi * R**2 * p, rel=1e-12)
    assert np.all(np.einsum("ij,ij->i", f, r) <= 0)  # inward
    sim.settle(tol=5e-3)
    s = sim.particles()["stress"]
    inner = np.linalg.norm(r, axis=1) < 0.6 * R
    mean = np.trace(s[inner], axis1=1, axis2=2) / 3
    assert abs(np.mean(mean) / -p - 1) < 0.01
    assert np.max(np.abs(mean / -p - 1)) < 0.05
    dev = s[inner] - mean[:, None, None] * np.eye(3)
    assert np.max(np.abs(dev)) < 0.1 * p


def test_points_with_area_vectors_load_like_the_face_they_describe():
    face = _bar(None, energy=False)
    x = face.model.samples[0]["x"]
    on = np.isclose(x[:, 0], x[:, 0].max())
    pts = x[on] + [0.25, 0.0, 0.0]  # the particles' faces at x = L
    explicit = _bar(None, energy=False)
    load = mpm.Traction("bar", traction=(T, 0.0, 0.0), points=pts, areas=np.tile([0.25, 0.0, 0.0], (len(pts), 1)),
                        time=mpm.TimeFunction("ramp", PERIOD))
    explicit = mpm.Simulation(face.grid, face.bodies, face.config, loads=[load])
    np.testing.assert_allclose(explicit.model.load_forces[0], face.model.load_forces[0], rtol=1e-14)
    np.testing.assert_allclose(explicit.model.load_offsets[0], face.model.load_offsets[0], rtol=1e-14, atol=1e-15)
    with pytest.raises(ValueError, match="nearest the same particle"):
        mpm.Simulation(face.grid, face.bodies, face.config,
                       loads=[mpm.Traction("bar", traction=(T, 0, 0), points=[pts[0], pts[0]], areas=[[1, 0, 0]] * 2)])
    with pytest.raises(ValueError, match="Sphere or Cylinder"):
        mpm.Simulation(face.grid, face.bodies, face.config, loads=[mpm.Pressure("bar", "surface", pressure=1.0)])


def test_kinetic_damping_does_not_book_a_removed_particles_energy_again():
    """A block leaving the grid under a body force: particles removed the step before a reset
    carry their energy off in removed_ke, not also in damping_kinetic."""
    grid = mpm.Grid(cell_size=1.0, cells=(7, 6, 6))
    body = mpm.Body(mpm.Box((4.0, 2.0, 2.0), (7.0, 4.0, 4.0)), Hypoelastic(E=80.0, nu=0.3), density=1.5,
                    velocity=(9.0, 0.0, 0.0), ppc=2)
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64", scheme="USL", dt=0.02,
                                                        gravity=(-20.0, 0.0, 0.0)),
                              run=mpm.RunConfig(energy=True, out_of_grid="remove"), device="cpu")
    sim = mpm.Simulation(grid, [body], config, damping=mpm.KineticDamping())
    sim.run(30)
    t = sim.ledger.terms()
    assert t["removed"][-1] > 0 and t["damped"][-1] > 0
    assert np.max(np.abs(t["balance"])) < 1e-12 * np.max(np.abs(t["cum_work"]))


def test_a_prestretched_neo_hookean_body_starts_deformed_from_its_reference_volume():
    """Body(internal=H₀ = F₀ − I): mass ρ₀ V⁰, volume det F₀ V⁰, stress σ(F₀); the exact stored-energy
    column then follows the paper's increment (to a few per cent through this violent release;
    with the reference volume taken for the current one they would differ by det F₀ = 1.2)."""
    F0 = np.diag([1.2, 1.0, 1.0])
    grid = mpm.Grid(cell_size=0.5, cells=(8, 8, 8))
    mat = NeoHookean(E=100.0, nu=0.3)
    body = mpm.Body(mpm.Box((1.0, 1.0, 1.0), (3.0, 3.0, 3.0)), mat, density=2.0, ppc=2, name="block",
                    internal=NeoHookean.internal_of(F0))
    sim = mpm.Simulation(grid, [body], _config(gravity=(0.0, 0.0, 0.0), shape_function="ugimp"))
    p = sim.particles()
    np.testing.assert_allclose(p["volume"], 1.2 * p["mass"] / 2.0, rtol=1e-14)
    np.testing.assert_allclose(p["stress"], np.broadcast_to(mat.stress(NeoHookean.internal_of(F0).reshape(1, 9)), p["stress"].shape), rtol=1e-14)
    sim.run(40)
    t = sim.ledger.terms()
    assert abs(t["strain_exact"][-1] / t["strain"][-1] - 1) < 0.05


def test_gravity_ramped_in_as_a_body_force_settles_the_column_as_gravity_does():
    """A BodyForce m_p g ramped in over a smooth step gives the soil column the geostatic stress
    that a suddenly applied gravity gives it, and books its work as external work."""
    E_soil, nu, g, H = 1e4, 0.3, 10.0, 10.0
    grid = mpm.Grid(cell_size=1.0, cells=(1, 1, int(H) + 2),
                    boundaries={"z-": "fixed", "x-": "roller", "x+": "roller", "y-": "roller", "y+": "roller"})
    col = mpm.Body(mpm.Box((0, 0, 0), (1, 1, H)), Hypoelastic(E=E_soil, nu=nu), density=RHO, ppc=2, name="soil")
    ramp = mpm.BodyForce("soil", (0.0, 0.0, -g), time=mpm.TimeFunction("smooth", 1.0))
    sim = mpm.Simulation(grid, [col], _config(gravity=(0.0, 0.0, 0.0)), loads=[ramp], damping=mpm.LocalDamping(0.8))
    z0 = sim.particles()["x"][:, 2].copy()
    sim.settle(tol=1e-8)
    assert sim.time >= 1.0
    s = sim.particles()["stress"]
    lower = z0 < 0.8 * H
    vertical = -RHO * g * (H - (np.floor(z0[lower]) + 0.5))
    assert np.max(np.abs(s[lower, 2, 2] / vertical - 1)) < 0.02
    t = sim.ledger.terms()
    assert t["cum_work"][-1] > 0 and np.max(np.abs(t["balance"])) < 1e-12 * t["cum_work"][-1]
