"""J2 (von Mises) elastic-plastic material with linear isotropic and kinematic hardening.

Small-strain rate form, integrated by the radial return (closest-point projection) of
Simo & Hughes, *Computational Inelasticity* (1998), Box 3.2, with its consistent
(algorithmic) tangent as L.

Model (σ stress, β back stress, ᾱ equivalent plastic strain, ξ = dev σ − β):

* yield function f = ‖ξ‖ − √(2/3) (σ_y + H_iso ᾱ)  (von Mises: √(3/2)‖ξ‖ is the
  equivalent stress, so σ_y is the yield stress in uniaxial tension);
* associative flow ε̇ᵖ = γ̇ n, n = ξ/‖ξ‖; ᾱ̇ = √(2/3) γ̇; Prager's rule β̇ = ⅔ H_kin ε̇ᵖ.
  In uniaxial stress the plastic modulus is dσ/dεᵖ = H_iso + H_kin, and the
  elastic-plastic tangent modulus E H / (E + H), H = H_iso + H_kin.

Update of one increment Δε (after turning σ⁰ and β⁰ with the Hughes-Winget rotation of the
spin increment when ``rate="jaumann"``, as in :mod:`materials.hypoelastic`):

1. trial σᵗʳ = σ⁰ + λ tr(Δε) I + 2μ Δε, ξᵗʳ = dev σᵗʳ − β⁰, fᵗʳ = ‖ξᵗʳ‖ − √(2/3)(σ_y + H_iso ᾱ⁰);
2. fᵗʳ ≤ 0: elastic, σ¹ = σᵗʳ, L = the isotropic elastic tangent;
3. else Δγ = fᵗʳ / (2μ + ⅔(H_iso + H_kin)), n = ξᵗʳ/‖ξᵗʳ‖, σ¹ = σᵗʳ − 2μΔγ n,
   β¹ = β⁰ + ⅔ H_kin Δγ n, ᾱ¹ = ᾱ⁰ + √(2/3) Δγ, and the consistent tangent
   L = κ 1⊗1 + 2μθ (I − ⅓ 1⊗1) − 2μθ̄ n⊗n, θ = 1 − 2μΔγ/‖ξᵗʳ‖,
   θ̄ = 1/(1 + (H_iso + H_kin)/(3μ)) − (1 − θ), κ the bulk modulus.

Dissipation: the plastic work σ̄:Δεᵖ minus what the hardening stores, ψ_h = ½ H_iso ᾱ² +
(3 / (4 H_kin)) β:β, which is exactly σ_y Δᾱ (≥ 0 always) with σ̄ = ½(σ⁰ + σ¹) over the step,
the trapezoid stress the ledger integrates the stress power with (with σ¹ alone it differs by
½ H_iso Δᾱ² + ⅓ H_kin Δγ²). For perfect plasticity it *is* the plastic work. (With kinematic hardening the plastic work itself turns negative in reverse
yielding — the Bauschinger effect gives stored energy back — so it cannot be reported as a
dissipation ≥ 0.) The ledger's ``stored`` energy (strain − dissipated) is then the free
energy ½σ:C⁻¹:σ + ψ_h. The accumulated plastic work Σ σ¹:Δεᵖ is kept as an internal variable.

Internal variables per particle, ``q[row, :]`` (``n_internal = 8``):

====  =====================================================================================
0-5   back stress β (stress), Voigt order 11, 22, 33, 23, 13, 12 (tensor components)
6     equivalent plastic strain ᾱ (dimensionless)
7     accumulated plastic work density Σ σ¹:Δεᵖ (stress = energy/volume)
====  =====================================================================================
"""


import functools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import warp as wp

from warpmpm import Material, MaterialKernel, Precision

from ._common import check_elastic, check_number, check_rate, lame, tensor_funcs

__all__ = ["J2Plasticity", "J2_SLOTS"]

#: names of the internal-variable slots of :class:`J2Plasticity`
J2_SLOTS = ("beta_11", "beta_22", "beta_33", "beta_23", "beta_13", "beta_12", "plastic_strain", "plastic_work")

_SQRT_2_3 = math.sqrt(2.0 / 3.0)


@functools.cache
def _build(precision: Precision, jaumann: bool):
    scalar, mat33 = precision.scalar, precision.mat33
    T = tensor_funcs(precision)

    @wp.struct
    class J2Params:
        lam: scalar  # first Lamé parameter λ (stress)
        mu: scalar  # shear modulus μ (stress)
        kappa: scalar  # bulk modulus κ = λ + ⅔μ (stress)
        yield_stress: scalar  # initial yield stress in uniaxial tension σ_y (stress)
        h_iso: scalar  # linear isotropic hardening modulus H_iso (stress)
        h_kin: scalar  # linear kinematic hardening modulus H_kin (stress)
        sqrt_2_3: scalar  # √(2/3)

    @wp.func
    def j2_update(
        p: J2Params,
        sigma: mat33,
        deps: mat33,
        dspin: mat33,
        dt: scalar,
        q: wp.array2d(dtype=scalar),
        row: int,
    ):
        beta = T.load_sym(q, row, 0)
        alpha = q[row, 6]
        s0 = sigma
        if wp.static(jaumann):
            Q = T.spin_rotation(dspin)
            s0 = T.rotate(Q, sigma)
            beta = T.rotate(Q, beta)
        trial = s0 + T.elastic_increment(deps, p.lam, p.mu)
        xi = T.deviator(trial) - beta
        norm = wp.sqrt(wp.ddot(xi, xi))
        f = norm - p.sqrt_2_3 * (p.yield_stress + p.h_iso * alpha)
        s1 = trial
        L = T.isotropic_tangent(p.lam, p.mu)
        diss = scalar(0.0)
        if f > scalar(0.0):
            two_mu = scalar(2.0) * p.mu
            h = p.h_iso + p.h_kin
            dgamma = f / (two_mu + (scalar(2.0) / scalar(3.0)) * h)
            n = xi / norm
            s1 = trial - (two_mu * dgamma) * n
            beta = beta + ((scalar(2.0) / scalar(3.0)) * p.h_kin * dgamma) * n
            dalpha = p.sqrt_2_3 * dgamma
            q[row, 6] = alpha + dalpha
            q[row, 7] = q[row, 7] + wp.ddot(s1, n) * dgamma
            diss = p.yield_stress * dalpha
            theta = scalar(1.0) - two_mu * dgamma / norm
            thetabar = scalar(1.0) / (scalar(1.0) + h / (scalar(3.0) * p.mu)) - (scalar(1.0) - theta)
            L = T.deviatoric_tangent(p.kappa, p.mu, theta, thetabar, n)
            T.store_sym(q, row, 0, beta)
        elif wp.static(jaumann):
            T.store_sym(q, row, 0, beta)
        return s1, L, diss

    return J2Params, j2_update


