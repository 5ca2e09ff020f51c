"""The 3D vibration examples: beam theory, physics checks and a tiny smoke run of each."""

import functools
import math
from dataclasses import dataclass

import numpy as np
import pytest
import warp as wp

import warpmpm as mpm
from materials import Hypoelastic
from warpmpm.cli import parse_run
from warpmpm.gallery import EXAMPLES, decay_figures, resolve_material, run_example
from warpmpm.scenes.beams import (cantilever_mode_shape, cowper_kappa_rectangle, euler_bernoulli_cantilever_omega,
                                  timoshenko_cantilever_omega)
from warpmpm.scenes.cantilever import cantilever_scene, zero_crossing_period
from warpmpm.scenes.cube import cube_scene, momentum_drift
from warpmpm.io import Recorder

# -- beam theory ---------------------------------------------------------------------------------


def _timoshenko_fe_omega(E, nu, rho, L, A, I, n_el=100):
    """First frequency of a clamped-free Timoshenko beam by finite elements (linear w and ψ,
    one-point shear integration, consistent mass): an independent check of the transfer-matrix root."""
    kappa, G = cowper_kappa_rectangle(nu), E / (2 * (1 + nu))
    le = L / n_el
    ndof = 2 * (n_el + 1)
    K, M = np.zeros((ndof, ndof)), np.zeros((ndof, ndof))
    kb = E * I / le * np.array([[0, 0, 0, 0], [0, 1, 0, -1], [0, 0, 0, 0], [0, -1, 0, 1]])
    bs = np.array([-1 / le, -0.5, 1 / le, -0.5])
    ks = kappa * G * A * le * np.outer(bs, bs)
    m2 = le / 6 * np.array([[2.0, 1.0], [1.0, 2.0]])
    for e in range(n_el):
        d = np.arange(2 * e, 2 * e + 4)
        K[np.ix_(d, d)] += kb + ks
        M[np.ix_(d[[0, 2]], d[[0, 2]])] += rho * A * m2
        M[np.ix_(d[[1, 3]], d[[1, 3]])] += rho * I * m2
    K, M = K[2:, 2:], M[2:, 2:]  # clamp w = ψ = 0 at x = 0
    C = np.linalg.cholesky(M)
    Ci = np.linalg.inv(C)
    return math.sqrt(np.linalg.eigvalsh(Ci @ K @ Ci.T)[0])


def test_timoshenko_frequency_against_finite_elements_and_euler_bernoulli():
    E, nu, rho, h = 70e9, 0.3, 2700.0, 0.1
    A, I = h * h, h**4 / 12
    deficits = []
    for slender in (5.0, 10.0, 20.0):
        L = slender * h
        w_t = timoshenko_cantilever_omega(E, nu, rho, L, A, I)
        assert w_t == pytest.approx(_timoshenko_fe_omega(E, nu, rho, L, A, I), rel=1e-4)
        deficits.append(1 - w_t / euler_bernoulli_cantilever_omega(E, rho, L, A, I))
    # shear and rotary inertia lower the frequency, by O((h/L)²): a quarter per doubling of L/h
    assert all(d > 0 for d in deficits)
    assert deficits[1] / deficits[2] == pytest.approx(4.0, rel=0.05)
    # the Euler–Bernoulli mode shape: clamped, unit tip
    x = np.array([0.0, 1e-4, 1.0])
    phi = cantilever_mode_shape(x, 1.0)
    assert phi[0] == 0 and phi[2] == pytest.approx(1.0) and phi[1] < 1e-6


# -- physics of the examples ---------------------------------------------------------------------


def test_cantilever_frequency_near_timoshenko(device):
    """2 cells across the thickness, L/h = 10: the first bending frequency within 4% of Timoshenko
    (2.3% measured, too stiff, as linear-shape-function MPM is); the slow study refines it."""
    sc = cantilever_scene(cells=2, device=device)
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    sim.run(int(1.6 * sc.period / sim.dt))
    t = sim.ledger.terms()
    mass = float(np.sum(sim.particles()["mass"]))
    f = 1.0 / zero_crossing_period(t["time"], t["momentum_y"] / mass)
    err = f / (sc.omega / (2 * math.pi)) - 1
    assert 0.0 < err < 0.04
    # MUSL keeps the energy of this free vibration to a fraction of a percent
    assert abs(t["total"][-1] / sim.ledger.energy_initial - 1) < 5e-3


