"""What every stage kernel shares: the status slots, the kernel options, the argument bundles
(``wp.struct``s) and the stencil helpers.

Argument bundles: a particle kernel takes a :func:`particles_struct` (the particle arrays of one
position parity), a :func:`grid_view_struct` (the grid as the particle kernels see it: flat node
arrays, the padded grid's origin, 1/Δx and node counts) and a :func:`step_struct` (Δt, the step
counter, the status, the ledger buckets, the velocity maximum), so that kernels are called by a
handful of named bundles instead of long rows of positional arrays. Bundles are built once per
scene (:mod:`warpmpm.state`); their arrays never change, so a recorded launch stays valid.
"""

import functools

import warp as wp

from ..precision import Precision
from ..shape import ShapeFunction

__all__ = [
    "KERNEL_OPTIONS", "STATUS_OUT_OF_GRID", "STATUS_FIRST_OUT", "STATUS_NONFINITE", "STATUS_FIRST_NONFINITE",
    "STATUS_NONFINITE_STEP", "STATUS_REMOVED", "STATUS_RUNAWAY", "STATUS_FIRST_RUNAWAY", "STATUS_RUNAWAY_STEP",
    "STATUS_SIZE", "MODULUS_BAD", "MODULUS_FIRST", "MODULUS_STEP", "MODULUS_SIZE", "TRANSFERS", "grid_view_struct", "particles_struct", "step_struct", "stencil_helpers",
    "finite_func", "axis_weights_func", "weight_gradient_func", "node_index", "stencil_node", "in_box", "moment_func", "affine_funcs", "axis_bits",
    "flag_status", "particles_bundle", "grid_view", "step_context", "grid_nodes_struct", "grid_nodes",
    "fold_fields_struct", "fold_fields", "deterministic_kernel", "ieee_cpu_kernel", "for_device",
]

# slots of the int32 status array shared by the kernels
STATUS_OUT_OF_GRID = 0  # number of particle-visits outside the grid (p2g)
STATUS_FIRST_OUT = 1  # smallest index of such a particle
STATUS_NONFINITE = 2  # number of particle-steps with a non-finite position, velocity or stress
STATUS_FIRST_NONFINITE = 3  # smallest index of such a particle
STATUS_NONFINITE_STEP = 4  # earliest step (0-based, device counter) with a non-finite value
STATUS_REMOVED = 5  # particles removed on leaving the grid (policy "remove")
STATUS_RUNAWAY = 6  # stress updates with |Δε| above the limit or det(I + ∇vΔt) ≤ 0
STATUS_FIRST_RUNAWAY = 7  # smallest index of such a particle
STATUS_RUNAWAY_STEP = 8  # earliest step (0-based) with one
STATUS_SIZE = 9

# slots of the int32 array of the wave moduli a material's ``wave_modulus`` gave the adaptive Δt
# (allocated only for such runs, so the status slots and the checkpoints that hold them keep
# their layout)
MODULUS_BAD = 0  # stress updates whose wave modulus M was NaN, ±Inf or ≤ 0
MODULUS_FIRST = 1  # smallest index of such a particle
MODULUS_STEP = 2  # earliest step (0-based) with one
MODULUS_SIZE = 3


# every kernel in a module of its own: a scene's set of kernels varies, and adding a kernel to a
# loaded module would recompile the whole module
KERNEL_OPTIONS = dict(enable_backward=False, module="unique")

# transfer kinds (a specialisation key of the gather): FLIP increments (Eqs. 12-13), PIC,
# a PIC/FLIP blend with run-time FLIP fraction, APIC (affine particle-in-cell)
TRANSFERS = ("flip", "pic", "blend", "apic")

# smallest second moment D_aa/Δx² of a stencil used in APIC's D⁻¹ (a linear-hat particle
# exactly on a node plane has D_aa = 0 there)
_MOMENT_FLOOR = 1e-6


