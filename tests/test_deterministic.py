"""``PerfConfig(deterministic=True)``: every kernel compiled with Warp's deterministic mode, so a
run (its particle state and every ledger row) is the same bits from run to run and across a
checkpoint restart on CUDA too, where the default float atomics add in no fixed order. On the
CPU, whose launches add in order anyway, it must also be the default run's bits."""

import numpy as np
import pytest

import warpmpm as mpm
from helpers import solver_config
from materials import Hypoelastic
from warpmpm.checkpoint import load_checkpoint, save_checkpoint


def _scene():
    grid = mpm.Grid(cell_size=1.0, cells=(10, 6, 6), boundaries={"x-": "fixed", "y-": "roller"})
    body = mpm.Body(mpm.Box((0.0, 0.0, 1.0), (6.0, 3.0, 4.0)), Hypoelastic(E=60.0, nu=0.3), density=1.0,
                    velocity=lambda x: np.stack([0.3 * np.sin(x[:, 0]), 0.02 * x[:, 0], 0.01 * x[:, 1]], axis=1),
                    ppc=2)
    return grid, [body]


def _config(device, deterministic=True, precision="float32", **kw):
    return solver_config(precision=precision, device=device, energy=True, scheme="USL", gravity=(0.0, -0.5, 0.0),
                         deterministic=deterministic, **kw)


def _bits(sim):
    p = sim.particles()
    out = {k: p[k] for k in ("x", "v", "stress", "volume")}
    out.update({f"ledger {k}": np.asarray(v) for k, v in sim.ledger.raw().items()})
    return out


def _same(a, b, what, device="cpu"):
    for k in a:
        assert np.array_equal(a[k], b[k]), f"{what} on {device}: {k} differs"


@pytest.mark.parametrize("precision, shape", [("float32", "linear"), ("float64", "linear"), ("float32", "quadratic"),
                                              ("float64", "ugimp")])
def test_deterministic_runs_repeat_bit_for_bit(device, precision, shape):
    # the 3-node stencils fold their ghost layers at the fixed and roller faces
    grid, bodies = _scene()
    runs = [_bits(mpm.Simulation(grid, bodies, _config(device, precision=precision, shape_function=shape)).run(40))
            for _ in range(2)]
    _same(runs[0], runs[1], "two deterministic runs", device)
    if device == "cpu":  # the CPU's default is deterministic already: the same bits
        default = mpm.Simulation(grid, bodies, _config(device, False, precision, shape_function=shape)).run(40)
        _same(runs[0], _bits(default), "deterministic vs default")


def test_deterministic_restart_continues_bit_for_bit(device, tmp_path):
    grid, bodies = _scene()
    whole = _bits(mpm.Simulation(grid, bodies, _config(device)).run(40))
    path = save_checkpoint(mpm.Simulation(grid, bodies, _config(device)).run(15), tmp_path / "det.npz")
    resumed = load_checkpoint(mpm.Simulation(grid, bodies, _config(device)), path).run(25)
    _same(whole, _bits(resumed), "restarted at step 15", device)


def test_deterministic_takes_the_atomic_scatter_and_separate_arrays():
    grid, bodies = _scene()
    model = mpm.Simulation(grid, bodies, _config("cpu")).model
    assert model.deterministic and model.scatter == "atomic" and not model.packed
    with pytest.raises(ValueError, match="warp-summed"):
        _config("cpu", scatter="warp")
    with pytest.raises(ValueError, match="packed grid"):
        _config("cpu", packed_grid=True)
