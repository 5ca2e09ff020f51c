"""Materials at a single point: closed-form stress paths, tangents L against
central finite differences, objectivity of the Jaumann rate, dissipation signs, and
parameter checks. Every update runs through :class:`materials.driver.PointDriver`, a kernel
that calls ``update(params, σ, Δε, ΔW, Δt, q, row)`` exactly as the solver does."""

import math

import numpy as np
import pytest

from materials import Hypoelastic, J2Plasticity, Viscoelastic
from materials.driver import PointDriver, stress_voigt

E, NU = 200.0, 0.3
LAM, MU = E * NU / ((1 + NU) * (1 - 2 * NU)), E / (2 * (1 + NU))
KAPPA = LAM + 2 * MU / 3


def shear_increments(gammas):
    """Simple-shear strain increments (no spin) between successive engineering shears."""
    d = np.diff(np.concatenate([[0.0], gammas]))
    deps = np.zeros((len(d), 3, 3))
    deps[:, 0, 1] = deps[:, 1, 0] = 0.5 * d
    return deps


def rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / max(np.max(np.abs(b)), 1e-300))


def elastic_tangent(lam=LAM, mu=MU):
    C = np.zeros((6, 6))
    C[:3, :3] = lam
    C[range(3), range(3)] += 2 * mu
    C[range(3, 6), range(3, 6)] = mu
    return C


def random_sym(rng, scale):
    a = rng.normal(size=(3, 3))
    return scale * 0.5 * (a + a.T)


def random_skew(rng, scale):
    a = rng.normal(size=(3, 3))
    return scale * 0.5 * (a - a.T)


# --- hypoelastic ----------------------------------------------------------------------------

def test_hypoelastic_uniaxial_strain_and_simple_shear():
    drv = PointDriver(Hypoelastic(E=E, nu=NU))
    m = 50
    deps = np.zeros((m, 3, 3))
    deps[:, 0, 0] = 2e-4  # uniaxial strain, ε11 = 0.01 at the end
    out = drv.run(deps)
    e11 = 2e-4 * np.arange(1, m + 1)
    assert rel(out.sigma[:, 0, 0], (LAM + 2 * MU) * e11) < 1e-13
    assert rel(out.sigma[:, 1, 1], LAM * e11) < 1e-13 and rel(out.sigma[:, 2, 2], LAM * e11) < 1e-13
    assert np.max(np.abs(out.sigma[:, 0, 1:])) == 0.0
    gam = np.linspace(0, 0.02, m + 1)[1:]
    out = drv.run(shear_increments(gam))
    assert rel(out.sigma[:, 0, 1], MU * gam) < 1e-13  # σ12 = μγ
    assert np.max(np.abs(np.diagonal(out.sigma, axis1=1, axis2=2))) == 0.0
    assert np.all(out.dissipation == 0.0)


def jaumann_simple_shear(steps, gamma_end=1.0):
    """Simple shear v = (γ̇ y, 0, 0): Δε12 = ΔW12 = Δγ/2."""
    drv = PointDriver(Hypoelastic(E=E, nu=NU, rate="jaumann"))
    dg = gamma_end / steps
    deps = np.zeros((steps, 3, 3))
    deps[:, 0, 1] = deps[:, 1, 0] = 0.5 * dg
    dspin = np.zeros((steps, 3, 3))
    dspin[:, 0, 1], dspin[:, 1, 0] = 0.5 * dg, -0.5 * dg
    s = drv.run(deps, dspin=dspin).sigma[-1]
    # closed form of the Jaumann rate: σ12 = μ sin γ, σ11 = −σ22 = μ(1 − cos γ)
    exact = np.zeros((3, 3))
    exact[0, 1] = exact[1, 0] = MU * math.sin(gamma_end)
    exact[0, 0], exact[1, 1] = MU * (1 - math.cos(gamma_end)), -MU * (1 - math.cos(gamma_end))
    return np.max(np.abs(s - exact)) / MU


def test_jaumann_simple_shear_converges_to_closed_form():
    e1, e2 = jaumann_simple_shear(500), jaumann_simple_shear(1000)
    assert e2 < 2e-3, e2
    assert 1.8 < e1 / e2 < 2.2, (e1, e2)  # first order in the step


