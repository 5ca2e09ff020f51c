"""Finite-strain and geomaterial models at a single point and in a spinning body: Neo-Hookean
(closed-form uniaxial stretch, objectivity, tangent against central differences, stored energy
against the stress work, a spinning cube) and Drucker-Prager (triaxial compression against the
closed-form strength of each cone, returns onto the yield surface, consistent tangents of the
cone, cap, corner and apex returns, dissipation ≥ 0, parameter checks). Point tests run through
:class:`materials.driver.PointDriver`, which calls ``update`` exactly as the solver does."""

import math

import numpy as np
import pytest

from materials import DruckerPrager, NeoHookean
from materials.driver import PointDriver
from test_materials import random_skew, random_sym

E, NU = 200.0, 0.3
LAM, MU = E * NU / ((1 + NU) * (1 - 2 * NU)), E / (2 * (1 + NU))
KAPPA = LAM + 2 * MU / 3


def rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / max(np.max(np.abs(b)), 1e-300))




def invariants(s):
    return np.array([np.trace(s), 0.5 * (np.trace(s) ** 2 - np.trace(s @ s)), np.linalg.det(s)])


def rotation(axis, theta):
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(theta) * K + (1 - math.cos(theta)) * K @ K


def increment_for_ratio(r, f_update):
    """The velocity-gradient increment g whose update factor is the stretch ratio r."""
    return 2 * (r - 1) / (r + 1) if f_update == "midpoint" else r - 1


# --- Neo-Hookean ----------------------------------------------------------------------------

@pytest.mark.parametrize("f_update", ["midpoint", "explicit"])
def test_neo_hookean_uniaxial_stretch_to_two_matches_closed_form(f_update):
    """F = diag(λ, 1, 1) up to λ = 2 in uneven steps: σ11 = μ(λ² − 1)/λ + λ_L ln λ / λ,
    σ22 = σ33 = λ_L ln λ / λ, no shear, F carried exactly (as H = F − I)."""
    mat = NeoHookean(E=E, nu=NU, f_update=f_update)
    stretch = 1 + np.sort(np.concatenate([[0.0, 1.0], np.random.default_rng(2).uniform(0, 1, 38)]))
    g = increment_for_ratio(stretch[1:] / stretch[:-1], f_update)
    deps = np.zeros((len(g), 3, 3))
    deps[:, 0, 0] = g
    out = PointDriver(mat).run(deps)
    s = stretch[1:]
    s11 = MU * (s**2 - 1) / s + LAM * np.log(s) / s
    s22 = LAM * np.log(s) / s
    err = max(rel(out.sigma[:, 0, 0], s11), rel(out.sigma[:, 1, 1], s22), rel(out.sigma[:, 2, 2], s22))
    print(f"Neo-Hookean uniaxial stretch to 2 ({f_update}): max relative stress error {err:.1e}")
    assert err < 1e-10
    assert np.max(np.abs(out.sigma[:, [0, 0, 1], [1, 2, 2]])) < 1e-12 * MU
    assert out.q[-1] == pytest.approx([1, 0, 0, 0, 0, 0, 0, 0, 0], abs=1e-14)
    assert np.all(out.dissipation == 0)
    # small strain: the Lamé moduli of the hypoelastic model
    assert out.L[0, 0, 0] == pytest.approx(LAM + 2 * MU, rel=0.1)
    assert mat.stress(out.q[-1:])[0] == pytest.approx(out.sigma[-1], rel=1e-13, abs=1e-13 * MU)


def prestretched():
    """A deformation gradient with stretch, shear and a 20 % volume change."""
    F = np.array([[1.5, 0.3, 0.1], [0.05, 0.8, -0.2], [0.0, 0.1, 1.0]])
    return F, NeoHookean(E=E, nu=NU).stress(NeoHookean.internal_of(F).reshape(1, 9))[0]


def test_neo_hookean_rigid_rotation_keeps_invariants():
    """A pre-stretched point spun rigidly (Δε = 0, ΔW = Ω Δt) one turn about an oblique axis in
    300 steps: the midpoint F update turns the stress as σ¹ = R σ⁰ Rᵀ (each step by
    2 atan(ωΔt/2)) with its principal stresses (hence invariants) to round-off; the explicit (I + ΔW) F update does not
    (det(I + ΔW) = 1 + ω²Δt² per step)."""
    F0, s0 = prestretched()
    steps, axis = 300, np.array([1.0, 2.0, 2.0]) / 3.0
    wdt = 2 * math.pi / steps
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    dspin = np.broadcast_to(wdt * K, (steps, 3, 3))
    drift = {}
    for f_update in ("midpoint", "explicit"):
        out = PointDriver(NeoHookean(E=E, nu=NU, f_update=f_update)).run(np.zeros((steps, 3, 3)), dspin=dspin,
                                                                          q0=NeoHookean.internal_of(F0))
        eig0 = np.linalg.eigvalsh(s0)
        drift[f_update] = np.max(np.abs(np.linalg.eigvalsh(out.sigma) - eig0)) / np.max(np.abs(eig0))
        if f_update == "midpoint":
            R = rotation(axis, steps * 2 * math.atan(0.5 * wdt))
            turned = np.max(np.abs(out.sigma[-1] - R @ s0 @ R.T)) / np.max(np.abs(s0))
    print(f"rigid turn: principal-stress drift midpoint {drift['midpoint']:.1e}, explicit {drift['explicit']:.1e}; "
          f"|σ − RσRᵀ| {turned:.1e}")
    assert drift["midpoint"] < 1e-12 and turned < 1e-12
    assert drift["explicit"] > 1e-2


NH_TANGENT_STATES = {
    # name: (F⁰, increment scale, spin scale)
    "reference": (np.eye(3), 1e-3, 0.0),
    "stretched": (np.diag([2.0, 0.9, 0.95]), 2e-2, 0.05),
    "sheared-compressed": (np.array([[0.8, 0.4, 0.0], [0.0, 0.85, 0.1], [0.05, 0.0, 0.9]]), 2e-2, 0.05),
    "large-step": (prestretched()[0], 0.2, 0.2),
}


