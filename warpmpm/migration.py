"""Particles across ranks in a decomposed run: which particles a rank holds, their migration
to the rank that owns them after every step, and the reads that gather or reduce over ranks
(particle fields on rank 0, status slots, ledger rows, a full state for checkpoints).

Layout. A rank keeps its own particles packed at the front of its particle arrays, body after
body, and the plan launches over those only (:attr:`ParticleState.n`,
:attr:`ParticleState.ranges`). The arrays hold ``capacity`` particles: twice the rank's count
when it takes its particles (at least 64, at most the whole scene), reallocated at twice the
count needed when arrivals would overflow them. ``gid`` (host, int64) holds each slot's global
particle index: its place in the single-process run.

Migration policy: every step, after the clock. All stencil evaluations of a step happen at
the positions x⁰ of its start (the grid moves with the material), so with particles on their
owners at every step start the ghost layers need only the shape function's stencil, not the
distance particles travel in k steps; a step moves a particle by less than a cell (Δt ≤ the
CFL limit), so it can only cross into a neighbouring block. The cost is one message to each
neighbour a step (empty when nobody crosses); the plan's launches are rebuilt only when the
rank's particle counts change. Leavers take their whole state: position, velocity, mass,
volume, stress, internal variables, APIC's affine matrix, per-particle energies and load
forces and offsets.

On the device: a kernel over the rank's particles lists those whose block (the owner's
arithmetic, bit for bit) is another rank's, and only their count crosses to the host, then
their slots (sorted there: the order of the kernel's atomic appends varies on CUDA); only the
leavers' rows of each array are packed on the device (``wp.copy`` of indexed views) and read
back for the messages. The holes
are filled on the device too: each body's new range follows from its new count; a particle
that stays and lies inside its body's new range keeps its slot, the others move into the
range's free slots (the slot lists sent to the device), and only the arrivals' rows are
written from the host. :attr:`ParticleExchange.host_rows` counts the rows read back,
:attr:`ParticleExchange.moved_rows` those moved on the device.
"""

import functools
import time

import numpy as np
import warp as wp

from . import energy as E
from . import stages as S
from .halo import _HostArray
from .stages.common import KERNEL_OPTIONS, finite_func

__all__ = ["LeaverList", "ParticleExchange", "select_own"]

_TAG_MIGRATE = 73


@functools.cache
def _leavers_kernel(prec, split: tuple[bool, bool, bool]):
    """The kernel listing this rank's particles that belong to another block, by
    :meth:`~warpmpm.decomposition.Domain.owner`'s arithmetic (``cuts``: the blocks' first cells
    per axis, axis a's from ``first[a]``; see :meth:`~warpmpm.decomposition.Domain.cell_rule`).
    Each appends its slot and owner at ``count``; non-finite positions stay where they are.
    A cell within [``lo``, ``hi``) (this block's cells, ±inf where no block lies beyond) along
    each ``split`` axis is this rank's: the owner is computed for the others only."""
    scalar, vec3 = prec.scalar, prec.vec3
    finite = finite_func(prec)
    sx, sy, sz = (bool(a) for a in split)

    @wp.kernel(**KERNEL_OPTIONS)
    def find_leavers(x: wp.array(dtype=vec3), origin: vec3, inv_dx: scalar, lo: vec3, hi: vec3,
                     cuts: wp.array(dtype=scalar), first: wp.vec3i, ranks: wp.vec3i, rank: int,
                     count: wp.array(dtype=wp.int32), rows: wp.array(dtype=wp.int32), dest: wp.array(dtype=wp.int32)):
        i = wp.tid()
        xg = (x[i] - origin) * inv_dx
        c = vec3(xg[0], xg[1], xg[2])
        inside = bool(True)
        if wp.static(sx):
            c[0] = wp.floor(xg[0])
            inside = inside and c[0] >= lo[0] and c[0] < hi[0]
        if wp.static(sy):
            c[1] = wp.floor(xg[1])
            inside = inside and c[1] >= lo[1] and c[1] < hi[1]
        if wp.static(sz):
            c[2] = wp.floor(xg[2])
            inside = inside and c[2] >= lo[2] and c[2] < hi[2]
        if inside:
            return
        owner = int(0)
        ok = bool(True)
        for a in range(3):
            if not finite(xg[a]):
                ok = False
            coord = int(0)
            for j in range(ranks[a] - 1):
                if cuts[first[a] + j] <= c[a]:
                    coord += 1
            owner = owner * ranks[a] + coord
        if ok and owner != rank:
            slot = wp.atomic_add(count, 0, 1)
            rows[slot] = i
            dest[slot] = owner

    return find_leavers


