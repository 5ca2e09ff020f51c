"""What a step advances: the particle arrays (positions, velocities, stresses, volumes, internal
variables, APIC's affine matrices, per-particle energies), the grid arrays the step rebuilds,
the device clock (Δt, step counter, time), the status slots and the energy ledger's buffers;
with :meth:`State.state_dict` / :meth:`State.load_state_dict` for checkpoints.

The arrays are allocated once and never replaced (sorting permutes them in place), so the
argument bundles built here (:mod:`warpmpm.stages.common`) and the launches recorded from them
stay valid for the whole run.
"""

from __future__ import annotations

from collections.abc import Mapping

import hashlib
import json

import numpy as np
import warp as wp

from . import stages as S
from .energy import N_COLUMNS, EnergyLedger
from .damping import KineticDamping, LocalDamping
from .model import Model
from .particles import ParticleState
from .sorting import ParticleSorter

__all__ = ["State"]


class State:
    """The changing state of a scene (``model``), on the model's device.

    Attributes:
        particles: the :class:`~warpmpm.particles.ParticleState`; ``parity`` which position
            buffer is current.
        box, box_lo, dims: the padded-grid nodes the grid arrays hold ((lo, hi) per axis): all of
            them in one process, a rank's owned and ghost nodes in a decomposed run.
        grid_m, grid_v0, grid_v1: 3D node arrays of ``dims`` (mass; momentum then v⁰; force then v¹),
            views of ``grid_packed`` (nodes, 2) vec4 when the grid is packed; ``grid_vt``
            MUSL's re-mapped velocities (None unless the scheme re-maps).
        affine: APIC's B_p (None unless APIC); ``energy_p``: per-particle energies (None
            unless removals or particle errors are booked with the ledger).
        dt, step, time, vmax, status: the device clock, counters and status slots.
        ledger: the host :class:`~warpmpm.energy.EnergyLedger` (rows read back so far; None with
            the ledger off); ``ledger_buckets``, ``ledger_rows``, ``ledger_row``,
            ``ledger_totals`` its device buffers; ``pending`` rows not yet read back.
        steps: steps taken; ``since_sort`` steps since the last sort.
        bundles: ``particles[parity]``, ``grid`` (the particle kernels' grid view), ``remap``
            (the same with v⁰ → ṽ, for MUSL's re-map), ``nodes`` (the grid kernels' 3D arrays)
            and ``step`` context structs.
    """

    def __init__(self, model: Model, box=None):
        self.model = model
        # the nodes this process holds: the whole padded grid, or in a decomposed run its rank's
        # box of owned and ghost nodes ((lo, hi) per axis, padded-grid indices), so that the grid
        # arrays of each rank are its share of the grid, not the whole grid
        self.box = tuple((0, int(n)) for n in model.nodes) if box is None else tuple(
            (int(lo), int(hi)) for lo, hi in box)
        self.box_lo = tuple(lo for lo, _ in self.box)
        self.dims = tuple(hi - lo for lo, hi in self.box)
        P, dev, cfg = model.precision, model.device, model.config
        # the model's samples are the particles this process holds: all of them, or a rank's
        # own (``model.own``, so that no rank ever holds the whole scene's particles); ``gid``
        # their indices in the whole scene (None: all, in order)
        if any(smp is None for smp in model.samples):
            raise ValueError("State: the Model streams its bodies (stream=True) and holds no particles yet: call "
                             "model.take_own(domain) first (a rank of a decomposed run), or build it with stream=False")
        self.particles = ParticleState(model.bodies, model.samples, P, dev)
        st = self.particles
        starts = np.cumsum([0] + list(model.counts))[:-1]
        self.gid = None if model.own is None else np.concatenate(
            [np.asarray(idx, dtype=np.int64) + s0 for idx, s0 in zip(model.own, starts)]).astype(np.int64)
        # the masses of the particles held at the start (rows ``gid``), as the device holds
        # them, and the sha256 of the whole scene's (:attr:`mass_digest`): a checkpoint's fit check
        self.mass_initial = np.concatenate([s["mass"] for s in model.samples]).astype(P.numpy)
        # the mean particle mass scales the tiny-node-mass guard; a rank's from the scan (the
        # sum of the slabs' sums), for it holds its own particles only
        self.mass_mean = (float(np.mean(self.mass_initial)) if self.gid is None
                          else model.scan.mass_sum / model.n_particles)
        nodes = self.dims
        self.grid_packed = wp.zeros((*nodes, 2), dtype=wp.vec4, device=dev) if model.packed else None
        self.contact_m = self.contact_v0 = self.contact_v1 = self.contact_vt = self.contact_grad = None
        self.contact_dv0 = self.contact_flag = self.contact_impulse = self.contact_rows = None
        self.contact_reach = self.contact_normal = self.contact_heaviest = None
        self.contact_reach_fields: list = []
        self.contact_dvc = self.contact_dvw = self.contact_dvct = self.contact_dvwt = None
        self.wall_reach, self.wall_reach_fields = [], []
        self.contact_forces_host: list = []
        self._field_views = None  # (m, v0, v1, grad, vt, fext) a field with contact: see _field_bundles
        setup = model.contact
        if setup is not None:
            # one field a body (or group), stacked: field b is the view [b] of each array
            F = setup.n_fields
            self.contact_m = wp.zeros((F, *nodes), dtype=P.scalar, device=dev)
            self.contact_v0, self.contact_v1, self.contact_grad, self.contact_dv0, self.contact_dvc, self.contact_dvct = (
                wp.zeros((F, *nodes), dtype=P.vec3, device=dev) for _ in range(6))
            self.contact_vt = wp.zeros((F, *nodes), dtype=P.vec3, device=dev) if model.scheme.needs_remap else None
            self.contact_impulse = wp.zeros((F, 3), dtype=wp.float64, device=dev)
            if setup.touch:  # where the bodies touch: the fields' fronts along the nodes' normals
                self.contact_reach = wp.zeros((F * S.contact.FRONTS, *nodes), dtype=wp.int32, device=dev)
                self.contact_normal = wp.zeros(nodes, dtype=P.vec3, device=dev)
                self.contact_heaviest = wp.zeros(nodes, dtype=wp.int32, device=dev)
                # one view a field, kept: the halo exchange keeps its buffers by array
                self.contact_reach_fields = [self.contact_reach[r] for r in range(F * S.contact.FRONTS)]
            self.grid_m, self.grid_v0, self.grid_v1 = self.contact_m[0], self.contact_v0[0], self.contact_v1[0]
            self.grid_vt = self.contact_vt[0] if self.contact_vt is not None else None
        elif self.grid_packed is None:
            self.grid_m = wp.zeros(nodes, dtype=P.scalar, device=dev)
            self.grid_v0 = wp.zeros(nodes, dtype=P.vec3, device=dev)
            self.grid_v1 = wp.zeros(nodes, dtype=P.vec3, device=dev)
        else:
            self.grid_m, self.grid_v0, self.grid_v1 = self._packed_views(nodes, self.grid_packed.strides[:3])
        if setup is None:
            self.grid_vt = wp.zeros(nodes, dtype=P.vec3, device=dev) if model.scheme.needs_remap else None
        # the sets of grid arrays: a second one (grid_set(1)) for the USL fused step, scattered
        # into while the gather reads the first; step n then uses set n mod 2 (with the position
        # buffers' parity)
        self.grid_sets = [(self.grid_packed, self.grid_m, self.grid_v0, self.grid_v1)]
        self.prescattered = False  # the fused step: whether the current grid set holds this step's scatter
        if model.corrects:
            # nodes that took a correction in the last step (the particles' contact flag)
            self.contact_flag = wp.zeros(nodes, dtype=wp.int32, device=dev)
            if setup is None:  # friction walls on the one field: its corrections of v⁰
                self.contact_dv0 = wp.zeros((1, *nodes), dtype=P.vec3, device=dev)
            if model.walls:  # the walls' corrections of v⁰ and v¹, per field
                F = setup.n_fields if setup is not None else 1
                self.contact_dvw = wp.zeros((F, *nodes), dtype=P.vec3, device=dev)
                self.contact_dvwt = wp.zeros((F, *nodes), dtype=P.vec3, device=dev)
                # per wall, where each field's particles reach its plane (recounted every step);
                # one view a field, kept: the halo exchange keeps its buffers by array
                self.wall_reach = [wp.zeros((F, *nodes), dtype=wp.int32, device=dev) for _ in model.walls]
                self.wall_reach_fields = [[a[f] for f in range(F)] for a in self.wall_reach]
        # the loads' node forces, and per load its base particle forces and time table
        local = isinstance(model.damping, LocalDamping)
        # (local damping writes its node force there too, for MUSL's ledger term). With contact
        # each field has its own: a load acts on one body, so its force belongs to that body's
        # field, whose node update and contact exchange then see it
        self.contact_fext = None
        if setup is not None and model.loads:
            self.contact_fext = wp.zeros((setup.n_fields, *nodes), dtype=P.vec3, device=dev)
            self.grid_fext = self.contact_fext[0]
        else:
            self.grid_fext = wp.zeros(nodes, dtype=P.vec3, device=dev) if model.loads or local else None
        # the damping's state: local damping's α; kinetic damping's tracker (stages.damping)
        self.damping_alpha = wp.array([model.damping.alpha], dtype=P.scalar, device=dev) if local else None
        self.kinetic = (wp.array([0.0, 0.0, 1.0], dtype=wp.float64, device=dev)
                        if isinstance(model.damping, KineticDamping) else None)
        self.load_forces = [wp.array(self._own(b, f), dtype=P.vec3, device=dev)
                            for b, f in zip(model.load_bodies, model.body_load_forces)]
        self.load_offsets = [None if d is None else wp.array(self._own(b, d), dtype=P.vec3, device=dev)
                             for b, d in zip(model.load_bodies, model.body_load_offsets)]
        # a decomposed run: the loads' points of action that reached past this rank's box (the
        # status check stops the run on them; see stages.make_load_scatter)
        self.load_beyond = (wp.zeros(1, dtype=wp.int32, device=dev)
                            if box is not None and any(d is not None for d in model.body_load_offsets) else None)
        self.load_tables = [tuple(wp.array(np.asarray(a or (0.0,), dtype=np.float64), dtype=wp.float64, device=dev)
                                  for a in (load.time.times, load.time.values)) for load in model.loads]
        constraints = model.constraints_in(self.box)
        if constraints is not None:
            mask, vel = constraints
            self.bc_mask = wp.array(mask, dtype=wp.int32, device=dev)
            self.bc_vel = wp.array(vel, dtype=P.vec3, device=dev)
        else:
            self.bc_mask = self.bc_vel = None

        big = 2**31 - 1
        status0 = [0] * S.STATUS_SIZE
        for slot in (S.STATUS_FIRST_OUT, S.STATUS_FIRST_NONFINITE, S.STATUS_NONFINITE_STEP,
                     S.STATUS_FIRST_RUNAWAY, S.STATUS_RUNAWAY_STEP):
            status0[slot] = big
        self.status = wp.array(status0, dtype=wp.int32, device=dev)
        self.dt = wp.array([model.dt0], dtype=P.scalar, device=dev)
        # the step's largest particle speed, and largest current wave speed (materials with one)
        self.vmax = wp.zeros(2, dtype=P.scalar, device=dev) if cfg.adaptive_dt else None
        # the wave moduli the materials' wave_modulus give that Δt, checked on the device
        self.modulus_status = (wp.array(_modulus_status0(), dtype=wp.int32, device=dev) if cfg.adaptive_dt and any(
            getattr(mk, "wave_modulus", None) is not None for mk in model.materials) else None)
        self.step = wp.zeros(1, dtype=wp.int32, device=dev)
        self.time = wp.zeros(1, dtype=wp.float64, device=dev)
        self.energy_p = (wp.zeros(st.n * model.energy_halves, dtype=wp.float64, device=dev)
                         if model.energy_halves else None)
        # APIC's affine matrices B_p (velocity × length), from the initial velocity gradient
        self.affine = self._initial_affine() if cfg.transfer == "APIC" else None

        self.ledger = None
        self.ledger_rows = self.ledger_row = self.ledger_totals = self.ledger_buckets = None
        if cfg.energy:
            buckets = cfg.ledger_buckets or (256 if dev.is_cuda else 1)
            self.ledger_buckets = wp.zeros((int(buckets), N_COLUMNS), dtype=wp.float64, device=dev)
            self.ledger_rows = wp.zeros((int(cfg.ledger_chunk), N_COLUMNS), dtype=wp.float64, device=dev)
            self.ledger_row = wp.zeros(1, dtype=wp.int32, device=dev)
            self.ledger_totals = wp.zeros(N_COLUMNS, dtype=wp.float64, device=dev)
            self.ledger = EnergyLedger(model.scheme.name, self._initial_energy(), cfg.transfer, cfg.alpha)
            if setup is not None:  # the contact force on each field, a row per step beside the ledger's
                self.contact_rows = wp.zeros((int(cfg.ledger_chunk), setup.n_fields, 3), dtype=wp.float64, device=dev)
        self.pending = 0
        # decomposed runs (:mod:`warpmpm.migration`): the sum of the ranks' ledger rows, and
        # the grid exchange between ranks that the plan's steps call (None: one process)
        self.reduce_rows = self.sum_over_ranks = None
        self.exchange = None

        self.sorter = (ParticleSorter(st, model.grid, [a for a in (*self.energy_halves(), self.affine, *self.load_forces,
                                                                   *self.load_offsets)
                                                       if a is not None],
                                      status=self.status, status_slots=(S.STATUS_FIRST_OUT, S.STATUS_FIRST_NONFINITE,
                                                                        S.STATUS_FIRST_RUNAWAY))
                       if model.sort_interval > 0 else None)
        self.since_sort = 0
        self.steps = 0
        self.bundles = self._bundles()

    # -- set-up ------------------------------------------------------------------------------

    @property
    def mass_digest(self) -> str:
        """sha256 (hex) of the whole scene's initial masses in the run's precision, in the
        scene's particle order: what a checkpoint's ``mass_initial`` must hash to."""
        return self.model.scan.mass_sha256

    def grid_set(self, k: int) -> tuple:
        """Grid set ``k`` (packed storage or None, mass, v⁰, v¹): 0 the state's own, 1 the fused
        step's second, allocated on first use."""
        if k == 1 and len(self.grid_sets) == 1:
            model = self.model
            P, dev, nodes = model.precision, model.device, self.dims
            if model.packed:
                pk = wp.zeros((*nodes, 2), dtype=wp.vec4, device=dev)
                self.grid_sets.append((pk, *self._packed_views(nodes, pk.strides[:3], pk)))
            else:
                self.grid_sets.append((None, *(wp.zeros(nodes, dtype=t, device=dev) for t in (P.scalar, P.vec3, P.vec3))))
        return self.grid_sets[k]

    def use_grid(self, k: int) -> None:
        """Make grid set ``k`` (0, or 1 for the fused step's second) the state's grid arrays and
        rebuild the argument bundles on them (a plan records its launches with the set in use)."""
        self.grid_packed, self.grid_m, self.grid_v0, self.grid_v1 = self.grid_set(k)
        self.bundles = self._bundles()

    def _packed_views(self, shape, strides, packed=None):
        """(mass, momentum/v⁰, force/v¹) views of the packed grid's storage (``packed``, default
        the state's), of ``shape`` and byte ``strides`` (the 3D grid's, or a flat one's (32,)):
        the nodes' two vec4 halves, split by :func:`warpmpm.stages.packed_views`."""
        pk = self.grid_packed if packed is None else packed
        half0, half1 = (wp.array(ptr=pk.ptr + 16 * h, shape=tuple(shape), strides=tuple(strides), dtype=wp.vec4,
                                 device=pk.device) for h in (0, 1))
        v0, m = S.packed_views(half0)
        v1, _ = S.packed_views(half1, with_w=False)
        return m, v0, v1

    def _own(self, body: int, rows):
        """A per-particle array (n, 3) of the particles this process holds: ``rows`` (n_body,
        3) on ``body``'s (those of them held), zero on the others'."""
        out = np.zeros((self.particles.n, 3))
        start, count = self.particles.ranges[body]
        own = self.model.own
        out[start:start + count] = rows if own is None else np.asarray(rows)[own[body]]
        return out

    def _gradient(self, body, x):
        """The initial velocity gradient ∇v at positions ``x`` (k, 3) of ``body``, (k, 3, 3)
        (1/time): central differences of its velocity function, step 1e-4 Δx; zero for a
        uniform velocity."""
        g = np.zeros((len(x), 3, 3))
        if callable(body.velocity):
            h = 1e-4 * self.model.grid.cell_size
            for j in range(3):
                e = np.zeros(3)
                e[j] = h
                g[:, :, j] = (np.asarray(body.velocity(x + e), float) - np.asarray(body.velocity(x - e), float)) / (2 * h)
        return g

    def _affine_of(self, x, grad, device):
        """B⁰_p = C_p D_p on ``device`` for positions ``x`` ((k,) vec3 device array, or (k, 3)
        host positions) and gradients ``grad`` (k, 3, 3)."""
        model = self.model
        P = model.precision
        if not isinstance(x, wp.array):
            x = wp.array(np.asarray(x), dtype=P.vec3, device=device)
        aff = wp.array(grad, dtype=P.mat33, device=device)
        wp.launch(S.for_device(S.make_affine_from_gradient(P, model.shape), device, fma=model.cpu_fma), len(grad),
                  [x, P.vec3(*model.origin), P.scalar(model.inv_dx), aff], device=device)
        return aff

    def _initial_affine(self):
        """APIC's B⁰_p = C_p D_p with C_p = ∇v(x_p) the initial velocity gradient
        (:meth:`_gradient`), so each particle starts with the affine part of the initial
        motion. A rank also visits the whole scene's particles slab by slab (the initial
        energy's affine term, and the same check of the gradients on every rank)."""
        model = self.model
        grad = np.concatenate([self._gradient(body, smp["x"]) for body, smp in zip(model.bodies, model.samples)])
        finite = bool(np.all(np.isfinite(grad)))
        self._affine_energy = None
        if self.gid is not None:
            self._affine_energy = 0.0
            for b, body in enumerate(model.bodies):
                if not callable(body.velocity):
                    continue  # a uniform velocity: no gradient, no affine energy
                for _, smp in model.body_source(b)():
                    g = self._gradient(body, smp["x"])
                    if not np.all(np.isfinite(g)):
                        finite = False
                        break
                    aff = self._affine_of(smp["x"], g, "cpu").numpy()
                    self._affine_energy += self._affine_term(smp["mass"], aff, g)
        if not finite:
            raise ValueError("APIC: the initial velocity field has a non-finite gradient at some particle")
        self._initial_gradient = grad
        aff = self._affine_of(self.particles.positions, grad, model.device)
        self._initial_affine_all = aff.numpy() if self.gid is None else None
        return aff

    def _affine_term(self, mass, affine, grad) -> float:
        """Σ m_p B_p:C_p (float64, masses and B in the run's precision as the device holds them)."""
        m = np.asarray(mass).astype(self.model.precision.numpy).astype(np.float64)
        return float(np.sum(m * np.einsum("pij,pij->p", affine.astype(np.float64), grad)))

    def _initial_energy(self) -> float:
        """E₀ of the whole scene (every rank the same), from its particles as the device holds
        them (in the run's precision): in one process summed over all particles at once, on a
        rank from the scan's sums slab by slab (:mod:`warpmpm.sampling`)."""
        model = self.model
        if self.gid is not None:
            e0 = 0.5 * model.scan.kinetic
            if self.affine is not None:  # + ½m tr(C D Cᵀ) = ½m B:C, the affine field's kinetic energy
                e0 += 0.5 * self._affine_energy
            return e0
        m = self.mass_initial.astype(np.float64)
        v = np.concatenate([s["v"] for s in model.samples]).astype(self.mass_initial.dtype).astype(np.float64)
        e0 = 0.5 * float(np.sum(m[:, None] * v * v))
        if self.affine is not None:  # + ½m tr(C D Cᵀ) = ½m B:C, the affine field's kinetic energy
            e0 += 0.5 * self._affine_term(self.mass_initial, self._initial_affine_all, self._initial_gradient)
        return e0

    def _bundles(self) -> dict:
        """The argument bundles of the particle kernels (:mod:`warpmpm.stages.common`)."""
        model, st = self.model, self.particles
        P = model.precision
        if self.grid_packed is None:
            flat = [a.flatten() for a in (self.grid_m, self.grid_v0, self.grid_v1)]
        else:  # strided views do not flatten: flat views of the packed storage
            flat = list(self._packed_views((int(np.prod(self.dims)),), (32,)))

        # the per-particle errors' half of energy_p starts after the strain energies' (capacity)
        half = self.energy_p.shape[0] // 2 if model.energy_halves == 2 else 0

        def particles(parity):
            return S.particles_bundle(P, st.x[parity], st.v, st.mass, st.volume, st.stress, self.affine,
                                      self.energy_p, x_new=st.x[1 - parity])

        def view(m, v0, v1):
            return S.grid_view(P, m, v0, v1, model.origin, model.inv_dx, model.nodes, self.box_lo, self.dims)

        ctx = S.step_context(P, self.status, self.dt, self.step, self.ledger_buckets, self.vmax, self.modulus_status)
        nodes = S.grid_nodes(P, self.grid_m, self.grid_v0, self.grid_v1, self.grid_vt, self.bc_mask, self.bc_vel,
                             self.grid_fext)
        out = {"particles": [particles(0), particles(1)], "grid": view(*flat), "step": ctx, "flat_v1": flat[2],
               "nodes": nodes}
        if self.grid_vt is not None:
            out["remap"] = view(flat[0], self.grid_vt.flatten(), None)
        if self.grid_fext is not None:
            out["loads"] = view(None, None, self.grid_fext.flatten())
        out["fields"] = self._field_bundles(out, view)
        if model.contact is not None:
            def body_particles(parity, start, count):
                if count == 0:
                    # a rank holding none of the body's particles: its launches take no thread,
                    # but a bundle needs arrays, and Warp slices no empty view (nor any view of a
                    # rank's arrays while it holds no particle at all): the whole arrays serve
                    return particles(parity)
                sl = slice(start, start + count)
                # the body's strain energies from its first particle on, and with per-particle
                # errors on up to the end of its error shares, which lie ``half`` further on
                e = self.energy_p[start:half + start + count] if self.energy_p is not None else None
                aff = self.affine[sl] if self.affine is not None else None
                return S.particles_bundle(P, st.x[parity][sl], st.v[sl], st.mass[sl], st.volume[sl], st.stress[sl],
                                          aff, e, x_new=st.x[1 - parity][sl], first=start)

            out["bodies"] = [[body_particles(parity, *r) for r in st.ranges] for parity in (0, 1)]
            out["contact"] = S.contact_fields(P, self.contact_m, self.contact_v0, self.contact_v1, self.contact_grad,
                                              self.contact_dv0, self.contact_dvc, self.contact_dvct, model.contact.kind, model.contact.mu,
                                              self.contact_impulse, self.contact_flag, self.contact_reach,
                                              self.contact_normal, self.contact_heaviest, self.bc_mask)
        return out

    def _field_bundles(self, out, view) -> list[dict]:
        """Per velocity field (one without contact; one a body or group with it): its 3D arrays
        ``m``, ``v0``, ``v1``, ``vt``, ``dv0``, ``grad``, ``fext`` (the loads' node forces on the
        field, force units; None without loads) and its kernels' bundles ``grid`` (flat view),
        ``flat_v1``, ``remap``, ``nodes``, ``loads`` (the grid view the loads' scatter adds
        ``fext`` through) and ``gradient`` (the grid view of ``grad``)."""
        model = self.model
        P = model.precision
        if model.contact is None:
            dv0 = self.contact_dv0[0] if self.contact_dv0 is not None else None
            dvw = self.contact_dvw[0] if self.contact_dvw is not None else None
            dvwt = self.contact_dvwt[0] if self.contact_dvwt is not None else None
            return [dict(m=self.grid_m, v0=self.grid_v0, v1=self.grid_v1, vt=self.grid_vt, dv0=dv0, dvc=None, dvct=None,
                         dvw=dvw, dvwt=dvwt, grad=None, fext=self.grid_fext, loads=out.get("loads"),
                         grid=out["grid"], flat_v1=out["flat_v1"], remap=out.get("remap"), nodes=out["nodes"])]
        fields = []
        if self._field_views is None:
            # one view object a field and array, kept: the bundles are rebuilt whenever a rank's
            # particle ranges change, and the halo exchange keeps its buffers by array
            self._field_views = [tuple(None if a is None else a[b] for a in (
                self.contact_m, self.contact_v0, self.contact_v1, self.contact_grad, self.contact_vt, self.contact_fext))
                for b in range(model.contact.n_fields)]
        for b in range(model.contact.n_fields):
            m, v0, v1, grad, vt, fext = self._field_views[b]
            flat = [a.flatten() for a in (m, v0, v1)]
            fields.append(dict(
                m=m, v0=v0, v1=v1, vt=vt, dv0=self.contact_dv0[b], dvc=self.contact_dvc[b], dvct=self.contact_dvct[b],
                dvw=self.contact_dvw[b] if self.contact_dvw is not None else None,
                dvwt=self.contact_dvwt[b] if self.contact_dvwt is not None else None, grad=grad, grid=view(*flat), flat_v1=flat[2],
                remap=view(flat[0], vt.flatten(), None) if vt is not None else None,
                nodes=S.grid_nodes(P, m, v0, v1, vt, self.bc_mask, self.bc_vel, fext), fext=fext,
                loads=view(None, None, fext.flatten()) if fext is not None else None,
                gradient=view(None, grad.flatten(), None)))
        return fields

    def __getattr__(self, name):
        # the particle arrays read as the state's own (``state.n``, ``state.positions``,
        # ``state.internal``...): a step advances both, and callers need not know the split
        if name != "particles" and "particles" in self.__dict__:
            return getattr(self.particles, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    # -- queries ---------------------------------------------------------------------------

    def energy_halves(self) -> list:
        """The per-particle energy array as views of n values each (none, one or two)."""
        e = self.energy_p
        if e is None:
            return []
        n = self.particles.n
        if e.shape[0] == n:
            return [e]
        return [wp.array(ptr=e.ptr + k * n * 8, dtype=wp.float64, shape=(n,), device=e.device) for k in (0, 1)]

    def device_bytes(self) -> int:
        """Device memory held by particle, grid and ledger arrays (bytes)."""
        grid = [a for gs in self.grid_sets for a in ((gs[0],) if gs[0] is not None else gs[1:])]
        grid.append(self.grid_vt)
        if self.contact_m is not None:
            grid = [self.contact_m, self.contact_v0, self.contact_v1, self.contact_vt, self.contact_grad]
        arrays = grid + [self.contact_dv0, self.contact_dvc, self.contact_dvct, self.contact_dvw, self.contact_dvwt,
                         self.contact_flag, self.contact_impulse, self.contact_rows, self.contact_reach,
                         self.contact_normal, self.contact_heaviest, *self.wall_reach,
                         self.contact_fext if self.contact_fext is not None else self.grid_fext,
                         *self.load_forces, *self.load_offsets, *(a for t in self.load_tables for a in t), self.load_beyond,
                         self.bc_mask, self.bc_vel, self.damping_alpha, self.kinetic, self.ledger_rows, self.ledger_buckets,
                         self.ledger_row, self.ledger_totals, self.status, self.modulus_status, self.dt, self.vmax,
                         self.step, self.time, self.energy_p, self.affine]
        extra = self.sorter.bytes() if self.sorter is not None else 0
        return self.particles.bytes() + extra + sum(a.capacity for a in arrays if a is not None)

    def original_order(self):
        """Index array putting sorted particles back in their original order (None if unsorted)."""
        if self.sorter is None:
            return None
        return np.argsort(self.particles.ids.numpy(), kind="stable")

    def original_index(self, i: int) -> int:
        return i if self.sorter is None else int(self.particles.ids.numpy()[i])

    # -- ledger read-back ------------------------------------------------------------------------

    def flush_ledger(self):
        """Read the ledger rows kept on the device into :attr:`ledger` and clear them."""
        if self.ledger is None or self.pending == 0:
            self.pending = 0
            return
        rows = self.ledger_rows.numpy()[: self.pending].copy()
        if self.reduce_rows is not None:
            rows = self.reduce_rows(rows)
        self.ledger.append(rows)
        if self.contact_rows is not None:
            forces = self.contact_rows.numpy()[: self.pending].copy()
            if self.sum_over_ranks is not None:  # each rank's impulses are those of its own nodes
                forces = self.sum_over_ranks(forces)
            self.contact_forces_host.append(forces)
        self.ledger_rows.zero_()
        self.ledger_row.zero_()
        self.pending = 0

    # -- checkpoints ------------------------------------------------------------------------

    def _arrays(self):
        """(key, device array) of everything a checkpoint restores."""
        st = self.particles
        arrays = [("x0", st.x[0]), ("x1", st.x[1]), ("v", st.v), ("mass", st.mass), ("volume", st.volume),
                  ("stress", st.stress), ("status", self.status), ("dt_now", self.dt),
                  ("step_device", self.step), ("time_device", self.time)]
        arrays += [("ids", st.ids if self.sorter is not None else None), ("energy_p", self.energy_p),
                   ("affine", self.affine)]
        arrays += [(f"internal_{i}", q) for i, q in enumerate(st.internal)]
        # the loads' particle forces: sorting permutes them with the particles
        arrays += [(f"load_force_{i}", f) for i, f in enumerate(self.load_forces)]
        arrays += [(f"load_offset_{i}", d) for i, d in enumerate(self.load_offsets)]
        arrays += [("damping_alpha", self.damping_alpha), ("damping_kinetic", self.kinetic),
                   ("ledger_totals", self.ledger_totals if self.ledger is not None else None)]
        return [(key, arr) for key, arr in arrays if arr is not None]  # those this scene has

    def state_dict(self) -> dict[str, np.ndarray]:
        """The full mutable state as numpy copies, for a checkpoint (see :mod:`warpmpm.checkpoint`).

        Keys: ``steps``, ``parity`` (which position buffer is current), ``dt``, ``scheme``,
        ``precision``, ``x0`` and ``x1`` (both position buffers), ``v``, ``mass``, ``volume``,
        ``stress``, ``internal_<i>`` per body, ``status``; with the ledger on also
        ``ledger_rows`` (every per-step row so far), ``ledger_energy_initial`` and
        ``ledger_totals`` (the device-side running sums), and with contact ``contact_forces``
        (the contact force on each field every step so far, (steps, fields, 3), force units),
        so that a resumed run's :meth:`~warpmpm.Simulation.contact_forces` covers the whole run;
        with contact or friction walls ``contact_flag`` (the nodes the last step corrected), so
        that the particles' contact flags read after a restore are those of the step saved.
        Other grid arrays are not part of the state: every step rebuilds them from the particles.
        """
        self.flush_ledger()
        model = self.model
        d = {"steps": np.int64(self.steps), "parity": np.int64(self.particles.parity), "dt": np.float64(model.dt0),
             "mass_initial": self.mass_initial, "scheme": np.str_(model.scheme.name),
             "precision": np.str_(model.precision.name), "scene": np.str_(json.dumps(model.describe())),
             "scene_digest": np.str_(model.digest())}
        for key, arr in self._arrays():
            if key != "ledger_totals":
                d[key] = arr.numpy().copy()
        d["since_sort"] = np.int64(self.since_sort)
        if self.ledger is not None:
            raw = self.ledger.raw()
            d["ledger_rows"] = np.stack([raw[name] for name in raw], axis=1)
            d["ledger_energy_initial"] = np.float64(self.ledger.energy_initial)
            d["ledger_totals"] = self.ledger_totals.numpy().copy()
            if self.contact_rows is not None:
                d["contact_forces"] = self._contact_forces()
        if self.contact_flag is not None:
            # the nodes the last step's contact or friction-wall stage corrected: the particles'
            # contact flags are read from them, and only a step can rebuild them (from the grid of
            # that step, which the particles no longer carry)
            d["contact_flag"] = self.contact_flag.numpy().copy()
        return d

    def _contact_forces(self) -> np.ndarray:
        """The contact force on each field per step read back so far, (steps, fields, 3), float64
        (force units)."""
        chunks = self.contact_forces_host
        return np.concatenate(chunks) if chunks else np.zeros((0, self.model.contact.n_fields, 3))

    def _check_masses(self, mass, volume, ids, mass_initial):
        """A checkpoint's particles keep their scene's masses ``mass_initial`` (the whole
        scene's, checked against :attr:`mass_digest`) and positive volumes; only a removed
        particle (``out_of_grid="remove"``) has mass and volume zero."""
        order = None if ids is None else np.argsort(np.asarray(ids), kind="stable")
        m = mass if order is None else mass[order]
        vol = volume if order is None else volume[order]
        removed = (m == 0) & (vol == 0)
        if not self.model.removing:
            removed[:] = False
        wrong = ~removed & ((m != mass_initial) | ~(vol > 0))
        if np.any(wrong):
            i = int(np.argmax(wrong))
            raise ValueError(f"checkpoint does not fit this scene: particle {i} has mass {m[i]!r} and volume {vol[i]!r} "
                             f"there, the scene gives it mass {mass_initial[i]!r} and a volume > 0 "
                             f"({int(wrong.sum())} such particles): the file was altered or comes from another scene")

    def in_particle_order(self, state):
        """``state`` with its particles in the order this state keeps them: a state written
        with sorting on (its ``ids``: each slot's original index) loaded where nothing sorts
        (the CPU's default, a decomposed run) is put back in the original order, and a state
        written unsorted loaded where sorting is on gets ``ids`` of that order, so that every
        particle keeps its identity either way. Other states are returned as they are."""
        sorts = self.sorter is not None
        if not isinstance(state, Mapping) or "v" not in state or ("ids" in state) == sorts:
            return state
        n = len(state["v"])
        if sorts:
            return dict(state, ids=np.arange(n, dtype=_host_layout(self.particles.ids)[1]))
        order = self.sorted_slots(state)
        out = {k: v for k, v in state.items() if k != "ids"}
        for key, value in state.items():
            if is_particle_key(key) and key != "ids":
                out[key] = np.asarray(value)[order]
        if "energy_p" in state:
            e = np.asarray(state["energy_p"])
            out["energy_p"] = e.reshape(-1, n)[:, order].reshape(-1)
        starts = np.cumsum([0] + list(self.model.counts))
        for b, (start, stop) in enumerate(zip(starts[:-1], starts[1:])):
            q = state.get(f"internal_{b}")
            if q is not None and len(q) == stop - start and stop > start:  # sorting keeps each body's range
                out[f"internal_{b}"] = np.asarray(q)[order[start:stop] - start]
        if "status" in state:
            out["status"] = status_by_index(state)
        return out

    def sorted_slots(self, state):
        """The slot of each particle (by original index) in ``state``, where it was written with
        sorting on (its ``ids``) and this state sorts nothing; None for any other state. Raises
        ``ValueError`` unless the ``ids`` name each particle once."""
        if self.sorter is not None or not isinstance(state, Mapping) or "v" not in state or "ids" not in state:
            return None
        n = len(state["v"])
        ids = np.asarray(state["ids"])
        order = np.argsort(ids, kind="stable")
        if ids.shape != (n,) or not np.array_equal(ids[order], np.arange(n)):
            raise ValueError(f"checkpoint array 'ids' must hold each particle's index once ({n} particles): the file "
                             f"was damaged or altered")
        return order

    def check_state_dict(self, state, layout=None):
        """Raise ``ValueError`` when ``state`` (a :meth:`state_dict`) does not fit this scene
        (particle count, time step, scheme, precision, masses, array shapes, internal
        variables, ledger on or off); nothing is changed. ``layout``: (particles, rows of each
        body's internal variables) of the arrays it is to be loaded into, where that is not
        this state's own (a rank of a decomposed run checks a whole run's state before it
        rearranges anything). Returns the checked contact flags and contact forces (None
        where the scene keeps none)."""
        model = self.model

        def need(key):
            if key not in state:
                raise ValueError(f"checkpoint state lacks {key!r}: it was not written by Simulation.state_dict")
            return np.asarray(state[key])

        n = self.particles.n if layout is None else int(layout[0])
        rows = None if layout is None else [int(r) for r in layout[1]]

        def wanted(key, arr):  # (shape, dtype) the state's array must have
            shape, dtype = _host_layout(arr)
            if layout is None:
                return shape, dtype
            if is_particle_key(key):
                return (n,) + shape[1:], dtype
            if key == "energy_p":
                return (model.energy_halves * n,), dtype
            if key.startswith("internal_"):
                return (rows[int(key[len("internal_"):])],) + shape[1:], dtype
            return shape, dtype

        if str(need("scene_digest")) != model.digest():
            raise ValueError("checkpoint does not fit this scene: " + _scene_difference(str(need("scene")), model.describe())
                             + "; rebuild the Simulation with the scene and SolverConfig the checkpoint came from")
        fits = [("scheme", str(need("scheme")), model.scheme.name),
                ("precision", str(need("precision")), model.precision.name),
                ("dt", float(need("dt")), model.dt0),
                ("particle count", len(need("v")), n)]
        for what, got, want in fits:
            if got != want:
                raise ValueError(f"checkpoint does not fit this scene: {what} is {got!r} there, {want!r} here; "
                                 "rebuild the Simulation with the scene and SolverConfig the checkpoint came from")
        mass_initial = need("mass_initial")
        if (mass_initial.shape != (model.n_particles,) or mass_initial.dtype != self.mass_initial.dtype
                or hashlib.sha256(np.ascontiguousarray(mass_initial).tobytes()).hexdigest() != self.mass_digest):
            raise ValueError("checkpoint does not fit this scene: particle masses differ; "
                             "rebuild the Simulation with the scene the checkpoint came from")
        has_ledger = "ledger_rows" in state
        if has_ledger != (self.ledger is not None):
            raise ValueError(f"checkpoint was written with energy={has_ledger}, this Simulation has "
                             f"energy={self.ledger is not None}: build it with the same RunConfig.energy")
        for key, arr in self._arrays():
            value = need(key)
            shape, dtype = wanted(key, arr)
            if value.shape != shape or value.dtype != dtype:
                raise ValueError(f"checkpoint array {key!r} has shape {value.shape} and dtype {value.dtype}, this scene "
                                 f"needs {shape} and {dtype}")
        for key in ("parity", "steps", "since_sort") + (("ledger_energy_initial", "ledger_rows") if has_ledger else ()):
            need(key)
        if has_ledger:  # read after the particles are assigned: checked here, before
            e0, rows = need("ledger_energy_initial"), need("ledger_rows")
            if e0.shape != () or e0.dtype.kind != "f" or not np.isfinite(e0):
                raise ValueError(f"checkpoint entry 'ledger_energy_initial' must be one finite number, got shape "
                                 f"{e0.shape} and dtype {e0.dtype}: the state was altered or not written by "
                                 f"Simulation.state_dict")
            if rows.ndim != 2 or rows.shape[1] != N_COLUMNS or rows.dtype.kind != "f":
                raise ValueError(f"checkpoint entry 'ledger_rows' must be floats of shape (steps, {N_COLUMNS}), got "
                                 f"shape {rows.shape} and dtype {rows.dtype}: the state was altered or not written "
                                 f"by Simulation.state_dict of this warpmpm")
        for key, ok, what in (("parity", lambda k: k in (0, 1), "0 or 1 (the current position buffer)"),
                              ("steps", lambda k: k >= 0, "an integer >= 0"),
                              ("since_sort", lambda k: k >= 0, "an integer >= 0")):
            value = need(key)
            if value.shape != () or value.dtype.kind not in "iu" or not ok(int(value)):
                raise ValueError(f"checkpoint entry {key!r} is {value!r}, it must be {what}: the state was altered "
                                 f"or not written by Simulation.state_dict")
        self._check_masses(need("mass"), need("volume"), state.get("ids"), mass_initial)
        flag = self._restored_contact_flag(state)
        forces = None
        if has_ledger and self.contact_rows is not None:
            forces = self._restored_contact_forces(state, len(need("ledger_rows")))
        return flag, forces

    def load_state_dict(self, state) -> None:
        """Restore a :meth:`state_dict` into this state, of a model built from the same scene.

        Raises ``ValueError`` when the state does not fit this scene (:meth:`check_state_dict`),
        before anything is changed."""
        self.load_checked(state, *self.check_state_dict(state))

    def load_checked(self, state, flag, forces) -> None:
        """Restore ``state``, which :meth:`check_state_dict` found fit and whose arrays have this
        state's shapes, with the contact flags and forces that check returned."""
        model = self.model
        self.prescattered = False  # the fused step scatters the restored particles afresh

        def need(key):
            return np.asarray(state[key])

        has_ledger = "ledger_rows" in state
        for key, arr in self._arrays():
            arr.assign(need(key))
        if self.contact_flag is not None:
            self.contact_flag.assign(flag)
        if self.load_beyond is not None:  # the restored state's own: no shares lost yet
            self.load_beyond.zero_()
        if self.modulus_status is not None:  # the restored state is judged afresh
            self.modulus_status.assign(_modulus_status0())
        self.particles.parity = int(need("parity"))
        self.steps = int(need("steps"))
        self.since_sort = int(need("since_sort"))
        self.pending = 0
        if has_ledger:
            self.ledger_rows.zero_()
            self.ledger_row.zero_()
            cfg = model.config
            self.ledger = EnergyLedger(model.scheme.name, float(need("ledger_energy_initial")), cfg.transfer, cfg.alpha)
            self.ledger.append(need("ledger_rows"))
            if forces is not None:
                self.contact_forces_host = [forces]

    def _restored_contact_flag(self, state):
        """A checkpoint's node contact flags, checked against this scene's nodes (zeros for a
        state written before they were kept: the flags then read zero until the next step)."""
        if self.contact_flag is None:
            return None
        want = tuple(self.contact_flag.shape)
        if "contact_flag" not in state:
            return np.zeros(want, dtype=np.int32)
        flag = np.asarray(state["contact_flag"])
        whole = tuple(int(n) for n in self.model.nodes)
        if want != whole and flag.shape == whole:  # a rank of a decomposed run: its box of the whole grid's
            flag = flag[tuple(slice(lo, hi) for lo, hi in self.box)]
        if flag.shape != want or flag.dtype != np.int32:
            raise ValueError(f"checkpoint array 'contact_flag' has shape {flag.shape} and dtype {flag.dtype}, this "
                             f"scene needs {want} and int32 (one flag a node of the padded grid)")
        return flag

    def _restored_contact_forces(self, state, steps: int) -> np.ndarray:
        """A checkpoint's contact-force history, checked against its ledger's step count
        ``steps`` and this scene's fields."""
        want = (steps, self.model.contact.n_fields, 3)
        if "contact_forces" not in state:
            raise ValueError("checkpoint state lacks 'contact_forces', which a scene with contact and the ledger "
                             "keeps: it was not written by Simulation.state_dict of this scene")
        forces = np.asarray(state["contact_forces"])
        if forces.shape != want or forces.dtype != np.float64:
            raise ValueError(f"checkpoint array 'contact_forces' has shape {forces.shape} and dtype {forces.dtype}, "
                             f"this scene needs {want} and float64 (one row of fields × 3 forces a ledger step)")
        return forces.copy()


# the state dict's arrays of one row a particle (the loads' forces and offsets too, by prefix)
_PARTICLE_KEYS = ("x0", "x1", "v", "mass", "volume", "stress", "ids", "affine")


def is_particle_key(key: str) -> bool:
    """Whether a state dict's array ``key`` holds one row a particle, in the particles' slots."""
    return key in _PARTICLE_KEYS or key.startswith(("load_force_", "load_offset_"))


def _modulus_status0() -> list:
    """The wave-modulus slots before anything is flagged (the first-particle and step slots
    keep minima)."""
    out = [0] * S.MODULUS_SIZE
    out[S.MODULUS_FIRST] = out[S.MODULUS_STEP] = 2**31 - 1
    return out


def status_by_index(state) -> np.ndarray:
    """The status slots of a state written with sorting on (its ``ids``), with the first
    failing particles named by original index instead of by slot."""
    status, ids = np.array(state["status"]), np.asarray(state["ids"])
    for slot in (S.STATUS_FIRST_OUT, S.STATUS_FIRST_NONFINITE, S.STATUS_FIRST_RUNAWAY):
        if 0 <= status[slot] < len(ids):
            status[slot] = ids[status[slot]]
    return status


def _host_layout(arr) -> tuple[tuple, np.dtype]:
    """(shape, dtype) of ``arr.numpy()``, without copying it to the host."""
    dt = arr.dtype
    return (tuple(arr.shape) + tuple(getattr(dt, "_shape_", ())),
            np.dtype(wp.dtype_to_numpy(getattr(dt, "_wp_scalar_type_", dt))))


def _scene_difference(saved: str, here: dict) -> str:
    """What differs between a checkpoint's scene description (JSON text) and this one's."""
    try:
        there = json.loads(saved)
    except ValueError:
        return "its scene description is not readable"
    keys = sorted(set(there) | set(here))
    diff = [f"{k} is {there.get(k, '(absent)')!r} there, {here.get(k, '(absent)')!r} here"
            for k in keys if there.get(k) != here.get(k)]
    return "; ".join(diff) if diff else "its scene digest differs"
