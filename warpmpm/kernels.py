"""Stage kernels of the explicit MPM step (paper Sec. 2.2), built by cached factories.

Every factory is specialised at code-generation time on its keys (precision, shape
function, material update function, feature flags such as the energy ledger or boundary
conditions); a scene builds only the kernels its scheme launches. Grid arrays are
``wp.array3d`` indexed by node (i, j, k); particle arrays are 1D over particles.

Ledger accumulation: when a factory's ``with_ledger`` flag is on, the kernel adds its terms
into a float64 array ``ledger`` of shape (buckets, columns) (columns in :mod:`warpmpm.energy`),
each thread into bucket ``index % buckets``: spreading the atomics over many addresses keeps
them from serialising on the GPU. ``make_ledger_reduce`` sums the buckets into the step's row.
"""


import functools

import warp as wp

from . import energy as E
from .precision import Precision
from .shape import ShapeFunction

__all__ = [
    "STATUS_OUT_OF_GRID",
    "STATUS_FIRST_OUT",
    "STATUS_NONFINITE",
    "STATUS_FIRST_NONFINITE",
    "STATUS_NONFINITE_STEP",
    "STATUS_REMOVED",
    "STATUS_RUNAWAY",
    "STATUS_FIRST_RUNAWAY",
    "STATUS_RUNAWAY_STEP",
    "STATUS_SIZE",
    "make_clock",
    "make_ledger_reduce",
    "make_p2g",
    "make_grid_velocity",
    "make_p2g_force",
    "make_grid_update",
    "make_g2p",
    "make_stress_update",
    "make_g2p_stress",
    "make_ledger_remap",
]

# slots of the int32 status array shared by the kernels
STATUS_OUT_OF_GRID = 0  # number of particle-visits outside the grid (p2g)
STATUS_FIRST_OUT = 1  # smallest index of such a particle
STATUS_NONFINITE = 2  # number of particle-steps with a non-finite position, velocity or stress
STATUS_FIRST_NONFINITE = 3  # smallest index of such a particle
STATUS_NONFINITE_STEP = 4  # earliest step (0-based, device counter) with a non-finite value
STATUS_REMOVED = 5  # particles removed on leaving the grid (policy "remove")
STATUS_RUNAWAY = 6  # stress updates with |Δε| above the limit or det(I + ∇vΔt) ≤ 0
STATUS_FIRST_RUNAWAY = 7  # smallest index of such a particle
STATUS_RUNAWAY_STEP = 8  # earliest step (0-based) with one
STATUS_SIZE = 9

_KERNEL = dict(enable_backward=False, module="unique")


def _stencil_helpers(prec: Precision, shape: ShapeFunction):
    """Shared ``wp.func`` helpers: stencil origin and in-grid test for a particle."""
    scalar, vec3 = prec.scalar, prec.vec3
    S = shape.stencil
    base = shape.base

    @wp.func
    def stencil_base(x: vec3, origin: vec3, inv_dx: scalar):
        xg = (x - origin) * inv_dx
        return xg, wp.vec3i(base(xg[0]), base(xg[1]), base(xg[2]))

    @wp.func
    def stencil_inside(b: wp.vec3i, nx: int, ny: int, nz: int) -> bool:
        # all S x S x S nodes of the stencil must exist
        return (
            b[0] >= 0 and b[1] >= 0 and b[2] >= 0
            and b[0] + S - 1 < nx and b[1] + S - 1 < ny and b[2] + S - 1 < nz
        )

    return stencil_base, stencil_inside


