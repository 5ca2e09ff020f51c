"""The fused step's particle passes (``PerfConfig(fuse_steps=True)``): the particle work at the
end of step n joined with the scatter of step n + 1 in one kernel, so a step reads and writes
each particle fewer times (Claymore's G2P2G on a uniform grid). The node stages between two
particle passes (velocities, the node update, MUSL's ṽ) stay their own kernels, and every
scatter is :func:`~warpmpm.stages.p2g.p2g_point_func`'s, so the sums are those of the unfused
step's scatters (bit for bit on the CPU, whose launches add in particle order either way).

USL (:func:`make_g2p2g`), one particle pass a step: the gather of x¹, v¹_p (Eqs. 12-13) and
∇v¹ at x⁰ from the grid of step n, the stress update from v¹ (Eqs. 14-15), then the scatter of
mass, momentum and internal force (Eqs. 4, 5, 9) at x¹ with the updated velocity, stress and
volume into the grid of step n + 1: a second set of grid arrays, since the gather still reads
the first.

MUSL, two particle passes a step instead of four: :func:`make_g2p_remap`, the gather and, from
the same thread, the re-map scatter of m_p v¹_p at x⁰ into ṽ's array (the gather reads v⁰, v¹,
the scatter writes ṽ alone); then, after ṽ = p̃/m on the nodes, :func:`make_stress_p2g`, the
stress update from ṽ at x⁰ and the scatter of step n + 1 at x¹. That update reads ṽ alone, not
the grid that step n's scatter made, so the next scatter goes into the same set of grid arrays,
cleared just before it.
"""

import functools

import warp as wp

from ..precision import Precision
from ..shape import ShapeFunction
from .common import KERNEL_OPTIONS, grid_view_struct, particles_struct, stencil_helpers, step_struct
from .g2p import _g2p_point_func, g2p_stress_point_func
from .p2g import p2g_point_func
from .stress import apply_stress_func, velocity_gradient_func

__all__ = ["make_g2p2g", "make_g2p_remap", "make_stress_p2g"]


@functools.cache
def make_g2p2g(prec: Precision, shape: ShapeFunction, update, params_type, *, update_volume: bool,
               with_ledger: bool, track_vmax: bool = False, transfer: str = "flip", strain_limit: float | None = None,
               track_error: bool = False, stored_energy=None, wave_modulus=None, affine: bool = False,
               warp_sum: bool = False, packed: bool = False, plain_atomics: bool = False,
               volume_floor: float | None = None):
    """Kernel ``g2p2g(offset, P, G, G_next, ctx, alpha, fraction, q, params, lform_col, inv_density)``
    over one body's particles: :func:`~warpmpm.stages.g2p.make_g2p_stress` from the grid view
    ``G``, then the scatter (mass, momentum, force; ``affine``, ``warp_sum``, ``packed`` as in
    :func:`~warpmpm.stages.p2g.make_p2g`) at x¹ into ``G_next`` (zeroed before the launch). A
    particle outside the grid at x⁰ keeps its place (the status check stops the run) and is
    counted again by the scatter; every lane reaches the scatter, which a warp-summed scatter
    needs."""
    scalar = prec.scalar
    # the gather and stress update of make_g2p_stress, which never removes particles or wraps
    # periodic axes here (the fused step takes neither)
    gather_update = g2p_stress_point_func(prec, shape, update, params_type, update_volume=update_volume,
                                          with_ledger=with_ledger, track_vmax=track_vmax, transfer=transfer,
                                          strain_limit=strain_limit, track_error=track_error,
                                          stored_energy=stored_energy, wave_modulus=wave_modulus,
                                          plain_atomics=plain_atomics, volume_floor=volume_floor)
    scatter_point = p2g_point_func(prec, shape, with_mass=True, with_force=True, affine=affine, warp_sum=warp_sum,
                                   packed=packed, plain_atomics=plain_atomics)
    Particles, GridView, Step = particles_struct(prec), grid_view_struct(prec), step_struct(prec)

    @wp.kernel(**KERNEL_OPTIONS)
    def g2p2g(offset: int, P: Particles, G: GridView, G_next: GridView, ctx: Step, alpha: scalar, fraction: scalar,
              q: wp.array2d(dtype=scalar), params: params_type, lform_col: int, inv_density: scalar):
        # Eq. 34 uses the force-making stress and the volume of the force scatter: the gather
        # updates them after its ledger terms; every lane then reaches the scatter
        p = gather_update(offset, wp.tid(), P, G, ctx, alpha, fraction, q, params, lform_col, inv_density)
        scatter_point(p, P.x_new[p], P, G_next, ctx)

    return g2p2g


