"""Drucker-Prager elastic-perfectly plastic material: non-associated flow, apex, tension cutoff.

Small-strain rate form with a linear isotropic elastic part (E, ν), integrated by the return
mapping of de Souza Neto, Perić & Owen, *Computational Methods for Plasticity* (2008),
Section 8.3 (Boxes 8.8-8.9), extended by a tension cutoff, with the consistent (algorithmic)
tangent of each return as L.

Notation: tension positive; p = tr σ / 3 the mean stress, s = σ − p I, q̄ = √J₂ = ‖s‖/√2;
κ the bulk and μ the shear modulus.

* Yield (cone) f = q̄ + η p − ξ c ≤ 0, c the cohesion (stress);
* flow potential g = q̄ + η̄ p (non-associated for η̄ < η): Δεᵖ = Δγ (s/(2q̄) + η̄/3 I);
* tension cutoff p ≤ p_t (a cap on the mean stress, with volumetric flow Δεᵖ = Δλ I/3); by
  default p_t is the cone's apex p_a = ξc/η, i.e. no cutoff beyond the cone itself.

The cone is fitted to Mohr-Coulomb (friction angle φ, cohesion c) by ``cone``:

===============  ===========================================  ============================
``cone``         η, ξ                                         matches Mohr-Coulomb at
===============  ===========================================  ============================
``"outer"``      6 sin φ / (√3 (3 − sin φ)), 6 cos φ / (√3 (3 − sin φ))   triaxial compression
``"inner"``      6 sin φ / (√3 (3 + sin φ)), 6 cos φ / (√3 (3 + sin φ))   triaxial extension
``"plane_strain"``  3 tan φ / √(9 + 12 tan² φ), 3 / √(9 + 12 tan² φ)        plane-strain collapse
                                                                         (associated flow)
===============  ===========================================  ============================

and η̄ is η's formula with the dilatancy angle ψ in place of φ. The default ``"outer"`` cone
gives Mohr-Coulomb's strength in triaxial compression: at confining pressure σ_r (> 0,
compression) the deviatoric stress at failure is q = σ_a − σ_r = 2(σ_r sin φ + c cos φ)/(1 − sin φ);
for any cone q = (η σ_r + ξ c)/(1/√3 − η/3).

Return mapping of one increment Δε (after turning σ⁰ with the Hughes-Winget rotation of the spin
increment when ``rate="jaumann"``, as in :mod:`materials.hypoelastic`): trial σᵗ = σ⁰ + C:Δε,
its pᵗ, sᵗ, q̄ᵗ, n̂ = sᵗ/‖sᵗ‖. Elastic when f(σᵗ) ≤ 0 and pᵗ ≤ p_t. Otherwise, in the (p, q̄)
plane, exactly one of (the regions tile the plane; see the tests):

1. cone: Δγ = f(σᵗ)/(μ + κηη̄), p = pᵗ − κη̄Δγ, q̄ = q̄ᵗ − μΔγ, s = (q̄/q̄ᵗ) sᵗ — when the
   result has q̄ ≥ 0 and p ≤ p_t. Tangent (de Souza Neto Eq. 8.80 with zero hardening),
   A = 1/(μ + κηη̄), θ = 1 − μΔγ/q̄ᵗ:
   L = 2μθ 𝕀_dev − 2μ(μA − (1 − θ)) n̂⊗n̂ − √2 μκA (η n̂⊗I + η̄ I⊗n̂) + κ(1 − κηη̄A) I⊗I
   (not symmetric unless η̄ = η);
2. cap: p = p_t, s = sᵗ — when pᵗ > p_t and q̄ᵗ ≤ k_t = ξc − ηp_t. L = 2μ 𝕀_dev;
3. corner (the apex when p_t = p_a, k_t = 0): p = p_t, q̄ = k_t, s = (k_t/q̄ᵗ) sᵗ.
   L = 2μ (k_t/q̄ᵗ)(𝕀_dev − n̂⊗n̂) (zero at the apex: perfectly plastic in every direction).

Plastic strain and dissipation: Δεᵖ = C⁻¹:(σᵗ − σ¹) (dev (sᵗ − s¹)/2μ, volumetric
(pᵗ − p¹)/κ), and the dissipation density is the plastic work σ¹:Δεᵖ (perfect plasticity
stores nothing). On the cone it is Δγ (ξc + (η̄ − η) p) ≥ 0 because η̄ ≤ η and p ≤ p_a (so a
dilatancy angle above the friction angle, which could give negative dissipation, is refused);
on the cap and at the corner it is p_t Δεᵖ_v + k_t ‖Δeᵖ‖√2 ≥ 0.

Internal variables per particle, ``q[row, :]`` (``n_internal = 3``):

====  ================================================================================
0     equivalent plastic strain ᾱ = Σ √(2/3) ‖dev Δεᵖ‖ (dimensionless), "plastic_strain"
1     volumetric plastic strain Σ tr Δεᵖ (dimensionless; > 0 dilation)
2     accumulated plastic work density Σ σ¹:Δεᵖ (stress = energy/volume)
====  ================================================================================
"""


