"""The static description of a scene, built once: grid, boundary objects, bodies and their
materials' kernels, shape function, scheme, precision, device, the time step limit, and the
decisions a scene's kernels are specialised on. Nothing here changes while a run advances;
what does lives in :class:`~warpmpm.state.State`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from typing import Sequence

import numpy as np
import warp as wp

from .boundaries import GridBoundary, boundaries_of, node_constraints
from .config import SolverConfig
from .contact import Contact, FrictionWall
from .grid import Grid
from .damping import Damping, KineticDamping
from .loads import Load
from .material import check_parameters, checked_kernel, checked_wave_speed
from .particles import Body
from . import sampling
from .precision import get_precision
from .scheduler import get_scheme
from .shape import get_shape_function
from .warp_setup import init_warp

__all__ = ["Model", "default_device", "resolve_device"]


def default_device() -> str:
    """``"cuda:0"`` when a CUDA device is present, else ``"cpu"``."""
    init_warp()
    return "cuda:0" if wp.is_cuda_available() else "cpu"


def resolve_device(name):
    """The Warp device for ``SolverConfig.device``, with a clear error for absent ones."""
    init_warp()
    present = [str(d) for d in wp.get_devices()]
    if name is None:
        return wp.get_device(default_device())
    if name not in present and not (name == "cuda" and wp.is_cuda_available()):
        hint = " (no CUDA device is present on this machine)" if name.startswith("cuda") else ""
        raise ValueError(f"SolverConfig.device {name!r} is not available{hint}: devices present are "
                         f"{', '.join(repr(d) for d in present)}; None picks CUDA when present, else the CPU")
    return wp.get_device(name)


class Model:
    """A scene's static description.

    Args:
        grid: the background :class:`~warpmpm.grid.Grid` with its boundary conditions.
        bodies: the :class:`~warpmpm.particles.Body` objects (at least one).
        config: a :class:`~warpmpm.config.SolverConfig`.
        boundaries: further :class:`~warpmpm.boundaries.GridBoundary` objects, after those the
            grid's faces make (an open list: a new boundary kind needs no change here).
        loads: :class:`~warpmpm.loads.Load` objects (point loads, tractions, pressures).
        damping: a :class:`~warpmpm.damping.Damping` for a quasi-static start, or None.
        contact: a :class:`~warpmpm.contact.Contact` (one velocity field a body or group, and
            the laws between them), or None (one shared field).
        stream: whether to visit the bodies' particles slab by slab without keeping them (a
            rank of a decomposed run, which then keeps its own with :meth:`take_own`), rather
            than keeping every body's samples. A loaded body is sampled whole either way (its
            loads' forces may need all of its particles, e.g. a face's), and its loads' arrays
            stay whole (n_body, 3).
        comm: with ``stream``, the communicator (``mpi4py``) of the decomposed run's ranks,
            which share out the scan of the scene's slabs (:func:`~warpmpm.sampling.split_scan`;
            every rank of ``comm`` builds its model alike, at once); None: this process scans
            every slab.

    Attributes:
        samples: per body, its initial particles (``Body.sample``: x, v, mass, volume, stress),
            those this process holds: all of them, or after :meth:`take_own` a rank's own
            (``own``: per body their indices in the body, None: all); in a streamed model
            before :meth:`take_own`, None for the bodies not kept.
        counts: particles per body in the whole scene; ``scan`` the
            :class:`~warpmpm.sampling.SceneScan` of them all (the largest speed, volumes,
            extents, whether there is a free surface, masses' sum and digest, kinetic energy).
        loads: the :class:`~warpmpm.loads.Load` objects; ``load_bodies`` each one's body,
            ``body_load_forces`` its base forces on that body's particles (n_body, 3) (force),
            ``body_load_offsets`` its points of action relative to them (n_body, 3) (length) or
            None (the centres); ``load_forces`` and ``load_offsets`` the same over the whole
            scene (n, 3), zero off the body, built when read.
        shape: the :class:`~warpmpm.shape.ShapeFunction`; ``pad`` its ghost layers.
        nodes: node counts of the padded grid (ghost layers included); ``origin`` its node
            (0, 0, 0) (length, shape (3,)); ``inv_dx`` 1/Δx (1/length).
        boundaries: the boundary objects, in the order their launches run.
        constraints: (mask, velocity) of the constrained node components on the padded grid
            (:func:`~warpmpm.boundaries.node_constraints`), or None when no boundary constrains any.
        wave_speed: the largest elastic wave speed of the bodies' materials (length/time);
            ``critical_dt`` = Δx / (c_max + |v|_max) at the start; ``dt0`` the first Δt.
        scatter: ``"atomic"`` or ``"warp"``; ``packed``: whether the grid is packed;
            ``sort_interval``: steps between sorts (0: never).
        contact: the resolved :class:`~warpmpm.contact.ContactSetup` (None without contact);
            ``walls`` the :class:`~warpmpm.contact.FrictionWall` objects; ``corrects``: whether
            either is present (the plan then has its contact stages).
    """

    def __init__(self, grid: Grid, bodies: Sequence[Body], config, boundaries: Sequence[GridBoundary] = (),
                 loads: Sequence[Load] = (), damping: Damping | None = None, contact: Contact | None = None,
                 stream: bool = False, comm=None):
        if not isinstance(grid, Grid):
            raise TypeError(f"Simulation: grid must be a warpmpm.Grid, got {type(grid).__name__}")
        if not isinstance(config, SolverConfig):
            raise TypeError(f"Simulation: config must be a warpmpm.SolverConfig, got {type(config).__name__}")
        if isinstance(bodies, Body):
            bodies = [bodies]
        try:
            bodies = list(bodies)
        except TypeError:
            raise TypeError(f"Simulation: bodies must be a list of warpmpm.Body, got {type(bodies).__name__}") from None
        if not bodies:
            raise ValueError("a simulation needs at least one Body")
        for i, b in enumerate(bodies):
            if not isinstance(b, Body):
                raise TypeError(f"Simulation: bodies[{i}] must be a warpmpm.Body, got {type(b).__name__} ({b!r:.60})")
            check_parameters(b.material, b.name)  # before sampling and the wave speeds read them
            first = next(j for j, other in enumerate(bodies) if other is b)
            if first < i:
                raise ValueError(f"Simulation: bodies[{i}] is bodies[{first}], the same Body listed twice (its particles "
                                 f"would be made twice, one on top of the other): list each body once")
        self.grid, self.bodies, self.config = grid, bodies, config
        self.scheme = get_scheme(config.scheme)
        self.device = resolve_device(config.device)
        P = self.precision = get_precision(config.precision)

        self.stream = bool(stream)
        if comm is not None and not self.stream:
            raise ValueError("Model(comm=...): the ranks share the scan of a streamed model only; pass stream=True "
                             "with it (a rank of a decomposed run), or leave comm None")
        loads = [loads] if isinstance(loads, Load) else list(loads)  # read twice below: not an iterator
        loaded = set()
        for load in loads:
            try:  # a bad load is named by _loads below, in order
                loaded.add(load.body_index(bodies))
            except (AttributeError, TypeError, ValueError):
                pass
        self.samples = [b.sample(grid.cell_size, grid.origin) if not self.stream or i in loaded else None
                        for i, b in enumerate(bodies)]
        self.own = None
        self.slab_index = None
        self._digests = {}
        if self.stream:  # every slab's place in its body, for take_own; the scan shared over comm's ranks
            self._plans = [sampling.SlabPlan(b, grid.cell_size, grid.origin, self.samples[i])
                           for i, b in enumerate(bodies)]
            own_comm = comm.Dup() if comm is not None else None  # the scan's messages never meet the caller's
            try:
                self.scan = sampling.split_scan(self._plans, grid, P.numpy, own_comm)
            finally:
                if own_comm is not None:
                    own_comm.Free()
        else:  # one process holds its particles: what only a rank needs of them at once waits till read
            self._plans = None
            self.scan = sampling.scan([self.body_source(i) for i in range(len(bodies))], grid, P.numpy, full=False)
        self.counts = list(self.scan.counts)
        self._check_inside()
        self.shape = get_shape_function(config.shape_function, P, self._gimp_half_width())
        self.pad = self.shape.pad
        if any(grid.periodic) and self.pad:
            raise ValueError(f"periodic faces work with shape_function='linear' for now (the "
                             f"{config.shape_function!r} stencil reaches beyond the faces): use shape_function='linear'")
        if isinstance(boundaries, GridBoundary):  # one, as a single load is taken
            boundaries = [boundaries]
        try:
            boundaries = list(boundaries)
        except TypeError:
            raise TypeError(f"Simulation: boundaries must be a list of warpmpm GridBoundary objects (FrictionWall, ...), "
                            f"got {type(boundaries).__name__}") from None
        for i, bc in enumerate(boundaries):
            if not isinstance(bc, GridBoundary):
                raise TypeError(f"Simulation: boundaries[{i}] must be a warpmpm GridBoundary (FrictionWall, ...), "
                                f"got {type(bc).__name__}")
        self.user_boundaries = boundaries
        self.boundaries = boundaries_of(grid, self.pad, config.shape_function) + boundaries
        self.walls = [bc for bc in self.boundaries if isinstance(bc, FrictionWall)]
        seen = {}
        for wall in self.walls:  # the first would act alone: its μ, whatever the others say
            at = wall.at if wall.face is None else (grid.lower if wall.face[1] == "-" else grid.upper)[wall.axis]
            u = (at - grid.origin[wall.axis]) / grid.cell_size
            # (a face or its plane alike; a plane off the nodes is left for the wall's own check to name)
            key = (wall.axis, wall.side, round(u) if abs(u - round(u)) <= 1e-9 * max(1.0, abs(u)) else at)
            if key in seen:
                raise ValueError(f"Simulation: {seen[key].describe()} and {wall.describe()} stand on the same plane: give one "
                                 f"FrictionWall per plane and side")
            seen[key] = wall
        if contact is not None and not isinstance(contact, Contact):
            raise TypeError(f"Simulation: contact must be a warpmpm.Contact or None, got {type(contact).__name__}")
        self.contact_config = contact
        self.contact = contact.setup(bodies) if contact is not None else None
        self.corrects = self.contact is not None or bool(self.walls)
        c_max = max(checked_wave_speed(b.material, b.density, b.name) for b in bodies)
        v_max = self.scan.v_max
        self.wave_speed = c_max
        self.critical_dt = grid.cell_size / (c_max + v_max)
        if config.dt is None:
            self.dt0 = config.cfl * self.critical_dt
        else:
            if config.dt > self.critical_dt:
                raise ValueError(
                    f"time step dt={config.dt:g} exceeds the stable limit {self.critical_dt:g} "
                    f"(= Δx / (c + |v|) = {grid.cell_size:g} / ({c_max:g} + {v_max:g})): "
                    f"lower dt, or set dt=None to use cfl × the limit (adaptive_dt=True to adapt it every step)"
                )
            self.dt0 = float(config.dt)
        _refuse_underflow(P, (("the smallest particle mass", self.scan.mass_min, "mass"),
                              ("the smallest particle volume", self.scan.volume_range[0], "length³"),
                              ("the cell size Δx", grid.cell_size, "length"),
                              ("the time step Δt", self.dt0, "time")))
        self.materials = [checked_kernel(b.material, P, b.name) for b in bodies]
        # the adaptive Δt's fixed part: the set-up speeds of materials that give no current one
        self.wave_speed_fixed = max([checked_wave_speed(b.material, b.density, b.name)
                                     for b, mk in zip(bodies, self.materials)
                                     if getattr(mk, "wave_modulus", None) is None] + [0.0])

        # grid arrays carry the shape function's ghost layers; origin of the padded arrays
        self.nodes = tuple(n + 2 * self.pad for n in grid.nodes)
        n_nodes = int(np.prod(self.nodes, dtype=np.int64))
        if n_nodes >= 2**31:  # the particle kernels' flat node index is 32-bit
            raise ValueError(f"the grid has {n_nodes:,} nodes (with ghost layers), more than "
                             f"the 2^31 - 1 a 32-bit node index reaches: use fewer cells (Grid.cells) or larger ones")
        # Warp keeps an array's byte strides in 32 bits: a grid's outer stride (a y-z plane of
        # nodes: 12 B a node for a vec3 array, 32 B packed) must stay below 2^31
        plane = int(self.nodes[1]) * int(self.nodes[2])
        if plane * 12 >= 2**31:
            raise ValueError(f"a y-z plane of the grid has {plane:,} nodes (with ghost layers); Warp's 32-bit array "
                             f"strides reach {2**31 // 12:,}: use fewer cells along y and z (Grid.cells)")
        self.origin = np.asarray(grid.origin) - self.pad * grid.cell_size
        self.inv_dx = 1.0 / grid.cell_size

        interval = config.sort_interval
        self.sort_interval = int(20 if interval is None and self.device.is_cuda else interval or 0)
        # the warp-summed scatter pays where a warp's lanes share nodes: CUDA, particles sorted
        self.deterministic = bool(config.deterministic)
        self.cpu_fma = bool(config.cpu_fma)
        self.scatter = config.scatter or ("warp" if self.device.is_cuda and self.sort_interval > 0
                                          and not self.deterministic else "atomic")
        packed_fits = plane * 32 < 2**31  # Warp's 32-bit strides, as above, at 32 B a node
        packed = config.packed_grid
        if self.contact is not None and packed:
            raise ValueError("packed_grid=True: the packed grid holds one velocity field, contact needs one a body; "
                             "leave packed_grid=None or set it False")
        if packed is None:  # the default: float32 wherever it fits, one field, atomics in any order
            packed = P.name == "float32" and packed_fits and self.contact is None and not self.deterministic
        elif packed and not packed_fits:
            raise ValueError(f"packed_grid=True: a y-z plane of {plane:,} nodes takes more than "
                             f"Warp's 32-bit array strides reach at 32 B a node ({2**31 // 32:,} nodes): set "
                             f"packed_grid=False or use fewer cells along y and z")
        self.packed = bool(packed)

        self.constraints = node_constraints(self.boundaries, grid.nodes, self.pad, self.precision.numpy)
        self.loads, self.body_load_forces, self.body_load_offsets = self._loads(loads)
        if damping is not None and not isinstance(damping, Damping):
            raise TypeError(f"Simulation: damping must be a warpmpm.LocalDamping or KineticDamping (or None), "
                            f"got {damping!r}")
        if isinstance(damping, KineticDamping) and not config.energy:
            raise ValueError("KineticDamping finds the kinetic-energy peaks in the energy ledger: build the "
                             "Simulation with RunConfig(energy=True), or use LocalDamping, which needs no ledger")
        if damping is not None and config.particle_error:
            raise ValueError("particle_error=True with damping is not available: the per-particle errors do not "
                             "share out the damping's work; set particle_error=False, or damping=None")
        self.damping = damping
        for wall in self.walls:
            wall.bind(self)
        if damping is not None and self.corrects:
            raise ValueError("damping (a quasi-static start) with contact or friction walls is not available yet: "
                             "leave damping out, or contact=None and no FrictionWall")
        self.removing = config.out_of_grid == "remove"
        self.fuse_steps = bool(config.fuse_steps)
        if self.fuse_steps:
            needs = [what for bad, what in (
                (self.scheme.name not in ("USL", "MUSL"),
                 f"the USL or MUSL scheme (not {self.scheme.name}: a stress update between its mass and force "
                 f"scatters keeps the next step's scatter apart)"),
                (not config.fuse, "fuse=True (the fused stages it joins)"),
                (self.corrects, "no contact or friction walls"), (bool(self.loads), "no loads"),
                (damping is not None, "no damping"), (any(grid.periodic), "no periodic axes"),
                (any(type(bc).after_gather is not GridBoundary.after_gather for bc in self.boundaries),
                 "no boundary that moves particles after the gather (the next scatter reads x¹ first)"),
                (self.removing, "out_of_grid other than 'remove'")) if bad]
            if needs:
                raise ValueError("PerfConfig(fuse_steps=True) needs " + "; ".join(needs)
                                 + ": set fuse_steps=False for this scene")
        # per-particle energies (float64): Σ ΔSE_p, for removals; with particle_error also the
        # gather's share of each particle's error, in a second half
        self.energy_halves = (0 if not (config.energy and (self.removing or config.particle_error))
                              else 2 if config.particle_error else 1)

    def _loads(self, loads):
        """The loads, each one's base particle forces F_p over its body's particles (n_body, 3),
        float64, and each one's points of action relative to them (n_body, 3), or None (the
        centres); ``load_bodies`` the index of each one's body."""
        if isinstance(loads, Load):
            loads = [loads]
        loads = list(loads)
        forces, points = [], []
        self.load_bodies = []
        for i, load in enumerate(loads):
            if not isinstance(load, Load):
                raise TypeError(f"Simulation: loads[{i}] must be a warpmpm load (PointLoad, BodyForce, Traction, Pressure), "
                                f"got {type(load).__name__}")
            b = load.body_index(self.bodies)
            self.load_bodies.append(b)
            smp = self.samples[b]  # a loaded body is kept whole
            f = np.zeros((len(smp["x"]), 3))
            f[:] = load.forces(self.bodies[b], smp)
            if not np.all(np.isfinite(f)):
                raise ValueError(f"loads[{i}] ({type(load).__name__}) gives non-finite particle forces")
            forces.append(f)
            d = load.offsets(self.bodies[b], smp)
            if d is not None:
                at = smp["x"] + d
                loaded = np.any(f != 0, axis=1)
                lo, hi = self.grid.lower, self.grid.upper
                outside = loaded & np.any((at < lo) | (at >= hi), axis=1)
                if np.any(outside):
                    k = int(np.argmax(outside))
                    raise ValueError(f"loads[{i}] ({type(load).__name__}): {int(outside.sum())} of its points of action "
                                     f"lie on or beyond the grid's faces [{lo.tolist()}, {hi.tolist()}), the first at "
                                     f"{at[k].tolist()}: the load would reach no node; enlarge Grid.cells so that the "
                                     f"loaded surface lies inside the grid")
                d_body = np.zeros_like(f)
                d_body[:] = d
                d = d_body
            points.append(d)
            if load.follower and getattr(self.bodies[b].material, "deformation_gradient", None) is None:
                raise ValueError(f"loads[{i}]: a follower {type(load).__name__} turns with the deformation gradient F of "
                                 f"its particles, and body {self.bodies[b].name!r}'s material "
                                 f"{type(self.bodies[b].material).__name__} carries none: use a material that "
                                 f"declares Material.deformation_gradient (e.g. materials.NeoHookean), or "
                                 f"follower=False")
        return loads, forces, points

    def has_free_surface(self) -> bool:
        """Whether a cell holding particles at the start borders an empty cell of the grid (a
        face the bodies can move across, where nodes of tiny mass appear)."""
        return self.scan.free_surface

    def constraints_in(self, box):
        """(mask, velocity) of :attr:`constraints` in ``box`` ((lo, hi) per axis, padded-grid
        node indices), C-contiguous, or None when no boundary constrains any component."""
        if self.constraints is None:
            return None
        sl = tuple(slice(lo, hi) for lo, hi in box)
        return tuple(np.ascontiguousarray(a[sl]) for a in self.constraints)

    def stability_risks(self) -> list[str]:
        """What is known to make this scene's runs go unstable, one message each (none: empty)."""
        cfg = self.config
        risks = []
        if cfg.shape_function == "linear" and not self.scheme.small_mass_stable and self.has_free_surface():
            risks.append(
                f"scheme {self.scheme.name!r} with the linear hat and a free surface: where particles cross into "
                f"empty cells, nodes of tiny mass get round-off forces that the stress update from v¹ amplifies "
                f"(paper, after Eq. 14); even a free block in rigid translation runs away within ~100 steps. Use "
                f"scheme 'MUSL' (the default) or 'USF', or shape_function 'ugimp' or 'quadratic'")
        if cfg.shape_function == "linear" and cfg.transfer == "APIC":
            risks.append(
                "APIC with the linear hat: D_p = f(1 − f)Δx² vanishes as a particle reaches a node plane, so "
                "D_p⁻¹ amplifies round-off in the affine matrices and a free block in rigid translation runs away "
                "within ~100 steps, whatever the scheme. Use shape_function 'quadratic' or 'ugimp' with APIC")
        if self.precision.name == "float32":
            # the device holds absolute positions: far from the origin, float32's spacing there
            # swallows the small displacements of a step (a body at 1e5 with Δx = 0.1 never moves)
            far = float(np.max(np.abs(np.concatenate([self.grid.lower, self.grid.upper]))))
            spacing = float(np.spacing(np.float32(far)))
            if spacing > 1e-3 * self.grid.cell_size:
                risks.append(
                    f"float32 positions at |x| up to {far:.6g}, where float32 resolves {spacing:.3g} ({spacing / self.grid.cell_size:.2g} "
                    f"of the cell size): a step's displacement below that is lost, and particles near a face round "
                    f"onto it. Use precision='float64', or put Grid.origin near the bodies (coordinates relative to it)")
        return risks

    def describe(self) -> dict:
        """A readable summary of everything static that decides a run's results: the grid and
        its faces, each body (material and its parameters, density, particle count, a digest of
        its initial particles), and the physics and recording settings. Performance settings and
        the device are left out (they change results by round-off at most). Flat
        ``{"section.key": value}``, JSON-serialisable; :meth:`digest` hashes it."""
        grid, cfg = self.grid, self.config
        out = {"grid.cell_size": grid.cell_size, "grid.cells": list(grid.cells), "grid.origin": list(grid.origin)}
        for face in sorted(grid.boundaries):
            bc = grid.boundaries[face]
            out[f"grid.face {face}"] = f"{bc.kind} {np.asarray(bc.velocity, float).tolist()}"
        for i, body in enumerate(self.bodies):
            key = f"body {i} ({body.name})"
            out[f"{key}.material"] = _material_text(body.material, self.precision)
            out[f"{key}.density"] = float(body.density)
            out[f"{key}.particle count"] = self.counts[i]
            if i not in self._digests:  # a streamed body takes a pass a field: once
                self._digests[i] = sampling.body_digest(self.body_source(i))
            out[f"{key}.initial particles (sha256)"] = self._digests[i][:16]
            slot = getattr(body.material, "deformation_gradient", None)
            if slot is not None:
                # how the state holds F: a checkpoint whose internal variables hold F itself (as
                # NeoHookean's did) is refused, not read as H = F − I (F = 2I at rest)
                out[f"{key}.deformation gradient"] = f"H = F - I in internal variables {slot}..{slot + 8}"
        for name, value in dataclasses.asdict(cfg.physics).items():
            out[f"physics.{name}"] = list(value) if isinstance(value, tuple) else value
        for name in ("energy", "particle_error", "out_of_grid"):
            out[f"run.{name}"] = getattr(cfg.run, name)
        if self.damping is not None:
            out["damping"] = repr(self.damping)
        if self.contact_config is not None:
            out["contact"] = self.contact_config.describe()
        for i, wall in enumerate(self.walls):
            out[f"wall {i}"] = wall.describe()
        others = [bc for bc in self.user_boundaries if not isinstance(bc, FrictionWall)]
        for i, bc in enumerate(others):  # a user's own boundary objects: what they say of themselves
            out[f"boundary {i}"] = bc.describe() if callable(getattr(bc, "describe", None)) else _object_text(bc)
        for i, (load, f) in enumerate(zip(self.loads, self.body_load_forces)):
            out[f"load {i}"] = f"{type(load).__name__} on body {load.body!r}, {load.time}"
            out[f"load {i}.forces (sha256)"] = self._scene_hash(self.load_bodies[i], f)
            if self.body_load_offsets[i] is not None:
                out[f"load {i}.points (sha256)"] = self._scene_hash(self.load_bodies[i], self.body_load_offsets[i])
            if load.follower:
                out[f"load {i}.follower"] = True
        return out

    def digest(self) -> str:
        """sha256 (hex) of :meth:`describe`: equal for scenes that give the same results."""
        return hashlib.sha256(json.dumps(self.describe(), sort_keys=True).encode()).hexdigest()

    def _scene_hash(self, body: int, rows: np.ndarray) -> str:
        """sha256 (hex, 16 digits) of a per-particle array over the whole scene (n, 3), float64,
        that is ``rows`` (n_body, 3) on ``body``'s particles and zero elsewhere, hashed without
        making it."""
        digest = hashlib.sha256()
        zeros = np.zeros((min(max(self.counts), 1 << 16), 3))
        for b, count in enumerate(self.counts):
            if b == body:
                digest.update(np.ascontiguousarray(rows, dtype=np.float64).tobytes())
                continue
            for start in range(0, count, len(zeros)):
                digest.update(zeros[:min(len(zeros), count - start)].tobytes())
        return digest.hexdigest()[:16]

    def _whole_scene(self, arrays):
        """Per load, its (n_body, 3) array spread over the whole scene's particles (n, 3), zero
        off its body (None stays None): O(n), for inspection; a run uses the body's rows."""
        starts = np.cumsum([0] + list(self.counts))
        out = []
        for b, a in zip(self.load_bodies, arrays):
            if a is None:
                out.append(None)
                continue
            full = np.zeros((int(starts[-1]), 3))
            full[starts[b]:starts[b + 1]] = a
            out.append(full)
        return out

    load_forces = property(lambda self: self._whole_scene(self.body_load_forces), doc=
                           "Per load, its base particle forces over the whole scene (n, 3), float64 (force units), "
                           "zero off its body (built when read: :attr:`body_load_forces` holds its body's rows, "
                           "``load_bodies`` which body).")
    load_offsets = property(lambda self: self._whole_scene(self.body_load_offsets), doc=
                            "Per load, its points of action relative to the particles over the whole scene (n, 3) "
                            "(length), zero off its body, or None (the centres); built when read from "
                            ":attr:`body_load_offsets`.")

    @property
    def n_particles(self) -> int:
        return int(sum(self.counts))

    def body_source(self, b: int):
        """The source of body ``b``'s initial particles (:mod:`warpmpm.sampling`): its sample as
        one chunk where this process holds the whole body, else its slabs."""
        smp = self.samples[b]
        if smp is not None and self.own is None:
            return sampling.whole(smp)
        return sampling.slabs(self.bodies[b], self.grid.cell_size, self.grid.origin)

    def take_own(self, domain, comm=None) -> None:
        """Keep in :attr:`samples` only the particles of ``domain``'s rank (those
        :func:`~warpmpm.migration.select_own` picks from the whole scene, in the same order),
        streaming the bodies not held whole; :attr:`own` their indices per body. The fields are
        evaluated on the rank's particles only, and a streamed lattice body's lattice is made
        only where the rank's block can hold its particles (:func:`~warpmpm.sampling.own_lattice`):
        time O(own particles + slabs). A split along z needs ``comm`` (the ranks of ``domain``,
        all calling at once: each row's points below a rank's z-block are counted by the ranks
        below it, :func:`~warpmpm.sampling.z_before`); without it the rank makes the whole rows of
        its x-y block. A :class:`~warpmpm.geometry.Points` body's positions are all tested."""
        from .migration import select_own

        dtype = self.precision.numpy

        def owner(first, x):
            return select_own(domain, x.astype(dtype), [(0, len(x))])[0]

        held = self.own is None
        plans = [p if p is not None and p.lattice is not None else None
                 for p in (self._plans or [None] * len(self.bodies))]
        spans = [None if p is None else sampling.lattice_span(p, domain) for p in plans]
        before = [None] * len(self.bodies)
        if domain.ranks[2] > 1:
            if comm is not None:
                before = sampling.z_before(plans, spans, domain, comm)
            else:  # whole rows: their points before the block are made, not told
                spans = [None if s is None else (s[0], s[1], (0, len(p.lattice.axes[2])))
                         for p, s in zip(plans, spans)]
        own, samples = [], []
        for b, body in enumerate(self.bodies):
            smp = self.samples[b]
            cell, origin = self.grid.cell_size, self.grid.origin
            if smp is not None and held:
                idx = owner(0, smp["x"]).astype(np.int64)
                got = idx, {k: v[idx] for k, v in smp.items()}
            elif plans[b] is not None:  # a lattice: only where the block reaches
                got = None if spans[b] is None else sampling.own_lattice(plans[b], domain, owner, spans[b], before[b])
                got = got or sampling.empty_sample(body, cell, origin)
            else:  # Points, or a body kept whole
                got = sampling.own_samples(body, cell, origin, owner)
            own.append(got[0])
            samples.append(got[1])
        self.own, self.samples = own, samples
        # what is kept of the plans: per lattice body its lattice and its slabs' first indices
        # (O(slabs)), so that a later look-up of some particles' initial positions (the pieces'
        # newcomers) makes only their slabs; None for the others
        self.slab_index = [(p.lattice, p.firsts) if p is not None and p.firsts is not None else None
                           for p in plans]
        self._plans = None  # their row tables and whole samples served this call only

    def _check_inside(self):
        lo, hi = self.grid.lower, self.grid.upper
        for body, count, out in zip(self.bodies, self.counts, self.scan.outside):
            if out is not None:
                n_out, first = out
                raise ValueError(
                    f"body {body.name!r}: {n_out} of {count} particles lie outside the grid "
                    f"[{lo.tolist()}, {hi.tolist()}), the first at {first.tolist()}: enlarge Grid.cells or move the body"
                )

    def _gimp_half_width(self):
        """uGIMP's particle half-width l_p = ½ V_p^(1/3) / Δx (cells) from the initial volumes;
        None for the other shape functions."""
        if self.config.shape_function != "ugimp":
            return None
        lo, hi = self.scan.volume_range
        if hi > lo * (1 + 1e-9):
            raise ValueError(
                f"shape function 'ugimp' (uniform GIMP) gives every particle the same domain, but the "
                f"particle volumes range from {lo:g} to {hi:g}: give all bodies the same ppc (and Points one "
                f"volume), or use shape_function='quadratic'"
            )
        lp = 0.5 * hi ** (1.0 / 3.0) / self.grid.cell_size
        if 0.5 < lp <= 0.5 * (1.0 + 1e-9):  # one particle a cell, but for the cube root's rounding
            lp = 0.5
        if lp > 0.5:
            raise ValueError(f"shape function 'ugimp': particles of {hi:g} volume are larger than a cell "
                             f"(half-width {lp:g} cells > 1/2): use ppc >= 1 or smaller particles")
        return lp

    def inside(self, x: np.ndarray) -> np.ndarray:
        """Whether each position lies in the grid's domain [lower, upper) (then its whole
        stencil exists, ghost layers included), shape (n,). The kernels' test, on the host."""
        xg = (x - self.grid.lower) / self.grid.cell_size
        return np.all((xg >= 0) & (xg < np.asarray(self.grid.cells)), axis=1)