@functools.cache
def deterministic_kernel(kernel):
    """``kernel`` compiled again with Warp's deterministic mode (``RUN_TO_RUN``): its float
    atomics are recorded and reduced in a fixed order, so a launch gives the same bits every
    time on one GPU model (``PerfConfig.deterministic``). One twin a kernel, built on first use."""
    return wp.kernel(kernel.func, enable_backward=False, module="unique",
                     module_options={"deterministic": wp.DeterministicMode.RUN_TO_RUN})


@functools.cache
def ieee_cpu_kernel(kernel):
    """``kernel`` compiled again without fused multiply-adds, for the CPU. Warp's CPU compiler
    targets the host, and where the host has FMA it fuses a multiply and an add into one
    rounding where it sees fit; where it did differed between two x86 hosts, and with the code
    around it, so the same scene ran an ulp apart. Without fusion a CPU result follows from IEEE
    arithmetic alone: the same bits on every host (what that costs: ``docs/performance.md``;
    ``PerfConfig.cpu_fma`` opts out). A twin, because the options are a module's, for every
    device: CUDA code keeps its FMAs. Built on first use."""
    # both: -ffp-contract=off keeps the front end from writing an expression a·b + c as a
    # may-fuse multiply-add, and fuse_fp=False keeps the back end from fusing a multiply and an
    # add of its own accord (either alone left fusions that moved with the code around them)
    flags = wp.config.cpu_compiler_flags if wp.config.cpu_compiler_flags is not None else "-march=native"
    return wp.kernel(kernel.func, enable_backward=False, module="unique",
                     module_options={"fuse_fp": False, "cpu_compiler_flags": flags + " -ffp-contract=off"})


def for_device(kernel, device, fma: bool = False):
    """``kernel`` as it launches on ``device``: its :func:`ieee_cpu_kernel` twin on the CPU,
    unless ``fma`` (``PerfConfig.cpu_fma``) lets the compiler fuse there."""
    return ieee_cpu_kernel(kernel) if wp.get_device(device).is_cpu and not fma else kernel


def _struct(name: str, fields: dict, doc: str):
    cls = type(name, (), {"__annotations__": fields, "__module__": __name__, "__doc__": doc})
    return wp.struct(cls)


@functools.cache
def grid_view_struct(prec: Precision):
    """The grid as particle kernels see it. Fields: ``m`` node masses (n_nodes,), ``v0``
    momentum then v⁰ (n_nodes, vec3), ``v1`` force then v¹ (n_nodes, vec3): flat C-order views
    of the node arrays (:func:`node_index`), strided for the packed grid; ``origin`` the padded
    grid's node (0, 0, 0) (length), ``inv_dx`` 1/Δx (1/length), ``nodes`` the padded node
    counts (the in-grid test), ``lo`` the padded-grid index of the arrays' node (0, 0, 0) and
    ``dims`` their node counts: the whole padded grid (0 and ``nodes``) in one process, a rank's
    box of owned and ghost nodes in a decomposed run (:mod:`warpmpm.decomposition`). Stencils
    are found with the whole grid's arithmetic and shifted by the integer ``lo``, so a rank
    and one process agree on every particle's nodes bit for bit."""
    return _struct(f"GridView_{prec.name}", {
        "m": wp.array(dtype=prec.scalar), "v0": wp.array(dtype=prec.vec3), "v1": wp.array(dtype=prec.vec3),
        "origin": prec.vec3, "inv_dx": prec.scalar, "nodes": wp.vec3i, "lo": wp.vec3i, "dims": wp.vec3i},
        grid_view_struct.__doc__)


