"""Output of a run: recorded frames on the host, ParaView files, energy plots.

* :class:`Recorder` drives ``sim.run(every)`` in a loop and keeps a :class:`Frame` (host
  copies of the particle arrays) after each interval; output fields (velocity magnitude,
  displacement, von Mises stress, ... see :mod:`warpmpm.fields`) are derived from a frame
  on demand, so recording costs one device-to-host copy per frame and rendering never
  touches the simulation loop.
* :func:`write_vtp` writes one frame as a VTK PolyData file (``.vtp``, one vertex per
  particle, every field as point data); :func:`write_pvd` writes all frames plus a ``.pvd``
  collection that ParaView opens as a time series, or continues the series of a resumed run.
* :func:`plot_energy` draws the energy ledger (energies and cumulative errors) as a PNG;
  the ledger itself goes to CSV with ``sim.ledger.to_csv``.
"""

from __future__ import annotations

import contextlib
import os
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from . import energy as E
from .fields import SI, Units, available_fields, elastic_constants, evaluate, get_field

__all__ = [
    "BodyInfo",
    "Frame",
    "Recorder",
    "energy_balance",
    "write_vtp",
    "write_pvd",
    "read_pvd",
    "plot_energy",
]


@dataclass(frozen=True)
class BodyInfo:
    """What output needs to know of one body: its particle range and material."""

    name: str
    material: object
    density: float
    slice: slice
    internal_names: tuple

    @property
    def elastic_constants(self):
        return elastic_constants(self.material)


@dataclass
class _Shared:
    """Constant per-particle data shared by all frames of one recording."""

    mass: np.ndarray
    body: np.ndarray
    x_initial: np.ndarray
    volume_initial: np.ndarray
    bodies: list
    bounds: tuple  # (lower (3,), upper (3,)) of the grid (length)
    units: Units
    faces: dict  # boundary condition kind per grid face ("x-": "fixed", ...)


