"""Every kernel these scenes launch compiles for CUDA, on a machine without a GPU.

The CPU runs of the suite exercise Warp's CPU code path only; code that is valid C++ but not
valid CUDA (tile primitives, shared memory, atomics on struct fields, a ``wp.static`` branch
taken only on CUDA) would show first on a GPU machine. Warp ships NVRTC, which compiles CUDA
without a driver: these tests record every kernel the solver launches in a few CPU steps of
scenes that between them take every specialisation (schemes, precisions, shape functions,
transfers, the three materials, ledger on/off, block scatter, sorting, fixed, moving and
periodic faces, particle removal) and compile each kernel's module for sm_90 (H100/H200).
Tile kernels are compiled for the block size they are launched with (``WP_TILE_BLOCK_DIM`` is a
compile-time constant), to PTX: machine code (ptxas) would add a third to the time with an
empty cache, and a GPU run assembles it anyway.
They run where no CUDA device is present (on a GPU the CUDA tests run the kernels for real)
and skip where Warp has no NVRTC."""

import os

import numpy as np
import pytest
import warp as wp

import materials
import warpmpm as mpm
from helpers import solver_config
from warpmpm.cuda_codegen import compile_for_cuda, nvrtc_available, recording_launches
from warpmpm.scenes import bar_scene, simple_shear_scene

from test_core import random_block

ARCH = 90  # H100 / H200


pytestmark = [
    pytest.mark.skipif(wp.is_cuda_available(), reason="a CUDA device is present: the CUDA tests run the kernels"),
    pytest.mark.skipif(not nvrtc_available(ARCH), reason=f"this Warp build has no NVRTC for sm_{ARCH}"),
]


def _two_materials(precision, **cfg):
    """A J2 body beside a viscoelastic one, each with its internal variables."""
    grid = mpm.Grid(cell_size=1.0, cells=(10, 6, 6))

    def velocity(x):
        return 0.01 * (x - 5.0)

    bodies = [
        mpm.Body(mpm.Box((1.0, 1.0, 1.0), (4.0, 5.0, 5.0)),
                 materials.J2Plasticity(E=1e3, nu=0.3, yield_stress=0.5, isotropic_hardening=10.0),
                 density=1.0, ppc=2, velocity=velocity),
        mpm.Body(mpm.Box((6.0, 1.0, 1.0), (9.0, 5.0, 5.0)),
                 materials.Viscoelastic(E=1e3, nu=0.3, weights=(0.3, 0.2), times=(0.1, 1.0)),
                 density=1.0, ppc=2, velocity=velocity),
    ]
    return mpm.Simulation(grid, bodies, solver_config(mpm.SolverConfig(
        physics=mpm.PhysicsConfig(precision=precision, cfl=0.2), device="cpu"), **cfg))


def _bar(**cfg):
    """The paper's bar: a fixed end and roller sides (ghost-layer folds for the wide stencils)."""
    sc = bar_scene(mode=1, cells=8, device="cpu")
    return mpm.Simulation(sc.grid, sc.bodies, solver_config(sc.config, **cfg))


def _shear(**cfg):
    sc = simple_shear_scene(device="cpu")
    return mpm.Simulation(sc.grid, sc.bodies, solver_config(sc.config, **cfg))


SCENES = {
    # the standard scene's kernels (CUDA's defaults): fused USL, sorted, warp-summed packed scatter,
    # ledger, adaptive Δt
    "usl-f32-warp-sorted-ledger": lambda: random_block("cpu", "USL", "float32", energy=True, scatter="warp",
                                                       sort_interval=2, adaptive_dt=True),
    "usl-f32-atomic": lambda: random_block("cpu", "USL", "float32"),
    "musl-f64-apic-bspline-unfused": lambda: random_block("cpu", "MUSL", "float64", energy=True, transfer="APIC",
                                                          shape_function="quadratic", fuse=False),
    "usl-f64-bspline-apic-warp": lambda: random_block("cpu", "USL", "float64", transfer="APIC",
                                                      shape_function="quadratic", scatter="warp"),
    "usf-ugimp-blend-warp": lambda: random_block("cpu", "USF", "float32", shape_function="ugimp",
                                                 flip_fraction=0.9, scatter="warp"),
    "usavg-remove-particle-error": lambda: random_block("cpu", "USAVG", "float64", energy=True,
                                                        out_of_grid="remove", particle_error=True, sort_interval=2),
    # sorting the internal variables too (gather2d)
    "j2-viscoelastic-ledger-sorted": lambda: _two_materials("float32", energy=True, scheme="MUSL", sort_interval=2),
    # ghost-layer fold/unfold at fixed and roller faces
    "bar-bspline-folds": lambda: _bar(shape_function="quadratic", scheme="MUSL"),

    "periodic-moving-lid-warp": lambda: _shear(scatter="warp", sort_interval=2),
    # the fused steps (G2P2G) with CUDA's warp-summed packed scatter, and Warp's deterministic mode
    "usl-f32-fused-steps-warp-ledger": lambda: random_block("cpu", "USL", "float32", energy=True, scatter="warp",
                                                            fuse_steps=True, adaptive_dt=True),
    "musl-f64-fused-steps-warp-apic": lambda: random_block("cpu", "MUSL", "float64", energy=True, scatter="warp",
                                                           transfer="APIC", fuse_steps=True),
    "musl-f32-deterministic-ledger": lambda: random_block("cpu", "MUSL", "float32", energy=True,
                                                          deterministic=True),
    # per-body fields with Coulomb contact, a friction wall and the ledger's contact columns
    "contact-coulomb-friction-wall": lambda: _contact(),
}


