"""Compressible Neo-Hookean hyperelasticity (finite strain), the deformation gradient F per particle.

Stored energy per unit *reference* volume (Simo & Hughes, *Computational Inelasticity*
(1998), Eq. 9.2.6; Bonet & Wood, *Nonlinear Continuum Mechanics for FEA* (2008), Eq. 6.27):

    W(F) = μ/2 (I₁ − 3) − μ ln J + λ/2 (ln J)²,   I₁ = tr b,  b = F Fᵀ,  J = det F,

and the Cauchy stress σ = (1/J) ∂W/∂F Fᵀ:

    σ = (μ/J)(b − I) + (λ/J) ln J I          (stress units; λ, μ the Lamé parameters of E, ν).

At small strain σ → λ tr ε I + 2μ ε: the model reduces to :class:`~materials.Hypoelastic`.

State. The stress is a function of F alone, so F is the material's state: nine internal
variables per particle (``n_internal = 9``, ``initial_internal`` = I, row-major, names
``F_xx, F_xy, …, F_zz``); bodies of other materials allocate nothing. The incoming stress σ⁰
of the interface is not used (an initial stress of such a body is ignored: start it from its
deformation gradient instead).

Update of F over one increment. The solver hands the update the increment of the velocity
gradient G = ∇v Δt as its symmetric and skew parts, G = Δε + ΔW. Two updates are offered:

* ``f_update="midpoint"`` (default): F¹ = (I − ½G)⁻¹ (I + ½G) F⁰, the Cayley transform of G
  (the midpoint rule of Ḟ = ∇v F). It is second-order accurate, and for a rigid spin
  (G = ΔW skew) the factor is exactly orthogonal, so a rotating body keeps b's eigenvalues —
  hence the stress invariants — to round-off for any rotation per step (objectivity).
* ``f_update="explicit"``: F¹ = (I + G) F⁰, the usual MPM update. It is first order and not
  objective over a step: det(I + ΔW) = 1 + |ω|²Δt², so a spinning body gains volume
  (and a spurious pressure λ ln J / J) at that rate every step.

Tangent L (Voigt 6x6, engineering shears). The update's own derivative: L = ∂σ¹/∂Δε at
fixed ΔW, F⁰, computed in closed form from dF¹ = (I − ½G)⁻¹ dG ½(I + A) F⁰ (A the Cayley
factor; dF¹ = dG F⁰ for the explicit update) and

    dσ = −(dJ/J) σ + (μ/J)(dF Fᵀ + F dFᵀ) + (λ/J²) dJ I,   dJ = J tr(F⁻¹ dF).

This is what central finite differences of the update see (the tests check it), and what the
ledger's tangent forms ½ Δε:L:Δε V need: the energy change of the step to second order in Δε.
As Δε → 0 it tends to the Jaumann-consistent spatial modulus of the Cauchy stress,
c/J + (geometric terms in σ) with c = λ I⊗I + 2(μ − λ ln J) 𝕀 the Truesdell modulus of the
Kirchhoff stress; it is not symmetric in general (the term −σ⊗I of the volume change).

Energy. The kernel's ``stored_energy`` gives the ledger W(F), so it books the exact change
Σ_p V⁰_p ΔW (``dse_exact``) beside the paper's strain-energy increment (Eqs. 30-31), which
integrates the stress power with the trapezoid rule and so differs from it by O(Δt²) a step.
:meth:`NeoHookean.strain_energy_density` returns W(F)/J, the stored energy per unit
*current* volume (what the fields module's densities are: the kinetic one is ½ (m/V) |v|²), so
Σ_p V_p W/J = Σ_p V⁰_p W(F_p) is the body's exact stored energy;
:meth:`NeoHookean.stored_energy` returns W(F) per unit reference volume.
"""


import functools
import math
import warnings
from dataclasses import dataclass
from typing import Literal

import numpy as np
import warp as wp

