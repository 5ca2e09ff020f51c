"""Solid shapes that bodies are filled from, and the particle generator.

Every shape answers ``contains(points) -> bool mask`` and ``bounds() -> (lo, hi)``.
:func:`fill` places k×k×k particles per grid cell at the centres of the cell's k³
sub-cells and keeps those inside the shape; each gets the sub-cell's volume (Δx/k)³.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .checks import integer, positive, real_array, vec3

__all__ = ["Box", "Sphere", "Cylinder", "Points", "Lattice", "fill", "fill_slabs", "particles_per_cell"]


def _vec3(value, name: str) -> np.ndarray:
    return vec3(value, name)


@dataclass(frozen=True)
class Box:
    """Axis-aligned box [lo, hi) (length)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def __post_init__(self):
        lo, hi = _vec3(self.lo, "Box.lo"), _vec3(self.hi, "Box.hi")
        if np.any(hi <= lo):
            raise ValueError(f"Box.hi must exceed Box.lo on every axis, got lo={self.lo}, hi={self.hi}")

    def bounds(self):
        return np.asarray(self.lo, float), np.asarray(self.hi, float)

    def contains(self, x: np.ndarray) -> np.ndarray:
        lo, hi = self.bounds()
        return np.all((x >= lo) & (x < hi), axis=1)


@dataclass(frozen=True)
class Sphere:
    """Ball of ``radius`` about ``center`` (length)."""

    center: tuple[float, float, float]
    radius: float

    def __post_init__(self):
        _vec3(self.center, "Sphere.center")
        positive(self.radius, "Sphere.radius")

    def bounds(self):
        c = np.asarray(self.center, float)
        return c - self.radius, c + self.radius

    def contains(self, x: np.ndarray) -> np.ndarray:
        return np.sum((x - np.asarray(self.center, float)) ** 2, axis=1) < self.radius**2


@dataclass(frozen=True)
class Cylinder:
    """Circular cylinder: base centre ``base``, unit ``axis`` direction, ``radius``, ``length``."""

    base: tuple[float, float, float]
    axis: tuple[float, float, float]
    radius: float
    length: float

    def __post_init__(self):
        _vec3(self.base, "Cylinder.base")
        a = _vec3(self.axis, "Cylinder.axis")
        if np.linalg.norm(a) == 0:
            raise ValueError("Cylinder.axis must be a non-zero vector")
        positive(self.radius, "Cylinder.radius")
        positive(self.length, "Cylinder.length")

    def _axis(self):
        a = np.asarray(self.axis, float)
        return a / np.linalg.norm(a)

    def bounds(self):
        b, a = np.asarray(self.base, float), self._axis()
        top = b + self.length * a
        # extent of the end discs along each axis: r * sqrt(1 - a_i^2)
        r = self.radius * np.sqrt(np.clip(1.0 - a**2, 0.0, 1.0))
        return np.minimum(b, top) - r, np.maximum(b, top) + r

    def contains(self, x: np.ndarray) -> np.ndarray:
        d = x - np.asarray(self.base, float)
        a = self._axis()
        # written out per row: a matrix product rounds differently with the row count (BLAS
        # kernels), and a point's answer must not depend on the slab it is tested in
        s = d[:, 0] * a[0] + d[:, 1] * a[1] + d[:, 2] * a[2]
        radial = d - np.outer(s, a)
        return (s >= 0) & (s < self.length) & (np.sum(radial**2, axis=1) < self.radius**2)


