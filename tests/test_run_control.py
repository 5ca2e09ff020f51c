"""Run control: adaptive Δt, particles leaving the grid, non-finite values caught on the device."""

import math

import numpy as np
import pytest
import warp as wp

import warpmpm as mpm
from helpers import BadModulus, solver_config
from materials import DruckerPrager, Hypoelastic, J2Plasticity, NeoHookean


def falling_block(device, **cfg):
    grid = mpm.Grid(cell_size=0.5, cells=(6, 6, 12))
    body = mpm.Body(mpm.Box((1.0, 1.0, 4.0), (2.0, 2.0, 5.0)), Hypoelastic(E=100.0, nu=0.2), density=1.0)
    return mpm.Simulation(grid, [body], solver_config(mpm.SolverConfig(
        physics=mpm.PhysicsConfig(precision="float64", gravity=(0, 0, -5.0)), device=device), **cfg))


def test_adaptive_dt_follows_the_velocity(device):
    sim = falling_block(device, adaptive_dt=True, cfl=0.5, energy=True)
    dt_start = sim.dt
    sim.run(40)
    t = sim.ledger.terms()
    c = sim.wave_speed
    # every step's Δt is cfl Δx / (c + max|v|) with the speeds of the step before
    vmax_before = np.concatenate([[0.0], np.abs(t["momentum_z"][:-1]) / np.sum(sim.particles()["mass"])])
    np.testing.assert_allclose(t["dt"], 0.5 * 0.5 / (c + vmax_before), rtol=1e-9)
    assert sim.dt < dt_start  # it fell faster, so the step shrank
    assert sim.time == pytest.approx(np.sum(t["dt"]), rel=1e-12)
    assert t["time"][-1] == pytest.approx(sim.time, rel=1e-12)


@pytest.mark.parametrize("modulus", [-1.0, 0.0, math.nan, math.inf])
@pytest.mark.parametrize("check_interval", [1, 1000])
def test_an_unusable_wave_modulus_stops_an_adaptive_run_naming_it(device, modulus, check_interval):
    """Where a material's wave_modulus gives NaN, ±Inf or M ≤ 0 the adaptive Δt took no speed
    from it (Δt = cfl Δx/|v|, 80 times the stable one here) and the run stopped a step later as
    a runaway ('lower dt'): it stops naming the body, the material and its wave_modulus."""
    grid = mpm.Grid(cell_size=0.1, cells=(10, 4, 4))
    body = mpm.Body(mpm.Box((0.3, 0.1, 0.1), (0.5, 0.3, 0.3)), BadModulus(E=1e4, nu=0.3, modulus=modulus),
                    density=1.0, velocity=(1.0, 0.0, 0.0), name="block")
    sim = mpm.Simulation(grid, [body], solver_config(mpm.SolverConfig(physics=mpm.PhysicsConfig(
        precision="float64", adaptive_dt=True), device=device), check_interval=check_interval))
    with pytest.raises(mpm.SimulationError, match=r"the wave modulus of body 'block' \(BadModulus: its MaterialKernel's "
                                                  r"wave_modulus, .*\) was NaN, infinite or ≤ 0 at step 1 .*a finite "
                                                  r"number > 0.*fully damaged.*never 0"):
        sim.run(20)
    with pytest.raises(mpm.SimulationError, match="refused"):  # the state failed: not stepped on
        sim.run(1)


def test_an_unusable_wave_modulus_under_contact_names_the_body_it_came_from(device):
    """Under contact a body's kernels see its particles from 0: the flag records the index
    among all particles, so the body named is the one whose wave_modulus failed."""
    from materials import Hypoelastic

    grid = mpm.Grid(cell_size=0.1, cells=(12, 4, 4))
    a = mpm.Body(mpm.Box((0.1, 0.1, 0.1), (0.3, 0.3, 0.3)), Hypoelastic(E=1e4, nu=0.3), density=1.0, name="a")
    b = mpm.Body(mpm.Box((0.7, 0.1, 0.1), (0.9, 0.3, 0.3)), BadModulus(E=1e4, nu=0.3, modulus=-1.0), density=1.0,
                 velocity=(1.0, 0.0, 0.0), name="b")
    sim = mpm.Simulation(grid, [a, b], solver_config(mpm.SolverConfig(physics=mpm.PhysicsConfig(
        precision="float64", adaptive_dt=True), device=device), check_interval=1), contact=mpm.Contact("frictionless"))
    with pytest.raises(mpm.SimulationError, match=r"the wave modulus of body 'b' \(BadModulus"):
        sim.run(5)


