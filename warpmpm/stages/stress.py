"""Stress stages: the strain increment from a node velocity field at x⁰ (Eq. 7 with v⁰, Eq. 14
with v¹, MUSL's re-mapped ṽ) and the material update (Eqs. 8/15), with the ledger's stress
terms (Eqs. 30/31, 42, 50) and the runaway guard."""

import functools

import warp as wp

from .. import energy as E
from ..precision import Precision
from ..shape import ShapeFunction
from .common import (KERNEL_OPTIONS, MODULUS_BAD, MODULUS_FIRST, MODULUS_STEP, STATUS_FIRST_NONFINITE,
                     STATUS_FIRST_RUNAWAY, STATUS_NONFINITE, STATUS_NONFINITE_STEP, STATUS_RUNAWAY,
                     STATUS_RUNAWAY_STEP, axis_weights_func, finite_func, flag_status, grid_view_struct, node_index,
                     particles_struct, stencil_helpers, stencil_node, step_struct, weight_gradient_func)
from .ledger import ledger_add_func

__all__ = ["apply_stress_func", "velocity_gradient_func", "make_stress_update"]


def _voigt(prec: Precision):
    scalar = prec.scalar
    vec6 = wp.types.vector(6, scalar)

    @wp.func
    def voigt_strain(e: prec.mat33):
        # engineering shear strains, order 11, 22, 33, 23, 13, 12
        return vec6(e[0, 0], e[1, 1], e[2, 2], scalar(2.0) * e[1, 2], scalar(2.0) * e[0, 2], scalar(2.0) * e[0, 1])

    return voigt_strain


