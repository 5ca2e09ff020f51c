"""The block-summed scatter (SolverConfig(scatter="block"), kernels.make_p2g with a BlockRegion): each
thread block sums its particles' contributions in shared memory before the global atomics.
It must give the atomic scatter's results to round-off for every scheme, shape function and
transfer, sorted or not, and refuse bad settings."""

import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

import warpmpm as mpm
from test_core import random_block

ROOT = Path(__file__).resolve().parents[1]
# the block scatter on the CPU is deliberate here (correctness, not speed)
pytestmark = pytest.mark.filterwarnings("ignore::warpmpm.PerformanceWarning")


@pytest.mark.parametrize("scheme", ["USL", "MUSL", "USF"])
@pytest.mark.parametrize("shape,transfer", [("linear", "FLIP"), ("quadratic", "FLIP"), ("quadratic", "APIC")])
def test_block_scatter_matches_atomic_scatter(device, scheme, shape, transfer):
    """The block-summed and the warp-summed scatter (scatter="warp": on CUDA, a cell's lanes
    summed by shuffles) give the atomic scatter's particles and ledger to round-off."""
    out = []
    for scatter in ("atomic", "block", "warp"):
        sim = random_block(device, scheme, "float64", energy=True, shape_function=shape, transfer=transfer,
                           sort_interval=4, scatter=scatter, block_dim=64)
        sim.run(40)
        out.append((sim.particles(), sim.ledger.terms()))
    (pa, ta) = out[0]
    for pb, tb in out[1:]:
        for key in ("x", "v", "stress", "volume"):
            scale = max(1e-30, np.max(np.abs(pa[key])))
            assert np.max(np.abs(pa[key] - pb[key])) <= 1e-12 * scale, key
        np.testing.assert_allclose(tb["total"], ta["total"], rtol=1e-12)
        np.testing.assert_allclose(tb["cum_error"], ta["cum_error"], rtol=0, atol=1e-12 * ta["total"][0])


def test_block_scatter_sums_in_shared_memory_on_cpu_blocks():
    """With CPU blocks on (a block of 64 lanes, as on the GPU), the shared-memory sums are
    taken, and the grid equals the atomic scatter's to round-off (not bit for bit: the
    additions come in another order). Run apart: the setting changes how CPU kernels build."""
    script = textwrap.dedent("""
        import numpy as np, warp as wp
        wp.config.quiet = True
        wp.config.log_level = wp.LOG_WARNING
        wp.config.enable_cpu_blocks = True
        from warpmpm import kernels as K
        from warpmpm.precision import get_precision
        from warpmpm.shape import get_shape_function
        P = get_precision("float64")
        rng = np.random.default_rng(3)
        nodes, n, h = (12, 9, 14), 2000, 0.1
        x = rng.uniform(0.0, 1.0, (n, 3)) * (np.array(nodes) - 1.001) * h
        key = np.floor(x / h).astype(int)
        x = x[np.lexsort((key[:, 2], key[:, 1], key[:, 0]))]  # sorted by cell, z fastest
        worst, differs = 0.0, False
        for name in ("linear", "quadratic"):
            sh = get_shape_function(name, P)
            pad = sh.pad
            xs = x + pad * h
            arr = lambda a, t: wp.array(a, dtype=t, device="cpu")
            ins = [arr(xs, P.vec3), arr(rng.normal(size=(n, 3)), P.vec3), arr(rng.uniform(1, 2, n), P.scalar),
                   arr(rng.normal(size=(n, 3, 3)), P.mat33), arr(rng.uniform(1, 2, n), P.scalar),
                   arr(rng.normal(size=(n, 3, 3)), P.mat33)]
            grids = []
            for block in (False, True):
                shp = tuple(k + 2 * pad for k in nodes)
                g = [wp.zeros(shp, dtype=P.scalar), wp.zeros(shp, dtype=P.vec3), wp.zeros(shp, dtype=P.vec3)]
                st = wp.zeros(K.STATUS_SIZE, dtype=wp.int32)
                tail = [P.vec3(0.0, 0.0, 0.0), P.scalar(1.0 / h), wp.vec3i(*shp)] + [a.flatten() for a in g] + [st]
                if block:
                    reg = K.BlockRegion.for_block(64, sh.stencil, 8, shp)
                    wp.launch(K.make_p2g(P, sh, True, True, True, reg), 2048, ins + [n] + tail, block_dim=64)
                else:
                    wp.launch(K.make_p2g(P, sh, True, True, True), n, ins + [n] + tail)
                assert st.numpy()[K.STATUS_OUT_OF_GRID] == 0
                grids.append([a.numpy() for a in g])
            for a, b in zip(*grids):
                worst = max(worst, float(np.max(np.abs(a - b)) / np.max(np.abs(a))))
                differs = differs or not np.array_equal(a, b)
        print(worst, differs)
    """)
    r = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=600,
                       env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr[-2000:]
    worst, differs = r.stdout.split()[-2:]
    assert float(worst) < 1e-13
    assert differs == "True"  # the block sums were taken (another order of additions)


