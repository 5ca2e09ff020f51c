"""Loads with contact (each load's node forces in its body's own field), the per-particle
energy errors with contact, and checkpoints of a run with contact: force balance at rest,
Coulomb's stick and slide under a tangential traction, the ledger's closure, and bit-for-bit
continuation with the whole contact-force history."""

import numpy as np
import pytest

import warpmpm as mpm
from materials import Hypoelastic
from warpmpm.checkpoint import load_checkpoint, save_checkpoint
from warpmpm.config import PhysicsConfig, RunConfig

G = 9.81
MU = 0.2


def _config(device, scheme="MUSL", gravity=(0.0, 0.0, 0.0), particle_error=False):
    # USL and USAVG take strain increments from v¹ straight off the nodes: with the linear hat
    # they run away where nodes of tiny mass appear (paper, after Eq. 14), so they use uGIMP
    shape = "linear" if scheme in ("USF", "MUSL") else "ugimp"
    return mpm.SolverConfig(physics=PhysicsConfig(scheme=scheme, precision="float64", cfl=0.3, gravity=gravity,
                                                  shape_function=shape),
                            run=RunConfig(energy=True, particle_error=particle_error), device=device)


def _law(name):
    return mpm.Contact("coulomb", mu=MU) if name == "coulomb" else mpm.Contact(name)


# a block (0.4 × 0.2 × 0.2, density 1) on a base ten times stiffer standing on the grid's fixed face
_BLOCK = ((0.1, 0.2, 0.1), (0.5, 0.4, 0.3))
_TOP_AREA = 0.4 * 0.2
RAMP = 0.04  # rise time of the loads (s): about 20 periods of the block's first vertical mode


def _pressed(device, law="frictionless", scheme="MUSL", particle_error=False, traction=20.0):
    """The block pressed onto the base by a traction on its top face and by its weight, both
    (and the base's weight) ramped in smoothly as BodyForce and Traction loads."""
    grid = mpm.Grid(0.1, (6, 6, 4), boundaries={"y-": "fixed"})
    base = mpm.Body(mpm.Box((0.0, 0.0, 0.0), (0.6, 0.2, 0.4)), Hypoelastic(E=2e5, nu=0.3), density=1.0, name="base")
    block = mpm.Body(mpm.Box(*_BLOCK), Hypoelastic(E=2e4, nu=0.3), density=1.0, name="block")
    smooth = mpm.TimeFunction("smooth", RAMP)
    loads = [mpm.Traction("block", "y+", (0.0, -traction, 0.0), time=smooth),
             mpm.BodyForce("block", (0.0, -G, 0.0), time=smooth),
             mpm.BodyForce("base", (0.0, -G, 0.0), time=smooth)]
    return mpm.Simulation(grid, [base, block], _config(device, scheme, particle_error=particle_error), loads=loads,
                          contact=_law(law))


def _energy_scale(t, e0):
    return max(e0, float(np.max(np.abs(t["total"]))), float(np.max(np.abs(t["cum_work"]))))


@pytest.mark.parametrize("law", ["frictionless", "coulomb"])
def test_the_contact_force_at_rest_balances_the_traction_and_the_weight(device, law):
    T = 20.0
    sim = _pressed(device, law, traction=T)
    steps = int(round(1.5 * RAMP / sim.dt))
    sim.run(steps)
    p = sim.particles()
    weight = float(np.sum(p["mass"][p["body"] == 1])) * G
    # the traction's particle forces sum to T times the top face's area
    assert np.sum(sim.model.load_forces[0], axis=0) == pytest.approx([0.0, -T * _TOP_AREA, 0.0], abs=1e-12)
    want = T * _TOP_AREA + weight
    forces = sim.contact_forces()
    assert forces.shape == (steps, 2, 3)
    held = forces[np.cumsum(sim.ledger.terms()["dt"]) > RAMP * 1.1, 1]  # the block's field, loads held
    assert held[:, 1].mean() == pytest.approx(want, rel=0.01)
    assert held[-1, 1] == pytest.approx(want, rel=0.02)
    assert np.max(np.abs(held[:, [0, 2]])) < 1e-9 * want
    # the base's field takes the opposite force, to round-off
    np.testing.assert_allclose(forces[:, 0], -forces[:, 1], rtol=0, atol=1e-12 * want)


