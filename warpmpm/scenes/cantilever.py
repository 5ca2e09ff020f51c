"""A slender cantilever beam in its first bending mode, and its beam-theory frequency.

An aluminium-like beam (SI units) of length L = ``slenderness`` × h and square section h × h,
clamped at x = 0 (every grid node on the x = 0 face fixed: no displacement and, through the
first cell, no rotation), free elsewhere. It starts straight and unstressed with the velocity
field of its first Euler–Bernoulli mode, v_y(x) = v_tip φ₁(x) (φ₁(L) = 1), and vibrates in
y. The reference frequency is Timoshenko's (shear deformation and rotary inertia, Cowper's
shear coefficient), :func:`~warpmpm.scenes.beams.timoshenko_cantilever_omega`; the measured
one comes from the zero crossings of the centre-of-mass y-velocity (ledger momentum).

The resolution is ``cells`` grid cells across the thickness h (Δx = h / cells), ``ppc``
particles per cell per axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from materials import Hypoelastic

from ..fields import SI
from ..geometry import Box
from ..grid import Grid
from ..particles import Body
from ..config import PhysicsConfig, RunConfig
from ..solver import SolverConfig
from .base import UnitScene
from .beams import cantilever_mode_shape, euler_bernoulli_cantilever_omega, timoshenko_cantilever_omega

__all__ = ["CantileverScene", "cantilever_scene", "zero_crossing_period"]


@dataclass(frozen=True)
class CantileverScene(UnitScene):
    length: float  # L (m)
    thickness: float  # h (m)
    E: float  # Young's modulus of the reference beam theory (Pa)
    nu: float
    density: float  # kg/m³
    v_tip: float  # initial tip velocity (m/s)
    omega: float  # Timoshenko first bending angular frequency (rad/s)
    omega_euler_bernoulli: float  # Euler–Bernoulli one (rad/s)
    period: float  # 2π / omega (s)

    @property
    def tip_amplitude(self) -> float:
        """Tip deflection amplitude v_tip / ω of the initial mode (m)."""
        return self.v_tip / self.omega


def cantilever_scene(cells: int = 4, ppc: int = 2, slenderness: float = 10.0, thickness: float = 0.1,
                     E: float = 70e9, nu: float = 0.3, density: float = 2700.0, tip_amplitude: float = 0.01,
                     material=None, scheme: str = "MUSL", precision: str = "float64", device: str | None = None,
                     energy: bool = True, cfl: float = 0.5, margin_cells: int = 2) -> CantileverScene:
    """The cantilever of this module.

    Args:
        cells: grid cells across the thickness h (>= 1); Δx = h / cells.
        ppc: particles per cell per axis.
        slenderness: L / h; L / Δx = slenderness × cells must be a whole number.
        thickness: h (m). E (Pa), nu, density (kg/m³): the elastic constants of the
            default material and of the reference beam theory.
        tip_amplitude: tip deflection amplitude (m) of the initial mode, v_tip = ω × it;
            keep it small against h for linear vibration.
        material: the beam's :class:`~warpmpm.Material`; default ``Hypoelastic(E, nu)``.
        scheme, precision, device, energy, cfl: passed to :class:`~warpmpm.SolverConfig`
            (Δt = cfl × Δx / (c + |v|)).
        margin_cells: free grid cells around the beam in y and beyond its tip.
    """
    if int(cells) != cells or cells < 1:
        raise ValueError(f"cells (across the thickness) must be an integer >= 1, got {cells!r}")
    n_long = slenderness * cells
    if abs(n_long - round(n_long)) > 1e-9 or n_long < 1:
        raise ValueError(f"slenderness × cells = {n_long:g} must be a whole number of cells along the beam")
    n_long = int(round(n_long))
    h = float(thickness)
    L = slenderness * h
    dx = h / cells
    m = int(margin_cells)
    # the beam sits on whole cells: x in [0, L), y in [m Δx, m Δx + h), z in [Δx, Δx + h)
    grid = Grid(cell_size=dx, cells=(n_long + m, cells + 2 * m, cells + 2), origin=(0.0, 0.0, 0.0),
                boundaries={"x-": "fixed"})
    y0, z0 = m * dx, dx
    A, I = h * h, h**4 / 12.0
    omega = timoshenko_cantilever_omega(E, nu, density, L, A, I)
    omega_eb = euler_bernoulli_cantilever_omega(E, density, L, A, I)
    v_tip = omega * tip_amplitude

    def velocity(x):
        v = np.zeros_like(x)
        v[:, 1] = v_tip * cantilever_mode_shape(x[:, 0], L)
        return v

    mat = material if material is not None else Hypoelastic(E=E, nu=nu)
    body = Body(Box((0.0, y0, z0), (L, y0 + h, z0 + h)), mat, density=density, ppc=ppc, velocity=velocity,
                name="cantilever")
    config = SolverConfig(physics=PhysicsConfig(scheme=scheme, dt=None, cfl=cfl, precision=precision),
                          run=RunConfig(energy=energy),
                          device=device)
    return CantileverScene(grid, [body], config, SI, L, h, E, nu, density, v_tip, omega, omega_eb,
                           2 * math.pi / omega)


def zero_crossing_period(t: np.ndarray, y: np.ndarray) -> float:
    """Period from all zero crossings of ``y(t)`` (up and down): 2 × their mean spacing,
    linearly interpolated between samples; NaN with fewer than two crossings."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    s = np.sign(y)
    i = np.nonzero(s[:-1] * s[1:] < 0)[0]
    if len(i) < 2:
        return float("nan")
    tc = t[i] - y[i] * (t[i + 1] - t[i]) / (y[i + 1] - y[i])
    return float(2.0 * np.mean(np.diff(tc)))
