"""Multi-body contact and friction walls (warpmpm.contact): closed-form sliding, momentum,
separation, the energy ledger with contact on, and refused input."""

import re

import numpy as np
import pytest

import warpmpm as mpm
from materials import Hypoelastic
from warpmpm.config import PhysicsConfig, RunConfig

G = 9.81
THETA = np.radians(30.0)


def _config(device, scheme="MUSL", gravity=(0.0, 0.0, 0.0), energy=True, shape="linear"):
    return mpm.SolverConfig(physics=PhysicsConfig(scheme=scheme, precision="float64", cfl=0.3, gravity=gravity,
                                                  shape_function=shape),
                            run=RunConfig(energy=energy), device=device)


def _slab_stress(top, mu):
    """The stress of a block sliding (or sticking) on a plane inclined at THETA, in the frame
    of the plane (density 1): σ_yy = −g cosθ (top − y), σ_xy = g μ_eff cosθ (top − y), so the
    block starts in the equilibrium of its steady motion and no settling wave perturbs the
    normal force."""
    mu_eff = min(mu, np.tan(THETA))

    def stress(x):
        h = top - x[:, 1]
        out = np.zeros((len(x), 3, 3))
        out[:, 1, 1] = -G * np.cos(THETA) * h
        out[:, 0, 1] = out[:, 1, 0] = G * mu_eff * np.cos(THETA) * h
        return out

    return stress


def _incline(device, mu, body_body, duration=0.3, shape="linear"):
    """Mean x displacement of the block after ``duration`` under tilted gravity, and ½ g
    (sinθ − μ cosθ) t² at the simulated time (0 when it sticks)."""
    mat = Hypoelastic(E=2e4, nu=0.3)
    gravity = (G * np.sin(THETA), -G * np.cos(THETA), 0.0)
    if body_body:
        # the second body stands on the grid's fixed face, ten times stiffer than the block, so
        # that its own elastic response (its settling under the block) leaves the normal force
        # as steady as a wall's
        grid = mpm.Grid(0.1, (16, 6, 4), boundaries={"y-": "fixed"})
        base = mpm.Body(mpm.Box((0.0, 0.0, 0.0), (1.6, 0.2, 0.4)), Hypoelastic(E=2e5, nu=0.3), density=1.0,
                        name="base")
        block = mpm.Body(mpm.Box((0.2, 0.2, 0.1), (0.6, 0.4, 0.3)), mat, density=1.0, name="block",
                         stress=_slab_stress(0.4, mu))
        bodies, walls = [base, block], []
        contact = mpm.Contact("coulomb", mu=mu) if mu > 0 else mpm.Contact("frictionless")
    else:
        grid = mpm.Grid(0.1, (16, 4, 4))
        block = mpm.Body(mpm.Box((0.2, 0.0, 0.1), (0.6, 0.2, 0.3)), mat, density=1.0, name="block",
                         stress=_slab_stress(0.2, mu))
        bodies, walls, contact = [block], [mpm.FrictionWall("y-", mu=mu)], None
    sim = mpm.Simulation(grid, bodies, _config(device, gravity=gravity, shape=shape), boundaries=walls, contact=contact)
    p0 = sim.particles()
    sel = p0["body"] == len(bodies) - 1
    sim.run(int(round(duration / sim.dt)))
    x = sim.particles()["x"]
    t = sim.time
    exact = 0.5 * G * max(np.sin(THETA) - mu * np.cos(THETA), 0.0) * t * t
    return float(np.mean(x[sel, 0] - p0["x"][sel, 0])), exact, sim


@pytest.mark.parametrize("mu", [0.0, 0.2, 0.4])
def test_a_block_slides_down_a_friction_wall_by_the_coulomb_law(device, mu):
    got, exact, sim = _incline(device, mu, body_body=False)
    assert got == pytest.approx(exact, rel=0.02)
    t = sim.ledger.terms()
    if mu == 0.0:
        assert np.all(t["wall_friction"] == 0.0)
    else:  # friction dissipates about μ N times the distance slid (measured at the contact nodes)
        assert np.all(t["wall_friction"] >= -1e-9 * np.max(t["wall_friction"]))
        work = mu * G * np.cos(THETA) * float(np.sum(sim.particles()["mass"])) * got
        assert t["cum_friction"][-1] == pytest.approx(work, rel=0.1)


def test_a_block_sticks_on_a_friction_wall_when_mu_exceeds_tan_theta(device):
    sliding, _, _ = _incline(device, 0.0, body_body=False)
    stuck, exact, _ = _incline(device, 0.7, body_body=False)
    assert exact == 0.0
    assert abs(stuck) < 0.01 * sliding


@pytest.mark.parametrize("mu,shape", [(0.0, "linear"), (0.2, "linear"), (0.4, "linear"), (0.7, "linear"),
                                      (0.0, "quadratic"), (0.4, "quadratic"), (0.0, "ugimp"), (0.4, "ugimp")])
