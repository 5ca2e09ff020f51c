"""The fused step's particle pass (G2P2G): the gather and stress update of step n and the
scatter of step n + 1 in one kernel, so a USL step reads and writes each particle once instead
of twice (Claymore's scheme on a uniform grid).

One thread a particle: the gather of x¹, v¹_p (Eqs. 12-13) and ∇v¹ at x⁰ from the grid of
step n, the stress update from v¹ (Eqs. 14-15), then the scatter of mass, momentum and internal
force (Eqs. 4, 5, 9) at x¹ with the updated velocity, stress and volume into the grid of step
n + 1: a second set of grid arrays, since the gather still reads the first. The node stages
between two particle passes (velocities, the node update) stay their own kernels. The scatter
is :func:`~warpmpm.stages.p2g.p2g_point_func`'s, so the sums are those of the unfused step's
scatter (bit for bit on the CPU, whose launches add in particle order either way).
"""

import functools

import warp as wp

from ..precision import Precision
from ..shape import ShapeFunction
from .common import KERNEL_OPTIONS, grid_view_struct, particles_struct, step_struct
from .g2p import g2p_stress_point_func
from .p2g import p2g_point_func

__all__ = ["make_g2p2g"]


@functools.cache
def make_g2p2g(prec: Precision, shape: ShapeFunction, update, params_type, *, update_volume: bool,
               with_ledger: bool, track_vmax: bool = False, transfer: str = "flip", strain_limit: float | None = None,
               track_error: bool = False, stored_energy=None, wave_modulus=None, affine: bool = False,
               warp_sum: bool = False, packed: bool = False, plain_atomics: bool = False):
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
                                          plain_atomics=plain_atomics)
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
