"""Loads: point loads, tractions and pressures with time functions. Their work enters the
ledger so that its identities still hold to round-off; a bar pulled by an end traction carries
the static stress; what the loads give each particle is checked against its definition."""

import numpy as np
import pytest

import warpmpm as mpm
from materials import Hypoelastic

E, L, RHO = 100.0, 20.0, 1.0


def _bar(load, scheme="MUSL", energy=True, update_volume=True, shape="linear", **physics):
    """The paper's 3D bar: fixed at x = 0, rollers on its sides, free at x = L; ν = 0, so the
    bar is in uniaxial stress σ_xx = E ε_xx."""
    grid = mpm.Grid(cell_size=1.0, cells=(int(L) + 2, 1, 1),
                    boundaries={"x-": "fixed", "y-": "roller", "y+": "roller", "z-": "roller", "z+": "roller"})
    bar = mpm.Body(mpm.Box((0, 0, 0), (L, 1, 1)), Hypoelastic(E=E, nu=0.0), density=RHO, ppc=2, name="bar")
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, precision="float64", cfl=0.5,
                                                        update_volume=update_volume, shape_function=shape, **physics),
                              run=mpm.RunConfig(energy=energy), device="cpu")
    return mpm.Simulation(grid, [bar], config, loads=[load] if load is not None else [])


def test_a_traction_gives_the_face_particles_its_force():
    sim = _bar(mpm.Traction("bar", "x+", (0.5, 0.0, 0.0)), energy=False)
    f = sim.model.load_forces[0]
    x = sim.model.samples[0]["x"]
    loaded = np.any(f != 0, axis=1)
    assert np.all(x[loaded, 0] == x[:, 0].max()) and loaded.sum() == 4  # the end face's 2 × 2 particles
    np.testing.assert_allclose(f.sum(axis=0), [0.5, 0.0, 0.0], rtol=1e-14)  # traction × face area 1



@pytest.mark.parametrize("ppc", [(4, 1, 1), (1, 3, 2), (2, 2, 3)])
@pytest.mark.parametrize("face", ["x+", "y+", "z-"])
def test_a_traction_with_other_particle_counts_along_each_axis_gives_traction_times_area(ppc, face):
    """With kx × ky × kz particles a cell the particle domains are not cubes: a face's particles
    carry the face's area in total and act on the body's surface (they carried V_p^(2/3) each,
    0.79 to 1.8 times the load, from up to 0.19 Δx inside or beyond the surface)."""
    grid = mpm.Grid(cell_size=1.0, cells=(int(L) + 2, 3, 3), origin=(0.0, -1.0, -1.0))
    bar = mpm.Body(mpm.Box((0, 0, 0), (L, 1, 1)), Hypoelastic(E=E, nu=0.0), density=RHO, ppc=ppc, name="bar")
    traction = 0.5 * np.eye(3)["xyz".index(face[0])]
    sim = mpm.Simulation(grid, [bar], mpm.SolverConfig(device="cpu"), loads=[mpm.Traction("bar", face, traction)])
    f, d = sim.model.load_forces[0], sim.model.body_load_offsets[0]
    area = 1.0 if face[0] == "x" else L
    np.testing.assert_allclose(f.sum(axis=0), traction * area, rtol=1e-12, atol=1e-14)
    loaded = np.any(f != 0, axis=1)
    axis = "xyz".index(face[0])
    surface = {"x+": L, "y+": 1.0, "z-": 0.0}[face]
    np.testing.assert_allclose((sim.model.samples[0]["x"] + d)[loaded, axis], surface, atol=1e-12)