def test_a_block_slides_down_a_second_body_by_the_coulomb_law(device, mu, shape):
    # the wide stencils reach nodes a cell inside the block, where its mass gradient is that of
    # its front face: taken as the normal, it held the block (quadratic, 0.7 % of the slide)
    got, exact, sim = _incline(device, mu, body_body=True, shape=shape)
    if exact > 0:
        assert got == pytest.approx(exact, rel=0.02)
    else:  # μ > tanθ: it sticks (the μ = 0 slide goes ½ g sinθ t²)
        assert abs(got) < 0.01 * 0.5 * G * np.sin(THETA) * sim.time ** 2
    # the recorded contact force on the block: its weight's normal part, and μ times it against
    # the slide (the second half of the run, past the start's transient)
    forces = sim.contact_forces()
    p = sim.particles()
    weight = float(np.sum(p["mass"][p["body"] == 1])) * G
    mean = forces[len(forces) // 2:, 1].mean(axis=0)
    assert mean[1] == pytest.approx(weight * np.cos(THETA), rel=0.03)
    if 0 < mu < np.tan(THETA):
        assert mean[0] == pytest.approx(-mu * mean[1], rel=0.03)
    forces = sim.contact_forces()
    np.testing.assert_allclose(forces[:, 0], -forces[:, 1], rtol=0, atol=1e-12 * np.max(np.abs(forces)))


def _spheres(device, scheme="MUSL", contact=mpm.Contact("frictionless"), offset=0.0, steps=300, dx=0.1, gap=0.3):
    r = 0.3
    n = int(round(2.4 / dx))
    grid = mpm.Grid(dx, (n, n // 2, n // 2))
    mat = Hypoelastic(E=100.0, nu=0.3)
    c = 0.6
    a = mpm.Body(mpm.Sphere((1.2 - r - gap / 2, c - offset, c), r), mat, density=1.0, velocity=(0.5, 0, 0), name="a")
    b = mpm.Body(mpm.Sphere((1.2 + r + gap / 2, c + offset, c), r), mat, density=1.0, velocity=(-0.5, 0, 0), name="b")
    # USL and USAVG take strain increments from v¹ straight off the nodes: with the linear hat
    # they run away where nodes of tiny mass appear (paper, after Eq. 14), so they use uGIMP
    shape = "linear" if scheme in ("USF", "MUSL") else "ugimp"
    sim = mpm.Simulation(grid, [a, b], _config(device, scheme, shape=shape), contact=contact)
    sim.run(steps)
    return sim


@pytest.mark.parametrize("scheme", ["USF", "USL", "MUSL", "USAVG"])
def test_two_spheres_bounce_apart_conserving_momentum_and_closing_the_ledger(device, scheme):
    sim = _spheres(device, scheme)
    p = sim.particles()
    a, b = p["body"] == 0, p["body"] == 1
    va, vb = p["v"][a, 0].mean(), p["v"][b, 0].mean()
    assert va < 0.0 < vb  # they separate: each has turned back
    assert p["x"][b, 0].min() > p["x"][a, 0].max()  # and do not overlap
    t = sim.ledger.terms()
    e0 = sim.ledger.energy_initial
    mom = np.stack([t["momentum_x"], t["momentum_y"], t["momentum_z"]], axis=1)
    p_scale = 0.5 * float(np.sum(p["mass"][a]))
    # zero total momentum, to round-off; uGIMP's far stencil tails make nodes of a body's field
    # lighter than the tiny-mass guard (mass_tolerance), whose forces the node update drops
    assert np.max(np.abs(mom)) < (1e-12 if scheme in ("USF", "MUSL") else 1e-7) * p_scale
    balance = t["kinetic"] + t["strain"] - (e0 + t["cum_work"] + t["cum_error"])
    assert np.max(np.abs(balance)) < 1e-10 * e0
    assert np.max(np.abs(t["interpolation_eq24"] - t["interpolation"])) < 1e-10 * e0  # Eq. 24 per field
    assert np.max(np.abs(t["dke_grid_eq34"] + t["work"] - t["dke_grid"])) < 1e-10 * e0  # Eq. 34 with J·v̄
    assert np.all(t["contact_friction"] == 0.0)
    assert t["cum_contact"][-1] < 0.0  # the exchange takes energy out
    forces = sim.contact_forces()
    assert forces.shape == (sim.steps, 2, 3) and np.max(np.abs(forces[:, 0, 0])) > 0.0
    flags = sim.contact_flags()
    assert flags.shape == (len(p["x"]),) and set(np.unique(flags)) <= {0, 1}


def test_one_shared_field_holds_the_block_that_contact_lets_slide(device):
    # without contact the block and the base share one field: no-slip at the nodes they share
    mat = Hypoelastic(E=2e4, nu=0.3)
    grid = mpm.Grid(0.1, (16, 6, 4), boundaries={"y-": "fixed"})
    base = mpm.Body(mpm.Box((0.0, 0.0, 0.0), (1.6, 0.2, 0.4)), Hypoelastic(E=2e5, nu=0.3), density=1.0, name="base")
    block = mpm.Body(mpm.Box((0.2, 0.2, 0.1), (0.6, 0.4, 0.3)), mat, density=1.0, name="block",
                     stress=_slab_stress(0.4, 1.0))
    sim = mpm.Simulation(grid, [base, block], _config(device, gravity=(G * np.sin(THETA), -G * np.cos(THETA), 0.0)))
    assert sim.model.contact is None and sim.state.contact_flag is None
    assert "contact_v0" not in [ps.kind for ps in sim.plan.stages]
    p0 = sim.particles()
    sim.run(int(round(0.3 / sim.dt)))
    moved = np.mean(sim.particles()["x"][p0["body"] == 1, 0] - p0["x"][p0["body"] == 1, 0])
    assert abs(moved) < 0.01 * 0.5 * G * np.sin(THETA) * sim.time ** 2


@pytest.mark.parametrize("mu", [0.0, 0.4])
def test_an_oblique_impact_dissipates_by_friction_only_when_mu_is_positive(device, mu):
    law = mpm.ContactLaw("coulomb", mu) if mu > 0 else "frictionless"
    sim = _spheres(device, contact=mpm.Contact(law), offset=0.2, steps=200)
    t = sim.ledger.terms()
    if mu == 0.0:
        assert t["cum_friction"][-1] == 0.0
    else:
        assert t["cum_friction"][-1] > 1e-3 * sim.ledger.energy_initial
        # the slip impulse's work against the step's mean velocity: positive but where a slip
        # turns round within a step (a few steps, a part in 10⁶ of the whole)
        f = t["contact_friction"]
        assert -np.sum(f[f < 0]) < 1e-6 * np.sum(f)
    balance = t["kinetic"] + t["strain"] - (sim.ledger.energy_initial + t["cum_work"] + t["cum_error"])
    assert np.max(np.abs(balance)) < 1e-10 * sim.ledger.energy_initial


def test_bodies_that_never_touch_move_bit_for_bit_as_with_one_field(device):
    off = _spheres(device, contact=None, gap=0.9, steps=40)
    on = _spheres(device, gap=0.9, steps=40)
    for key in ("x", "v", "stress", "volume"):
        np.testing.assert_array_equal(on.particles()[key], off.particles()[key])
    assert np.all(on.contact_forces() == 0.0)


def test_a_friction_wall_inside_the_domain_on_a_node_plane(device):
    mat = Hypoelastic(E=2e4, nu=0.3)
    grid = mpm.Grid(0.1, (6, 8, 6))
    block = mpm.Body(mpm.Box((0.2, 0.3, 0.2), (0.4, 0.5, 0.4)), mat, density=1.0, velocity=(0, -1.0, 0), name="b")
    wall = mpm.FrictionWall(axis="y", at=0.3, side="+", mu=0.5)
    sim = mpm.Simulation(grid, [block], _config(device), boundaries=[wall])
    sim.run(100)
    assert sim.particles()["x"][:, 1].min() > 0.25  # held at the plane (within half a cell)
    t = sim.ledger.terms()
    assert t["cum_contact"][-1] < 0.0


@pytest.mark.parametrize("make, match", [
    (lambda: mpm.Contact("coulomb", mu=-0.1), "Contact.mu"),
    (lambda: mpm.ContactLaw("coulomb", mu=float("nan")), "ContactLaw.mu"),
    (lambda: mpm.Contact("sticky"), "unknown"),
    (lambda: mpm.ContactLaw("glue"), "ContactLaw.kind"),
    (lambda: mpm.Contact("frictionless", mu=0.3), "coulomb"),
    (lambda: mpm.FrictionWall("y-", mu=-1.0), "FrictionWall.mu"),
    (lambda: mpm.FrictionWall("w-"), "FrictionWall.face"),
    (lambda: mpm.FrictionWall(axis="y", at=0.3, side="up"), "FrictionWall.side"),
    (lambda: mpm.FrictionWall(axis="y", at=float("nan"), side="+"), "FrictionWall.at must be a finite number"),
    (lambda: mpm.Contact(pairs={("a", "b"): "no_slip", ("b", "a"): "frictionless"}), "different laws"),
    (lambda: mpm.FrictionWall(axis="y", at=float("inf"), side="+"), "FrictionWall.at must be a finite number"),
    (lambda: mpm.Contact("frictionless", touch="yes"), "Contact.touch must be True or False"),
])
def test_bad_contact_input_is_refused_naming_the_parameter(make, match):
    with pytest.raises((ValueError, TypeError), match=match):
        make()


def test_a_friction_wall_given_as_a_grid_face_condition_is_refused_saying_where_it_goes():
    with pytest.raises(TypeError, match=r"got FrictionWall; a FrictionWall goes to Simulation\(\.\.\., boundaries="):
        mpm.Grid(0.1, (4, 4, 4), boundaries={"y-": mpm.FrictionWall("y-", mu=0.3)})


def test_contact_with_one_body_or_unknown_names_is_refused():
    mat = Hypoelastic(E=100.0, nu=0.3)
    grid = mpm.Grid(0.1, (6, 6, 6))
    one = [mpm.Body(mpm.Box((0.2, 0.2, 0.2), (0.4, 0.4, 0.4)), mat, density=1.0, name="a")]
    with pytest.raises(ValueError, match="at least two bodies"):
        mpm.Simulation(grid, one, _config("cpu"), contact=mpm.Contact())
    two = one + [mpm.Body(mpm.Box((0.2, 0.2, 0.4), (0.4, 0.4, 0.5)), mat, density=1.0, name="b")]
    with pytest.raises(ValueError, match="at least two bodies"):
        mpm.Simulation(grid, two, _config("cpu"), contact=mpm.Contact(groups={"all": ["a", "b"]}))
    with pytest.raises(ValueError, match="'c'"):
        mpm.Simulation(grid, two, _config("cpu"), contact=mpm.Contact(pairs={("a", "c"): "no_slip"}))
    with pytest.raises(ValueError, match="node plane"):
        mpm.Simulation(grid, two, _config("cpu"), boundaries=[mpm.FrictionWall(axis="z", at=0.25, side="+")])
    with pytest.raises(TypeError, match="Contact"):
        mpm.Simulation(grid, two, _config("cpu"), contact="frictionless")


def test_groups_share_a_field_and_pairs_take_their_own_law():
    mat = Hypoelastic(E=100.0, nu=0.3)
    bodies = [mpm.Body(mpm.Box((0.1 * i, 0.0, 0.0), (0.1 * i + 0.1, 0.1, 0.1)), mat, density=1.0, name=n)
              for i, n in enumerate("abc")]
    setup = mpm.Contact("coulomb", mu=0.3, groups={"ab": ["a", "b"]},
                        pairs={("ab", "c"): mpm.ContactLaw("no_slip")}).setup(bodies)
    assert setup.fields == ("ab", "c") and setup.field_of == (0, 0, 1)
    assert setup.kind.tolist() == [[2, 0], [0, 2]] and setup.mu[0, 0] == 0.3 and setup.mu[0, 1] == 0.0
    with pytest.raises(ValueError, match="two groups"):
        mpm.Contact(groups={"x": ["a"], "y": ["a", "b"]}).setup(bodies)
    with pytest.raises(ValueError, match=r"groups\['x'\] names body 'a' twice"):
        mpm.Contact(groups={"x": ["a", "a"]}).setup(bodies)
    with pytest.raises(ValueError, match="group name 'c' is also the name of a body outside it"):
        mpm.Contact(groups={"c": ["a", "b"]}).setup(bodies)
    assert mpm.Contact(groups={"a": ["a", "b"]}).setup(bodies).fields == ("a", "c")  # named after a member: fine


def test_three_bodies_meeting_at_a_point_keep_their_momentum(device):
    # nodes shared by three fields: the mean impulse taken back keeps each node's momentum
    mat = Hypoelastic(E=100.0, nu=0.3)
    grid = mpm.Grid(0.1, (16, 16, 8))
    c = np.array([0.8, 0.8, 0.4])
    bodies = []
    for k in range(3):
        a = 2 * np.pi * k / 3
        u = np.array([np.cos(a), np.sin(a), 0.0])
        bodies.append(mpm.Body(mpm.Sphere(tuple(c + 0.32 * u), 0.2), mat, density=1.0 + 0.5 * k,
                               velocity=tuple(-0.5 * u), name=f"s{k}"))
    sim = mpm.Simulation(grid, bodies, _config(device), contact=mpm.Contact("coulomb", mu=0.2))
    p0 = sim.particles()
    sim.run(150)
    t = sim.ledger.terms()
    mom0 = np.sum(p0["mass"][:, None] * p0["v"], axis=0)
    mom = np.stack([t["momentum_x"], t["momentum_y"], t["momentum_z"]], axis=1)
    scale = float(np.sum(p0["mass"])) * 0.5
    assert np.max(np.abs(mom - mom0)) < 1e-12 * scale
    assert t["cum_contact"][-1] < 0.0
    e0 = sim.ledger.energy_initial
    assert np.max(np.abs(t["kinetic"] + t["strain"] - (e0 + t["cum_work"] + t["cum_error"]))) < 1e-10 * e0


def test_the_contact_field_reaches_the_frames_and_vtp_files(tmp_path):
    pytest.importorskip("pyvista")
    from warpmpm.io import Recorder, write_vtp

    sim = _spheres("cpu", gap=0.0, steps=0)
    rec = Recorder(sim, every=5)
    rec.run(10)
    frame = rec.frames[-1]
    assert "contact" in frame.available() and frame.field("contact").max() == 1.0
    import pyvista as pv

    cloud = pv.read(write_vtp(frame, tmp_path / "f.vtp"))
    assert np.array_equal(cloud.point_data["contact"], frame.field("contact"))


def _seam_collision(periodic, shift, dense="A"):
    """A block of density 10 (``dense``) and one of density 1 meeting head-on, at x = shift
    (mod the box length 1.2): across the periodic seam for shift 0."""
    L = 1.2
    grid = mpm.Grid(0.1, (12, 4, 4), boundaries={"x-": "periodic", "x+": "periodic"} if periodic else {})
    mat = Hypoelastic(E=100.0, nu=0.3)

    def box(lo, hi):
        lo = (lo + shift) % L
        return mpm.Box((lo, 0.1, 0.1), (lo + 0.3, 0.3, 0.3))

    a = mpm.Body(box(-0.45, -0.15), mat, density=10.0 if dense == "A" else 1.0, velocity=(0.5, 0, 0), name="A")
    b = mpm.Body(box(0.15, 0.45), mat, density=1.0 if dense == "A" else 10.0, velocity=(-0.5, 0, 0), name="B")
    sim = mpm.Simulation(grid, [a, b], _config("cpu"), contact=mpm.Contact("frictionless"))
    sim.run(int(round(0.6 / sim.dt)))
    p = sim.particles()
    sel = [p["body"] == 0, p["body"] == 1]
    x = [np.mod(p["x"][s, 0] - shift + 0.6, L) for s in sel]
    return [p["v"][s, 0].mean() for s in sel], float(x[1].min() - x[0].max())


@pytest.mark.parametrize("dense", ["A", "B"])
def test_bodies_meeting_across_a_periodic_seam_collide_as_inside_the_box(dense):
    # the seam's node holds the mass of both sides: its normal must see both sides' gradients
    # too, whichever body is the heavier there
    (va, vb), gap = _seam_collision(True, 0.0, dense)
    (ra, rb), ref_gap = _seam_collision(False, 0.6, dense)
    assert gap > 0.05 and gap == pytest.approx(ref_gap, abs=1e-9)  # apart again (they touched)
    assert va == pytest.approx(ra, abs=1e-9) and vb == pytest.approx(rb, abs=1e-9)


@pytest.mark.parametrize("side, beyond", [("+", 32), ("-", 64)])
def test_a_body_reaching_beyond_a_friction_wall_inside_the_domain_is_refused(side, beyond):
    mat = Hypoelastic(E=2e4, nu=0.3)
    grid = mpm.Grid(0.1, (6, 8, 6))
    block = mpm.Body(mpm.Box((0.2, 0.2, 0.2), (0.4, 0.5, 0.4)), mat, density=1.0, name="b")
    with pytest.raises(ValueError, match=rf"{beyond} of the 96 particles of body 'b' lie beyond the wall"):
        mpm.Simulation(grid, [block], _config("cpu"), boundaries=[mpm.FrictionWall(axis="y", at=0.3, side=side)])
    # on the plane of its face, on its side, it is the wall's to hold
    mpm.Simulation(grid, [block], _config("cpu"), boundaries=[mpm.FrictionWall(axis="y", at=0.2, side="+"),
                                                               mpm.FrictionWall(axis="y", at=0.5, side="-")])


def test_the_contact_flags_of_bodies_meeting_across_a_periodic_seam_are_those_inside_the_box():
    # the seam's corrections act on the lower face's nodes; the particles beside the upper face
    # read their images
    def flagged(periodic, shift):
        L = 1.2
        grid = mpm.Grid(0.1, (12, 4, 4), boundaries={"x-": "periodic", "x+": "periodic"} if periodic else {})
        mat = Hypoelastic(E=100.0, nu=0.3)
        boxes = [mpm.Box(((lo + shift) % L, 0.1, 0.1), ((lo + shift) % L + 0.3, 0.3, 0.3)) for lo in (-0.35, 0.05)]
        bodies = [mpm.Body(box, mat, density=1.0, velocity=(v, 0, 0), name=n) for box, v, n in zip(boxes, (0.5, -0.5), "AB")]
        sim = mpm.Simulation(grid, bodies, _config("cpu"), contact=mpm.Contact("frictionless")).run(45)  # (past the step they touch)
        flags, body = sim.contact_flags(), sim.particles()["body"]
        return [int(flags[body == b].sum()) for b in (0, 1)]

    inside = flagged(False, 0.6)
    assert min(inside) > 0 and flagged(True, 0.0) == inside


def test_a_friction_wall_across_a_periodic_axis_is_refused():
    # bodies would come round through the periodic faces into the obstacle, from its open side
    grid = mpm.Grid(0.1, (4, 10, 4), boundaries={"y-": "periodic", "y+": "periodic"})
    block = mpm.Body(mpm.Box((0.1, 0.6, 0.1), (0.3, 0.9, 0.3)), Hypoelastic(E=100.0, nu=0.3), density=1.0, name="b")
    with pytest.raises(ValueError, match="periodic along y.*make the y faces non-periodic"):
        mpm.Simulation(grid, [block], _config("cpu"), boundaries=[mpm.FrictionWall(axis="y", at=0.3, side="+")])
    # across another axis it stands
    mpm.Simulation(grid, [block], _config("cpu"), boundaries=[mpm.FrictionWall(axis="x", at=0.1, side="+")])


@pytest.mark.parametrize("law", ["frictionless", "coulomb"])
def test_the_contact_exchange_leaves_no_velocity_into_a_friction_wall(law):
    # a block sliding on a frictionless floor hits a second one at rest: at the floor nodes
    # both fields reach, the exchange moves each toward the node's centre-of-mass velocity,
    # which must not carry them into the wall (they would sink into it for a step)
    grid = mpm.Grid(0.1, (16, 4, 4))
    mat = Hypoelastic(E=2e3, nu=0.3)
    a = mpm.Body(mpm.Box((0.2, 0.0, 0.1), (0.6, 0.2, 0.3)), mat, density=1.0, name="a", velocity=(1.0, 0, 0))
    b = mpm.Body(mpm.Box((0.6, 0.0, 0.1), (1.0, 0.2, 0.3)), mat, density=1.0, name="b")
    contact = mpm.Contact("coulomb", mu=0.5) if law == "coulomb" else mpm.Contact(law)
    sim = mpm.Simulation(grid, [a, b], _config("cpu", gravity=(0.0, -G, 0.0)), contact=contact,
                         boundaries=[mpm.FrictionWall("y-", mu=0.0)])
    heavy = 0.05 * sim.state.mass_mean
    worst, checked = 0.0, 0
    for _ in range(150):
        sim.run(1)
        m, v1 = sim.state.contact_m.numpy()[:, :, 0, :], sim.state.contact_v1.numpy()[:, :, 0, :, 1]
        # where the bodies reach the floor (elsewhere they fall freely onto it)
        on_floor = (m > heavy) & (sim.state.wall_reach[0].numpy()[:, :, 0, :] > 0)
        checked += int(np.any(on_floor))
        worst = min(worst, float(v1[on_floor].min(initial=0.0)))
    assert checked >= 100 and worst == 0.0
    t = sim.ledger.terms()
    assert np.max(np.abs(t["balance"])) < 1e-10 * sim.ledger.energy_initial


def test_a_bar_resting_on_a_friction_wall_under_musl_stays_down():
    # MUSL's stress update reads the re-mapped ṽ, which the wall must correct too: uncorrected,
    # its into-wall components at the wall's nodes compressed the bottom cell and the bar rose a
    # quarter cell (its lowest particles from y = 0.025 to 0.0505), the wall then holding it there
    bcs = {"x-": "roller", "x+": "roller", "z-": "roller", "z+": "roller"}
    grid = mpm.Grid(0.1, (2, 12, 2), boundaries=bcs)
    bar = mpm.Body(mpm.Box((0.0, 0.0, 0.0), (0.2, 0.8, 0.2)), Hypoelastic(E=2e3, nu=0.0), density=1.0)
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="MUSL", precision="float64", cfl=0.3,
                                                     gravity=(0.0, -10.0, 0.0)),
                           run=mpm.RunConfig(energy=True), device="cpu")
    sim = mpm.Simulation(grid, [bar], cfg, boundaries=[mpm.FrictionWall("y-", mu=0.5)])
    y0 = sim.particles()["x"][:, 1]
    sim.run(2000)
    y = sim.particles()["x"][:, 1]
    assert y.min() - y0.min() <= 0.02 * grid.cell_size
    assert np.mean(y - y0) <= 0.005 * grid.cell_size
    t = sim.ledger.terms()  # and the ledger closes, against gravity's work (the bar starts at rest)
    work = np.cumsum(t["work"])
    balance = t["total"] - sim.ledger.energy_initial - work - t["cum_error"]
    assert np.max(np.abs(balance)) <= 1e-10 * np.max(np.abs(np.cumsum(t["w_ext"])))


def _cube_on_wall(scheme, steps):
    grid = mpm.Grid(0.1, (8, 8, 8))
    cube = mpm.Body(mpm.Box((0.2, 0.2, 0.0), (0.6, 0.6, 0.4)), Hypoelastic(E=2e3, nu=0.3), density=1.0)
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, precision="float64", cfl=0.3,
                                                     gravity=(0.0, 0.0, -10.0)),
                           run=mpm.RunConfig(energy=True), device="cpu")
    sim = mpm.Simulation(grid, [cube], cfg, boundaries=[mpm.FrictionWall("z-", mu=0.5)])
    z0 = sim.particles()["x"][:, 2]
    rise = []
    for _ in range(2):
        sim.run(steps)
        rise.append(float(np.mean(sim.particles()["x"][:, 2] - z0)) / grid.cell_size)
    return rise, sim.ledger.terms()