def rotation_z(theta):
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def invariants(s):
    return np.array([np.trace(s), 0.5 * (np.trace(s) ** 2 - np.trace(s @ s)), np.linalg.det(s)])


def sym_from_slots(v):
    return np.array([[v[0], v[5], v[4]], [v[5], v[1], v[3]], [v[4], v[3], v[2]]])


def slots_from_sym(a):
    return np.array([a[0, 0], a[1, 1], a[2, 2], a[1, 2], a[0, 2], a[0, 1]])


@pytest.mark.parametrize("material", [Hypoelastic(E=E, nu=NU, rate="jaumann"),
                                      J2Plasticity(E=E, nu=NU, yield_stress=100.0, kinematic_hardening=5.0,
                                                   rate="jaumann"),
                                      Viscoelastic(E=E, nu=NU, weights=[0.3], times=[1e30], rate="jaumann")],
                         ids=["hypoelastic", "j2", "viscoelastic"])
def test_jaumann_rigid_rotation_keeps_invariants(material):
    """A pre-stressed particle spun rigidly (Δε = 0, ΔW = Ω Δt) half a turn; its tensor-valued
    internal variables (J2 back stress, a Maxwell branch's stress) turn with it."""
    rng = np.random.default_rng(1)
    s0 = random_sym(rng, 10.0)
    q0 = np.zeros(material.n_internal)
    if material.n_internal:
        a = random_sym(rng, 3.0)
        q0[:6] = slots_from_sym(a - np.trace(a) / 3 * np.eye(3))  # deviatoric β or h
    steps, omega, dt = 400, 1.0, math.pi / 400
    dspin = np.zeros((steps, 3, 3))
    dspin[:, 1, 0], dspin[:, 0, 1] = omega * dt, -omega * dt  # rotation about z, rate ω
    drv = PointDriver(material)
    out = drv.run(np.zeros((steps, 3, 3)), dspin=dspin, dt=dt, sigma0=s0, q0=q0)
    drift = max(np.max(np.abs(invariants(s) - invariants(s0)) / np.abs(invariants(s0))) for s in out.sigma)
    assert drift < 1e-12, drift
    # the stress turns with the body: back in the body frame it is σ⁰ (Hughes-Winget turns
    # by 2 atan(ωΔt/2) per step)
    theta = steps * 2 * math.atan(0.5 * omega * dt)
    R = rotation_z(theta)
    assert np.max(np.abs(R.T @ out.sigma[-1] @ R - s0)) < 1e-11 * np.max(np.abs(s0))
    if material.n_internal:
        t0, t1 = sym_from_slots(q0[:6]), sym_from_slots(out.q[-1, :6])
        assert np.max(np.abs(R.T @ t1 @ R - t0)) < 1e-11 * np.max(np.abs(t0))
        assert np.max(np.abs(np.linalg.eigvalsh(t1) - np.linalg.eigvalsh(t0))) < 1e-12 * np.max(np.abs(t0))
    assert np.max(out.dissipation) < 1e-25  # no straining: nothing dissipated (τ = 1e30: ~ Δt/τ)


def test_without_objective_rate_stress_drifts_in_rotating_body():
    """The same spin without the objective rate: the stress stays fixed in space, so in the
    body frame it drifts; and a body stretched along its own (turning) axis while spinning
    gets wrong invariants, while the Jaumann rate gives the non-rotating answer."""
    rng = np.random.default_rng(1)
    s0 = random_sym(rng, 10.0)
    steps, dt = 400, math.pi / 400
    dspin = np.zeros((steps, 3, 3))
    dspin[:, 1, 0], dspin[:, 0, 1] = dt, -dt
    out = PointDriver(Hypoelastic(E=E, nu=NU)).run(np.zeros((steps, 3, 3)), dspin=dspin, dt=dt, sigma0=s0)
    R = rotation_z(steps * 2 * math.atan(0.5 * dt))
    assert np.max(np.abs(R.T @ out.sigma[-1] @ R - s0)) > 0.1 * np.max(np.abs(s0))

    # stretch along the body's x axis while turning about z: Δε = R(t) diag(ė, 0, 0) Rᵀ Δt
    rate = 2e-2
    deps = np.zeros((steps, 3, 3))
    for k in range(steps):
        Rk = rotation_z((k + 0.5) * dt)
        deps[k] = Rk @ np.diag([rate * dt, 0, 0]) @ Rk.T
    e = rate * dt * steps
    s_body = s0 + np.diag([(LAM + 2 * MU) * e, LAM * e, LAM * e])  # what the body should carry
    good = PointDriver(Hypoelastic(E=E, nu=NU, rate="jaumann")).run(deps, dspin=dspin, dt=dt, sigma0=s0).sigma[-1]
    bad = PointDriver(Hypoelastic(E=E, nu=NU)).run(deps, dspin=dspin, dt=dt, sigma0=s0).sigma[-1]
    principal = np.linalg.eigvalsh(s_body)
    scale = np.max(np.abs(principal))
    err_good = np.max(np.abs(np.linalg.eigvalsh(good) - principal)) / scale
    err_bad = np.max(np.abs(np.linalg.eigvalsh(bad) - principal)) / scale
    print(f"principal-stress error: jaumann {err_good:.1e}, none {err_bad:.1e}")
    assert err_good < 1e-2 and err_bad > 0.1, (err_good, err_bad)


