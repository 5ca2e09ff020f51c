"""The packed grid (SolverConfig(packed_grid=True)): a node's momentum and mass in one float32
vec4, its force in another, so that a scatter adds a node sum with two vector reductions. It
must give the separate arrays' results (bit for bit on the CPU, whose adds come in the same
order; to float32 round-off on CUDA), take exactly 4 more bytes a node, and refuse float64."""

import numpy as np
import pytest
import warp as wp

import warpmpm as mpm
from materials import Hypoelastic
from warpmpm import stages as K
from warpmpm.precision import get_precision
from warpmpm.shape import get_shape_function
from test_core import random_block



@pytest.mark.parametrize("scheme", ["USL", "MUSL", "USF"])
@pytest.mark.parametrize("scatter", ["atomic", "warp"])
def test_packed_grid_gives_the_separate_arrays_results(device, scheme, scatter):
    """Particles and energy ledger after 30 steps, packed against separate grid arrays."""
    out = []
    for packed in (False, True):
        sim = random_block(device, scheme, "float32", energy=True, sort_interval=4, scatter=scatter,
                           packed_grid=packed)
        sim.run(30)
        out.append((sim.particles(), sim.ledger.terms(), sim.device_bytes(), int(np.prod(sim.model.nodes))))
    (pa, ta, ba, nodes), (pb, tb, bb, _) = out
    exact = device == "cpu"
    for key in ("x", "v", "stress", "volume"):
        if exact:
            np.testing.assert_array_equal(pb[key], pa[key], err_msg=key)
        else:
            scale = np.max(np.abs(pa[key]))
            assert np.max(np.abs(pb[key] - pa[key])) <= 1e-5 * scale, key
    rtol = 0 if exact else 1e-5
    np.testing.assert_allclose(tb["total"], ta["total"], rtol=rtol)
    # the momentum moved (the scene translates and spins): a wrong layout could not pass by luck
    assert np.max(np.abs(pa["v"])) > 1e-3
    assert bb - ba == 4 * nodes  # mass shares momentum's vec4; force's vec4 has one unused float


def test_packed_p2g_adds_mass_and_momentum_to_their_views(device):
    """One particle on a node plane corner: the packed scatter's vec4s hold (momentum, mass) and
    (force, 0) at the 8 stencil nodes, the weights of the linear hat (Eqs. 4, 5, 9)."""
    P = get_precision("float32")
    shape = get_shape_function("linear", P)
    nodes = (4, 4, 4)
    kern = K.make_p2g(P, shape, with_mass=True, with_force=True, packed=True)
    x = wp.array([P.vec3(1.25, 1.5, 1.75)], dtype=P.vec3, device=device)
    v = wp.array([P.vec3(1.0, -2.0, 3.0)], dtype=P.vec3, device=device)
    m = wp.array([2.0], dtype=P.scalar, device=device)
    sigma = wp.array([np.eye(3, dtype=np.float32)], dtype=P.mat33, device=device)
    vol = wp.array([0.5], dtype=P.scalar, device=device)
    pk0 = wp.zeros(int(np.prod(nodes)), dtype=wp.vec4, device=device)
    pk1 = wp.zeros(int(np.prod(nodes)), dtype=wp.vec4, device=device)
    gp, gm = K.packed_views(pk0)
    gf, _ = K.packed_views(pk1, with_w=False)
    status = wp.zeros(K.STATUS_SIZE, dtype=wp.int32, device=device)
    wp.launch(kern, 1, inputs=[K.particles_bundle(P, x, v, m, vol, sigma),
                               K.grid_view(P, gm, gp, gf, (0.0, 0.0, 0.0), 1.0, nodes), K.step_context(P, status)],
              device=device)
    a = pk0.numpy().reshape(*nodes, 4)
    f = pk1.numpy().reshape(*nodes, 4)
    t = np.array([0.25, 0.5, 0.75])
    for i in range(2):
        for j in range(2):
            for k in range(2):
                w = [(1 - t[0], t[0])[i], (1 - t[1], t[1])[j], (1 - t[2], t[2])[k]]
                s = np.prod(w)
                grad = np.array([(-1, 1)[i] * w[1] * w[2], w[0] * (-1, 1)[j] * w[2], w[0] * w[1] * (-1, 1)[k]])
                np.testing.assert_allclose(a[1 + i, 1 + j, 1 + k], [2 * s, -4 * s, 6 * s, 2 * s], rtol=1e-6)
                np.testing.assert_allclose(f[1 + i, 1 + j, 1 + k, :3], -0.5 * grad, rtol=1e-6, atol=1e-7)
                assert f[1 + i, 1 + j, 1 + k, 3] == 0.0
    assert a.sum(axis=(0, 1, 2))[3] == pytest.approx(2.0, rel=1e-6)  # the mass, all of it
    np.testing.assert_array_equal(gm.numpy(), pk0.numpy()[:, 3])  # the mass view is the fourth float


