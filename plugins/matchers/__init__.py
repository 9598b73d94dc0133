"""Stereo matchers (paper Section IV-C, Fig. 7): pure functions and their plugins.

``match_row_equal(left, right, keypoints=60)`` is the paper's matcher (key points paired with
the right sample on the same rectified row); ``match_interpolated(left, right)`` the sub-pixel,
order-keeping one. Both take the two rectified centrelines (tip to end) as numpy arrays; the
plugin classes ``RowEqual`` ("row-equal") and ``Interpolated`` ("interpolated") live in the
modules of those names.
"""

from .interpolated import MatchedPoints, match_interpolated
from .row_equal import match_row_equal

__all__ = ["MatchedPoints", "match_interpolated", "match_row_equal"]
