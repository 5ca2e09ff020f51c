"""A scene compiles and allocates only what it uses (model only what a scene needs)."""


import warpmpm as mpm
from helpers import solver_config
from materials import Hypoelastic, J2Plasticity
from warpmpm import stages as K


def scene(device, bodies, **cfg):
    grid = mpm.Grid(cell_size=0.5, cells=(8, 4, 4))
    # USL: its stage list adds no grid array (MUSL's re-map keeps one more)
    return mpm.Simulation(grid, bodies, solver_config(device=device, **{"scheme": "USL", **cfg}))


def block(lo, material):
    return mpm.Body(mpm.Box(lo, (lo[0] + 1.0, 1.5, 1.5)), material, density=1.0, ppc=2)


def test_hypoelastic_scene_without_ledger_holds_no_extra_state(device):
    sim = scene(device, [block((0.5, 0.5, 0.5), Hypoelastic(E=10.0))])
    st = sim.state
    n = st.n
    assert [q.size for q in st.internal] == [0]  # no internal variables
    st = sim.state
    assert st.ledger_rows is None and st.ledger_buckets is None and st.ledger_totals is None
    assert st.energy_p is None and st.vmax is None and st.grid_vt is None
    # no ledger kernel is launched
    P = sim.precision
    assert K.make_ledger_reduce() not in sim.kernels and K.make_ledger_remap(P) not in sim.kernels
    # the particle state is x (two buffers), v, m, V, σ: nothing else per particle
    elem = P.numpy().itemsize
    assert st.bytes() == n * elem * (3 + 3 + 3 + 1 + 1 + 9)


def test_adding_a_j2_body_adds_only_its_state(device):
    elastic = block((0.5, 0.5, 0.5), Hypoelastic(E=10.0))
    plastic = block((2.0, 0.5, 0.5), J2Plasticity(E=10.0, nu=0.3, yield_stress=0.1))
    one = scene(device, [elastic])
    two = scene(device, [elastic, plastic])
    n_j2 = two.state.ranges[1][1]
    elem = one.precision.numpy().itemsize
    per_particle = elem * (3 + 3 + 3 + 1 + 1 + 9)
    extra = two.state.bytes() - one.state.bytes()
    assert extra == n_j2 * (per_particle + elem * J2Plasticity.n_internal)
    assert [q.size for q in two.state.internal] == [0, n_j2 * J2Plasticity.n_internal]
    # one stress kernel per material, specialised to it
    kinds = {k.key for k in two.kernels}
    assert len(two.kernels) == len(one.kernels) + 1
    assert len(kinds) >= len({k.key for k in one.kernels})


def test_standard_scene_memory_per_particle_with_cuda_defaults(device):
    """Issue 7's memory target: at most 160 bytes of device memory per particle for the standard
    scene (hypoelastic block, float32, 2×2×2 per cell), sorting scratch and grid included, with
    the CUDA defaults (sorting every 20 steps, 256 ledger buckets) on any device. The layout:
    x twice, v, m, V, σ (80 B), the sort's keys, values, ids and scratch (60 B), the grid (a few B)."""
    cells, margin = 32, 2  # 32³ cells × 8 particles = 2^18
    n_nodes = cells + 2 * margin
    grid = mpm.Grid(cell_size=1.0, cells=(n_nodes,) * 3)
    body = mpm.Body(mpm.Box((margin,) * 3, (margin + cells,) * 3), Hypoelastic(E=1e4, nu=0.3), density=1.0, ppc=2)
    for energy in (False, True):
        sim = mpm.Simulation(grid, [body], mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float32"),
                                                            run=mpm.RunConfig(energy=energy),
                                                            perf=mpm.PerfConfig(sort_interval=20, ledger_buckets=256),
                                                            device=device))
        n = sim.state.n
        assert n == 2**18
        assert sim.state.sorter is not None  # the sort scratch is counted
        per_particle = sim.device_bytes() / n
        assert 80 + 60 <= per_particle <= 160, per_particle
