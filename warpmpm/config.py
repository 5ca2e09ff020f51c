"""How a scene is solved, split by concern.

A :class:`SolverConfig` holds three frozen parts and the device:

* :class:`PhysicsConfig` — what is computed: the scheme, the time step, the precision,
  gravity, the shape function, the transfer and the node-mass guard. Changing any of these
  changes the answer.
* :class:`RunConfig` — what a run records and checks, and its safety: the energy ledger and
  per-particle errors, how often the device status is checked, what happens to particles
  that leave the grid, the runaway guard and the last-good checkpoint. These change what is
  kept and when a run stops, not the state of a run that goes on.
* :class:`PerfConfig` — how fast it is computed: sorting, CUDA graphs, stage fusion, the
  scatter, the packed grid and the ledger's partial sums. Every choice gives the same results
  up to the order of the floating-point additions.

Each part validates itself when it is built; checks that join two parts (a per-particle
error needs both the ledger and the pure FLIP transfer; the packed grid needs float32) run
when the :class:`SolverConfig` is built::

    SolverConfig(physics=PhysicsConfig(scheme="MUSL", cfl=0.3),
                 run=RunConfig(energy=True), device="cpu")

Every field of a part reads through the whole configuration too (``cfg.scheme``,
``cfg.energy``, ``cfg.sort_interval``, ``cfg.alpha``), so code that reads a configuration need
not know where a field lives. The old flat keywords (``SolverConfig(scheme="MUSL", energy=True)``)
still build one, with a :class:`DeprecationWarning` naming the part each keyword now belongs to.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import numbers
import os
import sys
import warnings
from dataclasses import dataclass
from typing import Literal

import numpy as np

from . import checks
from .precision import PrecisionName, get_precision
from .scheduler import get_scheme
from .shape import SHAPE_FUNCTIONS

__all__ = ["PhysicsConfig", "RunConfig", "PerfConfig", "SolverConfig"]

_BOOLS = (bool, np.bool_)


def _plain_numbers(owner) -> None:
    """Store the numbers of ``owner``'s fields as Python's own (numpy scalars, fractions and
    the like are accepted where a number is asked for): the configuration is written to JSON
    in every checkpoint and summary, and must read the same whatever type gave a value."""
    for f in dataclasses.fields(owner):
        value = getattr(owner, f.name)
        if isinstance(value, np.bool_):
            object.__setattr__(owner, f.name, bool(value))
        elif isinstance(value, bool) or type(value) in (int, float):
            continue
        elif isinstance(value, numbers.Integral):
            object.__setattr__(owner, f.name, int(value))
        elif isinstance(value, numbers.Real):
            object.__setattr__(owner, f.name, float(value))


def _flag(owner, name: str) -> None:
    value = getattr(owner, name)
    if not isinstance(value, _BOOLS):
        raise TypeError(f"{type(owner).__name__}.{name} must be True or False, got {value!r}")


@dataclass(frozen=True)
class PhysicsConfig:
    """What is computed: every field here changes the answer.

    Attributes:
        scheme: stress-update order, a registered scheme name (case-insensitive, stored in
            capitals): ``"USF"``, ``"USL"``, ``"MUSL"`` (default), ``"USAVG"`` (half the increment
            before the node update, half after). MUSL is the default because it survives the
            paper's small-mass problem (after Eq. 14): with the linear hat, USL and USAVG run away
            within ~100 steps when particles cross into empty cells (a free block in rigid
            translation), where MUSL and USF carry the motion to round-off; it costs one more
            scatter a step. :class:`~warpmpm.simulation.StabilityWarning` names such scenes.
        dt: fixed time step (time); refused above the stable limit Δt_c = Δx / (c_max + |v|_max)
            (c_max: the largest elastic wave speed of the bodies' materials, |v|_max: the
            largest initial particle speed). None (default): ``cfl`` × Δt_c. The same limit is
            used for every shape function: it is the hat's (lumped mass, ω_max = 2c/Δx); the
            smoother functions' own limits are larger (the quadratic B-spline's ω_max is
            2c/(√3Δx), so its limit is √3 Δx/c; uGIMP's lies between), so Δx/c is a safe bound
            for all.
        cfl: fraction of Δt_c used when ``dt`` is None; in (0, 1] (default 0.5).
        adaptive_dt: recompute Δt = cfl × Δx / (c_max + max|v_p|) on the device after every
            step (no host synchronisation); the Δt of every step is in the ledger (``dt``
            column) and ``Simulation.dt`` is the current one. Requires ``dt=None``
            (default False).
        precision: ``"float32"`` (default) or ``"float64"`` for all particle and grid arrays.
        gravity: uniform body acceleration (length/time²), three finite numbers (default
            zero).
        shape_function: ``"linear"`` (default; hat functions, Eq. 1), ``"ugimp"`` (uniform GIMP,
            its particle half-width fixed at half the initial particle size, which must be the
            same for all particles) or ``"quadratic"`` (quadratic B-spline). The wider two keep a
            layer of ghost nodes outside the grid's faces, folded onto fixed and roller faces by
            the method of images (:mod:`warpmpm.shape`); such a face must prescribe zero velocity.
        transfer: how the gather sets particle velocities: ``"FLIP"`` (default; the paper's
            increments, Eq. 13, blended with PIC by ``flip_fraction``), ``"PIC"``
            (v¹_p = Σ S v¹), or ``"APIC"`` (affine particle-in-cell: each particle also carries
            an affine matrix B_p, allocated only for APIC; angular momentum is conserved).
        flip_fraction: with ``"FLIP"``, the fraction α of the FLIP update,
            v¹_p = α(v⁰_p + Σ S Δv) + (1 − α) Σ S v¹, in [0, 1] (None, the default: 1, pure
            FLIP; 0 is PIC). Must be None with ``"PIC"`` and ``"APIC"``.
        update_volume: update particle volumes with the deformation, V¹ = V⁰ det(I + ∇vΔt)
            (Eq. 30 in the ledger; default True); False holds them fixed (Eq. 31).
        mass_tolerance: nodes lighter than this fraction of the mean particle mass get zero
            velocity and acceleration (the guard of Eq. 6 and Eq. 10 against tiny node mass);
            in [0, 1) (default 1e-10).
    """

    scheme: str = "MUSL"
    dt: float | None = None
    cfl: float = 0.5
    adaptive_dt: bool = False
    precision: PrecisionName = "float32"
    gravity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    shape_function: str = "linear"
    transfer: str = "FLIP"
    flip_fraction: float | None = None
    update_volume: bool = True
    mass_tolerance: float = 1e-10

    @property
    def alpha(self) -> float:
        """The FLIP fraction α of the gather (1 for FLIP, 0 for PIC and APIC)."""
        if self.transfer == "FLIP":
            return 1.0 if self.flip_fraction is None else float(self.flip_fraction)
        return 0.0

    @property
    def transfer_kind(self) -> str:
        """The gather's specialisation (``warpmpm.stages.TRANSFERS``)."""
        if self.transfer == "APIC":
            return "apic"
        a = self.alpha
        return "flip" if a == 1.0 else "pic" if a == 0.0 else "blend"

    def __post_init__(self):
        _plain_numbers(self)
        object.__setattr__(self, "scheme", get_scheme(self.scheme).name)
        object.__setattr__(self, "precision", get_precision(self.precision).name)
        for flag in ("adaptive_dt", "update_volume"):
            _flag(self, flag)
        if self.dt is not None:
            checks.real(self.dt, "PhysicsConfig.dt")
            if not (math.isfinite(self.dt) and self.dt > 0):
                raise ValueError(f"PhysicsConfig.dt must be a positive time step or None, got {self.dt!r}")
        checks.real(self.cfl, "PhysicsConfig.cfl")
        if not (0 < self.cfl <= 1):
            raise ValueError(f"PhysicsConfig.cfl must lie in (0, 1], got {self.cfl!r}")
        if self.adaptive_dt and self.dt is not None:
            raise ValueError("PhysicsConfig: give either a fixed dt or adaptive_dt=True (with dt=None), not both")
        g = checks.real_array(self.gravity, "PhysicsConfig.gravity", finite_only=False) \
            if not isinstance(self.gravity, (str, bytes)) else checks.vec3(self.gravity, "PhysicsConfig.gravity")
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ValueError(f"PhysicsConfig.gravity must be three finite numbers, got {self.gravity!r}")
        object.__setattr__(self, "gravity", tuple(g.tolist()))
        checks.real(self.mass_tolerance, "PhysicsConfig.mass_tolerance")
        if not (0 <= self.mass_tolerance < 1):
            raise ValueError(f"PhysicsConfig.mass_tolerance must lie in [0, 1), got {self.mass_tolerance!r}")
        if not isinstance(self.shape_function, str) or self.shape_function.lower() not in SHAPE_FUNCTIONS:
            raise ValueError(f"unknown shape function {self.shape_function!r} (PhysicsConfig.shape_function): "
                             f"choose one of {list(SHAPE_FUNCTIONS)}")
        object.__setattr__(self, "shape_function", self.shape_function.lower())
        transfer = self.transfer.upper() if isinstance(self.transfer, str) else self.transfer
        if transfer not in ("FLIP", "PIC", "APIC"):
            raise ValueError(f"unknown transfer {self.transfer!r} (PhysicsConfig.transfer): "
                             f"choose 'FLIP', 'PIC' or 'APIC'")
        object.__setattr__(self, "transfer", transfer)
        if self.flip_fraction is not None:
            if transfer != "FLIP":
                raise ValueError(f"PhysicsConfig.flip_fraction blends FLIP with PIC and needs transfer='FLIP', "
                                 f"got transfer={transfer!r}")
            a = checks.real(self.flip_fraction, "PhysicsConfig.flip_fraction")
            if not (math.isfinite(a) and 0.0 <= a <= 1.0):
                raise ValueError(f"PhysicsConfig.flip_fraction must lie in [0, 1] (1: FLIP, 0: PIC), "
                                 f"got {self.flip_fraction!r}")