# --- J2 plasticity --------------------------------------------------------------------------

def j2_shear_exact(gammas, mu, sy, hi, hk):
    """Exact rate-independent response in simple shear (σ12 = τ, β12 = b) at the sample
    points ``gammas`` of a path that is monotone between samples: per interval, elastic
    until |τ − b| = k(ᾱ) = (σ_y + H_iso ᾱ)/√3, then linear hardening with plastic shear
    dγᵖ = (excess)/(μ + (H_iso + H_kin)/3), b = H_kin γᵖ/3, ᾱ = Σ|dγᵖ|/√3."""
    tau = b = alpha = 0.0
    g_prev = 0.0
    out = []
    for g in gammas:
        dg = g - g_prev
        g_prev = g
        t_trial = tau + mu * dg
        s = math.copysign(1.0, t_trial - b) if t_trial != b else 1.0
        k = (sy + hi * alpha) / math.sqrt(3)
        f = s * (t_trial - b) - k
        if f > 0:
            dgp = f / (mu + (hi + hk) / 3)
            tau = t_trial - s * mu * dgp
            b += s * hk * dgp / 3
            alpha += dgp / math.sqrt(3)
        else:
            tau = t_trial
        out.append((tau, b, alpha))
    return np.array(out)


@pytest.mark.parametrize("hi, hk", [(0.0, 0.0), (20.0, 0.0), (0.0, 15.0), (20.0, 15.0)])
def test_j2_shear_yield_hardening_unloading(hi, hk):
    sy = 1.0
    mat = J2Plasticity(E=E, nu=NU, yield_stress=sy, isotropic_hardening=hi, kinematic_hardening=hk)
    gy = sy / (math.sqrt(3) * MU)  # yield in shear: √3 τ = σ_y
    # load to 4γ_y, unload and reverse to −4γ_y, in uneven steps that straddle the yield points
    gammas = np.concatenate([np.linspace(0, 4.1 * gy, 37)[1:], np.linspace(4.1 * gy, -4.1 * gy, 61)[1:]])
    out = PointDriver(mat).run(shear_increments(gammas))
    exact = j2_shear_exact(gammas, MU, sy, hi, hk)
    tau = out.sigma[:, 0, 1]
    scale = sy / math.sqrt(3)
    assert np.max(np.abs(tau - exact[:, 0])) < 1e-12 * scale
    assert np.max(np.abs(out.q[:, 5] - exact[:, 1])) < 1e-12 * scale  # back stress β12
    assert np.max(np.abs(out.q[:, 6] - exact[:, 2])) < 1e-12 * gy  # equivalent plastic strain
    # the pieces by name: yield point, hardening slope, elastic unloading, dissipation
    first_plastic = int(np.argmax(out.dissipation > 0))
    assert gammas[first_plastic - 1] <= gy < gammas[first_plastic]
    H = hi + hk
    slope = np.diff(tau[first_plastic:36]) / np.diff(gammas[first_plastic:36])
    assert np.allclose(slope, MU * H / (3 * MU + H), rtol=1e-9, atol=1e-9 * MU)
    unload = np.diff(tau[35:40]) / np.diff(gammas[35:40])
    assert np.allclose(unload, MU, rtol=1e-12)
    assert np.all(out.dissipation >= 0)
    assert np.allclose(out.dissipation, sy * np.diff(np.concatenate([[0], out.q[:, 6]])), rtol=1e-12, atol=0)
    assert np.max(np.abs(np.diagonal(out.sigma, axis1=1, axis2=2))) < 1e-12 * sy  # pure shear stays pure


