"""Loads on particles: point loads, surface tractions and pressures, each with a time function.

A load gives each particle of a body a base force F_p (force units, shape (n, 3)); at the
start of every step its time function g(t) scales it, and the step scatters the sum of
g(t) F_p to the nodes as external force, f_ext,v = Σ_p S_vp g(t) F_p, beside the body force
m_v g. The energy ledger books it as external work with the body force (``w_ext``,
Σ_v f_ext·½(v⁰ + v¹)Δt, and ``g_ext``), so the balance of kinetic + strain energy against
work and the paper's error terms still closes (:mod:`warpmpm.energy`). A scene without loads
allocates and launches nothing for them.

Surface loads act on a body's boundary particles: those within half a particle spacing of a
face of the body's bounding box, each carrying the area V_p^(2/3) of its cubic particle domain,
so that a face sampled on the body's lattice carries traction × the face's area in total.
Each acts at its particle's face, x_p + ½ h n (h = V_p^(1/3), n the outward normal), not at
its centre: the shape functions then hand the whole load to the nodes of the body's surface
instead of a share of it to the nodes half a particle inside (with linear hats a quarter of
it, which the last cell's stress then misses). A traction's direction is fixed in space; a
:class:`Pressure` with ``follower=True`` turns and stretches with the surface instead: its
force is Nanson's −p J F⁻ᵀ N A₀ and its point of action x_p + F d₀, with F the particle's
deformation gradient, so it needs a material that carries F
(``Material.deformation_gradient``, e.g. :class:`~materials.NeoHookean`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Literal, Sequence

import numpy as np

from .checks import positive, real_array, vec3

__all__ = ["TimeFunction", "Load", "PointLoad", "Traction", "Pressure", "FACES"]

FACES = ("x-", "x+", "y-", "y+", "z-", "z+")


@dataclass(frozen=True)
class TimeFunction:
    """A load's factor g(t) (dimensionless) of the simulated time t (time units).

    Attributes:
        kind: ``"constant"`` g = 1; ``"ramp"`` g = min(t / duration, 1); ``"smooth"`` the
            smooth step g = s²(3 − 2s), s = min(t / duration, 1), whose rate starts and ends at
            zero (no shock at either end); ``"table"`` linear interpolation in (``times``,
            ``values``), held constant outside them.
        duration: rise time of ``"ramp"`` and ``"smooth"`` (time units, > 0).
        times, values: the table (increasing times; finite values).

    :meth:`tabulate` turns any function of time into a table, evaluated on the host.
    """

    kind: Literal["constant", "ramp", "smooth", "table"] = "constant"
    duration: float = 1.0
    times: tuple[float, ...] = ()
    values: tuple[float, ...] = ()

    def __post_init__(self):
        if self.kind not in ("constant", "ramp", "smooth", "table"):
            raise ValueError(f"TimeFunction.kind must be 'constant', 'ramp', 'smooth' or 'table', got {self.kind!r}")
        object.__setattr__(self, "duration", positive(self.duration, "TimeFunction.duration"))
        if self.kind == "table":
            t = real_array(self.times, "TimeFunction.times", (None,))
            g = real_array(self.values, "TimeFunction.values", (None,))
            if len(t) < 2 or len(t) != len(g):
                raise ValueError(f"TimeFunction: a table needs at least two times and as many values, got {len(t)} "
                                 f"times and {len(g)} values")
            if np.any(np.diff(t) <= 0):
                raise ValueError("TimeFunction.times must increase strictly")
            object.__setattr__(self, "times", tuple(t.tolist()))
            object.__setattr__(self, "values", tuple(g.tolist()))
        elif self.times or self.values:
            raise ValueError(f"TimeFunction: times and values belong to kind 'table', not {self.kind!r}")

    @staticmethod
    def tabulate(func: Callable[[float], float], t_end: float, samples: int = 1024) -> "TimeFunction":
        """A ``"table"`` of ``func`` sampled at ``samples`` evenly spaced times in [0, t_end]."""
        if not callable(func):
            raise TypeError(f"TimeFunction.tabulate needs a function of time, got {func!r}")
        t_end = positive(t_end, "TimeFunction.tabulate t_end")
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 2:
            raise ValueError(f"TimeFunction.tabulate samples must be an integer >= 2, got {samples!r}")
        times = np.linspace(0.0, t_end, samples)
        values = [func(float(t)) for t in times]
        return TimeFunction("table", times=tuple(times.tolist()), values=tuple(real_array(
            values, "TimeFunction.tabulate: the function's values", (samples,)).tolist()))

    def __call__(self, t: float) -> float:
        """g(t) on the host (the kernels evaluate the same formulas)."""
        if self.kind == "constant":
            return 1.0
        if self.kind == "table":
            return float(np.interp(t, self.times, self.values))
        s = min(max(t / self.duration, 0.0), 1.0)
        return s if self.kind == "ramp" else s * s * (3.0 - 2.0 * s)


def _time(time) -> TimeFunction:
    if time is None:
        return TimeFunction()
    if not isinstance(time, TimeFunction):
        raise TypeError(f"a load's time must be a warpmpm.TimeFunction (or None: constant), got {time!r}")
    return time


class Load:
    """Base of the loads. ``body``: the index of the body it acts on, or its name; ``time``: its
    :class:`TimeFunction`. Subclasses give :meth:`forces`."""

    body: int | str
    time: TimeFunction

    def body_index(self, bodies) -> int:
        if isinstance(self.body, str):
            names = [b.name for b in bodies]
            if self.body not in names:
                raise ValueError(f"{type(self).__name__}: no body named {self.body!r}; the bodies are {names}")
            return names.index(self.body)
        if isinstance(self.body, bool) or not isinstance(self.body, (int, np.integer)) or not 0 <= self.body < len(bodies):
            raise ValueError(f"{type(self).__name__}.body must be a body's index 0..{len(bodies) - 1} or its name, "
                             f"got {self.body!r}")
        return int(self.body)

    #: whether the force follows the surface's deformation (Nanson's formula with the particle's F)
    follower: bool = False

    def forces(self, body, sample: dict) -> np.ndarray:
        """Base force F_p of each of the body's particles (force units), shape (n_body, 3)."""
        raise NotImplementedError

    def offsets(self, body, sample: dict) -> np.ndarray | None:
        """Where on each particle the force acts, from its centre (length), shape (n_body, 3);
        None: at the centre."""
        return None


