"""The paper's Sec. 4 problems as 3D scenes.

* Single material point (Sec. 4.1): one point of mass m = V = 1 in one cell of size L = 1,
  E = 4π², x₀ = 0.5, v₀ = 0.1; the nodes at x = 0 fixed, rollers on the four side faces.
  Exact velocity v(t) = v₀ cos(ωt), ω = sqrt(E/ρ)/L (Eq. 56), period 1.
* Axial bar (Sec. 4.2): fixed at x = 0, free at x = L, rollers on the sides so that the
  3D bar (one cell thick) is the paper's 1D bar; ν = 0, so the constrained modulus equals E.
  Mode n starts with v(x, 0) = v₀ sin(β_n x), β_n = (2n − 1)π/(2L) (Eq. 63); its exact
  frequency is ω_n = β_n c (Eq. 64) and centre-of-mass velocity v₀/(β_n L) cos(ω_n t) (Eq. 68).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from materials import Hypoelastic

from ..geometry import Box, Points
from ..grid import Grid
from ..particles import Body
from ..config import PhysicsConfig, RunConfig
from ..solver import SolverConfig

__all__ = ["SinglePointScene", "BarScene", "single_point_scene", "bar_scene"]

_ROLLER_SIDES = {"y-": "roller", "y+": "roller", "z-": "roller", "z+": "roller"}


@dataclass(frozen=True)
class SinglePointScene:
    grid: Grid
    bodies: list
    config: SolverConfig
    omega: float  # exact angular frequency (1/time)
    period: float  # exact period 2π/ω (time)
    energy: float  # exact total energy ½ m v₀²
    v0: float = 0.1  # initial velocity (length/time)
    E: float = 4 * math.pi**2  # modulus (stress)
    x0: float = 0.5  # initial position (length)

    def exact_velocity(self, t):
        """v(t) = v₀ cos(ωt) (Eq. 56)."""
        return self.v0 * np.cos(self.omega * np.asarray(t))

    def exact_com_velocity(self, t):
        """The centre-of-mass velocity: with one point, its velocity v₀ cos(ωt) (Eq. 56)."""
        return self.exact_velocity(t)


def single_point_scene(scheme: str = "USL", dt_fraction: float = 0.1, precision: str = "float64",
                       device: str | None = None, energy: bool = True, E: float = 4 * math.pi**2,
                       v0: float = 0.1, x0: float = 0.5, update_volume: bool = False) -> SinglePointScene:
    """Sec. 4.1 with Δt = ``dt_fraction`` × L/c. Volumes are held fixed by default, as in the paper."""
    if not (math.isfinite(E) and E > 0):
        raise ValueError(f"E must be a positive modulus, got {E!r}")
    if not 0.0 < x0 < 1.0:
        raise ValueError(f"x0 must lie inside the cell (0, 1), got {x0!r}")
    if not (math.isfinite(dt_fraction) and dt_fraction > 0):
        raise ValueError(f"dt_fraction must be a positive fraction of L/c, got {dt_fraction!r}")
    L, m, V = 1.0, 1.0, 1.0
    grid = Grid(cell_size=L, cells=(1, 1, 1), boundaries={"x-": "fixed", **_ROLLER_SIDES})
    body = Body(Points(np.array([[x0, 0.5, 0.5]]), V), Hypoelastic(E=E, nu=0.0), density=m / V,
                velocity=(v0, 0.0, 0.0), name="point")
    c = math.sqrt(E * V / m)
    config = SolverConfig(physics=PhysicsConfig(scheme=scheme, dt=dt_fraction * L / c, precision=precision,
                                                update_volume=update_volume),
                          run=RunConfig(energy=energy),
                          device=device)
    omega = c / L
    return SinglePointScene(grid, [body], config, omega, 2 * math.pi / omega, 0.5 * m * v0**2, v0, E, x0)


@dataclass(frozen=True)
class BarScene:
    grid: Grid
    bodies: list
    config: SolverConfig
    mode: int
    length: float  # bar length L (length)
    v0: float  # velocity amplitude (length/time)
    beta: float  # β_n (1/length), Eq. 63
    omega: float  # ω_n = β_n c (1/time), Eq. 64
    period: float  # 2π/ω_n (time)
    cells: int = 25  # cells along the bar
    ppc: int = 2  # particles per cell per axis
    E: float = 100.0  # modulus (stress)
    density: float = 1.0  # ρ (mass/length³)

    @property
    def energy(self) -> float:
        """Exact total energy of the continuum mode, ½ρA∫v₀² sin²(β_n x)dx = ρAv₀²L/4 (A = Δx²)."""
        dx = self.length / self.cells
        return self.density * dx * dx * self.v0**2 * self.length / 4

    def exact_com_velocity(self, t):
        """Centre-of-mass velocity v₀/(β_n L) cos(ω_n t) (Eq. 68)."""
        return self.v0 / (self.beta * self.length) * np.cos(self.omega * np.asarray(t))


def bar_scene(mode: int = 1, scheme: str = "USL", cells: int = 25, ppc: int = 2, length: float = 25.0,
              E: float = 100.0, density: float = 1.0, v0: float = 0.1, dt_fraction: float = 0.1,
              precision: str = "float64", device: str | None = None, energy: bool = True,
              update_volume: bool = True, margin_cells: int = 2) -> BarScene:
    """Sec. 4.2 bar of ``cells`` cells along x (Δx = length/cells), one cell thick, ``ppc``
    particles per cell per axis; Δt = ``dt_fraction`` × Δx/c. The grid extends
    ``margin_cells`` beyond the free end so the end can move out of its last cell."""
    if int(mode) != mode or mode < 1:
        raise ValueError(f"mode must be an integer >= 1, got {mode!r}")
    if int(cells) != cells or cells < 1:
        raise ValueError(f"cells must be an integer >= 1, got {cells!r}")
    if int(ppc) != ppc or ppc < 1:
        raise ValueError(f"ppc (particles per cell per axis) must be an integer >= 1, got {ppc!r}")
    if not (math.isfinite(dt_fraction) and dt_fraction > 0):
        raise ValueError(f"dt_fraction must be a positive fraction of Δx/c, got {dt_fraction!r}")
    dx = length / cells
    grid = Grid(cell_size=dx, cells=(cells + margin_cells, 1, 1), boundaries={"x-": "fixed", **_ROLLER_SIDES})
    beta = (2 * mode - 1) * math.pi / (2 * length)

    def velocity(x):
        v = np.zeros_like(x)
        v[:, 0] = v0 * np.sin(beta * x[:, 0])
        return v

    body = Body(Box((0.0, 0.0, 0.0), (length, dx, dx)), Hypoelastic(E=E, nu=0.0), density=density,
                ppc=ppc, velocity=velocity, name="bar")
    c = math.sqrt(E / density)
    config = SolverConfig(physics=PhysicsConfig(scheme=scheme, dt=dt_fraction * dx / c, precision=precision,
                                                update_volume=update_volume),
                          run=RunConfig(energy=energy),
                          device=device)
    omega = beta * c
    return BarScene(grid, [body], config, int(mode), length, v0, beta, omega, 2 * math.pi / omega,
                    int(cells), int(ppc), E, density)
