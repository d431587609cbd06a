"""The scene's scale: what a cloud's sampling says about its size (``profile``), and every distance
default derived from it (``distances``).

Each cloud of a registration is measured once during preparation (``measure``: point spacing,
extent, how spacing grows with range, noise, whether its frame's origin is a plausible sensor
origin, its ordering); the defaults of every length the registration uses -- the voxel pyramid,
the gates, the kernel-scale floor, the step tolerance, normal neighbourhoods, the verification's
resolution and free-space margin, whether free space applies at all -- are formulas of those
profiles in ``distances``, each with its reason. A value the user gives always wins.
"""

from .profile import SceneProfile, measure

__all__ = ["SceneProfile", "measure"]
