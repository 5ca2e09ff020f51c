"""A step's plan: the scheme's stage list, a fusion pass over it, and a table of builders that
turn each (fused) stage into the launches one step makes, in order.

* :func:`fuse_stages` is the fusion pass: the force scatter joins the mass/momentum scatter
  when no stress update lies between them (USL, MUSL), and the gather takes a directly
  following stress update from v¹ (USL, USAVG's second half). Same results to round-off.
* :data:`BUILDERS` maps a planned stage's kind to ``build_<kind>(step, stage)``, which adds
  the stage's launches through :meth:`StepBuilder.launch`; boundary objects
  (:mod:`warpmpm.boundaries`) add theirs after scatters, velocity solves and the gather. A new
  stage kind is one builder and one entry in the table.
* :class:`Plan` holds the launches of a step for each position parity and prints what one step
  launches (:meth:`Plan.describe`): kernel, stage and the paper's equations.
"""

from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from . import energy as E
from . import stages as S
from .boundaries import PeriodicFaces
from .contact import particle_half_widths
from .damping import KineticDamping
from .energy import N_COLUMNS
from .material_probe import material_fault, signature
from .scheduler import Scheme, Stage

__all__ = ["PlannedStage", "Launch", "StepBuilder", "Plan", "BUILDERS", "fuse_stages", "fuse_across_steps", "with_loads",
           "with_kinetic_damping", "with_contact"]


@dataclass(frozen=True)
class PlannedStage:
    """A stage of the plan: ``kind`` one of :data:`BUILDERS`; ``stage`` the scheme's stage it
    comes from (with its field and fraction); ``fused`` the stages merged into it by
    :func:`fuse_stages`; ``before_force`` whether it runs before the scheme's force stage (its
    stress updates then enter Eq. 42's early tangent column, else Eq. 50's late one)."""

    kind: str
    stage: Stage | None = None
    fused: tuple[Stage, ...] = ()
    before_force: bool = False


def fuse_stages(scheme: Scheme, fuse: bool) -> list[PlannedStage]:
    """The fusion pass: the scheme's stages, with the force scatter merged into the mass and
    momentum scatter (kind ``p2g_force``) when no stress update lies between them, and the
    gather merged with a directly following stress update from v¹ (kind ``g2p_stress``).
    ``fuse=False`` keeps every stage its own; the ledger's reduction and the clock close the
    step either way."""
    stages = list(scheme.stages)
    kinds = [s.kind for s in stages]
    i_force = scheme.force_index()
    i_p2g = kinds.index("p2g")
    fuse_force = fuse and i_p2g < i_force and "stress" not in kinds[i_p2g:i_force]
    out: list[PlannedStage] = []
    skip = set()
    for i, st in enumerate(stages):
        if i in skip:
            continue
        early = i < i_force
        if st.kind == "p2g" and fuse_force:
            out.append(PlannedStage("p2g_force", st, (stages[i_force],), early))
            skip.add(i_force)
            continue
        nxt = stages[i + 1] if i + 1 < len(stages) else None
        if st.kind == "g2p" and fuse and nxt is not None and nxt.kind == "stress" and nxt.field == "v1":
            out.append(PlannedStage("g2p_stress", nxt, (st, nxt), i + 1 < i_force))
            skip.add(i + 1)
            continue
        out.append(PlannedStage(st.kind, st, (), early))
    out.append(PlannedStage("ledger_reduce"))
    out.append(PlannedStage("clock"))
    return out


def fuse_across_steps(stages: list[PlannedStage]) -> tuple[list[PlannedStage], list[PlannedStage]]:
    """The fused step's pass (:mod:`warpmpm.stages.fused`): a step that begins with the mass,
    momentum and force scatter becomes (prologue, step), the prologue the first step's scatter,
    run once before stepping, and the step's last particle pass scattering the next step's
    particles at x¹ as well. The step's particle work after :func:`fuse_stages` must end as

    * USL: the fused gather and stress update from v¹, which becomes kind ``g2p2g``, scattering
      into the other set of grid arrays (it still reads this step's);
    * MUSL: the gather, the re-map and the stress update from ṽ: the gather and the re-map
      scatter become one pass (kind ``g2p_remap``, then ṽ's node stages), and the stress update
      scatters the next step's particles (kind ``stress_p2g``) into this step's grid arrays,
      which nothing reads after ṽ is made.

    Only the ledger's reduction and the clock may follow."""
    kinds = [ps.kind for ps in stages]
    i = max(k for k, kind in enumerate(kinds) if kind not in ("ledger_reduce", "clock"))  # the last particle pass
    usl = kinds[i] == "g2p_stress" and kinds.count("g2p_stress") == 1 and "g2p" not in kinds
    musl = (kinds[i - 2:i + 1] == ["g2p", "remap", "stress"] and stages[i].stage.field == "vt"
            and kinds.count("stress") == 1 and "g2p_stress" not in kinds)
    if kinds[0] != "p2g_force" or not (usl or musl):
        raise ValueError(f"fuse_steps needs a step that starts with the fused force scatter and ends its particle work "
                         f"with the fused gather and stress update (USL) or with the gather, the re-map and the "
                         f"stress update from ṽ (MUSL), followed only by the ledger's reduction and the clock; "
                         f"this one's stages are {kinds}")
    scatter = (stages[0].stage,) + stages[0].fused
    if usl:
        g = stages[i]
        return [stages[0]], stages[1:i] + [PlannedStage("g2p2g", g.stage, g.fused + scatter, g.before_force)] + stages[i + 1:]
    gather, remap, stress = stages[i - 2:i + 1]
    return [stages[0]], stages[1:i - 2] + [
        PlannedStage("g2p_remap", remap.stage, (gather.stage, remap.stage), gather.before_force),
        PlannedStage("stress_p2g", stress.stage, (stress.stage,) + scatter, stress.before_force)] + stages[i + 1:]


