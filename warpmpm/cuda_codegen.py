"""Compile a scene's kernels for CUDA on any machine, through the NVRTC that Warp ships.

Used by ``tests/test_cuda_codegen.py`` (CUDA-only code errors show on a CPU machine) and
``benchmarks/compile_time.py`` (CUDA compile time measured without a GPU).
"""

import contextlib

import warp as wp

__all__ = ["compile_for_cuda", "nvrtc_available", "recording_launches"]


def nvrtc_available(arch: int) -> bool:
    """Whether this Warp build can compile for ``sm_<arch>`` without a driver."""
    runtime = getattr(getattr(getattr(wp, "_src", None), "context", None), "runtime", None)
    return arch in set(getattr(runtime, "nvrtc_supported_archs", ()) or ())


@contextlib.contextmanager
def recording_launches():
    """Within the block, every ``wp.launch`` is recorded as ``(kernel, block_dim or None)`` in the
    list this yields (the solver looks ``wp.launch`` up at call time, so building and stepping a
    :class:`~warpmpm.Simulation` inside the block records its kernels)."""
    launched = []
    real_launch = wp.launch

    def recording_launch(kernel, *args, **kwargs):
        launched.append((kernel, kwargs.get("block_dim")))
        return real_launch(kernel, *args, **kwargs)

    wp.launch = recording_launch
    try:
        yield launched
    finally:
        wp.launch = real_launch


def compile_for_cuda(module, block_dim: int | None, arch: int, module_dir: str, use_ptx: bool) -> None:
    """NVRTC compile of a Warp ``module`` for ``sm_<arch>`` (PTX, or machine code with
    ``use_ptx=False``) into ``module_dir``; skipped where that binary is already there. A tile
    kernel is compiled for the ``block_dim`` it is launched with: ``WP_TILE_BLOCK_DIM`` is a
    compile-time constant, and the public AOT call would compile the module's default (256)."""
    if block_dim is None or not hasattr(module, "resolve_options"):
        wp.compile_aot_module(module, arch=arch, module_dir=module_dir, use_ptx=use_ptx)
        return
    # Module.load does the same per launch block size (a private Warp API, Warp 1.19)
    module._compile(None, module_dir, output_arch=arch, use_ptx=use_ptx,
                    options=module.resolve_options(wp.config, block_dim=block_dim))
