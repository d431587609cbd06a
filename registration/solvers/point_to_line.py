"""Point-to-line ICP for 2D scans: Gauss-Newton in SE(2) on ``sum w (n^T (R p + t - q))^2``.

Censi, *An ICP variant using a point-to-line metric*, ICRA 2008 (which solves it in closed form;
we take one Gauss-Newton step per association, so the Hessian is shared with the diagnostics).
Normals come from the ordered-scan neighbours or a PCA of k neighbours (``preprocess``).
"""

from . import VARIANTS, Variant
from .point_to_normal import PointToNormal


class PointToLine(PointToNormal):
    """The point-to-line solver (2D)."""

    name = "point_to_line"


VARIANTS.register(Variant(
    name="point_to_line",
    description="distance of each source point to the target's local line (2D scans)",
    solver=PointToLine,
    dims=(2,),
    # Cauchy with a MAD scale: the best of the kernels on the ACES relations (docs/measurements.md)
    defaults={"kernel": "cauchy"},
    reference="Censi, An ICP variant using a point-to-line metric, ICRA 2008",
    order=2,
))