def _slide(device, ratio, scheme="MUSL", duration=0.1):
    """A block (0.6 × 0.2 × 0.2) lying under gravity on a stiffer base with Coulomb friction μ,
    pulled along x by a traction on its top face whose force is ``ratio`` μ N (N its weight).
    It starts in the stress of its steady motion (σ_yy its weight's, σ_xy from the friction at
    its bottom to the traction at its top), so no settling wave disturbs the normal force.
    Returns (the block's mean x displacement, that of the exact motion, the simulation)."""
    L, H, W, y0, rho = 0.6, 0.2, 0.2, 0.2, 1.0
    top = y0 + H
    weight = rho * G * L * H * W
    T = ratio * MU * weight / (L * W)
    friction = min(T, MU * rho * G * H)  # the friction stress at the bottom: T sticking, μσ_n sliding

    def stress(x):
        out = np.zeros((len(x), 3, 3))
        out[:, 1, 1] = -rho * G * (top - x[:, 1])
        out[:, 0, 1] = out[:, 1, 0] = friction + (T - friction) * (x[:, 1] - y0) / H
        return out

    grid = mpm.Grid(0.1, (8, 6, 4), boundaries={"y-": "fixed"})
    base = mpm.Body(mpm.Box((0.0, 0.0, 0.0), (0.8, 0.2, 0.4)), Hypoelastic(E=2e5, nu=0.3), density=1.0, name="base")
    block = mpm.Body(mpm.Box((0.1, y0, 0.1), (0.1 + L, top, 0.1 + W)), Hypoelastic(E=2e4, nu=0.3), density=rho,
                     name="block", stress=stress)
    sim = mpm.Simulation(grid, [base, block], _config(device, scheme, gravity=(0.0, -G, 0.0)),
                         loads=[mpm.Traction("block", "y+", (T, 0.0, 0.0))], contact=mpm.Contact("coulomb", mu=MU))
    p0 = sim.particles()
    sel = p0["body"] == 1
    sim.run(int(round(duration / sim.dt)))
    got = float(np.mean(sim.particles()["x"][sel, 0] - p0["x"][sel, 0]))
    a = max(ratio - 1.0, 0.0) * MU * G  # (T A − μ N) / m
    return got, 0.5 * a * sim.time ** 2, sim


