"""Ready-made scenes (the paper's problems, the stability hard cases), built from the public API.

Not part of the solver core: scenes use the built-in ``materials`` package exactly as a
user's script would, and the core never imports this package.
"""

from .hard_cases import (
    CollidingSpheresScene,
    SimpleShearScene,
    SpinningCubeScene,
    StackedBlocksScene,
    angular_momentum,
    colliding_spheres_scene,
    simple_shear_scene,
    spinning_cube_scene,
    stacked_blocks_scene,
)
from .paper import BarScene, SinglePointScene, bar_scene, single_point_scene

__all__ = [
    "BarScene",
    "CollidingSpheresScene",
    "SimpleShearScene",
    "SinglePointScene",
    "SpinningCubeScene",
    "StackedBlocksScene",
    "angular_momentum",
    "bar_scene",
    "colliding_spheres_scene",
    "simple_shear_scene",
    "single_point_scene",
    "spinning_cube_scene",
    "stacked_blocks_scene",
]