def with_loads(stages: list[PlannedStage]) -> list[PlannedStage]:
    """The loads' scatter (:mod:`warpmpm.loads`) right after the mass and momentum scatter: it
    reads the positions at the start of the step, as every scatter does, and the node update
    adds its forces. It shares each force among the stencil's nodes with mass, so it runs before
    the boundary objects fold the scatter's ghost and periodic images (the mass scatter's folds
    wait for it), and its own node forces are folded the same way after it."""
    i = next(k for k, ps in enumerate(stages) if ps.kind in ("p2g", "p2g_force"))
    return stages[:i + 1] + [PlannedStage("loads")] + stages[i + 1:]


def with_kinetic_damping(stages: list[PlannedStage]) -> list[PlannedStage]:
    """Kinetic-energy-peak relaxation (:mod:`warpmpm.damping`): the velocity reset first, before
    the scatter reads the velocities, and the peak test after the ledger's row is summed, before
    the clock adds the row to the totals."""
    i = next(k for k, ps in enumerate(stages) if ps.kind == "clock")
    return [PlannedStage("kinetic_reset")] + stages[:i] + [PlannedStage("kinetic_peak")] + stages[i:]


def with_contact(stages: list[PlannedStage]) -> list[PlannedStage]:
    """The contact and friction-wall stages (:mod:`warpmpm.contact`): ``contact_v0`` right after
    the velocity solve (before any strain increment from v⁰: USF, USAVG) and ``contact_v1``
    right after the node update (before the gather and any strain increment from v¹ or ṽ), in
    every scheme."""
    out = []
    for ps in stages:
        out.append(ps)
        if ps.kind == "grid_velocity":
            out.append(PlannedStage("contact_v0"))
        if ps.kind == "grid_update":
            out.append(PlannedStage("contact_v1"))
    return out


@dataclass(frozen=True)
class Launch:
    """One call of a step: ``stage`` the planned stage it serves, ``name`` the kernel (or
    ``memset``), ``equations`` what it computes (the paper's equations), ``call`` the recorded
    launch (no arguments), ``kernel`` the kernel the stage's builder made and ``launched`` the
    one that runs (its deterministic or CPU twin, :func:`~warpmpm.stages.for_device`)."""

    stage: str
    name: str
    equations: str
    call: object = field(repr=False)
    kernel: object = field(default=None, repr=False)
    launched: object = field(default=None, repr=False)


