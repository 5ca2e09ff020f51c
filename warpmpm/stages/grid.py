"""Grid stages: node velocities from momenta (Eq. 6) and the node update (Eqs. 10-11), with the
tiny-mass guard and the prescribed components of constrained nodes, and the grid's ledger terms.
Launched over the padded grid's nodes (3D arrays)."""

import functools

import warp as wp

from .. import energy as E
from ..precision import Precision
from .boundaries import constraint_funcs
from .common import KERNEL_OPTIONS, grid_nodes_struct
from .ledger import ledger_add_func, node_bucket

__all__ = ["make_grid_velocity", "make_grid_update"]


f64 = wp.float64


def _node_kernel_parts(prec: Precision, plain_atomics: bool):
    """(ledger_add, scalar, vec3, the grid_nodes struct) of a node kernel: the ledger's add is
    Warp's own atomic add in deterministic mode (``plain_atomics``)."""
    return ledger_add_func(plain_atomics), prec.scalar, prec.vec3, grid_nodes_struct(prec)


@functools.cache
def make_grid_velocity(prec: Precision, *, has_bc: bool, with_ledger: bool = False, into_vt: bool = False, plain_atomics: bool = False):
    """Node velocity v = p / m (Eq. 6), in place over the momentum array (``N.v0``, or
    ``N.vt`` for MUSL's re-map with ``into_vt``), then the prescribed components. Nodes with
    m ≤ ``m_tiny`` get v = 0 (guard for tiny node mass: such a node is touched only by the far
    tail of a shape function). With ``with_ledger``, books ``bc_p2g`` = Σ v·(p − m v) over
    constrained nodes (see :mod:`warpmpm.energy`). Kernel ``grid_velocity(N, m_tiny, ledger)``
    over the padded grid's nodes (``N``: :func:`~warpmpm.stages.common.grid_nodes_struct`)."""
    ledger_add, scalar, vec3, Nodes = _node_kernel_parts(prec, plain_atomics)
    impose_velocity, _ = constraint_funcs(prec)

    @wp.kernel(**KERNEL_OPTIONS)
    def grid_velocity(N: Nodes, m_tiny: scalar, ledger: wp.array2d(dtype=wp.float64)):
        i, j, k = wp.tid()
        grid_v = N.v0
        if wp.static(into_vt):
            grid_v = N.vt
        m = N.m[i, j, k]
        pv = grid_v[i, j, k]
        v = vec3()
        if m > m_tiny:
            v = pv / m
        if wp.static(has_bc):
            mask = N.bc_mask[i, j, k]
            v = impose_velocity(v, mask, N.bc_vel[i, j, k])
            if wp.static(with_ledger):
                if mask != 0:
                    r = node_bucket(i, j, k, N.m.shape[1], N.m.shape[2], ledger.shape[0])
                    ledger_add(ledger, r, E.BC_P2G, f64(wp.dot(v, pv - m * v)))
        grid_v[i, j, k] = v

    return grid_velocity