@functools.cache
def make_g2p_remap(prec: Precision, shape: ShapeFunction, *, with_ledger: bool, track_vmax: bool = False,
                   transfer: str = "flip", track_error: bool = False, affine: bool = False, warp_sum: bool = False,
                   plain_atomics: bool = False):
    """Kernel ``g2p_remap(P, G, G_remap, ctx, alpha)`` over the particles: the gather
    (:func:`~warpmpm.stages.g2p.make_g2p`) from the grid view ``G``, then MUSL's re-map scatter
    of m_p v¹_p at x⁰ (the momentum-only scatter of :func:`~warpmpm.stages.p2g.make_p2g`;
    ``affine``, ``warp_sum`` as there) into ``G_remap`` (ṽ's array, zeroed before the launch).
    A particle outside the grid at x⁰ keeps its place and is counted again by the scatter, as
    the unfused re-map counts it; every lane reaches the scatter."""
    scalar = prec.scalar
    stencil_base, stencil_inside = stencil_helpers(prec, shape)
    g2p_point = _g2p_point_func(prec, shape, transfer, with_ledger, False, track_vmax, False, track_error,
                                (False, False, False), plain_atomics=plain_atomics)
    remap_point = p2g_point_func(prec, shape, with_mass=False, affine=affine, warp_sum=warp_sum,
                                 plain_atomics=plain_atomics)
    Particles, GridView, Step = particles_struct(prec), grid_view_struct(prec), step_struct(prec)

    @wp.kernel(**KERNEL_OPTIONS)
    def g2p_remap(P: Particles, G: GridView, G_remap: GridView, ctx: Step, alpha: scalar):
        p = wp.tid()
        xp = P.x[p]
        xg, b = stencil_base(xp, G.origin, G.inv_dx)
        if stencil_inside(xg, G.nodes):
            g2p_point(p, xp, xg, b, ctx.dt[0], alpha, P, G, ctx)
        else:
            P.x_new[p] = xp
        remap_point(p, xp, P, G_remap, ctx)

    return g2p_remap


@functools.cache
def make_stress_p2g(prec: Precision, shape: ShapeFunction, update, params_type, *, update_volume: bool,
                    with_ledger: bool, track_energy: bool = False, strain_limit: float | None = None,
                    stored_energy=None, wave_modulus=None, affine: bool = False, warp_sum: bool = False,
                    packed: bool = False, plain_atomics: bool = False, volume_floor: float | None = None):
    """Kernel ``stress_p2g(offset, P, G, field, ctx, fraction, q, params, lform_col, inv_density)``
    over one body's particles: :func:`~warpmpm.stages.stress.make_stress_update` from the flat
    node velocities ``field`` (MUSL's ṽ) at x⁰, then the scatter of mass, momentum and force
    (``affine``, ``warp_sum``, ``packed`` as in :func:`~warpmpm.stages.p2g.make_p2g`) at x¹
    (``P.x_new``) into ``G``, zeroed before the launch: the update reads only ``field`` and
    ``G``'s geometry. A particle outside the grid at x⁰ keeps its stress and is counted again by
    the scatter; every lane reaches the scatter."""
    stencil_base, stencil_inside = stencil_helpers(prec, shape)
    velocity_gradient = velocity_gradient_func(prec, shape)
    apply_stress = apply_stress_func(prec, update, params_type, update_volume, with_ledger, track_energy, strain_limit,
                                     stored_energy, wave_modulus, plain_atomics=plain_atomics,
                                     volume_floor=volume_floor)
    scatter_point = p2g_point_func(prec, shape, with_mass=True, with_force=True, affine=affine, warp_sum=warp_sum,
                                   packed=packed, plain_atomics=plain_atomics)
    scalar, vec3 = prec.scalar, prec.vec3
    Particles, GridView, Step = particles_struct(prec), grid_view_struct(prec), step_struct(prec)

    @wp.kernel(**KERNEL_OPTIONS)
    def stress_p2g(offset: int, P: Particles, G: GridView, field: wp.array(dtype=vec3), ctx: Step, fraction: scalar,
                   q: wp.array2d(dtype=scalar), params: params_type, lform_col: int, inv_density: scalar):
        t = wp.tid()
        p = offset + t
        xg, b = stencil_base(P.x[p], G.origin, G.inv_dx)
        if stencil_inside(xg, G.nodes):
            grad = velocity_gradient(xg, b, G, field)
            apply_stress(p, t, grad, ctx.dt[0] * fraction, P, q, params, ctx, lform_col, inv_density)
        scatter_point(p, P.x_new[p], P, G, ctx)

    return stress_p2g