class StepBuilder:
    """Collects the launches of one step (position buffer ``parity``) for ``model`` and ``state``."""

    def __init__(self, model, state, parity: int):
        self.model, self.state, self.parity = model, state, parity
        self.launches: list[Launch] = []
        self.current = ""
        P = model.precision
        self.P = P
        self.bundles = state.bundles
        self.particles = state.bundles["particles"][parity]
        self.grid = state.bundles["grid"]
        self.ctx = state.bundles["step"]
        # the grid kernels' launch: the node arrays' extent (the padded grid, or a rank's box)
        self.nodes = state.dims
        # nodes lighter than this get zero velocity and acceleration (the guard of Eqs. 6, 10)
        self.m_tiny = P.scalar(model.config.mass_tolerance * state.mass_mean)
        self.ledger_on = state.ledger is not None
        # the velocity fields (one, or one a body with contact) and the field the hooks serve now
        self.fields = state.bundles["fields"]
        self.field = 0
        self.contact = model.contact
        self.deferred_fold = None  # the mass scatter's folds, while the loads' scatter runs
        self.exchange = state.exchange
        self._in_flight = None  # (finish call, name, what, parts) of an exchange posted, not yet finished

    def launch(self, kernel, dim, inputs, equations: str):
        """Record ``kernel`` over ``dim`` threads with ``inputs`` (by position), for the stage
        being built; ``equations`` says what it computes."""
        self.settle()
        self._record(kernel, dim, inputs, equations)

    def _record(self, kernel, dim, inputs, equations: str):
        launched = kernel
        # float atomics reduced in a fixed order (PerfConfig.deterministic); the CPU's launches add
        # in order already
        if self.model.deterministic and self.model.device.is_cuda:
            launched = S.deterministic_kernel(launched)
        launched = S.for_device(launched, self.model.device, fma=self.model.cpu_fma)
        cmd = wp.launch(launched, dim=dim, inputs=inputs, device=self.model.device, record_cmd=True)
        # no command for an empty launch (a rank holding none of a body's particles)
        call = cmd.launch if cmd is not None else _nothing
        self.launches.append(Launch(self.current, kernel.key, equations, call, kernel, launched))

    def launch_nodes(self, kernel, inputs, equations: str):
        """Record a grid kernel over the node arrays (``inputs[0]`` its
        :func:`~warpmpm.stages.common.grid_nodes_struct`) whose threads each read and write
        their own node only (the ledger's buckets aside). With an exchange in flight it runs
        first on the nodes that exchange leaves alone, while the messages travel, then the
        exchange is finished and it runs on the rest of the box: every node computes what it
        would after the exchange, so the particles get the same bits; only the ledger's buckets
        add the nodes' terms in another order."""
        core, rest = self._in_flight[3] if self._in_flight is not None else (None, ())
        if core is None:
            self.launch(kernel, self.nodes, inputs, equations)
            return
        self._record(kernel, _extent(core), [S.grid_nodes_in(self.P, inputs[0], core), *inputs[1:]],
                     equations + " [while the exchange is in flight]")
        self.settle()
        for box in rest:
            self._record(kernel, _extent(box), [S.grid_nodes_in(self.P, inputs[0], box), *inputs[1:]],
                         equations + " [nodes the exchange wrote]")

    def memset(self, array, what: str):
        """Record the zeroing of ``array`` for the stage being built."""
        self.settle()
        self.launches.append(Launch(self.current, "memset", what, array.zero_))

    def host(self, call, name: str, what: str):
        """Record a host call (no arguments) for the stage being built: an exchange between
        ranks (:mod:`warpmpm.halo`)."""
        self.settle()
        self.launches.append(Launch(self.current, name, what, call))

    def start_exchange(self, start, finish, name: str, what: str, parts):
        """Record an exchange split in two: ``start()`` (posting its messages, returning what
        ``finish`` takes) now, and ``finish(started)`` (waiting for them and applying them)
        before the next launch, or inside the next :meth:`launch_nodes`, which runs on
        ``parts[0]`` (the nodes the exchange leaves alone; None: none) in between and on the
        boxes ``parts[1]`` after."""
        self.settle()
        slot = [None]  # the step's exchange in flight, from its start to its finish

        def post():
            slot[0] = start()

        self.launches.append(Launch(self.current, f"{name}_start", what + ": posted", post))
        self._in_flight = (lambda: finish(slot[0]), name, what, parts)

    def settle(self):
        """Record the finish of the exchange in flight, if any."""
        if self._in_flight is not None:
            call, name, what, _ = self._in_flight
            self._in_flight = None
            self.launches.append(Launch(self.current, f"{name}_finish", what + ": waited for, applied", call))

    # the boundary objects' hooks, in order, for field ``field``
    def after_scatter(self, grid_m, grid_a, grid_b=None, field: int = 0, exchange: bool = True):
        self.field = field
        for bc in self.model.boundaries:
            bc.after_scatter(self, grid_m, grid_a, grid_b)
        if exchange and self.exchange is not None:  # the ghosts' partial sums to their owners
            self.exchange.after_scatter(self, grid_m, grid_a, grid_b)

    def after_velocity(self, grid_v, field: int = 0):
        self.field = field
        if self.exchange is not None:  # the owners' velocities to the ghosts, before any unfold reads them
            self.exchange.after_velocity(self, grid_v)
        for bc in self.model.boundaries:
            bc.after_velocity(self, grid_v)

    def refresh_velocity(self, grid_v, field: int = 0):
        self.field = field
        for bc in self.model.boundaries:
            bc.refresh_velocity(self, grid_v)

    def after_gather(self, x_new):
        for bc in self.model.boundaries:
            bc.after_gather(self, x_new)

    def groups(self):
        """(particle bundle, field index, thread count) of each launch over particles: all of
        them into the one field, or with contact each body into its own field."""
        if self.contact is None:
            return [(self.particles, 0, self.state.particles.n)]
        bodies = self.bundles["bodies"][self.parity]
        st = self.state.particles
        return [(bodies[b], self.contact.field_of[b], count) for b, (_, count) in enumerate(st.ranges)]

    def for_each_body(self):
        """(material kernel, internal variables, offset, count, particle bundle, field index)
        of each body: with contact the bundle holds the body's particles alone (offset 0)."""
        st = self.state.particles
        out = []
        for b, (mk, q, (start, count)) in enumerate(zip(self.model.materials, st.internal, st.ranges)):
            if self.contact is None:
                out.append((mk, q, start, count, self.particles, 0))
            else:
                out.append((mk, q, 0, count, self.bundles["bodies"][self.parity][b], self.contact.field_of[b]))
        return out


def _nothing():
    pass


def _extent(box):
    return tuple(hi - lo for lo, hi in box)


def _clear_grid(step: StepBuilder, what: str = "clear the grid"):
    state = step.state
    if state.contact_m is not None:
        for a in (state.contact_m, state.contact_v0, state.contact_v1):
            step.memset(a, "clear the bodies' fields")
    elif state.grid_packed is None:
        for a in (state.grid_m, state.grid_v0, state.grid_v1):
            step.memset(a, what)
    else:
        step.memset(state.grid_packed, what)
    if state.contact_flag is not None:
        step.memset(state.contact_flag, "clear the contact flags")


def _scatter(step: StepBuilder, with_force: bool):
    model, state = step.model, step.state
    kernel = S.make_p2g(step.P, model.shape, with_mass=True, with_force=with_force, affine=state.affine is not None,
                        warp_sum=model.scatter == "warp", packed=model.packed, plain_atomics=model.deterministic)
    eq = "mass, momentum (Eqs. 4-5)" + (" and internal force (Eq. 9)" if with_force else "")
    for P, f, n in step.groups():
        step.launch(kernel, n, [P, step.fields[f]["grid"], step.ctx], eq)
    # the loads' scatter, next, shares its force by the node masses before the folds (a decomposed
    # run sums the ranks' shares first, and the loads then read the masses with their ghosts)
    if model.loads:
        step.deferred_fold = [((fld["m"], fld["v0"], fld["v1"] if with_force else None), f)
                              for f, fld in enumerate(step.fields)]
        if step.exchange is not None:  # (one field: contact is refused in a decomposed run)
            for args, f in step.deferred_fold:
                step.exchange.after_scatter(step, *args)
    else:
        for f, fld in enumerate(step.fields):
            step.after_scatter(fld["m"], fld["v0"], fld["v1"] if with_force else None, field=f)


def build_p2g(step: StepBuilder, ps: PlannedStage):
    _clear_grid(step)
    _scatter(step, False)


def build_p2g_force(step: StepBuilder, ps: PlannedStage):
    _clear_grid(step)
    _scatter(step, True)