from warpmpm import AccuracyWarning, Material, MaterialKernel, Precision
from warpmpm.checks import real

from ._common import check_elastic, lame

__all__ = ["NeoHookean", "NEO_HOOKEAN_SLOTS", "F_UPDATES", "neo_hookean_stress"]

#: names of the internal-variable slots of :class:`NeoHookean` (F row-major)
NEO_HOOKEAN_SLOTS = tuple(f"F_{a}{b}" for a in "xyz" for b in "xyz")

#: deformation-gradient updates of :class:`NeoHookean`
F_UPDATES = ("midpoint", "explicit")

@functools.cache
def _build(precision: Precision, midpoint: bool):
    scalar, mat33, mat66 = precision.scalar, precision.mat33, precision.mat66

    @wp.func
    def vi(c: int):
        # first tensor index of Voigt component c (order 11, 22, 33, 23, 13, 12)
        if c < 3:
            return c
        if c == 3:
            return 1
        return 0

    @wp.func
    def vj(c: int):
        # second tensor index of Voigt component c
        if c < 3:
            return c
        if c < 5:
            return 2
        return 1

    @wp.struct
    class NeoHookeanParams:
        lam: scalar  # first Lamé parameter λ (stress)
        mu: scalar  # shear modulus μ (stress)

    @wp.func
    def nh_stress(F: mat33, lam: scalar, mu: scalar):
        J = wp.determinant(F)
        b = F * wp.transpose(F)
        eye = wp.identity(n=3, dtype=scalar)
        return (mu / J) * (b - eye) + (lam * wp.log(J) / J) * eye

    @wp.func
    def nh_update(
        p: NeoHookeanParams,
        sigma: mat33,
        deps: mat33,
        dspin: mat33,
        dt: scalar,
        q: wp.array2d(dtype=scalar),
        row: int,
    ):
        F0 = mat33(q[row, 0], q[row, 1], q[row, 2], q[row, 3], q[row, 4], q[row, 5], q[row, 6], q[row, 7], q[row, 8])
        eye = wp.identity(n=3, dtype=scalar)
        G = deps + dspin
        half = scalar(0.5)
        M = eye
        N = eye
        F1 = F0 + G * F0
        if wp.static(midpoint):
            M = wp.inverse(eye - half * G)
            A = M * (eye + half * G)
            N = half * (A + eye)
            F1 = A * F0
        for i in range(3):
            for j in range(3):
                q[row, 3 * i + j] = F1[i, j]
        J = wp.determinant(F1)
        s1 = nh_stress(F1, p.lam, p.mu)
        Finv = wp.inverse(F1)
        NF = N * F0
        L = mat66()
        for c in range(6):
            # dG of a unit engineering strain component c (shears: dε_kl = dε_lk = ½)
            k = vi(c)
            l = vj(c)
            dG = mat33()
            if k == l:
                dG[k, l] = scalar(1.0)
            else:
                dG[k, l] = half
                dG[l, k] = half
            dF = M * dG * NF
            dJ = J * wp.trace(Finv * dF)
            db = dF * wp.transpose(F1) + F1 * wp.transpose(dF)
            ds = (-dJ / J) * s1 + (p.mu / J) * db + (p.lam * dJ / (J * J)) * eye
            for r in range(6):
                L[r, c] = ds[vi(r), vj(r)]
        return s1, L, scalar(0.0)

    @wp.func
    def nh_energy(p: NeoHookeanParams, q: wp.array2d(dtype=scalar), row: int) -> scalar:
        # W(F) per unit reference volume, for the ledger's exact stored-energy column
        F = mat33(q[row, 0], q[row, 1], q[row, 2], q[row, 3], q[row, 4], q[row, 5], q[row, 6], q[row, 7], q[row, 8])
        lnJ = wp.log(wp.determinant(F))
        return scalar(0.5) * p.mu * (wp.ddot(F, F) - scalar(3.0)) - p.mu * lnJ + scalar(0.5) * p.lam * lnJ * lnJ

    @wp.func
    def nh_modulus(p: NeoHookeanParams, sigma: mat33, q: wp.array2d(dtype=scalar), row: int) -> scalar:
        # ρ₀c² of the fastest wave at the particle's F, the largest eigenvalue of the acoustic
        # tensor μ (n·b·n) I + (λ + μ − λ ln J) n⊗n over the directions n: λ + 2μ − λ ln J +
        # μ (b_max − 1), b_max the largest eigenvalue of b (see NeoHookean.wave_speed)
        F = mat33(q[row, 0], q[row, 1], q[row, 2], q[row, 3], q[row, 4], q[row, 5], q[row, 6], q[row, 7], q[row, 8])
        Q, d = wp.eig3(F * wp.transpose(F))
        b_max = wp.max(d[0], wp.max(d[1], d[2]))
        m = p.lam + scalar(2.0) * p.mu - p.lam * wp.log(wp.determinant(F)) + p.mu * (b_max - scalar(1.0))
        return wp.max(m, p.mu * b_max)

    return NeoHookeanParams, nh_update, nh_energy, nh_modulus


