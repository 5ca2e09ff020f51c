"""Taylor impact: an elastic-perfectly-plastic (J2) bar striking a rigid, frictionless wall.

A square bar of length L and side a moves at −v₀ towards the wall x = 0 (a roller face:
zero normal velocity, free tangential sliding) and touches it at t = 0. Taylor's (1948)
rigid-plastic estimate of the final length is L₁/L₀ ≈ exp(−ρv₀²/(2σ_y)); MPM's is measured
from the particles. The plastic work Σ_p V_p w_p that the J2 material accumulates (its
internal variable ``plastic_work``) must equal the dissipation booked by the energy ledger.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from materials import J2Plasticity

from ..geometry import Box
from ..grid import Grid
from ..particles import Body
from ..config import PhysicsConfig, RunConfig
from ..solver import SolverConfig

__all__ = ["TaylorScene", "taylor_scene"]


@dataclass(frozen=True)
class TaylorScene:
    grid: Grid
    bodies: list
    config: SolverConfig
    length: float  # initial bar length L₀ (length)
    speed: float  # impact speed v₀ (length/time)
    taylor_ratio: float  # Taylor's estimate of L₁/L₀


def taylor_scene(speed: float = 0.45, cell_size: float = 0.05, length: float = 1.0, side: float = 0.25,
                 density: float = 1.0, E: float = 200.0, nu: float = 0.3, yield_stress: float = 0.5,
                 scheme: str = "MUSL", precision: str = "float64", device: str | None = None,
                 ppc: int = 2) -> TaylorScene:
    """The bar of ``length`` × ``side`` × ``side`` on a grid of ``cell_size``, with room for
    the mushroom at the impact end (the grid spans 1.6 × side either side of the axis)."""
    n_len = int(math.ceil(1.2 * length / cell_size))
    half = 1.6 * side
    n_side = int(math.ceil(2 * half / cell_size))
    origin = (0.0, -n_side * cell_size / 2, -n_side * cell_size / 2)
    grid = Grid(cell_size=cell_size, cells=(n_len, n_side, n_side), origin=origin, boundaries={"x-": "roller"})
    bar = Body(Box((0.0, -side / 2, -side / 2), (length, side / 2, side / 2)),
               J2Plasticity(E=E, nu=nu, yield_stress=yield_stress), density=density, ppc=ppc,
               velocity=(-speed, 0.0, 0.0), name="taylor bar")
    config = SolverConfig(physics=PhysicsConfig(scheme=scheme, cfl=0.4, precision=precision),
                          run=RunConfig(energy=True),
                          device=device)
    ratio = math.exp(-density * speed**2 / (2 * yield_stress))
    return TaylorScene(grid, [bar], config, length, speed, ratio)
