"""Linear isotropic hypoelasticity: σ¹ = σ⁰ + L:Δε (paper Eqs. 8/15, 40/48, 52).

With the Jaumann objective rate the stress is also rotated with the spin increment,
σ¹ = σ⁰ + L:Δε + ΔW σ⁰ − σ⁰ ΔW, so that a rigid rotation leaves the stress invariants
unchanged (to first order in the rotation per step).
"""


import functools
import math
from dataclasses import dataclass
from typing import Literal

import warp as wp

from warpmpm import Material, MaterialKernel, Precision

__all__ = ["Hypoelastic"]


@functools.cache
def _build(precision: Precision, jaumann: bool):
    scalar, mat33, mat66 = precision.scalar, precision.mat33, precision.mat66

    @wp.struct
    class HypoelasticParams:
        lam: scalar  # first Lamé parameter λ (stress)
        mu: scalar  # shear modulus μ (stress)

    @wp.func
    def hypoelastic_update(
        p: HypoelasticParams,
        sigma: mat33,
        deps: mat33,
        dspin: mat33,
        dt: scalar,
        q: wp.array2d(dtype=scalar),
        row: int,
    ):
        tr = deps[0, 0] + deps[1, 1] + deps[2, 2]
        s = sigma + p.lam * tr * wp.identity(n=3, dtype=scalar) + scalar(2.0) * p.mu * deps
        if wp.static(jaumann):
            s = s + dspin * sigma - sigma * dspin
        L = mat66()
        for i in range(3):
            for j in range(3):
                L[i, j] = p.lam
            L[i, i] = p.lam + scalar(2.0) * p.mu
            L[i + 3, i + 3] = p.mu
        return s, L, scalar(0.0)

    return HypoelasticParams, hypoelastic_update


@dataclass(frozen=True)
class Hypoelastic(Material):
    """Linear isotropic hypoelastic material.

    Attributes:
        E: Young's modulus (stress, e.g. Pa); > 0.
        nu: Poisson's ratio; in (-1, 0.5). With ν = 0 and lateral rollers a 3D bar
            reproduces the paper's 1D bar exactly (the constrained modulus equals E).
        rate: ``"none"`` (the paper's small-strain update, Eq. 8) or ``"jaumann"``
            (objective Jaumann stress rate, for large rotations).
    """

    E: float
    nu: float = 0.0
    rate: Literal["none", "jaumann"] = "none"

    n_internal = 0

    def __post_init__(self):
        if not (math.isfinite(self.E) and self.E > 0):
            raise ValueError(f"Hypoelastic: Young's modulus E must be > 0, got E={self.E!r}")
        if not (math.isfinite(self.nu) and -1.0 < self.nu < 0.5):
            raise ValueError(f"Hypoelastic: Poisson's ratio nu must lie in (-1, 0.5), got nu={self.nu!r}")
        if self.rate not in ("none", "jaumann"):
            raise ValueError(f"Hypoelastic: rate must be 'none' or 'jaumann', got rate={self.rate!r}")

    @property
    def lame(self) -> tuple[float, float]:
        """Lamé parameters (λ, μ) (stress)."""
        lam = self.E * self.nu / ((1 + self.nu) * (1 - 2 * self.nu))
        mu = self.E / (2 * (1 + self.nu))
        return lam, mu

    def kernel(self, precision: Precision) -> MaterialKernel:
        params_type, update = _build(precision, self.rate == "jaumann")
        params = params_type()
        lam, mu = self.lame
        params.lam = precision.scalar(lam)
        params.mu = precision.scalar(mu)
        return MaterialKernel(params=params, update=update)

    def wave_speed(self, density: float) -> float:
        """P-wave speed sqrt((λ + 2μ)/ρ) (length/time)."""
        lam, mu = self.lame
        return math.sqrt((lam + 2 * mu) / density)
