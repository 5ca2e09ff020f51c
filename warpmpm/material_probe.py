"""Which of a material's functions fails to compile with warpmpm's arguments.

The stress kernels inline a material's ``update`` (and its ``stored_energy`` and
``wave_modulus`` hooks) deep inside warpmpm's own code, so when Warp's code generation fails
there its message ends in warpmpm's files and says nothing of what the material must look
like. When such a kernel fails to build, :func:`material_fault` compiles each of the
material's functions alone, in a small kernel that calls it with exactly the argument types
the stress kernels pass and stores what it returns in arrays of the types they expect. Any
failure there is the material's by construction, and the probe that failed says which
function and which returned value. Nothing of it is built unless a kernel already failed.
"""

import functools

import warp as wp

from .material import MaterialKernel
from .precision import Precision
from .stages.common import KERNEL_OPTIONS

__all__ = ["material_fault", "signature"]


def _names(prec: Precision) -> dict:
    """How the docs and messages name ``prec``'s types."""
    return dict(s=f"wp.{prec.name}", m33=f"wp.{wp.types.type_repr(prec.mat33)}",
                m66=f"precision.mat66 (6×6 of {prec.name})")


def signature(role: str, prec: Precision) -> str:
    """The signature warpmpm calls ``role`` (``"update"``, ``"stored_energy"``,
    ``"wave_modulus"``) with, in ``prec``'s types."""
    n = _names(prec)
    q = f"q: wp.array2d(dtype={n['s']})"
    return {
        "update": f"update(params, sigma: {n['m33']}, d_eps: {n['m33']}, d_spin: {n['m33']}, dt: {n['s']}, {q}, "
                  f"row: int) -> (sigma_new: {n['m33']}, L: {n['m66']}, dissipation: {n['s']})",
        "stored_energy": f"stored_energy(params, {q}, row: int) -> {n['s']}",
        "wave_modulus": f"wave_modulus(params, sigma: {n['m33']}, {q}, row: int) -> {n['s']}",
    }[role]


@functools.cache
def _update_probe(prec: Precision, update, params_type):
    scalar, mat33, mat66 = prec.scalar, prec.mat33, prec.mat66

    @wp.kernel(**KERNEL_OPTIONS)
    def probe_update(params: params_type, sigma: wp.array(dtype=mat33), dt: wp.array(dtype=scalar),
                     q: wp.array2d(dtype=scalar), sigma_new: wp.array(dtype=mat33), tangent: wp.array(dtype=mat66),
                     dissipation: wp.array(dtype=scalar)):
        row = wp.tid()
        s = sigma[row]
        s1, L, d = update(params, s, s, s, dt[row], q, row)
        sigma_new[row] = s1  # the first returned value: the new stress
        tangent[row] = L  # the second: the tangent stiffness
        dissipation[row] = d  # the third: the dissipated energy

    return probe_update


@functools.cache
def _stored_energy_probe(prec: Precision, stored_energy, params_type):
    scalar = prec.scalar

    @wp.kernel(**KERNEL_OPTIONS)
    def probe_stored_energy(params: params_type, q: wp.array2d(dtype=scalar), out: wp.array(dtype=scalar)):
        row = wp.tid()
        out[row] = stored_energy(params, q, row)  # the returned value: W

    return probe_stored_energy


@functools.cache
def _wave_modulus_probe(prec: Precision, wave_modulus, params_type):
    scalar, mat33 = prec.scalar, prec.mat33

    @wp.kernel(**KERNEL_OPTIONS)
    def probe_wave_modulus(params: params_type, sigma: wp.array(dtype=mat33), q: wp.array2d(dtype=scalar),
                           out: wp.array(dtype=scalar)):
        row = wp.tid()
        out[row] = wave_modulus(params, sigma[row], q, row)  # the returned value: M

    return probe_wave_modulus


_RETURNED = {"sigma_new[row]": "its first returned value (the new stress) is not a {m33}",
             "tangent[row]": "its second returned value (the tangent stiffness L) is not a {m66}",
             "dissipation[row]": "its third returned value (the dissipated energy) is not a {s}",
             "s1, L, d": "it does not return three values (sigma_new, L, dissipation)",
             "out[row]": "it does not return one {s}"}


def _what(message: str, prec: Precision) -> str:
    """What Warp's ``message`` of a failed probe says of the material's function, in words."""
    names = _names(prec)
    places = message.split(";")
    reason = places[-1]
    last = places[-2] if len(places) > 1 else ""
    if "probe_" in last:  # the probe's own line failed: the function's signature or what it returned
        if "Couldn't find function overload" in reason:
            return "it does not take warpmpm's arguments"
        for code, words in _RETURNED.items():
            if code in last.strip().rsplit("\n", 1)[-1]:
                return words.format(**names)
    if "float32" in reason and "float64" in reason:
        return ("it mixes float32 and float64: in a float64 run write number literals as scalar(2.0), with "
                "scalar = precision.scalar, and declare the wp.struct's fields as precision.scalar "
                "(examples/user_material.py)")
    return "it does not compile"


def _defined(func) -> str:
    """`` ('name', file, line N)`` of the Python function behind ``func`` (a ``wp.func`` or
    not), or "" when it has none."""
    py = getattr(func, "func", func)
    code = getattr(py, "__code__", None)
    if code is None:
        return ""
    return f" ({getattr(py, '__name__', '?')!r}, {code.co_filename}, line {code.co_firstlineno})"


def material_fault(mk: MaterialKernel, prec: Precision, device, wave_modulus: bool) -> tuple[str, str, str] | None:
    """(function and where it is defined, what is wrong, Warp's message) for the first of
    ``mk``'s functions that fails to compile alone with warpmpm's argument and return types on
    ``device`` (``wave_modulus``: the hook is used, adaptive Δt); None when every one compiles."""
    params_type = mk.params._cls
    probes = [("update", mk.update, _update_probe)]
    if mk.stored_energy is not None:
        probes.append(("stored_energy", mk.stored_energy, _stored_energy_probe))
    if wave_modulus and mk.wave_modulus is not None:
        probes.append(("wave_modulus", mk.wave_modulus, _wave_modulus_probe))
    for role, func, make in probes:
        if not isinstance(func, wp.Function):
            kind = "a function" if callable(func) else type(func).__name__
            return role + _defined(func), f"it is not a wp.func ({kind})", ""
        try:
            wp.load_module(make(prec, func, params_type).module, device=device)
        except Exception as exc:  # noqa: BLE001 - any failure here is the material's function's
            return role + _defined(func), _what(str(exc), prec), str(exc)
    return None
