"""Loads on particles: point loads, surface tractions and pressures, each with a time function.

A load gives each particle of a body a base force F_p (force units, shape (n, 3)); in every
step its time function g(t), taken at the step's midpoint t + ½Δt (the midpoint rule for the
step's impulse ∫ g dt: exact for a ramp, second order for any smooth g), scales it, and the
step scatters the sum of g F_p to the nodes as external force, f_ext,v = Σ_p S_vp g F_p, beside the body force
m_v g. The energy ledger books it as external work with the body force (``w_ext``,
Σ_v f_ext·½(v⁰ + v¹)Δt, and ``g_ext``), so the balance of kinetic + strain energy against
work and the paper's error terms still closes (:mod:`warpmpm.energy`). A scene without loads
allocates and launches nothing for them.

Surface loads act on a body's boundary particles: those within half a particle spacing of a
face of the body's bounding box, each carrying the area V_p^(2/3) of its cubic particle domain
(with kx × ky × kz particles a cell, the face of its box-shaped domain Δx/k_a along axis a),
so that a face sampled on the body's lattice carries traction × the face's area in total.
Each acts at its particle's face, x_p + ½ h n (h = V_p^(1/3), n the outward normal), not at
its centre: the shape functions then hand the whole load to the nodes of the body's surface
instead of a share of it to the nodes half a particle inside (with linear hats a quarter of
it, which the last cell's stress then misses). With uGIMP the face is a surface, not a particle
domain: along the axes it faces it takes the hat's weights N_v(x_f) (GIMP's ∮ t N_v dS), for
which the uniform stress σ·n = t is in equilibrium; uGIMP's own weights at x_f would give the
node beyond the face, whose mass is the face particle's far tail, an excess force that
accelerates it far beyond the body (booked as work, lost as interpolation error). The quadratic
B-spline is the hat averaged over a cell (uGIMP with domains a cell wide, k = Δx/h of them
overlapping along the normal), so its face particles share the load among the hat's weights
at the domain faces of the k outermost layers, x_p + (½Δx − j h) n, j < k, within their own
stencil (a point of action more than half a cell off its particle: the spline's weights at the
point): again the uniform stress σ·n = t is in equilibrium, and the node beyond the face gets
a share that vanishes with its mass (the spline's own weights at the face stay finite as that
mass vanishes: a force over nothing, booked as work). A traction's direction is fixed in space; a
:class:`Pressure` with ``follower=True`` turns and stretches with the surface instead: its
force is Nanson's −p J F⁻ᵀ N A₀ and its point of action x_p + F d₀, with F the particle's
deformation gradient, so it needs a material that carries F
(``Material.deformation_gradient``, the slot of its displacement gradient H = F − I, read as
F = I + H; e.g. :class:`~materials.NeoHookean`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Literal, Sequence

import numpy as np

from .checks import positive, real_array, vec3

__all__ = ["TimeFunction", "Load", "PointLoad", "BodyForce", "Traction", "Pressure", "FACES"]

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
            if names.count(self.body) > 1:
                raise ValueError(f"{type(self).__name__}: {names.count(self.body)} bodies are named {self.body!r}: give "
                                 f"them distinct Body(name=...), or name the body by its index")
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
            dist = np.linalg.norm(x - np.asarray(self.at), axis=1)
            k = int(np.argmin(dist))
            # a point on the body lies within its nearest particle's domain, or between domains at a
            # curved surface: within √3 of the domain's longest edge (Δx / min k_a for kx × ky × kz
            # particles a cell); farther off is a mistake, not a load on the nearest particle
            reach = math.sqrt(3.0) * _longest_edge(body, float(sample["volume"][k]))
            if dist[k] > reach:
                raise ValueError(f"PointLoad.at {list(self.at)} is {dist[k]:.3g} from the nearest particle of body "
                                 f"{body.name!r} (at {x[k].tolist()}), more than √3 times its domain's longest edge "
                                 f"({reach:.3g}): give a point on the body")
            chosen[k] = True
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
            if len(np.unique(idx)) < len(idx):  # the force is shared by the particles, not by the list's entries
                raise ValueError(f"PointLoad.particles lists a particle more than once ({self.particles!r}): give "
                                 f"each once")
            chosen = np.zeros(n, dtype=bool)
            chosen[idx] = True
        count = int(chosen.sum())
        if count == 0:
            raise ValueError(f"PointLoad on body {body.name!r}: no particle chosen")
        out = np.zeros((n, 3))
        out[chosen] = np.asarray(self.force) / count
        return out


@dataclass(frozen=True)
class BodyForce(Load):
    """A body force m_p a on every particle of a body, with a time function: gravity ramped in
    for a quasi-static start (``PhysicsConfig(gravity=(0, 0, 0))`` and
    ``BodyForce(body, (0, 0, -9.81), time=TimeFunction("smooth", t_ramp))``), or any other
    acceleration field that is uniform over the body.

    Attributes:
        body: index or name of the body.
        acceleration: the acceleration a (3 numbers, length/time²).
        time: the :class:`TimeFunction` (None: constant).
    """

    body: int | str
    acceleration: tuple[float, float, float]
    time: TimeFunction | None = None

    def __post_init__(self):
        object.__setattr__(self, "acceleration", tuple(vec3(self.acceleration, "BodyForce.acceleration").tolist()))
        object.__setattr__(self, "time", _time(self.time))

    def forces(self, body, sample):
        return sample["mass"][:, None] * np.asarray(self.acceleration)[None, :]


def _longest_edge(body, volume: float) -> float:
    """The longest edge of a particle's domain of ``volume``: Δx / min k_a for a lattice body of
    kx × ky × kz particles a cell (Δx = (V kx ky kz)^(1/3)), V^(1/3) for Points."""
    from .geometry import Points, particles_per_cell

    if isinstance(body.shape, Points):
        return float(np.cbrt(volume))
    k = particles_per_cell(body.ppc)
    return float(np.cbrt(volume * float(np.prod(k))) / float(np.min(k)))


def _surface(body, sample, face, points, areas, who: str):
    """The loaded particles of a surface load: (mask (n,), area vectors A_p = area × outward
    normal (n, 3), points of action relative to the particles (n, 3))."""
    from .geometry import Cylinder, Points, Sphere, particles_per_cell

    x, vol = sample["x"], sample["volume"]
    n = len(x)
    h = vol ** (1.0 / 3.0)  # spacing of a cubic particle domain
    A, d = np.zeros((n, 3)), np.zeros((n, 3))
    if points is not None:
        pts = real_array(points, f"{who}.points", (None, 3))
        av = real_array(areas, f"{who}.areas (area vectors: area × outward normal, one a point)", (len(pts), 3))
        nearest = np.empty(len(pts), dtype=np.int64)
        for i in range(0, len(pts), 256):  # in blocks: the distance table of all points at once can be huge
            block = pts[i:i + 256]
            nearest[i:i + 256] = np.argmin(np.sum((x[None, :, :] - block[:, None, :]) ** 2, axis=2), axis=1)
        far = np.linalg.norm(pts - x[nearest], axis=1) > h[nearest]
        if np.any(far):
            k = int(np.argmax(far))
            raise ValueError(f"{who}: point {k} at {pts[k].tolist()} is {np.linalg.norm(pts[k] - x[nearest[k]]):.3g} "
                             f"from the nearest particle of body {body.name!r}, more than its spacing "
                             f"{h[nearest[k]]:.3g}: give points on the body's surface")
        if len(np.unique(nearest)) < len(nearest):
            raise ValueError(f"{who}: two of the points are nearest the same particle of body {body.name!r}: give at "
                             f"most one point a particle (merge their area vectors)")
        chosen = np.zeros(n, dtype=bool)
        chosen[nearest] = True
        A[nearest], d[nearest] = av, pts - x[nearest]
        return chosen, A, d
    if face in FACES:
        axis, sign = "xyz".index(face[0]), (1.0 if face[1] == "+" else -1.0)
        coord = x[:, axis]
        edge = coord.max() if sign > 0 else coord.min()
        depth, area = h, h**2
        k = particles_per_cell(body.ppc)
        if not isinstance(body.shape, Points) and np.any(k != k[0]):
            # kx × ky × kz particles a cell: a domain Δx/k_a along each axis, Δx = (V_p kx ky kz)^(1/3),
            # so the face's depth and area are not those of a cube of the particle's volume
            depth = np.cbrt(vol * float(np.prod(k))) / float(k[axis])
            area = vol / depth
        chosen = np.abs(coord - edge) < 0.5 * depth
        A[chosen, axis] = sign * area[chosen]
        d[chosen, axis] = sign * 0.5 * depth[chosen]
        return chosen, A, d
    if face != "surface":
        raise ValueError(f"{who}.face must be one of {', '.join(FACES)} (a face of the body's bounding box) or "
                         f"'surface' (a Sphere's surface, a Cylinder's curved side), got {face!r}")
    shape = body.shape
    if isinstance(shape, Sphere):
        r = x - np.asarray(shape.center, float)
        dist = np.linalg.norm(r, axis=1)
        area = 4.0 * math.pi * shape.radius**2
    elif isinstance(shape, Cylinder):
        a = shape._axis()
        rel = x - np.asarray(shape.base, float)
        r = rel - np.outer(rel @ a, a)
        dist = np.linalg.norm(r, axis=1)
        area = 2.0 * math.pi * shape.radius * shape.length
    else:
        raise ValueError(f"{who}: face 'surface' needs a body shaped as a Sphere or Cylinder, body {body.name!r} is a "
                         f"{type(shape).__name__}: use a face of its bounding box ({', '.join(FACES)}) or points and "
                         f"areas")
    # the outermost shell of particles, one spacing deep, shares the surface's area: equally, but
    # for the least change w_p = w (1 + n_p·λ) that makes the area vectors sum to zero, as a
    # closed surface's (a cylinder's side's) do. A lattice's shell is not symmetric about a centre
    # off the lattice: equal shares pushed a sphere under uniform pressure by 1-2 % of p × area,
    # and a cylinder by 6 %
    chosen = dist > shape.radius - h
    if not np.any(chosen):
        raise ValueError(f"{who}: no particle of body {body.name!r} lies within a particle spacing of its surface")
    normal = r[chosen] / dist[chosen, None]
    share = 1.0 + normal @ (-np.linalg.pinv(normal.T @ normal) @ normal.sum(axis=0))
    if not np.all(share > 0):  # (a shell too coarse or lopsided to balance: equal shares)
        share = np.ones(len(normal))
    A[chosen] = (area * share / share.sum())[:, None] * normal
    d[chosen] = (shape.radius - dist[chosen, None]) * normal
    return chosen, A, d


@dataclass(frozen=True)
class Traction(Load):
    """A traction (force per area, stress units) on part of a body's surface.

    Attributes:
        body: index or name of the body.
        face: where: ``"x-"``, ``"x+"``, ``"y-"``, ``"y+"``, ``"z-"`` or ``"z+"`` (a face of the
            body's bounding box, each particle on it carrying its face's area h², h = V_p^(1/3), or
            with kx × ky × kz particles a cell its domain's face, V_p k_a / (V_p kx ky kz)^(1/3));
            ``"surface"`` (a :class:`~warpmpm.geometry.Sphere` body's surface or a
            :class:`~warpmpm.geometry.Cylinder`'s curved side, shared equally by the outermost
            shell of particles); or None with ``points``.
        traction: the traction vector (3 numbers, stress units), fixed in space.
        time: the :class:`TimeFunction` (None: constant).
        points, areas: an explicit surface: points (m, 3) (length) and their area vectors
            (m, 3) (area × outward normal, length²); each point loads the particle nearest it,
            acting at the point.
    """

    body: int | str
    face: str | None = None
    traction: tuple[float, float, float] = (0.0, 0.0, 0.0)
    time: TimeFunction | None = None
    points: object = None
    areas: object = None

    def __post_init__(self):
        object.__setattr__(self, "traction", tuple(vec3(self.traction, "Traction.traction").tolist()))
        object.__setattr__(self, "time", _time(self.time))
        self._check_where()

    def _check_where(self):
        who = type(self).__name__
        if (self.points is None) != (self.areas is None):
            raise ValueError(f"{who}: give points and areas together (an explicit surface), or neither")
        if self.points is not None:
            if self.face is not None:
                raise ValueError(f"{who}: give a face or points and areas, not both")
            pts = real_array(self.points, f"{who}.points", (None, 3))
            av = real_array(self.areas, f"{who}.areas (area vectors, one a point)", (len(pts), 3))
            if len(pts) == 0 or not np.any(av):
                raise ValueError(f"{who}: the points and areas load nothing ({len(pts)} points, area vectors all "
                                 f"zero or none): give at least one point with a non-zero area vector")
        elif self.face not in FACES + ("surface",):
            raise ValueError(f"{who}.face must be one of {', '.join(FACES)} or 'surface', or give points and areas; "
                             f"got face={self.face!r}")

    def _force(self, A):
        return np.linalg.norm(A, axis=1)[:, None] * np.asarray(self.traction)[None, :]

    def forces(self, body, sample):
        chosen, A, _ = _surface(body, sample, self.face, self.points, self.areas, type(self).__name__)
        out = np.zeros((len(sample["x"]), 3))
        out[chosen] = self._force(A[chosen])
        return out

    def offsets(self, body, sample):
        return _surface(body, sample, self.face, self.points, self.areas, type(self).__name__)[2]

    def __repr__(self):
        where = f"face={self.face!r}" if self.points is None else f"{len(np.asarray(self.points))} points"
        return f"{type(self).__name__}(body={self.body!r}, {where}, {self._what()}, time={self.time})"

    def _what(self):
        return f"traction={self.traction}"


@dataclass(frozen=True)
class Pressure(Traction):
    """A pressure (stress units, > 0 pushes into the body) on part of a body's surface (``face``
    or ``points`` and ``areas``, as for :class:`Traction`): the force −p A_p, A_p a particle's
    area vector (area × outward normal).

    ``follower=True``: the normal turns and the area stretches with the surface (Nanson's formula
    with each particle's deformation gradient; the body's material must carry F, see the module
    docstring).
    """

    body: int | str
    face: str | None = None
    pressure: float = 0.0
    traction: tuple[float, float, float] = (0.0, 0.0, 0.0)
    time: TimeFunction | None = None
    follower: bool = False
    points: object = None
    areas: object = None

    def __post_init__(self):
        if not (isinstance(self.traction, tuple) and self.traction == (0.0, 0.0, 0.0)):
            # the field it inherits comes third: Pressure(body, face, p) would set it, not the pressure
            raise TypeError(f"Pressure takes its pressure by keyword, and no traction (got traction={self.traction!r}): "
                            f"write Pressure(body, face, pressure=p), or Traction(body, face, (tx, ty, tz))")
        if not isinstance(self.follower, (bool, np.bool_)):
            raise TypeError(f"Pressure.follower must be True or False, got {self.follower!r}")
        p = real_array(self.pressure, "Pressure.pressure")
        if p.shape != () or not math.isfinite(float(p)):
            raise ValueError(f"Pressure.pressure must be one finite number, got {self.pressure!r}")
        object.__setattr__(self, "pressure", float(p))
        super().__post_init__()

    def _force(self, A):
        return -self.pressure * A

    def _what(self):
        return f"pressure={self.pressure}" + (", follower" if self.follower else "")