def test_j2_uniaxial_strain_yield_and_slope():
    sy, hi, hk = 1.0, 30.0, 10.0
    mat = J2Plasticity(E=E, nu=NU, yield_stress=sy, isotropic_hardening=hi, kinematic_hardening=hk)
    ey = sy / (2 * MU)  # σ11 − σ22 = 2με reaches σ_y
    e = np.linspace(0, 5 * ey, 41)[1:]
    deps = np.zeros((len(e), 3, 3))
    deps[:, 0, 0] = np.diff(np.concatenate([[0], e]))
    out = PointDriver(mat).run(deps)
    H = hi + hk
    mu_ep = MU * H / (3 * MU + H)
    s11 = np.where(e <= ey, (LAM + 2 * MU) * e, (LAM + 2 * MU) * ey + (KAPPA + 4 * mu_ep / 3) * (e - ey))
    s22 = np.where(e <= ey, LAM * e, LAM * ey + (KAPPA - 2 * mu_ep / 3) * (e - ey))
    assert rel(out.sigma[:, 0, 0], s11) < 1e-12 and rel(out.sigma[:, 1, 1], s22) < 1e-12
    # the equivalent stress on the yield surface grows with H_iso ᾱ (kinematic part in β)
    dev = out.sigma[-1] - np.trace(out.sigma[-1]) / 3 * np.eye(3)
    beta = np.diag(out.q[-1, :3])
    xi_eq = math.sqrt(1.5 * np.sum((dev - beta) ** 2))
    assert abs(xi_eq - (sy + hi * out.q[-1, 6])) < 1e-12 * sy


def test_j2_kinematic_plastic_work_can_be_negative_but_dissipation_is_not():
    """Why the dissipation is σ_y Δᾱ and not σ:Δεᵖ: in reverse yielding with a large back
    stress the plastic work is negative (stored energy comes back), the dissipation ≥ 0."""
    mat = J2Plasticity(E=E, nu=NU, yield_stress=1.0, kinematic_hardening=50.0)
    gy = 1.0 / (math.sqrt(3) * MU)
    gammas = np.concatenate([np.linspace(0, 20 * gy, 101)[1:], np.linspace(20 * gy, 0, 101)[1:]])
    out = PointDriver(mat).run(shear_increments(gammas))
    dwp = np.diff(np.concatenate([[0], out.q[:, 7]]))
    assert dwp.min() < 0 and out.dissipation.min() >= 0 and out.dissipation.max() > 0


def test_j2_without_yield_is_hypoelastic_bit_for_bit():
    rng = np.random.default_rng(3)
    deps = np.stack([random_sym(rng, 1e-3) for _ in range(30)])
    dspin = np.stack([random_skew(rng, 1e-2) for _ in range(30)])
    for rate in ("none", "jaumann"):
        a = PointDriver(J2Plasticity(E=E, nu=NU, yield_stress=math.inf, isotropic_hardening=5.0, rate=rate))
        b = PointDriver(Hypoelastic(E=E, nu=NU, rate=rate))
        ra, rb = a.run(deps, dspin=dspin), b.run(deps, dspin=dspin)
        assert np.array_equal(ra.sigma, rb.sigma) and np.array_equal(ra.L, rb.L)
        assert np.all(ra.dissipation == 0) and np.all(ra.q == 0)


# --- viscoelastic ---------------------------------------------------------------------------

def prony_ramp_hold(mat, rate_e, t_ramp, t):
    """Analytic deviatoric stress s(t) / (2 ė) of a ramp Δe = ė t (t ≤ t_ramp), then held."""
    _, _, g_inf, gs = mat.moduli
    t = np.asarray(t, dtype=float)
    tr = np.minimum(t, t_ramp)
    out = g_inf * tr
    for g, tau in zip(gs, mat.times):
        out = out + g * tau * (1 - np.exp(-tr / tau)) * np.exp(-(t - tr) / tau)
    return 2 * rate_e * out


