"""Halo exchanges of a decomposed run: the grid values that ranks share, as host calls in the
plan (:class:`~warpmpm.plan.StepBuilder`).

After every scatter (mass, momentum, force, the loads' forces, MUSL's re-map), each rank's
partial sums on its ghost nodes go to the nodes' owners, which add them; the ghosts are then
zeroed, so the grid kernels, which run over a rank's whole box, book each node's ledger terms
on its owner only (a node of zero mass adds nothing). After every node-velocity solve (v⁰, v¹,
ṽ) the owners send their values back to the ghosts, before any unfold or gather reads them.
With adaptive Δt the step's largest particle speed becomes the maximum over all ranks before
the clock sets the next Δt.

Buffers are numpy views of the grid arrays on the CPU (no copies); on CUDA each exchanged
array is staged through host memory whole (a CUDA-aware MPI could take device pointers and
pinned slabs would move less: not done yet). Sends and receives are non-blocking
(``Isend``/``Irecv``) and all of one exchange are in flight together; received sums are
added in ascending rank order, so a run is deterministic for a given decomposition.
"""

from __future__ import annotations

import functools
import time

import numpy as np

__all__ = ["HaloExchange"]

_TAG_SUM, _TAG_COPY = 71, 72


class _HostArray:
    """A device array as numpy: a view on the CPU, a staged copy (written back) on CUDA."""

    def __init__(self, arr):
        self.arr = arr
        self.view = arr.numpy() if arr.device.is_cpu else None

    def get(self) -> np.ndarray:
        return self.view if self.view is not None else self.arr.numpy()

    def put(self, data: np.ndarray) -> None:
        if self.view is None:
            self.arr.assign(data)