def build_grid_velocity(step: StepBuilder, ps: PlannedStage):
    state = step.state
    kernel = S.make_grid_velocity(step.P, has_bc=state.bc_mask is not None, with_ledger=step.ledger_on,
                                  plain_atomics=step.model.deterministic)
    for f, fld in enumerate(step.fields):
        step.launch_nodes(kernel, [fld["nodes"], step.m_tiny, state.ledger_buckets],
                          "v⁰ = p/m (Eq. 6), prescribed components")
        step.after_velocity(fld["v0"], field=f)


def _stress_options(step: StepBuilder, mk):
    cfg = step.model.config
    return dict(update_volume=cfg.update_volume, plain_atomics=step.model.deterministic, with_ledger=step.ledger_on,
                track_energy=step.state.energy_p is not None, strain_limit=cfg.strain_increment_limit,
                stored_energy=mk.stored_energy, wave_modulus=mk.wave_modulus if cfg.adaptive_dt else None,
                volume_floor=cfg.min_volume_ratio or None)


@contextlib.contextmanager
def _material_code(step, body, mk):
    """Around the launch of a kernel that calls ``body``'s material functions (``mk``: its
    MaterialKernel): where the kernel fails to build, each of the material's functions is
    compiled alone with warpmpm's argument types (:func:`~warpmpm.material_probe.material_fault`);
    if one fails there, say which material, body and function it is, what is wrong and the
    signature it must have, with Warp's message (which names the function's file and line).
    Otherwise the failure is warpmpm's own, and goes on as it came."""
    try:
        yield
    except Exception as exc:
        model = step.model
        fault = material_fault(mk, step.P, model.device, wave_modulus=model.config.adaptive_dt)
        if fault is None:
            raise
        function, what, message = fault
        reason = f" ({message.rsplit(';', 1)[-1].strip()})" if message else ""
        role = function.split(" ", 1)[0]
        raise TypeError(f"{type(body.material).__name__} of body {body.name!r}: its {function} does not compile in "
                        f"warpmpm's kernels: {what}{reason}. warpmpm calls {signature(role, step.P)} over the material's "
                        f"wp.struct (docs/materials.md, 'Writing your own')"
                        + (f"; Warp's message:\n{message}" if message else "")) from exc


_FIELD_EQ = {"v0": "Δε⁰ from v⁰ (Eq. 7), σ update (Eq. 8)", "v1": "Δε¹ from v¹ (Eq. 14), σ update (Eq. 15)",
             "vt": "Δε from MUSL's re-mapped ṽ, σ update"}


def build_stress(step: StepBuilder, ps: PlannedStage):
    P = step.P
    lform = E.LFORM_EARLY if ps.before_force else E.LFORM_LATE
    for (mk, q, start, count, particles, f), body in zip(step.for_each_body(), step.model.bodies):
        fld = step.fields[f]
        fields = {"v0": fld["grid"].v0, "v1": fld["flat_v1"], "vt": fld["remap"].v0 if fld["remap"] is not None else None}
        kernel = S.make_stress_update(P, step.model.shape, mk.update, mk.params._cls, **_stress_options(step, mk),
                                      **_removal_options(step))
        with _material_code(step, body, mk):
            step.launch(kernel, count,
                        [start, particles, fld["grid"], fields[ps.stage.field], step.ctx, P.scalar(ps.stage.fraction),
                         q, mk.params, lform, P.scalar(1.0 / body.density)], _FIELD_EQ[ps.stage.field])


def build_force(step: StepBuilder, ps: PlannedStage):
    kernel = S.make_p2g_force(step.P, step.model.shape, plain_atomics=step.model.deterministic)
    for P, f, n in step.groups():
        step.launch(kernel, n, [P, step.fields[f]["grid"]], "internal force (Eq. 9)")
    for f, fld in enumerate(step.fields):
        step.after_scatter(None, fld["v1"], field=f)


def build_grid_update(step: StepBuilder, ps: PlannedStage):
    state, cfg = step.state, step.model.config
    damped = state.damping_alpha is not None
    kernel = S.make_grid_update(step.P, has_bc=state.bc_mask is not None, with_ledger=step.ledger_on,
                                plain_atomics=step.model.deterministic,
                                with_loads=bool(step.model.loads), with_damping=damped)
    for f, fld in enumerate(step.fields):
        step.launch_nodes(kernel,
                          [fld["nodes"], state.dt, step.P.vec3(*cfg.gravity), step.m_tiny, state.ledger_buckets,
                           state.damping_alpha],
                          "a = f/m + g, v¹ = v⁰ + aΔt (Eqs. 10-11)" + (", local damping" if damped else ""))
        step.after_velocity(fld["v1"], field=f)


def _gather_options(step: StepBuilder):
    model, cfg = step.model, step.model.config
    return dict(with_ledger=step.ledger_on, track_vmax=cfg.adaptive_dt, remove_out=model.removing,
                plain_atomics=model.deterministic,
                transfer=cfg.transfer_kind, track_error=cfg.particle_error, periodic=tuple(model.grid.periodic))


def _removal_deferred(model) -> bool:
    """Whether the gather leaves a removed particle's mass and momentum for MUSL's re-map (the
    re-map's ṽ = p̃/m divides by the node masses of the step's first scatter, which hold it)."""
    kinds = [st.kind for st in model.scheme.stages]
    return (model.removing and "remap" in kinds
            and "stress" in kinds[kinds.index("remap") + 1:])  # the update that finishes the removal


def _removal_options(step: StepBuilder) -> dict:
    """With particle removal, a stress update leaves removed particles alone (MUSL's, from the
    re-mapped velocities, finishes the removals its gather deferred)."""
    if not step.model.removing:
        return {}
    return dict(removing=True, affine=step.state.affine is not None)