@dataclass(frozen=True)
class RunConfig:
    """What a run records and checks, and its safety. None of these changes the state of a
    run that goes on; they decide what is kept alongside it and when it stops.

    Attributes:
        energy: keep the energy ledger (:mod:`warpmpm.energy`); off (the default) allocates and
            launches nothing for it.
        particle_error: keep each particle's share of the total energy error (Eq. 17), summed
            over the steps (needs ``energy=True`` and the pure FLIP transfer; default False):
            the interpolation share ½m_p(Σ_v S_vp|Δv_v|² − |Δv_p|²) ≥ 0 of Eq. 24 and the
            algorithm share ½σ:(Δε⁰+Δε¹)V − ΔSE_p of Eq. 35; the shares sum to the ledger's
            ``cum_error``, with contact too (each body's particles take their shares of their
            own field, whose node masses they alone make). Read with
            ``Simulation.particle_energy_error``; 16 bytes per particle.
        ledger_chunk: steps of ledger rows kept on the device between read-backs (an integer
            ≥ 1; default 4096).
        check_interval: steps between device-status checks (particles out of the grid,
            non-finite positions, velocities or stresses): a failure is detected at most this
            many steps after it happens. Each check is one small device-to-host copy (an integer
            ≥ 1; default 1000).
        out_of_grid: what happens when a particle's stencil leaves the grid: ``"error"`` (the
            default) stops the run with ``SimulationError`` naming the count, the first particle
            (with its body's name and material) and its position; ``"remove"`` removes the particle (mass, volume, velocity and
            stress set to zero, position frozen) and books its mass, momentum and energy in the
            ledger's ``removed_*`` columns.
        strain_increment_limit: runaway guard: a particle whose strain increment in one stress
            update exceeds this (Frobenius norm of Δε, dimensionless; default 0.5), or whose
            volume ratio det(I + ∇vΔt) is ≤ 0, stops the run with ``SimulationError`` at the next
            status check — an explicit step this large means the run has gone unstable. None
            turns it off.
        min_volume_ratio: collapse guard: a particle whose volume ratio J = V/V₀ (its volume over
            its reference volume m/ρ₀, dimensionless) falls below this floor in a stress update
            stops the run with ``SimulationError`` at the next status check, naming the particle
            and its J. A compression spread over many steps (a block driven into a fixed face
            faster than about twice its wave speed) takes J to round-off with no single step
            large enough for ``strain_increment_limit``, and the crushed particles then sit in
            a sliver at the face while their velocities say they still move. A floor in the
            open interval (0, 1); default 1e-3 (materials that resist compression, such as
            :class:`~materials.NeoHookean`, stay far above it). None or 0 turns it off; with
            ``PhysicsConfig(update_volume=False)`` volumes never change and it checks nothing.
        last_good: path of a checkpoint file (``.npz``) rewritten with the full state after
            every status check that finds nothing wrong (every ``check_interval`` steps, and at
            the start): when a run stops with ``SimulationError``, its last good state (at most
            ``check_interval`` steps before the failure) is on disk there, ready for
            :func:`warpmpm.checkpoint.load_checkpoint`. Each save copies the state to the host.
            None (the default) keeps nothing on disk. A path-like object is stored as a string.
    """

    energy: bool = False
    particle_error: bool = False
    ledger_chunk: int = 4096
    check_interval: int = 1000
    out_of_grid: Literal["error", "remove"] = "error"
    strain_increment_limit: float | None = 0.5
    min_volume_ratio: float | None = 1e-3
    last_good: str | None = None

    def __post_init__(self):
        _plain_numbers(self)
        for flag in ("energy", "particle_error"):
            _flag(self, flag)
        checks.integer(self.ledger_chunk, "RunConfig.ledger_chunk", 1)
        checks.integer(self.check_interval, "RunConfig.check_interval", 1)
        if not isinstance(self.out_of_grid, str) or self.out_of_grid not in ("error", "remove"):
            raise ValueError(f"RunConfig.out_of_grid must be 'error' or 'remove', got {self.out_of_grid!r}")
        if self.strain_increment_limit is not None:
            checks.positive(self.strain_increment_limit, "RunConfig.strain_increment_limit (or None)")
        if self.min_volume_ratio is not None and not (
                type(self.min_volume_ratio) in (int, float) and self.min_volume_ratio == 0):
            checks.in_open_interval(self.min_volume_ratio, "RunConfig.min_volume_ratio (a volume ratio J = V/V₀; "
                                    "None or 0 turns the guard off)", 0.0, 1.0)
        if self.last_good is not None:
            if not isinstance(self.last_good, (str, os.PathLike)):
                raise TypeError(f"RunConfig.last_good must be a file path or None, got {self.last_good!r}")
            object.__setattr__(self, "last_good", os.fspath(self.last_good))
            if os.path.isdir(self.last_good):
                raise ValueError(f"RunConfig.last_good {self.last_good!r} is a folder: give a file path, e.g. "
                                 f"{os.path.join(self.last_good, 'last_good.npz')!r}")