@functools.cache
def particles_struct(prec: Precision):
    """The particle arrays, (n,) each, for one position parity: ``x`` positions at the start of
    the step (length), ``x_new`` where the gather writes x¹, ``v`` velocities, ``m`` masses,
    ``vol`` volumes, ``sigma`` Cauchy stresses, ``aff`` APIC's affine matrices (empty unless
    APIC), ``energy_p`` per-particle energies (float64; empty unless kept), and ``first`` the
    index of the arrays' particle 0 in the whole particle arrays: a body's start where the
    bundle holds one body's particles alone (contact), else 0. The status slots name a particle
    by its index in the whole arrays (``first`` + p), the index the checks map to the user's."""
    return _struct(f"Particles_{prec.name}", {
        "x": wp.array(dtype=prec.vec3), "x_new": wp.array(dtype=prec.vec3), "v": wp.array(dtype=prec.vec3),
        "m": wp.array(dtype=prec.scalar), "vol": wp.array(dtype=prec.scalar), "sigma": wp.array(dtype=prec.mat33),
        "aff": wp.array(dtype=prec.mat33), "energy_p": wp.array(dtype=wp.float64), "first": wp.int32},
        particles_struct.__doc__)


@functools.cache
def step_struct(prec: Precision):
    """Per-step device context: ``dt`` the current Δt (1,), ``step`` the device step counter
    (1,), ``status`` the status slots (STATUS_SIZE,), ``ledger`` the ledger buckets (buckets,
    columns) float64 (empty with the ledger off), ``vmax`` the step's largest particle speed and
    largest current wave speed (2,) (empty unless Δt adapts), ``modulus`` the slots of the wave
    moduli found unusable (MODULUS_SIZE,) (empty unless Δt adapts to a material's
    ``wave_modulus``)."""
    return _struct(f"StepContext_{prec.name}", {
        "dt": wp.array(dtype=prec.scalar), "step": wp.array(dtype=wp.int32), "status": wp.array(dtype=wp.int32),
        "ledger": wp.array2d(dtype=wp.float64), "vmax": wp.array(dtype=prec.scalar),
        "modulus": wp.array(dtype=wp.int32)}, step_struct.__doc__)


@functools.cache
def grid_nodes_struct(prec: Precision):
    """The padded 3D node arrays the grid kernels read and write: ``m`` masses, ``v0`` momentum
    then v⁰, ``v1`` force then v¹, ``vt`` MUSL's re-mapped momentum then ṽ (empty unless the
    scheme re-maps), ``bc_mask`` and ``bc_vel`` the constrained components and their velocities
    (empty without fixed or roller faces), ``fext`` the loads' node forces (empty without loads)."""
    return _struct(f"GridNodes_{prec.name}", {
        "m": wp.array3d(dtype=prec.scalar), "v0": wp.array3d(dtype=prec.vec3), "v1": wp.array3d(dtype=prec.vec3),
        "vt": wp.array3d(dtype=prec.vec3), "bc_mask": wp.array3d(dtype=wp.int32),
        "bc_vel": wp.array3d(dtype=prec.vec3), "fext": wp.array3d(dtype=prec.vec3)}, grid_nodes_struct.__doc__)


@functools.cache
def fold_fields_struct(prec: Precision):
    """What a fold adds across a face: ``m`` node masses (empty when the scatter left them
    alone), ``a`` and ``b`` scattered vector fields (``b`` empty when there is one), padded 3D."""
    return _struct(f"FoldFields_{prec.name}", {
        "m": wp.array3d(dtype=prec.scalar), "a": wp.array3d(dtype=prec.vec3), "b": wp.array3d(dtype=prec.vec3)},
        fold_fields_struct.__doc__)


@wp.func
def flag_status(status: wp.array(dtype=wp.int32), count_slot: int, first_slot: int, step_slot: int, p: int,
                step: int):
    """Count a failure of particle ``p`` at device step ``step`` in the status slots; the first
    slot keeps the smallest index among the particles of the earliest failing step."""
    wp.atomic_add(status, count_slot, 1)
    wp.atomic_min(status, step_slot, step)
    # a failure spreads to the neighbours in the steps before the next status check: those later
    # steps must not name a particle of smaller index, which is not where it appeared. Every
    # thread of a launch writes the same step, so the slot holds this step unless an earlier one
    # failed (the atomic's return value is not used: Warp's deterministic mode refuses that)
    if status[step_slot] >= step:
        wp.atomic_min(status, first_slot, p)


