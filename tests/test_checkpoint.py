"""Checkpoint/restart: a run split in two by a checkpoint equals the unsplit run, bit for bit."""

import functools
from dataclasses import dataclass

import numpy as np
import pytest
import warp as wp

import warpmpm as mpm
from helpers import solver_config
from materials import Hypoelastic
from warpmpm.checkpoint import load_checkpoint, save_checkpoint
from warpmpm.scenes.cube import cube_scene


@functools.cache
def _tracking_kernel(precision):
    scalar, mat33, mat66 = precision.scalar, precision.mat33, precision.mat66

    @wp.struct
    class TrackingParams:
        lam: scalar
        mu: scalar

    @wp.func
    def tracking_update(p: TrackingParams, sigma: mat33, deps: mat33, dspin: mat33, dt: scalar,
                        q: wp.array2d(dtype=scalar), row: int):
        tr = deps[0, 0] + deps[1, 1] + deps[2, 2]
        s = sigma + p.lam * tr * wp.identity(n=3, dtype=scalar) + scalar(2.0) * p.mu * deps
        q[row, 0] = q[row, 0] + wp.sqrt(scalar(2.0) / scalar(3.0) * wp.ddot(deps, deps))
        L = mat66()
        for i in range(3):
            for j in range(3):
                L[i, j] = p.lam
            L[i, i] = p.lam + scalar(2.0) * p.mu
            L[i + 3, i + 3] = p.mu
        return s, L, scalar(0.0)

    return TrackingParams, tracking_update


@dataclass(frozen=True)
class StrainTracking(mpm.Material):
    """Linear elastic (as Hypoelastic) that also accumulates the equivalent strain
    ∫ sqrt(2/3 dε:dε) in one internal variable: a material with internal state."""

    E: float
    nu: float = 0.0
    n_internal = 1
    internal_names = ("accumulated_strain",)

    def kernel(self, precision):
        params_type, update = _tracking_kernel(precision)
        params = params_type()
        lam, mu = Hypoelastic(self.E, self.nu).lame
        params.lam, params.mu = precision.scalar(lam), precision.scalar(mu)
        return mpm.MaterialKernel(params, update)

    def wave_speed(self, density):
        return Hypoelastic(self.E, self.nu).wave_speed(density)


def _scene(device, scheme, precision, material=None):
    sc = cube_scene(cells=4, scheme=scheme, precision=precision, device=device)
    if material is not None:
        body = sc.bodies[0]
        sc = type(sc)(**{**sc.__dict__, "bodies": [mpm.Body(body.shape, material, body.density, body.ppc,
                                                            body.velocity, name="cube")]})
    return sc


def _same(a, b):
    pa, pb = a.particles(), b.particles()
    for k in pa:
        assert np.array_equal(pa[k], pb[k]), k
    for i in range(len(a.bodies)):
        assert np.array_equal(a.internal(i), b.internal(i))
    ta, tb = a.ledger.terms(), b.ledger.terms()
    assert ta.keys() == tb.keys()
    for k in ta:
        assert np.array_equal(ta[k], tb[k]), k
    assert np.array_equal(a.ledger_totals(), b.ledger_totals())
    assert a.steps == b.steps and a.time == b.time


@pytest.mark.parametrize("scheme,precision", [("USF", "float64"), ("MUSL", "float32")])
def test_split_run_equals_unsplit_run(device, scheme, precision, tmp_path):
    if device != "cpu":
        pytest.skip("bit-for-bit restarts need deterministic atomics: the CPU's (CUDA float atomics are unordered)")
    sc = _scene(device, scheme, precision, StrainTracking(E=1e6, nu=0.3))
    whole = mpm.Simulation(sc.grid, sc.bodies, sc.config).run(61)   # odd: the restart lands on parity 1
    first = mpm.Simulation(sc.grid, sc.bodies, sc.config).run(27)
    path = save_checkpoint(first, tmp_path / "half")
    assert path.endswith(".npz")
    first.run(34)
    second = load_checkpoint(mpm.Simulation(sc.grid, sc.bodies, sc.config), path)
    assert second.steps == 27 and second.state.parity == 1
    second.run(34)
    _same(whole, second)
    _same(whole, first)  # saving does not disturb the run
    assert np.all(whole.internal(0) > 0)  # the internal variable did evolve and was restored