@functools.cache
def make_p2g(prec: Precision, shape: ShapeFunction, with_mass: bool, with_force: bool = False):
    """Scatter of mass (Eq. 4, when ``with_mass``) and momentum (Eq. 5) to the nodes and,
    when ``with_force``, of the internal force −Σ_p ∇S_vp·σ_p V_p (Eq. 9) in the same pass
    (allowed when no stress update comes between the two scatters, as in USL and MUSL).

    Particles whose stencil leaves the grid are skipped and counted in ``status``.
    Without ``with_mass`` it re-scatters momentum m_p v_p only (MUSL's re-mapping).
    Arguments a variant does not use may be None.
    """
    scalar, vec3, mat33 = prec.scalar, prec.vec3, prec.mat33
    S, W, DW = shape.stencil, shape.weight, shape.dweight
    stencil_base, stencil_inside = _stencil_helpers(prec, shape)

    @wp.kernel(**_KERNEL)
    def p2g(
        x: wp.array(dtype=vec3),
        v: wp.array(dtype=vec3),
        m: wp.array(dtype=scalar),
        sigma: wp.array(dtype=mat33),
        vol: wp.array(dtype=scalar),
        origin: vec3,
        inv_dx: scalar,
        grid_m: wp.array3d(dtype=scalar),
        grid_p: wp.array3d(dtype=vec3),
        grid_f: wp.array3d(dtype=vec3),
        status: wp.array(dtype=wp.int32),
    ):
        p = wp.tid()
        xg, b = stencil_base(x[p], origin, inv_dx)
        if not stencil_inside(b, grid_m.shape[0], grid_m.shape[1], grid_m.shape[2]):
            wp.atomic_add(status, STATUS_OUT_OF_GRID, 1)
            wp.atomic_min(status, STATUS_FIRST_OUT, p)
            return
        mp = m[p]
        mv = mp * v[p]
        sv = mat33()
        if wp.static(with_force):
            sv = -vol[p] * sigma[p]
        for a in range(S):
            tx = xg[0] - scalar(b[0] + a)
            wx = W(tx)
            for c in range(S):
                ty = xg[1] - scalar(b[1] + c)
                wy = W(ty)
                for d in range(S):
                    tz = xg[2] - scalar(b[2] + d)
                    wz = W(tz)
                    w = wx * wy * wz
                    if wp.static(with_mass):
                        wp.atomic_add(grid_m, b[0] + a, b[1] + c, b[2] + d, w * mp)
                    wp.atomic_add(grid_p, b[0] + a, b[1] + c, b[2] + d, w * mv)
                    if wp.static(with_force):
                        grad = vec3(DW(tx) * wy * wz, wx * DW(ty) * wz, wx * wy * DW(tz)) * inv_dx
                        wp.atomic_add(grid_f, b[0] + a, b[1] + c, b[2] + d, sv * grad)

    return p2g


def _bc_funcs(prec: Precision):
    scalar, vec3 = prec.scalar, prec.vec3

    @wp.func
    def impose_velocity(v: vec3, mask: int, vbc: vec3):
        out = v
        for d in range(3):
            if (mask >> d) & 1:
                out[d] = vbc[d]
        return out

    @wp.func
    def impose_zero(a: vec3, mask: int):
        out = a
        for d in range(3):
            if (mask >> d) & 1:
                out[d] = scalar(0.0)
        return out

    return impose_velocity, impose_zero


@functools.cache
def make_grid_velocity(prec: Precision, has_bc: bool):
    """Node velocity v = p / m (Eq. 6), in place over the momentum array, then the
    prescribed components. Nodes with m ≤ ``m_tiny`` get v = 0 (guard for tiny node mass:
    such a node is touched only by the far tail of a shape function)."""
    scalar, vec3 = prec.scalar, prec.vec3
    impose_velocity, _ = _bc_funcs(prec)

    @wp.kernel(**_KERNEL)
    def grid_velocity(
        grid_m: wp.array3d(dtype=scalar),
        grid_v: wp.array3d(dtype=vec3),
        m_tiny: scalar,
        bc_mask: wp.array3d(dtype=wp.int32),
        bc_vel: wp.array3d(dtype=vec3),
    ):
        i, j, k = wp.tid()
        m = grid_m[i, j, k]
        v = vec3()
        if m > m_tiny:
            v = grid_v[i, j, k] / m
        if wp.static(has_bc):
            v = impose_velocity(v, bc_mask[i, j, k], bc_vel[i, j, k])
        grid_v[i, j, k] = v

    return grid_velocity


