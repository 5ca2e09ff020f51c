"""Particle-to-grid stages: the scatter of mass and momentum (Eqs. 4-5), with the internal force
(Eq. 9) fused where no stress update lies between them, the force scatter of its own, MUSL's
momentum re-map, and APIC's initial affine matrices.

Two ways to reach the grid, the same sums up to the order of the floating-point additions:
one global atomic per particle, node and component (the CPU's, and CUDA's for unsorted
particles), or warp-summed: the lanes of a CUDA warp that add to the same node in consecutive
lanes (sorted particles of one cell) first sum their contributions with warp shuffles and the
last of them adds the sum (:func:`warp_segment_funcs`), about one atomic per cell and node
instead of one per particle and node.
"""

import functools
from typing import Any

import warp as wp

from ..native import ADD_F64, ADD_VEC3_F64, SEGMENT, packed_add_source, segment_sum_source
from ..precision import Precision
from ..shape import ShapeFunction
from .common import (KERNEL_OPTIONS, STATUS_FIRST_OUT, STATUS_OUT_OF_GRID, axis_weights_func, grid_view_struct,
                     in_box, moment_func, node_index, particles_struct, stencil_helpers, stencil_node, step_struct,
                     weight_gradient_func)

__all__ = ["make_p2g", "p2g_point_func", "make_p2g_force", "make_load_scatter", "make_affine_from_gradient", "packed_views", "grid_add_packed",
           "grid_add_packed_xyz", "warp_segment_funcs", "segment_tail"]


@wp.func_native(packed_add_source(with_w=True))
def grid_add_packed(a: wp.array(dtype=wp.vec3), i: int, v: wp.vec3, w: wp.float32):
    """Add ``v`` to ``a[i]`` and ``w`` to the float after it, in one vector reduction on sm_90.
    ``a`` must be a vec3 view of a float32 vec4 array (16-byte stride: :func:`packed_views`)."""
    ...


@wp.func_native(packed_add_source(with_w=False))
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
def _grid_add_funcs(prec: Precision, plain: bool = False):
    """``wp.func``s (grid_add, grid_add_vec3): atomically add a scalar or vec3 to element ``i``
    of a flat grid array, as one global reduction a component on CUDA (:data:`warpmpm.native.ADD_F64`).
    ``plain``: Warp's own atomic add in every precision, which Warp's deterministic mode can
    reorder (native code it cannot)."""
    scalar, vec3 = prec.scalar, prec.vec3
    if prec.name != "float64" or plain:
        @wp.func
        def grid_add(a: wp.array(dtype=scalar), i: int, v: scalar):
            wp.atomic_add(a, i, v)

        @wp.func
        def grid_add_vec3(a: wp.array(dtype=vec3), i: int, v: vec3):
            wp.atomic_add(a, i, v)

        return grid_add, grid_add_vec3

    @wp.func_native(ADD_F64)
    def grid_add(a: wp.array(dtype=scalar), i: int, v: scalar):
        ...

    @wp.func_native(ADD_VEC3_F64)
    def grid_add_vec3(a: wp.array(dtype=vec3), i: int, v: vec3):
        ...

    return grid_add, grid_add_vec3


@functools.cache
def warp_segment_funcs(prec: Precision):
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

    @wp.func_native(SEGMENT)
    def segment(key: int) -> int:
        ...

    @wp.func_native(segment_sum_source(T, 1))
    def segment_sum(v: scalar, info: int) -> scalar:
        ...

    @wp.func_native(segment_sum_source(T, 3))
    def segment_sum_vec3(v: vec3, info: int) -> vec3:
        ...

    return segment, segment_sum, segment_sum_vec3


@wp.func
def segment_tail(info: int) -> bool:
    """Whether the lane of ``info`` (see :func:`warp_segment_funcs`) holds its segment's sum."""
    return info < 0 or ((info >> 5) & 1) == 1


