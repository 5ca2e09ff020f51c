"""Shape functions: partition of unity, consistent gradients and linear reproduction
everywhere in the grid, next to free, roller and fixed faces (ghost layers, method of images)."""

import numpy as np
import pytest
import warp as wp

import warpmpm as mpm
from materials import Hypoelastic
from warpmpm import stages as K

SHAPES = ["linear", "ugimp", "quadratic"]

BOUNDARIES = {
    "free": ((3, 2, 2), {}),
    # every kind of face, mixed at edges and corners
    "mixed": ((3, 2, 2), {"x-": "fixed", "x+": "roller", "y-": "roller", "z-": "fixed", "z+": "roller"}),
    # the paper's bar: one cell thick, rollers on both sides of the thin axes
    "bar": ((3, 1, 1), {"x-": "fixed", "y-": "roller", "y+": "roller", "z-": "roller", "z+": "roller"}),
}


def positions(cells, rng, n=40):
    """Points all over the grid's domain [0, cells): random, on the faces, just inside the
    upper faces, and exactly on interior nodes."""
    hi = np.asarray(cells, float)
    x = rng.uniform(0.0, 1.0, size=(n, 3)) * hi
    edge = rng.uniform(0.0, 1.0, size=(n, 3)) * hi
    for i in range(n):
        edge[i, i % 3] = 0.0 if i % 2 else hi[i % 3] * (1 - 1e-9)
    nodes = np.floor(rng.uniform(0.0, 1.0, size=(8, 3)) * hi)
    return np.concatenate([x, edge, nodes, [[0.0, 0.0, 0.0]]])


def scatter_one(sim, x, sigma):
    """Scatter a single particle (m = V = 1, v = (1, 1, 1), stress ``sigma``) with the
    production p2g kernel and fold it: returns (mass, momentum, force) on the padded grid."""
    P, dev = sim.precision, sim.device
    nodes = sim.model.nodes
    gm = wp.zeros(nodes, dtype=P.scalar, device=dev)
    gp = wp.zeros(nodes, dtype=P.vec3, device=dev)
    gf = wp.zeros(nodes, dtype=P.vec3, device=dev)
    arr = lambda a, t: wp.array(np.asarray(a), dtype=t, device=dev)
    particles = K.particles_bundle(P, arr([x], P.vec3), arr([[1.0, 1.0, 1.0]], P.vec3), arr([1.0], P.scalar),
                                   arr([1.0], P.scalar), arr([sigma], P.mat33))
    view = K.grid_view(P, gm.flatten(), gp.flatten(), gf.flatten(), sim.model.origin, sim.model.inv_dx, nodes)
    wp.launch(K.make_p2g(P, sim.shape, with_mass=True, with_force=True), 1,
              [particles, view, K.step_context(P, sim.state.status)], device=dev)
    for bc in sim.model.boundaries:  # the faces' ghost-layer folds, as a step makes them
        if bc.pad:
            wp.launch(K.make_fold(P, with_mass=True, with_second=True), nodes,
                      [bc.axis, nodes[bc.axis], *bc.fold_masks, K.fold_fields(P, gm, gp, gf)], device=dev)
    return gm.numpy().astype(float), gp.numpy().astype(float), gf.numpy().astype(float)


