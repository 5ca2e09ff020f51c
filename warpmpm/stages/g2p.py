"""Grid-to-particle stages: the gather of positions and velocities (Eqs. 12-13) by the chosen
transfer, alone or fused with a following stress update from v¹ (Eqs. 14-15), with the ledger's
point terms (Eqs. 21, 24, 34) and the removal of particles leaving the grid."""

import functools

import warp as wp

from .. import energy as E
from ..precision import Precision
from ..shape import ShapeFunction
from .common import (KERNEL_OPTIONS, STATUS_FIRST_NONFINITE, STATUS_NONFINITE, STATUS_NONFINITE_STEP,
                     STATUS_REMOVED, TRANSFERS, affine_funcs, axis_bits, axis_weights_func, finite_func, flag_status,
                     grid_view_struct, moment_func, node_index, particles_struct, stencil_helpers, stencil_node,
                     step_struct, weight_gradient_func)
from .ledger import ledger_add_func
from .stress import apply_stress_func

__all__ = ["make_g2p", "make_g2p_stress"]


def _gather_func(prec: Precision, shape: ShapeFunction, want_dvp: bool, want_v0bar: bool, want_grad0: bool,
                 want_grad1: bool, want_affine: bool, want_spread: bool):
    """``wp.func`` gathering, at one particle (grid coordinate ``xg``, stencil base ``b``), from
    the grid view ``G``: Σ S v¹ (Eq. 12) always, and as wanted: Σ S (v¹ − v⁰) (Eqs. 13, 23),
    Σ S v⁰, the velocity gradients Σ v⁰ ⊗ ∇S and Σ v¹ ⊗ ∇S (Eqs. 7, 14), APIC's
    Σ S v¹ ⊗ (x_v − x_p), and the spread Σ S |u(x_v) − v⁰_v|² of the particle's field
    u(x) = ``u_v`` + ``u_c`` (x − x_p) about the node velocities (ledger ``pic_start``)."""
    scalar, vec3, mat33 = prec.scalar, prec.vec3, prec.mat33
    S = shape.stencil
    need_dw = want_grad0 or want_grad1
    axis_weights = axis_weights_func(prec, shape, need_dw)
    weight_gradient = weight_gradient_func(prec, S)
    GridView = grid_view_struct(prec)

    @wp.func
    def gather(xg: vec3, b: wp.vec3i, G: GridView, u_v: vec3, u_c: mat33):
        dx = scalar(1.0) / G.inv_dx
        base = node_index(b - G.lo, G.dims)
        vsum = vec3()
        dvp = vec3()
        v0bar = vec3()
        grad0 = mat33()
        grad1 = mat33()
        bsum = mat33()
        spread = scalar(0.0)
        Wx, Wy, Wz, Gx, Gy, Gz = axis_weights(xg, b, G.inv_dx)
        for a in range(S):
            for c in range(S):
                for d in range(S):
                    w = Wx[a] * Wy[c] * Wz[d]
                    g = stencil_node(base, a, c, d, G.dims)
                    nv0 = G.v0[g]
                    nv1 = G.v1[g]
                    vsum += w * nv1
                    if wp.static(want_dvp):
                        dvp += w * (nv1 - nv0)
                    if wp.static(want_v0bar):
                        v0bar += w * nv0
                    if wp.static(need_dw):
                        grad = weight_gradient(Wx, Wy, Wz, Gx, Gy, Gz, a, c, d)
                        if wp.static(want_grad0):
                            grad0 += wp.outer(nv0, grad)
                        if wp.static(want_grad1):
                            grad1 += wp.outer(nv1, grad)
                    if wp.static(want_affine or want_spread):
                        rv = (vec3(scalar(b[0] + a), scalar(b[1] + c), scalar(b[2] + d)) - xg) * dx  # x_v − x_p
                        if wp.static(want_affine):
                            bsum += w * wp.outer(nv1, rv)
                        if wp.static(want_spread):
                            du = u_v + u_c * rv - nv0
                            spread += w * wp.dot(du, du)
        return vsum, dvp, v0bar, grad0, grad1, bsum, spread

    return gather


