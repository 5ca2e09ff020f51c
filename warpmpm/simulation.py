"""A simulation: a scene's :class:`~warpmpm.model.Model` (built once), its
:class:`~warpmpm.state.State` (what steps advance) and its :class:`~warpmpm.plan.Plan` (the
launches of one step); running, status checks and reading results.

:meth:`Simulation.run` advances many steps per call with no host synchronisation inside the
step loop (on CUDA, pairs of steps replay as one CUDA graph).
"""

from __future__ import annotations

import signal
import threading
import warnings
from collections.abc import Mapping
from typing import Sequence

import numpy as np
import warp as wp

from . import energy as E
from . import stages as S
from .config import SolverConfig
from .grid import Grid
from .material import checked_wave_speed
from .model import Model
from .particles import Body
from .plan import Plan
from .state import State

__all__ = ["AccuracyWarning", "PerformanceWarning", "Simulation", "SimulationError", "StabilityWarning"]


class AccuracyWarning(UserWarning):
    """A setting known to give results markedly less accurate than another would (the message
    says how much, and what to use instead). Silence it with
    ``warnings.simplefilter("ignore", AccuracyWarning)``."""


class PerformanceWarning(UserWarning):
    """A setting that gives correct results but runs slower than another would (the
    message says which). Silence it with ``warnings.simplefilter("ignore", PerformanceWarning)``."""


class StabilityWarning(UserWarning):
    """A scene whose combination of scheme, shape function and transfer is known to go unstable
    on motion it will likely see (the message says which, and what to use instead). Silence it
    with ``warnings.simplefilter("ignore", StabilityWarning)``."""


def _runaway_first(s) -> bool:
    """Whether the status slots ``s`` hold a runaway flagged at an earlier step than their first
    non-finite value: the runaway is then the cause to report (the non-finite values followed)."""
    return bool(s[S.STATUS_RUNAWAY] > 0 and s[S.STATUS_RUNAWAY_STEP] < s[S.STATUS_NONFINITE_STEP])


class SimulationError(RuntimeError):
    """A run could not go on (particles left the grid, non-finite values...)."""


def _time_function_end(tf) -> float:
    """When a load's time function stops changing (time units)."""
    if tf.kind in ("ramp", "smooth"):
        return float(tf.duration)
    if tf.kind == "table":
        return float(tf.times[-1])
    return 0.0


def terminate_at_step_boundary(signum, frame):
    """A SIGTERM handler (the command line's): inside a run's steps :class:`_InterruptAtStepBoundary`
    takes SIGTERM as it takes Ctrl-C, and the run stops at a step boundary; outside them (set-up,
    writing the outputs) it raises ``KeyboardInterrupt`` as Ctrl-C does, also where SIGINT is
    ignored (a script's background job), so that SIGTERM always stops the run."""
    handler = signal.getsignal(signal.SIGINT)
    if callable(handler) and handler is not signal.default_int_handler:
        signal.raise_signal(signal.SIGINT)  # a handler of the user's (or a step loop's) takes it
        return
    raise KeyboardInterrupt


class _InterruptAtStepBoundary:
    """While active (in the main thread, with Python's own Ctrl-C handler installed), an
    interrupt only sets ``requested``; the step loops look at it between steps. Elsewhere, or
    with a handler of the user's, nothing changes (``requested`` stays False). SIGTERM is
    taken the same way where its handler is :func:`terminate_at_step_boundary` (the command
    line installs it), whatever SIGINT's: a background job ignores SIGINT, and a batch system's
    time limit must still stop it at a step boundary.

    With ``comm`` (a decomposed run) an interrupt only marks this rank; ``requested`` changes
    in :meth:`agree` alone, which every rank calls at the same step boundaries: the ranks get
    their signals at different moments (or one rank alone gets one), and a rank that stopped a
    step before the others would leave them waiting in that step's exchanges."""

    def __init__(self, comm=None):
        self._requested = False
        self._signalled = False
        self._comm = comm
        self._previous = {}  # signal -> the handler this one replaced
        self._outer = None  # the instance whose handler is installed, where this one runs inside it

    @property
    def requested(self) -> bool:
        return self._requested or (self._outer is not None and self._comm is None and self._outer.requested)

    @property
    def signalled(self) -> bool:
        """Whether an interrupt reached this rank while this (or the one it runs inside) was active."""
        return self._signalled or (self._outer is not None and self._outer.signalled)

    def _handler(self, signum, frame):
        self._signalled = True
        if self._comm is None:
            self._requested = True

    def agree(self) -> bool:
        """Whether to stop here: in a decomposed run, whether any rank was interrupted (a
        collective)."""
        if self._comm is not None and not self._requested:
            from mpi4py import MPI

            self._requested = bool(self._comm.allreduce(self.signalled, op=MPI.LOR))
            if self._requested and self._outer is not None:
                self._outer._requested = True  # agreed on by every rank: the outer loop stops too
        return self.requested

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig, ours in ((signal.SIGINT, signal.default_int_handler), (signal.SIGTERM, terminate_at_step_boundary)):
                handler = signal.getsignal(sig)
                if handler is ours:
                    self._previous[sig] = signal.signal(sig, self._handler)
                elif isinstance(getattr(handler, "__self__", None), _InterruptAtStepBoundary):
                    # inside one held around several runs (the command line's recorder): its
                    # interrupts stop these steps at their next boundary
                    self._outer = handler.__self__
        return self

    def __exit__(self, *exc):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        return False


def _decomposed(comm, ranks) -> bool:
    """Whether ``Simulation(comm=comm, ranks=ranks)`` splits the run over several ranks (the
    arguments' own errors are raised later, by ``Simulation._setup_ranks``)."""
    if comm is None:
        return False
    from .decomposition import Decomposition

    if isinstance(comm, Decomposition):
        comm, ranks = comm.comm, (comm.ranks if ranks is None else ranks)
    size = getattr(comm, "Get_size", None)
    if not callable(size):
        return False
    return _splits(size(), ranks)


def _scan_comm(comm):
    """The communicator of ``Simulation(comm=comm)`` for the model's shared scan, or None where
    it is no ``mpi4py`` communicator (``Simulation._setup_ranks`` then says so)."""
    from .decomposition import Decomposition

    if isinstance(comm, Decomposition):
        comm = comm.comm
    try:
        from mpi4py import MPI
    except ImportError:
        return None
    return comm if isinstance(comm, MPI.Comm) else None


def _splits(size: int, ranks) -> bool:
    """Whether ``size`` ranks cut into ``ranks`` blocks split the run (a communicator of one
    rank with no blocks asked for, or one block, is one process)."""
    return not (size == 1 and ranks in (None, (1, 1, 1), [1, 1, 1]))