def build_g2p(step: StepBuilder, ps: PlannedStage):
    P = step.P
    kernel = S.make_g2p(P, step.model.shape, **_gather_options(step), defer_removal=_removal_deferred(step.model))
    for particles, f, n in step.groups():
        step.launch(kernel, n, [particles, step.fields[f]["grid"], step.ctx, P.scalar(step.model.config.alpha)],
                    "x¹, v¹_p (Eqs. 12-13)")
    step.after_gather(step.particles.x_new)


def build_g2p_stress(step: StepBuilder, ps: PlannedStage):
    model, P = step.model, step.P
    cfg = model.config
    lform = E.LFORM_EARLY if ps.before_force else E.LFORM_LATE
    for (mk, q, start, count, particles, f), body in zip(step.for_each_body(), model.bodies):
        kernel = S.make_g2p_stress(P, model.shape, mk.update, mk.params._cls, update_volume=cfg.update_volume,
                                   strain_limit=cfg.strain_increment_limit, stored_energy=mk.stored_energy,
                                   wave_modulus=mk.wave_modulus if cfg.adaptive_dt else None,
                                   volume_floor=cfg.min_volume_ratio or None, **_gather_options(step))
        with _material_code(step, body, mk):
            step.launch(kernel, count,
                        [start, particles, step.fields[f]["grid"], step.ctx, P.scalar(cfg.alpha), P.scalar(ps.stage.fraction), q,
                         mk.params, lform, P.scalar(1.0 / body.density)], "x¹, v¹_p (Eqs. 12-13); Δε¹ from v¹ (Eq. 14), σ update (Eq. 15)")
    step.after_gather(step.particles.x_new)


def build_g2p2g(step: StepBuilder, ps: PlannedStage):
    model, state, P = step.model, step.state, step.P
    cfg = model.config
    lform = E.LFORM_EARLY if ps.before_force else E.LFORM_LATE
    # the next step's grid: the other set of arrays, cleared, then scattered into by every body
    packed, m, v0, v1 = state.grid_set(1 - step.parity)
    if packed is not None:
        step.memset(packed, "clear the next step's grid")
        flat = state._packed_views((int(np.prod(state.dims)),), (32,), packed)
    else:
        for a in (m, v0, v1):
            step.memset(a, "clear the next step's grid")
        flat = [a.flatten() for a in (m, v0, v1)]
    grid_next = S.grid_view(P, *flat, model.origin, model.inv_dx, model.nodes, state.box_lo, state.dims)
    for (mk, q, start, count, particles, f), body in zip(step.for_each_body(), model.bodies):
        kernel = S.make_g2p2g(P, model.shape, mk.update, mk.params._cls, update_volume=cfg.update_volume,
                              strain_limit=cfg.strain_increment_limit, stored_energy=mk.stored_energy,
                              wave_modulus=mk.wave_modulus if cfg.adaptive_dt else None,
                              volume_floor=cfg.min_volume_ratio or None, with_ledger=step.ledger_on,
                              track_vmax=cfg.adaptive_dt, transfer=cfg.transfer_kind, track_error=cfg.particle_error,
                              affine=state.affine is not None, warp_sum=model.scatter == "warp", packed=model.packed,
                              plain_atomics=model.deterministic)
        with _material_code(step, body, mk):
            step.launch(kernel, count,
                        [start, particles, step.fields[f]["grid"], grid_next, step.ctx, P.scalar(cfg.alpha),
                         P.scalar(ps.stage.fraction), q, mk.params, lform, P.scalar(1.0 / body.density)],
                        "x¹, v¹_p (Eqs. 12-13); Δε¹ from v¹ (Eq. 14), σ update (Eq. 15); then at x¹ the next step's "
                        "mass, momentum (Eqs. 4-5) and internal force (Eq. 9)")
    step.after_gather(step.particles.x_new)
    step.after_scatter(m, v0, v1)


def _remap_options(step: StepBuilder):
    model = step.model
    return dict(affine=step.state.affine is not None, warp_sum=model.scatter == "warp", plain_atomics=model.deterministic)


def _clear_remap(step: StepBuilder):
    state = step.state
    step.memset(state.contact_vt if state.contact_vt is not None else state.grid_vt, "clear ṽ")


def _remap_nodes(step: StepBuilder):
    """After the re-map scatter: its folds, ṽ = p̃/m and its boundary conditions, the friction
    walls on it too (the particles' re-mapped velocities still move into a wall where their FLIP
    increments left them, and a strain increment from them would compress the body against it,
    lifting it), and MUSL's ledger term. The exchange between bodies is not run on ṽ: a body's
    contact stress builds from the approach it keeps there (with it, bodies meeting head-on
    passed through each other)."""
    model, state, P = step.model, step.state, step.P
    for f, fld in enumerate(step.fields):
        step.after_scatter(None, fld["vt"], field=f)
    for f, fld in enumerate(step.fields):
        step.launch_nodes(S.make_grid_velocity(P, has_bc=state.bc_mask is not None, into_vt=True),
                          [fld["nodes"], step.m_tiny, None], "ṽ = p̃/m")
        step.after_velocity(fld["vt"], field=f)
    if model.walls:
        _corrected_to_ghosts(step, ("vt",))  # (corrected on the owners: the halo sums left the ghosts no mass)
        for f, fld in enumerate(step.fields):  # and the periodic images of the corrected ṽ
            step.refresh_velocity(fld["vt"], field=f)
    if step.ledger_on:  # with the ṽ the stress update reads
        for f, fld in enumerate(step.fields):
            step.launch_nodes(S.make_ledger_remap(P, with_loads=state.grid_fext is not None,
                                                  plain_atomics=model.deterministic),
                              [fld["nodes"], state.dt, P.vec3(*model.config.gravity), state.ledger_buckets],
                              "MUSL's ledger term D")