def _residual_func(prec: Precision, shape: ShapeFunction):
    """``wp.func``: Σ S |v¹_v − u(x_v)|² of the gather's fit u(x) = ``u_v`` + ``u_c``(x − x_p)
    to the node velocities (ledger ``pic_end``; a second pass over the stencil)."""
    scalar, vec3, mat33 = prec.scalar, prec.vec3, prec.mat33
    S = shape.stencil
    axis_weights = axis_weights_func(prec, shape, False)
    GridView = grid_view_struct(prec)

    @wp.func
    def residual(xg: vec3, b: wp.vec3i, G: GridView, u_v: vec3, u_c: mat33):
        dx = scalar(1.0) / G.inv_dx
        base = node_index(b - G.lo, G.dims)
        res = scalar(0.0)
        Wx, Wy, Wz, Gx, Gy, Gz = axis_weights(xg, b, G.inv_dx)
        for a in range(S):
            for c in range(S):
                for d in range(S):
                    rv = (vec3(scalar(b[0] + a), scalar(b[1] + c), scalar(b[2] + d)) - xg) * dx  # x_v − x_p
                    du = G.v1[stencil_node(base, a, c, d, G.dims)] - u_v - u_c * rv
                    res += Wx[a] * Wy[c] * Wz[d] * wp.dot(du, du)
        return res

    return residual


