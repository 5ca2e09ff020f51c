"""Per-particle output fields derived from a recorded frame, and their units.

A field is a function of a :class:`~warpmpm.io.Frame` returning one value per particle,
shape (n,) for a scalar or (n, 3) for a vector, plus the physical quantity it measures (so
that plots and files can label it in the scene's units) and a one-line description.
:func:`register_field` adds a field; every recorder, writer and renderer picks it up.

Built-in fields (σ Cauchy stress, s = σ − (tr σ/3) I its deviator):

====================================  ============================================  ==============
name                                  definition                                    quantity
====================================  ============================================  ==============
``velocity``                          v (n, 3)                                      velocity
``speed``                             |v|                                           velocity
``displacement``                      x − x(t=0) (n, 3)                             length
``displacement_magnitude``            |x − x(t=0)|                                  length
``von_mises``                         sqrt(3/2 s:s)                                 stress
``pressure``                          −tr σ / 3                                     stress
``stress_xx`` … ``stress_xy``         components σ_xx, σ_yy, σ_zz, σ_yz, σ_xz, σ_xy  stress
``kinetic_energy_density``            ½ ρ_p |v|², ρ_p = m_p / V_p                   energy density
``strain_energy_density``             the material's ``strain_energy_density``      energy density
                                      hook, else ½ σ:C⁻¹:σ for isotropic linear
                                      elasticity (see below), else NaN
``energy_density``                    kinetic + strain energy density               energy density
``plastic_strain``                    the internal variable named ``plastic_strain`` strain
                                      by the material's ``internal_names``; 0 for
                                      bodies of materials without one
``volume_ratio``                      V_p / V_p(t=0)                                dimensionless
``energy_error``                      the particle's share of the cumulative total  energy
                                      energy error (Eq. 17), recorded with
                                      ``RunConfig(particle_error=True)``; NaN
                                      otherwise
``contact``                           1 where a node of the particle's stencil took  dimensionless
                                      a contact or friction-wall correction in the
                                      last step, else 0 (:mod:`warpmpm.contact`);
                                      NaN in scenes without contact or walls
====================================  ============================================  ==============

The elastic strain energy density needs the material's elasticity. A material may define
``strain_energy_density(stress (n, 3, 3), internal (n, n_internal)) -> (n,)``; otherwise a
material with attributes ``E`` and ``nu`` that either has no internal variables (linear
elastic) or names one of them ``plastic_strain`` (elastic-plastic with a linear isotropic
elastic part, whose recoverable energy is ½ σ:C⁻¹:σ) gets the closed form
[(1 + ν) σ:σ − ν (tr σ)²] / (2E). Any other material (a viscoelastic one, say, whose stored
energy sits partly in its internal variables) gets NaN rather than a wrong number.

Materials describe their internal variables with an optional ``internal_names`` tuple
(one name per column of :meth:`~warpmpm.Simulation.internal`); each named variable is also
available as the field ``internal:<name>``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = [
    "Field",
    "FIELDS",
    "Units",
    "SI",
    "SCENE_UNITS",
    "register_field",
    "get_field",
    "available_fields",
    "evaluate",
    "elastic_constants",
]


@dataclass(frozen=True)
class Units:
    """Labels of the physical quantities in a scene's unit system (for scalar bars, files).

    The solver is unit-agnostic; a scene states its units so that outputs can say them.
    """

    length: str = "m"
    time: str = "s"
    velocity: str = "m/s"
    stress: str = "Pa"
    energy_density: str = "J/m³"
    energy: str = "J"
    strain: str = "-"
    dimensionless: str = "-"

    def label(self, quantity: str) -> str:
        try:
            return getattr(self, quantity)
        except AttributeError:
            raise ValueError(f"unknown quantity {quantity!r}: one of {', '.join(Units.__dataclass_fields__)}") from None


#: SI units (m, s, kg, Pa)
SI = Units()
#: the unit-free scenes of the paper: numbers in the scene's own consistent units, so the
#: labels name no unit (an empty label: "velocity x", "t = 8.68")
SCENE_UNITS = Units(length="", time="", velocity="", stress="", energy_density="", energy="")


@dataclass(frozen=True)
class Field:
    """A per-particle output field.

    Attributes:
        name: its name (``[a-z0-9_:]``).
        func: ``func(frame) -> ndarray`` of shape (n,) or (n, 3), float64; may raise
            ``KeyError`` when the frame lacks what it needs (the field is then unavailable).
        quantity: the :class:`Units` attribute naming its unit (``"stress"``, ...).
        description: one line, used in help texts and file metadata.
        label: short name for plot legends and scalar bars (default: the name with spaces).
    """

    name: str
    func: Callable
    quantity: str
    description: str
    label: str = ""

    def title(self, units: Units) -> str:
        """``label [unit]`` in ``units`` (no brackets for dimensionless quantities)."""
        unit = units.label(self.quantity)
        label = self.label or self.name.replace("_", " ")
        return label if unit in ("-", "") else f"{label} [{unit}]"


FIELDS: dict[str, Field] = {}


def register_field(name: str, func: Callable, quantity: str, description: str, label: str = "",
                   replace: bool = False) -> Field:
    """Add a field computed by ``func(frame)`` (see :class:`Field`); returns it."""
    if not name or any(not (c.isalnum() or c in "_:") for c in name):
        raise ValueError(f"field name {name!r} must be non-empty letters, digits, '_' or ':'")
    if name in FIELDS and not replace:
        raise ValueError(f"field {name!r} exists already: pass replace=True to redefine it")
    Units().label(quantity)  # validates the quantity
    FIELDS[name] = f = Field(name, func, quantity, description, label)
    return f


def get_field(name: str) -> Field:
    try:
        return FIELDS[name]
    except KeyError:
        if name.startswith("internal:"):
            q = name.split(":", 1)[1]
            return Field(name, lambda fr: fr.internal_named(q), "dimensionless", f"internal variable {q!r}", q)
        raise ValueError(f"unknown field {name!r}: choose one of {', '.join(FIELDS)}") from None


def evaluate(frame, name: str) -> np.ndarray:
    """Field ``name`` of ``frame`` as float64, shape (n,) or (n, 3)."""
    value = np.asarray(get_field(name).func(frame), dtype=np.float64)
    n = frame.n
    if value.shape not in ((n,), (n, 3)):
        raise ValueError(f"field {name!r} gave shape {value.shape}, expected ({n},) or ({n}, 3)")
    return value


def available_fields(frame) -> list[str]:
    """Names of the fields ``frame`` can give: those whose inputs it holds and that measure
    something (a field that is NaN everywhere, such as ``energy_error`` when it was not
    recorded, is left out, so that writers and pictures never carry an empty field)."""
    names = []
    for name in FIELDS:
        try:
            value = frame.field(name)  # computed once: frames cache their fields
        except KeyError:
            continue
        if value.size and np.all(np.isnan(value)):
            continue
        names.append(name)
    for body in frame.bodies:
        for q in body.internal_names:
            if f"internal:{q}" not in names:
                names.append(f"internal:{q}")
    return names


# -- built-in fields ----------------------------------------------------------------------


def _deviator(s: np.ndarray) -> np.ndarray:
    return s - np.trace(s, axis1=1, axis2=2)[:, None, None] / 3.0 * np.eye(3)


def _von_mises(fr):
    d = _deviator(fr.stress.astype(np.float64))
    return np.sqrt(1.5 * np.einsum("nij,nij->n", d, d))


def elastic_constants(material) -> tuple[float, float] | None:
    """(E, ν) when ``material``'s recoverable energy is ½ σ:C⁻¹:σ of isotropic linear
    elasticity (see the module docstring), else None."""
    E, nu = getattr(material, "E", None), getattr(material, "nu", None)
    if not isinstance(E, (int, float)) or not isinstance(nu, (int, float)):
        return None
    names = tuple(getattr(material, "internal_names", ()))
    if int(material.n_internal) == 0 or "plastic_strain" in names:
        return float(E), float(nu)
    return None


def _strain_energy_density(fr):
    """Per body: the material's hook, else [(1 + ν) σ:σ − ν (tr σ)²] / (2E), else NaN."""
    s = fr.stress.astype(np.float64)
    out = np.full(fr.n, np.nan)
    for b, body in enumerate(fr.bodies):
        sl = body.slice
        hook = getattr(body.material, "strain_energy_density", None)
        if callable(hook):
            out[sl] = hook(s[sl], fr.internal[b])
            continue
        ec = elastic_constants(body.material)
        if ec is None:
            continue
        E, nu = ec
        ss = s[sl]
        tr = np.trace(ss, axis1=1, axis2=2)
        out[sl] = ((1 + nu) * np.einsum("nij,nij->n", ss, ss) - nu * tr * tr) / (2 * E)
    return out


