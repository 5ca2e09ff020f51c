"""Ledger stages: the per-thread ledger add, MUSL's remap term, the per-step reduction of the
ledger buckets and the end-of-step clock (paper Sec. 3; columns in :mod:`warpmpm.energy`).

Kernels add their terms into a float64 array ``ledger`` of shape (buckets, columns) with
:func:`ledger_add`, each thread into bucket ``index % buckets``; on CUDA a full warp first sums
its 32 values (:data:`warpmpm.native.LEDGER_ADD`). :func:`make_ledger_reduce` sums the buckets
into the step's row.
"""

import functools

import warp as wp

from .. import energy as E
from ..native import LEDGER_ADD
from ..precision import Precision
from .common import KERNEL_OPTIONS, grid_nodes_struct

__all__ = ["ledger_add", "ledger_add_plain", "ledger_add_func", "make_ledger_remap", "make_ledger_reduce", "make_clock"]


@wp.func_native(LEDGER_ADD)
def ledger_add(ledger: wp.array2d(dtype=wp.float64), r: int, col: int, value: wp.float64):
    """Add ``value`` to ``ledger[r, col]`` (a ledger bucket; the row may be any bucket, since
    only the sum over buckets is read). Lanes of a warp that all call it together (same
    ``col``, which every caller passes as a constant or a launch argument) are summed first
    and land in the first lane's bucket."""
    ...


@wp.func
def ledger_add_plain(ledger: wp.array2d(dtype=wp.float64), r: int, col: int, value: wp.float64):
    """:func:`ledger_add` as one Warp atomic add a thread, which Warp's deterministic mode can
    put in a fixed order (the native warp sum it cannot)."""
    wp.atomic_add(ledger, r, col, value)


def ledger_add_func(plain: bool):
    """The ledger's add: :func:`ledger_add_plain` for Warp's deterministic mode, else :func:`ledger_add`."""
    return ledger_add_plain if plain else ledger_add


@wp.func
def node_bucket(i: int, j: int, k: int, shape1: int, shape2: int, buckets: int) -> int:
    """The ledger bucket of grid node (i, j, k) of a grid with ``shape1`` × ``shape2`` nodes in a y-z plane."""
    return (i * shape1 * shape2 + j * shape2 + k) % buckets


@functools.cache
def make_ledger_remap(prec: Precision, *, with_loads: bool = False, plain_atomics: bool = False):
    """MUSL ledger term D = Σ_v (v¹_v − ṽ_v)·(m_v Δv_v − f_ext Δt), with ṽ the re-mapped node
    velocities (see :mod:`warpmpm.energy` for where it enters the tangent form). Kernel
    ``ledger_remap(N, dt_arr, gravity, ledger)`` over the padded grid's nodes; ``with_loads``: the
    loads' node forces ``N.fext`` are part of f_ext."""
    ledger_add = ledger_add_func(plain_atomics)  # Warp's own atomic add in deterministic mode
    scalar, vec3 = prec.scalar, prec.vec3
    f64 = wp.float64
    Nodes = grid_nodes_struct(prec)

    @wp.kernel(**KERNEL_OPTIONS)
    def ledger_remap(N: Nodes, dt_arr: wp.array(dtype=scalar), gravity: vec3, ledger: wp.array2d(dtype=wp.float64)):
        i, j, k = wp.tid()
        dt = dt_arr[0]
        m = N.m[i, j, k]
        v1 = N.v1[i, j, k]
        impulse = m * (v1 - N.v0[i, j, k]) - (m * dt) * gravity
        if wp.static(with_loads):
            impulse = impulse - dt * N.fext[i, j, k]
        r = node_bucket(i, j, k, N.m.shape[1], N.m.shape[2], ledger.shape[0])
        ledger_add(ledger, r, E.MUSL_D, f64(wp.dot(v1 - N.vt[i, j, k], impulse)))

    return ledger_remap


@functools.cache
def make_ledger_reduce():
    """Sum the ledger buckets of this step into row ``ledger_row[0]`` and clear them (one
    thread per column)."""

    @wp.kernel(**KERNEL_OPTIONS)
    def ledger_reduce(
        buckets: wp.array2d(dtype=wp.float64),
        rows: wp.array2d(dtype=wp.float64),
        ledger_row: wp.array(dtype=wp.int32),
    ):
        col = wp.tid()
        total = wp.float64(0.0)
        for b in range(buckets.shape[0]):
            total += buckets[b, col]
            buckets[b, col] = wp.float64(0.0)
        rows[ledger_row[0], col] = total

    return ledger_reduce


@functools.cache
def make_clock(prec: Precision, *, with_ledger: bool, adaptive: bool):
    """End of a step (one thread): record the step's Δt in the ledger, add the step's ledger row
    into the running totals and move to the next row; advance the device step counter and the
    simulated time; with ``adaptive``, set the next Δt = cfl Δx / (max(c_max, vmax[1]) + vmax[0])
    — c_max the set-up speed of the materials without a current one, vmax[1] the largest current
    speed of those with one (``MaterialKernel.wave_modulus``), vmax[0] the largest |v_p| — and
    reset the maxima."""
    scalar = prec.scalar

    @wp.kernel(**KERNEL_OPTIONS)
    def clock(
        dt_arr: wp.array(dtype=scalar),
        vmax: wp.array(dtype=scalar),
        cfl_dx: scalar,
        c_max: scalar,
        step: wp.array(dtype=wp.int32),
        time: wp.array(dtype=wp.float64),
        ledger: wp.array2d(dtype=wp.float64),
        ledger_row: wp.array(dtype=wp.int32),
        totals: wp.array(dtype=wp.float64),
    ):
        dt = dt_arr[0]
        if wp.static(with_ledger):
            r = ledger_row[0]
            ledger[r, E.DT] = wp.float64(dt)
            for j in range(ledger.shape[1]):
                totals[j] = totals[j] + ledger[r, j]
            ledger_row[0] = r + 1
        step[0] = step[0] + 1
        time[0] = time[0] + wp.float64(dt)
        if wp.static(adaptive):
            dt_arr[0] = cfl_dx / (wp.max(c_max, vmax[1]) + vmax[0])
            vmax[0] = scalar(0.0)
            vmax[1] = scalar(0.0)

    return clock
