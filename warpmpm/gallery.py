"""The example gallery: 3D vibration problems, each run by one command.

``warpmpm run NAME`` (or :func:`run_example`) builds the example's scene, runs it under a
:class:`~warpmpm.io.Recorder`, and leaves in ``OUT/NAME/``:

* ``NAME.png``: a still of the frame where the shown field peaks; ``NAME.gif`` (and
  ``NAME.mp4`` when an ffmpeg writer is installed): the animation of all frames;
* ``NAME.pvd`` + ``NAME/NAME_NNNN.vtp``: the frames for ParaView (under ``mpiexec -n N``:
  ``NAME/NAME_<step>_<rank>.vtp``, one piece a rank a frame, each written by its rank, and
  ``NAME/NAME_<step>.pvtp``, which makes a frame's pieces one dataset; see :mod:`warpmpm.pieces`);
* ``ledger.csv``: the energy ledger per step; ``energy.png``: its plot; ``signal.png``: the
  example's own plot (centre-of-mass velocity against theory, momenta...);
* ``summary.json``: the example's numbers (frequencies and errors, drifts, decay) and the
  run's figures (steps, Δt, device, wall time, steps per second).

Examples (``warpmpm list``):

* ``bar``: the paper's axial bar (Sec. 4.2) in 3D, period against Eq. 64;
* ``cantilever``: a slender cantilever's first bending frequency against Timoshenko theory;
* ``cube``: a free cube in torsion, spinning and drifting: momentum and angular momentum;
* ``cantilever-damped``: the cantilever in any material of the ``materials`` package
  (elastic-plastic, viscoelastic...): decay of the vibration and the dissipated energy.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import inspect
import math
import os
import re
import secrets
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .analysis import mean_period
from .simulation import SimulationError
from .fields import SCENE_UNITS, SI, Units
from .viz import View

__all__ = ["Example", "Setup", "EXAMPLES", "DEFAULT_EXAMPLE", "register_example", "load_scene_file",
           "resolve_material", "decay_figures"]


@dataclass
class Setup:
    """What an example hands the runner.

    Attributes:
        grid, bodies, config: the scene (config carries scheme, precision, device).
        units: labels of the scene's units (default SI).
        period: the characteristic period (time) that ``--periods`` counts; None: the scene
            has none, and a run needs ``--steps``.
        periods: periods run by default.
        view: how frames are drawn (default: the particle speed).
        analyse: ``analyse(sim, recorder) -> dict`` of the example's numbers, or None.
        plot: ``plot(sim, recorder, directory) -> list of paths`` of its own figures, or None.
        headline: one line printed before the run.
        report: ``report(numbers) -> str``: lines printed after the run.
    """

    grid: object
    bodies: list
    config: object
    units: Units = SI
    period: float | None = None
    periods: float = 1.0
    view: View = field(default_factory=View)
    analyse: Callable | None = None
    plot: Callable | None = None
    headline: str = ""
    report: Callable | None = None


@dataclass(frozen=True)
class Example:
    """A gallery entry: ``arguments(parser)`` adds its own options, ``setup(args) -> Setup``."""

    name: str
    summary: str
    setup: Callable
    arguments: Callable | None = None
    scheme: str = "MUSL"
    tiny: tuple = ()  # command-line options of a seconds-long smoke configuration
    extra: dict = field(default_factory=dict)


EXAMPLES: dict[str, Example] = {}
DEFAULT_EXAMPLE = "cantilever"


def register_example(example: Example) -> Example:
    """Add ``example`` to ``warpmpm list`` and ``warpmpm run``; its name must be new."""
    if example.name in EXAMPLES:
        raise ValueError(f"an example named {example.name!r} exists already")
    EXAMPLES[example.name] = example
    return example


def load_scene_file(path: str) -> Example:
    """The :class:`Example` of a scene file, for ``warpmpm run path/to/scene.py``.

    The file must define ``setup(args)`` returning a :class:`Setup` (what
    :func:`register_example`'s entries return); ``args`` holds the options of ``warpmpm run``
    (``args.scheme``, ``args.precision``, ``args.device``...). It may also define
    ``arguments(parser)`` adding options of its own (argparse), ``SUMMARY`` (one line for
    ``--help``; default: the first line of its docstring), ``SCHEME`` (the default of
    ``--scheme``, "MUSL" unless given) and ``TINY`` (the options of ``--tiny``, a tuple of
    strings). The example is named after the file (``scene.py``: ``scene``), and so is its
    output folder. Raises ``ValueError`` when the file is missing, fails to import or defines
    no ``setup``."""
    import hashlib
    import importlib.util
    import sys
    import traceback

    if not os.path.isfile(path):
        raise ValueError(f"scene file {path!r} not found" + (" (it is a folder)" if os.path.isdir(path) else ""))
    stem = os.path.splitext(os.path.basename(path))[0]
    # a module name of its own, so that the file's `if __name__ == "__main__":` block stays out
    name = "warpmpm_scene_" + "".join(c if c.isalnum() else "_" for c in stem)
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ValueError(f"scene file {path!r} cannot be loaded as Python (name it NAME.py)")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses and pickle look classes up there
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        del sys.modules[name]
        where = traceback.extract_tb(exc.__traceback__)[-1]
        raise ValueError(f"scene file {path!r} failed to load: {type(exc).__name__}: {exc} "
                         f"(line {where.lineno})") from None
    setup = getattr(module, "setup", None)
    if not callable(setup):
        raise ValueError(f"scene file {path!r} defines no setup(args) function: it must define setup(args) "
                         f"returning a warpmpm.gallery.Setup (see 'warpmpm run --help')")
    arguments = getattr(module, "arguments", None)
    doc = (module.__doc__ or "").strip().splitlines()
    summary = getattr(module, "SUMMARY", None) or (doc[0] if doc else f"the scene of {path}")
    with open(path, "rb") as f:
        digest = hashlib.sha256(f.read()).hexdigest()
    return Example(stem, summary, setup, arguments if callable(arguments) else None,
                   scheme=getattr(module, "SCHEME", "MUSL"), tiny=tuple(getattr(module, "TINY", ())),
                   extra={"scene_file": os.path.abspath(path), "scene_file_sha256": digest})


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save_signal(fig, directory: str) -> list[str]:
    """Write a scene's signal figure as ``signal.png`` in ``directory`` and close it."""
    path = os.path.join(directory, "signal.png")
    from .io import save_figure

    save_figure(fig, path, dpi=110)
    _plt().close(fig)
    return [path]


def _time_axis(units, t):
    """The factor and label of a signal plot's time axis: the energy plot's (one unit in all
    of a run's figures)."""
    from .io import time_axis

    return time_axis(units, float(t[-1]) if len(t) else 0.0)


def _com_velocity(sim, axis: int):
    t = sim.ledger.terms()
    mass, _ = sim.mass_and_kinetic()  # on every rank of a decomposed run
    return t["time"], t["momentum_" + "xyz"[axis]] / mass


# -- 1. the paper's bar -------------------------------------------------------------------------


def _bar_args(ap):
    ap.add_argument("--mode", type=int, default=5, help="bar mode n (default 5)")
    ap.add_argument("--cells", type=int, default=25, help="cells along the bar (default 25, the paper's)")
    ap.add_argument("--ppc", type=int, default=2, help="particles per cell per axis (default 2)")
    ap.add_argument("--dt-fraction", type=float, default=0.1, help="Δt as a fraction of Δx/c (default 0.1)")


def _bar_setup(a) -> Setup:
    from .scenes import bar_scene

    sc = bar_scene(mode=a.mode, scheme=a.scheme, cells=a.cells, ppc=a.ppc, dt_fraction=a.dt_fraction,
                   precision=a.precision, device=a.device)

    def analyse(sim, rec):
        t, v = _com_velocity(sim, 0)
        period = mean_period(t, v)
        terms = sim.ledger.terms()
        return {"mode": sc.mode, "cells": a.cells, "ppc": a.ppc, "period": period, "period_exact": sc.period,
                "period_ratio": period / sc.period, "energy_ratio": float(terms["total"][-1] / sim.ledger.energy_initial)}

    def plot(sim, rec, directory):
        plt = _plt()
        t, v = _com_velocity(sim, 0)
        scale, time_label = _time_axis(SCENE_UNITS, t)
        fig, ax = plt.subplots(figsize=(7, 3.2), constrained_layout=True)
        ax.plot(t * scale, v, label=f"MPM ({sim.scheme.name})", lw=1.2)
        ax.plot(t * scale, sc.exact_com_velocity(t), "--", label="exact (Eq. 68)", lw=1.0)
        ax.set_xlabel(time_label)
        ax.set_ylabel("centre-of-mass velocity")
        ax.set_title(f"axial bar, mode {sc.mode}")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        return _save_signal(fig, directory)

    return Setup(sc.grid, sc.bodies, sc.config, SCENE_UNITS, sc.period, 10.0,
                 View(field="velocity", component="x", cmap="coolwarm", symmetric=True, view_vector=(0.35, -1.0, 0.55),
                      zoom=1.25, title=f"paper's bar (Sec. 4.2), mode {sc.mode}"),
                 analyse, plot,
                 headline=f"the paper's bar (Sec. 4.2) in 3D: mode {sc.mode}, {a.cells} cells, exact period "
                          f"{sc.period:.4g}",
                 report=lambda r: f"period {_fmt(r['period'], '.5g')} (exact {_fmt(r['period_exact'], '.5g')}, ratio "
                                  f"{_fmt(r['period_ratio'], '.4f')}); energy final/initial {_fmt(r['energy_ratio'], '.4f')}")


register_example(Example(
    "bar", "the paper's axial bar (Sec. 4.2) in 3D: fixed-free, mode n; period against Eq. 64",
    _bar_setup, _bar_args, scheme="USL", tiny=("--mode", "1", "--cells", "10", "--periods", "0.5", "--frames", "3")))


# -- 2. the cantilever ------------------------------------------------------------------------------


def _cantilever_args(ap, cells=3, amplitude=0.01):
    ap.add_argument("--cells", type=int, default=cells, help=f"grid cells across the thickness (default {cells})")
    ap.add_argument("--ppc", type=int, default=2, help="particles per cell per axis (default 2)")
    ap.add_argument("--slenderness", type=float, default=10.0, help="length / thickness (default 10)")
    ap.add_argument("--tip-amplitude", type=float, default=amplitude,
                    help=f"initial tip deflection amplitude in m (default {amplitude})")


def _cantilever_analysis(sc, sim, rec):
    t, v = _com_velocity(sim, 1)
    from .scenes.cantilever import zero_crossing_period

    period = zero_crossing_period(t, v)
    f = 1.0 / period
    f_t = sc.omega / (2 * math.pi)
    f_eb = sc.omega_euler_bernoulli / (2 * math.pi)
    return {"cells": int(round(sc.thickness / sim.grid.cell_size)), "particles": sim.n_particles,
            "length": sc.length, "thickness": sc.thickness,
            "frequency": f, "frequency_timoshenko": f_t, "frequency_euler_bernoulli": f_eb,
            "frequency_error": f / f_t - 1.0, "energy_ratio": float(sim.ledger.terms()["total"][-1]
                                                                   / sim.ledger.energy_initial)}


def _tip_deflection(rec, sc):
    """Mean y-displacement of the particles in the last cell of the beam, per frame."""
    fr0 = rec.frames[0]
    tip = fr0.x_initial[:, 0] > sc.length - rec.sim.grid.cell_size
    t = np.array([fr.time for fr in rec.frames])
    w = np.array([np.mean(fr.x[tip, 1].astype(np.float64) - fr.x_initial[tip, 1]) for fr in rec.frames])
    return t, w


def _cantilever_plot(sc, title):
    def plot(sim, rec, directory):
        plt = _plt()
        t, v = _com_velocity(sim, 1)
        scale, time_label = _time_axis(sc.units, t)
        fig, (a, b) = plt.subplots(2, 1, figsize=(7, 5), sharex=True, constrained_layout=True)
        a.plot(t * scale, v, label=f"MPM ({sim.scheme.name})", lw=1.2)
        a.plot(t * scale, v[0] * np.cos(sc.omega * t) if len(v) else t, "--", label="Timoshenko frequency", lw=1.0)
        a.set_ylabel("centre-of-mass v_y [m/s]")
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
        a.set_title(title)
        tt, w = _tip_deflection(rec, sc)
        b.plot(tt * scale, w * 1e3, "o-", ms=3, lw=1.0, label="MPM tip deflection (frames)")
        b.set_xlabel(time_label)
        b.set_ylabel("tip deflection [mm]")
        b.legend(fontsize=8)
        b.grid(alpha=0.3)
        return _save_signal(fig, directory)

    return plot


def _cantilever_setup(a) -> Setup:
    from .scenes.cantilever import cantilever_scene

    sc = cantilever_scene(cells=a.cells, ppc=a.ppc, slenderness=a.slenderness, tip_amplitude=a.tip_amplitude,
                          scheme=a.scheme, precision=a.precision, device=a.device)
    return Setup(sc.grid, sc.bodies, sc.config, sc.units, sc.period, 1.6,
                 View(field="von_mises", cmap="viridis", deform_scale=10.0, view_vector=(0.25, -0.55, 1.0),
                      view_up=(0.0, 1.0, 0.0), zoom=1.3, title="cantilever, first bending mode"),
                 lambda sim, rec: _cantilever_analysis(sc, sim, rec), _cantilever_plot(sc, "cantilever, mode 1"),
                 headline=f"cantilever L = {sc.length:g} m, h = {sc.thickness:g} m, {a.cells} cells across h; "
                          f"Timoshenko f1 = {sc.omega / (2 * math.pi):.4g} Hz",
                 report=lambda r: f"first bending frequency {_fmt(r['frequency'], '.5g')} Hz; Timoshenko "
                                  f"{_fmt(r['frequency_timoshenko'], '.5g')} Hz (error {_pct(r['frequency_error'], '+.2f')}), "
                                  f"Euler-Bernoulli {_fmt(r['frequency_euler_bernoulli'], '.5g')} Hz")


register_example(Example(
    "cantilever", "slender cantilever in its first bending mode: frequency against Timoshenko beam theory",
    _cantilever_setup, _cantilever_args, scheme="MUSL",
    tiny=("--cells", "2", "--slenderness", "4", "--periods", "0.3", "--frames", "3")))


# -- 3. the free cube -------------------------------------------------------------------------------


def _cube_args(ap):
    ap.add_argument("--cells", type=int, default=8, help="cells along the cube's edge (default 8)")
    ap.add_argument("--ppc", type=int, default=2, help="particles per cell per axis (default 2)")


def _cube_setup(a) -> Setup:
    from .scenes.cube import cube_scene, momentum_drift

    sc = cube_scene(cells=a.cells, ppc=a.ppc, scheme=a.scheme, precision=a.precision, device=a.device)

    def analyse(sim, rec):
        out = momentum_drift(rec.frames)
        terms = sim.ledger.terms()
        P = np.stack([terms["momentum_x"], terms["momentum_y"], terms["momentum_z"]], axis=1)
        out["momentum_drift_per_step"] = float(np.max(np.linalg.norm(P - sc.momentum, axis=1))
                                               / np.linalg.norm(sc.momentum))
        out["energy_ratio"] = float(terms["total"][-1] / sim.ledger.energy_initial)
        out["cells"] = a.cells
        return out

    def plot(sim, rec, directory):
        plt = _plt()
        fr = rec.frames
        scale, time_label = _time_axis(sc.units, sim.ledger.terms()["time"])
        t = np.array([f.time for f in fr]) * scale
        P = np.array([f.momentum() for f in fr])
        mass = float(np.sum(fr[0].mass))
        X = np.array([np.sum(f.mass[:, None] * f.x.astype(np.float64), axis=0) / mass for f in fr])
        Lc = np.array([f.angular_momentum() for f in fr]) - np.cross(X, P)
        fig, (ax, bx) = plt.subplots(2, 1, figsize=(7, 5), sharex=True, constrained_layout=True)
        for j, c in enumerate("xyz"):
            ax.plot(t, P[:, j], label=f"P_{c}")
            bx.plot(t, Lc[:, j], label=f"L_{c} (about the centre of mass)")
        ax.set_ylabel("momentum [kg m/s]")
        bx.set_ylabel("angular momentum [kg m²/s]")
        bx.set_xlabel(time_label)
        for axx in (ax, bx):
            axx.legend(fontsize=8)
            axx.grid(alpha=0.3)
        ax.set_title("free cube: torsion + spin + drift")
        return _save_signal(fig, directory)

    return Setup(sc.grid, sc.bodies, sc.config, sc.units, sc.period, 5.0,
                 View(field="speed", cmap="plasma", view_vector=(1.0, -1.4, 0.9), zoom=1.5,
                      title="free cube: torsion, spin and drift"),
                 analyse, plot,
                 headline=f"free cube a = {sc.side:g} m, {a.cells} cells per edge, torsion period ~ {sc.period:.3g} s",
                 report=lambda r: f"momentum drift {_fmt(r['momentum_drift_per_step'], '.2e')} (relative, max over steps); "
                                  f"angular momentum drift {_fmt(r['angular_momentum_drift'], '.2e')} about the origin, "
                                  f"{_fmt(r['angular_momentum_drift_com'], '.2e')} about the centre of mass")


register_example(Example(
    "cube", "free cube in torsion, spinning and drifting: momentum and angular momentum conservation",
    _cube_setup, _cube_args, scheme="MUSL", tiny=("--cells", "4", "--periods", "0.5", "--frames", "3")))


# -- 4. the cantilever in any material ----------------------------------------------------------------


def resolve_material(spec: str, defaults: dict):
    """A material from ``"Name"`` or ``"Name:key=value,key=value"``, looked up lazily in the
    ``materials`` package (case-insensitive), or a user's own as ``"module.path.ClassName:..."``
    (any importable :class:`~warpmpm.Material` subclass). Constructor parameters named in ``defaults``
    (e.g. ``E``, ``nu``) are filled from it unless the spec gives them.

    Values are ints, floats, or tuples written with '/' (``weights=0.3/0.2``).
    Raises ``ValueError`` naming the available materials when ``Name`` is not there, and the
    missing parameters when the constructor needs more."""
    import materials

    from .material import Material

    name, _, rest = spec.partition(":")
    name = name.strip()
    if "." in name:  # a material of the user's own: module.path.ClassName
        module, _, cls_name = name.rpartition(".")
        try:
            cls = getattr(importlib.import_module(module), cls_name)
        except (ImportError, AttributeError) as exc:
            raise ValueError(f"cannot load material {name!r}: {exc}") from None
        if not (isinstance(cls, type) and issubclass(cls, Material)):
            raise ValueError(f"{name!r} is not a warpmpm.Material subclass")
        return _construct(cls, rest, spec, defaults)
    available = {n: getattr(materials, n) for n in getattr(materials, "__all__", dir(materials))
                 if isinstance(getattr(materials, n, None), type) and issubclass(getattr(materials, n), Material)}
    match = [n for n in available if n.lower() == name.lower()]
    if not match:
        # a submodule may define it without being exported yet (materials/j2.py, ...)
        try:
            mod = importlib.import_module(f"materials.{name.lower()}")
            found = {n: c for n, c in vars(mod).items() if isinstance(c, type) and issubclass(c, Material)
                     and c.__module__ == mod.__name__}
            available.update(found)
            match = [n for n in found if n.lower() == name.lower()] or (list(found) if len(found) == 1 else [])
        except ImportError:
            pass
    if not match:
        raise ValueError(f"no material {name!r} in the materials package; available: "
                         f"{', '.join(sorted(available)) or 'none'}")
    return _construct(available[match[0]], rest, spec, defaults)


def _value(text: str):
    """A parameter value: int, float, a tuple of them separated by '/', or the text itself."""
    if "/" in text:
        return tuple(_value(t) for t in text.split("/"))
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _construct(cls, rest: str, spec: str, defaults: dict):
    """``cls(**parameters)`` from the ``key=value,...`` text ``rest`` and ``defaults``."""
    kwargs = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, value = item.partition("=")
        if not eq:
            raise ValueError(f"material parameter {item!r} must be key=value (in {spec!r})")
        kwargs[key.strip()] = _value(value.strip())
    sig = inspect.signature(cls)
    for key, value in defaults.items():
        if key in sig.parameters and key not in kwargs:
            kwargs[key] = value
    unknown = [k for k in kwargs if k not in sig.parameters]
    if unknown:
        raise ValueError(f"{cls.__name__} has no parameter {', '.join(unknown)}; its parameters: "
                         f"{', '.join(sig.parameters)}")
    missing = [k for k, p in sig.parameters.items() if p.default is inspect.Parameter.empty and k not in kwargs]
    if missing:
        raise ValueError(f"{cls.__name__} needs {', '.join(missing)}: give them as "
                         f"--material '{cls.__name__}:{','.join(m + '=...' for m in missing)}'")
    try:
        return cls(**kwargs)
    except TypeError as exc:  # a value of the wrong kind (text where a number is wanted)
        raise ValueError(f"--material {spec!r}: {exc}") from None


def decay_figures(t: np.ndarray, v: np.ndarray) -> dict[str, float]:
    """Amplitude decay of an oscillating signal: its peaks (local maxima of |v| between zero
    crossings), ``amplitude_ratio`` = last peak / first peak and the mean logarithmic
    decrement per half cycle, ``log_decrement_half`` = mean ln(a_k / a_{k+1})."""
    v = np.asarray(v, float)
    s = np.sign(v)
    cut = np.nonzero(s[:-1] * s[1:] < 0)[0] + 1
    pieces = np.split(np.abs(v), cut)
    peaks = np.array([p.max() for p in pieces if len(p)])
    if len(peaks) < 2:
        return {"amplitude_ratio": float("nan"), "log_decrement_half": float("nan"), "peaks": peaks.tolist()}
    return {"amplitude_ratio": float(peaks[-1] / peaks[0]),
            "log_decrement_half": float(np.mean(np.log(peaks[:-1] / peaks[1:]))), "peaks": peaks.tolist()}


def _damped_args(ap):
    _cantilever_args(ap, cells=2, amplitude=0.03)
    ap.add_argument("--material", required=True,
                    help="a material of the materials package, with parameters: NAME or NAME:key=value,... "
                         "(E and nu default to the beam's 70e9 Pa and 0.3), e.g. Hypoelastic; or a material of "
                         "your own as module.path.ClassName:key=value,...")


def _damped_setup(a) -> Setup:
    from .scenes.cantilever import cantilever_scene

    E, nu = 70e9, 0.3
    material = resolve_material(a.material, {"E": E, "nu": nu})
    sc = cantilever_scene(cells=a.cells, ppc=a.ppc, slenderness=a.slenderness, tip_amplitude=a.tip_amplitude,
                          E=E, nu=nu, material=material, scheme=a.scheme, precision=a.precision, device=a.device)
    names = tuple(getattr(material, "internal_names", ()) or ())
    shown = "plastic_strain" if "plastic_strain" in names else "von_mises"
    mname = type(material).__name__

    def analyse(sim, rec):
        out = _cantilever_analysis(sc, sim, rec)
        t, v = _com_velocity(sim, 1)
        d = decay_figures(t, v)
        terms = sim.ledger.terms()
        e0 = sim.ledger.energy_initial
        out.update(material=repr(material), amplitude_ratio=d["amplitude_ratio"],
                   log_decrement_half=d["log_decrement_half"],
                   dissipated_fraction=float(terms["cum_dissipation"][-1] / e0),
                   mechanical_energy_ratio=float((terms["total"][-1] - terms["cum_dissipation"][-1]) / e0),
                   energy_ratio=float(terms["total"][-1] / e0))
        return out

    return Setup(sc.grid, sc.bodies, sc.config, sc.units, sc.period, 4.0,
                 View(field=shown, cmap="inferno" if shown == "plastic_strain" else "viridis", deform_scale=5.0,
                      view_vector=(0.25, -0.55, 1.0), view_up=(0.0, 1.0, 0.0), zoom=1.3,
                      title=f"cantilever in {mname}"),
                 analyse, _cantilever_plot(sc, f"cantilever in {mname}"),
                 headline=f"cantilever in {material!r}, {a.cells} cells across h, tip amplitude {a.tip_amplitude:g} m",
                 report=lambda r: f"amplitude last/first peak {_fmt(r['amplitude_ratio'], '.4f')}, log decrement per half cycle "
                                  f"{_fmt(r['log_decrement_half'], '.4f')}; dissipated {_pct(r['dissipated_fraction'], '.2f')} "
                                  f"of the initial energy; frequency {_fmt(r['frequency'], '.5g')} Hz "
                                  f"(elastic Timoshenko {_fmt(r['frequency_timoshenko'], '.5g')} Hz)")


register_example(Example(
    "cantilever-damped", "the cantilever in any material (--material NAME[:k=v,...]): decay and dissipated energy",
    _damped_setup, _damped_args, scheme="MUSL",
    tiny=("--material", "Hypoelastic", "--cells", "2", "--slenderness", "4", "--periods", "0.6", "--frames", "3")))


# -- the runner -------------------------------------------------------------------------------------


@dataclass
class RunResult:
    """What :func:`run_example` did: its ``numbers`` (summary.json), output ``directory``,
    written ``files``, the ``sim`` and its ``recorder``."""

    numbers: dict
    directory: str
    files: list
    sim: object
    recorder: object


def _progress_bar(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="step", dynamic_ncols=True, smoothing=0.1, leave=True)


def scene_options(example: Example, args: argparse.Namespace) -> dict:
    """The options that define ``example``'s scene: its scheme and precision and every option
    of its own (``--mode``, ``--cells``...), by their ``args`` names. A checkpoint stores them,
    and a resume with others is refused: a scene with the same particles but other initial
    velocities (another bar mode, say) would otherwise load silently."""
    names = ["scheme", "precision"]
    if example.arguments is not None:
        probe = argparse.ArgumentParser(add_help=False)
        example.arguments(probe)
        names += [a.dest for a in probe._actions if a.dest not in names]
    return {n: getattr(args, n, None) for n in names}


def _option_name(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def _check_resume(example: Example, args: argparse.Namespace, options: dict | None) -> str:
    """Refuse a checkpoint written by another example or with other scene options; returns a
    note for the log ("" when the options were compared)."""
    if options is None:
        return (" (the checkpoint records no run options: only its fit to the scene is checked; resume with "
                "the options it was written with)")
    wanted = {"example": example.name, **scene_options(example, args)}
    stored = {"example": options.get("example"), **options.get("scene", {})}
    differ = [k for k in wanted if k in stored and stored[k] != wanted[k]]
    if differ:
        what = "; ".join(f"{'the example' if k == 'example' else _option_name(k)} {stored[k]!r} there, "
                         f"{wanted[k]!r} here" for k in differ)
        again = " ".join(f"{_option_name(k)} {stored[k]}" for k in differ if k != "example")
        fix = (f"run example {stored['example']!r}" if "example" in differ
               else f"resume with {again}")
        raise ValueError(f"--resume {args.resume!r} was written with other options ({what}): {fix}, or start a "
                         f"new run without --resume")
    return ""


def _resumed_lineage(options: dict | None) -> list:
    """The runs a checkpoint's state descends from, ``[[run id, first step], ...]``, from its
    options; a checkpoint that records none (or a malformed list) gives one run not known, from
    step 0, whose frames the series judges by their steps and times alone."""
    lineage = (options or {}).get("lineage")
    if (isinstance(lineage, list) and lineage
            and all(isinstance(x, list) and len(x) == 2 and isinstance(x[0], str) and isinstance(x[1], int)
                    and not isinstance(x[1], bool) for x in lineage)):
        return [list(x) for x in lineage]
    return [[None, 0]]


def _checkpoint_path(path: str) -> str:
    """``--checkpoint``'s file (``.npz`` added), checked writable before the run."""
    from .report import prepare_output_folder

    if not path:
        raise ValueError("--checkpoint must be a file path")
    path = path if path.endswith(".npz") else path + ".npz"
    if os.path.isdir(path):
        raise ValueError(f"--checkpoint {path!r} is a folder: give a file path such as {os.path.join(path, 'run.npz')!r}")
    prepare_output_folder(os.path.dirname(os.path.abspath(path)), f"--checkpoint {path!r}: its folder")
    return path


def _view(setup: Setup, args: argparse.Namespace) -> View:
    """The view of the pictures: the example's, with ``--field``, ``--component`` and
    ``--deform-scale`` applied."""
    from dataclasses import replace

    view = setup.view
    changes = {}
    if args.field is not None:
        changes.update(field=args.field, component=args.component, title=view.title)
    elif args.component is not None:
        changes["component"] = args.component
    if args.deform_scale is not None:
        changes["deform_scale"] = args.deform_scale
    return replace(view, **changes) if changes else view


# what a field that a run may not record needs
_RECORDED_WITH = {"energy_error": "give --set particle_error=true (with the ledger on)",
                  "contact": "the scene has neither contact between bodies nor friction walls"}


def _check_view(view: View, frame) -> None:
    """The shown field and component exist for this scene, and it records them (checked on
    the first frame)."""
    opts = f"--field {view.field}" + (f" --component {view.component}" if view.component is not None else "")
    try:
        values = frame.scalar(view.field, view.component)
    except (KeyError, ValueError) as exc:
        text = exc.args[0] if exc.args else str(exc)
        hint = ("vector fields such as velocity and displacement have components" if "component" in text
                else "the fields are listed by 'warpmpm fields'")
        raise ValueError(f"{opts}: {text} ({hint})") from None
    if view.field in _RECORDED_WITH and len(values) and np.all(np.isnan(values)):
        raise ValueError(f"{opts}: this run does not record {view.field!r}: {_RECORDED_WITH[view.field]}")


def _fmt(value, spec: str) -> str:
    """``value`` formatted, or "not measured" for None, NaN or Inf."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "not measured"
    return format(value, spec)


def _energy_error_text(balance: dict, short: bool = False) -> str:
    """The cumulative energy error of :func:`~warpmpm.io.energy_balance`'s ``balance``: per cent
    of the initial energy, or where that is zero (a body released from rest) in energy units."""
    if balance["initial"] > 0:
        return _pct(balance["relative_error"], "+.3f") + ("" if short else " of the initial energy")
    error = (balance["kinetic"] + balance["strain"] + balance["removed"] + balance["damped"] - balance["work"]
             - balance["initial"])
    return _fmt(error, "+.3g") + ("" if short else " (energy units; the initial energy is zero)")


def _pct(fraction, spec: str) -> str:
    """A fraction as per cent ("12.5%"), or "not measured"."""
    if fraction is None or not math.isfinite(fraction):
        return "not measured"
    return format(100 * fraction, spec) + "%"


def config_settings() -> dict[str, str]:
    """The fields of a :class:`~warpmpm.SolverConfig` that ``--set KEY=VALUE`` may change, each
    with its part (``physics``, ``run``, ``perf``). The scheme, precision and device are left to
    ``--scheme``, ``--precision`` and ``--device``, which the scenes themselves read."""
    import dataclasses

    from .config import PerfConfig, PhysicsConfig, RunConfig

    return {f.name: part for part, cls in (("physics", PhysicsConfig), ("run", RunConfig), ("perf", PerfConfig))
            for f in dataclasses.fields(cls) if f.name not in ("scheme", "precision")}


def configure(config, settings: dict):
    """``config`` (a :class:`~warpmpm.SolverConfig`) with ``settings`` ({field: value}, fields
    of :func:`config_settings`) applied to its parts; a value the part refuses raises
    ``ValueError`` naming the ``--set`` option."""
    if not settings:
        return config
    from dataclasses import replace

    from .config import SolverConfig

    parts = {"physics": config.physics, "run": config.run, "perf": config.perf}
    owner = config_settings()
    for key, value in settings.items():
        try:
            parts[owner[key]] = replace(parts[owner[key]], **{key: value})
        except (TypeError, ValueError) as exc:
            raise ValueError(f"--set {key}={value!r}: {exc}") from None
    return SolverConfig(**parts, device=config.device)


def versions() -> dict[str, str]:
    """The versions a result depends on: warpmpm, Warp, numpy and Python."""
    import platform

    import warp

    from . import __version__

    return {"warpmpm": __version__, "warp": warp.config.version, "numpy": np.__version__,
            "python": platform.python_version()}


def reproduction_record(example: Example, args: argparse.Namespace, config, sim) -> dict:
    """What ``summary.json`` needs to reproduce a run: the scene's options (and its file, with
    a checksum, for a scene file), the ``--set`` settings, the full solver configuration
    (its parts as dicts and the device the run used) and the versions."""
    import dataclasses

    scene = {"example": example.name, **scene_options(example, args)}
    if "scene_file" in example.extra:
        scene.update(file=example.extra["scene_file"], file_sha256=example.extra["scene_file_sha256"])
    scene["set"] = dict(getattr(args, "config_settings", None) or {})
    return {"scene": scene,
            "config": {"physics": dataclasses.asdict(config.physics), "run": dataclasses.asdict(config.run),
                       "perf": dataclasses.asdict(config.perf), "device": str(sim.device)},
            "versions": versions()}


def run_example(example: Example, args: argparse.Namespace, log=print) -> RunResult:
    """Run ``example`` with parsed command-line ``args`` (see :mod:`warpmpm.cli`).

    Everything that can be checked without running is checked first (output folder,
    checkpoint path, the ``--resume`` file and its options, the shown field), so that a bad
    option fails in seconds with a ``ValueError``, not after the run."""
    from .decomposition import launched_world

    # under mpiexec -n N the run is split over the ranks; every rank does all the rest alike
    # (the reads gather on every rank), and only rank 0 logs and writes into --out, except for
    # the ParaView files: each rank writes its own particles there
    comm = launched_world()
    if comm is None:
        return _run_example(example, args, log, comm)
    try:
        if comm.Get_rank() == 0:
            return _run_example(example, args, log, comm)
        import tempfile

        with tempfile.TemporaryDirectory(prefix="warpmpm-rank-") as scratch:
            quiet = argparse.Namespace(**{**vars(args), "out": scratch, "show": False, "progress": False})
            return _run_example(example, quiet, lambda *a, **k: None, comm)
    except KeyboardInterrupt as exc:
        if not getattr(exc, "every_rank", False):
            _abort(comm, exc)
        # every rank stopped at the same step: rank 0 says where (the command line prints it)
        if comm.Get_rank() == 0:
            raise
        raise SystemExit(130) from None
    except BaseException as exc:
        _abort(comm, exc)
        raise


def _abort(comm, exc):
    """A rank that stops while the others go on would leave them waiting in an exchange: say
    why, then end every rank (with the shell's status for an interrupt, 130, after Ctrl-C)."""
    import sys

    where = f"rank {comm.Get_rank()} of {comm.Get_size()}"
    if isinstance(exc, KeyboardInterrupt):
        code, message = 130, f"warpmpm: {exc.args[0] if exc.args else 'interrupted'} ({where})"
    else:
        code, message = 1, f"warpmpm: error on {where}: {type(exc).__name__}: {exc}"
    print(message, file=sys.stderr, flush=True)
    comm.Abort(code)
    os._exit(code)  # (an MPI_Abort may return before the launcher ends this process)


_MOST_STEPS = 1e10  # more steps than any run of an example asks for by its periods


def _every_rank(exc):
    """``exc`` marked as raised on every rank of a decomposed run at the same step."""
    exc.every_rank = True
    return exc


def _run_example(example: Example, args: argparse.Namespace, log, comm) -> RunResult:
    from .checkpoint import load_state, read_checkpoint_on, save_checkpoint
    from .io import Recorder, _pvd_entries, energy_balance
    from .report import prepare_output_folder
    from .simulation import Simulation

    directory = prepare_output_folder(os.path.join(args.out, example.name), "--out")
    checkpoint = _checkpoint_path(args.checkpoint) if args.checkpoint else None
    note = ""
    if args.resume:
        state, options = read_checkpoint_on(comm, args.resume, "--resume")
        note = _check_resume(example, args, options)
        if not args.no_vtk:  # the series this run continues: refused now if it cannot be read, not after the run
            _pvd_entries(os.path.join(directory, example.name + ".pvd"))

    setup = example.setup(args)
    if not isinstance(setup, Setup):
        raise ValueError(f"setup(args) of {example.name!r} returned a {type(setup).__name__}, not a "
                         f"warpmpm.gallery.Setup")
    settings = getattr(args, "config_settings", None) or {}
    setup.config = configure(setup.config, settings)
    if args.steps is None and setup.period is None:
        raise ValueError(f"{example.name!r} has no characteristic period (its Setup's period is None): "
                         f"give --steps N")
    if not getattr(setup.config, "energy", True):
        # every run writes ledger.csv and energy.png and reports the energy error: refused here,
        # before the run, rather than failing once the first frame asks the ledger for its error
        what = ("--set energy=false" if "energy" in settings else
                f"setup(args) of {example.name!r} returned a configuration with RunConfig(energy=False), which")
        raise ValueError(f"{what} turns off the energy ledger, which every command-line run keeps (ledger.csv, "
                         f"energy.png, the energy error it reports): "
                         + ("drop the setting" if "energy" in settings else "build it with RunConfig(energy=True)"))
    sim = Simulation(setup.grid, setup.bodies, setup.config, comm=comm)
    sim.gather_root = None  # frames, analyses and pictures read the whole run on every rank
    if args.resume:
        try:
            load_state(sim, state, args.resume)
        except ValueError as exc:
            # a configuration field that differs was set by --set (or is the scene's own): say so
            # in the command line's terms
            found = re.search(r"(?:physics|run|perf)\.(\w+) is (.+?) there, .+? here", str(exc))
            if found is None:
                raise
            value = found.group(2)
            try:  # as --set takes it: numbers and names as they are, tuples joined by '/'
                parsed = ast.literal_eval(value)
                value = "/".join(map(str, parsed)) if isinstance(parsed, (tuple, list)) else str(parsed)
            except (ValueError, SyntaxError):
                pass
            raise ValueError(f"{exc} (on the command line: resume with --set {found.group(1)}={value}, the value "
                             f"the checkpoint was written with)") from None
    # the runs this one continues, and its own id: the ParaView series keeps the frames of these
    # runs only, and the checkpoint carries the list on to the run that resumes from it
    run_id = secrets.token_hex(8)
    if comm is not None:
        run_id = comm.bcast(run_id, root=0)
    lineage = (_resumed_lineage(options) if args.resume else []) + [[run_id, int(sim.steps)]]
    run_options = {"example": example.name, "scene": scene_options(example, args), "lineage": lineage}
    if args.steps is not None:
        steps = int(args.steps)
    else:
        periods = setup.periods if args.periods is None else float(args.periods)
        wanted = periods * setup.period / sim.dt
        if not math.isfinite(wanted) or wanted > _MOST_STEPS:
            # a time step far below the scene's (a mistyped --set dt= or cfl=) would start a run that never ends
            raise ValueError(f"{periods:g} period(s) of {setup.period:.4g} at dt = {sim.dt:.4g} would take {wanted:.3g} "
                             f"steps (more than {_MOST_STEPS:.0e}): check --set dt=/cfl=, or give --steps")
        steps = max(1, int(round(wanted)))
    every = max(1, math.ceil(steps / max(1, int(args.frames))))
    rec = Recorder(sim, every=every, units=setup.units)
    view = _view(setup, args)
    _check_view(view, rec.frames[-1])
    pieces = None
    if comm is not None and not args.no_vtk:
        # decomposed: every rank writes its own particles as one piece a frame into rank 0's
        # folder (one file system), rank 0 the .pvtp of each frame and the .pvd; nothing is
        # gathered for the files. The fields are those the one-process .vtp files carry.
        from .pieces import PieceWriter

        pieces = PieceWriter(sim, comm.bcast(os.path.abspath(directory), root=0), example.name, fields=rec.frames[-1].available(),
                             units=setup.units, resume=bool(args.resume), lineage=lineage)
        pieces.write()

    log(f"warpmpm: {setup.headline or example.summary}")
    dt_unit = f" {setup.units.time}" if setup.units.time not in ("", "-") else ""
    log(f"  {sim.n_particles} particles, {steps} steps of dt = {sim.dt:.4g}{dt_unit} "
        f"({sim.scheme.name}, {sim.precision.name}, {sim.device}"
        + (f", {sim.size} MPI ranks, blocks {'×'.join(map(str, sim.domain.ranks))}" if sim.domain is not None else "")
        + ")" + (f", resumed at step {sim.steps}{note}"
                                                                      if args.resume else ""))
    bar = _progress_bar(steps, args.progress)

    def progress(s, frame):
        if pieces is not None:  # the frame the Recorder has just taken, in pieces
            pieces.write()
        # the energy balance reads the ledger over all ranks: every rank reads it when one shows it
        balance = energy_balance(s, frame) if bar is not None or comm is not None else None
        if bar is not None:
            bar.set_postfix_str(f"energy error {_energy_error_text(balance, short=True)}", refresh=False)
            bar.update(s.steps - progress.last)
            progress.last = s.steps

    progress.last = sim.steps
    t0 = time.perf_counter()
    try:
        rec.run(steps, progress)  # (in a decomposed run every rank stops at the same step boundary)
    except KeyboardInterrupt as exc:
        # Ctrl-C stops at a step boundary (Simulation.run) or between two runs of the recorder:
        # either way the state is whole, so the checkpoint asked for keeps the run so far. A
        # decomposed run's ranks stop at the same step (they agree on it), and its save is collective
        if checkpoint and comm is not None and getattr(exc, "every_rank", False):
            path = save_checkpoint(sim, checkpoint, options=run_options)
            kept = f" (the pieces of the frames so far are in {directory})" if pieces is not None else ""
            raise _every_rank(KeyboardInterrupt(f"interrupted at step {sim.steps}; the state is saved in {path}: "
                                                f"continue with --resume {path}{kept}")) from exc
        if comm is not None and getattr(exc, "every_rank", False):
            raise _every_rank(KeyboardInterrupt(f"interrupted at step {sim.steps}; the state is not saved (--checkpoint "
                                                f"PATH keeps the state where Ctrl-C stops a run)")) from exc
        if checkpoint and comm is None:
            # the state first: a second Ctrl-C or a frame that cannot be written loses no more than the frames
            path = save_checkpoint(sim, checkpoint, options=run_options)
            if not args.no_vtk:  # the frames so far, ending at the checkpoint's step, for --resume to continue
                try:
                    if rec.frames[-1].step != sim.steps:
                        rec.record()
                    rec.write_pvd(directory, example.name, resume=bool(args.resume), lineage=lineage)
                except Exception as failed:
                    raise KeyboardInterrupt(f"interrupted at step {sim.steps}; the state is saved in {path} (continue "
                                            f"with --resume {path}), but the frames could not be written: "
                                            f"{failed}") from exc
            raise KeyboardInterrupt(f"interrupted at step {sim.steps}; the state is saved in {path}: continue "
                                    f"with --resume {path}") from exc
        if comm is None:  # Simulation.run's own message speaks of run() again, which a command cannot
            kept = "nothing is saved"
            if not args.no_vtk:  # what ran is not lost: the frames so far, the last at the interrupted step
                if rec.frames[-1].step != sim.steps:
                    rec.record()
                kept = (f"the frames so far are in "
                        f"{rec.write_pvd(directory, example.name, resume=bool(args.resume), lineage=lineage)}; "
                        f"the state is not saved")
            raise KeyboardInterrupt(f"interrupted at step {sim.steps}; {kept} (--checkpoint PATH keeps "
                                    f"the state where Ctrl-C stops a run)") from exc
        raise
    except SimulationError as exc:
        # what ran up to the failure shows how it came about: the frames so far (a decomposed
        # run's pieces are written frame by frame already)
        if comm is None and not args.no_vtk and rec.frames:
            try:
                where = rec.write_pvd(directory, example.name, resume=bool(args.resume), lineage=lineage)
            except Exception:  # (the run's own error is the one to report)
                raise exc from None
            raise SimulationError(f"{exc}; the frames up to step {rec.frames[-1].step} are in {where}") from exc
        raise
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    files = []
    if checkpoint:  # the state first: an output that fails below does not lose the run
        files.append(save_checkpoint(sim, checkpoint, options=run_options))
    try:
        return _outputs(example, args, setup, sim, rec, pieces, directory, files, steps, wall, view, lineage, log)
    except KeyboardInterrupt as exc:
        if not checkpoint:
            raise
        raise KeyboardInterrupt(f"interrupted while writing the outputs; the state is saved in {files[0]}: "
                                f"continue with --resume {files[0]}") from exc
    except (ValueError, OSError) as exc:
        if not checkpoint:
            raise
        what = (f"{exc.strerror}: {exc.filename!r}" if isinstance(exc, OSError) and exc.strerror and exc.filename
                else exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc))
        raise ValueError(f"{what} (the run's outputs are incomplete; its state is saved in {files[0]}: "
                         f"continue with --resume {files[0]})") from exc


def _outputs(example, args, setup, sim, rec, pieces, directory, files, steps, wall, view, lineage, log) -> RunResult:
    """The end of :func:`run_example`: the summary's numbers, the frames, the ledger, the
    plots and pictures, the summary itself (``files`` so far: the checkpoint's)."""
    from .checkpoint import checkpoint_file
    from .io import energy_balance, plot_energy
    from .report import json_ready, write_json


    numbers = {"example": example.name, "scheme": sim.scheme.name, "precision": sim.precision.name,
               "device": str(sim.device), "particles": sim.n_particles, "steps": steps, "dt": sim.dt,
               "time": sim.time, "wall_seconds": wall, "steps_per_second": steps / wall if wall > 0 else float("nan"),
               "energy_relative_error": (balance := energy_balance(sim))["relative_error"]}
    if setup.analyse is not None:
        numbers.update(setup.analyse(sim, rec))
    numbers.update(reproduction_record(example, args, setup.config, sim))
    # which run this is, and the runs it continues: the frames of the series carry the same ids
    numbers["run"] = {"id": lineage[-1][0], "first_step": lineage[-1][1], "lineage": lineage,
                      "resumed_from": os.path.abspath(checkpoint_file(args.resume)) if args.resume else None}
    numbers = json_ready(numbers)
    if pieces is not None:
        files.append(os.path.join(directory, example.name + ".pvd"))
    elif not args.no_vtk:
        files.append(rec.write_pvd(directory, example.name, resume=bool(args.resume), lineage=lineage))
    elif os.path.exists(os.path.join(directory, example.name + ".pvd")):
        # (left alone: it is another run's, which ledger.csv and summary.json no longer describe)
        log(f"  note: {directory}/{example.name}.pvd and its frames are an earlier run's: this one wrote no frames "
            f"(--no-vtk)")
    csv = os.path.join(directory, "ledger.csv")
    sim.ledger.to_csv(csv)
    files.append(csv)
    files.append(plot_energy(sim.ledger, os.path.join(directory, "energy.png"), title=example.name,
                             units=setup.units))
    if setup.plot is not None:
        files += setup.plot(sim, rec, directory)
    if not args.no_pictures:
        files += _pictures(example, view, rec, directory, args)
    files.append(write_json(os.path.join(directory, "summary.json"), numbers))
    if setup.report is not None:
        log("  " + setup.report(numbers))
    unmeasured = {}
    for key, value in numbers.items():
        if key.endswith("_reason") and numbers.get(key[:-len("_reason")], 0) is None:
            unmeasured.setdefault(value, []).append(key[:-len("_reason")])
    for reason, keys in unmeasured.items():
        log(f"  {', '.join(keys)} not measured: {reason}")
    log(f"  {steps} steps in {wall:.2f} s ({_fmt(numbers['steps_per_second'], '.0f')} steps/s); energy error "
        f"{_energy_error_text(balance)}")
    log(f"  wrote {directory}/: " + ", ".join(sorted(os.path.relpath(p, directory) for p in files)))
    return RunResult(numbers, directory, files, sim, rec)


def _pictures(example, view, rec, directory, args):
    from dataclasses import replace

    from .viz import animate, render_frame

    # the still shows the frame where the field is largest
    peaks = [np.nanmax(np.abs(fr.scalar(view.field, view.component))) if fr.n else 0 for fr in rec.frames]
    k = int(np.nanargmax(peaks)) if np.any(np.isfinite(peaks)) else len(rec.frames) - 1
    still = os.path.join(directory, f"{example.name}.png")
    render_frame(rec.frames[k], view, path=still, show=args.show)
    files = [still]
    if not args.no_animation:
        small = replace(view, window_size=(640, 360))
        files += animate(rec.frames, os.path.join(directory, f"{example.name}.gif"), small, fps=args.fps)
    return files
