"""Golden scenes: a fixed set of small CPU scenes whose state after 50 steps is stored in
``tests/golden/`` and must be reproduced bit for bit (``tests/test_golden.py``).

They cover every scheme × shape function × transfer, fixed, roller (with a prescribed
velocity), periodic and free faces, gravity, removal of particles leaving the grid, adaptive
Δt, per-particle energy errors, sorting, the unfused stage order, float32 with the packed
grid and three materials (two bodies of different materials in one scene). Every scene keeps
the energy ledger unless its name says otherwise, so every ledger column is compared too.

Regenerate (only when a change of results is intended, and say why in the commit):
``python3 tests/golden_scenes.py --write``. A change that only adds outputs (a new ledger
column, appended after the existing ones) uses ``--add``: it writes only if every stored
output is reproduced bit for bit and the stored ledger totals are a prefix of the new ones.
"""

from __future__ import annotations

import argparse
import itertools
import pathlib

import numpy as np

import warpmpm as mpm
from helpers import solver_config
from materials import Hypoelastic, J2Plasticity, Viscoelastic

GOLDEN_DIR = pathlib.Path(__file__).with_name("golden")
STEPS = 50

SCHEMES = ("USF", "USL", "MUSL", "USAVG")
SHAPES = ("linear", "ugimp", "quadratic")
TRANSFERS = {"flip": {}, "blend": {"flip_fraction": 0.9}, "pic": {"transfer": "PIC"}, "apic": {"transfer": "APIC"}}


def _swirl(centre, shift=(0.02, -0.01, 0.015)):
    """A translating, spinning, breathing and shearing velocity field about ``centre``."""
    c = np.asarray(centre, float)

    def velocity(x):
        r = x - c
        return (np.asarray(shift) + 0.01 * r + np.cross([0.0, 0.0, 0.02], r)
                + 0.01 * np.stack([r[:, 1], r[:, 2], r[:, 0]], axis=1))

    return velocity


def _block(material, lo=(2.0, 2.0, 2.0), hi=(5.0, 4.0, 4.0), density=1.5, ppc=2, shift=(0.02, -0.01, 0.015)):
    centre = 0.5 * (np.asarray(lo) + np.asarray(hi))
    return mpm.Body(mpm.Box(lo, hi), material, density=density, velocity=_swirl(centre, shift), ppc=ppc)


def _hypo():
    return Hypoelastic(E=80.0, nu=0.3)


def _config(**kw):
    base = dict(precision="float64", device="cpu", energy=True, cfl=0.4)
    base.update(kw)
    return solver_config(**base)


def _combination(scheme, shape, transfer):
    def build():
        grid = mpm.Grid(cell_size=1.0, cells=(7, 6, 6))
        return grid, [_block(_hypo())], _config(scheme=scheme, shape_function=shape, **TRANSFERS[transfer])

    return build


def _faces():
    grid = mpm.Grid(cell_size=1.0, cells=(7, 6, 6), boundaries={
        "x-": "fixed", "y-": "roller", "y+": mpm.BoundaryCondition("roller", 0.0), "z-": "roller"})
    body = _block(_hypo(), lo=(0.0, 0.0, 0.0), hi=(4.0, 3.0, 3.0))
    return grid, [body], _config(scheme="USL", gravity=(0.0, -0.3, -0.5))


def _faces_quadratic():
    grid = mpm.Grid(cell_size=1.0, cells=(7, 6, 6), boundaries={"x-": "fixed", "y-": "roller", "z+": "fixed"})
    body = _block(_hypo(), lo=(0.0, 0.0, 2.0), hi=(4.0, 3.0, 6.0))
    return grid, [body], _config(scheme="MUSL", shape_function="quadratic", gravity=(0.1, -0.4, 0.0))


def _moving_faces():
    grid = mpm.Grid(cell_size=1.0, cells=(7, 6, 6), boundaries={
        "x-": mpm.BoundaryCondition("fixed", (0.0, 0.01, 0.0)), "x+": mpm.BoundaryCondition("roller", -0.02)})
    body = _block(_hypo(), lo=(0.0, 2.0, 2.0), hi=(7.0, 4.0, 4.0))
    return grid, [body], _config(scheme="USF")


def _periodic():
    grid = mpm.Grid(cell_size=1.0, cells=(6, 6, 5), boundaries={
        "x-": "periodic", "x+": "periodic", "z-": "periodic", "z+": "periodic", "y-": "fixed"})
    body = _block(_hypo(), lo=(0.0, 0.0, 0.0), hi=(6.0, 3.0, 5.0), shift=(0.3, 0.0, -0.2))
    return grid, [body], _config(scheme="USF", gravity=(0.0, -0.2, 0.0))


def _removal():
    grid = mpm.Grid(cell_size=1.0, cells=(7, 6, 6))
    body = _block(_hypo(), lo=(4.0, 2.0, 2.0), hi=(7.0, 4.0, 4.0), shift=(2.0, 0.0, 0.0))
    return grid, [body], _config(scheme="USL", out_of_grid="remove", dt=0.02)


def _adaptive():
    grid = mpm.Grid(cell_size=1.0, cells=(7, 6, 6))
    return grid, [_block(_hypo(), shift=(0.4, 0.1, 0.0))], _config(scheme="USL", adaptive_dt=True)


