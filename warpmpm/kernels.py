"""Stage kernels of the explicit MPM step (paper Sec. 2.2), built by cached factories.

Every factory is specialised at code-generation time on its keys (precision, shape
function, material update function, feature flags such as the energy ledger or boundary
conditions, the transfer); a scene builds only the kernels its scheme launches. Grid arrays
are ``wp.array3d`` indexed by node (i, j, k), with ``shape.pad`` ghost layers outside every
face for 3-node stencils (kernels get the padded array's origin); the particle kernels take
them as flat views with the node counts (:func:`node_index`). Particle arrays are 1D over
particles.

Ghost layers (3-node stencils, :mod:`warpmpm.shape`): after each scatter, ``make_fold`` folds
the ghost nodes of fixed and roller faces onto the grid (method of images); after each node
velocity solve, ``make_unfold`` writes the images back into them. Particle kernels always
read and write the padded grid with the uniform functions, so they see exactly the folded,
per-component functions: the scatter of component d uses N⁽ᵈ⁾_v and the gather its
transpose. That transposition is what keeps the ledger's identities exact (Eqs. 18 = 24,
20 = 34); see :mod:`warpmpm.energy`.

Ledger accumulation: when a factory's ``with_ledger`` flag is on, the kernel adds its terms
into a float64 array ``ledger`` of shape (buckets, columns) (columns in :mod:`warpmpm.energy`)
with :func:`ledger_add`, each thread into bucket ``index % buckets``; on CUDA a full warp first
sums its 32 values, so one atomic in 32 reaches the buckets. ``make_ledger_reduce`` sums the
buckets into the step's row.
"""


import functools

import warp as wp

from . import energy as E
from .precision import Precision
from .shape import ShapeFunction

__all__ = [
    "STATUS_OUT_OF_GRID",
    "STATUS_FIRST_OUT",
    "STATUS_NONFINITE",
    "STATUS_FIRST_NONFINITE",
    "STATUS_NONFINITE_STEP",
    "STATUS_REMOVED",
    "STATUS_RUNAWAY",
    "STATUS_FIRST_RUNAWAY",
    "STATUS_RUNAWAY_STEP",
    "STATUS_SIZE",
    "make_clock",
    "make_ledger_reduce",
    "make_p2g",
    "packed_views",
    "BlockRegion",
    "make_grid_velocity",
    "make_p2g_force",
    "make_grid_update",
    "make_g2p",
    "make_stress_update",
    "make_g2p_stress",
    "make_ledger_remap",
    "make_fold",
    "make_unfold",
    "make_periodic_fold",
    "make_periodic_unfold",
    "make_wrap_positions",
    "make_affine_from_gradient",
    "TRANSFERS",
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

_KERNEL = dict(enable_backward=False, module="unique")

# Every thread of a particle kernel adds ~10 float64 ledger terms; as one global atomic each,
# 8M particles pile ~10^4 atomics onto every bucket address a step, which the GPU serialises
# (the ledger took g2p_stress from 0.44 to 2.2 ms at 2^23 particles on an H100). A full warp's
# butterfly sum (5 shuffles) leaves one atomic in 32. A partial warp (a branch taken by some
# lanes only, the last warp of a launch) adds lane by lane, as before. CPU: a plain add (the
# CPU backend runs one thread at a time; its atomics are plain adds too).
_LEDGER_ADD = """
#if defined(__CUDA_ARCH__)
    double* ptr = wp::address(ledger, r, col);
    unsigned int lanes = __activemask();
    // all 32 lanes here, and all adding to the same column (true of every call site; checked, so
    // that lanes of two call sites meeting in one non-inlined body can never be mixed)
    if (lanes == 0xffffffffu && __all_sync(0xffffffffu, col == __shfl_sync(0xffffffffu, col, 0))) {
        double s = value;
        for (int o = 16; o > 0; o >>= 1)
            s += __shfl_xor_sync(0xffffffffu, s, o);
        if ((threadIdx.x & 31) == 0)
            atomicAdd(ptr, s);
    } else {
        atomicAdd(ptr, value);
    }
#else
    *wp::address(ledger, r, col) += value;
#endif
"""


@wp.func_native(_LEDGER_ADD)
def ledger_add(ledger: wp.array2d(dtype=wp.float64), r: int, col: int, value: wp.float64):
    """Add ``value`` to ``ledger[r, col]`` (a ledger bucket; the row may be any bucket, since
    only the sum over buckets is read). Lanes of a warp that all call it together (same
    ``col``, which every caller passes as a constant or a launch argument) are summed first
    and land in the first lane's bucket."""
    ...

# Warp 1.19 adds a float64 under NVRTC with inline PTX `atom.add.f64` on a generic address, a
# volatile asm with a memory clobber: sm_90 code then tests at run time whether each address is
# shared, global or local (three paths, a compare-and-swap loop among them), keeps the returned
# value (ATOM, not the fire-and-forget RED), and no load may move across it. CUDA's own
# atomicAdd(double*) compiles to one RED.E.ADD.F64 on a global array (benchmarks/sass_counts.py
# --precision float64). The scatters add float64 through it; float32 keeps wp.atomic_add (RED).
_ADD_F64 = """
#if defined(__CUDA_ARCH__)
    atomicAdd(wp::address(a, i), v);
#else
    *wp::address(a, i) += v;
#endif
"""

_ADD_VEC3_F64 = """
    auto* p = wp::address(a, i);
#if defined(__CUDA_ARCH__)
    atomicAdd(&p->c[0], v.c[0]);
    atomicAdd(&p->c[1], v.c[1]);
    atomicAdd(&p->c[2], v.c[2]);
#else
    p->c[0] += v.c[0];
    p->c[1] += v.c[1];
    p->c[2] += v.c[2];
#endif
"""


# A packed grid (SolverConfig.packed_grid, float32) keeps a node's momentum and mass in one
# 16-byte vec4, and its force in another (the fourth float unused): sm_90 adds four floats to a
# global float4 with one vector reduction (REDG.E.ADD.F32x4), so a node sum of mass, momentum
# and force takes 2 global reductions instead of 7. Older GPUs add the four floats one by one.
def _packed_add_source(with_w: bool) -> str:
    # the vec3 (and, with_w, the float after it) of a packed node: one float4 reduction on sm_90
    # (w = 0 without with_w), scalar atomics before, plain adds on the CPU
    n = 4 if with_w else 3
    vals = "v.c[0], v.c[1], v.c[2], " + ("w" if with_w else "0.0f")
    vec = [f"v.c[{k}]" for k in range(3)] + ["w"]
    atomics = "\n".join(f"    atomicAdd(q + {k}, {vec[k]});" for k in range(n))
    plain = "\n".join(f"    q[{k}] += {vec[k]};" for k in range(n))
    return f"""
#if defined(__CUDA_ARCH__) && __CUDA_ARCH__ >= 900
    atomicAdd(reinterpret_cast<float4*>(wp::address(a, i)), make_float4({vals}));
#elif defined(__CUDA_ARCH__)
    float* q = reinterpret_cast<float*>(wp::address(a, i));
{atomics}
#else
    float* q = reinterpret_cast<float*>(wp::address(a, i));
{plain}
#endif
"""


@wp.func_native(_packed_add_source(with_w=True))
def grid_add_packed(a: wp.array(dtype=wp.vec3), i: int, v: wp.vec3, w: wp.float32):
    """Add ``v`` to ``a[i]`` and ``w`` to the float after it, in one vector reduction on sm_90.
    ``a`` must be a vec3 view of a float32 vec4 array (16-byte stride: :func:`packed_views`)."""
    ...


@wp.func_native(_packed_add_source(with_w=False))
def grid_add_packed_xyz(a: wp.array(dtype=wp.vec3), i: int, v: wp.vec3):
    """Add ``v`` to ``a[i]`` of a vec3 view of a float32 vec4 array (:func:`packed_views`): one
    vector reduction on sm_90 (the fourth float gets 0), three scalar ones on older GPUs."""
    ...


def packed_views(packed: wp.array, with_w: bool = True):
    """(vec3 view of components 0-2, float32 view of component 3 or None) of a float32 vec4
    array ``packed`` of any shape and 16-byte aligned strides: strided views of the same
    memory, no copy. The grid kernels index them as any array; :func:`grid_add_packed` adds to
    both at once."""
    if packed.dtype != wp.vec4 or packed.ptr % 16 or any(st % 16 for st in packed.strides):
        raise ValueError("packed_views: expected a float32 vec4 array with 16-byte aligned elements")
    xyz = wp.array(ptr=packed.ptr, shape=packed.shape, strides=packed.strides, dtype=wp.vec3,
                   device=packed.device)
    w = (wp.array(ptr=packed.ptr + 12, shape=packed.shape, strides=packed.strides, dtype=wp.float32,
                  device=packed.device) if with_w else None)
    return xyz, w


@functools.cache
def _grid_add_funcs(prec: Precision):
    """``wp.func``s (grid_add, grid_add_vec3): atomically add a scalar or vec3 to element ``i``
    of a flat grid array, as one global reduction a component on CUDA (see ``_ADD_F64``)."""
    scalar, vec3 = prec.scalar, prec.vec3
    if prec.name != "float64":
        @wp.func
        def grid_add(a: wp.array(dtype=scalar), i: int, v: scalar):
            wp.atomic_add(a, i, v)

        @wp.func
        def grid_add_vec3(a: wp.array(dtype=vec3), i: int, v: vec3):
            wp.atomic_add(a, i, v)

        return grid_add, grid_add_vec3

    @wp.func_native(_ADD_F64)
    def grid_add(a: wp.array(dtype=scalar), i: int, v: scalar):
        ...

    @wp.func_native(_ADD_VEC3_F64)
    def grid_add_vec3(a: wp.array(dtype=vec3), i: int, v: vec3):
        ...

    return grid_add, grid_add_vec3


# transfer kinds (a specialisation key of the gather): FLIP increments (Eqs. 12-13), PIC,
# a PIC/FLIP blend with run-time FLIP fraction, APIC (affine particle-in-cell)
TRANSFERS = ("flip", "pic", "blend", "apic")

# smallest second moment D_aa/Δx² of a stencil used in APIC's D⁻¹ (a linear-hat particle
# exactly on a node plane has D_aa = 0 there)
_MOMENT_FLOOR = 1e-6


def _stencil_helpers(prec: Precision, shape: ShapeFunction):
    """Shared ``wp.func`` helpers: stencil origin and in-grid test for a particle.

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
def _finite_func(prec: Precision):
    """``wp.func`` (q) -> False for NaN and ±Inf: q − q is 0 for every finite q and NaN
    otherwise. Inline arithmetic, where ``wp.isfinite`` converts to double and calls a helper
    on the CPU (the fused gather and stress update runs ~5 % faster with this)."""
    scalar = prec.scalar

    @wp.func
    def is_finite(q: scalar) -> bool:
        return q - q == scalar(0.0)

    return is_finite


@functools.cache
def _axis_weights_func(prec: Precision, shape: ShapeFunction, with_grad: bool):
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
    def axis_weights(xg: vec3, b: wp.vec3i, inv_dx: scalar):
        wx = vecS()
        wy = vecS()
        wz = vecS()
        gx = vecS()
        gy = vecS()
        gz = vecS()
        for j in range(S):
            tx = xg[0] - scalar(b[0] + j)
            ty = xg[1] - scalar(b[1] + j)
            tz = xg[2] - scalar(b[2] + j)
            wx[j] = W(tx)
            wy[j] = W(ty)
            wz[j] = W(tz)
            if wp.static(with_grad):
                gx[j] = DW(tx) * inv_dx
                gy[j] = DW(ty) * inv_dx
                gz[j] = DW(tz) * inv_dx
        return wx, wy, wz, gx, gy, gz

    return axis_weights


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


_SEGMENT = """
#if defined(__CUDA_ARCH__)
    if (__activemask() != 0xffffffffu)
        return -1;
    int lane = threadIdx.x & 31;
    int prev = __shfl_up_sync(0xffffffffu, key, 1);
    unsigned int heads = __ballot_sync(0xffffffffu, lane == 0 || prev != key);
    int start = 31 - __clz(heads & (0xffffffffu >> (31 - lane)));
    int tail = (lane == 31 || ((heads >> (lane + 1)) & 1u)) ? 1 : 0;
    // the scan's rounds: ceil(log2) of the warp's longest segment (3 for cells of 8 particles,
    // not 5 for a whole warp); warp-uniform, so the scan's loop never diverges
    int len = lane - start + 1;
#if __CUDA_ARCH__ >= 800
    len = __reduce_max_sync(0xffffffffu, len);
#else
    for (int o = 16; o > 0; o >>= 1)
        len = max(len, __shfl_xor_sync(0xffffffffu, len, o));
#endif
    int rounds = 32 - __clz(len - 1);
    return start | (tail << 5) | (rounds << 6);
#else
    return -1;
#endif
"""

# inclusive segmented scan (Hillis-Steele, one shuffle a component and round, as many rounds as
# the warp's longest segment needs): a lane adds the partial sum o lanes up only while that lane
# lies in its own segment, so the tail ends with the whole sum
_SEGMENT_SUM = """
#if defined(__CUDA_ARCH__)
    if (info < 0)
        return v;
    int lane = threadIdx.x & 31;
    int start = info & 31;
    int rounds = info >> 6;
    auto s = v;
#pragma unroll
    for (int k = 0; k < 5; ++k) {{
        if (k >= rounds)
            break;
        int o = 1 << k;
{shuffles}
        if (lane - o >= start) {{
{adds}
        }}
    }}
    return s;
#else
    return v;
#endif
"""


@functools.cache
def _warp_segment_funcs(prec: Precision):
    """Native ``wp.func``s (segment, segment_sum, segment_sum_vec3) for a warp-summed scatter.

    ``segment(key) -> info``: the lanes of a full warp with equal ``key`` in consecutive lanes
    form a segment (particles sorted by cell: the lanes of one cell, at one stencil node);
    ``info`` holds the segment's first lane (bits 0-4), whether this lane is its last (bit 5,
    :func:`segment_tail`) and the scan rounds the warp's longest segment needs (bits 6-8).
    ``segment_sum(v, info)``: the sum of ``v`` over the segment's lanes up to this one, so the
    last lane holds the segment's sum. Every lane of the warp must call them together (no
    branch between them that some lanes skip). Where the warp is not full (the last warp of a
    launch), and on the CPU, ``info`` is −1: every lane its own segment, its own value."""
    T = "double" if prec.name == "float64" else "float"
    scalar, vec3 = prec.scalar, prec.vec3

    @wp.func_native(_SEGMENT)
    def segment(key: int) -> int:
        ...

    one = _SEGMENT_SUM.format(shuffles=f"        {T} u = __shfl_up_sync(0xffffffffu, s, o);", adds="            s += u;")
    three = _SEGMENT_SUM.format(
        shuffles="\n".join(f"        {T} u{i} = __shfl_up_sync(0xffffffffu, s.c[{i}], o);" for i in range(3)),
        adds="\n".join(f"            s.c[{i}] += u{i};" for i in range(3)))

    @wp.func_native(one)
    def segment_sum(v: scalar, info: int) -> scalar:
        ...

    @wp.func_native(three)
    def segment_sum_vec3(v: vec3, info: int) -> vec3:
        ...

    return segment, segment_sum, segment_sum_vec3


@wp.func
def segment_tail(info: int) -> bool:
    """Whether the lane of ``info`` (see :func:`_warp_segment_funcs`) holds its segment's sum."""
    return info < 0 or ((info >> 5) & 1) == 1


