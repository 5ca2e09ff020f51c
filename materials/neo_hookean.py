"""Compressible Neo-Hookean hyperelasticity (finite strain), the displacement gradient H = F − I per particle.

Stored energy per unit *reference* volume (Simo & Hughes, *Computational Inelasticity*
(1998), Eq. 9.2.6; Bonet & Wood, *Nonlinear Continuum Mechanics for FEA* (2008), Eq. 6.27):

    W(F) = μ/2 (I₁ − 3) − μ ln J + λ/2 (ln J)²,   I₁ = tr b,  b = F Fᵀ,  J = det F,

and the Cauchy stress σ = (1/J) ∂W/∂F Fᵀ:

    σ = (μ/J)(b − I) + (λ/J) ln J I          (stress units; λ, μ the Lamé parameters of E, ν).

At small strain σ → λ tr ε I + 2μ ε: the model reduces to :class:`~materials.Hypoelastic`.

State. The stress is a function of the deformation gradient F alone, so F is the material's
state, stored as the displacement gradient H = F − I: nine internal variables per particle
(``n_internal = 9``, ``initial_internal`` = 0, row-major, names ``H_xx, H_xy, …, H_zz``;
:meth:`NeoHookean.internal_of` gives the rows of a given F); bodies of other materials allocate
nothing. H, not F, because F lies near I, where float32 resolves only 6e-8: a strain increment
of 1e-6 a step added to F would lose a few per cent of its digits and one below 6e-8 all of
them, and the stress's b − I = F Fᵀ − I would cancel most of what is left. H keeps the digits
of the strain itself at any size, and everything is computed from it without forming I + H
where that cancels:

    b − I = H + Hᵀ + H Hᵀ,   J − 1 = tr H + ½ [(tr H)² − tr(H²)] + det H   (exact for det(I + H)),
    ln J = log1p(J − 1).

The incoming stress σ⁰ of the interface is not used (an initial stress of such a body is
ignored: start it from its deformation gradient instead).

Update over one increment. The solver hands the update the increment of the velocity
gradient G = ∇v Δt as its symmetric and skew parts, G = Δε + ΔW. Two updates are offered:

* ``f_update="midpoint"`` (default): F¹ = A F⁰, A = (I − ½G)⁻¹ (I + ½G) the Cayley transform
  of G (the midpoint rule of Ḟ = ∇v F). With M = (I − ½G)⁻¹, A − I = M G exactly, so
  H¹ = A H⁰ + M G. It is second-order accurate, and for a rigid spin (G = ΔW skew) A is
  exactly orthogonal, so a rotating body keeps b's eigenvalues — hence the stress invariants
  — to round-off for any rotation per step (objectivity).
* ``f_update="explicit"``: F¹ = (I + G) F⁰, i.e. H¹ = H⁰ + G + G H⁰, the usual MPM update. It
  is first order and not objective over a step: det(I + ΔW) = 1 + |ω|²Δt², so a spinning body
  gains volume (and a spurious pressure λ ln J / J) at that rate every step.

Tangent L (Voigt 6x6, engineering shears). The update's own derivative: L = ∂σ¹/∂Δε at
fixed ΔW, F⁰, computed in closed form (from F = I + H: a tangent needs relative accuracy
only) from dF¹ = (I − ½G)⁻¹ dG ½(I + A) F⁰ (A the Cayley
factor; dF¹ = dG F⁰ for the explicit update) and

    dσ = −(dJ/J) σ + (μ/J)(dF Fᵀ + F dFᵀ) + (λ/J²) dJ I,   dJ = J tr(F⁻¹ dF).

This is what central finite differences of the update see (the tests check it), and what the
ledger's tangent forms ½ Δε:L:Δε V need: the energy change of the step to second order in Δε.
As Δε → 0 it tends to the Jaumann-consistent spatial modulus of the Cauchy stress,
c/J + (geometric terms in σ) with c = λ I⊗I + 2(μ − λ ln J) 𝕀 the Truesdell modulus of the
Kirchhoff stress; it is not symmetric in general (the term −σ⊗I of the volume change).

Energy. The kernel's ``stored_energy`` gives the ledger W(F), computed from H as

    W = μ (tr H − ln J) + μ/2 H:H + λ/2 (ln J)²,
    tr H − ln J = (J − 1 − ln J) − ½ [(tr H)² − tr(H²)] − det H,

whose terms are all of second order in H (the first-order terms of μ/2 (I₁ − 3) and μ ln J
cancel analytically, not in round-off; J − 1 − log1p(J − 1) by a series where J − 1 is
small), so it books the exact change
Σ_p V⁰_p ΔW (``dse_exact``) beside the paper's strain-energy increment (Eqs. 30-31), which
integrates the stress power with the trapezoid rule and so differs from it by O(Δt²) a step.
:meth:`NeoHookean.strain_energy_density` returns W(F)/J, the stored energy per unit
*current* volume (what the fields module's densities are: the kinetic one is ½ (m/V) |v|²), so
Σ_p V_p W/J = Σ_p V⁰_p W(F_p) is the body's exact stored energy;
:meth:`NeoHookean.stored_energy` returns W(F) per unit reference volume.
"""


