"""Halo exchanges of a decomposed run: the grid values that ranks share, as host calls in the
plan (:class:`~warpmpm.plan.StepBuilder`).

After every scatter (mass, momentum, force, the loads' forces, MUSL's re-map), each rank's
partial sums on its ghost nodes go to the nodes' owners, which add them; the ghosts are then
zeroed, so the grid kernels, which run over a rank's whole box, book each node's ledger terms
on its owner only (a node of zero mass adds nothing). After every node-velocity solve (v⁰, v¹,
ṽ) the owners send their values back to the ghosts, before any unfold or gather reads them.
With adaptive Δt the step's largest particle speed becomes the maximum over all ranks before
the clock sets the next Δt.

Transports (:data:`TRANSPORTS`), chosen at start and reported by :attr:`HaloExchange.transport`:

* ``"views"`` (the CPU's): MPI reads and writes numpy views of the grid arrays, no copies;
* ``"staged"`` (CUDA with an MPI that cannot read device memory): each slab a neighbour needs
  is packed into a contiguous device buffer, copied to a pinned host buffer for MPI, and the
  received slabs go back the same way and are added (or written) on the device by a kernel;
  only the slabs travel, never a whole array;
* ``"device"`` (a CUDA-aware MPI): the same packed device buffers handed to MPI directly.

``"auto"`` takes ``"views"`` on the CPU and, on CUDA, ``"device"`` when the MPI library says it
is CUDA-aware (:func:`cuda_aware_mpi`), else ``"staged"``; ``"device"`` asked for by name is
refused when the library does not say so, unless ``WARPMPM_CUDA_AWARE=1``. ``Decomposition(halo=...)`` or the
environment variable ``WARPMPM_HALO`` overrides it (``"staged"`` also runs on the CPU, which is
how the tests check it). Sends and receives are non-blocking (``Isend``/``Irecv``) and all of
one exchange are in flight together; received sums are added in ascending rank order, so a run
is deterministic for a given decomposition, and every transport gives the same bits.

Overlap (``Decomposition(overlap=True)``, the default): an exchange enters the plan as a start
(:meth:`HaloExchange.start_sum`, :meth:`~HaloExchange.start_copy`: slabs packed into buffers of
their own, messages posted) and a finish (:meth:`~HaloExchange.finish`), and the node kernel
that follows it runs in between on the nodes it leaves alone, then on the rest
(:meth:`~warpmpm.plan.StepBuilder.launch_nodes`). Node kernels, not the particle scatter, fill
the window: they compute each node from that node alone, so splitting them changes no value
and the particles keep their bits, where splitting the scatter would change the order of the
additions on the nodes both halves reach and need a pass over the particles to sort them.
"""

from __future__ import annotations

import functools
import os
import time
from typing import Any

import numpy as np
import warp as wp

from .decomposition import shell

__all__ = ["HaloExchange", "TRANSPORTS", "cuda_aware_mpi", "choose_transport"]

_TAG_SUM, _TAG_COPY = 71, 72
TRANSPORTS = ("auto", "views", "staged", "device")


def cuda_aware_mpi() -> tuple[bool, str]:
    """Whether the MPI library under mpi4py takes CUDA device buffers, and how that was found:
    Open MPI's ``MPIX_Query_cuda_support()`` or MPICH's ``MPIX_GPU_query_support`` (which
    MPICH answers yes only when its GPU support is on, ``MPIR_CVAR_ENABLE_GPU=1``); a library
    with neither is taken as not CUDA-aware."""
    import ctypes

    from mpi4py import MPI

    try:
        lib = ctypes.CDLL(MPI.__file__)  # its symbol lookup reaches the MPI library it links
    except OSError as e:
        return False, f"the MPI library could not be opened ({e})"
    fn = getattr(lib, "MPIX_Query_cuda_support", None)
    if fn is not None:
        fn.restype = ctypes.c_int
        ok = bool(fn())
        return ok, f"MPIX_Query_cuda_support() = {int(ok)}"
    fn = getattr(lib, "MPIX_GPU_query_support", None)
    if fn is not None:
        out = ctypes.c_int(0)
        fn.argtypes = (ctypes.c_int, ctypes.POINTER(ctypes.c_int))
        fn.restype = ctypes.c_int
        rc = fn(0, ctypes.byref(out))  # MPIX_GPU_SUPPORT_CUDA = 0
        ok = rc == 0 and bool(out.value)
        return ok, f"MPIX_GPU_query_support(CUDA) = {out.value}"
    return False, "the MPI library has no CUDA query (taken as not CUDA-aware)"


