"""The uniform background grid and its boundary conditions on nodes.

Units: lengths in the scene's length unit (e.g. m), velocities in length/time.
Node (i, j, k) sits at ``origin + cell_size * (i, j, k)``; a grid of ``cells = (nx, ny, nz)``
has ``(nx + 1, ny + 1, nz + 1)`` nodes and covers ``[origin, origin + cell_size * cells]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Mapping

import numpy as np

from .checks import real, real_array, vec3

__all__ = ["Grid", "BoundaryCondition", "FACES"]

FACES = ("x-", "x+", "y-", "y+", "z-", "z+")
BoundaryKind = Literal["fixed", "roller", "free", "periodic"]


@dataclass(frozen=True)
class BoundaryCondition:
    """A condition on all grid nodes of one domain face.

    Attributes:
        kind: ``"fixed"`` — every velocity component prescribed (default zero) and every
            acceleration component zero; ``"roller"`` (symmetry) — the velocity component
            normal to the face prescribed (default zero) and its acceleration zero, the
            tangential components free; ``"free"`` — nothing imposed; ``"periodic"`` — the
            face is identified with the opposite one (both faces of the axis must say so): the
            nodes of the upper face are images of those of the lower face, and particles that
            leave through one face come back through the other.
        velocity: prescribed velocity (length/time). For ``"fixed"`` a 3-vector (or a scalar
            applied to every component); for ``"roller"`` the normal component (a scalar).
            Non-zero values do work on the system, booked as boundary work in the ledger.
            Faces that meet must agree on the components both prescribe at their shared nodes
            (the Simulation refuses two values for one component there).
    """

    kind: BoundaryKind = "fixed"
    velocity: float | tuple[float, float, float] = 0.0

    def __post_init__(self):
        if not isinstance(self.kind, str):
            raise TypeError(f"BoundaryCondition.kind must be a string: 'fixed', 'roller', 'free' or 'periodic', "
                            f"got {self.kind!r}")
        if self.kind not in ("fixed", "roller", "free", "periodic"):
            raise ValueError(
                f"unknown boundary kind {self.kind!r}: choose 'fixed', 'roller', 'free' or 'periodic'"
            )
        vel = real_array(self.velocity, "boundary velocity (BoundaryCondition.velocity)", finite_only=False)
        if self.kind == "roller" and vel.ndim != 0:
            raise ValueError("a roller prescribes only the normal velocity: give a scalar")
        if vel.ndim not in (0, 1) or (vel.ndim == 1 and vel.shape != (3,)):
            raise ValueError(f"boundary velocity must be a scalar or a 3-vector, got {self.velocity!r}")
        if not np.all(np.isfinite(vel)):
            raise ValueError(f"boundary velocity must be finite, got {self.velocity!r}")
        if self.kind in ("periodic", "free") and np.any(vel != 0):
            raise ValueError(f"a {self.kind} face prescribes no velocity: leave BoundaryCondition.velocity at 0, "
                             f"got {self.velocity!r}")


@dataclass(frozen=True)
class Grid:
    """A uniform 3D grid of cubic cells.

    Attributes:
        cell_size: edge length of a cell, Δx (length); must be > 0.
        cells: number of cells along x, y and z (each >= 1).
        origin: position of node (0, 0, 0) (length).
        boundaries: condition per domain face (``"x-"``, ``"x+"``, ``"y-"``, ``"y+"``,
            ``"z-"``, ``"z+"``), either a :class:`BoundaryCondition` or its kind as a string.
            Faces not named are free.
    """

    cell_size: float
    cells: tuple[int, int, int]
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    boundaries: Mapping[str, BoundaryCondition | str] = field(default_factory=dict)

    def __post_init__(self):
        cell_size = real(self.cell_size, "Grid.cell_size")
        if not (np.isfinite(cell_size) and cell_size > 0):
            raise ValueError(f"Grid.cell_size must be a positive length, got {self.cell_size!r}")
        object.__setattr__(self, "cell_size", cell_size)
        if isinstance(self.cells, (str, bytes)) or not hasattr(self.cells, "__len__"):
            raise TypeError(f"Grid.cells must be three integers >= 1 (cells along x, y, z), e.g. (10, 1, 1), "
                            f"got {self.cells!r}")
        if len(self.cells) != 3:
            raise ValueError(f"Grid.cells must be three integers >= 1, got {self.cells!r}")
        try:
            cells = tuple(int(real(c, "Grid.cells")) for c in self.cells)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"Grid.cells must be three integers >= 1, got {self.cells!r}") from None
        if any(c < 1 for c in cells) or any(c != c0 for c, c0 in zip(cells, self.cells)):
            raise ValueError(f"Grid.cells must be three integers >= 1, got {self.cells!r}")
        object.__setattr__(self, "cells", cells)
        try:
            origin = tuple(float(o) for o in vec3(self.origin, "Grid.origin"))
        except (TypeError, ValueError):
            raise ValueError(f"Grid.origin must be three finite numbers, got {self.origin!r}") from None
        object.__setattr__(self, "origin", origin)
        if not isinstance(self.boundaries, Mapping):
            raise TypeError(f"Grid.boundaries must map faces ({', '.join(FACES)}) to conditions, "
                            f"e.g. {{'x-': 'fixed'}}, got {self.boundaries!r}")
        bcs = {}
        for face, bc in dict(self.boundaries).items():
            if face not in FACES:
                raise ValueError(f"unknown grid face {face!r}: faces are {', '.join(FACES)}")
            bcs[face] = BoundaryCondition(bc) if isinstance(bc, str) else bc
            if not isinstance(bcs[face], BoundaryCondition):
                from .contact import FrictionWall  # (here: contact imports the grid's modules)

                hint = ""
                if isinstance(bc, FrictionWall):  # a boundary object, not a face condition
                    hint = (f"; a FrictionWall goes to Simulation(..., boundaries=[FrictionWall({face!r}, mu=...)]), "
                            f"with the grid's face left free")
                raise TypeError(f"boundary for face {face!r} must be a BoundaryCondition or a kind string "
                                f"('fixed', 'roller', 'free', 'periodic'), got {type(bc).__name__}{hint}")
        object.__setattr__(self, "boundaries", bcs)
        for axis in "xyz":
            lo, hi = (bcs.get(axis + side, BoundaryCondition("free")).kind == "periodic" for side in "-+")
            if lo != hi:
                raise ValueError(f"periodic faces come in pairs: set both '{axis}-' and '{axis}+' to 'periodic' "
                                 f"(one is {'periodic' if lo else bcs.get(axis + '-', BoundaryCondition('free')).kind!r}, "
                                 f"the other {'periodic' if hi else bcs.get(axis + '+', BoundaryCondition('free')).kind!r})")

    @property
    def nodes(self) -> tuple[int, int, int]:
        """Node counts along x, y, z: ``cells + 1``."""
        return tuple(c + 1 for c in self.cells)

    @property
    def lower(self) -> np.ndarray:
        """Lower corner of the domain (length), shape (3,)."""
        return np.asarray(self.origin)

    @property
    def upper(self) -> np.ndarray:
        """Upper corner of the domain (length), shape (3,)."""
        return self.lower + self.cell_size * np.asarray(self.cells)

    @property
    def has_constraints(self) -> bool:
        """Whether any face carries a fixed or roller condition."""
        return any(bc.kind in ("fixed", "roller") for bc in self.boundaries.values())

    @property
    def periodic(self) -> tuple[bool, bool, bool]:
        """Per axis, whether its two faces are periodic (identified with each other)."""
        return tuple(self.boundaries.get(a + "-", BoundaryCondition("free")).kind == "periodic" for a in "xyz")