_BLOCK_REMOVED = ("the block scatter was removed (its thread blocks summed a box of nodes in shared memory); "
                  "use scatter='warp' (the CUDA default when the particles are sorted) or scatter='atomic'")


@dataclass(frozen=True)
class PerfConfig:
    """How fast it is computed. Every choice here gives the same results up to the order of
    the floating-point additions (bit for bit where that order does not change); None picks
    the device's default.

    Attributes:
        sort_interval: steps between sorts of the particles by grid cell, so that the particles
            a scatter or gather handles together touch the same nodes (memory locality, and the
            condition for the warp-summed scatter to find lanes to sum); 0 never sorts; None:
            0 on the CPU, 20 on CUDA.
            Results are read back in the original particle order either way.
        cuda_graph: replay steps as CUDA graphs on CUDA devices, so a step's launches cost one
            submission instead of one each (default True; ignored on the CPU).
        fuse: fuse adjacent stages into one pass where the scheme allows (the force scatter
            into the mass/momentum scatter when no stress update lies between them; the gather
            with a following stress update from v¹), so the particles are read once instead of
            twice. Default True; False runs every stage as its own kernel (for comparison).
        scatter: how the particle-to-grid scatters of mass and momentum (and the force fused
            with them) reach the grid: ``"atomic"``, one global atomic per particle, node and
            component; ``"warp"``, the lanes of a CUDA warp that add to the same node sum by
            warp shuffles first and one of them adds the sum with one atomic
            (``make_p2g(warp_sum=True)``): it pays when the particles are sorted by cell, since
            then the lanes of a warp mostly hold particles of one cell and share their nodes,
            and it turns the many atomics on one node into a few; on the CPU it is the atomic
            scatter. None: ``"warp"`` on CUDA with sorting on (``sort_interval`` > 0), else
            ``"atomic"``.
        packed_grid: float32 only. Keep each node's momentum and mass in one 16-byte vec4 and
            its force in another (:func:`warpmpm.stages.packed_views`), so that a scatter adds a
            node's mass, momentum and force with 2 vector reductions instead of 7 scalar ones
            (sm_90 and later; older GPUs and the CPU add the floats one by one, and still gain
            from a node's sums lying together in memory). Same results to round-off (bit for bit on the CPU); 4
            more bytes a node. The two vec4s of a node lie side by side, so a gather reads v⁰ and
            v¹ from one 32-byte sector. None: on for float32, off for float64 and for a grid
            whose y-z plane of nodes exceeds Warp's 32-bit strides at 32 B a node.
        ledger_buckets: partial sums the ledger's atomics are spread over before each step's
            reduction, so that many threads adding to one ledger entry do not wait on each other
            (an integer ≥ 1; None: 1 on the CPU, 256 on CUDA).
        fuse_steps: USL and MUSL: the last particle pass of each step fused with the next
            step's scatter (:mod:`warpmpm.stages.fused`). USL: the gather and stress update, one
            pass over the particles a step instead of two, for a second set of grid arrays. MUSL:
            the gather with the re-map scatter, and the stress update from ṽ with the next
            scatter, two passes instead of four. Same results (bit for bit on the
            CPU without sorting); a particle leaving the grid is reported a step earlier. Not
            yet with contact, walls, loads, damping, periodic axes, particle removal, boundaries
            that move particles after the gather, or decomposed runs (refused, saying so).
            Default False: it has not been timed against the unfused step on a GPU yet.
        deterministic: results (the particle state and every ledger row) bit for bit the same
            from run to run and across a checkpoint restart on CUDA, where float atomics add in
            no fixed order: every kernel is compiled with Warp's deterministic mode
            (``wp.DeterministicMode.RUN_TO_RUN``: the atomic sums are recorded and reduced in a
            fixed order), on the same GPU model. It takes the atomic scatter, separate grid
            arrays and Warp's own atomic adds for the float64 scatters and the ledger (the
            warp-summed scatter, the packed grid and those adds otherwise go through native CUDA
            code that the mode cannot reorder); asking for the first two with it is refused. On
            the CPU, whose launches add in order anyway, the same lowering runs without Warp's
            mode and everything is the default run's bits. Default False.
        cpu_fma: on the CPU, let Warp's compiler fuse multiplies and adds into fused
            multiply-adds (one rounding instead of two) where it sees fit. Warp compiles CPU code
            for the host, and where it fuses differs between hosts and with the shape of the code
            around, so results then differ in their last bits from host to host. Default False:
            CPU results follow from IEEE arithmetic alone, the same bits on every host (float64
            steps take longer for it; ``docs/performance.md``). Ignored on CUDA, whose code
            keeps its FMAs.
    """

    sort_interval: int | None = None
    cuda_graph: bool = True
    fuse: bool = True
    scatter: Literal["atomic", "warp"] | None = None
    packed_grid: bool | None = None
    ledger_buckets: int | None = None
    fuse_steps: bool = False
    deterministic: bool = False
    cpu_fma: bool = False

    def __post_init__(self):
        _plain_numbers(self)
        if self.sort_interval is not None:
            checks.integer(self.sort_interval, "PerfConfig.sort_interval (or None)", 0)
        for flag in ("cuda_graph", "fuse", "fuse_steps", "deterministic", "cpu_fma"):
            _flag(self, flag)
        if self.scatter == "block":
            raise ValueError(f"PerfConfig.scatter='block': {_BLOCK_REMOVED}")
        if self.scatter is not None and self.scatter not in ("atomic", "warp"):
            raise ValueError(f"PerfConfig.scatter must be 'atomic', 'warp' or None, got {self.scatter!r}")
        if self.packed_grid is not None and not isinstance(self.packed_grid, _BOOLS):
            raise TypeError(f"PerfConfig.packed_grid must be True, False or None (the device's default), "
                            f"got {self.packed_grid!r}")
        if self.ledger_buckets is not None:
            checks.integer(self.ledger_buckets, "PerfConfig.ledger_buckets", 1)
        if self.deterministic and self.scatter == "warp":
            raise ValueError("PerfConfig(deterministic=True, scatter='warp'): the warp-summed scatter adds through "
                             "native CUDA code in no fixed order; leave scatter None (the atomic scatter)")
        if self.deterministic and self.packed_grid:
            raise ValueError("PerfConfig(deterministic=True, packed_grid=True): the packed grid adds through native "
                             "vector reductions in no fixed order; leave packed_grid None (separate arrays)")