def test_a_cube_resting_on_a_friction_wall_settles_and_the_wall_does_no_work():
    # the wall acts only where the particles' domains reach its plane: acting on every node of
    # the plane that a body's stencils reach, it held the cube up to a cell off the floor and
    # kept its upward swings, so the cube crept up at a steady rate (+0.027 of a cell by step
    # 3000, +0.067 by 6000) and the wall did positive work on it (+1.8e-3, E₀ = 0)
    rise, t = _cube_on_wall("MUSL", 3000)
    assert abs(rise[1] - rise[0]) <= 0.005, rise  # settled: no steady creep
    assert rise[1] <= 0.02, rise
    assert np.sum(t["wall_work"]) <= 0.0  # a wall at rest takes energy out, or none
    assert np.min(np.cumsum(t["wall_friction"])) >= 0.0  # (a step's share, J_t·v̄, is not of one sign)
    assert np.max(np.abs(t["balance"])) <= 1e-10 * np.max(np.abs(np.cumsum(t["w_ext"])))


def _bar_on_base(touch, steps=8000):
    """Mean rise (cells) of a bar 8 cells tall (E = 2000) standing under gravity on a stiff base
    (E = 2e5) on the grid's fixed floor, Coulomb contact μ = 0.5, MUSL: every 100 steps, and the
    ledger's terms."""
    bcs = {"x-": "roller", "x+": "roller", "z-": "roller", "z+": "roller", "y-": "fixed"}
    grid = mpm.Grid(0.1, (2, 14, 2), boundaries=bcs)
    base = mpm.Body(mpm.Box((0.0, 0.0, 0.0), (0.2, 0.2, 0.2)), Hypoelastic(E=2e5, nu=0.0), density=1.0, name="base")
    bar = mpm.Body(mpm.Box((0.0, 0.2, 0.0), (0.2, 1.0, 0.2)), Hypoelastic(E=2e3, nu=0.0), density=1.0, name="bar")
    sim = mpm.Simulation(grid, [base, bar], _config("cpu", gravity=(0.0, -10.0, 0.0)),
                         contact=mpm.Contact("coulomb", mu=0.5, touch=touch))
    y0 = sim.particles()["x"][:, 1]
    on_bar = sim.particles()["body"] == 1
    rise = []
    for _ in range(steps // 100):
        sim.run(100)
        rise.append(float(np.mean(sim.particles()["x"][on_bar, 1] - y0[on_bar])) / grid.cell_size)
    return np.array(rise), sim.ledger.terms()


def test_a_bar_resting_on_another_body_under_musl_stays_down_where_the_bodies_touch():
    # acting at every node both fields reach, the exchange holds the bar up to a cell off the
    # base, and MUSL's stress update (from the re-mapped ṽ, which still moves into the base
    # there) lifts it: it crept off the base, +0.038 of a cell by step 8000. Where the bodies
    # touch it stays below its start, vibrating about its settled place as the two in one field
    # do (−0.021)
    rise, t = _bar_on_base(touch=True)
    windows = rise.reshape(4, -1).mean(axis=1)  # over 2000 steps each, some 3 periods of the bar
    assert np.ptp(windows[1:]) <= 0.003 and np.all(windows < 0.0) and np.max(rise) <= 0.002, windows
    assert np.max(np.abs(t["balance"])) <= 1e-10 * np.max(np.abs(np.cumsum(t["w_ext"])))
    rise, _ = _bar_on_base(touch=False)  # Bardenhagen's original detection: the creep
    windows = rise.reshape(4, -1).mean(axis=1)
    assert windows[-1] - windows[1] >= 0.02, windows


@pytest.mark.parametrize("density", [3.0, 20.0])
def test_a_body_that_touches_nothing_leaves_the_contact_of_two_others_alone(density):
    # body y presses on a heavy base; x rests half a cell from both. At the nodes all three
    # reach, x must take no impulse (it was kicked through the centre-of-mass velocity and the
    # momentum fix) and, heavier than y there (density 20), must not stand in for y as the
    # base's partner (y then kept approaching the base)
    def run(with_x):
        grid = mpm.Grid(0.1, (8, 8, 2), boundaries={"z-": "periodic", "z+": "periodic"})
        mat = Hypoelastic(E=2e3, nu=0.0)
        bodies = [mpm.Body(mpm.Box((0.1, 0.1, 0.0), (0.7, 0.3, 0.2)), mat, density=5.0, name="base"),
                  mpm.Body(mpm.Box((0.1, 0.3, 0.0), (0.4, 0.5, 0.2)), mat, density=1.0, name="y",
                           velocity=(0.0, -0.3, 0.0))]
        if with_x:
            bodies.append(mpm.Body(mpm.Box((0.45, 0.35, 0.0), (0.7, 0.6, 0.2)), mat, density=density, name="x"))
        sim = mpm.Simulation(grid, bodies, _config("cpu"), contact=mpm.Contact("frictionless"))
        sim.run(12)
        return sim.particles(), sim.contact_flags()

    (p, flags), (p_ref, _) = run(True), run(False)
    assert np.all(p["v"][p["body"] == 2] == 0.0)
    on_y = p["body"] == 1
    np.testing.assert_array_equal(p["v"][on_y], p_ref["v"][p_ref["body"] == 1])
    assert flags.max() == 1  # (y and the base did meet)


def _falling_cube(ppc=2, speed=0.0, gap=0.0, E=2e3, shape="linear"):
    grid = mpm.Grid(0.1, (8, 8, 12))
    body = mpm.Body(mpm.Box((0.2, 0.2, gap), (0.6, 0.6, gap + 0.4)), Hypoelastic(E=E, nu=0.3), density=1.0, ppc=ppc,
                    velocity=(0.0, 0.0, -speed))
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="MUSL", precision="float64", cfl=0.3, shape_function=shape,
                                                     gravity=(0.0, 0.0, -10.0)), run=mpm.RunConfig(energy=True), device="cpu")
    return mpm.Simulation(grid, [body], cfg, boundaries=[mpm.FrictionWall("z-", mu=0.5)])