@dataclass
class Frame:
    """Particle state at one instant, on the host.

    Attributes:
        step, time: step count and simulated time (time) of the frame.
        x, v: positions and velocities, (n, 3), in the simulation's precision.
        volume: (n,); stress: (n, 3, 3); internal: per body, (n_body, n_internal).
    Derived fields: :meth:`field` (cached per frame).
    """

    step: int
    time: float
    x: np.ndarray
    v: np.ndarray
    volume: np.ndarray
    stress: np.ndarray
    internal: list
    shared: _Shared
    energy_error: np.ndarray | None = None  # per-particle share of Σ ΔE_error (RunConfig.particle_error)
    contact: np.ndarray | None = None  # 1 where the particle took a contact or wall correction (contact on)
    _cache: dict = field(default_factory=dict, repr=False)

    n = property(lambda self: len(self.x))
    mass = property(lambda self: self.shared.mass)
    body = property(lambda self: self.shared.body)
    x_initial = property(lambda self: self.shared.x_initial)
    volume_initial = property(lambda self: self.shared.volume_initial)
    bodies = property(lambda self: self.shared.bodies)
    bounds = property(lambda self: self.shared.bounds)
    units = property(lambda self: self.shared.units)
    faces = property(lambda self: self.shared.faces)

    def field(self, name: str) -> np.ndarray:
        """Field ``name`` (see :mod:`warpmpm.fields`) as float64, (n,) or (n, 3)."""
        if name not in self._cache:
            self._cache[name] = evaluate(self, name)
        return self._cache[name]

    def scalar(self, name: str, component: str | int | None = None) -> np.ndarray:
        """A scalar view of a field: vectors give their magnitude, or one component
        (``"x"``, ``"y"``, ``"z"`` or 0-2) when ``component`` is given."""
        value = self.field(name)
        if value.ndim == 1:
            if component is not None:
                raise ValueError(f"field {name!r} is a scalar: it has no component {component!r}")
            return value
        if component is None:
            return np.linalg.norm(value, axis=1)
        j = "xyz".index(component) if isinstance(component, str) else int(component)
        return value[:, j]

    def available(self) -> list[str]:
        """Names of the fields this frame can give."""
        return available_fields(self)

    def internal_named(self, name: str) -> np.ndarray:
        """Internal variable ``name`` (by the materials' ``internal_names``) over all
        particles; 0 for bodies whose material has no such variable. ``KeyError`` when no
        body has it."""
        out = np.zeros(self.n)
        found = False
        for b, body in enumerate(self.bodies):
            if name in body.internal_names:
                out[body.slice] = self.internal[b][:, body.internal_names.index(name)]
                found = True
        if not found:
            raise KeyError(f"no material of this scene has an internal variable {name!r}")
        return out

    def angular_momentum(self, about=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Σ_p m_p (x_p − about) × v_p (float64), mass·length²/time."""
        r = self.x.astype(np.float64) - np.asarray(about, dtype=np.float64)
        return np.sum(self.mass[:, None] * np.cross(r, self.v.astype(np.float64)), axis=0)

    def momentum(self) -> np.ndarray:
        """Σ_p m_p v_p (float64), mass·length/time."""
        return np.sum(self.mass[:, None] * self.v.astype(np.float64), axis=0)

    def kinetic_energy(self) -> float:
        v = self.v.astype(np.float64)
        return 0.5 * float(np.sum(self.mass * np.einsum("ni,ni->n", v, v)))


def energy_balance(sim, frame: Frame | None = None) -> dict[str, float]:
    """The energy books of ``sim`` now (needs ``SolverConfig(run=RunConfig(energy=True))``).

    Returns ``kinetic`` (½Σm|v|², from ``frame`` when given, else from the particles),
    ``strain`` (Σ of the strain-energy increments, Eq. 30), ``work`` (external, boundary
    and contact work), ``dissipation``, ``removed`` (the kinetic energy carried off by particles
    removed on leaving the grid; their strain energy stays in ``strain``), ``damped`` (the energy
    damping took out), ``initial`` and ``relative_error`` =
    (kinetic + strain + removed + damped − work − initial) / initial, the cumulative total error
    of Eq. 17 over the initial energy (NaN when the initial energy is zero).
    """
    totals = sim.ledger_totals()
    if frame is None:
        _, kinetic = sim.mass_and_kinetic()  # (on every rank of a decomposed run)
    else:
        kinetic = frame.kinetic_energy()
    strain = float(totals[E.DSE])
    work = float(totals[E.W_EXT] + totals[E.W_BC] + totals[E.CONTACT_WORK] + totals[E.WALL_WORK])
    # energy that left the books without being an error: removed particles no longer count in
    # ``kinetic``, and what damping takes out is not in any of the other terms
    removed = float(totals[E.REMOVED_KE])
    damped = float(totals[E.DAMPING_LOCAL] + totals[E.DAMPING_KINETIC])
    e0 = sim.ledger.energy_initial
    rel = (kinetic + strain + removed + damped - work - e0) / e0 if e0 > 0 else float("nan")
    return {"kinetic": kinetic, "strain": strain, "work": work, "dissipation": float(totals[E.DISSIPATION]),
            "removed": removed, "damped": damped, "initial": e0, "relative_error": rel}


class Recorder:
    """Runs a Simulation in intervals and keeps a :class:`Frame` after each.

    Args:
        sim: the :class:`~warpmpm.Simulation`.
        every: steps between frames (>= 1).
        units: the scene's :class:`~warpmpm.fields.Units` (labels only).
        record_now: take a frame of the current state on construction.

    Displacements and volume ratios refer to the bodies' initial particles (re-sampled from
    the scene, so they are right after a restart too).

    In a decomposed run the frames are kept where the particles are gathered, on rank
    ``sim.gather_root`` (on every rank when it is None); every rank makes the same calls (they
    gather), and on the others :meth:`record` returns None, ``frames`` stays empty and
    ``progress`` gets None for the frame.
    """

    def __init__(self, sim, every: int, units: Units = SI, record_now: bool = True):
        every = int(every)
        if every < 1:
            raise ValueError(f"Recorder.every must be a number of steps >= 1, got {every}")
        self.sim, self.every = sim, every
        self.frames: list[Frame] = []
        p = sim.particles()
        if p is None:  # a decomposed run gathering on another rank: the frames are kept there
            self.shared = None
            if record_now:
                self.record()
            return
        model = sim.model
        if model.own is None and all(smp is not None for smp in model.samples):
            samples = model.samples  # one process holds the scene's initial particles already
        else:  # a rank holds its own only; the recorder gathers every particle where it runs
            samples = [b.sample(sim.grid.cell_size, sim.grid.origin) for b in sim.bodies]
        bodies = []
        for b, (start, count) in zip(sim.bodies, sim.body_ranges):
            names = tuple(getattr(b.material, "internal_names", ()) or ())
            nq = int(b.material.n_internal)
            if names and len(names) != nq:
                raise ValueError(f"{type(b.material).__name__}.internal_names has {len(names)} names for "
                                 f"{nq} internal variables")
            bodies.append(BodyInfo(b.name, b.material, b.density, slice(start, start + count), names))
        self.shared = _Shared(
            mass=p["mass"].astype(np.float64),
            body=p["body"],
            x_initial=np.concatenate([s["x"] for s in samples]),
            volume_initial=np.concatenate([s["volume"] for s in samples]),
            bodies=bodies,
            bounds=(np.asarray(sim.grid.lower, float), np.asarray(sim.grid.upper, float)),
            units=units,
            faces={f: (bc if isinstance(bc, str) else bc.kind) for f, bc in sim.grid.boundaries.items()},
        )
        if record_now:
            self.record()

    def record(self) -> Frame | None:
        """Take a frame of the simulation's current state (None on a rank that keeps no frames)."""
        sim = self.sim
        p = sim.particles()
        internal = [sim.internal(i) for i in range(len(sim.bodies))]  # every rank: they gather
        energy_error = sim.particle_energy_error() if sim.config.particle_error else None
        contact = sim.contact_flags()
        if p is None:
            return None
        frame = Frame(step=sim.steps, time=sim.time, x=p["x"], v=p["v"], volume=p["volume"], stress=p["stress"],
                      internal=internal, shared=self.shared, energy_error=energy_error, contact=contact)
        self.frames.append(frame)
        return frame

    def run(self, steps: int, progress: Callable | None = None) -> "Recorder":
        """Advance ``steps`` steps, a frame every ``every`` steps (and one at the end).

        ``progress(sim, frame)`` is called after each frame."""
        steps = int(steps)
        if steps < 0:
            raise ValueError(f"steps must be >= 0, got {steps}")
        comm = getattr(self.sim, "comm", None)
        if comm is None:
            guard = contextlib.nullcontext()
        else:
            from .simulation import _InterruptAtStepBoundary

            # a decomposed run: an interrupt reaching a rank while it records a frame (its
            # gathers) takes effect at the next step boundary the ranks agree on, as one inside a run
            guard = _InterruptAtStepBoundary(comm)
        with guard as stop:
            while steps > 0:
                k = min(self.every, steps)
                self.sim.run(k)
                steps -= k
                frame = self.record()
                if progress is not None:
                    progress(self.sim, frame)
            if stop is not None and stop.agree():
                exc = KeyboardInterrupt(f"Recorder.run interrupted at step {self.sim.steps}, a step boundary")
                exc.every_rank = True
                raise exc
        return self

    def field_range(self, name: str, component=None, frames: Sequence[Frame] | None = None) -> tuple[float, float]:
        """(min, max) of a scalar view of field ``name`` over the frames (for fixed colour limits)."""
        lo, hi = np.inf, -np.inf
        for fr in frames or self.frames:
            s = fr.scalar(name, component)
            s = s[np.isfinite(s)]
            if len(s):
                lo, hi = min(lo, float(s.min())), max(hi, float(s.max()))
        return (lo, hi) if lo <= hi else (0.0, 1.0)

    def write_pvd(self, directory, name: str = "frames", fields: Sequence[str] | None = None,
                  resume: bool = False, lineage: Sequence | None = None) -> str:
        """All frames as ``directory/name/name_NNNN.vtp`` plus ``directory/name.pvd``; with
        ``resume``, continuing the series there (see :func:`write_pvd`)."""
        return write_pvd(self.frames, directory, name, fields, resume=resume, lineage=lineage)


