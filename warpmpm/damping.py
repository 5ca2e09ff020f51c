"""Damping for a quasi-static start: a body brought to rest under its loads before a dynamic run.

A dynamic code reaches a static state (a column settled under gravity, a bar stretched by its
end load) by letting the waves of the loading die out. Two standard ways of making them die:

* :class:`LocalDamping` (Cundall's local damping, as in PFC, FLAC and the MPM codes after
  them): each node's unbalanced force F = f_int + f_ext gets a damping force
  f_d = −α |F| sign(v⁰) per component, v⁰ the node velocity before the update. It opposes the
  motion with a force proportional to the force that drives it, so it does not slow rigid or
  steady motion the way viscous damping does, and its strength does not depend on a frequency.
  α in [0, 1) (0.7-0.8 is usual); constrained components get none.
* :class:`KineticDamping` (kinetic-energy-peak dynamic relaxation): the undamped run goes on
  until the particles' kinetic energy passes a peak, then every particle velocity (and APIC's
  affine velocity) is set to zero, and so on. It needs the energy ledger (its peak test reads
  the ledger's ke_points1) and adds three one-line launches a step.

Energy. The damping's work is booked in the ledger (:mod:`warpmpm.energy`): local damping's
−Σ_v f_d·½(v⁰+v¹)Δt in ``damping_local`` (a force of the node update, so it enters the
algorithm error of Eq. 19 the way external work does), the kinetic energy a reset removes in
``damping_kinetic``; the ledger's ``damped`` is their running sum and its balance closes with it.

:meth:`warpmpm.Simulation.settle` runs the damped phase until the kinetic energy falls below a
tolerance and then switches the damping off, so that the dynamic run starts from the settled
state with nothing damped (the kernels keep their damping term, with α = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .checks import real

__all__ = ["Damping", "LocalDamping", "KineticDamping", "SettleReport"]


class Damping:
    """Base of the damping kinds (:class:`LocalDamping`, :class:`KineticDamping`)."""


@dataclass(frozen=True)
class LocalDamping(Damping):
    """Cundall's local damping of the node forces, f_d = −α |f_int + f_ext| sign(v⁰) per component.

    Attributes:
        alpha: the damping coefficient α (dimensionless), 0 ≤ α < 1; 0.7-0.8 settles most
            scenes in a few of their lowest periods.
    """

    alpha: float = 0.8

    def __post_init__(self):
        a = real(self.alpha, "LocalDamping.alpha")
        if not (math.isfinite(a) and 0.0 <= a < 1.0):
            raise ValueError(f"LocalDamping.alpha must lie in [0, 1) (1 would cancel the whole unbalanced force, "
                             f"freezing the body where it stands), got alpha={self.alpha!r}")
        object.__setattr__(self, "alpha", a)


@dataclass(frozen=True)
class KineticDamping(Damping):
    """Kinetic-energy-peak dynamic relaxation: every particle velocity is set to zero at the start
    of the step after the particles' kinetic energy passed a peak. Needs the energy ledger
    (``RunConfig(energy=True)``)."""


@dataclass(frozen=True)
class SettleReport:
    """What :meth:`warpmpm.Simulation.settle` did.

    Attributes:
        steps: steps run by the call; ``time``: simulated time at its end (time units).
        kinetic: the particles' kinetic energy at the end (energy units).
        scale: the energy it was measured against: the largest of the kinetic energy seen during
            the call, the work of the loads and gravity so far, and the strain energy.
    """

    steps: int
    time: float
    kinetic: float
    scale: float