def test_a_body_with_fewer_particles_across_a_wall_than_along_it_rests_on_it():
    # its particles span half a cell across the wall, a quarter along it: the cube of their
    # volume (0.31 cells) would put their domains short of the plane, and the cube sank 0.078 of
    # a cell into the wall in 300 steps
    sim = _falling_cube(ppc=(4, 4, 2))
    z0 = sim.particles()["x"][:, 2]
    sim.run(300)
    assert np.mean(z0 - sim.particles()["x"][:, 2]) <= 0.01 * 0.1


def test_a_fast_body_is_held_by_a_friction_wall_from_the_step_it_reaches_it():
    # at 100 (c = 141; a step's travel 0.11 of a cell) the wall acts from the step in which the
    # domains reach its plane: acting a step later, 64 particles went through it
    sim = _falling_cube(speed=100.0, gap=0.0533, E=2e4, shape="quadratic")
    sim.run(40)
    assert sim.particles()["x"][:, 2].min() > 0.0


def test_a_periodic_slab_on_a_friction_wall_under_musl_moves_alike_in_every_column():
    # the walls' correction of ṽ acts on the owner nodes; the periodic images must be refreshed
    # from them, or the particles next to the seam read ṽ moving into the wall
    bcs = {"z-": "roller", "z+": "roller", "x-": "periodic", "x+": "periodic"}
    grid = mpm.Grid(0.1, (4, 12, 2), boundaries=bcs)
    slab = mpm.Body(mpm.Box((0.0, 0.0, 0.0), (0.4, 0.8, 0.2)), Hypoelastic(E=2e3, nu=0.3), density=1.0)
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="MUSL", precision="float64", cfl=0.3,
                                                     gravity=(0.0, -10.0, 0.0)), device="cpu")
    sim = mpm.Simulation(grid, [slab], cfg, boundaries=[mpm.FrictionWall("y-", mu=0.5)])
    x0 = sim.particles()["x"]
    sim.run(1000)
    dy = sim.particles()["x"][:, 1] - x0[:, 1]
    columns = [np.mean(dy[np.isclose(x0[:, 0], x)]) for x in np.unique(np.round(x0[:, 0], 6))]
    assert len(columns) == 8 and max(columns) - min(columns) <= 1e-12 * grid.cell_size, columns