@pytest.mark.parametrize("key", ["v", "stress"])
def test_a_failed_state_is_not_saved_and_an_earlier_file_survives(key, tmp_path):
    sc = _scene("cpu", "MUSL", "float64")
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config).run(3)
    path = save_checkpoint(sim, tmp_path / "a.npz")
    before = open(path, "rb").read()
    arrays = {"v": sim.state.particles.v, "stress": sim.state.particles.stress}
    arrays[key].numpy()[1] = np.inf  # a CPU array's view: what a failed step leaves
    with pytest.raises(ValueError, match=f"nothing written.*'{key}' holds {3 if key == 'v' else 9} NaN or Inf"):
        save_checkpoint(sim, path)
    assert open(path, "rb").read() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz"]  # no temporary left either


def test_checkpoint_refuses_another_scene(tmp_path):
    sc = _scene("cpu", "MUSL", "float64")
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config).run(3)
    path = save_checkpoint(sim, tmp_path / "a.npz")
    other = cube_scene(cells=4, scheme="USF", precision="float64", device="cpu")
    with pytest.raises(ValueError, match="scheme"):
        load_checkpoint(mpm.Simulation(other.grid, other.bodies, other.config), path)
    bigger = cube_scene(cells=5, scheme="MUSL", precision="float64", device="cpu")
    with pytest.raises(ValueError, match="particle count|dt"):
        load_checkpoint(mpm.Simulation(bigger.grid, bigger.bodies, bigger.config), path)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(sim, tmp_path / "missing.npz")


@pytest.mark.parametrize("options", [
    {"sort_interval": 7},
    {"adaptive_dt": True},
    {"out_of_grid": "remove", "energy": True},
    {"transfer": "APIC", "shape_function": "ugimp", "energy": True, "sort_interval": 5},
    {"shape_function": "ugimp", "scheme": "USAVG", "energy": True},
])
def test_restart_is_bit_for_bit_with_run_control(tmp_path, options):
    """Sorting, the adaptive time step and particle removal keep device state of their own
    (permutation, Δt, clock, per-particle energies): the checkpoint carries it."""
    def build():
        grid = mpm.Grid(cell_size=0.5, cells=(8, 4, 4))
        drift = 0.8 if options.get("out_of_grid") == "remove" else 0.02  # leave the grid only when removing
        body = mpm.Body(mpm.Box((2.0, 0.5, 0.5), (3.0, 1.5, 1.5)), StrainTracking(E=50.0, nu=0.3), density=2.0,
                        velocity=lambda x: np.c_[drift + 0.03 * (x[:, 0] - 2.5), 0.01 * (x[:, 2] - 1.0), np.zeros(len(x))])
        cfg = {"scheme": "MUSL", **options}
        return mpm.Simulation(grid, [body], solver_config(mpm.SolverConfig(
            physics=mpm.PhysicsConfig(precision="float64", cfl=0.4), device="cpu"), **cfg))

    whole = build().run(300)
    first = build().run(130)
    path = save_checkpoint(first, tmp_path / "mid")
    second = load_checkpoint(build(), path).run(170)
    a, b = whole.particles(), second.particles()
    for key in ("x", "v", "stress", "volume", "mass"):
        assert np.array_equal(a[key], b[key]), key
    assert np.array_equal(whole.internal(0), second.internal(0))
    assert whole.time == second.time and whole.dt == second.dt
    if options.get("out_of_grid") == "remove":
        assert whole.removed > 0 and whole.removed == second.removed
        ta, tb = whole.ledger.terms(), second.ledger.terms()
        assert np.array_equal(ta["total"], tb["total"]) and np.array_equal(ta["removed"], tb["removed"])