@functools.cache
def make_p2g_force(prec: Precision, shape: ShapeFunction):
    """Scatter of internal force f_v = −Σ_p ∇S_vp · σ_p V_p (Eq. 9)."""
    scalar, vec3 = prec.scalar, prec.vec3
    mat33 = prec.mat33
    S, W, DW = shape.stencil, shape.weight, shape.dweight
    stencil_base, stencil_inside = _stencil_helpers(prec, shape)

    @wp.kernel(**_KERNEL)
    def p2g_force(
        x: wp.array(dtype=vec3),
        sigma: wp.array(dtype=mat33),
        vol: wp.array(dtype=scalar),
        origin: vec3,
        inv_dx: scalar,
        grid_f: wp.array3d(dtype=vec3),
    ):
        p = wp.tid()
        xg, b = stencil_base(x[p], origin, inv_dx)
        if not stencil_inside(b, grid_f.shape[0], grid_f.shape[1], grid_f.shape[2]):
            return
        sv = -vol[p] * sigma[p]
        for a in range(S):
            tx = xg[0] - scalar(b[0] + a)
            wx = W(tx)
            dwx = DW(tx) * inv_dx
            for c in range(S):
                ty = xg[1] - scalar(b[1] + c)
                wy = W(ty)
                dwy = DW(ty) * inv_dx
                for d in range(S):
                    tz = xg[2] - scalar(b[2] + d)
                    wz = W(tz)
                    grad = vec3(dwx * wy * wz, wx * dwy * wz, wx * wy * DW(tz) * inv_dx)
                    wp.atomic_add(grid_f, b[0] + a, b[1] + c, b[2] + d, sv * grad)

    return p2g_force


@functools.cache
def make_grid_update(prec: Precision, has_bc: bool, with_ledger: bool):
    """Node update: a = f/m + g (Eq. 10, uniform body acceleration g), v¹ = v⁰ + aΔt (Eq. 11),
    written in place over the force array; prescribed components keep their velocity and
    get zero acceleration. With ``ledger``, adds the grid terms of the energy ledger:
    kinetic energy before/after (Eq. 20), ½Σ m_v|Δv_v|² (Eq. 24, first sum), the work of the
    body force and of the boundary reactions, and Σ Δv_v·f_ext Δt."""
    scalar, vec3 = prec.scalar, prec.vec3
    _, impose_zero = _bc_funcs(prec)
    f64 = wp.float64

    @wp.kernel(**_KERNEL)
    def grid_update(
        grid_m: wp.array3d(dtype=scalar),
        grid_v0: wp.array3d(dtype=vec3),
        grid_fv: wp.array3d(dtype=vec3),
        dt_arr: wp.array(dtype=scalar),
        gravity: vec3,
        m_tiny: scalar,
        bc_mask: wp.array3d(dtype=wp.int32),
        ledger: wp.array2d(dtype=wp.float64),
        ledger_row: wp.array(dtype=wp.int32),
    ):
        i, j, k = wp.tid()
        dt = dt_arr[0]
        m = grid_m[i, j, k]
        v0 = grid_v0[i, j, k]
        if m <= m_tiny:
            grid_fv[i, j, k] = v0
            return
        f = grid_fv[i, j, k]
        a = f / m + gravity
        if wp.static(has_bc):
            a = impose_zero(a, bc_mask[i, j, k])
        dv = a * dt
        v1 = v0 + dv
        grid_fv[i, j, k] = v1
        if wp.static(with_ledger):
            r = (i * grid_m.shape[1] * grid_m.shape[2] + j * grid_m.shape[2] + k) % ledger.shape[0]  # bucket
            fext_dt = (m * dt) * gravity
            vbar = scalar(0.5) * (v0 + v1)
            # reaction impulse of the constraints: what the node got beyond f + f_ext
            reac_dt = m * dv - dt * f - fext_dt
            half = f64(0.5)
            wp.atomic_add(ledger, r, E.KE_GRID0, half * f64(m) * f64(wp.dot(v0, v0)))
            wp.atomic_add(ledger, r, E.KE_GRID1, half * f64(m) * f64(wp.dot(v1, v1)))
            wp.atomic_add(ledger, r, E.GRID_DV2, half * f64(m) * f64(wp.dot(dv, dv)))
            wp.atomic_add(ledger, r, E.W_EXT, f64(wp.dot(fext_dt, vbar)))
            wp.atomic_add(ledger, r, E.W_BC, f64(wp.dot(reac_dt, vbar)))
            wp.atomic_add(ledger, r, E.G_EXT, f64(wp.dot(dv, fext_dt)))

    return grid_update