@dataclass(frozen=True)
class PointLoad(Load):
    """A force on chosen particles of a body.

    Attributes:
        body: index or name of the body.
        force: the total force (3 numbers, force units), shared equally by the chosen particles.
        particles: which particles: indices into the body's particles, or a function of their
            positions (n, 3) returning a boolean mask; None: the particle nearest ``at``.
        at: a position (length), with ``particles=None``.
        time: the :class:`TimeFunction` (None: constant).
    """

    body: int | str
    force: tuple[float, float, float]
    particles: Sequence[int] | Callable | None = None
    at: tuple[float, float, float] | None = None
    time: TimeFunction | None = None

    def __post_init__(self):
        object.__setattr__(self, "force", tuple(vec3(self.force, "PointLoad.force").tolist()))
        object.__setattr__(self, "time", _time(self.time))
        if (self.particles is None) == (self.at is None):
            raise ValueError("PointLoad: give either particles (indices or a selector) or at (a position)")
        if self.at is not None:
            object.__setattr__(self, "at", tuple(vec3(self.at, "PointLoad.at").tolist()))

    def forces(self, body, sample):
        x = sample["x"]
        n = len(x)
        if self.at is not None:
            chosen = np.zeros(n, dtype=bool)
            chosen[int(np.argmin(np.linalg.norm(x - np.asarray(self.at), axis=1)))] = True
        elif callable(self.particles):
            chosen = np.asarray(self.particles(x.copy()))
            if chosen.shape != (n,) or chosen.dtype != bool:
                raise ValueError(f"PointLoad.particles(x) must return a boolean mask of shape ({n},), got "
                                 f"{chosen.dtype} of shape {chosen.shape}")
        else:
            idx = np.asarray(self.particles)
            if idx.ndim != 1 or idx.dtype.kind not in "iu" or idx.size == 0 or np.any((idx < 0) | (idx >= n)):
                raise ValueError(f"PointLoad.particles must be indices 0..{n - 1} of body {body.name!r}'s "
                                 f"particles, got {self.particles!r}")
            chosen = np.zeros(n, dtype=bool)
            chosen[idx] = True
        count = int(chosen.sum())
        if count == 0:
            raise ValueError(f"PointLoad on body {body.name!r}: no particle chosen")
        out = np.zeros((n, 3))
        out[chosen] = np.asarray(self.force) / count
        return out


