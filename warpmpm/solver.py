"""A simulation: a scene (grid, bodies, configuration) compiled to kernels, and its steps.

The scene is static; :class:`Simulation` builds every kernel and every launch before the
first step, and :meth:`Simulation.run` advances many steps per call with no host
synchronisation inside the step loop (on CUDA, pairs of steps replay as one CUDA graph).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import warp as wp

from . import kernels as K
from .energy import N_COLUMNS, EnergyLedger
from .grid import Grid, node_constraints
from .particles import Body, ParticleState
from .precision import PrecisionName, get_precision
from .scheduler import get_scheme
from .shape import get_shape_function

__all__ = ["SolverConfig", "Simulation", "SimulationError", "default_device"]


class SimulationError(RuntimeError):
    """A run could not go on (particles left the grid, non-finite values...)."""


def default_device() -> str:
    """``"cuda:0"`` when a CUDA device is present, else ``"cpu"``."""
    wp.init()
    return "cuda:0" if wp.is_cuda_available() else "cpu"


@dataclass(frozen=True)
class SolverConfig:
    """How a scene is solved.

    Attributes:
        scheme: stress-update order, a registered scheme name: ``"USF"``, ``"USL"``, ``"MUSL"``.
        dt: fixed time step (time). None: ``cfl`` × the critical time step.
        cfl: fraction of the critical time step Δt_c = Δx / (c_max + |v|_max) used when
            ``dt`` is None; in (0, 1].
        precision: ``"float32"`` or ``"float64"`` for all particle and grid arrays.
        device: Warp device (``"cpu"``, ``"cuda:0"``...); None picks CUDA when present.
        energy: keep the energy ledger (:mod:`warpmpm.energy`); off allocates and launches
            nothing for it.
        update_volume: update particle volumes with the deformation, V¹ = V⁰ det(I + ∇vΔt)
            (Eq. 30 in the ledger); False holds them fixed (Eq. 31).
        gravity: uniform body acceleration (length/time²).
        shape_function: ``"linear"`` (hat functions, Eq. 1).
        mass_tolerance: nodes lighter than this fraction of the mean particle mass get zero
            velocity and acceleration (the guard of Eq. 6 and Eq. 10 against tiny node mass).
        ledger_chunk: steps of ledger rows kept on the device between read-backs.
        cuda_graph: replay steps as CUDA graphs on CUDA devices.
    """

    scheme: str = "USL"
    dt: float | None = None
    cfl: float = 0.5
    precision: PrecisionName = "float32"
    device: str | None = None
    energy: bool = False
    update_volume: bool = True
    gravity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    shape_function: str = "linear"
    mass_tolerance: float = 1e-10
    ledger_chunk: int = 4096
    cuda_graph: bool = True

    def __post_init__(self):
        object.__setattr__(self, "scheme", get_scheme(self.scheme).name)
        get_precision(self.precision)
        if self.dt is not None and not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"SolverConfig.dt must be a positive time step or None, got {self.dt!r}")
        if not (0 < self.cfl <= 1):
            raise ValueError(f"SolverConfig.cfl must lie in (0, 1], got {self.cfl!r}")
        g = np.asarray(self.gravity, dtype=float)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ValueError(f"SolverConfig.gravity must be three finite numbers, got {self.gravity!r}")
        if not (0 <= self.mass_tolerance < 1):
            raise ValueError(f"SolverConfig.mass_tolerance must lie in [0, 1), got {self.mass_tolerance!r}")
        if int(self.ledger_chunk) < 1:
            raise ValueError("SolverConfig.ledger_chunk must be >= 1")


class Simulation:
    """A compiled scene and its state.

    Args:
        grid: the background :class:`~warpmpm.grid.Grid` with its boundary conditions.
        bodies: the :class:`~warpmpm.particles.Body` objects (at least one).
        config: a :class:`SolverConfig`.

    Attributes:
        dt: the time step in use (time). ``critical_dt``: Δx / (c_max + |v|_max) at the start.
        steps: steps taken so far; ``time``: simulated time.
        ledger: the :class:`~warpmpm.energy.EnergyLedger` (None when ``config.energy`` is off).
    """

    def __init__(self, grid: Grid, bodies: Sequence[Body], config: SolverConfig = SolverConfig()):
        if isinstance(bodies, Body):
            bodies = [bodies]
        bodies = list(bodies)
        if not bodies:
            raise ValueError("a simulation needs at least one Body")
        self.grid, self.bodies, self.config = grid, bodies, config
        self.scheme = get_scheme(config.scheme)
        self.device = wp.get_device(config.device or default_device())
        P = self.precision = get_precision(config.precision)
        self.shape = get_shape_function(config.shape_function, P)

        samples = [b.sample(grid.cell_size, grid.origin) for b in bodies]
        self._check_inside(samples)
        c_max = max(b.material.wave_speed(b.density) for b in bodies)
        v_max = max(float(np.max(np.linalg.norm(s["v"], axis=1))) for s in samples)
        self.critical_dt = grid.cell_size / (c_max + v_max)
        if config.dt is None:
            self.dt = config.cfl * self.critical_dt
        else:
            if config.dt > self.critical_dt:
                raise ValueError(
                    f"time step dt={config.dt:g} exceeds the stable limit {self.critical_dt:g} "
                    f"(= Δx / (c + |v|) = {grid.cell_size:g} / ({c_max:g} + {v_max:g})): "
                    f"lower dt, or set dt=None to use cfl × the limit"
                )
            self.dt = float(config.dt)

        dev = self.device
        self.state = ParticleState(bodies, samples, P, dev)
        self._materials = [b.material.kernel(P) for b in bodies]
        nodes = grid.nodes
        self._grid_m = wp.zeros(nodes, dtype=P.scalar, device=dev)
        self._grid_v0 = wp.zeros(nodes, dtype=P.vec3, device=dev)  # momentum, then v⁰
        self._grid_v1 = wp.zeros(nodes, dtype=P.vec3, device=dev)  # force, then v¹
        self._grid_vt = wp.zeros(nodes, dtype=P.vec3, device=dev) if self.scheme.needs_remap else None
        self._has_bc = grid.has_constraints
        if self._has_bc:
            mask, vel = node_constraints(grid)
            self._bc_mask = wp.array(mask, dtype=wp.int32, device=dev)
            self._bc_vel = wp.array(vel, dtype=P.vec3, device=dev)
        else:
            self._bc_mask = self._bc_vel = None
        self._status = wp.array([0, 2**31 - 1, 0, 2**31 - 1], dtype=wp.int32, device=dev)

        self.ledger = None
        self._ledger_rows = self._ledger_row = self._ledger_totals = None
        if config.energy:
            self._ledger_rows = wp.zeros((int(config.ledger_chunk), N_COLUMNS), dtype=wp.float64, device=dev)
            self._ledger_row = wp.zeros(1, dtype=wp.int32, device=dev)
            self._ledger_totals = wp.zeros(N_COLUMNS, dtype=wp.float64, device=dev)
            m = self.state.mass.numpy().astype(np.float64)
            v = self.state.v.numpy().astype(np.float64)
            self.ledger = EnergyLedger(self.scheme.name, self.dt, 0.5 * float(np.sum(m[:, None] * v * v)))
        self._pending = 0  # ledger rows on the device not yet read back

        self.steps = 0
        self._graph = None
        self._use_graph = config.cuda_graph and dev.is_cuda
        self._programs = [self._build_program(0), self._build_program(1)]

    # -- set-up ---------------------------------------------------------------------------

    def _check_inside(self, samples):
        lo, hi = self.grid.lower, self.grid.upper
        for body, s in zip(self.bodies, samples):
            outside = np.any((s["x"] < lo) | (s["x"] >= hi), axis=1)
            if np.any(outside):
                i = int(np.argmax(outside))
                raise ValueError(
                    f"body {body.name!r}: {int(outside.sum())} of {len(outside)} particles lie outside the grid "
                    f"[{lo.tolist()}, {hi.tolist()}), the first at {s['x'][i].tolist()}: enlarge Grid.cells or move the body"
                )

    def _build_program(self, parity: int):
        """Every launch of one step reading positions from buffer ``parity``, in order."""
        P, cfg, st = self.precision, self.config, self.state
        dev = self.device
        x0, x1 = st.x[parity], st.x[1 - parity]
        origin = P.vec3(*self.grid.origin)
        inv_dx = P.scalar(1.0 / self.grid.cell_size)
        dt = P.scalar(self.dt)
        m_tiny = P.scalar(cfg.mass_tolerance * float(np.mean(st.mass.numpy())))
        gravity = P.vec3(*cfg.gravity)
        ledger_on = cfg.energy
        lrows, lrow = self._ledger_rows, self._ledger_row
        nodes = self.grid.nodes
        fields = {"v0": self._grid_v0, "v1": self._grid_v1, "vt": self._grid_vt}
        prog = []

        def launch(kernel, dim, inputs):
            prog.append(wp.launch(kernel, dim=dim, inputs=inputs, device=dev, record_cmd=True).launch)

        gv = K.make_grid_velocity(P, self._has_bc)
        for stage in self.scheme.stages:
            if stage.kind == "p2g":
                prog += [self._grid_m.zero_, self._grid_v0.zero_, self._grid_v1.zero_]
                launch(K.make_p2g(P, self.shape, True), st.n,
                       [x0, st.v, st.mass, origin, inv_dx, self._grid_m, self._grid_v0, self._status])
            elif stage.kind == "grid_velocity":
                launch(gv, nodes, [self._grid_m, self._grid_v0, m_tiny, self._bc_mask, self._bc_vel])
            elif stage.kind == "stress":
                for body, mk, q, (start, count) in zip(self.bodies, self._materials, st.internal, st.ranges):
                    kern = K.make_stress_update(P, self.shape, mk.update, mk.params._cls, cfg.update_volume, ledger_on)
                    launch(kern, count, [start, x0, fields[stage.field], origin, inv_dx, dt, P.scalar(stage.fraction),
                                         st.stress, st.volume, q, mk.params, lrows, lrow])
            elif stage.kind == "force":
                launch(K.make_p2g_force(P, self.shape), st.n, [x0, st.stress, st.volume, origin, inv_dx, self._grid_v1])
            elif stage.kind == "grid_update":
                launch(K.make_grid_update(P, self._has_bc, ledger_on), nodes,
                       [self._grid_m, self._grid_v0, self._grid_v1, dt, gravity, m_tiny, self._bc_mask, lrows, lrow])
            elif stage.kind == "g2p":
                launch(K.make_g2p(P, self.shape, ledger_on), st.n,
                       [x0, x1, st.v, self._grid_v0, self._grid_v1, origin, inv_dx, dt,
                        st.mass, st.stress, st.volume, lrows, lrow, self._status])
            elif stage.kind == "remap":
                prog.append(self._grid_vt.zero_)
                launch(K.make_p2g(P, self.shape, False), st.n,
                       [x0, st.v, st.mass, origin, inv_dx, self._grid_m, self._grid_vt, self._status])
                launch(gv, nodes, [self._grid_m, self._grid_vt, m_tiny, self._bc_mask, self._bc_vel])
                if ledger_on:
                    launch(K.make_ledger_remap(P), nodes,
                           [self._grid_m, self._grid_v0, self._grid_v1, self._grid_vt, dt, gravity, lrows, lrow])
            else:  # pragma: no cover - Stage validates its kind
                raise ValueError(f"unknown stage {stage.kind!r}")
        if ledger_on:
            launch(K.make_ledger_advance(), 1, [lrows, lrow, self._ledger_totals])
        return prog

    # -- running --------------------------------------------------------------------------

    @property
    def time(self) -> float:
        return self.steps * self.dt

    def _step_eager(self):
        for call in self._programs[self.state.parity]:
            call()
        self.state.parity ^= 1

    def _advance(self, n: int):
        if not self._use_graph or n < 2:
            for _ in range(n):
                self._step_eager()
            self.steps += n
            return
        if self.state.parity == 1:
            self._step_eager()
            self.steps += 1
            n -= 1
        if self._graph is None:
            with wp.ScopedCapture(device=self.device) as cap:
                for call in self._programs[0] + self._programs[1]:
                    call()
            self._graph = cap.graph
        for _ in range(n // 2):
            wp.capture_launch(self._graph)
        self.steps += 2 * (n // 2)
        if n % 2:
            self._step_eager()
            self.steps += 1

    def run(self, steps: int) -> "Simulation":
        """Advance ``steps`` time steps. Ledger rows are read back every ``ledger_chunk``
        steps and at the end; the run stops with :class:`SimulationError` when particles
        left the grid or became non-finite (checked at those read-backs)."""
        steps = int(steps)
        if steps < 0:
            raise ValueError(f"steps must be >= 0, got {steps}")
        chunk = int(self.config.ledger_chunk)
        while steps > 0:
            k = min(steps, chunk - self._pending) if self.ledger is not None else min(steps, chunk)
            self._advance(k)
            steps -= k
            self._pending += k
            if self.ledger is not None and self._pending == chunk:
                self._flush()
            self._check_status()
        self._flush()
        return self

    def _flush(self):
        if self.ledger is None or self._pending == 0:
            self._pending = 0
            return
        rows = self._ledger_rows.numpy()[: self._pending].copy()
        self.ledger.append(rows)
        self._ledger_rows.zero_()
        self._ledger_row.zero_()
        self._pending = 0

    def _check_status(self):
        s = self._status.numpy()
        if s[K.STATUS_OUT_OF_GRID] > 0:
            i = int(s[K.STATUS_FIRST_OUT])
            x = self.state.positions.numpy()[i]
            raise SimulationError(
                f"particles left the grid by step {self.steps}: first particle {i} at {x.tolist()}; "
                f"the grid spans [{self.grid.lower.tolist()}, {self.grid.upper.tolist()}) — enlarge Grid.cells"
            )
        if s[K.STATUS_NONFINITE] > 0:
            i = int(s[K.STATUS_FIRST_NONFINITE])
            raise SimulationError(
                f"non-finite position or velocity by step {self.steps} ({int(s[K.STATUS_NONFINITE])} particle-steps), "
                f"first particle {i}: the run went unstable; lower dt or try scheme 'MUSL'"
            )

    # -- reading results -------------------------------------------------------------------

    def particles(self) -> dict[str, np.ndarray]:
        """Particle fields as numpy arrays: ``x`` (n, 3), ``v`` (n, 3), ``mass`` (n,),
        ``volume`` (n,), ``stress`` (n, 3, 3), ``body`` (n,) index of each particle's body.
        Copies: later steps do not change them."""
        st = self.state
        body = np.concatenate([np.full(c, i, dtype=np.int32) for i, (_, c) in enumerate(st.ranges)])
        return {
            "x": st.positions.numpy().copy(),
            "v": st.v.numpy().copy(),
            "mass": st.mass.numpy().copy(),
            "volume": st.volume.numpy().copy(),
            "stress": st.stress.numpy().copy(),
            "body": body,
        }

    def internal(self, body: int = 0) -> np.ndarray:
        """Internal variables of body ``body``, shape (n_body, n_internal)."""
        return self.state.internal[body].numpy().copy()

    def ledger_totals(self) -> np.ndarray:
        """Running sums of the raw ledger columns, read from the device (float64)."""
        if self.ledger is None:
            raise RuntimeError("the energy ledger is off: build the Simulation with SolverConfig(energy=True)")
        return self._ledger_totals.numpy().copy()

    # -- checkpoints ------------------------------------------------------------------------

    def state_dict(self) -> dict[str, np.ndarray]:
        """The full mutable state as numpy copies, for a checkpoint (see :mod:`warpmpm.checkpoint`).

        Keys: ``steps``, ``parity`` (which position buffer is current), ``dt``, ``scheme``,
        ``precision``, ``x0`` and ``x1`` (both position buffers), ``v``, ``mass``, ``volume``,
        ``stress``, ``internal_<i>`` per body, ``status``; with the ledger on also
        ``ledger_rows`` (every per-step row so far), ``ledger_energy_initial`` and
        ``ledger_totals`` (the device-side running sums). Grid arrays are not part of the
        state: every step rebuilds them from the particles.
        """
        self._flush()
        st = self.state
        d = {
            "steps": np.int64(self.steps),
            "parity": np.int64(st.parity),
            "dt": np.float64(self.dt),
            "scheme": np.str_(self.scheme.name),
            "precision": np.str_(self.precision.name),
            "x0": st.x[0].numpy().copy(),
            "x1": st.x[1].numpy().copy(),
            "v": st.v.numpy().copy(),
            "mass": st.mass.numpy().copy(),
            "volume": st.volume.numpy().copy(),
            "stress": st.stress.numpy().copy(),
            "status": self._status.numpy().copy(),
        }
        for i, q in enumerate(st.internal):
            d[f"internal_{i}"] = q.numpy().copy()
        if self.ledger is not None:
            raw = self.ledger.raw()
            d["ledger_rows"] = np.stack([raw[name] for name in raw], axis=1)
            d["ledger_energy_initial"] = np.float64(self.ledger.energy_initial)
            d["ledger_totals"] = self._ledger_totals.numpy().copy()
        return d

    def load_state_dict(self, state) -> "Simulation":
        """Restore a :meth:`state_dict` into this Simulation, built from the same scene.

        Continuing then gives bit-for-bit the results of the run that was saved, on the same
        device (where the kernels' atomic sums are deterministic: always on the CPU).
        Raises ``ValueError`` when the state does not fit this scene (particle count, time
        step, scheme, precision, masses, internal variables, ledger on or off).
        """
        st = self.state

        def need(key):
            if key not in state:
                raise ValueError(f"checkpoint state lacks {key!r}: it was not written by Simulation.state_dict")
            return np.asarray(state[key])

        checks = [("scheme", str(need("scheme")), self.scheme.name),
                  ("precision", str(need("precision")), self.precision.name),
                  ("dt", float(need("dt")), self.dt),
                  ("particle count", len(need("v")), st.n)]
        for what, got, want in checks:
            if got != want:
                raise ValueError(f"checkpoint does not fit this scene: {what} is {got!r} there, {want!r} here; "
                                 "rebuild the Simulation with the scene and SolverConfig the checkpoint came from")
        if not np.array_equal(need("mass"), st.mass.numpy()):
            raise ValueError("checkpoint does not fit this scene: particle masses differ; "
                             "rebuild the Simulation with the scene the checkpoint came from")
        has_ledger = "ledger_rows" in state
        if has_ledger != (self.ledger is not None):
            raise ValueError(f"checkpoint was written with energy={has_ledger}, this Simulation has "
                             f"energy={self.ledger is not None}: build it with the same SolverConfig.energy")
        arrays = [("x0", st.x[0]), ("x1", st.x[1]), ("v", st.v), ("volume", st.volume), ("stress", st.stress),
                  ("status", self._status)]
        arrays += [(f"internal_{i}", q) for i, q in enumerate(st.internal)]
        if has_ledger:
            arrays.append(("ledger_totals", self._ledger_totals))
        for key, arr in arrays:
            value = need(key)
            if value.shape != arr.numpy().shape or value.dtype != arr.numpy().dtype:
                raise ValueError(f"checkpoint array {key!r} has shape {value.shape} and dtype {value.dtype}, this scene "
                                 f"needs {arr.numpy().shape} and {arr.numpy().dtype}")
        for key, arr in arrays:
            arr.assign(need(key))
        st.parity = int(need("parity"))
        self.steps = int(need("steps"))
        self._pending = 0
        if has_ledger:
            self._ledger_rows.zero_()
            self._ledger_row.zero_()
            self.ledger = EnergyLedger(self.scheme.name, self.dt, float(need("ledger_energy_initial")))
            self.ledger.append(need("ledger_rows"))
        return self

    def device_bytes(self) -> int:
        """Device memory held by particle, grid and ledger arrays (bytes)."""
        arrays = [self._grid_m, self._grid_v0, self._grid_v1, self._grid_vt, self._bc_mask, self._bc_vel,
                  self._ledger_rows, self._ledger_row, self._ledger_totals, self._status]
        return self.state.bytes() + sum(a.capacity for a in arrays if a is not None)
