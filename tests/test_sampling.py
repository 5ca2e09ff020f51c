"""A scene's particles streamed slab by slab (:func:`warpmpm.geometry.fill_slabs`,
:mod:`warpmpm.sampling`): the slabs put together are :func:`~warpmpm.geometry.fill`'s particles
bit for bit; the streamed scan gives the whole arrays' counts, speeds, volumes, extents, masses,
energy and digests; a rank of a decomposed run (a :class:`~warpmpm.decomposition.Domain` built in
one process) keeps its own particles only, those ``select_own`` picks from the whole scene."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

import warpmpm as mpm
import warpmpm.geometry as geometry
from warpmpm import sampling
from helpers import solver_config
from materials import Hypoelastic, NeoHookean
from warpmpm.decomposition import Domain
from warpmpm.geometry import Box, Cylinder, Points, Sphere, fill, fill_slabs
from warpmpm.migration import select_own
from warpmpm.state import State

SHAPES = [Box((0.1, 0.2, 0.3), (2.3, 1.7, 1.1)), Sphere((1.0, 1.1, 0.9), 0.83),
          Cylinder((0.2, 0.3, 0.4), (1.0, 0.7, 0.3), 0.6, 2.1), Cylinder((0.5, 0.5, 0.5), (0.0, 0.0, 1.0), 0.4, 1.0)]


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: type(s).__name__)
@pytest.mark.parametrize("ppc", [1, 2, 3, (2, 1, 3)])
@pytest.mark.parametrize("planes", [1, 2, 7, None, 10**6])
def test_the_slabs_put_together_are_the_fill_bit_for_bit(shape, ppc, planes):
    origin = (0.0, -0.05, 0.02)
    x, vol = fill(shape, 0.1, ppc, origin)
    parts = list(fill_slabs(shape, 0.1, ppc, origin, planes))
    assert all(len(p[1]) for p in parts)
    assert np.array_equal(np.concatenate([p[1] for p in parts]), x)
    assert np.array_equal(np.concatenate([p[2] for p in parts]), vol)
    assert [p[0] for p in parts] == list(np.cumsum([0] + [len(p[1]) for p in parts])[:-1])
    if planes == 1:  # one lattice plane a slab: one axis-0 coordinate each
        assert all(len(np.unique(p[1][:, 0])) == 1 for p in parts) and len(parts) > 3
    if planes == 10**6:  # a slab larger than the body: one
        assert len(parts) == 1


def test_default_slabs_hold_about_slab_points_lattice_points(monkeypatch):
    monkeypatch.setattr(geometry, "SLAB_POINTS", 100)
    box = Box((0.0, 0.0, 0.0), (1.0, 0.5, 0.5))  # ppc 2 at Δx 0.1: 10 × 10 lattice points a plane
    parts = list(fill_slabs(box, 0.1, 2))
    assert [len(p[1]) for p in parts] == [100] * 20
    pts = Points(np.random.default_rng(1).random((250, 3)), 0.01)
    parts = list(fill_slabs(pts, 0.1, 2))  # the user's rows, 100 a slab, as views
    assert [len(p[1]) for p in parts] == [100, 100, 50] and parts[1][1].base is not None
    assert np.array_equal(np.concatenate([p[1] for p in parts]), pts.positions)


def test_slabs_of_an_empty_shape_or_of_no_planes_are_refused():
    tiny = Sphere((0.52, 0.52, 0.52), 0.01)
    with pytest.raises(ValueError, match="holds no particle") as whole:
        fill(tiny, 0.1, 1)
    with pytest.raises(ValueError, match="holds no particle") as slabbed:
        list(fill_slabs(tiny, 0.1, 1, planes=1))
    assert str(whole.value) == str(slabbed.value)
    with pytest.raises(ValueError, match="planes"):
        list(fill_slabs(SHAPES[0], 0.1, 1, planes=0))


def _scenes():
    """(grid, bodies, config) of a few scenes with velocity, stress and internal functions."""
    grid = mpm.Grid(cell_size=0.25, cells=(16, 8, 8))

    def swirl(x):
        return np.stack([0.5 + 0.1 * np.sin(3.0 * x[:, 1]), -0.2 * x[:, 2], 0.3 * x[:, 0] ** 2], axis=1)

    def stress(x):
        s = np.zeros((len(x), 3, 3))
        s[:, 0, 0] = -x[:, 1]
        s[:, 0, 1] = s[:, 1, 0] = 0.1 * x[:, 2]
        return s

    def stretched(x):  # H = F − I of F = I + 0.1 y e_x⊗e_x
        h = np.zeros((len(x), 9))
        h[:, 0] = 0.1 * x[:, 1]
        return h

    a = [mpm.Body(Box((0.3, 0.3, 0.3), (2.2, 1.3, 1.1)), Hypoelastic(E=50.0, nu=0.3), density=2.0, ppc=2,
                  velocity=swirl, stress=stress, name="box"),
         mpm.Body(Sphere((3.0, 1.0, 1.0), 0.6), Hypoelastic(E=50.0, nu=0.3), density=1.0, ppc=3,
                  velocity=(0.0, -1.0, 0.2), name="ball")]
    b = [mpm.Body(Cylinder((0.4, 1.0, 1.0), (1.0, 0.2, 0.1), 0.5, 2.5), NeoHookean(E=50.0, nu=0.3), density=1.5,
                  ppc=2, velocity=swirl, internal=stretched, name="rod")]
    pts = np.random.default_rng(3).uniform((0.5, 0.5, 0.5), (3.5, 1.5, 1.5), (300, 3))
    c = [mpm.Body(Points(pts, np.random.default_rng(4).uniform(0.001, 0.01, 300)), Hypoelastic(E=50.0, nu=0.3),
                  density=1.0, velocity=swirl, name="cloud"),
         mpm.Body(Box((1.0, 0.2, 0.2), (3.0, 0.4, 0.6)), Hypoelastic(E=50.0, nu=0.3), density=1.0, ppc=2, name="slab")]
    base = dict(device="cpu", energy=True)
    return [(grid, a, solver_config(**base, precision="float64")),
            (grid, b, solver_config(**base, precision="float64", transfer="APIC", shape_function="quadratic")),
            (grid, c, solver_config(**base, precision="float32"))]


SCENES = _scenes()


@pytest.mark.parametrize("k", range(len(SCENES)))
def test_the_streamed_scan_gives_the_whole_arrays_values(k, monkeypatch):
    grid, bodies, cfg = SCENES[k]
    whole = mpm.Model(grid, bodies, cfg)
    monkeypatch.setattr(geometry, "SLAB_POINTS", 40)  # a few lattice planes a slab, Points 40 rows
    streamed = mpm.Model(grid, bodies, cfg, stream=True)
    assert all(s is None for s in streamed.samples)
    with pytest.raises(ValueError, match="take_own"):
        State(streamed)
    P = whole.precision.numpy
    x = np.concatenate([s["x"] for s in whole.samples])
    m = np.concatenate([s["mass"] for s in whole.samples]).astype(P)
    v = np.concatenate([s["v"] for s in whole.samples])
    vol = np.concatenate([s["volume"] for s in whole.samples])
    for model in (whole, streamed):  # the scan against the whole arrays' own expressions
        sc = model.scan
        assert sc.counts == [len(s["x"]) for s in whole.samples] == model.counts
        assert model.n_particles == len(x)
        assert sc.v_max == float(np.max(np.linalg.norm(v, axis=1)))
        assert sc.volume_range == (float(np.min(vol)), float(np.max(vol)))
        assert np.array_equal(sc.x_lo, x.min(axis=0)) and np.array_equal(sc.x_hi, x.max(axis=0))
        assert sc.mass_sum == pytest.approx(float(np.sum(m, dtype=np.float64)), rel=1e-13)
        vv = v.astype(P).astype(np.float64)
        assert sc.kinetic == pytest.approx(float(np.sum(m.astype(np.float64)[:, None] * vv * vv)), rel=1e-13)
        assert sc.mass_sha256 == hashlib.sha256(m.tobytes()).hexdigest()
        ijk = np.clip(np.floor((x - grid.lower) / grid.cell_size).astype(int), 0, np.asarray(grid.cells) - 1)
        full = np.zeros(grid.cells, dtype=bool)
        full[tuple(ijk.T)] = True
        assert sc.free_surface == sampling._borders_empty(full, grid.periodic)
        assert not hasattr(sc, "occupied")  # a grid-sized array no rank keeps
    assert streamed.critical_dt == whole.critical_dt and streamed.has_free_surface() == whole.has_free_surface()
    assert streamed.describe() == whole.describe() and streamed.digest() == whole.digest()


def _host_rows(obj, n, seen=None, path="model"):
    """Paths of the host (numpy) arrays reachable from ``obj`` with n rows or more (the
    ledger's buffers, a row a step, aside)."""
    seen = set() if seen is None else seen
    if id(obj) in seen or path.rsplit(".", 1)[-1].startswith("ledger_"):
        return []
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        return [path] if obj.ndim and obj.shape[0] >= n else []
    if isinstance(obj, dict):
        items = obj.items()
    elif isinstance(obj, (list, tuple)):
        items = enumerate(obj)
    elif type(obj).__module__.startswith("warpmpm") and hasattr(obj, "__dict__") and not isinstance(obj, mpm.Body):
        items = vars(obj).items()
    else:
        return []
    return [p for key, value in items for p in _host_rows(value, n, seen, f"{path}.{key}")]


@pytest.mark.parametrize("k", range(len(SCENES)))
def test_a_rank_keeps_its_own_particles_only_with_the_one_process_values(k, monkeypatch):
    grid, bodies, cfg = SCENES[k]
    ref = mpm.Simulation(grid, bodies, cfg)
    whole = ref.model
    x_all = np.concatenate([s["x"] for s in whole.samples]).astype(whole.precision.numpy)
    ranges = list(zip(np.cumsum([0] + whole.counts)[:-1], whole.counts))
    n = whole.n_particles
    monkeypatch.setattr(geometry, "SLAB_POINTS", 40)
    gids = []
    for rank in range(2):
        model = mpm.Model(grid, bodies, cfg, stream=True)
        domain = Domain(model, 2, rank, (2, 1, 1))
        model.take_own(domain)
        want = select_own(domain, x_all, ranges)
        for b, (idx, smp) in enumerate(zip(model.own, model.samples)):
            assert np.array_equal(idx, want[b])
            assert smp.keys() == whole.samples[b].keys()
            for key, value in smp.items():  # the fields of the whole body's sample, bit for bit
                assert np.array_equal(value, whole.samples[b][key][idx]), (b, key)
        state = State(model, box=domain.my_box)
        own = sum(len(i) for i in want)
        assert 0 < own < n and state.particles.n == own and len(state.mass_initial) == own
        assert _host_rows(model, n) == [] and _host_rows(state, n, path="state") == []
        st = state.particles  # the device's particle arrays: the rank's particles
        assert {a.shape[0] for a in (*st.x, st.v, st.mass, st.volume, st.stress)} == {own}
        gids.append(state.gid)
        assert state.mass_digest == ref.state.mass_digest
        # one process takes numpy's mean in the run's precision, a rank the float64 sum of the slabs'
        assert state.mass_mean == pytest.approx(ref.state.mass_mean, rel=1e-12 if cfg.precision == "float64" else 1e-6)
        assert state.ledger.energy_initial == pytest.approx(ref.ledger.energy_initial, rel=1e-12)
        if state.affine is not None:  # APIC's B⁰ of the rank's particles: the one-process rows
            assert np.array_equal(state.affine.numpy(), ref.state.affine.numpy()[state.gid])
    assert np.array_equal(np.sort(np.concatenate(gids)), np.arange(n))


def test_a_checkpoint_whose_scene_masses_differ_is_refused(tmp_path):
    from warpmpm.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint

    grid, bodies, cfg = SCENES[0]
    sim = mpm.Simulation(grid, bodies, cfg).run(2)
    path = save_checkpoint(sim, tmp_path / "run.npz")
    state, _ = read_checkpoint(path)
    assert np.array_equal(state["mass_initial"], sim.state.mass_initial)
    load_checkpoint(mpm.Simulation(grid, bodies, cfg), path)  # fits
    state["mass_initial"] = state["mass_initial"].copy()
    state["mass_initial"][5] *= 1.0 + 1e-15
    with pytest.raises(ValueError, match="particle masses differ"):
        mpm.Simulation(grid, bodies, cfg).load_state_dict(state)


def test_a_rank_takes_its_rows_of_the_loads_of_a_body_sampled_whole(monkeypatch):
    import mpi_scene

    grid, bodies, cfg = mpi_scene.build("coarse_points", "MUSL", "linear")  # a traction on body 0 of 2
    loads = list(mpi_scene.LOADS)
    ref = mpm.Simulation(grid, bodies, cfg, loads=loads)
    monkeypatch.setattr(geometry, "SLAB_POINTS", 40)
    for rank in range(2):
        model = mpm.Model(grid, bodies, cfg, loads=loads, stream=True)
        assert model.samples[0] is not None and model.samples[1] is None  # the loaded body, whole
        assert model.describe() == ref.model.describe()
        domain = Domain(model, 2, rank, (2, 1, 1))
        model.take_own(domain)
        state = State(model, box=domain.my_box)
        for got, want in ((state.load_forces, ref.state.load_forces), (state.load_offsets, ref.state.load_offsets)):
            assert np.array_equal(got[0].numpy(), want[0].numpy()[state.gid])
        assert model.describe() == ref.model.describe()  # after take_own: the loaded body streamed too


@pytest.mark.parametrize("stream", [False, True])
def test_particles_outside_the_grid_are_named_alike_streamed_or_whole(stream, monkeypatch):
    monkeypatch.setattr(geometry, "SLAB_POINTS", 40)
    grid = mpm.Grid(cell_size=0.25, cells=(8, 8, 8))
    inside = mpm.Body(Box((0.5, 0.5, 0.5), (1.0, 1.0, 1.0)), Hypoelastic(E=50.0, nu=0.3), density=1.0, name="in")
    out = mpm.Body(Sphere((1.9, 1.0, 1.0), 0.4), Hypoelastic(E=50.0, nu=0.3), density=1.0, ppc=2, name="out")
    x = fill(out.shape, 0.25, 2)[0]
    beyond = np.any(x >= 2.0, axis=1)
    want = (f"body 'out': {int(beyond.sum())} of {len(x)} particles lie outside the grid [[0.0, 0.0, 0.0], "
            f"[2.0, 2.0, 2.0]), the first at {x[int(np.argmax(beyond))].tolist()}")
    with pytest.raises(ValueError) as e:
        mpm.Model(grid, [inside, out], solver_config(device="cpu"), stream=stream)
    assert str(e.value).startswith(want), str(e.value)


def test_loads_given_as_a_generator_are_all_kept():
    grid = mpm.Grid(cell_size=0.25, cells=(8, 8, 8))
    body = mpm.Body(Box((0.5, 0.5, 0.5), (1.5, 1.0, 1.0)), Hypoelastic(E=50.0, nu=0.3), density=1.0)
    loads = [mpm.PointLoad(body=0, force=(1.0, 0.0, 0.0), particles=lambda x: x[:, 0] > 1.2)]
    for stream in (False, True):
        model = mpm.Model(grid, [body], solver_config(device="cpu"), loads=(f for f in loads), stream=stream)
        assert model.loads == loads
        assert np.sum(model.body_load_forces[0][:, 0]) == pytest.approx(1.0)


def _nan_beyond():
    """(grid, body): a block whose velocity function gives NaN beyond x = 1.2, in a few slabs."""
    grid = mpm.Grid(cell_size=0.25, cells=(8, 8, 8))

    def velocity(x):
        v = np.zeros_like(x)
        v[x[:, 0] > 1.2] = np.nan
        return v

    return grid, mpm.Body(Box((0.5, 0.5, 0.5), (1.5, 1.0, 1.0)), Hypoelastic(E=50.0, nu=0.3), density=1.0,
                          velocity=velocity, name="b")


def test_a_bad_velocity_streamed_names_the_slab_it_was_evaluated_on(monkeypatch):
    monkeypatch.setattr(geometry, "SLAB_POINTS", 40)
    grid, body = _nan_beyond()
    with pytest.raises(ValueError, match="NaN") as whole:
        mpm.Model(grid, [body], solver_config(device="cpu"))
    assert "slab" not in str(whole.value)
    with pytest.raises(ValueError, match=r"NaN.*evaluated on the slab of particles \d+ to \d+ of body 'b'"):
        mpm.Model(grid, [body], solver_config(device="cpu"), stream=True)


class _Threads:
    """``size`` ranks as threads of one process, with the collectives ``split_scan`` uses."""

    def __init__(self, size: int):
        import threading

        self.size, self.slots = size, [None] * size
        self.barrier = threading.Barrier(size, timeout=60)

    def rank(self, r: int):
        world = self

        class Rank:
            def Get_size(self):
                return world.size

            def Get_rank(self):
                return r

            def allgather(self, obj):
                world.barrier.wait()
                world.slots[r] = obj
                world.barrier.wait()
                out = list(world.slots)
                world.barrier.wait()
                return out

            def alltoall(self, objs):
                return [row[r] for row in self.allgather(list(objs))]

        return Rank()


def _split_scans(grid, bodies, dtype, size, errors=None):
    """Each of ``size`` thread ranks' :func:`sampling.split_scan` of the bodies (streamed);
    ``errors``: a list that gets every rank's exception (then none is raised here)."""
    import threading

    world, out = _Threads(size), [None] * size
    keep = errors is not None
    errors = [] if errors is None else errors

    def run(r):
        try:
            plans = [sampling.SlabPlan(b, grid.cell_size, grid.origin) for b in bodies]
            out[r] = (sampling.split_scan(plans, grid, dtype, world.rank(r)), plans)
        except BaseException as e:  # noqa: BLE001 (named below)
            errors.append(e)
            if not keep:
                world.barrier.abort()

    threads = [threading.Thread(target=run, args=(r,)) for r in range(size)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors and not keep:
        raise errors[0]
    return out


class _VelocityTrouble(Exception):
    """A user's own exception type, raised by a body's velocity function."""


def test_a_failing_slab_raises_the_same_exception_type_on_every_rank(monkeypatch):
    monkeypatch.setattr(geometry, "SLAB_POINTS", 40)
    grid = mpm.Grid(cell_size=0.25, cells=(8, 8, 8))

    def velocity(x):
        if np.any(x[:, 0] > 1.2):
            raise _VelocityTrouble("no velocity beyond x = 1.2")
        return np.zeros_like(x)

    body = mpm.Body(Box((0.5, 0.5, 0.5), (1.5, 1.0, 1.0)), Hypoelastic(E=50.0, nu=0.3), density=1.0,
                    velocity=velocity, name="b")
    errors = []
    _split_scans(grid, [body], np.float64, 3, errors)
    # code that catches the user's type takes the same branch on every rank
    assert len(errors) == 3 and all(type(e) is _VelocityTrouble for e in errors), errors
    assert len({str(e) for e in errors}) == 1


def _split_scenes():
    """(name, grid, bodies, dtype, SLAB_POINTS): several bodies, Points, periodic x, slabs of one
    plane, more ranks than slabs, particles outside the grid, a free surface only one rank's
    plane after its own finds (the body ends on a cut of the cell planes), and none at all."""
    mat = Hypoelastic(E=50.0, nu=0.3)
    out = [(f"scene{k}", g, b, np.float64 if c.precision == "float64" else np.float32, 40)
           for k, (g, b, c) in enumerate(SCENES)]
    periodic = mpm.Grid(cell_size=0.25, cells=(8, 4, 4), boundaries={"x-": "periodic", "x+": "periodic"})
    full = [mpm.Body(Box((0.0, 0.0, 0.0), (2.0, 1.0, 1.0)), mat, density=1.0, ppc=2, velocity=(0.1, 0.0, 0.0))]
    out += [("periodic_full", periodic, full, np.float64, 40), ("one_plane", SCENES[0][0], SCENES[0][1], np.float64, 1),
            ("few_slabs", SCENES[0][0], SCENES[0][1], np.float64, 10**9)]
    half = [mpm.Body(Box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)), mat, density=1.0, ppc=2)]  # cell planes 0..3 of 8
    out += [("ends_on_a_cut", periodic, half, np.float64, 40)]
    out_grid = mpm.Grid(cell_size=0.25, cells=(8, 8, 8))
    beyond = [mpm.Body(Box((0.5, 0.5, 0.5), (1.0, 1.0, 1.0)), mat, density=1.0, name="in"),
              mpm.Body(Sphere((1.9, 1.0, 1.0), 0.4), mat, density=1.0, ppc=2, name="out"),
              mpm.Body(Points(np.array([[0.1, 0.1, 0.1], [2.5, 0.1, 0.1], [0.2, 0.2, 0.2], [0.1, 3.0, 0.1]]), 0.01),
                       mat, density=1.0, name="pts")]
    out += [("outside", out_grid, beyond, np.float32, 40)]
    return out


