"""Ready-made scenes (the paper's problems), built from the public API.

Not part of the solver core: scenes use the built-in ``materials`` package exactly as a
user's script would, and the core never imports this package.
"""

from .paper import BarScene, SinglePointScene, bar_scene, single_point_scene

__all__ = ["BarScene", "SinglePointScene", "bar_scene", "single_point_scene"]