def _kinetic_energy_density(fr):
    v = fr.v.astype(np.float64)
    volume = fr.volume.astype(np.float64)
    # a particle removed on leaving the grid has volume (and velocity) zero but keeps its mass in
    # the frame's shared masses: it carries no energy, not 0/0
    rho = np.divide(fr.mass, volume, out=np.zeros_like(volume), where=volume > 0)
    return 0.5 * rho * np.einsum("ni,ni->n", v, v)


def _energy_density(fr):
    return _kinetic_energy_density(fr) + _strain_energy_density(fr)


def _plastic_strain(fr):
    return fr.internal_named("plastic_strain")


_COMPONENTS = {"xx": (0, 0), "yy": (1, 1), "zz": (2, 2), "yz": (1, 2), "xz": (0, 2), "xy": (0, 1)}

register_field("velocity", lambda fr: fr.v, "velocity", "particle velocity v (vector)", "velocity")
register_field("speed", lambda fr: np.linalg.norm(fr.v.astype(np.float64), axis=1), "velocity",
               "velocity magnitude |v|", "speed")
# with periodic faces x is the wrapped position: the displacement jumps by the period where a
# particle came back through the opposite face
register_field("displacement", lambda fr: fr.x.astype(np.float64) - fr.x_initial, "length",
               "displacement x - x(0) (vector; with periodic faces, of the wrapped position)", "displacement")