# A block's node sums in static shared memory, one array of ``size`` values (component-major:
# component k of region node j at k * R + j), with two barriers a block: one after zeroing, one
# before the flush (a tile_scatter_add call ends with a barrier: eight a stencil for 2-node
# stencils). The functions pass the array as its 32-bit shared-window address so that the adds
# compile to shared-memory atomics (a generic pointer would take the generic path). CPU: no
# array (address −1); the kernel then sends every contribution straight to the grid.
_SHARED_OPEN = """
#if defined(__CUDA_ARCH__)
    __shared__ {T} sums[{size}];
    __syncthreads();  // a block looping over particles (grid-stride) has flushed the last sums
    for (int i = threadIdx.x; i < {size}; i += blockDim.x)
        sums[i] = 0;
    __syncthreads();
    return (int)__cvta_generic_to_shared(sums);
#else
    return -1;
#endif
"""

_SHARED_ADD = """
#if defined(__CUDA_ARCH__)
    {T}* s = ({T}*)__cvta_shared_to_generic((size_t)address);
{adds}
#endif
"""

_SHARED_GET = """
#if defined(__CUDA_ARCH__)
    return (({T}*)__cvta_shared_to_generic((size_t)address))[i];
#else
    return 0;
#endif
"""

_BLOCK_SYNC = """
#if defined(__CUDA_ARCH__)
    __syncthreads();
#endif
"""


# the most static shared memory a native block scatter's sums may take (CUDA allows 48 KB a block
# statically; Warp's own static shared takes up to ~5 KB)
SHARED_SUM_BYTES = 40960


@functools.cache
def _shared_sum_funcs(prec: Precision, region_nodes: int, components: int):
    """Native ``wp.func``s (shared_open, shared_add, shared_add_vec3, shared_get, block_sync) for
    a block-summed scatter in static shared memory: ``components`` values (mass, momentum, force)
    for each of the ``region_nodes`` nodes of a block's region. ``shared_open()`` zeroes the
    array (every thread of the block must call it, once) and returns its address (−1 on the CPU);
    ``shared_add(address, i, v)`` adds ``v`` at value ``i`` (``shared_add_vec3``: three values
    ``region_nodes`` apart), with shared-memory atomics; ``block_sync()`` is a block barrier;
    ``shared_get(address, i)`` reads value ``i``."""
    T = "double" if prec.name == "float64" else "float"
    scalar, vec3 = prec.scalar, prec.vec3
    size = region_nodes * components
    if size * (8 if T == "double" else 4) > SHARED_SUM_BYTES:
        raise ValueError(f"a native block scatter of {region_nodes} nodes × {components} values needs "
                         f"{size * (8 if T == 'double' else 4)} B of shared memory, more than the "
                         f"{SHARED_SUM_BYTES} B allowed (48 KB of static shared memory a block, less "
                         f"Warp's own): use a smaller region (BlockRegion.for_block(max_nodes=...))")

    @wp.func_native(_SHARED_OPEN.format(T=T, size=size))
    def shared_open() -> int:
        ...

    @wp.func_native(_SHARED_ADD.format(T=T, adds="    atomicAdd(s + i, v);"))
    def shared_add(address: int, i: int, v: scalar):
        ...

    @wp.func_native(_SHARED_ADD.format(T=T, adds="\n".join(
        f"    atomicAdd(s + i + {k * region_nodes}, v.c[{k}]);" for k in range(3))))
    def shared_add_vec3(address: int, i: int, v: vec3):
        ...

    @wp.func_native(_SHARED_GET.format(T=T))
    def shared_get(address: int, i: int) -> scalar:
        ...

    @wp.func_native(_BLOCK_SYNC)
    def block_sync():
        ...

    return shared_open, shared_add, shared_add_vec3, shared_get, block_sync


def _stencil_order_funcs(prec: Precision, shape: ShapeFunction, rotated: bool):
    """``wp.func``s (lane_rotation, axis_step) for the order in which a scatter visits a
    particle's stencil nodes: ``axis_step(W, G, j0, r)`` gives the ``j0``-th node visited along
    an axis, j, with its weight W[j] and derivative G[j]. Not ``rotated``: the plain order
    (rotation 0, j = j0). ``rotated``: particle ``p`` starts at stencil node (ra, rc, rd), the
    digits of ``p mod stencil³`` in base ``stencil``, and steps through the stencil cyclically
    along each axis, so the stencil³ consecutive particles of one cell each start at a different
    node; the weights are then read at a run-time index by selects (a dynamic index into a
    vector held in registers would send it to local memory on CUDA)."""
    scalar = prec.scalar
    S = shape.stencil
    vecS = wp.types.vector(length=S, dtype=scalar)

    @wp.func
    def lane_rotation(p: int):
        if wp.static(rotated):
            k = p % (S * S * S)
            return k // (S * S), (k // S) % S, k % S
        return 0, 0, 0

    @wp.func
    def axis_step(W: vecS, G: vecS, j0: int, r: int):
        if wp.static(rotated):
            j = j0 + r
            if j >= S:
                j -= S
            w = W[0]
            dw = G[0]
            for i in range(1, S):
                if j == i:
                    w = W[i]
                    dw = G[i]
            return j, w, dw
        return j0, W[j0], G[j0]

    return lane_rotation, axis_step


