"""Point-to-line ICP for 2D scans: Gauss-Newton in SE(2) on ``sum w (n^T (R p + t - q))^2``.

Censi, *An ICP variant using a point-to-line metric*, ICRA 2008 (which solves it in closed form;
we take the lesson's Gauss-Newton step, section 4, so the Hessian is shared with diagnostics).
Normals come from the ordered-scan neighbours or a PCA of k neighbours (``preprocess``).
"""

from .point_to_normal import PointToNormal


def PointToLine() -> PointToNormal:
    """The point-to-line solver (2D)."""
    return PointToNormal("point_to_line")