@dataclass(frozen=True)
class J2Plasticity(Material):
    """J2 (von Mises) elastic-plastic material, linear isotropic + kinematic hardening.

    Attributes:
        E: Young's modulus (stress); > 0.
        nu: Poisson's ratio; in (-1, 0.5).
        yield_stress: initial yield stress in uniaxial tension σ_y (stress); ≥ 0.
            ``math.inf`` never yields (the update is then the hypoelastic one, bit for bit).
        isotropic_hardening: H_iso, growth of the yield stress per unit equivalent plastic
            strain (stress); ≥ 0 (softening is not supported: it localises without a
            regularisation length).
        kinematic_hardening: H_kin, Prager modulus of the back stress, β̇ = ⅔ H_kin ε̇ᵖ
            (stress); ≥ 0.
        rate: ``"none"`` or ``"jaumann"`` (the stress and the back stress are turned with
            the spin increment before the return, as in :class:`~materials.Hypoelastic`).

    Internal variables (8 per particle, see :data:`J2_SLOTS` and the module docstring):
    back stress (6), equivalent plastic strain, accumulated plastic work.
    """

    E: float
    nu: float
    yield_stress: float
    isotropic_hardening: float = 0.0
    kinematic_hardening: float = 0.0
    rate: Literal["none", "jaumann"] = "none"

    n_internal = 8
    internal_names = J2_SLOTS  # slot 6, "plastic_strain", is the equivalent plastic strain ᾱ

    def __post_init__(self):
        E, nu = check_elastic("J2Plasticity", self.E, self.nu)
        object.__setattr__(self, "E", E)
        object.__setattr__(self, "nu", nu)
        y = check_number("J2Plasticity", "yield_stress", self.yield_stress, allow_inf=True,
                         hint=" (math.inf for no yield)")
        object.__setattr__(self, "yield_stress", y)
        for name in ("isotropic_hardening", "kinematic_hardening"):
            h = check_number("J2Plasticity", name, getattr(self, name), hint=" (softening is not supported)")
            object.__setattr__(self, name, h)
        check_rate("J2Plasticity", self.rate)

    @property
    def lame(self) -> tuple[float, float]:
        """Lamé parameters (λ, μ) (stress)."""
        return lame(self.E, self.nu)

    def kernel(self, precision: Precision) -> MaterialKernel:
        params_type, update = _build(precision, self.rate == "jaumann")
        p = params_type()
        lam, mu = self.lame
        s = precision.scalar
        p.lam, p.mu, p.kappa = s(lam), s(mu), s(lam + 2.0 * mu / 3.0)
        p.yield_stress = s(self.yield_stress)
        p.h_iso, p.h_kin = s(self.isotropic_hardening), s(self.kinematic_hardening)
        p.sqrt_2_3 = s(_SQRT_2_3)
        return MaterialKernel(params=p, update=update)

    def wave_speed(self, density: float) -> float:
        """Elastic P-wave speed sqrt((λ + 2μ)/ρ) (length/time); plastic waves are slower."""
        lam, mu = self.lame
        return math.sqrt((lam + 2 * mu) / density)

    def free_energy(self, sigma: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Free energy per unit volume ½σ:C⁻¹:σ + ½H_iso ᾱ² + 3/(4H_kin) β:β (stress units)
        of stresses ``sigma`` (n, 3, 3) and internal variables ``q`` (n, 8); float64."""
        sigma = np.asarray(sigma, dtype=np.float64)
        q = np.asarray(q, dtype=np.float64)
        lam, mu = self.lame
        kappa = lam + 2 * mu / 3
        p = np.trace(sigma, axis1=-2, axis2=-1) / 3
        dev = sigma - p[..., None, None] * np.eye(3)
        psi = 0.5 * (3 * p) ** 2 / (9 * kappa) + np.sum(dev * dev, axis=(-2, -1)) / (4 * mu)
        psi = psi + 0.5 * self.isotropic_hardening * q[..., 6] ** 2
        if self.kinematic_hardening > 0:
            b = q[..., :6]
            bb = np.sum(b[..., :3] ** 2, axis=-1) + 2 * np.sum(b[..., 3:] ** 2, axis=-1)
            psi = psi + 3.0 / (4.0 * self.kinematic_hardening) * bb
        return psi