def _boxes_head_on(device, shape, mirrored):
    """Mean velocities (2, 3) of a dense box (ρ = 10) and a light one (ρ = 1) meeting head-on
    along x at ±0.5, frictionless, after 0.6 s; ``mirrored``: the scene reflected in x = 0.6."""
    grid = mpm.Grid(0.1, (12, 4, 4))
    mat = Hypoelastic(E=100.0, nu=0.3)
    lo = (0.15, 0.75) if not mirrored else (0.75, 0.15)  # the dense box's x-, then the light one's
    dense = mpm.Body(mpm.Box((lo[0], 0.1, 0.1), (lo[0] + 0.3, 0.3, 0.3)), mat, density=10.0, name="dense",
                     velocity=(-0.5 if mirrored else 0.5, 0.0, 0.0))
    light = mpm.Body(mpm.Box((lo[1], 0.1, 0.1), (lo[1] + 0.3, 0.3, 0.3)), mat, density=1.0, name="light",
                     velocity=(0.5 if mirrored else -0.5, 0.0, 0.0))
    sim = mpm.Simulation(grid, [dense, light], _config(device, shape=shape), contact=mpm.Contact("frictionless"))
    sim.run(int(round(0.6 / sim.dt)))
    p = sim.particles()
    return np.array([p["v"][p["body"] == b].mean(axis=0) for b in (0, 1)])


