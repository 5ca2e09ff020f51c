"""What the gather's safety checks cost: the arithmetic of `taichi_reference.py`'s gather and
stress update (FLIP, linear hat, small-strain hypoelastic update, V¹ = V⁰ det(I + ∇v Δt)) as a
stand-alone Warp kernel, alone and with warpmpm's guards added one by one:

* ``inside``: the in-grid test of the particle's stencil and the early return (the solver's
  ``stencil_inside``; out-of-bounds reads otherwise);
* ``finite``: the non-finite tests of x¹, v¹ and σ¹ and the runaway guard on |Δε| (the status
  checks of ``stages/g2p.py`` and ``stages/stress.py``), flagged through one atomic;
* ``both``.

The variants are compiled in one process and timed interleaved, best of ``--repeats``
launches of each, by ``time.process_time`` on the CPU (other processes' time does not count),
so their differences are measured in the same state of the machine. No warpmpm code runs:
this separates the cost of what the solver checks from the cost of how its kernels are
written (compare `throughput.py --kernel-times`, whose ``g2p_stress`` row is the whole gather).

    python3 benchmarks/guard_cost.py [--log2n 18] [--repeats 25] [--device cpu]
"""

import argparse
import time

import numpy as np
import warp as wp

VARIANTS = ("plain", "inside", "finite", "both")


@wp.func
def _gather(xg: wp.vec3, b: wp.vec3i, v0: wp.array(dtype=wp.vec3), v1: wp.array(dtype=wp.vec3), inv_dx: float,
            nodes: int):
    # Σ S v¹, Σ S (v¹ − v⁰) and Σ v¹ ⊗ ∇S over the hat's 2×2×2 stencil (paper Eqs. 12-14)
    f = xg - wp.vec3(float(b[0]), float(b[1]), float(b[2]))
    wx = wp.vec2(1.0 - f[0], f[0])
    wy = wp.vec2(1.0 - f[1], f[1])
    wz = wp.vec2(1.0 - f[2], f[2])
    dw = wp.vec2(-inv_dx, inv_dx)
    vs = wp.vec3()
    dv = wp.vec3()
    grad = wp.mat33()
    base = (b[0] * nodes + b[1]) * nodes + b[2]
    for a in range(2):
        for c in range(2):
            for d in range(2):
                w = wx[a] * wy[c] * wz[d]
                gw = wp.vec3(dw[a] * wy[c] * wz[d], wx[a] * dw[c] * wz[d], wx[a] * wy[c] * dw[d])
                node = base + (a * nodes + c) * nodes + d
                n1 = v1[node]
                vs += w * n1
                dv += w * (n1 - v0[node])
                grad += wp.outer(n1, gw)
    return vs, dv, grad


def make_kernel(variant: str):
    inside = variant in ("inside", "both")
    finite = variant in ("finite", "both")

    @wp.kernel(enable_backward=False, module="unique")
    def gather_update(x: wp.array(dtype=wp.vec3), x_new: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3),
                      sigma: wp.array(dtype=wp.mat33), vol: wp.array(dtype=float), v0: wp.array(dtype=wp.vec3),
                      v1: wp.array(dtype=wp.vec3), status: wp.array(dtype=wp.int32), inv_dx: float, nodes: int,
                      dt: float, lam: float, mu: float, limit2: float):
        p = wp.tid()
        xp = x[p]
        xg = xp * inv_dx
        if wp.static(inside):
            hi = float(nodes - 1)
            if not (xg[0] >= 0.0 and xg[1] >= 0.0 and xg[2] >= 0.0 and xg[0] < hi and xg[1] < hi and xg[2] < hi):
                x_new[p] = xp
                return
        b = wp.vec3i(int(wp.floor(xg[0])), int(wp.floor(xg[1])), int(wp.floor(xg[2])))
        vs, dv, grad = _gather(xg, b, v0, v1, inv_dx, nodes)
        vp = v[p] + dv
        xn = xp + dt * vs
        v[p] = vp
        x_new[p] = xn
        de = 0.5 * (grad + wp.transpose(grad)) * dt
        s1 = sigma[p] + lam * wp.trace(de) * wp.identity(n=3, dtype=float) + 2.0 * mu * de
        sigma[p] = s1
        vol[p] = vol[p] * wp.determinant(wp.identity(n=3, dtype=float) + grad * dt)
        if wp.static(finite):
            q = wp.dot(xn, xn) + wp.dot(vp, vp)  # q − q is 0 for a finite q only
            s = wp.ddot(s1, s1)
            if not (q - q == 0.0) or not (s - s == 0.0) or wp.ddot(de, de) > limit2:
                wp.atomic_add(status, 0, 1)

    return gather_update


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log2n", type=int, default=18, help="log2 of the particle count (a multiple of 3)")
    ap.add_argument("--repeats", type=int, default=25)
    ap.add_argument("--device", default="cpu")
    a = ap.parse_args(argv)
    if a.log2n % 3 or a.log2n < 6:
        raise SystemExit(f"--log2n must be a multiple of 3, at least 6, got {a.log2n}")
    from warpmpm.warp_setup import init_warp

    init_warp()
    nc = 2 ** ((a.log2n - 3) // 3)  # cells along the block's edge, 8 particles a cell
    nodes = nc + 6
    dx = 1.0 / nc
    dev = a.device
    i, j, k, p, q, r = np.meshgrid(*[np.arange(nc)] * 3, *[np.arange(2)] * 3, indexing="ij")
    xs = (np.stack([i + 0.25 + 0.5 * p, j + 0.25 + 0.5 * q, k + 0.25 + 0.5 * r], -1).reshape(-1, 3) + 3) * dx
    n = len(xs)
    rng = np.random.default_rng(0)
    nv = nodes**3
    arrays = [wp.array(xs.astype(np.float32), dtype=wp.vec3, device=dev), wp.zeros(n, dtype=wp.vec3, device=dev),
              wp.zeros(n, dtype=wp.vec3, device=dev), wp.zeros(n, dtype=wp.mat33, device=dev),
              wp.full(n, dx**3 / 8, dtype=float, device=dev),
              wp.array(1e-3 * rng.random((nv, 3)).astype(np.float32), dtype=wp.vec3, device=dev),
              wp.array(1e-3 * rng.random((nv, 3)).astype(np.float32), dtype=wp.vec3, device=dev),
              wp.zeros(1, dtype=wp.int32, device=dev)]
    args = arrays + [1.0 / dx, nodes, 1e-4, 5.7e5, 3.8e5, 0.25]
    kernels = {v: make_kernel(v) for v in VARIANTS}
    for kern in kernels.values():  # compile and load
        wp.launch(kern, n, args, device=dev)
    wp.synchronize_device(dev)
    clock = time.process_time if wp.get_device(dev).is_cpu else time.perf_counter
    best = dict.fromkeys(VARIANTS, float("inf"))
    for _ in range(a.repeats):
        for v, kern in kernels.items():
            t0 = clock()
            wp.launch(kern, n, args, device=dev)
            wp.synchronize_device(dev)
            best[v] = min(best[v], clock() - t0)
    print(f"guards of the gather and stress update, {n:,} particles, {dev}, best of {a.repeats} (ms a launch)")
    print(f"{'variant':>8} {'ms':>8} {'added':>8}")
    for v in VARIANTS:
        print(f"{v:>8} {1e3 * best[v]:8.2f} {1e3 * (best[v] - best['plain']):+8.2f}")


if __name__ == "__main__":
    main()
