"""Beyond the paper: USAVG, uGIMP and quadratic B-splines, PIC/FLIP blends and APIC —
conservation for every combination, the hard cell-crossing case, the bar with wide stencils."""

import numpy as np
import pytest

import warpmpm as mpm
from materials import Hypoelastic
from warpmpm.scenes import bar_scene

from helpers import com_period, com_velocity, solver_config
from test_core import random_block

SCHEMES = ["USF", "USL", "MUSL", "USAVG"]
SHAPES = ["linear", "ugimp", "quadratic"]
TRANSFERS = {"FLIP": {}, "blend": {"transfer": "FLIP", "flip_fraction": 0.9}, "PIC": {"transfer": "PIC"},
             "APIC": {"transfer": "APIC"}}


def angular_momentum(p):
    """Σ_p m_p x_p × v_p, plus APIC's m_p ε:B_pᵀ (the angular momentum of the affine field)."""
    L = np.sum(p["mass"][:, None] * np.cross(p["x"], p["v"]), axis=0)
    if "affine" in p:
        B = p["affine"]
        L = L + np.sum(p["mass"][:, None] * np.stack([B[:, 2, 1] - B[:, 1, 2], B[:, 0, 2] - B[:, 2, 0],
                                                      B[:, 1, 0] - B[:, 0, 1]], axis=1), axis=0)
    return L


@pytest.mark.parametrize("transfer", list(TRANSFERS))
@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("scheme", SCHEMES)
def test_mass_momentum_and_apic_angular_momentum_conserved(device, scheme, shape, transfer):
    """A free spinning, breathing body of random particles: grid mass = particle mass and
    momentum conserved to round-off for every combination; with APIC angular momentum too
    (for every shape function: B_p is stored and D_p evaluated where the particle is).

    The tiny-mass guard is off here (``mass_tolerance=0``): it drops the force on nodes lighter
    than 1e-10 particle masses, and uGIMP's short tails (support 1 + l_p) make such nodes at a
    body's edge — with the guard on, uGIMP's momentum drifts by ~1e-10 of its scale in 40 steps."""
    sim = random_block(device, scheme, "float64", shape_function=shape, mass_tolerance=0.0, **TRANSFERS[transfer])
    before = sim.particles()
    sim.run(40)
    after = sim.particles()
    m = after["mass"]
    assert abs(float(np.sum(sim.state.grid_m.numpy())) - np.sum(m)) <= 1e-13 * np.sum(m)
    scale = np.sum(m * np.linalg.norm(after["v"], axis=1))
    p0 = np.sum(m[:, None] * before["v"], axis=0)
    p1 = np.sum(m[:, None] * after["v"], axis=0)
    assert np.all(np.abs(p1 - p0) <= 1e-12 * scale), (p0, p1)
    assert np.max(np.abs(after["v"] - before["v"])) > 1e-3  # the motion is not trivial
    if transfer == "APIC":
        L0, L1 = angular_momentum(before), angular_momentum(after)
        lscale = np.sum(m * np.linalg.norm(after["x"], axis=1) * np.linalg.norm(after["v"], axis=1))
        assert np.all(np.abs(L1 - L0) <= 1e-12 * lscale), (L0, L1)
        assert np.max(np.abs(after["affine"])) > 0  # the affine part is exercised


def test_pic_does_not_conserve_angular_momentum(device):
    """The APIC check above can fail: PIC, with the same body, loses angular momentum."""
    sim = random_block(device, "USL", "float64", shape_function="quadratic", transfer="PIC")
    L0 = angular_momentum(sim.particles())
    sim.run(40)
    L1 = angular_momentum(sim.particles())
    assert np.linalg.norm(L1 - L0) > 1e-3 * np.linalg.norm(L0)


def hard_case(device, scheme, shape, steps=600):
    """The cell-crossing hard case: the bar in mode 1 with v0 = 0.1 on Δx = 0.25; its free
    end moves ±0.64 cells and first crosses a node at step ~260. Returns E/E₀ per step and
    whether the run stopped with a SimulationError."""
    sc = bar_scene(mode=1, cells=100, scheme=scheme, device=device)
    sim = mpm.Simulation(sc.grid, sc.bodies, solver_config(sc.config, shape_function=shape, check_interval=50))
    stopped = False
    try:
        sim.run(steps)
    except mpm.SimulationError:
        stopped = True
    return sim.ledger.terms()["total"] / sim.ledger.energy_initial, stopped


