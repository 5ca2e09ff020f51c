"""Adversarial probes of every public configuration field: bools, strings, None, NaN, Inf,
negative and zero values, numpy scalars and wrong shapes.

A wrong *type* (a bool or a string where a number is wanted, None where a value is needed)
must raise ``TypeError``; a value of the right type outside the allowed range must raise
``ValueError``; either way the message names the parameter. Every real number type (numpy
scalars, fractions) must be accepted where a number is. Nothing here builds a Simulation:
each probe stops at validation. Complements tests/test_bad_input.py (not repeated here).
"""

import math
import re
from fractions import Fraction

import numpy as np
import pytest

import warpmpm as mpm
from helpers import solver_config
from materials import Hypoelastic, J2Plasticity, Viscoelastic

NAN, INF = math.nan, math.inf

BOX = mpm.Box((1, 1, 1), (3, 3, 3))
HYPO = Hypoelastic(E=1.0, nu=0.2)


def body(**kw):
    args = dict(shape=BOX, material=HYPO, density=1.0)
    args.update(kw)
    return mpm.Body(**args)


def j2(**kw):
    args = dict(E=2.0, nu=0.3, yield_stress=1.0)
    args.update(kw)
    return J2Plasticity(**args)


def visco(**kw):
    args = dict(E=1.0, nu=0.3, weights=[0.2], times=[1.0])
    args.update(kw)
    return Viscoelastic(**args)


def cylinder(**kw):
    args = dict(base=(0, 0, 0), axis=(0, 0, 1), radius=1.0, length=2.0)
    args.update(kw)
    return mpm.Cylinder(**args)


def grid(**kw):
    args = dict(cell_size=1.0, cells=(4, 4, 4))
    args.update(kw)
    return mpm.Grid(**args)


# -- real-valued scalars: the same battery for each -------------------------------------------

#: (id, value, exception) for a parameter that must be a finite real number > 0
POSITIVE = [("bool", True, TypeError), ("str", "1", TypeError), ("None", None, TypeError),
            ("complex", 1 + 1j, TypeError), ("NaN", NAN, ValueError), ("Inf", INF, ValueError),
            ("negative", -1.0, ValueError), ("zero", 0.0, ValueError)]
#: the same for a parameter that may be 0 (or Inf, where noted)
NON_NEGATIVE = [c for c in POSITIVE if c[0] != "zero"]

# (name, make(value), pattern naming the parameter, battery)
SCALARS = [
    ("Hypoelastic.E", lambda v: Hypoelastic(E=v), r"Hypoelastic: Young's modulus E", POSITIVE),
    ("J2Plasticity.E", lambda v: j2(E=v), r"J2Plasticity: Young's modulus E", POSITIVE),
    ("Viscoelastic.E", lambda v: visco(E=v), r"Viscoelastic: Young's modulus E", POSITIVE),
    ("J2Plasticity.isotropic_hardening", lambda v: j2(isotropic_hardening=v), r"isotropic_hardening", NON_NEGATIVE),
    ("J2Plasticity.kinematic_hardening", lambda v: j2(kinematic_hardening=v), r"kinematic_hardening", NON_NEGATIVE),
    ("J2Plasticity.yield_stress", lambda v: j2(yield_stress=v), r"yield_stress",
     [c for c in NON_NEGATIVE if c[0] != "Inf"]),
    ("Body.density", lambda v: body(density=v), r"Body 'body': density", POSITIVE),
    ("Sphere.radius", lambda v: mpm.Sphere((0, 0, 0), v), r"Sphere\.radius", POSITIVE),
    ("Cylinder.radius", lambda v: cylinder(radius=v), r"Cylinder\.radius", POSITIVE),
    ("Cylinder.length", lambda v: cylinder(length=v), r"Cylinder\.length", POSITIVE),
    ("Grid.cell_size", lambda v: grid(cell_size=v), r"Grid\.cell_size", POSITIVE),
]