def apply_stress_func(prec: Precision, update, params_type, update_volume: bool, with_ledger: bool,
                      track_energy: bool = False, strain_limit: float | None = None, stored_energy=None,
                      wave_modulus=None, plain_atomics: bool = False, volume_floor: float | None = None):
    """``wp.func`` ``apply_stress(p, t, grad, h, P, q, params, ctx, lform_col, inv_density)`` applying one
    material update at particle p from its velocity gradient: Δε = sym(∇v)h, ΔW = skew(∇v)h
    (h = Δt × fraction), σ¹ = update(σ⁰, Δε, ΔW, ...) (Eqs. 8/15), V¹ = V⁰ det(I + ∇v h)
    unless volumes are held fixed, and the ledger's stress terms: ½(σ⁰V¹ + σ¹V⁰):Δε (Eq. 30;
    Eq. 31 when V¹ = V⁰), ½ Δε:L:Δε V⁰ into ledger column ``lform_col`` (``lform_early``
    before the force scatter, ``lform_late`` after; Eqs. 42, 50) and the dissipated energy
    (dissipation density × mean volume). ``t`` is p's index in its body (row of ``q``, the
    body's internal variables).
    ``track_energy``: also accumulate each particle's strain-energy increments in ``P.energy_p``
    (needed to book the energy of particles removed from the grid). A non-finite new stress
    is flagged in ``ctx.status``; with ``strain_limit``, so is a strain increment with Frobenius
    norm above it or a volume ratio det(I + ∇v h) ≤ 0 (the runaway guard); with ``volume_floor``
    (and volumes updated), so is a particle whose accumulated volume ratio J = V¹ ρ₀ / m_p falls
    below it (the collapse guard, ``RunConfig.min_volume_ratio``), through the same slots.
    ``stored_energy``: the material's W per unit reference volume (``wp.func`` ``(params, q, row)``,
    :class:`~warpmpm.material.MaterialKernel`); with the ledger, V⁰_p (W¹ − W⁰) goes into
    ``dse_exact``, V⁰_p = m_p / ρ₀ the particle's reference volume (``inv_density`` = 1/ρ₀).
    ``wave_modulus``: the material's current P-wave modulus M per reference density; the
    particle's speed sqrt(M / ρ₀) goes into ``ctx.vmax[1]`` (a maximum) for the adaptive Δt, and
    an M that is not a finite number > 0 is flagged in ``ctx.modulus``."""
    ledger_add = ledger_add_func(plain_atomics)  # Warp's own atomic add in deterministic mode
    scalar, mat33 = prec.scalar, prec.mat33
    voigt_strain = _voigt(prec)
    is_finite = finite_func(prec)
    f64 = wp.float64
    Particles, Step = particles_struct(prec), step_struct(prec)

    @wp.func
    def apply_stress(p: int, t: int, grad: mat33, h: scalar, P: Particles, q: wp.array2d(dtype=scalar),
                     params: params_type, ctx: Step, lform_col: int, inv_density: scalar):
        gt = wp.transpose(grad)
        deps = scalar(0.5) * (grad + gt) * h
        dspin = scalar(0.5) * (grad - gt) * h
        s0 = P.sigma[p]
        w0 = scalar(0.0)
        if wp.static(with_ledger and stored_energy is not None):
            w0 = stored_energy(params, q, t)
        s1, L, diss = update(params, s0, deps, dspin, h, q, t)
        P.sigma[p] = s1
        if wp.static(wave_modulus is not None):
            modulus = wave_modulus(params, s1, q, t)
            # a NaN, infinite or non-positive M would give no speed here and a Δt from |v| alone
            # (as large as the particles are slow): flagged, so that the run stops naming it. Only
            # particles with mass: a decomposed run's spare slots hold no material state
            if not (modulus > scalar(0.0) and is_finite(modulus)) and P.m[p] > scalar(0.0):
                flag_status(ctx.modulus, MODULUS_BAD, MODULUS_FIRST, MODULUS_STEP, P.first + p, ctx.step[0])
            wp.atomic_max(ctx.vmax, 1, wp.sqrt(wp.max(modulus, scalar(0.0)) * inv_density))
        # one scalar test: a NaN or Inf in any component makes σ:σ non-finite
        if not is_finite(wp.ddot(s1, s1)):
            flag_status(ctx.status, STATUS_NONFINITE, STATUS_FIRST_NONFINITE, STATUS_NONFINITE_STEP,
                        P.first + p, ctx.step[0])
        jac = scalar(1.0)
        if wp.static(update_volume or strain_limit is not None):
            jac = wp.determinant(wp.identity(n=3, dtype=scalar) + grad * h)
        if wp.static(strain_limit is not None):
            if wp.ddot(deps, deps) > scalar(wp.static((strain_limit or 0.0) ** 2)) or jac <= scalar(0.0):
                flag_status(ctx.status, STATUS_RUNAWAY, STATUS_FIRST_RUNAWAY, STATUS_RUNAWAY_STEP,
                            P.first + p, ctx.step[0])
        v0 = P.vol[p]
        v1 = v0
        if wp.static(update_volume):
            v1 = v0 * jac
            P.vol[p] = v1
            if wp.static(volume_floor is not None):
                # J = V¹ / V_ref < floor as V¹ < floor × m/ρ₀ (the reference volume), without a
                # division; a removed particle (m = 0) never trips it
                if v1 < scalar(wp.static(volume_floor or 0.0)) * P.m[p] * inv_density:
                    flag_status(ctx.status, STATUS_RUNAWAY, STATUS_FIRST_RUNAWAY, STATUS_RUNAWAY_STEP, p, ctx.step[0])
        if wp.static(with_ledger):
            ledger = ctx.ledger
            r = p % ledger.shape[0]  # bucket
            half = f64(0.5)
            dse = half * (f64(wp.ddot(s0, deps)) * f64(v1) + f64(wp.ddot(s1, deps)) * f64(v0))
            e6 = voigt_strain(deps)
            ledger_add(ledger, r, E.DSE, dse)
            if wp.static(track_energy):
                P.energy_p[p] = P.energy_p[p] + dse
            ledger_add(ledger, r, lform_col, half * f64(wp.dot(e6, L * e6)) * f64(v0))
            ledger_add(ledger, r, E.DISSIPATION, f64(diss) * half * (f64(v0) + f64(v1)))
            if wp.static(stored_energy is not None):
                w1 = stored_energy(params, q, t)
                ledger_add(ledger, r, E.DSE_EXACT, (f64(w1) - f64(w0)) * f64(P.m[p]) * f64(inv_density))

    return apply_stress