import functools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import warp as wp

from warpmpm import Material, MaterialKernel, Precision
from warpmpm.checks import real

from ._common import check_elastic, check_number, check_rate, lame, tensor_funcs

__all__ = ["DruckerPrager", "DRUCKER_PRAGER_SLOTS", "CONES", "cone_coefficients"]

#: names of the internal-variable slots of :class:`DruckerPrager`
DRUCKER_PRAGER_SLOTS = ("plastic_strain", "volumetric_plastic_strain", "plastic_work")

#: Mohr-Coulomb fits of the Drucker-Prager cone
CONES = ("outer", "inner", "plane_strain")

_SQRT2 = math.sqrt(2.0)
_SQRT_2_3 = math.sqrt(2.0 / 3.0)


def cone_coefficients(angle_deg: float, cone: str = "outer") -> tuple[float, float]:
    """(η, ξ) of the Drucker-Prager cone fitted to a Mohr-Coulomb angle (degrees); see the
    module docstring. With the dilatancy angle, η is the flow potential's η̄."""
    a = math.radians(angle_deg)
    if cone == "outer":
        d = math.sqrt(3.0) * (3.0 - math.sin(a))
        return 6.0 * math.sin(a) / d, 6.0 * math.cos(a) / d
    if cone == "inner":
        d = math.sqrt(3.0) * (3.0 + math.sin(a))
        return 6.0 * math.sin(a) / d, 6.0 * math.cos(a) / d
    if cone == "plane_strain":
        d = math.sqrt(9.0 + 12.0 * math.tan(a) ** 2)
        return 3.0 * math.tan(a) / d, 3.0 / d
    raise ValueError(f"cone must be one of {CONES}, got cone={cone!r}")


@functools.cache
def _build(precision: Precision, jaumann: bool):
    scalar, mat33, mat66 = precision.scalar, precision.mat33, precision.mat66
    T = tensor_funcs(precision)

    @wp.struct
    class DruckerPragerParams:
        lam: scalar  # first Lamé parameter λ (stress)
        mu: scalar  # shear modulus μ (stress)
        kappa: scalar  # bulk modulus κ = λ + ⅔μ (stress)
        eta: scalar  # friction coefficient η of the cone (dimensionless)
        eta_bar: scalar  # dilatancy coefficient η̄ of the flow potential (dimensionless)
        xi_c: scalar  # ξc, the cone's q̄ at p = 0 (stress)
        p_t: scalar  # tension cutoff on the mean stress (stress; +inf for none with η = 0)
        k_t: scalar  # q̄ of the cone at p = p_t, ξc − η p_t (stress)

    @wp.func
    def add_outer(L: mat66, w: scalar, a: mat33, b: mat33):
        # L + w a⊗b (tensor components; the engineering-shear columns take b_kl once)
        for i in range(6):
            ai = w * T.sym_voigt(a, i)
            for j in range(6):
                L[i, j] = L[i, j] + ai * T.sym_voigt(b, j)
        return L

    @wp.func
    def dev_tangent(w: scalar):
        # w 𝕀_dev in Voigt form (engineering shears)
        L = mat66()
        third = scalar(1.0) / scalar(3.0)
        for i in range(3):
            for j in range(3):
                L[i, j] = -w * third
            L[i, i] = L[i, i] + w
            L[i + 3, i + 3] = scalar(0.5) * w
        return L

    @wp.func
    def dp_update(
        p: DruckerPragerParams,
        sigma: mat33,
        deps: mat33,
        dspin: mat33,
        dt: scalar,
        q: wp.array2d(dtype=scalar),
        row: int,
    ):
        s0 = sigma
        if wp.static(jaumann):
            s0 = T.rotate(T.spin_rotation(dspin), sigma)
        trial = s0 + T.elastic_increment(deps, p.lam, p.mu)
        eye = wp.identity(n=3, dtype=scalar)
        pt = wp.trace(trial) / scalar(3.0)
        st = trial - pt * eye
        snorm = wp.sqrt(wp.ddot(st, st))
        qt = snorm / scalar(1.4142135623730951)
        f = qt + p.eta * pt - p.xi_c
        s1 = trial
        L = T.isotropic_tangent(p.lam, p.mu)
        diss = scalar(0.0)
        if f > scalar(0.0) or pt > p.p_t:
            nhat = mat33()
            if snorm > scalar(0.0):
                nhat = st / snorm
            two_mu = scalar(2.0) * p.mu
            done = False
            if f > scalar(0.0) and snorm > scalar(0.0):
                # 1. return to the cone along the flow direction
                A = scalar(1.0) / (p.mu + p.kappa * p.eta * p.eta_bar)
                dgamma = f * A
                p1 = pt - p.kappa * p.eta_bar * dgamma
                q1 = qt - p.mu * dgamma
                if p.eta == scalar(0.0):
                    # a cylinder (φ = 0) has no apex: q̄ = ξc ≥ 0 exactly, and with c = 0 the
                    # round-off of qt − μΔγ must not send the return to a corner at p_t = inf
                    q1 = wp.max(q1, scalar(0.0))
                if q1 >= scalar(0.0) and p1 <= p.p_t:
                    theta = q1 / qt
                    s1 = theta * st + p1 * eye
                    L = dev_tangent(two_mu * theta)
                    L = add_outer(L, -two_mu * (p.mu * A - (scalar(1.0) - theta)), nhat, nhat)
                    w = -scalar(1.4142135623730951) * p.mu * p.kappa * A
                    L = add_outer(L, w * p.eta, nhat, eye)
                    L = add_outer(L, w * p.eta_bar, eye, nhat)
                    L = add_outer(L, p.kappa * (scalar(1.0) - p.kappa * p.eta * p.eta_bar * A), eye, eye)
                    done = True
            if not done:
                if qt <= p.k_t:
                    # 2. cap: the mean stress returns to the cutoff, the deviator stays
                    s1 = st + p.p_t * eye
                    L = dev_tangent(two_mu)
                else:
                    # 3. corner of cone and cap (the apex without a cutoff)
                    ratio = p.k_t / qt
                    s1 = ratio * st + p.p_t * eye
                    L = dev_tangent(two_mu * ratio)
                    L = add_outer(L, -two_mu * ratio, nhat, nhat)
            p1 = wp.trace(s1) / scalar(3.0)
            dev1 = s1 - p1 * eye
            de_p = (st - dev1) / two_mu
            dv_p = (pt - p1) / p.kappa
            diss = wp.ddot(dev1, de_p) + p1 * dv_p
            q[row, 0] = q[row, 0] + scalar(0.816496580927726) * wp.sqrt(wp.ddot(de_p, de_p))
            q[row, 1] = q[row, 1] + dv_p
            q[row, 2] = q[row, 2] + diss
        return s1, L, diss

    return DruckerPragerParams, dp_update


