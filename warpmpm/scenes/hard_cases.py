"""Hard cases for the solver's stability as ready-made 3D scenes.

* :func:`spinning_cube_scene` — large rotation: a free elastic cube given the rigid-rotation
  velocity v = ω e_z × (x − c); with an objective (Jaumann) stress rate a rigid rotation
  leaves the stress invariants unchanged, without one the stress is not rotated with the
  material.
* :func:`simple_shear_scene` — large rotation under imposed motion: a layer, periodic along
  the shear, sheared between a fixed floor and a moving lid (Dienes' simple shear, 1979). The
  spin W = γ̇/2 turns the stress with the material under the Jaumann rate (σ_xy = μ sin γ,
  σ_xx = −σ_yy = μ(1 − cos γ), bounded); without an objective rate σ_xy = μγ grows without
  bound and no normal stress appears. The lid's work is booked in the ledger, so the rates'
  different stored energies show there.
* :func:`colliding_spheres_scene` — impact: two elastic spheres meeting head-on along x, the
  3D version of the colliding disks of Sulsky, Zhou & Schreyer (1995) (E = 1000, ν = 0.3,
  ρ = 1000, radius 0.2, speed 0.1 each, Δx = 0.05). MPM's single velocity field gives
  contact without a contact algorithm; the spheres rebound elastically.
* :func:`stacked_blocks_scene` — stiffness contrast: two blocks, one ``contrast`` times
  stiffer than the other, stacked on a fixed floor under gravity.

Units are consistent but arbitrary. Each scene builder returns the grid, the bodies and a
:class:`~warpmpm.config.PhysicsConfig` (the solver's default Δt, ``cfl`` × Δx / (c_max + |v|_max),
from the largest wave speed) plus the figures a study compares against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from materials import Hypoelastic

from ..geometry import Box, Sphere
from ..grid import BoundaryCondition, Grid
from ..particles import Body
from ..config import PhysicsConfig, RunConfig
from ..solver import SolverConfig

__all__ = [
    "SpinningCubeScene",
    "SimpleShearScene",
    "CollidingSpheresScene",
    "StackedBlocksScene",
    "spinning_cube_scene",
    "simple_shear_scene",
    "colliding_spheres_scene",
    "stacked_blocks_scene",
    "angular_momentum",
]


def angular_momentum(particles: dict, centre) -> np.ndarray:
    """Total angular momentum Σ m_p (x_p − c) × v_p about ``centre`` (mass·length²/time), shape (3,)."""
    r = particles["x"].astype(np.float64) - np.asarray(centre, float)
    m = particles["mass"].astype(np.float64)
    return np.sum(m[:, None] * np.cross(r, particles["v"].astype(np.float64)), axis=0)


@dataclass(frozen=True)
class SpinningCubeScene:
    grid: Grid
    bodies: list
    config: SolverConfig
    centre: np.ndarray  # spin axis passes through it, along z (length)
    omega: float  # angular velocity (1/time)
    side: float  # cube edge (length)
    turn: float  # time of one full turn, 2π/ω (time)

    def steps_for(self, turns: float, dt: float) -> int:
        """Steps of size ``dt`` in ``turns`` full turns."""
        return int(round(turns * self.turn / dt))


def spinning_cube_scene(rate: str = "jaumann", scheme: str = "MUSL", cells: int = 4, ppc: int = 2,
                        side: float = 1.0, omega: float = 2 * math.pi, E: float = 1.0e4, nu: float = 0.3,
                        density: float = 1.0, cfl: float = 0.5, precision: str = "float64",
                        device: str | None = None, energy: bool = True, check_interval: int = 100) -> SpinningCubeScene:
    """A free elastic cube of edge ``side`` (``cells`` cells along each edge) spinning about
    the vertical axis through its centre at ``omega``, stress-free at the start.

    The grid leaves room for the corners' circle (radius side/√2) plus 30 % and one cell,
    and for two cells above and below; no face carries a boundary condition.
    ``rate`` is the :class:`~materials.Hypoelastic` stress rate (``"jaumann"`` or ``"none"``).
    """
    if int(cells) != cells or cells < 1:
        raise ValueError(f"cells (cells along each cube edge) must be an integer >= 1, got {cells!r}")
    if not (math.isfinite(omega) and omega > 0):
        raise ValueError(f"omega (angular velocity) must be > 0, got {omega!r}")
    if not (math.isfinite(side) and side > 0):
        raise ValueError(f"side (cube edge) must be > 0, got {side!r}")
    dx = side / cells
    half = math.ceil(1.3 * side / math.sqrt(2) / dx) + 1  # cells from the axis to the x/y faces
    nz = int(cells) + 4
    grid = Grid(cell_size=dx, cells=(2 * half, 2 * half, nz))
    centre = np.array([half * dx, half * dx, 0.5 * nz * dx])

    def velocity(x):
        r = x - centre
        return np.c_[-omega * r[:, 1], omega * r[:, 0], np.zeros(len(x))]

    body = Body(Box(tuple(centre - side / 2), tuple(centre + side / 2)), Hypoelastic(E=E, nu=nu, rate=rate),
                density=density, ppc=ppc, velocity=velocity, name="cube")
    config = SolverConfig(physics=PhysicsConfig(scheme=scheme, cfl=cfl, precision=precision),
                          run=RunConfig(energy=energy, check_interval=check_interval),
                          device=device)
    return SpinningCubeScene(grid, [body], config, centre, float(omega), float(side), 2 * math.pi / omega)


@dataclass(frozen=True)
class SimpleShearScene:
    grid: Grid
    bodies: list
    config: SolverConfig
    height: float  # layer height H between floor and lid (length)
    length: float  # period of the layer along the shear direction x (length)
    lid_speed: float  # lid velocity V along x (length/time); shear rate γ̇ = V/H
    shear_modulus: float  # μ (stress)

    @property
    def shear_rate(self) -> float:
        """γ̇ = V/H (1/time)."""
        return self.lid_speed / self.height

    @property
    def volume(self) -> float:
        """Volume of the layer (length³)."""
        return self.length * self.height * self.grid.cell_size

    def steps_for(self, gamma: float, dt: float) -> int:
        """Steps of size ``dt`` until the shear reaches ``gamma``."""
        return int(round(gamma / self.shear_rate / dt))

    @staticmethod
    def closed_form(gamma: float, rate: str, mu: float) -> np.ndarray:
        """Stress (3, 3) of the isotropic hypoelastic material in homogeneous simple shear γ
        (x along the lid, y across): Jaumann (Dienes 1979) σ_xy = μ sin γ, σ_xx = −σ_yy =
        μ(1 − cos γ), bounded (|σ| = 2μ|sin(γ/2)| ≤ 2μ); no objective rate σ_xy = μγ, no normal
        stress, growing without bound. The stored energy per volume ∫σ_xy dγ is μ(1 − cos γ)
        and μγ²/2."""
        s = np.zeros((3, 3))
        if rate == "jaumann":
            s[0, 1] = s[1, 0] = mu * math.sin(gamma)
            s[0, 0], s[1, 1] = mu * (1 - math.cos(gamma)), -mu * (1 - math.cos(gamma))
        elif rate == "none":
            s[0, 1] = s[1, 0] = mu * gamma
        else:
            raise ValueError(f"rate must be 'jaumann' or 'none', got {rate!r}")
        return s

    @staticmethod
    def stored_energy(gamma: float, rate: str, mu: float) -> float:
        """Closed-form stored energy per volume, μ(1 − cos γ) (Jaumann) or μγ²/2 (none) (stress)."""
        if rate == "jaumann":
            return mu * (1 - math.cos(gamma))
        if rate == "none":
            return mu * gamma * gamma / 2
        raise ValueError(f"rate must be 'jaumann' or 'none', got {rate!r}")


def simple_shear_scene(rate: str = "jaumann", scheme: str = "MUSL", cells: int = 4, ppc: int = 2,
                       height: float = 1.0, aspect: float = 1.0, E: float = 1.0, nu: float = 0.3,
                       density: float = 1.0, lid_speed: float = 0.05, cfl: float = 0.5, precision: str = "float64",
                       device: str | None = None, energy: bool = True, check_interval: int = 100) -> SimpleShearScene:
    """An elastic layer ``height`` high (y) between a fixed floor (face y−) and a lid (face y+)
    moving at ``lid_speed`` along x: simple shear at γ̇ = V/H imposed through the grid's faces.
    The layer is periodic along x (period ``aspect`` × ``height``; faces x± periodic) and one
    cell deep with roller faces along z (plane strain), so the shear is homogeneous: every
    particle sees the same deformation. The particles start with the steady profile
    v_x = V y/H, so the shear starts without a transient; V is a small fraction of the
    shear-wave speed (0.08 by default), so the shear is nearly quasi-static. Linear hat
    functions (moving faces and periodic faces need them).
    ``rate`` is the :class:`~materials.Hypoelastic` stress rate (``"jaumann"`` or ``"none"``).
    """
    if int(cells) != cells or cells < 1:
        raise ValueError(f"cells (cells across the layer height) must be an integer >= 1, got {cells!r}")
    for name, value in (("height", height), ("aspect", aspect), ("lid_speed", lid_speed)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be > 0, got {value!r}")
    n_long = aspect * cells
    if abs(n_long - round(n_long)) > 1e-9:
        raise ValueError(f"aspect × cells = {n_long:g} must be a whole number of cells along x")
    dx = height / cells
    length = aspect * height
    bcs = {"x-": "periodic", "x+": "periodic", "y-": "fixed", "y+": BoundaryCondition("fixed", (lid_speed, 0.0, 0.0)),
           "z-": "roller", "z+": "roller"}
    grid = Grid(cell_size=dx, cells=(int(round(n_long)), int(cells), 1), boundaries=bcs)
    material = Hypoelastic(E=E, nu=nu, rate=rate)

    def velocity(x):
        return np.c_[lid_speed * x[:, 1] / height, np.zeros(len(x)), np.zeros(len(x))]

    body = Body(Box((0.0, 0.0, 0.0), (length, height, dx)), material, density=density, ppc=ppc,
                velocity=velocity, name="layer")
    config = SolverConfig(physics=PhysicsConfig(scheme=scheme, cfl=cfl, precision=precision),
                          run=RunConfig(energy=energy, check_interval=check_interval),
                          device=device)
    return SimpleShearScene(grid, [body], config, float(height), float(length), float(lid_speed),
                            E / (2 * (1 + nu)))


@dataclass(frozen=True)
class CollidingSpheresScene:
    grid: Grid
    bodies: list
    config: SolverConfig
    radius: float  # sphere radius (length)
    velocities: tuple[float, float]  # initial x-velocities of the left and right sphere (length/time)
    gap: float  # distance between the surfaces at the start (length)
    wave_speed: float  # P-wave speed of the spheres (length/time)

    @property
    def contact_time(self) -> float:
        """When the surfaces would touch moving at their initial speeds (time)."""
        closing = self.velocities[0] - self.velocities[1]
        return self.gap / closing if closing > 0 else math.inf


def colliding_spheres_scene(scheme: str = "USF", cell_size: float = 0.05, ppc: int = 2, radius: float = 0.2,
                            gap: float = 0.1, v_left: float = 0.1, v_right: float = -0.1, E: float = 1000.0,
                            nu: float = 0.3, density: float = 1000.0, cfl: float = 0.5, precision: str = "float64",
                            device: str | None = None, energy: bool = True,
                            check_interval: int = 100) -> CollidingSpheresScene:
    """Two equal elastic spheres on the x axis, ``gap`` apart, moving at ``v_left`` and
    ``v_right``. Defaults: Sulsky et al.'s disks in 3D. The grid is free on every face and
    leaves two radii of room beyond each sphere along x and one cell around them across."""
    if not (math.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be > 0, got {radius!r}")
    if not (math.isfinite(gap) and gap >= 0):
        raise ValueError(f"gap must be >= 0, got {gap!r}")
    cross = math.ceil(2 * radius / cell_size) + 2  # cells across (y, z)
    along = math.ceil((8 * radius + gap) / cell_size)  # cells along x
    grid = Grid(cell_size=cell_size, cells=(along, cross, cross))
    yc = zc = 0.5 * cross * cell_size
    xm = 0.5 * along * cell_size
    centres = [(xm - gap / 2 - radius, yc, zc), (xm + gap / 2 + radius, yc, zc)]
    mat = Hypoelastic(E=E, nu=nu)
    bodies = [Body(Sphere(c, radius), mat, density, ppc=ppc, velocity=(v, 0.0, 0.0), name=name)
              for c, v, name in zip(centres, (v_left, v_right), ("left", "right"))]
    config = SolverConfig(physics=PhysicsConfig(scheme=scheme, cfl=cfl, precision=precision),
                          run=RunConfig(energy=energy, check_interval=check_interval),
                          device=device)
    return CollidingSpheresScene(grid, bodies, config, float(radius), (float(v_left), float(v_right)), float(gap),
                                 mat.wave_speed(density))


@dataclass(frozen=True)
class StackedBlocksScene:
    grid: Grid
    bodies: list  # [lower block, upper block]
    config: SolverConfig
    E_lower: float  # moduli (stress)
    E_upper: float
    density: float  # mass density of both blocks (mass/length³)
    height: float  # height of each block (length)
    gravity: float  # magnitude of the downward acceleration (length/time²)
    wave_speeds: tuple[float, float]  # P-wave speeds of the lower and upper block (length/time)

    @property
    def slow_period(self) -> float:
        """Period 4h/c₀ of the fundamental axial mode of the softer block on a rigid base, with
        the bar-wave speed c₀ = √(E/ρ) since its sides are free (time): the slowest time scale
        of the stack (measured for contrast 1000: 1.9 % longer)."""
        return 4 * self.height / math.sqrt(min(self.E_lower, self.E_upper) / self.density)

    def static_mean_stress(self) -> tuple[float, float]:
        """Volume-mean vertical stress σ_zz of the lower and upper block in static
        equilibrium (stress): −ρg(h/2 + h) and −ρgh/2 (each block carries half its own
        weight and all the weight above, on average over its height)."""
        w = self.density * self.gravity * self.height
        return -1.5 * w, -0.5 * w


def stacked_blocks_scene(soft_on_top: bool = True, contrast: float = 1000.0, E_stiff: float = 1.0e6,
                         nu: float = 0.3, density: float = 1.0, gravity: float = 10.0, width: float = 0.5,
                         height: float = 0.5, cell_size: float = 0.125, ppc: int = 2, scheme: str = "USF",
                         cfl: float = 0.5, precision: str = "float64", device: str | None = None,
                         energy: bool = True, check_interval: int = 100) -> StackedBlocksScene:
    """Two blocks ``width`` × ``width`` × ``height``, one on the other, the lower one resting
    on a fixed floor (face z−, all velocity components zero); the other faces are free. The
    stiff block has modulus ``E_stiff``, the soft one ``E_stiff / contrast``. Both start at
    rest and stress-free, with gravity switched on at t = 0 (so they oscillate about the
    static state)."""
    if not (math.isfinite(contrast) and contrast >= 1):
        raise ValueError(f"contrast (ratio of the moduli) must be >= 1, got {contrast!r}")
    E_soft = E_stiff / contrast
    E_lower, E_upper = (E_stiff, E_soft) if soft_on_top else (E_soft, E_stiff)
    margin = 2 * cell_size
    nx = int(round((width + 2 * margin) / cell_size))
    nz = int(round((2 * height + margin) / cell_size)) + 1
    grid = Grid(cell_size=cell_size, cells=(nx, nx, nz), boundaries={"z-": "fixed"})
    lo = (margin, margin)
    hi = (margin + width, margin + width)
    lower_mat, upper_mat = Hypoelastic(E=E_lower, nu=nu), Hypoelastic(E=E_upper, nu=nu)
    bodies = [
        Body(Box((*lo, 0.0), (*hi, height)), lower_mat, density, ppc=ppc, name="lower"),
        Body(Box((*lo, height), (*hi, 2 * height)), upper_mat, density, ppc=ppc, name="upper"),
    ]
    config = SolverConfig(physics=PhysicsConfig(scheme=scheme, cfl=cfl, precision=precision,
                                                gravity=(0.0, 0.0, -gravity)),
                          run=RunConfig(energy=energy, check_interval=check_interval),
                          device=device)
    return StackedBlocksScene(grid, bodies, config, E_lower, E_upper, density, height, gravity,
                              (lower_mat.wave_speed(density), upper_mat.wave_speed(density)))