@pytest.mark.slow
def test_cantilever_frequency_converges():
    errors = []
    for cells in (2, 3, 4):
        sc = cantilever_scene(cells=cells, device="cpu")
        sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
        sim.run(int(1.6 * sc.period / sim.dt))
        t = sim.ledger.terms()
        mass = float(np.sum(sim.particles()["mass"]))
        errors.append(abs(1.0 / zero_crossing_period(t["time"], t["momentum_y"] / mass) * sc.period - 1))
    assert errors[0] > errors[1] > errors[2] and errors[2] < 0.05


def _cube_drifts(device, cells):
    sc = cube_scene(cells=cells, device=device)
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    rec = Recorder(sim, every=max(1, int(sc.period / sim.dt / 4)), units=sc.units)
    rec.run(int(5 * sc.period / sim.dt))
    terms = sim.ledger.terms()
    P = np.stack([terms["momentum_x"], terms["momentum_y"], terms["momentum_z"]], axis=1)
    per_step = np.max(np.linalg.norm(P - sc.momentum, axis=1)) / np.linalg.norm(sc.momentum)
    return per_step, momentum_drift(rec.frames)


def test_free_cube_conserves_momentum_and_nearly_angular_momentum(device):
    """Momentum: exact to round-off every step. Angular momentum: FLIP transfers lose some, by
    O(Δx²): measured 15% (4 cells per edge) and 4.4% (8 cells) of the spin's L over 5 torsional
    periods about the centre of mass (2% and 1% at 12 and 16 cells)."""
    p4, d4 = _cube_drifts(device, 4)
    p8, d8 = _cube_drifts(device, 8)
    assert p4 < 1e-12 and p8 < 1e-12
    assert d8["momentum_drift"] < 1e-12
    assert d8["angular_momentum_drift_com"] < 0.06
    assert d8["angular_momentum_drift"] < 0.04
    assert d4["angular_momentum_drift_com"] > 2.5 * d8["angular_momentum_drift_com"]  # second order in Δx


def test_decay_figures_of_a_damped_cosine():
    t = np.linspace(0, 10, 20001)
    zeta_omega, omega = 0.05, 2 * np.pi
    d = decay_figures(t, np.exp(-zeta_omega * t) * np.cos(omega * t))
    assert d["log_decrement_half"] == pytest.approx(zeta_omega * np.pi / omega, rel=2e-2)
    assert d["amplitude_ratio"] == pytest.approx(np.exp(-zeta_omega * 10), rel=2e-2)


def test_resolve_material_from_the_materials_package():
    m = resolve_material("hypoelastic:nu=0.2", {"E": 5.0, "nu": 0.3})
    assert type(m).__name__ == "Hypoelastic" and m.E == 5.0 and m.nu == 0.2
    with pytest.raises(ValueError, match="no material 'Unobtainium'.*Hypoelastic"):
        resolve_material("Unobtainium", {})
    with pytest.raises(ValueError, match="needs E"):
        resolve_material("Hypoelastic", {})
    with pytest.raises(ValueError, match="no parameter yield_stress"):
        resolve_material("Hypoelastic:yield_stress=3", {"E": 1.0})


# -- each example, tiny ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_example_smoke(name, tmp_path):
    pictures = [] if name == "cantilever" else ["--no-pictures"]
    ex, args = parse_run([name, "--tiny", "--out", str(tmp_path), "--no-progress", "--device", "cpu", *pictures])
    res = run_example(ex, args, log=lambda *a: None)
    for fr in res.recorder.frames:  # fails on NaN anywhere in the state
        for arr in (fr.x, fr.v, fr.stress, fr.volume):
            assert np.all(np.isfinite(arr))
    assert len(res.recorder.frames) >= 3
    assert res.sim.steps == res.numbers["steps"] > 0
    assert np.isfinite(res.numbers["energy_relative_error"])
    assert abs(res.numbers["energy_relative_error"]) < 0.05
    for path in res.files:
        assert path.startswith(str(tmp_path)) and __import__("os").path.getsize(path) > 0
    if name == "cantilever":
        assert any(p.endswith("cantilever.gif") for p in res.files)
    if name == "cantilever-damped":  # Hypoelastic dissipates nothing
        assert res.numbers["dissipated_fraction"] == 0.0