def _two_materials():
    grid = mpm.Grid(cell_size=1.0, cells=(8, 6, 6), boundaries={"x-": "fixed"})
    soft = _block(_hypo(), lo=(0.0, 1.0, 1.0), hi=(4.0, 4.0, 4.0))
    plastic = _block(J2Plasticity(E=120.0, nu=0.25, yield_stress=0.02, isotropic_hardening=5.0, kinematic_hardening=2.0),
                     lo=(4.0, 1.0, 1.0), hi=(7.0, 4.0, 4.0), density=2.0, shift=(0.3, -0.1, 0.05))
    return grid, [soft, plastic], _config(scheme="USAVG")


def _viscoelastic():
    grid = mpm.Grid(cell_size=1.0, cells=(7, 6, 6))
    body = _block(Viscoelastic(E=90.0, nu=0.3, weights=(0.3, 0.2), times=(0.5, 3.0), rate="jaumann"))
    return grid, [body], _config(scheme="MUSL", transfer="APIC")


def _particle_error():
    grid = mpm.Grid(cell_size=1.0, cells=(7, 6, 6))
    return grid, [_block(_hypo())], _config(scheme="USL", particle_error=True, out_of_grid="remove")


def _sorted():
    grid = mpm.Grid(cell_size=1.0, cells=(7, 6, 6), boundaries={"z-": "roller"})
    body = _block(_hypo(), lo=(2.0, 2.0, 0.0), hi=(5.0, 4.0, 3.0))
    return grid, [body], _config(scheme="USL", sort_interval=7, transfer="APIC")


def _unfused():
    grid = mpm.Grid(cell_size=1.0, cells=(7, 6, 6), boundaries={"x-": "fixed"})
    body = _block(_hypo(), lo=(0.0, 2.0, 2.0), hi=(4.0, 4.0, 4.0))
    return grid, [body], _config(scheme="USL", fuse=False, shape_function="quadratic")


def _float32_packed():
    grid = mpm.Grid(cell_size=1.0, cells=(7, 6, 6), boundaries={"y-": "fixed"})
    body = _block(_hypo(), lo=(2.0, 0.0, 2.0), hi=(5.0, 3.0, 4.0))
    return grid, [body], _config(scheme="USL", precision="float32", gravity=(0.0, -1.0, 0.0))


def _float32_no_ledger():
    grid = mpm.Grid(cell_size=1.0, cells=(7, 6, 6))
    return grid, [_block(_hypo())], _config(scheme="MUSL", precision="float32", energy=False)


def _float64_no_ledger():
    grid = mpm.Grid(cell_size=1.0, cells=(7, 6, 6), boundaries={"x+": "roller"})
    return grid, [_block(_hypo())], _config(scheme="USL", energy=False, shape_function="ugimp")


SCENES = {f"{s}-{sh}-{t}": _combination(s, sh, t) for s, sh, t in itertools.product(SCHEMES, SHAPES, TRANSFERS)}
SCENES.update({
    "faces-gravity": _faces,
    "faces-quadratic": _faces_quadratic,
    "moving-faces": _moving_faces,
    "periodic-gravity": _periodic,
    "removal": _removal,
    "adaptive-dt": _adaptive,
    "two-materials": _two_materials,
    "viscoelastic-apic": _viscoelastic,
    "particle-error": _particle_error,
    "sorted": _sorted,
    "unfused": _unfused,
    "float32-packed": _float32_packed,
    "float32-no-ledger": _float32_no_ledger,
    "float64-no-ledger": _float64_no_ledger,
})


def run_scene(name: str) -> dict[str, np.ndarray]:
    """Build scene ``name``, run it ``STEPS`` steps, and return what is compared."""
    grid, bodies, config = SCENES[name]()
    sim = mpm.Simulation(grid, bodies, config)
    sim.run(STEPS)
    out = {f"particles_{k}": v for k, v in sim.particles().items()}
    for i in range(len(bodies)):
        out[f"internal_{i}"] = sim.internal(i)
    out["time"] = np.float64(sim.time)
    out["dt"] = np.float64(sim.dt)
    out["removed"] = np.int64(sim.removed)
    if sim.ledger is not None:
        for k, v in sim.ledger.raw().items():
            out[f"ledger_{k}"] = v
        out["ledger_totals"] = sim.ledger_totals()
        if config.particle_error:
            out["particle_error"] = sim.particle_energy_error()
    return out


def additions_only(stored, new: dict[str, np.ndarray]) -> list[str]:
    """What of the ``stored`` outputs ``new`` changes (empty: ``new`` only adds outputs)."""
    changed = []
    for key in stored.files:
        want = stored[key]
        have = np.asarray(new.get(key)) if key in new else None
        if key == "ledger_totals" and have is not None and have.shape[0] >= want.shape[0]:
            have = have[: want.shape[0]]
        if have is None or want.shape != have.shape or want.dtype != have.dtype \
                or not np.array_equal(want, have, equal_nan=True):
            changed.append(key)
    return changed


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="write tests/golden/<scene>.npz")
    ap.add_argument("--add", action="store_true",
                    help="write only if the change adds outputs and alters none of the stored ones")
    ap.add_argument("scenes", nargs="*", help="scene names (default: all)")
    args = ap.parse_args()
    GOLDEN_DIR.mkdir(exist_ok=True)
    for name in args.scenes or SCENES:
        data = run_scene(name)
        if args.add:
            changed = additions_only(np.load(GOLDEN_DIR / f"{name}.npz"), data)
            if changed:
                raise SystemExit(f"{name}: not an addition, these stored outputs change: {changed}")
        if args.write or args.add:
            np.savez_compressed(GOLDEN_DIR / f"{name}.npz", **data)
        print(name, "particles", len(data["particles_x"]), "removed", int(data["removed"]))


if __name__ == "__main__":
    main()