def _face_particles(body, sample, face: str, who: str):
    """(mask of the particles on ``face`` of the body's bounding box, their areas V^(2/3), the
    face's outward normal)."""
    if face not in FACES:
        raise ValueError(f"{who}.face must be one of {', '.join(FACES)}, got {face!r}")
    x, vol = sample["x"], sample["volume"]
    axis, sign = "xyz".index(face[0]), (1.0 if face[1] == "+" else -1.0)
    h = vol ** (1.0 / 3.0)  # spacing of a cubic particle domain
    coord = x[:, axis]
    edge = coord.max() if sign > 0 else coord.min()
    chosen = np.abs(coord - edge) < 0.5 * h
    normal = np.zeros(3)
    normal[axis] = sign
    return chosen, h * h, normal


@dataclass(frozen=True)
class Traction(Load):
    """A traction (force per area, stress units) on a face of a body's bounding box.

    Attributes:
        body: index or name of the body.
        face: ``"x-"``, ``"x+"``, ``"y-"``, ``"y+"``, ``"z-"`` or ``"z+"``.
        traction: the traction vector (3 numbers, stress units), fixed in space.
        time: the :class:`TimeFunction` (None: constant).
    """

    body: int | str
    face: str
    traction: tuple[float, float, float]
    time: TimeFunction | None = None

    def __post_init__(self):
        object.__setattr__(self, "traction", tuple(vec3(self.traction, "Traction.traction").tolist()))
        object.__setattr__(self, "time", _time(self.time))
        if self.face not in FACES:
            raise ValueError(f"Traction.face must be one of {', '.join(FACES)}, got {self.face!r}")

    def _vector(self, normal):
        return np.asarray(self.traction)

    def forces(self, body, sample):
        chosen, area, normal = _face_particles(body, sample, self.face, type(self).__name__)
        out = np.zeros((len(sample["x"]), 3))
        out[chosen] = area[chosen, None] * self._vector(normal)[None, :]
        return out

    def offsets(self, body, sample):
        chosen, area, normal = _face_particles(body, sample, self.face, type(self).__name__)
        out = np.zeros((len(sample["x"]), 3))
        out[chosen] = 0.5 * np.sqrt(area[chosen, None]) * normal[None, :]  # half the spacing h = √area
        return out


@dataclass(frozen=True)
class Pressure(Traction):
    """A pressure (stress units, > 0 pushes into the body) on a face of a body's bounding box:
    the traction −p n, n the face's outward normal.

    ``follower=True``: n turns and the area stretches with the surface (Nanson's formula with each
    particle's deformation gradient; the body's material must carry F, see the module docstring).
    """

    body: int | str
    face: str
    pressure: float = 0.0
    traction: tuple[float, float, float] = (0.0, 0.0, 0.0)
    time: TimeFunction | None = None
    follower: bool = False

    def __post_init__(self):
        if not isinstance(self.follower, (bool, np.bool_)):
            raise TypeError(f"Pressure.follower must be True or False, got {self.follower!r}")
        p = real_array(self.pressure, "Pressure.pressure")
        if p.shape != () or not math.isfinite(float(p)):
            raise ValueError(f"Pressure.pressure must be one finite number, got {self.pressure!r}")
        object.__setattr__(self, "pressure", float(p))
        super().__post_init__()

    def _vector(self, normal):
        return -self.pressure * normal