def test_a_checkpoint_keeps_each_particles_identity_between_sorted_and_unsorted_runs(tmp_path):
    # sorting (PerfConfig.sort_interval, on by default on CUDA) permutes the particles; a sorted
    # run's state restored where nothing sorts used to be taken in the sorted order, and an
    # unsorted run's state was refused where sorting is on
    sc = _scene("cpu", "MUSL", "float64", StrainTracking(E=1e6, nu=0.3))
    kw = dict(precision="float64", device="cpu", scheme="MUSL", energy=True, particle_error=True)
    plain, sorting = solver_config(**kw), solver_config(**kw, sort_interval=3)
    whole = mpm.Simulation(sc.grid, sc.bodies, plain).run(20)
    want = whole.particles()
    for first, then in ((sorting, plain), (plain, sorting)):
        saved = mpm.Simulation(sc.grid, sc.bodies, first).run(10)
        if saved.state.sorter is not None:  # the saved particles are in another order than the scene's
            ids = saved.state.particles.ids.numpy()
            assert not np.array_equal(ids, np.arange(len(ids)))
        path = save_checkpoint(saved, tmp_path / "half")
        second = load_checkpoint(mpm.Simulation(sc.grid, sc.bodies, then), path).run(10)
        got = second.particles()
        for k in ("x", "v", "stress"):
            np.testing.assert_allclose(got[k], want[k], rtol=0, atol=1e-12 * max(1.0, float(np.max(np.abs(want[k])))))
        np.testing.assert_allclose(second.internal(0), whole.internal(0), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(second.particle_energy_error(), whole.particle_energy_error(), rtol=0,
                                   atol=1e-12 * abs(float(whole.ledger.terms()["cum_error"][-1])) + 1e-300)


def test_a_checkpoint_name_finds_its_file_beside_a_folder_of_that_name(tmp_path):
    sc = _scene("cpu", "MUSL", "float64")
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config).run(2)
    (tmp_path / "run").mkdir()  # the command line's output folder has the scene's name too
    path = save_checkpoint(sim, tmp_path / "run")
    assert path.endswith("run.npz")
    assert load_checkpoint(mpm.Simulation(sc.grid, sc.bodies, sc.config), tmp_path / "run").steps == 2


@pytest.mark.parametrize("key, value, words", [("parity", 5, "0 or 1"), ("steps", -7, ">= 0"),
                                               ("since_sort", -1, ">= 0")])
def test_load_state_dict_refuses_a_clock_no_run_has_and_a_state_that_is_no_dict(key, value, words):
    sc = _scene("cpu", "MUSL", "float64")
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config).run(2)
    state = sim.state_dict()
    state[key] = np.int64(value)
    with pytest.raises(ValueError, match=f"'{key}' is .*{words}"):
        sim.load_state_dict(state)
    with pytest.raises(TypeError, match="takes the dict of Simulation.state_dict"):
        sim.load_state_dict(None)
    assert sim.run(1).steps == 3  # nothing was changed


class _PlainElastic(mpm.Material):
    """A material of a plain class (no dataclass, no repr of its own): Hypoelastic's kernel."""

    def __init__(self, E):
        self.E = E

    def kernel(self, precision):
        return Hypoelastic(self.E, 0.3).kernel(precision)

    def wave_speed(self, density):
        return Hypoelastic(self.E, 0.3).wave_speed(density)


def test_a_checkpoint_of_a_plain_class_material_is_refused_where_its_parameters_differ(tmp_path):
    # such a material used to be described by its class name alone: a state of E = 60 restored
    # into E = 600 unnoticed
    grid = mpm.Grid(cell_size=1.0, cells=(4, 4, 4))
    config = solver_config(device="cpu", precision="float64", dt=0.005)  # the same Δt for both

    def sim(E):
        return mpm.Simulation(grid, [mpm.Body(mpm.Box((1, 1, 1), (3, 3, 3)), _PlainElastic(E), density=1.0)], config)

    path = save_checkpoint(sim(60.0).run(2), tmp_path / "a")
    assert load_checkpoint(sim(60.0), path).steps == 2
    with pytest.raises(ValueError, match=r"material is '_PlainElastic\(E=60.0\).*' there, '_PlainElastic\(E=600.0\)"):
        load_checkpoint(sim(600.0), path)
