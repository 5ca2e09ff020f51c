"""A simulation: a scene (grid, bodies, configuration) compiled to kernels, and its steps.

The scene is static; :class:`Simulation` builds every kernel and every launch before the
first step, and :meth:`Simulation.run` advances many steps per call with no host
synchronisation inside the step loop (on CUDA, pairs of steps replay as one CUDA graph).
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np
import warp as wp

from . import checks
from . import energy as E
from . import kernels as K
from .energy import N_COLUMNS, EnergyLedger
from .grid import Grid, node_constraints
from .particles import Body, ParticleState
from .precision import PrecisionName, get_precision
from .scheduler import get_scheme
from .shape import SHAPE_FUNCTIONS, get_shape_function
from .sorting import ParticleSorter

__all__ = ["PerformanceWarning", "SolverConfig", "Simulation", "SimulationError", "default_device"]


class PerformanceWarning(UserWarning):
    """A setting that gives correct results but runs slower than another would (the
    message says which). Silence it with ``warnings.simplefilter("ignore", PerformanceWarning)``."""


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
        scheme: stress-update order, a registered scheme name: ``"USF"``, ``"USL"``, ``"MUSL"``,
            ``"USAVG"`` (half the increment before the node update, half after).
        dt: fixed time step (time); refused above the stable limit Δt_c = Δx / (c_max + |v|_max)
            (c_max: the largest elastic wave speed of the bodies' materials, |v|_max: the
            largest initial particle speed). None: ``cfl`` × Δt_c. The same limit is used for
            every shape function: it is the hat's (lumped mass, ω_max = 2c/Δx); the smoother
            functions' own limits are larger (the quadratic B-spline's ω_max is 2c/(√3Δx), so
            its limit is √3 Δx/c; uGIMP's lies between), so Δx/c is a safe bound for all.
        cfl: fraction of Δt_c used when ``dt`` is None; in (0, 1].
        adaptive_dt: recompute Δt = cfl × Δx / (c_max + max|v_p|) on the device after every
            step (no host synchronisation); the Δt of every step is in the ledger (``dt``
            column) and ``Simulation.dt`` is the current one. Requires ``dt=None``.
        precision: ``"float32"`` or ``"float64"`` for all particle and grid arrays.
        device: Warp device (``"cpu"``, ``"cuda:0"``...); None picks CUDA when present.
        energy: keep the energy ledger (:mod:`warpmpm.energy`); off allocates and launches
            nothing for it.
        update_volume: update particle volumes with the deformation, V¹ = V⁰ det(I + ∇vΔt)
            (Eq. 30 in the ledger); False holds them fixed (Eq. 31).
        gravity: uniform body acceleration (length/time²).
        shape_function: ``"linear"`` (hat functions, Eq. 1), ``"ugimp"`` (uniform GIMP, its
            particle half-width fixed at half the initial particle size, which must be the same
            for all particles) or ``"quadratic"`` (quadratic B-spline). The wider two keep a layer
            of ghost nodes outside the grid's faces, folded onto fixed and roller faces by the
            method of images (:mod:`warpmpm.shape`); such a face must prescribe zero velocity.
        transfer: how the gather sets particle velocities: ``"FLIP"`` (the paper's increments,
            Eq. 13, blended with PIC by ``flip_fraction``), ``"PIC"`` (v¹_p = Σ S v¹), or
            ``"APIC"`` (affine particle-in-cell: each particle also carries an affine matrix
            B_p, allocated only for APIC; angular momentum is conserved).
        flip_fraction: with ``"FLIP"``, the fraction α of the FLIP update,
            v¹_p = α(v⁰_p + Σ S Δv) + (1 − α) Σ S v¹ (None: 1, pure FLIP; 0 is PIC). Must be None
            with ``"PIC"`` and ``"APIC"``.
        mass_tolerance: nodes lighter than this fraction of the mean particle mass get zero
            velocity and acceleration (the guard of Eq. 6 and Eq. 10 against tiny node mass).
        ledger_chunk: steps of ledger rows kept on the device between read-backs.
        ledger_buckets: partial sums the ledger's atomics are spread over before each step's
            reduction (None: 1 on the CPU, 256 on CUDA).
        cuda_graph: replay steps as CUDA graphs on CUDA devices.
        out_of_grid: what happens when a particle's stencil leaves the grid: ``"error"`` stops
            the run with :class:`SimulationError` naming the count, the first particle and its
            position; ``"remove"`` removes the particle (mass, volume, velocity and stress set
            to zero, position frozen) and books its mass, momentum and energy in the ledger's
            ``removed_*`` columns.
        check_interval: steps between device-status checks (particles out of the grid,
            non-finite positions, velocities or stresses): a failure is detected at most this
            many steps after it happens. Each check is one small device-to-host copy.
        sort_interval: steps between sorts of the particles by grid cell (memory locality for
            the scatters and gathers); 0 never sorts; None: 0 on the CPU, 20 on CUDA. Results
            are read back in the original particle order either way.
        last_good: path of a checkpoint file (``.npz``) rewritten with the full state after
            every status check that finds nothing wrong (every ``check_interval`` steps, and at
            the start): when a run stops with :class:`SimulationError`, its last good state
            (at most ``check_interval`` steps before the failure) is on disk there, ready for
            :func:`warpmpm.checkpoint.load_checkpoint`. Each save copies the state to the host.
            None keeps nothing on disk.
        particle_error: keep each particle's share of the total energy error (Eq. 17), summed
            over the steps (needs ``energy=True`` and the FLIP transfer): the interpolation
            share ½m_p(Σ_v S_vp|Δv_v|² − |Δv_p|²) ≥ 0 of Eq. 24 and the algorithm share
            ½σ:(Δε⁰+Δε¹)V − ΔSE_p of Eq. 35; the shares sum to the ledger's ``cum_error``.
            Read with :meth:`Simulation.particle_energy_error`; 16 bytes per particle.
        strain_increment_limit: runaway guard: a particle whose strain increment in one stress
            update exceeds this (Frobenius norm of Δε), or whose volume ratio det(I + ∇vΔt)
            is ≤ 0, stops the run with :class:`SimulationError` at the next status check —
            an explicit step this large means the run has gone unstable. None turns it off.
        fuse: fuse adjacent stages into one pass where the scheme allows (the force scatter
            into the mass/momentum scatter when no stress update lies between them; the
            gather with a following stress update from v¹). Same results to round-off;
            False runs every stage as its own kernel (for comparison).
        scatter: how the particle-to-grid scatters of mass and momentum (and the force fused
            with them) reach the grid: ``"atomic"``, one global atomic per particle, node and
            component; ``"block"``, each thread block of ``block_dim`` particles first sums its
            contributions in shared memory over a small box of nodes and adds each touched
            node once (:func:`warpmpm.kernels.make_p2g` with a block region; it pays only with the particles
            sorted by cell, as they are on CUDA by default); ``"warp"``, the lanes of a CUDA warp
            that add to the same node (sorted particles of one cell) sum by warp shuffles first
            and one of them adds the sum (``make_p2g(warp_sum=True)``; on the CPU, the atomic
            scatter). None: ``"warp"`` on CUDA with sorting on (``sort_interval`` > 0; on an
            H100 at 2^23 sorted particles, float32, 7.0e9 particle-updates/s against the block
            scatter's 3.4e9 and the sorted atomic one's ~0.8e9), else ``"atomic"``. Same results
            up to the order of the floating-point additions.
        block_dim: threads per block of the ``"block"`` scatter (32 to 1024). On the CPU a block
            is one thread unless ``warp.config.enable_cpu_blocks`` is set.
        packed_grid: float32 only. Keep each node's momentum and mass in one 16-byte vec4 and its
            force in another (:func:`warpmpm.kernels.packed_views`), so that a scatter adds a
            node's mass, momentum and force with 2 vector reductions instead of 7 scalar ones
            (sm_90 and later; older GPUs and the CPU add the floats one by one). Same results
            to round-off (bit for bit on the CPU); 4 more bytes a node. The two vec4s of a node
            lie side by side, so a gather reads v⁰ and v¹ from one 32-byte sector. None: on for
            float32 (on the CPU the scatter takes ~25 % less time, the step ~12 %; on an H100
            with the warp-summed scatter, 7.55e9 particle-updates/s instead of 6.99e9 at 2^23),
            off for float64 and for a grid whose y-z plane of nodes exceeds Warp's 32-bit
            strides at 32 B a node.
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
    transfer: str = "FLIP"
    flip_fraction: float | None = None
    mass_tolerance: float = 1e-10
    ledger_chunk: int = 4096
    ledger_buckets: int | None = None
    cuda_graph: bool = True
    adaptive_dt: bool = False
    out_of_grid: Literal["error", "remove"] = "error"
    check_interval: int = 1000
    sort_interval: int | None = None
    strain_increment_limit: float | None = 0.5
    last_good: str | None = None
    particle_error: bool = False
    fuse: bool = True
    scatter: Literal["atomic", "block", "warp"] | None = None
    block_dim: int = 128
    packed_grid: bool | None = None

    @property
    def alpha(self) -> float:
        """The FLIP fraction α of the gather (1 for FLIP, 0 for PIC and APIC)."""
        if self.transfer == "FLIP":
            return 1.0 if self.flip_fraction is None else float(self.flip_fraction)
        return 0.0

    @property
    def transfer_kind(self) -> str:
        """The gather's specialisation (``warpmpm.kernels.TRANSFERS``)."""
        if self.transfer == "APIC":
            return "apic"
        a = self.alpha
        return "flip" if a == 1.0 else "pic" if a == 0.0 else "blend"

    def __post_init__(self):
        object.__setattr__(self, "scheme", get_scheme(self.scheme).name)
        get_precision(self.precision)
        if self.device is not None and not isinstance(self.device, str):
            raise TypeError(f"SolverConfig.device must be a device name such as 'cpu' or 'cuda:0', or None; "
                            f"got {self.device!r}")
        for flag in ("energy", "update_volume", "cuda_graph", "adaptive_dt", "fuse", "particle_error"):
            if not isinstance(getattr(self, flag), (bool, np.bool_)):
                raise TypeError(f"SolverConfig.{flag} must be True or False, got {getattr(self, flag)!r}")
        if self.packed_grid is not None and not isinstance(self.packed_grid, (bool, np.bool_)):
            raise TypeError(f"SolverConfig.packed_grid must be True, False or None (the device's default), "
                            f"got {self.packed_grid!r}")
        if self.dt is not None:
            checks.real(self.dt, "SolverConfig.dt")
            if not (math.isfinite(self.dt) and self.dt > 0):
                raise ValueError(f"SolverConfig.dt must be a positive time step or None, got {self.dt!r}")
        checks.real(self.cfl, "SolverConfig.cfl")
        if not (0 < self.cfl <= 1):
            raise ValueError(f"SolverConfig.cfl must lie in (0, 1], got {self.cfl!r}")
        g = checks.real_array(self.gravity, "SolverConfig.gravity", finite_only=False) \
            if not isinstance(self.gravity, (str, bytes)) else checks.vec3(self.gravity, "SolverConfig.gravity")
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ValueError(f"SolverConfig.gravity must be three finite numbers, got {self.gravity!r}")
        object.__setattr__(self, "gravity", tuple(g.tolist()))
        checks.real(self.mass_tolerance, "SolverConfig.mass_tolerance")
        if not (0 <= self.mass_tolerance < 1):
            raise ValueError(f"SolverConfig.mass_tolerance must lie in [0, 1), got {self.mass_tolerance!r}")
        if self.ledger_buckets is not None:
            checks.integer(self.ledger_buckets, "SolverConfig.ledger_buckets", 1)
        checks.integer(self.ledger_chunk, "SolverConfig.ledger_chunk", 1)
        checks.integer(self.check_interval, "SolverConfig.check_interval", 1)
        if self.sort_interval is not None:
            checks.integer(self.sort_interval, "SolverConfig.sort_interval (or None)", 0)
        if self.adaptive_dt and self.dt is not None:
            raise ValueError("SolverConfig: give either a fixed dt or adaptive_dt=True (with dt=None), not both")
        if not isinstance(self.shape_function, str) or self.shape_function.lower() not in SHAPE_FUNCTIONS:
            raise ValueError(f"unknown shape function {self.shape_function!r} (SolverConfig.shape_function): "
                             f"choose one of {list(SHAPE_FUNCTIONS)}")
        object.__setattr__(self, "shape_function", self.shape_function.lower())
        transfer = self.transfer.upper() if isinstance(self.transfer, str) else self.transfer
        if transfer not in ("FLIP", "PIC", "APIC"):
            raise ValueError(f"unknown transfer {self.transfer!r} (SolverConfig.transfer): choose 'FLIP', 'PIC' or 'APIC'")
        object.__setattr__(self, "transfer", transfer)
        if self.flip_fraction is not None:
            if transfer != "FLIP":
                raise ValueError(f"SolverConfig.flip_fraction blends FLIP with PIC and needs transfer='FLIP', "
                                 f"got transfer={transfer!r}")
            a = float(self.flip_fraction)
            if not (math.isfinite(a) and 0.0 <= a <= 1.0):
                raise ValueError(f"SolverConfig.flip_fraction must lie in [0, 1] (1: FLIP, 0: PIC), got {self.flip_fraction!r}")
        if self.out_of_grid not in ("error", "remove"):
            raise ValueError(f"SolverConfig.out_of_grid must be 'error' or 'remove', got {self.out_of_grid!r}")
        if self.strain_increment_limit is not None:
            checks.positive(self.strain_increment_limit, "SolverConfig.strain_increment_limit (or None)")
        if self.particle_error and not (self.energy and self.transfer == "FLIP" and self.flip_fraction is None):
            raise ValueError("SolverConfig.particle_error needs the energy ledger (energy=True) and the pure FLIP "
                             f"transfer; got energy={self.energy}, transfer={self.transfer!r}, "
                             f"flip_fraction={self.flip_fraction!r}")
        if self.scatter is not None and self.scatter not in ("atomic", "block", "warp"):
            raise ValueError(f"SolverConfig.scatter must be 'atomic', 'block', 'warp' or None, got {self.scatter!r}")
        checks.integer(self.block_dim, "SolverConfig.block_dim", 32)
        if self.packed_grid and get_precision(self.precision).name != "float32":
            raise ValueError(f"SolverConfig.packed_grid packs float32 node sums; with precision={self.precision!r} "
                             f"set packed_grid=False")
        if self.block_dim > 1024:
            raise ValueError(f"SolverConfig.block_dim must lie in [32, 1024] (threads per block), got {self.block_dim!r}")
        if self.last_good is not None:
            if not isinstance(self.last_good, (str, os.PathLike)):
                raise TypeError(f"SolverConfig.last_good must be a file path or None, got {self.last_good!r}")
            object.__setattr__(self, "last_good", os.fspath(self.last_good))