class Simulation:
    """A compiled scene and its state.

    Args:
        grid: the background :class:`~warpmpm.grid.Grid` with its boundary conditions.
        bodies: the :class:`~warpmpm.particles.Body` objects (at least one).
        config: a :class:`~warpmpm.config.SolverConfig`.
        boundaries: further :class:`~warpmpm.boundaries.GridBoundary` objects.
        loads: :class:`~warpmpm.loads.PointLoad`, :class:`~warpmpm.loads.Traction` or
            :class:`~warpmpm.loads.Pressure` objects (their work is booked in the ledger).
        damping: :class:`~warpmpm.damping.LocalDamping` or :class:`~warpmpm.damping.KineticDamping`
            for a quasi-static start (:meth:`settle`), or None. It acts from the first step
            until :meth:`settle` or :meth:`damping_off` switches it off.
        contact: a :class:`~warpmpm.contact.Contact`: one velocity field a body (or group) and
            frictional contact between them (:mod:`warpmpm.contact`); None: one shared field.
        comm: an ``mpi4py`` communicator (``MPI.COMM_WORLD``) to split the run over its ranks
            (domain decomposition, :mod:`warpmpm.decomposition`), or a
            :class:`~warpmpm.decomposition.Decomposition`; None (or a communicator of one
            rank): one process, exactly as without it. Every rank builds the same scene.
        ranks: blocks along x, y, z (their product the communicator's size); None chooses them.

    Attributes:
        model, state, plan: the scene's static description, its changing state and the
            launches of one step (``print(sim.plan)`` lists them).
        rank, size: this process's MPI rank and the rank count (0 and 1 in one process);
            ``domain`` the :class:`~warpmpm.decomposition.Domain` (None in one process);
            ``gather_root`` the rank that :meth:`particles`, :meth:`internal` and
            :meth:`particle_energy_error` gather on in a decomposed run (0; None: every rank).
        dt: the current time step (time). ``critical_dt``: Δx / (c_max + |v|_max) at the start.
        steps: steps taken so far; ``time``: simulated time (read from the device).
        ledger: the :class:`~warpmpm.energy.EnergyLedger` (None when ``config.energy`` is off).
    """

    def __init__(self, grid: Grid, bodies: Sequence[Body], config: SolverConfig = SolverConfig(), boundaries=(),
                 loads=(), damping=None, contact=None, comm=None, ranks=None):
        # a rank of a decomposed run streams the scene's particles and keeps its own only
        split = _decomposed(comm, ranks)
        self.model = Model(grid, bodies, config, boundaries, loads, damping=damping, contact=contact,
                           stream=split, comm=_scan_comm(comm) if split else None)
        if self._setup_ranks(comm, ranks):  # one process, or rank 0, warns
            for message in self.model.stability_risks():
                warnings.warn(message, StabilityWarning, stacklevel=2)
        if self.domain is not None:  # a rank allocates its box of the grid and its own particles only
            # what one rank alone can fail (its particles' fields, its allocations: a GPU out of
            # memory) is raised on every rank before the next collective, instead of leaving the
            # others waiting there
            from .collective import on_every_rank

            on_every_rank(self.comm, lambda: self.model.take_own(self.domain, self.comm),
                          "Simulation: sampling the rank's own particles")
            self.state = on_every_rank(self.comm, lambda: State(self.model, box=self.domain.my_box),
                                       "Simulation: allocating the rank's state")
            on_every_rank(self.comm, self._attach_ranks, "Simulation: setting up the exchanges between ranks")
            self.plan = on_every_rank(self.comm, lambda: Plan(self.model, self.state),
                                      "Simulation: building the plan of a step")
        else:
            self.state = State(self.model)
            self.plan = Plan(self.model, self.state)
        self._graph = None
        self._use_graph = self.model.config.cuda_graph and self.model.device.is_cuda and self.domain is None
        self._last_good_path, self._last_good_step = None, None
        # (step, message) of the run check that stopped the run: its state holds what the check
        # found (NaN, a runaway, particles off the grid), and steps from it would only fail again
        self._failed: tuple[int, str] | None = None
        self._apart: str | None = None  # why the ranks' states disagree (a restore failed on one), or None
        try:
            self._save_last_good()  # also proves the path writable before any step runs
        except OSError as e:
            raise ValueError(f"RunConfig.last_good {config.last_good!r} cannot be written ({e}): "
                             f"give a path in a writable folder") from None

    def _setup_ranks(self, comm, ranks) -> bool:
        """Set up the decomposition over ``comm`` (None: one process); True on rank 0 (the
        rank that warns)."""
        self.domain, self.comm, self.rank, self.size = None, None, 0, 1
        self.gather_root = 0
        self._particles_x = self._halo = None
        if comm is None and ranks is None:
            return True
        from .decomposition import Decomposition, Domain, run_comm

        self._halo_transport, self._halo_overlap = None, True
        if isinstance(comm, Decomposition):
            self._halo_overlap = comm.overlap
            comm, ranks, self._halo_transport = comm.comm, (comm.ranks if ranks is None else ranks), comm.halo
        if comm is None:
            raise ValueError("Simulation(ranks=...) needs comm=, an mpi4py communicator (MPI.COMM_WORLD)")
        try:
            from mpi4py import MPI
        except ImportError:
            raise ImportError("a decomposed run (Simulation(comm=...)) needs mpi4py and an MPI library: "
                              "pip install 'warpmpm[mpi]' (mpi4py and mpich)") from None
        if not isinstance(comm, MPI.Comm):
            raise TypeError(f"Simulation: comm must be an mpi4py communicator (MPI.COMM_WORLD), got {type(comm).__name__}")
        if not _splits(comm.Get_size(), ranks):  # as _decomposed decided for the model
            return True
        model, cfg = self.model, self.model.config
        if model.damping is not None:
            raise ValueError("damping (a quasi-static start) is not available in a decomposed run yet: settle in "
                             "one process, save a checkpoint and resume it on N ranks")
        if model.fuse_steps:
            raise ValueError("PerfConfig(fuse_steps=True) is not available in a decomposed run (particles move between "
                             "ranks after the step that scattered them): set fuse_steps=False")
        if cfg.sort_interval:
            raise ValueError("sort_interval > 0 is not available in a decomposed run (particles move between "
                             "ranks every step): leave it None or 0")
        if cfg.scatter == "warp":
            raise ValueError("scatter='warp' needs sorted particles, which a decomposed run does not keep: "
                             "leave it None")
        model.sort_interval, model.scatter = 0, "atomic"
        self.domain = Domain(model, comm.Get_size(), comm.Get_rank(), ranks)
        self.comm = run_comm(comm)  # the run's own messages never meet the caller's
        self.rank, self.size = self.comm.Get_rank(), self.comm.Get_size()
        if model.device.is_cuda and cfg.device in (None, "cuda"):  # one GPU per rank of a node
            node = self.comm.Split_type(MPI.COMM_TYPE_SHARED)
            local = node.Get_rank()
            node.Free()
            model.device = wp.get_device(f"cuda:{local % wp.get_cuda_device_count()}")
        return self.rank == 0

    def _attach_ranks(self):
        """Keep this rank's particles and give the plan the halo exchanges (the state's grid
        arrays hold this rank's box of owned and ghost nodes)."""
        from .halo import HaloExchange
        from .migration import ParticleExchange

        state, dom = self.state, self.domain
        self._halo = state.exchange = HaloExchange(dom, self.comm, self.model.device, self._halo_transport,
                                                    self._halo_overlap)
        self._particles_x = ParticleExchange(dom, self.comm, state)
        state.reduce_rows = self._particles_x.reduce_rows
        state.sum_over_ranks = self._particles_x.sum_over_ranks

    # -- the scene, as built --------------------------------------------------------------------

    grid = property(lambda self: self.model.grid, doc="The scene's :class:`~warpmpm.grid.Grid`.")
    bodies = property(lambda self: self.model.bodies, doc="The scene's bodies.")
    config = property(lambda self: self.model.config, doc="The :class:`~warpmpm.config.SolverConfig`.")
    scheme = property(lambda self: self.model.scheme, doc="The :class:`~warpmpm.scheduler.Scheme`.")
    precision = property(lambda self: self.model.precision)
    device = property(lambda self: self.model.device)
    shape = property(lambda self: self.model.shape, doc="The :class:`~warpmpm.shape.ShapeFunction`.")
    critical_dt = property(lambda self: self.model.critical_dt)
    wave_speed = property(lambda self: self.model.wave_speed)
    kernels = property(lambda self: self.plan.kernels, doc="The kernels one step launches, in order.")
    ledger = property(lambda self: self.state.ledger)

    @property
    def communication(self) -> dict:
        """This rank's host time in halo exchanges and in migration (s), the exchanges made, the
        particles it sent to other ranks so far (zeros in one process), the halo transport with
        how it was chosen and whether node kernels overlap the exchanges (:mod:`warpmpm.halo`;
        None in one process)."""
        h, px = self._halo, self._particles_x
        return {"halo_seconds": h.seconds if h else 0.0, "halo_sums": h.sums if h else 0,
                "halo_copies": h.copies if h else 0, "migration_seconds": px.seconds if px else 0.0,
                "migrated": px.migrated if px else 0, "transport": h.transport if h else None,
                "transport_reason": h.transport_reason if h else None, "overlap": h.overlap if h else None}

    @property
    def n_particles(self) -> int:
        """Particles of the whole scene (on all ranks)."""
        return self.model.n_particles

    @property
    def body_ranges(self) -> list[tuple[int, int]]:
        """Per body, its (start, count) in the particle order of :meth:`particles`."""
        if self._particles_x is not None:
            return list(self._particles_x.global_ranges)
        return list(self.state.particles.ranges)

    @property
    def steps(self) -> int:
        """Steps taken so far."""
        return self.state.steps

    @property
    def time(self) -> float:
        """Simulated time (time units), read from the device."""
        return float(self.state.time.numpy()[0])

    @property
    def dt(self) -> float:
        """The current time step (time units); fixed unless ``adaptive_dt``."""
        if self.state.vmax is None:
            return self.model.dt0
        return float(self.state.dt.numpy()[0])

    @property
    def removed(self) -> int:
        """Number of particles removed on leaving the grid (``out_of_grid="remove"``), over all ranks
        (in a decomposed run a collective, like the other reads: every rank must ask)."""
        if self._particles_x is not None:
            return int(self._particles_x.status()["slots"][S.STATUS_REMOVED])
        return int(self.state.status.numpy()[S.STATUS_REMOVED])

    # -- running --------------------------------------------------------------------------

    def _book(self, n: int):
        # steps are booked as they are launched, so an exception or interruption between
        # launches never leaves the host's counts behind the device's
        self.state.steps += n
        if self.state.ledger is not None:
            self.state.pending += n

    def _step_eager(self):
        state = self.state
        for call in self.plan.calls(state.particles.parity):
            call()
        state.particles.parity ^= 1
        self._book(1)
        if self._particles_x is not None and self._particles_x.migrate():
            self.plan = Plan(self.model, state)  # this rank's particle counts changed

    def _advance(self, n: int, stop) -> int:
        """Advance up to n steps, sorting the particles every ``sort_interval`` steps; fewer
        when ``stop`` is requested (an interrupt). Returns the steps taken."""
        state, interval = self.state, self.model.sort_interval
        if self.model.fuse_steps and not state.prescattered and n > 0:
            # the fused step's first scatter: each step then scatters the next one's particles
            for call in self.plan.prologue(state.particles.parity):
                call()
            state.prescattered = True
        done = 0
        while done < n and not stop.requested:
            k = n - done if state.sorter is None else min(n - done, interval - state.since_sort)
            k = self._advance_unsorted(k, stop)
            done += k
            if state.sorter is not None:
                state.since_sort += k
                if state.since_sort >= interval:
                    state.sorter.sort(state.particles.parity)
                    state.since_sort = 0
        return done

    def _advance_unsorted(self, n: int, stop) -> int:
        start = self.state.steps
        if not self._use_graph or n < 2:
            for _ in range(n):
                if stop.agree():
                    break
                self._step_eager()
            return self.state.steps - start
        if self.state.particles.parity == 1:
            self._step_eager()
            n -= 1
        if self._graph is None:
            with wp.ScopedCapture(device=self.model.device) as cap:
                for call in self.plan.calls(0) + self.plan.calls(1):
                    call()
            self._graph = cap.graph
        for _ in range(n // 2):
            if stop.requested:
                return self.state.steps - start
            wp.capture_launch(self._graph)
            self._book(2)
        if n % 2 and not stop.requested:
            self._step_eager()
        return self.state.steps - start

    def run(self, steps: int) -> "Simulation":
        """Advance ``steps`` time steps. Ledger rows are read back every ``ledger_chunk``
        steps and at the end; every ``check_interval`` steps (and at the end) the device
        status is read, and the run stops with :class:`SimulationError` when particles left
        the grid (policy ``"error"``) or a position, velocity or stress became non-finite.

        An interrupt (Ctrl-C, ``KeyboardInterrupt``) takes effect at the next step boundary:
        the run reads back the ledger, checks the status, then raises ``KeyboardInterrupt``
        saying at which step it stopped; the state is that of a whole number of steps, and
        ``run`` may be called again to go on as if never interrupted.

        After a :class:`SimulationError` of those checks the state is failed, and ``run`` (and
        :meth:`settle`) refuse at once with :class:`SimulationError` until a good state is
        restored (:meth:`load_state_dict`, :func:`warpmpm.checkpoint.load_checkpoint`, the
        ``RunConfig.last_good`` file among others)."""
        def checked():
            if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
                raise ValueError(f"steps must be an integer >= 0, got {steps!r}")
            return int(steps)

        if self.comm is None:
            steps = checked()
        else:  # every rank must step as often: a count refused or different on one rank stops them all
            from .collective import gathered

            every = gathered(self.comm, checked)
            if len(set(every)) > 1:
                raise ValueError(f"Simulation.run: the ranks were asked for different step counts "
                                 f"({', '.join(f'rank {r}: {k}' for r, k in enumerate(every))}): a decomposed run's "
                                 f"run() is a collective, called with the same count on every rank")
            steps = every[0]
        self._refuse_failed_state()
        state, cfg = self.state, self.model.config
        chunk, interval = int(cfg.ledger_chunk), int(cfg.check_interval)
        with _InterruptAtStepBoundary(self.comm) as stop:
            while steps > 0 and not stop.requested:
                k = min(steps, interval)
                if state.ledger is not None:
                    k = min(k, chunk - state.pending)
                steps -= self._advance(k, stop)
                if state.ledger is not None and state.pending == chunk:
                    state.flush_ledger()
                try:
                    self._check_status()
                except SimulationError as exc:
                    self._failed = (self.steps, str(exc))
                    raise
                self._save_last_good()
            state.flush_ledger()  # (a collective: an interrupt while a rank waits in it is agreed on below)
            stop.agree()  # an interrupt in the last step: every rank raises it, or none
        if stop.requested:
            exc = KeyboardInterrupt(f"Simulation.run interrupted at step {self.steps}, a step boundary: the state, "
                                    f"the ledger and the status checks are up to date there; run() again to go on")
            exc.every_rank = self.comm is not None  # (a decomposed run's ranks stop at this step together)
            raise exc
        return self

    # -- quasi-static start -------------------------------------------------------------------

    @property
    def damping_active(self) -> bool:
        """Whether the scene's damping (:mod:`warpmpm.damping`) still acts."""
        state = self.state
        if state.damping_alpha is not None:
            return bool(state.damping_alpha.numpy()[0] != 0)
        if state.kinetic is not None:
            return bool(state.kinetic.numpy()[S.ENABLED] != 0)
        return False

    def damping_off(self) -> "Simulation":
        """Switch the damping off: the following steps are undamped (local damping's α becomes 0;
        kinetic damping resets no more velocities, a pending reset included)."""
        state = self.state
        if state.damping_alpha is not None:
            state.damping_alpha.zero_()
        if state.kinetic is not None:
            track = state.kinetic.numpy().copy()
            track[S.RESET] = track[S.ENABLED] = 0.0
            state.kinetic.assign(track)
        return self

    def _kinetic_energy(self, since_row: int) -> tuple[float, float]:
        """(the particles' kinetic energy — with the ledger the largest of the steps after row
        ``since_row``, so that a kinetic reset just before the check hides nothing —, the energy
        scale: the largest kinetic energy of those rows, the work so far and the strain energy)."""
        if self.ledger is not None and self.ledger.steps > since_row:
            r = self.ledger.raw(since_row)
            ke = float(np.max(r["ke_points1"] - r["removed_ke"]))
            totals = dict(zip(E.COLUMNS, self.ledger_totals()))
            work = sum(totals[c] for c in E.WORK_COLUMNS)
            strain = totals["dse"] - totals["removed_se"]
            return ke, max(ke, abs(work), abs(strain))
        p = self.particles()
        ke = 0.5 * float(np.sum(p["mass"] * np.sum(p["v"] ** 2, axis=1)))
        # without the ledger, the strain energy's size from the stresses: Σ V σ:σ / (2 ρc²), ρc²
        # the body's P-wave modulus (an upper bound of its stiffness)
        stress_energy = 0.0
        for body, (start, count) in zip(self.model.bodies, self.state.particles.ranges):
            s, vol = p["stress"][start:start + count], p["volume"][start:start + count]
            modulus = body.density * checked_wave_speed(body.material, body.density, body.name) ** 2
            stress_energy += float(np.sum(vol * np.sum(s * s, axis=(1, 2)))) / (2.0 * modulus)
        return ke, max(ke, stress_energy)

    def settle(self, tol: float = 1e-6, max_steps: int = 100_000, check_every: int = 100):
        """Run the damped phase of a quasi-static start until the particles' kinetic energy is at
        most ``tol`` × the scene's energy scale, then switch the damping off; the dynamic run
        goes on from there with :meth:`run`, in the same simulated time.

        The test is made every ``check_every`` steps, and not before every load's time function
        has reached its end (a ramp's duration, a table's last time). The energy scale is the
        largest of the kinetic energy seen, the work of the loads and gravity so far and the
        strain energy (with the ledger; without it, the kinetic energy at the checks and the
        stresses' Σ V σ:σ / (2ρc²)). Returns a :class:`~warpmpm.damping.SettleReport`.

        Raises ``ValueError`` without damping, and :class:`SimulationError` when ``max_steps``
        pass first (the damping then stays on and the state is kept: call again to go on)."""
        from .damping import SettleReport

        if self.model.damping is None:
            raise ValueError("Simulation.settle needs damping: build the Simulation with "
                             "damping=warpmpm.LocalDamping(alpha=0.8) or warpmpm.KineticDamping()")
        if getattr(self.model.damping, "alpha", None) == 0.0:
            raise ValueError("Simulation.settle: LocalDamping(alpha=0) damps nothing, so nothing would settle: give "
                             "alpha in (0, 1), 0.7-0.8 for most scenes")
        if not self.damping_active:
            raise ValueError("Simulation.settle: the damping is off already (settle or damping_off ran): the scene "
                             "is in its dynamic phase")
        if isinstance(tol, bool) or not isinstance(tol, (int, float, np.floating)) or not 0 < tol < 1:
            raise ValueError(f"Simulation.settle: tol must be a number in (0, 1) (kinetic energy over the "
                             f"energy scale), got tol={tol!r}")
        for name, value in (("max_steps", max_steps), ("check_every", check_every)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"Simulation.settle: {name} must be an integer >= 1, got {name}={value!r}")
        t_loads = max([_time_function_end(load.time) for load in self.model.loads] + [0.0])
        done, peak, ke = 0, 0.0, float("inf")
        while done < max_steps:
            since = self.ledger.steps if self.ledger is not None else 0
            k = min(int(check_every), int(max_steps) - done)
            self.run(k)
            done += k
            ke, scale = self._kinetic_energy(since)
            peak = max(peak, scale)
            if self.time >= t_loads and ke <= tol * peak:
                self.damping_off()
                return SettleReport(steps=done, time=self.time, kinetic=float(ke), scale=float(peak))
        raise SimulationError(f"Simulation.settle: after {done} steps the kinetic energy is {ke:.3e}, "
                              f"{ke / max(peak, 1e-300):.2e} of the energy scale {peak:.3e} (tol {tol:g}): raise "
                              f"max_steps, or damp harder (LocalDamping.alpha nearer 1); the damping is still on and "
                              f"settle() can be called again to go on")

    # -- status checks ------------------------------------------------------------------------

    def _refuse_failed_state(self):
        if self._apart is not None:
            raise SimulationError(f"Simulation.run refused: {self._apart}")
        if self._failed is None:
            return
        step, message = self._failed
        if self.model.config.last_good is not None and self._last_good_path is not None:
            restore = (f"load_checkpoint(sim, {self._last_good_path!r}) (warpmpm.checkpoint) restores the last good "
                       f"state, that of step {self._last_good_step}")
        else:
            restore = ("load_checkpoint(sim, PATH) (warpmpm.checkpoint) or sim.load_state_dict(state) restores a good "
                       "state (RunConfig.last_good keeps the last one on disk)")
        raise SimulationError(f"Simulation.run refused: the state failed the run checks by step {step} and steps from "
                              f"it would only fail again; {restore}, or build a new Simulation. The check said: "
                              f"{message}")

    def _save_last_good(self):
        if self.model.config.last_good is None:
            return
        from .checkpoint import save_checkpoint  # checkpoint.py builds on this module

        self._last_good_path = save_checkpoint(self, self.model.config.last_good)
        self._last_good_step = self.steps

    def _last_good_hint(self) -> str:
        if self.model.config.last_good is None:
            return " (set RunConfig.last_good to keep the last good state on disk)"
        return f"; the last good state, at step {self._last_good_step}, is in {self._last_good_path}"

    def _check_status(self):
        self._check_wave_modulus()
        if self._particles_x is not None:
            return self._check_status_ranks()
        state = self.state
        s = state.status.numpy()
        if s[S.STATUS_NONFINITE] or s[S.STATUS_RUNAWAY] or s[S.STATUS_OUT_OF_GRID]:
            state.flush_ledger()  # keep the ledger rows up to the stop: they show what went wrong
        unstable = "the run went unstable — " + self._unstable_advice()
        if s[S.STATUS_NONFINITE] > 0 and not _runaway_first(s):
            i = state.original_index(int(s[S.STATUS_FIRST_NONFINITE]))
            raise SimulationError(
                f"non-finite position, velocity or stress at step {int(s[S.STATUS_NONFINITE_STEP]) + 1} "
                f"(checked by step {self.steps}; {int(s[S.STATUS_NONFINITE])} particle-updates), first particle "
                f"{i}{self._whose(i)}: "
                + unstable + self._last_good_hint()
            )
        if s[S.STATUS_RUNAWAY] > 0:
            slot = int(s[S.STATUS_FIRST_RUNAWAY])
            i = state.original_index(slot)
            raise SimulationError(self._runaway_message(s, f"particle {i}{self._whose(i)}", self._volume_ratio(slot)))
        if s[S.STATUS_OUT_OF_GRID] > 0:
            i = int(s[S.STATUS_FIRST_OUT])
            positions = state.particles.positions.numpy()
            x = positions[i]
            speed = float(np.linalg.norm(state.particles.v.numpy()[i]))
            i = state.original_index(i)
            n_out = int(np.sum(~self.model.inside(positions)))
            grid = self.model.grid
            hint = self._out_of_grid_hint(speed)
            raise SimulationError(
                f"{n_out} particle(s) left the grid by step {self.steps}: first particle {i}{self._whose(i)} at "
                f"{x.tolist()}; "
                f"the grid spans [{grid.lower.tolist()}, {grid.upper.tolist()}) — {hint}" + self._last_good_hint()
            )

    def _whose(self, i: int, rank: int | None = None) -> str:
        """`` (body 'NAME', MaterialClass)`` of the particle of index ``i`` in the scene's order
        (that of :meth:`particles`), with ``rank`` the rank that holds it: a message names the
        body and material a failure started in."""
        body = self.model.bodies[int(np.searchsorted(np.cumsum(self.model.counts), i, side="right"))]
        where = f", on rank {rank} of {self.size}" if rank is not None else ""
        return f" (body {body.name!r}, {type(body.material).__name__}{where})"

    def _check_wave_modulus(self):
        """Stop a run whose adaptive Δt got an unusable wave modulus (NaN, ±Inf or ≤ 0) from a
        material's ``wave_modulus``, naming the body and the material (a collective in a
        decomposed run: every rank raises alike)."""
        flags = self.state.modulus_status
        if flags is None:
            return
        m = flags.numpy()
        ends = np.cumsum(self.model.counts)
        body = -1
        if m[S.MODULUS_BAD] > 0:
            slot = int(m[S.MODULUS_FIRST])
            if self._particles_x is None:
                body = int(np.searchsorted(ends, slot, side="right"))  # sorting keeps each body's range of slots
            elif slot < len(self._particles_x.gid):  # (the particle may have moved to another rank since)
                body = int(np.searchsorted(ends, int(self._particles_x.gid[slot]), side="right"))
        count, step = int(m[S.MODULUS_BAD]), int(m[S.MODULUS_STEP])
        if self._particles_x is not None:
            parts = self.comm.allgather((count, step, body))
            count = sum(p[0] for p in parts)
            step = min([p[1] for p in parts if p[0] > 0] or [step])
            named = [(p[1], p[2]) for p in parts if p[0] > 0 and p[2] >= 0]
            body = min(named)[1] if named else -1
        if count == 0:
            return
        self.state.flush_ledger()
        hooks = [b for b, mk in enumerate(self.model.materials) if getattr(mk, "wave_modulus", None) is not None]
        if body < 0 and len(hooks) == 1:
            body = hooks[0]
        if body >= 0:
            b = self.model.bodies[body]
            func = getattr(self.model.materials[body].wave_modulus, "key", "wave_modulus")
            who = (f"body {b.name!r} ({type(b.material).__name__}: its MaterialKernel's wave_modulus, "
                   f"{func!r})")
        else:
            who = "one of the bodies " + ", ".join(f"{self.model.bodies[k].name!r} "
                                                    f"({type(self.model.bodies[k].material).__name__})" for k in hooks)
            who += " (their MaterialKernels' wave_modulus)"
        raise SimulationError(
            f"the wave modulus of {who} was NaN, infinite or ≤ 0 at step {step + 1} (checked by step {self.steps}; {count} stress "
            f"updates): the adaptive Δt takes each particle's wave speed sqrt(M/ρ₀) from it, and without one the "
            f"step grows as large as the particles are slow. wave_modulus(params, sigma, q, row) must return the "
            f"current P-wave modulus M (stress), a finite number > 0; a material that has lost its stiffness (fully "
            f"damaged) should return what stiffness it keeps or its undamaged modulus, never 0"
            + self._last_good_hint())

    def _volume_ratio(self, slot: int) -> float:
        """The volume ratio J = V ρ₀ / m of the particle in ``slot`` now (NaN for a removed one);
        sorting keeps each body's particles in its own range of slots."""
        particles = self.state.particles
        m, vol = float(particles.mass.numpy()[slot]), float(particles.volume.numpy()[slot])
        body = int(np.searchsorted(np.cumsum(self.model.counts), slot, side="right"))
        return vol * self.model.bodies[body].density / m if m > 0 else float("nan")

    def _runaway_message(self, s, who: str, ratio: float) -> str:
        """The error of a runaway flagged in the status slots ``s`` by ``who`` (the first
        particle, as the message names it), whose volume ratio is now ``ratio``: a collapse
        below ``RunConfig.min_volume_ratio`` where its volume says so, else a step too large."""
        cfg = self.model.config
        at = f"at step {int(s[S.STATUS_RUNAWAY_STEP]) + 1} (checked by step {self.steps})"
        count = int(s[S.STATUS_RUNAWAY])
        floor = cfg.min_volume_ratio if cfg.update_volume else None
        if floor and 0.0 < ratio < floor:  # (J ≤ 0: the body turned inside out, a runaway, not a crush)
            return (f"collapse {at}: the volume of {who} fell to J = {ratio:.3g} of its initial volume, below "
                    f"RunConfig.min_volume_ratio = {floor:g} ({count} stress updates flagged) — the body is being "
                    f"crushed (driven into a face or another body faster than its material can push back, e.g. "
                    f"at twice its wave speed): lower dt (or PhysicsConfig.cfl), use a material that resists "
                    f"compression (NeoHookean), or lower RunConfig.min_volume_ratio (None turns the guard off)"
                    + self._last_good_hint())
        causes = []
        if cfg.strain_increment_limit is not None:
            causes += [f"took a strain increment above {cfg.strain_increment_limit:g} in one step",
                       "its volume ratio det(I + ∇vΔt) of one step fell to ≤ 0"]
        if floor:  # a particle that collapsed and since grew back above the floor
            causes.append(f"its volume fell below RunConfig.min_volume_ratio = {floor:g} of its initial volume "
                          f"(J = {ratio:.3g} now)")
        return (f"runaway {at}: {who} {', or '.join(causes)} ({count} such updates) — the run has gone unstable: "
                + self._unstable_advice() + "; RunConfig.strain_increment_limit and min_volume_ratio set the guards"
                + self._last_good_hint())

    def _unstable_advice(self) -> str:
        """What to try when a run went unstable: a smaller step, and MUSL where this scheme is
        one that nodes of tiny mass destabilise (paper, after Eq. 14)."""
        scheme = self.model.scheme
        if scheme.small_mass_stable:
            return "lower dt (or PhysicsConfig.cfl)"
        return f"lower dt, or try scheme 'MUSL' ({scheme.name} is unstable where nodes of tiny mass appear)"

    def _out_of_grid_hint(self, speed: float) -> str:
        """What to do about a particle that left the grid at ``speed`` (length/time). Faster
        than the wave speed and than the bodies' set-up speeds by half again, it was most likely
        thrown out by an instability; a body launched faster than its waves leaves the grid at
        about its own speed, and wants a larger grid."""
        launched = self.model.scan.v_max
        if speed > self.wave_speed and speed > 1.5 * launched:
            return (f"its speed {speed:.3g} exceeds the wave speed {self.wave_speed:.3g} (and the fastest set-up "
                    f"speed {launched:.3g}), so the run has most likely gone unstable: " + self._unstable_advice())
        return "enlarge Grid.cells, or use SolverConfig(run=RunConfig(out_of_grid='remove')) to remove such particles"

    def _check_status_ranks(self):
        """The status check of a decomposed run: every rank gets the same summary (a
        collective), so all stop together with the same error, naming the rank and the
        particle's global index."""
        state = self.state
        summary = self._particles_x.status()
        s, first = summary["slots"], summary["first"]
        if s[S.STATUS_NONFINITE] or s[S.STATUS_RUNAWAY] or s[S.STATUS_OUT_OF_GRID] or summary["strays"]:
            state.flush_ledger()
        unstable = "the run went unstable — " + self._unstable_advice()

        def named(kind):
            """(how the message names the first flagged particle, its position, speed and volume
            ratio); a particle flagged on a rank and since moved to another is not known by name."""
            if kind not in first:
                return "a particle that has since moved to another rank", None, 0.0, float("nan")
            i, r, x, speed, ratio = first[kind]
            return f"particle {i}{self._whose(i, r)}", x, speed, ratio

        if s[S.STATUS_NONFINITE] > 0 and not _runaway_first(s):
            who, _, _, _ = named("nonfinite")
            raise SimulationError(
                f"non-finite position, velocity or stress at step {int(s[S.STATUS_NONFINITE_STEP]) + 1} "
                f"(checked by step {self.steps}; {int(s[S.STATUS_NONFINITE])} particle-updates), among them {who}: "
                + unstable + self._last_good_hint())
        if s[S.STATUS_RUNAWAY] > 0:
            who, _, _, ratio = named("runaway")
            raise SimulationError(self._runaway_message(s, who, ratio))
        if s[S.STATUS_OUT_OF_GRID] > 0:
            who, x, speed, _ = named("out")
            grid = self.model.grid
            hint = self._out_of_grid_hint(speed)
            raise SimulationError(
                f"{summary['n_out']} particle(s) left the grid by step {self.steps}: among them {who}"
                + (f" at {x}" if x is not None else "")
                + f"; the grid spans [{grid.lower.tolist()}, {grid.upper.tolist()}) — {hint}" + self._last_good_hint())
        if summary["strays"]:
            raise SimulationError(
                f"{summary['strays']} particle(s) moved past a neighbouring rank's block in one step by step "
                f"{self.steps}: " + unstable + self._last_good_hint())
        if state.load_beyond is not None:
            beyond = self.comm.allreduce(int(state.load_beyond.numpy()[0]))
            if beyond:
                raise SimulationError(
                    f"by step {self.steps}, surface loads acted {beyond} time(s) at points whose nodes lie beyond their "
                    f"rank's {self.domain.halo} ghost layers (a follower load's point of action x_p + F d moves with the "
                    f"deformation), where the rank can neither weigh nor load them: run the scene in one process "
                    f"(comm=None), or with fewer ranks across the loaded surface" + self._last_good_hint())

    # -- reading results -------------------------------------------------------------------

    def particles(self) -> dict[str, np.ndarray]:
        """Particle fields as numpy arrays: ``x`` (n, 3), ``v`` (n, 3), ``mass`` (n,),
        ``volume`` (n,), ``stress`` (n, 3, 3), ``body`` (n,) index of each particle's body, and
        with APIC ``affine`` (n, 3, 3), the matrices B_p = Σ_v S_vp v_v ⊗ (x_v − x_p) (velocity ×
        length; the particle's velocity field is v_p + B_p D_p⁻¹(x − x_p)). Copies: later
        steps do not change them. In a decomposed run, gathered on rank ``gather_root`` (None on
        the others)."""
        state = self.state
        st = state.particles
        if self._particles_x is not None:
            return self._gather_particles()
        body = np.concatenate([np.full(c, i, dtype=np.int32) for i, (_, c) in enumerate(st.ranges)])
        out = {"x": st.positions.numpy().copy(), "v": st.v.numpy().copy(), "mass": st.mass.numpy().copy(),
               "volume": st.volume.numpy().copy(), "stress": st.stress.numpy().copy()}
        if state.affine is not None:
            out["affine"] = state.affine.numpy().copy()
        order = state.original_order()
        if order is not None:
            out = {k: a[order] for k, a in out.items()}
        out["body"] = body
        return out

    def mass_and_kinetic(self) -> tuple[float, float]:
        """(Σ m_p, ½ Σ m_p |v_p|²) of the particles now, float64 sums (mass; energy units), over
        all ranks: in a decomposed run a collective that returns both on every rank (each rank
        sums its own particles; no particle is gathered)."""
        if self._particles_x is not None:
            f = self._particles_x.local_fields(("mass", "v"))
            m, v = f["mass"].astype(np.float64), f["v"].reshape(-1, 3).astype(np.float64)
        else:
            st = self.state.particles
            m, v = st.mass.numpy().astype(np.float64), st.v.numpy().astype(np.float64)
        local = np.array([np.sum(m), 0.5 * np.sum(m * np.einsum("ni,ni->n", v, v))])
        if self.comm is not None:
            local = self.comm.allreduce(local)  # (the MPI sum over ranks: order fixed by MPI)
        return float(local[0]), float(local[1])

    def contact_forces(self) -> np.ndarray:
        """The contact force on each body's field (or group's), per step: shape (steps, fields,
        3), float64 (force units; Σ of the exchange's impulses m_b δ_b over the nodes, / Δt).
        Opposite forces on two bodies in contact; zero in steps without contact. Needs contact
        and the ledger (``SolverConfig(run=RunConfig(energy=True))``), which carries these rows. A
        checkpoint keeps them: after a restore the rows cover the steps before it too."""
        state = self.state
        if self.model.contact is None:
            raise RuntimeError("contact is off: build the Simulation with contact=Contact(...)")
        if state.contact_rows is None:
            raise RuntimeError("contact forces are recorded with the ledger: build the Simulation with "
                               "SolverConfig(run=RunConfig(energy=True))")
        state.flush_ledger()
        chunks = state.contact_forces_host
        n = self.model.contact.n_fields
        return np.concatenate(chunks) if chunks else np.zeros((0, n, 3))

    def contact_flags(self) -> np.ndarray | None:
        """Each particle's contact flag (n,), int32, in the original order: 1 where a node of its
        stencil took a contact or friction-wall correction in the last step. None when the
        scene has neither contact nor walls. In a decomposed run, gathered on rank
        ``gather_root`` (None on the others); a collective."""
        flags = self._local_contact_flags()
        if flags is None:
            return None
        if self._particles_x is not None:
            got = self._particles_x.gather({"flag": flags}, root=self.gather_root)
            return None if got is None else got["flag"]
        order = self.state.original_order()
        return flags if order is None else flags[order]

    def _local_contact_flags(self) -> np.ndarray | None:
        """This rank's particles' contact flags (n,), int32, in its own order (the state's; a
        decomposed run's :attr:`~warpmpm.migration.ParticleExchange.gid`); None without contact
        or walls. A collective in a decomposed run (the node flags come from their owners)."""
        state, model = self.state, self.model
        if state.contact_flag is None:
            return None
        st = state.particles
        out = wp.zeros(st.n, dtype=wp.int32, device=model.device)
        P = model.precision
        node_flags = state.contact_flag
        if self._particles_x is not None:  # a rank's particles read the whole grid's flags
            node_flags = wp.array(self._particles_x.node_flags(node_flags), dtype=wp.int32, device=model.device)
        if any(model.grid.periodic):
            # the corrections act on a periodic face's lower nodes only (its upper nodes are their
            # images, massless): particles beside the upper face read the images' flags
            flag = node_flags.numpy()
            for a in range(3):
                if model.grid.periodic[a]:
                    lo, hi = [slice(None)] * 3, [slice(None)] * 3
                    lo[a], hi[a] = 0, flag.shape[a] - 1
                    flag[tuple(hi)] = np.maximum(flag[tuple(hi)], flag[tuple(lo)])
            node_flags = wp.array(flag, dtype=wp.int32, device=model.device)
        wp.launch(S.for_device(S.make_contact_particles(P, model.shape), model.device, fma=model.cpu_fma), st.n,
                  [st.positions, node_flags.flatten(), P.vec3(*model.origin), P.scalar(model.inv_dx),
                   wp.vec3i(*model.nodes), out], device=model.device)
        return out.numpy()

    def _gather_particles(self):
        px, st = self._particles_x, self.state.particles
        n = st.n
        local = px.local_fields(("x", "v", "mass", "volume", "stress", "affine"))
        local["body"] = np.concatenate([np.full(c, i, dtype=np.int32) for i, (_, c) in enumerate(st.ranges)])[:n]
        return px.gather(local, root=self.gather_root)

    def particle_energy_error(self) -> np.ndarray:
        """Each particle's share of the cumulative total energy error (Eq. 17), (n,), float64,
        in the original particle order; the shares sum to ``ledger.terms()["cum_error"][-1]``.
        Needs ``SolverConfig(run=RunConfig(energy=True, particle_error=True))``."""
        if not self.model.config.particle_error:
            raise RuntimeError("per-particle energy errors are off: build the Simulation with "
                               "SolverConfig(run=RunConfig(energy=True, particle_error=True))")
        if self._particles_x is not None:  # gathered on rank 0
            f = self._particles_x.local_fields(("energy_0", "energy_1"))
            out = self._particles_x.gather({"e": f["energy_0"].astype(np.float64) + f["energy_1"].astype(np.float64)},
                                           root=self.gather_root)
            return None if out is None else out["e"]
        e = self.state.energy_p.numpy().astype(np.float64)
        n = self.state.particles.n
        share = e[:n] + e[n:]
        order = self.state.original_order()
        return share if order is None else share[order]

    def internal(self, body: int = 0) -> np.ndarray:
        """Internal variables of body ``body``, shape (n_body, n_internal)."""
        n = len(self.model.bodies)
        if isinstance(body, (bool, np.bool_)) or not isinstance(body, (int, np.integer)) or not 0 <= body < n:
            raise ValueError(f"Simulation.internal: body must be an index 0..{n - 1}, got {body!r}")
        if self._particles_x is not None:  # gathered on rank 0
            return self._particles_x.gather_internal(body, root=self.gather_root)
        st = self.state.particles
        q = st.internal[body].numpy().copy()
        order = self.state.original_order()
        if order is None or q.size == 0:
            return q
        start, count = st.ranges[body]
        return q[order[start:start + count] - start]

    def ledger_totals(self) -> np.ndarray:
        """Running sums of the raw ledger columns, read from the device (float64)."""
        if self.state.ledger is None:
            raise RuntimeError("the energy ledger is off: build the Simulation with "
                               "SolverConfig(run=RunConfig(energy=True))")
        totals = self.state.ledger_totals.numpy().copy()
        if self._particles_x is not None:  # summed over ranks, on every rank
            totals = self._particles_x.reduce_rows(totals[None, :])[0]
        return totals

    def device_bytes(self) -> int:
        """Device memory held by particle, grid and ledger arrays (bytes)."""
        return self.state.device_bytes()

    # -- checkpoints ------------------------------------------------------------------------

    def _check_restorable(self, state) -> None:
        """Raise unless ``state`` is a state dict whose particles a finished step could leave."""
        from .checkpoint import _FINITE_KEYS

        if not isinstance(state, Mapping):
            raise TypeError(f"load_state_dict takes the dict of Simulation.state_dict() or of "
                            f"warpmpm.checkpoint.read_checkpoint, got {type(state).__name__}"
                            + (" (in a decomposed run, state_dict(root=r) gives None on the ranks other than r: "
                               "pass state_dict() with root=None, which every rank gets)"
                               if self._particles_x is not None else ""))
        for key in _FINITE_KEYS:
            value = np.asarray(state[key]) if key in state else None
            if value is not None and value.dtype.kind != "f":  # (floats as they are: no copy of the whole run)
                value = value.astype(np.float64)
            if value is not None and not np.all(np.isfinite(value)):
                raise ValueError(f"load_state_dict: the state's {key!r} holds NaN or Inf values (a failed "
                                 f"step's): nothing was restored; restore the last good state "
                                 f"(RunConfig.last_good) or an earlier state_dict or checkpoint")

    def state_dict(self, root: int | None = None) -> dict[str, np.ndarray] | None:
        """The full mutable state as numpy copies (:meth:`warpmpm.state.State.state_dict`). In a
        decomposed run, the whole run's in the layout of one process (it restores on any number
        of ranks), on rank ``root`` (None: on every rank; the others get None); a collective."""
        if self._apart is not None:  # (set on every rank alike: refused before any gather)
            raise ValueError(f"Simulation.state_dict refused: {self._apart}")
        if self._particles_x is not None:
            local = self.state.state_dict()
            if "contact_flag" in local:  # the whole grid's, as one process keeps them
                local["contact_flag"] = self._particles_x.node_flags(self.state.contact_flag)
            return self._particles_x.state_dict(local, root)
        return self.state.state_dict()

    def load_state_dict(self, state) -> "Simulation":
        """Restore a :meth:`state_dict` into this Simulation, built from the same scene.

        Continuing then gives bit-for-bit the results of the run that was saved, on the same
        device (where the kernels' atomic sums are deterministic: always on the CPU); in a
        decomposed run the particles do, and the ledger's running totals agree to round-off
        (the restored totals are held by rank 0, so the sum over the ranks is added in another order).
        Raises ``ValueError`` when the state does not fit this scene. A decomposed run takes a
        whole run's state (written by any number of ranks): each rank picks its own particles'
        rows on the host, so that its device holds no more than its own particles' arrays.
        A Simulation whose run failed its checks runs again after it; a state holding NaN or
        Inf (a failed step's) is refused, as :func:`~warpmpm.checkpoint.save_checkpoint` refuses
        to write one."""
        px = self._particles_x

        def checked():  # nothing is changed until every rank has found the state fit
            self._check_restorable(state)
            if px is None:
                return self.state.in_particle_order(state)
            # a rank picks its own rows from the state as it is: no reordered copy of the whole run
            by_ids = self.state.sorted_slots(state) is not None
            return by_ids, px.check(state)

        if px is not None:
            from .collective import on_every_rank

            by_ids, fit = on_every_rank(self.comm, checked, "Simulation.load_state_dict")

            def load():
                px.load(state, by_ids, fit)
                self.plan = Plan(self.model, self.state)

            try:
                on_every_rank(self.comm, load, "Simulation.load_state_dict")
            except Exception as exc:
                # past the checks a rank can still fail (out of memory for its particles' arrays):
                # the ranks' states no longer match, so none may step until a restore succeeds
                self._apart = (f"a restore failed on a rank after the state was checked, which left the ranks' "
                               f"states apart ({exc}); restore a state (load_state_dict or load_checkpoint) and it "
                               f"runs again")
                raise
        else:
            self.state.load_state_dict(checked())
        self._failed = None  # the restored state is run again, and the run's checks judge it afresh
        self._apart = None
        return self
