"""Materials in simulations: vibrating bars that yield or relax, the energy ledger
closing with the dissipation, the hypoelastic limits, and scenes of several bodies made of
different materials (one specialised stress kernel per body)."""

import math

import numpy as np
import pytest

import warpmpm as mpm
from materials import Hypoelastic, J2Plasticity, Viscoelastic

LENGTH, E_BAR, RHO = 25.0, 100.0, 1.0
C_BAR = math.sqrt(E_BAR / RHO)
ELASTIC = Hypoelastic(E=E_BAR, nu=0.0)
# σ_y = 0.5 against a mode-1 stress amplitude ρ c v₀ = 1: the bar yields near its fixed end
J2 = J2Plasticity(E=E_BAR, nu=0.0, yield_stress=0.5, isotropic_hardening=5.0, kinematic_hardening=5.0)
# relaxation times around the mode-1 period (10)
VISCO = Viscoelastic(E=E_BAR, nu=0.0, weights=[0.1, 0.1, 0.1], times=[1.0, 3.0, 10.0])
_SIDES = {"y-": "roller", "y+": "roller", "z-": "roller", "z+": "roller"}


def bar_body(material, mode=1, v0=0.1, y0=0.0, dx=1.0, name="bar"):
    beta = (2 * mode - 1) * math.pi / (2 * LENGTH)

    def velocity(x):
        v = np.zeros_like(x)
        v[:, 0] = v0 * np.sin(beta * x[:, 0])
        return v

    return mpm.Body(mpm.Box((0.0, y0, 0.0), (LENGTH, y0 + dx, dx)), material, density=RHO, ppc=2,
                    velocity=velocity, name=name)


def bar_sim(material, device, scheme="USL", periods=2.0, dt_fraction=0.1, mode=1, v0=0.1):
    """The paper's Sec. 4.2 bar (Δx = 1, 2 points per cell per axis, rollers on the sides) made of
    ``material``; volumes held fixed (Eq. 31) so that the ledger's strain energy is exactly
    the stress work the material sees."""
    grid = mpm.Grid(cell_size=1.0, cells=(27, 1, 1), boundaries={"x-": "fixed", **_SIDES})
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, dt=dt_fraction / C_BAR, precision="float64",
                                                     update_volume=False),
                           run=mpm.RunConfig(energy=True),
                           device=device)
    sim = mpm.Simulation(grid, [bar_body(material, mode=mode, v0=v0)], cfg)
    period = 2 * math.pi / ((2 * mode - 1) * math.pi / (2 * LENGTH) * C_BAR)
    sim.run(int(round(periods * period / sim.dt)))
    return sim


def elastic_energy(material, sigma):
    """½σ:C⁻¹:σ per unit volume of an isotropic elastic material."""
    lam, mu = material.lame
    kappa = lam + 2 * mu / 3
    p = np.trace(sigma, axis1=1, axis2=2) / 3
    dev = sigma - p[:, None, None] * np.eye(3)
    return 0.5 * p**2 / kappa + np.sum(dev * dev, axis=(1, 2)) / (4 * mu)


@pytest.fixture(scope="module")
def elastic_errors():
    """max |cumulative error| of the elastic bar per scheme (the paper's error level)."""
    cache = {}

    def get(scheme):
        if scheme not in cache:
            t = bar_sim(ELASTIC, "cpu", scheme).ledger.terms()
            cache[scheme] = float(np.max(np.abs(t["cum_error"])))
        return cache[scheme]

    return get


@pytest.mark.parametrize("scheme", ["USF", "USL", "MUSL"])
@pytest.mark.parametrize("material", [J2, VISCO], ids=["j2", "viscoelastic"])
def test_bar_dissipation_closes_energy_ledger(device, material, scheme, elastic_errors):
    sim = bar_sim(material, device, scheme)
    t = sim.ledger.terms()
    e0 = sim.ledger.energy_initial
    d = t["cum_dissipation"]
    # plastic / viscous dissipation: ≥ 0 every step, and a large share of the energy
    assert np.all(t["dissipation"] >= 0.0)
    assert d[-1] > 0.4 * e0
    # the ledger's stored energy (strain − dissipated) is the free energy of the final state
    p = sim.particles()
    psi = float(np.sum(material.free_energy(p["stress"], sim.internal(0)) * p["volume"]))
    assert abs(t["stored"][-1] - psi) < 1e-5 * d[-1], (t["stored"][-1], psi)
    # the balance kinetic + free energy + dissipated = initial + error (Eq. 17) ...
    closure = t["kinetic"][-1] + psi + d[-1] - e0 - t["cum_error"][-1]
    assert abs(closure) < 1e-5 * d[-1], closure
    # ... with the paper's error as small as in the elastic bar: the materials add none
    err = float(np.max(np.abs(t["cum_error"])))
    print(f"{scheme} {type(material).__name__}: D/E0 = {d[-1] / e0:.3f}, max|cum_error|/E0 = {err / e0:.2e} "
          f"(elastic bar {elastic_errors(scheme) / e0:.2e}), |stored - psi|/D = {abs(t['stored'][-1] - psi) / d[-1]:.1e}, "
          f"|closure|/D = {abs(closure) / d[-1]:.1e}")
    assert err < 0.01 * d[-1]
    assert err < 1.5 * elastic_errors(scheme)