def choose_transport(requested: str | None, device) -> tuple[str, str]:
    """(transport, why) for ``requested`` (one of :data:`TRANSPORTS`, None: the environment's
    ``WARPMPM_HALO``, else ``"auto"``) on ``device``."""
    why = "requested"
    if requested is None:
        requested = os.environ.get("WARPMPM_HALO") or "auto"
        why = "WARPMPM_HALO" if "WARPMPM_HALO" in os.environ else "auto"
    if requested not in TRANSPORTS:
        raise ValueError(f"halo transport must be one of {', '.join(map(repr, TRANSPORTS))}, got {requested!r} "
                         f"(Decomposition(halo=...) or WARPMPM_HALO)")
    if requested == "views" and not device.is_cpu:
        raise ValueError("halo='views' needs the CPU device (numpy views of the grid arrays): on CUDA use "
                         "'staged', 'device' (a CUDA-aware MPI) or 'auto'")
    if requested == "device" and device.is_cpu:
        raise ValueError("halo='device' hands CUDA buffers to MPI: on the CPU use 'views', 'staged' or 'auto'")
    if requested == "device" and os.environ.get("WARPMPM_CUDA_AWARE") != "1":
        ok, how = cuda_aware_mpi()
        if not ok:  # device pointers to an MPI that reads them as host memory crash or corrupt
            raise ValueError(f"halo='device' needs a CUDA-aware MPI, and this one does not say it is ({how}): use "
                             f"'staged' or 'auto', or set WARPMPM_CUDA_AWARE=1 if you know it is")
    if requested != "auto":
        return requested, why
    if device.is_cpu:
        return "views", "the CPU: numpy views"
    ok, how = cuda_aware_mpi()
    return ("device" if ok else "staged"), how


@wp.kernel(enable_backward=False, module="unique")
def _add_slab(dst: wp.array3d(dtype=Any), src: wp.array3d(dtype=Any)):
    """A contiguous received slab ``src`` added into the strided view ``dst`` of a grid array."""
    i, j, k = wp.tid()
    dst[i, j, k] = dst[i, j, k] + src[i, j, k]


@wp.kernel(enable_backward=False, module="unique")
def _max_slab(dst: wp.array3d(dtype=Any), src: wp.array3d(dtype=Any)):
    """The larger of a contiguous received slab ``src`` and the strided view ``dst``, into ``dst``."""
    i, j, k = wp.tid()
    dst[i, j, k] = wp.max(dst[i, j, k], src[i, j, k])


class _HostArray:
    """A device array as numpy: a view on the CPU (no copy), a staged copy (written back by
    :meth:`put`) on CUDA."""

    def __init__(self, arr):
        self.arr = arr
        self.view = arr.numpy() if arr.device.is_cpu else None

    def get(self) -> np.ndarray:
        return self.view if self.view is not None else self.arr.numpy()

    def put(self, data: np.ndarray) -> None:
        if self.view is None:
            self.arr.assign(data)


class _Slab:
    """One array's part in one box: the strided device view, its contiguous device buffer and,
    staged, its host buffer (pinned on CUDA)."""

    def __init__(self, arr, box, staged: bool):
        self.view = arr[tuple(slice(lo, hi) for lo, hi in box)]
        self.dev = wp.empty(self.view.shape, dtype=arr.dtype, device=arr.device)
        self.host = None
        if staged:
            self.host = wp.empty(self.view.shape, dtype=arr.dtype, device="cpu", pinned=arr.device.is_cuda)
        self.np = self.host.numpy() if staged else None

    def buffer(self):
        """What MPI reads or writes: the host buffer (numpy), or the device buffer itself."""
        return self.np if self.np is not None else self.dev


class _InFlight:
    """An exchange whose messages are posted: its arrays (and their numpy views with the
    ``views`` transport), the MPI requests, the receive buffers by rank and the packed sends
    kept alive until they complete; ``sum`` for a halo sum (``largest``: of maxima), else a copy."""

    def __init__(self, arrays, data=None):
        self.arrays, self.data = arrays, data
        self.requests, self.received, self.outgoing = [], {}, []
        self.sum = False
        self.largest = False