# -- ParaView files ---------------------------------------------------------------------------


def _polydata(frame: Frame, fields: Sequence[str] | None, run: str | None = None):
    import pyvista as pv

    cloud = pv.PolyData(np.ascontiguousarray(frame.x, dtype=np.float64))
    names = list(fields) if fields is not None else frame.available()
    for name in names:
        get_field(name)  # a clear error for an unknown name
        cloud.point_data[name] = frame.field(name)
    cloud.point_data["stress"] = frame.stress.reshape(frame.n, 9).astype(np.float64)
    cloud.point_data["mass"] = frame.mass
    cloud.point_data["volume"] = frame.volume.astype(np.float64)
    cloud.point_data["body"] = frame.body
    cloud.field_data["time"] = np.array([frame.time])
    cloud.field_data["step"] = np.array([frame.step])
    if run is not None:
        cloud.field_data["run"] = np.array([str(run)])
    return cloud


def write_vtp(frame: Frame, path, fields: Sequence[str] | None = None, run: str | None = None) -> str:
    """Write ``frame`` as VTK XML PolyData (binary) at ``path``: one vertex per particle with
    the named ``fields`` (default: every available one) plus ``stress`` (9 components, a
    tensor in ParaView), ``mass``, ``volume`` and ``body`` as point data, and ``time`` and
    ``step`` as field data (and ``run``, the id of the run that wrote it, when given). Values
    are float64. Returns the path."""
    path = os.fspath(path)
    if not path.endswith(".vtp"):
        raise ValueError(f"write_vtp writes .vtp files, got {path!r}")
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    _polydata(frame, fields, run).save(path, binary=True)
    return path