# -- the damped cantilever with a dissipative material of the user's own -------------------------


@functools.cache
def _kelvin_voigt_kernel(precision):
    scalar, mat33, mat66 = precision.scalar, precision.mat33, precision.mat66

    @wp.struct
    class KelvinVoigtParams:
        lam: scalar
        mu: scalar
        eta: scalar  # viscosity (stress × time)

    @wp.func
    def kelvin_voigt_update(p: KelvinVoigtParams, sigma: mat33, deps: mat33, dspin: mat33, dt: scalar,
                            q: wp.array2d(dtype=scalar), row: int):
        # q[row] holds the elastic stress (Voigt 11 22 33 23 13 12); σ = σ_e + 2η Δε/Δt
        se = mat33(q[row, 0], q[row, 5], q[row, 4], q[row, 5], q[row, 1], q[row, 3], q[row, 4], q[row, 3], q[row, 2])
        tr = deps[0, 0] + deps[1, 1] + deps[2, 2]
        se = se + p.lam * tr * wp.identity(n=3, dtype=scalar) + scalar(2.0) * p.mu * deps
        q[row, 0] = se[0, 0]
        q[row, 1] = se[1, 1]
        q[row, 2] = se[2, 2]
        q[row, 3] = se[1, 2]
        q[row, 4] = se[0, 2]
        q[row, 5] = se[0, 1]
        c = scalar(2.0) * p.eta / dt
        L = mat66()
        for i in range(3):
            for j in range(3):
                L[i, j] = p.lam
            L[i, i] = p.lam + scalar(2.0) * p.mu + c
            L[i + 3, i + 3] = p.mu + scalar(0.5) * c
        return se + c * deps, L, c * wp.ddot(deps, deps)

    return KelvinVoigtParams, kelvin_voigt_update


@dataclass(frozen=True)
class KelvinVoigt(mpm.Material):
    """Kelvin–Voigt solid σ = C:ε + 2η ε̇ (a test material written outside warpmpm and materials)."""

    E: float
    nu: float
    eta: float
    n_internal = 6
    internal_names = ("se11", "se22", "se33", "se23", "se13", "se12")

    def kernel(self, precision):
        params_type, update = _kelvin_voigt_kernel(precision)
        params = params_type()
        lam, mu = Hypoelastic(self.E, self.nu).lame
        params.lam, params.mu, params.eta = (precision.scalar(v) for v in (lam, mu, self.eta))
        return mpm.MaterialKernel(params, update)

    def wave_speed(self, density):
        return Hypoelastic(self.E, self.nu).wave_speed(density)


def test_damped_cantilever_decays_and_books_the_dissipation(tmp_path):
    ex, args = parse_run(["cantilever-damped", "--material", f"{__name__}.KelvinVoigt:eta=2e5", "--cells", "2",
                          "--slenderness", "4", "--periods", "3", "--frames", "6", "--no-pictures", "--no-vtk",
                          "--no-progress", "--device", "cpu", "--out", str(tmp_path)])
    r = run_example(ex, args, log=lambda *a: None).numbers
    assert "KelvinVoigt" in r["material"]
    assert 0.0 < r["amplitude_ratio"] < 0.95 and r["log_decrement_half"] > 0
    assert 0.05 < r["dissipated_fraction"] < 1.0
    # the books close: kinetic + strain (which includes the dissipated work) stays the initial energy
    assert abs(r["energy_ratio"] - 1) < 0.01
    assert r["mechanical_energy_ratio"] == pytest.approx(r["energy_ratio"] - r["dissipated_fraction"])
    # what is left in the vibration matches its amplitude: energy ∝ amplitude² (0.573 vs 0.73² = 0.533)
    assert r["mechanical_energy_ratio"] == pytest.approx(r["amplitude_ratio"] ** 2, rel=0.15)