@functools.cache
def _node_sum_struct(prec: Precision, with_mass: bool, with_force: bool):
    """A particle's (or a warp segment's) contribution to one node: momentum, mass (if
    scattered), force (if fused)."""
    ann = {"p": prec.vec3}
    if with_mass:
        ann["m"] = prec.scalar
    if with_force:
        ann["f"] = prec.vec3
    cls = type(f"NodeSum_{prec.name}_{int(with_mass)}{int(with_force)}", (), {"__annotations__": ann,
                                                                            "__module__": __name__})
    return wp.struct(cls)


@functools.cache
def p2g_point_func(prec: Precision, shape: ShapeFunction, *, with_mass: bool, with_force: bool = False,
                   affine: bool = False, warp_sum: bool = False, packed: bool = False, plain_atomics: bool = False):
    """``wp.func`` ``scatter_point(p, xp, P, G, ctx)``: one particle's part of :func:`make_p2g`'s
    scatter, from position ``xp`` (the kernel's ``P.x[p]``; the fused step's x¹), the other
    particle values read from ``P`` (every lane of a warp must call it when ``warp_sum``).

    Scatter of mass (Eq. 4, when ``with_mass``) and momentum (Eq. 5) to the nodes and,
    when ``with_force``, of the internal force −Σ_p ∇S_vp·σ_p V_p (Eq. 9) in the same pass
    (allowed when no stress update comes between the two scatters, as in USL and MUSL).
    Without ``with_mass`` it re-scatters momentum only (MUSL's re-mapping).

    Kernel ``p2g(P, G, ctx)``: reads the particles ``P`` (:func:`~warpmpm.stages.common.particles_struct`)
    at ``P.x``; adds mass to ``G.m``, momentum to ``G.v0`` and force to ``G.v1``
    (:func:`~warpmpm.stages.common.grid_view_struct`); particles outside the grid are skipped and
    counted in ``ctx.status``. Launched over the particles.

    ``affine`` (APIC): the momentum is that of the particle's affine velocity field,
    p_v = Σ_p S_vp m_p (v_p + B_p D_p⁻¹ (x_v − x_p)), with B_p the stored affine matrix
    (velocity × length) and D_p = Σ_v S_vp (x_v − x_p)⊗(x_v − x_p) at the current position.

    ``warp_sum``: at each stencil node, the lanes of a GPU warp that add to the same node in
    consecutive lanes first sum their contributions with warp shuffles, and only the last of
    them adds the sum to the grid. The lanes of a segment are those of one stencil base (cell),
    so the segments are found once a particle and serve all its nodes. Unsorted, every lane is
    its own segment; on the CPU it is the plain atomic scatter.

    ``packed`` (float32, ``with_mass``): ``G.v0`` and ``G.m`` are the two views of one vec4
    array and ``G.v1`` the vec3 view of another (:func:`packed_views`): a node sum reaches the
    grid as 2 vector reductions (:func:`grid_add_packed`) instead of 7 scalar ones.
    """
    scalar, vec3, mat33 = prec.scalar, prec.vec3, prec.mat33
    S = shape.stencil
    stencil_base, stencil_inside = stencil_helpers(prec, shape)
    inv_moments = moment_func(prec, shape)
    NodeSum = _node_sum_struct(prec, with_mass, with_force)
    axis_weights = axis_weights_func(prec, shape, with_force)
    weight_gradient = weight_gradient_func(prec, S)
    Particles, GridView, Step = particles_struct(prec), grid_view_struct(prec), step_struct(prec)
    if packed and (prec.name != "float32" or not with_mass):
        raise ValueError("make_p2g: a packed grid holds float32 mass and momentum together; "
                         "pass packed=False for float64 or a momentum-only scatter")
    if plain_atomics and (warp_sum or packed):
        raise ValueError("make_p2g: plain atomics (for Warp's deterministic mode) need warp_sum=False and packed=False")
    segment, segment_sum, segment_sum_vec3 = warp_segment_funcs(prec)
    grid_add, grid_add_vec3 = _grid_add_funcs(prec, plain_atomics)

    @wp.func
    def add_to_grid(G: GridView, g: int, s: NodeSum):
        # a node sum (one particle's or a warp segment's) to node g of the grid
        if wp.static(packed):
            grid_add_packed(G.v0, g, s.p, s.m)
            if wp.static(with_force):
                grid_add_packed_xyz(G.v1, g, s.f)
        else:
            if wp.static(with_mass):
                grid_add(G.m, g, s.m)
            grid_add_vec3(G.v0, g, s.p)
            if wp.static(with_force):
                grid_add_vec3(G.v1, g, s.f)

    @wp.func
    def scatter_point(p: int, xp: vec3, P: Particles, G: GridView, ctx: Step):
        inv_dx = G.inv_dx
        nodes = G.nodes
        dims = G.dims
        active = True
        xg, b = stencil_base(xp, G.origin, inv_dx)
        if not stencil_inside(xg, nodes):
            wp.atomic_add(ctx.status, STATUS_OUT_OF_GRID, 1)
            wp.atomic_min(ctx.status, STATUS_FIRST_OUT, P.first + p)
            active = False
            # a warp-summed scatter's inactive lanes still run the stencil loop: keep its indices in range
            xg = vec3()
            b = wp.vec3i(0, 0, 0)
        if wp.static(not warp_sum):
            if not active:
                return
        mp = scalar(0.0)
        mv = vec3()
        sv = mat33()
        mc = mat33()
        dx = scalar(1.0) / inv_dx
        base = node_index(b - G.lo, dims)
        if active:
            mp = P.m[p]
            mv = mp * P.v[p]
            if wp.static(with_force):
                sv = -P.vol[p] * P.sigma[p]
            if wp.static(affine):
                # m_p C_p = m_p B_p D_p⁻¹, applied to (x_v − x_p) = −t Δx per axis
                invd = inv_moments(xg, inv_dx)
                Bp = P.aff[p]
                for r in range(3):
                    for c in range(3):
                        mc[r, c] = mp * Bp[r, c] * invd[c] * dx
        Wx, Wy, Wz, Gx, Gy, Gz = axis_weights(xg, b, inv_dx)
        info = int(-1)
        if wp.static(warp_sum):
            # a cell's lanes form a segment at each of its nodes; an inactive lane keeps a key of its own
            key = base
            if not active:
                key = -1 - (p & 31)
            info = segment(key)
        for a in range(S):
            for c in range(S):
                wxy = Wx[a] * Wy[c]
                for d in range(S):
                    w = wxy * Wz[d]
                    s = NodeSum()
                    if wp.static(affine):
                        t = xg - vec3(scalar(b[0] + a), scalar(b[1] + c), scalar(b[2] + d))
                        s.p = w * (mv - mc * t)
                    else:
                        s.p = w * mv
                    if wp.static(with_mass):
                        s.m = w * mp
                    if wp.static(with_force):
                        s.f = sv * weight_gradient(Wx, Wy, Wz, Gx, Gy, Gz, a, c, d)
                    g = stencil_node(base, a, c, d, dims)
                    to_grid = active
                    if wp.static(warp_sum):
                        s.p = segment_sum_vec3(s.p, info)
                        if wp.static(with_mass):
                            s.m = segment_sum(s.m, info)
                        if wp.static(with_force):
                            s.f = segment_sum_vec3(s.f, info)
                        to_grid = active and segment_tail(info)  # the segment's sum, from its last lane
                    if to_grid:
                        add_to_grid(G, g, s)

    return scatter_point


