"""A scene's initial particles visited body by body, slab by slab, so that a rank of a
decomposed run sets up holding its own particles, the grid and one slab, never the whole
scene: :func:`scan` computes in one pass what the model needs of every particle (counts,
speeds, volumes, extents, the inside-grid check, whether there is a free surface, the masses' sum and
digest, the kinetic energy), :func:`split_scan` the same with the slabs (:class:`SlabPlan`)
shared out over the ranks, :func:`body_digest` the scene digest's hash of a body's fields,
and :func:`own_samples` and :func:`own_lattice` a rank's own particles (the latter making
only the lattice the rank's block can own), so that a rank's set-up time goes with its
share of the scene.

A source of a body's particles is a callable returning an iterator of ``(first, sample)``:
``sample`` a dict of :meth:`~warpmpm.particles.Body.sample`'s fields for the body's particles
``first`` onwards, in order. One process passes its whole sample as one chunk
(:func:`whole`); a rank passes :func:`slabs`. Both give the same values: the lattice is cut
along axis 0 only, and every field is an elementwise function of a particle's position.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np

from . import geometry
from .collective import gathered

__all__ = ["SceneScan", "SlabPlan", "scan", "split_scan", "body_digest", "own_samples", "own_lattice", "lattice_span",
           "z_before", "empty_sample", "slabs", "whole"]


def whole(sample: dict):
    """The source of a body held whole: its sample as one chunk."""
    return lambda: iter([(0, sample)])


def slabs(body, cell_size: float, origin, planes: int | None = None):
    """The source of a body streamed in slabs of ``planes`` lattice planes along axis 0 (None:
    :func:`~warpmpm.geometry.fill_slabs`'s default)."""
    def chunks():
        for first, x, vol in body.slabs(cell_size, origin, planes):
            yield first, _evaluated(body, x, vol, first)
    return chunks


def _evaluated(body, x, vol, first: int) -> dict:
    """``body.sample_at`` on a slab, its errors naming the slab's particles."""
    return _naming(body, _slab(x, first), lambda: body.sample_at(x, vol, first))


def _scanned(body, x, vol, first: int) -> dict:
    """``body.scanned_at`` on a slab (what a scan reads: the stress is left to the particles'
    owners), its errors naming the slab's particles."""
    return _naming(body, _slab(x, first), lambda: body.scanned_at(x, vol, first))


def _evaluated_own(body, x, vol, index: np.ndarray) -> dict:
    """``body.sample_at`` on a rank's own particles of a slab, ``index`` (k,) ascending their
    indices in the body (not consecutive where the rank's block cuts the slab's rows), its
    errors naming them as one process would."""
    where = (f"this rank's {len(x)} particles among particles {int(index[0])} to {int(index[-1])}",
             "on each rank's own particles")
    return _naming(body, where, lambda: body.sample_at(x, vol, int(index[0]), index=index))


def _slab(x, first: int):
    """:func:`_naming`'s ``where`` for the slab of particles ``first`` onwards at ``x``."""
    return f"the slab of particles {first} to {first + len(x) - 1}", "slab by slab"


def _naming(body, where, evaluate) -> dict:
    """``evaluate()``, its errors saying which of ``body``'s particles it was evaluated on
    (``where``: those particles, and how a decomposed run visits them): their counts and
    shapes are those of a part of the body."""
    try:
        return evaluate()
    except (TypeError, ValueError) as e:
        which, how = where
        raise type(e)(f"{e} (evaluated on {which} of body {body.name!r}: a decomposed run evaluates a body's "
                      f"functions {how})") from None


class SceneScan:
    """What the model and state need of every initial particle, over all bodies.

    Attributes:
        counts: particles per body.
        v_max: the largest initial speed |v_p| (length/time).
        volume_range: (smallest, largest) initial volume V_p (length³).
        mass_min: the smallest initial mass m_p (mass), float64 as the bodies give it.
        outside: per body, (count, first position (3,)) of its particles outside the grid's
            [lower, upper), or None where all lie inside.
        x_lo, x_hi: the particles' smallest and largest coordinates per axis (length), (3,).
        free_surface: whether a cell holding particles at the start borders an empty cell of the
            grid (periodic axes wrapped): a face the bodies can move across, where nodes of tiny
            mass appear. The occupied cells (a grid-sized array) are not kept.
        mass_sum: Σ m_p (mass), float64, of the masses in the run's precision.
        mass_sha256: sha256 (hex) of the whole scene's masses in the run's precision, in the
            scene's particle order (the bytes of their concatenation).
        kinetic: Σ m_p |v_p|² (float64, m and v in the run's precision), summed chunk by chunk.

    The first five every model needs at once; the others only a rank (and a few checks) does,
    so a scan that leaves them out (``scan(..., full=False)``: one process, whose particles
    are at hand) computes them in a second pass when one is first read. A scan shared over
    several ranks (:func:`split_scan`) computes ``mass_sha256`` alone, in a full pass of its
    own, when first read.
    """

    _LATER = ("x_lo", "x_hi", "free_surface", "mass_sum", "mass_sha256", "kinetic")

    def __init__(self, counts, v_max, volume_range, outside, later: dict | None = None, rescan=None, lazy=None,
                 mass_min: float = math.inf):
        self.counts, self.v_max, self.volume_range, self.outside = counts, v_max, volume_range, outside
        self.mass_min = mass_min
        self._later, self._rescan, self._lazy = later, rescan, lazy or {}

    def __getattr__(self, name):
        if name in SceneScan._LATER:  # only reached while the second pass has not run
            if self._later is None:
                self._later = self._rescan()
            if name not in self._later:  # a field of its own pass (``lazy``), once
                self._later[name] = self._lazy[name]()
            return self._later[name]
        raise AttributeError(name)


class _Totals:
    """The running reductions of a scan, chunk by chunk (one process's, or one rank's share):
    speeds and volumes always; with ``full`` also the extent, the occupied cells (``occupy``,
    called with each chunk's cell indices (k, 3)), the masses' digest (``digest``, a hashlib
    object, or None), their sum and the kinetic energy, in the run's precision ``dtype``."""

    def __init__(self, grid, dtype, full: bool, occupy=None, digest=None):
        self.grid, self.dtype, self.full, self.occupy, self.digest = grid, dtype, full, occupy, digest
        self.cells = np.asarray(grid.cells)
        self.v_max, self.vol_lo, self.vol_hi, self.mass_lo = 0.0, np.inf, -np.inf, np.inf
        self.x_lo, self.x_hi = np.full(3, np.inf), np.full(3, -np.inf)
        self.mass_sum = self.kinetic = 0.0

    def add(self, s: dict):
        """Take in one chunk's sample ``s``; returns (its particles outside the grid, the first
        one's position or None)."""
        grid, x = self.grid, s["x"]
        self.v_max = max(self.v_max, float(np.max(np.linalg.norm(s["v"], axis=1))))
        self.vol_lo, self.vol_hi = min(self.vol_lo, float(np.min(s["volume"]))), max(self.vol_hi,
                                                                                  float(np.max(s["volume"])))
        self.mass_lo = min(self.mass_lo, float(np.min(s["mass"])))
        # as the device holds them: in float32 a point just inside a face may round onto it
        xr = x if self.dtype == np.float64 else np.asarray(x).astype(self.dtype).astype(np.float64)
        out = np.any((xr < grid.lower) | (xr >= grid.upper), axis=1)
        n_out = int(out.sum())
        first_out = x[int(np.argmax(out))].copy() if n_out else None
        if self.full:
            self.x_lo, self.x_hi = np.minimum(self.x_lo, x.min(axis=0)), np.maximum(self.x_hi, x.max(axis=0))
            self.occupy(np.clip(np.floor((x - grid.lower) / grid.cell_size).astype(np.int64), 0, self.cells - 1))
            m = np.ascontiguousarray(s["mass"], dtype=self.dtype)
            if self.digest is not None:
                self.digest.update(m.tobytes())
            m = m.astype(np.float64)
            self.mass_sum += float(np.sum(m))
            v = np.asarray(s["v"]).astype(self.dtype).astype(np.float64)
            self.kinetic += float(np.sum(m[:, None] * v * v))
        return n_out, first_out


def scan(sources, grid, dtype, full: bool = True) -> SceneScan:
    """One pass over every body's particles (``sources``: per body, a source of its chunks),
    with masses and velocities rounded to ``dtype`` (the run's precision) as the device holds
    them. Only the largest chunk is held at a time. ``full``: compute every field in this
    pass; else the counts, speeds, volumes and the inside-grid check, the rest in a second
    pass over ``sources`` when first read."""
    occupied = np.zeros(tuple(int(c) for c in grid.cells), dtype=bool) if full else None

    def occupy(ijk):
        occupied[tuple(ijk.T)] = True

    tot = _Totals(grid, dtype, full, occupy, hashlib.sha256() if full else None)
    counts, outside = [], []
    for source in sources:
        n, n_out, first_out = 0, 0, None
        for _, smp in source():
            n += len(smp["x"])
            k, first = tot.add(smp)
            if k and first_out is None:
                first_out = first
            n_out += k
        counts.append(n)
        outside.append(None if n_out == 0 else (n_out, first_out))
    later = None
    if full:
        later = dict(x_lo=tot.x_lo, x_hi=tot.x_hi, mass_sum=tot.mass_sum, kinetic=tot.kinetic,
                     mass_sha256=tot.digest.hexdigest(), free_surface=_borders_empty(occupied, grid.periodic))
    return SceneScan(counts, tot.v_max, (tot.vol_lo, tot.vol_hi), outside, later,
                     rescan=lambda: scan(sources, grid, dtype)._later, mass_min=tot.mass_lo)


def _borders_empty(full: np.ndarray, periodic) -> bool:
    """Whether an occupied cell of ``full`` (bool, the grid's cells) borders an empty one along
    some axis (across the faces of a ``periodic`` axis too)."""
    return any(_differs(full, axis, periodic[axis]) for axis in range(3))


def body_digest(source) -> str:
    """sha256 (hex) of a body's initial fields, field by field in sorted name order, each over
    the whole body as float64 (one pass over the source a field: a streamed body is never
    held whole)."""
    digest = hashlib.sha256()
    names = None
    for _, s in source():
        names = sorted(s)
        break
    for name in names:
        for _, s in source():
            digest.update(np.ascontiguousarray(s[name], dtype=np.float64).tobytes())
    return digest.hexdigest()


def own_samples(body, cell_size: float, origin, owner, planes: int | None = None):
    """A body's particles that ``owner`` picks, streamed: ``owner(first, x)`` gives the
    indices (ascending) among a slab's positions x (k, 3) to keep. Returns (indices in the
    body (int64), their sample dict); the fields are evaluated on the kept particles only."""
    keep, parts = [], []
    for first, x, vol in body.slabs(cell_size, origin, planes):
        idx = np.asarray(owner(first, x), dtype=np.int64)
        if len(idx):
            keep.append(idx + first)
            parts.append(_evaluated_own(body, x[idx], vol[idx], keep[-1]))
    if not parts:
        return empty_sample(body, cell_size, origin, planes)
    return np.concatenate(keep), {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def empty_sample(body, cell_size: float, origin, planes: int | None = None):
    """:func:`own_samples`'s answer where none of a body's particles is kept: no indices and an
    empty sample with the body's fields and their shapes (from its first slab's first particle)."""
    first, x, vol = next(iter(body.slabs(cell_size, origin, planes)))
    return np.zeros(0, dtype=np.int64), {k: v[:0] for k, v in body.sample_at(x[:1], vol[:1], first).items()}


class _Solo:
    """One process as a communicator of one rank: the collectives :func:`split_scan` uses."""

    def Get_size(self):
        return 1

    def Get_rank(self):
        return 0

    def allgather(self, obj):
        return [obj]

    def alltoall(self, objs):
        return list(objs)


class SlabPlan:
    """A body's particles as a fixed list of slabs, the same for every rank count, for the
    ranks of a decomposed run to share out: a lattice's slabs of axis-0 planes
    (:class:`~warpmpm.geometry.Lattice`, :data:`~warpmpm.geometry.SLAB_POINTS` lattice points
    each), a :class:`~warpmpm.geometry.Points` shape's :data:`~warpmpm.geometry.SLAB_POINTS`
    rows, or a body sampled whole (``sample``) as one slab.

    Attributes:
        body: the :class:`~warpmpm.particles.Body`; ``sample`` its whole sample or None.
        lattice: the :class:`~warpmpm.geometry.Lattice`, or None (Points, or sampled whole).
        n_slabs: the slabs (>= 1).
        firsts: per slab, the body index of its first particle, (n_slabs,) int64 (set by
            :func:`split_scan`); ``row_starts`` for a lattice that of each (axis-0 plane,
            axis-1 row)'s first particle, (n0, n1) int64, else None.
    """

    def __init__(self, body, cell_size: float, origin, sample: dict | None = None):
        self.body, self.sample, self.lattice = body, sample, None
        self.firsts, self.row_starts = None, None
        self.cell_size, self.origin = cell_size, origin
        if sample is not None:
            self.n_slabs = 1
        elif isinstance(body.shape, geometry.Points):
            self.rows = geometry.SLAB_POINTS
            self.n_slabs = -(-len(body.shape.positions) // self.rows)
        else:
            self.lattice = geometry.Lattice(body.shape, cell_size, body.ppc, origin, "auto")
            self.n_slabs = self.lattice.n_slabs

    def count(self, j: int):
        """Slab ``j``'s particles: for a lattice per (axis-0 plane, axis-1 row), (planes, n1)
        int64, else their number."""
        if self.sample is not None:
            return len(self.sample["x"])
        if self.lattice is None:
            return min(len(self.body.shape.positions), (j + 1) * self.rows) - j * self.rows
        lat = self.lattice
        i0, i1 = lat.planes_of(j)
        _, inside = lat.mask(i0, i1)
        return inside.reshape(i1 - i0, len(lat.axes[1]), len(lat.axes[2])).sum(axis=2, dtype=np.int64)

    def chunk(self, j: int) -> dict | None:
        """What the scan reads of slab ``j``'s particles (:meth:`~warpmpm.particles.Body.scanned_at`;
        the whole sample of a body sampled whole), None when empty."""
        if self.sample is not None:
            return self.sample
        if self.lattice is None:
            a, pts = j * self.rows, self.body.shape
            x, vol = pts.positions[a:a + self.rows], pts.volumes[a:a + self.rows]
        else:
            grid, inside = self.lattice.mask(*self.lattice.planes_of(j))
            x = grid[inside]
            vol = np.full(len(x), self.lattice.volume)
        return _scanned(self.body, x, vol, int(self.firsts[j])) if len(x) else None

    def _place(self, counts: list) -> int:
        """Set :attr:`firsts` (and :attr:`row_starts`) from every slab's :meth:`count`; the
        body's particle count."""
        if self.lattice is not None:
            lat = self.lattice
            table = (np.concatenate(counts, axis=0) if counts else np.zeros((0, len(lat.axes[1])), np.int64))
            flat = table.ravel()
            self.row_starts = (np.cumsum(flat) - flat).reshape(table.shape)
            per_slab = [int(c.sum()) for c in counts]
        else:
            per_slab = [int(c) for c in counts]
        self.firsts = np.cumsum([0] + per_slab)[:-1].astype(np.int64)
        return int(sum(per_slab))


class _Occupied:
    """The occupied cells of the axis-0 cell planes one rank's slabs touch, [lo, lo + len),
    bool (planes, cells_y, cells_z), grown as chunks come."""

    def __init__(self, cells):
        self.cells, self.lo, self.a = cells, 0, np.zeros((0, int(cells[1]), int(cells[2])), dtype=bool)

    def add(self, ijk: np.ndarray):
        c0, c1 = int(ijk[:, 0].min()), int(ijk[:, 0].max()) + 1
        if not len(self.a):
            self.lo, self.a = c0, np.zeros((c1 - c0,) + self.a.shape[1:], dtype=bool)
        lo, hi = min(self.lo, c0), max(self.lo + len(self.a), c1)
        if (lo, hi) != (self.lo, self.lo + len(self.a)):
            grown = np.zeros((hi - lo,) + self.a.shape[1:], dtype=bool)
            grown[self.lo - lo:self.lo - lo + len(self.a)] = self.a
            self.lo, self.a = lo, grown
        self.a[(ijk[:, 0] - self.lo, ijk[:, 1], ijk[:, 2])] = True

    def planes(self, lo: int, hi: int):
        """(first plane, its occupancy) of this rank's planes in [lo, hi), or None."""
        a, b = max(lo, self.lo), min(hi, self.lo + len(self.a))
        return (a, self.a[a - self.lo:b - self.lo]) if a < b else None


def _differs(full: np.ndarray, axis: int, periodic: bool) -> bool:
    """Whether neighbouring cells of ``full`` along ``axis`` differ (across its faces too when
    ``periodic``)."""
    if periodic:
        return bool(np.any(full != np.roll(full, 1, axis)))
    lo, hi = [slice(None)] * 3, [slice(None)] * 3
    lo[axis], hi[axis] = slice(0, -1), slice(1, None)
    return bool(np.any(full[tuple(lo)] != full[tuple(hi)]))


def _free_surface(comm, occ: _Occupied, cells, periodic) -> bool:
    """:func:`_borders_empty` of the union of every rank's occupancy: the grid's axis-0 cell
    planes are shared out evenly, each rank receiving the others' occupancy of its planes and
    of the plane after them (wrapped on a periodic x) and testing its planes' borders."""
    size, rank = comm.Get_size(), comm.Get_rank()
    n0 = int(cells[0])
    cuts = [(k * n0) // size for k in range(size + 1)]

    def after(r):  # the plane after rank r's, or None
        b = cuts[r + 1]
        return b if b < n0 else (0 if periodic[0] else None)

    sends = []
    for r in range(size):
        if cuts[r] == cuts[r + 1]:
            sends.append(None)
            continue
        h = after(r)
        sends.append((occ.planes(cuts[r], cuts[r + 1]), None if h is None else occ.planes(h, h + 1)))
    got = comm.alltoall(sends)
    a, b = cuts[rank], cuts[rank + 1]
    mine = False
    if a < b:
        h = after(rank)
        full = np.zeros((b - a + (h is not None),) + occ.a.shape[1:], dtype=bool)  # the plane after, last
        for piece in got:
            if piece is None:
                continue
            main, nxt = piece
            if main is not None:
                full[main[0] - a:main[0] - a + len(main[1])] |= main[1]
            if nxt is not None:
                full[-1] |= nxt[1][0]
        own = full[:b - a]
        mine = (_differs(own, 1, periodic[1]) or _differs(own, 2, periodic[2])
                or _differs(full, 0, False))
    return any(comm.allgather(mine))


def split_scan(plans, grid, dtype, comm=None) -> SceneScan:
    """:func:`scan` (``full=True``) shared out over ``comm``'s ranks (None: one process):
    the slabs of ``plans`` (per body, its :class:`SlabPlan`), in body and slab order, are cut
    into one contiguous range a rank. Each rank counts its slabs' particles per lattice row
    (every rank then knows every slab's first particle: :attr:`SlabPlan.firsts`), evaluates
    what the scan reads of its slabs (positions, masses, volumes, velocities:
    :meth:`SlabPlan.chunk`; the stress and internal variables are left to the particles'
    owners, :func:`own_lattice`) and reduces them, and the ranks combine their partial results: maxima,
    minima, the first particle outside the grid in the scene's order, sums in rank order, the
    free surface from each rank's occupied cell planes. A rank's time and memory go with its
    slabs, not with the scene. ``mass_sha256`` (the masses' digest, sequential by definition)
    is one full pass over every slab when first read (a restore's fit check), or part of this
    pass on one rank; the sums agree with one pass over the scene to round-off."""
    comm = _Solo() if comm is None else comm
    size, rank = comm.Get_size(), comm.Get_rank()
    jobs = [(b, j) for b, p in enumerate(plans) for j in range(p.n_slabs)]
    mine = jobs[rank * len(jobs) // size:(rank + 1) * len(jobs) // size]
    every = [c for part in gathered(comm, lambda: [plans[b].count(j) for b, j in mine]) for c in part]
    counts, at = [], 0
    for p in plans:
        counts.append(p._place(every[at:at + p.n_slabs]))
        at += p.n_slabs
        if counts[-1] == 0:
            raise geometry.empty_shape(p.body.shape, p.cell_size, p.body.ppc)
    cells = np.asarray(grid.cells)
    occ = _Occupied(cells)
    digest = hashlib.sha256() if size == 1 else None

    def local():
        tot, outside = _Totals(grid, dtype, True, occ.add, digest), {}
        for b, j in mine:
            smp = plans[b].chunk(j)
            if smp is None:
                continue
            k, first = tot.add(smp)
            if k:
                n_out, first_out = outside.get(b, (0, first))
                outside[b] = (n_out + k, first_out)
        return dict(v_max=tot.v_max, vol_lo=tot.vol_lo, vol_hi=tot.vol_hi, mass_lo=tot.mass_lo, x_lo=tot.x_lo,
                    x_hi=tot.x_hi, mass_sum=tot.mass_sum, kinetic=tot.kinetic, outside=outside)

    parts = gathered(comm, local)
    outside = []
    for b in range(len(plans)):
        hits = [p["outside"][b] for p in parts if b in p["outside"]]
        outside.append((sum(h[0] for h in hits), hits[0][1]) if hits else None)
    later = dict(x_lo=np.min([p["x_lo"] for p in parts], axis=0), x_hi=np.max([p["x_hi"] for p in parts], axis=0),
                 mass_sum=0.0, kinetic=0.0, free_surface=_free_surface(comm, occ, cells, grid.periodic))
    for p in parts:  # in rank order: every rank adds the same numbers alike
        later["mass_sum"] += p["mass_sum"]
        later["kinetic"] += p["kinetic"]
    lazy = {}
    if digest is not None:
        later["mass_sha256"] = digest.hexdigest()
    else:
        bodies = [(p.body, p.cell_size, p.origin) for p in plans]  # not the plans: their tables and samples go
        lazy["mass_sha256"] = lambda: _mass_digest(bodies, dtype)
    return SceneScan(counts, max(p["v_max"] for p in parts),
                     (min(p["vol_lo"] for p in parts), max(p["vol_hi"] for p in parts)), outside, later, lazy=lazy,
                     mass_min=min(p["mass_lo"] for p in parts))


def _mass_digest(bodies, dtype) -> str:
    """sha256 (hex) of the scene's masses in ``dtype``, in order: one pass over every body's
    slabs (``bodies``: per body, (body, cell size, origin)). A particle's mass is ρ₀ times its
    base volume (:meth:`~warpmpm.particles.Body.sample_at`, whatever its deformation), so the
    bodies' functions are not evaluated."""
    digest = hashlib.sha256()
    for body, cell_size, origin in bodies:
        for _, _, vol in body.slabs(cell_size, origin):
            digest.update(np.ascontiguousarray(body.density * vol, dtype=dtype).tobytes())
    return digest.hexdigest()


def lattice_span(plan: SlabPlan, domain):
    """The part of ``plan``'s lattice that ``domain``'s rank can own: ((I0, I1), (J0, J1),
    (K0, K1)) ranges of axis-0 planes, axis-1 rows and axis-2 columns whose coordinates fall
    in its block by :meth:`~warpmpm.decomposition.Domain.axis_blocks` (the owner's own
    arithmetic), with a plane or row of margin either side along x and y; along z exactly the
    block's columns (the ranks' columns then partition each row, for :func:`z_before`). None
    when none does."""
    lat = plan.lattice
    spans = []
    for a in range(3):
        n = len(lat.axes[a])
        if domain.ranks[a] == 1:
            spans.append((0, n))
            continue
        hit = np.flatnonzero(domain.axis_blocks(a, lat.axes[a]) == domain.coords[a])
        if not len(hit):
            return None
        margin = 1 if a < 2 else 0
        spans.append((max(0, int(hit[0]) - margin), min(n, int(hit[-1]) + 1 + margin)))
    return tuple(spans)


def _pieces(lat, span):
    """The slabs' pieces of ``span``: (planes [i0, i1) of one slab within [I0, I1))."""
    (I0, I1) = span[0]
    for j in range(I0 // lat.step, (I1 - 1) // lat.step + 1):
        i0, i1 = lat.planes_of(j)
        i0, i1 = max(i0, I0), min(i1, I1)
        if i0 < i1:
            yield i0, i1


def _row_counts(plan: SlabPlan, span):
    """The shape's points of ``span``'s part of the lattice per (plane, row), int64
    (I1 - I0, J1 - J0), made a slab at a time, and whether the shape holds each point, per
    piece of :func:`_pieces` (bool, a byte a point of the span: for :func:`own_lattice`)."""
    lat = plan.lattice
    (I0, I1), (J0, J1), (K0, K1) = span
    out, masks = np.zeros((I1 - I0, J1 - J0), dtype=np.int64), []
    for i0, i1 in _pieces(lat, span):
        _, inside = lat.mask(i0, i1, J0, J1, K0, K1)
        out[i0 - I0:i1 - I0] = inside.reshape(i1 - i0, J1 - J0, K1 - K0).sum(axis=2, dtype=np.int64)
        masks.append(inside)
    return out, masks


def z_before(plans, spans, domain, comm) -> list:
    """Per body, (the shape's points of each row of the rank's span that lie before its
    z-block, in the blocks below it along z of the same x-y block, (I1 - I0, J1 - J0) int64;
    :func:`_row_counts`'s masks of the span), or None (no lattice, or no span): each rank
    counts its own span's and the ranks of a column add theirs. Collective over ``comm``
    (every rank of ``domain`` calls it)."""
    def count():
        return [None if p is None or s is None else _row_counts(p, s) for p, s in zip(plans, spans)]

    mine = [None] * len(plans)

    def counted():
        mine[:] = count()
        return domain.coords, [None if m is None else m[0] for m in mine]

    told = gathered(comm, counted)
    out = []
    for b, s in enumerate(spans):
        if mine[b] is None:
            out.append(None)
            continue
        below = np.zeros_like(mine[b][0])
        for coords, theirs in told:
            if (theirs[b] is not None and tuple(coords[:2]) == tuple(domain.coords[:2])
                    and coords[2] < domain.coords[2]):  # None: a z-block of no lattice column
                below += theirs[b]
        out.append((below, mine[b][1]))
    return out


def own_lattice(plan: SlabPlan, domain, owner, span=None, before=None):
    """:func:`own_samples` of a lattice body (``plan``, placed by :func:`split_scan`) making
    only ``span`` of its lattice (:func:`lattice_span`'s), every point of it put to ``owner``
    alike. A kept particle's body index is its row's first (:attr:`SlabPlan.row_starts`) plus
    the shape's points before it in the row: those of the columns before the span
    (``before``, :func:`z_before`'s, with the span's masks; needed where the span does not
    start the rows) and those of the span, so the lattice outside is never made. Returns (indices in the body (int64),
    their sample dict), or None when the rank owns none of the body's particles."""
    lat = plan.lattice
    span = lattice_span(plan, domain) if span is None else span
    if span is None:
        return None
    (I0, I1), (J0, J1), (K0, K1) = span
    if before is None and K0 > 0:
        raise ValueError("own_lattice: a span that starts inside the rows needs their points before it (z_before)")
    below, masks = before if before is not None else (None, None)
    keep, parts = [], []
    for piece, (i0, i1) in enumerate(_pieces(lat, span)):  # the slabs' planes in [I0, I1)
        if masks is None:
            pts, inside = lat.mask(i0, i1, J0, J1, K0, K1)
        else:  # the shape's test made once, when counting
            pts, inside = lat.points(i0, i1, J0, J1, K0, K1), masks[piece]
        rows = inside.reshape(i1 - i0, J1 - J0, K1 - K0)
        first = plan.row_starts[i0:i1, J0:J1]
        if below is not None:
            first = first + below[i0 - I0:i1 - I0]
        index = (first[:, :, None] + np.cumsum(rows, axis=2) - 1)[rows]
        x = pts[inside]
        sel = np.asarray(owner(0, x), dtype=np.int64)
        if len(sel):
            keep.append(index[sel])
            parts.append(_evaluated_own(plan.body, x[sel], np.full(len(sel), lat.volume), keep[-1]))
    if not parts:
        return None
    return np.concatenate(keep), {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