@pytest.mark.parametrize("shape", ["linear", "quadratic", "ugimp"])
def test_a_mirrored_collision_is_the_mirror_image(device, shape):
    # the choice of a contact normal must not depend on round-off: a threshold on the lattice's
    # own spacing of fronts (half a cell at 2 particles a cell) left it to round-off, and the
    # mirror-image scene rebounded differently
    v, w = _boxes_head_on(device, shape, False), _boxes_head_on(device, shape, True)
    assert v[0, 0] > 0.0 and v[1, 0] > v[0, 0]  # the light box thrown back, faster than the dense one
    np.testing.assert_allclose(w * np.array([-1.0, 1.0, 1.0]), v, rtol=0, atol=1e-9 * np.max(np.abs(v)))


def _boxes_over_a_slab(device, shape, with_slab):
    """Two boxes meeting head-on along x half a cell above a slab that neither touches; the
    boxes' particles after 0.25 s (Δt fixed, so that the slab's wave speed does not set it)."""
    grid = mpm.Grid(0.1, (12, 5, 7))
    mat = Hypoelastic(E=100.0, nu=0.3)
    z0 = 0.25  # half a cell above the slab's top at 0.2
    b = mpm.Body(mpm.Box((0.2, 0.15, z0), (0.5, 0.35, z0 + 0.2)), mat, density=1.0, velocity=(0.5, 0, 0), name="b")
    c = mpm.Body(mpm.Box((0.6, 0.15, z0), (0.9, 0.35, z0 + 0.2)), mat, density=1.0, velocity=(-0.5, 0, 0), name="c")
    slab = mpm.Body(mpm.Box((0.1, 0.1, 0.0), (1.0, 0.4, 0.2)), mat, density=1.0, name="slab")
    # (deterministic: on CUDA too the boxes' fields add their particles in one order with the
    # slab's particles present or not)
    config = mpm.SolverConfig(physics=PhysicsConfig(scheme="MUSL", precision="float64", dt=1e-3, shape_function=shape),
                              run=RunConfig(energy=True), perf=mpm.PerfConfig(deterministic=True), device=device)
    sim = mpm.Simulation(grid, [b, c, slab] if with_slab else [b, c], config, contact=mpm.Contact("frictionless"))
    sim.run(250)
    p = sim.particles()
    boxes = p["body"] < 2
    return {k: p[k][boxes] for k in ("x", "v", "stress")}, sim