def stencil_helpers(prec: Precision, shape: ShapeFunction):
    """``wp.func``s (stencil_base, stencil_inside): stencil origin and in-grid test for a particle.

    Grid arrays carry ``shape.pad`` ghost layers outside every face (see
    :mod:`warpmpm.shape`) and kernels receive the origin of the padded array. A particle is
    in the grid when its position lies in the grid's domain [lower, upper) on every axis;
    then every node of its stencil exists in the padded arrays."""
    scalar, vec3 = prec.scalar, prec.vec3
    base = shape.base
    pad = shape.pad

    @wp.func
    def stencil_base(x: vec3, origin: vec3, inv_dx: scalar):
        xg = (x - origin) * inv_dx
        return xg, wp.vec3i(base(xg[0]), base(xg[1]), base(xg[2]))

    lo_f = float(pad)
    hi_i = 1 + pad

    @wp.func
    def stencil_inside(xg: vec3, nodes: wp.vec3i) -> bool:
        # pad <= xg < nodes - 1 - pad on every axis (false for NaN)
        lo = scalar(lo_f)
        hx = scalar(float(nodes[0] - hi_i))
        hy = scalar(float(nodes[1] - hi_i))
        hz = scalar(float(nodes[2] - hi_i))
        return xg[0] >= lo and xg[1] >= lo and xg[2] >= lo and xg[0] < hx and xg[1] < hy and xg[2] < hz

    return stencil_base, stencil_inside


@functools.cache
def finite_func(prec: Precision):
    """``wp.func`` (q) -> False for NaN and ±Inf: q − q is 0 for every finite q and NaN
    otherwise. Inline arithmetic, where ``wp.isfinite`` converts to double and calls a helper
    on the CPU."""
    scalar = prec.scalar

    @wp.func
    def is_finite(q: scalar) -> bool:
        return q - q == scalar(0.0)

    return is_finite


@functools.cache
def axis_weights_func(prec: Precision, shape: ShapeFunction, with_grad: bool):
    """``wp.func`` (xg, b, inv_dx) -> the stencil's weights along each axis, S(xg_a − (b_a + j))
    for j < stencil, and with ``with_grad`` their derivatives dS/dx (1/length; zero vectors
    without): evaluated once per axis and node, 3 × stencil times, not once per stencil node
    and axis. A node's weight is the product S_x S_y S_z (Eq. 1's tensor product)."""
    scalar, vec3 = prec.scalar, prec.vec3
    S, W, DW = shape.stencil, shape.weight, shape.dweight
    vecS = wp.types.vector(length=S, dtype=scalar)
    AXIS = shape.axis

    if AXIS is not None:  # the shape's closed form per axis

        @wp.func
        def axis_weights(xg: vec3, b: wp.vec3i, inv_dx: scalar):
            wx, gx = AXIS(xg[0] - scalar(b[0]))
            wy, gy = AXIS(xg[1] - scalar(b[1]))
            wz, gz = AXIS(xg[2] - scalar(b[2]))
            if wp.static(with_grad):
                return wx, wy, wz, gx * inv_dx, gy * inv_dx, gz * inv_dx
            return wx, wy, wz, vecS(), vecS(), vecS()

        return axis_weights

    @wp.func
    def one_axis(xa: scalar, ba: int, inv_dx: scalar):
        # the weights and derivatives of one axis' stencil nodes ba, ba + 1, ...
        w = vecS()
        g = vecS()
        for j in range(S):
            t = xa - scalar(ba + j)
            w[j] = W(t)
            if wp.static(with_grad):
                g[j] = DW(t) * inv_dx
        return w, g

    @wp.func
    def axis_weights(xg: vec3, b: wp.vec3i, inv_dx: scalar):
        wx, gx = one_axis(xg[0], b[0], inv_dx)
        wy, gy = one_axis(xg[1], b[1], inv_dx)
        wz, gz = one_axis(xg[2], b[2], inv_dx)
        return wx, wy, wz, gx, gy, gz

    return axis_weights


