"""Small helpers shared by the tests."""

import numpy as np

from warpmpm.analysis import mean_period


def com_velocity(sim) -> tuple[np.ndarray, np.ndarray]:
    """(time, centre-of-mass x-velocity) per step from the ledger's momentum column."""
    t = sim.ledger.terms()
    mass = float(np.sum(sim.particles()["mass"], dtype=np.float64))
    return t["time"], t["momentum_x"] / mass


def com_period(sim) -> float:
    return mean_period(*com_velocity(sim))