def _gather_func(prec: Precision, shape: ShapeFunction, want_grad0: bool, want_grad1: bool):
    """``wp.func`` gathering, at one particle, Σ S v¹ (Eq. 12), Σ S (v¹ − v⁰) (Eqs. 13, 23) and,
    when wanted, the velocity gradients Σ v⁰ ⊗ ∇S and Σ v¹ ⊗ ∇S (Eqs. 7, 14)."""
    scalar, vec3, mat33 = prec.scalar, prec.vec3, prec.mat33
    S, W, DW = shape.stencil, shape.weight, shape.dweight
    need_dw = want_grad0 or want_grad1

    @wp.func
    def gather(xg: vec3, b: wp.vec3i, inv_dx: scalar, grid_v0: wp.array3d(dtype=vec3), grid_v1: wp.array3d(dtype=vec3)):
        vsum = vec3()
        dvp = vec3()
        grad0 = mat33()
        grad1 = mat33()
        for a in range(S):
            tx = xg[0] - scalar(b[0] + a)
            wx = W(tx)
            dwx = scalar(0.0)
            if wp.static(need_dw):
                dwx = DW(tx) * inv_dx
            for c in range(S):
                ty = xg[1] - scalar(b[1] + c)
                wy = W(ty)
                dwy = scalar(0.0)
                if wp.static(need_dw):
                    dwy = DW(ty) * inv_dx
                for d in range(S):
                    tz = xg[2] - scalar(b[2] + d)
                    wz = W(tz)
                    w = wx * wy * wz
                    nv0 = grid_v0[b[0] + a, b[1] + c, b[2] + d]
                    nv1 = grid_v1[b[0] + a, b[1] + c, b[2] + d]
                    vsum += w * nv1
                    dvp += w * (nv1 - nv0)
                    if wp.static(need_dw):
                        grad = vec3(dwx * wy * wz, wx * dwy * wz, wx * wy * DW(tz) * inv_dx)
                        if wp.static(want_grad0):
                            grad0 += wp.outer(nv0, grad)
                        if wp.static(want_grad1):
                            grad1 += wp.outer(nv1, grad)
        return vsum, dvp, grad0, grad1

    return gather


def _finish_func(prec: Precision, shape: ShapeFunction, with_ledger: bool, track_vmax: bool, remove_out: bool):
    """``wp.func`` writing x¹, v¹_p (Eqs. 12-13), flagging non-finite values, and adding the
    point terms of the ledger: Eq. 21, ½ m_p|Δv_p|² (Eq. 24), momentum, and Eq. 34's
    −½ σ:(Δε⁰+Δε¹) V with the force-making stress ``s_force``.

    ``track_vmax``: keep max |v¹_p| for the adaptive time step. ``remove_out``: a particle
    whose new stencil leaves the grid is removed (mass, volume, velocity and stress set to
    zero, position frozen at x⁰); its mass, momentum, kinetic and strain energy are booked
    in the ledger's ``removed_*`` columns."""
    scalar, vec3, mat33 = prec.scalar, prec.vec3, prec.mat33
    stencil_base, stencil_inside = _stencil_helpers(prec, shape)
    f64 = wp.float64

    @wp.func
    def finish(
        p: int, xp: vec3, vsum: vec3, dvp: vec3, grad0: mat33, grad1: mat33, s_force: mat33, dt: scalar,
        x1: wp.array(dtype=vec3), v: wp.array(dtype=vec3), m: wp.array(dtype=scalar), vol: wp.array(dtype=scalar),
        sigma: wp.array(dtype=mat33), origin: vec3, inv_dx: scalar, nodes: wp.vec3i,
        vmax: wp.array(dtype=scalar), energy_p: wp.array(dtype=wp.float64), step: wp.array(dtype=wp.int32),
        ledger: wp.array2d(dtype=wp.float64), ledger_row: wp.array(dtype=wp.int32), status: wp.array(dtype=wp.int32),
    ) -> bool:
        xp1 = xp + dt * vsum
        vp0 = v[p]
        vp1 = vp0 + dvp
        removed = False
        if wp.static(remove_out):
            xg1, b1 = stencil_base(xp1, origin, inv_dx)
            removed = not stencil_inside(b1, nodes[0], nodes[1], nodes[2])
        if removed:
            x1[p] = xp
            v[p] = vec3()
        else:
            x1[p] = xp1
            v[p] = vp1
        if not (wp.isfinite(xp1) and wp.isfinite(vp1)):
            wp.atomic_add(status, STATUS_NONFINITE, 1)
            wp.atomic_min(status, STATUS_FIRST_NONFINITE, p)
            wp.atomic_min(status, STATUS_NONFINITE_STEP, step[0])
        if wp.static(track_vmax):
            wp.atomic_max(vmax, 0, wp.length(vp1))
        if wp.static(with_ledger):
            r = p % ledger.shape[0]  # bucket
            half = f64(0.5)
            mp = f64(m[p])
            g = grad0 + grad1
            deps_sum = scalar(0.5) * (g + wp.transpose(g)) * dt
            ke1 = half * mp * f64(wp.dot(vp1, vp1))
            wp.atomic_add(ledger, r, E.KE_POINTS0, half * mp * f64(wp.dot(vp0, vp0)))
            wp.atomic_add(ledger, r, E.KE_POINTS1, ke1)
            wp.atomic_add(ledger, r, E.POINT_DV2, half * mp * f64(wp.dot(dvp, dvp)))
            wp.atomic_add(ledger, r, E.DKE_GRID_EQ34, -half * f64(wp.ddot(s_force, deps_sum)) * f64(vol[p]))
            if removed:
                wp.atomic_add(ledger, r, E.REMOVED_MASS, mp)
                wp.atomic_add(ledger, r, E.REMOVED_KE, ke1)
                wp.atomic_add(ledger, r, E.REMOVED_SE, energy_p[p])
                wp.atomic_add(ledger, r, E.REMOVED_PX, mp * f64(vp1[0]))
                wp.atomic_add(ledger, r, E.REMOVED_PY, mp * f64(vp1[1]))
                wp.atomic_add(ledger, r, E.REMOVED_PZ, mp * f64(vp1[2]))
            else:
                wp.atomic_add(ledger, r, E.MOMENTUM_X, mp * f64(vp1[0]))
                wp.atomic_add(ledger, r, E.MOMENTUM_Y, mp * f64(vp1[1]))
                wp.atomic_add(ledger, r, E.MOMENTUM_Z, mp * f64(vp1[2]))
        if removed:
            wp.atomic_add(status, STATUS_REMOVED, 1)
            m[p] = scalar(0.0)
            vol[p] = scalar(0.0)
            sigma[p] = mat33()
        return removed

    return finish