@pytest.mark.parametrize("f_update", ["midpoint", "explicit"])
@pytest.mark.parametrize("state", list(NH_TANGENT_STATES))
def test_neo_hookean_tangent_matches_central_differences(state, f_update):
    """L is the exact derivative of the update: central differences with h = 1e-6 agree to
    O(h²) truncation + O(ε_machine/h) round-off ~ 1e-9 relative; 1e-7 leaves margin, while any
    missing term (the geometric σ terms, the spin in the midpoint factor, the −σ⊗I of the
    volume change) is O(|σ|/|L|) ≳ 1e-3 here."""
    F0, scale, spin = NH_TANGENT_STATES[state]
    rng = np.random.default_rng(5)
    drv = PointDriver(NeoHookean(E=E, nu=NU, f_update=f_update))
    deps, dspin = random_sym(rng, scale), random_skew(rng, spin)
    L, L_fd = drv.tangent_fd(np.zeros((3, 3)), deps, dspin=dspin, q0=NeoHookean.internal_of(F0), h=1e-6)
    err = np.max(np.abs(L - L_fd)) / np.max(np.abs(L))
    print(f"Neo-Hookean {state} ({f_update}): max|L - L_fd| / max|L| = {err:.1e}")
    assert err < 1e-7, err
    if state == "reference":
        C = np.zeros((6, 6))
        C[:3, :3] = LAM
        C[range(3), range(3)] += 2 * MU
        C[range(3, 6), range(3, 6)] = MU
        assert np.max(np.abs(L - C)) < 2e-2 * np.max(C)  # small strain: the Lamé tangent
    else:
        assert np.max(np.abs(L - L.T)) > 1e-3 * np.max(np.abs(L))  # the −σ⊗I term: not symmetric


def test_neo_hookean_stored_energy_is_the_stress_work():
    """Along a constant velocity gradient (stretch, shear and spin to J ≈ 1.5): W(F¹) − W(F⁰),
    per reference volume, equals the trapezoid sum Σ ½(J⁰σ⁰ + J¹σ¹):Δε of the Kirchhoff stress
    work, with a gap that falls as the step squared (midpoint F update, second order)."""
    mat = NeoHookean(E=E, nu=NU)
    rng = np.random.default_rng(9)
    ell = np.diag([0.5, -0.1, 0.2]) + random_sym(rng, 0.2) + random_skew(rng, 1.0)
    gaps = []
    for m in (100, 200):
        G = ell / m
        deps = np.broadcast_to(0.5 * (G + G.T), (m, 3, 3))
        out = PointDriver(mat).run(deps, dspin=np.broadcast_to(0.5 * (G - G.T), (m, 3, 3)))
        J = np.linalg.det(np.eye(3) + out.q.reshape(m, 3, 3))
        tau = np.concatenate([np.zeros((1, 3, 3)), J[:, None, None] * out.sigma])
        work = np.sum(0.5 * (tau[:-1] + tau[1:]) * deps)
        dW = mat.stored_energy(out.q[-1:])[0]
        gaps.append(abs(work - dW) / dW)
        assert mat.strain_energy_density(out.sigma[-1:], out.q[-1:])[0] == pytest.approx(dW / J[-1], rel=1e-14)
    print(f"|work - ΔW| / ΔW: {gaps[0]:.1e} (100 steps), {gaps[1]:.1e} (200 steps), J_end = {J[-1]:.3f}")
    assert J[-1] > 1.3 and gaps[0] < 1e-3 and 3.5 < gaps[0] / gaps[1] < 4.5, gaps


def _spinning_cube(material, turns=2, cells=4):
    """A free cube of edge 1 (``cells`` cells an edge, 2³ particles a cell, ρ = 1) spun at
    ω = 2π about the vertical axis, stress-free at the start, as in
    :func:`warpmpm.scenes.hard_cases.spinning_cube_scene` but of any material. Returns the
    largest von Mises stress of each turn over ρω²R²/2, the final particles, the final
    internal variables and the ledger's total energy over the initial one."""
    import warpmpm as mpm

    side, omega = 1.0, 2 * math.pi
    dx = side / cells
    half = math.ceil(1.3 * side / math.sqrt(2) / dx) + 1
    nz = cells + 4
    grid = mpm.Grid(cell_size=dx, cells=(2 * half, 2 * half, nz))
    centre = np.array([half * dx, half * dx, 0.5 * nz * dx])

    def velocity(x):
        r = x - centre
        return np.c_[-omega * r[:, 1], omega * r[:, 0], np.zeros(len(x))]

    body = mpm.Body(mpm.Box(tuple(centre - side / 2), tuple(centre + side / 2)), material, density=1.0, ppc=2,
                    velocity=velocity, name="cube")
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="MUSL", cfl=0.5, precision="float64"),
                              run=mpm.RunConfig(energy=True, check_interval=200), device="cpu")
    sim = mpm.Simulation(grid, [body], config)
    scale = omega**2 * side**2 / 2
    peaks = []
    for turn in range(1, turns + 1):
        worst, end = 0.0, round(turn / sim.dt)
        while sim.steps < end:
            sim.run(min(100, end - sim.steps))
            s = sim.particles()["stress"]
            dev = s - np.trace(s, axis1=1, axis2=2)[:, None, None] * np.eye(3) / 3
            worst = max(worst, float(np.max(np.sqrt(1.5 * np.sum(dev * dev, axis=(1, 2))))))
        peaks.append(worst / scale)
    energy = sim.ledger.terms()["total"] / sim.ledger.energy_initial
    return peaks, sim.particles(), sim.internal(0), energy


