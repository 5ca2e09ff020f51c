"""Shape (interpolation) functions S_v(x) on the uniform grid, as Warp functions.

A shape function is described by its stencil (nodes per axis that a particle touches)
and three ``wp.func`` in grid units (t = (x_p − x_v)/Δx, the distance from the node in cells):

* ``base(xg) -> int``: index of the first stencil node for grid coordinate ``xg``;
* ``weight(t)``: the 1D function S(t);
* ``dweight(t)``: dS/dt.

The 3D function is the tensor product S_v(x) = S(x1) S(x2) S(x3) (paper Eq. 2); each of
these is a partition of unity, Eq. 3, with consistent gradients Σ_v ∇S_v = 0, and each
reproduces linear fields (Σ_v S_v x_v = x). The shape function is a kernel-specialisation
key: a scene compiles only the one it uses.

=============  ========  =========================================================================
name           stencil   S(t)
=============  ========  =========================================================================
``linear``     2         the hat of Eq. 1: 1 − |t| for |t| ≤ 1
``ugimp``      3         uniform GIMP (Bardenhagen & Kober 2004): the hat convolved with the
                         particle's characteristic function of half-width l_p (in cells, fixed
                         at the initial particle size, l_p = ½ V_p^(1/3)/Δx ≤ ½):
                         1 − (t² + l_p²)/(2 l_p) for |t| < l_p; 1 − |t| for l_p ≤ |t| < 1 − l_p;
                         (1 + l_p − |t|)²/(4 l_p) for 1 − l_p ≤ |t| < 1 + l_p
``quadratic``  3         the quadratic B-spline: 3/4 − t² for |t| < ½; ½(3/2 − |t|)² for
                         ½ ≤ |t| < 3/2
=============  ========  =========================================================================

Near the grid's faces (the ``pad`` attribute; how the solver keeps these functions exact there):
a 3-node stencil of a particle within half a cell of a face reaches one node beyond it. The
grid arrays then carry one layer of ghost nodes outside every face. At a free face the
ghost nodes are ordinary nodes (the uniform functions hold unchanged up to the face, so
partition of unity, Σ∇S = 0 and linear reproduction hold everywhere). At a constrained
face (fixed or roller) the ghost layer is folded onto the grid by the method of images
(:func:`warpmpm.stages.make_fold`): the face is a mirror plane, the constrained velocity
components are odd about it and the others even. This is exactly a symmetry plane for a
roller, and makes a fixed face hold v = 0 on the face itself, not only at its nodes; see
``warpmpm/stages/boundaries.py`` for the fold and its energy bookkeeping. The linear hat never reaches
beyond a face (``pad = 0``): nothing changes for it.
"""


import functools
from dataclasses import dataclass

import warp as wp

from .precision import Precision

__all__ = ["ShapeFunction", "SHAPE_FUNCTIONS", "linear_hat", "ugimp", "quadratic_bspline", "get_shape_function"]


@dataclass(frozen=True)
class ShapeFunction:
    """A shape function specialised to one precision (see the module docstring).

    Attributes:
        name: ``"linear"``, ``"ugimp"`` or ``"quadratic"``.
        stencil: nodes per axis a particle touches (2 or 3).
        pad: ghost-node layers the grid needs outside each face (0 or 1).
        base, weight, dweight: the ``wp.func`` of the module docstring.
        half_width: uGIMP's particle half-width l_p (cells); 0 for the others.
        axis: optional ``wp.func`` (f) -> (weights, derivatives), two vectors of ``stencil``
            values: S(f − j) and dS/dt(f − j) for the stencil's nodes j = 0, 1, ... along one
            axis, f = xg − base(xg) the position in the stencil (cells). The same values as
            ``weight``/``dweight`` in closed form, without their branches on |t|: the particle
            kernels evaluate it once per axis (None: they call ``weight``/``dweight`` per node).
    """

    name: str
    stencil: int
    pad: int
    base: object
    weight: object
    dweight: object
    half_width: float = 0.0
    axis: object = None


@functools.cache
def linear_hat(precision: Precision) -> ShapeFunction:
    """The linear hat function of paper Eq. 1: S(t) = 1 - |t| for |t| <= 1, else 0.

    Support of two nodes per axis; a particle in cell i (grid coordinate xg in [i, i+1))
    touches nodes i and i+1.
    """
    scalar = precision.scalar

    @wp.func
    def hat_base(xg: scalar) -> int:
        return int(wp.floor(xg))

    @wp.func
    def hat_weight(t: scalar) -> scalar:
        return wp.max(scalar(1.0) - wp.abs(t), scalar(0.0))

    @wp.func
    def hat_dweight(t: scalar) -> scalar:
        # dS/dt = -sign(t) inside the support, one-sided at the kinks: a particle in cell
        # [i, i+1) sees t in [0, 1) at node i (slope -1) and t in [-1, 0) at node i+1
        # (slope +1), so Σ_v ∇S_v = 0 holds even for a particle exactly on a node.
        if wp.abs(t) > scalar(1.0):
            return scalar(0.0)
        if t >= scalar(0.0):
            return scalar(-1.0)
        return scalar(1.0)

    vec2 = wp.types.vector(length=2, dtype=scalar)

    @wp.func
    def hat_axis(f: scalar):
        # f in [0, 1): node 0 at t = f (slope −1), node 1 at t = f − 1 (slope +1)
        return vec2(scalar(1.0) - f, f), vec2(scalar(-1.0), scalar(1.0))

    return ShapeFunction("linear", 2, 0, hat_base, hat_weight, hat_dweight, axis=hat_axis)