def test_j2_bar_yields_near_fixed_end_and_stays_on_yield_surface(device):
    sim = bar_sim(J2, device, "USF")
    p, q = sim.particles(), sim.internal(0)
    x = p["x"][:, 0]
    alpha = q[:, 6]
    assert alpha[x < 5].min() > 0 and alpha[x > 20].max() == 0.0  # strain is largest at x = 0
    s = p["stress"]
    beta = np.zeros_like(s)
    for k, (i, j) in enumerate([(0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)]):
        beta[:, i, j] = beta[:, j, i] = q[:, k]
    xi = s - np.trace(s, axis1=1, axis2=2)[:, None, None] / 3 * np.eye(3) - beta
    von_mises = np.sqrt(1.5 * np.sum(xi * xi, axis=(1, 2)))
    assert np.all(von_mises <= (J2.yield_stress + J2.isotropic_hardening * alpha) * (1 + 1e-12))
    # the energy it dissipated is σ_y ∫ dᾱ dV
    d = sim.ledger.terms()["cum_dissipation"][-1]
    assert math.isclose(d, J2.yield_stress * float(np.sum(alpha * p["volume"])), rel_tol=1e-10)


def test_j2_dissipation_error_falls_with_time_step(device):
    """The ledger's error with yielding is first order in Δt, as for the elastic bar."""
    errs = []
    for f in (0.1, 0.05):
        t = bar_sim(J2, device, "USL", dt_fraction=f).ledger.terms()
        errs.append(float(np.max(np.abs(t["cum_error"]))))
    assert 1.7 < errs[0] / errs[1] < 2.3, errs


@pytest.mark.parametrize("limit", [
    J2Plasticity(E=E_BAR, nu=0.0, yield_stress=math.inf, isotropic_hardening=5.0, kinematic_hardening=5.0),
    Viscoelastic(E=E_BAR, nu=0.0, weights=[0.0, 0.0], times=[1.0, 2.0]),
], ids=["j2-no-yield", "viscoelastic-no-weights"])
def test_hypoelastic_limits_reproduce_hypoelastic_bar(device, limit):
    ref = bar_sim(ELASTIC, device, "USF", periods=1.0, mode=5)
    sim = bar_sim(limit, device, "USF", periods=1.0, mode=5)
    a, b = ref.particles(), sim.particles()
    exact = isinstance(limit, J2Plasticity)  # the J2 trial stress is the hypoelastic update itself
    for key in ("x", "v", "stress"):
        if exact:
            assert np.array_equal(a[key], b[key]), key
        else:
            scale = np.max(np.abs(a[key]))
            assert np.max(np.abs(a[key] - b[key])) <= 1e-12 * scale, key
    ta, tb = ref.ledger.terms(), sim.ledger.terms()
    assert np.all(tb["dissipation"] == 0.0)
    assert np.allclose(ta["error"], tb["error"], rtol=0, atol=1e-12 * ref.ledger.energy_initial)


# --- several bodies, several materials ------------------------------------------------------

LANE_MATERIALS = [
    ELASTIC,
    J2,
    VISCO,
    Viscoelastic(E=E_BAR, nu=0.0, weights=[0.3], times=[2.0]),  # another number of terms
]


def lanes_sim(device, which):
    """Bars side by side in lanes y ∈ [2k, 2k+1], one empty cell apart: they share no node,
    so each must move exactly as it does alone on the same grid."""
    grid = mpm.Grid(cell_size=1.0, cells=(27, 2 * len(LANE_MATERIALS) - 1, 1),
                    boundaries={"x-": "fixed", **_SIDES})
    bodies = [bar_body(LANE_MATERIALS[k], mode=3, y0=2.0 * k, name=f"lane{k}") for k in which]
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="USF", dt=0.1 / C_BAR, precision="float64"),
                           run=mpm.RunConfig(energy=True),
                           device=device)
    sim = mpm.Simulation(grid, bodies, cfg)
    sim.run(600)
    return sim


