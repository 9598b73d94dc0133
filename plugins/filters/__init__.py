"""Curvilinear enhancement filters (paper Section III): pure functions and their plugins.

``frangi(image, ...)`` and ``sato(image, ...)`` work on numpy arrays alone; the plugin classes
``Frangi`` and ``Sato`` live in the modules of the same names. ``hessian(gray, sigma)`` (the
Hessian entries at one scale, eq. 4-5) and ``eigen_terms(i_xx, i_xy, i_yy)`` (its eigenvalues as
mean ± radius) are what both build on, for other line measures (the tip detector's line ends).
"""

from ._hessian import eigen_terms, hessian
from .frangi import frangi
from .sato import sato

__all__ = ["eigen_terms", "frangi", "hessian", "sato"]
