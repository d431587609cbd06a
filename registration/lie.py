"""Rigid motions in SE(2) and SE(3) as homogeneous matrices.

Conventions used everywhere in the package
------------------------------------------
* A pose is a ``(d+1, d+1)`` homogeneous matrix ``T = [[R, t], [0, 1]]``.
* A twist ``xi`` lists the translation part first, then the rotation part:
  SE(2): ``(x, y, theta)``; SE(3): ``(x, y, z, rx, ry, rz)`` with ``(rx, ry, rz)`` a rotation vector
  in radians. Units: metres (or whatever the points are in) and radians.
* Increments are applied on the left, ``T <- exp(xi) @ T``: the increment is expressed in the frame
  that ``T`` maps into (the target frame, for ``T_target_source``).

Formulas: Barfoot, *State Estimation for Robotics* (2017), eqs. 7.85-7.95 for SE(3); the SE(2)
closed forms are the planar special case (Eade, *Lie Groups for 2D and 3D Transformations*, 2013).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = [
    "compose",
    "dof",
    "exp",
    "exp_se2",
    "exp_se3",
    "from_xytheta",
    "inverse",
    "log",
    "log_se2",
    "log_se3",
    "is_rigid",
    "pose_error",
    "rotation_angle",
    "skew",
    "transform_points",
]

_SMALL = 1e-10


def dof(dim: int) -> int:
    """Number of degrees of freedom of SE(dim): 3 for dim = 2, 6 for dim = 3."""
    if dim == 2:
        return 3
    if dim == 3:
        return 6
    raise ValueError(f"dimension must be 2 or 3, got {dim}")


def skew(w: np.ndarray) -> np.ndarray:
    """Return the ``(3, 3)`` cross-product matrix ``[w]x`` of a 3-vector, so ``[w]x @ v = w x v``."""
    wx, wy, wz = np.asarray(w, dtype=float)
    return np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])


def exp_se2(xi: np.ndarray | Sequence[float]) -> np.ndarray:
    """Exponential map of se(2).

    Parameters
    ----------
    xi : (3,) array or sequence of 3 floats
        Twist ``(x, y, theta)``; metres and radians.

    Returns
    -------
    (3, 3) array
        Homogeneous SE(2) matrix. ``t = V(theta) @ (x, y)`` with the left Jacobian ``V``.
    """
    x, y, th = xi.tolist() if isinstance(xi, np.ndarray) else (float(v) for v in xi)
    c, s = math.cos(th), math.sin(th)
    if abs(th) < _SMALL:
        a, b = 1.0 - th * th / 6.0, th / 2.0
    else:
        a, b = s / th, (1.0 - c) / th
    return np.array([[c, -s, a * x - b * y], [s, c, b * x + a * y], [0.0, 0.0, 1.0]])


def log_se2(T: np.ndarray) -> np.ndarray:
    """Logarithm of an SE(2) matrix: the twist ``(x, y, theta)`` with ``exp_se2(log_se2(T)) == T``."""
    T = np.asarray(T, dtype=float)
    th = float(np.arctan2(T[1, 0], T[0, 0]))
    if abs(th) < _SMALL:
        a, b = 1.0 - th * th / 6.0, th / 2.0
    else:
        a, b = np.sin(th) / th, (1.0 - np.cos(th)) / th
    # invert V = [[a, -b], [b, a]]
    det = a * a + b * b
    tx, ty = T[0, 2], T[1, 2]
    return np.array([(a * tx + b * ty) / det, (-b * tx + a * ty) / det, th])


def _so3_exp(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rodrigues' formula: rotation matrix and left Jacobian V of a rotation vector."""
    th = float(np.linalg.norm(w))
    K = skew(w)
    if th < 1e-8:
        R = np.eye(3) + K + 0.5 * K @ K
        V = np.eye(3) + 0.5 * K + K @ K / 6.0
        return R, V
    a = np.sin(th) / th
    b = (1.0 - np.cos(th)) / th**2
    c = (th - np.sin(th)) / th**3
    R = np.eye(3) + a * K + b * K @ K
    V = np.eye(3) + b * K + c * K @ K
    return R, V


def exp_se3(xi: np.ndarray) -> np.ndarray:
    """Exponential map of se(3).

    Parameters
    ----------
    xi : (6,) array
        Twist ``(x, y, z, rx, ry, rz)``: translational part (metres), rotation vector (radians).

    Returns
    -------
    (4, 4) array
        Homogeneous SE(3) matrix.
    """
    xi = np.asarray(xi, dtype=float)
    R, V = _so3_exp(xi[3:])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = V @ xi[:3]
    return T


