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
import math
import numbers
from dataclasses import dataclass

import numpy as np

from .precision import Precision

__all__ = ["Material", "MaterialKernel", "checked_wave_speed", "checked_n_internal"]


@dataclass(frozen=True)
class MaterialKernel:
    """What a material gives the kernel factories for one precision.

    Attributes:
        params: a ``wp.struct`` instance with the material's parameters.
        update: the ``wp.func`` of the fixed signature described in this module.
        stored_energy: optional ``wp.func`` ``(params, q, row) -> scalar``, the stored energy W
            per unit *reference* volume (stress units) of a hyperelastic material's state in
            ``q[row]``; with it the ledger books the exact stored-energy change Σ_p V⁰_p ΔW
            (``dse_exact``) beside the paper's increment ΔSE (Eqs. 30-31). None: not known.
    The same ``update`` (and ``stored_energy``) object must be returned for the same precision
    (cache the factory), so that kernels specialised to it are built once.
    """

    params: object
    update: object
    stored_energy: object = None


class Material(abc.ABC):
    """Base class of constitutive models.

    Subclasses set :attr:`n_internal` (internal variables per particle; only bodies made of
    such a material allocate them) and implement :meth:`kernel` and :meth:`wave_speed`.
    Validate parameters on construction and raise ``ValueError`` naming the parameter.
    """

    #: number of scalar internal variables carried by each particle of this material
    n_internal: int = 0

    #: the first of nine internal variables that hold the deformation gradient F (row-major),
    #: for materials that carry it (follower loads read it); None: F is not carried
    deformation_gradient: int | None = None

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


def _returned(value) -> str:
    text = repr(value)
    return (text[:57] + "...") if len(text) > 60 else text


def checked_wave_speed(material: Material, density: float, body_name: str = "body") -> float:
    """``material.wave_speed(density)`` as a float, refused unless it is a finite number > 0.

    The stable time step is Δx / (c + |v|): a zero speed divides by zero for a body at rest,
    a negative one gives a negative Δt (the run goes backwards in time) and NaN a NaN Δt, so
    a bad value must stop the scene before it is built. Raises ``ValueError`` naming the
    material, the body, the value returned and the fix."""
    who = f"{type(material).__name__}.wave_speed({density!r}) of body {body_name!r}"
    c = material.wave_speed(density)
    if isinstance(c, (bool, np.bool_)) or not isinstance(c, numbers.Real):
        raise ValueError(f"{who} returned {_returned(c)} ({type(c).__name__}), not a number: it must return the "
                         f"largest elastic wave speed (length/time) as one real number > 0, e.g. sqrt(M / density) "
                         f"with M the material's P-wave modulus")
    c = float(c)
    if not (math.isfinite(c) and c > 0):
        raise ValueError(f"{who} returned {c!r}: the wave speed must be a finite number > 0 (length/time); it sets "
                         f"the stable time step dx / (c + |v|), so check the material's moduli and that "
                         f"wave_speed returns sqrt(M / density) with M > 0 its P-wave modulus")
    return c


def checked_n_internal(material: Material, body_name: str = "body") -> int:
    """``material.n_internal`` as an int >= 0 (a float, string or bool would silently
    allocate the wrong number of internal variables); ``ValueError`` naming the body."""
    n = getattr(material, "n_internal", 0)
    if isinstance(n, (bool, np.bool_)) or not isinstance(n, numbers.Integral) or n < 0:
        raise ValueError(f"{type(material).__name__}.n_internal of body {body_name!r} must be an integer >= 0 "
                         f"(internal variables per particle), got {_returned(n)} ({type(n).__name__})")
    return int(n)
