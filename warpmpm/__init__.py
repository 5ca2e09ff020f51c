"""warpmpm: an explicit 3D material point method for solid mechanics on NVIDIA Warp.

The same kernels run on Warp's ``cpu`` and ``cuda`` devices. A scene is a
:class:`Grid` (with boundary conditions), a list of :class:`Body` (shape + material +
density + initial velocity) and a :class:`SolverConfig` (physics, run control and
performance settings); :class:`Simulation` compiles it into a :class:`Model` (static), a
:class:`State` (what steps advance) and a plan of launches, and runs it.
"""

from .damping import KineticDamping, LocalDamping, SettleReport
from .energy import EnergyLedger
from .geometry import Box, Cylinder, Points, Sphere
from .grid import BoundaryCondition, Grid
from .loads import BodyForce, PointLoad, Pressure, TimeFunction, Traction
from .material import Material, MaterialKernel
from .particles import Body
from .precision import Precision, get_precision
from .scheduler import SCHEMES, Scheme, Stage, register_scheme
from .boundaries import GridBoundary
from .contact import Contact, ContactLaw, FrictionWall
from .config import PerfConfig, PhysicsConfig, RunConfig, SolverConfig
from .decomposition import Decomposition
from .model import Model, default_device
from .simulation import AccuracyWarning, PerformanceWarning, Simulation, SimulationError, StabilityWarning
from .state import State

__version__ = "0.1.0"

__all__ = [
    "Body",
    "BodyForce",
    "BoundaryCondition",
    "Box",
    "Contact",
    "ContactLaw",
    "Cylinder",
    "Decomposition",
    "EnergyLedger",
    "FrictionWall",
    "Grid",
    "GridBoundary",
    "KineticDamping",
    "LocalDamping",
    "Material",
    "Model",
    "MaterialKernel",
    "PerfConfig",
    "PerformanceWarning",
    "PhysicsConfig",
    "PointLoad",
    "Points",
    "Pressure",
    "Precision",
    "SCHEMES",
    "SettleReport",
    "Scheme",
    "Simulation",
    "SimulationError",
    "SolverConfig",
    "Sphere",
    "StabilityWarning",
    "AccuracyWarning",
    "Stage",
    "default_device",
    "get_precision",
    "register_scheme",
    "RunConfig",
    "State",
    "TimeFunction",
    "Traction",
]