def test_pressure_pushes_into_the_body_and_point_loads_share_their_force():
    p = _bar(mpm.Pressure("bar", "x+", pressure=2.0), energy=False).model.load_forces[0]
    np.testing.assert_allclose(p.sum(axis=0), [-2.0, 0.0, 0.0], rtol=1e-14)
    q = _bar(mpm.PointLoad(0, (0.0, 0.3, 0.0), particles=lambda x: x[:, 0] > L - 0.5), energy=False).model.load_forces[0]
    np.testing.assert_allclose(q.sum(axis=0), [0.0, 0.3, 0.0], rtol=1e-14)
    r = _bar(mpm.PointLoad("bar", (1.0, 0.0, 0.0), at=(L, 1.0, 1.0)), energy=False).model.load_forces[0]
    assert np.count_nonzero(np.any(r != 0, axis=1)) == 1


def test_time_functions():
    ramp, smooth = mpm.TimeFunction("ramp", 2.0), mpm.TimeFunction("smooth", 2.0)
    assert [ramp(t) for t in (0.0, 1.0, 3.0)] == [0.0, 0.5, 1.0]
    assert smooth(1.0) == 0.5 and smooth(0.0) == 0.0 and smooth(5.0) == 1.0
    table = mpm.TimeFunction.tabulate(lambda t: np.sin(t), 3.0, samples=301)
    assert abs(table(1.234) - np.sin(1.234)) < 1e-4
    with pytest.raises(ValueError, match="duration"):
        mpm.TimeFunction("ramp", 0.0)
    with pytest.raises(ValueError, match="increase"):
        mpm.TimeFunction("table", times=(0.0, 0.0), values=(1.0, 2.0))


