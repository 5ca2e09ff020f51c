"""A free elastic cube in torsional vibration, drifting and spinning slowly.

A soft elastic cube (SI units; E = 1 MPa, ν = 0.3, ρ = 1000 kg/m³, side a) floats free in a
grid with no boundary condition and no gravity. Its initial velocity superposes

* a torsional mode about z: v = τ (z − z_c) ẑ × (x − c), opposite twists of the top and
  bottom halves, carrying no momentum and no angular momentum;
* a rigid spin Ω about an oblique axis: v = Ω × (x − c);
* a rigid drift V.

With no external force, the total momentum P = Σ m_p v_p must stay V Σ m_p and the angular
momentum about the origin L = Σ m_p x_p × v_p must stay its initial value. The solver's
particle-to-grid-to-particle transfers conserve P exactly (to round-off: the grid forces sum
to zero by the partition of unity of the shape functions); with FLIP's velocity update they
conserve L only approximately, so the example measures the drift of both
(:func:`momentum_drift`). The Jaumann stress rate keeps the stress objective under the spin.
"""

from __future__ import annotations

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

__all__ = ["CubeScene", "cube_scene", "momentum_drift"]


@dataclass(frozen=True)
class CubeScene(UnitScene):
    side: float  # a (m)
    center: np.ndarray  # initial centre c (m)
    twist_rate: float  # τ (1/(m s))
    spin: np.ndarray  # Ω (rad/s)
    drift: np.ndarray  # V (m/s)
    period: float  # estimate of the torsional period 2a / c_s (s), c_s = sqrt(G/ρ)
    momentum: np.ndarray  # exact initial P of the continuum velocity field, from the particles (kg m/s)


def cube_scene(cells: int = 8, ppc: int = 2, side: float = 0.2, E: float = 1e6, nu: float = 0.3,
               density: float = 1000.0, twist_speed: float = 0.5, spin=(0.0, 2.0, 3.0), drift=(0.2, 0.0, 0.1),
               scheme: str = "MUSL", precision: str = "float64", device: str | None = None, energy: bool = True,
               cfl: float = 0.5, margin_cells: int | None = None) -> CubeScene:
    """The cube of this module with ``cells`` grid cells along each edge.

    Args:
        twist_speed: largest torsional velocity (m/s), at the cube's top and bottom corners.
        spin: rigid angular velocity Ω (rad/s). drift: rigid velocity V (m/s).
        margin_cells: empty cells around the cube on every side (room for drift and spin);
            default half the edge plus two cells.
    """
    if int(cells) != cells or cells < 2:
        raise ValueError(f"cells along the cube's edge must be an integer >= 2, got {cells!r}")
    dx = side / cells
    m = int(margin_cells) if margin_cells is not None else (cells + 1) // 2 + 2
    n = cells + 2 * m
    grid = Grid(cell_size=dx, cells=(n, n, n), origin=(0.0, 0.0, 0.0))  # every face free
    lo = np.full(3, m * dx)
    c = lo + side / 2
    # |v| of the twist is largest at a top corner: τ (a/2) (a/√2)
    tau = twist_speed / (side / 2 * side / np.sqrt(2))
    omega = np.asarray(spin, dtype=float)
    V = np.asarray(drift, dtype=float)

    def velocity(x):
        r = x - c
        twist = tau * r[:, 2:3] * np.cross(np.array([0.0, 0.0, 1.0]), r)
        return twist + np.cross(omega, r) + V

    body = Body(Box(tuple(lo), tuple(lo + side)), Hypoelastic(E=E, nu=nu, rate="jaumann"), density=density,
                ppc=ppc, velocity=velocity, name="cube")
    s = body.sample(dx, grid.origin)
    P = np.sum(s["mass"][:, None] * s["v"], axis=0)
    G = E / (2 * (1 + nu))
    period = 2 * side / np.sqrt(G / density)
    config = SolverConfig(physics=PhysicsConfig(scheme=scheme, dt=None, cfl=cfl, precision=precision),
                          run=RunConfig(energy=energy),
                          device=device)
    return CubeScene(grid, [body], config, SI, side, c, tau, omega, V, float(period), P)


def momentum_drift(frames) -> dict[str, float]:
    """Conservation figures over recorded frames (:class:`~warpmpm.io.Frame`).

    Returns ``momentum_drift``: max_t |P(t) − P(0)| / |P(0)|; ``angular_momentum_drift``:
    max_t |L(t) − L(0)| / |L(0)| with L about the origin; ``angular_momentum_drift_com``:
    the same for the angular momentum about the moving centre of mass, L_c = L − X × P;
    plus the initial ``momentum`` and ``angular_momentum`` vectors.
    """
    P = np.array([fr.momentum() for fr in frames])
    L = np.array([fr.angular_momentum() for fr in frames])
    mass = float(np.sum(frames[0].mass))
    X = np.array([np.sum(fr.mass[:, None] * fr.x.astype(np.float64), axis=0) / mass for fr in frames])
    Lc = L - np.cross(X, P)
    rel = lambda a: float(np.max(np.linalg.norm(a - a[0], axis=1)) / np.linalg.norm(a[0]))  # noqa: E731
    return {"momentum_drift": rel(P), "angular_momentum_drift": rel(L), "angular_momentum_drift_com": rel(Lc),
            "momentum": P[0].tolist(), "angular_momentum": L[0].tolist()}
