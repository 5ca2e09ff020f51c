"""The fused step (``PerfConfig(fuse_steps=True)``, :mod:`warpmpm.stages.fused`): each USL step's
gather and stress update scatter the next step's particles in the same pass; each MUSL step's
gather scatters the re-mapped momentum, and its stress update from ṽ the next step's particles.
On the CPU, whose launches add in particle order, it must give the unfused step's results bit
for bit: positions, velocities, stresses, internal variables and every ledger row; on CUDA
(unordered atomics) to round-off."""

import numpy as np
import pytest

import warpmpm as mpm
from helpers import solver_config
from materials import Hypoelastic, J2Plasticity
from warpmpm.checkpoint import load_checkpoint, save_checkpoint


def _scene(material="hypoelastic", two_bodies=False):
    grid = mpm.Grid(cell_size=1.0, cells=(10, 6, 6), boundaries={"x-": "fixed", "y-": "roller"})
    mat = (Hypoelastic(E=60.0, nu=0.3) if material == "hypoelastic"
           else J2Plasticity(E=60.0, nu=0.3, yield_stress=0.05, isotropic_hardening=5.0, kinematic_hardening=2.0))

    def velocity(x):
        return np.stack([0.3 * np.sin(x[:, 0]), 0.02 * x[:, 0], 0.01 * x[:, 1]], axis=1)

    bodies = [mpm.Body(mpm.Box((0.0, 0.0, 1.0), (6.0, 3.0, 4.0)), mat, density=1.0, velocity=velocity, ppc=2)]
    if two_bodies:  # a second, softer body resting on the roller floor beside the first
        bodies.append(mpm.Body(mpm.Box((7.0, 0.0, 1.0), (9.0, 2.0, 3.0)), Hypoelastic(E=20.0, nu=0.25), density=2.0,
                               velocity=(-0.2, 0.0, 0.0), ppc=2, name="second"))
    return grid, bodies


def _run(device, steps, fuse, material="hypoelastic", two_bodies=False, **cfg):
    grid, bodies = _scene(material, two_bodies)
    options = dict(precision="float64", device=device, energy=True, scheme="USL", gravity=(0.0, -0.5, 0.0), cfl=0.4)
    options.update(cfg)
    sim = mpm.Simulation(grid, bodies, solver_config(**options, fuse_steps=fuse))
    return sim.run(steps)


def _results(sim):
    p = sim.particles()
    out = {k: p[k] for k in ("x", "v", "stress", "volume")}
    out.update({f"internal_{b}": sim.internal(b) for b in range(len(sim.bodies))})
    if sim.state.ledger is not None:
        raw = sim.ledger.raw()
        out.update({f"ledger_{k}": np.asarray(v) for k, v in raw.items()})
        out["totals"] = sim.ledger_totals()
    return out


def _compare(a, b, device, what):
    for k in a:
        if device == "cpu":
            assert np.array_equal(a[k], b[k]), f"{what}: {k} differs from the unfused step"
        else:
            scale = max(float(np.max(np.abs(a[k]))), 1e-300) if a[k].size else 1.0
            assert np.max(np.abs(a[k] - b[k]), initial=0.0) <= 1e-10 * scale, f"{what}: {k}"


VARIANTS = {
    "linear": dict(),
    "float32 packed": dict(precision="float32"),
    "quadratic, fixed-face folds": dict(shape_function="quadratic"),
    "uGIMP, APIC": dict(shape_function="ugimp", transfer="APIC"),
    "PIC/FLIP blend, adaptive dt": dict(flip_fraction=0.95, adaptive_dt=True),
    "J2, particle errors": dict(material="j2", particle_error=True),
    "two bodies": dict(two_bodies=True),
}


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_fused_step_gives_the_unfused_results(device, variant):
    kw = dict(VARIANTS[variant])
    a = _results(_run(device, 41, False, **kw))
    b = _results(_run(device, 41, True, **kw))
    _compare(a, b, device, variant)


MUSL_VARIANTS = dict(VARIANTS, **{
    "ledger off": dict(energy=False),
    "float32 packed, ledger off": dict(precision="float32", energy=False),
})


@pytest.mark.parametrize("variant", list(MUSL_VARIANTS))
def test_fused_musl_step_gives_the_unfused_results(device, variant):
    kw = dict(MUSL_VARIANTS[variant], scheme="MUSL")
    a = _results(_run(device, 41, False, **kw))
    b = _results(_run(device, 41, True, **kw))
    _compare(a, b, device, f"MUSL, {variant}")