@pytest.mark.parametrize("time, impulse", [
    (mpm.TimeFunction("ramp", 0.1), 0.05 + 0.05),  # ∫₀^0.15 min(t/0.1, 1) dt, the ramp a whole number of steps
    (mpm.TimeFunction("table", times=(0.0, 0.04, 0.1), values=(0.0, 2.0, 0.5)), 0.04 + 0.075 + 0.025),
    (None, 0.15),
])
def test_a_load_gives_the_impulse_of_its_time_function(device, time, impulse):
    """A free block (no gravity, no boundaries) under a point load F g(t): its momentum after
    15 steps of Δt = 0.01 is F ∫ g dt exactly when g is linear over each step (the midpoint
    rule: the internal forces sum to zero and the transfer back conserves momentum); g at the
    step's start would give a ramp's impulse half a step's worth (½ F Δt per step of the ramp) low."""
    grid = mpm.Grid(cell_size=1.0, cells=(6, 6, 6))
    body = mpm.Body(mpm.Box((2, 2, 2), (4, 4, 4)), Hypoelastic(E=1.0, nu=0.2), density=1.0, ppc=2, name="b")
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64", dt=0.01, gravity=(0.0, 0.0, 0.0)),
                              device=device)
    F = np.array([0.3, -0.2, 0.5])
    sim = mpm.Simulation(grid, [body], config, loads=[mpm.PointLoad("b", tuple(F), at=(3.9, 3.1, 3.5), time=time)])
    sim.run(15)
    p = sim.particles()
    momentum = (p["mass"][:, None] * p["v"]).sum(axis=0)
    np.testing.assert_allclose(momentum, F * impulse, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("bad,match", [
    (lambda: mpm.Traction("bar", "w+", (1.0, 0.0, 0.0)), "face"),
    (lambda: mpm.Traction("bar", "x+", (1.0, np.nan, 0.0)), "finite"),
    (lambda: mpm.Pressure("bar", "x+", pressure="2"), "Pressure.pressure"),
    (lambda: mpm.PointLoad("bar", (1.0, 0.0, 0.0)), "either particles"),
    (lambda: mpm.PointLoad("bar", (1.0, 0.0, 0.0), at=(1, 1, 1), time="ramp"), "TimeFunction"),
])
def test_bad_loads_are_refused_naming_what_is_wrong(bad, match):
    with pytest.raises((TypeError, ValueError), match=match):
        bad()


def test_a_load_on_a_body_that_is_not_there_is_refused():
    with pytest.raises(ValueError, match="no body named 'rod'"):
        _bar(mpm.Traction("rod", "x+", (1.0, 0.0, 0.0)))
    with pytest.raises(TypeError, match="loads"):
        _bar("a force")


def test_no_load_launches_nothing_for_loads():
    sim = _bar(None, energy=False)
    assert sim.state.grid_fext is None and "loads" not in [ps.kind for ps in sim.plan.stages]


@pytest.mark.parametrize("scheme", ["USF", "USL", "MUSL", "USAVG"])
def test_the_ledger_books_the_loads_work(scheme):
    """A ramped end traction: Eq. 34 + work = the grid's kinetic-energy change and Eq. 24 =
    Eq. 18 to round-off, every step; with volumes fixed, the tangent form of the algorithm error
    (through g_ext) equals the direct one. The loads do work (> 0)."""
    sim = _bar(mpm.Traction("bar", "x+", (0.5, 0.0, 0.0), time=mpm.TimeFunction("smooth", 20.0)), scheme=scheme,
               update_volume=False)
    sim.run(400)
    t = sim.ledger.terms()
    scale = float(np.max(np.abs(t["cum_work"])))
    assert scale > 1e-3
    assert np.max(np.abs(t["dke_grid_eq34"] + t["work"] - t["dke_grid"])) < 1e-12 * scale
    assert np.max(np.abs(t["interpolation_eq24"] - t["interpolation"])) < 1e-12 * scale
    assert np.max(np.abs(t["algorithm_tangent"] - t["algorithm"])) < 1e-12 * scale


def test_a_bar_pulled_by_an_end_traction_carries_the_static_stress():
    """Traction T ramped in smoothly over four periods of the bar's first mode, then held: the
    bar oscillates about its static state, σ_xx = T and u(x) = T x / E; averaged over the
    next three periods, the interior stress is T to 0.5 % and the displacement's slope over the
    interior (the elongation per length, F / (E A)) is T / E to 0.5 %."""
    T = 0.2
    period = 4 * L / np.sqrt(E / RHO)
    sim = _bar(mpm.Traction("bar", "x+", (T, 0.0, 0.0), time=mpm.TimeFunction("smooth", 4 * period)),
               energy=False)
    x0 = sim.particles()["x"]
    interior = (x0[:, 0] > 2.0) & (x0[:, 0] < L - 2.0)
    sim.run(int(np.ceil(4 * period / sim.dt)))
    stress, slope = [], []
    for _ in range(int(np.ceil(3 * period / sim.dt))):
        sim.run(1)
        p = sim.particles()
        stress.append(np.mean(p["stress"][interior, 0, 0]))
        u = p["x"][interior, 0] - x0[interior, 0]
        slope.append(np.polyfit(x0[interior, 0], u, 1)[0])
    assert np.mean(stress) == pytest.approx(T, rel=5e-3)
    assert np.mean(slope) == pytest.approx(T / E, rel=5e-3)


def test_loaded_particles_follow_the_sort_and_restart(tmp_path):
    """Sorted particles carry their loads with them, and a checkpoint restores both: a split
    run with a checkpoint equals the whole run bit for bit."""
    from warpmpm.checkpoint import load_checkpoint, save_checkpoint

    def sim():
        s = _bar(mpm.Traction("bar", "x+", (0.3, 0.1, 0.0), time=mpm.TimeFunction("ramp", 5.0)), energy=True)
        cfg = s.config
        import dataclasses
        config = dataclasses.replace(cfg, perf=dataclasses.replace(cfg.perf, sort_interval=7))
        return mpm.Simulation(s.grid, s.bodies, config, loads=s.model.loads)

    whole = sim().run(60)
    first = sim().run(25)
    path = save_checkpoint(first, tmp_path / "c.npz")
    second = load_checkpoint(sim(), path).run(35)
    for key in ("x", "v", "stress"):
        np.testing.assert_array_equal(whole.particles()[key], second.particles()[key])
    unsorted = _bar(mpm.Traction("bar", "x+", (0.3, 0.1, 0.0), time=mpm.TimeFunction("ramp", 5.0))).run(60)
    np.testing.assert_allclose(unsorted.particles()["x"], whole.particles()["x"], rtol=0, atol=1e-12)


def _block_with_point_load(boundaries, shape, at, cells=(4, 4, 4), hi=3.0):
    grid = mpm.Grid(cell_size=1.0, cells=cells, boundaries=boundaries)
    body = mpm.Body(mpm.Box((0, 1, 1), (hi, 3, 3)), Hypoelastic(E=1.0, nu=0.0), density=1.0, ppc=2, name="b")
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64", dt=1e-3, shape_function=shape,
                                                        gravity=(0.0, 0.0, 0.0)), device="cpu")
    sim = mpm.Simulation(grid, [body], config, loads=[mpm.PointLoad("b", (0.0, 0.0, 1.0), at=at)])
    sim.run(1)
    return sim.state.grid_fext.numpy()[..., 2].sum(axis=(1, 2))  # z force per x node plane (padded)