#: Poisson's ratio: (-1, 0.5)
NU = [("bool", False, TypeError), ("str", "0.3", TypeError), ("None", None, TypeError), ("NaN", NAN, ValueError),
      ("Inf", INF, ValueError), ("0.5", 0.5, ValueError), ("-1", -1.0, ValueError), ("np.bool_", np.bool_(True),
                                                                                        TypeError)]
for _model, _make in (("Hypoelastic", lambda v: Hypoelastic(E=1.0, nu=v)), ("J2Plasticity", lambda v: j2(nu=v)),
                      ("Viscoelastic", lambda v: visco(nu=v))):
    SCALARS.append((f"{_model}.nu", _make, rf"{_model}: Poisson's ratio nu", NU))

CASES = [(f"{name} {vid}", make, value, exc, pattern)
         for name, make, pattern, battery in SCALARS for vid, value, exc in battery]


# -- sequences, shapes and names ------------------------------------------------------------------

CASES += [
    # Prony series
    ("Viscoelastic.weights bool entry", lambda _: visco(weights=[True]), None, TypeError, r"weights"),
    ("Viscoelastic.weights str entry", lambda _: visco(weights=["0.2"]), None, TypeError, r"weights"),
    ("Viscoelastic.weights None", lambda _: visco(weights=None), None, TypeError, r"weights"),
    ("Viscoelastic.weights 2D", lambda _: visco(weights=[[0.2]]), None, ValueError, r"weights must be a 1D"),
    ("Viscoelastic.weights NaN", lambda _: visco(weights=[NAN]), None, ValueError, r"weights\[0\]"),
    ("Viscoelastic.weights negative", lambda _: visco(weights=[-0.1]), None, ValueError, r"weights\[0\]"),
    ("Viscoelastic.times str entry", lambda _: visco(times=["1"]), None, TypeError, r"times"),
    ("Viscoelastic.times bool entry", lambda _: visco(times=[True]), None, TypeError, r"times"),
    ("Viscoelastic.times Inf", lambda _: visco(times=[INF]), None, ValueError, r"times\[0\]"),
    ("Viscoelastic.times NaN", lambda _: visco(times=[NAN]), None, ValueError, r"times\[0\]"),
    ("Viscoelastic.times zero", lambda _: visco(times=[0.0]), None, ValueError, r"times\[0\]"),
    # stress-rate option
    ("Hypoelastic.rate None", lambda _: Hypoelastic(E=1.0, rate=None), None, TypeError, r"rate"),
    ("J2Plasticity.rate int", lambda _: j2(rate=1), None, TypeError, r"rate"),
    ("Viscoelastic.rate capitalised", lambda _: visco(rate="Jaumann"), None, ValueError, r"rate"),
    # Body
    ("Body.ppc bool", lambda _: body(ppc=True), None, TypeError, r"ppc"),
    ("Body.ppc str", lambda _: body(ppc="2"), None, TypeError, r"ppc"),
    ("Body.ppc None", lambda _: body(ppc=None), None, TypeError, r"ppc"),
    ("Body.ppc negative", lambda _: body(ppc=-2), None, ValueError, r"ppc"),
    ("Body.ppc with a zero axis", lambda _: body(ppc=(2, 0, 2)), None, ValueError, r"ppc"),
    ("Body.ppc with a bool axis", lambda _: body(ppc=(2, True, 2)), None, TypeError, r"ppc"),
    ("Body.velocity bool entry", lambda _: body(velocity=(True, 0.0, 0.0)), None, TypeError, r"velocity"),
    ("Body.velocity None", lambda _: body(velocity=None), None, TypeError, r"velocity"),
    ("Body.velocity of 2", lambda _: body(velocity=(1.0, 2.0)), None, ValueError, r"velocity.*shape \(3,\)"),
    ("Body.velocity (1, 3)", lambda _: body(velocity=[[1.0, 2.0, 3.0]]), None, ValueError, r"velocity"),
    ("Body.velocity NaN", lambda _: body(velocity=(0.0, NAN, 0.0)), None, ValueError, r"velocity.*finite"),
    ("Body.stress of booleans", lambda _: body(stress=np.eye(3, dtype=bool)), None, TypeError, r"stress"),
    ("Body.stress (2, 2)", lambda _: body(stress=np.eye(2)), None, ValueError, r"stress.*\(3, 3\)"),
    ("Body.stress str", lambda _: body(stress="none"), None, TypeError, r"stress"),
    ("Body.name int", lambda _: body(name=3), None, TypeError, r"Body\.name"),
    ("Body.name None", lambda _: body(name=None), None, TypeError, r"Body\.name"),
    ("Body.material class", lambda _: body(material=Hypoelastic), None, TypeError, r"material"),
    ("Body.material None", lambda _: body(material=None), None, TypeError, r"material"),
    ("Body.shape None", lambda _: body(shape=None), None, TypeError, r"shape"),
    ("Body.shape tuple", lambda _: body(shape=(0, 0, 0)), None, TypeError, r"shape"),
    # shapes
    ("Box.lo bool entry", lambda _: mpm.Box((True, 0, 0), (1, 1, 1)), None, TypeError, r"Box\.lo"),
    ("Box.lo str", lambda _: mpm.Box("abc", (1, 1, 1)), None, TypeError, r"Box\.lo"),
    ("Box.lo None", lambda _: mpm.Box(None, (1, 1, 1)), None, TypeError, r"Box\.lo"),
    ("Box.hi of 2", lambda _: mpm.Box((0, 0, 0), (1, 1)), None, ValueError, r"Box\.hi.*shape"),
    ("Box.hi of 4", lambda _: mpm.Box((0, 0, 0), (1, 1, 1, 1)), None, ValueError, r"Box\.hi.*shape"),
    ("Box.hi equal to lo", lambda _: mpm.Box((0, 0, 0), (1, 0, 1)), None, ValueError, r"Box\.hi must exceed"),
    ("Box.lo NaN", lambda _: mpm.Box((NAN, 0, 0), (1, 1, 1)), None, ValueError, r"Box\.lo.*finite"),
    ("Sphere.center bool entry", lambda _: mpm.Sphere((0, False, 0), 1.0), None, TypeError, r"Sphere\.center"),
    ("Sphere.center of 2", lambda _: mpm.Sphere((0, 0), 1.0), None, ValueError, r"Sphere\.center"),
    ("Cylinder.axis zero", lambda _: cylinder(axis=(0, 0, 0)), None, ValueError, r"Cylinder\.axis"),
    ("Cylinder.axis bool entry", lambda _: cylinder(axis=(0, 0, True)), None, TypeError, r"Cylinder\.axis"),
    ("Cylinder.base Inf", lambda _: cylinder(base=(0, INF, 0)), None, ValueError, r"Cylinder\.base"),
    ("Points.positions None", lambda _: mpm.Points(None, 1.0), None, TypeError, r"Points\.positions"),
    ("Points.positions flat", lambda _: mpm.Points(np.ones(3), 1.0), None, ValueError, r"Points\.positions"),
    ("Points.volumes negative", lambda _: mpm.Points(np.ones((2, 3)), -1.0), None, ValueError, r"Points\.volumes"),
    ("Points.volumes None", lambda _: mpm.Points(np.ones((2, 3)), None), None, TypeError, r"Points\.volumes"),
    ("Points.volumes bool", lambda _: mpm.Points(np.ones((2, 3)), True), None, TypeError, r"Points\.volumes"),
    ("Points.volumes NaN", lambda _: mpm.Points(np.ones((2, 3)), [1.0, NAN]), None, ValueError, r"Points\.volumes"),
    ("Points.volumes 2D", lambda _: mpm.Points(np.ones((2, 3)), np.ones((2, 1))), None, ValueError,
     r"Points\.volumes"),
    # grid
    ("Grid.cells of 2", lambda _: grid(cells=(4, 4)), None, ValueError, r"Grid\.cells"),
    ("Grid.cells zero", lambda _: grid(cells=(0, 4, 4)), None, ValueError, r"Grid\.cells"),
    ("Grid.cells fractional", lambda _: grid(cells=(4.5, 4, 4)), None, ValueError, r"Grid\.cells"),
    ("Grid.cells bool entry", lambda _: grid(cells=(True, 4, 4)), None, ValueError, r"Grid\.cells"),
    ("Grid.cells None", lambda _: grid(cells=None), None, TypeError, r"Grid\.cells"),
    ("Grid.cells str", lambda _: grid(cells="444"), None, TypeError, r"Grid\.cells"),
    ("Grid.origin of 2", lambda _: grid(origin=(0, 0)), None, ValueError, r"Grid\.origin"),
    ("Grid.origin None", lambda _: grid(origin=None), None, ValueError, r"Grid\.origin"),
    ("Grid.boundaries None", lambda _: grid(boundaries=None), None, TypeError, r"Grid\.boundaries"),
    ("Grid.boundaries face None", lambda _: grid(boundaries={"x-": None}), None, TypeError, r"face 'x-'"),
    ("Grid.boundaries unknown kind", lambda _: grid(boundaries={"x-": "sticky"}), None, ValueError,
     r"boundary kind 'sticky'"),
    ("BoundaryCondition.kind None", lambda _: mpm.BoundaryCondition(None), None, TypeError,
     r"BoundaryCondition\.kind"),
    ("BoundaryCondition.velocity bool", lambda _: mpm.BoundaryCondition("fixed", True), None, TypeError,
     r"boundary velocity"),
    ("BoundaryCondition.velocity str", lambda _: mpm.BoundaryCondition("fixed", "1"), None, TypeError,
     r"boundary velocity"),
    ("BoundaryCondition.velocity of 2", lambda _: mpm.BoundaryCondition("fixed", (1.0, 2.0)), None, ValueError,
     r"boundary velocity"),
    ("BoundaryCondition.velocity Inf", lambda _: mpm.BoundaryCondition("roller", INF), None, ValueError,
     r"boundary velocity.*finite"),
    ("BoundaryCondition.velocity on a free face", lambda _: mpm.BoundaryCondition("free", 1.0), None, ValueError,
     r"free face prescribes no velocity"),
]


