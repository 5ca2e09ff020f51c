"""Small helpers shared by the tests."""

import dataclasses

import numpy as np

import warpmpm as mpm
from warpmpm.analysis import mean_period

_PART_OF = {f.name: part for part, cls in (("physics", mpm.PhysicsConfig), ("run", mpm.RunConfig),
                                           ("perf", mpm.PerfConfig)) for f in dataclasses.fields(cls)}


def solver_config(base=None, **fields):
    """``base`` (a SolverConfig; None: the defaults) with some fields changed, each routed to its
    part (physics, run or perf; ``device`` stays on top), for tests that pass a mix of fields
    through ``**kwargs``. A name that is no field raises SolverConfig's own TypeError."""
    base = mpm.SolverConfig() if base is None else base
    groups, changes = {}, {}
    for name, value in fields.items():
        if name == "device":
            changes["device"] = value
        elif name in _PART_OF:
            groups.setdefault(_PART_OF[name], {})[name] = value
        else:  # not a field: the library's own TypeError (a removed name, a misspelling)
            mpm.SolverConfig(**{name: value})
            raise TypeError(f"solver_config: {name!r} is no field of PhysicsConfig, RunConfig or PerfConfig")
    for part, group in groups.items():
        changes[part] = dataclasses.replace(getattr(base, part), **group)
    return dataclasses.replace(base, **changes) if changes else base


def com_velocity(sim) -> tuple[np.ndarray, np.ndarray]:
    """(time, centre-of-mass x-velocity) per step from the ledger's momentum column."""
    t = sim.ledger.terms()
    mass = float(np.sum(sim.particles()["mass"], dtype=np.float64))
    return t["time"], t["momentum_x"] / mass


def com_period(sim) -> float:
    return mean_period(*com_velocity(sim))
