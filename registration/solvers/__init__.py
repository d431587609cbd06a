"""Solve: one module per variant; ``SOLVERS`` maps a variant name to its solver factory."""

from .base import Pairs, Solver
from .gicp import GICP
from .point_to_line import PointToLine
from .point_to_plane import PointToPlane
from .point_to_point import PointToPoint, procrustes
from .prior import make_prior

SOLVERS = {
    "point_to_point": PointToPoint,
    "point_to_line": PointToLine,
    "point_to_plane": PointToPlane,
    "gicp": GICP,
}

__all__ = ["GICP", "Pairs", "PointToLine", "PointToPlane", "PointToPoint", "SOLVERS", "Solver",
           "make_prior", "procrustes"]
