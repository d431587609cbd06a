"""Point-to-plane ICP for 3D clouds: Gauss-Newton in SE(3) on ``sum w (n^T (R p + t - q))^2``.

Chen & Medioni 1992; Low, *Linear least-squares optimization for point-to-plane ICP*, TR04-004,
2004 (the same small-angle linearisation, lesson section 4).
"""

from .point_to_normal import PointToNormal


def PointToPlane() -> PointToNormal:
    """The point-to-plane solver (3D)."""
    return PointToNormal("point_to_plane")