def test_packed_grid_refuses_float64_and_momentum_only_scatters():
    with pytest.raises(ValueError, match="packed_grid packs float32"):
        mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64"), perf=mpm.PerfConfig(packed_grid=True))
    with pytest.raises(TypeError, match="packed_grid must be True, False or None"):
        mpm.SolverConfig(perf=mpm.PerfConfig(packed_grid="yes"))
    for prec, with_mass in (("float64", True), ("float32", False)):
        P = get_precision(prec)
        with pytest.raises(ValueError, match="packed grid holds float32"):
            K.make_p2g(P, get_shape_function("linear", P), with_mass=with_mass, packed=True)
    with pytest.raises(ValueError, match="16-byte aligned"):
        K.packed_views(wp.zeros(4, dtype=wp.vec3, device="cpu"))


@pytest.mark.parametrize("shape,boundaries", [
    ("quadratic", {"x-": "fixed", "y-": "roller", "z-": "roller"}),  # ghost layers folded onto the faces
    ("linear", {"x-": "periodic", "x+": "periodic", "y-": "roller", "y+": "roller"}),  # periodic images
])
def test_packed_grid_under_constraints_folds_and_gravity(device, shape, boundaries):
    """The kernels that fold ghost layers and periodic images, apply constraints and gravity read
    and write the packed grid through its strided views: same particles as separate arrays."""
    out = []
    for packed in (False, True):
        grid = mpm.Grid(0.25, (8, 4, 4), boundaries=boundaries)
        body = mpm.Body(mpm.Box((0.0, 0.0, 0.0), (2.0, 0.75, 0.75)), Hypoelastic(E=200.0, nu=0.3), 1.0, ppc=2,
                        velocity=lambda x: np.c_[0.05 * np.sin(x[:, 0]), 0.02 * x[:, 2], np.zeros(len(x))])
        cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="USF", precision="float32", shape_function=shape,
                                                         gravity=(0.0, -0.5, 0.0)),
                               run=mpm.RunConfig(energy=True),
                               perf=mpm.PerfConfig(packed_grid=packed),
                               device=device)
        sim = mpm.Simulation(grid, [body], cfg)
        sim.run(25)
        out.append(sim.particles())
    for key in ("x", "v", "stress"):
        if device == "cpu":
            np.testing.assert_array_equal(out[1][key], out[0][key], err_msg=key)
        else:
            assert np.max(np.abs(out[1][key] - out[0][key])) <= 1e-5 * np.max(np.abs(out[0][key])), key
    assert np.max(np.abs(out[0]["v"][:, 1])) > 1e-3  # gravity and the constraints acted


def test_packed_grid_default_is_float32(device):
    """None (the default) packs float32 grids, on the CPU and CUDA (measured to pay on both);
    float64 keeps separate arrays."""
    for precision in ("float32", "float64"):
        sim = random_block(device, "USL", precision)
        assert (sim.state.grid_packed is not None) == (precision == "float32")


def test_packed_grid_keeps_within_warps_32_bit_strides():
    """Warp keeps byte strides in 32 bits: a y-z plane of 2^26 nodes or more cannot be packed
    (32 B a node): explicit packing is refused with a clear error, the default falls back to
    separate arrays. Checked before any allocation."""
    grid = mpm.Grid(1.0, (1, 8191, 8191))
    body = mpm.Body(mpm.Box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)), Hypoelastic(E=1.0), 1.0, ppc=1)
    with pytest.raises(ValueError, match="packed_grid=True: a y-z plane of 67,108,864 nodes"):
        mpm.Simulation(grid, [body], mpm.SolverConfig(perf=mpm.PerfConfig(packed_grid=True), device="cpu"))