def build_remap(step: StepBuilder, ps: PlannedStage):
    _clear_remap(step)
    # the re-mapped momentum is not packed
    kernel = S.make_p2g(step.P, step.model.shape, with_mass=False, with_force=False, packed=False,
                        **_remap_options(step))
    for particles, f, n in step.groups():
        step.launch(kernel, n, [particles, step.fields[f]["remap"], step.ctx], "re-map m_p v¹_p (MUSL)")
    _remap_nodes(step)


def build_g2p_remap(step: StepBuilder, ps: PlannedStage):
    """The fused step's MUSL gather: the gather and the re-map scatter at x⁰ in one pass, then
    ṽ's node stages as :func:`build_remap`'s."""
    P, opts = step.P, _gather_options(step)
    _clear_remap(step)
    kernel = S.make_g2p_remap(P, step.model.shape, with_ledger=opts["with_ledger"], track_vmax=opts["track_vmax"],
                              transfer=opts["transfer"], track_error=opts["track_error"], **_remap_options(step))
    for particles, f, n in step.groups():
        step.launch(kernel, n, [particles, step.fields[f]["grid"], step.fields[f]["remap"], step.ctx,
                                P.scalar(step.model.config.alpha)], "x¹, v¹_p (Eqs. 12-13); re-map m_p v¹_p at x⁰ (MUSL)")
    step.after_gather(step.particles.x_new)
    _remap_nodes(step)


def build_stress_p2g(step: StepBuilder, ps: PlannedStage):
    """The fused step's MUSL stress update from ṽ, scattering the next step's particles at x¹
    into this step's grid arrays (cleared first: after ṽ is made nothing reads them)."""
    model, state, P = step.model, step.state, step.P
    lform = E.LFORM_EARLY if ps.before_force else E.LFORM_LATE
    _clear_grid(step, "clear the grid for the next step's scatter")
    for (mk, q, start, count, particles, f), body in zip(step.for_each_body(), model.bodies):
        fld = step.fields[f]
        kernel = S.make_stress_p2g(P, model.shape, mk.update, mk.params._cls, affine=state.affine is not None,
                                   warp_sum=model.scatter == "warp", packed=model.packed, **_stress_options(step, mk))
        with _material_code(step, body, mk):
            step.launch(kernel, count,
                        [start, particles, fld["grid"], fld["remap"].v0, step.ctx, P.scalar(ps.stage.fraction), q,
                         mk.params, lform, P.scalar(1.0 / body.density)],
                        _FIELD_EQ["vt"] + "; then at x¹ the next step's mass, momentum (Eqs. 4-5) and internal force (Eq. 9)")
    for f, fld in enumerate(step.fields):
        step.after_scatter(fld["m"], fld["v0"], fld["v1"], field=f)


def build_loads(step: StepBuilder, ps: PlannedStage):
    """Each load's node forces into the field of the body it acts on (the one field without
    contact), shared by that field's node masses: with contact the node update of the body's
    own field adds them, so that v¹ and the centre-of-mass velocity the exchange corrects
    toward include them, and the exchange's impulses then balance them at rest."""
    model, state, P = step.model, step.state, step.P
    step.memset(state.contact_fext if state.contact_fext is not None else state.grid_fext,
                "clear the loads' node forces")
    st = state.particles
    masses = [fld["grid"].m for fld in step.fields]
    if step.exchange is not None:  # the weights need the ghosts' masses, which the halo sum zeroed
        masses = [step.exchange.masses_with_ghosts(step, fld["m"]) for fld in step.fields]
    for load, force, offset, (times, values) in zip(model.loads, state.load_forces, state.load_offsets,
                                                    state.load_tables):
        tf = load.time
        b = load.body_index(model.bodies)
        f = step.contact.field_of[b] if step.contact is not None else 0
        start, count = st.ranges[b]
        slot = model.bodies[b].material.deformation_gradient if load.follower else None
        kernel = S.make_load_scatter(P, model.shape, time_kind=tf.kind, with_offset=offset is not None,
                                     follower_slot=slot, plain_atomics=model.deterministic,
                                     guard=state.load_beyond is not None)
        beyond = state.load_beyond if state.load_beyond is not None else state.status  # (unused without the guard)
        step.launch(kernel, count, [start, step.particles, step.fields[f]["loads"], force, offset, st.internal[b],
                                    masses[f], step.m_tiny, state.time, state.dt, float(tf.duration), times, values, beyond],
                    f"f_ext += Σ S g(t) F_p: {type(load).__name__} on body {load.body!r} ({tf.kind}"
                    + (", follower" if load.follower else "") + ")")
    if step.deferred_fold is not None:  # (summed over the ranks already)
        for args, f in step.deferred_fold:
            step.after_scatter(*args, field=f, exchange=False)
        step.deferred_fold = None
    for f, fld in enumerate(step.fields):
        step.after_scatter(None, fld["fext"], field=f)


def build_kinetic_reset(step: StepBuilder, ps: PlannedStage):
    state = step.state
    step.launch(S.make_kinetic_reset(step.P, affine=state.affine is not None), state.particles.n,
                [state.particles.v, state.affine, state.kinetic], "v_p = 0 after a kinetic-energy peak")


def build_kinetic_peak(step: StepBuilder, ps: PlannedStage):
    state = step.state
    step.launch(S.make_kinetic_peak(), 1, [state.ledger_rows, state.ledger_row, state.kinetic],
                "kinetic-energy peak test, damping_kinetic")


def _walls_after_contact(step: StepBuilder, level: int):
    """The friction walls once more on every field after the exchange: the exchange moves a
    field toward the centre-of-mass velocity of the node, which at a wall node both bodies
    reach can point into the wall again; the wall, a rigid obstacle, has the last word (as a
    prescribed component, which the exchange leaves alone, has)."""
    for f in range(len(step.fields)):
        step.field = f
        for wall in step.model.walls:
            wall.correct(step, level)