@pytest.mark.parametrize("scheme", ["MUSL", "USF"])
def test_a_tangential_traction_above_mu_n_slides_the_block_at_the_coulomb_acceleration(device, scheme):
    got, exact, sim = _slide(device, 2.0, scheme)
    assert got == pytest.approx(exact, rel=0.02)  # a = (T − μN)/m
    # the contact force on the block: its weight up, μ times it against the slide
    forces = sim.contact_forces()
    p = sim.particles()
    weight = float(np.sum(p["mass"][p["body"] == 1])) * G
    mean = forces[len(forces) // 2:, 1].mean(axis=0)
    assert mean[1] == pytest.approx(weight, rel=0.01)
    assert mean[0] == pytest.approx(-MU * mean[1], rel=0.01)
    # the traction's work is its force times the distance slid; friction dissipates μN times it
    t = sim.ledger.terms()
    pull = 2.0 * MU * weight
    assert float(np.sum(t["w_ext"])) == pytest.approx(pull * got, rel=0.01)
    assert t["cum_friction"][-1] == pytest.approx(MU * weight * got, rel=0.02)


def test_a_tangential_traction_below_mu_n_leaves_the_block_stuck(device):
    got, exact, sim = _slide(device, 0.5)
    assert exact == 0.0
    free = 0.5 * 0.5 * MU * G * sim.time ** 2  # how far the traction alone would pull it
    assert abs(got) < 0.01 * free
    forces = sim.contact_forces()
    p = sim.particles()
    weight = float(np.sum(p["mass"][p["body"] == 1])) * G
    # friction holds the pull: half of μN
    assert forces[len(forces) // 2:, 1, 0].mean() == pytest.approx(-0.5 * MU * weight, rel=0.02)


@pytest.mark.parametrize("scheme, law", [("MUSL", "frictionless"), ("MUSL", "coulomb"), ("USF", "coulomb"),
                                         ("USL", "coulomb"), ("USAVG", "no_slip")])
def test_the_ledger_closes_every_step_with_contact_and_loads(device, scheme, law):
    sim = _pressed(device, law, scheme)
    sim.run(300)  # mid-ramp: the loads' work grows, the block settles onto the base
    t = sim.ledger.terms()
    scale = _energy_scale(t, sim.ledger.energy_initial)
    assert t["cum_work"][-1] > 0.1 * scale and np.max(np.abs(sim.contact_forces())) > 0.0
    assert np.max(np.abs(t["balance"])) < 1e-10 * scale
    assert np.max(np.abs(t["dke_grid_eq34"] + t["work"] - t["dke_grid"])) < 1e-10 * scale  # Eq. 34 with J·v̄
    assert np.max(np.abs(t["interpolation_eq24"] - t["interpolation"])) < 1e-10 * scale  # Eq. 24 per field


def _apart(device, contact, scheme, particle_error=False):
    grid = mpm.Grid(0.1, (10, 4, 4))
    mat = Hypoelastic(E=100.0, nu=0.3)
    a = mpm.Body(mpm.Box((0.1, 0.1, 0.1), (0.3, 0.3, 0.3)), mat, density=1.0, name="a")
    b = mpm.Body(mpm.Box((0.7, 0.1, 0.1), (0.9, 0.3, 0.3)), mat, density=2.0, name="b", velocity=(0.1, 0.0, 0.0))
    loads = [mpm.Traction("a", "x-", (-0.5, 0.2, 0.0), time=mpm.TimeFunction("ramp", 0.2)),
             mpm.Pressure("b", "x+", pressure=0.3),
             mpm.PointLoad("b", (0.0, 0.01, 0.02), at=(0.8, 0.2, 0.2), time=mpm.TimeFunction("smooth", 0.3)),
             mpm.BodyForce("a", (0.3, 0.0, 0.0))]
    sim = mpm.Simulation(grid, [a, b], _config(device, scheme, gravity=(0.0, -1.0, 0.0), particle_error=particle_error),
                         loads=loads, contact=contact)
    return sim.run(150)


@pytest.mark.parametrize("scheme", ["MUSL", "USF"])
def test_loaded_bodies_that_never_touch_move_and_book_their_work_as_with_one_field(device, scheme):
    off = _apart(device, None, scheme)
    on = _apart(device, mpm.Contact("frictionless"), scheme)
    for key in ("x", "v", "stress", "volume"):
        np.testing.assert_array_equal(on.particles()[key], off.particles()[key])
    t_on, t_off = on.ledger.terms(), off.ledger.terms()
    assert np.max(np.abs(t_off["w_ext"])) > 0.0
    for key in ("w_ext", "g_ext", "ke_grid1", "grid_dv2", "dke_grid_eq34"):
        np.testing.assert_allclose(t_on[key], t_off[key], rtol=1e-12, atol=1e-15 * np.max(np.abs(t_off[key])))
    assert np.all(on.contact_forces() == 0.0)


def test_each_particles_error_share_with_contact_is_its_share_with_one_field(device):
    # bodies apart: every particle's share, not only their sum, is the one-field run's
    off = _apart(device, None, "MUSL", particle_error=True)
    on = _apart(device, mpm.Contact("frictionless"), "MUSL", particle_error=True)
    shares = off.particle_energy_error()
    assert np.max(np.abs(shares)) > 0.0
    np.testing.assert_array_equal(on.particle_energy_error(), shares)


@pytest.mark.parametrize("law", ["frictionless", "coulomb"])
def test_the_particles_error_shares_sum_to_the_ledgers_error_with_contact(device, law):
    sim = _pressed(device, law, particle_error=True)
    for steps in (150, 150):  # checked mid-run and later, against the running total
        sim.run(steps)
        t = sim.ledger.terms()
        scale = _energy_scale(t, sim.ledger.energy_initial)
        shares = sim.particle_energy_error()
        assert shares.shape == (len(sim.particles()["x"]),)
        assert abs(t["cum_error"][-1]) > 1e-6 * scale  # a total error worth sharing out
        assert float(np.sum(shares)) == pytest.approx(t["cum_error"][-1], abs=1e-12 * scale)


def test_a_resumed_run_with_contact_continues_bit_for_bit_with_its_whole_contact_force_history(tmp_path):
    # the CPU's kernels are deterministic (CUDA's float atomics are not ordered): CPU only
    whole = _pressed("cpu", "coulomb").run(250)
    first = _pressed("cpu", "coulomb").run(150)
    path = save_checkpoint(first, tmp_path / "half.npz")
    resumed = load_checkpoint(_pressed("cpu", "coulomb"), path)
    np.testing.assert_array_equal(resumed.contact_forces(), first.contact_forces())
    resumed.run(100)
    for key in ("x", "v", "stress", "volume"):
        np.testing.assert_array_equal(resumed.particles()[key], whole.particles()[key])
    forces = resumed.contact_forces()
    assert forces.shape == (250, 2, 3) and np.max(np.abs(forces[:150])) > 0.0
    np.testing.assert_array_equal(forces, whole.contact_forces())
    raw_r, raw_w = resumed.ledger.raw(), whole.ledger.raw()
    for key in raw_w:
        np.testing.assert_array_equal(raw_r[key], raw_w[key])


def test_a_checkpoint_without_its_contact_force_history_is_refused():
    sim = _pressed("cpu").run(5)
    state = sim.state_dict()
    assert state["contact_forces"].shape == (5, 2, 3)
    fresh = _pressed("cpu")
    with pytest.raises(ValueError, match="contact_forces"):
        fresh.load_state_dict({k: v for k, v in state.items() if k != "contact_forces"})
    with pytest.raises(ValueError, match=r"contact_forces.*shape \(4, 2, 3\)"):
        fresh.load_state_dict(dict(state, contact_forces=state["contact_forces"][:4]))
    assert fresh.steps == 0  # nothing restored from a refused state


def _rewritten(path, out, **changes):
    """The checkpoint at ``path`` with entries changed, written to ``out`` with a checksum that
    matches (what a damaged run or an edited file, not a damaged download, would give)."""
    from warpmpm.checkpoint import _checksum

    with np.load(path, allow_pickle=False) as f:
        state = {k: f[k] for k in f.files}
    state.update(changes)
    state["checksum"] = np.str_(_checksum(state))
    np.savez(out, **state)
    return out


def test_a_checkpoint_with_a_non_finite_contact_force_is_refused_naming_the_entry(tmp_path):
    from warpmpm.checkpoint import read_checkpoint

    path = save_checkpoint(_pressed("cpu").run(5), tmp_path / "run.npz")
    with np.load(path) as f:
        forces = f["contact_forces"].copy()
    for bad in (np.nan, np.inf):
        forces[3, 1, 0] = bad
        broken = _rewritten(path, tmp_path / "broken.npz", contact_forces=forces)
        with pytest.raises(ValueError, match=r"'contact_forces' holds 1 NaN or Inf values.*earlier checkpoint"):
            read_checkpoint(broken)
        fresh = _pressed("cpu")
        with pytest.raises(ValueError, match="contact_forces"):
            load_checkpoint(fresh, broken)
        assert fresh.steps == 0
    # the file as written loads
    assert load_checkpoint(_pressed("cpu"), path).steps == 5


def _walled():
    """A block sliding down a friction wall (the walls' corrections set the contact flags too)."""
    grid = mpm.Grid(0.1, (8, 4, 4))
    block = mpm.Body(mpm.Box((0.2, 0.0, 0.1), (0.6, 0.2, 0.3)), Hypoelastic(E=2e4, nu=0.3), density=1.0)
    return mpm.Simulation(grid, [block], _config("cpu", gravity=(G * 0.5, -G * 0.8, 0.0)),
                          boundaries=[mpm.FrictionWall("y-", mu=MU)])


@pytest.mark.parametrize("make", [lambda: _pressed("cpu", "coulomb"), _walled], ids=["contact", "friction wall"])
def test_contact_flags_and_output_right_after_a_restore_are_the_uninterrupted_runs(make, tmp_path):
    pytest.importorskip("pyvista")
    import pyvista as pv
    from warpmpm.io import Recorder, write_vtp

    whole = make().run(60)
    path = save_checkpoint(whole, tmp_path / "run.npz")
    resumed = load_checkpoint(make(), path)
    flags = whole.contact_flags()
    assert flags.max() == 1 and flags.min() == 0  # some particles in contact, some not
    np.testing.assert_array_equal(resumed.contact_flags(), flags)
    frames = [Recorder(s, every=1).frames[-1] for s in (whole, resumed)]
    assert "contact" in frames[0].available()
    for name in frames[0].available():
        np.testing.assert_array_equal(frames[1].field(name), frames[0].field(name), err_msg=name)
    clouds = [pv.read(write_vtp(f, tmp_path / f"{k}.vtp")) for k, f in enumerate(frames)]
    assert set(clouds[1].point_data) == set(clouds[0].point_data)
    for name in clouds[0].point_data:
        np.testing.assert_array_equal(clouds[1].point_data[name], clouds[0].point_data[name], err_msg=name)
    # and the next step's flags still agree
    np.testing.assert_array_equal(resumed.run(1).contact_flags(), whole.run(1).contact_flags())