@dataclass(frozen=True, eq=False)
class Points:
    """Explicit particles: ``positions`` (n, 3) (length) and ``volumes`` (n,) or one volume
    for all (length³), each finite and > 0."""

    positions: np.ndarray
    volumes: np.ndarray | float

    def __post_init__(self):
        x = real_array(self.positions, "Points.positions", (None, 3))
        if len(x) == 0:
            raise ValueError("Points.positions is empty: give at least one particle, shape (n, 3) with n >= 1")
        vol = real_array(self.volumes, "Points.volumes")
        if vol.ndim == 0:
            vol = np.full(len(x), float(vol))
        elif vol.shape != (len(x),):
            raise ValueError(f"Points.volumes must be one number or one per particle, shape ({len(x)},) "
                             f"like Points.positions {x.shape}, got shape {vol.shape}")
        if not np.all(vol > 0):
            i = int(np.argmax(~(vol > 0)))
            raise ValueError(f"Points.volumes must be > 0, got {vol[i]!r} at index {i}")
        object.__setattr__(self, "positions", x)
        object.__setattr__(self, "volumes", np.array(vol))


def particles_per_cell(ppc) -> np.ndarray:
    """``ppc`` (an int k, or three ints kx, ky, kz, each >= 1) as an int array of shape (3,)."""
    if isinstance(ppc, (tuple, list, np.ndarray)):
        items = list(np.asarray(ppc, dtype=object).ravel()) if not isinstance(ppc, (tuple, list)) else list(ppc)
        if len(items) != 3:
            raise ValueError(f"ppc (particles per cell per axis) must be one integer or three, got {ppc!r}")
    else:
        items = [ppc] * 3
    try:
        return np.array([integer(k, "ppc (particles per cell per axis)", 1) for k in items], dtype=int)
    except TypeError:
        raise TypeError(f"ppc (particles per cell per axis) must be an integer >= 1 or three of them, got {ppc!r}") from None


