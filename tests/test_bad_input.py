"""Bad input raises an exception of a clear type whose message names the offending parameter
and says what is allowed. Complements tests/test_errors.py (not repeated here).

Each case gives the exception type and two patterns the message must contain: the
parameter's name and what is allowed.
"""

import math
import os

import numpy as np
import pytest
import warp as wp

import warpmpm as mpm
from helpers import solver_config
from materials import Hypoelastic
from warpmpm.report import prepare_output_folder

NAN, INF = math.nan, math.inf


def grid(**kw):
    args = dict(cell_size=1.0, cells=(4, 4, 4))
    args.update(kw)
    return mpm.Grid(**args)


def body(**kw):
    args = dict(shape=mpm.Box((1, 1, 1), (3, 3, 3)), material=Hypoelastic(E=1.0, nu=0.2), density=1.0)
    args.update(kw)
    return mpm.Body(**args)


def simulation(bodies=None, g=None, **cfg):
    cfg.setdefault("device", "cpu")
    return mpm.Simulation(g if g is not None else grid(), bodies if bodies is not None else [body()],
                          solver_config(**cfg))


def points(x, vol=1.0):
    return mpm.Points(np.asarray(x), vol)


# (id, callable, exception type, pattern naming the parameter, pattern saying what is allowed)
CASES = [
    # -- non-positive values ------------------------------------------------------------
    ("density negative", lambda: body(density=-2.0), ValueError, r"density", r"> 0"),
    ("E zero", lambda: Hypoelastic(E=0.0), ValueError, r"modulus E", r"> 0"),
    ("cell_size negative", lambda: grid(cell_size=-0.5), ValueError, r"Grid\.cell_size", r"positive"),
    ("dt zero", lambda: mpm.SolverConfig(physics=mpm.PhysicsConfig(dt=0.0)), ValueError, r"PhysicsConfig\.dt",
     r"positive time step or None"),
    ("steps negative", lambda: simulation().run(-1), ValueError, r"steps", r"integer >= 0"),
    ("steps fractional", lambda: simulation().run(2.5), ValueError, r"steps", r"integer >= 0"),
    ("volume zero", lambda: points([[1.0, 1.0, 1.0]], 0.0), ValueError, r"Points\.volumes", r"> 0"),
    ("ppc zero", lambda: body(ppc=0), ValueError, r"ppc", r">= 1"),
    ("nu at -1", lambda: Hypoelastic(E=1.0, nu=-1.0), ValueError, r"Poisson's ratio nu", r"\(-1, 0\.5\)"),
    ("nu above 0.5", lambda: Hypoelastic(E=1.0, nu=0.7), ValueError, r"Poisson's ratio nu", r"\(-1, 0\.5\)"),
    # -- particles and the grid -------------------------------------------------------------
    ("points below the origin", lambda: simulation([body(shape=points([[-0.5, 1.0, 1.0], [1.0, 1.0, 1.0]]))]),
     ValueError, r"1 of 2 particles lie outside the grid", r"enlarge Grid\.cells or move the body"),
    ("particle on the upper face", lambda: simulation([body(shape=points([[4.0, 1.0, 1.0]]))]),
     ValueError, r"outside the grid \[\[0\.0, 0\.0, 0\.0\], \[4\.0, 4\.0, 4\.0\]\)", r"enlarge Grid\.cells"),
    ("grid too small for the body", lambda: simulation([body(shape=mpm.Box((0, 0, 0), (6, 2, 2)))]),
     ValueError, r"outside the grid", r"enlarge Grid\.cells"),
    ("empty Points", lambda: points(np.zeros((0, 3))), ValueError, r"Points\.positions is empty", r"n >= 1"),
    ("shape holding no particle", lambda: simulation([body(shape=mpm.Sphere((2.1, 2.1, 2.1), 0.05), ppc=1)]),
     ValueError, r"holds no particle", r"make the shape larger, or raise ppc"),
    ("grid beyond a 32-bit node index", lambda: simulation(g=grid(cells=(1300, 1300, 1300))), ValueError,
     r"2,202,\d+,\d+ nodes", r"fewer cells"),
    ("no bodies", lambda: mpm.Simulation(grid(), [], mpm.SolverConfig(device="cpu")), ValueError,
     r"Body", r"at least one"),
    # -- array lengths and dtypes ---------------------------------------------------------
    ("volumes of another length", lambda: points(np.ones((4, 3)), np.ones(3)), ValueError, r"Points\.volumes",
     r"one number or one per particle, shape \(4,\)"),
    ("positions (n, 2)", lambda: points(np.ones((4, 2))), ValueError, r"Points\.positions", r"shape \(n, 3\)"),
    ("positions as strings", lambda: points([["1", "2", "3"]]), TypeError, r"Points\.positions", r"real numbers"),
    ("positions complex", lambda: points(np.ones((2, 3)) * (1 + 1j)), TypeError, r"Points\.positions",
     r"real numbers, got complex"),
    ("positions boolean", lambda: points(np.ones((2, 3), dtype=bool)), TypeError, r"Points\.positions",
     r"real numbers, got booleans"),
    ("volumes complex", lambda: points(np.ones((2, 3)), np.ones(2) * 1j), TypeError, r"Points\.volumes",
     r"real numbers"),
    ("velocity field of wrong shape", lambda: simulation([body(velocity=lambda x: x[:, :2])]), ValueError,
     r"velocity\(x\)", r"shape \(64, 3\)"),
    ("velocity as a string", lambda: body(velocity="fast"), TypeError, r"velocity", r"3-vector, or a function"),
    ("velocity field returning None", lambda: simulation([body(velocity=lambda x: None)]), TypeError,
     r"velocity\(x\)", r"real numbers"),
    ("stress of wrong shape", lambda: body(stress=np.ones(3)), ValueError, r"stress", r"shape \(3, 3\)"),
    ("stress not symmetric", lambda: body(stress=np.triu(np.ones((3, 3)))), ValueError, r"initial stress",
     r"symmetric"),
    ("stress field not symmetric", lambda: simulation([body(stress=lambda x: np.tile(np.triu(np.ones((3, 3))),
                                                                                      (len(x), 1, 1)))]),
     ValueError, r"initial stress", r"symmetric, particle 0"),
    ("density as a string", lambda: body(density="1000"), TypeError, r"density", r"real number"),
    ("E complex", lambda: Hypoelastic(E=1e3 + 1j), TypeError, r"modulus E", r"real number"),
    ("nu as a string", lambda: Hypoelastic(E=1.0, nu="0.3"), TypeError, r"Poisson's ratio nu", r"real number"),
    ("cell_size as a string", lambda: grid(cell_size="0.5"), TypeError, r"Grid\.cell_size", r"real number"),
    ("cells as one int", lambda: grid(cells=4), TypeError, r"Grid\.cells", r"three integers >= 1"),
    ("ppc of two entries", lambda: body(ppc=(2, 2)), ValueError, r"ppc", r"one integer or three"),
    ("ppc fractional", lambda: body(ppc=1.5), TypeError, r"ppc", r"integer >= 1"),
    ("sphere radius as a string", lambda: mpm.Sphere((0, 0, 0), "1"), TypeError, r"Sphere\.radius",
     r"real number"),
    # -- NaN and Inf in any input ------------------------------------------------------------
    ("positions NaN", lambda: points([[1.0, NAN, 1.0]]), ValueError, r"Points\.positions", r"finite"),
    ("volumes Inf", lambda: points([[1.0, 1.0, 1.0], [2, 2, 2]], [1.0, INF]), ValueError, r"Points\.volumes",
     r"finite.*index 1"),
    ("velocity field NaN", lambda: simulation([body(velocity=lambda x: np.where(x > 2, NAN, 0.0))]), ValueError,
     r"velocity\(x\)", r"finite"),
    ("velocity Inf", lambda: body(velocity=(INF, 0.0, 0.0)), ValueError, r"velocity", r"finite"),
    ("stress field Inf", lambda: simulation([body(stress=lambda x: np.full((len(x), 3, 3), INF))]), ValueError,
     r"stress\(x\)", r"finite"),
    ("stress NaN", lambda: body(stress=np.full((3, 3), NAN)), ValueError, r"stress", r"finite"),
    ("E NaN", lambda: Hypoelastic(E=NAN), ValueError, r"modulus E", r"> 0"),
    ("E Inf", lambda: Hypoelastic(E=INF), ValueError, r"modulus E", r"> 0"),
    ("nu NaN", lambda: Hypoelastic(E=1.0, nu=NAN), ValueError, r"Poisson's ratio nu", r"\(-1, 0\.5\)"),
    ("density NaN", lambda: body(density=NAN), ValueError, r"density", r"> 0"),
    ("density Inf", lambda: body(density=INF), ValueError, r"density", r"finite"),
    ("dt NaN", lambda: mpm.SolverConfig(physics=mpm.PhysicsConfig(dt=NAN)), ValueError, r"PhysicsConfig\.dt",
     r"positive time step"),
    ("dt Inf", lambda: mpm.SolverConfig(physics=mpm.PhysicsConfig(dt=INF)), ValueError, r"PhysicsConfig\.dt",
     r"positive time step"),
    ("gravity NaN", lambda: mpm.SolverConfig(physics=mpm.PhysicsConfig(gravity=(0.0, 0.0, NAN))), ValueError,
     r"PhysicsConfig\.gravity", r"three finite numbers"),
    ("cfl NaN", lambda: mpm.SolverConfig(physics=mpm.PhysicsConfig(cfl=NAN)), ValueError, r"PhysicsConfig\.cfl",
     r"\(0, 1\]"),
    ("mass_tolerance NaN", lambda: mpm.SolverConfig(physics=mpm.PhysicsConfig(mass_tolerance=NAN)), ValueError,
     r"PhysicsConfig\.mass_tolerance", r"\[0, 1\)"),
    ("origin Inf", lambda: grid(origin=(0.0, INF, 0.0)), ValueError, r"Grid\.origin", r"three finite numbers"),
    ("cell_size NaN", lambda: grid(cell_size=NAN), ValueError, r"Grid\.cell_size", r"positive length"),
    ("boundary velocity NaN", lambda: mpm.BoundaryCondition("fixed", (0.0, NAN, 0.0)), ValueError,
     r"boundary velocity", r"finite"),
    ("sphere centre NaN", lambda: mpm.Sphere((NAN, 0, 0), 1.0), ValueError, r"Sphere\.center", r"finite"),
    ("box corner Inf", lambda: mpm.Box((0, 0, 0), (1, INF, 1)), ValueError, r"Box\.hi", r"finite"),
    ("cylinder radius Inf", lambda: mpm.Cylinder((0, 0, 0), (0, 0, 1), INF, 1.0), ValueError,
     r"Cylinder\.radius", r"finite number > 0"),
    # -- unknown names ---------------------------------------------------------------------
    ("scheme of another type", lambda: mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=None)), ValueError,
     r"unknown scheme None", r"USF, USL, MUSL"),
    ("stress rate unknown", lambda: Hypoelastic(E=1.0, rate="truesdell"), ValueError, r"rate",
     r"'none' or 'jaumann'"),
    ("material by name", lambda: body(material="steel"), TypeError, r"material must be a warpmpm\.Material",
     r"materials\.Hypoelastic"),
    ("shape by name", lambda: body(shape="box"), TypeError, r"shape", r"Box, Sphere, Cylinder or Points"),
    ("shape function unknown", lambda: simulation(shape_function="cubic"), ValueError,
     r"shape function 'cubic' \(PhysicsConfig\.shape_function\)", r"\['linear', 'ugimp', 'quadratic'\]"),
    ("precision of another type", lambda: mpm.get_precision(["float64"]), ValueError, r"unknown precision",
     r"'float32'.*'float64'"),
    ("boundary kind of another type", lambda: mpm.BoundaryCondition(kind=1), TypeError, r"BoundaryCondition\.kind",
     r"'fixed', 'roller', 'free' or 'periodic'"),
    # -- boundary conditions -----------------------------------------------------------------
    ("face without a sign", lambda: grid(boundaries={"x": "fixed"}), ValueError, r"unknown grid face 'x'",
     r"x-, x\+, y-, y\+, z-, z\+"),
    ("face in capitals", lambda: grid(boundaries={"X-": "fixed"}), ValueError, r"unknown grid face 'X-'",
     r"x-, x\+"),
    ("boundaries as a list", lambda: grid(boundaries=["x-"]), TypeError, r"Grid\.boundaries", r"map faces"),
    ("boundary of another type", lambda: grid(boundaries={"x-": 3}), TypeError, r"face 'x-'",
     r"BoundaryCondition or a kind string"),
    ("periodic face without its partner", lambda: grid(boundaries={"x-": "periodic"}), ValueError,
     r"'x-' and 'x\+'", r"set both .* to 'periodic'"),
    ("roller with a vector velocity", lambda: mpm.BoundaryCondition("roller", (1.0, 0.0, 0.0)), ValueError,
     r"roller", r"normal velocity: give a scalar"),
    # -- loads and bodies --------------------------------------------------------------------
    # (its third field is the traction it inherits: a positional pressure landed there, ignored)
    ("pressure by position", lambda: mpm.Pressure("body", "x+", (0.0, 0.0, -2.0)), TypeError,
     r"Pressure takes its pressure by keyword", r"Pressure\(body, face, pressure=p\)"),
    ("load on a name two bodies share", lambda: mpm.Simulation(
        grid(cells=(8, 4, 4)), [body(), body(shape=mpm.Box((5, 1, 1), (7, 3, 3)))], solver_config(device="cpu"),
        loads=[mpm.BodyForce("body", (0.0, 0.0, -1.0))]), ValueError, r"2 bodies are named 'body'",
     r"distinct Body\(name=\.\.\.\)"),
    ("one body listed twice", lambda: (lambda b: simulation([b, b]))(body()), ValueError, r"bodies\[1\] is bodies\[0\]",
     r"list each body once"),
]