@pytest.mark.filterwarnings("default::warpmpm.PerformanceWarning")
def test_block_scatter_warns_where_it_cannot_pay(device):
    """On the CPU a block is one thread, and unsorted particles miss the block's box: either
    way the block scatter only adds work, and the user is told so at set-up (once)."""
    if device == "cpu":
        with pytest.warns(mpm.PerformanceWarning, match="on the CPU") as record:
            random_block(device, "USL", "float32", scatter="block")
    else:
        with pytest.warns(mpm.PerformanceWarning, match="sort_interval=0") as record:
            random_block(device, "USL", "float32", scatter="block", sort_interval=0)
    # once, and pointing at the line that built the Simulation (in random_block)
    assert len(record) == 1 and Path(record[0].filename).name == "test_core.py"
    with warnings.catch_warnings():
        warnings.simplefilter("error", mpm.PerformanceWarning)
        random_block(device, "USL", "float32")  # the atomic default never warns
        if device != "cpu":
            random_block(device, "USL", "float32", scatter="block")  # sorted on CUDA: it may pay


@pytest.mark.parametrize("bad,match", [({"scatter": "shared"}, "scatter"), ({"block_dim": 16}, "block_dim"),
                                       ({"block_dim": 2048}, "block_dim"), ({"block_dim": 64.5}, "block_dim")])
def test_block_scatter_settings_are_checked(bad, match):
    with pytest.raises((ValueError, TypeError), match=match):
        mpm.SolverConfig(**bad)