@dataclass(frozen=True)
class DruckerPrager(Material):
    """Drucker-Prager elastic-perfectly plastic material (non-associated flow, tension cutoff).

    Attributes:
        E: Young's modulus (stress); > 0.
        nu: Poisson's ratio; in (-1, 0.5).
        friction_angle: Mohr-Coulomb friction angle φ (degrees); in [0, 90).
        dilatancy_angle: dilatancy angle ψ (degrees); in [0, φ] (ψ = φ is associated flow;
            ψ > φ is refused: it can dissipate negative energy).
        cohesion: Mohr-Coulomb cohesion c (stress); ≥ 0 and finite (0: a cohesionless,
            granular material).
        tension_cutoff: the largest mean stress p = tr σ/3 allowed (stress, tension positive),
            in [0, ξc/η] (the cone's apex); None (default) puts it at the apex (for φ = 0 the
            cone is a cylinder with no apex: None is no cutoff).
        cone: the Mohr-Coulomb fit, ``"outer"`` (default), ``"inner"`` or ``"plane_strain"``
            (see the module docstring).
        rate: ``"none"`` or ``"jaumann"`` (the stress is turned with the spin increment before
            the return, as in :class:`~materials.Hypoelastic`).

    Internal variables (3 per particle, :data:`DRUCKER_PRAGER_SLOTS`): equivalent plastic
    strain ("plastic_strain"), volumetric plastic strain, accumulated plastic work.
    """

    E: float
    nu: float
    friction_angle: float
    dilatancy_angle: float = 0.0
    cohesion: float = 0.0
    tension_cutoff: float | None = None
    cone: Literal["outer", "inner", "plane_strain"] = "outer"
    rate: Literal["none", "jaumann"] = "none"

    n_internal = 3
    internal_names = DRUCKER_PRAGER_SLOTS

    def __post_init__(self):
        model = "DruckerPrager"
        E, nu = check_elastic(model, self.E, self.nu)
        object.__setattr__(self, "E", E)
        object.__setattr__(self, "nu", nu)
        phi = real(self.friction_angle, f"{model}: friction_angle (degrees)")
        if not (math.isfinite(phi) and 0.0 <= phi < 90.0):
            raise ValueError(f"{model}: friction_angle must lie in [0, 90) degrees, got "
                             f"friction_angle={self.friction_angle!r}")
        psi = real(self.dilatancy_angle, f"{model}: dilatancy_angle (degrees)")
        if not (math.isfinite(psi) and 0.0 <= psi < 90.0):
            raise ValueError(f"{model}: dilatancy_angle must lie in [0, 90) degrees, got "
                             f"dilatancy_angle={self.dilatancy_angle!r}")
        if psi > phi:
            raise ValueError(f"{model}: dilatancy_angle must not exceed friction_angle (the plastic work could be "
                             f"negative), got dilatancy_angle={psi!r} > friction_angle={phi!r}")
        object.__setattr__(self, "friction_angle", phi)
        object.__setattr__(self, "dilatancy_angle", psi)
        c = check_number(model, "cohesion", self.cohesion, hint=" (stress)")
        object.__setattr__(self, "cohesion", c)
        if not isinstance(self.cone, str) or self.cone not in CONES:
            raise ValueError(f"{model}: cone must be 'outer', 'inner' or 'plane_strain', got cone={self.cone!r}")
        check_rate(model, self.rate)
        if self.tension_cutoff is not None:
            t = check_number(model, "tension_cutoff", self.tension_cutoff, hint=" (stress, tension positive)")
            apex = self.apex_pressure
            if t > apex * (1 + 1e-15):
                raise ValueError(f"{model}: tension_cutoff must not exceed the cone's apex pressure xi*c/eta = "
                                 f"{apex:g} (the cone already caps the mean stress there), got tension_cutoff={t!r}")
            object.__setattr__(self, "tension_cutoff", min(t, apex))

    @property
    def lame(self) -> tuple[float, float]:
        """Lamé parameters (λ, μ) (stress)."""
        return lame(self.E, self.nu)

    @property
    def coefficients(self) -> tuple[float, float, float]:
        """(η, ξ, η̄) of the cone and the flow potential (dimensionless)."""
        eta, xi = cone_coefficients(self.friction_angle, self.cone)
        eta_bar, _ = cone_coefficients(self.dilatancy_angle, self.cone)
        return eta, xi, eta_bar

    @property
    def apex_pressure(self) -> float:
        """Mean stress ξc/η of the cone's apex (stress, tension positive; inf for φ = 0)."""
        eta, xi, _ = self.coefficients
        return math.inf if eta == 0.0 else xi * self.cohesion / eta

    @property
    def cutoff(self) -> float:
        """The mean-stress cap p_t in use (stress): ``tension_cutoff`` or the apex."""
        return self.apex_pressure if self.tension_cutoff is None else self.tension_cutoff

    def triaxial_compression_strength(self, confining: float) -> float:
        """Deviatoric stress q = σ_a − σ_r at failure in triaxial compression at confining
        pressure σ_r = ``confining`` (> 0 compression; stress), (η σ_r + ξc)/(1/√3 − η/3)."""
        eta, xi, _ = self.coefficients
        return (eta * confining + xi * self.cohesion) / (1.0 / math.sqrt(3.0) - eta / 3.0)

    def kernel(self, precision: Precision) -> MaterialKernel:
        params_type, update = _build(precision, self.rate == "jaumann")
        p = params_type()
        lam, mu = self.lame
        eta, xi, eta_bar = self.coefficients
        s = precision.scalar
        p.lam, p.mu, p.kappa = s(lam), s(mu), s(lam + 2.0 * mu / 3.0)
        p.eta, p.eta_bar, p.xi_c = s(eta), s(eta_bar), s(xi * self.cohesion)
        pt = self.cutoff
        p.p_t = s(pt)
        p.k_t = s(xi * self.cohesion if math.isinf(pt) else max(xi * self.cohesion - eta * pt, 0.0))
        return MaterialKernel(params=p, update=update)

    def wave_speed(self, density: float) -> float:
        """Elastic P-wave speed sqrt((λ + 2μ)/ρ) (length/time); plastic waves are slower."""
        lam, mu = self.lame
        return math.sqrt((lam + 2 * mu) / density)

    def yield_function(self, sigma: np.ndarray) -> np.ndarray:
        """Cone f = q̄ + η p − ξc (stress) of stresses (…, 3, 3); float64."""
        sigma = np.asarray(sigma, dtype=np.float64)
        eta, xi, _ = self.coefficients
        p = np.trace(sigma, axis1=-2, axis2=-1) / 3
        s = sigma - p[..., None, None] * np.eye(3)
        return np.sqrt(0.5 * np.sum(s * s, axis=(-2, -1))) + eta * p - xi * self.cohesion