register_field("displacement_magnitude", lambda fr: np.linalg.norm(fr.x.astype(np.float64) - fr.x_initial, axis=1),
               "length", "displacement magnitude |x - x(0)|", "displacement magnitude")
register_field("von_mises", _von_mises, "stress", "von Mises stress sqrt(3/2 s:s)", "von Mises stress")
register_field("pressure", lambda fr: -np.trace(fr.stress.astype(np.float64), axis1=1, axis2=2) / 3.0, "stress",
               "pressure -tr(sigma)/3", "pressure")
for _c, (_i, _j) in _COMPONENTS.items():
    register_field(f"stress_{_c}", lambda fr, i=_i, j=_j: fr.stress[:, i, j], "stress", f"Cauchy stress sigma_{_c}",
                   f"stress σ_{_c}")
register_field("kinetic_energy_density", _kinetic_energy_density, "energy_density",
               "kinetic energy per volume 1/2 rho |v|^2", "kinetic energy density")
register_field("strain_energy_density", _strain_energy_density, "energy_density",
               "elastic strain energy per volume 1/2 sigma:C^-1:sigma (isotropic linear elastic bodies)",
               "strain energy density")
def _energy_error(frame) -> np.ndarray:
    if frame.energy_error is None:
        return np.full(frame.n, np.nan)
    return frame.energy_error


register_field("energy_error", _energy_error, "energy",
               "each particle's share of the cumulative total energy error (Eq. 17; RunConfig.particle_error)",
               "energy error")
def _contact(frame) -> np.ndarray:
    flags = getattr(frame, "contact", None)
    if flags is None:
        return np.full(frame.n, np.nan)
    return flags


register_field("contact", _contact, "dimensionless",
               "1 where the particle took a contact or friction-wall correction in the last step (warpmpm.contact)",
               "in contact")
register_field("energy_density", _energy_density, "energy_density", "kinetic + elastic strain energy per volume",
               "energy density")
register_field("plastic_strain", _plastic_strain, "strain", "equivalent plastic strain (materials that track it)",
               "plastic strain")
register_field("volume_ratio", lambda fr: fr.volume.astype(np.float64) / fr.volume_initial, "dimensionless",
               "volume ratio V/V(0)", "volume ratio V/V₀")
