"""Small helpers shared by the tests."""

import dataclasses
import functools

import numpy as np
import warp as wp

import warpmpm as mpm
from materials import NeoHookean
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


@functools.cache
def _fixed_modulus(precision, params_type, value: float):
    """A ``wave_modulus`` hook that gives ``value`` (stress) whatever the state."""
    scalar = precision.scalar

    @wp.func
    def modulus(params: params_type, sigma: precision.mat33, q: wp.array2d(dtype=scalar), row: int):
        return scalar(value)

    return modulus


@dataclasses.dataclass(frozen=True)
class BadModulus(NeoHookean):
    """NeoHookean whose kernel's wave_modulus returns ``modulus`` instead of its own."""

    modulus: float = -1.0

    def kernel(self, precision):
        mk = super().kernel(precision)
        return dataclasses.replace(mk, wave_modulus=_fixed_modulus(precision, mk.params._cls, self.modulus))
