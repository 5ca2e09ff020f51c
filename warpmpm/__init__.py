"""warpmpm: an explicit 3D material point method for solid mechanics on NVIDIA Warp.

The same kernels run on Warp's ``cpu`` and ``cuda`` devices. A scene is a
:class:`Grid` (with boundary conditions), a list of :class:`Body` (shape + material +
density + initial velocity) and a :class:`SolverConfig` (scheme, time step, precision,
device, energy ledger); :class:`Simulation` compiles it and runs it.
"""

from .energy import EnergyLedger
from .geometry import Box, Cylinder, Points, Sphere
from .grid import BoundaryCondition, Grid
from .material import Material, MaterialKernel
from .particles import Body
from .precision import Precision, get_precision
from .scheduler import SCHEMES, Scheme, Stage, register_scheme
from .solver import PerformanceWarning, Simulation, SimulationError, SolverConfig, default_device

__version__ = "0.1.0"

__all__ = [
    "Body",
    "BoundaryCondition",
    "Box",
    "Cylinder",
    "EnergyLedger",
    "Grid",
    "Material",
    "MaterialKernel",
    "PerformanceWarning",
    "Points",
    "Precision",
    "SCHEMES",
    "Scheme",
    "Simulation",
    "SimulationError",
    "SolverConfig",
    "Sphere",
    "Stage",
    "default_device",
    "get_precision",
    "register_scheme",
]