import functools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import warp as wp

from warpmpm import Material, MaterialKernel, Precision
from warpmpm.checks import real

from ._common import check_elastic, lame

__all__ = ["NeoHookean", "NEO_HOOKEAN_SLOTS", "F_UPDATES", "neo_hookean_stress"]

#: names of the internal-variable slots of :class:`NeoHookean` (H = F − I, row-major)
NEO_HOOKEAN_SLOTS = tuple(f"H_{a}{b}" for a in "xyz" for b in "xyz")

#: deformation-gradient updates of :class:`NeoHookean`
F_UPDATES = ("midpoint", "explicit")

# |J − 1| below which J − 1 − ln J is summed as a series (see _x_minus_log1p): above it the
# difference of the two loses at most a factor 21 (1.3 digits) to cancellation
_SERIES_BELOW = 0.1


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

    @wp.func
    def log1p(x: scalar):
        # ln(1 + x) to full relative accuracy for small x (Warp has no log1p): u = 1 + x rounds,
        # but u − 1 is then exact, and log(u) x / (u − 1) corrects log(u) by the ratio of the
        # true argument's offset to the rounded one's (Goldberg, "What every computer scientist
        # should know about floating-point arithmetic" (1991), Theorem 4); log(1 + x) itself
        # would keep only the digits of x that survive the rounding of 1 + x
        u = scalar(1.0) + x
        d = u - scalar(1.0)
        r = x
        if d != scalar(0.0):
            r = wp.log(u) * (x / d)
        return r

    @wp.func
    def x_minus_log1p(x: scalar):
        # x − ln(1 + x) ≈ x²/2 without the cancellation of its two terms: with s = x/(2 + x),
        # ln(1 + x) = 2 atanh s and x = 2s/(1 − s), so x − ln(1 + x) = 2s²/(1 − s) − 2(atanh s − s),
        # atanh s − s = s³/3 + s⁵/5 + … (|s| < 0.053 for |x| < 0.1: seven terms reach float64)
        r = x - log1p(x)
        if wp.abs(x) < scalar(_SERIES_BELOW):
            s = x / (scalar(2.0) + x)
            s2 = s * s
            # (the coefficients divided in the scalar type: Warp evaluates a literal 1.0 / 3.0 in float32)
            one = scalar(1.0)
            t = s2 * (one / scalar(3.0) + s2 * (one / scalar(5.0) + s2 * (one / scalar(7.0) + s2 * (
                one / scalar(9.0) + s2 * (one / scalar(11.0) + s2 * (one / scalar(13.0) + s2 / scalar(15.0)))))))
            r = scalar(2.0) * s2 / (scalar(1.0) - s) - scalar(2.0) * s * t
        return r

    @wp.func
    def j_minus_1(H: mat33):
        # det(I + H) − 1 = tr H + ½ [(tr H)² − tr(H²)] + det H, exactly (the invariants of H),
        # without the cancellation of det(I + H) − 1
        t = wp.trace(H)
        return t + scalar(0.5) * (t * t - wp.trace(H * H)) + wp.determinant(H)

    @wp.func
    def load_h(q: wp.array2d(dtype=scalar), row: int):
        return mat33(q[row, 0], q[row, 1], q[row, 2], q[row, 3], q[row, 4], q[row, 5], q[row, 6], q[row, 7], q[row, 8])

    @wp.struct
    class NeoHookeanParams:
        lam: scalar  # first Lamé parameter λ (stress)
        mu: scalar  # shear modulus μ (stress)

    @wp.func
    def nh_stress(H: mat33, lam: scalar, mu: scalar):
        # σ = (μ/J)(b − I) + (λ/J) ln J I with b − I = H + Hᵀ + H Hᵀ
        Jm1 = j_minus_1(H)
        J = scalar(1.0) + Jm1
        eye = wp.identity(n=3, dtype=scalar)
        return (mu / J) * (H + wp.transpose(H) + H * wp.transpose(H)) + (lam * log1p(Jm1) / J) * eye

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
        H0 = load_h(q, row)
        eye = wp.identity(n=3, dtype=scalar)
        G = deps + dspin
        half = scalar(0.5)
        M = eye
        N = eye
        H1 = H0 + G + G * H0  # F¹ = (I + G) F⁰
        if wp.static(midpoint):
            M = wp.inverse(eye - half * G)
            A = M * (eye + half * G)
            N = half * (A + eye)
            H1 = A * H0 + M * G  # F¹ = A F⁰, A − I = M G
        for i in range(3):
            for j in range(3):
                q[row, 3 * i + j] = H1[i, j]
        s1 = nh_stress(H1, p.lam, p.mu)
        # the tangent from F = I + H: relative accuracy is what it needs
        F1 = eye + H1
        J = wp.determinant(F1)
        Finv = wp.inverse(F1)
        NF = N * (eye + H0)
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
        # W(F) per unit reference volume, for the ledger's exact stored-energy column, from H in
        # the form whose terms are all of second order in H (see the module docstring)
        H = load_h(q, row)
        t = wp.trace(H)
        Jm1 = j_minus_1(H)
        lnJ = log1p(Jm1)
        tr_minus_lnJ = x_minus_log1p(Jm1) - scalar(0.5) * (t * t - wp.trace(H * H)) - wp.determinant(H)
        return p.mu * tr_minus_lnJ + scalar(0.5) * p.mu * wp.ddot(H, H) + scalar(0.5) * p.lam * lnJ * lnJ

    @wp.func
    def nh_modulus(p: NeoHookeanParams, sigma: mat33, q: wp.array2d(dtype=scalar), row: int) -> scalar:
        # ρ₀c² of the fastest wave at the particle's F, the largest eigenvalue of the acoustic
        # tensor μ (n·b·n) I + (λ + μ − λ ln J) n⊗n over the directions n: λ + 2μ − λ ln J +
        # μ (b_max − 1), b_max − 1 the largest eigenvalue of b − I = H + Hᵀ + H Hᵀ (see
        # NeoHookean.wave_speed)
        H = load_h(q, row)
        Q, d = wp.eig3(H + wp.transpose(H) + H * wp.transpose(H))
        b_max_1 = wp.max(d[0], wp.max(d[1], d[2]))
        m = p.lam + scalar(2.0) * p.mu - p.lam * log1p(j_minus_1(H)) + p.mu * b_max_1
        return wp.max(m, p.mu * (scalar(1.0) + b_max_1))

    return NeoHookeanParams, nh_update, nh_energy, nh_modulus