def test_block_region_fits_shared_memory():
    """The box of a block-summed scatter is capped to the shared memory a block may take
    (40 KB: 48 KB is CUDA's default limit per block): float64, B-spline, 1024 threads would
    need 5 × 5 × 132 nodes uncapped."""
    from warpmpm.kernels import BlockRegion

    full = BlockRegion.for_block(1024, 3, 8, (200, 200, 200))
    assert full == (5, 5, 132)
    capped = BlockRegion.for_block(1024, 3, 8, (200, 200, 200), max_nodes=40960 // 56)
    assert capped[0] * capped[1] * capped[2] * 56 <= 40960 and capped[0] == 5 and capped[1] == 5
    with pytest.raises(ValueError, match="scatter='atomic'"):
        BlockRegion.for_block(128, 3, 8, (200, 200, 200), max_nodes=50)


def test_block_scatter_with_cpu_blocks_handles_every_variant_and_stray_particle():
    """With 32- and 64-lane CPU blocks: unsorted particles, particles outside the grid and a
    NaN position, a particle count that is no multiple of the block, every variant (mass,
    fused force, APIC) and both stencils give the atomic scatter's grid to round-off and the
    same out-of-grid count, in the plain stencil order and in CUDA's rotated one; a whole
    MUSL run on a periodic bar, unsorted and sorted, matches
    the atomic run to round-off. Run apart: the setting changes how CPU kernels build."""
    script = textwrap.dedent("""
        import sys
        import numpy as np, warp as wp
        wp.config.quiet = True
        wp.config.log_level = wp.LOG_WARNING
        wp.config.enable_cpu_blocks = True
        sys.path.insert(0, "tests")
        from warpmpm import kernels as K
        from warpmpm.precision import get_precision
        from warpmpm.shape import get_shape_function
        from test_periodic import periodic_bar
        P = get_precision("float64")
        rng = np.random.default_rng(7)
        nodes, n, h = (10, 7, 12), 1500, 0.1
        worst = 0.0
        arr = lambda a, t: wp.array(a, dtype=t, device="cpu")
        for name in ("linear", "quadratic"):
            sh = get_shape_function(name, P)
            shp = tuple(k + 2 * sh.pad for k in nodes)
            x = rng.uniform(0.0, 1.0, (n, 3)) * (np.array(nodes) - 1.001) * h + sh.pad * h
            x[::97] = -0.5  # outside
            x[5] = np.nan
            for flags in ((True, True, True), (True, False, False), (False, False, True), (True, True, False)):
                ins = [arr(x, P.vec3), arr(rng.normal(size=(n, 3)), P.vec3), arr(rng.uniform(1, 2, n), P.scalar),
                       arr(rng.normal(size=(n, 3, 3)), P.mat33), arr(rng.uniform(1, 2, n), P.scalar),
                       arr(rng.normal(size=(n, 3, 3)), P.mat33)]
                res = []
                # the plain atomic scatter first (the reference), then the stencil visited in
                # rotated orders (CUDA's), atomic and in 32-lane blocks
                for bd, rot in ((0, False), (0, True), (64, False), (32, True)):
                    g = [wp.zeros(shp, dtype=P.scalar), wp.zeros(shp, dtype=P.vec3), wp.zeros(shp, dtype=P.vec3)]
                    st = wp.array([0, 2**31 - 1] + [0] * (K.STATUS_SIZE - 2), dtype=wp.int32)
                    tail = [P.vec3(0.0, 0.0, 0.0), P.scalar(1.0 / h), wp.vec3i(*shp)] + [a.flatten() for a in g] + [st]
                    if bd:
                        reg = K.BlockRegion.for_block(bd, sh.stencil, 8, shp)
                        wp.launch(K.make_p2g(P, sh, *flags, reg, rot), -(-n // bd) * bd, ins + [n] + tail, block_dim=bd)
                    else:
                        wp.launch(K.make_p2g(P, sh, *flags, None, rot), n, ins + [n] + tail)
                    res.append(([a.numpy() for a in g], st.numpy()[:2].tolist()))
                for g, s in res[1:]:
                    assert s == res[0][1] and s[0] > 0, (s, res[0][1])
                    for a, b in zip(res[0][0], g):
                        if np.max(np.abs(a)) > 0:
                            worst = max(worst, float(np.max(np.abs(a - b)) / np.max(np.abs(a))))
        sim_worst = 0.0
        for sort in (0, 3):
            out = []
            for scatter in ("atomic", "block"):
                sim = periodic_bar("cpu", "MUSL", scatter=scatter, block_dim=32, sort_interval=sort)
                sim.run(100)
                out.append(sim.particles())
            for k in ("x", "v", "stress"):
                sim_worst = max(sim_worst, float(np.max(np.abs(out[0][k] - out[1][k])) / np.max(np.abs(out[0][k]))))
        print(worst, sim_worst)
    """)
    r = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=900,
                       env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr[-2000:]
    worst, sim_worst = (float(v) for v in r.stdout.split()[-2:])
    assert worst < 1e-13 and sim_worst < 1e-12


@pytest.mark.parametrize("shape", ["linear", "quadratic", "ugimp"])
def test_rotated_stencil_order_gives_the_same_force_scatter(shape):
    """The force scatter (Eq. 9) with each particle's stencil visited in CUDA's rotated order
    adds the same terms to the same nodes as the plain order: the grids agree to round-off,
    particles of every rotation (index mod stencil³) included, a stray one outside skipped."""
    import warp as wp
    from warpmpm import kernels as K
    from warpmpm.precision import get_precision
    from warpmpm.shape import get_shape_function

    P = get_precision("float64")
    sh = get_shape_function(shape, P, 0.25)
    rng = np.random.default_rng(3)
    nodes, n, h = (9, 8, 10), 700, 0.5
    shp = tuple(k + 2 * sh.pad for k in nodes)
    x = rng.uniform(0.0, 1.0, (n, 3)) * (np.array(nodes) - 1.001) * h + sh.pad * h
    x[13] = -1.0
    sigma = wp.array(rng.normal(size=(n, 3, 3)), dtype=P.mat33, device="cpu")
    vol = wp.array(rng.uniform(1, 2, n), dtype=P.scalar, device="cpu")
    xs = wp.array(x, dtype=P.vec3, device="cpu")
    grids = []
    for rot in (False, True):
        g = wp.zeros(shp, dtype=P.vec3, device="cpu")
        wp.launch(K.make_p2g_force(P, sh, rot), n, [xs, sigma, vol, P.vec3(0.0, 0.0, 0.0), P.scalar(1.0 / h),
                                                    wp.vec3i(*shp), g.flatten()], device="cpu")
        grids.append(g.numpy())
    plain, rotated = grids
    assert np.count_nonzero(np.abs(plain).sum(axis=-1)) > 0.5 * np.prod(shp)
    assert np.max(np.abs(rotated - plain)) <= 1e-13 * np.max(np.abs(plain))


def test_default_scatter_is_warp_summed_on_cuda_when_sorted(device):
    """scatter=None: the warp-summed scatter on CUDA with sorting on (its default), the atomic
    one on the CPU and wherever particles are left unsorted; an explicit choice always holds."""
    from warpmpm.cuda_codegen import recording_launches

    def built(**cfg):
        with recording_launches() as launched:
            sim = random_block(device, "USL", "float32", **cfg)
        block = any(bd is not None for _, bd in launched)  # the tile kernel launches with a block size
        return sim._scatter, block

    assert built() == ("warp" if device.startswith("cuda") else "atomic", False)
    assert built(sort_interval=0) == ("atomic", False)
    assert built(scatter="atomic", sort_interval=4) == ("atomic", False)
    assert built(scatter="warp", sort_interval=4) == ("warp", False)
    assert built(scatter="block", sort_interval=4) == ("block", True)


def _scatter_inputs(x, P, device, rng):
    """make_p2g's particle arguments for positions ``x`` (n, 3): random velocities, masses,
    stresses, volumes and affine matrices, and n."""
    import warp as wp

    n = len(x)
    arr = lambda a, t: wp.array(a, dtype=t, device=device)
    return [arr(x, P.vec3), arr(rng.normal(size=(n, 3)), P.vec3), arr(rng.uniform(1, 2, n), P.scalar),
            arr(rng.normal(size=(n, 3, 3)), P.mat33), arr(rng.uniform(1, 2, n), P.scalar),
            arr(rng.normal(size=(n, 3, 3)), P.mat33), n]


def _scatter_to_fresh_grid(kernel, dim, inputs, P, nodes, h, device, block_dim=None):
    """Launch a make_p2g kernel onto zeroed grids of ``nodes``: the grids (mass, momentum,
    force, as float64 numpy arrays) and the status's out-of-grid count and first index."""
    import warp as wp
    from warpmpm import kernels as K

    g = [wp.zeros(nodes, dtype=t, device=device) for t in (P.scalar, P.vec3, P.vec3)]
    st = wp.array([0, 2**31 - 1] + [0] * (K.STATUS_SIZE - 2), dtype=wp.int32, device=device)
    tail = [P.vec3(0.0, 0.0, 0.0), P.scalar(1.0 / h), wp.vec3i(*nodes)] + [a.flatten() for a in g] + [st]
    wp.launch(kernel, dim, inputs + tail, device=device, block_dim=block_dim or 256)
    return [a.numpy().astype(np.float64) for a in g], st.numpy()[:2].tolist()


@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_native_block_scatter_matches_atomic_scatter(device, precision):
    """The block scatter summed in a static shared-memory array (make_p2g(native_block=True),
    two barriers a block), in the plain and the rotated stencil order, with mass, fused force
    and APIC, on sorted particles with a few outside the grid and a count that is no multiple
    of the block: the atomic scatter's grid to round-off and the same out-of-grid count. On
    CUDA the shared sums must be taken (the grid differs from the atomic one in the last bits
    somewhere); on the CPU there is no shared array, so every contribution goes straight to the
    grid, in the atomic scatter's order: the same grid bit for bit."""
    from warpmpm import kernels as K
    from warpmpm.precision import get_precision
    from warpmpm.shape import get_shape_function

    P = get_precision(precision)
    rng = np.random.default_rng(11)
    nodes, n, h, bd = (12, 9, 14), 3001, 0.1, 64
    x = rng.uniform(0.0, 1.0, (n, 3)) * (np.array(nodes) - 1.001) * h
    key = np.floor(x / h).astype(int)
    x = x[np.lexsort((key[:, 2], key[:, 1], key[:, 0]))]  # sorted by cell, z fastest
    x[::301] = -0.5  # outside the grid
    sh = get_shape_function("linear", P)
    ins = _scatter_inputs(x, P, device, rng)
    tol = 1e-5 if precision == "float32" else 1e-13
    for flags in ((True, True, True), (True, True, False), (False, False, False)):
        for rot in (False, True):
            reg = K.BlockRegion.for_block(bd, sh.stencil, 8, nodes)
            res = [_scatter_to_fresh_grid(K.make_p2g(P, sh, *flags, None, rot), n, ins, P, nodes, h, device),
                   _scatter_to_fresh_grid(K.make_p2g(P, sh, *flags, reg, rot, native_block=True), -(-n // bd) * bd,
                                          ins, P, nodes, h, device, block_dim=bd)]
            (ga, sa), (gb, sb) = res
            assert sa == sb and sa[0] == len(x[::301]), (sa, sb)
            for name, a, b in zip(("mass", "momentum", "force"), ga, gb):
                if not np.any(a):
                    continue
                assert np.max(np.abs(a - b)) <= tol * np.max(np.abs(a)), (flags, rot, name)
                if device == "cpu":
                    assert np.array_equal(a, b), (flags, rot, name)
            if device != "cpu":
                assert any(not np.array_equal(a, b) for a, b in zip(ga, gb)), "the shared sums were not taken"


def test_warp_summed_scatter_matches_atomic_for_every_segment_length(device):
    """The warp-summed scatter (make_p2g(warp_sum=True)) on particles in runs of one cell of
    1, 2, 3, 4, 5, 8, 9, 16, 17 and 32 particles (each scan-round count from 0 to 5, runs
    across warp boundaries, a partial last warp) with a few particles outside the grid: the
    atomic scatter's grid to round-off, with mass, fused force and APIC."""
    from warpmpm import kernels as K
    from warpmpm.precision import get_precision
    from warpmpm.shape import get_shape_function

    P = get_precision("float64")
    rng = np.random.default_rng(5)
    nodes, h = (10, 9, 11), 0.1
    lengths = [1, 2, 3, 4, 5, 8, 9, 16, 17, 32, 32, 1, 17, 9, 3, 2, 1, 5]
    cells = rng.choice(np.prod(np.array(nodes) - 1), size=len(lengths), replace=False)
    ijk = np.stack(np.unravel_index(cells, np.array(nodes) - 1), -1)
    x = np.concatenate([(ijk[i] + rng.uniform(0.05, 0.95, (L, 3))) * h for i, L in enumerate(lengths)])
    x[[7, 70, 150]] = -1.0  # outside the grid
    n = len(x)
    sh = get_shape_function("linear", P)
    ins = _scatter_inputs(x, P, device, rng)
    res = [_scatter_to_fresh_grid(K.make_p2g(P, sh, True, True, True, warp_sum=w), n, ins, P, nodes, h, device)
           for w in (False, True)]
    (ga, sa), (gb, sb) = res
    assert sa == sb == [3, 7]
    for a, b in zip(ga, gb):
        assert np.max(np.abs(a - b)) <= 1e-13 * np.max(np.abs(a))