def _g2p_point_func(prec: Precision, shape: ShapeFunction, transfer: str, with_ledger: bool, want_grad1: bool,
                    track_vmax: bool, remove_out: bool, track_error: bool, periodic: tuple, plain_atomics: bool = False,
                    defer_removal: bool = False):
    """``wp.func`` ``g2p_point(p, xp, xg, b, dt, alpha, P, G, ctx)`` doing the gather at one
    particle: the transfer's new velocity, x¹, the ledger's point terms and the removal of a
    particle leaving the grid. Returns (removed, ∇v¹).

    Transfers (:data:`~warpmpm.stages.common.TRANSFERS`): ``flip`` v¹_p = v⁰_p + Σ S Δv (Eq. 13);
    ``pic`` v¹_p = Σ S v¹; ``blend`` α(v⁰_p + Σ S Δv) + (1 − α) Σ S v¹ with α = ``alpha``;
    ``apic`` v¹_p = Σ S v¹ and B¹_p = Σ S v¹ ⊗ (x_v − x⁰_p). Always x¹ = x⁰ + Σ S v¹ Δt (Eq. 12);
    x¹ is written to ``P.x_new``, so later stages of the step still see S_vp at x⁰.

    Ledger (``with_ledger``): point kinetic energies (Eq. 21; with APIC plus
    ½m tr(B D⁻¹ Bᵀ), D at x⁰ before and at x¹ after), ½ m_p|Σ S Δv|² (Eq. 24, second sum),
    Eq. 34's −½ σ:(Δε⁰+Δε¹) V with the force-making stress (the one on the particle now),
    momentum, and for PIC/blend/APIC the terms of :func:`warpmpm.energy.interpolation_node_form`.
    ``remove_out``: a particle whose new position leaves the grid is removed (mass, volume,
    velocity, stress and affine matrix zeroed, position frozen at x⁰), its mass, momentum,
    kinetic and strain energy booked in the ledger's ``removed_*`` columns. ``defer_removal``
    (MUSL): the particle keeps its mass, v¹ and affine matrix, its volume zeroed, until the stress
    update from the re-mapped velocities finishes its removal (``removing`` of
    :func:`~warpmpm.stages.stress.make_stress_update`): the re-map divides by node masses that
    still hold it, so its momentum must be re-mapped too, or the nodes it shared slow down and
    strain their other particles.

    ``track_error`` (FLIP, with the ledger): each particle's share of the total error (Eq. 17)
    accumulates in ``P.energy_p[n + p]`` (``energy_p`` then holds 2n values, n the state's
    capacity; its first half is Σ ΔSE_p from the stress update; a body's bundle under contact
    views it from the body's first particle to the end of the body's shares, so that n is the
    view's length less the body's particle count there too). With m_v = Σ_p S_vp m_p, Eq. 24
    splits into the shares ι_p = ½ m_p (Σ_v S_vp |Δv_v|² − |Σ_v S_vp Δv_v|²) ≥ 0 (Jensen), and Eq. 35 into
    α_p = ½ σ_f:(Δε⁰+Δε¹) V_p − ΔSE_p; e_p = −ι_p − α_p sums over p to ΔE_error exactly.
    With contact the same holds field by field: a body's particles gather from their own field
    b, whose masses m_v,b = Σ_p∈b S_vp m_p they alone make, and its Δv_v,b = v¹_b − v⁰_b (the
    exchange's corrections in v¹_b, v⁰_b the uncorrected p_b/m_b) is the one the ledger's
    ``grid_dv2`` books; Eq. 34 with the contact work in W (:mod:`warpmpm.contact`) makes the
    algorithm shares sum to Eq. 19's error, the impulses' work J·v̄ being part of W, not of it."""
    ledger_add = ledger_add_func(plain_atomics)  # Warp's own atomic add in deterministic mode
    scalar, vec3, mat33 = prec.scalar, prec.vec3, prec.mat33
    PERIODIC = axis_bits(periodic)  # a periodic axis has no outside
    S_ERR = shape.stencil
    err_weights = axis_weights_func(prec, shape, False)
    if track_error and not (with_ledger and transfer == "flip"):
        raise ValueError("per-particle energy errors need the energy ledger and the FLIP transfer")
    if transfer not in TRANSFERS:
        raise ValueError(f"unknown transfer kind {transfer!r}: one of {TRANSFERS}")
    apic = transfer == "apic"
    is_finite = finite_func(prec)
    non_flip = transfer != "flip"
    stencil_base, stencil_inside = stencil_helpers(prec, shape)
    inv_moments = moment_func(prec, shape)
    scale_columns, affine_energy = affine_funcs(prec)
    want_dvp = transfer in ("flip", "blend") or with_ledger
    want_v0bar = transfer == "blend" and with_ledger
    gather = _gather_func(prec, shape, want_dvp, want_v0bar, with_ledger, with_ledger or want_grad1, apic,
                          with_ledger and non_flip)
    residual = _residual_func(prec, shape)
    f64 = wp.float64
    Particles, GridView, Step = particles_struct(prec), grid_view_struct(prec), step_struct(prec)

    @wp.func
    def g2p_point(p: int, xp: vec3, xg: vec3, b: wp.vec3i, dt: scalar, alpha: scalar, P: Particles, G: GridView,
                  ctx: Step):
        inv_dx = G.inv_dx
        nodes = G.nodes
        dims = G.dims
        vp0 = P.v[p]
        B0 = mat33()
        C0 = mat33()
        invd0 = vec3()
        if wp.static(apic):
            B0 = P.aff[p]
            invd0 = inv_moments(xg, inv_dx)
            C0 = scale_columns(B0, invd0)
        vsum, dvp, v0bar, grad0, grad1, B1, spread = gather(xg, b, G, vp0, C0)
        vp1 = vsum
        if wp.static(transfer == "flip"):
            vp1 = vp0 + dvp
        if wp.static(transfer == "blend"):
            vp1 = alpha * (vp0 + dvp) + (scalar(1.0) - alpha) * vsum
        xp1 = xp + dt * vsum
        removed = False
        if wp.static(remove_out):
            xg1, b1 = stencil_base(xp1, G.origin, inv_dx)
            for a in range(3):  # wrap_positions brings x back along a periodic axis
                if (PERIODIC >> a) & 1:
                    xg1[a] = scalar(0.5)
            removed = not stencil_inside(xg1, nodes)
        if removed:
            P.x_new[p] = xp
            if wp.static(defer_removal):
                P.v[p] = vp1
            else:
                P.v[p] = vec3()
        else:
            P.x_new[p] = xp1
            P.v[p] = vp1
        if wp.static(apic):
            if removed and not wp.static(defer_removal):
                P.aff[p] = mat33()
            else:
                P.aff[p] = B1
        if not is_finite(wp.dot(xp1, xp1) + wp.dot(vp1, vp1)):  # any NaN/Inf component, one test
            flag_status(ctx.status, STATUS_NONFINITE, STATUS_FIRST_NONFINITE, STATUS_NONFINITE_STEP,
                        P.first + p, ctx.step[0])
        if wp.static(track_vmax):
            wp.atomic_max(ctx.vmax, 0, wp.length(vp1))
        if wp.static(with_ledger):
            ledger = ctx.ledger
            r = p % ledger.shape[0]  # bucket
            half = f64(0.5)
            mp = f64(P.m[p])
            g = grad0 + grad1
            deps_sum = scalar(0.5) * (g + wp.transpose(g)) * dt
            ke0 = half * mp * f64(wp.dot(vp0, vp0))
            ke1 = half * mp * f64(wp.dot(vp1, vp1))
            if wp.static(apic):
                xnow = xp1
                if removed:
                    xnow = xp
                invd1 = inv_moments((xnow - G.origin) * inv_dx, inv_dx)
                ke0 += half * mp * f64(affine_energy(B0, invd0))
                ke1 += half * mp * f64(affine_energy(B1, invd1))
                ledger_add(ledger, r, E.AFFINE_DRIFT, half * mp * f64(affine_energy(B1, invd1 - invd0)))
            ledger_add(ledger, r, E.KE_POINTS0, ke0)
            ledger_add(ledger, r, E.KE_POINTS1, ke1)
            ledger_add(ledger, r, E.POINT_DV2, half * mp * f64(wp.dot(dvp, dvp)))
            eq34_share = half * f64(wp.ddot(P.sigma[p], deps_sum)) * f64(P.vol[p])
            ledger_add(ledger, r, E.DKE_GRID_EQ34, -eq34_share)
            if wp.static(track_error):
                s2 = scalar(0.0)
                Wx, Wy, Wz, Gx, Gy, Gz = err_weights(xg, b, inv_dx)
                base_e = node_index(b - G.lo, dims)
                for a in range(S_ERR):
                    for c in range(S_ERR):
                        wxy = Wx[a] * Wy[c]
                        for d in range(S_ERR):
                            w = wxy * Wz[d]
                            gn = stencil_node(base_e, a, c, d, dims)
                            dvn = G.v1[gn] - G.v0[gn]
                            s2 += w * wp.dot(dvn, dvn)
                iota = half * mp * (f64(s2) - f64(wp.dot(dvp, dvp)))
                # the error shares' half starts after the strain energies': at the state's
                # capacity, the view's length less its particle count (a body's view under
                # contact starts at its first particle and runs to the end of its shares)
                n_half = P.energy_p.shape[0] - P.m.shape[0]
                P.energy_p[n_half + p] = P.energy_p[n_half + p] - iota - eq34_share
            if wp.static(non_flip):
                C1 = mat33()
                if wp.static(apic):
                    C1 = scale_columns(B1, invd0)
                ledger_add(ledger, r, E.PIC_START, half * mp * f64(spread))
                ledger_add(ledger, r, E.PIC_END, half * mp * f64(residual(xg, b, G, vsum, C1)))
            if wp.static(transfer == "blend"):
                dev = vp0 - v0bar
                ledger_add(ledger, r, E.FLIP_MEMORY, half * mp * f64(wp.dot(dev, dev)))
            if removed:
                ledger_add(ledger, r, E.REMOVED_MASS, mp)
                ledger_add(ledger, r, E.REMOVED_KE, ke1)
                ledger_add(ledger, r, E.REMOVED_SE, P.energy_p[p])
                ledger_add(ledger, r, E.REMOVED_PX, mp * f64(vp1[0]))
                ledger_add(ledger, r, E.REMOVED_PY, mp * f64(vp1[1]))
                ledger_add(ledger, r, E.REMOVED_PZ, mp * f64(vp1[2]))
            else:
                ledger_add(ledger, r, E.MOMENTUM_X, mp * f64(vp1[0]))
                ledger_add(ledger, r, E.MOMENTUM_Y, mp * f64(vp1[1]))
                ledger_add(ledger, r, E.MOMENTUM_Z, mp * f64(vp1[2]))
        if removed:
            wp.atomic_add(ctx.status, STATUS_REMOVED, 1)
            if not wp.static(defer_removal):
                P.m[p] = scalar(0.0)
            P.vol[p] = scalar(0.0)
            P.sigma[p] = mat33()
        return removed, grad1

    return g2p_point