@pytest.mark.parametrize("make, exc, names, allowed", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_raises_a_clear_error(make, exc, names, allowed):
    with pytest.raises(exc) as err:
        make()
    message = str(err.value)
    assert err.type is exc  # not a subclass raised deep inside numpy or Warp
    assert __import__("re").search(names, message), f"message does not name the parameter: {message}"
    assert __import__("re").search(allowed, message), f"message does not say what is allowed: {message}"


def test_there_are_at_least_25_distinct_cases():
    assert len({c[0] for c in CASES}) == len(CASES) >= 25


# -- output folders: refused before any run starts ----------------------------------------


@pytest.fixture
def a_file(tmp_path):
    path = tmp_path / "not_a_folder"
    path.write_text("a file")
    return path


def test_output_folder_under_a_file(a_file):
    with pytest.raises(ValueError, match=r"--out '.*not_a_folder.*' cannot be written .*choose a folder"):
        prepare_output_folder(a_file / "out", "--out")


def test_output_folder_that_is_a_file(a_file):
    with pytest.raises(ValueError, match=r"output folder '.*' is a file, not a folder"):
        prepare_output_folder(a_file)


def test_output_folder_is_created_and_kept_clean(tmp_path):
    out = tmp_path / "a" / "b"
    assert prepare_output_folder(out) == os.fspath(out)
    assert out.is_dir() and list(out.iterdir()) == []


def _example(name):
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "examples" / f"{name}.py"
    import sys

    sys.path.insert(0, str(path.parent))
    spec = importlib.util.spec_from_file_location(f"bad_input_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("example", ["bar_vibration", "single_point", "paper_matrix"])
def test_example_refuses_an_unwritable_out_before_running(example, a_file, capsys):
    rc = _example(example).main(["--out", str(a_file / "out"), "--periods", "1"])
    out, err = capsys.readouterr()
    assert rc == 2
    assert "error: --out" in err and "cannot be written" in err
    assert "period" not in out  # nothing ran: no summary line


@pytest.mark.parametrize("example", ["bar_vibration", "single_point", "paper_matrix"])
def test_example_help_says_each_default_once_and_writes_under_warpmpm_out(example, capsys):
    with pytest.raises(SystemExit):
        _example(example).parse(["--help"]) if example != "paper_matrix" else _example(example).main(["--help"])
    import re

    out = " ".join(capsys.readouterr().out.split())
    for option_help in re.split(r" (?=--[a-zA-Z])", out.split(" options: ", 1)[1]):
        assert len(re.findall(r"\bdefault\b", option_help)) <= 1, option_help
    assert "(default warpmpm-out/" in out


# -- validations in solver.py ---------------------------------------------------------------


@pytest.mark.skipif(wp.is_cuda_available(), reason="a CUDA device is present")
def test_cuda_device_where_there_is_none():
    with pytest.raises(ValueError, match=r"SolverConfig\.device.*cuda:0.*'cpu'"):
        simulation(device="cuda:0")


def test_unknown_device_name():
    with pytest.raises(ValueError, match=r"SolverConfig\.device.*'tpu'.*'cpu'"):
        simulation(device="tpu")


def test_bodies_that_are_not_bodies():
    with pytest.raises(TypeError, match=r"bodies.*Body"):
        mpm.Simulation(grid(), ["steel block"], mpm.SolverConfig(device="cpu"))


def test_grid_that_is_not_a_grid():
    with pytest.raises(TypeError, match=r"grid.*Grid"):
        mpm.Simulation({"cell_size": 1.0, "cells": (4, 4, 4)}, [body()], mpm.SolverConfig(device="cpu"))


def test_config_that_is_not_a_config():
    with pytest.raises(TypeError, match=r"config.*SolverConfig"):
        mpm.Simulation(grid(), [body()], {"scheme": "USF"})


def test_dt_as_a_string():
    with pytest.raises(TypeError, match=r"PhysicsConfig\.dt"):
        mpm.SolverConfig(physics=mpm.PhysicsConfig(dt="0.01"))


def test_cfl_as_a_string():
    with pytest.raises(TypeError, match=r"PhysicsConfig\.cfl"):
        mpm.SolverConfig(physics=mpm.PhysicsConfig(cfl="0.5"))


def test_gravity_as_a_string():
    with pytest.raises((TypeError, ValueError), match=r"PhysicsConfig\.gravity"):
        mpm.SolverConfig(physics=mpm.PhysicsConfig(gravity="down"))


def test_check_interval_fractional():
    with pytest.raises((TypeError, ValueError), match=r"RunConfig\.check_interval.*integer"):
        mpm.SolverConfig(run=mpm.RunConfig(check_interval=1.5))


def test_energy_flag_as_a_string():
    with pytest.raises(TypeError, match=r"RunConfig\.energy.*True or False"):
        mpm.SolverConfig(run=mpm.RunConfig(energy="no"))


def test_float32_far_from_the_origin_warns_and_a_point_rounding_onto_a_face_is_refused():
    def scene(origin, precision):
        g = grid(cell_size=0.1, cells=(8, 8, 8), origin=(origin,) * 3)
        b = body(shape=mpm.Box((origin + 0.2,) * 3, (origin + 0.6,) * 3))
        with __import__("warnings").catch_warnings(record=True) as seen:
            __import__("warnings").simplefilter("always")
            mpm.Simulation(g, [b], solver_config(device="cpu", precision=precision))
        return [str(w.message) for w in seen if issubclass(w.category, mpm.StabilityWarning)]

    # float32's spacing at 1e5 is 0.0078, 8 % of the cell: a falling body there never moved
    (message,) = [m for m in scene(1e5, "float32") if "float32 positions" in m]
    assert "precision='float64'" in message and "Grid.origin" in message
    assert not [m for m in scene(0.0, "float32") + scene(1e5, "float64") if "float32 positions" in m]
    # just inside the x+ face in float64, on it in float32: refused when built, not later as "left the grid"
    inside = [[3.9999999, 1.0, 1.0], [1.0, 1.0, 1.0]]
    with pytest.raises(ValueError, match=r"1 of 2 particles lie outside the grid"):
        simulation([body(shape=points(inside))], precision="float32")
    assert simulation([body(shape=points(inside))], precision="float64").run(1).steps == 1


def test_what_a_scene_gives_twice_or_wraps_otherwise_is_named():
    floor = [body(shape=mpm.Box((1, 1, 0), (3, 3, 2)))]
    with pytest.raises(ValueError, match=r"FrictionWall\(face z-, mu=0\) and FrictionWall\(face z-, mu=1\) stand on the "
                                         r"same plane: give one FrictionWall per plane"):
        mpm.Simulation(grid(), floor, solver_config(device="cpu"), boundaries=[mpm.FrictionWall(face="z-", mu=0.0), mpm.FrictionWall(face="z-", mu=1.0)])
    with pytest.raises(ValueError, match=r"stand on the same plane"):  # a face and its plane named apart
        mpm.Simulation(grid(), floor, solver_config(device="cpu"),
                       boundaries=[mpm.FrictionWall(face="z-"), mpm.FrictionWall(axis="z", at=0.0, side="+")])
    # one wall alone is taken as a load alone is; a bad entry is named by its index in the list given
    sim = mpm.Simulation(grid(), floor, solver_config(device="cpu"), boundaries=mpm.FrictionWall(face="z-", mu=0.5))
    assert len(sim.model.walls) == 1
    with pytest.raises(TypeError, match=r"boundaries\[1\] must be a warpmpm GridBoundary"):
        mpm.Simulation(grid(), floor, solver_config(device="cpu"), boundaries=[mpm.FrictionWall(face="z-"), "roller"])
    with pytest.raises(ValueError, match=r"LocalDamping\(alpha=0\) damps nothing, so nothing would settle"):
        mpm.Simulation(grid(), floor, solver_config(device="cpu"), damping=mpm.LocalDamping(alpha=0.0)).settle()
    assert mpm.Contact("Coulomb", mu=0.3).law == mpm.ContactLaw("coulomb", 0.3)
    with pytest.raises(ValueError, match=r"RunConfig.last_good .* is a folder: give a file path"):
        mpm.RunConfig(last_good=os.getcwd())


def _tiny_block(dx, **kw):
    """A block of 2 × 2 × 2 cells in a grid of cell size ``dx`` (length), moving at unit speed."""
    args = dict(shape=mpm.Box((dx,) * 3, (3 * dx,) * 3), material=Hypoelastic(E=1e4, nu=0.3), density=1.0, ppc=2,
                velocity=(1.0, 0.0, 0.0))
    args.update(kw)
    return mpm.Grid(dx, (8, 4, 4)), mpm.Body(**args)


@pytest.mark.parametrize("dx, density, dt, what, unit, how", [
    (1e-20, 1.0, None, "particle mass", "mass", "zero"),  # m = V = 1.25e-61: nothing would move
    (1e-14, 1.0, None, "particle mass", "mass", "subnormal"),  # 1.25e-43: a few bits left
    (1e-14, 1e40, None, "particle volume", "length³", "subnormal"),
    (1.0, 1.0, 1e-40, "time step Δt", "time", "subnormal"),
])
def test_quantities_that_underflow_float32_are_refused_naming_them(device, dx, density, dt, what, unit, how):
    g, b = _tiny_block(dx, density=density)
    with pytest.raises(ValueError, match=rf"the (smallest )?{what} is [0-9.e+-]+ \({unit}\), which float32 holds as "
                                         rf"{how}.*Choose units nearer 1 \(mm, g, ms.*or precision='float64'"):
        mpm.Simulation(g, [b], solver_config(device=device, precision="float32", dt=dt))


def test_float64_carries_a_block_in_tiny_length_units(device):
    """What float32 refuses float64 holds: a rigid translation at Δx = 1e-20 moves every
    particle by vΔt a step."""
    g, b = _tiny_block(1e-20)
    sim = mpm.Simulation(g, [b], solver_config(device=device, precision="float64"))
    x0 = sim.particles()["x"]
    sim.run(20)
    p = sim.particles()
    np.testing.assert_allclose((p["x"] - x0)[:, 0], 20 * sim.dt, rtol=1e-9)
    np.testing.assert_allclose(p["v"][:, 0], 1.0, rtol=1e-9)