@functools.cache
def weight_gradient_func(prec: Precision, stencil: int):
    """``wp.func`` (Wx, Wy, Wz, Gx, Gy, Gz, a, c, d) -> ∇S of stencil node (a, c, d), the
    tensor product of :func:`axis_weights_func`'s per-axis weights and derivatives (1/length)."""
    scalar, vec3 = prec.scalar, prec.vec3
    vecS = wp.types.vector(length=stencil, dtype=scalar)

    @wp.func
    def weight_gradient(Wx: vecS, Wy: vecS, Wz: vecS, Gx: vecS, Gy: vecS, Gz: vecS, a: int, c: int, d: int):
        return vec3(Gx[a] * Wy[c] * Wz[d], Wx[a] * Gy[c] * Wz[d], Wx[a] * Wy[c] * Gz[d])

    return weight_gradient


@wp.func
def node_index(b: wp.vec3i, nodes: wp.vec3i) -> int:
    """Flat index of node ``b`` in a C-ordered grid of ``nodes`` (the particle kernels take the
    grid arrays flattened: one index computation a stencil node, not three, and no negative-index
    wrap per axis, which Warp's 3D indexing does on every access)."""
    return (b[0] * nodes[1] + b[1]) * nodes[2] + b[2]


@wp.func
def stencil_node(base: int, a: int, c: int, d: int, nodes: wp.vec3i) -> int:
    """Flat index of the stencil node (a, c, d) steps from the node of flat index ``base``
    (``node_index`` of the stencil base)."""
    return base + (a * nodes[1] + c) * nodes[2] + d


@wp.func
def in_box(rel: wp.vec3i, a: int, c: int, d: int, dims: wp.vec3i) -> bool:
    """Whether stencil node (a, c, d) from base ``rel`` (relative to the node arrays' first
    node) lies in arrays of ``dims`` nodes."""
    i = rel[0] + a
    j = rel[1] + c
    k = rel[2] + d
    return i >= 0 and j >= 0 and k >= 0 and i < dims[0] and j < dims[1] and k < dims[2]


def moment_func(prec: Precision, shape: ShapeFunction):
    """``wp.func`` giving APIC's D_p⁻¹ (diagonal, 1/length²) at grid coordinate ``xg``:
    D_aa = Σ_j S(t_j) t_j² Δx² over the axis stencil (¼Δx² for the quadratic B-spline,
    f(1−f)Δx² for the hat, f the position in the cell), floored at 1e-6 Δx²."""
    scalar, vec3 = prec.scalar, prec.vec3
    S, W, base = shape.stencil, shape.weight, shape.base

    @wp.func
    def axis_moment(xa: scalar) -> scalar:
        b = base(xa)
        mom = scalar(0.0)
        for j in range(S):
            t = xa - scalar(b + j)
            mom += W(t) * t * t
        return wp.max(mom, scalar(_MOMENT_FLOOR))

    @wp.func
    def inv_moments(xg: vec3, inv_dx: scalar) -> vec3:
        f = inv_dx * inv_dx
        return vec3(f / axis_moment(xg[0]), f / axis_moment(xg[1]), f / axis_moment(xg[2]))

    return inv_moments