@functools.cache
def make_p2g(prec: Precision, shape: ShapeFunction, *, with_mass: bool, with_force: bool = False,
             affine: bool = False, warp_sum: bool = False, packed: bool = False, plain_atomics: bool = False):
    """The scatter kernel ``p2g(P, G, ctx)`` over the particles, at ``P.x``: see
    :func:`p2g_point_func` for what it adds to the grid and the options."""
    scatter_point = p2g_point_func(prec, shape, with_mass=with_mass, with_force=with_force, affine=affine,
                                   warp_sum=warp_sum, packed=packed, plain_atomics=plain_atomics)
    Particles, GridView, Step = particles_struct(prec), grid_view_struct(prec), step_struct(prec)

    @wp.kernel(**KERNEL_OPTIONS)
    def p2g(P: Particles, G: GridView, ctx: Step):
        p = wp.tid()
        scatter_point(p, P.x[p], P, G, ctx)

    return p2g


@functools.cache
def gradient_scatter_func(prec: Precision, shape: ShapeFunction, *, plain_atomics: bool = False):
    """``wp.func`` (x, G, target, coef): adds coef ∇S_v(x) to ``target`` (a flat vec3 node array of
    the grid view ``G``) at each stencil node v of the point x; nothing for a point whose stencil
    leaves the grid. ``coef`` is a scalar (a mass: ∇m_v) or a matrix (−σ_p V_p: the internal
    force), the product taken per node as the scatters of the force and of the mass gradient
    take it."""
    S = shape.stencil
    stencil_base, stencil_inside = stencil_helpers(prec, shape)
    axis_weights = axis_weights_func(prec, shape, True)
    weight_gradient = weight_gradient_func(prec, S)
    _, grid_add_vec3 = _grid_add_funcs(prec, plain_atomics)
    GridView = grid_view_struct(prec)

    @wp.func
    def scatter_gradient(x: prec.vec3, G: GridView, target: wp.array(dtype=prec.vec3), coef: Any):
        xg, b = stencil_base(x, G.origin, G.inv_dx)
        if not stencil_inside(xg, G.nodes):
            return
        Wx, Wy, Wz, Gx, Gy, Gz = axis_weights(xg, b, G.inv_dx)
        base = node_index(b - G.lo, G.dims)
        for a in range(S):
            for c in range(S):
                for d in range(S):
                    grad = weight_gradient(Wx, Wy, Wz, Gx, Gy, Gz, a, c, d)
                    grid_add_vec3(target, stencil_node(base, a, c, d, G.dims), coef * grad)

    return scatter_gradient


