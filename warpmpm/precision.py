"""Floating-point precision of a simulation: the Warp scalar, vector and matrix types.

A simulation runs entirely in one precision (``"float32"`` for speed, ``"float64"`` for
energy studies); energy-ledger sums are accumulated in float64 either way. Kernel
factories take a :class:`Precision` and are specialised to it at code-generation time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import warp as wp

__all__ = ["Precision", "PrecisionName", "get_precision"]

PrecisionName = Literal["float32", "float64"]


@dataclass(frozen=True)
class Precision:
    """The Warp types of one floating-point precision.

    Attributes:
        name: ``"float32"`` or ``"float64"``.
        scalar: Warp scalar type.
        vec3: 3-vector of ``scalar``.
        mat33: 3x3 matrix of ``scalar`` (stress, velocity gradient).
        mat66: 6x6 matrix of ``scalar``: a tangent stiffness L in Voigt notation,
            order (11, 22, 33, 23, 13, 12), acting on engineering shear strains.
        numpy: matching numpy dtype.
        eps: machine epsilon of ``scalar``.
    """

    name: str
    scalar: type
    vec3: type
    mat33: type
    mat66: type
    numpy: type
    eps: float


def _make(name: str, scalar, np_dtype) -> Precision:
    return Precision(
        name=name,
        scalar=scalar,
        vec3=wp.types.vector(3, scalar),
        mat33=wp.types.matrix((3, 3), scalar),
        mat66=wp.types.matrix((6, 6), scalar),
        numpy=np_dtype,
        eps=float(np.finfo(np_dtype).eps),
    )


_PRECISIONS = {
    "float32": _make("float32", wp.float32, np.float32),
    "float64": _make("float64", wp.float64, np.float64),
}


def get_precision(name: str | Precision) -> Precision:
    """Return the :class:`Precision` called ``name`` (``"float32"`` or ``"float64"``)."""
    if isinstance(name, Precision):
        return name
    try:
        return _PRECISIONS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown precision {name!r}: choose 'float32' (speed) or 'float64' (energy studies)"
        ) from None