def write_pvd(frames: Sequence[Frame], directory, name: str = "frames", fields: Sequence[str] | None = None,
              resume: bool = False, lineage: Sequence | None = None) -> str:
    """Write each frame to ``directory/name/name_NNNN.vtp`` and the collection
    ``directory/name.pvd`` listing them with their times (ParaView: File > Open the .pvd,
    then play the time series). Returns the .pvd path.

    With ``resume`` (a run resumed from a checkpoint into the folder of the run that wrote it),
    the frames continue the series already in ``name.pvd``: the entries of the run the
    checkpoint continues, at steps and times before the first frame's, stay (one a step: that
    of the latest of the runs, the last listed of one run), files untouched,
    and the frames are numbered after the largest number in use, so that no kept file is ever
    written over. Every other entry is replaced: the frame at the checkpoint's own step, those of
    a run that went further before it was resumed, and those of another run (see ``lineage``).
    An entry whose file is gone, or whose step cannot be told, is dropped. Without ``resume`` the
    collection is written anew. Either way the files of the entries not kept are removed (for
    a ``.pvtp`` entry of :class:`warpmpm.pieces.PieceWriter`, its pieces too), only under
    ``name/``, so that the folder holds the series the ``.pvd`` shows and no stale frames.

    ``lineage``: the runs the frames descend from, ``[(run id, first step), ...]`` oldest
    first, the last the run writing them (the command line keeps it in the checkpoint; a run id
    of None stands for runs that are not known). Each frame records the last id as field data
    ``run``, and ``name.series.json`` beside the ``.pvd`` records each entry's step and run, so
    that a resume tells which entries to keep without reading them: those of a listed run at
    steps from its first step up to the next run's first step (any run's, for a None id).
    Without it, the entries at earlier steps and earlier times are kept, whichever run wrote
    them."""
    if not frames:
        raise ValueError("write_pvd needs at least one frame: record some first")
    directory = os.fspath(directory)
    lineage = _lineage(lineage)
    run = lineage[-1][0]
    kept, dropped = _continue_series(directory, name, resume, frames[0].step, frames[0].time, lineage)
    os.makedirs(os.path.join(directory, name), exist_ok=True)
    # after the numbers in use, and on a resume also after unlisted frames on disk (a series
    # whose .pvd was lost keeps its files: a new frame never writes over one)
    first = _next_number(kept, name, directory if resume else None, listed=set(dropped))
    width = max(4, len(str(first + len(frames) - 1)))
    entries = list(kept)
    for i, fr in enumerate(frames, start=first):
        rel = f"{name}/{name}_{i:0{width}d}.vtp"
        path = write_vtp(fr, os.path.join(directory, rel), fields, run=run)
        entries.append(_Entry(float(fr.time), rel, int(fr.step), run, _stat(path)))
    _pvd_file(directory, name).rewrite([_pvd_line(e) for e in entries])
    _series_index_file(directory, name).rewrite([_series_index_item(e) for e in entries])
    _remove_entries(directory, name, dropped, keep={e.rel for e in entries})
    return os.path.join(directory, f"{name}.pvd")