def _refuse_block_dim(cls):
    """Give ``block_dim``, removed with the block scatter, a clear error instead of Python's
    'unexpected keyword argument'."""
    init = cls.__init__

    @functools.wraps(init)
    def __init__(self, *args, **kwargs):
        if "block_dim" in kwargs:
            raise TypeError(f"{cls.__name__}(block_dim=...): {_BLOCK_REMOVED}")
        init(self, *args, **kwargs)

    cls.__init__ = __init__
    return cls


_refuse_block_dim(PerfConfig)

_PARTS = (("physics", PhysicsConfig), ("run", RunConfig), ("perf", PerfConfig))
# Each old flat name and the part it lives in now.
_FLAT = {f.name: part for part, cls in _PARTS for f in dataclasses.fields(cls)}
assert len(_FLAT) == sum(len(dataclasses.fields(cls)) for _, cls in _PARTS), "a field name lives in two parts"
assert not set(_FLAT) & {"physics", "run", "perf", "device"}
_SKIP_FILES = (os.path.normcase(os.path.abspath(__file__)), os.path.normcase(os.path.abspath(dataclasses.__file__)))


def _caller_stacklevel() -> int:
    """The ``stacklevel`` of the first frame outside this module and :mod:`dataclasses` (so a
    warning raised from ``dataclasses.replace(cfg, ...)`` points at the caller of ``replace``),
    counted from the function that calls this one."""
    frame, level = sys._getframe(1), 1
    while frame is not None and os.path.normcase(os.path.abspath(frame.f_code.co_filename)) in _SKIP_FILES:
        frame, level = frame.f_back, level + 1
    return level