@functools.cache
def make_g2p(prec: Precision, shape: ShapeFunction, *, with_ledger: bool, track_vmax: bool = False,
             remove_out: bool = False, transfer: str = "flip", track_error: bool = False,
             periodic: tuple = (False, False, False), plain_atomics: bool = False, defer_removal: bool = False):
    """Gather: x¹ = x⁰ + Σ S v¹ Δt (Eq. 12) and the particle velocity by the ``transfer``
    (FLIP increments of Eq. 13 by default; see ``_g2p_point_func``). With ``with_ledger``:
    point kinetic energies (Eq. 21), ½Σ m_p|Δv_p|² (= ½Σ m_vv'Δv_v·Δv_v', Eq. 24 second sum),
    and the grid kinetic energy change written as Eq. 34, −½Σ σ:(Δε⁰+Δε¹)V with σ the stress
    on the particle now (the one that made the forces). Kernel ``g2p(P, G, ctx, alpha)``
    (``alpha`` the FLIP fraction of a blend), launched over the particles."""
    scalar = prec.scalar
    stencil_base, stencil_inside = stencil_helpers(prec, shape)
    g2p_point = _g2p_point_func(prec, shape, transfer, with_ledger, False, track_vmax, remove_out, track_error, periodic,
                                plain_atomics=plain_atomics, defer_removal=defer_removal and remove_out)
    Particles, GridView, Step = particles_struct(prec), grid_view_struct(prec), step_struct(prec)

    @wp.kernel(**KERNEL_OPTIONS)
    def g2p(P: Particles, G: GridView, ctx: Step, alpha: scalar):
        p = wp.tid()
        dt = ctx.dt[0]
        xp = P.x[p]
        xg, b = stencil_base(xp, G.origin, G.inv_dx)
        if not stencil_inside(xg, G.nodes):
            P.x_new[p] = xp  # already counted by p2g; left in place, the run stops with an error
            return
        if wp.static(remove_out):
            if P.m[p] <= scalar(0.0):  # removed earlier: frozen
                P.x_new[p] = xp
                return
        g2p_point(p, xp, xg, b, dt, alpha, P, G, ctx)

    return g2p