def _pvd_entries(path) -> list[tuple[float, str]]:
    """The (time, file relative to the ``.pvd``'s folder) entries of the ``.pvd`` collection
    at ``path``, in order; [] when there is none. Raises ``ValueError`` for a file that is no
    readable collection (an entry without a time or a file among them), since a series cannot
    be continued from it."""
    path = os.fspath(path)
    if not os.path.exists(path):
        return []
    try:
        entries = []
        for ds in ET.parse(path).getroot().iter("DataSet"):
            file = ds.get("file")
            if not file:
                raise ValueError("a DataSet has no file attribute")
            if ds.get("timestep") is None:
                raise ValueError(f"the DataSet of {file!r} has no timestep attribute")
            entries.append((float(ds.get("timestep")), file))
        return entries
    except (ET.ParseError, TypeError, ValueError) as exc:
        raise ValueError(f"{path!r} is not a readable .pvd collection ({exc}): remove it, or write into another "
                         f"folder") from None


# -- continuing a series ------------------------------------------------------------------------


@dataclass(frozen=True)
class _Entry:
    """One entry of a series: its time and file (relative to the ``.pvd``'s folder), the step
    and run id (None: not known) of the frame it holds, and the file's (size, mtime_ns) when
    those were recorded, which tells whether the record still describes the file."""

    time: float
    rel: str
    step: int
    run: str | None
    stat: tuple


def _lineage(lineage) -> list[tuple]:
    """``lineage`` as a list of (run id or None, first step); None: one run, not known, from step 0."""
    if not lineage:
        return [(None, 0)]
    out = []
    for item in lineage:
        run, first = item
        out.append((None if run is None else str(run), int(first)))
    return out


def _stat(path: str) -> tuple:
    st = os.stat(path)
    return (int(st.st_size), int(st.st_mtime_ns))


def _series_index_path(directory: str, name: str) -> str:
    return os.path.join(directory, f"{name}.series.json")


def _read_series_index(directory: str, name: str) -> dict:
    """The records of ``name.series.json`` by file; {} when it is missing or unreadable (the
    frames themselves are read then: the index saves the reading, it decides nothing)."""
    import json

    try:
        with open(_series_index_path(directory, name)) as fh:
            frames = json.load(fh)["frames"]
        return frames if isinstance(frames, dict) else {}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _series_index_file(directory: str, name: str) -> "_ClosedList":
    """``name.series.json``: ``{"format": 1, "frames": {rel: {"step", "run", "stat"}, ...}}``."""
    return _ClosedList(_series_index_path(directory, name), '{"format":1,"frames":{', "}}\n", sep=",")


def _series_index_item(entry: _Entry) -> str:
    import json

    record = {"step": entry.step, "run": entry.run, "stat": list(entry.stat)}
    return json.dumps(entry.rel) + ":" + json.dumps(record, separators=(",", ":"))


def _pvd_file(directory: str, name: str) -> "_ClosedList":
    """``name.pvd``, the ``.vtp``/``.pvtp`` files of a series in time (ParaView's collection)."""
    head = ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
            "  <Collection>\n")
    return _ClosedList(os.path.join(directory, f"{name}.pvd"), head, "  </Collection>\n</VTKFile>\n")


def _pvd_line(entry: _Entry) -> str:
    from xml.sax.saxutils import quoteattr

    return (f'    <DataSet timestep={quoteattr(repr(float(entry.time)))} group="" part="0" '
            f"file={quoteattr(entry.rel)}/>\n")