def _contact():
    """Two spheres in Coulomb contact over a friction wall, under gravity."""
    grid = mpm.Grid(0.1, (16, 10, 8))
    mat = materials.Hypoelastic(E=100.0, nu=0.3)
    a = mpm.Body(mpm.Sphere((0.5, 0.4, 0.4), 0.25), mat, density=1.0, velocity=(0.5, 0.0, 0.0), name="a")
    b = mpm.Body(mpm.Sphere((1.1, 0.45, 0.4), 0.25), mat, density=1.0, velocity=(-0.5, 0.0, 0.0), name="b")
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="MUSL", cfl=0.2, gravity=(0.0, -9.81, 0.0)),
                           run=mpm.RunConfig(energy=True), device="cpu")
    return mpm.Simulation(grid, [a, b], cfg, boundaries=[mpm.FrictionWall("y-", mu=0.3)],
                          contact=mpm.Contact("coulomb", mu=0.2))


@pytest.fixture(scope="module")
def module_dir():
    path = os.path.join(wp.config.kernel_cache_dir or ".", f"warpmpm-aot-sm{ARCH}")
    os.makedirs(path, exist_ok=True)
    return path


@pytest.mark.parametrize("scene", list(SCENES))
def test_every_launched_kernel_compiles_for_cuda(scene, module_dir):
    with recording_launches() as launched:
        sim = SCENES[scene]()
        sim.run(3)
    assert np.all(np.isfinite(sim.particles()["x"]))
    modules = {(id(k.module), bd): (k.module, bd) for k, bd in launched}
    assert len(modules) >= 4, [k.key for k, _ in launched]  # the step's kernels were recorded
    failures = []
    for module, bd in modules.values():
        try:
            compile_for_cuda(module, bd, ARCH, module_dir, use_ptx=True)
        except Exception as e:  # report every module that fails, not only the first
            failures.append(f"{module.name} (block_dim {bd}): {type(e).__name__}: {str(e)[-2000:]}")
    assert not failures, "\n\n".join(failures)


def test_scatters_compile_for_cuda(module_dir):
    """The scatters as only CUDA builds them: warp-summed (native shuffles) with mass, fused
    force and APIC, MUSL's momentum-only re-map, the packed float32 grid, and the force scatter."""
    from warpmpm import stages as S
    from warpmpm.precision import get_precision
    from warpmpm.shape import get_shape_function

    built = []
    for prec, shape, apic in (("float32", "linear", False), ("float64", "quadratic", True)):
        P = get_precision(prec)
        sh = get_shape_function(shape, P)
        built += [(S.make_p2g(P, sh, with_mass=True, with_force=True, affine=apic, warp_sum=True), None),
                  (S.make_p2g(P, sh, with_mass=False, affine=apic, warp_sum=True), None),
                  (S.make_p2g(P, sh, with_mass=True, with_force=True, affine=apic, warp_sum=True,
                              packed=prec == "float32"), None),
                  (S.make_p2g_force(P, sh), None)]
    failures = []
    for kernel, bd in built:
        try:
            compile_for_cuda(kernel.module, bd, ARCH, module_dir, use_ptx=True)
        except Exception as e:
            failures.append(f"{kernel.key} (block_dim {bd}): {type(e).__name__}: {str(e)[-2000:]}")
    assert not failures, "\n\n".join(failures)


def test_migration_kernels_compile_for_cuda(module_dir):
    """The leavers' list of a decomposed run, each precision, split along one axis and along
    two (a decomposed run needs MPI, so it is launched here directly; the rows move by
    ``wp.copy``, which compiles nothing)."""
    from warpmpm.decomposition import Domain
    from warpmpm.migration import LeaverList
    from warpmpm.precision import get_precision

    cpu = wp.get_device("cpu")
    grid = mpm.Grid(cell_size=1.0, cells=(8, 8, 8))
    body = mpm.Body(mpm.Box((1.0, 1.0, 1.0), (7.0, 7.0, 7.0)), materials.Hypoelastic(E=10.0, nu=0.3), density=1.0)
    with recording_launches() as launched:
        for prec, ranks in (("float32", (2, 1, 1)), ("float64", (2, 2, 1))):
            model = mpm.Model(grid, [body], solver_config(precision=prec, device="cpu"))
            P = get_precision(prec)
            x = wp.array(model.samples[0]["x"].astype(P.numpy), dtype=P.vec3, device=cpu)
            out, _ = LeaverList(Domain(model, int(np.prod(ranks)), 0, ranks), P, cpu).find(x, len(x))
            assert len(out) > 0
    modules = {id(k.module): k.module for k, _ in launched}
    assert len(modules) == 2
    failures = []
    for module in modules.values():
        try:
            compile_for_cuda(module, None, ARCH, module_dir, use_ptx=True)
        except Exception as e:
            failures.append(f"{module.name}: {type(e).__name__}: {str(e)[-2000:]}")
    assert not failures, "\n\n".join(failures)
