"""Single-point driver: call a material's ``update`` directly on given strain increments.

The driver runs any :class:`warpmpm.Material` (built-in or a user's) outside a simulation,
through the same public interface the solver uses: a small kernel calls
``update(params, σ, Δε, ΔW, Δt, q, row)`` for a sequence of increments, one thread per
independent path, and records the stress, the tangent L and the dissipation after each
increment. It is what the material tests use for closed-form stress paths and for checking
L against central finite differences; it is as useful when writing a material of one's own::

    from materials import J2Plasticity
    from materials.driver import PointDriver
    drv = PointDriver(J2Plasticity(E=200e3, nu=0.3, yield_stress=250.0))
    deps = np.zeros((100, 3, 3)); deps[:, 0, 1] = deps[:, 1, 0] = 1e-5   # simple shear
    out = drv.run(deps, dt=1.0)        # out.sigma (100, 3, 3), out.L (100, 6, 6), ...
    L, L_fd = drv.tangent_fd(out.sigma[-1], deps[-1], q0=out.q[-1])

Shapes: a path of ``m`` increments is ``deps`` of shape (m, 3, 3); ``n`` independent paths
are (n, m, 3, 3). Strains are dimensionless, stresses in the material's stress units,
``dt`` in time units, dissipation in stress units (energy per unit volume).
"""


import functools
from dataclasses import dataclass

import numpy as np
import warp as wp

from warpmpm import Material, Precision, get_precision
from warpmpm.stages.common import KERNEL_OPTIONS, for_device

__all__ = ["DriveResult", "PointDriver", "stress_voigt", "VOIGT_PAIRS"]

#: index pairs (i, j) of the Voigt order 11, 22, 33, 23, 13, 12
VOIGT_PAIRS = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))


def stress_voigt(sigma: np.ndarray) -> np.ndarray:
    """Voigt vector (…, 6) of symmetric tensors (…, 3, 3), order 11, 22, 33, 23, 13, 12."""
    sigma = np.asarray(sigma)
    return np.stack([sigma[..., i, j] for i, j in VOIGT_PAIRS], axis=-1)


@functools.cache
def _drive_kernel(precision: Precision, update, params_type):
    scalar, mat33, mat66 = precision.scalar, precision.mat33, precision.mat66

    @wp.kernel(**KERNEL_OPTIONS)
    def drive(
        params: params_type,
        sigma0: wp.array(dtype=mat33),
        deps: wp.array2d(dtype=mat33),
        dspin: wp.array2d(dtype=mat33),
        dts: wp.array2d(dtype=scalar),
        q: wp.array2d(dtype=scalar),
        sigma_out: wp.array2d(dtype=mat33),
        tangent_out: wp.array2d(dtype=mat66),
        diss_out: wp.array2d(dtype=scalar),
        q_out: wp.array3d(dtype=scalar),
    ):
        i = wp.tid()
        s = sigma0[i]
        for k in range(deps.shape[1]):
            s1, L, d = update(params, s, deps[i, k], dspin[i, k], dts[i, k], q, i)
            s = s1
            sigma_out[i, k] = s1
            tangent_out[i, k] = L
            diss_out[i, k] = d
            for j in range(q.shape[1]):
                q_out[i, k, j] = q[i, j]

    return drive


@dataclass(frozen=True)
class DriveResult:
    """What :meth:`PointDriver.run` returns, after each increment (float64 numpy arrays).

    Attributes (leading ``n,`` only for several paths):
        sigma: stress σ¹, shape (n, m, 3, 3).
        L: tangent stiffness, (n, m, 6, 6), Voigt order 11, 22, 33, 23, 13, 12,
            engineering shear strains.
        dissipation: energy dissipated per unit volume in each increment, (n, m).
        q: internal variables after each increment, (n, m, n_internal).
    """

    sigma: np.ndarray
    L: np.ndarray
    dissipation: np.ndarray
    q: np.ndarray