def test_a_wave_modulus_is_checked_only_where_it_sets_the_time_step(device):
    """Without adaptive Δt a material's wave_modulus is never called: a fixed Δt runs on."""
    grid = mpm.Grid(cell_size=0.1, cells=(10, 4, 4))
    body = mpm.Body(mpm.Box((0.3, 0.1, 0.1), (0.5, 0.3, 0.3)), BadModulus(E=1e4, nu=0.3), density=1.0,
                    velocity=(1.0, 0.0, 0.0))
    sim = mpm.Simulation(grid, [body], solver_config(device=device, precision="float64", check_interval=1))
    assert sim.run(5).steps == 5


def test_fixed_dt_time_and_ledger_dt(device):
    sim = falling_block(device, dt=1e-3, energy=True)
    sim.run(10)
    assert sim.time == pytest.approx(1e-2, rel=1e-12)
    assert np.all(sim.ledger.raw()["dt"] == 1e-3)


def test_removed_particles_are_accounted(device):
    """A body flying out of the grid: with policy 'remove' its particles leave the run, and
    mass, momentum and energy balance with what the ledger says was removed."""
    grid = mpm.Grid(cell_size=0.5, cells=(8, 4, 4))
    body = mpm.Body(mpm.Box((2.0, 0.5, 0.5), (3.0, 1.5, 1.5)), Hypoelastic(E=50.0, nu=0.3), density=2.0,
                    velocity=lambda x: np.c_[0.8 + 0.1 * (x[:, 0] - 2.5), np.zeros((len(x), 2))])
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64", cfl=0.4),
                           run=mpm.RunConfig(energy=True, out_of_grid="remove"),
                           device=device)
    sim = mpm.Simulation(grid, [body], cfg)
    p0 = sim.particles()
    m0 = np.sum(p0["mass"])
    px0 = np.sum(p0["mass"] * p0["v"][:, 0])
    sim.run(400)
    p = sim.particles()
    t = sim.ledger.terms()
    n_removed = sim.removed
    assert 0 < n_removed <= len(p["mass"])
    assert np.count_nonzero(p["mass"] == 0) == n_removed
    assert np.sum(p["mass"]) + np.sum(t["removed_mass"]) == pytest.approx(m0, rel=1e-12)
    # no external force: momentum present + removed = initial
    assert t["momentum_x"][-1] + np.sum(t["removed_px"]) == pytest.approx(px0, rel=1e-10)
    # energy: present + removed = initial + work + cumulative error, every step
    e0 = sim.ledger.energy_initial
    balance = t["total"] + t["removed"] - e0 - np.cumsum(t["work"]) - t["cum_error"]
    assert np.max(np.abs(balance)) < 1e-12 * e0
    assert t["removed"][-1] > 0.1 * e0


def test_default_policy_stops_with_the_particle_named(device):
    grid = mpm.Grid(cell_size=0.5, cells=(8, 4, 4))
    body = mpm.Body(mpm.Box((2.0, 0.5, 0.5), (3.0, 1.5, 1.5)), Hypoelastic(E=50.0), density=2.0, velocity=(1.0, 0, 0))
    sim = mpm.Simulation(grid, [body], mpm.SolverConfig(physics=mpm.PhysicsConfig(cfl=0.4),
                                                        run=mpm.RunConfig(check_interval=10),
                                                        device=device))
    with pytest.raises(mpm.SimulationError, match=r"particle\(s\) left the grid by step \d+: first particle \d+ "
                                                     r"\(body 'body', Hypoelastic\) at"):
        sim.run(1000)
    assert sim.steps < 1000  # stopped within check_interval steps of the event


class NaNAfter(mpm.Material):
    """A broken user material: its stress turns NaN once the strain exceeds a threshold."""

    n_internal = 0

    def __init__(self, E=100.0):
        self.E = E

    def wave_speed(self, density):
        return math.sqrt(self.E / density)

    def kernel(self, precision):
        return _nan_kernel(precision, self.E)


_NAN_CACHE = {}