@functools.cache
def make_g2p(prec: Precision, shape: ShapeFunction, with_ledger: bool, track_vmax: bool = False,
             remove_out: bool = False):
    """Gather with FLIP increments: x¹ = x⁰ + Σ S v¹ Δt (Eq. 12), v¹_p = v⁰_p + Σ S (v¹ − v⁰)
    (Eqs. 13, 22-23). Reads x⁰ and writes x¹ to a second array, so later stages of the step
    still see S_vp at x⁰. With ``with_ledger``: point kinetic energies (Eq. 21),
    ½Σ m_p|Δv_p|² (= ½Σ m_vv'Δv_v·Δv_v', Eq. 24 second sum), and the grid kinetic energy change
    written as Eq. 34, −½Σ σ:(Δε⁰+Δε¹)V with σ the stress on the particle now (the one that
    made the forces)."""
    vec3, mat33, scalar = prec.vec3, prec.mat33, prec.scalar
    stencil_base, stencil_inside = _stencil_helpers(prec, shape)
    gather = _gather_func(prec, shape, with_ledger, with_ledger)
    finish = _finish_func(prec, shape, with_ledger, track_vmax, remove_out)

    @wp.kernel(**_KERNEL)
    def g2p(
        x0: wp.array(dtype=vec3),
        x1: wp.array(dtype=vec3),
        v: wp.array(dtype=vec3),
        grid_v0: wp.array3d(dtype=vec3),
        grid_v1: wp.array3d(dtype=vec3),
        origin: vec3,
        inv_dx: scalar,
        dt_arr: wp.array(dtype=scalar),
        m: wp.array(dtype=scalar),
        sigma: wp.array(dtype=mat33),
        vol: wp.array(dtype=scalar),
        vmax: wp.array(dtype=scalar),
        energy_p: wp.array(dtype=wp.float64),
        step: wp.array(dtype=wp.int32),
        ledger: wp.array2d(dtype=wp.float64),
        ledger_row: wp.array(dtype=wp.int32),
        status: wp.array(dtype=wp.int32),
    ):
        p = wp.tid()
        dt = dt_arr[0]
        xp = x0[p]
        nodes = wp.vec3i(grid_v0.shape[0], grid_v0.shape[1], grid_v0.shape[2])
        xg, b = stencil_base(xp, origin, inv_dx)
        if not stencil_inside(b, nodes[0], nodes[1], nodes[2]):
            x1[p] = xp  # already counted by p2g; left in place, the run stops with an error
            return
        if wp.static(remove_out):
            if m[p] <= scalar(0.0):  # removed earlier: frozen
                x1[p] = xp
                return
        vsum, dvp, grad0, grad1 = gather(xg, b, inv_dx, grid_v0, grid_v1)
        s_force = mat33()
        if wp.static(with_ledger):
            s_force = sigma[p]
        finish(p, xp, vsum, dvp, grad0, grad1, s_force, dt, x1, v, m, vol, sigma, origin, inv_dx, nodes,
               vmax, energy_p, step, ledger, ledger_row, status)

    return g2p