def test_fused_step_makes_one_particle_pass_a_step():
    sim = _run("cpu", 0, True)
    names = [k.key for k in sim.kernels]
    assert sum("g2p2g" in n for n in names) == 1
    assert not any(n.startswith(("p2g", "make_p2g")) or "p2g_" in n.split("g2p2g")[-1] for n in names), names
    text = str(sim.plan)
    assert "once, before stepping" in text and "g2p2g" in text
    # a second set of grid arrays, and nothing of it without the fused step
    assert len(sim.state.grid_sets) == 2 and len(_run("cpu", 0, False).state.grid_sets) == 1


def test_fused_musl_step_makes_two_particle_passes_a_step_on_one_grid():
    sim = _run("cpu", 0, True, scheme="MUSL")
    names = [k.key.split("_locals__")[-1] for k in sim.kernels]
    particle = [n for n in names if n.startswith(("p2g", "g2p", "stress"))]
    assert particle == ["g2p_remap", "stress_p2g"], names
    text = str(sim.plan)
    assert "once, before stepping" in text and "g2p_remap" in text and "stress_p2g" in text
    assert "re-map m_p v¹_p at x⁰ (MUSL)" in text and "the next step's mass, momentum (Eqs. 4-5)" in text
    # the next scatter reuses the step's grid arrays: nothing reads them after ṽ is made
    assert len(sim.state.grid_sets) == 1


@pytest.mark.parametrize("scheme", ["USL", "MUSL"])
def test_fused_step_resumes_from_a_checkpoint_bit_for_bit(tmp_path, scheme):
    whole = _results(_run("cpu", 40, True, material="j2", scheme=scheme))
    first = _run("cpu", 17, True, material="j2", scheme=scheme)
    path = save_checkpoint(first, tmp_path / "fused.npz")
    grid, bodies = _scene("j2")
    cfg = first.config
    resumed = load_checkpoint(mpm.Simulation(grid, bodies, cfg), path).run(23)
    _compare(whole, _results(resumed), "cpu", "resumed")
    # and a fused run resumes an unfused run's checkpoint: the state holds no grid
    plain = _run("cpu", 17, False, material="j2", scheme=scheme)
    path = save_checkpoint(plain, tmp_path / "plain.npz")
    resumed = load_checkpoint(mpm.Simulation(grid, bodies, cfg), path).run(23)
    _compare(whole, _results(resumed), "cpu", "unfused checkpoint, resumed fused")


@pytest.mark.parametrize("change, words", [
    (dict(scheme="USF"), "USL or MUSL scheme"),
    (dict(scheme="USAVG"), "USL or MUSL scheme"),
    (dict(out_of_grid="remove"), "out_of_grid"),
    (dict(fuse=False), "fuse=True"),
    (dict(scheme="MUSL", out_of_grid="remove"), "out_of_grid"),
    (dict(scheme="MUSL", fuse=False), "fuse=True"),
])
def test_fused_step_refuses_what_it_cannot_fuse(change, words):
    grid, bodies = _scene()
    options = dict(precision="float64", device="cpu", scheme="USL", fuse_steps=True)
    options.update(change)
    with pytest.raises(ValueError, match=words):
        mpm.Simulation(grid, bodies, solver_config(**options))


def test_fused_step_refuses_a_boundary_that_moves_particles_after_the_gather():
    from warpmpm.boundaries import GridBoundary

    class Nudge(GridBoundary):  # a user boundary acting on x¹, which the fused scatter reads first
        def after_gather(self, plan, x_new):
            pass

    grid, bodies = _scene()
    cfg = solver_config(precision="float64", device="cpu", scheme="USL", fuse_steps=True)
    with pytest.raises(ValueError, match="after the gather"):
        mpm.Simulation(grid, bodies, cfg, boundaries=[Nudge()])


@pytest.mark.parametrize("scheme", ["USL", "MUSL"])
def test_fused_step_refuses_loads_periodic_and_contact(scheme):
    grid, bodies = _scene()
    cfg = solver_config(precision="float64", device="cpu", scheme=scheme, fuse_steps=True)
    with pytest.raises(ValueError, match="no loads"):
        mpm.Simulation(grid, bodies, cfg, loads=[mpm.PointLoad(body=0, force=(0.1, 0.0, 0.0), at=(5.5, 2.5, 3.5))])
    periodic = mpm.Grid(cell_size=1.0, cells=(10, 6, 6), boundaries={"z-": "periodic", "z+": "periodic"})
    with pytest.raises(ValueError, match="periodic"):
        mpm.Simulation(periodic, bodies, cfg)
    two = _scene(two_bodies=True)[1]
    with pytest.raises(ValueError, match="contact"):
        mpm.Simulation(grid, two, cfg, contact=mpm.Contact("frictionless"))