@pytest.mark.parametrize("make, value, exc, pattern", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_parameter_is_refused_naming_it(make, value, exc, pattern):
    with pytest.raises((TypeError, ValueError)) as err:
        make(value)
    assert err.type is exc, f"{err.type.__name__} instead of {exc.__name__}: {err.value}"
    assert re.search(pattern, str(err.value)), f"the message does not name the parameter: {err.value}"


# -- SolverConfig: each field ------------------------------------------------------------------

SOLVER_CASES = [
    ("scheme", 3, ValueError, r"scheme"), ("scheme", "RK4", ValueError, r"scheme"), ("scheme", ["USL"], ValueError, r"scheme"),
    ("dt", True, TypeError, r"(Solver|Physics|Run|Perf)Config\.dt"), ("dt", "0.1", TypeError, r"(Solver|Physics|Run|Perf)Config\.dt"),
    ("dt", -1.0, ValueError, r"(Solver|Physics|Run|Perf)Config\.dt"), ("dt", 1 + 1j, TypeError, r"(Solver|Physics|Run|Perf)Config\.dt"),
    ("cfl", True, TypeError, r"(Solver|Physics|Run|Perf)Config\.cfl"), ("cfl", None, TypeError, r"(Solver|Physics|Run|Perf)Config\.cfl"),
    ("cfl", 0.0, ValueError, r"(Solver|Physics|Run|Perf)Config\.cfl"), ("cfl", 1.5, ValueError, r"(Solver|Physics|Run|Perf)Config\.cfl"),
    ("cfl", INF, ValueError, r"(Solver|Physics|Run|Perf)Config\.cfl"),
    ("precision", None, ValueError, r"precision"), ("precision", "float16", ValueError, r"precision"),
    ("device", 0, TypeError, r"(Solver|Physics|Run|Perf)Config\.device"),
    ("energy", 1, TypeError, r"(Solver|Physics|Run|Perf)Config\.energy"), ("energy", None, TypeError, r"(Solver|Physics|Run|Perf)Config\.energy"),
    ("update_volume", "yes", TypeError, r"(Solver|Physics|Run|Perf)Config\.update_volume"),
    ("cuda_graph", 0, TypeError, r"(Solver|Physics|Run|Perf)Config\.cuda_graph"),
    ("adaptive_dt", "False", TypeError, r"(Solver|Physics|Run|Perf)Config\.adaptive_dt"),
    ("fuse", None, TypeError, r"(Solver|Physics|Run|Perf)Config\.fuse"),
    ("particle_error", 1, TypeError, r"(Solver|Physics|Run|Perf)Config\.particle_error"),
    ("packed_grid", "on", TypeError, r"(Solver|Physics|Run|Perf)Config\.packed_grid"),
    ("gravity", (True, 0, 0), TypeError, r"(Solver|Physics|Run|Perf)Config\.gravity"),
    ("gravity", None, TypeError, r"(Solver|Physics|Run|Perf)Config\.gravity"),
    ("gravity", (0, 0), ValueError, r"(Solver|Physics|Run|Perf)Config\.gravity"),
    ("gravity", (0, 0, INF), ValueError, r"(Solver|Physics|Run|Perf)Config\.gravity"),
    ("shape_function", None, ValueError, r"shape_function"), ("shape_function", "Cubic", ValueError,
                                                              r"shape_function"),
    ("transfer", None, ValueError, r"transfer"), ("transfer", "MPM", ValueError, r"transfer"),
    ("flip_fraction", NAN, ValueError, r"flip_fraction"), ("flip_fraction", 1.5, ValueError, r"flip_fraction"),
    ("flip_fraction", -0.1, ValueError, r"flip_fraction"),
    ("mass_tolerance", True, TypeError, r"(Solver|Physics|Run|Perf)Config\.mass_tolerance"),
    ("mass_tolerance", -0.1, ValueError, r"(Solver|Physics|Run|Perf)Config\.mass_tolerance"),
    ("mass_tolerance", 1.0, ValueError, r"(Solver|Physics|Run|Perf)Config\.mass_tolerance"),
    ("ledger_chunk", 0, ValueError, r"(Solver|Physics|Run|Perf)Config\.ledger_chunk"),
    ("ledger_chunk", 10.0, TypeError, r"(Solver|Physics|Run|Perf)Config\.ledger_chunk"),
    ("ledger_chunk", True, TypeError, r"(Solver|Physics|Run|Perf)Config\.ledger_chunk"),
    ("ledger_buckets", 0, ValueError, r"(Solver|Physics|Run|Perf)Config\.ledger_buckets"),
    ("ledger_buckets", "4", TypeError, r"(Solver|Physics|Run|Perf)Config\.ledger_buckets"),
    ("out_of_grid", None, ValueError, r"(Solver|Physics|Run|Perf)Config\.out_of_grid"),
    ("out_of_grid", "clamp", ValueError, r"(Solver|Physics|Run|Perf)Config\.out_of_grid"),
    ("check_interval", 0, ValueError, r"(Solver|Physics|Run|Perf)Config\.check_interval"),
    ("check_interval", None, TypeError, r"(Solver|Physics|Run|Perf)Config\.check_interval"),
    ("sort_interval", -1, ValueError, r"(Solver|Physics|Run|Perf)Config\.sort_interval"),
    ("sort_interval", 2.0, TypeError, r"(Solver|Physics|Run|Perf)Config\.sort_interval"),
    ("strain_increment_limit", 0.0, ValueError, r"(Solver|Physics|Run|Perf)Config\.strain_increment_limit"),
    ("strain_increment_limit", "0.5", TypeError, r"(Solver|Physics|Run|Perf)Config\.strain_increment_limit"),
    ("strain_increment_limit", NAN, ValueError, r"(Solver|Physics|Run|Perf)Config\.strain_increment_limit"),
    ("last_good", 3, TypeError, r"(Solver|Physics|Run|Perf)Config\.last_good"),
    ("scatter", "tiles", ValueError, r"(Solver|Physics|Run|Perf)Config\.scatter"),
    ("block_dim", 16, TypeError, r"block_dim.*removed"),
    ("block_dim", 128.0, TypeError, r"block_dim.*removed"),
    ("scatter", "block", ValueError, r"block scatter was removed"),
]

#: the FLIP fraction is a real number: bools, numeric strings and complex numbers are refused
SOLVER_GAPS = [
    ("flip_fraction", True, TypeError, r"(Solver|Physics|Run|Perf)Config\.flip_fraction"),
    ("flip_fraction", "0.5", TypeError, r"(Solver|Physics|Run|Perf)Config\.flip_fraction"),
    ("flip_fraction", 1 + 1j, TypeError, r"(Solver|Physics|Run|Perf)Config\.flip_fraction"),
]


@pytest.mark.parametrize("field, value, exc, pattern", SOLVER_CASES,
                         ids=[f"{c[0]}={c[1]!r}" for c in SOLVER_CASES])
def test_solver_config_field_refused_naming_it(field, value, exc, pattern):
    with pytest.raises((TypeError, ValueError)) as err:
        solver_config(**{field: value})
    assert err.type is exc, f"{err.type.__name__} instead of {exc.__name__}: {err.value}"
    assert re.search(pattern, str(err.value)), f"the message does not name the parameter: {err.value}"


@pytest.mark.parametrize("field, value, exc, pattern", SOLVER_GAPS, ids=[f"{c[0]}={c[1]!r}" for c in SOLVER_GAPS])
def test_flip_fraction_must_be_a_real_number(field, value, exc, pattern):
    with pytest.raises((TypeError, ValueError)) as err:
        solver_config(**{field: value})
    assert err.type is exc and re.search(pattern, str(err.value))


# -- acceptance: every real number type ----------------------------------------------------------

REALS = [np.float32(2.0), np.float64(2.0), np.int64(2), np.int32(2), np.uint8(2), Fraction(2, 1), 2]


@pytest.mark.parametrize("value", REALS, ids=[type(v).__name__ for v in REALS])
def test_every_real_number_type_is_a_material_parameter(value):
    m = Hypoelastic(E=value, nu=value / 10)
    assert type(m.E) is float and m.E == 2.0 and m.nu == pytest.approx(0.2)
    assert type(m.lame[0]) is float  # no float32 / integer arithmetic behind the kernel parameters
    p = j2(E=value, yield_stress=value, isotropic_hardening=value, kinematic_hardening=value)
    assert all(type(getattr(p, k)) is float for k in ("E", "yield_stress", "isotropic_hardening"))
    v = visco(E=value, weights=[value / 10], times=[value])
    assert v.weights == (0.2,) or v.weights == pytest.approx((0.2,))


@pytest.mark.parametrize("value", REALS, ids=[type(v).__name__ for v in REALS])
def test_every_real_number_type_is_a_length_or_density(value):
    assert mpm.Sphere((0, 0, 0), value).radius == 2
    assert grid(cell_size=value).cell_size == 2.0
    assert body(density=value).density == 2


def test_numpy_integers_are_counts():
    assert grid(cells=(np.int64(4), np.int32(4), np.uint16(4))).cells == (4, 4, 4)
    assert body(ppc=np.int64(3)).ppc == 3
    cfg = mpm.SolverConfig(run=mpm.RunConfig(check_interval=np.int64(10), ledger_chunk=np.int32(64)))
    assert cfg.check_interval == 10


def test_float32_arrays_are_coordinates():
    b = mpm.Box(np.zeros(3, np.float32), np.ones(3, np.float32))
    assert np.all(b.bounds()[1] == 1.0)
    p = mpm.Points(np.ones((2, 3), np.float32), np.float32(0.5))
    assert p.volumes.dtype == np.float64 and np.all(p.volumes == 0.5)


def test_infinite_yield_stress_means_no_yield():
    assert j2(yield_stress=INF).yield_stress == INF


def test_probe_count():
    assert len(CASES) + len(SOLVER_CASES) + len(SOLVER_GAPS) >= 150
