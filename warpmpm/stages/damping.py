"""Kinetic-energy-peak dynamic relaxation (:class:`~warpmpm.damping.KineticDamping`): the
particles' velocities are zeroed at the start of the step after their kinetic energy passed a
peak, and the energy that removes is booked in the ledger's ``damping_kinetic``.

The tracker is a float64 array of three values: the last step's kinetic energy (the ledger's
ke_points1), the reset flag (1: zero the velocities at the next step's start) and whether the
damping is on (1) or switched off (0). Local damping is a term of the node update
(:func:`~warpmpm.stages.grid.make_grid_update`)."""

import functools

import warp as wp

from .. import energy as E
from ..precision import Precision
from .common import KERNEL_OPTIONS

__all__ = ["make_kinetic_reset", "make_kinetic_peak", "KE_LAST", "RESET", "ENABLED"]

KE_LAST, RESET, ENABLED = 0, 1, 2


@functools.cache
def make_kinetic_reset(prec: Precision, *, affine: bool):
    """Zero each particle's velocity (and with ``affine`` APIC's B_p) when the tracker's reset
    flag is set. Kernel ``kinetic_reset(v, aff, track)`` over the particles."""
    vec3, mat33 = prec.vec3, prec.mat33

    @wp.kernel(**KERNEL_OPTIONS)
    def kinetic_reset(v: wp.array(dtype=vec3), aff: wp.array(dtype=mat33), track: wp.array(dtype=wp.float64)):
        p = wp.tid()
        if track[RESET] == wp.float64(0.0):
            return
        v[p] = vec3()
        if wp.static(affine):
            aff[p] = mat33()

    return kinetic_reset


@functools.cache
def make_kinetic_peak():
    """One thread, after the step's ledger row is summed and before the clock adds it to the
    totals: on a reset step book ``damping_kinetic`` = (the last step's ke_points1) − (this
    step's ke_points0), the energy the reset took; else, with the damping on, set the reset
    flag when the kinetic energy fell (a peak passed); then remember this step's ke_points1.
    Kernel ``kinetic_peak(rows, ledger_row, track)``."""
    f64 = wp.float64

    @wp.kernel(**KERNEL_OPTIONS)
    def kinetic_peak(rows: wp.array2d(dtype=f64), ledger_row: wp.array(dtype=wp.int32), track: wp.array(dtype=f64)):
        r = ledger_row[0]
        ke = rows[r, E.KE_POINTS1]
        if track[RESET] != f64(0.0):
            rows[r, E.DAMPING_KINETIC] = track[KE_LAST] - rows[r, E.KE_POINTS0]
            track[RESET] = f64(0.0)
        elif track[ENABLED] != f64(0.0) and ke < track[KE_LAST]:
            track[RESET] = f64(1.0)
        track[KE_LAST] = ke

    return kinetic_peak