def test_spinning_neo_hookean_cube_keeps_its_stress_invariants():
    """A free Neo-Hookean cube (E = 10⁴, ν = 0.3) spun at ω = 2π for two turns in a full MPM run
    (MUSL, float64, 4 cells an edge): no blow-up; every particle's stress is σ(F) of its own F;
    the stress invariants stay at the centrifugal scale — the largest von Mises stress of each
    turn within 40 ρω²R²/2 and not growing from turn 1 to turn 2, as for the Jaumann
    hypoelastic cube of the same scene (within a factor 2 of its peaks: at these small
    strains the two models agree; the spin itself creates no stress in either) — and the
    ledger's total energy stays within 15 % (the linear hats' surface error brakes the spin,
    see tests/test_hard_cases.py)."""
    from materials import Hypoelastic

    mat = NeoHookean(E=1e4, nu=0.3)
    peaks, p, q, energy = _spinning_cube(mat)
    ref, *_ = _spinning_cube(Hypoelastic(E=1e4, nu=0.3, rate="jaumann"))
    s = p["stress"]
    print(f"spinning cube: peak von Mises / (ρω²R²/2) per turn Neo-Hookean {np.round(peaks, 2)}, hypoelastic "
          f"{np.round(ref, 2)}; max|J − 1| = {np.max(np.abs(np.linalg.det(np.eye(3) + q.reshape(-1, 3, 3)) - 1)):.1e}; "
          f"energy error {np.max(np.abs(energy - 1)):.1e}")
    assert np.all(np.isfinite(s))
    assert np.max(np.abs(mat.stress(q) - s)) < 1e-9 * np.max(np.abs(s))
    assert max(peaks) < 40 and peaks[1] < 1.5 * peaks[0]
    assert all(0.5 < a / b < 2 for a, b in zip(peaks, ref))
    assert np.all(np.isfinite(energy)) and np.max(np.abs(energy - 1)) < 0.15


def test_neo_hookean_interface_and_bad_parameters():
    mat = NeoHookean(E=np.float32(2.0), nu=np.float64(0.25))
    assert mat.n_internal == 9 and len(mat.internal_names) == 9 and mat.internal_names[1] == "H_xy"
    assert np.array_equal(mat.initial_internal(3), np.zeros((3, 9)))  # H = F − I = 0
    F = np.arange(18.0).reshape(2, 3, 3)
    assert np.array_equal(NeoHookean.internal_of(F), (F - np.eye(3)).reshape(2, 9))
    assert NeoHookean.internal_of(np.eye(3)).shape == (9,)
    lam, mu = mat.lame
    assert mat.wave_speed(1.0) > math.sqrt(lam + 2 * mu)  # stiffer in compression: the bound covers J = 0.5
    assert NeoHookean(E=2.0, nu=0.25, stable_down_to=1.0).wave_speed(4.0) == pytest.approx(math.sqrt((lam + 2 * mu) / 4))
    for make, err, match in [
        (lambda: NeoHookean(E=0.0, nu=0.3), ValueError, "E must be > 0"),
        (lambda: NeoHookean(E=1.0, nu=0.5), ValueError, "nu must lie in"),
        (lambda: NeoHookean(E=True, nu=0.3), TypeError, "E must be a real number"),
        (lambda: NeoHookean(E="1", nu=0.3), TypeError, "E must be a real number"),
        (lambda: NeoHookean(E=1.0, nu=0.3, f_update="implicit"), ValueError, "f_update must be"),
        (lambda: NeoHookean(E=1.0, nu=0.3, stable_down_to=0.0), ValueError, "stable_down_to"),
    ]:
        with pytest.raises(err, match=match):
            make()


# --- Drucker-Prager -------------------------------------------------------------------------

DP = dict(E=E, nu=NU, friction_angle=30.0, cohesion=0.5)


def triaxial(mat, confining, axial_steps=40, de=-1e-3):
    """Isotropic compression to ``confining`` (> 0), then axial compression Δε11 = ``de`` per
    step with σ22 = σ33 = −confining held by Newton iterations on the lateral strains, using
    the material's tangent L. Returns the stresses and the dissipation of each axial step."""
    drv = PointDriver(mat)
    out = drv.run(np.eye(3)[None] * (-confining / (3 * KAPPA)))
    s, q = out.sigma[-1], out.q[-1]
    sig, diss, iters = [], [], []
    for _ in range(axial_steps):
        d = np.zeros((3, 3))
        d[0, 0] = de
        for it in range(30):
            r = drv.run(d[None], sigma0=s, q0=q)
            res = r.sigma[0][[1, 2], [1, 2]] + confining
            if np.max(np.abs(res)) < 1e-14 * confining:
                break
            d[[1, 2], [1, 2]] -= np.linalg.solve(r.L[0][1:3, 1:3], res)
        s, q = r.sigma[0], r.q[0]
        sig.append(s)
        diss.append(r.dissipation[0])
        iters.append(it)
    return np.array(sig), np.array(diss), q, max(iters)


@pytest.mark.parametrize("cone, psi", [("outer", 0.0), ("outer", 30.0), ("inner", 10.0), ("plane_strain", 20.0)])
def test_drucker_prager_triaxial_compression_strength(cone, psi):
    """The deviatoric stress levels off at (η σ_r + ξc)/(1/√3 − η/3); for the outer cone that
    is Mohr-Coulomb's 2(σ_r sin φ + c cos φ)/(1 − sin φ). Newton with the consistent tangent
    converges in a few iterations per step."""
    mat = DruckerPrager(**DP, dilatancy_angle=psi, cone=cone)
    sr = 2.0
    sig, diss, q, iters = triaxial(mat, sr)
    dev = -(sig[:, 0, 0] - sig[:, 1, 1])
    exact = mat.triaxial_compression_strength(sr)
    if cone == "outer":
        phi = math.radians(30.0)
        assert exact == pytest.approx(2 * (sr * math.sin(phi) + 0.5 * math.cos(phi)) / (1 - math.sin(phi)), rel=1e-14)
    err = abs(dev[-1] - exact) / exact
    print(f"triaxial {cone} cone, psi={psi}: q = {dev[-1]:.12f}, closed form {exact:.12f}, rel. error {err:.1e}, "
          f"at most {iters} Newton iterations")
    assert err < 1e-8
    assert np.all(dev <= exact * (1 + 1e-12))  # never above the strength
    assert np.all(diss >= 0) and diss[-1] > 0
    # plastic volume change at the dilatancy the flow potential prescribes: Δεᵖ_v/Δᾱ = √3 η̄
    eta_bar = mat.coefficients[2]
    if psi > 0:
        assert q[1] / q[0] == pytest.approx(math.sqrt(3) * eta_bar, rel=0.02)
    else:
        assert abs(q[1]) < 1e-14
    assert iters <= 4