@pytest.mark.parametrize("size", [2, 3, 5])
@pytest.mark.parametrize("scene", _split_scenes(), ids=lambda s: s[0])
def test_the_scan_shared_over_ranks_gives_the_single_pass_values(scene, size, monkeypatch):
    name, grid, bodies, dtype, slab_points = scene
    monkeypatch.setattr(geometry, "SLAB_POINTS", slab_points)
    ref = sampling.scan([sampling.slabs(b, grid.cell_size, grid.origin) for b in bodies], grid, dtype)
    results = _split_scans(grid, bodies, dtype, size)
    jobs = sum(p.n_slabs for p in results[0][1])
    if name == "few_slabs":
        assert jobs < size or size == 2  # a rank (or more) with no slab past 2 ranks
    if name == "one_plane":
        assert all(p.lattice is None or p.lattice.step == 1 for p in results[0][1])
    if name == "ends_on_a_cut":  # only the axis-0 pair across the cut borders empty cells
        assert ref.free_surface
    if name == "periodic_full":
        assert not ref.free_surface
    for sc, plans in results:
        assert sc.counts == ref.counts
        assert sc.v_max == ref.v_max and sc.volume_range == ref.volume_range
        assert np.array_equal(sc.x_lo, ref.x_lo) and np.array_equal(sc.x_hi, ref.x_hi)
        assert sc.free_surface == ref.free_surface
        assert sc.mass_sum == pytest.approx(ref.mass_sum, rel=1e-13)
        assert sc.kinetic == pytest.approx(ref.kinetic, rel=1e-13)
        assert len(sc.outside) == len(ref.outside)
        for got, want in zip(sc.outside, ref.outside):
            assert (got is None) == (want is None)
            if want is not None:
                assert got[0] == want[0] and np.array_equal(got[1], want[1])
        assert "mass_sha256" not in sc._later  # sequential: one pass when first read
        assert sc.mass_sha256 == ref.mass_sha256
        for p, b in zip(plans, bodies):  # every slab's first particle, on every rank
            starts = [f for f, _, _ in b.slabs(grid.cell_size, grid.origin)]
            assert [int(f) for f, c in zip(p.firsts, [p.count(j) for j in range(p.n_slabs)])
                    if np.sum(c)] == starts
    if name == "outside":
        assert [o is not None for o in ref.outside] == [False, True, True]