def _nan_kernel(precision, E):
    key = precision.name
    if key not in _NAN_CACHE:
        scalar, mat33, mat66 = precision.scalar, precision.mat33, precision.mat66

        @wp.struct
        class NaNParams:
            E: scalar

        @wp.func
        def nan_update(p: NaNParams, sigma: mat33, deps: mat33, dspin: mat33, dt: scalar,
                       q: wp.array2d(dtype=scalar), row: int):
            s = sigma + p.E * deps
            if wp.abs(s[0, 0]) > scalar(0.5):
                s = s * wp.nan
            return s, mat66(), scalar(0.0)

        _NAN_CACHE[key] = (NaNParams, nan_update)
    params_type, update = _NAN_CACHE[key]
    params = params_type()
    params.E = precision.scalar(E)
    return mpm.MaterialKernel(params, update)


def test_non_finite_stress_is_caught_and_named(device):
    grid = mpm.Grid(cell_size=0.5, cells=(6, 4, 4), boundaries={"x-": "fixed"})
    body = mpm.Body(mpm.Box((0.0, 0.5, 0.5), (2.0, 1.5, 1.5)), NaNAfter(), density=1.0,
                    velocity=lambda x: np.c_[0.5 * x[:, 0], np.zeros((len(x), 2))])
    sim = mpm.Simulation(grid, [body], mpm.SolverConfig(physics=mpm.PhysicsConfig(cfl=0.3),
                                                        run=mpm.RunConfig(check_interval=7),
                                                        device=device))
    with pytest.raises(mpm.SimulationError, match=r"non-finite position, velocity or stress at step (\d+)") as err:
        sim.run(500)
    step = int(err.value.args[0].split("at step ")[1].split()[0])
    assert 1 <= step <= sim.steps <= step + 7



class NaNAtMarked(mpm.Material):
    """A broken user material: the stress of the particle whose internal variable 0 is 1 turns
    NaN at its tenth update (internal variable 1 counts the updates)."""

    n_internal = 2

    def wave_speed(self, density):
        return math.sqrt(100.0 / density)

    def kernel(self, precision):
        key = ("marked", precision.name)
        if key not in _NAN_CACHE:
            scalar, mat33, mat66 = precision.scalar, precision.mat33, precision.mat66

            @wp.struct
            class MarkedParams:
                E: scalar

            @wp.func
            def marked_update(p: MarkedParams, sigma: mat33, deps: mat33, dspin: mat33, dt: scalar,
                              q: wp.array2d(dtype=scalar), row: int):
                s = sigma + p.E * deps
                q[row, 1] = q[row, 1] + scalar(1.0)
                if q[row, 0] > scalar(0.5) and q[row, 1] >= scalar(10.0):
                    s = s * wp.nan
                return s, mat66(), scalar(0.0)

            _NAN_CACHE[key] = (MarkedParams, marked_update)
        params_type, update = _NAN_CACHE[key]
        params = params_type()
        params.E = precision.scalar(100.0)
        return mpm.MaterialKernel(params, update)


@pytest.mark.parametrize("check_interval,sort_interval", [(1, 0), (200, 0), (200, 1)])
def test_the_particle_named_is_where_the_nan_appeared(device, check_interval, sort_interval):
    """The NaN of one particle spreads to its neighbours in the steps before the next check;
    the error names the particle where it appeared whatever the check interval (it named the
    smallest index of all the particles gone NaN by the check: particle 0), and with sorts
    between the failure and the check (it named the particle sorted into its slot)."""
    marked = 150

    def internal(x):
        q = np.zeros((len(x), 2))
        q[marked, 0] = 1.0
        return q

    grid = mpm.Grid(cell_size=0.1, cells=(8, 8, 8))
    body = mpm.Body(mpm.Box((0.2, 0.2, 0.2), (0.6, 0.6, 0.6)), NaNAtMarked(), density=100.0, ppc=2,
                    velocity=lambda x: np.c_[3.0 * (x[:, 1] - 0.4), 0 * x[:, :2]], internal=internal)
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(cfl=0.3),
                           run=mpm.RunConfig(check_interval=check_interval, strain_increment_limit=None),
                           perf=mpm.PerfConfig(sort_interval=sort_interval), device=device)
    sim = mpm.Simulation(grid, [body], cfg)
    with pytest.raises(mpm.SimulationError,
                       match=rf"non-finite position, velocity or stress at step 10 \(checked by step {max(10, check_interval)}; "
                             rf"(\d+) particle-updates\), first particle {marked} "
                             r"\(body 'body', NaNAtMarked\):") as err:
        sim.run(200)
    if check_interval > 1:
        assert int(err.value.args[0].split("; ")[1].split()[0]) > 100  # it had spread