def test_loads_reach_the_nodes_the_shape_functions_give_across_periodic_and_folded_faces():
    """The load's share of an image node (periodic) or a ghost node (the quadratic spline's
    method of images at a roller face) reaches the node it folds onto, as mass and force do."""
    periodic = _block_with_point_load({"x-": "periodic", "x+": "periodic"}, "linear", (3.75, 1.75, 1.75), hi=4.0)
    np.testing.assert_allclose(periodic[[0, 3]], [0.75, 0.25], rtol=1e-12)
    roller = _block_with_point_load({"x-": "roller"}, "quadratic", (0.25, 1.75, 1.75))
    np.testing.assert_allclose(roller[1:3], [0.6875, 0.3125], rtol=1e-12)  # padded index 1 is node 0


def test_loads_that_would_reach_no_node_are_refused():
    grid = mpm.Grid(cell_size=1.0, cells=(4, 4, 4))
    body = mpm.Body(mpm.Box((0, 1, 1), (4, 3, 3)), Hypoelastic(E=1.0, nu=0.0), density=1.0, ppc=2, name="b")
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64", dt=1e-3), device="cpu")
    with pytest.raises(ValueError, match="on or beyond the grid's faces"):
        mpm.Simulation(grid, [body], config, loads=[mpm.Traction("b", "x+", (1.0, 0.0, 0.0))])
    with pytest.raises(ValueError, match="from the nearest particle"):
        mpm.Simulation(grid, [body], config, loads=[mpm.Traction("b", traction=(1.0, 0.0, 0.0), points=[[3.9, 2.0, 6.0]],
                                                                 areas=[[1.0, 0.0, 0.0]])])


def test_loads_that_act_at_different_points_are_different_scenes():
    sims = [_bar(mpm.Traction("bar", traction=(0.5, 0.0, 0.0), points=[[x, 0.5, 0.5]], areas=[[1.0, 0.0, 0.0]]),
                 energy=False) for x in (L - 0.25, L)]
    assert sims[0].model.digest() != sims[1].model.digest()


@pytest.mark.parametrize("shape", ["ugimp", "quadratic"])
def test_a_bar_pulled_by_an_end_traction_books_only_the_work_it_receives(shape):
    """uGIMP and the quadratic B-spline, the traction ramped in over one period of the bar's
    first mode and held: the face nodes take the hat's weights at the particles' domain faces
    (the traction of GIMP's surface integral; the B-spline's domains are a cell wide, so the
    face's outermost layers' faces share it), for which the uniform stress σ_xx = T is in
    equilibrium, so the node beyond the face, whose mass is only the face particle's far tail,
    gets no excess force. The loads' work is then what the bar holds (kinetic + strain, to a few
    per cent: the particle domains do not stretch), the ledger closes to round-off, and the
    stress is T along the whole bar, the face particles included (uGIMP's particle weights at
    the face booked 170 times the strain energy as work, lost to interpolation error, and left
    the last cell's stresses at 0.26 and 0.76 T; the B-spline's weights at the face left them
    between 0.94 and 1.04 T once the bar had stretched)."""
    T = 0.5
    period = 4 * L / np.sqrt(E / RHO)
    sim = _bar(mpm.Traction("bar", "x+", (T, 0.0, 0.0), time=mpm.TimeFunction("ramp", period)), shape=shape)
    sim.run(1000)
    t = sim.ledger.terms()
    work, held = t["cum_work"][-1], t["total"][-1]
    assert held == pytest.approx(T * T * L / (2 * E), rel=0.05)  # the static strain energy, ½ T² L A / E
    assert work == pytest.approx(held, rel=0.05)
    assert abs(t["balance"][-1]) < 1e-12 * work
    np.testing.assert_allclose(sim.particles()["stress"][:, 0, 0], T, rtol=0.05)