@pytest.mark.parametrize("boundaries", list(BOUNDARIES))
@pytest.mark.parametrize("shape", SHAPES)
def test_partition_of_unity_and_consistent_gradients(device, shape, boundaries):
    """For every velocity component's (folded) functions N_v: Σ_v N_v = 1, N_v ≥ 0 and
    Σ_v ∇N_v = 0 at every position of the grid, faces included; with free faces also
    Σ_v N_v x_v = x (linear reproduction). Checked through the production scatter: the
    mass, momentum (v = (1, 1, 1)) and internal force (a full non-symmetric 'stress') of one
    particle."""
    cells, bcs = BOUNDARIES[boundaries]
    grid = mpm.Grid(cell_size=0.5, cells=cells, origin=(-0.3, 0.2, 0.1), boundaries=bcs)
    body = mpm.Body(mpm.Points(np.array([[0.01, 0.21, 0.11]]) , 0.125 ** 3 * 8), Hypoelastic(E=1.0), density=1.0)
    sim = mpm.Simulation(grid, [body], mpm.SolverConfig(
        physics=mpm.PhysicsConfig(precision="float64", shape_function=shape), device=device))
    rng = np.random.default_rng(3)
    sigma = rng.normal(size=(3, 3))
    pad = sim.model.pad
    h = grid.cell_size
    node_x = [np.asarray(grid.origin)[a] + h * (np.arange(sim.model.nodes[a]) - pad) for a in range(3)]
    X = np.stack(np.meshgrid(*node_x, indexing="ij"), axis=-1)
    for xc in positions(cells, rng):
        x = np.asarray(grid.origin) + h * xc
        m, p, f = scatter_one(sim, x, sigma)
        assert abs(m.sum() - 1.0) < 1e-13, (xc, m.sum())
        np.testing.assert_allclose(p.reshape(-1, 3).sum(0), 1.0, rtol=0, atol=1e-13, err_msg=str(xc))
        assert m.min() >= -1e-15 and p.min() >= -1e-15, xc
        # Σ_v ∇N_v = 0 per component: the force of any stress sums to zero (×Δx for scale)
        np.testing.assert_allclose(h * f.reshape(-1, 3).sum(0), 0.0, rtol=0, atol=1e-12, err_msg=str(xc))
        if boundaries == "free":
            np.testing.assert_allclose((m[..., None] * X).reshape(-1, 3).sum(0), x, rtol=0, atol=1e-12)
            # Σ_v x_v ⊗ ∇S_v = I: the force moment of the stress is −σ (times V = 1)
            moment = np.einsum("ijka,ijkb->ab", f, X)
            np.testing.assert_allclose(moment, -sigma, rtol=0, atol=1e-11, err_msg=str(xc))
    assert sim.state.status.numpy()[K.STATUS_OUT_OF_GRID] == 0


@pytest.mark.parametrize("shape", ["linear", "quadratic"])
@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_closed_form_per_axis_matches_the_shape_function(shape, precision):
    """The kernels take a shape's weights per axis from its closed form (``ShapeFunction.axis``):
    it must equal weight(t) and dweight(t) at every stencil node j, t = f − j, for positions all
    over the grid, cell 0 and the stencil's ends included (the weights to a few ulp: in cell 0
    the hat's closed form is the exact one where weight(t) rounds)."""
    from warpmpm.precision import get_precision
    from warpmpm.shape import get_shape_function

    P = get_precision(precision)
    sh = get_shape_function(shape, P)
    S = sh.stencil
    AXIS, W, DW, BASE = sh.axis, sh.weight, sh.dweight, sh.base

    @wp.kernel(enable_backward=False, module="unique")
    def compare(xg: wp.array(dtype=P.scalar), closed: wp.array2d(dtype=P.scalar), direct: wp.array2d(dtype=P.scalar)):
        i = wp.tid()
        b = BASE(xg[i])
        w, dw = AXIS(xg[i] - P.scalar(b))
        for j in range(S):
            t = xg[i] - P.scalar(b + j)
            closed[i, j] = w[j]
            closed[i, S + j] = dw[j]
            direct[i, j] = W(t)
            direct[i, S + j] = DW(t)

    xs = np.concatenate([np.random.default_rng(3).uniform(0.0, 5.0, 400), np.arange(0.0, 5.01, 0.5),
                         np.nextafter(np.arange(0.5, 5.01, 0.5), 0.0)]).astype(P.numpy)
    xg = wp.array(xs, dtype=P.scalar, device="cpu")
    closed = wp.zeros((len(xs), 2 * S), dtype=P.scalar, device="cpu")
    direct = wp.zeros_like(closed)
    wp.launch(compare, len(xs), [xg, closed, direct], device="cpu")
    tol = 8 * np.finfo(P.numpy).eps
    np.testing.assert_allclose(closed.numpy()[:, :S], direct.numpy()[:, :S], rtol=0, atol=tol)
    np.testing.assert_allclose(closed.numpy()[:, S:], direct.numpy()[:, S:], rtol=0, atol=tol)
    np.testing.assert_allclose(closed.numpy()[:, :S].sum(1), 1.0, atol=tol)  # partition of unity
    np.testing.assert_allclose(closed.numpy()[:, S:].sum(1), 0.0, atol=tol)  # Σ dS = 0