def test_a_stopped_run_keeps_its_ledger_up_to_the_stop(device):
    """When the runaway guard stops USL on the Δx = 0.25 bar, the ledger holds every step up to
    the stop, with the energy spike that caused it."""
    from warpmpm.scenes import bar_scene

    sc = bar_scene(mode=1, scheme="USL", cells=100, v0=0.1, device=device)
    sim = mpm.Simulation(sc.grid, sc.bodies, solver_config(sc.config, check_interval=100))
    with pytest.raises(mpm.SimulationError, match="runaway"):
        sim.run(1000)
    t = sim.ledger.terms()
    assert len(t["step"]) == sim.steps
    assert np.max(t["total"]) > 2 * sim.ledger.energy_initial  # the spike is on record


def crushed_block(device, material, scheme="MUSL", shape="linear", **fields):
    """A block driven into a fixed face at twice its wave speed: it is crushed into a sliver at
    the face over some twenty steps, no one step's strain increment above the runaway limit."""
    grid = mpm.Grid(cell_size=0.1, cells=(14, 4, 4), boundaries={"x-": "fixed"})
    c = material.wave_speed(1.0)
    body = mpm.Body(mpm.Box((0.2, 0.1, 0.1), (0.6, 0.3, 0.3)), material, density=1.0, velocity=(-2 * c, 0, 0))
    physics = mpm.PhysicsConfig(precision="float64", scheme=scheme, shape_function=shape)
    return mpm.Simulation(grid, [body], solver_config(mpm.SolverConfig(physics=physics, device=device),
                                                      check_interval=10, **fields))


_CRUSHED = r"collapse at step \d+ \(checked by step \d+\): the volume of particle \d+ \(body .*\) fell to J = [0-9.e-]+ of its " \
           r"initial volume, below RunConfig\.min_volume_ratio = 0\.001 .*lower dt .*NeoHookean.*min_volume_ratio"


@pytest.mark.parametrize("material", [Hypoelastic(E=1e4, nu=0.3), J2Plasticity(E=1e4, nu=0.3, yield_stress=50.0),
                                      DruckerPrager(E=1e4, nu=0.3, friction_angle=30.0, cohesion=5.0)],
                         ids=["hypoelastic", "j2", "drucker-prager"])
def test_a_block_crushed_against_a_face_is_stopped(device, material):
    """Unguarded, the block ends within 3e-12 of the face at J ~ 1e-15 with its particles'
    velocities still those of the impact, and the ledger looks healthy: the collapse guard
    stops it when J falls below 1e-3 and names the particle and its J."""
    sim = crushed_block(device, material)
    with pytest.raises(mpm.SimulationError, match=_CRUSHED):
        sim.run(150)
    assert sim.steps <= 40


@pytest.mark.parametrize("scheme, shape, fuse_steps", [("USL", "linear", True), ("MUSL", "linear", True),
                                                       ("USF", "quadratic", False), ("USAVG", "ugimp", False)])
def test_the_collapse_guard_holds_in_every_scheme_shape_and_the_fused_step(device, scheme, shape, fuse_steps):
    sim = crushed_block(device, Hypoelastic(E=1e4, nu=0.3), scheme, shape, fuse_steps=fuse_steps)
    with pytest.raises(mpm.SimulationError, match=_CRUSHED):
        sim.run(150)


@pytest.mark.parametrize("off", [None, 0])
def test_the_collapse_guard_can_be_turned_off(device, off):
    sim = crushed_block(device, Hypoelastic(E=1e4, nu=0.3), min_volume_ratio=off)
    v0 = sim.particles()["volume"]
    sim.run(40)
    assert np.min(sim.particles()["volume"] / v0) < 1e-4