@pytest.mark.parametrize("weights, times", [([0.6], [2.0]), ([0.2, 0.3, 0.25], [0.5, 3.0, 40.0])])
def test_viscoelastic_relaxation_against_prony_series(weights, times):
    mat = Viscoelastic(E=E, nu=NU, weights=weights, times=times)
    kappa, _, g_inf, gs = mat.moduli
    # a shear + volumetric ramp over t_ramp, then held; uneven steps, some far beyond τ
    t_ramp = 1.5
    dts = np.concatenate([np.full(30, t_ramp / 30), np.geomspace(1e-3, 20.0, 40)])
    t = np.cumsum(dts)
    rate_g, rate_v = 1e-3, 2e-4  # engineering shear rate γ̇ (ε̇12 = γ̇/2), ε̇11 = ε̇22 = ε̇33
    deps = np.zeros((len(dts), 3, 3))
    ramp = t <= t_ramp + 1e-12
    deps[ramp, 0, 1] = deps[ramp, 1, 0] = 0.5 * rate_g * dts[ramp]
    for i in range(3):
        deps[ramp, i, i] = rate_v * dts[ramp]
    out = PointDriver(mat).run(deps, dt=dts)
    s12 = prony_ramp_hold(mat, 0.5 * rate_g, t_ramp, t)
    p = 3 * kappa * rate_v * np.minimum(t, t_ramp)  # elastic bulk: p = κ tr ε
    assert rel(out.sigma[:, 0, 1], s12) < 1e-12
    assert rel(out.sigma[:, 0, 0], p) < 1e-12 and rel(out.sigma[:, 2, 2], p) < 1e-12
    # held long enough, the stress relaxes to the long-term modulus
    assert abs(out.sigma[-1, 0, 1] / (g_inf * rate_g * t_ramp) - 1) < 1e-3 + math.exp(-t[-1] / max(times)) * 2
    # energy: work done = free energy + dissipated, every term in closed form
    e_dot = 0.5 * rate_g  # ε̇12; σ:ε̇ = 2 σ12 ε̇12
    work_dev = 4 * e_dot**2 * (0.5 * g_inf * t_ramp**2 + sum(
        g * tau * (t_ramp - tau * (1 - math.exp(-t_ramp / tau))) for g, tau in zip(gs, times)))
    work_vol = 0.5 * kappa * (3 * rate_v * t_ramp) ** 2
    psi = mat.free_energy(out.sigma[-1], out.q[-1])
    d_total = out.dissipation.sum()
    assert np.all(out.dissipation >= 0)
    assert abs(work_dev + work_vol - psi - d_total) < 1e-11 * (work_dev + work_vol), (work_dev + work_vol, psi, d_total)
    assert d_total > 0.1 * work_dev


def test_viscoelastic_without_weights_is_hypoelastic():
    rng = np.random.default_rng(4)
    deps = np.stack([random_sym(rng, 1e-3) for _ in range(30)])
    dspin = np.stack([random_skew(rng, 1e-2) for _ in range(30)])
    for rate in ("none", "jaumann"):
        a = PointDriver(Viscoelastic(E=E, nu=NU, weights=[0.0, 0.0, 0.0], times=[1.0, 2.0, 3.0], rate=rate))
        b = PointDriver(Hypoelastic(E=E, nu=NU, rate=rate))
        ra, rb = a.run(deps, dspin=dspin, dt=0.1), b.run(deps, dspin=dspin, dt=0.1)
        assert rel(ra.sigma, rb.sigma) < 1e-13 and rel(ra.L, rb.L) < 1e-13
        assert np.all(ra.dissipation == 0)


# --- tangents against central finite differences -------------------------------------------

def _preloaded(drv, rng, shear_to, dt=1.0, steps=20, spin=0.0):
    """A state reached along a random non-proportional path, ending sheared to ``shear_to``."""
    base = random_sym(rng, 1.0)
    base[0, 1] = base[1, 0] = 1.0
    deps = np.stack([base * (shear_to / steps) + random_sym(rng, 0.2 * shear_to / steps) for _ in range(steps)])
    dspin = np.stack([random_skew(rng, spin) for _ in range(steps)])
    out = drv.run(deps, dspin=dspin, dt=dt)
    return out.sigma[-1], out.q[-1]