def region_states(mat, rng, n, kind):
    """Start stresses on or inside the yield surface and increments that drive the trial into
    the region ``kind`` of the return map (cone, cap, corner)."""
    out = []
    eta, xi, eta_bar = mat.coefficients
    pt, kt = mat.cutoff, mat.cohesion * xi - eta * mat.cutoff
    while len(out) < n:
        s0 = random_sym(rng, 0.3)
        s0 -= (np.trace(s0) / 3 + rng.uniform(0.5, 2.0)) * np.eye(3)  # compressed
        if mat.yield_function(s0) > 0:
            continue
        deps = random_sym(rng, 0.02)
        if kind == "cap":
            deps = 0.2 * deps + np.eye(3) * rng.uniform(0.005, 0.02)
        elif kind == "corner":
            deps = deps + np.eye(3) * rng.uniform(0.01, 0.03)
        trial = s0 + LAM * np.trace(deps) * np.eye(3) + 2 * MU * deps
        p = np.trace(trial) / 3
        s = trial - p * np.eye(3)
        qb = math.sqrt(0.5 * np.sum(s * s))
        f = qb + eta * p - xi * mat.cohesion
        cone = f > 0 and qb - MU * f / (MU + KAPPA * eta * eta_bar) >= 0 and \
            p - KAPPA * eta_bar * f / (MU + KAPPA * eta * eta_bar) <= pt
        region = "cone" if cone else ("cap" if p > pt and qb <= kt else ("corner" if p > pt or f > 0 else "elastic"))
        if region == kind:
            out.append((s0, deps))
    return out


DP_CUTOFF = dict(DP, dilatancy_angle=10.0, tension_cutoff=0.3)


@pytest.mark.parametrize("kind", ["cone", "cap", "corner"])
def test_drucker_prager_return_lands_on_the_yield_surface(kind):
    """Random plastic increments of each region: the stress ends on the active surface(s) to
    round-off, the plastic strain is C⁻¹:(σᵗ − σ¹) with the flow direction of that surface, and
    the dissipation σ¹:Δεᵖ is ≥ 0 and booked."""
    mat = DruckerPrager(**DP_CUTOFF)
    rng = np.random.default_rng(21)
    cases = region_states(mat, rng, 20, kind)
    s0 = np.array([c[0] for c in cases])
    deps = np.array([c[1] for c in cases])[:, None]
    out = PointDriver(mat).run(deps, sigma0=s0)
    s1 = out.sigma[:, 0]
    f = mat.yield_function(s1)
    p1 = np.trace(s1, axis1=1, axis2=2) / 3
    scale = mat.cohesion
    assert np.all(f < 1e-12 * scale)
    if kind in ("cone", "corner"):
        assert np.max(np.abs(f)) < 1e-12 * scale
    if kind in ("cap", "corner"):
        assert np.max(np.abs(p1 - mat.cutoff)) < 1e-13 * scale
    else:
        assert np.all(p1 < mat.cutoff)
    if kind == "cone":
        # plastic strain along the flow potential's gradient s/(2q̄) + η̄/3 I
        trial = s0 + LAM * np.trace(deps[:, 0], axis1=1, axis2=2)[:, None, None] * np.eye(3) + 2 * MU * deps[:, 0]
        dsig = trial - s1
        dp = np.trace(dsig, axis1=1, axis2=2) / 3
        dev_p = (dsig - dp[:, None, None] * np.eye(3)) / (2 * MU)
        dev1 = s1 - p1[:, None, None] * np.eye(3)
        qb1 = np.sqrt(0.5 * np.sum(dev1 * dev1, axis=(1, 2)))
        dgamma = np.sqrt(2 * np.sum(dev_p * dev_p, axis=(1, 2)))
        assert np.allclose(dev_p, dgamma[:, None, None] * dev1 / (2 * qb1[:, None, None]), rtol=0, atol=1e-12)
        assert np.allclose(dp / KAPPA, dgamma * mat.coefficients[2], rtol=1e-10, atol=1e-15)
    assert np.all(out.dissipation > 0)
    assert np.allclose(out.q[:, 0, 2], out.dissipation[:, 0], rtol=1e-14, atol=0)


DP_TANGENT_CASES = {
    # name: (material parameters, region)
    "cone-associated": (dict(DP, dilatancy_angle=30.0), "cone"),
    "cone-non-associated": (dict(DP, dilatancy_angle=5.0), "cone"),
    "cone-plane-strain-cohesionless": (dict(DP, cohesion=0.0, dilatancy_angle=0.0, cone="plane_strain"), "cone"),
    "cap": (DP_CUTOFF, "cap"),
    "corner": (DP_CUTOFF, "corner"),
    "apex": (dict(DP, dilatancy_angle=10.0), "corner"),
    "cone-jaumann": (dict(DP, dilatancy_angle=10.0, rate="jaumann"), "cone"),
}


@pytest.mark.parametrize("case", list(DP_TANGENT_CASES))
def test_drucker_prager_consistent_tangent_matches_central_differences(case):
    """L of each return against central differences (h = 1e-7 of a strain ~1e-2): the returns
    are smooth inside a region, so the difference is truncation O(h²) + round-off
    O(ε |σ|/h) ~ 1e-9 of |L|; 1e-6 allows for it. States too close to a region boundary (where
    the stencil straddles two returns) are skipped by requiring every perturbed increment to be
    in the same region (they are drawn well inside)."""
    params, kind = DP_TANGENT_CASES[case]
    mat = DruckerPrager(**params)
    rng = np.random.default_rng(31)
    drv = PointDriver(mat)
    worst = 0.0
    for s0, deps in region_states(mat, rng, 4, kind):
        spin = random_skew(rng, 0.05) if mat.rate == "jaumann" else None
        L, L_fd = drv.tangent_fd(s0, deps, dspin=spin, q0=np.zeros(3), h=1e-7)
        res = drv.run(deps[None], dspin=None if spin is None else spin[None], sigma0=s0)
        assert res.dissipation[0] > 0 or (mat.cohesion == 0 and kind == "cone" and mat.dilatancy_angle == 30)
        scale = max(np.max(np.abs(L)), MU)
        worst = max(worst, np.max(np.abs(L - L_fd)) / scale)
        if case == "apex":
            assert np.max(np.abs(L)) == 0.0
        elif kind == "cone":
            C = np.zeros((6, 6))
            C[:3, :3] = LAM
            C[range(3), range(3)] += 2 * MU
            C[range(3, 6), range(3, 6)] = MU
            assert np.max(np.abs(L - C)) > 1e-2 * np.max(C)
            asym = np.max(np.abs(L - L.T)) / np.max(np.abs(L))
            assert (asym < 1e-13) == (mat.dilatancy_angle == mat.friction_angle), asym
    print(f"Drucker-Prager {case}: max|L - L_fd| / max(|L|, mu) = {worst:.1e}")
    assert worst < 1e-6, worst