def test_a_lower_collapse_floor_lets_a_compression_further(device):
    """NeoHookean resists compression: driven in at the same speed it stays far above the
    floor (it leaves the grid on the rebound instead); a lower floor moves the stop later."""
    sim = crushed_block(device, NeoHookean(E=1e4, nu=0.3))
    with pytest.raises(mpm.SimulationError, match="left the grid"):
        sim.run(150)
    sim = crushed_block(device, Hypoelastic(E=1e4, nu=0.3), min_volume_ratio=1e-6)
    with pytest.raises(mpm.SimulationError, match=r"fell to J = .* below RunConfig\.min_volume_ratio = 1e-06"):
        sim.run(150)
    assert sim.steps > 30


def test_last_good_state_is_kept_on_disk(tmp_path):
    """A run that goes non-finite stops naming the step; its last good state (at most
    check_interval steps earlier) is on disk, finite, and restores into a fresh Simulation."""
    from warpmpm.checkpoint import load_checkpoint

    path = tmp_path / "last_good.npz"

    def build():
        grid = mpm.Grid(cell_size=0.5, cells=(6, 4, 4), boundaries={"x-": "fixed"})
        body = mpm.Body(mpm.Box((0.0, 0.5, 0.5), (2.0, 1.5, 1.5)), NaNAfter(), density=1.0,
                        velocity=lambda x: np.c_[0.5 * x[:, 0], np.zeros((len(x), 2))])
        return mpm.Simulation(grid, [body], mpm.SolverConfig(physics=mpm.PhysicsConfig(cfl=0.3),
                                                             run=mpm.RunConfig(check_interval=5, last_good=str(path)),
                                                             device="cpu"))

    sim = build()
    with pytest.raises(mpm.SimulationError, match=r"last good state, at step (\d+), is in .*last_good.npz") as err:
        sim.run(500)
    good = int(err.value.args[0].split("at step ")[-1].split(",")[0])
    bad = int(err.value.args[0].split("stress at step ")[1].split()[0])
    assert good < bad <= good + 5
    restored = load_checkpoint(build(), path)
    assert restored.steps == good
    p = restored.particles()
    assert np.all(np.isfinite(p["x"])) and np.all(np.isfinite(p["stress"]))


def test_a_failed_state_is_refused_until_a_good_one_is_restored(tmp_path):
    """After a run check stops the run, run() refuses at once (no more NaN steps) and says how to
    go on; restoring the last good state, or any state_dict, lets the Simulation run again."""
    from warpmpm.checkpoint import load_checkpoint
    from warpmpm.io import Recorder

    path = tmp_path / "last_good.npz"
    grid = mpm.Grid(cell_size=0.5, cells=(6, 4, 4), boundaries={"x-": "fixed"})
    body = mpm.Body(mpm.Box((0.0, 0.5, 0.5), (2.0, 1.5, 1.5)), NaNAfter(E=4.0), density=1.0,
                    velocity=lambda x: np.c_[0.5 * x[:, 0], np.zeros((len(x), 2))])
    sim = mpm.Simulation(grid, [body], mpm.SolverConfig(physics=mpm.PhysicsConfig(cfl=0.3),
                                                        run=mpm.RunConfig(check_interval=2, last_good=str(path)),
                                                        device="cpu"))
    start = sim.state_dict()
    with pytest.raises(mpm.SimulationError, match="non-finite") as err:
        sim.run(500)
    stopped = sim.steps
    good = int(err.value.args[0].split("at step ")[-1].split(",")[0])
    bad = int(err.value.args[0].split("stress at step ")[1].split()[0])
    assert 0 < good < bad - 1 < stopped, (good, bad, stopped)  # a good step to run again after the restore
    for again in (lambda: sim.run(5), lambda: sim.run(0), lambda: Recorder(sim, every=2).run(4)):
        with pytest.raises(mpm.SimulationError, match=r"refused: the state failed the run checks by step "
                                                       rf"{stopped} .*load_checkpoint\(sim, '.*last_good.npz'\) "
                                                       rf".*that of step {good}.*The check said: non-finite"):
            again()
        assert sim.steps == stopped  # not one step more
    failed = sim.state_dict()  # the failed state itself is no state to restore
    with pytest.raises(ValueError, match=r"load_state_dict: the state's 'stress' holds NaN or Inf values"):
        sim.load_state_dict(failed)
    with pytest.raises(mpm.SimulationError, match="refused"):
        sim.run(1)
    load_checkpoint(sim, path)
    assert sim.steps == good
    sim.run(bad - 1 - good)  # the good steps run again, and the checks still stop the bad one
    with pytest.raises(mpm.SimulationError, match="non-finite"):
        sim.run(500)
    sim.load_state_dict(start)
    assert sim.steps == 0
    sim.run(bad - 1)
    assert np.all(np.isfinite(sim.particles()["stress"]))


