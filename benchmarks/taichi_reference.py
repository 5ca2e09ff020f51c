"""The standard scene's step written in Taichi: the yardstick for the CPU step.

    pip install taichi && python3 benchmarks/taichi_reference.py [--log2n 18] [--threads 1]

The same algorithm as `throughput.py`'s optimised CPU step: USL, linear hat, 2×2×2 particles a
cell, here sorted by cell (z fastest; warpmpm's CPU step keeps the sampling order, since its
default sorts on CUDA only), hypoelastic small-strain update (Eq. 15), FLIP gather fused with
the stress update and the volume update V¹ = V⁰ det(I + ∇v Δt), force scattered with mass and
momentum. No status checks, no boundary conditions, no ledger. Prints particle-updates per
second for the serial scatter (one thread, ``ti.loop_config(serialize=True)``) and the atomic
one, and milliseconds per kernel. Taichi is not a dependency of warpmpm: this script is only run
by hand, to compare on the same machine (its speed varies from run to run; run both back to back).
"""

import argparse
import time

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log2n", type=int, default=18, help="log2 of the particle count (a multiple of 3, as 15, 18, 21)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=30)
    a = ap.parse_args(argv)
    try:
        import taichi as ti
    except ImportError:
        raise SystemExit("this reference needs Taichi: pip install taichi")
    if a.log2n % 3:
        raise SystemExit(f"--log2n must be a multiple of 3 (a cube of cells, 8 particles each), got {a.log2n}")
    ti.init(arch=ti.cpu, cpu_max_num_threads=a.threads, default_fp=ti.f32, log_level=ti.WARN)
    nc = 2 ** ((a.log2n - 3) // 3)  # cells along each side of the block
    n = nc**3 * 8
    g = nc + 6
    dx = 1.0 / nc
    inv_dx = 1.0 / dx
    E, nu, rho = 1e6, 0.3, 1.0
    lam, mu = E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))
    c = ((lam + 2 * mu) / rho) ** 0.5
    dt = 0.4 * dx / c
    x = ti.Vector.field(3, ti.f32, n)
    v = ti.Vector.field(3, ti.f32, n)
    sig = ti.Matrix.field(3, 3, ti.f32, n)
    vol = ti.field(ti.f32, n)
    m = ti.field(ti.f32, n)
    gm = ti.field(ti.f32, (g, g, g))
    gp = ti.Vector.field(3, ti.f32, (g, g, g))
    gf = ti.Vector.field(3, ti.f32, (g, g, g))
    g0 = ti.Vector.field(3, ti.f32, (g, g, g))
    g1 = ti.Vector.field(3, ti.f32, (g, g, g))
    i, j, k, p, q, r = np.meshgrid(*[np.arange(nc)] * 3, *[np.arange(2)] * 3, indexing="ij")
    xs = (np.stack([i + 0.25 + 0.5 * p, j + 0.25 + 0.5 * q, k + 0.25 + 0.5 * r], -1).reshape(-1, 3) + 3) * dx
    x.from_numpy(xs.astype(np.float32))
    rel = (xs[:, 0] - xs[:, 0].mean()) / (nc * dx)
    vel = np.zeros_like(xs)
    vel[:, 0] = 0.01 * c * np.sin(np.pi * rel)
    v.from_numpy(vel.astype(np.float32))
    vol.from_numpy(np.full(n, dx**3 / 8, np.float32))
    m.from_numpy(np.full(n, rho * dx**3 / 8, np.float32))

    @ti.func
    def stencil(xp):
        # the hat's stencil base, weights (1 − f, f) and derivatives per axis
        xg = xp * inv_dx
        base = ti.cast(ti.floor(xg), ti.i32)
        f = xg - base
        return base, [1.0 - f, f], [ti.Vector([-inv_dx] * 3), ti.Vector([inv_dx] * 3)]

    def build(serial):
        @ti.kernel
        def p2g():
            for I in ti.grouped(gm):
                gm[I] = 0.0
                gp[I] = ti.Vector.zero(ti.f32, 3)
                gf[I] = ti.Vector.zero(ti.f32, 3)
            if ti.static(serial):
                ti.loop_config(serialize=True)
            for s in range(n):
                base, w, dw = stencil(x[s])
                mp = m[s]
                mv = mp * v[s]
                sv = -vol[s] * sig[s]
                for aa, bb, cc in ti.static(ti.ndrange(2, 2, 2)):
                    wt = w[aa][0] * w[bb][1] * w[cc][2]
                    gw = ti.Vector([dw[aa][0] * w[bb][1] * w[cc][2], w[aa][0] * dw[bb][1] * w[cc][2],
                                    w[aa][0] * w[bb][1] * dw[cc][2]])
                    node = base + ti.Vector([aa, bb, cc])
                    gm[node] += wt * mp
                    gp[node] += wt * mv
                    gf[node] += sv @ gw
        return p2g

    @ti.kernel
    def grid():
        for I in ti.grouped(gm):
            if gm[I] > 0:
                v0 = gp[I] / gm[I]
                g0[I] = v0
                g1[I] = v0 + dt * gf[I] / gm[I]

    @ti.kernel
    def g2p():
        for s in range(n):
            base, w, dw = stencil(x[s])
            vs = ti.Vector.zero(ti.f32, 3)
            dv = ti.Vector.zero(ti.f32, 3)
            grad = ti.Matrix.zero(ti.f32, 3, 3)
            for aa, bb, cc in ti.static(ti.ndrange(2, 2, 2)):
                wt = w[aa][0] * w[bb][1] * w[cc][2]
                gw = ti.Vector([dw[aa][0] * w[bb][1] * w[cc][2], w[aa][0] * dw[bb][1] * w[cc][2],
                                w[aa][0] * w[bb][1] * dw[cc][2]])
                node = base + ti.Vector([aa, bb, cc])
                v1 = g1[node]
                vs += wt * v1
                dv += wt * (v1 - g0[node])
                grad += v1.outer_product(gw)
            v[s] += dv
            x[s] += dt * vs
            de = 0.5 * (grad + grad.transpose()) * dt
            sig[s] += lam * de.trace() * ti.Matrix.identity(ti.f32, 3) + 2 * mu * de
            vol[s] *= (ti.Matrix.identity(ti.f32, 3) + grad * dt).determinant()

    rows = []
    for serial in (True, False):
        p2g = build(serial)
        for _ in range(3):
            p2g(), grid(), g2p()
        ti.sync()
        t0 = time.perf_counter()
        for _ in range(a.steps):
            p2g(), grid(), g2p()
        ti.sync()
        rate = n * a.steps / (time.perf_counter() - t0)
        ms = {}
        for name, kern in (("p2g", p2g), ("grid", grid), ("g2p_stress", g2p)):
            ti.sync()
            t0 = time.perf_counter()
            for _ in range(10):
                kern()
            ti.sync()
            ms[name] = 1e3 * (time.perf_counter() - t0) / 10
        rows.append(("serial" if serial else "atomic", rate, ms))
    print(f"\nTaichi {'.'.join(map(str, ti.__version__))} reference, cpu, {a.threads} thread(s), {n} particles, float32")
    print(f"{'scatter':>8} {'updates/s':>12} " + " ".join(f"{k + ' ms':>14}" for k in rows[0][2]))
    for name, rate, ms in rows:
        print(f"{name:>8} {rate:12.3e} " + " ".join(f"{t:14.2f}" for t in ms.values()))


if __name__ == "__main__":
    main()