def _bent_cantilever(shape, k=0.5, ppc=2, face="x+", hold=1.0):
    """A Neo-Hookean cantilever, L = 5 h, two cells across h, clamped at x = 0, under a downward
    traction of total force P = k E I / L² on its free end (``face`` "x+", a shear traction)
    or its top ("z+"), ramped in smoothly over three periods of its first mode and held for
    ``hold`` periods. The tip deflects by about k L / 3 (a sixth of L at k = ½) or k L / 8: the
    end face's particles cross cells along both axes as it bends and turns.
    Returns the run and the work of the load on the points it acts on, Σ ∫ g F_p·dx_f: the loaded
    face x_f = x_p + ½ (x_p − x_q), extrapolated from each face particle x_p and the one a
    spacing inside it, x_q (exact for a rotation and a uniform stretch of the two)."""
    from warpmpm.scenes.beams import euler_bernoulli_cantilever_omega
    from materials import NeoHookean

    length, h, ym, rho = 1.0, 0.2, 1.0e6, 1000.0
    dx, area, inertia = h / 2, h * h, h**4 / 12
    force = k * ym * inertia / length**2
    period = 2 * np.pi / euler_bernoulli_cantilever_omega(ym, rho, length, area, inertia)
    below = int(np.ceil(0.5 * length / dx)) + 2
    grid = mpm.Grid(cell_size=dx, cells=(12, 4, below + 4), origin=(0.0, -dx, -below * dx), boundaries={"x-": "fixed"})
    beam = mpm.Body(mpm.Box((0, 0, 0), (length, h, h)), NeoHookean(E=ym, nu=0.3), density=rho, ppc=ppc, name="beam")
    time = mpm.TimeFunction("smooth", 3 * period)
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="MUSL", precision="float64", shape_function=shape),
                              run=mpm.RunConfig(energy=True), device="cpu")
    traction = (0.0, 0.0, -force / (area if face == "x+" else length * h))
    sim = mpm.Simulation(grid, [beam], config, loads=[mpm.Traction("beam", face, traction, time=time)])
    f = sim.model.load_forces[0]
    x0 = sim.particles()["x"]
    inward = -(dx / ppc) * np.eye(3)["xyz".index(face[0])]
    loaded = np.flatnonzero(np.any(f != 0, axis=1))
    inner = [int(np.argmin(np.sum((x0 - (x0[i] + inward)) ** 2, axis=1))) for i in loaded]

    def points(x):
        return 1.5 * x[loaded] - 0.5 * x[inner]

    xf, g, work = points(x0), time(0.0), 0.0
    steps, chunk = int(np.ceil((3 + hold) * period / sim.dt)), 20
    for _ in range(0, steps, chunk):
        sim.run(chunk)
        xf1, g1 = points(sim.particles()["x"]), time(sim.time)
        work += 0.5 * (g + g1) * np.sum(f[loaded] * (xf1 - xf))
        xf, g = xf1, g1
    return sim, work