@pytest.mark.parametrize("params", [dict(DP, dilatancy_angle=0.0), dict(DP_CUTOFF), dict(DP, dilatancy_angle=30.0),
                                    dict(DP, cohesion=0.0, dilatancy_angle=15.0, cone="plane_strain")],
                         ids=["psi0", "cutoff", "associated", "cohesionless"])
def test_drucker_prager_dissipation_nonnegative_and_closes_the_energy(params):
    """Random cyclic paths from a confined state: every increment dissipates ≥ 0; the booked
    dissipation is σ¹:Δεᵖ with Δεᵖ = Δε − C⁻¹:Δσ (to round-off, step by step); and the stress
    work (trapezoid, as the ledger counts it) = elastic energy ½σ:C⁻¹:σ + dissipation up to
    Σ ½(σ⁰ − σ¹):Δεᵖ, which falls with the step: as Δt² with associated flow (the stress slides
    along the cone, normal to Δεᵖ), as Δt otherwise (slower still for the cohesionless
    material, whose paths pass through the apex, where the stress jumps to zero)."""
    mat = DruckerPrager(**params)
    rng = np.random.default_rng(41)
    n_paths = 6
    amps = [random_sym(rng, 1e-2) for _ in range(2 * n_paths)]
    s0 = -1.0 * np.eye(3)
    eye = np.eye(3)

    def compliance(s):
        p = np.trace(s, axis1=-2, axis2=-1) / 3
        return (s - p[..., None, None] * eye) / (2 * MU) + (p / (3 * KAPPA))[..., None, None] * eye

    def elastic_energy(s):
        return 0.5 * np.sum(s * compliance(s), axis=(-2, -1))

    gaps = []
    for m in (400, 800):
        t = np.linspace(0, 4 * np.pi, m + 1)
        eps = np.stack([np.sin(t)[:, None, None] * a + (1 - np.cos(1.7 * t))[:, None, None] * b
                        for a, b in zip(amps[:n_paths], amps[n_paths:])])
        deps = np.diff(eps, axis=1)
        out = PointDriver(mat).run(deps, sigma0=s0)
        assert np.all(out.dissipation >= 0)
        s_prev = np.concatenate([np.broadcast_to(s0, (n_paths, 1, 3, 3)), out.sigma[:, :-1]], axis=1)
        deps_p = deps - compliance(out.sigma - s_prev)
        scale = np.max(np.abs(out.sigma)) * np.max(np.abs(deps))
        assert np.max(np.abs(np.sum(out.sigma * deps_p, axis=(2, 3)) - out.dissipation)) < 1e-11 * scale
        work = np.sum(0.5 * (s_prev + out.sigma) * deps, axis=(1, 2, 3))
        d = out.dissipation.sum(axis=1)
        assert np.all(d > 0)  # every path yields
        assert np.allclose(out.q[:, -1, 2], d, rtol=1e-12)
        gaps.append(np.max(np.abs(work - (elastic_energy(out.sigma[:, -1]) - elastic_energy(s0)) - d) / d))
    order = math.log2(gaps[0] / gaps[1])
    print(f"Drucker-Prager {params.get('dilatancy_angle')}: |work - dpsi - D| / D = {gaps[0]:.1e} (400 steps), "
          f"{gaps[1]:.1e} (800 steps), order {order:.2f}")
    associated = mat.dilatancy_angle == mat.friction_angle
    assert gaps[0] < 5e-2 and order > (1.6 if associated else 0.8 if mat.cohesion > 0 else 0.2), gaps


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["extension", "compression"])
def test_drucker_prager_without_friction_or_cohesion_carries_the_mean_stress_only(sign):
    """φ = 0, c = 0: a cylinder of zero radius (no shear strength), and no apex. Every return
    lands on its axis, σ = p I with p = κ tr ε, finite at every step (the round-off of the
    radial return, q̄ = q̄ᵗ − μΔγ ≈ −1e-16, must not reach a corner at p_t = inf)."""
    mat = DruckerPrager(E=E, nu=NU, friction_angle=0.0, cohesion=0.0)
    deps = np.repeat(sign * np.diag([1e-2, 0.0, 0.0])[None], 50, axis=0)
    deps = deps + random_sym(np.random.default_rng(7), 1e-3)[None]
    out = PointDriver(mat).run(deps)
    assert np.all(np.isfinite(out.sigma)) and np.all(np.isfinite(out.L)) and np.all(np.isfinite(out.q))
    p = KAPPA * np.cumsum(np.trace(deps, axis1=1, axis2=2))
    np.testing.assert_allclose(out.sigma, p[:, None, None] * np.eye(3), rtol=0, atol=1e-12 * np.max(np.abs(p)))
    assert np.all(out.dissipation >= 0)


def test_drucker_prager_jaumann_rigid_rotation_keeps_invariants():
    rng = np.random.default_rng(3)
    s0 = random_sym(rng, 0.2) - np.eye(3)
    mat = DruckerPrager(**DP, rate="jaumann")
    assert mat.yield_function(s0) < 0
    steps = 400
    dspin = np.zeros((steps, 3, 3))
    dspin[:, 1, 0], dspin[:, 0, 1] = math.pi / steps, -math.pi / steps
    out = PointDriver(mat).run(np.zeros((steps, 3, 3)), dspin=dspin, sigma0=s0)
    drift = max(np.max(np.abs(invariants(s) - invariants(s0)) / np.abs(invariants(s0))) for s in out.sigma)
    assert drift < 1e-12 and np.all(out.dissipation == 0)