def _resolve_device(name):
    """The Warp device for ``SolverConfig.device``, with a clear error for absent ones."""
    wp.init()
    present = [str(d) for d in wp.get_devices()]
    if name is None:
        return wp.get_device(default_device())
    if name not in present and not (name == "cuda" and wp.is_cuda_available()):
        hint = " (no CUDA device is present on this machine)" if name.startswith("cuda") else ""
        raise ValueError(f"SolverConfig.device {name!r} is not available{hint}: devices present are "
                         f"{', '.join(repr(d) for d in present)}; None picks CUDA when present, else the CPU")
    return wp.get_device(name)


class Simulation:
    """A compiled scene and its state.

    Args:
        grid: the background :class:`~warpmpm.grid.Grid` with its boundary conditions.
        bodies: the :class:`~warpmpm.particles.Body` objects (at least one).
        config: a :class:`SolverConfig`.

    Attributes:
        dt: the current time step (time). ``critical_dt``: Δx / (c_max + |v|_max) at the start.
        steps: steps taken so far; ``time``: simulated time (read from the device).
        ledger: the :class:`~warpmpm.energy.EnergyLedger` (None when ``config.energy`` is off).
    """

    def __init__(self, grid: Grid, bodies: Sequence[Body], config: SolverConfig = SolverConfig()):
        if not isinstance(grid, Grid):
            raise TypeError(f"Simulation: grid must be a warpmpm.Grid, got {type(grid).__name__}")
        if not isinstance(config, SolverConfig):
            raise TypeError(f"Simulation: config must be a warpmpm.SolverConfig, got {type(config).__name__}")
        if isinstance(bodies, Body):
            bodies = [bodies]
        bodies = list(bodies)
        if not bodies:
            raise ValueError("a simulation needs at least one Body")
        for i, b in enumerate(bodies):
            if not isinstance(b, Body):
                raise TypeError(f"Simulation: bodies[{i}] must be a warpmpm.Body, got {type(b).__name__} ({b!r:.60})")
        self.grid, self.bodies, self.config = grid, bodies, config
        self.scheme = get_scheme(config.scheme)
        self.device = _resolve_device(config.device)
        P = self.precision = get_precision(config.precision)

        samples = [b.sample(grid.cell_size, grid.origin) for b in bodies]
        self._check_inside(samples)
        self.shape = get_shape_function(config.shape_function, P, self._gimp_half_width(samples))
        self._pad = self.shape.pad
        self._folds = self._fold_masks()
        if any(grid.periodic) and self._pad:
            raise ValueError(f"periodic faces work with shape_function='linear' for now (the "
                             f"{config.shape_function!r} stencil reaches beyond the faces): use shape_function='linear'")
        c_max = max(b.material.wave_speed(b.density) for b in bodies)
        v_max = max(float(np.max(np.linalg.norm(s["v"], axis=1))) for s in samples)
        self.critical_dt = grid.cell_size / (c_max + v_max)
        self.wave_speed = c_max
        if config.dt is None:
            dt0 = config.cfl * self.critical_dt
        else:
            if config.dt > self.critical_dt:
                raise ValueError(
                    f"time step dt={config.dt:g} exceeds the stable limit {self.critical_dt:g} "
                    f"(= Δx / (c + |v|) = {grid.cell_size:g} / ({c_max:g} + {v_max:g})): "
                    f"lower dt, or set dt=None to use cfl × the limit (adaptive_dt=True to adapt it every step)"
                )
            dt0 = float(config.dt)

        dev = self.device
        self.state = ParticleState(bodies, samples, P, dev)
        self._mass0 = self.state.mass.numpy().copy()  # initial masses, original order (checkpoint fit check)
        self._materials = [b.material.kernel(P) for b in bodies]
        # grid arrays with the shape function's ghost layers (origin of the padded array below)
        nodes = tuple(n + 2 * self._pad for n in grid.nodes)
        n_nodes = int(np.prod(nodes, dtype=np.int64))
        if n_nodes >= 2**31:  # the particle kernels' flat node index is 32-bit
            raise ValueError(f"the grid has {n_nodes:,} nodes (with ghost layers), more than "
                             f"the 2^31 - 1 a 32-bit node index reaches: use fewer cells (Grid.cells) or larger ones")
        # Warp keeps an array's byte strides in 32 bits: a grid's outer stride (a y-z plane of
        # nodes: 12 B a node for a vec3 array, 32 B packed) must stay below 2^31
        plane = int(nodes[1]) * int(nodes[2])
        if plane * 12 >= 2**31:
            raise ValueError(f"a y-z plane of the grid has {plane:,} nodes (with ghost layers); Warp's 32-bit array "
                             f"strides reach {2**31 // 12:,}: use fewer cells along y and z (Grid.cells)")
        self._nodes = nodes
        interval = config.sort_interval
        if interval is None:
            interval = 20 if dev.is_cuda else 0
        self._sort_interval = int(interval)
        # the default scatter: warp-summed where it pays (CUDA, particles sorted), else atomic
        # warp-summed on an H100: 7.0e9 particle-updates/s against the block's 3.4e9 (2^23, sorted)
        self._scatter = config.scatter or ("warp" if dev.is_cuda and self._sort_interval > 0 else "atomic")
        self._block_region = None
        if self._scatter == "block":
            # particles per cell from the mean particle volume (a block's span of cells)
            vol = np.concatenate([smp["volume"] for smp in samples])
            ppc = max(1, int(round(grid.cell_size**3 / float(np.mean(vol)))))
            # at most 40 KB of shared memory a block (48 KB is the default limit per block on CUDA)
            per_node = 7 * np.dtype(P.numpy).itemsize
            try:
                self._block_region = K.BlockRegion.for_block(config.block_dim, self.shape.stencil, ppc, nodes,
                                                             max_nodes=K.SHARED_SUM_BYTES // per_node)
            except ValueError:
                if config.scatter == "block":
                    raise
                self._scatter = "atomic"  # the default: fall back where the region does not fit
        # packed: a node's 32 bytes [momentum, mass | force, unused], two vec4s side by side, so
        # that a scatter adds each vec4 with one reduction and a gather reads v⁰ and v¹ of a node
        # from one 32-byte sector (the views below)
        packed = config.packed_grid
        packed_fits = plane * 32 < 2**31  # Warp's 32-bit strides, as above
        if packed is None:  # the default: float32 wherever it fits (measured to pay on the CPU and CUDA)
            packed = P.name == "float32" and packed_fits
        elif packed and not packed_fits:
            raise ValueError(f"packed_grid=True: a y-z plane of {plane:,} nodes takes more than "
                             f"Warp's 32-bit array strides reach at 32 B a node ({2**31 // 32:,} nodes): set "
                             f"packed_grid=False or use fewer cells along y and z")
        self._grid_packed = wp.zeros((*nodes, 2), dtype=wp.vec4, device=dev) if packed else None
        if self._grid_packed is None:
            self._grid_m = wp.zeros(nodes, dtype=P.scalar, device=dev)
            self._grid_v0 = wp.zeros(nodes, dtype=P.vec3, device=dev)  # momentum, then v⁰
            self._grid_v1 = wp.zeros(nodes, dtype=P.vec3, device=dev)  # force, then v¹
        else:
            self._grid_m, self._grid_v0, self._grid_v1 = self._packed_grid_views(nodes, self._grid_packed.strides[:3])
        self._grid_vt = wp.zeros(nodes, dtype=P.vec3, device=dev) if self.scheme.needs_remap else None
        self._has_bc = grid.has_constraints
        if self._has_bc:
            mask, vel = node_constraints(grid)
            if self._pad:
                # ghost layers repeat the constraints of the face planes they lie in
                k = self._pad
                mask = np.pad(mask, k, mode="edge")
                vel = np.pad(vel, ((k, k), (k, k), (k, k), (0, 0)), mode="edge")
            self._bc_mask = wp.array(mask, dtype=wp.int32, device=dev)
            self._bc_vel = wp.array(vel, dtype=P.vec3, device=dev)
        else:
            self._bc_mask = self._bc_vel = None
        big = 2**31 - 1
        status0 = [0] * K.STATUS_SIZE
        for slot in (K.STATUS_FIRST_OUT, K.STATUS_FIRST_NONFINITE, K.STATUS_NONFINITE_STEP,
                     K.STATUS_FIRST_RUNAWAY, K.STATUS_RUNAWAY_STEP):
            status0[slot] = big
        self._status = wp.array(status0, dtype=wp.int32, device=dev)
        self._dt_arr = wp.array([dt0], dtype=P.scalar, device=dev)
        self._dt0 = dt0
        self._vmax = wp.zeros(1, dtype=P.scalar, device=dev) if config.adaptive_dt else None
        self._step_dev = wp.zeros(1, dtype=wp.int32, device=dev)
        self._time_dev = wp.zeros(1, dtype=wp.float64, device=dev)
        self._removing = config.out_of_grid == "remove"
        # per-particle energies (float64): Σ ΔSE_p, for removals; with particle_error also the
        # gather's share of each particle's error, in a second half (see _g2p_point_func)
        n_energy = self.state.n * (2 if config.particle_error else 1)
        self._energy_p = (wp.zeros(n_energy, dtype=wp.float64, device=dev)
                          if (self._removing or config.particle_error) and config.energy else None)
        # APIC's affine matrices B_p (velocity × length), from the initial velocity gradient
        self._affine = self._initial_affine(samples) if config.transfer == "APIC" else None

        self.ledger = None
        self._ledger_rows = self._ledger_row = self._ledger_totals = self._ledger_buckets = None
        if config.energy:
            buckets = config.ledger_buckets or (256 if dev.is_cuda else 1)
            self._ledger_buckets = wp.zeros((int(buckets), N_COLUMNS), dtype=wp.float64, device=dev)
            self._ledger_rows = wp.zeros((int(config.ledger_chunk), N_COLUMNS), dtype=wp.float64, device=dev)
            self._ledger_row = wp.zeros(1, dtype=wp.int32, device=dev)
            self._ledger_totals = wp.zeros(N_COLUMNS, dtype=wp.float64, device=dev)
            m = self.state.mass.numpy().astype(np.float64)
            v = self.state.v.numpy().astype(np.float64)
            e0 = 0.5 * float(np.sum(m[:, None] * v * v))
            if self._affine is not None:  # + ½m tr(C D Cᵀ) = ½m B:C, the affine field's kinetic energy
                e0 += 0.5 * float(np.sum(m * np.einsum("pij,pij->p", self._affine.numpy().astype(np.float64),
                                                       self._initial_gradient)))
            self.ledger = EnergyLedger(self.scheme.name, e0, config.transfer, config.alpha)
        self._pending = 0  # ledger rows on the device not yet read back

        self._sorter = (ParticleSorter(self.state, grid, [a for a in (*self._energy_halves(), self._affine)
                                                          if a is not None])
                        if self._sort_interval > 0 else None)
        self._since_sort = 0
        if config.scatter == "block":
            self._warn_block_scatter(dev)

        self.steps = 0
        self._graph = None
        self._use_graph = config.cuda_graph and dev.is_cuda
        self._programs = [self._build_program(0), self._build_program(1)]
        self._last_good_path, self._last_good_step = None, None
        try:
            self._save_last_good()  # also proves the path writable before any step runs
        except OSError as e:
            raise ValueError(f"SolverConfig.last_good {config.last_good!r} cannot be written ({e}): "
                             f"give a path in a writable folder") from None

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

    def _initial_affine(self, samples):
        """APIC's B⁰_p = C_p D_p with C_p = ∇v(x_p) the initial velocity gradient (central
        differences of a body's velocity function, step 1e-4 Δx; zero for a uniform velocity),
        so each particle starts with the affine part of the initial motion."""
        P, dev = self.precision, self.device
        grads = []
        h = 1e-4 * self.grid.cell_size
        for body, smp in zip(self.bodies, samples):
            g = np.zeros((len(smp["x"]), 3, 3))
            if callable(body.velocity):
                for j in range(3):
                    e = np.zeros(3)
                    e[j] = h
                    g[:, :, j] = (np.asarray(body.velocity(smp["x"] + e), float)
                                  - np.asarray(body.velocity(smp["x"] - e), float)) / (2 * h)
            grads.append(g)
        grad = np.concatenate(grads)
        if not np.all(np.isfinite(grad)):
            raise ValueError("APIC: the initial velocity field has a non-finite gradient at some particle")
        self._initial_gradient = grad
        aff = wp.array(grad, dtype=P.mat33, device=dev)
        pad = self._pad
        origin = P.vec3(*(np.asarray(self.grid.origin) - pad * self.grid.cell_size))
        wp.launch(K.make_affine_from_gradient(P, self.shape), self.state.n,
                  [self.state.positions, origin, P.scalar(1.0 / self.grid.cell_size), aff], device=dev)
        return aff

    def _gimp_half_width(self, samples):
        """uGIMP's particle half-width l_p = ½ V_p^(1/3) / Δx (cells) from the initial volumes;
        None for the other shape functions."""
        if self.config.shape_function != "ugimp":
            return None
        vol = np.concatenate([s["volume"] for s in samples])
        lo, hi = float(np.min(vol)), float(np.max(vol))
        if hi > lo * (1 + 1e-9):
            raise ValueError(
                f"shape function 'ugimp' (uniform GIMP) gives every particle the same domain, but the "
                f"particle volumes range from {lo:g} to {hi:g}: give all bodies the same ppc (and Points one "
                f"volume), or use shape_function='quadratic'"
            )
        lp = 0.5 * hi ** (1.0 / 3.0) / self.grid.cell_size
        if lp > 0.5:
            raise ValueError(f"shape function 'ugimp': particles of {hi:g} volume are larger than a cell "
                             f"(half-width {lp:g} cells > 1/2): use ppc >= 1 or smaller particles")
        return lp

    def _warn_block_scatter(self, dev):
        """A block-summed scatter that cannot pay: say so once, at set-up (results are right either way)."""
        if not dev.is_cuda and not wp.config.enable_cpu_blocks:
            warnings.warn("SolverConfig(scatter='block') on the CPU: a CPU block is one thread (unless "
                          "warp.config.enable_cpu_blocks is set), so nothing is summed across particles and the "
                          "scatter only does extra work (5-7x slower than scatter='atomic' in "
                          "benchmarks/throughput.py); use scatter='atomic' (the default) on the CPU",
                          PerformanceWarning, stacklevel=3)
        elif self._sort_interval == 0:
            warnings.warn("SolverConfig(scatter='block') with sort_interval=0: unsorted, a block's particles lie "
                          "all over the grid, so most contributions miss the block's box and go to global memory "
                          "anyway; sort the particles (sort_interval=20 is CUDA's default) or use scatter='atomic'",
                          PerformanceWarning, stacklevel=3)

    def _fold_masks(self):
        """Per axis (lower, upper) fold mask of the ghost layer: −1 for a free face (ghost nodes
        are ordinary nodes), else the constrained velocity components (bits 1, 2, 4)."""
        if self._pad == 0:
            return None
        folds = []
        for axis, name in enumerate("xyz"):
            pair = []
            for side in "-+":
                bc = self.grid.boundaries.get(name + side)
                if bc is None or bc.kind == "free":
                    pair.append(-1)
                    continue
                if np.any(np.asarray(bc.velocity, dtype=float) != 0.0):
                    raise ValueError(
                        f"face {name + side!r} prescribes a non-zero velocity, which the shape function "
                        f"{self.config.shape_function!r} cannot mirror across the face: use shape_function='linear' "
                        f"for moving boundaries"
                    )
                pair.append(7 if bc.kind == "fixed" else 1 << axis)
            folds.append(tuple(pair))
        return tuple(folds)

    def _build_program(self, parity: int):
        """Every launch of one step reading positions from buffer ``parity``, in order."""
        P, cfg, st = self.precision, self.config, self.state
        dev = self.device
        x0, x1 = st.x[parity], st.x[1 - parity]
        pad = self._pad
        origin = P.vec3(*(np.asarray(self.grid.origin) - pad * self.grid.cell_size))  # of the padded arrays
        inv_dx = P.scalar(1.0 / self.grid.cell_size)
        dt = self._dt_arr
        m_tiny = P.scalar(cfg.mass_tolerance * float(np.mean(st.mass.numpy())))
        gravity = P.vec3(*cfg.gravity)
        ledger_on = cfg.energy
        lrows, lrow = self._ledger_buckets, self._ledger_row  # kernels accumulate into buckets
        nodes = self._nodes
        nodes_i = wp.vec3i(*nodes)

        def flat(a):
            # particle kernels index the grid flat (kernels.node_index): a view, no copy
            return None if a is None else a.flatten()

        if self._grid_packed is None:
            grid_m, grid_v0, grid_v1 = (flat(a) for a in (self._grid_m, self._grid_v0, self._grid_v1))
        else:  # strided views do not flatten: flat views of the packed storage
            grid_m, grid_v0, grid_v1 = self._packed_grid_views((int(np.prod(nodes)),), (32,))
        grid_vt = flat(self._grid_vt)
        fields = {"v0": grid_v0, "v1": grid_v1, "vt": grid_vt}
        track_energy = self._energy_p is not None
        transfer, alpha = cfg.transfer_kind, P.scalar(cfg.alpha)
        apic = self._affine is not None
        prog = []

        kernels = []

        def launch(kernel, dim, inputs):
            kernels.append(kernel)
            prog.append(wp.launch(kernel, dim=dim, inputs=inputs, device=dev, record_cmd=True).launch)

        fold_axes = [(a, lo, hi) for a, (lo, hi) in enumerate(self._folds or ()) if lo >= 0 or hi >= 0]

        def scatter(with_mass, with_force, inputs):
            # particle-to-grid scatter (Eqs. 4, 5 and, fused, 9): atomic per particle, warp- or
            # block-summed (a Warp tile); in the plain stencil order. make_p2g's native block array
            # (3.79e9 on an H100 against the tile's 3.44e9) stays a benchmark option: the warp-summed
            # default is 2x both; the rotated order is not yet timed on a GPU
            packed = self._grid_packed is not None and with_mass  # MUSL's re-mapped momentum is not packed
            if self._block_region is None:
                launch(K.make_p2g(P, self.shape, with_mass, with_force, apic, warp_sum=self._scatter == "warp",
                                  packed=packed), st.n, inputs)
                return
            kernel = K.make_p2g(P, self.shape, with_mass, with_force, apic, self._block_region, packed=packed)
            bd = cfg.block_dim
            kernels.append(kernel)
            prog.append(wp.launch(kernel, dim=-(-st.n // bd) * bd, inputs=inputs, device=dev, block_dim=bd,
                                  record_cmd=True).launch)

        def fold(grid_m, grid_a, grid_b=None):
            # the ghost layers of constrained faces onto the grid, axis by axis (method of images)
            for a, lo, hi in fold_axes:
                launch(K.make_fold(P, grid_m is not None, grid_b is not None), nodes,
                       [a, nodes[a], lo, hi, grid_m, grid_a, grid_b])
            periodic_fold(grid_m, grid_a, grid_b)

        def unfold(grid_v):
            for a, lo, hi in fold_axes:
                launch(K.make_unfold(P), nodes, [a, nodes[a], lo, hi, grid_v])
            for a in periodic_axes:
                launch(K.make_periodic_unfold(P), face(a), [a, nodes[a], grid_v])

        # periodic axes (linear hat only): the upper face's nodes are images of the lower face's
        periodic_axes = [a for a in range(3) if self.grid.periodic[a]]

        def face(a):
            return tuple(1 if b == a else nodes[b] for b in range(3))

        def periodic_fold(grid_m, grid_a, grid_b=None):
            for a in periodic_axes:
                launch(K.make_periodic_fold(P, grid_m is not None, grid_b is not None), face(a),
                       [a, nodes[a], grid_m, grid_a, grid_b])

        def wrap(x):
            if periodic_axes:
                lower = P.vec3(*self.grid.lower)
                launch(K.make_wrap_positions(P, tuple(self.grid.periodic)), st.n,
                       [x, lower, P.vec3(*(self.grid.upper - self.grid.lower)), inv_dx, P.vec3(*self.grid.cells)])

        stages = list(self.scheme.stages)
        kinds = [stg.kind for stg in stages]
        i_force = self.scheme.force_index()
        # fusion plan: force into p2g when no stress update lies between them; g2p with a
        # directly following stress(v1)
        fuse_force = False
        if cfg.fuse and "force" in kinds:
            i_p2g = kinds.index("p2g")
            fuse_force = i_p2g < i_force and "stress" not in kinds[i_p2g:i_force]
        skip = set()
        for i, stage in enumerate(stages):
            if i in skip:
                continue
            lform = E.LFORM_EARLY if i < i_force else E.LFORM_LATE
            if stage.kind == "p2g":
                if self._grid_packed is None:
                    prog += [self._grid_m.zero_, self._grid_v0.zero_, self._grid_v1.zero_]
                else:
                    prog.append(self._grid_packed.zero_)
                scatter(True, fuse_force, [x0, st.v, st.mass, st.stress, st.volume, self._affine, st.n, origin, inv_dx,
                                           nodes_i, grid_m, grid_v0, grid_v1, self._status])
                fold(self._grid_m, self._grid_v0, self._grid_v1 if fuse_force else None)
            elif stage.kind == "grid_velocity":
                launch(K.make_grid_velocity(P, self._has_bc, ledger_on), nodes,
                       [self._grid_m, self._grid_v0, m_tiny, self._bc_mask, self._bc_vel, lrows])
                unfold(self._grid_v0)
            elif stage.kind == "stress":
                for mk, q, (start, count) in zip(self._materials, st.internal, st.ranges):
                    kern = K.make_stress_update(P, self.shape, mk.update, mk.params._cls, cfg.update_volume, ledger_on,
                                                track_energy, cfg.strain_increment_limit)
                    launch(kern, count, [start, x0, fields[stage.field], origin, inv_dx, nodes_i, dt,
                                         P.scalar(stage.fraction),
                                         st.stress, st.volume, q, mk.params, self._energy_p, self._step_dev,
                                         lrows, lform, self._status])
            elif stage.kind == "force":
                if not fuse_force:
                    launch(K.make_p2g_force(P, self.shape), st.n,
                           [x0, st.stress, st.volume, origin, inv_dx, nodes_i, grid_v1])
                    fold(None, self._grid_v1)
            elif stage.kind == "grid_update":
                launch(K.make_grid_update(P, self._has_bc, ledger_on), nodes,
                       [self._grid_m, self._grid_v0, self._grid_v1, dt, gravity, m_tiny, self._bc_mask, lrows, lrow])
                unfold(self._grid_v1)
            elif stage.kind == "g2p":
                nxt = stages[i + 1] if i + 1 < len(stages) else None
                if cfg.fuse and nxt is not None and nxt.kind == "stress" and nxt.field == "v1":
                    skip.add(i + 1)
                    for mk, q, (start, count) in zip(self._materials, st.internal, st.ranges):
                        kern = K.make_g2p_stress(P, self.shape, mk.update, mk.params._cls, cfg.update_volume, ledger_on,
                                                 cfg.adaptive_dt, self._removing, transfer,
                                                 cfg.strain_increment_limit, cfg.particle_error, tuple(self.grid.periodic))
                        launch(kern, count, [start, x0, x1, st.v, self._affine, grid_v0, grid_v1, origin,
                                             inv_dx, nodes_i, dt, alpha, P.scalar(nxt.fraction), st.mass, st.stress, st.volume,
                                             q, mk.params, self._vmax, self._energy_p, self._step_dev, lrows,
                                             E.LFORM_EARLY if i + 1 < i_force else E.LFORM_LATE, self._status])
                else:
                    launch(K.make_g2p(P, self.shape, ledger_on, cfg.adaptive_dt, self._removing, transfer,
                                      cfg.particle_error, tuple(self.grid.periodic)), st.n,
                           [x0, x1, st.v, self._affine, grid_v0, grid_v1, origin, inv_dx, nodes_i, dt, alpha,
                            st.mass, st.stress, st.volume, self._vmax, self._energy_p, self._step_dev,
                            lrows, self._status])
                wrap(x1)
            elif stage.kind == "remap":
                prog.append(self._grid_vt.zero_)
                scatter(False, False, [x0, st.v, st.mass, None, None, self._affine, st.n, origin, inv_dx, nodes_i,
                                       grid_m, grid_vt, None, self._status])
                fold(None, self._grid_vt)
                launch(K.make_grid_velocity(P, self._has_bc), nodes,
                       [self._grid_m, self._grid_vt, m_tiny, self._bc_mask, self._bc_vel, None])
                unfold(self._grid_vt)
                if ledger_on:
                    launch(K.make_ledger_remap(P), nodes,
                           [self._grid_m, self._grid_v0, self._grid_v1, self._grid_vt, dt, gravity, lrows, lrow])
            else:  # pragma: no cover - Stage validates its kind
                raise ValueError(f"unknown stage {stage.kind!r}")
        if ledger_on:
            launch(K.make_ledger_reduce(), N_COLUMNS, [self._ledger_buckets, self._ledger_rows, lrow])
        launch(K.make_clock(P, ledger_on, cfg.adaptive_dt), 1,
               [self._dt_arr, self._vmax, P.scalar(cfg.cfl * self.grid.cell_size), P.scalar(self.wave_speed),
                self._step_dev, self._time_dev, self._ledger_rows, lrow, self._ledger_totals])
        self.kernels = kernels  # the kernels one step launches, in order (for inspection)
        return prog

    # -- running --------------------------------------------------------------------------

    @property
    def time(self) -> float:
        """Simulated time (time units), read from the device."""
        return float(self._time_dev.numpy()[0])

    @property
    def dt(self) -> float:
        """The current time step (time units); fixed unless ``adaptive_dt``."""
        if self._vmax is None:
            return self._dt0
        return float(self._dt_arr.numpy()[0])

    @property
    def removed(self) -> int:
        """Number of particles removed on leaving the grid (``out_of_grid="remove"``)."""
        return int(self._status.numpy()[K.STATUS_REMOVED])

    def _step_eager(self):
        for call in self._programs[self.state.parity]:
            call()
        self.state.parity ^= 1

    def _advance(self, n: int):
        """Advance n steps, sorting the particles every ``sort_interval`` steps."""
        while n > 0:
            k = n
            if self._sorter is not None:
                k = min(n, self._sort_interval - self._since_sort)
            self._advance_unsorted(k)
            n -= k
            if self._sorter is not None:
                self._since_sort += k
                if self._since_sort >= self._sort_interval:
                    self._sorter.sort(self.state.parity)
                    self._since_sort = 0

    def _advance_unsorted(self, n: int):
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
        steps and at the end; every ``check_interval`` steps (and at the end) the device
        status is read, and the run stops with :class:`SimulationError` when particles left
        the grid (policy ``"error"``) or a position, velocity or stress became non-finite."""
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise ValueError(f"steps must be an integer >= 0, got {steps!r}")
        steps = int(steps)
        chunk = int(self.config.ledger_chunk)
        interval = int(self.config.check_interval)
        while steps > 0:
            k = min(steps, interval)
            if self.ledger is not None:
                k = min(k, chunk - self._pending)
            self._advance(k)
            steps -= k
            self._pending += k
            if self.ledger is not None and self._pending == chunk:
                self._flush()
            self._check_status()
            self._save_last_good()
        self._flush()
        return self

    def _save_last_good(self):
        if self.config.last_good is None:
            return
        from .checkpoint import save_checkpoint  # checkpoint.py builds on this module

        self._last_good_path = save_checkpoint(self, self.config.last_good)
        self._last_good_step = self.steps

    def _last_good_hint(self) -> str:
        if self.config.last_good is None:
            return " (set SolverConfig.last_good to keep the last good state on disk)"
        return f"; the last good state, at step {self._last_good_step}, is in {self._last_good_path}"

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
        if s[K.STATUS_NONFINITE] or s[K.STATUS_RUNAWAY] or s[K.STATUS_OUT_OF_GRID]:
            self._flush()  # keep the ledger rows up to the stop: they show what went wrong
        if s[K.STATUS_NONFINITE] > 0:
            i = self._original_index(int(s[K.STATUS_FIRST_NONFINITE]))
            raise SimulationError(
                f"non-finite position, velocity or stress at step {int(s[K.STATUS_NONFINITE_STEP]) + 1} "
                f"(checked by step {self.steps}; {int(s[K.STATUS_NONFINITE])} particle-updates), first particle {i}: "
                f"the run went unstable — lower dt, or try scheme 'MUSL' (USL is unstable where nodes of tiny mass appear)"
                + self._last_good_hint()
            )
        if s[K.STATUS_RUNAWAY] > 0:
            i = self._original_index(int(s[K.STATUS_FIRST_RUNAWAY]))
            limit = self.config.strain_increment_limit
            raise SimulationError(
                f"runaway at step {int(s[K.STATUS_RUNAWAY_STEP]) + 1} (checked by step {self.steps}): particle {i} took a "
                f"strain increment above {limit:g} in one step, or its volume ratio fell to ≤ 0 "
                f"({int(s[K.STATUS_RUNAWAY])} such updates) — the run has gone unstable: lower dt, or try scheme "
                f"'MUSL' (USL is unstable where nodes of tiny mass appear); "
                f"SolverConfig.strain_increment_limit sets the guard" + self._last_good_hint()
            )
        if s[K.STATUS_OUT_OF_GRID] > 0:
            i = int(s[K.STATUS_FIRST_OUT])
            x = self.state.positions.numpy()[i]
            speed = float(np.linalg.norm(self.state.v.numpy()[i]))
            i = self._original_index(i)
            n_out = int(np.sum(~self._inside(self.state.positions.numpy())))
            hint = (f"enlarge Grid.cells, or use SolverConfig(out_of_grid='remove') to remove such particles")
            if speed > self.wave_speed:
                hint = (f"its speed {speed:.3g} exceeds the wave speed {self.wave_speed:.3g}, so the run has most "
                        f"likely gone unstable: lower dt, or try scheme 'MUSL'")
            raise SimulationError(
                f"{n_out} particle(s) left the grid by step {self.steps}: first particle {i} at {x.tolist()}; "
                f"the grid spans [{self.grid.lower.tolist()}, {self.grid.upper.tolist()}) — {hint}"
                + self._last_good_hint()
            )

    def _inside(self, x: np.ndarray) -> np.ndarray:
        """Whether each position lies in the grid's domain [lower, upper) (then its whole
        stencil exists, ghost layers included), shape (n,). The kernels' test, on the host."""
        xg = (x - self.grid.lower) / self.grid.cell_size
        return np.all((xg >= 0) & (xg < np.asarray(self.grid.cells)), axis=1)

    # -- reading results -------------------------------------------------------------------

    def particles(self) -> dict[str, np.ndarray]:
        """Particle fields as numpy arrays: ``x`` (n, 3), ``v`` (n, 3), ``mass`` (n,),
        ``volume`` (n,), ``stress`` (n, 3, 3), ``body`` (n,) index of each particle's body, and
        with APIC ``affine`` (n, 3, 3), the matrices B_p = Σ_v S_vp v_v ⊗ (x_v − x_p) (velocity ×
        length; the particle's velocity field is v_p + B_p D_p⁻¹(x − x_p)). Copies: later
        steps do not change them."""
        st = self.state
        body = np.concatenate([np.full(c, i, dtype=np.int32) for i, (_, c) in enumerate(st.ranges)])
        out = {
            "x": st.positions.numpy().copy(),
            "v": st.v.numpy().copy(),
            "mass": st.mass.numpy().copy(),
            "volume": st.volume.numpy().copy(),
            "stress": st.stress.numpy().copy(),
        }
        if self._affine is not None:
            out["affine"] = self._affine.numpy().copy()
        order = self._original_order()
        if order is not None:
            out = {k: a[order] for k, a in out.items()}
        out["body"] = body
        return out

    def _energy_halves(self):
        """The per-particle energy array, as views of n values each (one or two)."""
        e = self._energy_p
        if e is None:
            return []
        n = self.state.n
        if e.shape[0] == n:
            return [e]
        return [wp.array(ptr=e.ptr + k * n * 8, dtype=wp.float64, shape=(n,), device=e.device) for k in (0, 1)]

    def particle_energy_error(self) -> np.ndarray:
        """Each particle's share of the cumulative total energy error (Eq. 17), (n,), float64,
        in the original particle order; the shares sum to ``ledger.terms()["cum_error"][-1]``.
        Needs ``SolverConfig(particle_error=True)``."""
        if not self.config.particle_error:
            raise RuntimeError("per-particle energy errors are off: build the Simulation with "
                               "SolverConfig(energy=True, particle_error=True)")
        e = self._energy_p.numpy().astype(np.float64)
        n = self.state.n
        share = e[:n] + e[n:]
        order = self._original_order()
        return share if order is None else share[order]

    def _original_order(self):
        """Index array putting sorted particles back in their original order (None if unsorted)."""
        if self._sorter is None:
            return None
        return np.argsort(self.state.ids.numpy(), kind="stable")

    def _original_index(self, i: int) -> int:
        return i if self._sorter is None else int(self.state.ids.numpy()[i])

    def internal(self, body: int = 0) -> np.ndarray:
        """Internal variables of body ``body``, shape (n_body, n_internal)."""
        q = self.state.internal[body].numpy().copy()
        order = self._original_order()
        if order is None or q.size == 0:
            return q
        start, count = self.state.ranges[body]
        return q[order[start:start + count] - start]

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
            "dt": np.float64(self._dt0),
            "mass_initial": self._mass0,
            "scheme": np.str_(self.scheme.name),
            "precision": np.str_(self.precision.name),
            "x0": st.x[0].numpy().copy(),
            "x1": st.x[1].numpy().copy(),
            "v": st.v.numpy().copy(),
            "mass": st.mass.numpy().copy(),
            "volume": st.volume.numpy().copy(),
            "stress": st.stress.numpy().copy(),
            "status": self._status.numpy().copy(),
            "dt_now": self._dt_arr.numpy().copy(),
            "step_device": self._step_dev.numpy().copy(),
            "time_device": self._time_dev.numpy().copy(),
            "since_sort": np.int64(self._since_sort),
        }
        if self._sorter is not None:
            d["ids"] = st.ids.numpy().copy()
        if self._energy_p is not None:
            d["energy_p"] = self._energy_p.numpy().copy()
        if self._affine is not None:
            d["affine"] = self._affine.numpy().copy()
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
                  ("dt", float(need("dt")), self._dt0),
                  ("particle count", len(need("v")), st.n)]
        for what, got, want in checks:
            if got != want:
                raise ValueError(f"checkpoint does not fit this scene: {what} is {got!r} there, {want!r} here; "
                                 "rebuild the Simulation with the scene and SolverConfig the checkpoint came from")
        if not np.array_equal(need("mass_initial"), self._mass0):
            raise ValueError("checkpoint does not fit this scene: particle masses differ; "
                             "rebuild the Simulation with the scene the checkpoint came from")
        has_ledger = "ledger_rows" in state
        if has_ledger != (self.ledger is not None):
            raise ValueError(f"checkpoint was written with energy={has_ledger}, this Simulation has "
                             f"energy={self.ledger is not None}: build it with the same SolverConfig.energy")
        arrays = [("x0", st.x[0]), ("x1", st.x[1]), ("v", st.v), ("mass", st.mass), ("volume", st.volume),
                  ("stress", st.stress), ("status", self._status), ("dt_now", self._dt_arr),
                  ("step_device", self._step_dev), ("time_device", self._time_dev)]
        if self._sorter is not None:
            arrays.append(("ids", st.ids))
        if self._energy_p is not None:
            arrays.append(("energy_p", self._energy_p))
        if self._affine is not None:
            arrays.append(("affine", self._affine))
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
        self._since_sort = int(need("since_sort"))
        self._pending = 0
        if has_ledger:
            self._ledger_rows.zero_()
            self._ledger_row.zero_()
            self.ledger = EnergyLedger(self.scheme.name, float(need("ledger_energy_initial")), self.config.transfer,
                                       self.config.alpha)
            self.ledger.append(need("ledger_rows"))
        return self

    def _packed_grid_views(self, shape, strides):
        """(mass, momentum/v⁰, force/v¹) views of the packed grid's storage, of ``shape`` and
        byte ``strides`` (the 3D grid's, or a flat one's (32,)): the nodes' two vec4 halves,
        split by :func:`warpmpm.kernels.packed_views`."""
        st = self._grid_packed
        half0, half1 = (wp.array(ptr=st.ptr + 16 * h, shape=tuple(shape), strides=tuple(strides), dtype=wp.vec4,
                                 device=st.device) for h in (0, 1))
        v0, m = K.packed_views(half0)
        v1, _ = K.packed_views(half1, with_w=False)
        return m, v0, v1

    def device_bytes(self) -> int:
        """Device memory held by particle, grid and ledger arrays (bytes)."""
        grid = [self._grid_packed] if self._grid_packed is not None else [self._grid_m, self._grid_v0, self._grid_v1]
        arrays = grid + [self._grid_vt, self._bc_mask, self._bc_vel,
                  self._ledger_rows, self._ledger_buckets, self._ledger_row, self._ledger_totals, self._status]
        arrays += [self._dt_arr, self._vmax, self._step_dev, self._time_dev, self._energy_p, self._affine]
        extra = self._sorter.bytes() if self._sorter is not None else 0
        return self.state.bytes() + extra + sum(a.capacity for a in arrays if a is not None)