class _ClosedList:
    """A text file that is a head, items and a tail (a ``.pvd``'s closing tags, a JSON object's
    closing braces), whole after every write. :meth:`add` writes the new item and the tail again
    at the tail's offset, in one write, so that adding an item costs the same however many the
    file holds and a run stopped between two adds leaves a readable file. :meth:`rewrite` writes
    it whole to a temporary file renamed over it (a write stopped half-way leaves the old one).
    An add to a file that is not as this object left it (never written by it, or written or
    removed by another since) writes it whole instead, from all the items."""

    def __init__(self, path: str, head: str, tail: str, sep: str = ""):
        self.path, self.head, self.sep = path, head, sep
        self.tail = tail.encode()
        self._left = None  # (inode, size, mtime_ns) of the file as this object last wrote it
        self._count = 0

    def rewrite(self, items: Sequence[str]) -> None:
        tmp = f"{self.path}.{os.getpid()}.tmp"
        with open(tmp, "wb") as fh:
            fh.write(self.head.encode() + self.sep.join(items).encode() + self.tail)
        os.replace(tmp, self.path)
        self._count = len(items)
        self._left = self._now()

    def add(self, item: str, every_item: Callable[[], Sequence[str]]) -> None:
        """Add ``item``; ``every_item()``: all the items, this one last, for a whole write."""
        if self._left is None or self._now() != self._left:
            self.rewrite(every_item())
            return
        text = (self.sep if self._count else "").encode() + item.encode() + self.tail
        with open(self.path, "r+b") as fh:
            fh.seek(self._left[1] - len(self.tail))
            fh.write(text)
        self._count += 1
        self._left = self._now()

    def _now(self):
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return None
        return (st.st_ino, st.st_size, st.st_mtime_ns)


def _entry_facts(directory: str, rel: str, index: dict) -> tuple[int, str | None, tuple] | None:
    """(step, run id, stat) of the frame at ``rel``, from the series index when its record
    still matches the file, else from the file: a ``.pvtp`` of :class:`~warpmpm.pieces.PieceWriter`
    names its step (its run is not known then), a ``.vtp`` records both as field data. None
    when the file is gone or tells no step."""
    path = os.path.join(directory, rel)
    if not os.path.isfile(path):
        return None
    stat = _stat(path)
    record = index.get(rel)
    if (isinstance(record, dict) and isinstance(record.get("step"), int) and record.get("stat") == list(stat)
            and (record.get("run") is None or isinstance(record.get("run"), str))):
        return record["step"], record.get("run"), stat
    if rel.endswith(".pvtp"):
        import re

        found = re.fullmatch(r".*_(\d+)\.pvtp", os.path.basename(rel))
        return (int(found.group(1)), None, stat) if found else None
    import pyvista as pv

    try:
        data = pv.read(path).field_data
    except Exception:  # an unreadable file is as good as a missing one for the series
        return None
    step = data.get("step")
    if step is None or not len(step):
        return None
    run = data.get("run")
    return int(step[0]), (str(run[0]) if run is not None and len(run) else None), stat


def _of_lineage(time: float, step: int, run: str | None, t0: float, step0: int, lineage: list) -> int | None:
    """Which run of ``lineage`` (its index) the frame (``time``, ``step``, ``run``) is one of,
    when it is one of the runs a resumed series continues at step ``step0``, time ``t0``: before
    both, in the steps that run made, from its first step up to the next run's first step, that
    one included (the state the next run started from; an unknown run, on either side, is judged
    by the steps and times only); the latest such run; None when none."""
    if not (step < step0 and time < t0):
        return None
    ends = [first for _, first in lineage[1:]] + [step0]
    found = None
    for k, ((rid, first), end) in enumerate(zip(lineage, ends)):
        if first <= step <= end and (rid is None or run is None or rid == run):
            found = k
    return found