def _voigt(prec: Precision):
    scalar = prec.scalar
    vec6 = wp.types.vector(6, scalar)

    @wp.func
    def voigt_strain(e: prec.mat33):
        # engineering shear strains, order 11, 22, 33, 23, 13, 12
        return vec6(e[0, 0], e[1, 1], e[2, 2], scalar(2.0) * e[1, 2], scalar(2.0) * e[0, 2], scalar(2.0) * e[0, 1])

    return voigt_strain


def _apply_stress_func(prec: Precision, update, params_type, update_volume: bool, with_ledger: bool,
                       track_energy: bool = False, strain_limit: float | None = None):
    """``wp.func`` applying one material update at particle p from its velocity gradient:
    Δε = sym(∇v)h, ΔW = skew(∇v)h (h = Δt × fraction), σ¹ = update(σ⁰, Δε, ΔW, ...)
    (Eqs. 8/15), V¹ = V⁰ det(I + ∇v h) unless volumes are held fixed, and the ledger's
    stress terms: ½(σ⁰V¹ + σ¹V⁰):Δε (Eq. 30; Eq. 31 when V¹ = V⁰), ½ Δε:L:Δε V⁰
    (Eqs. 42, 50) and the dissipated energy (dissipation density × mean volume).
    ``track_energy``: also accumulate each particle's strain-energy increments in ``energy_p``
    (needed to book the energy of particles removed from the grid). A non-finite new stress
    is flagged in ``status``; with ``strain_limit``, so is a strain increment with Frobenius
    norm above it or a volume ratio det(I + ∇v h) ≤ 0 (the runaway guard)."""
    scalar, mat33 = prec.scalar, prec.mat33
    voigt_strain = _voigt(prec)
    f64 = wp.float64

    @wp.func
    def apply_stress(
        p: int, t: int, grad: mat33, h: scalar, sigma: wp.array(dtype=mat33), vol: wp.array(dtype=scalar),
        q: wp.array2d(dtype=scalar), params: params_type, energy_p: wp.array(dtype=wp.float64),
        step: wp.array(dtype=wp.int32), ledger: wp.array2d(dtype=wp.float64), ledger_row: wp.array(dtype=wp.int32),
        status: wp.array(dtype=wp.int32),
    ):
        gt = wp.transpose(grad)
        deps = scalar(0.5) * (grad + gt) * h
        dspin = scalar(0.5) * (grad - gt) * h
        s0 = sigma[p]
        s1, L, diss = update(params, s0, deps, dspin, h, q, t)
        sigma[p] = s1
        if not wp.isfinite(s1):
            wp.atomic_add(status, STATUS_NONFINITE, 1)
            wp.atomic_min(status, STATUS_FIRST_NONFINITE, p)
            wp.atomic_min(status, STATUS_NONFINITE_STEP, step[0])
        if wp.static(strain_limit is not None):
            jac = wp.determinant(wp.identity(n=3, dtype=scalar) + grad * h)
            if wp.ddot(deps, deps) > scalar(wp.static((strain_limit or 0.0) ** 2)) or jac <= scalar(0.0):
                wp.atomic_add(status, STATUS_RUNAWAY, 1)
                wp.atomic_min(status, STATUS_FIRST_RUNAWAY, p)
                wp.atomic_min(status, STATUS_RUNAWAY_STEP, step[0])
        v0 = vol[p]
        v1 = v0
        if wp.static(update_volume):
            v1 = v0 * wp.determinant(wp.identity(n=3, dtype=scalar) + grad * h)
            vol[p] = v1
        if wp.static(with_ledger):
            r = p % ledger.shape[0]  # bucket
            half = f64(0.5)
            dse = half * (f64(wp.ddot(s0, deps)) * f64(v1) + f64(wp.ddot(s1, deps)) * f64(v0))
            e6 = voigt_strain(deps)
            wp.atomic_add(ledger, r, E.DSE, dse)
            if wp.static(track_energy):
                energy_p[p] = energy_p[p] + dse
            wp.atomic_add(ledger, r, E.LFORM, half * f64(wp.dot(e6, L * e6)) * f64(v0))
            wp.atomic_add(ledger, r, E.DISSIPATION, f64(diss) * half * (f64(v0) + f64(v1)))

    return apply_stress


