"""Runs of the paper's Sec. 4 problems, their summary figures and the paper's plots.

Shared by ``examples/single_point.py``, ``examples/bar_vibration.py`` and
``examples/paper_matrix.py``: :func:`run_scene` runs a scene (from
:mod:`warpmpm.scenes`) for a number of exact periods and measures what the paper
reports, :func:`write_outputs` writes the ledger CSV, ``summary.json`` and the figures
of one command (all its schemes together, as in the paper), :func:`markdown_table`
prints a table of summaries.

Figures (PNG, matplotlib's Agg backend, no display needed):

* ``velocity.png``: centre-of-mass velocity of each scheme against the exact one
  (Eq. 56 for the single point, Eq. 68 for the bar) — paper Figs. 2, 5, 8, 11;
* ``energy.png``: kinetic (Eq. 21), strain (Eq. 30/31) and total energy on the points,
  one panel per scheme — paper Figs. 3, 6, 9, 12;
* ``errors.png``: total energy, the running sums of the interpolation error (Eq. 18),
  the algorithm error (Eq. 19) and the total error (Eq. 17), and energy + interpolation
  + algorithm error, which stays at the initial energy (Eqs. 16-17) — paper Figs. 4, 7,
  10, 13.

All energies are in the scene's units; times in the scene's time unit.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from .analysis import mean_period, upward_zero_crossings
from .energy import EnergyLedger
from .simulation import Simulation

__all__ = [
    "SUMMARY_KEYS",
    "Run",
    "com_velocity",
    "run_scene",
    "summarize",
    "write_outputs",
    "prepare_output_folder",
    "plot_velocity",
    "plot_energy",
    "plot_errors",
    "markdown_table",
    "paper_figures",
    "json_ready",
    "write_json",
]

#: Keys every ``summary.json`` holds, besides descriptive extras (a run's record that scripts can rely on).
SUMMARY_KEYS = (
    "scheme", "mode", "cells", "ppc", "dt", "steps", "device", "precision",
    "period", "period_exact", "period_ratio",
    "energy_initial", "energy_final", "energy_ratio", "max_abs_error_ratio", "wall_seconds",
)


@dataclass
class Run:
    """One scheme's run of a scene.

    Attributes:
        scheme: the scheme's name.
        ledger: the run's :class:`~warpmpm.energy.EnergyLedger`.
        time: times after each step, shape (steps,) (time).
        com_velocity: centre-of-mass x-velocity after each step, shape (steps,) (length/time).
        com_velocity_initial: the centre-of-mass x-velocity at t = 0.
        exact: the exact centre-of-mass velocity at ``time`` (Eq. 56 / Eq. 68).
        exact_fn: t -> exact centre-of-mass velocity.
        summary: the figures of :func:`summarize` (what ``summary.json`` holds).
    """

    scheme: str
    ledger: EnergyLedger
    time: np.ndarray
    com_velocity: np.ndarray
    com_velocity_initial: float
    exact_fn: object
    summary: dict = field(default_factory=dict)

    @property
    def exact(self) -> np.ndarray:
        return self.exact_fn(self.time)

    @property
    def terms(self) -> dict[str, np.ndarray]:
        return self.ledger.terms()


def com_velocity(sim: Simulation) -> tuple[np.ndarray, np.ndarray]:
    """(time, centre-of-mass x-velocity) after each step, from the ledger's momentum
    column divided by the total particle mass. Needs ``SolverConfig(run=RunConfig(energy=True))``."""
    if sim.ledger is None:
        raise RuntimeError("the centre-of-mass history needs the energy ledger: "
                           "SolverConfig(run=RunConfig(energy=True))")
    t = sim.ledger.terms()
    mass, _ = sim.mass_and_kinetic()  # on every rank of a decomposed run
    return t["time"], t["momentum_x"] / mass


def _steps_for(periods: float, period: float, dt: float) -> int:
    if not (math.isfinite(periods) and periods > 0):
        raise ValueError(f"periods must be a positive number of exact periods, got {periods!r}")
    steps = int(round(periods * period / dt))
    if steps < 1:
        raise ValueError(f"{periods:g} periods of {period:g} at dt={dt:g} is less than one step: run more periods")
    return steps


def run_scene(scene, periods: float = 10.0, info: dict | None = None) -> Run:
    """Run ``scene`` (a :class:`~warpmpm.scenes.BarScene` or ``SinglePointScene`` built
    with ``energy=True``) for ``periods`` exact periods and summarise it.

    ``info`` adds descriptive entries to the summary (problem, mode, cells...). The
    wall time covers :meth:`Simulation.run` only (set-up and kernel loading are reported
    apart as ``setup_seconds``).
    """
    if not scene.config.energy:
        raise ValueError("run_scene needs the energy ledger: build the scene with energy=True")
    t0 = time.perf_counter()
    sim = Simulation(scene.grid, scene.bodies, scene.config)
    setup = time.perf_counter() - t0
    p = sim.particles()
    mass = float(np.sum(p["mass"], dtype=np.float64))
    v_initial = float(np.sum(p["mass"].astype(np.float64) * p["v"][:, 0]) / mass)
    steps = _steps_for(periods, scene.period, sim.dt)
    t0 = time.perf_counter()
    sim.run(steps)
    wall = time.perf_counter() - t0
    t, v = com_velocity(sim)
    run = Run(sim.scheme.name, sim.ledger, t, v, v_initial, scene.exact_com_velocity)
    run.summary = summarize(sim, scene, run, wall, setup, periods, info or {})
    return run


def summarize(sim: Simulation, scene, run: Run, wall_seconds: float, setup_seconds: float,
              periods: float, info: dict) -> dict:
    """The figures of one run (see :data:`SUMMARY_KEYS`), plus descriptive extras.

    * ``period``: mean spacing of the upward zero crossings of the centre-of-mass velocity;
      ``period_exact`` = 2π/ω; ``period_ratio`` = period / period_exact.
    * ``energy_initial``: ½Σm|v|² at t = 0; ``energy_final``: total (kinetic + strain)
      energy after the last step; ``energy_ratio`` = final / initial.
    * ``energy_last_period_mean`` (and ``_ratio``): the total energy averaged over the last
      exact period — the paper's "conservative on average".
    * ``max_abs_error_ratio``: max over steps of |Σ ΔE_error| (Eq. 17) / initial energy;
      ``interpolation_ratio``, ``algorithm_ratio``, ``error_ratio``: the running sums of
      Eqs. 18, 19, 17 at the end / initial energy; ``interpolation_step_min``: the most
      negative single-step interpolation error / initial energy (≥ 0 up to round-off, Eq. 24).
    """
    terms = run.terms
    e0 = float(sim.ledger.energy_initial)
    total = terms["total"]
    t = run.time
    last = t > t[-1] - scene.period * (1 + 1e-12)
    e_last = float(np.mean(total[last]))
    period = mean_period(t, run.com_velocity)
    dev = sim.device
    s = {
        "problem": info.get("problem", "scene"),
        "scheme": sim.scheme.name,
        "mode": info.get("mode"),
        "cells": info.get("cells"),
        "ppc": info.get("ppc"),
        "particles": int(sim.n_particles),
        "dx": float(sim.grid.cell_size),
        "dt": float(sim.dt),
        "dt_fraction": info.get("dt_fraction"),
        "critical_dt": float(sim.critical_dt),
        "periods": float(periods),
        "steps": int(sim.steps),
        "time_final": float(sim.time),
        "device": str(dev),
        "device_name": getattr(dev, "name", str(dev)),
        "precision": sim.config.precision,
        "period": period,
        "period_exact": float(scene.period),
        "period_ratio": period / float(scene.period),
        "period_crossings": int(len(upward_zero_crossings(t, run.com_velocity))),
        "energy_initial": e0,
        "energy_exact": float(scene.energy),
        "energy_final": float(total[-1]),
        "energy_ratio": float(total[-1]) / e0,
        "energy_last_period_mean": e_last,
        "energy_last_period_ratio": e_last / e0,
        "max_abs_error_ratio": float(np.max(np.abs(terms["cum_error"]))) / e0,
        "interpolation_ratio": float(terms["cum_interpolation"][-1]) / e0,
        "algorithm_ratio": float(terms["cum_algorithm"][-1]) / e0,
        "error_ratio": float(terms["cum_error"][-1]) / e0,
        "interpolation_step_min": float(np.min(terms["interpolation"])) / e0,
        "wall_seconds": float(wall_seconds),
        "setup_seconds": float(setup_seconds),
        "steps_per_second": sim.steps / wall_seconds if wall_seconds > 0 else float("nan"),
        "warp_version": wp.config.version,
    }
    for k, v in info.items():
        s.setdefault(k, v)
    return s


# -- figures ------------------------------------------------------------------------------

def paper_figures(problem: str, mode: int | None = None) -> tuple[int, int, int] | None:
    """The paper's figure numbers (velocity, energy, errors) for a problem, or None."""
    if problem == "single_point":
        return (2, 3, 4)
    return {1: (5, 6, 7), 5: (8, 9, 10), 10: (11, 12, 13)}.get(mode)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