def _continue_series(directory: str, name: str, resume: bool, step: int, time: float, lineage) -> tuple[list, list]:
    """(kept entries, files of the dropped ones) of the series ``directory/name.pvd`` that a
    run writing from ``step`` and ``time`` continues (with ``resume``; else it keeps none): at
    each step the frame of the latest run of ``lineage`` that wrote one there (a run's last
    frame, at the step the next run started from, stays where that run wrote none). An
    unreadable ``.pvd`` is refused with ``resume`` and replaced without it."""
    try:
        earlier = _pvd_entries(os.path.join(directory, f"{name}.pvd"))
    except ValueError:
        if resume:
            raise
        earlier = []  # an unreadable index a new series replaces
    lineage = _lineage(lineage)
    index = _read_series_index(directory, name) if resume and earlier else {}
    best: dict = {}  # step -> (run's index in the lineage, entry)
    dropped = []
    for t, rel in earlier:
        facts = _entry_facts(directory, rel, index) if resume else None
        k = None if facts is None else _of_lineage(t, facts[0], facts[1], float(time), int(step), lineage)
        if k is None:
            dropped.append(rel)
            continue
        entry = _Entry(t, rel, *facts)
        if entry.step in best:
            if best[entry.step][0] > k:  # a later run's frame of this step stays
                dropped.append(rel)
                continue
            dropped.append(best[entry.step][1].rel)
        best[entry.step] = (k, entry)
    kept = sorted((entry for _, entry in best.values()), key=lambda e: (e.step, e.time))
    return kept, dropped


def _next_number(kept: Sequence[_Entry], name: str, directory: str | None = None, listed=frozenset()) -> int:
    """The number of a series' next ``name/name_NNNN.vtp`` file: after the largest in use, and
    with ``directory`` also after those of ``directory/name/`` that the collection does not list
    (``listed``: the files of its entries not kept, which are removed)."""
    import re

    pattern = re.compile(re.escape(name) + r"_(\d+)\.vtp")
    numbers = [int(m.group(1)) for e in kept
               if os.path.dirname(os.path.normpath(e.rel)) == name
               and (m := pattern.fullmatch(os.path.basename(e.rel)))]
    folder = os.path.join(directory, name) if directory is not None else None
    if folder is not None and os.path.isdir(folder):
        gone = {os.path.basename(os.path.normpath(rel)) for rel in listed
                if os.path.dirname(os.path.normpath(rel)) == name}
        numbers += [int(m.group(1)) for f in os.listdir(folder) if f not in gone and (m := pattern.fullmatch(f))]
    return max(numbers) + 1 if numbers else 0


def _remove_entries(directory: str, name: str, rels: Sequence[str], keep=frozenset()) -> None:
    """Remove the files of the entries ``rels`` (a ``.pvtp``'s pieces ``STEM_<rank>.vtp`` too),
    those of the series only (under ``name/``, never a file the collection merely named
    elsewhere) and none of ``keep`` (files the series still lists)."""
    import re

    folder = os.path.join(directory, name)
    keep = {os.path.normpath(k) for k in keep}  # one file may be spelled several ways
    for rel in rels:
        if os.path.normpath(rel) in keep or os.path.dirname(os.path.normpath(rel)) != name:
            continue
        # the file named in the folder itself: the entry's own path could lead elsewhere through
        # a link in it (the system resolves the link before its "..")
        path = os.path.join(folder, os.path.basename(os.path.normpath(rel)))
        if rel.endswith(".pvtp") and os.path.isdir(folder):
            piece = re.compile(re.escape(os.path.basename(rel)[:-len(".pvtp")]) + r"_\d+\.vtp")
            for other in os.listdir(folder):
                if piece.fullmatch(other) and os.path.normpath(f"{name}/{other}") not in keep:
                    os.remove(os.path.join(folder, other))
        if os.path.isfile(path):
            os.remove(path)


def read_pvd(path) -> list[tuple[float, object]]:
    """The (time, ``pyvista.PolyData``) pairs of a ``.pvd`` collection written by :func:`write_pvd`
    or by :class:`warpmpm.pieces.PieceWriter` (whose steps are ``.pvtp`` indexes of one piece a
    rank: each is read as one dataset, the pieces' points one after the other)."""
    import pyvista as pv

    path = os.fspath(path)
    base = os.path.dirname(os.path.abspath(path))
    out = []
    for t, rel in _pvd_entries(path):
        file = os.path.join(base, rel)
        out.append((t, _read_pvtp(file) if file.endswith(".pvtp") else pv.read(file)))
    return out


