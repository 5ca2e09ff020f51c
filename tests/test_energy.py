"""Energy ledger: the paper's identities hold step by step, signs, tangent forms, O(Δt)."""

import numpy as np
import pytest

import warpmpm as mpm
from helpers import solver_config
from materials import Hypoelastic
from warpmpm.scenes import bar_scene, single_point_scene

SCHEMES = list(mpm.SCHEMES)  # every registered scheme, a new one included
SHAPES = ["linear", "ugimp", "quadratic"]
# the transfers: the paper's FLIP (Eq. 13), a PIC/FLIP blend, PIC, APIC
TRANSFERS = {"FLIP": {}, "blend": {"transfer": "FLIP", "flip_fraction": 0.95}, "PIC": {"transfer": "PIC"},
             "APIC": {"transfer": "APIC"}}


def run_bar(device, scheme, steps=1000, shape="linear", transfer="FLIP", **kw):
    sc = bar_scene(mode=kw.pop("mode", 5), scheme=scheme, device=device, **kw)
    cfg = solver_config(sc.config, shape_function=shape, **TRANSFERS[transfer])
    sim = mpm.Simulation(sc.grid, sc.bodies, cfg)
    sim.run(steps)
    return sc, sim


def matrix_steps(shape, transfer):
    """1000 steps for the paper's combination (linear hats, FLIP), 300 for the others."""
    return 1000 if (shape, transfer) == ("linear", "FLIP") else 300


@pytest.mark.parametrize("transfer", list(TRANSFERS))
@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("scheme", SCHEMES)
def test_bar_mode5_ledger_identities(device, scheme, shape, transfer):
    """Eq. 24 (node velocity changes; its PIC/blend/APIC forms) = Eq. 18 (kinetic energy
    changes), and Eq. 34 = Eq. 20, to 1e-12 of the initial energy at every step, for every
    scheme × shape function × transfer; the interpolation error ≥ 0 every step (for APIC
    after the affine drift, which is zero for the quadratic B-spline)."""
    steps = matrix_steps(shape, transfer)
    sc, sim = run_bar(device, scheme, steps=steps, shape=shape, transfer=transfer)
    t = sim.ledger.terms()
    e0 = sim.ledger.energy_initial
    assert len(t["step"]) == steps
    assert np.max(np.abs(t["interpolation_eq24"] - t["interpolation"])) < 1e-12 * e0
    definite = t["interpolation_eq24"] + t["affine_drift"]
    assert np.min(definite) > -1e-14 * e0
    assert np.min(t["interpolation"] + t["affine_drift"]) > -1e-12 * e0
    if transfer == "FLIP" or shape == "quadratic":
        assert np.max(np.abs(t["affine_drift"])) < 1e-14 * e0
    assert np.max(np.abs(t["dke_grid_eq34"] + t["work"] - t["dke_grid"])) < 1e-12 * e0
    # the terms are not trivially zero: an unresolved mode has real interpolation error
    assert np.sum(t["interpolation"]) > 1e-4 * e0
    # the device-side running totals equal the sums of the read-back rows
    raw = sim.ledger.raw()
    totals = sim.ledger_totals()
    for j, name in enumerate(mpm.energy.COLUMNS):
        assert totals[j] == pytest.approx(np.sum(raw[name]), rel=1e-12, abs=1e-14 * e0)


@pytest.mark.parametrize("transfer", list(TRANSFERS))
@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("scheme", SCHEMES)
def test_tangent_forms_equal_direct_bookkeeping(device, scheme, shape, transfer):
    """Hypoelastic, volumes fixed: Eqs. 42-43 (USF), 50-51 (USL), the USAVG form
    ⅛Σ(Δε⁰:L:Δε⁰ − Δε¹:L:Δε¹)V and the MUSL form = Eqs. 17, 19, for every shape function
    and transfer."""
    sc, sim = run_bar(device, scheme, steps=matrix_steps(shape, transfer), shape=shape, transfer=transfer,
                      update_volume=False)
    t = sim.ledger.terms()
    e0 = sim.ledger.energy_initial
    assert np.max(np.abs(t["algorithm_tangent"] - t["algorithm"])) < 1e-12 * e0
    assert np.max(np.abs(t["error_tangent"] - t["error"])) < 1e-12 * e0
    assert np.max(np.abs(t["algorithm"])) > 1e-6 * e0  # a non-trivial comparison


def test_single_point_error_signs(device):
    """Sec. 4.1: USL's interpolation and algorithm errors both positive and about equal after
    10 periods; USF's algorithm error negative and cancelling the interpolation error to 5%."""
    res = {}
    for scheme in ("USF", "USL"):
        sc = single_point_scene(scheme=scheme, device=device)
        sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
        sim.run(int(round(10 * sc.period / sim.dt)))
        res[scheme] = sim.ledger.terms()
    usl, usf = res["USL"], res["USF"]
    i_usl, a_usl = usl["cum_interpolation"][-1], usl["cum_algorithm"][-1]
    assert i_usl > 0 and a_usl > 0
    assert abs(a_usl / i_usl - 1) < 0.1, (i_usl, a_usl)
    i_usf, a_usf = usf["cum_interpolation"][-1], usf["cum_algorithm"][-1]
    assert i_usf > 0 and a_usf < 0
    assert abs(i_usf + a_usf) < 0.05 * i_usf, (i_usf, a_usf)


def test_usl_energy_loss_is_first_order_in_dt(device):
    """Error per step O(Δt²) ⇒ over fixed time O(Δt): halving Δt halves USL's loss (2 ± 0.3)."""
    loss = []
    for frac in (0.1, 0.05):
        sc = bar_scene(mode=5, scheme="USL", dt_fraction=frac, device=device)
        sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
        sim.run(int(round(10 * sc.period / sim.dt)))
        t = sim.ledger.terms()
        loss.append(sim.ledger.energy_initial - t["total"][-1])
    assert abs(loss[0] / loss[1] - 2.0) < 0.3, loss