def test_last_good_path_must_be_writable(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(ValueError, match=r"RunConfig.last_good .* cannot be written"):
        falling_block("cpu", last_good=str(blocker / "state.npz"))


@pytest.mark.parametrize("scheme, shape, contact", [("USF", "linear", False), ("USL", "quadratic", False),
                                                    ("MUSL", "linear", False), ("MUSL", "ugimp", True),
                                                    ("MUSL", "quadratic", False)])
def test_removing_particles_leaves_a_body_in_rigid_translation_unstrained(scheme, shape, contact):
    # MUSL's re-map divides by the node masses of the step's first scatter: a particle removed in
    # the gather must still bring its momentum to the re-map, or the nodes it shared slow down and
    # strain the particles left (|σ| reached 3 % of E, |v − v₀| 7 % of the speed)
    grid = mpm.Grid(0.25, (10, 6, 6))
    v0 = np.array([2.0, 0.3, 0.0])
    halves = [((1.25, 0.5, 0.5), (1.625, 1.0, 1.0)), ((1.625, 0.5, 0.5), (2.0, 1.0, 1.0))]  # (one field each with contact)
    bodies = [mpm.Body(mpm.Box(lo, hi), Hypoelastic(E=100.0, nu=0.3), density=1.0, velocity=tuple(v0), name=name)
              for (lo, hi), name in zip(halves, "ab")]
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, precision="float64", cfl=0.3, shape_function=shape),
                           run=mpm.RunConfig(energy=True, out_of_grid="remove", check_interval=1), device="cpu")
    sim = mpm.Simulation(grid, bodies, cfg, contact=mpm.Contact() if contact else None).run(60)
    p, t = sim.particles(), sim.ledger.terms()
    alive = p["mass"] > 0
    assert 0 < sim.removed == np.count_nonzero(~alive) < len(alive)
    assert np.all(p["v"][~alive] == 0) and np.all(p["stress"][~alive] == 0)
    assert np.max(np.abs(p["stress"][alive])) <= 1e-10 * 100.0
    assert np.max(np.abs(p["v"][alive] - v0)) <= 1e-12
    e0 = sim.ledger.energy_initial
    assert abs(t["strain"][-1]) <= 1e-12 * e0
    balance = t["total"] + t["removed"] - e0 - np.cumsum(t["work"]) - t["cum_error"]
    assert np.max(np.abs(balance)) <= 1e-12 * e0
    assert np.sum(p["mass"]) + np.sum(t["removed_mass"]) == pytest.approx(np.sum(sim.state.mass_initial), rel=1e-13)


def test_a_runaway_before_the_first_non_finite_value_is_the_error_reported(device):
    """The stress update flags a runaway (a huge strain increment) steps before the values it
    leads to overflow: when both are flagged by a check, the earlier one is the cause named."""
    from warpmpm import stages as S

    grid = mpm.Grid(cell_size=0.1, cells=(10, 4, 4))
    body = mpm.Body(mpm.Box((0.3, 0.1, 0.1), (0.5, 0.3, 0.3)), BadModulus(E=1e4, nu=0.3), density=1.0)
    sim = mpm.Simulation(grid, [body], solver_config(device=device, precision="float64"))
    for runaway_step, nonfinite_step, says in ((3, 7, "runaway at step 4"), (7, 3, "non-finite .* at step 4")):
        s = sim.state.status.numpy()
        s[S.STATUS_RUNAWAY], s[S.STATUS_FIRST_RUNAWAY], s[S.STATUS_RUNAWAY_STEP] = 1, 0, runaway_step
        s[S.STATUS_NONFINITE], s[S.STATUS_FIRST_NONFINITE], s[S.STATUS_NONFINITE_STEP] = 1, 0, nonfinite_step
        sim.state.status.assign(s)
        with pytest.raises(mpm.SimulationError, match=says):
            sim._check_status()
