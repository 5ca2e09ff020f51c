"""Stage kernels of the explicit MPM step (paper Sec. 2.2), one family a module, built by
cached factories specialised at code-generation time on their keyword options (precision,
shape function, material update, the ledger, boundary conditions, the transfer), so a scene
builds only the kernels its plan launches.

=====================  ==========================================================================
:mod:`.p2g`            scatters of mass, momentum and force (Eqs. 4, 5, 9); MUSL's re-map
:mod:`.grid`           node velocities (Eq. 6) and the node update (Eqs. 10-11)
:mod:`.g2p`            the gather (Eqs. 12-13), alone or fused with the stress update from v¹
:mod:`.fused`          the fused step's passes: a step's last particle pass with the next scatter
:mod:`.stress`         strain increments (Eqs. 7, 14) and the material update (Eqs. 8, 15)
:mod:`.boundaries`     ghost-layer folds, periodic faces, prescribed components
:mod:`.ledger`         the ledger's reduction, MUSL's term and the end-of-step clock
:mod:`.damping`        kinetic-energy-peak dynamic relaxation (local damping is in :mod:`.grid`)
:mod:`.contact`        per-body fields' mass gradients, the contact exchange, friction walls
:mod:`.common`         status slots, argument bundles (``wp.struct``), stencil helpers
=====================  ==========================================================================

Grid arrays are indexed by node (i, j, k), with ``shape.pad`` ghost layers outside every face
for 3-node stencils; particle kernels take them as flat views (:func:`.common.node_index`)
through the grid view bundle.
"""

from .boundaries import (make_fold, make_periodic_fold, make_periodic_unfold, make_unfold,
                         make_wrap_positions)
from .common import (deterministic_kernel, for_device, ieee_cpu_kernel, STATUS_FIRST_NONFINITE, STATUS_FIRST_OUT, STATUS_FIRST_RUNAWAY, STATUS_NONFINITE,
                     STATUS_NONFINITE_STEP, STATUS_OUT_OF_GRID, STATUS_REMOVED, STATUS_RUNAWAY, STATUS_RUNAWAY_STEP,
                     STATUS_SIZE, MODULUS_BAD, MODULUS_FIRST, MODULUS_SIZE, MODULUS_STEP, TRANSFERS, fold_fields, fold_fields_struct, grid_nodes, grid_nodes_in, grid_nodes_struct, grid_view,
                     grid_view_struct, particles_bundle, particles_struct,
                     step_context, step_struct)
from .damping import ENABLED, KE_LAST, RESET, make_kinetic_peak, make_kinetic_reset
from .contact import (contact_fields, contact_fields_struct, make_contact, make_contact_particles,
                      make_contact_record, make_mass_gradient, make_restore_v0, make_wall,
                      make_wall_reach, make_contact_reach, make_contact_normals)
from .fused import make_g2p2g, make_g2p_remap, make_stress_p2g
from .g2p import make_g2p, make_g2p_stress
from .grid import make_grid_update, make_grid_velocity
from .ledger import make_clock, make_ledger_reduce, make_ledger_remap
from .p2g import make_affine_from_gradient, make_load_scatter, make_p2g, make_p2g_force, packed_views
from .stress import make_stress_update

__all__ = [
    "deterministic_kernel", "for_device", "ieee_cpu_kernel",
    "STATUS_FIRST_NONFINITE", "STATUS_FIRST_OUT", "STATUS_FIRST_RUNAWAY", "STATUS_NONFINITE", "STATUS_NONFINITE_STEP",
    "ENABLED", "KE_LAST", "RESET", "STATUS_OUT_OF_GRID", "STATUS_REMOVED", "STATUS_RUNAWAY", "STATUS_RUNAWAY_STEP", "STATUS_SIZE",
    "MODULUS_BAD", "MODULUS_FIRST", "MODULUS_SIZE", "MODULUS_STEP", "TRANSFERS",
    "fold_fields", "fold_fields_struct", "grid_nodes", "grid_nodes_in", "grid_nodes_struct", "grid_view", "grid_view_struct", "particles_bundle", "particles_struct", "step_context", "step_struct",
    "make_affine_from_gradient", "make_clock", "make_fold", "make_g2p", "make_g2p2g", "make_g2p_remap", "make_g2p_stress", "make_stress_p2g", "make_grid_update",
    "make_grid_velocity", "make_kinetic_peak", "make_kinetic_reset", "make_ledger_reduce", "make_load_scatter", "make_ledger_remap", "make_p2g", "make_p2g_force",
    "make_periodic_fold", "make_periodic_unfold", "make_stress_update", "make_unfold", "make_wrap_positions",
    "packed_views", "contact_fields", "contact_fields_struct", "make_contact", "make_contact_particles",
    "make_contact_record", "make_mass_gradient", "make_restore_v0", "make_wall", "make_wall_reach", "make_contact_reach", "make_contact_normals",
]