@functools.cache
def make_stress_update(prec: Precision, shape: ShapeFunction, update, params_type, update_volume: bool, with_ledger: bool,
                       track_energy: bool = False, strain_limit: float | None = None):
    """Strain increment from a node velocity field at x⁰ (Eq. 7 with v⁰, Eq. 14 with v¹, or
    MUSL's re-mapped velocities) and the material update (see ``_apply_stress_func``).

    Launched per body over its particle range ``[offset, offset + n)``; ``q`` holds that
    body's internal variables. ``fraction`` scales the increment (1, or ½ for split updates).
    """
    scalar, vec3, mat33 = prec.scalar, prec.vec3, prec.mat33
    S, W, DW = shape.stencil, shape.weight, shape.dweight
    stencil_base, stencil_inside = _stencil_helpers(prec, shape)
    apply_stress = _apply_stress_func(prec, update, params_type, update_volume, with_ledger, track_energy,
                                      strain_limit)

    @wp.kernel(**_KERNEL)
    def stress_update(
        offset: int,
        x0: wp.array(dtype=vec3),
        grid_v: wp.array3d(dtype=vec3),
        origin: vec3,
        inv_dx: scalar,
        dt_arr: wp.array(dtype=scalar),
        fraction: scalar,
        sigma: wp.array(dtype=mat33),
        vol: wp.array(dtype=scalar),
        q: wp.array2d(dtype=scalar),
        params: params_type,
        energy_p: wp.array(dtype=wp.float64),
        step: wp.array(dtype=wp.int32),
        ledger: wp.array2d(dtype=wp.float64),
        ledger_row: wp.array(dtype=wp.int32),
        status: wp.array(dtype=wp.int32),
    ):
        t = wp.tid()
        dt = dt_arr[0]
        p = offset + t
        xg, b = stencil_base(x0[p], origin, inv_dx)
        if not stencil_inside(b, grid_v.shape[0], grid_v.shape[1], grid_v.shape[2]):
            return
        grad = mat33()
        for a in range(S):
            tx = xg[0] - scalar(b[0] + a)
            wx = W(tx)
            dwx = DW(tx) * inv_dx
            for c in range(S):
                ty = xg[1] - scalar(b[1] + c)
                wy = W(ty)
                dwy = DW(ty) * inv_dx
                for d in range(S):
                    tz = xg[2] - scalar(b[2] + d)
                    wz = W(tz)
                    gw = vec3(dwx * wy * wz, wx * dwy * wz, wx * wy * DW(tz) * inv_dx)
                    grad += wp.outer(grid_v[b[0] + a, b[1] + c, b[2] + d], gw)
        apply_stress(p, t, grad, dt * fraction, sigma, vol, q, params, energy_p, step, ledger, ledger_row, status)

    return stress_update


