"""Periodic sorting of particles by grid cell, for memory locality of scatters and gathers.

Every ``sort_interval`` steps the particle arrays are permuted so that particles of one cell
are neighbours in memory (each body stays a contiguous range: the key is body × cells +
cell). An ``ids`` array carries each particle's original index, so results are read back
in the original order. All of it is device work launched between steps; nothing is read
back to the host.
"""

import functools

import numpy as np
import warp as wp

from .precision import Precision
from .stages.common import KERNEL_OPTIONS

__all__ = ["ParticleSorter"]

@functools.cache
def _make_keys(prec: Precision):
    vec3, scalar = prec.vec3, prec.scalar

    @wp.kernel(**KERNEL_OPTIONS)
    def cell_keys(
        x: wp.array(dtype=vec3),
        body_of: wp.array(dtype=wp.int32),
        origin: vec3,
        inv_dx: scalar,
        cells: wp.vec3i,
        keys: wp.array(dtype=wp.int32),
        values: wp.array(dtype=wp.int32),
    ):
        p = wp.tid()
        xg = (x[p] - origin) * inv_dx
        i = wp.clamp(int(wp.floor(xg[0])), 0, cells[0] - 1)
        j = wp.clamp(int(wp.floor(xg[1])), 0, cells[1] - 1)
        k = wp.clamp(int(wp.floor(xg[2])), 0, cells[2] - 1)
        keys[p] = (body_of[p] * cells[0] + i) * cells[1] * cells[2] + j * cells[2] + k
        values[p] = p

    return cell_keys


@functools.cache
def _make_gather(dtype):
    @wp.kernel(**KERNEL_OPTIONS)
    def gather(src: wp.array(dtype=dtype), perm: wp.array(dtype=wp.int32), dst: wp.array(dtype=dtype)):
        i = wp.tid()
        dst[i] = src[perm[i]]

    return gather


@functools.cache
def _make_gather2d(dtype):
    @wp.kernel(**KERNEL_OPTIONS)
    def gather2d(src: wp.array2d(dtype=dtype), perm: wp.array(dtype=wp.int32), offset: int,
                 dst: wp.array2d(dtype=dtype)):
        i, j = wp.tid()
        dst[i, j] = src[perm[offset + i] - offset, j]

    return gather2d


@wp.kernel(**KERNEL_OPTIONS)
def _remap_slots(perm: wp.array(dtype=wp.int32), before: wp.array(dtype=wp.int32), slots: wp.array(dtype=wp.int32),
                 status: wp.array(dtype=wp.int32)):
    i = wp.tid()
    for k in range(slots.shape[0]):
        if perm[i] == before[slots[k]]:
            status[slots[k]] = i


class ParticleSorter:
    """Sorts a :class:`~warpmpm.particles.ParticleState` by cell, in place.

    Args:
        state: the particle state; it gains ``ids`` (int32, original index of each particle).
        grid: the :class:`~warpmpm.grid.Grid`.
        extra: further per-particle 1D arrays to permute along (e.g. per-particle energies).
        status, status_slots: a status array whose slots ``status_slots`` hold particle
            indices (the first particle of a failure), renumbered along with the particles.
    Memory: keys and values (2 × 2n int32), one scratch buffer as large as the largest
    particle array, and ``ids``.
    """

    def __init__(self, state, grid, extra=(), status=None, status_slots=()):
        self.state, self.grid = state, grid
        self._status = status
        if status is not None:
            self._status_slots = wp.array(np.asarray(status_slots, dtype=np.int32), dtype=wp.int32, device=state.device)
            self._status_before = wp.empty_like(status)
        dev, n = state.device, state.n
        P = state.precision
        cells = grid.cells
        if len(state.ranges) * int(np.prod(cells)) >= 2**31:
            raise ValueError("too many cells × bodies for 32-bit sort keys: use fewer bodies or a coarser grid")
        body_of = np.concatenate([np.full(c, b, dtype=np.int32) for b, (_, c) in enumerate(state.ranges)])
        self._body_of = wp.array(body_of, dtype=wp.int32, device=dev)
        state.ids = wp.array(np.arange(n, dtype=np.int32), dtype=wp.int32, device=dev)
        self._keys = wp.zeros(2 * n, dtype=wp.int32, device=dev)
        self._values = wp.zeros(2 * n, dtype=wp.int32, device=dev)
        self._extra = list(extra)
        arrays_1d = [state.v, state.mass, state.volume, state.stress, state.ids, *self._extra]
        biggest = max([a.capacity for a in arrays_1d] + [q.capacity for q in state.internal])
        self._scratch = wp.empty(biggest, dtype=wp.uint8, device=dev)
        self._origin = P.vec3(*grid.origin)
        self._inv_dx = P.scalar(1.0 / grid.cell_size)
        self._cells = wp.vec3i(*cells)

    def _view(self, like):
        return wp.array(ptr=self._scratch.ptr, dtype=like.dtype, shape=like.shape, device=like.device)

    def bytes(self) -> int:
        return sum(a.capacity for a in (self._keys, self._values, self._scratch, self._body_of, self.state.ids))

    def sort(self, parity: int):
        """Permute every particle array by cell of the positions in buffer ``parity``."""
        st, dev, n = self.state, self.state.device, self.state.n
        wp.launch(_make_keys(st.precision), n, [st.x[parity], self._body_of, self._origin, self._inv_dx,
                                                self._cells, self._keys, self._values], device=dev)
        wp.utils.radix_sort_pairs(self._keys, self._values, n)
        perm = self._values
        for a in [st.x[parity], st.v, st.mass, st.volume, st.stress, st.ids, *self._extra]:
            tmp = self._view(a)
            wp.launch(_make_gather(a.dtype), n, [a, perm, tmp], device=dev)
            wp.copy(a, tmp)
        for q, (start, count) in zip(st.internal, st.ranges):
            if q.size == 0:
                continue
            tmp = self._view(q)
            wp.launch(_make_gather2d(q.dtype), q.shape, [q, perm, start, tmp], device=dev)
            wp.copy(q, tmp)
        if self._status is not None:
            # a failure flagged since the last status check names its particle by index: it must
            # follow the particle, or the check names whichever particle took its place
            wp.copy(self._status_before, self._status)
            wp.launch(_remap_slots, n, [perm, self._status_before, self._status_slots, self._status], device=dev)
