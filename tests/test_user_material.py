"""A user-defined material (examples/user_material.py, outside warpmpm/ and materials/) runs in
a simulation: its Kelvin-Voigt bar decays at the analytic rate γ = η_L β²/(2ρ)."""

import functools
import importlib.util
import pathlib
import re
from dataclasses import dataclass

import pytest
import warp as wp

import warpmpm as mpm

EXAMPLE = pathlib.Path(__file__).resolve().parents[1] / "examples" / "user_material.py"


def load_example():
    spec = importlib.util.spec_from_file_location("user_material_example", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_user_material_bar_decays_at_kelvin_voigt_rate(device):
    ex = load_example()
    r = ex.main(["--periods", "2", "--device", device])
    assert r["tangent_error"] < 1e-6
    assert abs(r["gamma_measured"] / r["gamma_exact"] - 1) < 5e-3, r
    assert r["dissipation_min"] >= 0
    assert r["dissipated"] > 0.3 * r["energy_initial"]
    assert abs(r["cum_error"]) < 1e-2 * r["dissipated"]


def test_user_material_checks_its_parameters():
    ex = load_example()
    with pytest.raises(ValueError, match="eta must be >= 0"):
        ex.KelvinVoigt(E=1.0, eta=-1.0)
    with pytest.raises(ValueError, match="stability limit"):
        ex.run_bar(eta=100.0, device="cpu")


# -- a user material whose parameters nobody validated ------------------------------------------


@functools.cache
def _linear(precision):
    scalar, mat33, mat66 = precision.scalar, precision.mat33, precision.mat66

    @wp.struct
    class LinearParams:
        E: scalar

    @wp.func
    def linear_update(p: LinearParams, sigma: mat33, deps: mat33, dspin: mat33, dt: scalar,
                      q: wp.array2d(dtype=scalar), row: int):
        return sigma + p.E * deps, mat66(), scalar(0.0)

    return LinearParams, linear_update


@dataclass(frozen=True)
class Unchecked(mpm.Material):
    """A dataclass material with no __post_init__: nothing checks E."""

    E: float
    scale: int = 1

    def wave_speed(self, density):
        return 10.0

    def kernel(self, precision):
        params_type, update = _linear(precision)
        p = params_type()
        p.E = precision.scalar(self.E)
        return mpm.MaterialKernel(p, update)


class Loose(mpm.Material):
    """A plain-class material that hands its parameters to the struct as given, or returns the
    struct type instead of an instance, or reads a parameter it lacks."""

    def __init__(self, E, mistake="none"):
        self.E, self.mistake = E, mistake

    def wave_speed(self, density):
        return 10.0

    def kernel(self, precision):
        params_type, update = _linear(precision)
        p = params_type()
        if self.mistake == "class":
            return mpm.MaterialKernel(params_type, update)
        if self.mistake == "undeclared":
            p.nu = precision.scalar(0.3)
        p.E = self.nu if self.mistake == "missing" else self.E
        return mpm.MaterialKernel(p, update)


def _sim(material, energy=False, **physics):
    grid = mpm.Grid(cell_size=0.5, cells=(4, 4, 4))
    body = mpm.Body(mpm.Box((0.5, 0.5, 0.5), (1.5, 1.5, 1.5)), material, density=1.0, name="block")
    return mpm.Simulation(grid, [body], mpm.SolverConfig(device="cpu", physics=mpm.PhysicsConfig(**physics),
                                                         run=mpm.RunConfig(energy=energy)))


@pytest.mark.parametrize("kwargs,name,got", [({"E": "100"}, "E", "'100' (str)"), ({"E": None}, "E", "None (NoneType)"),
                                             ({"E": 1.0, "scale": 2.5}, "scale", "2.5 (float)")])
def test_a_wrongly_typed_dataclass_parameter_is_named_at_set_up(kwargs, name, got):
    wanted = "an integer" if name == "scale" else "a real number"
    declared = "scale: int" if name == "scale" else "E: float"
    with pytest.raises(TypeError, match=rf"Unchecked parameter '{name}' of body 'block' must be {wanted} \(the field is "
                                        rf"declared {declared}\), got {re.escape(got)}"):
        _sim(Unchecked(**kwargs))
    _sim(Unchecked(E=100, scale=3)).run(1)  # an int is a real number


def test_a_value_the_parameter_struct_refuses_is_named_at_set_up():
    with pytest.raises(TypeError, match=r"Loose.kernel\(\w+\) of body 'block' set parameter 'E' of its LinearParams to "
                                        r"'abc' \(str\), which that float\d\d field cannot hold") as err:
        _sim(Loose("abc"))
    assert "warpmpm.checks.real" in str(err.value)  # how to refuse it where the material is made
    with pytest.raises(TypeError, match=r"Loose.kernel\(\w+\) of body 'block' returned params .* \(Struct\): they must "
                                        r"be an instance of a wp.struct"):
        _sim(Loose(1.0, mistake="class"))
    with pytest.raises(TypeError, match=r"Loose.kernel\(\w+\) of body 'block' reads parameter 'nu', which Loose does "
                                        r"not have"):
        _sim(Loose(1.0, mistake="missing"))
    with pytest.raises(TypeError, match=r"Loose.kernel\(\w+\) of body 'block' sets parameter 'nu', which its "
                                        r"LinearParams does not declare"):
        _sim(Loose(1.0, mistake="undeclared"))
    _sim(Loose(1.0)).run(1)


@functools.cache
def _broken(precision, mistake):
    """(params struct, update, wave_modulus) of a material with one ``mistake``."""
    scalar, mat33, mat66 = precision.scalar, precision.mat33, precision.mat66

    @wp.struct
    class BrokenParams:
        E: scalar

    @wp.func
    def broken_modulus(p: BrokenParams, sigma: mat33, q: wp.array2d(dtype=scalar), row: int):
        return p.E

    if mistake == "field":
        @wp.func
        def broken_update(p: BrokenParams, sigma: mat33, deps: mat33, dspin: mat33, dt: scalar,
                          q: wp.array2d(dtype=scalar), row: int):
            return sigma + p.Young * deps, mat66(), scalar(0.0)  # no such field
    elif mistake == "signature":
        @wp.func
        def broken_update(p: BrokenParams, sigma: mat33, deps: mat33, dt: scalar,  # no spin argument
                          q: wp.array2d(dtype=scalar), row: int):
            return sigma + p.E * deps, mat66(), scalar(0.0)
    elif mistake == "literal":
        @wp.func
        def broken_update(p: BrokenParams, sigma: mat33, deps: mat33, dspin: mat33, dt: scalar,
                          q: wp.array2d(dtype=scalar), row: int):
            return sigma + 2.0 * p.E * deps, mat66(), scalar(0.0)  # a Python literal: float32 in a float64 run
    elif mistake == "no tangent":
        @wp.func
        def broken_update(p: BrokenParams, sigma: mat33, deps: mat33, dspin: mat33, dt: scalar,
                          q: wp.array2d(dtype=scalar), row: int):
            return sigma + p.E * deps, scalar(0.0)
    elif mistake == "order":
        @wp.func
        def broken_update(p: BrokenParams, sigma: mat33, deps: mat33, dspin: mat33, dt: scalar,
                          q: wp.array2d(dtype=scalar), row: int):
            return mat66(), sigma + p.E * deps, scalar(0.0)
    elif mistake == "tangent mat33":
        @wp.func
        def broken_update(p: BrokenParams, sigma: mat33, deps: mat33, dspin: mat33, dt: scalar,
                          q: wp.array2d(dtype=scalar), row: int):
            return sigma + p.E * deps, mat33(), scalar(0.0)
    else:
        @wp.func
        def broken_update(p: BrokenParams, sigma: mat33, deps: mat33, dspin: mat33, dt: scalar,
                          q: wp.array2d(dtype=scalar), row: int):
            return sigma + p.E * deps, mat66(), scalar(0.0)

    if mistake == "modulus signature":
        @wp.func  # a name of its own: a wp.func of the same name in one scope would be an overload
        def modulus_without_stress(p: BrokenParams, q: wp.array2d(dtype=scalar), row: int):
            return p.E

        broken_modulus = modulus_without_stress
    if mistake == "modulus lambda":
        broken_modulus = lambda p, sigma, q, row: p.E  # noqa: E731 - the mistake: not a wp.func

    return BrokenParams, broken_update, broken_modulus


@dataclass(frozen=True)
class Broken(mpm.Material):
    """A material whose update (or wave modulus) does not compile in warpmpm's kernels."""

    mistake: str

    def wave_speed(self, density):
        return 10.0

    def kernel(self, precision):
        params_type, update, modulus = _broken(precision, self.mistake)
        p = params_type()
        p.E = precision.scalar(1.0)
        return mpm.MaterialKernel(p, update, wave_modulus=modulus)


@pytest.mark.parametrize("mistake, precision, says", [
    ("field", "float32", r"update \('broken_update', .*test_user_material.py, line \d+\) does not compile in "
                         r"warpmpm's kernels: it does not compile \(Error, `Young` is not an attribute of 'p'"),
    ("signature", "float32", r"update \(.*\) does not compile in warpmpm's kernels: it does not take warpmpm's arguments \(Couldn't find "
                             r"function overload"),
    ("literal", "float64", r"update \(.*\) does not compile in warpmpm's kernels: it mixes float32 and float64: in a float64 "
                           r"run write number literals as scalar\(2.0\)"),
    ("no tangent", "float32", r"update \(.*\) does not compile in warpmpm's kernels: it does not return three values"),
    ("order", "float32", r"update \(.*\) does not compile in warpmpm's kernels: its first returned value \(the new stress\) "
                         r"is not a wp.mat33f"),
    ("tangent mat33", "float64", r"update \(.*\) does not compile in warpmpm's kernels: its second returned value \(the "
                                 r"tangent stiffness L\) is not a precision.mat66 \(6×6 of float64\)"),
    ("modulus signature", "float32", r"wave_modulus \('modulus_without_stress', .*\) does not compile in warpmpm's "
                                     r"kernels: it does not take warpmpm's arguments"),
    ("modulus lambda", "float32", r"wave_modulus \('<lambda>', .*\) does not compile in warpmpm's kernels: it is "
                                  r"not a wp.func \(a function\)")])
def test_a_material_function_that_does_not_compile_names_the_material_at_set_up(mistake, precision, says):
    """Each mistake stops the set-up with the material, body and function named, what is wrong
    and the signature warpmpm calls, not a traceback of warpmpm's kernels alone."""
    role = "wave_modulus" if mistake.startswith("modulus") else "update"
    calls = {"update": r"update\(params, sigma: wp.mat33\w, d_eps: wp.mat33\w, d_spin: wp.mat33\w, dt: wp.float\d\d",
             "wave_modulus": r"wave_modulus\(params, sigma: wp.mat33\w, q: wp.array2d\(dtype=wp.float\d\d\), "
                             r"row: int\) -> wp.float\d\d"}[role]
    with pytest.raises(TypeError, match=rf"(?s)Broken of body 'block': its {says}.*warpmpm calls {calls}"):
        _sim(Broken(mistake), precision=precision, adaptive_dt=True, energy=True)  # the ledger reads L


def test_a_hook_the_run_does_not_call_is_not_compiled():
    """The wave modulus serves adaptive Δt only: a fixed-Δt run neither builds nor checks it."""
    _sim(Broken("modulus signature"), adaptive_dt=False).run(1)


@pytest.mark.parametrize("value", [200, 200.0, "np.float32", "np.0d", "wp.float32", "decimal"])
def test_real_numbers_of_other_types_pass_the_parameter_check(value):
    import decimal

    import numpy as np

    from warpmpm.material import check_parameters

    value = {"np.float32": np.float32(200.0), "np.0d": np.array(200.0), "wp.float32": wp.float32(200.0),
             "decimal": decimal.Decimal("200")}.get(value, value)
    check_parameters(Unchecked(E=value), "block")  # no TypeError
    with pytest.raises(TypeError, match="must be a real number"):
        check_parameters(Unchecked(E=np.array([200.0])), "block")


@pytest.mark.parametrize("names", [("damage",), ("damage", "kappa", "extra"), "damage", ("damage", 2)])
def test_internal_names_that_do_not_name_each_internal_variable_are_refused_with_the_body(names):
    """Frames and ``--field internal:NAME`` read a variable by its name: a list that names
    fewer, more, or not by strings is refused when the Body is made, not when a frame is written."""
    @dataclass(frozen=True)
    class Named(Unchecked):
        n_internal = 2
        internal_names = names

    with pytest.raises(ValueError, match=r"Named.internal_names of body 'block' must be 2 strings, one for each of "
                                         r"its n_internal = 2 internal variables, got"):
        mpm.Body(mpm.Box((0.5, 0.5, 0.5), (1.5, 1.5, 1.5)), Named(E=1.0), density=1.0, name="block")
    Named.internal_names = ("damage", "kappa")
    mpm.Body(mpm.Box((0.5, 0.5, 0.5), (1.5, 1.5, 1.5)), Named(E=1.0), density=1.0, name="block")
