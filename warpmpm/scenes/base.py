"""What the scenes with units return beside their own quantities."""

from __future__ import annotations

from dataclasses import dataclass

from ..fields import Units
from ..grid import Grid
from ..solver import SolverConfig

__all__ = ["UnitScene"]


@dataclass(frozen=True)
class UnitScene:
    """A scene's grid, bodies and :class:`~warpmpm.SolverConfig` (what ``Simulation`` takes),
    and the units its numbers are in."""

    grid: Grid
    bodies: list
    config: SolverConfig
    units: Units
