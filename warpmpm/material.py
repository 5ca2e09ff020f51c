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
import dataclasses
import math
import numbers
import types
import typing
from dataclasses import dataclass

import numpy as np

from .precision import Precision

__all__ = ["Material", "MaterialKernel", "checked_wave_speed", "checked_n_internal", "checked_kernel",
           "check_parameters"]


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
        wave_modulus: optional ``wp.func`` ``(params, sigma, q, row) -> scalar``, the P-wave
            modulus M of the particle's current state (stress units; the wave speed is
            sqrt(M / ρ₀), ρ₀ the reference density), for materials that stiffen as they deform.
            With ``adaptive_dt`` the solver then sets each Δt from the largest current speed
            instead of :meth:`Material.wave_speed` at set-up. None: the set-up speed holds.
            M must be a finite number > 0 at every particle: a NaN, ±Inf or M ≤ 0 stops the
            run with ``SimulationError`` naming the body and this function (without it the Δt
            would follow the particle speeds alone). A material that loses its stiffness (a
            fully damaged one, whose M would be 0) returns the stiffness it keeps, or its
            undamaged modulus: a safe bound, costing only a smaller Δt.
    The same ``update`` (and ``stored_energy``, ``wave_modulus``) object must be returned for the
    same precision (cache the factory), so that kernels specialised to it are built once.
    """

    params: object
    update: object
    stored_energy: object = None
    wave_modulus: object = None


class Material(abc.ABC):
    """Base class of constitutive models.

    Subclasses set :attr:`n_internal` (internal variables per particle; only bodies made of
    such a material allocate them) and implement :meth:`kernel` and :meth:`wave_speed`.
    Validate parameters on construction and raise ``ValueError`` naming the parameter.
    """

    #: number of scalar internal variables carried by each particle of this material
    n_internal: int = 0

    #: the first of nine internal variables that hold the displacement gradient H = F − I
    #: (row-major, dimensionless), for materials that carry the deformation gradient F (follower
    #: loads and initial volumes read it as F = I + H); H, not F, is stored so that small strains
    #: keep their digits in float32 (F near I resolves only 6e-8 there). None: F is not carried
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
    try:
        c = material.wave_speed(density)
    except TypeError as exc:  # arithmetic on a parameter of the wrong type (a string, None)
        raise TypeError(f"{who} failed: {exc}; a parameter of {type(material).__name__} is likely of the wrong type "
                        f"(e.g. a string or None where a number is wanted): check the values given, and check "
                        f"them where the material is made (__post_init__ or __init__, with warpmpm.checks.real, "
                        f"positive, ...)") from exc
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
    allocate the wrong number of internal variables); ``ValueError`` naming the body. The
    material's ``internal_names``, where it has them, must be that many strings (one name a
    variable: frames and ``--field internal:NAME`` read a variable by its name)."""
    name = type(material).__name__
    n = getattr(material, "n_internal", 0)
    if isinstance(n, (bool, np.bool_)) or not isinstance(n, numbers.Integral) or n < 0:
        raise ValueError(f"{name}.n_internal of body {body_name!r} must be an integer >= 0 "
                         f"(internal variables per particle), got {_returned(n)} ({type(n).__name__})")
    names = getattr(material, "internal_names", None)
    if names is not None and not isinstance(names, str):
        names = tuple(names)
    if names:
        if isinstance(names, str) or not all(isinstance(x, str) for x in names) or len(names) != n:
            raise ValueError(f"{name}.internal_names of body {body_name!r} must be {int(n)} strings, one for each of its "
                             f"n_internal = {int(n)} internal variables, got {_returned(names)}")
    return int(n)


# the parameter types a material's dataclass fields declare that can be checked without the
# material's help: (what is wanted, test)
def _real(v) -> bool:
    """Whether ``v`` is a real number as Warp's float fields take one: a Python or numpy real, or
    anything else that converts to one (a Warp scalar, a 0-d array, a Decimal), not a bool, a
    string or None."""
    if isinstance(v, (bool, np.bool_, str, bytes)) or v is None:
        return False
    if isinstance(v, numbers.Real):
        return True
    if isinstance(v, np.ndarray) and v.ndim != 0:
        return False
    try:
        float(v)
    except (TypeError, ValueError):
        return False
    return True