@pytest.mark.parametrize("shape", ["linear", "ugimp", "quadratic"])
def test_a_bent_cantilever_books_the_work_its_end_load_does(shape):
    """The ledger books as the load's work what the load does on the particles it acts on, and
    the beam holds it as kinetic + strain energy, each to 2 %; the ledger closes to round-off.
    With the quadratic B-spline the face's load reaches the node beyond the face, whose mass
    is the face particles' far tail and vanishes as they move away from it: the spline's
    weights at the face gave that node a force over a vanishing mass and booked 1.3 times the
    work the load does (120 times at k = 1), lost to interpolation error."""
    sim, work = _bent_cantilever(shape)
    t = sim.ledger.terms()
    assert work > 0.1  # the load has bent the beam: about ½ P δ = 5.8 (J)
    assert t["cum_work"][-1] == pytest.approx(work, rel=0.02)
    assert t["total"][-1] == pytest.approx(work, rel=0.02)
    assert abs(t["balance"][-1]) < 1e-10 * work


@pytest.mark.parametrize("shape", ["linear", "ugimp", "quadratic"])
def test_a_load_on_a_bent_beams_top_face_and_what_the_ledger_books_for_it(shape):
    """The cantilever under a downward traction on its top face (k = ½, held one period): the
    beam holds the work the load does on its points, to 1 %, and the ledger closes. With the
    hat and uGIMP the ledger books that work to 1 %; with the quadratic B-spline it books more,
    by a part that grows with the time the load is held (docs/loads.md): the node plane beyond
    the top face carries the top particles' spline tails (a 32nd of their mass) and an eighth
    of their load, and the bending leaves their σ·n off t by a part of the load, which these
    nodes' small mass turns into a velocity change each step that the transfer back to the
    particles discards, so it never relaxes, and f_ext·½Δv is booked there as work. Pinned: at
    most 20 % more after one period held (13 % here; with the spline's weights at the face
    itself, 49 times the work)."""
    sim, work = _bent_cantilever(shape, face="z+")
    t = sim.ledger.terms()
    assert work > 0.1  # about ½ ∫ p w dx = 0.9 (J)
    assert t["total"][-1] == pytest.approx(work, rel=0.01)
    assert abs(t["balance"][-1]) < 1e-10 * work
    booked = t["cum_work"][-1] / work
    if shape == "quadratic":
        assert 0.99 < booked < 1.2
    else:
        assert booked == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize("ppc, offset", [(2, 0.1), (2, 0.15), (2, 0.25), (2, 0.4), (2, 0.5), (1, 0.5)])
