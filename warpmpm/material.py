"""The material interface: how a constitutive model plugs into the solver.

A material is a Python object (typically a frozen dataclass of its parameters, validated
on construction) that hands the solver, for a given :class:`~warpmpm.precision.Precision`,
a :class:`MaterialKernel`: a ``wp.struct`` instance of parameters plus one ``wp.func``
with this fixed signature (``scalar``, ``mat33``, ``mat66`` of that precision)::

    update(params: Params,
           sigma: mat33,              # Cauchy stress at the start of the increment, σ⁰
           deps: mat33,               # strain increment Δε = D Δt (symmetric), Eqs. 7/14
           dspin: mat33,              # spin increment W Δt (skew), for objective rates
           dt: scalar,                # time increment of this update (time)
           q: wp.array2d(dtype=scalar),  # internal variables, shape (n_particles_of_body, n_internal)
           row: int,                  # this particle's row of q
          ) -> (mat33, mat66, scalar)

returning the new stress σ¹ (Eqs. 8/15), the tangent stiffness L of Eqs. 40/48 in Voigt
notation (order 11, 22, 33, 23, 13, 12; engineering shear strains), and the energy
dissipated per unit volume over the increment (plastic or viscous work, ≥ 0; stress ×
strain units). The function updates its internal variables in place in ``q[row]``.

Kernel factories inline ``update`` at code-generation time, so each scene gets stress
kernels specialised to its materials: no run-time material branching, and adding a
material never edits the core. A material written anywhere (the ``materials`` package,
a user's script) plugs in the same way.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from .precision import Precision

__all__ = ["Material", "MaterialKernel"]


@dataclass(frozen=True)
class MaterialKernel:
    """What a material gives the kernel factories for one precision.

    Attributes:
        params: a ``wp.struct`` instance with the material's parameters.
        update: the ``wp.func`` of the fixed signature described in this module.
    The same ``update`` object must be returned for the same precision (cache the factory),
    so that kernels specialised to it are built once.
    """

    params: object
    update: object


class Material(abc.ABC):
    """Base class of constitutive models.

    Subclasses set :attr:`n_internal` (internal variables per particle; only bodies made of
    such a material allocate them) and implement :meth:`kernel` and :meth:`wave_speed`.
    Validate parameters on construction and raise ``ValueError`` naming the parameter.
    """

    #: number of scalar internal variables carried by each particle of this material
    n_internal: int = 0

    @abc.abstractmethod
    def kernel(self, precision: Precision) -> MaterialKernel:
        """Parameters struct and update function specialised to ``precision``."""

    @abc.abstractmethod
    def wave_speed(self, density: float) -> float:
        """Largest elastic wave speed (length/time) at mass density ``density``.

        Used for the stable time step Δt ≤ Δx / (c + |v|).
        """

    def initial_internal(self, n: int) -> np.ndarray:
        """Initial internal variables, shape (n, n_internal); zeros by default."""
        return np.zeros((n, self.n_internal))