_DECLARED = {
    float: ("a real number", _real),
    int: ("an integer", lambda v: isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))),
    bool: ("True or False", lambda v: isinstance(v, (bool, np.bool_))),
    str: ("a string", lambda v: isinstance(v, str)),
}
_NAMES = {"float": float, "int": int, "bool": bool, "str": str}


def _declared_type(annotation):
    """(type, None allowed) of a field annotated ``float``, ``int``, ``bool``, ``str`` or one of
    those ``| None`` (``Optional``), as a type or as text; None for anything else."""
    if isinstance(annotation, str):
        parts = [t.strip() for t in annotation.replace("Optional[", "").rstrip("]").split("|")]
        optional = "None" in parts or annotation.startswith("Optional[")
        kinds = [_NAMES.get(t) for t in parts if t != "None"]
        return (kinds[0], optional) if len(kinds) == 1 and kinds[0] is not None else None
    if annotation in _DECLARED:
        return annotation, False
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        args = typing.get_args(annotation)
        kinds = [a for a in args if a is not type(None)]
        if len(kinds) == 1 and kinds[0] in _DECLARED:
            return kinds[0], len(kinds) < len(args)
    return None


def check_parameters(material: Material, body_name: str = "body") -> None:
    """Raise ``TypeError`` (naming the material, the body, the parameter and the type wanted)
    unless a dataclass material's fields declared ``float``, ``int``, ``bool`` or ``str`` (or with
    ``| None``) hold a value of that type, or the field's own default: Warp's parameter struct
    takes a string in a float field with an anonymous TypeError, and None silently as zero."""
    if not dataclasses.is_dataclass(material):
        return
    try:
        hints = typing.get_type_hints(type(material))
    except Exception:  # an annotation that does not resolve here: its text is read instead
        hints = {}
    name = type(material).__name__
    for f in dataclasses.fields(material):
        declared = _declared_type(hints.get(f.name, f.type))
        if declared is None or not hasattr(material, f.name):
            continue
        kind, optional = declared
        value = getattr(material, f.name)
        if value is f.default or (optional and value is None):
            continue
        wanted, fits = _DECLARED[kind]
        if not fits(value):
            raise TypeError(f"{name} parameter {f.name!r} of body {body_name!r} must be {wanted} (the field is declared "
                            f"{f.name}: {getattr(kind, '__name__', kind)}{' | None' if optional else ''}), got "
                            f"{_returned(value)} ({type(value).__name__}): give {name}({f.name}=...) {wanted}; a "
                            f"material checks its parameters in __post_init__ (warpmpm.checks.real, positive, ...) "
                            f"to refuse such values where it is made")


def _struct_key(inst) -> str:
    key = getattr(getattr(inst, "_cls", None), "key", "parameter struct")
    return key.rsplit("__", 1)[-1]  # Warp's key prefixes the enclosing function's name


def _struct_field_failure(exc: BaseException):
    """(field, struct name, field type, value) where ``exc`` arose in Warp's setter of a struct
    field (the innermost such frame of its traceback), the type None for a field the struct does
    not declare; None elsewhere. Read from the frames' locals: Warp's own message names neither
    the material nor, for a refused value, the field."""
    found, tb = None, exc.__traceback__
    while tb is not None:
        frame = tb.tb_frame
        code, local = frame.f_code, frame.f_locals
        if "warp" in code.co_filename and code.co_name.startswith("set_") and "field" in local and "inst" in local:
            kind = local.get("var_type")
            found = (local["field"], _struct_key(local["inst"]), getattr(kind, "__name__", str(kind)),
                     local.get("value"))
        elif ("warp" in code.co_filename and code.co_name == "__setattr__" and "name" in local
              and isinstance(exc, RuntimeError) and "does not exist" in str(exc)):
            found = (local["name"], _struct_key(local.get("self")), None, local.get("value"))
        tb = tb.tb_next
    return found