def fill(shape, cell_size: float, ppc, origin=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Particle positions (n, 3) and volumes (n,) filling ``shape``.

    Args:
        shape: a :class:`Box`, :class:`Sphere`, :class:`Cylinder` or :class:`Points`.
        cell_size: grid cell size Δx (length).
        ppc: particles per cell per axis, k (an int, or three ints for kx, ky, kz).
        origin: grid origin, so that particles sit at the same places in every cell.
    """
    if isinstance(shape, Points):
        return shape.positions.copy(), shape.volumes.copy()
    (_, x, vol), = _slabs(shape, cell_size, ppc, origin, None)
    return x, vol


#: lattice points (before the shape's mask) of one slab of :func:`fill_slabs` by default, and
#: the rows of a :class:`Points` shape's slabs: about 1e6 particles, ~140 MB of their fields
SLAB_POINTS = 1 << 20


def fill_slabs(shape, cell_size: float, ppc, origin=(0.0, 0.0, 0.0), planes: int | None = None):
    """:func:`fill`'s particles in slabs along axis 0, so that a body can be visited without
    holding all of its particles: yields ``(first, x, vol)`` per non-empty slab, ``first`` the
    index of the slab's first particle in :func:`fill`'s output, ``x`` (k, 3) and ``vol`` (k,)
    those of :func:`fill` for indices ``first`` .. ``first + k - 1``; the slabs put together are
    :func:`fill`'s output, bit for bit.

    Args:
        shape, cell_size, ppc, origin: as for :func:`fill`.
        planes: lattice planes (sub-cell centres of one axis-0 coordinate) a slab spans, >= 1;
            None: as many as :data:`SLAB_POINTS` lattice points hold (at least one). A
            :class:`Points` shape's slabs are :data:`SLAB_POINTS` rows of its arrays (views, not
            copies) whatever ``planes`` says.

    Raises ``ValueError`` (once the slabs are spent) when the shape holds no particle."""
    if planes is not None:
        planes = integer(planes, "fill_slabs: planes (lattice planes a slab)", 1)
    return _slabs(shape, cell_size, ppc, origin, planes if planes is not None else "auto")


class Lattice:
    """A shape's sub-cell-centre lattice (:func:`fill`'s, before the shape's mask) cut into
    slabs of ``step`` axis-0 planes: the fixed enumeration of a body's slabs that
    :func:`fill_slabs` walks and that the ranks of a decomposed run share out.

    Attributes:
        axes: per axis, the lattice's coordinates (length), 1-D; the lattice is their
            Cartesian product in C order (axis 0 outermost).
        volume: each particle's volume (Δx³/(kx ky kz)) (length³).
        step: axis-0 planes a slab; ``n_slabs`` the slabs (at least one).
    """

    def __init__(self, shape, cell_size, ppc, origin, planes):
        k = particles_per_cell(ppc)
        origin = np.asarray(origin, float)
        lo, hi = shape.bounds()
        c_lo = np.floor((lo - origin) / cell_size).astype(int)
        c_hi = np.ceil((hi - origin) / cell_size).astype(int)
        self.shape, self.axes = shape, []
        for d in range(3):
            cells = np.arange(c_lo[d], c_hi[d])
            sub = (np.arange(k[d]) + 0.5) / k[d]
            self.axes.append(origin[d] + cell_size * (cells[:, None] + sub[None, :]).ravel())
        self.volume = cell_size**3 / np.prod(k)
        n0 = len(self.axes[0])
        plane = len(self.axes[1]) * len(self.axes[2])
        step = n0 if planes is None else max(1, SLAB_POINTS // max(plane, 1)) if planes == "auto" else planes
        self.step = max(step, 1)
        self.n_slabs = len(range(0, max(n0, 1), self.step))

    def planes_of(self, j: int) -> tuple[int, int]:
        """The axis-0 planes [i0, i1) of slab ``j``."""
        i0 = j * self.step
        return i0, min(i0 + self.step, len(self.axes[0]))

    def mask(self, i0: int, i1: int, j0: int = 0, j1: int | None = None, k0: int = 0, k1: int | None = None):
        """The lattice points of axis-0 planes [i0, i1), axis-1 rows [j0, j1) and axis-2
        columns [k0, k1) (None: to the end), C order, (k, 3) (length), and whether the shape
        holds each, (k,) bool."""
        grid = self.points(i0, i1, j0, j1, k0, k1)
        return grid, self.shape.contains(grid)

    def points(self, i0: int, i1: int, j0: int = 0, j1: int | None = None, k0: int = 0, k1: int | None = None):
        """:meth:`mask`'s lattice points alone, (k, 3) (length)."""
        return np.stack(np.meshgrid(self.axes[0][i0:i1], self.axes[1][j0:j1], self.axes[2][k0:k1], indexing="ij"),
                        axis=-1).reshape(-1, 3)


def _slabs(shape, cell_size, ppc, origin, planes):
    """:func:`fill_slabs` with ``planes`` an int, ``"auto"`` or None (one slab of all)."""
    if isinstance(shape, Points):
        n = len(shape.positions)
        for first in range(0, n, SLAB_POINTS):
            yield first, shape.positions[first:first + SLAB_POINTS], shape.volumes[first:first + SLAB_POINTS]
        return
    lattice = Lattice(shape, cell_size, ppc, origin, planes)
    first = 0
    for j in range(lattice.n_slabs):
        # the lattice's C order (axis 0 outermost) makes each range of axis-0 planes one run of
        # fill's rows; contains() tests each row alone, so a slab keeps exactly its own rows
        grid, inside = lattice.mask(*lattice.planes_of(j))
        x = grid[inside]
        if len(x):
            yield first, x, np.full(len(x), lattice.volume)
            first += len(x)
    if first == 0:
        raise empty_shape(shape, cell_size, ppc)


def empty_shape(shape, cell_size, ppc) -> ValueError:
    """The error for a shape whose lattice holds no particle."""
    return ValueError(f"{shape!r} holds no particle (an empty particle set) at cell size {cell_size} and "
                      f"ppc={ppc!r} particles per cell per axis: particles sit at sub-cell centres, so make the "
                      f"shape larger, or raise ppc, or use a smaller Grid.cell_size")