@functools.cache
def make_grid_update(prec: Precision, *, has_bc: bool, with_ledger: bool, with_loads: bool = False,
                     with_damping: bool = False, plain_atomics: bool = False):
    """Node update: a = f/m + g (Eq. 10, uniform body acceleration g), v¹ = v⁰ + aΔt (Eq. 11),
    written in place over the force array ``N.v1``; prescribed components keep their velocity
    and get zero acceleration. With ``ledger``, adds the grid terms of the energy ledger:
    kinetic energy before/after (Eq. 20), ½Σ m_v|Δv_v|² (Eq. 24, first sum), the work of the
    body force and of the boundary reactions, and Σ Δv_v·f_ext Δt. ``with_loads``: the loads'
    node forces ``N.fext`` (:mod:`warpmpm.loads`) join the body force in a and in f_ext.
    ``with_damping``: Cundall's local damping force f_d = −α |f + f_ext| sign(v⁰) per free
    component (α = ``damping[0]``, :mod:`warpmpm.damping`) joins them too; it is written to
    ``N.fext`` (with the loads' force) for MUSL's ledger term, and its work is booked as
    ``damping_local``. Kernel ``grid_update(N, dt_arr, gravity, m_tiny, ledger, damping)`` over
    the padded grid's nodes."""
    ledger_add, scalar, vec3, Nodes = _node_kernel_parts(prec, plain_atomics)
    _, impose_zero = constraint_funcs(prec)

    @wp.kernel(**KERNEL_OPTIONS)
    def grid_update(N: Nodes, dt_arr: wp.array(dtype=scalar), gravity: vec3, m_tiny: scalar,
                    ledger: wp.array2d(dtype=wp.float64), damping: wp.array(dtype=scalar)):
        i, j, k = wp.tid()
        dt = dt_arr[0]
        m = N.m[i, j, k]
        v0 = N.v0[i, j, k]
        if m <= m_tiny:
            N.v1[i, j, k] = v0
            if wp.static(with_damping):  # no damping force here: what MUSL's ledger term reads
                if wp.static(with_loads):
                    N.fext[i, j, k] = N.fext[i, j, k]
                else:
                    N.fext[i, j, k] = vec3()
            return
        f = N.v1[i, j, k]
        a = f / m + gravity
        load = vec3()
        if wp.static(with_loads):
            load = N.fext[i, j, k]
            a = (f + load) / m + gravity
        fd = vec3()
        if wp.static(with_damping):
            push = f + load + m * gravity
            alpha = damping[0]
            for c in range(3):
                # sign(0) = 0: a node at rest gets no damping (Warp's sign(0) is 1)
                if v0[c] > scalar(0.0):
                    fd[c] = -alpha * wp.abs(push[c])
                elif v0[c] < scalar(0.0):
                    fd[c] = alpha * wp.abs(push[c])
            if wp.static(has_bc):
                fd = impose_zero(fd, N.bc_mask[i, j, k])
            a = (f + load + fd) / m + gravity
            N.fext[i, j, k] = load + fd
        if wp.static(has_bc):
            a = impose_zero(a, N.bc_mask[i, j, k])
        dv = a * dt
        v1 = v0 + dv
        N.v1[i, j, k] = v1
        if wp.static(with_ledger):
            r = node_bucket(i, j, k, N.m.shape[1], N.m.shape[2], ledger.shape[0])
            fext_dt = (m * dt) * gravity
            if wp.static(with_loads):
                fext_dt = fext_dt + dt * load
            vbar = scalar(0.5) * (v0 + v1)
            # reaction impulse of the constraints: what the node got beyond f + f_ext
            reac_dt = m * dv - dt * f - fext_dt
            half = f64(0.5)
            if wp.static(with_damping):
                fd_dt = dt * fd
                reac_dt = reac_dt - fd_dt
                ledger_add(ledger, r, E.DAMPING_LOCAL, -f64(wp.dot(fd_dt, vbar)))
                # the tangent forms count every force but the internal one as f_ext
                ledger_add(ledger, r, E.G_EXT, f64(wp.dot(dv, fd_dt)))
            ledger_add(ledger, r, E.KE_GRID0, half * f64(m) * f64(wp.dot(v0, v0)))
            ledger_add(ledger, r, E.KE_GRID1, half * f64(m) * f64(wp.dot(v1, v1)))
            ledger_add(ledger, r, E.GRID_DV2, half * f64(m) * f64(wp.dot(dv, dv)))
            ledger_add(ledger, r, E.W_EXT, f64(wp.dot(fext_dt, vbar)))
            ledger_add(ledger, r, E.W_BC, f64(wp.dot(reac_dt, vbar)))
            ledger_add(ledger, r, E.G_EXT, f64(wp.dot(dv, fext_dt)))

    return grid_update