def _j_minus_1(H: np.ndarray) -> np.ndarray:
    """det(I + H) − 1 of displacement gradients H (…, 3, 3), exactly from the invariants of H."""
    t = np.trace(H, axis1=-2, axis2=-1)
    return t + 0.5 * (t * t - np.einsum("...ij,...ji->...", H, H)) + np.linalg.det(H)


def _x_minus_log1p(x: np.ndarray) -> np.ndarray:
    """x − ln(1 + x) without cancellation (the series of the kernel's ``x_minus_log1p``)."""
    x = np.asarray(x, dtype=np.float64)
    s = x / (2.0 + x)
    s2 = s * s
    t = s2 * (1 / 3 + s2 * (1 / 5 + s2 * (1 / 7 + s2 * (1 / 9 + s2 * (1 / 11 + s2 * (1 / 13 + s2 / 15))))))
    with np.errstate(invalid="ignore", divide="ignore"):
        direct = x - np.log1p(x)
    return np.where(np.abs(x) < _SERIES_BELOW, 2 * s2 / (1 - s) - 2 * s * t, direct)


def _stress_of_h(H: np.ndarray, lam: float, mu: float) -> np.ndarray:
    """Cauchy stress (…, 3, 3) of displacement gradients H = F − I (…, 3, 3), float64 (stress units)."""
    H = np.asarray(H, dtype=np.float64)
    Jm1 = _j_minus_1(H)
    J = 1.0 + Jm1
    b_minus_i = H + np.swapaxes(H, -1, -2) + H @ np.swapaxes(H, -1, -2)
    return (mu / J)[..., None, None] * b_minus_i + (lam * np.log1p(Jm1) / J)[..., None, None] * np.eye(3)