def _three_node_base(scalar):
    @wp.func
    def base3(xg: scalar) -> int:
        # the three nodes nearest to xg: round(xg) − 1, round(xg), round(xg) + 1
        return int(wp.floor(xg - scalar(0.5)))

    return base3


@functools.cache
def quadratic_bspline(precision: Precision) -> ShapeFunction:
    """The quadratic B-spline (C¹, support of three nodes per axis)."""
    scalar = precision.scalar

    @wp.func
    def bspline_weight(t: scalar) -> scalar:
        a = wp.abs(t)
        if a < scalar(0.5):
            return scalar(0.75) - a * a
        if a < scalar(1.5):
            r = scalar(1.5) - a
            return scalar(0.5) * r * r
        return scalar(0.0)

    @wp.func
    def bspline_dweight(t: scalar) -> scalar:
        a = wp.abs(t)
        if a < scalar(0.5):
            return scalar(-2.0) * t
        if a < scalar(1.5):
            return -wp.sign(t) * (scalar(1.5) - a)
        return scalar(0.0)

    vec3 = wp.types.vector(length=3, dtype=scalar)

    @wp.func
    def bspline_axis(f: scalar):
        # f in [0.5, 1.5): t = f, f − 1, f − 2 at the three nodes
        r0 = scalar(1.5) - f
        c = f - scalar(1.0)
        r2 = f - scalar(0.5)
        return (vec3(scalar(0.5) * r0 * r0, scalar(0.75) - c * c, scalar(0.5) * r2 * r2),
                vec3(-r0, scalar(-2.0) * c, r2))

    return ShapeFunction("quadratic", 3, 1, _three_node_base(scalar), bspline_weight, bspline_dweight,
                         axis=bspline_axis)


@functools.cache
def ugimp(precision: Precision, half_width: float) -> ShapeFunction:
    """Uniform GIMP with particle half-width ``half_width`` = l_p (cells, 0 < l_p ≤ ½)."""
    if not 0.0 < half_width <= 0.5:
        raise ValueError(f"uGIMP particle half-width must lie in (0, 1/2] cells, got {half_width!r}")
    scalar = precision.scalar
    lp = float(half_width)

    @wp.func
    def gimp_weight(t: scalar) -> scalar:
        a = wp.abs(t)
        l = scalar(lp)
        if a < l:
            return scalar(1.0) - (a * a + l * l) / (scalar(2.0) * l)
        if a < scalar(1.0) - l:
            return scalar(1.0) - a
        if a < scalar(1.0) + l:
            r = scalar(1.0) + l - a
            return r * r / (scalar(4.0) * l)
        return scalar(0.0)

    @wp.func
    def gimp_dweight(t: scalar) -> scalar:
        a = wp.abs(t)
        l = scalar(lp)
        if a < l:
            return -t / l
        if a < scalar(1.0) - l:
            return -wp.sign(t)
        if a < scalar(1.0) + l:
            return -wp.sign(t) * (scalar(1.0) + l - a) / (scalar(2.0) * l)
        return scalar(0.0)

    return ShapeFunction("ugimp", 3, 1, _three_node_base(scalar), gimp_weight, gimp_dweight, lp)


SHAPE_FUNCTIONS = ("linear", "ugimp", "quadratic")


def get_shape_function(name: str, precision: Precision, half_width: float | None = None) -> ShapeFunction:
    """Return shape function ``name`` (one of :data:`SHAPE_FUNCTIONS`) in ``precision``.

    ``half_width``: uGIMP's particle half-width l_p in cells (required for ``"ugimp"``).
    """
    key = name.lower() if isinstance(name, str) else name
    if key == "linear":
        return linear_hat(precision)
    if key == "quadratic":
        return quadratic_bspline(precision)
    if key == "ugimp":
        if half_width is None:
            raise ValueError("shape function 'ugimp' needs the particle half-width l_p (cells)")
        return ugimp(precision, float(half_width))
    raise ValueError(f"unknown shape function {name!r} (PhysicsConfig.shape_function): choose one of {list(SHAPE_FUNCTIONS)}")