def checked_kernel(material: Material, precision: Precision, body_name: str = "body") -> MaterialKernel:
    """``material.kernel(precision)``, with the material's parameters and what it returns
    checked so that a wrongly typed parameter fails while the Simulation is built, naming the
    material, the body, the parameter and the type wanted, not as a bare TypeError out of
    Warp's struct or its code generation.

    Raises ``TypeError`` for a dataclass field declared ``float``/``int``/``bool``/``str`` that
    holds another type, for a value Warp's parameter struct refuses in ``kernel`` (naming the
    struct field), and for a ``kernel`` that returns no :class:`MaterialKernel` of a ``wp.struct``
    instance and a ``wp.func``."""
    import warp as wp

    check_parameters(material, body_name)
    name = type(material).__name__
    try:
        mk = material.kernel(precision)
    except (TypeError, ValueError, RuntimeError) as exc:
        failure = _struct_field_failure(exc)
        if failure is None:
            raise
        field, struct, kind, value = failure
        if kind is None:
            raise TypeError(f"{name}.kernel({precision.name}) of body {body_name!r} sets parameter {field!r}, which its "
                            f"{struct} does not declare: add the field to the wp.struct ({field}: scalar), or set one "
                            f"it declares") from exc
        raise TypeError(f"{name}.kernel({precision.name}) of body {body_name!r} set parameter {field!r} of its {struct} "
                        f"to {_returned(value)} ({type(value).__name__}), which that {kind} field cannot hold ({exc}): "
                        f"give {name} a number for it, and check its parameters where it is made (__post_init__ or "
                        f"__init__, with warpmpm.checks.real, positive, ...)") from exc
    except AttributeError as exc:
        if getattr(exc, "obj", None) is not material:
            raise
        raise TypeError(f"{name}.kernel({precision.name}) of body {body_name!r} reads parameter {exc.name!r}, which "
                        f"{name} does not have: give {name} that parameter (a field or attribute), or fix kernel() to "
                        f"read one it has") from exc
    if not isinstance(mk, MaterialKernel):
        raise TypeError(f"{name}.kernel({precision.name}) of body {body_name!r} returned {_returned(mk)} "
                        f"({type(mk).__name__}): it must return warpmpm.MaterialKernel(params, update)")
    if not (hasattr(mk.params, "_cls") and hasattr(type(mk.params), "_setters")):
        raise TypeError(f"{name}.kernel({precision.name}) of body {body_name!r} returned params {_returned(mk.params)} "
                        f"({type(mk.params).__name__}): they must be an instance of a wp.struct of the material's "
                        f"parameters (Params(), then set its fields), not the struct itself nor another object")
    if not isinstance(mk.update, wp.Function):
        raise TypeError(f"{name}.kernel({precision.name}) of body {body_name!r} returned update "
                        f"{_returned(mk.update)} ({type(mk.update).__name__}): it must be a wp.func of the signature "
                        f"described in warpmpm.material")
    for field, var in getattr(mk.params._cls, "vars", {}).items():
        # a parameter finite in float64 may not be in float32 (E = 1e39 becomes inf, τ = 1e-50
        # zero, and every stress NaN): found here, not as NaNs in the first step. Only fields of
        # the run's scalar type (and its vectors and matrices): a wp.float64 field keeps float64
        kind = getattr(var, "type", None)
        if getattr(kind, "_wp_scalar_type_", kind) is not precision.scalar:
            continue
        try:
            value = np.asarray(getattr(mk.params, field), dtype=np.float64)
        except (TypeError, ValueError):
            continue  # (an array or struct field: the material's own to check)
        with np.errstate(over="ignore", under="ignore"):
            held = value.astype(precision.numpy)
        lost = ~np.isfinite(held) | ((held == 0) & (value != 0))
        if np.any(lost & np.isfinite(value)):
            raise ValueError(f"{name} of body {body_name!r}: parameter {field!r} = {value.tolist()!r} becomes "
                             f"{held.astype(np.float64).tolist()!r} in {precision.name} (beyond its range): use "
                             f"PhysicsConfig(precision='float64'), or units in which the parameters lie nearer 1")
    return mk
