"""Bodies (a shape filled with one material) and the particle state as arrays.

The particle state is a structure of arrays on one device. Bodies are stored one after
another, so each body's particles form a contiguous range; internal variables exist only
for bodies whose material declares some.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Union

import numpy as np
import warp as wp

from .checks import real, real_array
from .geometry import Box, Cylinder, Points, Sphere, fill, fill_slabs, particles_per_cell
from .material import Material, check_parameters, checked_n_internal, checked_wave_speed
from .precision import Precision

__all__ = ["Body", "ParticleState", "VelocityField"]

VelocityField = Union[tuple, Callable[[np.ndarray], np.ndarray]]


@dataclass(frozen=True, eq=False)
class Body:
    """A body: a shape filled with particles of one material.

    Attributes:
        shape: a :class:`~warpmpm.geometry.Box`, ``Sphere``, ``Cylinder`` or ``Points``.
        material: a :class:`~warpmpm.material.Material`.
        density: mass density ρ (mass/length³), > 0; particle mass m_p = ρ V_p.
        ppc: particles per cell per axis (int or three ints); ignored for ``Points``.
        velocity: initial velocity (length/time): a 3-vector, or a function mapping
            positions (n, 3) to velocities (n, 3).
        stress: initial Cauchy stress (stress units): None (zero), a 3x3 symmetric matrix,
            or a function mapping positions (n, 3) to stresses (n, 3, 3).
        name: label used in messages and outputs.
        internal: initial internal variables of the material, in place of
            ``material.initial_internal``: None, ``n_internal`` numbers for every particle, or a
            function mapping positions (n, 3) to an array (n, n_internal) (e.g. a pre-stretched
            deformation gradient of a :class:`~materials.NeoHookean` body, given as its displacement
            gradient H = F − I: ``NeoHookean.internal_of(F)``). A material whose
            stress is a function of its internal variables (``material.stress_of_internal``)
            starts from that stress unless ``stress`` is given. For a material that carries F
            (``material.deformation_gradient``, the slot of H = F − I), ``shape`` and ``density``
            describe the reference configuration: a particle's mass is ρ₀ V⁰ and its volume
            starts at det F₀ V⁰ = det(I + H₀) V⁰.
    """

    shape: object
    material: Material
    density: float
    ppc: int | tuple[int, int, int] = 2
    velocity: VelocityField = (0.0, 0.0, 0.0)
    stress: object = None
    name: str = "body"
    internal: object = None

    def __post_init__(self):
        if not isinstance(self.name, str):
            raise TypeError(f"Body.name must be a string, got {self.name!r}")
        who = f"Body {self.name!r}"
        if not isinstance(self.shape, (Box, Sphere, Cylinder, Points)):
            raise TypeError(f"{who}: shape must be a warpmpm Box, Sphere, Cylinder or Points, got {self.shape!r}")
        if not isinstance(self.material, Material):
            hint = (" (materials are objects, not names: e.g. materials.Hypoelastic(E=..., nu=...))"
                    if isinstance(self.material, str) else "")
            raise TypeError(f"{who}: material must be a warpmpm.Material, got {self.material!r}{hint}")
        density = real(self.density, f"{who}: density")
        if not (math.isfinite(density) and density > 0):
            raise ValueError(f"{who}: density must be > 0 (a finite mass per volume), got {self.density!r}")
        # the material's host-side hooks, checked here so that a bad one stops the scene at
        # its construction, naming the body, rather than deep inside the solver
        check_parameters(self.material, self.name)
        checked_n_internal(self.material, self.name)
        checked_wave_speed(self.material, density, self.name)
        if not isinstance(self.shape, Points):
            try:
                particles_per_cell(self.ppc)
            except (TypeError, ValueError) as e:
                raise type(e)(f"{who}: {e}") from None
        if not callable(self.velocity):
            real_array(self.velocity, f"{who}: velocity (a 3-vector, or a function of the positions (n, 3))", (3,))
        if self.stress is not None and not callable(self.stress):
            s = real_array(self.stress, f"{who}: stress (None, a 3x3 matrix, or a function of the positions (n, 3))",
                           (3, 3))
            if not np.allclose(s, s.T):
                raise ValueError(f"{who}: the initial stress must be symmetric, got {s.tolist()}")

    def sample(self, cell_size: float, origin) -> dict[str, np.ndarray]:
        """Particles of this body: positions, volumes, masses, velocities, stresses (float64)."""
        x, vol = fill(self.shape, cell_size, self.ppc, origin)
        return self.sample_at(x, vol)

    def slabs(self, cell_size: float, origin, planes: int | None = None):
        """:meth:`sample`'s particles slab by slab (:func:`~warpmpm.geometry.fill_slabs`), so that
        a body is visited holding one slab at a time: yields ``(first, x, vol)``, the slab's
        first index in the body, its positions (k, 3) (length) and base volumes (k,) (length³);
        :meth:`sample_at` gives their fields."""
        return fill_slabs(self.shape, cell_size, self.ppc, origin, planes)

    def sample_at(self, x: np.ndarray, vol: np.ndarray, first: int = 0, index=None) -> dict[str, np.ndarray]:
        """The fields of :meth:`sample` for some of the body's particles: positions ``x`` (k, 3)
        (length) with their base volumes ``vol`` (k,) (length³), the body's particles
        ``first`` .. ``first + k - 1`` when given in order, else ``index`` (k,), their indices
        in the body (message indices name them so).

        The velocity, stress and internal functions of a body must be elementwise functions of
        the positions (a particle's value depends on its own position only): a decomposed run
        evaluates them on each rank's particles, slab by slab, and relies on getting the values
        of one call over the whole body."""
        name = _namer(first, index)
        out = {"x": x, "volume": vol, "mass": self.density * vol, "v": self._velocity_at(x),
               "stress": self._stress_at(x, name)}
        if self.internal is not None:
            out["internal"] = self._internal_at(x)
            out["volume"] = self._volume_at(vol, out["internal"], x, name)
            stress_of = getattr(self.material, "stress_of_internal", None)
            if self.stress is None and callable(stress_of):
                out["stress"] = real_array(stress_of(out["internal"]), f"Body {self.name!r}: "
                                           f"{type(self.material).__name__}.stress_of_internal", (len(x), 3, 3))
        return out

    def scanned_at(self, x: np.ndarray, vol: np.ndarray, first: int = 0) -> dict[str, np.ndarray]:
        """What a scan of the scene reads of :meth:`sample_at`'s fields: ``x``, ``volume``,
        ``mass`` and ``v``, the same values, without evaluating the stress. The internal
        variables are evaluated only where the volume follows from them (a material carrying F
        given ``internal``)."""
        out = {"x": x, "volume": vol, "mass": self.density * vol, "v": self._velocity_at(x)}
        if self.internal is not None and getattr(self.material, "deformation_gradient", None) is not None:
            out["volume"] = self._volume_at(vol, self._internal_at(x), x, _namer(first, None))
        return out

    def _velocity_at(self, x: np.ndarray) -> np.ndarray:
        """The initial velocities at ``x`` (k, 3), an array of this call's own."""
        n, who = len(x), f"Body {self.name!r}"
        if callable(self.velocity):
            v = real_array(self.velocity(x.copy()), f"{who}: velocity(x) for the {n} particle positions x (n, 3)", (n, 3))
        else:
            v = np.broadcast_to(real_array(self.velocity, f"{who}: velocity", (3,)), (n, 3))
        return np.array(v)

    def _stress_at(self, x: np.ndarray, name) -> np.ndarray:
        """The initial stresses at ``x`` (k, 3, 3), checked symmetric; ``name(i)`` is row i's
        particle index in the body."""
        n, who = len(x), f"Body {self.name!r}"
        if self.stress is None:
            return np.zeros((n, 3, 3))  # this call's own
        if not callable(self.stress):  # a constant checked in __post_init__
            return np.array(np.broadcast_to(real_array(self.stress, f"{who}: stress", (3, 3)), (n, 3, 3)))
        s = real_array(self.stress(x.copy()), f"{who}: stress(x) for the {n} particle positions x (n, 3)", (n, 3, 3))
        # the isclose test's temporaries are three times the stresses' size: only where allclose fails
        if not np.allclose(s, np.swapaxes(s, 1, 2)):
            i = int(np.argmax(np.any(~np.isclose(s, np.swapaxes(s, 1, 2)), axis=(1, 2))))
            raise ValueError(f"{who}: the initial stress must be symmetric, particle {name(i)} at {x[i].tolist()} "
                             f"has {s[i].tolist()}")
        return np.array(s)

    def _internal_at(self, x: np.ndarray) -> np.ndarray:
        """The initial internal variables at ``x`` (k, n_internal) (``internal`` given)."""
        n, who = len(x), f"Body {self.name!r}"
        nq = checked_n_internal(self.material, self.name)
        if nq == 0:
            raise ValueError(f"{who}: internal variables given, but {type(self.material).__name__} has none "
                             f"(n_internal = 0): leave Body.internal None")
        if callable(self.internal):
            q = real_array(self.internal(x.copy()), f"{who}: internal(x) for the {n} particle positions x (n, 3)",
                           (n, nq))
        else:
            q = np.broadcast_to(real_array(self.internal, f"{who}: internal ({nq} numbers, the material's "
                                                          f"internal variables)", (nq,)), (n, nq))
        return np.array(q)

    def _volume_at(self, vol: np.ndarray, q: np.ndarray, x: np.ndarray, name) -> np.ndarray:
        """The initial volumes of particles of base volumes ``vol`` and internal variables ``q``.

        ``shape`` and ``density`` describe the reference configuration of a material carrying F
        (m_p = ρ₀ V⁰_p): its particle's volume starts deformed, V_p = det F₀ V⁰_p, F₀ = I + H₀ of
        the displacement gradient H₀ in ``q``."""
        slot = getattr(self.material, "deformation_gradient", None)
        if slot is None:
            return vol
        J0 = np.linalg.det(np.eye(3) + q[:, slot:slot + 9].reshape(-1, 3, 3))
        if not np.all(J0 > 0):
            k = int(np.argmin(J0))
            raise ValueError(f"Body {self.name!r}: the displacement gradient H = F − I given in internal has "
                             f"det F = det(I + H) = {J0[k]!r} at particle {name(k)} ({x[k].tolist()}): it must be > 0")
        return vol * J0


def _namer(first: int, index):
    """Row i's particle index in its body: ``index[i]`` where given, else ``first + i``."""
    if index is None:
        return lambda i: first + i
    return lambda i: int(index[i])


class ParticleState:
    """Particle arrays on one device (structure of arrays).

    Attributes (n = number of particles):
        x: two position buffers, shape (n,) of vec3 (length): a step reads x⁰ from one and
            writes x¹ to the other, so stages after the gather still evaluate S_vp at x⁰.
        parity: which buffer of ``x`` holds the current positions.
        v: velocities, (n,) vec3 (length/time).
        mass: (n,) (mass); constant.
        volume: (n,) (length³).
        stress: Cauchy stress, (n,) mat33 (stress).
        internal: per body, its internal variables, shape (n_body, n_internal); an empty
            array for bodies without any.
        ranges: per body, its (start, count) in the particle arrays.

    ``samples``: per body, the particles to hold (:meth:`Body.sample`'s fields): all of the
    body's, or in a decomposed run the rank's own.
    """

    def __init__(self, bodies, samples, precision: Precision, device):
        self.precision = precision
        self.device = device
        P = precision

        def joined(key):  # in the run's precision; one body's array is not copied first
            parts = [s[key] for s in samples]
            return np.asarray(parts[0] if len(parts) == 1 else np.concatenate(parts), dtype=P.numpy)

        x = joined("x")
        self.n = len(x)
        self.x = [wp.array(x, dtype=P.vec3, device=device), wp.array(x, dtype=P.vec3, device=device)]
        del x
        self.parity = 0
        self.v = wp.array(joined("v"), dtype=P.vec3, device=device)
        self.mass = wp.array(joined("mass"), dtype=P.scalar, device=device)
        self.volume = wp.array(joined("volume"), dtype=P.scalar, device=device)
        # a scene without initial stress (the usual) fills the device with zeros instead of
        # converting and copying 9 zeros a particle
        zero = all(not np.any(s["stress"]) for s in samples)
        self.stress = (wp.zeros(self.n, dtype=P.mat33, device=device) if zero
                       else wp.array(joined("stress"), dtype=P.mat33, device=device))
        self.ranges = []
        self.internal = []
        start = 0
        for body, s in zip(bodies, samples):
            count = len(s["x"])
            self.ranges.append((start, count))
            nq = checked_n_internal(body.material, body.name)
            if nq > 0 and "internal" in s:
                self.internal.append(wp.array(s["internal"], dtype=P.scalar, device=device))
            elif nq > 0:
                hook = f"{type(body.material).__name__}.initial_internal({count}) of body {body.name!r}"
                try:
                    q0 = real_array(body.material.initial_internal(count), hook, (count, nq))
                except (TypeError, ValueError) as e:
                    raise ValueError(f"{e}: it must return finite numbers, shape ({count}, {nq})") from None
                self.internal.append(wp.array(q0, dtype=P.scalar, device=device))
            else:
                self.internal.append(wp.zeros((0, 0), dtype=P.scalar, device=device))
            start += count

    @property
    def positions(self) -> wp.array:
        """The buffer holding the current positions."""
        return self.x[self.parity]

    def bytes(self) -> int:
        """Device memory held by the particle arrays (bytes)."""
        arrays = [*self.x, self.v, self.mass, self.volume, self.stress, *self.internal]
        return sum(a.capacity for a in arrays)