def _refuse_underflow(precision, quantities) -> None:
    """Raise ``ValueError`` for a quantity (what, value, unit) finite and non-zero as given but
    zero or subnormal in the run's precision: in tiny length units float32 holds a particle's
    mass and volume as 0 (Δx = 1e-20: nothing moves and no error) or with a few bits left
    (Δx = 1e-14: a rigid translation goes wrong), and every later product of them is worse."""
    tiny = float(np.finfo(precision.numpy).tiny)
    for what, value, unit in quantities:
        value = float(value)
        if not (math.isfinite(value) and value != 0.0):
            continue
        with np.errstate(under="ignore"):
            held = float(np.asarray(value, dtype=np.float64).astype(precision.numpy))
        if abs(held) >= tiny:
            continue
        how = "zero" if held == 0.0 else f"subnormal ({held!r}, a few bits of precision)"
        other = " or precision='float64'" if precision.name != "float64" else ""
        raise ValueError(f"{what} is {value:g} ({unit}), which {precision.name} holds as {how}: its smallest normal "
                         f"number is {tiny:g}, and the run would compute with nothing where the scene has "
                         f"something. Choose units nearer 1 (mm, g, ms instead of m, kg, s for a small scene, so "
                         f"that lengths, masses and times are numbers of order 1){other}")


