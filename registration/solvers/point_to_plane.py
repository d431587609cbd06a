"""Point-to-plane ICP for 3D clouds: Gauss-Newton in SE(3) on ``sum w (n^T (R p + t - q))^2``.

Chen & Medioni, *Object modelling by registration of multiple range images*, IVC 1992; Low,
*Linear least-squares optimization for point-to-plane ICP surface registration*, TR04-004, 2004
(the same small-angle linearisation).
"""

from . import VARIANTS, Variant
from .point_to_normal import PointToNormal


class PointToPlane(PointToNormal):
    """The point-to-plane solver (3D)."""

    name = "point_to_plane"


VARIANTS.register(Variant(
    name="point_to_plane",
    description="distance of each source point to the target's local plane (3D clouds)",
    solver=PointToPlane,
    dims=(3,),
    defaults={"kernel": "huber"},
    reference="Chen & Medioni, IVC 1992; Low, TR04-004, 2004",
    order=3,
))
