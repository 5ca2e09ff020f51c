"""Built-in constitutive models for warpmpm.

Each model uses only warpmpm's public material interface (:class:`warpmpm.Material`), exactly
as a user's own material would.
"""

from .hypoelastic import Hypoelastic

__all__ = ["Hypoelastic"]