def build_contact_v0(step: StepBuilder, ps: PlannedStage):
    """The exchange between the bodies' fields on v⁰ (after the friction walls, which act in the
    velocity solve's hooks), then the ghost and periodic images of the corrected velocities."""
    model, state, P = step.model, step.state, step.P
    if step.contact is not None:
        step.memset(state.contact_grad, "clear the mass gradients")
        kernel = S.make_mass_gradient(P, model.shape, plain_atomics=model.deterministic)
        for particles, f, n in step.groups():
            step.launch(kernel, n, [particles, step.fields[f]["gradient"]], "∇m_b = Σ m_p ∇S_vp (normals)")
        # a periodic face's node sums its image's share, as the masses do: without it a body
        # reaching the seam from the upper side has no gradient at the node that holds its mass
        # there, and the exchange finds no normal when that body is the heaviest
        for bc in model.boundaries:
            if isinstance(bc, PeriodicFaces):
                for fld in step.fields:
                    bc.after_scatter(step, None, fld["grad"])
        if step.exchange is not None:  # the ghosts' partial gradients to their owners, as the masses'
            step.host(functools.partial(step.exchange.sum_to_owners, [fld["grad"] for fld in step.fields]),
                      "halo_sum", "ghost nodes' mass gradients to their owners (MPI)")
        n_fields, touch = step.contact.n_fields, step.contact.touch
        if touch:
            _contact_fronts(step)
        step.launch(S.make_contact(P, n_fields, level=0, has_bc=state.bc_mask is not None, touch=touch,
                                   axis_normals=model.shape.stencil > 2), step.nodes,
                    [step.bundles["contact"], step.m_tiny],
                    "contact on v⁰: normals, approach, law (Bardenhagen 2000, 2001)")
        _walls_after_contact(step, level=0)
    _corrected_to_ghosts(step, ("v0",))  # (the walls corrected v⁰ in the velocity solve's hooks)
    for f, fld in enumerate(step.fields):
        step.refresh_velocity(fld["v0"], field=f)


def _contact_fronts(step: StepBuilder):
    """Where the bodies touch: the nodes' normals, and each body's front along them."""
    model, state, P = step.model, step.state, step.P
    step.launch(S.make_contact_normals(P, step.contact.n_fields), step.nodes, [step.bundles["contact"], step.m_tiny],
                "the heaviest field's normal where fields meet")
    if step.exchange is not None:  # the particles' stencils reach the ghosts, owned next door
        for a in (state.contact_normal, state.contact_heaviest):  # (one dtype an exchange)
            step.host(functools.partial(step.exchange.copy_to_ghosts, [a]), "halo_copy",
                      "owners' contact normals to their ghosts (MPI)")
    step.memset(state.contact_reach, "clear the fields' fronts")
    kernel = S.make_contact_reach(P, model.shape, periodic=tuple(model.grid.periodic))
    normals, heaviest = state.contact_normal.flatten(), state.contact_heaviest.flatten()
    for (_, _, start, count, particles, f), body in zip(step.for_each_body(), model.bodies):
        step.launch(kernel, count, [start, particles, step.fields[f]["grid"], normals, heaviest,
                                    state.contact_reach[S.contact.FRONTS * f:S.contact.FRONTS * (f + 1)].flatten(), f,
                                    P.vec3(*particle_half_widths(body, model.grid.cell_size)),
                                    P.scalar(1.0 / body.density)],
                    f"body {body.name!r}'s front along the normals (where bodies touch)")
    if step.exchange is not None:  # a body's front at a node: the largest over the ranks' particles
        step.host(functools.partial(step.exchange.max_to_owners, state.contact_reach_fields), "halo_max",
                  "ghost nodes' fronts to their owners (MPI)")


def _corrected_to_ghosts(step: StepBuilder, names):
    """In a decomposed run, the owners' corrected node velocities (arrays ``names`` of every
    field) to their ghosts: the exchange and the walls act where the bodies' masses are, on the
    owners (the halo sums left the ghosts none), and the gather and stress update read the
    ghosts too."""
    if step.exchange is not None:
        arrays = [fld[name] for fld in step.fields for name in names]
        step.host(functools.partial(step.exchange.copy_to_ghosts, arrays), "halo_copy",
                  "owners' corrected node velocities to their ghosts (MPI)")


def build_contact_v1(step: StepBuilder, ps: PlannedStage):
    """The exchange on v¹, the uncorrected v⁰ back for the gather, the images of both, and the
    record of the step's contact forces."""
    model, state, P = step.model, step.state, step.P
    if step.contact is not None:
        step.launch(S.make_contact(P, step.contact.n_fields, level=1, has_bc=state.bc_mask is not None,
                                   touch=step.contact.touch, axis_normals=model.shape.stencil > 2), step.nodes,
                    [step.bundles["contact"], step.m_tiny], "contact on v¹")
        _walls_after_contact(step, level=1)
    kernel = S.make_restore_v0(P, with_ledger=step.ledger_on, with_contact=step.contact is not None,
                               plain_atomics=step.model.deterministic,
                               with_walls=bool(model.walls), with_loads=state.grid_fext is not None)
    for f, fld in enumerate(step.fields):
        step.launch(kernel, step.nodes,
                    [fld["nodes"], fld["dv0"], fld["dvc"], fld["dvct"], fld["dvw"], fld["dvwt"], state.dt, P.vec3(*model.config.gravity),
                     state.ledger_buckets], "v⁰ = p/m back for the gather's Δv; contact and wall work J·v̄")
    _corrected_to_ghosts(step, ("v1", "v0"))  # (v⁰ restored on the owners, where the corrections were)
    for f, fld in enumerate(step.fields):
        step.refresh_velocity(fld["v1"], field=f)
        step.refresh_velocity(fld["v0"], field=f)
    if step.contact is not None and step.ledger_on:
        step.launch(S.make_contact_record(P), step.contact.n_fields,
                    [state.contact_impulse, state.dt, state.contact_rows, state.ledger_row],
                    "contact force on each body")
    elif step.contact is not None:
        step.memset(state.contact_impulse, "clear the contact impulses")