class PointDriver:
    """Drives one material at single points (no grid, no particles).

    Args:
        material: any :class:`warpmpm.Material`.
        precision: ``"float64"`` (default; what tangent checks need) or ``"float32"``.
        device: Warp device, ``"cpu"`` by default.
    """

    def __init__(self, material: Material, precision: str = "float64", device: str = "cpu"):
        if not isinstance(material, Material):
            raise TypeError(f"PointDriver needs a warpmpm.Material, got {material!r}")
        self.material = material
        self.precision = get_precision(precision)
        self.device = wp.get_device(device)
        self._mk = material.kernel(self.precision)
        self._kernel = _drive_kernel(self.precision, self._mk.update, self._mk.params._cls)

    @property
    def n_internal(self) -> int:
        return int(self.material.n_internal)

    def run(self, deps, dspin=None, dt=1.0, sigma0=None, q0=None) -> DriveResult:
        """Apply increments ``deps`` (m, 3, 3) — or (n, m, 3, 3) for n paths — in order.

        Args:
            deps: strain increments Δε (symmetric; dimensionless).
            dspin: spin increments ΔW (skew), same shape; None for zero.
            dt: time increment of each update (time): a number, an (m,) or an (n, m) array.
            sigma0: initial stress, (3, 3) or (n, 3, 3); None for zero.
            q0: initial internal variables, (n_internal,) or (n, n_internal); None for the
                material's :meth:`~warpmpm.Material.initial_internal`.
        """
        deps = np.asarray(deps, dtype=np.float64)
        single = deps.ndim == 3
        if single:
            deps = deps[None]
        if deps.ndim != 4 or deps.shape[-2:] != (3, 3):
            raise ValueError(f"deps must have shape (m, 3, 3) or (n, m, 3, 3), got {deps.shape}")
        n, m = deps.shape[:2]
        if not np.allclose(deps, np.swapaxes(deps, -1, -2), rtol=0, atol=1e-14 * max(1.0, np.abs(deps).max())):
            raise ValueError("deps must be symmetric")
        dspin = np.zeros_like(deps) if dspin is None else np.broadcast_to(np.asarray(dspin, np.float64), deps.shape)
        dts = np.broadcast_to(np.asarray(dt, dtype=np.float64), (n, m)) if np.ndim(dt) < 2 else np.asarray(dt, np.float64)
        if dts.shape != (n, m) or not np.all(dts > 0):
            raise ValueError(f"dt must be > 0, broadcastable to ({n}, {m})")
        s0 = np.zeros((n, 3, 3)) if sigma0 is None else np.broadcast_to(np.asarray(sigma0, np.float64), (n, 3, 3))
        nq = self.n_internal
        if q0 is None:
            q = np.asarray(self.material.initial_internal(n), dtype=np.float64).reshape(n, nq)
        else:
            q = np.broadcast_to(np.asarray(q0, dtype=np.float64), (n, nq))

        P, dev = self.precision, self.device
        arr = lambda a, dtype: wp.array(np.ascontiguousarray(a), dtype=dtype, device=dev)  # noqa: E731
        sigma_out = wp.zeros((n, m), dtype=P.mat33, device=dev)
        tangent_out = wp.zeros((n, m), dtype=P.mat66, device=dev)
        diss_out = wp.zeros((n, m), dtype=P.scalar, device=dev)
        q_out = wp.zeros((n, m, nq), dtype=P.scalar, device=dev)
        wp.launch(
            for_device(self._kernel, dev),  # the solver's CPU kernels' arithmetic (no fused multiply-adds)
            dim=n,
            inputs=[self._mk.params, arr(s0, P.mat33), arr(deps, P.mat33), arr(dspin, P.mat33), arr(dts, P.scalar),
                    arr(q, P.scalar), sigma_out, tangent_out, diss_out, q_out],
            device=dev,
        )
        out = [a.numpy().astype(np.float64) for a in (sigma_out, tangent_out, diss_out, q_out)]
        if single:
            out = [a[0] for a in out]
        return DriveResult(*out)

    def tangent_fd(self, sigma0, deps, dspin=None, dt=1.0, q0=None, h=None) -> tuple[np.ndarray, np.ndarray]:
        """The material's L for one increment and its central finite-difference estimate.

        Each engineering strain component e_J of ``deps`` (shears: e = 2Δε_ij) is perturbed
        by ±h from the same start state (σ⁰, q⁰), and column J of the estimate is
        (σ(e + h e_J) − σ(e − h e_J)) / 2h in Voigt form. ``h`` defaults to 1e-6 times the
        largest strain component (at least 1e-12).

        Returns:
            (L, L_fd), each (6, 6).
        """
        deps = np.asarray(deps, dtype=np.float64)
        if h is None:
            h = max(1e-6 * float(np.abs(deps).max()), 1e-12)
        batch = np.repeat(deps[None], 13, axis=0)
        for J, (i, j) in enumerate(VOIGT_PAIRS):
            for sign, row in ((1.0, 1 + 2 * J), (-1.0, 2 + 2 * J)):
                if i == j:
                    batch[row, i, i] += sign * h
                else:
                    batch[row, i, j] += sign * 0.5 * h
                    batch[row, j, i] += sign * 0.5 * h
        spin = None if dspin is None else np.broadcast_to(np.asarray(dspin, np.float64), (13, 1, 3, 3))
        res = self.run(batch[:, None], dspin=spin, dt=dt, sigma0=sigma0, q0=q0)
        s = stress_voigt(res.sigma[:, 0])
        L_fd = np.stack([(s[1 + 2 * J] - s[2 + 2 * J]) / (2 * h) for J in range(6)], axis=1)
        return res.L[0, 0], L_fd