@pytest.mark.parametrize("shape", ["linear", "quadratic", "ugimp"])
def test_a_body_that_touches_neither_of_two_colliding_bodies_leaves_their_contact_alone(device, shape):
    # at the nodes between the slab's top and the boxes' bottom the slab is the heaviest body;
    # paired only with it, the boxes did not meet there: their rebound changed by up to 5 % and
    # they traded vertical momentum. In groups (the heaviest with the bodies touching it, then
    # the heaviest of the rest with those touching it) they meet as without the slab
    alone, _ = _boxes_over_a_slab(device, shape, False)
    beside, sim = _boxes_over_a_slab(device, shape, True)
    b = alone["v"][: len(alone["v"]) // 2, 0].mean()
    assert b < -0.1  # the boxes met and rebounded
    for key in ("x", "v", "stress"):
        np.testing.assert_array_equal(beside[key], alone[key])
    t = sim.ledger.terms()
    balance = t["kinetic"] + t["strain"] - (sim.ledger.energy_initial + t["cum_work"] + t["cum_error"])
    assert np.max(np.abs(balance)) < 1e-10 * sim.ledger.energy_initial


def _resting_and_moving(device, velocity, check_interval=50, sort_interval=0):
    """Body 'a' at rest and body 'b', after it in the particle order, moving at ``velocity``, each
    with a field of its own: the particles a failure names lie in b."""
    grid = mpm.Grid(cell_size=0.1, cells=(12, 6, 6))
    mat = Hypoelastic(E=1e4, nu=0.3)
    a = mpm.Body(mpm.Box((0.1, 0.1, 0.1), (0.3, 0.3, 0.3)), mat, density=1.0, ppc=2, name="a")
    b = mpm.Body(mpm.Box((0.7, 0.2, 0.2), (0.9, 0.4, 0.4)), mat, density=1.0, ppc=2, velocity=velocity, name="b")
    config = mpm.SolverConfig(physics=PhysicsConfig(scheme="MUSL", precision="float64", cfl=0.3),
                              run=RunConfig(check_interval=check_interval),
                              perf=mpm.PerfConfig(sort_interval=sort_interval), device=device)
    return mpm.Simulation(grid, [a, b], config, contact=mpm.Contact("frictionless"))


def _named(err, words) -> int:
    """The particle index the error names after ``words``."""
    match = re.search(words + r" (\d+)", str(err.value))
    assert match, str(err.value)
    return int(match.group(1))


@pytest.mark.parametrize("sort_interval", [0, 1])
def test_a_body_leaving_the_grid_is_named_by_its_own_particle_and_speed(device, sort_interval):
    # each body's kernels see its particles alone, from 0: the check must not read that index
    # as one of all the particles (a particle of the body at rest, inside the grid, whose speed
    # it would judge against the wave speed); with sorts, the index follows the particle
    sim = _resting_and_moving(device, (0.0, 200.0, 0.0), sort_interval=sort_interval)
    grid = sim.model.grid
    with pytest.raises(mpm.SimulationError, match="left the grid") as err:
        sim.run(100)
    i = _named(err, "first particle")
    p = sim.particles()
    assert p["body"][i] == 1 and not np.all((p["x"][i] >= grid.lower) & (p["x"][i] < grid.upper)), (i, p["x"][i])
    assert f"at {p['x'][i].tolist()}" in str(err.value)
    assert "enlarge Grid.cells" in str(err.value)  # b leaves at about its set-up speed: no instability
    assert f"first particle {i} (body 'b', Hypoelastic) at" in str(err.value)


def test_a_non_finite_body_is_named_by_its_own_particle(device):
    sim = _resting_and_moving(device, (0.0, 0.0, 0.0), check_interval=1)
    x, stress = sim.state.particles.positions.numpy(), sim.state.particles.stress.numpy().copy()
    stress[x[:, 0] > 0.5] = np.nan  # body b's particles
    sim.state.particles.stress.assign(stress)
    with pytest.raises(mpm.SimulationError, match="non-finite") as err:
        sim.run(5)
    i = _named(err, "first particle")
    p = sim.particles()
    assert p["body"][i] == 1 and not np.all(np.isfinite(p["stress"][i])), i
    assert f"first particle {i} (body 'b', Hypoelastic):" in str(err.value)


def test_a_runaway_body_is_named_by_its_own_particle(device):
    # USL with a single fast particle beside a block: its strain increment runs away
    grid = mpm.Grid(cell_size=0.1, cells=(12, 6, 6))
    mat = Hypoelastic(E=1e4, nu=0.3)
    a = mpm.Body(mpm.Box((0.1, 0.1, 0.1), (0.3, 0.3, 0.3)), mat, density=1.0, ppc=2, name="a")
    b = mpm.Body(mpm.Points(np.array([[0.75, 0.3, 0.3]]), 1e-3), mat, density=1.0, velocity=(0.0, 1.0, 0.0), name="b")
    config = mpm.SolverConfig(physics=PhysicsConfig(scheme="USL", precision="float64"),
                              run=RunConfig(check_interval=100), device=device)
    sim = mpm.Simulation(grid, [a, b], config, contact=mpm.Contact("frictionless"))
    with pytest.raises(mpm.SimulationError, match="runaway") as err:
        sim.run(100)
    assert _named(err, "particle") == sim.n_particles - 1  # b's one particle, the last
    assert f"particle {sim.n_particles - 1} (body 'b', Hypoelastic) took" in str(err.value)
