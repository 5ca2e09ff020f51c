"""Hard cases for stability: cell crossing, large rotation, impact, stiffness contrast,
long runs. Cheap versions here; the full studies (with their tables) are in studies/.

Runs go in chunks (``check_interval``) so that a blow-up is stopped within a bounded number
of steps by :class:`warpmpm.SimulationError`.
"""

import math

import numpy as np
import pytest

import warpmpm as mpm
from materials import Hypoelastic
from materials.driver import PointDriver
from warpmpm.analysis import mean_period, upward_zero_crossings
from warpmpm.scenes import (
    angular_momentum,
    bar_scene,
    colliding_spheres_scene,
    simple_shear_scene,
    spinning_cube_scene,
    stacked_blocks_scene,
)

from helpers import com_velocity, solver_config


def bar(scheme, cells, v0=0.1, device="cpu", check_interval=100, precision="float64"):
    sc = bar_scene(mode=1, scheme=scheme, cells=cells, ppc=2, length=25.0, v0=v0, device=device,
                   precision=precision)
    return sc, mpm.Simulation(sc.grid, sc.bodies, solver_config(sc.config, check_interval=check_interval))


# -- cell crossing with tiny node masses -----------------------------------------------------

# the mode-1 free-end amplitude v0/ω₁ (ω₁ = πc/2L) against the distance Δx/4 of the last
# particle (2 per cell) to the empty cell beyond the free end
OMEGA1 = math.pi * 10.0 / (2 * 25.0)


def test_usl_cell_crossing_blow_up_is_stopped(device):
    """Δx = 0.5, v0 = 0.1: the free end enters the empty cell and USL blows up; the run stops
    with SimulationError within a check interval instead of running on."""
    _, sim = bar("USL", 50, device=device)
    with pytest.raises(mpm.SimulationError, match=r"left the grid|non-finite|runaway"):
        sim.run(2000)  # 1 period; measured: stopped at step 300
    assert sim.steps <= 1000


@pytest.mark.parametrize("scheme", ["USF", "MUSL"])
def test_usf_and_musl_cross_cells_stably(scheme, device):
    """The same bar (Δx = 0.5) for two periods: energy within 1 % and the mode-1 period within
    0.5 % of the exact one (the mode is resolved; the crossing must not spoil it)."""
    sc, sim = bar(scheme, 50, device=device)
    sim.run(int(round(2 * sc.period / sim.dt)))
    e = sim.ledger.terms()["total"] / sim.ledger.energy_initial
    assert np.max(np.abs(e - 1)) < 0.01
    assert mean_period(*com_velocity(sim)) == pytest.approx(sc.period, rel=5e-3)
    assert np.min(sim.particles()["volume"]) > 0.95 * (0.25**3)


@pytest.mark.parametrize("factor, blows_up", [(0.95, False), (1.05, True)])
def test_usl_blows_up_when_the_free_end_enters_the_empty_cell(factor, blows_up, device):
    """On the paper's grid (Δx = 1) USL is stable while v0/ω₁ < Δx/4 and blows up just above."""
    v0 = factor * OMEGA1 * 1.0 / 4
    sc, sim = bar("USL", 25, v0=v0, device=device)
    steps = int(round(2 * sc.period / sim.dt))
    if blows_up:
        with pytest.raises(mpm.SimulationError):
            sim.run(steps)
    else:
        sim.run(steps)
        e = sim.ledger.terms()["total"] / sim.ledger.energy_initial
        assert np.max(np.abs(e - 1)) < 0.01


def test_usl_runaway_on_the_finest_grid_is_stopped():
    """USL on Δx = 0.25 (v0 = 0.1) jumps to 50x its energy at step ~260 while positions and
    velocities stay finite and inside the grid: the runaway guard (a strain increment of 0.79
    in one step, against MUSL's largest 0.00135) stops it, naming the step and particle."""
    _, sim = bar("USL", 100, device="cpu")
    with pytest.raises(mpm.SimulationError, match=r"runaway at step (\d+).*particle \d+"):
        sim.run(500)
    assert sim.steps <= 500


# -- large rotation ---------------------------------------------------------------------------


def spin_increments(omega: float, dt: float, n: int) -> np.ndarray:
    """n spin increments ΔW = W Δt of the rigid rotation v = ω e_z × x (W_yx = ω = −W_xy)."""
    w = np.zeros((3, 3))
    w[1, 0], w[0, 1] = omega * dt, -omega * dt
    return np.broadcast_to(w, (n, 3, 3))


