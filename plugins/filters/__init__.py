"""Curvilinear enhancement filters (paper Section III): pure functions and their plugins.

``frangi(image, ...)`` and ``sato(image, ...)`` work on numpy arrays alone; the plugin classes
``Frangi`` and ``Sato`` live in the modules of the same names.
"""

from .frangi import frangi
from .sato import sato

__all__ = ["frangi", "sato"]