@dataclass(frozen=True, init=False)
class SolverConfig:
    """How a scene is solved: the physics, what a run records and checks, how fast it runs,
    and the device.

    Args:
        physics: a :class:`PhysicsConfig` (None: the defaults).
        run: a :class:`RunConfig` (None: the defaults).
        perf: a :class:`PerfConfig` (None: the defaults).
        device: Warp device (``"cpu"``, ``"cuda:0"``...); None picks CUDA when present.
        **flat: deprecated: the old flat keywords (``scheme=``, ``energy=``, ``sort_interval=``...),
            each applied to its part (to the one given, else to the defaults) with one
            :class:`DeprecationWarning` that names the part.

    Every field of the parts reads through the configuration as well, without a warning:
    ``cfg.scheme`` is ``cfg.physics.scheme``, ``cfg.energy`` is ``cfg.run.energy``,
    ``cfg.sort_interval`` is ``cfg.perf.sort_interval``; ``cfg.alpha`` and ``cfg.transfer_kind``
    are the physics part's.

    Checks that join two parts: ``particle_error`` needs ``energy=True`` and the pure FLIP
    transfer; ``packed_grid=True`` needs float32.
    """

    physics: PhysicsConfig
    run: RunConfig
    perf: PerfConfig
    device: str | None

    def __init__(self, physics: PhysicsConfig | None = None, run: RunConfig | None = None,
                 perf: PerfConfig | None = None, device: str | None = None, **flat):
        given = {"physics": physics, "run": run, "perf": perf}
        for name, cls in _PARTS:
            value = given[name]
            if value is not None and not isinstance(value, cls):
                hint = (" (positional arguments are physics, run, perf, device: pass the old fields by keyword, "
                        f"or better in a {cls.__name__})") if not dataclasses.is_dataclass(value) else ""
                raise TypeError(f"SolverConfig.{name} must be a warpmpm.config.{cls.__name__} or None, "
                                f"got {value!r:.80} ({type(value).__name__}){hint}")
        if device is not None and not isinstance(device, str):
            raise TypeError(f"SolverConfig.device must be a device name such as 'cpu' or 'cuda:0', or None; "
                            f"got {device!r}")
        if flat:
            if "block_dim" in flat:
                raise TypeError(f"SolverConfig(block_dim=...): {_BLOCK_REMOVED}")
            unknown = [k for k in flat if k not in _FLAT]
            if unknown:
                k = unknown[0]
                close = difflib.get_close_matches(k, [*_FLAT, "physics", "run", "perf", "device"], n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise TypeError(f"SolverConfig() got an unexpected keyword argument {k!r}{hint}; it takes physics, "
                                f"run, perf and device, and for now (deprecated) the fields of the parts: "
                                f"{', '.join(_FLAT)}")
            groups = {name: {k: v for k, v in flat.items() if _FLAT[k] == name} for name, _ in _PARTS}
            advice = []
            for name, cls in _PARTS:
                if not groups[name]:
                    continue
                keys = ", ".join(f"{k}=..." for k in groups[name])
                advice.append(f"{name}=dataclasses.replace({name}, {keys})" if given[name] is not None
                              else f"{name}={cls.__name__}({keys})")
            warnings.warn(f"SolverConfig({', '.join(f'{k}=...' for k in flat)}) is deprecated: pass "
                          f"{', '.join(advice)}", DeprecationWarning, stacklevel=_caller_stacklevel())
            for name, cls in _PARTS:
                if groups[name]:
                    given[name] = dataclasses.replace(given[name] or cls(), **groups[name])
        physics = given["physics"] if given["physics"] is not None else PhysicsConfig()
        run = given["run"] if given["run"] is not None else RunConfig()
        perf = given["perf"] if given["perf"] is not None else PerfConfig()
        if run.particle_error and not (run.energy and physics.transfer == "FLIP" and physics.flip_fraction is None):
            raise ValueError("SolverConfig: particle_error needs the energy ledger (run.energy=True) and the pure "
                             f"FLIP transfer; got energy={run.energy}, transfer={physics.transfer!r}, "
                             f"flip_fraction={physics.flip_fraction!r}")
        if perf.packed_grid and get_precision(physics.precision).name != "float32":
            raise ValueError(f"SolverConfig: packed_grid packs float32 node sums; with precision="
                             f"{physics.precision!r} set packed_grid=False")
        object.__setattr__(self, "physics", physics)
        object.__setattr__(self, "run", run)
        object.__setattr__(self, "perf", perf)
        object.__setattr__(self, "device", device)

    @property
    def alpha(self) -> float:
        """The FLIP fraction α of the gather (``physics.alpha``)."""
        return self.physics.alpha

    @property
    def transfer_kind(self) -> str:
        """The gather's specialisation (``physics.transfer_kind``)."""
        return self.physics.transfer_kind

    def __getattr__(self, name):  # only for names found nowhere else
        if name == "block_dim":
            raise AttributeError(f"SolverConfig.block_dim: {_BLOCK_REMOVED}")
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")


def _forward(part: str, name: str) -> property:
    def get(self):
        return getattr(getattr(self, part), name)

    get.__name__ = name
    return property(get, doc=f"``{part}.{name}`` (read-only; change it in the {part} part).")


for _name, _part in _FLAT.items():
    setattr(SolverConfig, _name, _forward(_part, _name))
del _name, _part