def _read_pvtp(path: str):
    """A ``.pvtp`` index and its pieces as one ``pyvista.PolyData`` (pyvista reads no ``.pvtp``)."""
    import pyvista as pv
    import vtk

    if not os.path.exists(path):
        raise FileNotFoundError(path)
    reader = vtk.vtkXMLPPolyDataReader()
    reader.SetFileName(path)
    reader.Update()
    return pv.wrap(reader.GetOutput())


# -- energy plots -------------------------------------------------------------------------------


def time_axis(units: Units, t_end: float) -> tuple[float, str]:
    """``(factor, label)`` for a time axis: plot ``factor * t`` under ``label``. Runs in seconds
    shorter than a second are shown in ms; a scene without units gets the bare "time". Every
    figure of a run uses it, so that they all show time in one unit."""
    unit = units.time
    if unit == "s" and 0 < t_end < 1.0:
        return 1e3, "time [ms]"
    return 1.0, f"time [{unit}]" if unit and unit != "-" else "time"


def _unit_label(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit and unit != "-" else name


def save_figure(fig, path: str, dpi: int) -> None:
    """``fig.savefig(path, dpi=dpi)`` without matplotlib's note that placing a legend on a long
    run's curves takes a while."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Creating legend with loc")
        fig.savefig(path, dpi=dpi)


def plot_energy(ledger, path, title: str = "", units: Units = SI) -> str:
    """PNG of the energy ledger against time: (top) kinetic, strain and total energy;
    (middle) the cumulative total error (Eq. 17) and dissipated energy; (bottom) the
    cumulative interpolation (Eq. 18) and algorithm (Eq. 19) errors and their sum, the total
    error with its sign turned (Eq. 17): the two can be large and of opposite sign while the
    energy is kept, and the sum shows that. The last two panels are over the initial energy; time is in
    the unit :func:`time_axis` picks. Returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = ledger.terms()
    if len(t["time"]) == 0:
        raise ValueError("the ledger holds no step yet: run the simulation first")
    e0 = ledger.energy_initial if ledger.energy_initial > 0 else max(float(np.max(np.abs(t["total"]))), 1e-300)
    per = "cumulative / initial" if ledger.energy_initial > 0 else "cumulative / max |total|"  # (zero at the start)
    scale, time_label = time_axis(units, float(t["time"][-1]))
    time = t["time"] * scale
    fig, (a, b, c) = plt.subplots(3, 1, figsize=(7, 7.5), sharex=True, constrained_layout=True)
    for key in ("kinetic", "strain", "total"):
        a.plot(time, t[key], label=key, lw=1.2)
    if np.any(t["cum_dissipation"] != 0):
        a.plot(time, t["total"] - t["cum_dissipation"], "--", label="total − dissipated", lw=1.0)
    a.set_ylabel(_unit_label("energy", units.energy))
    b.plot(time, t["cum_error"] / e0, label="total error (Eq. 17)", lw=1.2, color="C3")
    if np.any(t["cum_dissipation"] != 0):
        b.plot(time, t["cum_dissipation"] / e0, label="dissipated", lw=1.2, color="C4")
    b.set_ylabel(per)
    interpolation, algorithm = t["cum_interpolation"] / e0, t["cum_algorithm"] / e0
    c.plot(time, interpolation, label="interpolation error (Eq. 18)", lw=1.2)
    c.plot(time, algorithm, label="algorithm error (Eq. 19)", lw=1.2)
    c.plot(time, interpolation + algorithm, label="their sum (= −total error, Eq. 17)", lw=1.4, color="black")
    c.set_ylabel(per)
    c.set_xlabel(time_label)
    big = max(float(np.max(np.abs(interpolation))), float(np.max(np.abs(algorithm))))
    if big > 0 and float(np.max(np.abs(interpolation + algorithm))) < 0.25 * big:
        c.text(0.01, 0.04, "the two errors cancel: their sum stays small", transform=c.transAxes, fontsize=8,
               color="black", va="bottom")
    for ax in (a, b, c):
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
    if title:
        a.set_title(title)
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path