def _moment_func(prec: Precision, shape: ShapeFunction):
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


def _scale_columns(prec: Precision):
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


class BlockRegion(tuple):
    """Shape (nx, ny, nz) of the node region a thread block of :func:`make_p2g` sums
    in shared memory, and its offset from the block's first particle's stencil base."""

    @staticmethod
    def for_block(block_dim: int, stencil: int, particles_per_cell: int, nodes: tuple[int, int, int],
                  max_nodes: int | None = None) -> "BlockRegion":
        """The region for ``block_dim`` consecutive particles sorted by cell (z fastest, then y,
        then x: the key of :mod:`warpmpm.sorting`), ``particles_per_cell`` to a cell, on a
        padded grid of ``nodes``: one node of slack before the first stencil and after the
        last along every axis (particles drift between sorts), the cells a block spans along z,
        and, where that covers all of z, the rows it spans along y. Particles whose stencil
        leaves the region are scattered straight to the grid, so any region is correct; a
        good one only makes that rare. ``max_nodes`` caps the region's node count (the
        shared memory a block may take): y-rows, then z-nodes, are dropped until it fits."""
        cells = -(-int(block_dim) // max(1, int(particles_per_cell)))  # cells a block spans
        rz = stencil + 1 + cells
        ry = stencil + 2
        if rz >= nodes[2]:  # a block spans whole z-rows: take all of z, and the rows along y
            rz = nodes[2]
            ry = min(nodes[1], stencil + 2 + -(-cells // max(1, nodes[2] - 1)))
        rx = min(nodes[0], stencil + 2)
        ry = min(ry, nodes[1])
        if max_nodes is not None:
            while rx * ry * rz > max_nodes and ry > min(nodes[1], stencil + 2):
                ry -= 1
            while rx * ry * rz > max_nodes and rz > min(nodes[2], stencil + 2):
                rz -= 1
            if rx * ry * rz > max_nodes:
                raise ValueError(f"a block-summed scatter needs at least {rx * ry * rz} nodes of shared memory, "
                                 f"more than the {max_nodes} allowed: use scatter='atomic'")
        return BlockRegion((int(rx), int(ry), int(rz)))


@functools.cache
def _node_sum_struct(prec: Precision, with_mass: bool, with_force: bool):
    """A node's partial sums in shared memory: mass (if scattered), momentum, force (if fused)."""
    ann = {"p": prec.vec3}
    if with_mass:
        ann["m"] = prec.scalar
    if with_force:
        ann["f"] = prec.vec3
    cls = type(f"NodeSum_{prec.name}_{int(with_mass)}{int(with_force)}", (), {"__annotations__": ann,
                                                                            "__module__": __name__})
    return wp.struct(cls)


@functools.cache
def make_p2g(prec: Precision, shape: ShapeFunction, with_mass: bool, with_force: bool = False, affine: bool = False,
             region: BlockRegion | None = None, rotated: bool = False, warp_sum: bool = False,
             native_block: bool = False, packed: bool = False):
    """Scatter of mass (Eq. 4, when ``with_mass``) and momentum (Eq. 5) to the nodes and,
    when ``with_force``, of the internal force −Σ_p ∇S_vp·σ_p V_p (Eq. 9) in the same pass
    (allowed when no stress update comes between the two scatters, as in USL and MUSL).

    ``affine`` (APIC): the momentum is that of the particle's affine velocity field,
    p_v = Σ_p S_vp m_p (v_p + B_p D_p⁻¹ (x_v − x_p)), with B_p the stored affine matrix
    (velocity × length) and D_p = Σ_v S_vp (x_v − x_p)⊗(x_v − x_p) at the current position.

    ``region`` None: one global atomic per particle, node and component (launch over the
    ``n`` particles). A :class:`BlockRegion`: the contributions of a thread block's particles
    are first summed in shared memory (launch with ``dim`` a multiple of ``block_dim``; threads
    past the last particle contribute nothing). With the particles sorted by cell a block's
    particles touch a small region of nodes: the block sums its contributions to the nodes of
    a ``region``-shaped box (anchored one node before the stencil of the block's first particle)
    with shared-memory atomics, then adds each non-zero node sum to the grid with one global
    atomic per component. A contribution outside the box goes straight to the grid. The sums
    are the atomic ones up to the order of the floating-point additions. On the CPU (one thread
    a block unless ``wp.config.enable_cpu_blocks``) each particle sums only its own stencil.

    ``rotated``: each particle visits its stencil nodes in an order rotated by its index
    (:func:`_stencil_order_funcs`), so that sorted particles of one cell, in neighbouring lanes
    of a GPU warp, add to different nodes at each step instead of all to the same one (same-address
    atomics in one warp serialise, in global and in shared memory). Same sums up to the order of
    the additions. The solver builds the plain order: the rotated one is not yet timed on a GPU.

    ``warp_sum`` (atomic scatter, plain order): at each stencil node, the lanes of a GPU warp
    that add to the same node in consecutive lanes (sorted particles of one cell) first sum
    their contributions with warp shuffles, and only the last of them adds the sum to the grid
    (:func:`_warp_segment_funcs`): about one global atomic per cell and node instead of one per
    particle and node. Unsorted, every lane is its own segment (the plain atomic scatter, plus
    the shuffles). On the CPU it is the plain atomic scatter. The lanes of a segment are those of
    one stencil base (cell), so the segments are found once a particle and serve all its nodes.

    ``native_block`` (with a ``region``): the block's sums live in a static shared-memory array
    (:func:`_shared_sum_funcs`) instead of a Warp tile: two block barriers a scatter instead of
    one after every stencil node's ``tile_scatter_add``. Same sums up to the order of additions.

    ``packed`` (float32, ``with_mass``): ``grid_p`` and ``grid_m`` are the two views of one vec4
    array and ``grid_f`` the vec3 view of another (:func:`packed_views`): a node sum reaches the
    grid as 2 vector reductions (:func:`grid_add_packed`) instead of 7 scalar ones.

    The grid arrays are flat views (C order) of the padded grid of ``nodes`` nodes a side
    (:func:`node_index`). Particles outside the grid are skipped and counted in ``status``. Without ``with_mass``
    it re-scatters momentum only (MUSL's re-mapping). Arguments a variant does not use may be None.
    """
    scalar, vec3, mat33 = prec.scalar, prec.vec3, prec.mat33
    S = shape.stencil
    stencil_base, stencil_inside = _stencil_helpers(prec, shape)
    inv_moments = _moment_func(prec, shape)
    NodeSum = _node_sum_struct(prec, with_mass, with_force)
    axis_weights = _axis_weights_func(prec, shape, with_force)
    lane_rotation, axis_step = _stencil_order_funcs(prec, shape, rotated)
    block = region is not None
    native = bool(native_block)
    if native and not block:
        raise ValueError("make_p2g: native_block sums a block region in shared memory; pass a region")
    if warp_sum and (block or rotated):
        raise ValueError("make_p2g: warp_sum sums the lanes of one node in the plain stencil order, "
                         "without a block region (region=None, rotated=False)")
    if packed and (prec.name != "float32" or not with_mass):
        raise ValueError("make_p2g: a packed grid holds float32 mass and momentum together; "
                         "pass packed=False for float64 or a momentum-only scatter")
    segment, segment_sum, segment_sum_vec3 = _warp_segment_funcs(prec)
    grid_add, grid_add_vec3 = _grid_add_funcs(prec)
    RX, RY, RZ = (int(r) for r in region) if block else (1, 1, 1)
    R = RX * RY * RZ
    tile = block and not native
    # components of a node sum, in the native array's order: momentum, mass, force
    KP, KM, KF = 0, 3, 3 + int(with_mass)
    shared_open, shared_add, shared_add_vec3, shared_get, block_sync = _shared_sum_funcs(
        prec, R, 3 + int(with_mass) + 3 * int(with_force))

    @wp.func
    def add_to_grid(grid_m: wp.array(dtype=scalar), grid_p: wp.array(dtype=vec3), grid_f: wp.array(dtype=vec3),
                    g: int, s: NodeSum):
        # a node sum (one particle's, a warp segment's or a block's) to node g of the grid
        if wp.static(packed):
            grid_add_packed(grid_p, g, s.p, s.m)
            if wp.static(with_force):
                grid_add_packed_xyz(grid_f, g, s.f)
        else:
            if wp.static(with_mass):
                grid_add(grid_m, g, s.m)
            grid_add_vec3(grid_p, g, s.p)
            if wp.static(with_force):
                grid_add_vec3(grid_f, g, s.f)

    @wp.func
    def shared_get_vec3(sh: int, i: int):
        # the vec3 shared_add_vec3 adds at value i (components R apart)
        return vec3(shared_get(sh, i), shared_get(sh, i + R), shared_get(sh, i + 2 * R))

    @wp.kernel(**_KERNEL)
    def p2g(
        x: wp.array(dtype=vec3),
        v: wp.array(dtype=vec3),
        m: wp.array(dtype=scalar),
        sigma: wp.array(dtype=mat33),
        vol: wp.array(dtype=scalar),
        aff: wp.array(dtype=mat33),
        n: int,
        origin: vec3,
        inv_dx: scalar,
        nodes: wp.vec3i,
        grid_m: wp.array(dtype=scalar),
        grid_p: wp.array(dtype=vec3),
        grid_f: wp.array(dtype=vec3),
        status: wp.array(dtype=wp.int32),
    ):
        p = wp.tid()
        lane = int(0)
        bd = int(1)
        o = wp.vec3i(0, 0, 0)
        sh = int(-1)  # the native array's address; −1: none (CPU, or not native)
        if wp.static(block):
            if wp.static(tile):
                acc = wp.tile_zeros(shape=R, dtype=NodeSum, storage="shared")
            else:
                sh = shared_open()
            bd = wp.block_dim()
            lane = p % bd
            # the box: anchored one node before the stencil base of the block's first particle
            xg0, b0 = stencil_base(x[wp.min(p - lane, n - 1)], origin, inv_dx)
            o = b0 - wp.vec3i(1, 1, 1)
            if RZ == nodes[2]:
                o = wp.vec3i(o[0], o[1], 0)
        active = p < n
        xg = vec3()
        b = wp.vec3i(0, 0, 0)
        if active:
            xg, b = stencil_base(x[p], origin, inv_dx)
            if not stencil_inside(xg, nodes):
                wp.atomic_add(status, STATUS_OUT_OF_GRID, 1)
                wp.atomic_min(status, STATUS_FIRST_OUT, p)
                active = False
                # a block's inactive lanes still run the stencil loop: keep its indices in range
                xg = vec3()
                b = wp.vec3i(0, 0, 0)
        if wp.static(not block and not warp_sum):
            if not active:
                return
        mp = scalar(0.0)
        mv = vec3()
        sv = mat33()
        mc = mat33()
        dx = scalar(1.0) / inv_dx
        base = node_index(b, nodes)
        if active:
            mp = m[p]
            mv = mp * v[p]
            if wp.static(with_force):
                sv = -vol[p] * sigma[p]
            if wp.static(affine):
                # m_p C_p = m_p B_p D_p⁻¹, applied to (x_v − x_p) = −t Δx per axis
                invd = inv_moments(xg, inv_dx)
                Bp = aff[p]
                for r in range(3):
                    for c in range(3):
                        mc[r, c] = mp * Bp[r, c] * invd[c] * dx
        Wx, Wy, Wz, Gx, Gy, Gz = axis_weights(xg, b, inv_dx)
        ra, rc, rd = lane_rotation(p)
        info = int(-1)
        if wp.static(warp_sum):
            # a cell's lanes form a segment at each of its nodes; an inactive lane keeps a key of its own
            key = base
            if not active:
                key = -1 - (p & 31)
            info = segment(key)
        # with a tile, every thread reaches every tile_scatter_add (a cooperative call)
        for a0 in range(S):
            a, wx, dwx = axis_step(Wx, Gx, a0, ra)
            for c0 in range(S):
                c, wy, dwy = axis_step(Wy, Gy, c0, rc)
                wxy = wx * wy
                for d0 in range(S):
                    d, wz, dwz = axis_step(Wz, Gz, d0, rd)
                    w = wxy * wz
                    s = NodeSum()
                    if wp.static(affine):
                        t = xg - vec3(scalar(b[0] + a), scalar(b[1] + c), scalar(b[2] + d))
                        s.p = w * (mv - mc * t)
                    else:
                        s.p = w * mv
                    if wp.static(with_mass):
                        s.m = w * mp
                    if wp.static(with_force):
                        s.f = sv * vec3(dwx * wy * wz, wx * dwy * wz, wxy * dwz)
                    local = False
                    idx = int(0)
                    if wp.static(block):
                        li = b[0] + a - o[0]
                        lj = b[1] + c - o[1]
                        lk = b[2] + d - o[2]
                        local = active and li >= 0 and li < RX and lj >= 0 and lj < RY and lk >= 0 and lk < RZ
                        if wp.static(native):
                            local = local and sh >= 0
                        if local:
                            idx = (li * RY + lj) * RZ + lk
                    g = stencil_node(base, a, c, d, nodes)
                    to_grid = active and not local  # a contribution straight to the grid
                    if wp.static(warp_sum):
                        s.p = segment_sum_vec3(s.p, info)
                        if wp.static(with_mass):
                            s.m = segment_sum(s.m, info)
                        if wp.static(with_force):
                            s.f = segment_sum_vec3(s.f, info)
                        to_grid = active and segment_tail(info)  # the segment's sum, from its last lane
                    if to_grid:
                        add_to_grid(grid_m, grid_p, grid_f, g, s)
                    if wp.static(tile):
                        wp.tile_scatter_add(acc, idx, s, local)
                    if wp.static(native):
                        if local:
                            shared_add_vec3(sh, idx + KP * R, s.p)
                            if wp.static(with_mass):
                                shared_add(sh, idx + KM * R, s.m)
                            if wp.static(with_force):
                                shared_add_vec3(sh, idx + KF * R, s.f)
        if wp.static(native):
            block_sync()
        if wp.static(block):
            # the block's node sums to the grid: one atomic per touched node and component
            j = lane
            if wp.static(native):
                if sh < 0:
                    j = R  # no array (CPU): every contribution went straight to the grid
            while j < R:
                e = NodeSum()
                if wp.static(tile):
                    e = acc[j]
                else:
                    e.p = shared_get_vec3(sh, j + KP * R)
                    if wp.static(with_mass):
                        e.m = shared_get(sh, j + KM * R)
                    if wp.static(with_force):
                        e.f = shared_get_vec3(sh, j + KF * R)
                g = node_index(o + wp.vec3i(j // (RY * RZ), (j // RZ) % RY, j % RZ), nodes)
                touched = e.p[0] != scalar(0.0) or e.p[1] != scalar(0.0) or e.p[2] != scalar(0.0)
                if wp.static(with_mass):
                    touched = touched or e.m != scalar(0.0)
                if wp.static(with_force):
                    touched = touched or e.f[0] != scalar(0.0) or e.f[1] != scalar(0.0) or e.f[2] != scalar(0.0)
                if touched:
                    add_to_grid(grid_m, grid_p, grid_f, g, e)
                j += bd

    return p2g

@functools.cache
def make_affine_from_gradient(prec: Precision, shape: ShapeFunction):
    """APIC initialisation, in place: B_p = C_p D_p from a velocity gradient C_p (D_p as in
    :func:`make_p2g`, at the particle's position)."""
    scalar, vec3, mat33 = prec.scalar, prec.vec3, prec.mat33
    inv_moments = _moment_func(prec, shape)

    @wp.kernel(**_KERNEL)
    def affine_from_gradient(x: wp.array(dtype=vec3), origin: vec3, inv_dx: scalar, aff: wp.array(dtype=mat33)):
        p = wp.tid()
        invd = inv_moments((x[p] - origin) * inv_dx, inv_dx)
        C = aff[p]
        B = mat33()
        for r in range(3):
            for c in range(3):
                B[r, c] = C[r, c] / invd[c]
        aff[p] = B

    return affine_from_gradient


@wp.func
def ghost_images(g: wp.vec3i, axis: int, n_axis: int, lo_mask: int, hi_mask: int):
    """For a ghost node g of the padded grid along ``axis``: the constraint mask of its face
    (−1 when g is no ghost), the face node f and the mirror node r (the image of g about f)."""
    c = g[axis]
    mask = int(-1)
    face = int(0)
    mirror = int(0)
    if c == 0:
        mask = lo_mask
        face = 1
        mirror = 2
    if c == n_axis - 1:
        mask = hi_mask
        face = n_axis - 2
        mirror = n_axis - 3
    f = g
    f[axis] = face
    r = g
    r[axis] = mirror
    return mask, f, r


@functools.cache
def make_fold(prec: Precision, with_mass: bool, with_second: bool = False):
    """Fold the ghost layer of one axis onto the grid (method of images, :mod:`warpmpm.shape`).

    Launched over the padded grid for ``axis`` (0, 1, 2) with ``lo_mask``/``hi_mask`` the
    velocity components constrained by the lower/upper face (bits 1, 2, 4; −1: a free face,
    whose ghost nodes stay ordinary nodes). The ghost node g mirrors node k across the face
    node f: mass goes to k (even); a vector component goes to k with sign +1 (even, a free
    component) or −1 (odd, a constrained one), and an odd component also puts 2× its value on
    f, so that every component's folded functions stay a partition of unity with
    Σ∇S = 0 (f is constrained in that component, so this only shows in its reaction).
    The ghost is zeroed. Scattered quantities fold this way: mass, momentum, internal force.
    Axes are folded one after another (x, y, z), which composes the tensor-product images.
    """
    scalar, vec3 = prec.scalar, prec.vec3

    @wp.func
    def fold_vector(grid: wp.array3d(dtype=vec3), g: wp.vec3i, mask: int, f: wp.vec3i, r: wp.vec3i):
        # ghost g onto its mirror r (sign −1 for a constrained component, which also puts 2× on
        # the face node f), then zero the ghost
        vg = grid[g[0], g[1], g[2]]
        to_r = vg
        to_f = vec3()
        for d in range(3):
            if (mask >> d) & 1:
                to_r[d] = -vg[d]
                to_f[d] = scalar(2.0) * vg[d]
        wp.atomic_add(grid, r[0], r[1], r[2], to_r)
        wp.atomic_add(grid, f[0], f[1], f[2], to_f)
        grid[g[0], g[1], g[2]] = vec3()

    @wp.kernel(**_KERNEL)
    def fold(
        axis: int,
        n_axis: int,
        lo_mask: int,
        hi_mask: int,
        grid_m: wp.array3d(dtype=scalar),
        grid_a: wp.array3d(dtype=vec3),
        grid_b: wp.array3d(dtype=vec3),
    ):
        i, j, k = wp.tid()
        mask, f, r = ghost_images(wp.vec3i(i, j, k), axis, n_axis, lo_mask, hi_mask)
        if mask < 0:
            return
        if wp.static(with_mass):
            wp.atomic_add(grid_m, r[0], r[1], r[2], grid_m[i, j, k])
            grid_m[i, j, k] = scalar(0.0)
        fold_vector(grid_a, wp.vec3i(i, j, k), mask, f, r)
        if wp.static(with_second):
            fold_vector(grid_b, wp.vec3i(i, j, k), mask, f, r)

    return fold


@functools.cache
def make_unfold(prec: Precision):
    """Give the ghost nodes of one axis their image velocities (the transpose of
    :func:`make_fold`): v_g = v_k for an even component, v_g = 2 v_f − v_k for an odd one
    (the reflection about the face velocity). Gathers and strain increments then read the
    padded grid with the uniform shape functions and see exactly the folded functions.
    Same arguments as the fold; axes are unfolded one after another (x, y, z)."""
    scalar, vec3 = prec.scalar, prec.vec3

    @wp.kernel(**_KERNEL)
    def unfold(axis: int, n_axis: int, lo_mask: int, hi_mask: int, grid_v: wp.array3d(dtype=vec3)):
        i, j, k = wp.tid()
        mask, f, r = ghost_images(wp.vec3i(i, j, k), axis, n_axis, lo_mask, hi_mask)
        if mask < 0:
            return
        vf = grid_v[f[0], f[1], f[2]]
        out = grid_v[r[0], r[1], r[2]]
        for d in range(3):
            if (mask >> d) & 1:
                out[d] = scalar(2.0) * vf[d] - out[d]
        grid_v[i, j, k] = out

    return unfold



def _axis_bits(axes) -> int:
    """Bit a set for each true entry of ``axes`` (three bools): a compile-time constant."""
    return sum(1 << a for a in range(3) if axes[a])

@functools.cache
def make_periodic_fold(prec: Precision, with_mass: bool, with_second: bool = False):
    """Identify the upper face's nodes of a periodic ``axis`` with the lower face's (linear hat,
    no ghost layer): each scattered quantity at node (.., n, ..) is added to node (.., 0, ..) and
    zeroed, so the image node carries no mass and the ledger's node sums count each node once.
    Launched over the face (the grid's node counts with ``axis`` set to 1); axes are folded one
    after another, which composes at edges and corners."""
    scalar, vec3 = prec.scalar, prec.vec3

    @wp.kernel(**_KERNEL)
    def periodic_fold(
        axis: int,
        n_axis: int,
        grid_m: wp.array3d(dtype=scalar),
        grid_a: wp.array3d(dtype=vec3),
        grid_b: wp.array3d(dtype=vec3),
    ):
        i, j, k = wp.tid()
        img = wp.vec3i(i, j, k)
        img[axis] = n_axis - 1
        c = wp.vec3i(i, j, k)
        c[axis] = 0
        if wp.static(with_mass):
            grid_m[c[0], c[1], c[2]] = grid_m[c[0], c[1], c[2]] + grid_m[img[0], img[1], img[2]]
            grid_m[img[0], img[1], img[2]] = scalar(0.0)
        grid_a[c[0], c[1], c[2]] = grid_a[c[0], c[1], c[2]] + grid_a[img[0], img[1], img[2]]
        grid_a[img[0], img[1], img[2]] = vec3()
        if wp.static(with_second):
            grid_b[c[0], c[1], c[2]] = grid_b[c[0], c[1], c[2]] + grid_b[img[0], img[1], img[2]]
            grid_b[img[0], img[1], img[2]] = vec3()

    return periodic_fold


@functools.cache
def make_periodic_unfold(prec: Precision):
    """The transpose of :func:`make_periodic_fold`: the image nodes of a periodic axis take the
    velocities of the nodes they stand for, so gathers read the periodic field."""
    vec3 = prec.vec3

    @wp.kernel(**_KERNEL)
    def periodic_unfold(axis: int, n_axis: int, grid_v: wp.array3d(dtype=vec3)):
        i, j, k = wp.tid()
        img = wp.vec3i(i, j, k)
        img[axis] = n_axis - 1
        c = wp.vec3i(i, j, k)
        c[axis] = 0
        grid_v[img[0], img[1], img[2]] = grid_v[c[0], c[1], c[2]]

    return periodic_unfold


@functools.cache
def make_wrap_positions(prec: Precision, periodic: tuple[bool, bool, bool]):
    """Bring positions that left the domain along a periodic axis back into [lower, upper)
    (length): x ← x − L floor((x − lower)/L), L the domain's extent along the axis."""
    scalar, vec3 = prec.scalar, prec.vec3
    PERIODIC = _axis_bits(periodic)

    @wp.kernel(**_KERNEL)
    def wrap_positions(x: wp.array(dtype=vec3), lower: vec3, extent: vec3, inv_dx: scalar, cells: vec3):
        p = wp.tid()
        xp = x[p]
        for a in range(3):
            if (PERIODIC >> a) & 1:
                u = xp[a] - lower[a]
                u = u - extent[a] * wp.floor(u / extent[a])
                if u >= extent[a]:  # rounding of a tiny negative u
                    u = u - extent[a]
                if u < scalar(0.0):
                    u = scalar(0.0)
                xa = lower[a] + u
                # p2g's in-grid test, evaluated as stencil_base does: lower + u may round onto the upper face
                if not ((xa - lower[a]) * inv_dx < cells[a]):
                    xa = lower[a]
                xp[a] = xa
        x[p] = xp

    return wrap_positions


def _bc_funcs(prec: Precision):
    scalar, vec3 = prec.scalar, prec.vec3

    @wp.func
    def impose_velocity(v: vec3, mask: int, vbc: vec3):
        out = v
        for d in range(3):
            if (mask >> d) & 1:
                out[d] = vbc[d]
        return out

    @wp.func
    def impose_zero(a: vec3, mask: int):
        out = a
        for d in range(3):
            if (mask >> d) & 1:
                out[d] = scalar(0.0)
        return out

    return impose_velocity, impose_zero


@functools.cache
def make_grid_velocity(prec: Precision, has_bc: bool, with_ledger: bool = False):
    """Node velocity v = p / m (Eq. 6), in place over the momentum array, then the
    prescribed components. Nodes with m ≤ ``m_tiny`` get v = 0 (guard for tiny node mass:
    such a node is touched only by the far tail of a shape function). With ``with_ledger``,
    books ``bc_p2g`` = Σ v·(p − m v) over constrained nodes (see :mod:`warpmpm.energy`)."""
    scalar, vec3 = prec.scalar, prec.vec3
    impose_velocity, _ = _bc_funcs(prec)
    f64 = wp.float64

    @wp.kernel(**_KERNEL)
    def grid_velocity(
        grid_m: wp.array3d(dtype=scalar),
        grid_v: wp.array3d(dtype=vec3),
        m_tiny: scalar,
        bc_mask: wp.array3d(dtype=wp.int32),
        bc_vel: wp.array3d(dtype=vec3),
        ledger: wp.array2d(dtype=wp.float64),
    ):
        i, j, k = wp.tid()
        m = grid_m[i, j, k]
        pv = grid_v[i, j, k]
        v = vec3()
        if m > m_tiny:
            v = pv / m
        if wp.static(has_bc):
            mask = bc_mask[i, j, k]
            v = impose_velocity(v, mask, bc_vel[i, j, k])
            if wp.static(with_ledger):
                if mask != 0:
                    r = (i * grid_m.shape[1] * grid_m.shape[2] + j * grid_m.shape[2] + k) % ledger.shape[0]
                    ledger_add(ledger, r, E.BC_P2G, f64(wp.dot(v, pv - m * v)))
        grid_v[i, j, k] = v

    return grid_velocity


@functools.cache
def make_p2g_force(prec: Precision, shape: ShapeFunction, rotated: bool = False):
    """Scatter of internal force f_v = −Σ_p ∇S_vp · σ_p V_p (Eq. 9). ``rotated``: as for
    :func:`make_p2g`."""
    scalar, vec3 = prec.scalar, prec.vec3
    mat33 = prec.mat33
    S = shape.stencil
    stencil_base, stencil_inside = _stencil_helpers(prec, shape)
    axis_weights = _axis_weights_func(prec, shape, True)
    lane_rotation, axis_step = _stencil_order_funcs(prec, shape, rotated)
    _, grid_add_vec3 = _grid_add_funcs(prec)

    @wp.kernel(**_KERNEL)
    def p2g_force(
        x: wp.array(dtype=vec3),
        sigma: wp.array(dtype=mat33),
        vol: wp.array(dtype=scalar),
        origin: vec3,
        inv_dx: scalar,
        nodes: wp.vec3i,
        grid_f: wp.array(dtype=vec3),
    ):
        p = wp.tid()
        xg, b = stencil_base(x[p], origin, inv_dx)
        if not stencil_inside(xg, nodes):
            return
        sv = -vol[p] * sigma[p]
        base = node_index(b, nodes)
        Wx, Wy, Wz, Gx, Gy, Gz = axis_weights(xg, b, inv_dx)
        ra, rc, rd = lane_rotation(p)
        for a0 in range(S):
            a, wx, dwx = axis_step(Wx, Gx, a0, ra)
            for c0 in range(S):
                c, wy, dwy = axis_step(Wy, Gy, c0, rc)
                for d0 in range(S):
                    d, wz, dwz = axis_step(Wz, Gz, d0, rd)
                    grad = vec3(dwx * wy * wz, wx * dwy * wz, wx * wy * dwz)
                    grid_add_vec3(grid_f, stencil_node(base, a, c, d, nodes), sv * grad)

    return p2g_force


@functools.cache
def make_grid_update(prec: Precision, has_bc: bool, with_ledger: bool):
    """Node update: a = f/m + g (Eq. 10, uniform body acceleration g), v¹ = v⁰ + aΔt (Eq. 11),
    written in place over the force array; prescribed components keep their velocity and
    get zero acceleration. With ``ledger``, adds the grid terms of the energy ledger:
    kinetic energy before/after (Eq. 20), ½Σ m_v|Δv_v|² (Eq. 24, first sum), the work of the
    body force and of the boundary reactions, and Σ Δv_v·f_ext Δt."""
    scalar, vec3 = prec.scalar, prec.vec3
    _, impose_zero = _bc_funcs(prec)
    f64 = wp.float64

    @wp.kernel(**_KERNEL)
    def grid_update(
        grid_m: wp.array3d(dtype=scalar),
        grid_v0: wp.array3d(dtype=vec3),
        grid_fv: wp.array3d(dtype=vec3),
        dt_arr: wp.array(dtype=scalar),
        gravity: vec3,
        m_tiny: scalar,
        bc_mask: wp.array3d(dtype=wp.int32),
        ledger: wp.array2d(dtype=wp.float64),
        ledger_row: wp.array(dtype=wp.int32),
    ):
        i, j, k = wp.tid()
        dt = dt_arr[0]
        m = grid_m[i, j, k]
        v0 = grid_v0[i, j, k]
        if m <= m_tiny:
            grid_fv[i, j, k] = v0
            return
        f = grid_fv[i, j, k]
        a = f / m + gravity
        if wp.static(has_bc):
            a = impose_zero(a, bc_mask[i, j, k])
        dv = a * dt
        v1 = v0 + dv
        grid_fv[i, j, k] = v1
        if wp.static(with_ledger):
            r = (i * grid_m.shape[1] * grid_m.shape[2] + j * grid_m.shape[2] + k) % ledger.shape[0]  # bucket
            fext_dt = (m * dt) * gravity
            vbar = scalar(0.5) * (v0 + v1)
            # reaction impulse of the constraints: what the node got beyond f + f_ext
            reac_dt = m * dv - dt * f - fext_dt
            half = f64(0.5)
            ledger_add(ledger, r, E.KE_GRID0, half * f64(m) * f64(wp.dot(v0, v0)))
            ledger_add(ledger, r, E.KE_GRID1, half * f64(m) * f64(wp.dot(v1, v1)))
            ledger_add(ledger, r, E.GRID_DV2, half * f64(m) * f64(wp.dot(dv, dv)))
            ledger_add(ledger, r, E.W_EXT, f64(wp.dot(fext_dt, vbar)))
            ledger_add(ledger, r, E.W_BC, f64(wp.dot(reac_dt, vbar)))
            ledger_add(ledger, r, E.G_EXT, f64(wp.dot(dv, fext_dt)))

    return grid_update


def _gather_func(prec: Precision, shape: ShapeFunction, want_dvp: bool, want_v0bar: bool, want_grad0: bool,
                 want_grad1: bool, want_affine: bool, want_spread: bool):
    """``wp.func`` gathering, at one particle (grid coordinate ``xg``, stencil base ``b``):
    Σ S v¹ (Eq. 12) always, and as wanted: Σ S (v¹ − v⁰) (Eqs. 13, 23), Σ S v⁰, the velocity
    gradients Σ v⁰ ⊗ ∇S and Σ v¹ ⊗ ∇S (Eqs. 7, 14), APIC's Σ S v¹ ⊗ (x_v − x_p), and the
    spread Σ S |u(x_v) − v⁰_v|² of the particle's field u(x) = ``u_v`` + ``u_c`` (x − x_p)
    about the node velocities (ledger ``pic_start``)."""
    scalar, vec3, mat33 = prec.scalar, prec.vec3, prec.mat33
    S = shape.stencil
    need_dw = want_grad0 or want_grad1
    axis_weights = _axis_weights_func(prec, shape, need_dw)

    @wp.func
    def gather(xg: vec3, b: wp.vec3i, inv_dx: scalar, nodes: wp.vec3i, grid_v0: wp.array(dtype=vec3),
               grid_v1: wp.array(dtype=vec3), u_v: vec3, u_c: mat33):
        dx = scalar(1.0) / inv_dx
        base = node_index(b, nodes)
        vsum = vec3()
        dvp = vec3()
        v0bar = vec3()
        grad0 = mat33()
        grad1 = mat33()
        bsum = mat33()
        spread = scalar(0.0)
        Wx, Wy, Wz, Gx, Gy, Gz = axis_weights(xg, b, inv_dx)
        for a in range(S):
            wx = Wx[a]
            dwx = Gx[a]
            for c in range(S):
                wy = Wy[c]
                dwy = Gy[c]
                for d in range(S):
                    wz = Wz[d]
                    w = wx * wy * wz
                    g = stencil_node(base, a, c, d, nodes)
                    nv0 = grid_v0[g]
                    nv1 = grid_v1[g]
                    vsum += w * nv1
                    if wp.static(want_dvp):
                        dvp += w * (nv1 - nv0)
                    if wp.static(want_v0bar):
                        v0bar += w * nv0
                    if wp.static(need_dw):
                        grad = vec3(dwx * wy * wz, wx * dwy * wz, wx * wy * Gz[d])
                        if wp.static(want_grad0):
                            grad0 += wp.outer(nv0, grad)
                        if wp.static(want_grad1):
                            grad1 += wp.outer(nv1, grad)
                    if wp.static(want_affine or want_spread):
                        rv = (vec3(scalar(b[0] + a), scalar(b[1] + c), scalar(b[2] + d)) - xg) * dx  # x_v − x_p
                        if wp.static(want_affine):
                            bsum += w * wp.outer(nv1, rv)
                        if wp.static(want_spread):
                            du = u_v + u_c * rv - nv0
                            spread += w * wp.dot(du, du)
        return vsum, dvp, v0bar, grad0, grad1, bsum, spread

    return gather


def _residual_func(prec: Precision, shape: ShapeFunction):
    """``wp.func``: Σ S |v¹_v − u(x_v)|² of the gather's fit u(x) = ``u_v`` + ``u_c``(x − x_p)
    to the node velocities (ledger ``pic_end``; a second pass over the stencil)."""
    scalar, vec3, mat33 = prec.scalar, prec.vec3, prec.mat33
    S = shape.stencil
    axis_weights = _axis_weights_func(prec, shape, False)

    @wp.func
    def residual(xg: vec3, b: wp.vec3i, inv_dx: scalar, nodes: wp.vec3i, grid_v1: wp.array(dtype=vec3), u_v: vec3,
                 u_c: mat33):
        dx = scalar(1.0) / inv_dx
        base = node_index(b, nodes)
        res = scalar(0.0)
        Wx, Wy, Wz, Gx, Gy, Gz = axis_weights(xg, b, inv_dx)
        for a in range(S):
            for c in range(S):
                for d in range(S):
                    w = Wx[a] * Wy[c] * Wz[d]
                    rv = (vec3(scalar(b[0] + a), scalar(b[1] + c), scalar(b[2] + d)) - xg) * dx  # x_v − x_p
                    du = grid_v1[stencil_node(base, a, c, d, nodes)] - u_v - u_c * rv
                    res += w * wp.dot(du, du)
        return res

    return residual


def _g2p_point_func(prec: Precision, shape: ShapeFunction, transfer: str, with_ledger: bool, want_grad1: bool,
                    track_vmax: bool, remove_out: bool, track_error: bool = False, periodic: tuple = (False, False, False)):
    """``wp.func`` doing the gather at one particle: the transfer's new velocity, x¹, the
    ledger's point terms and the removal of a particle leaving the grid. Returns (removed, ∇v¹).

    Transfers (:data:`TRANSFERS`): ``flip`` v¹_p = v⁰_p + Σ S Δv (Eq. 13); ``pic``
    v¹_p = Σ S v¹; ``blend`` α(v⁰_p + Σ S Δv) + (1 − α) Σ S v¹ with α = ``alpha``; ``apic``
    v¹_p = Σ S v¹ and B¹_p = Σ S v¹ ⊗ (x_v − x⁰_p). Always x¹ = x⁰ + Σ S v¹ Δt (Eq. 12); x¹ is
    written to a second array, so later stages of the step still see S_vp at x⁰.

    Ledger (``with_ledger``): point kinetic energies (Eq. 21; with APIC plus
    ½m tr(B D⁻¹ Bᵀ), D at x⁰ before and at x¹ after), ½ m_p|Σ S Δv|² (Eq. 24, second sum),
    Eq. 34's −½ σ:(Δε⁰+Δε¹) V with the force-making stress (the one on the particle now),
    momentum, and for PIC/blend/APIC the terms of :func:`warpmpm.energy.interpolation_node_form`.
    ``remove_out``: a particle whose new position leaves the grid is removed (mass, volume,
    velocity, stress and affine matrix zeroed, position frozen at x⁰), its mass, momentum,
    kinetic and strain energy booked in the ledger's ``removed_*`` columns.

    ``track_error`` (FLIP, with the ledger): each particle's share of the total error (Eq. 17)
    accumulates in ``energy_p[n + p]`` (``energy_p`` then holds 2n values; its first half is
    Σ ΔSE_p from the stress update). With m_v = Σ_p S_vp m_p, Eq. 24 splits into the shares
    ι_p = ½ m_p (Σ_v S_vp |Δv_v|² − |Σ_v S_vp Δv_v|²) ≥ 0 (Jensen), and Eq. 35 into
    α_p = ½ σ_f:(Δε⁰+Δε¹) V_p − ΔSE_p; e_p = −ι_p − α_p sums over p to ΔE_error exactly."""
    scalar, vec3, mat33 = prec.scalar, prec.vec3, prec.mat33
    PERIODIC = _axis_bits(periodic)  # a periodic axis has no outside
    S_ERR = shape.stencil
    err_weights = _axis_weights_func(prec, shape, False)
    if track_error and not (with_ledger and transfer == "flip"):
        raise ValueError("per-particle energy errors need the energy ledger and the FLIP transfer")
    if transfer not in TRANSFERS:
        raise ValueError(f"unknown transfer kind {transfer!r}: one of {TRANSFERS}")
    apic = transfer == "apic"
    is_finite = _finite_func(prec)
    non_flip = transfer != "flip"
    stencil_base, stencil_inside = _stencil_helpers(prec, shape)
    inv_moments = _moment_func(prec, shape)
    scale_columns, affine_energy = _scale_columns(prec)
    want_dvp = transfer in ("flip", "blend") or with_ledger
    want_v0bar = transfer == "blend" and with_ledger
    gather = _gather_func(prec, shape, want_dvp, want_v0bar, with_ledger, with_ledger or want_grad1, apic,
                          with_ledger and non_flip)
    residual = _residual_func(prec, shape)
    f64 = wp.float64

    @wp.func
    def g2p_point(
        p: int, xp: vec3, xg: vec3, b: wp.vec3i, dt: scalar, alpha: scalar, origin: vec3, inv_dx: scalar,
        nodes: wp.vec3i, x1: wp.array(dtype=vec3), v: wp.array(dtype=vec3), m: wp.array(dtype=scalar),
        vol: wp.array(dtype=scalar), sigma: wp.array(dtype=mat33), aff: wp.array(dtype=mat33),
        grid_v0: wp.array(dtype=vec3), grid_v1: wp.array(dtype=vec3), vmax: wp.array(dtype=scalar),
        energy_p: wp.array(dtype=wp.float64), step: wp.array(dtype=wp.int32), ledger: wp.array2d(dtype=wp.float64),
        status: wp.array(dtype=wp.int32),
    ):
        vp0 = v[p]
        B0 = mat33()
        C0 = mat33()
        invd0 = vec3()
        if wp.static(apic):
            B0 = aff[p]
            invd0 = inv_moments(xg, inv_dx)
            C0 = scale_columns(B0, invd0)
        vsum, dvp, v0bar, grad0, grad1, B1, spread = gather(xg, b, inv_dx, nodes, grid_v0, grid_v1, vp0, C0)
        vp1 = vsum
        if wp.static(transfer == "flip"):
            vp1 = vp0 + dvp
        if wp.static(transfer == "blend"):
            vp1 = alpha * (vp0 + dvp) + (scalar(1.0) - alpha) * vsum
        xp1 = xp + dt * vsum
        removed = False
        if wp.static(remove_out):
            xg1, b1 = stencil_base(xp1, origin, inv_dx)
            for a in range(3):  # wrap_positions brings x back along a periodic axis
                if (PERIODIC >> a) & 1:
                    xg1[a] = scalar(0.5)
            removed = not stencil_inside(xg1, nodes)
        if removed:
            x1[p] = xp
            v[p] = vec3()
        else:
            x1[p] = xp1
            v[p] = vp1
        if wp.static(apic):
            if removed:
                aff[p] = mat33()
            else:
                aff[p] = B1
        if not is_finite(wp.dot(xp1, xp1) + wp.dot(vp1, vp1)):  # any NaN/Inf component, one test
            wp.atomic_add(status, STATUS_NONFINITE, 1)
            wp.atomic_min(status, STATUS_FIRST_NONFINITE, p)
            wp.atomic_min(status, STATUS_NONFINITE_STEP, step[0])
        if wp.static(track_vmax):
            wp.atomic_max(vmax, 0, wp.length(vp1))
        if wp.static(with_ledger):
            r = p % ledger.shape[0]  # bucket
            half = f64(0.5)
            mp = f64(m[p])
            g = grad0 + grad1
            deps_sum = scalar(0.5) * (g + wp.transpose(g)) * dt
            ke0 = half * mp * f64(wp.dot(vp0, vp0))
            ke1 = half * mp * f64(wp.dot(vp1, vp1))
            if wp.static(apic):
                xnow = xp1
                if removed:
                    xnow = xp
                invd1 = inv_moments((xnow - origin) * inv_dx, inv_dx)
                ke0 += half * mp * f64(affine_energy(B0, invd0))
                ke1 += half * mp * f64(affine_energy(B1, invd1))
                ledger_add(ledger, r, E.AFFINE_DRIFT, half * mp * f64(affine_energy(B1, invd1 - invd0)))
            ledger_add(ledger, r, E.KE_POINTS0, ke0)
            ledger_add(ledger, r, E.KE_POINTS1, ke1)
            ledger_add(ledger, r, E.POINT_DV2, half * mp * f64(wp.dot(dvp, dvp)))
            eq34_share = half * f64(wp.ddot(sigma[p], deps_sum)) * f64(vol[p])
            ledger_add(ledger, r, E.DKE_GRID_EQ34, -eq34_share)
            if wp.static(track_error):
                s2 = scalar(0.0)
                Wx, Wy, Wz, Gx, Gy, Gz = err_weights(xg, b, inv_dx)
                base_e = node_index(b, nodes)
                for a in range(S_ERR):
                    for c in range(S_ERR):
                        wxy = Wx[a] * Wy[c]
                        for d in range(S_ERR):
                            w = wxy * Wz[d]
                            gn = stencil_node(base_e, a, c, d, nodes)
                            dvn = grid_v1[gn] - grid_v0[gn]
                            s2 += w * wp.dot(dvn, dvn)
                iota = half * mp * (f64(s2) - f64(wp.dot(dvp, dvp)))
                n_half = energy_p.shape[0] // 2
                energy_p[n_half + p] = energy_p[n_half + p] - iota - eq34_share
            if wp.static(non_flip):
                C1 = mat33()
                if wp.static(apic):
                    C1 = scale_columns(B1, invd0)
                ledger_add(ledger, r, E.PIC_START, half * mp * f64(spread))
                ledger_add(ledger, r, E.PIC_END, half * mp * f64(residual(xg, b, inv_dx, nodes, grid_v1, vsum, C1)))
            if wp.static(transfer == "blend"):
                dev = vp0 - v0bar
                ledger_add(ledger, r, E.FLIP_MEMORY, half * mp * f64(wp.dot(dev, dev)))
            if removed:
                ledger_add(ledger, r, E.REMOVED_MASS, mp)
                ledger_add(ledger, r, E.REMOVED_KE, ke1)
                ledger_add(ledger, r, E.REMOVED_SE, energy_p[p])
                ledger_add(ledger, r, E.REMOVED_PX, mp * f64(vp1[0]))
                ledger_add(ledger, r, E.REMOVED_PY, mp * f64(vp1[1]))
                ledger_add(ledger, r, E.REMOVED_PZ, mp * f64(vp1[2]))
            else:
                ledger_add(ledger, r, E.MOMENTUM_X, mp * f64(vp1[0]))
                ledger_add(ledger, r, E.MOMENTUM_Y, mp * f64(vp1[1]))
                ledger_add(ledger, r, E.MOMENTUM_Z, mp * f64(vp1[2]))
        if removed:
            wp.atomic_add(status, STATUS_REMOVED, 1)
            m[p] = scalar(0.0)
            vol[p] = scalar(0.0)
            sigma[p] = mat33()
        return removed, grad1

    return g2p_point


@functools.cache
def make_g2p(prec: Precision, shape: ShapeFunction, with_ledger: bool, track_vmax: bool = False,
             remove_out: bool = False, transfer: str = "flip", track_error: bool = False, periodic: tuple = (False, False, False)):
    """Gather: x¹ = x⁰ + Σ S v¹ Δt (Eq. 12) and the particle velocity by the ``transfer``
    (FLIP increments of Eq. 13 by default; see ``_g2p_point_func``). With ``with_ledger``:
    point kinetic energies (Eq. 21), ½Σ m_p|Δv_p|² (= ½Σ m_vv'Δv_v·Δv_v', Eq. 24 second sum),
    and the grid kinetic energy change written as Eq. 34, −½Σ σ:(Δε⁰+Δε¹)V with σ the stress
    on the particle now (the one that made the forces)."""
    vec3, mat33, scalar = prec.vec3, prec.mat33, prec.scalar
    stencil_base, stencil_inside = _stencil_helpers(prec, shape)
    g2p_point = _g2p_point_func(prec, shape, transfer, with_ledger, False, track_vmax, remove_out, track_error, periodic)

    @wp.kernel(**_KERNEL)
    def g2p(
        x0: wp.array(dtype=vec3),
        x1: wp.array(dtype=vec3),
        v: wp.array(dtype=vec3),
        aff: wp.array(dtype=mat33),
        grid_v0: wp.array(dtype=vec3),
        grid_v1: wp.array(dtype=vec3),
        origin: vec3,
        inv_dx: scalar,
        nodes: wp.vec3i,
        dt_arr: wp.array(dtype=scalar),
        alpha: scalar,
        m: wp.array(dtype=scalar),
        sigma: wp.array(dtype=mat33),
        vol: wp.array(dtype=scalar),
        vmax: wp.array(dtype=scalar),
        energy_p: wp.array(dtype=wp.float64),
        step: wp.array(dtype=wp.int32),
        ledger: wp.array2d(dtype=wp.float64),
        status: wp.array(dtype=wp.int32),
    ):
        p = wp.tid()
        dt = dt_arr[0]
        xp = x0[p]
        xg, b = stencil_base(xp, origin, inv_dx)
        if not stencil_inside(xg, nodes):
            x1[p] = xp  # already counted by p2g; left in place, the run stops with an error
            return
        if wp.static(remove_out):
            if m[p] <= scalar(0.0):  # removed earlier: frozen
                x1[p] = xp
                return
        g2p_point(p, xp, xg, b, dt, alpha, origin, inv_dx, nodes, x1, v, m, vol, sigma, aff, grid_v0, grid_v1,
                  vmax, energy_p, step, ledger, status)

    return g2p


def _voigt(prec: Precision):
    scalar = prec.scalar
    vec6 = wp.types.vector(6, scalar)

    @wp.func
    def voigt_strain(e: prec.mat33):
        # engineering shear strains, order 11, 22, 33, 23, 13, 12
        return vec6(e[0, 0], e[1, 1], e[2, 2], scalar(2.0) * e[1, 2], scalar(2.0) * e[0, 2], scalar(2.0) * e[0, 1])

    return voigt_strain


def _apply_stress_func(prec: Precision, update, params_type, update_volume: bool, with_ledger: bool,
                       track_energy: bool = False, strain_limit: float | None = None):
    """``wp.func`` applying one material update at particle p from its velocity gradient:
    Δε = sym(∇v)h, ΔW = skew(∇v)h (h = Δt × fraction), σ¹ = update(σ⁰, Δε, ΔW, ...)
    (Eqs. 8/15), V¹ = V⁰ det(I + ∇v h) unless volumes are held fixed, and the ledger's
    stress terms: ½(σ⁰V¹ + σ¹V⁰):Δε (Eq. 30; Eq. 31 when V¹ = V⁰), ½ Δε:L:Δε V⁰ into
    ledger column ``lform_col`` (``lform_early`` before the force scatter, ``lform_late``
    after; Eqs. 42, 50) and the dissipated energy (dissipation density × mean volume).
    ``track_energy``: also accumulate each particle's strain-energy increments in ``energy_p``
    (needed to book the energy of particles removed from the grid). A non-finite new stress
    is flagged in ``status``; with ``strain_limit``, so is a strain increment with Frobenius
    norm above it or a volume ratio det(I + ∇v h) ≤ 0 (the runaway guard)."""
    scalar, mat33 = prec.scalar, prec.mat33
    voigt_strain = _voigt(prec)
    is_finite = _finite_func(prec)
    f64 = wp.float64

    @wp.func
    def apply_stress(
        p: int, t: int, grad: mat33, h: scalar, sigma: wp.array(dtype=mat33), vol: wp.array(dtype=scalar),
        q: wp.array2d(dtype=scalar), params: params_type, energy_p: wp.array(dtype=wp.float64),
        step: wp.array(dtype=wp.int32), ledger: wp.array2d(dtype=wp.float64), lform_col: int,
        status: wp.array(dtype=wp.int32),
    ):
        gt = wp.transpose(grad)
        deps = scalar(0.5) * (grad + gt) * h
        dspin = scalar(0.5) * (grad - gt) * h
        s0 = sigma[p]
        s1, L, diss = update(params, s0, deps, dspin, h, q, t)
        sigma[p] = s1
        # one scalar test: a NaN or Inf in any component makes σ:σ non-finite
        if not is_finite(wp.ddot(s1, s1)):
            wp.atomic_add(status, STATUS_NONFINITE, 1)
            wp.atomic_min(status, STATUS_FIRST_NONFINITE, p)
            wp.atomic_min(status, STATUS_NONFINITE_STEP, step[0])
        jac = scalar(1.0)
        if wp.static(update_volume or strain_limit is not None):
            jac = wp.determinant(wp.identity(n=3, dtype=scalar) + grad * h)
        if wp.static(strain_limit is not None):
            if wp.ddot(deps, deps) > scalar(wp.static((strain_limit or 0.0) ** 2)) or jac <= scalar(0.0):
                wp.atomic_add(status, STATUS_RUNAWAY, 1)
                wp.atomic_min(status, STATUS_FIRST_RUNAWAY, p)
                wp.atomic_min(status, STATUS_RUNAWAY_STEP, step[0])
        v0 = vol[p]
        v1 = v0
        if wp.static(update_volume):
            v1 = v0 * jac
            vol[p] = v1
        if wp.static(with_ledger):
            r = p % ledger.shape[0]  # bucket
            half = f64(0.5)
            dse = half * (f64(wp.ddot(s0, deps)) * f64(v1) + f64(wp.ddot(s1, deps)) * f64(v0))
            e6 = voigt_strain(deps)
            ledger_add(ledger, r, E.DSE, dse)
            if wp.static(track_energy):
                energy_p[p] = energy_p[p] + dse
            ledger_add(ledger, r, lform_col, half * f64(wp.dot(e6, L * e6)) * f64(v0))
            ledger_add(ledger, r, E.DISSIPATION, f64(diss) * half * (f64(v0) + f64(v1)))

    return apply_stress


@functools.cache
def make_stress_update(prec: Precision, shape: ShapeFunction, update, params_type, update_volume: bool, with_ledger: bool,
                       track_energy: bool = False, strain_limit: float | None = None):
    """Strain increment from a node velocity field at x⁰ (Eq. 7 with v⁰, Eq. 14 with v¹, or
    MUSL's re-mapped velocities) and the material update (see ``_apply_stress_func``).

    Launched per body over its particle range ``[offset, offset + n)``; ``q`` holds that
    body's internal variables. ``fraction`` scales the increment (1, or ½ for split updates);
    ``lform_col`` is the ledger column of ½Δε:L:Δε V (``energy.LFORM_EARLY`` or ``LFORM_LATE``).
    """
    scalar, vec3, mat33 = prec.scalar, prec.vec3, prec.mat33
    S = shape.stencil
    stencil_base, stencil_inside = _stencil_helpers(prec, shape)
    axis_weights = _axis_weights_func(prec, shape, True)
    apply_stress = _apply_stress_func(prec, update, params_type, update_volume, with_ledger, track_energy,
                                      strain_limit)

    @wp.kernel(**_KERNEL)
    def stress_update(
        offset: int,
        x0: wp.array(dtype=vec3),
        grid_v: wp.array(dtype=vec3),
        origin: vec3,
        inv_dx: scalar,
        nodes: wp.vec3i,
        dt_arr: wp.array(dtype=scalar),
        fraction: scalar,
        sigma: wp.array(dtype=mat33),
        vol: wp.array(dtype=scalar),
        q: wp.array2d(dtype=scalar),
        params: params_type,
        energy_p: wp.array(dtype=wp.float64),
        step: wp.array(dtype=wp.int32),
        ledger: wp.array2d(dtype=wp.float64),
        lform_col: int,
        status: wp.array(dtype=wp.int32),
    ):
        t = wp.tid()
        dt = dt_arr[0]
        p = offset + t
        xg, b = stencil_base(x0[p], origin, inv_dx)
        if not stencil_inside(xg, nodes):
            return
        grad = mat33()
        base = node_index(b, nodes)
        Wx, Wy, Wz, Gx, Gy, Gz = axis_weights(xg, b, inv_dx)
        for a in range(S):
            for c in range(S):
                for d in range(S):
                    gw = vec3(Gx[a] * Wy[c] * Wz[d], Wx[a] * Gy[c] * Wz[d], Wx[a] * Wy[c] * Gz[d])
                    grad += wp.outer(grid_v[stencil_node(base, a, c, d, nodes)], gw)
        apply_stress(p, t, grad, dt * fraction, sigma, vol, q, params, energy_p, step, ledger, lform_col, status)

    return stress_update


@functools.cache
def make_g2p_stress(prec: Precision, shape: ShapeFunction, update, params_type, update_volume: bool, with_ledger: bool,
                    track_vmax: bool = False, remove_out: bool = False, transfer: str = "flip",
                    strain_limit: float | None = None, track_error: bool = False, periodic: tuple = (False, False, False)):
    """The gather (``make_g2p``) fused with a following stress update from v¹ (Eqs. 14-15,
    USL; the second half of USAVG): one pass over a body's particles evaluates the stencil
    once for x¹, v¹_p and ∇v¹ at x⁰. Same results as the two stages in sequence, to round-off."""
    vec3, mat33, scalar = prec.vec3, prec.mat33, prec.scalar
    stencil_base, stencil_inside = _stencil_helpers(prec, shape)
    g2p_point = _g2p_point_func(prec, shape, transfer, with_ledger, True, track_vmax, remove_out, track_error, periodic)
    apply_stress = _apply_stress_func(prec, update, params_type, update_volume, with_ledger,
                                      (remove_out or track_error) and with_ledger, strain_limit)

    @wp.kernel(**_KERNEL)
    def g2p_stress(
        offset: int,
        x0: wp.array(dtype=vec3),
        x1: wp.array(dtype=vec3),
        v: wp.array(dtype=vec3),
        aff: wp.array(dtype=mat33),
        grid_v0: wp.array(dtype=vec3),
        grid_v1: wp.array(dtype=vec3),
        origin: vec3,
        inv_dx: scalar,
        nodes: wp.vec3i,
        dt_arr: wp.array(dtype=scalar),
        alpha: scalar,
        fraction: scalar,
        m: wp.array(dtype=scalar),
        sigma: wp.array(dtype=mat33),
        vol: wp.array(dtype=scalar),
        q: wp.array2d(dtype=scalar),
        params: params_type,
        vmax: wp.array(dtype=scalar),
        energy_p: wp.array(dtype=wp.float64),
        step: wp.array(dtype=wp.int32),
        ledger: wp.array2d(dtype=wp.float64),
        lform_col: int,
        status: wp.array(dtype=wp.int32),
    ):
        t = wp.tid()
        dt = dt_arr[0]
        p = offset + t
        xp = x0[p]
        xg, b = stencil_base(xp, origin, inv_dx)
        if not stencil_inside(xg, nodes):
            x1[p] = xp
            return
        if wp.static(remove_out):
            if m[p] <= scalar(0.0):  # removed earlier: frozen
                x1[p] = xp
                return
        # Eq. 34 uses the force-making stress and the volume of the force scatter: before the update
        removed, grad1 = g2p_point(p, xp, xg, b, dt, alpha, origin, inv_dx, nodes, x1, v, m, vol, sigma, aff,
                                   grid_v0, grid_v1, vmax, energy_p, step, ledger, status)
        if not removed:
            apply_stress(p, t, grad1, dt * fraction, sigma, vol, q, params, energy_p, step, ledger, lform_col, status)

    return g2p_stress


@functools.cache
def make_ledger_remap(prec: Precision):
    """MUSL ledger term D = Σ_v (v¹_v − ṽ_v)·(m_v Δv_v − f_ext Δt), with ṽ the re-mapped node
    velocities (see :mod:`warpmpm.energy` for where it enters the tangent form)."""
    scalar, vec3 = prec.scalar, prec.vec3
    f64 = wp.float64

    @wp.kernel(**_KERNEL)
    def ledger_remap(
        grid_m: wp.array3d(dtype=scalar),
        grid_v0: wp.array3d(dtype=vec3),
        grid_v1: wp.array3d(dtype=vec3),
        grid_vt: wp.array3d(dtype=vec3),
        dt_arr: wp.array(dtype=scalar),
        gravity: vec3,
        ledger: wp.array2d(dtype=wp.float64),
        ledger_row: wp.array(dtype=wp.int32),
    ):
        i, j, k = wp.tid()
        dt = dt_arr[0]
        m = grid_m[i, j, k]
        v1 = grid_v1[i, j, k]
        impulse = m * (v1 - grid_v0[i, j, k]) - (m * dt) * gravity
        ledger_add(ledger, (i * grid_m.shape[1] * grid_m.shape[2] + j * grid_m.shape[2] + k) % ledger.shape[0], E.MUSL_D, f64(wp.dot(v1 - grid_vt[i, j, k], impulse)))

    return ledger_remap


@functools.cache
def make_ledger_reduce():
    """Sum the ledger buckets of this step into row ``ledger_row[0]`` and clear them (one
    thread per column)."""

    @wp.kernel(**_KERNEL)
    def ledger_reduce(
        buckets: wp.array2d(dtype=wp.float64),
        rows: wp.array2d(dtype=wp.float64),
        ledger_row: wp.array(dtype=wp.int32),
    ):
        col = wp.tid()
        total = wp.float64(0.0)
        for b in range(buckets.shape[0]):
            total += buckets[b, col]
            buckets[b, col] = wp.float64(0.0)
        rows[ledger_row[0], col] = total

    return ledger_reduce


@functools.cache
def make_clock(prec: Precision, with_ledger: bool, adaptive: bool):
    """End of a step (one thread): record the step's Δt in the ledger, add the step's ledger row
    into the running totals and move to the next row; advance the device step counter and the
    simulated time; with ``adaptive``, set the next Δt = cfl Δx / (c_max + max|v_p|) and reset
    the velocity maximum."""
    scalar = prec.scalar

    @wp.kernel(**_KERNEL)
    def clock(
        dt_arr: wp.array(dtype=scalar),
        vmax: wp.array(dtype=scalar),
        cfl_dx: scalar,
        c_max: scalar,
        step: wp.array(dtype=wp.int32),
        time: wp.array(dtype=wp.float64),
        ledger: wp.array2d(dtype=wp.float64),
        ledger_row: wp.array(dtype=wp.int32),
        totals: wp.array(dtype=wp.float64),
    ):
        dt = dt_arr[0]
        if wp.static(with_ledger):
            r = ledger_row[0]
            ledger[r, E.DT] = wp.float64(dt)
            for j in range(ledger.shape[1]):
                totals[j] = totals[j] + ledger[r, j]
            ledger_row[0] = r + 1
        step[0] = step[0] + 1
        time[0] = time[0] + wp.float64(dt)
        if wp.static(adaptive):
            dt_arr[0] = cfl_dx / (c_max + vmax[0])
            vmax[0] = scalar(0.0)

    return clock
