"""Beam theory for the cantilever example: natural frequencies and the first mode shape.

Clamped at x = 0, free at x = L; bending stiffness EI, mass per length ρA.

* Euler–Bernoulli: ω_n = (β_n L)² sqrt(EI / (ρ A L⁴)), β_n L the roots of
  1 + cos(βL) cosh(βL) = 0 (β₁L = 1.8751..., β₂L = 4.6941...), mode shape
  φ(x) = cosh βx − cos βx − s (sinh βx − sin βx), s = (cosh βL + cos βL) / (sinh βL + sin βL).
* Timoshenko (shear deformation and rotary inertia), for harmonic motion w(x) e^{iωt},
  ψ(x) e^{iωt} (deflection, cross-section rotation)::

      κGA (w'' − ψ') + ρAω² w = 0
      EI ψ'' + κGA (w' − ψ) + ρIω² ψ = 0

  with w = ψ = 0 at x = 0 and EIψ' = 0 (moment), κGA(w' − ψ) = 0 (shear) at x = L. The
  frequencies are the ω where the 2×2 determinant of the free-end conditions of the
  transfer matrix exp(A(ω) L) vanishes; solved by bracketing and bisection.

The shear coefficient of a rectangular section is Cowper's κ = 10(1 + ν) / (12 + 11ν).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "EB_ROOTS",
    "cowper_kappa_rectangle",
    "euler_bernoulli_cantilever_omega",
    "timoshenko_cantilever_omega",
    "cantilever_mode_shape",
]

#: β_n L of a clamped-free Euler–Bernoulli beam, roots of 1 + cos(βL) cosh(βL) = 0
EB_ROOTS = (1.8751040687119611, 4.6940911329741746, 7.8547574382376126, 10.995540734875467)


def cowper_kappa_rectangle(nu: float) -> float:
    """Cowper's shear coefficient of a rectangular cross-section, 10(1 + ν)/(12 + 11ν)."""
    return 10.0 * (1.0 + nu) / (12.0 + 11.0 * nu)


def euler_bernoulli_cantilever_omega(E: float, rho: float, L: float, A: float, I: float, mode: int = 1) -> float:
    """ω_n = (β_n L)² sqrt(EI / (ρ A L⁴)) (1/time)."""
    return EB_ROOTS[mode - 1] ** 2 * math.sqrt(E * I / (rho * A * L**4))


def _free_end_det(omega: float, E: float, G: float, kappa: float, rho: float, L: float, A: float, I: float) -> float:
    kGA, EI = kappa * G * A, E * I
    # state z = (w, L w', ψ, L ψ') over s = x/L (' = d/dx), dz/ds = M z, with
    # (L w')_s = L² w'' = L (L ψ') − L² ρω²/(κG) w                      (first equation)
    # (L ψ')_s = L² ψ'' = −(κGA/EI) L (L w') + L² (κGA/EI − ρω²/E) ψ    (second equation)
    M = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [-rho * omega**2 / (kappa * G) * L**2, 0.0, 0.0, L],
        [0.0, 0.0, 0.0, 1.0],
        [0.0, -kGA / EI * L, (kGA / EI - rho * omega**2 / E) * L**2, 0.0],
    ])
    lam, V = np.linalg.eig(M)
    T = np.real(V @ np.diag(np.exp(lam)) @ np.linalg.inv(V))
    # clamped end z(0) = (0, a, 0, b); free end: L ψ'(L) = 0 and w'(L) − ψ(L) = 0
    m = np.array([[T[3, 1], T[3, 3]], [T[1, 1] / L - T[2, 1], T[1, 3] / L - T[2, 3]]])
    return float(np.linalg.det(m))


def timoshenko_cantilever_omega(E: float, nu: float, rho: float, L: float, A: float, I: float,
                                kappa: float | None = None, mode: int = 1) -> float:
    """The ``mode``-th natural angular frequency (1/time) of a Timoshenko cantilever.

    Args:
        E, nu: Young's modulus (stress) and Poisson's ratio; G = E / (2(1 + ν)).
        rho: density (mass/length³). L: length. A, I: section area and second moment.
        kappa: shear coefficient; default Cowper's for a rectangle.
    """
    if kappa is None:
        kappa = cowper_kappa_rectangle(nu)
    G = E / (2.0 * (1.0 + nu))
    args = (E, G, kappa, rho, L, A, I)
    w_eb = euler_bernoulli_cantilever_omega(E, rho, L, A, I, 1)
    # Timoshenko frequencies lie below the Euler–Bernoulli ones: scan upwards for sign changes
    grid = w_eb * np.linspace(0.05, EB_ROOTS[min(mode, 4) - 1] ** 2 / EB_ROOTS[0] ** 2 * 1.05, 400 * mode)
    vals = [_free_end_det(w, *args) for w in grid]
    roots = []
    for k in range(len(grid) - 1):
        if np.sign(vals[k]) != np.sign(vals[k + 1]):
            a, b, fa = grid[k], grid[k + 1], vals[k]
            for _ in range(100):
                c = 0.5 * (a + b)
                fc = _free_end_det(c, *args)
                if np.sign(fc) == np.sign(fa):
                    a, fa = c, fc
                else:
                    b = c
            roots.append(0.5 * (a + b))
            if len(roots) == mode:
                return float(roots[-1])
    raise RuntimeError(f"no Timoshenko root found for mode {mode} (slenderness too low?)")


def cantilever_mode_shape(x: np.ndarray, L: float, mode: int = 1) -> np.ndarray:
    """Euler–Bernoulli clamped-free mode shape φ_n(x), normalised to φ_n(L) = 1."""
    b = EB_ROOTS[mode - 1] / L
    bl = EB_ROOTS[mode - 1]
    s = (math.cosh(bl) + math.cos(bl)) / (math.sinh(bl) + math.sin(bl))
    x = np.asarray(x, dtype=float)
    phi = lambda y: np.cosh(b * y) - np.cos(b * y) - s * (np.sinh(b * y) - np.sin(b * y))  # noqa: E731
    return phi(x) / phi(L)