_COLOURS = {"USF": "tab:blue", "USL": "tab:red", "MUSL": "tab:green"}


def _colour(i: int, scheme: str) -> str:
    return _COLOURS.get(scheme, f"C{(i + 3) % 10}")


def _with_start(run: Run, y: np.ndarray, y0: float) -> tuple[np.ndarray, np.ndarray]:
    return np.concatenate([[0.0], run.time]), np.concatenate([[y0], y])


def _title(text: str, fig: int | None) -> str:
    return f"{text} (cf. paper Fig. {fig}, here in 3D)" if fig else text


def plot_velocity(runs: list[Run], path, title: str = "", fig: int | None = None) -> None:
    """Centre-of-mass velocity of each run against the exact solution (Figs. 2/5/8/11)."""
    plt = _pyplot()
    f, ax = plt.subplots(figsize=(7.5, 4.0), dpi=100)
    t_end = max(r.time[-1] for r in runs)
    tt = np.linspace(0.0, t_end, 2000)
    ax.plot(tt, runs[0].exact_fn(tt), color="k", lw=2.5, alpha=0.35, label="exact")
    for i, r in enumerate(runs):
        ax.plot(*_with_start(r, r.com_velocity, r.com_velocity_initial), color=_colour(i, r.scheme), lw=1.0,
                label=r.scheme)
    ax.set_xlabel("time")
    ax.set_ylabel("centre-of-mass velocity")
    ax.set_title(_title(title or "centre-of-mass velocity", fig), fontsize=10)
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    f.tight_layout()
    f.savefig(path)
    plt.close(f)


