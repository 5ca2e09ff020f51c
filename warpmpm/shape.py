"""Shape (interpolation) functions S_v(x) on the uniform grid, as Warp functions.

A shape function is described by its stencil (nodes per axis that a particle touches)
and three ``wp.func`` in grid units (t = distance from the node in cell sizes):

* ``base(xg) -> int``: index of the first stencil node for grid coordinate ``xg``;
* ``weight(t)``: the 1D function S(t);
* ``dweight(t)``: dS/dt.

The 3D function is the tensor product S_v(x) = S(x1) S(x2) S(x3) (paper Eq. 2); it is a
partition of unity, Eq. 3. The shape function is a kernel-specialisation key: a scene
compiles only the one it uses.
"""


import functools
from dataclasses import dataclass

import warp as wp

from .precision import Precision

__all__ = ["ShapeFunction", "linear_hat", "get_shape_function"]


@dataclass(frozen=True)
class ShapeFunction:
    """A shape function specialised to one precision (see the module docstring)."""

    name: str
    stencil: int
    base: object
    weight: object
    dweight: object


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
        # dS/dt = -sign(t) inside the support; the kink at t = 0 is never hit by the
        # stencil of a particle strictly inside a cell (t in (-1, 0] and [0, 1)).
        if wp.abs(t) >= scalar(1.0):
            return scalar(0.0)
        if t >= scalar(0.0):
            return scalar(-1.0)
        return scalar(1.0)

    return ShapeFunction("linear", 2, hat_base, hat_weight, hat_dweight)


_SHAPES = {"linear": linear_hat}


def get_shape_function(name: str, precision: Precision) -> ShapeFunction:
    """Return shape function ``name`` (only ``"linear"`` so far) in ``precision``."""
    try:
        make = _SHAPES[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown shape function {name!r} (SolverConfig.shape_function): "
                         f"choose one of {sorted(_SHAPES)}") from None
    return make(precision)