@functools.cache
def velocity_gradient_func(prec: Precision, shape: ShapeFunction):
    """``wp.func`` ``velocity_gradient(xg, b, G, field)``: Σ_v v_v ⊗ ∇S_vp at the particle of
    grid coordinate ``xg`` and stencil base ``b`` (x⁰), ``field`` the flat node velocities on
    the nodes of the grid view ``G`` (the increment of Eq. 7 or 14 before the step's h)."""
    vec3, mat33 = prec.vec3, prec.mat33
    S = shape.stencil
    axis_weights = axis_weights_func(prec, shape, True)
    weight_gradient = weight_gradient_func(prec, S)
    GridView = grid_view_struct(prec)

    @wp.func
    def velocity_gradient(xg: vec3, b: wp.vec3i, G: GridView, field: wp.array(dtype=vec3)):
        grad = mat33()
        base = node_index(b - G.lo, G.dims)
        Wx, Wy, Wz, Gx, Gy, Gz = axis_weights(xg, b, G.inv_dx)
        for a in range(S):
            for c in range(S):
                for d in range(S):
                    gw = weight_gradient(Wx, Wy, Wz, Gx, Gy, Gz, a, c, d)
                    grad += wp.outer(field[stencil_node(base, a, c, d, G.dims)], gw)
        return grad

    return velocity_gradient


@functools.cache
def make_stress_update(prec: Precision, shape: ShapeFunction, update, params_type, *, update_volume: bool,
                       with_ledger: bool, track_energy: bool = False, strain_limit: float | None = None,
                       stored_energy=None, wave_modulus=None, plain_atomics: bool = False,
                       removing: bool = False, affine: bool = False, volume_floor: float | None = None):
    """Strain increment from a node velocity field at x⁰ (Eq. 7 with v⁰, Eq. 14 with v¹, or
    MUSL's re-mapped velocities) and the material update (see :func:`apply_stress_func`).
    ``removing`` (particle removal on): a removed particle (mass zero) is not updated, its stress
    stays zero; one the gather removed in this step while MUSL's re-map still needed its mass
    (volume zero, mass kept) gets mass, velocity (and affine matrix, ``affine``) zero.

    Kernel ``stress_update(offset, P, G, field, ctx, fraction, q, params, lform_col, inv_density)``, launched
    per body over its particle range ``[offset, offset + n)``: ``field`` the flat node
    velocities (the grid view's or MUSL's re-mapped ones), ``q`` that body's internal variables,
    ``fraction`` scales the increment (1, or ½ for split updates), ``lform_col`` the ledger
    column of ½Δε:L:Δε V (``energy.LFORM_EARLY`` or ``LFORM_LATE``), ``inv_density`` the body's
    1/ρ₀ (for ``stored_energy``'s column).
    """
    scalar, vec3 = prec.scalar, prec.vec3
    stencil_base, stencil_inside = stencil_helpers(prec, shape)
    velocity_gradient = velocity_gradient_func(prec, shape)
    apply_stress = apply_stress_func(prec, update, params_type, update_volume, with_ledger, track_energy, strain_limit,
                                     stored_energy, wave_modulus, plain_atomics=plain_atomics,
                                     volume_floor=volume_floor)
    Particles, GridView, Step = particles_struct(prec), grid_view_struct(prec), step_struct(prec)

    @wp.kernel(**KERNEL_OPTIONS)
    def stress_update(offset: int, P: Particles, G: GridView, field: wp.array(dtype=vec3), ctx: Step,
                      fraction: scalar, q: wp.array2d(dtype=scalar), params: params_type, lform_col: int,
                      inv_density: scalar):
        t = wp.tid()
        dt = ctx.dt[0]
        p = offset + t
        if wp.static(removing):
            if P.m[p] <= scalar(0.0):  # removed earlier
                return
            if P.vol[p] == scalar(0.0):  # removed by this step's gather, its momentum re-mapped (MUSL)
                P.m[p] = scalar(0.0)
                P.v[p] = vec3()
                if wp.static(affine):
                    P.aff[p] = prec.mat33()
                return
        xg, b = stencil_base(P.x[p], G.origin, G.inv_dx)
        if not stencil_inside(xg, G.nodes):
            return
        grad = velocity_gradient(xg, b, G, field)
        apply_stress(p, t, grad, dt * fraction, P, q, params, ctx, lform_col, inv_density)

    return stress_update