def _so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of R. The angle comes from atan2 (accurate at 0 and at pi alike); near pi
    the axis is read from the symmetric part ``(R + R^T)/2 - cos(th) I = (1 - cos(th)) a a^T``
    and its sign from the antisymmetric part ``vee(R - R^T) = 2 sin(th) a``."""
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s2 = float(np.linalg.norm(v))  # 2 sin(th)
    c = (np.trace(R) - 1.0) / 2.0
    th = float(np.arctan2(s2 / 2.0, c))
    if th < 1e-8:
        return 0.5 * v  # first order: R ~ I + [w]x
    if c > -0.9:
        return th * v / s2
    B = 0.5 * (R + R.T) - c * np.eye(3)
    k = int(np.argmax(np.diag(B)))
    a = B[k] / np.linalg.norm(B[k])
    if a @ v < 0.0:
        a = -a
    return th * a


def log_se3(T: np.ndarray) -> np.ndarray:
    """Logarithm of an SE(3) matrix: the twist ``(x, y, z, rx, ry, rz)``."""
    T = np.asarray(T, dtype=float)
    w = _so3_log(T[:3, :3])
    _, V = _so3_exp(w)
    return np.concatenate([np.linalg.solve(V, T[:3, 3]), w])


def exp(xi: np.ndarray) -> np.ndarray:
    """Exponential map for SE(2) (3-vector twist) or SE(3) (6-vector twist)."""
    xi = np.asarray(xi, dtype=float).ravel()
    if xi.size == 3:
        return exp_se2(xi)
    if xi.size == 6:
        return exp_se3(xi)
    raise ValueError(f"a twist has 3 (SE(2)) or 6 (SE(3)) entries, got {xi.size}")


def log(T: np.ndarray) -> np.ndarray:
    """Logarithm map for a ``(3, 3)`` SE(2) or ``(4, 4)`` SE(3) matrix."""
    T = np.asarray(T, dtype=float)
    if T.shape == (3, 3):
        return log_se2(T)
    if T.shape == (4, 4):
        return log_se3(T)
    raise ValueError(f"a pose is a 3x3 or 4x4 matrix, got shape {T.shape}")


def compose(*Ts: np.ndarray) -> np.ndarray:
    """Compose poses left to right: ``compose(A, B, C) = A @ B @ C``."""
    out = np.asarray(Ts[0], dtype=float)
    for T in Ts[1:]:
        out = out @ np.asarray(T, dtype=float)
    return out


def inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform, using ``R^T`` rather than a general matrix inverse."""
    T = np.asarray(T, dtype=float)
    d = T.shape[0] - 1
    out = np.eye(d + 1)
    R = T[:d, :d]
    out[:d, :d] = R.T
    out[:d, d] = -R.T @ T[:d, d]
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply ``T`` ((d+1, d+1)) to points ((N, d)): returns ``points @ R.T + t``."""
    d = T.shape[0] - 1
    return points @ T[:d, :d].T + T[:d, d]


def from_xytheta(x: float, y: float, theta: float) -> np.ndarray:
    """SE(2) matrix of a planar pose ``(x, y, theta)`` (metres, radians), as odometry gives it."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def rotation_angle(T: np.ndarray) -> float:
    """Rotation angle of a pose in radians, in ``[0, pi]`` (the geodesic angle of R)."""
    T = np.asarray(T, dtype=float)
    if T.shape == (3, 3):
        return abs(float(np.arctan2(T[1, 0], T[0, 0])))
    R = T[:3, :3]
    # atan2 of (sin, cos) is accurate for tiny angles too, where arccos of the trace is not
    s = 0.5 * math.sqrt((R[2, 1] - R[1, 2]) ** 2 + (R[0, 2] - R[2, 0]) ** 2 + (R[1, 0] - R[0, 1]) ** 2)
    return math.atan2(s, (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) / 2.0)


def pose_error(T_est: np.ndarray, T_ref: np.ndarray) -> tuple[float, float]:
    """Translation norm (m) and rotation angle (deg) of ``T_ref^-1 @ T_est``."""
    E = inverse(T_ref) @ T_est
    d = E.shape[0] - 1
    return float(np.linalg.norm(E[:d, d])), float(np.degrees(rotation_angle(E)))


def is_rigid(T: np.ndarray, atol: float = 1e-6) -> bool:
    """True when ``T`` is a finite homogeneous rigid transform (orthonormal R with det +1)."""
    T = np.asarray(T, dtype=float)
    if T.ndim != 2 or T.shape[0] != T.shape[1] or T.shape[0] not in (3, 4):
        return False
    if not np.all(np.isfinite(T)):
        return False
    d = T.shape[0] - 1
    R = T[:d, :d]
    # plain arithmetic rather than np.allclose / np.linalg.det: this runs once per registration,
    # where their overhead is a noticeable share of a 2D scan match (docs/measurements.md)
    if float(np.abs(R.T @ R - np.eye(d)).max()) > atol:
        return False
    r = R.tolist()
    if d == 2:
        det = r[0][0] * r[1][1] - r[0][1] * r[1][0]
    else:
        det = (r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1]) - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
               + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]))
    bottom = np.abs(T[d]).tolist()
    return abs(det - 1.0) < atol and max(bottom[:-1], default=0.0) <= atol and abs(T[d, d] - 1.0) <= atol