@pytest.mark.parametrize("change, err, match", [
    (dict(friction_angle=90.0), ValueError, r"friction_angle must lie in \[0, 90\)"),
    (dict(friction_angle=-1.0), ValueError, "friction_angle must lie in"),
    (dict(friction_angle=math.nan), ValueError, "friction_angle must lie in"),
    (dict(dilatancy_angle=-5.0), ValueError, "dilatancy_angle must lie in"),
    (dict(dilatancy_angle=35.0), ValueError, "dilatancy_angle must not exceed friction_angle"),
    (dict(cohesion=-0.1), ValueError, "cohesion must be >= 0"),
    (dict(cohesion=math.inf), ValueError, "cohesion must be >= 0 and finite"),
    (dict(tension_cutoff=-1.0), ValueError, "tension_cutoff must be >= 0"),
    (dict(tension_cutoff=10.0), ValueError, "tension_cutoff must not exceed the cone's apex"),
    (dict(E=-1.0), ValueError, "E must be > 0"),
    (dict(nu=0.5), ValueError, "nu must lie in"),
    (dict(cone="circumscribed"), ValueError, "cone must be"),
    (dict(rate="truesdell"), ValueError, "rate must be"),
    (dict(friction_angle=True), TypeError, "friction_angle .* must be a real number"),
    (dict(dilatancy_angle="10"), TypeError, "dilatancy_angle .* must be a real number"),
    (dict(cohesion=False), TypeError, "cohesion must be a real number"),
    (dict(tension_cutoff="0"), TypeError, "tension_cutoff must be a real number"),
])
def test_drucker_prager_bad_parameters_raise_naming_the_parameter(change, err, match):
    params = dict(DP, dilatancy_angle=10.0)
    params.update(change)
    with pytest.raises(err, match=match):
        DruckerPrager(**params)


def test_drucker_prager_interface():
    mat = DruckerPrager(E=np.float64(E), nu=NU, friction_angle=np.int64(30), dilatancy_angle=np.float32(5.0),
                        cohesion=0)
    assert mat.n_internal == 3 and mat.internal_names[0] == "plastic_strain"
    assert mat.apex_pressure == 0.0 and mat.cutoff == 0.0
    assert DruckerPrager(E=1.0, nu=0.0, friction_angle=0.0, cohesion=1.0).apex_pressure == math.inf
    assert mat.wave_speed(2.0) == pytest.approx(math.sqrt((LAM + 2 * MU) / 2.0))
    from warpmpm.fields import elastic_constants
    assert elastic_constants(mat) == (E, NU)  # the fields module's strain energy: ½σ:C⁻¹:σ


def _breathing_neo_hookean_block(cfl):
    """A free Neo-Hookean block (E = 100, ν = 0.3, ρ = 1) set breathing by an expanding initial
    velocity large enough to reach |J − 1| ≈ 0.1; MUSL, float64, with the ledger."""
    import warpmpm as mpm

    grid = mpm.Grid(cell_size=0.25, cells=(10, 10, 10))
    centre = np.full(3, 1.25)
    body = mpm.Body(mpm.Box(tuple(centre - 0.5), tuple(centre + 0.5)), NeoHookean(E=100.0, nu=0.3), density=1.0,
                    ppc=2, velocity=lambda x: 1.5 * (x - centre), name="block")
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(cfl=cfl, precision="float64", shape_function="ugimp"),
                              run=mpm.RunConfig(energy=True), device="cpu")
    sim = mpm.Simulation(grid, [body], config)
    sim.run(round(0.3 / sim.dt))
    return sim


def test_the_ledger_books_the_exact_neo_hookean_stored_energy():
    """The ledger's strain_exact is Σ_p V⁰_p W(F_p) of the particles' own F (to round-off), and the
    paper's strain-energy increment (Eqs. 30-31, the trapezoid rule on the stress power) follows
    it with a gap that shrinks as Δt shrinks."""
    gaps = []
    for cfl in (0.4, 0.2):
        sim = _breathing_neo_hookean_block(cfl)
        mat = sim.bodies[0].material
        q, p = sim.internal(0), sim.particles()
        exact = float(np.sum(mat.stored_energy(q) * p["mass"] / sim.bodies[0].density))
        t = sim.ledger.terms()
        assert np.max(np.abs(np.linalg.det(np.eye(3) + q.reshape(-1, 3, 3)) - 1)) > 0.05  # finite strain reached
        assert t["strain_exact"][-1] == pytest.approx(exact, rel=1e-12)
        gaps.append(float(np.max(np.abs(t["strain"] - t["strain_exact"])) / np.max(t["strain_exact"])))
    print(f"max |ΣΔSE − Σ V⁰ ΔW| / max Σ V⁰ W: {gaps[0]:.2e} (cfl 0.4), {gaps[1]:.2e} (cfl 0.2)")
    assert gaps[0] < 0.05 and gaps[1] < 0.75 * gaps[0], gaps


def _nh_wave_modulus(F, lam, mu):
    """ρ₀c² of the fastest wave at deformation gradients F (n, 3, 3): the largest eigenvalue of
    the acoustic tensor μ (n·b·n) I + (λ + μ − λ ln J) n⊗n over the directions n."""
    b_max = np.linalg.eigvalsh(F @ np.swapaxes(F, 1, 2))[:, -1]
    return np.maximum(lam + 2 * mu - lam * np.log(np.linalg.det(F)) + mu * (b_max - 1), mu * b_max)


