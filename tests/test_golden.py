"""The golden scenes (``golden_scenes.py``) reproduce their stored state bit for bit on the CPU:
positions, velocities, masses, volumes, stresses, affine matrices, internal variables, the
clock and every energy-ledger column after 50 steps. A change that moves code around must
leave every one of these untouched; a change meant to alter results regenerates them and says
why in its commit."""

import numpy as np
import pytest

import warpmpm as mpm
from golden_scenes import GOLDEN_DIR, SCENES, run_scene
from helpers import solver_config
from materials import Hypoelastic


@pytest.mark.parametrize("name", list(SCENES))
def test_golden_scene_is_reproduced_bit_for_bit(name):
    stored = np.load(GOLDEN_DIR / f"{name}.npz")
    got = run_scene(name)
    assert sorted(got) == sorted(stored.files), "the scene's outputs changed: regenerate only if intended"
    differ = []
    for key in stored.files:
        want, have = stored[key], np.asarray(got[key])
        if want.shape != have.shape or want.dtype != have.dtype or not np.array_equal(want, have, equal_nan=True):
            scale = float(np.max(np.abs(want))) if want.size and want.dtype.kind == "f" else 0.0
            diff = (float(np.nanmax(np.abs(want - have))) if want.shape == have.shape and want.size
                    and want.dtype.kind == "f" else None)
            differ.append(f"{key}: max |diff| {diff} (scale {scale:g})")
    assert not differ, f"{name} differs from its golden state:\n" + "\n".join(differ)


def test_golden_comparison_can_fail():
    """The comparison notices a one-ulp change in one stress component."""
    stored = np.load(GOLDEN_DIR / "USL-linear-flip.npz")
    s = stored["particles_stress"].copy()
    s.flat[5] = np.nextafter(s.flat[5], np.inf)
    assert not np.array_equal(s, stored["particles_stress"])


@pytest.mark.parametrize("options", [dict(), dict(deterministic=True), dict(sort_interval=5),
                                     dict(scheme="USAVG", shape_function="ugimp", energy=True),
                                     dict(contact=True)])
def test_every_kernel_a_step_launches_compiles_without_fused_multiply_adds(options):
    """Warp's CPU compiler, targeting the host, fuses a multiply and an add into one rounding
    where it sees fit, and not in the same places on every host nor for every shape of the code
    around them (one more field in a struct the kernel takes can move them; the uGIMP golden
    scenes then run an ulp apart): so on the CPU every kernel of the solver launches as its
    twin compiled without fusion (``fuse_fp=False`` and ``-ffp-contract=off``), and its results
    are the same bits on every host."""
    contact = options.pop("contact", False)
    grid = mpm.Grid(cell_size=0.5, cells=(8, 4, 4))
    bodies = [mpm.Body(mpm.Box((0.5 + 2.0 * k, 0.5, 0.5), (1.5 + 2.0 * k, 1.5, 1.5)), Hypoelastic(E=10.0),
                       density=1.0, ppc=2, name=f"block{k}") for k in range(2 if contact else 1)]
    sim = mpm.Simulation(grid, bodies, solver_config(device="cpu", **options),
                         contact=mpm.Contact() if contact else None)
    launches = [la for la in sim.plan.steps[0] + sim.plan.prologues[0] if la.kernel is not None]
    assert launches
    for launch in launches:
        options = launch.launched.module.options
        assert options["fuse_fp"] is False and "-ffp-contract=off" in options["cpu_compiler_flags"].split(), launch.name
        assert launch.kernel.module.options["fuse_fp"] is True, launch.name  # the builder's, for CUDA


def test_cpu_fma_launches_the_kernels_as_built_letting_the_compiler_fuse():
    """``PerfConfig(cpu_fma=True)``: no IEEE twins, the compiler's own fusion (faster in
    float64, results host-dependent in their last bits)."""
    grid = mpm.Grid(cell_size=0.5, cells=(8, 4, 4))
    body = mpm.Body(mpm.Box((0.5, 0.5, 0.5), (1.5, 1.5, 1.5)), Hypoelastic(E=10.0), density=1.0, ppc=2)
    sim = mpm.Simulation(grid, [body], solver_config(device="cpu", cpu_fma=True))
    launches = [la for la in sim.plan.steps[0] if la.kernel is not None]
    assert launches and all(la.launched is la.kernel and la.kernel.module.options["fuse_fp"] for la in launches)