class HaloExchange:
    """The grid exchanges between ``domain``'s rank and its neighbours over ``comm`` (mpi4py),
    through ``transport`` (:data:`TRANSPORTS`; None: ``WARPMPM_HALO`` or ``"auto"``).

    With ``overlap`` each exchange is recorded in the plan as a start (messages posted) and a
    finish (waited for, applied), and the node kernel that follows it, if one does, runs in
    between on the nodes the exchange leaves alone
    (:meth:`~warpmpm.plan.StepBuilder.launch_nodes`).

    Attributes:
        transport: the transport in use; ``transport_reason`` how it was chosen.
        overlap: whether node kernels overlap the exchanges; ``sum_parts`` and ``copy_parts``
            (nodes left alone by a sum or a copy, the rest of the box as disjoint boxes), in the
            indices of this rank's node arrays: a sum's are
            :attr:`~warpmpm.decomposition.Domain.core` (None when there is none), a copy's the
            owned nodes.
        sums, copies: exchanges done so far (each one call with all neighbours);
        seconds: host time spent in them (s).
    """

    def __init__(self, domain, comm, device=None, transport: str | None = None, overlap: bool = True):
        from mpi4py import MPI  # only decomposed runs need it

        self._mpi = MPI
        self.domain, self.comm = domain, comm
        self.device = wp.get_device(device) if device is not None else wp.get_device("cpu")
        self.transport, self.transport_reason = choose_transport(transport, self.device)
        self._hosts: dict[int, _HostArray] = {}
        self._slabs: dict[tuple, _Slab] = {}
        self.sums = self.copies = 0
        self.seconds = 0.0
        self._mass_copies: dict[int, Any] = {}
        # the exchanged boxes in the indices of this rank's node arrays (its box's, not the grid's)
        lo = [a for a, _ in domain.my_box]

        def local(box):
            return None if box is None else tuple((b0 - o, b1 - o) for (b0, b1), o in zip(box, lo))

        self._ghosts_of = {s: local(b) for s, b in domain.ghosts_of.items()}
        self._shared_with = {s: local(b) for s, b in domain.shared_with.items()}
        # (nodes a node kernel may run on while the exchange is in flight, the rest of the box as
        # disjoint boxes): a sum writes the ghosts and the shared nodes, so its core is
        # Domain.core (None: the blocks too thin to leave one); a copy writes the ghosts alone
        self.overlap = bool(overlap)
        box, core, owned = local(domain.my_box), local(domain.core), local(domain.owned[domain.rank])
        self.sum_parts = (core, shell(box, core))
        self.copy_parts = (owned, shell(box, owned))

    def _host(self, arr) -> _HostArray:
        h = self._hosts.get(id(arr))
        if h is None or h.arr is not arr:
            h = self._hosts[id(arr)] = _HostArray(arr)
        return h

    def _slab(self, arr, box, peer) -> _Slab:
        # one buffer a neighbour and direction: two neighbours may exchange the same box (a block
        # as thin as the ghost layers, diagonal neighbours), and their receives must not share one
        key = (id(arr), box, peer)
        s = self._slabs.get(key)
        if s is None:
            s = self._slabs[key] = _Slab(arr, box, self.transport == "staged")
        return s

    @staticmethod
    def _slices(box):
        return tuple(slice(lo, hi) for lo, hi in box)

    # -- the "views" transport (CPU): numpy views, no copies -----------------------------------

    def _post_views(self, arrays, send_boxes, recv_boxes, tag) -> _InFlight:
        """Post the receives of each neighbour s's values for ``recv_boxes[s]`` and the sends of
        ``arrays``' values in ``send_boxes[s]`` (packed into buffers of their own, so the
        arrays may change while the messages travel)."""
        data = [self._host(a).get() for a in arrays]
        dtype = data[0].dtype
        out = _InFlight(arrays, data)
        for s in self.domain.neighbours:
            box = recv_boxes[s]
            if box is None:
                continue
            sl = self._slices(box)
            buf = np.empty(sum(d[sl].size for d in data), dtype=dtype)
            out.received[s] = buf
            out.requests.append(self.comm.Irecv(buf, source=s, tag=tag))
        for s in self.domain.neighbours:
            box = send_boxes[s]
            if box is None:
                continue
            sl = self._slices(box)
            buf = np.concatenate([d[sl].reshape(-1) for d in data])
            out.outgoing.append(buf)  # alive until the send completes
            out.requests.append(self.comm.Isend(buf, dest=s, tag=tag))
        return out

    @staticmethod
    def _unpack(buf, data, sl):
        out, k = [], 0
        for d in data:
            shape = d[sl].shape
            n = int(np.prod(shape))
            out.append(buf[k:k + n].reshape(shape))
            k += n
        return out

    # -- the "staged" and "device" transports: slabs packed on the device ---------------------

    def _post_slabs(self, arrays, send_boxes, recv_boxes, tag) -> _InFlight:
        """As :meth:`_post_views` with one message a neighbour and array, through packed slabs
        (the received slabs' device buffers hold the data once :meth:`_wait` returns)."""
        staged = self.transport == "staged"
        out = _InFlight(arrays)
        out.received = {s: [self._slab(a, recv_boxes[s], ("from", s)) for a in arrays]
                        for s in self.domain.neighbours if recv_boxes[s] is not None}
        sending = {s: [self._slab(a, send_boxes[s], ("to", s)) for a in arrays]
                   for s in self.domain.neighbours if send_boxes[s] is not None}
        for slabs in sending.values():
            for sl in slabs:
                wp.copy(sl.dev, sl.view)
                if staged:
                    wp.copy(sl.host, sl.dev)
        wp.synchronize_device(self.device)  # the packed buffers complete before MPI reads them
        for s, slabs in out.received.items():
            for k, sl in enumerate(slabs):
                out.requests.append(self.comm.Irecv(sl.buffer(), source=s, tag=tag * 64 + k))
        for s, slabs in sending.items():
            for k, sl in enumerate(slabs):
                out.requests.append(self.comm.Isend(sl.buffer(), dest=s, tag=tag * 64 + k))
        return out

    def _post(self, arrays, send_boxes, recv_boxes, tag) -> _InFlight:
        # the views transport packs an exchange's arrays into one buffer a neighbour: one dtype
        # (refused on every transport alike, so that a run fails the same on the CPU and on CUDA)
        scalars = {wp.dtype_to_numpy(getattr(a.dtype, "_wp_scalar_type_", a.dtype)) for a in arrays}
        if len(scalars) > 1:
            raise TypeError(f"a halo exchange's arrays must share one scalar type, got "
                            f"{sorted(np.dtype(t).name for t in scalars)}: exchange them one type at a time")
        post = self._post_views if self.transport == "views" else self._post_slabs
        return post(arrays, send_boxes, recv_boxes, tag)

    def _wait(self, flight: _InFlight) -> None:
        self._mpi.Request.Waitall(flight.requests)
        if self.transport == "staged":
            for slabs in flight.received.values():
                for sl in slabs:
                    wp.copy(sl.dev, sl.host)

    # -- the exchanges: each a start (messages posted) and a finish (waited for, applied) --------

    def start_sum(self, arrays) -> _InFlight:
        """Post the ghost partial sums of ``arrays`` (this rank's 3D node arrays) to their
        owners and the receives of the owners' share; :meth:`finish` adds them."""
        t0 = time.perf_counter()
        flight = self._post(arrays, self._ghosts_of, self._shared_with, _TAG_SUM)
        flight.sum = True
        self.seconds += time.perf_counter() - t0
        return flight

    def start_max(self, arrays) -> _InFlight:
        """As :meth:`start_sum`, for node arrays of partial maxima: :meth:`finish` keeps the
        largest of each owner's and the received values."""
        flight = self.start_sum(arrays)
        flight.largest = True
        return flight

    def start_copy(self, arrays) -> _InFlight:
        """Post the owners' values of ``arrays`` to the ranks that hold them as ghosts and the
        receives of this rank's ghosts; :meth:`finish` writes them."""
        t0 = time.perf_counter()
        flight = self._post(arrays, self._shared_with, self._ghosts_of, _TAG_COPY)
        self.seconds += time.perf_counter() - t0
        return flight

    def finish(self, flight: _InFlight) -> None:
        """Wait for an exchange's messages and apply them: a sum zeroes the ghosts and adds the
        received partial sums into the owned nodes, in ascending rank order (a fixed order of
        the additions); a copy writes the received values into the ghosts."""
        t0 = time.perf_counter()
        self._wait(flight)
        dom = self.domain
        if flight.sum:
            for s in dom.neighbours:
                if self._ghosts_of[s] is not None:
                    self._zero(flight, self._ghosts_of[s], s)
        boxes = self._shared_with if flight.sum else self._ghosts_of
        for s in dom.neighbours:  # ascending ranks
            if s in flight.received:
                self._apply(flight, boxes[s], s)
        if self.transport != "views":
            wp.synchronize_device(self.device)
        if flight.sum:
            self.sums += 1
        else:
            self.copies += 1
        self.seconds += time.perf_counter() - t0

    def _zero(self, flight, box, s) -> None:
        if self.transport == "views":
            for d in flight.data:
                d[self._slices(box)] = 0
        else:
            for a in flight.arrays:
                self._slab(a, box, ("to", s)).view.zero_()

    def _apply(self, flight, box, s) -> None:
        if self.transport == "views":
            sl = self._slices(box)
            for d, part in zip(flight.data, self._unpack(flight.received[s], flight.data, sl)):
                if flight.largest:
                    np.maximum(d[sl], part, out=d[sl])
                elif flight.sum:
                    d[sl] += part
                else:
                    d[sl] = part
        else:
            for sl in flight.received[s]:
                if flight.sum:
                    wp.launch(_max_slab if flight.largest else _add_slab, sl.dev.shape, [sl.view, sl.dev],
                              device=self.device)
                else:
                    wp.copy(sl.view, sl.dev)

    def sum_to_owners(self, arrays) -> None:
        """Ghost partial sums of ``arrays`` (this rank's 3D node arrays) added into their owners'
        nodes; the ghosts zeroed."""
        self.finish(self.start_sum(arrays))

    def max_to_owners(self, arrays) -> None:
        """Ghost partial maxima of ``arrays`` (this rank's 3D node arrays) taken into their
        owners' nodes (the largest of all); the ghosts zeroed."""
        self.finish(self.start_max(arrays))

    def copy_to_ghosts(self, arrays) -> None:
        """The owners' values of ``arrays`` written into the ghost nodes that hold them."""
        self.finish(self.start_copy(arrays))

    def max_to_all(self, arr) -> None:
        """Each entry of ``arr`` (a small device array: the step's largest particle speed and
        largest current wave speed) set to its maximum over all ranks."""
        mine = arr.numpy()
        out = np.empty_like(mine)
        self.comm.Allreduce(mine, out, op=self._mpi.MAX)
        arr.assign(out)

    # -- the plan's hooks (:class:`~warpmpm.plan.StepBuilder`) ---------------------------------

    def after_scatter(self, step, grid_m, grid_a, grid_b=None) -> None:
        arrays = [a for a in (grid_m, grid_a, grid_b) if a is not None]
        what = "ghost nodes' partial sums to their owners (MPI)"
        if self.overlap:
            step.start_exchange(functools.partial(self.start_sum, arrays), self.finish, "halo_sum", what,
                                self.sum_parts)
        else:
            step.host(functools.partial(self.sum_to_owners, arrays), "halo_sum", what)

    def after_velocity(self, step, grid_v) -> None:
        what = "owners' node velocities to their ghosts (MPI)"
        if self.overlap:
            step.start_exchange(functools.partial(self.start_copy, [grid_v]), self.finish, "halo_copy", what,
                                self.copy_parts)
        else:
            step.host(functools.partial(self.copy_to_ghosts, [grid_v]), "halo_copy", what)

    def masses_with_ghosts(self, step, grid_m):
        """A copy of the node masses ``grid_m`` whose ghosts hold their owners' sums, refreshed by
        a host call recorded now; returns its flat view. For kernels that read node masses
        after a scatter's halo sum zeroed the ghosts' (the loads' weights)."""
        copy = self._mass_copies.get(id(grid_m))  # one a field (with contact, one a body)
        if copy is None:
            copy = self._mass_copies[id(grid_m)] = wp.zeros(grid_m.shape, dtype=grid_m.dtype, device=grid_m.device)

        def refresh():
            wp.copy(copy, grid_m)
            self.copy_to_ghosts([copy])

        step.host(refresh, "halo_copy", "node masses with their ghosts, for the loads' weights (MPI)")
        return copy.flatten()

    def before_clock(self, step) -> None:
        step.host(functools.partial(self.max_to_all, step.state.vmax), "allreduce",
                  "largest particle speed over all ranks, for the next Δt (MPI)")