TANGENT_CASES = {
    # name: (material, shear of the preload, increment scale, dt, spin scale)
    "hypoelastic": (Hypoelastic(E=E, nu=NU), 1e-3, 1e-3, 1.0, 0.0),
    "hypoelastic-jaumann": (Hypoelastic(E=E, nu=NU, rate="jaumann"), 1e-3, 1e-3, 1.0, 0.05),
    "j2-elastic": (J2Plasticity(E=E, nu=NU, yield_stress=10.0, isotropic_hardening=20.0,
                                kinematic_hardening=10.0), 1e-3, 1e-4, 1.0, 0.0),
    "j2-plastic-perfect": (J2Plasticity(E=E, nu=NU, yield_stress=1.0), 3e-2, 2e-3, 1.0, 0.0),
    "j2-plastic-mixed": (J2Plasticity(E=E, nu=NU, yield_stress=1.0, isotropic_hardening=20.0,
                                      kinematic_hardening=10.0), 3e-2, 2e-3, 1.0, 0.0),
    "j2-plastic-jaumann": (J2Plasticity(E=E, nu=NU, yield_stress=1.0, isotropic_hardening=20.0,
                                        kinematic_hardening=10.0, rate="jaumann"), 3e-2, 2e-3, 1.0, 0.05),
    "viscoelastic-short-dt": (Viscoelastic(E=E, nu=NU, weights=[0.2, 0.3, 0.25], times=[0.5, 3.0, 40.0]),
                              1e-2, 1e-3, 0.01, 0.0),
    "viscoelastic-long-dt": (Viscoelastic(E=E, nu=NU, weights=[0.2, 0.3, 0.25], times=[0.5, 3.0, 40.0]),
                             1e-2, 1e-3, 2.0, 0.0),
    "viscoelastic-jaumann": (Viscoelastic(E=E, nu=NU, weights=[0.4], times=[0.7], rate="jaumann"),
                             1e-2, 1e-3, 0.3, 0.05),
}


@pytest.mark.parametrize("case", list(TANGENT_CASES))
def test_tangent_matches_central_differences(case):
    mat, preload, scale, dt, spin = TANGENT_CASES[case]
    rng = np.random.default_rng(7)
    drv = PointDriver(mat)
    s0, q0 = _preloaded(drv, rng, preload, dt=dt, spin=spin)
    deps = random_sym(rng, scale)
    if "plastic" in case:
        # push along the current flow direction so that the whole stencil is plastic
        dev = s0 - np.trace(s0) / 3 * np.eye(3) - (np.array([[q0[0], q0[5], q0[4]], [q0[5], q0[1], q0[3]],
                                                             [q0[4], q0[3], q0[2]]]))
        deps = deps + 2 * scale * dev / np.linalg.norm(dev)
    dspin = random_skew(rng, spin)
    L, L_fd = drv.tangent_fd(s0, deps, dspin=dspin, dt=dt, q0=q0, h=1e-4 * scale)
    res = drv.run(deps[None], dspin=dspin[None], dt=dt, sigma0=s0, q0=q0)
    if "plastic" in case:
        assert res.dissipation[0] > 0  # the increment is plastic
        C = elastic_tangent()
        assert np.max(np.abs(L - C)) > 1e-2 * np.max(np.abs(C))  # not the elastic tangent
    if case.startswith("j2-elastic"):
        assert res.dissipation[0] == 0
    err = np.max(np.abs(L - L_fd)) / np.max(np.abs(L))
    print(f"{case}: max|L - L_fd| / max|L| = {err:.2e}")
    assert err < 1e-6, err
    assert np.allclose(L, L.T, rtol=0, atol=1e-12 * np.max(np.abs(L)))  # associative: symmetric