@functools.cache
def g2p_stress_point_func(prec: Precision, shape: ShapeFunction, update, params_type, *, update_volume: bool,
                          with_ledger: bool, track_vmax: bool = False, remove_out: bool = False, transfer: str = "flip",
                          strain_limit: float | None = None, track_error: bool = False,
                          periodic: tuple = (False, False, False), stored_energy=None, wave_modulus=None,
                          plain_atomics: bool = False, volume_floor: float | None = None):
    """``wp.func`` (offset, t, P, G, ctx, alpha, fraction, q, params, lform_col, inv_density) -> p:
    :func:`make_g2p_stress`'s work on the body's particle ``t`` (``p = offset + t``, returned), the
    gather and the stress update, shared with the fused step's G2P2G pass, which scatters the
    particle next. A particle outside the grid (or removed) keeps its place: ``x_new = x``."""
    scalar = prec.scalar
    stencil_base, stencil_inside = stencil_helpers(prec, shape)
    g2p_point = _g2p_point_func(prec, shape, transfer, with_ledger, True, track_vmax, remove_out, track_error, periodic,
                                plain_atomics=plain_atomics)
    apply_stress = apply_stress_func(prec, update, params_type, update_volume, with_ledger,
                                     (remove_out or track_error) and with_ledger, strain_limit, stored_energy,
                                     wave_modulus, plain_atomics=plain_atomics, volume_floor=volume_floor)
    Particles, GridView, Step = particles_struct(prec), grid_view_struct(prec), step_struct(prec)

    @wp.func
    def g2p_stress_point(offset: int, t: int, P: Particles, G: GridView, ctx: Step, alpha: scalar, fraction: scalar,
                         q: wp.array2d(dtype=scalar), params: params_type, lform_col: int, inv_density: scalar) -> int:
        dt = ctx.dt[0]
        p = offset + t
        xp = P.x[p]
        xg, b = stencil_base(xp, G.origin, G.inv_dx)
        if not stencil_inside(xg, G.nodes):
            P.x_new[p] = xp
            return p
        if wp.static(remove_out):
            if P.m[p] <= scalar(0.0):  # removed earlier: frozen
                P.x_new[p] = xp
                return p
        # Eq. 34 uses the force-making stress and the volume of the force scatter: before the update
        removed, grad1 = g2p_point(p, xp, xg, b, dt, alpha, P, G, ctx)
        if not removed:
            apply_stress(p, t, grad1, dt * fraction, P, q, params, ctx, lform_col, inv_density)
        return p

    return g2p_stress_point