def affine_funcs(prec: Precision):
    """``wp.func``s (scale_columns, affine_energy) of APIC: B diag(d) and tr(B diag(d) Bᵀ)."""
    mat33, vec3 = prec.mat33, prec.vec3

    @wp.func
    def scale_columns(B: mat33, d: vec3) -> mat33:
        # B diag(d): column a times d[a]  (C = B D⁻¹)
        out = B
        for r in range(3):
            for c in range(3):
                out[r, c] = B[r, c] * d[c]
        return out

    @wp.func
    def affine_energy(B: mat33, d: vec3):
        # tr(B diag(d) Bᵀ) = Σ_a d[a] |column a of B|²
        tot = d[0] * (B[0, 0] * B[0, 0] + B[1, 0] * B[1, 0] + B[2, 0] * B[2, 0])
        tot += d[1] * (B[0, 1] * B[0, 1] + B[1, 1] * B[1, 1] + B[2, 1] * B[2, 1])
        tot += d[2] * (B[0, 2] * B[0, 2] + B[1, 2] * B[1, 2] + B[2, 2] * B[2, 2])
        return tot

    return scale_columns, affine_energy


def axis_bits(axes) -> int:
    """Bit a set for each true entry of ``axes`` (three bools): a compile-time constant."""
    return sum(1 << a for a in range(3) if axes[a])


def particles_bundle(prec: Precision, x, v=None, m=None, vol=None, sigma=None, aff=None, energy_p=None, x_new=None,
                     first: int = 0):
    """A :func:`particles_struct` of these arrays (None: left empty), whose particle 0 is particle
    ``first`` of the whole arrays."""
    bundle = _fill(particles_struct(prec)(), x=x, x_new=x_new, v=v, m=m, vol=vol, sigma=sigma, aff=aff,
                   energy_p=energy_p)
    bundle.first = int(first)
    return bundle


def grid_view(prec: Precision, m, v0, v1, origin, inv_dx: float, nodes, lo=(0, 0, 0), dims=None):
    """A :func:`grid_view_struct` of flat node arrays ``m``, ``v0``, ``v1`` (None: left empty),
    the padded grid's ``origin`` (3 numbers), 1/Δx and padded node counts; the arrays hold the
    box of ``dims`` nodes (default ``nodes``) from padded-grid node ``lo``."""
    g = _fill(grid_view_struct(prec)(), m=m, v0=v0, v1=v1)
    g.origin, g.inv_dx, g.nodes = prec.vec3(*origin), prec.scalar(inv_dx), wp.vec3i(*nodes)
    g.lo, g.dims = wp.vec3i(*lo), wp.vec3i(*(nodes if dims is None else dims))
    return g


def grid_nodes(prec: Precision, m, v0, v1, vt=None, bc_mask=None, bc_vel=None, fext=None):
    """A :func:`grid_nodes_struct` of these padded 3D arrays (None: left empty)."""
    return _fill(grid_nodes_struct(prec)(), m=m, v0=v0, v1=v1, vt=vt, bc_mask=bc_mask, bc_vel=bc_vel, fext=fext)


def grid_nodes_in(prec: Precision, nodes, box):
    """``nodes`` (a :func:`grid_nodes_struct`) restricted to ``box`` ((lo, hi) per axis of its
    arrays): strided views, so that a grid kernel launched over the box's extent runs on those
    nodes alone."""
    sl = tuple(slice(lo, hi) for lo, hi in box)
    names = ("m", "v0", "v1", "vt", "bc_mask", "bc_vel", "fext")
    return grid_nodes(prec, **{k: getattr(nodes, k)[sl] if getattr(nodes, k) is not None else None for k in names})


def fold_fields(prec: Precision, m, a, b=None):
    """A :func:`fold_fields_struct` of these padded 3D arrays (None: left empty)."""
    return _fill(fold_fields_struct(prec)(), m=m, a=a, b=b)


def _fill(bundle, **arrays):
    for name, a in arrays.items():
        if a is not None:
            setattr(bundle, name, a)
    return bundle


def step_context(prec: Precision, status, dt=None, step=None, ledger=None, vmax=None, modulus=None):
    """A :func:`step_struct` of these arrays (None: left empty)."""
    return _fill(step_struct(prec)(), status=status, dt=dt, step=step, ledger=ledger, vmax=vmax, modulus=modulus)
