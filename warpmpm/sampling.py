"""A scene's initial particles visited body by body, slab by slab, so that a rank of a
decomposed run sets up holding its own particles, the grid and one slab, never the whole
scene: :func:`scan` computes in one pass what the model needs of every particle (counts,
speeds, volumes, extents, the inside-grid check, whether there is a free surface, the masses' sum and
digest, the kinetic energy), :func:`body_digest` the scene digest's hash of a body's
fields, and :func:`own_samples` a rank's own particles.

A source of a body's particles is a callable returning an iterator of ``(first, sample)``:
``sample`` a dict of :meth:`~warpmpm.particles.Body.sample`'s fields for the body's particles
``first`` onwards, in order. One process passes its whole sample as one chunk
(:func:`whole`); a rank passes :func:`slabs`. Both give the same values: the lattice is cut
along axis 0 only, and every field is an elementwise function of a particle's position.
"""

from __future__ import annotations

import hashlib
import numpy as np

__all__ = ["SceneScan", "scan", "body_digest", "own_samples", "slabs", "whole"]


def whole(sample: dict):
    """The source of a body held whole: its sample as one chunk."""
    return lambda: iter([(0, sample)])


def slabs(body, cell_size: float, origin, planes: int | None = None):
    """The source of a body streamed in slabs of ``planes`` lattice planes along axis 0 (None:
    :func:`~warpmpm.geometry.fill_slabs`'s default)."""
    def chunks():
        for first, x, vol in body.slabs(cell_size, origin, planes):
            try:
                smp = body.sample_at(x, vol, first)
            except (TypeError, ValueError) as e:  # its counts and shapes are the slab's: say which
                raise type(e)(f"{e} (evaluated on the slab of particles {first} to {first + len(x) - 1} of body "
                              f"{body.name!r}: a decomposed run evaluates a body's functions slab by slab)") from None
            yield first, smp
    return chunks


class SceneScan:
    """What the model and state need of every initial particle, over all bodies.

    Attributes:
        counts: particles per body.
        v_max: the largest initial speed |v_p| (length/time).
        volume_range: (smallest, largest) initial volume V_p (length³).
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

    The first four every model needs at once; the others only a rank (and a few checks) does,
    so a scan that leaves them out (``scan(..., full=False)``: one process, whose particles
    are at hand) computes them in a second pass when one is first read.
    """

    _LATER = ("x_lo", "x_hi", "free_surface", "mass_sum", "mass_sha256", "kinetic")

    def __init__(self, counts, v_max, volume_range, outside, later: dict | None = None, rescan=None):
        self.counts, self.v_max, self.volume_range, self.outside = counts, v_max, volume_range, outside
        self._later, self._rescan = later, rescan

    def __getattr__(self, name):
        if name in SceneScan._LATER:  # only reached while the second pass has not run
            if self._later is None:
                self._later = self._rescan()
            return self._later[name]
        raise AttributeError(name)


def scan(sources, grid, dtype, full: bool = True) -> SceneScan:
    """One pass over every body's particles (``sources``: per body, a source of its chunks),
    with masses and velocities rounded to ``dtype`` (the run's precision) as the device holds
    them. Only the largest chunk is held at a time. ``full``: compute every field in this
    pass; else the counts, speeds, volumes and the inside-grid check, the rest in a second
    pass over ``sources`` when first read."""
    cells = np.asarray(grid.cells)
    lo, hi = grid.lower, grid.upper
    counts, outside = [], []
    v_max, vol_lo, vol_hi = 0.0, np.inf, -np.inf
    later = None
    if full:
        later = dict(x_lo=np.full(3, np.inf), x_hi=np.full(3, -np.inf), mass_sum=0.0, kinetic=0.0,
                     occupied=np.zeros(tuple(int(c) for c in cells), dtype=bool))
        digest = hashlib.sha256()
    for source in sources:
        n, n_out, first_out = 0, 0, None
        for _, s in source():
            x = s["x"]
            n += len(x)
            v_max = max(v_max, float(np.max(np.linalg.norm(s["v"], axis=1))))
            vol_lo, vol_hi = min(vol_lo, float(np.min(s["volume"]))), max(vol_hi, float(np.max(s["volume"])))
            out = np.any((x < lo) | (x >= hi), axis=1)
            if np.any(out):
                if first_out is None:
                    first_out = x[int(np.argmax(out))].copy()
                n_out += int(out.sum())
            if not full:
                continue
            later["x_lo"], later["x_hi"] = np.minimum(later["x_lo"], x.min(axis=0)), np.maximum(later["x_hi"],
                                                                                              x.max(axis=0))
            ijk = np.clip(np.floor((x - grid.lower) / grid.cell_size).astype(np.int64), 0, cells - 1)
            later["occupied"][tuple(ijk.T)] = True
            m = np.ascontiguousarray(s["mass"], dtype=dtype)
            digest.update(m.tobytes())
            m = m.astype(np.float64)
            later["mass_sum"] += float(np.sum(m))
            v = np.asarray(s["v"]).astype(dtype).astype(np.float64)
            later["kinetic"] += float(np.sum(m[:, None] * v * v))
        counts.append(n)
        outside.append(None if n_out == 0 else (n_out, first_out))
    if full:
        later["mass_sha256"] = digest.hexdigest()
        later["free_surface"] = _borders_empty(later.pop("occupied"), grid.periodic)
    return SceneScan(counts, v_max, (vol_lo, vol_hi), outside, later,
                     rescan=lambda: scan(sources, grid, dtype)._later)


def _borders_empty(full: np.ndarray, periodic) -> bool:
    """Whether an occupied cell of ``full`` (bool, the grid's cells) borders an empty one along
    some axis (across the faces of a ``periodic`` axis too)."""
    for axis in range(3):
        if periodic[axis]:
            if np.any(full != np.roll(full, 1, axis)):
                return True
            continue
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        if np.any(full[tuple(lo)] != full[tuple(hi)]):
            return True
    return False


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
            parts.append(body.sample_at(x[idx], vol[idx], first))
    if not parts:  # none here: an empty sample with the body's fields and their shapes
        first, x, vol = next(iter(body.slabs(cell_size, origin, planes)))
        parts.append({k: v[:0] for k, v in body.sample_at(x[:1], vol[:1], first).items()})
        keep.append(np.zeros(0, dtype=np.int64))
    return np.concatenate(keep), {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