@functools.cache
def make_g2p_stress(prec: Precision, shape: ShapeFunction, update, params_type, *, update_volume: bool,
                    with_ledger: bool, track_vmax: bool = False, remove_out: bool = False, transfer: str = "flip",
                    strain_limit: float | None = None, track_error: bool = False,
                    periodic: tuple = (False, False, False), stored_energy=None, wave_modulus=None, plain_atomics: bool = False,
                    volume_floor: float | None = None):
    """The gather (:func:`make_g2p`) fused with a following stress update from v¹ (Eqs. 14-15,
    USL; the second half of USAVG): one pass over a body's particles evaluates the stencil
    once for x¹, v¹_p and ∇v¹ at x⁰. Same results as the two stages in sequence, to round-off.
    Kernel ``g2p_stress(offset, P, G, ctx, alpha, fraction, q, params, lform_col, inv_density)``, launched per
    body (as :func:`~warpmpm.stages.stress.make_stress_update`)."""
    scalar = prec.scalar
    point = g2p_stress_point_func(prec, shape, update, params_type, update_volume=update_volume, with_ledger=with_ledger,
                                  track_vmax=track_vmax, remove_out=remove_out, transfer=transfer,
                                  strain_limit=strain_limit, track_error=track_error, periodic=periodic,
                                  stored_energy=stored_energy, wave_modulus=wave_modulus, plain_atomics=plain_atomics,
                                  volume_floor=volume_floor)
    Particles, GridView, Step = particles_struct(prec), grid_view_struct(prec), step_struct(prec)

    @wp.kernel(**KERNEL_OPTIONS)
    def g2p_stress(offset: int, P: Particles, G: GridView, ctx: Step, alpha: scalar, fraction: scalar,
                   q: wp.array2d(dtype=scalar), params: params_type, lform_col: int, inv_density: scalar):
        point(offset, wp.tid(), P, G, ctx, alpha, fraction, q, params, lform_col, inv_density)

    return g2p_stress