def build_ledger_reduce(step: StepBuilder, ps: PlannedStage):
    state = step.state
    if step.ledger_on:
        step.launch(S.make_ledger_reduce(), N_COLUMNS,
                    [state.ledger_buckets, state.ledger_rows, state.ledger_row], "the step's ledger row (Sec. 3)")


def build_clock(step: StepBuilder, ps: PlannedStage):
    model, state, P = step.model, step.state, step.P
    cfg = model.config
    if step.exchange is not None and cfg.adaptive_dt:  # the next Δt from the largest speed on any rank
        step.exchange.before_clock(step)
    step.launch(S.make_clock(P, with_ledger=step.ledger_on, adaptive=cfg.adaptive_dt), 1,
                [state.dt, state.vmax, P.scalar(cfg.cfl * model.grid.cell_size), P.scalar(model.wave_speed_fixed),
                 state.step, state.time, state.ledger_rows, state.ledger_row, state.ledger_totals],
                "step counter, time" + (", next Δt" if cfg.adaptive_dt else ""))


BUILDERS = {
    "p2g": build_p2g,
    "p2g_force": build_p2g_force,
    "grid_velocity": build_grid_velocity,
    "stress": build_stress,
    "force": build_force,
    "grid_update": build_grid_update,
    "g2p": build_g2p,
    "g2p_stress": build_g2p_stress,
    "g2p2g": build_g2p2g,
    "remap": build_remap,
    "g2p_remap": build_g2p_remap,
    "stress_p2g": build_stress_p2g,
    "loads": build_loads,
    "kinetic_reset": build_kinetic_reset,
    "kinetic_peak": build_kinetic_peak,
    "contact_v0": build_contact_v0,
    "contact_v1": build_contact_v1,
    "ledger_reduce": build_ledger_reduce,
    "clock": build_clock,
}


class Plan:
    """The launches of one step, for each position parity (a step reads x⁰ from buffer
    ``parity`` and writes x¹ to the other).

    Attributes:
        stages: the planned stages after the fusion pass.
        steps: ``steps[parity]`` the step's :class:`Launch` list.
    """

    def __init__(self, model, state):
        self.stages = fuse_stages(model.scheme, model.config.fuse)
        if model.loads:
            self.stages = with_loads(self.stages)
        if isinstance(model.damping, KineticDamping):
            self.stages = with_kinetic_damping(self.stages)
        if model.corrects:
            self.stages = with_contact(self.stages)
        self.prologue_stages = []
        if model.fuse_steps:
            self.prologue_stages, self.stages = fuse_across_steps(self.stages)
        # the USL fused step scatters into the other set of grid arrays while its gather reads this one
        self.alternate = any(ps.kind == "g2p2g" for ps in self.stages)
        state.prescattered = False
        self.steps = [self._build(model, state, parity, self.stages) for parity in (0, 1)]
        self.prologues = [self._build(model, state, parity, self.prologue_stages) for parity in (0, 1)]
        if self.alternate:
            state.use_grid(0)
        self._calls = [[launch.call for launch in launches] for launches in self.steps]  # built once, not per step

    def prologue(self, parity: int) -> list:
        """The recorded calls to run once before stepping from buffer ``parity`` (the fused
        step's first scatter; none otherwise)."""
        return [launch.call for launch in self.prologues[parity]]

    def _build(self, model, state, parity, stages):
        if self.alternate:  # step n reads grid set n mod 2 and scatters into the other
            state.use_grid(parity)
        step = StepBuilder(model, state, parity)
        for ps in stages:
            step.current = ps.kind if ps.kind != "stress" else f"stress({ps.stage.field})"
            try:
                builder = BUILDERS[ps.kind]
            except KeyError:
                raise ValueError(f"no builder for stage kind {ps.kind!r}: add one to warpmpm.plan.BUILDERS") from None
            builder(step, ps)
        step.settle()
        return step.launches

    def calls(self, parity: int) -> list:
        """The recorded calls of a step reading buffer ``parity``, in order."""
        return self._calls[parity]

    @property
    def kernels(self) -> list:
        """The kernels one step launches, in order (memsets left out)."""
        return [launch.kernel for launch in self.steps[0] if launch.kernel is not None]

    def describe(self) -> str:
        """A table of what one step launches, in order: stage, kernel and what it computes (and
        what runs once before the first step, numbered 0)."""
        rows = [("0", la.stage, la.name.split("_locals__")[-1] if la.kernel is not None else la.name,
                 la.equations + " (once, before stepping)") for la in self.prologues[0]]
        rows += [(str(i + 1), la.stage, la.name.split("_locals__")[-1] if la.kernel is not None else la.name,
                  la.equations) for i, la in enumerate(self.steps[0])]
        w = [max(len(r[k]) for r in rows + [("#", "stage", "kernel", "")]) for k in range(3)]
        head = f"{'#':>{w[0]}}  {'stage':<{w[1]}}  {'kernel':<{w[2]}}  computes"
        lines = [head] + [f"{a:>{w[0]}}  {b:<{w[1]}}  {c:<{w[2]}}  {d}" for a, b, c, d in rows]
        return "\n".join(lines)

    __str__ = describe