def block(device, scheme, gravity=(0.0, 0.0, 0.0), boundaries=None, velocity=(0.0, 0.0, 0.0)):
    grid = mpm.Grid(cell_size=0.5, cells=(8, 8, 8), boundaries=boundaries or {})
    body = mpm.Body(mpm.Box((1.0, 1.0, 1.0), (2.5, 2.5, 2.5)), Hypoelastic(E=200.0, nu=0.25), density=1.0,
                    velocity=velocity)
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, cfl=0.3, precision="float64", gravity=gravity),
                           run=mpm.RunConfig(energy=True),
                           device=device)
    return mpm.Simulation(grid, [body], cfg)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_free_fall_external_work_balances(device, scheme):
    """A free block under gravity: the body force's work equals the kinetic energy gained,
    and all error terms vanish (uniform Δv: no interpolation or algorithm error)."""
    sim = block(device, scheme, gravity=(0.0, 0.0, -1.0))
    sim.run(100)
    t = sim.ledger.terms()
    ke = t["kinetic"][-1]
    assert ke > 0
    assert np.sum(t["work"]) == pytest.approx(ke, rel=1e-12)
    assert np.max(np.abs(t["cum_error"])) < 1e-12 * ke
    assert np.max(np.abs(t["cum_interpolation"])) < 1e-12 * ke


@pytest.mark.parametrize("scheme", ["USF", "USL"])
def test_prescribed_velocity_boundary_work(device, scheme):
    """A wall pushing a block: the reaction work is booked, and the ledger identities
    (Eq. 24 = Eq. 18, Eq. 34 + W = Eq. 20) and the tangent forms with their body-force term
    still hold with gravity and a moving boundary (volumes held fixed: the forms are exact)."""
    bcs = {"x-": mpm.BoundaryCondition("fixed", velocity=(0.05, 0.0, 0.0)), "z-": "roller"}
    grid = mpm.Grid(cell_size=0.5, cells=(8, 8, 8), boundaries=bcs)
    body = mpm.Body(mpm.Box((0.0, 0.0, 0.0), (1.5, 1.5, 1.5)), Hypoelastic(E=200.0, nu=0.25), density=1.0)
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, cfl=0.3, precision="float64",
                                                     gravity=(0.0, 0.0, -0.5), update_volume=False),
                           run=mpm.RunConfig(energy=True), device=device)
    sim = mpm.Simulation(grid, [body], cfg)
    sim.run(200)
    t = sim.ledger.terms()
    scale = np.max(t["kinetic"]) + np.max(np.abs(t["strain"]))
    assert np.sum(t["w_bc"]) > 0  # the pushing wall does positive work
    assert np.max(np.abs(t["interpolation_eq24"] - t["interpolation"])) < 1e-12 * scale
    assert np.max(np.abs(t["dke_grid_eq34"] + t["work"] - t["dke_grid"])) < 1e-12 * scale
    assert np.max(np.abs(t["algorithm_tangent"] - t["algorithm"])) < 1e-12 * scale
    assert np.max(np.abs(t["g_ext"])) > 0  # the body-force term of the tangent forms is exercised


def test_ledger_csv_round_trip(tmp_path):
    sc, sim = run_bar("cpu", "USL", steps=50)
    path = tmp_path / "ledger.csv"
    sim.ledger.to_csv(path)
    data = np.genfromtxt(path, delimiter=",", names=True)
    t = sim.ledger.terms()
    assert len(data) == 50
    for name in ("interpolation", "algorithm", "error", "total", "dse"):
        np.testing.assert_array_equal(data[name], t[name])


def test_ledger_buckets_do_not_change_the_sums(device):
    """Spreading the ledger's atomics over buckets (as on CUDA) gives the same per-step sums."""
    out = []
    for buckets in (1, 64):
        sc = bar_scene(mode=5, scheme="USL", device=device)
        sim = mpm.Simulation(sc.grid, sc.bodies, solver_config(sc.config, ledger_buckets=buckets))
        sim.run(100)
        out.append(sim.ledger.raw())
    for name in mpm.energy.COLUMNS:
        np.testing.assert_allclose(out[0][name], out[1][name], rtol=1e-12, atol=1e-16)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_particle_error_shares_sum_to_the_ledger(device, scheme):
    """Each particle's share of the total error (interpolation share ≥ 0 plus algorithm share)
    sums to the ledger's cumulative Eq. 17, also with particles sorted by cell."""
    sc = bar_scene(mode=5, scheme=scheme, device=device)
    cfg = solver_config(sc.config, particle_error=True, sort_interval=50)
    sim = mpm.Simulation(sc.grid, sc.bodies, cfg)
    sim.run(400)
    e = sim.particle_energy_error()
    t = sim.ledger.terms()
    e0 = sim.ledger.energy_initial
    assert e.shape == (sim.state.n,)
    assert np.sum(e) == pytest.approx(t["cum_error"][-1], abs=1e-12 * e0)
    assert np.max(np.abs(e)) > 1e-6 * e0  # non-trivial, and spread over the particles
    assert np.count_nonzero(np.abs(e) > 1e-9 * e0) > sim.state.n // 2


def test_particle_error_needs_ledger_and_flip():
    with pytest.raises(ValueError, match="particle_error needs the energy ledger"):
        mpm.SolverConfig(run=mpm.RunConfig(particle_error=True))
    with pytest.raises(ValueError, match="particle_error needs"):
        mpm.SolverConfig(physics=mpm.PhysicsConfig(transfer="APIC"),
                         run=mpm.RunConfig(particle_error=True, energy=True))