def _acoustic_modulus(F, lam, mu, h=1e-6):
    """The same by central differences of P = ∂W/∂F: the largest eigenvalue of
    Q_ik = F_jA F_lB ∂P_iA/∂F_kB n_j n_l over the directions n (searched at random)."""
    def P(F):
        Fi = np.linalg.inv(F)
        return mu * F - mu * Fi.T + lam * np.log(np.linalg.det(F)) * Fi.T
    A = np.zeros((3, 3, 3, 3))
    for k in range(3):
        for B in range(3):
            dF = np.zeros((3, 3))
            dF[k, B] = h
            A[:, :, k, B] = (P(F + dF) - P(F - dF)) / (2 * h)
    a = np.einsum("jA,lB,iAkB->ijkl", F, F, A)
    rng = np.random.default_rng(1)

    def largest(dirs):
        dirs = dirs / np.linalg.norm(dirs, axis=1)[:, None]
        Q = np.einsum("ijkl,nj,nl->nik", a, dirs, dirs)
        top = np.linalg.eigvalsh(0.5 * (Q + np.swapaxes(Q, 1, 2)))[:, -1]
        return dirs[np.argmax(top)], float(np.max(top))

    n, best = largest(np.vstack([np.eye(3), rng.standard_normal((2000, 3))]))
    for step in np.geomspace(0.1, 1e-6, 60):  # refined about the best direction found
        n, best = largest(np.vstack([n, n + step * rng.standard_normal((50, 3))]))
    return best


STATES = {"rest": np.eye(3), "shear 1": np.array([[1.0, 1.0, 0], [0, 1, 0], [0, 0, 1]]),
          "shear 2": np.array([[1.0, 2.0, 0], [0, 1, 0], [0, 0, 1]]), "stretch 2": np.diag([2.0, 1.0, 1.0]),
          "compressed": np.eye(3) * 0.5 ** (1 / 3), "isochoric": np.diag([2.0, 2 ** -0.5, 2 ** -0.5])}


def test_the_neo_hookean_wave_modulus_is_the_fastest_wave(device):
    # the adaptive Δt reads it: it must not fall below the acoustic tensor's largest
    # eigenvalue under shear or stretch (it was λ + 2μ − 2λ ln J: 1.5 times too slow a wave in
    # simple shear γ = 2, 2 times in a uniaxial stretch to 2)
    import warp as wp

    from warpmpm.precision import get_precision

    mk = NeoHookean(E=E, nu=NU).kernel(get_precision("float64"))
    F = np.stack(list(STATES.values()))
    q = wp.array(NeoHookean.internal_of(F), dtype=wp.float64, device=device)
    out = wp.zeros(len(F), dtype=wp.float64, device=device)
    wp.launch(_modulus_kernel(mk.wave_modulus, mk.params._cls), len(F), [mk.params, q, out], device=device)
    got = out.numpy()
    for (name, f), m in zip(STATES.items(), got):
        assert m == pytest.approx(_acoustic_modulus(f, LAM, MU), rel=1e-6), name
    np.testing.assert_allclose(got, _nh_wave_modulus(F, LAM, MU), rtol=1e-12)


def _modulus_kernel(modulus, params_type):
    import warp as wp

    @wp.kernel(enable_backward=False, module="unique")
    def k(p: params_type, q: wp.array2d(dtype=wp.float64), out: wp.array(dtype=wp.float64)):
        i = wp.tid()
        out[i] = modulus(p, wp.mat33d(), q, i)

    return k


def test_the_adaptive_time_step_follows_the_neo_hookean_stiffening():
    """With adaptive Δt the next step's Δt = cfl Δx / (max_p c_p + max_p |v_p|), c_p the fastest
    wave's speed at each particle's own F (sqrt((λ + 2μ − λ ln J + μ (b_max − 1))/ρ₀)), not the
    set-up bound."""
    import warpmpm as mpm

    grid = mpm.Grid(cell_size=0.25, cells=(10, 10, 10))
    centre = np.full(3, 1.25)
    mat = NeoHookean(E=100.0, nu=0.3)
    body = mpm.Body(mpm.Box(tuple(centre - 0.5), tuple(centre + 0.5)), mat, density=2.0, ppc=2,
                    velocity=lambda x: -2.0 * (x - centre), name="block")
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(cfl=0.4, precision="float64", shape_function="ugimp",
                                                        adaptive_dt=True), device="cpu")
    sim = mpm.Simulation(grid, [body], config)
    sim.run(40)
    q, p = sim.internal(0), sim.particles()
    F = np.eye(3) + q.reshape(-1, 3, 3)
    J = np.linalg.det(F)
    lam, mu = mat.lame
    c = np.sqrt(_nh_wave_modulus(F, lam, mu) / 2.0)
    vmax = np.max(np.linalg.norm(p["v"], axis=1))
    assert J.min() < 0.95  # compressed: stiffer than at rest
    assert sim.dt == pytest.approx(0.4 * 0.25 / (c.max() + vmax), rel=1e-12)
    assert sim.dt < 0.4 * 0.25 / (np.sqrt((lam + 2 * mu) / 2.0) + vmax)


def test_a_float32_neo_hookean_keeps_small_strain_increments():
    """2000 increments of 5e-8 (below float32's 6e-8 resolution of F near I, which kept none of
    them when F itself was stored): the stored H = F − I keeps them, and the float32 stress
    agrees with the float64 one to 1e-4 relative; no AccuracyWarning."""
    import warnings

    from warpmpm import AccuracyWarning

    mat = NeoHookean(E=E, nu=NU)
    sig = {}
    for prec in ("float32", "float64"):
        with warnings.catch_warnings():
            warnings.simplefilter("error", AccuracyWarning)
            d = PointDriver(mat, precision=prec)
        deps = np.zeros((2000, 3, 3))
        deps[:, 0, 0] = 5e-8
        sig[prec] = float(d.run(deps).sigma[-1, 0, 0])
    print(f"σ11 after 2000 increments of 5e-8: float32 {sig['float32']:.7e}, float64 {sig['float64']:.7e}")
    assert sig["float64"] == pytest.approx((LAM + 2 * MU) * 1e-4, rel=1e-3)
    assert sig["float32"] == pytest.approx(sig["float64"], rel=1e-4)


def _energy_kernel(energy, params_type, scalar):
    import warp as wp

    @wp.kernel(enable_backward=False, module="unique")
    def k(p: params_type, q: wp.array2d(dtype=scalar), out: wp.array(dtype=scalar)):
        i = wp.tid()
        out[i] = energy(p, q, i)

    return k