def test_bodies_of_different_materials_in_one_scene(device):
    together = lanes_sim(device, range(len(LANE_MATERIALS)))
    p = together.particles()
    sums = np.zeros(3)
    for k, mat in enumerate(LANE_MATERIALS):
        alone = lanes_sim(device, [k])
        pa = alone.particles()
        mine = p["body"] == k
        for key in ("x", "v", "stress", "volume"):
            assert np.array_equal(p[key][mine], pa[key]), (k, key)
        if mat.n_internal:  # only bodies whose material has internal variables allocate them
            assert together.internal(k).shape == (int(mine.sum()), mat.n_internal)
        else:
            assert together.internal(k).size == 0
        assert np.array_equal(together.internal(k), alone.internal(0))
        ta = alone.ledger.terms()
        sums += [ta["cum_dissipation"][-1], ta["strain"][-1], ta["kinetic"][-1]]
    t = together.ledger.terms()
    assert np.allclose([t["cum_dissipation"][-1], t["strain"][-1], t["kinetic"][-1]], sums, rtol=1e-12)
    assert t["cum_dissipation"][-1] > 0  # the inelastic lanes did dissipate


@pytest.mark.parametrize("scheme", ["USF", "MUSL"])
def test_elastic_block_hits_j2_block(device, scheme):
    """Two blocks of different materials collide through the shared grid: momentum is
    conserved, only the J2 block yields, and kinetic + free energy + dissipated = initial +
    the ledger's error."""
    grid = mpm.Grid(cell_size=1.0, cells=(16, 6, 6))
    soft = J2Plasticity(E=100.0, nu=0.3, yield_stress=1.0, isotropic_hardening=10.0)
    hard = Hypoelastic(E=100.0, nu=0.3)
    bodies = [mpm.Body(mpm.Box((2, 2, 2), (6, 4, 4)), hard, density=1.0, velocity=(0.5, 0, 0), name="elastic"),
              mpm.Body(mpm.Box((7, 2, 2), (11, 4, 4)), soft, density=1.0, velocity=(-0.5, 0, 0), name="j2")]
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, cfl=0.2, precision="float64", update_volume=False),
                           run=mpm.RunConfig(energy=True), device=device)
    sim = mpm.Simulation(grid, bodies, cfg)
    sim.run(600)
    t = sim.ledger.terms()
    p = sim.particles()
    mass = p["mass"].sum()
    mom = np.c_[t["momentum_x"], t["momentum_y"], t["momentum_z"]]
    assert np.max(np.abs(mom)) < 1e-12 * mass * 0.5  # zero total momentum, kept to round-off
    assert np.all(t["dissipation"] >= 0) and sim.internal(1)[:, 6].max() > 0.01
    a, b = p["body"] == 0, p["body"] == 1
    psi = (np.sum(elastic_energy(hard, p["stress"][a]) * p["volume"][a])
           + np.sum(soft.free_energy(p["stress"][b], sim.internal(1)) * p["volume"][b]))
    e0, d = sim.ledger.energy_initial, t["cum_dissipation"][-1]
    assert d > 0.3 * e0
    closure = t["kinetic"][-1] + psi + d - e0 - t["cum_error"][-1]
    assert abs(closure) < 3e-3 * e0, closure


@pytest.mark.parametrize("material", [J2, VISCO], ids=["j2", "viscoelastic"])
def test_float32_follows_float64(device, material):
    out = {}
    for precision in ("float32", "float64"):
        grid = mpm.Grid(cell_size=1.0, cells=(27, 1, 1), boundaries={"x-": "fixed", **_SIDES})
        cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="USL", dt=0.1 / C_BAR, precision=precision),
                               device=device)
        sim = mpm.Simulation(grid, [bar_body(material)], cfg)
        sim.run(700)
        out[precision] = (sim.particles(), sim.internal(0))
    (p32, q32), (p64, q64) = out["float32"], out["float64"]
    for key in ("v", "stress"):
        scale = np.max(np.abs(p64[key]))
        assert np.max(np.abs(p32[key] - p64[key])) < 1e-3 * scale, key
    assert np.max(np.abs(q32 - q64)) < 1e-3 * np.max(np.abs(q64))