@functools.cache
def make_p2g_force(prec: Precision, shape: ShapeFunction, *, plain_atomics: bool = False):
    """Scatter of internal force f_v = −Σ_p ∇S_vp · σ_p V_p (Eq. 9) into ``G.v1``, for schemes
    with a stress update between the mass/momentum scatter and the force (USF, USAVG).
    Kernel ``p2g_force(P, G)``, launched over the particles."""
    scatter_gradient = gradient_scatter_func(prec, shape, plain_atomics=plain_atomics)
    Particles, GridView = particles_struct(prec), grid_view_struct(prec)

    @wp.kernel(**KERNEL_OPTIONS)
    def p2g_force(P: Particles, G: GridView):
        p = wp.tid()
        scatter_gradient(P.x[p], G, G.v1, -P.vol[p] * P.sigma[p])

    return p2g_force


@functools.cache
def make_load_scatter(prec: Precision, shape: ShapeFunction, *, time_kind: str, with_offset: bool = False,
                      follower_slot: int | None = None, plain_atomics: bool = False, guard: bool = False):
    """Scatter of one load's particle forces g(t) F_p to the nodes, f_ext,v += Σ_p S_vp(x_p + d_p) g(t) F_p
    (:mod:`warpmpm.loads`), into ``G.v1`` (the loads' node force array). g at the step's midpoint
    t + ½Δt (``time[0]`` the step's start, ``dt[0]`` its Δt), the midpoint rule for the impulse
    ∫ g dt over the step (exact for a ramp): ``time_kind`` ``"constant"`` (1), ``"ramp"`` (min(t/duration, 1)),
    ``"smooth"`` (s²(3 − 2s), s = min(t/duration, 1)) or ``"table"`` (linear in ``times``,
    ``values``, held outside them). ``with_offset``: the force acts at x_p + d_p (a surface
    load's particle face), else at x_p. ``follower_slot``: the force turns and stretches with
    the particle's deformation gradient F = I + H (internal variables ``q[t, slot:slot + 9]``
    hold the displacement gradient H, row-major; ``Material.deformation_gradient``): J F⁻ᵀ F_p at x_p + F d_p (Nanson's formula). The weights are those of the nodes with mass
    (``mass`` > ``m_tiny``, the flat node masses) scaled to sum to one, so that the whole load
    reaches nodes that move. Removed particles (mass 0) carry no load. ``guard`` (a decomposed
    run): ``beyond[0]`` counts the particles whose point of action has a node of nonzero weight
    outside the rank's box, whose share would be lost (the run stops on it). Kernel
    ``load_scatter(start, P, G, force, offset, q, mass, m_tiny, time, dt, duration, times, values, beyond)``
    over the particles of the load's body, ``start`` its first. With uGIMP and an offset, the
    weights along the axes of d_p are the hat's at the point of action (a face, not a particle
    domain: GIMP's ∮ t N_v dS), those along the other axes uGIMP's. With the quadratic B-spline
    and an offset of at most half a cell along each axis, the load takes the particle's own
    stencil: along each axis of its offset (d_p, or F d_p for a follower) the hat's weights
    averaged over the points x_p + (½ Δx − j h) n, j < Δx/h, h = 2|d_p| along the axis (the
    cell-wide domain faces of the outermost layers, for which the uniform stress σ·n = t is in
    equilibrium), along the other axes the B-spline's at x_p; a farther offset, the B-spline's
    weights at x_p + d_p."""
    scalar, vec3, mat33 = prec.scalar, prec.vec3, prec.mat33
    S = shape.stencil
    stencil_base, stencil_inside = stencil_helpers(prec, shape)
    axis_weights = axis_weights_func(prec, shape, False)
    _, grid_add_vec3 = _grid_add_funcs(prec, plain_atomics)
    Particles, GridView = particles_struct(prec), grid_view_struct(prec)
    if time_kind not in ("constant", "ramp", "smooth", "table"):
        raise ValueError(f"make_load_scatter: unknown time function kind {time_kind!r}")
    f64 = wp.float64
    follower = follower_slot is not None
    fs = int(follower_slot or 0)
    face_hat = with_offset and shape.name == "ugimp"
    face_spline = with_offset and shape.name == "quadratic"
    vecS = wp.types.vector(length=S, dtype=scalar)

    @wp.func
    def spline_face_axis(xa: scalar, ba: int, e: scalar) -> vecS:
        # The quadratic B-spline is the hat averaged over one cell, S_v(x) = ∫ N_v over
        # [x − ½, x + ½] (uGIMP with l_p = ½ Δx), so along an axis V_p ∂S_vp/∂x =
        # (h/Δx) (N_v(x_p + ½) − N_v(x_p − ½)) A_p, h = V_p/A_p the particle spacing along it,
        # and down a column of particles these terms telescope: the uniform stress σ·n = t is
        # in equilibrium with the traction shared among the hat's weights at the cell-wide
        # domain faces x_p + ½ n of the k = Δx/h outermost layers, h/Δx each. The face
        # particle carries them all, at x_p + (½ − j h) n, j < k (its own position moved j
        # spacings in). Its outermost share reaches the node beyond the face with the weight
        # r h/Δx of the internal force there (r the particle's distance from the end of its
        # support, in cells), where the node's mass is the particle's ½ r²; the B-spline at
        # the face itself, ½ (r + h/2)², stays finite as that mass vanishes and accelerates
        # the node by any multiple of the load over its mass (booked as work, lost in the
        # transfer back to the particles).
        w = vecS()
        sg = scalar(1.0)
        if e < scalar(0.0):
            sg = scalar(-1.0)
        # h = 2|e| (a face load acts half a spacing out; |e| ≤ ½ here), at least 1/64 of a cell
        # (a point of action all but at the centre: 64 shares)
        h = wp.min(wp.max(scalar(2.0) * wp.abs(e), scalar(1.0 / 64.0)), scalar(1.0))
        n = int(wp.floor(scalar(1.0) / h))
        for j in range(n + 1):
            share = h
            y = xa + sg * (scalar(0.5) - scalar(float(j)) * h)
            if j == n:
                # a fractional count of layers: the rest of the cell, at its middle, so that the
                # shares' centre stays at the point of action x_p + e
                share = scalar(1.0) - scalar(float(n)) * h
                y = xa + sg * (scalar(0.5) * h * scalar(float(1 - n)))
            if share > scalar(0.0):
                for i in range(S):
                    w[i] += share * wp.max(scalar(1.0) - wp.abs(y - scalar(float(ba + i))), scalar(0.0))
        return w

    @wp.func
    def factor(t: f64, duration: f64, times: wp.array(dtype=f64), values: wp.array(dtype=f64)) -> f64:
        g = f64(1.0)
        if wp.static(time_kind in ("ramp", "smooth")):
            s = wp.min(wp.max(t / duration, f64(0.0)), f64(1.0))
            g = s
            if wp.static(time_kind == "smooth"):
                g = s * s * (f64(3.0) - f64(2.0) * s)
        if wp.static(time_kind == "table"):
            k = times.shape[0]
            g = values[k - 1]
            if t <= times[0]:
                g = values[0]
            else:
                for j in range(1, k):
                    if t <= times[j] and t > times[j - 1]:
                        w = (t - times[j - 1]) / (times[j] - times[j - 1])
                        g = values[j - 1] + w * (values[j] - values[j - 1])
        return g

    @wp.kernel(**KERNEL_OPTIONS)
    def load_scatter(start: int, P: Particles, G: GridView, force: wp.array(dtype=vec3), offset: wp.array(dtype=vec3),
                     q: wp.array2d(dtype=scalar), mass: wp.array(dtype=scalar), m_tiny: scalar,
                     time: wp.array(dtype=f64), dt: wp.array(dtype=scalar), duration: f64, times: wp.array(dtype=f64),
                     values: wp.array(dtype=f64), beyond: wp.array(dtype=wp.int32)):
        t = wp.tid()
        p = start + t
        fp = force[p]
        if fp[0] == scalar(0.0) and fp[1] == scalar(0.0) and fp[2] == scalar(0.0):
            return  # not a loaded particle: most of a body
        if P.m[p] <= scalar(0.0):
            return  # removed
        xp = P.x[p]
        d0 = vec3()  # the particle's centre to its point of action in the reference state
        if wp.static(with_offset):
            d0 = offset[p]
        if wp.static(follower):
            # F = I + H: the load needs F to relative accuracy only
            F = wp.identity(n=3, dtype=scalar) + mat33(q[t, fs + 0], q[t, fs + 1], q[t, fs + 2], q[t, fs + 3],
                                                       q[t, fs + 4], q[t, fs + 5], q[t, fs + 6], q[t, fs + 7],
                                                       q[t, fs + 8])
            fp = wp.determinant(F) * (wp.transpose(wp.inverse(F)) * fp)
            if wp.static(with_offset):
                xp = xp + F * d0
        elif wp.static(with_offset):
            xp = xp + d0
        e = vec3()  # the point of action from the particle's centre (cells)
        within = False
        if wp.static(face_spline):
            e = (xp - P.x[p]) * G.inv_dx
            # a point of action farther than half a cell along an axis (a particle coarser than
            # the grid, a point given off it) lies beyond the face of the particle's cell-wide
            # domain: the spline's weights at that point (with room for the round-off of a face
            # half a cell out, ppc = 1, in single precision far from the origin)
            within = wp.max(wp.max(wp.abs(e[0]), wp.abs(e[1])), wp.abs(e[2])) <= scalar(0.501)
            if within:
                xp = P.x[p]  # the particle's own stencil: the load reaches only nodes it gives mass
        xg, b = stencil_base(xp, G.origin, G.inv_dx)
        if not stencil_inside(xg, G.nodes):
            return
        rel = b - G.lo
        base = node_index(rel, G.dims)
        Wx, Wy, Wz, Gx, Gy, Gz = axis_weights(xg, b, G.inv_dx)
        if wp.static(face_hat):
            # uGIMP: the face is a surface, not a particle domain; along the axes it faces, its
            # nodes take the hat's weights N_v(x_f) (Bardenhagen & Kober 2004: f_v = ∮ t N_v dS),
            # the weights of the traction for which the uniform stress σ·n = t is in equilibrium
            # (Σ_p V_p ∇S_vp = ∫ ∇N_v dV = ∮ N_v n dS over the particle domains). The particle
            # weights at x_f overweight the node beyond the face, whose mass is the particle's
            # far tail, and the excess accelerates it by any multiple of the load over its mass.
            # The axes are those of the reference offset d₀ (a follower's face turns with F, but
            # its weights do not switch as it does)
            for j in range(S):
                if d0[0] != scalar(0.0):
                    Wx[j] = wp.max(scalar(1.0) - wp.abs(xg[0] - scalar(float(b[0] + j))), scalar(0.0))
                if d0[1] != scalar(0.0):
                    Wy[j] = wp.max(scalar(1.0) - wp.abs(xg[1] - scalar(float(b[1] + j))), scalar(0.0))
                if d0[2] != scalar(0.0):
                    Wz[j] = wp.max(scalar(1.0) - wp.abs(xg[2] - scalar(float(b[2] + j))), scalar(0.0))
        if wp.static(face_spline):
            # along the axes the point of action lies off the particle's centre: those of d₀,
            # and for a follower also those its face has turned towards (F d₀), whose offsets
            # the load's lever arm needs (the weights stay in the particle's stencil either way)
            if within:
                if e[0] != scalar(0.0):
                    Wx = spline_face_axis(xg[0], b[0], e[0])
                if e[1] != scalar(0.0):
                    Wy = spline_face_axis(xg[1], b[1], e[1])
                if e[2] != scalar(0.0):
                    Wz = spline_face_axis(xg[2], b[2], e[2])
        # only nodes with mass take a share: a node beyond the surface (where a surface load's
        # point of action moves as the body deforms) would drop its share in the node update.
        # A rank's box holds every node a point of action reaches at its reference offset
        # (decomposition.load_layers); a follower's moves with F and may reach past it, where
        # this rank cannot see the nodes' masses or add to them: counted, and the run stops
        wsum = scalar(0.0)
        outside = int(0)
        for a in range(S):
            for c in range(S):
                for d in range(S):
                    if in_box(rel, a, c, d, G.dims):
                        if mass[stencil_node(base, a, c, d, G.dims)] > m_tiny:
                            wsum += Wx[a] * Wy[c] * Wz[d]
                    elif wp.static(guard):
                        if Wx[a] * Wy[c] * Wz[d] > scalar(0.0):
                            outside += 1
        if wp.static(guard):
            if outside > 0:
                wp.atomic_add(beyond, 0, 1)
        if wsum <= scalar(0.0):
            return
        # at the step's midpoint: the node forces act over the whole step (f_ext Δt in the
        # momentum update, Eq. 11), so g(t + ½Δt) Δt is the impulse ∫ g dt to second order
        g = factor(time[0] + f64(0.5) * f64(dt[0]), duration, times, values)
        f = (scalar(g) / wsum) * fp
        for a in range(S):
            for c in range(S):
                for d in range(S):
                    if in_box(rel, a, c, d, G.dims):
                        node = stencil_node(base, a, c, d, G.dims)
                        if mass[node] > m_tiny:
                            grid_add_vec3(G.v1, node, Wx[a] * Wy[c] * Wz[d] * f)

    return load_scatter


@functools.cache
def make_affine_from_gradient(prec: Precision, shape: ShapeFunction):
    """APIC initialisation, in place: B_p = C_p D_p from a velocity gradient C_p (D_p as in
    :func:`make_p2g`, at the particle's position)."""
    scalar, vec3, mat33 = prec.scalar, prec.vec3, prec.mat33
    inv_moments = moment_func(prec, shape)

    @wp.kernel(**KERNEL_OPTIONS)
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