def test_hard_case_smooth_shapes_stable_where_linear_usl_is_not(device):
    """Measured: linear-hat USL does not produce a NaN here, but when the free end's particle
    enters a new cell the node of tiny mass gets a huge velocity, its strain increment and
    volume change jump, and the energy jumps to ~40× E₀ within one step (it stays there);
    a run-time guard against such increments may stop the run instead. The quadratic
    B-spline and uGIMP run through with the energy within 1% of E₀."""
    e, stopped = hard_case(device, "USL", "linear")
    assert stopped or np.max(e) > 5.0, np.max(e)
    for shape in ("quadratic", "ugimp"):
        e, stopped = hard_case(device, "USL", shape)
        assert not stopped and len(e) == 600
        assert np.max(np.abs(e - 1.0)) < 0.01, (shape, np.max(np.abs(e - 1.0)))


@pytest.mark.parametrize("shape", ["ugimp", "quadratic"])
def test_bar_mode1_with_wide_stencils(device, shape):
    """The paper's bar (fixed at x = 0, rollers on its sides, one cell thick) with 3-node
    stencils: the fixed end folds as an odd image (v = 0 on the face) and the rollers as
    mirror planes, so mode 1 keeps its period (0.5%) and Eq. 68, and stays one-dimensional."""
    sc = bar_scene(mode=1, scheme="USF", device=device)
    sim = mpm.Simulation(sc.grid, sc.bodies, solver_config(sc.config, shape_function=shape))
    sim.run(int(round(2 * sc.period / sim.dt)))
    assert abs(com_period(sim) / sc.period - 1.0) < 0.005
    t, v = com_velocity(sim)
    assert np.max(np.abs(v - sc.exact_com_velocity(t))) < 0.05 * sc.v0 / (sc.beta * sc.length)
    p = sim.particles()
    assert np.max(np.abs(p["v"][:, 1:])) == 0.0


def test_usavg_period_matches_usf_and_usl_energy_between(device):
    """Mode 5 over 10 periods: the period is set by the spatial discretisation, so USAVG's
    equals USF's and USL's (0.2%); its algorithm error nearly cancels (⅛Σ(Δε⁰LΔε⁰ − Δε¹LΔε¹)V),
    so it loses about its interpolation error: more than USF, less than USL."""
    res = {}
    for scheme in ("USF", "USL", "USAVG"):
        sc = bar_scene(mode=5, scheme=scheme, device=device)
        sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
        sim.run(int(round(10 * sc.period / sim.dt)))
        t = sim.ledger.terms()
        res[scheme] = (com_period(sim), t["total"][-1] / sim.ledger.energy_initial, t)
    p_avg = res["USAVG"][0]
    for other in ("USF", "USL"):
        assert abs(p_avg / res[other][0] - 1.0) < 0.002, (p_avg, res[other][0])
    assert res["USL"][1] < res["USAVG"][1] < res["USF"][1], {k: v[1] for k, v in res.items()}
    ta, tf = res["USAVG"][2], res["USF"][2]
    assert np.max(np.abs(ta["cum_algorithm"])) < 0.1 * np.max(np.abs(tf["cum_algorithm"]))
    assert abs(ta["cum_error"][-1] + ta["cum_interpolation"][-1]) < 0.1 * ta["cum_interpolation"][-1]


def test_fused_usavg_apic_quadratic_matches_separate_stages(device):
    out = []
    for fuse in (True, False):
        sc = bar_scene(mode=5, scheme="USAVG", device=device)
        cfg = solver_config(sc.config, fuse=fuse, shape_function="quadratic", transfer="APIC")
        sim = mpm.Simulation(sc.grid, sc.bodies, cfg)
        sim.run(200)
        out.append((sim.particles(), sim.ledger.terms()))
    (p_f, t_f), (p_s, t_s) = out
    for key in ("x", "v", "stress", "volume", "affine"):
        np.testing.assert_allclose(p_f[key], p_s[key], rtol=0, atol=1e-13 * max(1.0, np.max(np.abs(p_s[key]))))
    np.testing.assert_allclose(t_f["total"], t_s["total"], rtol=1e-12)


def test_sorting_permutes_the_affine_matrices(device):
    out = []
    for interval in (0, 3):
        sim = random_block(device, "USL", "float64", shape_function="quadratic", transfer="APIC",
                           sort_interval=interval)
        sim.run(30)
        out.append(sim.particles())
    for key in ("x", "v", "affine"):
        assert np.max(np.abs(out[0][key] - out[1][key])) <= 1e-12 * np.max(np.abs(out[0][key])), key


