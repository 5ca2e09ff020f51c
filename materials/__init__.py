"""Built-in constitutive models for warpmpm.

Each model uses only warpmpm's public material interface (:class:`warpmpm.Material`), exactly
as a user's own material would:

* :class:`Hypoelastic` — linear isotropic (E, ν), optional Jaumann objective rate;
* :class:`J2Plasticity` — von Mises elastic-plastic, linear isotropic + kinematic hardening,
  radial return, consistent tangent, dissipation σ_y Δᾱ;
* :class:`Viscoelastic` — generalized Maxwell (Prony series, any number of terms) on the
  deviatoric part, elastic bulk, exact exponential integrator, viscous dissipation.

:mod:`materials.driver` drives any material at a single point (closed-form stress paths,
finite-difference checks of L).
"""

from .hypoelastic import Hypoelastic
from .j2 import J2_SLOTS, J2Plasticity
from .viscoelastic import Viscoelastic

__all__ = ["Hypoelastic", "J2Plasticity", "J2_SLOTS", "Viscoelastic"]