def test_j2_consistent_tangent_differs_from_elastic_and_continuum():
    """At a plastic state the consistent tangent is neither C nor the continuum tangent
    (θ < 1): the finite-difference check above would catch a wrong one."""
    mat = J2Plasticity(E=E, nu=NU, yield_stress=1.0, isotropic_hardening=20.0)
    drv = PointDriver(mat)
    g = np.linspace(0, 0.05, 11)[1:]
    out = drv.run(shear_increments(g))
    L = out.L[-1]
    assert L[5, 5] < 0.5 * MU  # softened in the loading direction
    deps = np.zeros((3, 3))
    deps[0, 0], deps[1, 1] = 3e-3, -3e-3  # non-proportional: θ < 1 matters
    L2, L2_fd = drv.tangent_fd(out.sigma[-1], deps, q0=out.q[-1], h=1e-8)
    assert np.max(np.abs(L2 - L2_fd)) / np.max(np.abs(L2)) < 1e-6
    n = np.zeros(6)
    n[5] = 1 / math.sqrt(2)
    H = 20.0
    continuum = elastic_tangent() - (2 * MU) ** 2 / (2 * MU + 2 * H / 3) * np.outer(n, n)
    assert np.max(np.abs(L2 - continuum)) > 1e-3 * MU


# --- dissipation along random paths ---------------------------------------------------------

@pytest.mark.parametrize("material", [
    J2Plasticity(E=E, nu=NU, yield_stress=1.0, isotropic_hardening=10.0, kinematic_hardening=40.0),
    Viscoelastic(E=E, nu=NU, weights=[0.2, 0.3, 0.25], times=[0.5, 3.0, 40.0]),
], ids=["j2", "viscoelastic"])
def test_dissipation_nonnegative_and_closes_free_energy(material):
    """Random cyclic paths: every increment dissipates ≥ 0, and the stress work (trapezoid,
    as the ledger counts it) = Δ free energy + dissipation, up to a mismatch that falls as
    the step squared (a wrong dissipation would leave an O(1) gap)."""
    rng = np.random.default_rng(11)
    n_paths = 8
    amps = [random_sym(rng, 2e-2) for _ in range(n_paths)]
    gaps = []
    for m in (400, 800):
        t = np.linspace(0, 4 * np.pi, m + 1)
        eps = np.stack([np.sin(t)[:, None, None] * a + np.sin(2.3 * t)[:, None, None] * b
                        for a, b in zip(amps, amps[::-1])])
        deps = np.diff(eps, axis=1)
        out = PointDriver(material).run(deps, dt=20.0 / m)
        assert np.all(out.dissipation >= 0)
        s_prev = np.concatenate([np.zeros((n_paths, 1, 3, 3)), out.sigma[:, :-1]], axis=1)
        work = np.sum(0.5 * (s_prev + out.sigma) * deps, axis=(1, 2, 3))
        psi = material.free_energy(out.sigma[:, -1], out.q[:, -1])
        d = out.dissipation.sum(axis=1)
        assert np.all(d > 0.2 * work)
        gaps.append(np.max(np.abs(work - psi - d) / d))
    print(f"{type(material).__name__}: |work - psi - D| / D = {gaps[0]:.1e} (400 steps), {gaps[1]:.1e} (800 steps)")
    assert gaps[0] < 5e-3 and gaps[0] / gaps[1] > 3.5, gaps


# --- parameter checks -----------------------------------------------------------------------