def _panels(plt, n: int):
    f, axes = plt.subplots(n, 1, figsize=(7.5, 2.4 * n + 1.1), dpi=100, sharex=True, squeeze=False)
    return f, axes[:, 0]


def _finish_panels(f, axes, title: str, path, ncol: int) -> None:
    """One legend for all panels below them (the paper's "the legend applies to both")."""
    axes[-1].set_xlabel("time")
    handles, labels = axes[0].get_legend_handles_labels()
    f.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=8, frameon=False)
    f.suptitle(title, fontsize=10)
    rows = -(-len(labels) // ncol)
    legend_inches = 0.1 + 0.2 * rows
    f.tight_layout(rect=(0, legend_inches / f.get_figheight(), 1, 1))
    f.savefig(path)


def plot_energy(runs: list[Run], path, title: str = "", fig: int | None = None) -> None:
    """Kinetic, strain and total energy on the points, one panel per run (Figs. 3/6/9/12)."""
    plt = _pyplot()
    f, axes = _panels(plt, len(runs))
    for ax, r in zip(axes, runs):
        t = r.terms
        e0 = r.ledger.energy_initial
        ax.plot(*_with_start(r, t["kinetic"], e0), lw=0.9, label="kinetic (Eq. 21)")
        ax.plot(*_with_start(r, t["strain"], 0.0), lw=0.9, label="strain (Eq. 30/31)")
        ax.plot(*_with_start(r, t["total"], e0), lw=1.4, color="k", label="total")
        ax.axhline(e0, color="grey", ls=":", lw=0.8)
        ax.set_ylabel("energy")
        ax.set_title(r.scheme, fontsize=9, loc="left")
        ax.grid(alpha=0.3)
    _finish_panels(f, axes, _title(title or "energies", fig), path, ncol=3)
    plt.close(f)


def plot_errors(runs: list[Run], path, title: str = "", fig: int | None = None) -> None:
    """Total energy, running sums of the interpolation (Eq. 18), algorithm (Eq. 19) and
    total (Eq. 17) errors, and total + interpolation + algorithm, one panel per run
    (Figs. 4/7/10/13). With no external work the last line is the initial energy."""
    plt = _pyplot()
    f, axes = _panels(plt, len(runs))
    for ax, r in zip(axes, runs):
        t = r.terms
        e0 = r.ledger.energy_initial
        ax.plot(*_with_start(r, t["total"], e0), lw=1.4, color="k", label="total energy")
        ax.plot(*_with_start(r, t["cum_interpolation"], 0.0), lw=0.9, label="interpolation error (Eq. 18)")
        ax.plot(*_with_start(r, t["cum_algorithm"], 0.0), lw=0.9, label="algorithm error (Eq. 19)")
        ax.plot(*_with_start(r, t["cum_error"], 0.0), lw=0.9, label="total error (Eq. 17)")
        ax.plot(*_with_start(r, t["total"] + t["cum_interpolation"] + t["cum_algorithm"] - t["cum_work"], e0),
                lw=1.2, ls="--", color="tab:purple", label="total + interp. + alg. − work (= E₀)")
        ax.set_ylabel("energy")
        ax.set_title(r.scheme, fontsize=9, loc="left")
        ax.grid(alpha=0.3)
    _finish_panels(f, axes, _title(title or "energy and error terms", fig), path, ncol=3)
    plt.close(f)


# -- files --------------------------------------------------------------------------------

def _json_value(v):
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return v.item()
    return v


#: why a figure of a run may not be measurable, by the figure's name
UNMEASURED_REASONS = {
    "period": "the centre-of-mass velocity crosses zero upwards fewer than twice in this run: run more periods",
    "frequency": "the centre-of-mass velocity crosses zero fewer than twice in this run: run more periods",
    "amplitude_ratio": "the signal has fewer than two peaks in this run: run more periods",
    "log_decrement_half": "the signal has fewer than two peaks in this run: run more periods",
    "steps_per_second": "the run took no measurable wall time",
}
for _derived, _source in (("period_ratio", "period"), ("frequency_error", "frequency")):
    UNMEASURED_REASONS[_derived] = UNMEASURED_REASONS[_source]


def json_ready(numbers: dict, reasons: dict | None = None) -> dict:
    """``numbers`` with every value JSON can hold: numpy scalars and arrays as Python numbers
    and lists, and a NaN or infinite float (not valid JSON) as ``None`` with
    ``"<key>_reason"`` beside it saying why it could not be measured (from ``reasons``, then
    :data:`UNMEASURED_REASONS`). Nested dicts are treated alike; non-finite entries of a list
    become ``None``."""
    table = {**UNMEASURED_REASONS, **(reasons or {})}
    out = {}
    for key, value in numbers.items():
        value = _json_value(value)
        if isinstance(value, float) and not math.isfinite(value):
            out[key] = None
            out.setdefault(f"{key}_reason", table.get(key, f"not measurable in this run (it came out as {value!r})"))
        else:
            out[key] = json_ready(value, reasons) if isinstance(value, dict) else _plain(value)
    return out


def _plain(v):
    """A value with numpy types made Python's and non-finite floats (in lists) made None."""
    v = _json_value(v)
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return json_ready(v)
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_json(path, obj) -> str:
    """Write ``obj`` (a dict passed through :func:`json_ready`, or a list of them) as strict
    JSON (no NaN or Infinity, which JSON does not have); returns the path."""
    data = json_ready(obj) if isinstance(obj, dict) else _plain(obj)
    with open(path, "w") as f:
        json.dump(data, f, indent=2, allow_nan=False)
        f.write("\n")
    return os.fspath(path)


def prepare_output_folder(out, name: str = "output folder") -> str:
    """Create folder ``out`` if needed and make sure files can be written in it, so that a
    run fails before it starts, not at its end. ``name`` is how the caller's user knows the
    setting (e.g. ``"--out"``). Returns ``out``.

    Raises:
        ValueError: ``out`` is empty, is (or lies under) a file, or cannot be created or
            written (read-only file system, no permission), with the reason.
    """
    if not isinstance(out, (str, os.PathLike)) or not str(out):
        raise ValueError(f"{name} must be a folder path, got {out!r}")
    out = os.fspath(out)
    if os.path.exists(out) and not os.path.isdir(out):
        raise ValueError(f"{name} {out!r} is a file, not a folder: choose another path")
    try:
        os.makedirs(out, exist_ok=True)
        probe = os.path.join(out, f".warpmpm-write-test-{os.getpid()}")
        with open(probe, "w") as f:
            f.write("ok")
        os.remove(probe)
    except OSError as e:
        raise ValueError(f"{name} {out!r} cannot be written ({e.strerror or e}): "
                         f"choose a folder you can write to") from None
    return out


def write_outputs(out, runs: list[Run], title: str = "", figures: tuple[int, int, int] | None = None,
                  csv: bool = True) -> dict[str, str]:
    """Write one command's outputs to folder ``out`` (created if needed):

    * ``velocity.png``, ``energy.png``, ``errors.png`` with every run together;
    * per run, ``<SCHEME>/summary.json`` (:func:`summarize`) and ``<SCHEME>/ledger.csv``
      (:meth:`EnergyLedger.to_csv`, one row per step; skipped when ``csv`` is False).

    Returns the paths written, by name (``velocity``, ``energy``, ``errors``,
    ``<SCHEME>/summary``, ``<SCHEME>/ledger``).
    """
    if not runs:
        raise ValueError("write_outputs needs at least one run")
    prepare_output_folder(out)
    figs = figures or (None, None, None)
    paths = {
        "velocity": os.path.join(out, "velocity.png"),
        "energy": os.path.join(out, "energy.png"),
        "errors": os.path.join(out, "errors.png"),
    }
    prefix = f"{title}: " if title else ""
    plot_velocity(runs, paths["velocity"], prefix + "centre-of-mass velocity", figs[0])
    plot_energy(runs, paths["energy"], prefix + "energies", figs[1])
    plot_errors(runs, paths["errors"], prefix + "energy and error terms", figs[2])
    for r in runs:
        folder = os.path.join(out, r.scheme)
        os.makedirs(folder, exist_ok=True)
        paths[f"{r.scheme}/summary"] = os.path.join(folder, "summary.json")
        write_json(paths[f"{r.scheme}/summary"], r.summary)
        if csv:
            paths[f"{r.scheme}/ledger"] = os.path.join(folder, "ledger.csv")
            r.ledger.to_csv(paths[f"{r.scheme}/ledger"])
    return paths


def _fmt(v, spec: str) -> str:
    if v is None:
        return "—"
    try:
        return format(v, spec)
    except (TypeError, ValueError):
        return str(v)


def markdown_table(summaries: list[dict]) -> str:
    """A markdown table of summaries: case, scheme, periods, steps, period and its exact
    value and ratio, final and last-period-mean energy ratios, max |error| ratio, wall
    seconds, device."""
    head = ("| case | scheme | periods | steps | period | exact | ratio | E_end/E0 | <E>_last/E0 "
            "| max\\|err\\|/E0 | wall s | device |")
    rows = [head, "|" + "|".join(["---"] * 12) + "|"]
    for s in summaries:
        case = "single point" if s.get("problem") == "single_point" else f"bar mode {s.get('mode')}"
        if s.get("problem") == "bar" and s.get("cells") not in (None, 25):
            case += f", {s['cells']} cells"
        rows.append("| " + " | ".join([
            case, s["scheme"], _fmt(s.get("periods"), "g"), str(s["steps"]),
            _fmt(s["period"], ".4f"), _fmt(s["period_exact"], ".4f"), _fmt(s["period_ratio"], ".4f"),
            _fmt(s["energy_ratio"], ".4f"), _fmt(s.get("energy_last_period_ratio"), ".4f"),
            _fmt(s["max_abs_error_ratio"], ".4f"), _fmt(s["wall_seconds"], ".3f"), s["device"],
        ]) + " |")
    return "\n".join(rows)