def neo_hookean_stress(F: np.ndarray, lam: float, mu: float) -> np.ndarray:
    """Cauchy stress (…, 3, 3) of deformation gradients F (…, 3, 3), float64, in closed form
    σ = (μ/J)(F Fᵀ − I) + (λ/J) ln J I (stress units), evaluated from H = F − I (exact in
    float64 for F near I) as the material's kernel does."""
    return _stress_of_h(np.asarray(F, dtype=np.float64) - np.eye(3), lam, mu)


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

    Internal variables (9 per particle, :data:`NEO_HOOKEAN_SLOTS`): the displacement gradient
    H = F − I, row-major (dimensionless), stored so that small strains keep their digits in
    float32; a body pre-stretched to F is ``Body(internal=NeoHookean.internal_of(F))``.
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

    @staticmethod
    def internal_of(F) -> np.ndarray:
        """The internal variables of deformation gradients F (…, 3, 3): H = F − I as rows (…, 9),
        float64 (a single F (3, 3) gives nine numbers, what ``Body(internal=...)`` takes)."""
        F = np.asarray(F, dtype=np.float64)
        if F.shape[-2:] != (3, 3):
            raise ValueError(f"NeoHookean.internal_of: F must have shape (..., 3, 3), got {F.shape}")
        return (F - np.eye(3)).reshape(F.shape[:-2] + (9,))

    def kernel(self, precision: Precision) -> MaterialKernel:
        params_type, update, energy, modulus = _build(precision, self.f_update == "midpoint")
        p = params_type()
        lam, mu = self.lame
        p.lam, p.mu = precision.scalar(lam), precision.scalar(mu)
        return MaterialKernel(params=p, update=update, stored_energy=energy, wave_modulus=modulus)

    def initial_internal(self, n: int) -> np.ndarray:
        """H = 0 (F = I) for every particle, shape (n, 9)."""
        return np.zeros((n, 9))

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
        """W(F) per unit reference volume (stress = energy/volume) of internal variables
        (n, 9) (H = F − I); float64, in the kernel's form without cancellation at small strain."""
        H = np.asarray(internal, dtype=np.float64).reshape(-1, 3, 3)
        lam, mu = self.lame
        t = np.trace(H, axis1=1, axis2=2)
        Jm1 = _j_minus_1(H)
        lnJ = np.log1p(Jm1)
        tr_minus_lnJ = _x_minus_log1p(Jm1) - 0.5 * (t * t - np.einsum("nij,nji->n", H, H)) - np.linalg.det(H)
        return mu * tr_minus_lnJ + 0.5 * mu * np.einsum("nij,nij->n", H, H) + 0.5 * lam * lnJ**2

    def strain_energy_density(self, stress: np.ndarray, internal: np.ndarray) -> np.ndarray:
        """W(F)/J, the stored energy per unit current volume (energy/volume), of internal
        variables (n, 9) (H = F − I); ``stress`` is not needed (the state is H)."""
        H = np.asarray(internal, dtype=np.float64).reshape(-1, 3, 3)
        return self.stored_energy(internal) / (1.0 + _j_minus_1(H))

    def stress(self, internal: np.ndarray) -> np.ndarray:
        """Cauchy stress (n, 3, 3) of internal variables (n, 9) (H = F − I), closed form; float64."""
        lam, mu = self.lame
        return _stress_of_h(np.asarray(internal, dtype=np.float64).reshape(-1, 3, 3), lam, mu)

    #: the stress a body given internal variables (``Body.internal``: a pre-stretched H = F − I) starts from
    stress_of_internal = stress