def test_a_failing_slab_on_one_rank_fails_every_rank_alike(monkeypatch):
    monkeypatch.setattr(geometry, "SLAB_POINTS", 40)
    grid, body = _nan_beyond()
    with pytest.raises(ValueError, match="NaN") as solo:
        mpm.Model(grid, [body], solver_config(device="cpu"), stream=True)
    with pytest.raises(ValueError) as split:
        _split_scans(grid, [body], np.float64, 3)
    assert str(split.value) == str(solo.value)


@pytest.mark.parametrize("ranks, told", [((2, 1, 1), False), ((1, 2, 1), False), ((2, 2, 1), False),
                                         ((4, 1, 1), False), ((1, 1, 2), True), ((2, 2, 2), True),
                                         ((1, 1, 3), True), ((1, 1, 2), False)])
@pytest.mark.parametrize("k", range(len(SCENES)))
def test_a_rank_makes_only_the_lattice_its_block_can_own(k, ranks, told, monkeypatch):
    """Each rank's take_own (the ranks as threads, told by a communicator of threads the rows'
    points below their z-block, or not told and making whole rows) keeps the particles
    select_own picks from the whole scene, with their fields, bit for bit, making about its
    share of the lattice points."""
    import threading

    grid, bodies, cfg = SCENES[k]
    whole = mpm.Model(grid, bodies, cfg)
    x_all = np.concatenate([s["x"] for s in whole.samples]).astype(whole.precision.numpy)
    starts = np.cumsum([0] + whole.counts)
    monkeypatch.setattr(geometry, "SLAB_POINTS", 40)
    size = int(np.prod(ranks))
    models = [mpm.Model(grid, bodies, cfg, stream=True) for _ in range(size)]
    domains = [Domain(models[r], size, r, ranks) for r in range(size)]
    made, lock, mask = {}, threading.Lock(), geometry.Lattice.mask

    def counted(self, *args):
        pts, inside = mask(self, *args)
        with lock:
            made[threading.get_ident()] = made.get(threading.get_ident(), 0) + len(pts)
        return pts, inside

    world, errors = _Threads(size), []

    def run(r):
        try:
            models[r].take_own(domains[r], world.rank(r) if told else None)
        except BaseException as e:  # noqa: BLE001 (raised below)
            errors.append(e)
            world.barrier.abort()

    monkeypatch.setattr(geometry.Lattice, "mask", counted)
    threads = [threading.Thread(target=run, args=(r,)) for r in range(size)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    monkeypatch.setattr(geometry.Lattice, "mask", mask)
    if errors:
        raise errors[0]
    gids = []
    for model, domain in zip(models, domains):
        want = select_own(domain, x_all, list(zip(starts[:-1], whole.counts)))
        for b, (idx, smp) in enumerate(zip(model.own, model.samples)):
            assert np.array_equal(idx, want[b]), (domain.rank, b)
            assert smp.keys() == whole.samples[b].keys()
            for key, value in smp.items():
                assert np.array_equal(value, whole.samples[b][key][idx]), (domain.rank, b, key)
        gids.append(State(model, box=domain.my_box).gid)
    assert np.array_equal(np.sort(np.concatenate(gids)), np.arange(whole.n_particles))
    lattice = [b for b in bodies if not isinstance(b.shape, Points)]
    total = sum(int(np.prod([len(a) for a in geometry.Lattice(b.shape, grid.cell_size, b.ppc, grid.origin,
                                                              None).axes])) for b in lattice)
    # every rank making every body's lattice makes size × total points; ranks not told (a split
    # along z) make their x-y block's whole rows, the count along z × its share; told, about
    # the total over all ranks, the margins and the slabs of empty samples aside
    bound = (ranks[2] if not told else 1) * 1.8 * total + 40 * size * len(bodies)
    assert sum(made.values()) <= bound, (sum(made.values()), total)


def test_a_cylinder_answers_for_each_point_alone_whatever_the_batch():
    # slabs test the lattice in pieces of any size: a point's answer may not depend on them
    rng = np.random.default_rng(7)
    cyl = Cylinder((0.3, 0.2, 0.1), (0.6, 0.7, 0.4), radius=0.4, length=1.3)
    axis = np.asarray(cyl._axis())
    # points on and within a few ulps of the end caps and the mantle, where rounding decides
    t = rng.choice([0.0, 1.3], size=4000)[:, None] * (1 + rng.integers(-3, 4, size=(4000, 1)) * 1e-16)
    side = np.cross(axis, rng.normal(size=(4000, 3)))
    side *= 0.4 * rng.uniform(0.0, 1.0, size=(4000, 1)) / np.linalg.norm(side, axis=1)[:, None]
    x = np.asarray(cyl.base) + t * axis + side
    whole = cyl.contains(x)
    one_by_one = np.array([cyl.contains(x[i:i + 1])[0] for i in range(len(x))])
    pieces = np.concatenate([cyl.contains(x[i:i + 7]) for i in range(0, len(x), 7)])
    assert np.array_equal(whole, one_by_one) and np.array_equal(whole, pieces)
    assert 0 < whole.sum() < len(x)  # both answers occur


def test_a_communicator_without_streaming_is_refused():
    grid = mpm.Grid(cell_size=0.25, cells=(8, 8, 8))
    body = mpm.Body(Box((0.5, 0.5, 0.5), (1.5, 1.0, 1.0)), Hypoelastic(E=50.0, nu=0.3), density=1.0)
    with pytest.raises(ValueError, match="stream=True"):
        mpm.Model(grid, [body], solver_config(device="cpu"), comm=object())