@functools.cache
def make_g2p_stress(prec: Precision, shape: ShapeFunction, update, params_type, update_volume: bool, with_ledger: bool,
                    track_vmax: bool = False, remove_out: bool = False, strain_limit: float | None = None):
    """The gather (``make_g2p``) fused with the USL stress update from v¹ (Eq. 14-15): one
    pass over a body's particles evaluates the stencil once for x¹, v¹_p and ∇v¹ at x⁰.
    Same results as the two stages in sequence, to round-off."""
    vec3, mat33, scalar = prec.vec3, prec.mat33, prec.scalar
    stencil_base, stencil_inside = _stencil_helpers(prec, shape)
    gather = _gather_func(prec, shape, with_ledger, True)
    finish = _finish_func(prec, shape, with_ledger, track_vmax, remove_out)
    apply_stress = _apply_stress_func(prec, update, params_type, update_volume, with_ledger, remove_out and with_ledger,
                                      strain_limit)

    @wp.kernel(**_KERNEL)
    def g2p_stress(
        offset: int,
        x0: wp.array(dtype=vec3),
        x1: wp.array(dtype=vec3),
        v: wp.array(dtype=vec3),
        grid_v0: wp.array3d(dtype=vec3),
        grid_v1: wp.array3d(dtype=vec3),
        origin: vec3,
        inv_dx: scalar,
        dt_arr: wp.array(dtype=scalar),
        fraction: scalar,
        m: wp.array(dtype=scalar),
        sigma: wp.array(dtype=mat33),
        vol: wp.array(dtype=scalar),
        q: wp.array2d(dtype=scalar),
        params: params_type,
        vmax: wp.array(dtype=scalar),
        energy_p: wp.array(dtype=wp.float64),
        step: wp.array(dtype=wp.int32),
        ledger: wp.array2d(dtype=wp.float64),
        ledger_row: wp.array(dtype=wp.int32),
        status: wp.array(dtype=wp.int32),
    ):
        t = wp.tid()
        dt = dt_arr[0]
        p = offset + t
        xp = x0[p]
        nodes = wp.vec3i(grid_v0.shape[0], grid_v0.shape[1], grid_v0.shape[2])
        xg, b = stencil_base(xp, origin, inv_dx)
        if not stencil_inside(b, nodes[0], nodes[1], nodes[2]):
            x1[p] = xp
            return
        if wp.static(remove_out):
            if m[p] <= scalar(0.0):  # removed earlier: frozen
                x1[p] = xp
                return
        vsum, dvp, grad0, grad1 = gather(xg, b, inv_dx, grid_v0, grid_v1)
        # Eq. 34 uses the force-making stress σ⁰ and the volume of the force scatter: before the update
        removed = finish(p, xp, vsum, dvp, grad0, grad1, sigma[p], dt, x1, v, m, vol, sigma, origin, inv_dx, nodes,
                         vmax, energy_p, step, ledger, ledger_row, status)
        if not removed:
            apply_stress(p, t, grad1, dt * fraction, sigma, vol, q, params, energy_p, step, ledger, ledger_row, status)

    return g2p_stress


@functools.cache
def make_ledger_remap(prec: Precision):
    """MUSL ledger term D = Σ_v (v¹_v − ṽ_v)·(m_v Δv_v − f_ext Δt), with ṽ the re-mapped node
    velocities (see :mod:`warpmpm.energy` for where it enters the tangent form)."""
    scalar, vec3 = prec.scalar, prec.vec3
    f64 = wp.float64

    @wp.kernel(**_KERNEL)
    def ledger_remap(
        grid_m: wp.array3d(dtype=scalar),
        grid_v0: wp.array3d(dtype=vec3),
        grid_v1: wp.array3d(dtype=vec3),
        grid_vt: wp.array3d(dtype=vec3),
        dt_arr: wp.array(dtype=scalar),
        gravity: vec3,
        ledger: wp.array2d(dtype=wp.float64),
        ledger_row: wp.array(dtype=wp.int32),
    ):
        i, j, k = wp.tid()
        dt = dt_arr[0]
        m = grid_m[i, j, k]
        v1 = grid_v1[i, j, k]
        impulse = m * (v1 - grid_v0[i, j, k]) - (m * dt) * gravity
        wp.atomic_add(ledger, (i * grid_m.shape[1] * grid_m.shape[2] + j * grid_m.shape[2] + k) % ledger.shape[0], E.MUSL_D, f64(wp.dot(v1 - grid_vt[i, j, k], impulse)))

    return ledger_remap


@functools.cache
def make_ledger_reduce():
    """Sum the ledger buckets of this step into row ``ledger_row[0]`` and clear them (one
    thread per column)."""

    @wp.kernel(**_KERNEL)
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
def make_clock(prec: Precision, with_ledger: bool, adaptive: bool):
    """End of a step (one thread): record the step's Δt in the ledger, add the step's ledger row
    into the running totals and move to the next row; advance the device step counter and the
    simulated time; with ``adaptive``, set the next Δt = cfl Δx / (c_max + max|v_p|) and reset
    the velocity maximum."""
    scalar = prec.scalar

    @wp.kernel(**_KERNEL)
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
            dt_arr[0] = cfl_dx / (c_max + vmax[0])
            vmax[0] = scalar(0.0)

    return clock