def _material_text(material, precision=None) -> str:
    """A material's type and parameters, the same text in every process (no object ids). A
    material of a plain class (not a dataclass, no repr of its own) is described by its public
    attributes and the fields of the parameters struct its kernel takes (``precision``), so that
    a checkpoint of other parameters is refused."""
    name = type(material).__name__
    if dataclasses.is_dataclass(material):
        fields = {f.name: getattr(material, f.name) for f in dataclasses.fields(material)}
        return name + "(" + ", ".join(f"{k}={v!r}" for k, v in fields.items()) + ")"
    text = _object_text(material)
    if precision is not None:
        try:
            params = material.kernel(precision).params
            struct = {k: v for k, v in vars(params).items() if not k.startswith("_")}
        except Exception:  # (its own kernel errors are raised where the kernels are built)
            struct = {}
        if struct:
            text += " kernel(" + ", ".join(f"{k}={_value_text(v)}" for k, v in sorted(struct.items())) + ")"
    return text


def _value_text(value) -> str:
    text = repr(value)
    return type(value).__name__ if " at 0x" in text else text


def _object_text(obj) -> str:
    """``repr(obj)`` where it names no object id, else its type and public attributes."""
    text = repr(obj)
    if " at 0x" not in text:
        return text
    public = {k: v for k, v in sorted(vars(obj).items()) if not k.startswith("_") and not callable(v)} \
        if hasattr(obj, "__dict__") else {}
    return type(obj).__name__ + "(" + ", ".join(f"{k}={_value_text(v)}" for k, v in public.items()) + ")"