class LeaverList:
    """The particles of a rank (``domain``'s) that belong to another block, listed on ``device``
    by a kernel (:func:`_leavers_kernel`) into device lists that grow as needed."""

    def __init__(self, domain, precision, device):
        origin, inv_dx, cuts = domain.cell_rule()
        P, k, r = precision, domain.coords, domain.ranks
        lo = [float(cuts[a][k[a] - 1]) if k[a] > 0 else -np.inf for a in range(3)]
        hi = [float(cuts[a][k[a]]) if k[a] < r[a] - 1 else np.inf for a in range(3)]
        self._inputs = [P.vec3(*origin.tolist()), P.scalar(inv_dx), P.vec3(*lo), P.vec3(*hi),
                        wp.array(np.concatenate(cuts).astype(P.numpy), dtype=P.scalar, device=device),
                        wp.vec3i(*np.cumsum([0] + [len(c) for c in cuts[:2]]).tolist()), wp.vec3i(*r), domain.rank]
        self._kernel = _leavers_kernel(P, tuple(a > 1 for a in r))
        self.device = device
        self._count = wp.zeros(1, dtype=wp.int32, device=device)
        self._rows = self._dest = wp.empty(0, dtype=wp.int32, device=device)
        self.bytes = 0  # what the last find copied to the host

    def find(self, x, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The leavers among the first ``n`` positions of ``x`` (a device array), ascending, and
        their owners; only their count and then their slots come to the host."""
        self.bytes = 0
        if n == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        if len(self._rows) < n:
            self._rows, self._dest = (wp.empty(n, dtype=wp.int32, device=self.device) for _ in range(2))
        self._count.zero_()
        wp.launch(self._kernel, dim=n, inputs=[x, *self._inputs, self._count, self._rows, self._dest],
                  device=self.device)
        k = int(self._count.numpy()[0])
        self.bytes = 4
        if k == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        rows, dest = self._rows[:k].numpy().astype(np.int64), self._dest[:k].numpy().astype(np.int64)
        self.bytes += 8 * k
        order = np.argsort(rows)  # slots are unique: the atomic appends' order is lost
        return rows[order], dest[order]


def _has_internal(q) -> bool:
    """Whether a body's internal-variable array belongs to a material with some: (n, n_internal)
    with n_internal > 0, even where this rank holds none of the body's particles (n = 0)."""
    return len(q.shape) == 2 and q.shape[1] > 0


def select_own(domain, x, ranges) -> list[np.ndarray]:
    """Per body (``ranges``: its (start, count) in ``x``), the indices within the body of the
    particles whose position lies in ``domain``'s rank's block; a non-finite position goes to
    rank 0, for the status check to name."""
    owner = domain.owner(np.asarray(x))
    owner[owner < 0] = 0
    return [np.flatnonzero(owner[s:s + c] == domain.rank) for s, c in ranges]


class ParticleExchange:
    """The particles of ``state`` over the ranks of ``domain`` (:class:`~warpmpm.decomposition.Domain`)
    and ``comm``; built on a state holding the whole scene, it keeps this rank's particles.

    Attributes:
        gid: (n,) global index of each of this rank's particles.
        migrated: particles this rank has sent so far; ``strays`` particles that moved
            beyond a neighbouring block in one step (a run gone unstable; the status check
            stops the run); ``seconds`` host time spent migrating (s).
        host_rows: particles' rows migration has read from the device to the host so far
            (the leavers' own); ``device_rows`` those it wrote from the host (the arrivals');
            ``host_bytes`` every byte it copied between host and device either way (rows,
            slot lists, the leavers' count). On the CPU the "copies" are between arrays in
            the same memory, counted alike. ``moved_rows``: particles' rows moved from one
            slot to another on the device (the particle arrays', each row once; the set-up's
            layout included: a checkpoint load writes this rank's rows from the host, moving
            none); ``moved_internal_rows`` internal
            variables' rows so moved (kept by slot, as the particle arrays: no more than
            their particles' rows).
    """

    def __init__(self, domain, comm, state):
        from mpi4py import MPI

        self._mpi = MPI
        self.domain, self.comm, self.state = domain, comm, state
        st = state.particles
        counts = list(state.model.counts)
        self.n_global = int(sum(counts))
        self.global_ranges = [(int(a), int(c)) for a, c in zip(np.cumsum([0] + counts)[:-1], counts)]
        self._hosts: dict[int, _HostArray] = {}
        self.migrated = self.strays = 0
        self.host_rows = self.device_rows = self.host_bytes = self.moved_rows = self.moved_internal_rows = 0
        self.seconds = 0.0
        self.energy_halves = state.energy_halves()  # views of the full capacity, taken before n shrinks
        self.capacity = st.n
        self._leavers = LeaverList(domain, state.model.precision, st.device)
        self._slot_internals(st.n)
        if state.gid is not None:  # the state holds this rank's particles already (select_own)
            self.gid = state.gid.copy()
        else:  # a state of the whole scene: keep this rank's
            self.gid = np.arange(st.n, dtype=np.int64)
            self._keep_own()
        self._reallocate(self._capacity_for(st.n))

    def _capacity_for(self, n: int) -> int:
        return int(min(self.n_global, max(2 * n, 64)))

    def _reallocate(self, capacity: int) -> None:
        """Particle arrays of ``capacity`` slots with this rank's particles kept at the front;
        the state's argument bundles rebuilt on them (the plan must be rebuilt after)."""
        import warp as wp

        state, st = self.state, self.state.particles
        if capacity == self.capacity:
            return
        n, old = st.n, self.capacity

        def moved(a, rows, valid):
            data = a.numpy()
            new = np.zeros((rows,) + data.shape[1:], dtype=data.dtype)
            new[:valid] = data[:valid]
            return wp.array(new, dtype=a.dtype, device=a.device)

        st.x = [moved(a, capacity, n) for a in st.x]
        st.v, st.mass, st.volume, st.stress = (moved(a, capacity, n) for a in (st.v, st.mass, st.volume, st.stress))
        self._qfull = [None if q is None else moved(q, capacity, n) for q in self._qfull]
        self._internal_views()
        if state.affine is not None:
            state.affine = moved(state.affine, capacity, n)
        state.load_forces = [moved(f, capacity, n) for f in state.load_forces]
        if hasattr(state, "load_offsets"):
            state.load_offsets = [None if d is None else moved(d, capacity, n) for d in state.load_offsets]
        if state.energy_p is not None:
            halves = state.model.energy_halves  # (a rank may start with no particles: old = 0)
            data = state.energy_p.numpy()
            new = np.zeros(halves * capacity, dtype=np.float64)
            for h in range(halves):
                new[h * capacity:h * capacity + n] = data[h * old:h * old + n]
            state.energy_p = wp.array(new, dtype=wp.float64, device=state.energy_p.device)
            self.energy_halves = [wp.array(ptr=state.energy_p.ptr + h * capacity * 8, dtype=wp.float64,
                                           shape=(capacity,), device=state.energy_p.device) for h in range(halves)]
        self.capacity = capacity
        state.bundles = state._bundles()

    def _keep_own(self):
        """From the whole scene in its single-process layout, keep this rank's particles."""
        keep = [idx + s for idx, (s, _) in zip(select_own(self.domain, self.state.particles.positions.numpy(),
                                                          self.global_ranges), self.global_ranges)]
        self._rebuild(keep, None)

    # -- the arrays -----------------------------------------------------------------------------

    def _host(self, arr) -> _HostArray:
        h = self._hosts.get(id(arr))
        if h is None or h.arr is not arr:
            h = self._hosts[id(arr)] = _HostArray(arr)
        return h

    def _fields(self):
        """(name, device array) of every per-particle array over all bodies."""
        state = self.state
        st = state.particles
        out = [("x", st.positions), ("v", st.v), ("mass", st.mass), ("volume", st.volume), ("stress", st.stress)]
        if state.affine is not None:
            out.append(("affine", state.affine))
        out += [(f"energy_{k}", e) for k, e in enumerate(self.energy_halves)]
        out += [(f"load_force_{k}", f) for k, f in enumerate(state.load_forces)]
        out += [(f"load_offset_{k}", d) for k, d in enumerate(getattr(state, "load_offsets", ())) if d is not None]
        return out

    def _internals(self):
        """Per body, its internal variables' device array (indexed by slot), or None for a body
        without any."""
        return self._qfull

    def _slot_internals(self, rows: int) -> None:
        """Keep each body's internal variables (``state.particles.internal``, indexed from the
        body's range start) in an array of ``rows`` rows indexed by slot, as the particle arrays
        are, so that a body's range moving (an earlier body's count changing) moves none of
        them; ``internal[b]`` becomes the view of the body's range."""
        st = self.state.particles
        self._qfull = []
        for q, (start, count) in zip(st.internal, st.ranges):
            if not _has_internal(q):
                self._qfull.append(None)
                continue
            host = q.numpy()
            data = np.zeros((rows, q.shape[1]), dtype=host.dtype)
            data[start:start + count] = host[:count]
            self._qfull.append(wp.array(data, dtype=q.dtype, device=q.device))
        self._internal_views()

    def _internal_views(self) -> None:
        """``state.particles.internal[b]``: the rows of body b's range in its slot-indexed array
        (what its kernels index from the range's start)."""
        st = self.state.particles
        # (Warp refuses an empty slice: a body with no particles here gets an empty array, kept
        # from one layout to the next so that migration allocates none in the step loop)
        st.internal = [q if full is None else full[start:start + count] if count else
                       q if q.shape == (0, full.shape[1]) else
                       wp.zeros((0, full.shape[1]), dtype=full.dtype, device=full.device)
                       for q, full, (start, count) in zip(st.internal, self._qfull, st.ranges)]

    # -- rows on the device ---------------------------------------------------------------------

    def _upload(self, rows) -> wp.array:
        """Slots (int32) as a device array."""
        rows = np.ascontiguousarray(rows, dtype=np.int32)
        self.host_bytes += rows.nbytes
        return wp.array(rows, dtype=wp.int32, device=self.state.particles.device)

    @staticmethod
    def _at(arr, rows_d):
        """The rows ``rows_d`` (a device array of slots) of ``arr`` as an indexed view, for
        ``wp.copy`` to gather from or scatter into on the device."""
        return wp.indexedarray(arr, [rows_d] + [None] * (arr.ndim - 1))

    def _take(self, arr, rows_d) -> wp.array:
        """The rows ``rows_d`` of ``arr``, packed in a new device array."""
        buf = wp.empty((len(rows_d),) + tuple(arr.shape[1:]), dtype=arr.dtype, device=arr.device)
        if len(rows_d):
            wp.copy(buf, self._at(arr, rows_d))
        return buf

    def _read(self, arr, rows_d) -> np.ndarray:
        """The rows ``rows_d`` of ``arr`` on the host: packed on the device, then only they copied."""
        data = self._take(arr, rows_d).numpy()
        self.host_bytes += data.nbytes
        return data

    def _arrange(self, arrays, src, dst, rows, incoming) -> None:
        """In each (name, array) of ``arrays``: the rows ``src`` moved to ``dst`` (every one read
        before any is written, so the two may overlap), then ``incoming[name]`` (host rows)
        written at ``rows``."""
        if len(src):
            src_d, dst_d = self._upload(src), self._upload(dst)
        if len(rows):
            rows_d = self._upload(rows)
        for name, arr in arrays:
            if len(src):
                wp.copy(self._at(arr, dst_d), self._take(arr, src_d))
            if len(rows):
                data = np.ascontiguousarray(incoming[name])
                self.host_bytes += data.nbytes
                wp.copy(self._at(arr, rows_d), wp.array(data, dtype=arr.dtype, device=arr.device))

    def _place(self, moves, kept, arrivals, arrival_rows=None) -> None:
        """The new layout on the device, body after body: ``kept[b]`` particles of body b, those
        that change slots moved from ``src`` to ``dst`` (``moves[b]``: (src, dst), slots of
        the whole arrays; pairs that stay put are skipped), and its arrivals (``arrivals[b]``:
        a dict of host arrays, or None) at ``arrival_rows[b]`` (slots of the whole arrays;
        None: right after the kept ones). Sets the counts and ranges."""
        st = self.state.particles
        counts = [k + (0 if a is None else len(a["gid"])) for k, a in zip(kept, arrivals)]
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)
        come = [b for b, a in enumerate(arrivals) if a is not None and len(a["gid"])]
        if arrival_rows is None:
            arrival_rows = [np.arange(starts[b] + kept[b], starts[b] + counts[b]) for b in range(len(kept))]

        def changed(pairs, src_shift, dst_shift):
            src = np.concatenate([np.asarray(p[0], dtype=np.int64) for p in pairs]) - src_shift
            dst = np.concatenate([np.asarray(p[1], dtype=np.int64) for p in pairs]) - dst_shift
            return src[src != dst], dst[src != dst]

        rows = [arrival_rows[b] for b in come]
        incoming = {name: np.concatenate([arrivals[b][name] for b in come]) for name, _ in self._fields()} \
            if come else {}
        src, dst = changed(moves, 0, 0)
        self.moved_rows += len(src)
        self._arrange(self._fields(), src, dst, np.concatenate(rows) if rows else rows, incoming)
        for b, q in enumerate(self._internals()):
            if q is not None:  # indexed by slot too: the same moves, of this body's rows only
                src, dst = changed([moves[b]], 0, 0)
                self.moved_internal_rows += len(src)
                self._arrange([("internal", q)], src, dst, arrival_rows[b] if b in come else [],
                              {"internal": arrivals[b]["internal"]} if b in come else {})
        self.device_rows += sum(counts) - sum(kept)
        st.n = int(sum(counts))
        st.ranges = [(int(s), int(c)) for s, c in zip(starts, counts)]
        self._internal_views()
        if self.state.model.contact is not None:  # each body's bundles are views of its range
            self.state.bundles = self.state._bundles()

    def _rebuild(self, keep, arrivals):
        """Pack the kept slots (per body, ascending) and then the arrivals (per body, a dict
        of arrays) at the front of the arrays, body after body."""
        arrivals = [None] * len(keep) if arrivals is None else arrivals
        kept = [len(k) for k in keep]
        starts = np.cumsum([0] + [k + (0 if a is None else len(a["gid"])) for k, a in zip(kept, arrivals)])
        self._place([(np.asarray(k, dtype=np.int64), np.arange(s, s + len(k))) for k, s in zip(keep, starts)],
                    kept, arrivals)
        gids = []
        for k, a in zip(keep, arrivals):
            gids.append(self.gid[k])
            if a is not None:
                gids.append(a["gid"])
        self.gid = np.concatenate(gids)

    # -- migration ------------------------------------------------------------------------------

    def migrate(self) -> bool:
        """Send the particles that left this rank's block to their owners and take in those
        that arrived. Returns whether this rank's particle counts or order changed (then
        the plan's launches must be rebuilt)."""
        t0 = time.perf_counter()
        dom, st = self.domain, self.state.particles
        out, dest = self._leavers.find(st.positions, st.n)
        self.host_bytes += self._leavers.bytes
        stray = ~np.isin(dest, dom.neighbours)
        if np.any(stray):
            self.strays += int(stray.sum())
        out, dest = out[~stray], dest[~stray]
        outgoing = {s: None for s in dom.neighbours}
        if len(out):
            out_d = self._upload(out)
            data = {name: self._read(arr, out_d) for name, arr in self._fields()}
            bounds = [np.searchsorted(out, (start, start + count)) for start, count in st.ranges]
            qdata = [None if q is None else self._read(q, self._upload(out[lo:hi]))  # (indexed by slot)
                     for q, (lo, hi) in zip(self._internals(), bounds)]
            self.host_rows += len(out)
            for s in dom.neighbours:
                to_s = dest == s
                if not np.any(to_s):
                    continue
                msg = []
                for b, (lo, hi) in enumerate(bounds):
                    pick = np.flatnonzero(to_s[lo:hi]) + lo
                    part = {name: d[pick] for name, d in data.items()}
                    part["gid"] = self.gid[out[pick]]
                    if qdata[b] is not None:
                        part["internal"] = qdata[b][pick - lo]
                    msg.append(part)
                outgoing[s] = msg
        requests = [self.comm.isend(outgoing[s], dest=s, tag=_TAG_MIGRATE) for s in dom.neighbours]
        incoming = {s: self.comm.recv(source=s, tag=_TAG_MIGRATE) for s in dom.neighbours}
        self._mpi.Request.waitall(requests)
        arrived = [m for s, m in sorted(incoming.items()) if m is not None]
        if not len(out) and not arrived:
            self.seconds += time.perf_counter() - t0
            return False
        self.migrated += len(out)
        arrivals = []
        for b in range(len(st.ranges)):
            parts = [m[b] for m in arrived]
            arrivals.append({key: np.concatenate([p[key] for p in parts]) for key in parts[0]} if parts
                            else {"gid": self.gid[:0]})
        n_new = st.n - len(out) + sum(len(a["gid"]) for a in arrivals)
        if n_new > self.capacity:
            self._reallocate(self._capacity_for(n_new))
        self._repack(out, arrivals)
        self.seconds += time.perf_counter() - t0
        return True

    def _repack(self, out, arrivals):
        """The layout after the leavers ``out`` (slots, ascending) left and ``arrivals`` (per
        body, a dict of host arrays) came: each body's new range follows from the counts; a kept
        particle already inside its body's new range stays in its slot, the others move into
        the range's free slots (its leavers' and those the range gained), and the arrivals fill
        the rest. So the particle arrays move no more rows than the ranges' ends shift (one
        body: none where as many arrive as leave), not every particle behind the first leaver.
        Internal variables are indexed by slot too, so they move with their particles only."""
        st = self.state.particles
        old = list(st.ranges)
        bounds = [np.searchsorted(out, (start, start + count)) for start, count in old]
        kept = [int(count - (hi - lo)) for (_, count), (lo, hi) in zip(old, bounds)]
        counts = [k + len(a["gid"]) for k, a in zip(kept, arrivals)]
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        moves, rows = [], []
        gid = np.empty(int(sum(counts)), dtype=np.int64)
        for b, ((start, count), (lo, hi)) in enumerate(zip(old, bounds)):
            new_lo, new_hi = int(starts[b]), int(starts[b] + counts[b])
            leave = out[lo:hi]
            a, z = max(start, new_lo), min(start + count, new_hi)  # old and new range overlap: [a, z)
            if z > a:
                staying = np.ones(z - a, dtype=bool)
                inside = leave[(leave >= a) & (leave < z)]
                staying[inside - a] = False
                stay = np.arange(a, z)[staying]
                outside = np.concatenate([np.arange(start, a), np.arange(z, start + count)])
                free = np.concatenate([np.arange(new_lo, a), inside, np.arange(z, new_hi)])
            else:
                stay, outside, free = np.zeros(0, np.int64), np.arange(start, start + count), np.arange(new_lo, new_hi)
            movers = np.setdiff1d(outside, leave, assume_unique=True)  # as many as the range shifted or lost
            assert len(free) == len(movers) + len(arrivals[b]["gid"]), (b, len(free), len(movers))
            src = np.concatenate([stay, movers]).astype(np.int64)
            dst = np.concatenate([stay, free[:len(movers)]]).astype(np.int64)
            moves.append((src, dst))
            rows.append(free[len(movers):].astype(np.int64))
            gid[dst] = self.gid[src]
            gid[rows[-1]] = arrivals[b]["gid"]
        self._place(moves, kept, arrivals, rows)
        self.gid = gid

    # -- reads over all ranks -------------------------------------------------------------------

    def gather(self, local: dict[str, np.ndarray], root: int | None = 0):
        """Per-particle arrays of this rank's particles (first axis n) put together over all
        ranks in the global particle order: on ``root`` (None: on every rank); other ranks get
        None."""
        parts = (self.comm.allgather if root is None else lambda obj: self.comm.gather(obj, root=root))(
            (self.gid, local))
        if parts is None:
            return None
        gid = np.concatenate([g for g, _ in parts])
        order = np.argsort(gid, kind="stable")
        return {k: np.concatenate([d[k] for _, d in parts])[order] for k in local}

    def local_fields(self, names=None) -> dict[str, np.ndarray]:
        """Copies of this rank's per-particle arrays over all its bodies, first axis n (``x`` the
        current positions, ``v``, ``mass``, ``volume``, ``stress``, ``affine``, ``energy_<h>``,
        ``load_force_<k>``, ``load_offset_<k>``: those the scene has), in this rank's order
        (:attr:`gid`). ``names`` (optional) picks some of them, so a reader of two fields does
        not copy all the others from the device."""
        st = self.state.particles
        n = st.n
        fields = self._fields()
        if names is not None:
            names = set(names)
            fields = [(name, arr) for name, arr in fields if name in names]
        return {name: self._host(arr).get()[:n].copy() for name, arr in fields}

    def local_internal(self, body: int) -> np.ndarray:
        """A copy of this rank's internal variables of ``body``, (its count here, n_internal),
        in this rank's order (the body's slice of :attr:`gid`)."""
        st = self.state.particles
        q = st.internal[body]
        if not _has_internal(q):
            return q.numpy().copy()
        start, count = st.ranges[body]
        return self._host(self._qfull[body]).get()[start:start + count].copy()

    def gather_internal(self, body: int, root: int | None = 0):
        """Internal variables of ``body`` over all ranks, (n_body, n_internal), on ``root``."""
        st = self.state.particles
        start, count = st.ranges[body]
        q = st.internal[body]
        if not _has_internal(q):  # no internal variables: the empty array one process gives
            return q.numpy().copy() if root is None or self.domain.rank == root else None
        data = self._host(self._qfull[body]).get()[start:start + count].copy()
        gid = self.gid[start:start + count]
        get = self.comm.allgather if root is None else (lambda obj: self.comm.gather(obj, root=root))
        parts = get((gid, data))
        if parts is None:
            return None
        g = np.concatenate([p[0] for p in parts])
        order = np.argsort(g, kind="stable")
        return np.concatenate([p[1] for p in parts])[order]

    def sum_over_ranks(self, a: np.ndarray) -> np.ndarray:
        """The sum over ranks of each rank's array ``a`` (of one shape on every rank), the same
        on every rank (summed in rank order)."""
        parts = self.comm.allgather(np.ascontiguousarray(a))
        total = np.zeros_like(a)
        for p in parts:
            total += p
        return total

    def node_flags(self, flag) -> np.ndarray:
        """The whole padded grid's node flags (int32, on every rank) from each rank's ``flag``
        (a device array of its box), each node's from its owner."""
        dom = self.domain
        box = dom.box[dom.rank]
        own = dom.owned[dom.rank]
        local = flag.numpy()[tuple(slice(lo - b0, hi - b0) for (lo, hi), (b0, _) in zip(own, box))]
        parts = self.comm.allgather((own, np.ascontiguousarray(local)))
        whole = np.zeros(tuple(int(n) for n in self.state.model.nodes), dtype=np.int32)
        for o, part in parts:
            whole[tuple(slice(lo, hi) for lo, hi in o)] = part
        return whole

    def reduce_rows(self, rows: np.ndarray) -> np.ndarray:
        """The sum over ranks of each rank's ledger rows (steps, columns), the same on every
        rank (summed in rank order); the time-step column is rank 0's (every rank steps with the
        same Δt)."""
        parts = self.comm.allgather(np.ascontiguousarray(rows))
        total = np.zeros_like(rows)
        for p in parts:
            total += p
        total[:, E.DT] = parts[0][:, E.DT]
        return total

    def status(self) -> dict:
        """The status slots over all ranks (counts summed, earliest steps the minimum) and,
        for each kind of failure, the first particle: (global index, rank, position, speed,
        volume ratio J = V ρ₀ / m)."""
        st = self.state.particles
        s = self.state.status.numpy().copy()
        x = self._host(st.positions).get()
        v = self._host(st.v).get()
        firsts = {}
        for kind, count, first in (("nonfinite", S.STATUS_NONFINITE, S.STATUS_FIRST_NONFINITE),
                                   ("runaway", S.STATUS_RUNAWAY, S.STATUS_FIRST_RUNAWAY),
                                   ("out", S.STATUS_OUT_OF_GRID, S.STATUS_FIRST_OUT)):
            if s[count] > 0:
                i = int(s[first])
                if not 0 <= i < st.n:  # the slot of a particle that has since moved to another rank
                    continue
                g = int(self.gid[i])
                body = next(b for b, (start, n) in enumerate(self.global_ranges) if start <= g < start + n)
                m, vol = float(st.mass.numpy()[i]), float(st.volume.numpy()[i])
                ratio = vol * self.state.model.bodies[body].density / m if m > 0 else float("nan")
                firsts[kind] = (g, self.domain.rank, x[i].tolist(), float(np.linalg.norm(v[i].astype(np.float64))),
                                ratio)
        n_out = 0
        if s[S.STATUS_OUT_OF_GRID] > 0:
            lo, hi = self.state.model.grid.lower, self.state.model.grid.upper
            xs = x[:st.n].astype(np.float64)
            n_out = int(np.sum(~np.all((xs >= lo) & (xs < hi), axis=1)))
        parts = self.comm.allgather((s, firsts, n_out, self.strays))
        total = np.zeros_like(s)
        for slot in range(len(s)):
            values = [p[0][slot] for p in parts]
            total[slot] = min(values) if slot in _MIN_SLOTS else sum(values)
        first = {}
        for _, f, _, _ in parts:
            for kind, item in f.items():
                if kind not in first or item[0] < first[kind][0]:
                    first[kind] = item
        return {"slots": total, "first": first, "n_out": sum(p[2] for p in parts),
                "strays": sum(p[3] for p in parts)}

    def state_dict(self, local: dict, root: int | None = None) -> dict | None:
        """A single-process :meth:`~warpmpm.state.State.state_dict` of the whole run, on ``root``
        (None: on every rank; the other ranks get None), from this rank's own (``local``, whose
        particle arrays hold this rank's particles first): the particle arrays in global order
        (both position buffers the current positions), the status slots and the ledger's
        running totals summed over ranks. A collective."""
        st = self.state.particles
        n, cap = st.n, self.capacity
        per = {k: local[k][:n] for k in ("v", "mass", "volume", "stress", "affine") if k in local}
        per["x"] = local["x1" if st.parity else "x0"][:n]
        per.update({k: local[k][:n] for k in local if k.startswith(("load_force_", "load_offset_"))})
        if "energy_p" in local:
            halves = len(local["energy_p"]) // cap
            per["energy_p"] = np.stack([local["energy_p"][h * cap:h * cap + n] for h in range(halves)], axis=1)
        full = self.gather(per, root=root)
        # the scene's masses as each rank holds them: those of the particles it took at the start
        held, mass0 = self.state.gid, local["mass_initial"]
        if held is None:  # a state built on the whole scene on every rank: rank 0's stands for all
            held, mass0 = ((np.arange(len(mass0), dtype=np.int64), mass0) if self.domain.rank == 0
                           else (np.zeros(0, np.int64), mass0[:0]))
        masses = (self.comm.allgather if root is None else lambda obj: self.comm.gather(obj, root=root))(
            (held, mass0))
        internals = [self.gather_internal(b, root=root) if _has_internal(st.internal[b]) else None
                     for b in range(len(st.ranges))]
        status = self.status()["slots"]
        totals = self.reduce_rows(local["ledger_totals"][None, :])[0] if "ledger_totals" in local else None
        if full is None:  # not the root
            return None
        out = dict(local)
        gid = np.concatenate([g for g, _ in masses])
        out["mass_initial"] = np.concatenate([m for _, m in masses])[np.argsort(gid, kind="stable")]
        out["x0"], out["x1"] = full["x"].copy(), full.pop("x").copy()
        if "energy_p" in full:
            full["energy_p"] = np.ascontiguousarray(full["energy_p"].T).reshape(-1)
        out.update(full)
        for b, q in enumerate(internals):
            if q is not None:  # bodies without internal variables keep their empty array
                out[f"internal_{b}"] = q.astype(local[f"internal_{b}"].dtype)
        out["status"] = status.astype(local["status"].dtype)
        if totals is not None:
            out["ledger_totals"] = totals
        return out

    def check(self, state: dict) -> tuple:
        """Raise ``ValueError`` where a whole-run ``state`` does not fit the scene, checked
        against the whole scene's layout before anything on this rank is rearranged. Returns
        the checked contact flags and forces (:meth:`~warpmpm.state.State.check_state_dict`)."""
        st = self.state.particles
        rows = [count if _has_internal(q) else q.shape[0] for q, (_, count) in zip(st.internal, self.global_ranges)]
        return self.state.check_state_dict(state, layout=(self.n_global, rows))

    def load(self, state: dict, by_ids: bool, checked: tuple) -> None:
        """Restore a whole-run ``state`` (a single-process state dict, from any number of
        ranks, that :meth:`check` found fit on every rank, giving ``checked``; ``by_ids``: it
        was written sorted, its ``ids`` checked to name each particle once). This rank's rows
        are picked on the host, so that the device holds this rank's particles only."""
        slots, gids = self._own_slots(state, by_ids)
        n = sum(len(g) for g in gids)
        self._lay_out([len(g) for g in gids], self._capacity_for(n))
        self.state.load_checked(self._own_state(state, slots, by_ids), *checked)
        self.gid = np.concatenate(gids)
        self.strays = 0  # counted since the restored state, as the status slots are
        if self.domain.rank != 0:  # the run's sums so far live on rank 0; the others add from zero
            status = self.state.status.numpy()
            for slot in (S.STATUS_OUT_OF_GRID, S.STATUS_NONFINITE, S.STATUS_REMOVED, S.STATUS_RUNAWAY):
                status[slot] = 0
            self.state.status.assign(status)
            if self.state.ledger_totals is not None:
                self.state.ledger_totals.zero_()

    def _own_slots(self, state: dict, by_ids: bool) -> tuple[list, list]:
        """Per body, the slots in ``state``'s arrays of this rank's particles (those whose
        current position lies in its block) and their global indices, ascending by index."""
        x = np.asarray(state["x1" if int(state["parity"]) else "x0"])
        slots = [idx + s for idx, (s, _) in zip(select_own(self.domain, x, self.global_ranges), self.global_ranges)]
        if not by_ids:
            return slots, slots
        ids = np.asarray(state["ids"])  # sorting keeps each body's range: its slots hold its particles
        by_index = [s[np.argsort(ids[s], kind="stable")] for s in slots]
        return by_index, [ids[s].astype(np.int64) for s in by_index]

    def _lay_out(self, counts: list, capacity: int) -> None:
        """Empty particle arrays of ``capacity`` slots, with the ranges of ``counts`` particles
        per body (what a restore then writes)."""
        st = self.state.particles
        st.n, st.ranges = 0, [(0, 0)] * len(counts)
        self._reallocate(capacity)
        starts = np.cumsum([0] + list(counts))
        st.n, st.ranges = int(starts[-1]), [(int(a), int(c)) for a, c in zip(starts[:-1], counts)]
        self._internal_views()
        self.state.bundles = self.state._bundles()

    def _own_state(self, state: dict, slots: list, by_ids: bool) -> dict:
        """``state`` with this rank's rows only (``slots``, per body), each particle array of
        this rank's capacity (zero past its particles) and each body's internal variables of
        its count; the whole-run entries (ledger, clock, masses, grid flags) as they are."""
        from .state import is_particle_key, status_by_index

        rows, cap = np.concatenate(slots), self.capacity
        out = {k: v for k, v in state.items() if k != "ids"}
        for key, value in state.items():
            if is_particle_key(key) and key != "ids":
                out[key] = _padded(np.asarray(value)[rows], cap)
        if "energy_p" in state:
            halves = np.asarray(state["energy_p"]).reshape(-1, self.n_global)[:, rows]
            out["energy_p"] = np.concatenate([_padded(h, cap) for h in halves])
        for b, (s, (start, _)) in enumerate(zip(slots, self.global_ranges)):
            if _has_internal(self.state.particles.internal[b]):
                out[f"internal_{b}"] = np.asarray(state[f"internal_{b}"])[s - start]
        if by_ids and "status" in state:
            out["status"] = status_by_index(state)
        return out


def _padded(rows: np.ndarray, capacity: int) -> np.ndarray:
    """``rows`` followed by zero rows up to ``capacity``."""
    out = np.zeros((capacity,) + rows.shape[1:], dtype=rows.dtype)
    out[:len(rows)] = rows
    return out


_MIN_SLOTS = (S.STATUS_FIRST_OUT, S.STATUS_FIRST_NONFINITE, S.STATUS_NONFINITE_STEP, S.STATUS_FIRST_RUNAWAY,
              S.STATUS_RUNAWAY_STEP)