def test_jaumann_rotates_the_stress_with_the_material():
    """The material alone under a rigid spin ω about z, from σ = e_x ⊗ e_x: with the Jaumann rate
    (Hughes-Winget rotation Q = (I − ½ΔW)⁻¹(I + ½ΔW)) the stress turns with the material by
    φ = 2 atan(ωΔt/2) a step and keeps its invariants to round-off; without an objective rate it
    stays fixed in space (wrong after a quarter turn)."""
    omega, n = 2 * math.pi, 1000
    dt = 1.0 / n  # one turn in n increments
    s0 = np.diag([1.0, 0.0, 0.0])
    zero = np.zeros((n, 3, 3))
    out = PointDriver(Hypoelastic(E=100.0, nu=0.3, rate="jaumann")).run(zero, spin_increments(omega, dt, n), dt, s0)
    h = np.concatenate([s0[None], out.sigma])
    assert np.all(out.dissipation == 0.0)
    np.testing.assert_allclose(np.trace(h, axis1=1, axis2=2), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(h, axis=(1, 2)), 1.0, atol=1e-12)
    phi = 2 * math.atan(omega * dt / 2)
    for k in (n // 4, n // 2, n):  # principal axis at angle kφ: 2θ = atan2(2σxy, σxx − σyy)
        two_theta = math.atan2(2 * h[k, 0, 1], h[k, 0, 0] - h[k, 1, 1])
        assert abs(np.angle(np.exp(1j * (two_theta - 2 * k * phi)))) < 1e-10
    assert h[n // 4, 1, 1] == pytest.approx(1.0, abs=1e-4)  # a quarter turn: the stress lies along y
    out_none = PointDriver(Hypoelastic(E=100.0, nu=0.3, rate="none")).run(zero, spin_increments(omega, dt, n), dt, s0)
    np.testing.assert_array_equal(out_none.sigma, np.broadcast_to(s0, (n, 3, 3)))


def von_mises(s):
    dev = s - np.trace(s, axis1=1, axis2=2)[:, None, None] * np.eye(3) / 3
    return np.sqrt(1.5 * np.sum(dev * dev, axis=(1, 2)))


def test_spinning_cube_stays_bounded_and_reports_its_energy_error(device):
    """A free elastic cube spun at ω = 2π for three turns (MUSL, Jaumann, float64, 4 cells an
    edge): no blow-up, the stress stays bounded (the largest von Mises stress of each turn within
    40 ρω²R² and not growing from turn 1 to turn 3), the ledger's energy error stays under 15 %.

    Measured (studies/large_rotation.py): the linear hat functions' surface error (node velocities
    near a free face are mass-weighted means, not the rigid field) brakes the spin, L_z falls to
    ~0.2 L_z0 in 3 turns, and it does so with either stress rate."""
    sc = spinning_cube_scene(rate="jaumann", scheme="MUSL", cells=4, device=device)
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    scale = sc.bodies[0].density * sc.omega**2 * sc.side**2 / 2
    L0 = angular_momentum(sim.particles(), sc.centre)[2]
    h = sc.grid.cell_size / 2  # particle spacing; point masses on a lattice: I_z = M (a² − h²) / 6
    assert L0 == pytest.approx(sc.omega * sc.side**3 * (sc.side**2 - h**2) / 6, rel=1e-12)
    peak = []
    for turn in (1, 2, 3):
        worst = 0.0
        while sim.steps < sc.steps_for(turn, sim.dt):
            sim.run(min(100, sc.steps_for(turn, sim.dt) - sim.steps))
            worst = max(worst, float(np.max(von_mises(sim.particles()["stress"]))))
        peak.append(worst / scale)
    assert max(peak) < 40 and peak[2] < 1.5 * peak[0]
    e = sim.ledger.terms()["total"] / sim.ledger.energy_initial
    assert np.all(np.isfinite(e)) and np.max(np.abs(e - 1)) < 0.15
    # L_z about the axis: lost to the surface error, but it stays below its initial value
    assert abs(angular_momentum(sim.particles(), sc.centre)[2]) < L0


def test_simple_shear_shows_the_stress_rate_in_the_stress_and_the_ledger(device):
    """Large rotation under imposed motion: a layer, periodic along x, sheared by a moving lid
    to γ = π/2 (MUSL, float64, 4 cells across; the material lines across the layer turn by
    58°). The shear is homogeneous: every particle's stress equals every other's to 1e-9 μ.
    It follows each rate's closed form (Dienes 1979) to 0.01 μ: with the Jaumann rate the
    stress turns with the material (σ_xy = μ sin γ, at its peak μ here; σ_xx = −σ_yy =
    μ(1 − cos γ)), without an objective rate σ_xy = μγ keeps growing and no normal stress
    appears. The ledger books the lid's work, which balances kinetic plus stored energy to
    1 %, and its stored energy tells the rates apart: per volume μ(1 − cos γ) = μ against
    μγ²/2 = 1.234 μ.

    Measured: σ_xy/μ = 1.0026 and 1.5688, σ_xx/μ = 0.9954 and 0.0000; ledger SE/μV = 0.9995
    and 1.2306; balance 0.26 % and 0.33 % of the work."""
    gamma = math.pi / 2
    stored = {}
    for rate in ("jaumann", "none"):
        sc = simple_shear_scene(rate=rate, device=device)
        sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
        sim.run(sc.steps_for(gamma, sim.dt))
        g = sc.shear_rate * sim.time
        assert abs(g - gamma) <= 0.5 * sc.shear_rate * sim.dt * (1 + 1e-9)
        mu = sc.shear_modulus
        p = sim.particles()
        assert np.all(p["x"][:, 0] >= 0) and np.all(p["x"][:, 0] < sc.length)  # wrapped into the period
        s = p["stress"]
        assert np.max(np.ptp(s, axis=0)) < 1e-9 * mu  # homogeneous
        np.testing.assert_allclose(s.mean(axis=0), sc.closed_form(g, rate, mu), atol=0.01 * mu)
        t = sim.ledger.terms()
        work = float(np.sum(t["work"]))
        assert work > 0 and np.all(np.isfinite(t["total"]))
        balance = t["kinetic"][-1] + t["strain"][-1] - sim.ledger.energy_initial - work
        assert abs(balance) < 0.01 * work
        stored[rate] = t["strain"][-1] / (mu * sc.volume)
        assert stored[rate] == pytest.approx(sc.stored_energy(g, rate, 1.0), rel=0.01)
    # the non-objective update stores more: closed forms 1 and π²/8 per μV
    assert stored["none"] - stored["jaumann"] == pytest.approx(gamma**2 / 2 - 1, rel=0.05)


def test_usl_spinning_cube_is_stopped(device):
    """The cube's corners cross cells at once: USL blows up and is stopped."""
    sc = spinning_cube_scene(rate="jaumann", scheme="USL", cells=4, device=device)
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    with pytest.raises(mpm.SimulationError):
        sim.run(sc.steps_for(1, sim.dt))
    assert sim.steps <= 200


# -- impact ------------------------------------------------------------------------------------


@pytest.mark.parametrize("scheme", ["USF", "MUSL"])
@pytest.mark.parametrize("v_right", [-0.1, -0.05])
def test_colliding_spheres_conserve_momentum_and_rebound(scheme, v_right, device):
    """Two elastic spheres meet head-on (Sulsky et al.'s disks in 3D, Δx = 0.05): the total
    momentum is conserved to round-off at every step, the spheres separate after the impact,
    and in the symmetric case they rebound elastically (restitution > 0.9)."""
    sc = colliding_spheres_scene(scheme=scheme, v_right=v_right, device=device)
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    p = sim.particles()
    m, body = p["mass"].astype(np.float64), p["body"]
    P0 = np.sum(m[:, None] * p["v"], axis=0)
    sim.run(int(round(4.0 / sim.dt)))
    t = sim.ledger.terms()
    P = np.stack([t["momentum_x"], t["momentum_y"], t["momentum_z"]], axis=1)
    assert np.max(np.abs(P - P0)) < 1e-12 * np.sum(m) * 0.1
    v = sim.particles()["v"][:, 0]
    v_left_end, v_right_end = (np.sum(m[body == k] * v[body == k]) / np.sum(m[body == k]) for k in (0, 1))
    restitution = (v_right_end - v_left_end) / (sc.velocities[0] - sc.velocities[1])
    assert restitution > (0.9 if v_right == -0.1 else 0.0)
    e = t["total"] / sim.ledger.energy_initial
    assert np.max(np.abs(e - 1)) < 0.1
    assert np.min(t["kinetic"]) / sim.ledger.energy_initial < 0.15  # the impact did happen


def test_usl_impact_blow_up_is_stopped(device):
    sc = colliding_spheres_scene(scheme="USL", v_right=-0.05, device=device)
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    with pytest.raises(mpm.SimulationError):
        sim.run(int(round(4.0 / sim.dt)))


# -- stiffness contrast -------------------------------------------------------------------------


def test_stiffness_contrast_is_stable_at_the_stiff_time_step(device):
    """A soft block (E = 10³) on a stiff one (E = 10⁶) on a fixed floor, under gravity from
    rest: at the solver's default Δt (from the stiff wave speed) the stack runs 2.2 periods
    4h/√(E/ρ) of the soft block, oscillating about the static state: the vertical stress of
    each block, averaged over whole oscillations, is within 3 % of equilibrium, the largest
    kinetic energy is ¼ of the largest work of gravity (a suddenly loaded undamped system),
    and the energy error is under 1 % of that work."""
    sc = stacked_blocks_scene(soft_on_top=True, contrast=1000.0, device=device)
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    assert sim.dt == pytest.approx(0.5 * sc.grid.cell_size / max(sc.wave_speeds), rel=1e-12)
    body = sim.particles()["body"]
    means = []
    while sim.steps < int(round(2.2 * sc.slow_period / sim.dt)):
        sim.run(4)  # the stiff block rings with a period of ~30 steps
        p = sim.particles()
        szz, vol = p["stress"][:, 2, 2], p["volume"]
        means.append([np.sum(szz[body == k] * vol[body == k]) / np.sum(vol[body == k]) for k in (0, 1)])
    means = np.array(means)
    # time means over whole slow oscillations: between the first and last upward crossings of
    # the soft (upper) block's stress about its mean
    tc = upward_zero_crossings(np.arange(len(means)), means[:, 1] - np.mean(means[:, 1]))
    assert len(tc) >= 2
    window = means[int(np.ceil(tc[0])):int(np.floor(tc[-1])) + 1]
    np.testing.assert_allclose(np.mean(window, axis=0), sc.static_mean_stress(), rtol=0.03)
    t = sim.ledger.terms()
    work = np.max(np.abs(t["cum_work"]))
    assert np.max(t["kinetic"]) == pytest.approx(0.25 * work, rel=0.05)
    assert np.max(np.abs(t["cum_error"])) < 0.01 * work


def test_stiffness_contrast_refuses_the_soft_time_step():
    """A Δt that the soft block alone would allow is 30× above the stack's limit: refused."""
    sc = stacked_blocks_scene(soft_on_top=True, contrast=1000.0, device="cpu")
    soft_dt = 0.5 * sc.grid.cell_size / min(sc.wave_speeds)
    with pytest.raises(ValueError, match="exceeds the stable limit"):
        mpm.Simulation(sc.grid, sc.bodies, solver_config(sc.config, dt=soft_dt))


# -- long runs (slow) -----------------------------------------------------------------------------


@pytest.mark.slow
def test_long_run_float64_and_float32():
    """100,000 steps (100 periods) of the bar in mode 1 with USF: the energy stays within 1 % in
    float64, and float32 round-off moves it by less than 10⁻³ E0 from the float64 history
    (measured: 1.4e-4; studies/long_run.py)."""
    energies = {}
    for precision in ("float64", "float32"):
        sc = bar_scene(mode=1, scheme="USF", precision=precision, device="cpu")
        sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
        sim.run(100_000)
        energies[precision] = sim.ledger.terms()["total"] / sim.ledger.energy_initial
    assert np.max(np.abs(energies["float64"] - 1)) < 0.01
    assert np.max(np.abs(energies["float32"] - energies["float64"])) < 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("scheme, bound", [("USF", 0.08), ("MUSL", 0.03)])
def test_cell_crossing_ten_periods_on_the_finest_grid(scheme, bound):
    """Δx = 0.25, 10 periods: USF gains 6.7 % energy, MUSL loses 2.0 % (studies/cell_crossing.py)."""
    sc, sim = bar(scheme, 100)
    sim.run(int(round(10 * sc.period / sim.dt)))
    e = sim.ledger.terms()["total"] / sim.ledger.energy_initial
    assert np.max(np.abs(e - 1)) < bound


# -- plastic impact (Taylor test) -------------------------------------------------------------


def test_taylor_impact_plastic_work_matches_the_ledger():
    """A J2 bar striking a rigid frictionless wall: it shortens to about Taylor's estimate, and
    the plastic work accumulated by the material equals the ledger's dissipation."""
    from warpmpm.scenes.taylor import taylor_scene

    sc = taylor_scene(speed=0.45, cell_size=0.1, device="cpu")
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    sim.run(1500)
    t = sim.ledger.terms()
    p, q = sim.particles(), sim.internal(0)
    e0 = sim.ledger.energy_initial
    plastic_work = np.sum(p["volume"] * q[:, 7])
    assert t["cum_dissipation"][-1] > 0.8 * e0  # most of the impact energy went into plastic work
    assert plastic_work == pytest.approx(t["cum_dissipation"][-1], rel=5e-3)
    ratio = np.max(p["x"][:, 0]) / sc.length
    assert ratio < 0.95 and ratio == pytest.approx(sc.taylor_ratio, rel=0.05)
    assert np.all(np.diff(t["cum_dissipation"]) >= 0)
    assert abs(t["cum_error"][-1]) < 0.01 * e0