def neo_hookean_stress(F: np.ndarray, lam: float, mu: float) -> np.ndarray:
    """Cauchy stress (…, 3, 3) of deformation gradients F (…, 3, 3), float64, in closed form
    σ = (μ/J)(F Fᵀ − I) + (λ/J) ln J I (stress units)."""
    F = np.asarray(F, dtype=np.float64)
    J = np.linalg.det(F)
    b = F @ np.swapaxes(F, -1, -2)
    eye = np.eye(3)
    return (mu / J)[..., None, None] * (b - eye) + (lam * np.log(J) / J)[..., None, None] * eye


@dataclass(frozen=True)
class NeoHookean(Material):
    """Compressible Neo-Hookean solid, W(F) = μ/2 (I₁ − 3) − μ ln J + λ/2 (ln J)².

    Attributes:
        E: Young's modulus at small strain (stress); > 0.
        nu: Poisson's ratio at small strain; in (-1, 0.5).
        f_update: ``"midpoint"`` (default; objective and second order) or ``"explicit"``
            (F¹ = (I + ∇vΔt) F⁰); see the module docstring.
        stable_down_to: the smallest volume ratio J of uniform compression for which
            :meth:`wave_speed` is an upper bound (in (0, 1]; default 0.5). Compression stiffens
            the solid (see :meth:`wave_speed`; so do large shear and stretch, which
            ``adaptive_dt`` follows), and the solver sets its stable time step from the speed at
            set-up, so the speed is that of a body compressed to this J. 1 gives the small-
            strain speed (the time step of a :class:`~materials.Hypoelastic` body).

    Internal variables (9 per particle, :data:`NEO_HOOKEAN_SLOTS`): F, row-major.
    """

    E: float
    nu: float
    f_update: Literal["midpoint", "explicit"] = "midpoint"
    stable_down_to: float = 0.5

    n_internal = 9
    internal_names = NEO_HOOKEAN_SLOTS
    deformation_gradient = 0

    def __post_init__(self):
        E, nu = check_elastic("NeoHookean", self.E, self.nu)
        object.__setattr__(self, "E", E)
        object.__setattr__(self, "nu", nu)
        if not isinstance(self.f_update, str) or self.f_update not in F_UPDATES:
            raise ValueError(f"NeoHookean: f_update must be 'midpoint' or 'explicit', got f_update={self.f_update!r}")
        j = real(self.stable_down_to, "NeoHookean: stable_down_to")
        if not (math.isfinite(j) and 0.0 < j <= 1.0):
            raise ValueError(f"NeoHookean: stable_down_to (smallest volume ratio J the wave speed covers) must lie "
                             f"in (0, 1], got stable_down_to={self.stable_down_to!r}")
        object.__setattr__(self, "stable_down_to", j)

    @property
    def lame(self) -> tuple[float, float]:
        """Lamé parameters (λ, μ) at small strain (stress)."""
        return lame(self.E, self.nu)

    def kernel(self, precision: Precision) -> MaterialKernel:
        if precision.name == "float32":
            # F lies near I, where float32 resolves 6e-8: a step's increment below it is lost and
            # one of 1e-6 loses 5 %; the stress then comes from b − I, which cancels the rest
            warnings.warn(AccuracyWarning(
                "NeoHookean in float32: the deformation gradient F is stored in float32, so strain increments "
                "below ~1e-6 a step lose a few per cent (below 6e-8 nothing is kept; a bar vibrating at 1e-4 "
                "strain had 40 % velocity errors after 700 steps): use PhysicsConfig(precision='float64')"),
                stacklevel=2)
        params_type, update, energy, modulus = _build(precision, self.f_update == "midpoint")
        p = params_type()
        lam, mu = self.lame
        p.lam, p.mu = precision.scalar(lam), precision.scalar(mu)
        return MaterialKernel(params=p, update=update, stored_energy=energy, wave_modulus=modulus)

    def initial_internal(self, n: int) -> np.ndarray:
        """F = I for every particle, shape (n, 9)."""
        return np.tile(np.eye(3).reshape(1, 9), (n, 1))

    def wave_speed(self, density: float) -> float:
        """P-wave speed sqrt((λ + 2μ − 2λ ln J_s)/ρ₀) (length/time), J_s = ``stable_down_to``.

        At a deformation F the fastest wave has ρ₀c² = λ + 2μ − λ ln J + μ (b_max − 1), the
        largest eigenvalue of the acoustic tensor μ (n·b·n) I + (λ + μ − λ ln J) n⊗n, b = F Fᵀ
        and b_max its largest eigenvalue. Uniform compression (J < 1) stiffens the solid, and
        λ + 2μ − 2λ ln J_s bounds it for compression down to J_s (with J_s = 0.5 and ν = 0.3 the
        speed is 1.26 times the small-strain one). Shear and stretch stiffen it too, without
        bound: simple shear γ = 2 raises ρ₀c² by μ (b_max − 1) = 4.8 μ, past this bound. For
        large shear or stretch use ``adaptive_dt``: the kernel's ``wave_modulus`` gives the speed
        at each particle's own F every step, so Δt follows the stiffening wherever it goes."""
        lam, mu = self.lame
        return math.sqrt((lam + 2 * mu - 2 * lam * math.log(self.stable_down_to)) / density)

    # -- energies -----------------------------------------------------------------------------

    def stored_energy(self, internal: np.ndarray) -> np.ndarray:
        """W(F) per unit reference volume (stress = energy/volume), internal (n, 9); float64."""
        F = np.asarray(internal, dtype=np.float64).reshape(-1, 3, 3)
        lam, mu = self.lame
        J = np.linalg.det(F)
        lnJ = np.log(J)
        I1 = np.einsum("nij,nij->n", F, F)
        return 0.5 * mu * (I1 - 3.0) - mu * lnJ + 0.5 * lam * lnJ**2

    def strain_energy_density(self, stress: np.ndarray, internal: np.ndarray) -> np.ndarray:
        """W(F)/J, the stored energy per unit current volume (energy/volume), of internal
        variables (n, 9); ``stress`` is not needed (the state is F)."""
        F = np.asarray(internal, dtype=np.float64).reshape(-1, 3, 3)
        return self.stored_energy(internal) / np.linalg.det(F)

    def stress(self, internal: np.ndarray) -> np.ndarray:
        """Cauchy stress (n, 3, 3) of internal variables (n, 9), closed form; float64."""
        lam, mu = self.lame
        return neo_hookean_stress(np.asarray(internal, dtype=np.float64).reshape(-1, 3, 3), lam, mu)

    #: the stress a body given internal variables (``Body.internal``: a pre-stretched F) starts from
    stress_of_internal = stress
