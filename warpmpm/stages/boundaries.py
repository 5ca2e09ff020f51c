"""Boundary stages on the grid: the ghost-layer folds of fixed and roller faces for 3-node
stencils (method of images), the periodic identification of opposite faces, the wrap of
positions through periodic faces, and the imposition of prescribed node velocities.

Ghost layers (:mod:`warpmpm.shape`): after each scatter, :func:`make_fold` folds the ghost
nodes of fixed and roller faces onto the grid; after each node velocity solve,
:func:`make_unfold` writes the images back into them. Particle kernels always read and write
the padded grid with the uniform functions, so they see exactly the folded, per-component
functions: the scatter of component d uses N⁽ᵈ⁾_v and the gather its transpose. That
transposition is what keeps the ledger's identities exact (Eqs. 18 = 24, 20 = 34); see
:mod:`warpmpm.energy`.
"""

import functools

import warp as wp

from ..precision import Precision
from .common import KERNEL_OPTIONS, axis_bits, fold_fields_struct

__all__ = ["ghost_images", "make_fold", "make_unfold", "make_periodic_fold", "make_periodic_unfold",
           "make_wrap_positions", "constraint_funcs"]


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
def make_fold(prec: Precision, *, with_mass: bool, with_second: bool = False):
    """Fold the ghost layer of one axis onto the grid (method of images, :mod:`warpmpm.shape`).

    Launched over the face plane of ``axis`` (0, 1, 2: the node counts with that axis set to
    1), one thread a grid line along the axis, with ``lo_mask``/``hi_mask`` the velocity
    components constrained by the lower/upper face (bits 1, 2, 4; −1: a free face, whose ghost
    nodes stay ordinary nodes). The ghost node g mirrors node k across the face node f: mass
    goes to k (even); a vector component goes to k with sign +1 (even, a free component) or −1
    (odd, a constrained one), and an odd component also puts 2× its value on f, so that every
    component's folded functions stay a partition of unity with Σ∇S = 0 (f is constrained in
    that component, so this only shows in its reaction). The ghost is zeroed. Scattered
    quantities fold this way: mass, momentum, internal force. Axes are folded one after
    another (x, y, z), which composes the tensor-product images. A line's thread folds its
    lower ghost, then its upper one, with plain adds: no two threads touch a node, so the fold
    needs no atomics and adds in one order (which Warp's deterministic mode requires)."""
    scalar, vec3 = prec.scalar, prec.vec3
    Fields = fold_fields_struct(prec)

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
        grid[r[0], r[1], r[2]] = grid[r[0], r[1], r[2]] + to_r
        grid[f[0], f[1], f[2]] = grid[f[0], f[1], f[2]] + to_f
        grid[g[0], g[1], g[2]] = vec3()

    @wp.func
    def fold_ghost(F: Fields, g: wp.vec3i, axis: int, n_axis: int, lo_mask: int, hi_mask: int):
        mask, f, r = ghost_images(g, axis, n_axis, lo_mask, hi_mask)
        if mask >= 0:
            if wp.static(with_mass):
                F.m[r[0], r[1], r[2]] = F.m[r[0], r[1], r[2]] + F.m[g[0], g[1], g[2]]
                F.m[g[0], g[1], g[2]] = scalar(0.0)
            fold_vector(F.a, g, mask, f, r)
            if wp.static(with_second):
                fold_vector(F.b, g, mask, f, r)

    @wp.kernel(**KERNEL_OPTIONS)
    def fold(axis: int, n_axis: int, lo_mask: int, hi_mask: int, F: Fields):
        i, j, k = wp.tid()
        g = wp.vec3i(i, j, k)
        g[axis] = 0
        fold_ghost(F, g, axis, n_axis, lo_mask, hi_mask)
        g[axis] = n_axis - 1
        fold_ghost(F, g, axis, n_axis, lo_mask, hi_mask)

    return fold


@functools.cache
def make_unfold(prec: Precision):
    """Give the ghost nodes of one axis their image velocities (the transpose of
    :func:`make_fold`): v_g = v_k for an even component, v_g = 2 v_f − v_k for an odd one
    (the reflection about the face velocity). Gathers and strain increments then read the
    padded grid with the uniform shape functions and see exactly the folded functions.
    Same arguments as the fold; axes are unfolded one after another (x, y, z)."""
    scalar, vec3 = prec.scalar, prec.vec3

    @wp.kernel(**KERNEL_OPTIONS)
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




@functools.cache
def make_periodic_fold(prec: Precision, *, with_mass: bool, with_second: bool = False):
    """Identify the upper face's nodes of a periodic ``axis`` with the lower face's (linear hat,
    no ghost layer): each scattered quantity at node (.., n, ..) is added to node (.., 0, ..) and
    zeroed, so the image node carries no mass and the ledger's node sums count each node once.
    Launched over the face (the grid's node counts with ``axis`` set to 1); axes are folded one
    after another, which composes at edges and corners."""
    scalar, vec3 = prec.scalar, prec.vec3
    Fields = fold_fields_struct(prec)

    @wp.func
    def image_onto_node(grid: wp.array3d(dtype=vec3), c: wp.vec3i, img: wp.vec3i):
        # the image node's sum onto the node it stands for, then zero the image
        grid[c[0], c[1], c[2]] = grid[c[0], c[1], c[2]] + grid[img[0], img[1], img[2]]
        grid[img[0], img[1], img[2]] = vec3()

    @wp.kernel(**KERNEL_OPTIONS)
    def periodic_fold(axis: int, n_axis: int, F: Fields):
        i, j, k = wp.tid()
        img = wp.vec3i(i, j, k)
        img[axis] = n_axis - 1
        c = wp.vec3i(i, j, k)
        c[axis] = 0
        if wp.static(with_mass):
            F.m[c[0], c[1], c[2]] = F.m[c[0], c[1], c[2]] + F.m[img[0], img[1], img[2]]
            F.m[img[0], img[1], img[2]] = scalar(0.0)
        image_onto_node(F.a, c, img)
        if wp.static(with_second):
            image_onto_node(F.b, c, img)

    return periodic_fold


@functools.cache
def make_periodic_unfold(prec: Precision):
    """The transpose of :func:`make_periodic_fold`: the image nodes of a periodic axis take the
    velocities of the nodes they stand for, so gathers read the periodic field."""
    vec3 = prec.vec3

    @wp.kernel(**KERNEL_OPTIONS)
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
    PERIODIC = axis_bits(periodic)

    @wp.kernel(**KERNEL_OPTIONS)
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


def constraint_funcs(prec: Precision):
    """``wp.func``s (impose_velocity, impose_zero): the prescribed components of a node
    velocity (bit d of ``mask`` set: component d takes ``vbc[d]``), and zero acceleration in
    them."""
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