def test_removal_at_the_domain_with_wide_stencil(device):
    """A body flying out through a free face: a 3-node stencil may reach the ghost layer, but a
    particle is removed when it leaves the domain; mass and energy balance as for the hat."""
    grid = mpm.Grid(cell_size=0.5, cells=(8, 4, 4))
    body = mpm.Body(mpm.Box((2.0, 0.5, 0.5), (3.0, 1.5, 1.5)), Hypoelastic(E=50.0, nu=0.3), density=2.0,
                    velocity=lambda x: np.c_[0.8 + 0.1 * (x[:, 0] - 2.5), np.zeros((len(x), 2))])
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64", cfl=0.4, shape_function="quadratic",
                                                     transfer="APIC"),
                           run=mpm.RunConfig(energy=True, out_of_grid="remove"),
                           device=device)
    sim = mpm.Simulation(grid, [body], cfg)
    p0 = sim.particles()
    m0 = np.sum(p0["mass"])
    sim.run(400)
    p, t = sim.particles(), sim.ledger.terms()
    assert 0 < sim.removed and np.count_nonzero(p["mass"] == 0) == sim.removed
    assert np.all(p["x"][p["mass"] > 0, 0] < grid.upper[0])
    assert np.sum(p["mass"]) + np.sum(t["removed_mass"]) == pytest.approx(m0, rel=1e-12)
    e0 = sim.ledger.energy_initial
    # APIC starts from the initial velocity gradient: E₀ includes the affine field's energy
    assert t["ke_points0"][0] == pytest.approx(e0, rel=1e-12)
    assert e0 > 0.5 * np.sum(p0["mass"][:, None] * p0["v"] ** 2)
    balance = t["total"] + t["removed"] - e0 - np.cumsum(t["work"]) - t["cum_error"]
    assert np.max(np.abs(balance)) < 1e-12 * e0


@pytest.mark.parametrize(
    "cfg, match",
    [
        (dict(shape_function="cubic"), "unknown shape function"),
        (dict(transfer="MLS"), "unknown transfer"),
        (dict(transfer="PIC", flip_fraction=0.5), "needs transfer='FLIP'"),
        (dict(flip_fraction=1.5), "flip_fraction must lie in"),
    ],
)
def test_bad_variant_options_raise(cfg, match):
    with pytest.raises(ValueError, match=match):
        solver_config(**cfg)


def test_ugimp_needs_one_particle_size_and_wide_stencils_no_moving_face():
    grid = mpm.Grid(cell_size=1.0, cells=(6, 4, 4))
    a = mpm.Body(mpm.Box((1, 1, 1), (2, 2, 2)), Hypoelastic(E=1.0), density=1.0, ppc=2)
    b = mpm.Body(mpm.Box((3, 1, 1), (4, 2, 2)), Hypoelastic(E=1.0), density=1.0, ppc=3)
    with pytest.raises(ValueError, match="same ppc"):
        mpm.Simulation(grid, [a, b], mpm.SolverConfig(physics=mpm.PhysicsConfig(shape_function="ugimp"), device="cpu"))
    moving = mpm.Grid(cell_size=1.0, cells=(6, 4, 4), boundaries={"x-": mpm.BoundaryCondition("fixed", (0.1, 0, 0))})
    with pytest.raises(ValueError, match="non-zero velocity"):
        mpm.Simulation(moving, [a], mpm.SolverConfig(physics=mpm.PhysicsConfig(shape_function="quadratic"),
                                                     device="cpu"))
    # uGIMP's particle half-width: half the particle size, in cells
    sim = mpm.Simulation(grid, [a], mpm.SolverConfig(physics=mpm.PhysicsConfig(shape_function="ugimp"), device="cpu"))
    assert sim.shape.half_width == pytest.approx(0.25)


def test_study_script_runs(tmp_path):
    """studies/variants.py (the scheme × shape × transfer study) as a smoke test."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "studies" / "variants.py"
    spec = importlib.util.spec_from_file_location("variants_study", path)
    study = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(study)
    assert study.main(["--quick", "--scenes", "bar5", "--schemes", "USAVG", "--shapes", "quadratic",
                       "--transfers", "APIC", "--out", str(tmp_path)]) == 0
    table = (tmp_path / "table.md").read_text().splitlines()
    assert len(table) == 3 and "| bar5 | USAVG | quadratic | APIC |" in table[2] and "stable" in table[2]
    assert (tmp_path / "variants.png").stat().st_size > 0