def test_the_float32_neo_hookean_kernel_keeps_small_strain_energy_stress_and_modulus(device):
    # W(F) is of second order in the strain while its terms μ/2 (I₁ − 3) and μ ln J are of
    # first order: from F in float32 at strains ~1e-4 it was all round-off. From H, the kernel's
    # W, σ and wave modulus in float32 agree with float64 closed forms to float32 round-off
    # relative to their own size (a few 1e-7), at small strain and at finite strain alike
    import warp as wp

    from warpmpm.precision import get_precision

    rng = np.random.default_rng(3)
    H = np.concatenate([1e-4 * rng.standard_normal((20, 3, 3)), 1e-6 * rng.standard_normal((20, 3, 3)),
                        0.3 * rng.standard_normal((5, 3, 3))])
    H[0] = 1e-4 * np.eye(3)  # pure dilation: the volumetric terms alone
    q = NeoHookean.internal_of(np.eye(3) + H).astype(np.float32)
    mat = NeoHookean(E=E, nu=NU)
    mk = mat.kernel(get_precision("float32"))
    qa = wp.array(q, dtype=wp.float32, device=device)
    out = wp.zeros(len(q), dtype=wp.float32, device=device)
    wp.launch(_energy_kernel(mk.stored_energy, mk.params._cls, wp.float32), len(q), [mk.params, qa, out], device=device)
    want = mat.stored_energy(q.astype(np.float64))
    err_w = float(np.max(np.abs(out.numpy() - want) / want))
    mod = wp.zeros(len(q), dtype=wp.float32, device=device)

    @wp.kernel(enable_backward=False, module="unique")
    def modulus(p: mk.params._cls, q: wp.array2d(dtype=wp.float32), out: wp.array(dtype=wp.float32)):
        i = wp.tid()
        out[i] = mk.wave_modulus(p, wp.mat33f(), q, i)

    wp.launch(modulus, len(q), [mk.params, qa, mod], device=device)
    Fq = np.eye(3) + q.astype(np.float64).reshape(-1, 3, 3)
    err_m = float(np.max(np.abs(mod.numpy() - _nh_wave_modulus(Fq, LAM, MU)) / _nh_wave_modulus(Fq, LAM, MU)))
    # the stress: one increment of Δε = 0 from each state (the update rewrites H unchanged)
    out32 = PointDriver(mat, precision="float32").run(np.zeros((len(q), 1, 3, 3)), q0=q)
    s_want = mat.stress(q.astype(np.float64))
    scale = np.max(np.abs(s_want), axis=(1, 2))
    err_s = float(np.max(np.max(np.abs(out32.sigma[:, 0] - s_want), axis=(1, 2)) / scale))
    # the float64 kernel's W is the host's; both are the textbook formula where it does not
    # cancel (finite strain)
    mk64 = mat.kernel(get_precision("float64"))
    out64 = wp.zeros(len(q), dtype=wp.float64, device=device)
    wp.launch(_energy_kernel(mk64.stored_energy, mk64.params._cls, wp.float64), len(q),
              [mk64.params, wp.array(q.astype(np.float64), dtype=wp.float64, device=device), out64], device=device)
    err_w64 = float(np.max(np.abs(out64.numpy() - want) / want))
    J = np.linalg.det(Fq[-5:])
    textbook = 0.5 * MU * (np.sum(Fq[-5:] ** 2, axis=(1, 2)) - 3) - MU * np.log(J) + 0.5 * LAM * np.log(J) ** 2
    print(f"float32 kernel vs float64: W {err_w:.1e}, wave modulus {err_m:.1e}, σ {err_s:.1e} (relative); "
          f"float64 kernel W {err_w64:.1e}")
    assert np.all(want > 0) and np.all(J > 0)
    assert err_w < 2e-5 and err_m < 1e-6 and err_s < 2e-6, (err_w, err_m, err_s)
    assert err_w64 < 1e-14
    np.testing.assert_allclose(want[-5:], textbook, rtol=1e-13)


def _vibrating_bar(precision, device, steps=700, strain=1e-4):
    """A free Neo-Hookean bar (E = 10⁴, ν = 0.3, ρ = 1; 4 × 0.25 × 0.25, Δx = 0.125, 2³
    particles a cell, uGIMP, cfl 0.4) set vibrating in its first axial mode,
    v = v₀ cos(π x/L) e_x with v₀ = strain · sqrt(E/ρ) (strain amplitude ~ ``strain``).
    Returns the particles' velocities (n, 3) after ``steps`` steps and v₀."""
    import warpmpm as mpm

    dx, cells, E_bar = 0.125, 32, 1e4
    length, v0 = cells * dx, strain * math.sqrt(E_bar)
    lo = np.full(3, 2 * dx)
    grid = mpm.Grid(cell_size=dx, cells=(cells + 4, 6, 6))

    def velocity(x):
        return np.c_[v0 * np.cos(math.pi * (x[:, 0] - lo[0]) / length), np.zeros((len(x), 2))]

    body = mpm.Body(mpm.Box(tuple(lo), tuple(lo + [length, 2 * dx, 2 * dx])), NeoHookean(E=E_bar, nu=0.3),
                    density=1.0, ppc=2, velocity=velocity, name="bar")
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(cfl=0.4, precision=precision, shape_function="ugimp"),
                              device=device)
    sim = mpm.Simulation(grid, [body], config)
    sim.run(steps)
    return sim.particles()["v"], v0


def test_a_float32_neo_hookean_bar_vibrating_at_small_strain_follows_float64(device):
    """The bar vibrating at 1e-4 strain (increments ~4e-6 a step): after 700 steps (about 9
    periods) the float32 run's velocities agree with the float64 run's to 1 % of the amplitude
    (storing F itself, float32 lost a few per cent of each increment: 6 % errors here, 70 % at
    1e-5 strain)."""
    v64, v0 = _vibrating_bar("float64", device)
    v32, _ = _vibrating_bar("float32", device)
    err = float(np.max(np.abs(v32 - v64))) / v0
    print(f"vibrating bar at 1e-4 strain, 700 steps: max|v32 − v64| / v0 = {err:.2e}")
    assert np.max(np.abs(v64[:, 0])) > 0.5 * v0  # still vibrating
    assert err < 0.01, err