def test_a_quadratic_spline_face_load_keeps_its_force_and_lever_arm(ppc, offset):
    """One face particle of a block, loaded at a point ``offset`` cells out along x (the
    quadratic B-spline): its node forces sum to the load, and their first moment along x is
    the load's at its point of action, so the load keeps its lever arm, for any count of
    layers Δx/h a cell, fractional ones included. They reach only the particle's own stencil,
    and the node beyond the face, x = 4, with the share the uniform stress σ_xx = t of the
    layers x_q = x_p − j h puts on it, Σ_j (h/Δx) N_4(x_q + ½ Δx) (N the hat; h = 2 e): the
    share that vanishes with the node's mass as the face moves away from it (the spline's
    weights at the point itself give it ½ (r + e)², r its distance from the end of the
    particle's support, which stays finite as its mass ½ r² vanishes)."""
    grid = mpm.Grid(cell_size=1.0, cells=(6, 4, 4))
    body = mpm.Body(mpm.Box((0, 1, 1), (3, 3, 3)), Hypoelastic(E=1.0, nu=0.0), density=1.0, ppc=ppc, name="b")
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64", dt=1e-6, shape_function="quadratic",
                                                        gravity=(0.0, 0.0, 0.0)), device="cpu")
    xp = np.array([2.75, 1.75, 1.75]) if ppc == 2 else np.array([2.5, 1.5, 1.5])
    load = mpm.Traction("b", traction=(0.0, 0.0, 1.0), points=[xp + [offset, 0.0, 0.0]], areas=[[1.0, 0.0, 0.0]])
    sim = mpm.Simulation(grid, [body], config, loads=[load])
    sim.run(1)
    fz = sim.state.grid_fext.numpy()[..., 2].sum(axis=(1, 2))  # z force per node plane x = i − 1 (one ghost layer)
    nodes = np.arange(len(fz)) - 1.0
    assert fz.sum() == pytest.approx(1.0, rel=1e-12)
    assert np.sum(fz * nodes) == pytest.approx(xp[0] + offset, rel=1e-12)
    assert set(nodes[np.abs(fz) > 1e-14]) <= {2.0, 3.0, 4.0}  # the particle's stencil: round(x_p) ± 1
    h = 2 * offset
    layers = round(1 / h)
    if abs(layers * h - 1) < 1e-12:
        share = h * sum(max(0.0, 1 - abs(xp[0] - j * h + 0.5 - 4.0)) for j in range(layers))
        assert fz[nodes == 4.0][0] == pytest.approx(share, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("shape", ["linear", "quadratic"])
@pytest.mark.parametrize("theta", [0.0, 0.5, 1.0])
def test_a_turned_follower_pressure_keeps_its_force_and_lever_arm(shape, theta):
    """A block whose deformation gradient is a rotation R by θ about z, with a follower pressure
    on its x+ face: each face particle pushes with J F⁻ᵀ (−p A e_x) = −p A R e_x at
    x_p + F d₀ = x_p + R (h/2) e_x. The node forces sum to the loads and their first moments
    Σ f_i x_j are the loads' at those points, so the turned face keeps its lever arm (its
    torque about any axis)."""
    from materials import NeoHookean

    c, s = np.cos(theta), np.sin(theta)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    grid = mpm.Grid(cell_size=1.0, cells=(10, 10, 6))
    body = mpm.Body(mpm.Box((3, 3, 1), (7, 7, 4)), NeoHookean(E=100.0, nu=0.3), density=1.0, ppc=2, name="b",
                    internal=lambda x: np.tile(NeoHookean.internal_of(R), (len(x), 1)))
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64", dt=1e-9, shape_function=shape,
                                                        gravity=(0.0, 0.0, 0.0)), device="cpu")
    sim = mpm.Simulation(grid, [body], config, loads=[mpm.Pressure("b", "x+", pressure=1.0, follower=True)])
    sim.run(1)
    fe = sim.state.grid_fext.numpy()
    pad = [(n - m - 1) // 2 for n, m in zip(fe.shape[:3], (10, 10, 6))]  # the grid's ghost layers
    X = np.stack(np.meshgrid(*(np.arange(n) - p for n, p in zip(fe.shape[:3], pad)), indexing="ij"), -1)
    xp = np.array([[6.75, y, z] for y in np.arange(3.25, 7.0, 0.5) for z in np.arange(1.25, 4.0, 0.5)])
    f = np.tile(R @ [-0.25, 0.0, 0.0], (len(xp), 1))  # p A = 1 × 0.5²
    at = xp + R @ [0.25, 0.0, 0.0]
    np.testing.assert_allclose(fe.reshape(-1, 3).sum(axis=0), f.sum(axis=0), rtol=0, atol=1e-12)
    moments = np.einsum("vi,vj->ij", fe.reshape(-1, 3), X.reshape(-1, 3).astype(float))
    np.testing.assert_allclose(moments, np.einsum("pi,pj->ij", f, at), rtol=0, atol=1e-11)


@pytest.mark.parametrize("shape", [mpm.Sphere((1.53, 1.41, 1.57), 1.0),
                                   mpm.Cylinder((1.53, 1.41, 0.5), (0.0, 0.0, 1.0), 1.0, 2.0),
                                   mpm.Cylinder((0.55, 1.47, 1.43), (1.0, 0.0, 0.0), 0.9, 2.0)])
def test_a_uniform_pressure_on_a_curved_surface_off_the_lattice_has_no_net_force(shape):
    # a closed surface's (a cylinder side's) area vectors sum to zero; equal shares of a shell
    # of particles not centred on their lattice pushed the body by 1-6 % of p × area
    grid = mpm.Grid(cell_size=0.25, cells=(12, 12, 12))
    body = mpm.Body(shape, Hypoelastic(E=1e3, nu=0.25), density=1.0, ppc=2, name="b")
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64"), device="cpu")
    sim = mpm.Simulation(grid, [body], config, loads=[mpm.Pressure("b", "surface", pressure=2.0)])
    f = sim.model.load_forces[0]
    area = 4 * np.pi * 1.0 if isinstance(shape, mpm.Sphere) else 2 * np.pi * shape.radius * shape.length
    assert np.sum(np.linalg.norm(f, axis=1)) == pytest.approx(2.0 * area, rel=1e-12)
    assert np.linalg.norm(f.sum(axis=0)) < 1e-12 * 2.0 * area
    x = sim.model.samples[0]["x"]
    loaded = np.any(f != 0, axis=1)
    if isinstance(shape, mpm.Sphere):
        radial = x[loaded] - np.asarray(shape.center)
    else:
        rel = x[loaded] - np.asarray(shape.base)
        a = np.asarray(shape.axis) / np.linalg.norm(shape.axis)
        radial = rel - np.outer(rel @ a, a)
    radial /= np.linalg.norm(radial, axis=1)[:, None]
    # each force along its particle's inward normal
    np.testing.assert_allclose(f[loaded] / np.linalg.norm(f[loaded], axis=1)[:, None], -radial, atol=1e-12)


@pytest.mark.parametrize("load, match", [
    (lambda: mpm.PointLoad("b", (1.0, 0.0, 0.0), at=(100.0, 100.0, 100.0)), r"PointLoad.at .* more than √3 times its domain"),
    (lambda: mpm.PointLoad("b", (1.0, 0.0, 0.0), particles=[0, 0, 1]), r"lists a particle more than once"),
    (lambda: mpm.Traction("b", traction=(1.0, 0, 0), points=np.zeros((0, 3)), areas=np.zeros((0, 3))), r"load nothing"),
    (lambda: mpm.Traction("b", traction=(1.0, 0, 0), points=[[1.0, 1.0, 1.0]], areas=[[0.0, 0.0, 0.0]]), r"load nothing"),
])
def test_loads_that_would_load_nothing_or_the_wrong_particles_are_refused(load, match):
    grid = mpm.Grid(cell_size=0.25, cells=(8, 8, 8))
    body = mpm.Body(mpm.Box((0.5, 0.5, 0.5), (1.5, 1.5, 1.5)), Hypoelastic(E=1e3, nu=0.25), density=1.0, name="b")
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64"), device="cpu")
    with pytest.raises(ValueError, match=match):
        mpm.Simulation(grid, [body], config, loads=[load()])


@pytest.mark.parametrize("ppc, at", [(1, (1.5, 1.5, 1.5)), ((1, 1, 3), (1.5, 1.5, 1.5)), ((1, 1, 4), (1.5, 1.0, 1.0)),
                                     ((4, 1, 1), (1.0, 1.0, 1.5))])
def test_a_point_load_at_the_bodys_surface_is_taken(ppc, at):
    # corners and faces of a body of anisotropic particle domains lie farther than V^(1/3) from
    # their nearest particle: only a point off the body is refused
    grid = mpm.Grid(cell_size=0.25, cells=(8, 8, 8))
    body = mpm.Body(mpm.Box((0.5, 0.5, 0.5), (1.5, 1.5, 1.5)), Hypoelastic(E=1e3, nu=0.25), density=1.0, ppc=ppc,
                    name="b")
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64"), device="cpu")
    sim = mpm.Simulation(grid, [body], config, loads=[mpm.PointLoad("b", (1.0, 0.0, 0.0), at=at)])
    assert np.count_nonzero(np.any(sim.model.load_forces[0] != 0, axis=1)) == 1
