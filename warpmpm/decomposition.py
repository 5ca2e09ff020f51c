"""Domain decomposition of the uniform grid over MPI ranks: which cells, nodes and particles
each rank owns, and which nodes it holds as ghosts.

The grid's cells are split into ``ranks = (px, py, pz)`` blocks (as even as the cell counts
allow); rank r sits at block coordinates ``np.unravel_index(r, ranks)`` (C order). A rank
owns the particles whose cell lies in its block and the nodes of the padded grid
(:attr:`warpmpm.model.Model.nodes`) between its block's lower corner and the next block's
(the first and last blocks along an axis also own the ghost layers outside the grid's faces),
so that the owned node ranges partition the padded grid. Its *box* is the owned nodes widened
by ``halo`` = stencil − 1 nodes on every side (1 for the linear hat, 2 for the 3-node stencils of
uGIMP and the quadratic B-spline), and with surface loads, which act off the particles, the layers
their offsets need (:func:`load_layers`; one for offsets below a cell, as a face load's half spacing): every node
a particle of the block, or a surface load's point of action, reaches at the start of a step
lies in the box. A
rank allocates its grid arrays for its box only (:class:`~warpmpm.state.State`).

Particles are assigned with the particle kernels' own arithmetic (``(x − origin)·(1/Δx)`` in
the run's precision, then the floor), so the host's owner and the kernels' stencil never
disagree about a particle on a cell face.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Decomposition", "Domain", "choose_ranks", "launched_world", "load_layers", "shell"]

# the process counts that MPI launchers (MPICH's and Intel's hydra, Open MPI, PMIx, MVAPICH) put
# in each process's environment: read before importing mpi4py, which one process never needs
_LAUNCHER_SIZE = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "PMIX_SIZE", "MV2_COMM_WORLD_SIZE")


@dataclass(frozen=True)
class Decomposition:
    """How a run is split over MPI ranks.

    Attributes:
        comm: an ``mpi4py`` communicator (``MPI.COMM_WORLD``); its size is the rank count.
        ranks: blocks along x, y, z (their product is the communicator's size), or None to
            choose them from the rank count and the bodies' extent (:func:`choose_ranks`).
        halo: how grid slabs travel between ranks (:data:`warpmpm.halo.TRANSPORTS`):
            ``"views"`` (CPU: numpy views), ``"staged"`` (packed on the device, through pinned
            host buffers), ``"device"`` (packed device buffers handed to a CUDA-aware MPI) or
            ``"auto"``; None reads the environment's ``WARPMPM_HALO``, else ``"auto"``.
            ``sim.communication["transport"]`` says which was taken and why.
        overlap: whether the node kernel that follows an exchange runs on the nodes the
            exchange leaves alone (:attr:`Domain.core`) while its messages are in flight
            (:mod:`warpmpm.halo`); False waits for every exchange before the next launch. The
            same particles bit for bit either way. ``sim.communication["overlap"]`` reports it.
    """

    comm: object
    ranks: tuple[int, int, int] | None = None
    halo: str | None = None
    overlap: bool = True

    def __post_init__(self):
        from .halo import TRANSPORTS

        if self.halo is not None and self.halo not in TRANSPORTS:
            raise ValueError(f"Decomposition.halo must be one of {', '.join(map(repr, TRANSPORTS))} or None, "
                             f"got {self.halo!r}")
        if not isinstance(self.overlap, bool):
            raise TypeError(f"Decomposition.overlap must be True or False, got {self.overlap!r}")


def launched_world():
    """``MPI.COMM_WORLD`` when this process was started by ``mpiexec -n N`` with N > 1 (the
    launcher's environment says so), else None, without importing mpi4py."""
    import os

    sizes = [int(os.environ[k]) for k in _LAUNCHER_SIZE if os.environ.get(k, "").isdigit()]
    if not sizes or max(sizes) < 2:
        return None
    try:
        from mpi4py import MPI
    except ImportError:
        raise ImportError("started by mpiexec with several processes, but mpi4py is missing: "
                          "pip install 'warpmpm[mpi]' (mpi4py and mpich)") from None
    return MPI.COMM_WORLD if MPI.COMM_WORLD.Get_size() > 1 else None


_RUN_COMM_KEY = None  # the attribute key under which a communicator keeps its runs' duplicate


def run_comm(comm):
    """The duplicate of ``comm`` that the decomposed runs on ``comm`` talk over, so that their
    messages never meet the caller's. It is made once and kept on ``comm`` as an attribute (and
    freed with it): a duplicate per Simulation would use up the MPI library's communicators (a
    thousand or so in MPICH) in a script that builds many runs. The runs on one communicator
    may share it, since each completes its messages before its call returns. A collective."""
    global _RUN_COMM_KEY
    from mpi4py import MPI

    if _RUN_COMM_KEY is None:
        _RUN_COMM_KEY = MPI.Comm.Create_keyval(delete_fn=lambda _, __, dup: dup.Free())
    dup = comm.Get_attr(_RUN_COMM_KEY)
    if dup is None:  # the same on every rank: every rank builds the same runs on comm
        dup = comm.Dup()
        comm.Set_attr(_RUN_COMM_KEY, dup)
    return dup


def choose_ranks(size: int, cells, extent=None, periodic=(False, False, False),
                 min_cells: int = 2) -> tuple[int, int, int]:
    """Blocks (px, py, pz) with px·py·pz = ``size`` that cut the fewest nodes: the smallest
    total area of the cuts through the cells the bodies occupy (``extent``: cells along each
    axis, default the grid's ``cells``), each block at least ``min_cells`` cells thick (2, or
    the ghost layers' width if wider), no periodic axis split. Ties go to cuts across the
    longest axis."""
    cells = np.asarray(cells, dtype=np.int64)
    ext = cells if extent is None else np.maximum(np.asarray(extent, dtype=np.int64), 1)
    best, best_key = None, None
    for px in range(1, size + 1):
        if size % px:
            continue
        for py in range(1, size // px + 1):
            if (size // px) % py:
                continue
            p = np.array([px, py, size // (px * py)])
            if np.any((p > 1) & ((cells < min_cells * p) | np.asarray(periodic, dtype=bool))):
                continue
            area = sum(int(p[a] - 1) * int(np.prod(np.delete(ext, a))) for a in range(3))
            key = (area, tuple(-int(p[a]) for a in np.argsort(-ext, kind="stable")))
            if best_key is None or key < best_key:
                best, best_key = tuple(int(q) for q in p), key
    if best is None:
        raise ValueError(f"{size} ranks cannot split a grid of {cells.tolist()} cells into blocks of at least "
                         f"{min_cells} cells along each non-periodic axis: use fewer ranks or more cells")
    return best


def _split(n: int, parts: int) -> np.ndarray:
    """Cell bounds of ``parts`` blocks as even as ``n`` cells allow, shape (parts + 1,)."""
    return np.array([(k * n) // parts for k in range(parts + 1)], dtype=np.int64)


def _intersect(a, b):
    """The intersection of two boxes ((lo, hi) per axis), or None when it is empty."""
    out = tuple((max(a[d][0], b[d][0]), min(a[d][1], b[d][1])) for d in range(3))
    return None if any(lo >= hi for lo, hi in out) else out


class Domain:
    """The decomposition of a :class:`~warpmpm.model.Model`'s grid over ``size`` ranks seen from
    ``rank``.

    Attributes:
        ranks: blocks along each axis; ``coords`` this rank's block coordinates.
        bounds: per axis, the blocks' cell bounds (px + 1,) on the grid without ghost layers.
        halo: ghost node layers around each block (stencil − 1, plus :func:`load_layers`).
        owned, box: per rank, its owned nodes and its box (owned + ghosts) on the padded grid,
            ((lo, hi) per axis), node indices.
        neighbours: ranks sharing nodes with this one, ascending; ``ghosts_of[s]`` the nodes
            this rank holds as ghosts that s owns, ``shared_with[s]`` the nodes this rank owns
            that s holds as ghosts (boxes, or None when empty).
        core: the nodes of this rank's box that no exchange sends, receives or writes (a box,
            or None when the blocks are too thin to leave any): its owned nodes less ``halo``
            layers on every side that faces another block. Every neighbour's box ends ``halo``
            nodes inside the block, so the core meets neither a ghost nor a shared node.
    """

    def __init__(self, model, size: int, rank: int, ranks=None):
        grid = model.grid
        cells = tuple(int(c) for c in grid.cells)
        # a surface load acts off its particle (at its face, or at a given point): its stencil
        # reaches as many more layers as its offsets need (load_layers), so that no share of it
        # falls outside the box of the rank that owns the particle
        offset_loads = any(d is not None for d in getattr(model, "body_load_offsets", ()))
        self.load_layers = load_layers(model)
        self.halo = int(model.shape.stencil) - 1 + self.load_layers
        if ranks is None:
            ranks = choose_ranks(size, cells, _extent_cells(model), grid.periodic, min_cells=max(2, self.halo))
        try:
            ranks = tuple(int(r) for r in ranks)
        except (TypeError, ValueError):
            raise ValueError(f"ranks must be three positive integers (blocks along x, y, z), got {ranks!r}") from None
        if len(ranks) != 3 or min(ranks) < 1:
            raise ValueError(f"ranks must be three positive integers (blocks along x, y, z), got {ranks!r}")
        if int(np.prod(ranks)) != size:
            raise ValueError(f"ranks={ranks} makes {int(np.prod(ranks))} blocks, the communicator has {size} ranks: "
                             f"their product must equal the number of MPI processes (mpiexec -n)")
        for a in range(3):
            if ranks[a] > 1 and grid.periodic[a]:
                raise ValueError(f"periodic axis {'xyz'[a]} cannot be split over ranks yet: "
                                 f"keep ranks[{a}] = 1")
            thin = cells[a] // ranks[a]
            if ranks[a] > 1 and thin < max(2, self.halo):
                why = "the shape function's ghost layers" + (f" ({self.load_layers} more for the surface loads' points "
                                                             f"of action)" if offset_loads else "")
                raise ValueError(f"ranks={ranks}: blocks of {thin} cell(s) along {'xyz'[a]} are thinner than the "
                                 f"{max(2, self.halo)} cells {why} need: use fewer ranks along {'xyz'[a]} or more "
                                 f"cells")
        self.ranks, self.size, self.rank = ranks, size, rank
        self.coords = tuple(int(c) for c in np.unravel_index(rank, ranks))
        self.bounds = [_split(cells[a], ranks[a]) for a in range(3)]
        self.pad = int(model.pad)
        self.nodes = tuple(int(n) for n in model.nodes)
        self.owned = [self._owned(tuple(int(c) for c in np.unravel_index(r, ranks))) for r in range(size)]
        self.box = [tuple((max(0, lo - self.halo), min(n, hi + self.halo)) for (lo, hi), n in zip(own, self.nodes))
                    for own in self.owned]
        self.ghosts_of, self.shared_with = {}, {}
        for s in range(size):
            if s == rank:
                continue
            g = _intersect(self.box[rank], self.owned[s])
            o = _intersect(self.owned[rank], self.box[s])
            if g is not None or o is not None:
                self.ghosts_of[s], self.shared_with[s] = g, o
        self.neighbours = sorted(self.ghosts_of)
        own = self.owned[rank]
        core = tuple((own[a][0] + self.halo if self.coords[a] > 0 else lo,
                      own[a][1] - self.halo if self.coords[a] < ranks[a] - 1 else hi)
                     for a, (lo, hi) in enumerate(self.box[rank]))
        self.core = None if any(lo >= hi for lo, hi in core) else core
        P = model.precision
        self._dtype = np.float32 if P.name == "float32" else np.float64
        self._origin = np.asarray(model.origin, dtype=self._dtype)
        self._inv_dx = self._dtype(model.inv_dx)

    def _owned(self, coords):
        out = []
        for a in range(3):
            k, b = coords[a], self.bounds[a]
            lo = 0 if k == 0 else int(b[k]) + self.pad
            hi = self.nodes[a] if k == self.ranks[a] - 1 else int(b[k + 1]) + self.pad
            out.append((lo, hi))
        return tuple(out)

    @property
    def my_box(self):
        return self.box[self.rank]

    def box_slices(self, box=None) -> tuple[slice, slice, slice]:
        """Index slices of a box (default this rank's) on arrays of the whole padded grid (a
        rank's own arrays hold its box only: subtract its lower corner)."""
        box = self.my_box if box is None else box
        return tuple(slice(lo, hi) for lo, hi in box)

    def owner(self, x: np.ndarray) -> np.ndarray:
        """The rank owning each position (n, 3): the block of its cell, by the particle
        kernels' arithmetic; positions outside the grid go to the nearest block along each
        axis, and non-finite ones get −1 (they stay where they are)."""
        x = np.asarray(x)
        with np.errstate(invalid="ignore", over="ignore"):
            xg = (x.astype(self._dtype, copy=False) - self._origin) * self._inv_dx
            finite = np.all(np.isfinite(xg), axis=1)
            xg = np.where(finite[:, None], xg, 0)
            cell = np.floor(xg).astype(np.int64) - self.pad
        coord = np.empty_like(cell)
        for a in range(3):
            coord[:, a] = np.clip(np.searchsorted(self.bounds[a][1:-1], cell[:, a], side="right"), 0,
                                  self.ranks[a] - 1)
        r = np.ravel_multi_index(tuple(coord.T), self.ranks)
        return np.where(finite, r, -1)

    def axis_blocks(self, a: int, v: np.ndarray) -> np.ndarray:
        """The block coordinate along axis ``a`` of each coordinate ``v`` (n,) (length): what
        :meth:`owner` computes for that axis of a finite position, by the same arithmetic (it
        treats the axes apart, so a separable lattice's owners follow from its axes)."""
        with np.errstate(invalid="ignore", over="ignore"):
            xg = (np.asarray(v).astype(self._dtype, copy=False) - self._origin[a]) * self._inv_dx
            cell = np.floor(xg).astype(np.int64) - self.pad
        return np.clip(np.searchsorted(self.bounds[a][1:-1], cell, side="right"), 0, self.ranks[a] - 1)

    def cell_rule(self):
        """What :meth:`owner` computes a block with, for a device kernel to do the same:
        (origin (3,), 1/Δx) in the run's precision, and per axis the padded grid's cell indices
        where the blocks after the first begin (``bounds[a][1:-1] + pad``): a position's
        block along an axis is the number of these at or below ⌊(x − origin)·(1/Δx)⌋."""
        return self._origin, self._inv_dx, [self.bounds[a][1:-1] + self.pad for a in range(3)]

    def leaving(self, x: np.ndarray) -> np.ndarray:
        """Whether each position (n, 3) lies outside this rank's block (by the owner's
        arithmetic, along the split axes only: one pass over the particles a step);
        non-finite positions do not leave."""
        out = np.zeros(len(x), dtype=bool)
        for a in range(3):
            if self.ranks[a] == 1:
                continue
            k, b = self.coords[a], self.bounds[a]
            with np.errstate(invalid="ignore", over="ignore"):
                cell = np.floor((x[:, a] - self._origin[a]) * self._inv_dx) - self.pad
                if k > 0:
                    out |= cell < b[k]
                if k < self.ranks[a] - 1:
                    out |= cell >= b[k + 1]
        return out

    def describe(self) -> str:
        """A line saying how the grid is split and what this rank holds."""
        own = " × ".join(f"[{lo}, {hi})" for lo, hi in self.owned[self.rank])
        return (f"rank {self.rank} of {self.size} (blocks {self.ranks[0]}×{self.ranks[1]}×{self.ranks[2]}, "
                f"block {self.coords}): owns nodes {own} of the padded grid, {self.halo} ghost layer(s), "
                f"neighbours {self.neighbours}")


def shell(box, core) -> list:
    """``box`` less ``core`` (a box inside it, or None) as disjoint boxes: at most two slabs an
    axis, each axis' slabs spanning only what the earlier axes' left."""
    if core is None:
        return [box]
    out, rest = [], list(box)
    for a in range(3):
        for lo, hi in ((rest[a][0], core[a][0]), (core[a][1], rest[a][1])):
            if lo < hi:
                out.append(tuple((lo, hi) if b == a else rest[b] for b in range(3)))
        rest[a] = core[a]
    return out


# slack on the loads' offsets (cells): the kernels find a point of action's stencil from its
# rounded position, which may land on the next cell when an offset is a whole number of cells
_ROUNDING_CELLS = 1e-2


def load_layers(model) -> int:
    """The ghost layers a rank's box needs beyond the shape function's stencil − 1 for the
    surface loads (0 without them): a load acting at x_p + d_p, |d_p| ≤ D cells along each axis.

    The stencil of a point xg covers the nodes base(xg) .. base(xg) + stencil − 1 along an axis,
    base(xg) = ⌊xg − b⌋ with b = 0 for the hat's 2 nodes, ½ for the 3 nodes of uGIMP and the
    quadratic B-spline. A particle's cell lies in its rank's block, xg < H (the first node the
    next rank owns), so its stencil ends at node H + stencil − 2 at most: inside the box of
    stencil − 1 layers. Its point of action xg + d, d ≤ D, has ⌊xg + d − b⌋ < H + D − b, so its
    stencil stays in a box of stencil − 1 + e layers when D ≤ e + b (below, the base starts at
    node L − b − D, which the same e covers with room). Hence e = ⌊D − b⌋ + 1 (a little slack
    for rounding), and at least 1. A face load's offset is half a particle spacing, an explicit
    point or a curved surface's at most one spacing: e = 1 for the three-node stencils (b = ½)
    with ppc ≥ 1 and for the hat with ppc ≥ 2; the hat's offsets of a whole cell (ppc = 1, from
    about 0.99 Δx with the slack) and coarser particles (``Points`` with volumes above Δx³) take
    more. A follower load's point of
    action x_p + F d₀ moves with the deformation, beyond any bound set here: the load scatter
    of a decomposed run counts the shares it would lose and the run stops with an error."""
    offsets = [d for d in getattr(model, "body_load_offsets", ()) if d is not None]
    if not offsets:
        return 0
    reach = max(float(np.max(np.abs(np.asarray(d, dtype=np.float64)))) for d in offsets) * float(model.inv_dx)
    b = 0.5 * (int(model.shape.stencil) - 2)
    return max(1, int(np.floor(reach - b + _ROUNDING_CELLS)) + 1)


def _extent_cells(model) -> np.ndarray:
    """Cells along each axis spanned by the bodies' initial particles."""
    return np.ceil((model.scan.x_hi - model.scan.x_lo) / model.grid.cell_size + 1.0)