class HaloExchange:
    """The grid exchanges between ``domain``'s rank and its neighbours over ``comm`` (mpi4py).

    Attributes:
        sums, copies: exchanges done so far (each one call with all neighbours);
        seconds: host time spent in them (s).
    """

    def __init__(self, domain, comm):
        from mpi4py import MPI  # only decomposed runs need it

        self._mpi = MPI
        self.domain, self.comm = domain, comm
        self._hosts: dict[int, _HostArray] = {}
        self.sums = self.copies = 0
        self.seconds = 0.0
        self._mass_copy = None
        # the exchanged boxes in the indices of this rank's node arrays (its box's, not the grid's)
        lo = [a for a, _ in domain.my_box]

        def local(box):
            return None if box is None else tuple((b0 - o, b1 - o) for (b0, b1), o in zip(box, lo))

        self._ghosts_of = {s: local(b) for s, b in domain.ghosts_of.items()}
        self._shared_with = {s: local(b) for s, b in domain.shared_with.items()}

    def _host(self, arr) -> _HostArray:
        h = self._hosts.get(id(arr))
        if h is None or h.arr is not arr:
            h = self._hosts[id(arr)] = _HostArray(arr)
        return h

    @staticmethod
    def _slices(box):
        return tuple(slice(lo, hi) for lo, hi in box)

    def _exchange(self, arrays, send_boxes, recv_boxes, tag):
        """Send each neighbour s the values of ``arrays`` in ``send_boxes[s]`` and receive its
        values for ``recv_boxes[s]``; returns (host arrays, data, received buffers by rank)."""
        MPI = self._mpi
        hosts = [self._host(a) for a in arrays]
        data = [h.get() for h in hosts]
        dtype = data[0].dtype
        requests, received, outgoing = [], {}, []
        for s in self.domain.neighbours:
            box = recv_boxes[s]
            if box is None:
                continue
            sl = self._slices(box)
            buf = np.empty(sum(d[sl].size for d in data), dtype=dtype)
            received[s] = buf
            requests.append(self.comm.Irecv(buf, source=s, tag=tag))
        for s in self.domain.neighbours:
            box = send_boxes[s]
            if box is None:
                continue
            sl = self._slices(box)
            buf = np.concatenate([d[sl].reshape(-1) for d in data])
            outgoing.append(buf)  # alive until the send completes
            requests.append(self.comm.Isend(buf, dest=s, tag=tag))
        MPI.Request.Waitall(requests)
        return hosts, data, received

    @staticmethod
    def _unpack(buf, data, sl):
        out, k = [], 0
        for d in data:
            shape = d[sl].shape
            n = int(np.prod(shape))
            out.append(buf[k:k + n].reshape(shape))
            k += n
        return out

    def sum_to_owners(self, arrays) -> None:
        """Ghost partial sums of ``arrays`` (this rank's 3D node arrays) added into their owners'
        nodes; the ghosts zeroed."""
        t0 = time.perf_counter()
        dom = self.domain
        hosts, data, received = self._exchange(arrays, self._ghosts_of, self._shared_with, _TAG_SUM)
        for s in dom.neighbours:
            if self._ghosts_of[s] is not None:
                sl = self._slices(self._ghosts_of[s])
                for d in data:
                    d[sl] = 0
        for s in dom.neighbours:  # ascending ranks: a fixed order of the additions
            if s in received:
                sl = self._slices(self._shared_with[s])
                for d, part in zip(data, self._unpack(received[s], data, sl)):
                    d[sl] += part
        for h, d in zip(hosts, data):
            h.put(d)
        self.sums += 1
        self.seconds += time.perf_counter() - t0

    def copy_to_ghosts(self, arrays) -> None:
        """The owners' values of ``arrays`` written into the ghost nodes that hold them."""
        t0 = time.perf_counter()
        dom = self.domain
        hosts, data, received = self._exchange(arrays, self._shared_with, self._ghosts_of, _TAG_COPY)
        for s in dom.neighbours:
            if s in received:
                sl = self._slices(self._ghosts_of[s])
                for d, part in zip(data, self._unpack(received[s], data, sl)):
                    d[sl] = part
        for h, d in zip(hosts, data):
            h.put(d)
        self.copies += 1
        self.seconds += time.perf_counter() - t0

    def max_to_all(self, arr) -> None:
        """``arr`` (a device array of one value) set to its maximum over all ranks."""
        h = self._host(arr)
        d = h.get()
        d[...] = self.comm.allreduce(float(d[0]), op=self._mpi.MAX)
        h.put(d)

    # -- the plan's hooks (:class:`~warpmpm.plan.StepBuilder`) ---------------------------------

    def after_scatter(self, step, grid_m, grid_a, grid_b=None) -> None:
        arrays = [a for a in (grid_m, grid_a, grid_b) if a is not None]
        step.host(functools.partial(self.sum_to_owners, arrays), "halo_sum",
                  "ghost nodes' partial sums to their owners (MPI)")

    def after_velocity(self, step, grid_v) -> None:
        step.host(functools.partial(self.copy_to_ghosts, [grid_v]), "halo_copy",
                  "owners' node velocities to their ghosts (MPI)")

    def masses_with_ghosts(self, step, grid_m):
        """A copy of the node masses ``grid_m`` whose ghosts hold their owners' sums, refreshed by
        a host call recorded now; returns its flat view. For kernels that read node masses
        after a scatter's halo sum zeroed the ghosts' (the loads' weights)."""
        import warp as wp

        if self._mass_copy is None:
            self._mass_copy = wp.zeros(grid_m.shape, dtype=grid_m.dtype, device=grid_m.device)
        copy = self._mass_copy

        def refresh():
            h = self._host(copy)
            data = h.get()
            data[...] = self._host(grid_m).get()
            h.put(data)
            self.copy_to_ghosts([copy])

        step.host(refresh, "halo_copy", "node masses with their ghosts, for the loads' weights (MPI)")
        return copy.flatten()

    def before_clock(self, step) -> None:
        step.host(functools.partial(self.max_to_all, step.state.vmax), "allreduce",
                  "largest particle speed over all ranks, for the next Δt (MPI)")