@pytest.mark.parametrize("make, match", [
    (lambda: Hypoelastic(E=0.0), "E must be > 0"),
    (lambda: Hypoelastic(E=math.nan), "E must be > 0"),
    (lambda: Hypoelastic(E=1.0, nu=-1.0), "nu must lie in"),
    (lambda: Hypoelastic(E=1.0, rate="truesdell"), "rate must be"),
    (lambda: J2Plasticity(E=-2.0, nu=0.3, yield_stress=1.0), "E must be > 0"),
    (lambda: J2Plasticity(E=2.0, nu=0.5, yield_stress=1.0), "nu must lie in"),
    (lambda: J2Plasticity(E=2.0, nu=0.3, yield_stress=-1.0), "yield_stress must be >= 0"),
    (lambda: J2Plasticity(E=2.0, nu=0.3, yield_stress=math.nan), "yield_stress must be >= 0"),
    (lambda: J2Plasticity(E=2.0, nu=0.3, yield_stress=1.0, isotropic_hardening=-1.0),
     "isotropic_hardening must be >= 0"),
    (lambda: J2Plasticity(E=2.0, nu=0.3, yield_stress=1.0, kinematic_hardening=-0.1),
     "kinematic_hardening must be >= 0"),
    (lambda: J2Plasticity(E=2.0, nu=0.3, yield_stress=1.0, rate="green-naghdi"), "rate must be"),
    (lambda: Viscoelastic(E=0.0, nu=0.3, weights=[0.5], times=[1.0]), "E must be > 0"),
    (lambda: Viscoelastic(E=1.0, nu=0.6, weights=[0.5], times=[1.0]), "nu must lie in"),
    (lambda: Viscoelastic(E=1.0, nu=0.3, weights=[0.5], times=[0.0]), r"times\[0\] \(relaxation time\) must be > 0"),
    (lambda: Viscoelastic(E=1.0, nu=0.3, weights=[0.5, 0.1], times=[1.0, -2.0]), r"times\[1\]"),
    (lambda: Viscoelastic(E=1.0, nu=0.3, weights=[0.5, 0.5], times=[1.0, 2.0]), "weights must sum below 1"),
    (lambda: Viscoelastic(E=1.0, nu=0.3, weights=[1.2, -0.4], times=[1.0, 2.0]), r"weights\[1\] must be >= 0"),
    (lambda: Viscoelastic(E=1.0, nu=0.3, weights=[0.5], times=[1.0, 2.0]), "one relaxation time per weight"),
    (lambda: Viscoelastic(E=1.0, nu=0.3, weights=[], times=[]), "at least one Prony term"),
])
def test_bad_parameters_raise_naming_the_parameter(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_prony_terms_given_as_text_are_a_type_error():
    with pytest.raises(TypeError, match=r"weights \(a sequence of numbers\) must hold real numbers"):
        Viscoelastic(E=1.0, nu=0.3, weights=["a"], times=[1.0])


def test_internal_variable_counts():
    assert Hypoelastic(E=1.0).n_internal == 0
    assert J2Plasticity(E=1.0, nu=0.0, yield_stress=1.0).n_internal == 8
    for k in (1, 3, 5):
        mat = Viscoelastic(E=1.0, nu=0.0, weights=[0.1] * k, times=[1.0] * k)
        assert mat.n_internal == 6 * k
        assert mat.initial_internal(4).shape == (4, 6 * k)
    # the number of terms is a specialisation key: different update functions per count
    from warpmpm import get_precision
    P = get_precision("float64")
    u1 = Viscoelastic(E=1.0, nu=0.0, weights=[0.1], times=[1.0]).kernel(P).update
    u3 = Viscoelastic(E=1.0, nu=0.0, weights=[0.1] * 3, times=[1.0, 2.0, 3.0]).kernel(P).update
    u3b = Viscoelastic(E=2.0, nu=0.1, weights=[0.2] * 3, times=[4.0, 5.0, 6.0]).kernel(P).update
    assert u1 is not u3 and u3 is u3b


def test_stress_voigt_order():
    s = np.arange(9.0).reshape(3, 3)
    s = s + s.T
    assert np.array_equal(stress_voigt(s), [s[0, 0], s[1, 1], s[2, 2], s[1, 2], s[0, 2], s[0, 1]])


def test_a_parameter_beyond_float32s_range_is_refused_at_set_up():
    # finite in float64, E = 1e39 is inf in float32: every stress would be NaN from the first step
    import warpmpm as mpm

    grid = mpm.Grid(1.0, (4, 4, 4))
    body = mpm.Body(mpm.Box((1, 1, 1), (2, 2, 2)), Hypoelastic(E=1e39, nu=0.3), density=1e30, name="stiff")
    with pytest.raises(ValueError, match=r"Hypoelastic of body 'stiff': parameter 'lam' .* inf in float32.*float64"):
        mpm.Simulation(grid, [body], mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float32"), device="cpu"))
    mpm.Simulation(grid, [body], mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64"), device="cpu"))


def test_a_float64_field_of_a_float32_runs_parameters_keeps_its_range():
    # only the fields of the run's scalar type are held in it: a wp.float64 field is not refused
    import warp as wp

    import warpmpm as mpm
    from warpmpm.material import checked_kernel

    @wp.struct
    class WideParams:
        lam: wp.float32
        mu: wp.float32
        big: wp.float64

    class Wide(Hypoelastic):
        def kernel(self, precision):
            mk = super().kernel(precision)
            p = WideParams()
            p.lam, p.mu, p.big = mk.params.lam, mk.params.mu, 1e50
            return mpm.MaterialKernel(params=p, update=mk.update)

    assert checked_kernel(Wide(E=1.0, nu=0.3), mpm.get_precision("float32")).params.big == 1e50
