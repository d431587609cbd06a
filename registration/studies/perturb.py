"""Initial perturbations after Pomerleau et al. (2013), "Comparing ICP variants on real-world data sets".

For each pair a study draws ``samples`` initial guesses at each of a few fixed *levels* (for example
easy / medium / hard). A level fixes the translation magnitude (m) and the rotation angle (deg) of
the perturbation; only the directions are random: the translation direction is uniform on the unit
circle (2D) or sphere (3D), the rotation is a random sign (2D) or a uniformly random axis (3D).

A perturbation ``D`` is applied on the right of the pair's nominal pose (the ground truth, or
odometry): ``init = T_nominal @ D``. With ``T_nominal`` the ground truth the initial error, measured
like every error of a study as ``T_ref^-1 @ T_init``, is exactly ``D``: its translation norm is the
level's translation and its rotation angle the level's rotation.

Every random draw comes from a generator seeded by ``run_seed``: a hash of the study's seed and the
names that identify the draw (dataset, pair, level, sample), never of the method, so every method
of a study starts from the same initial guesses, in any process and in any order.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["Level", "parse_levels", "perturbation", "run_seed"]


@dataclass(frozen=True)
class Level:
    """One perturbation level.

    Attributes
    ----------
    name : str
        The level's name in the tables (``easy``, ``medium``, ``hard``, ...).
    translation : float
        Norm of the translation of every perturbation at this level (m).
    rotation_deg : float
        Rotation angle of every perturbation at this level (degrees).
    """

    name: str
    translation: float
    rotation_deg: float


def parse_levels(spec: dict) -> list[Level]:
    """Levels from a study's ``levels`` mapping, ordered by increasing magnitude.

    Parameters
    ----------
    spec : dict
        ``{name: {translation: m, rotation_deg: deg}, ...}``.

    Returns
    -------
    list of Level
        Sorted by (translation, rotation).

    Raises
    ------
    ValueError
        When a level lacks a magnitude or has a negative one.
    """
    out = []
    for name, v in spec.items():
        try:
            lv = Level(str(name), float(v["translation"]), float(v["rotation_deg"]))
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"level {name!r}: needs translation (m) and rotation_deg (deg)") from None
        if lv.translation < 0 or lv.rotation_deg < 0:
            raise ValueError(f"level {name!r}: magnitudes must be >= 0")
        out.append(lv)
    return sorted(out, key=lambda lv: (lv.translation, lv.rotation_deg, lv.name))


def run_seed(seed: int, *parts) -> int:
    """A 63-bit seed from the study seed and identifying names (stable across processes and runs).

    Python's ``hash`` is salted per process, so a cryptographic hash of the JSON of the parts is
    used instead.
    """
    text = json.dumps([int(seed), *[str(p) for p in parts]])
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") >> 1


def perturbation(dim: int, level: Level, seed: int) -> np.ndarray:
    """A rigid perturbation of exactly the level's magnitudes, in random directions.

    Parameters
    ----------
    dim : int
        2 or 3.
    level : Level
        Translation norm and rotation angle.
    seed : int
        Seed of the generator (see ``run_seed``).

    Returns
    -------
    (dim+1, dim+1) array
        ``D = [[R, t], [0, 1]]`` with ``||t|| = level.translation`` and ``angle(R) = level.rotation_deg``.
    """
    rng = np.random.default_rng(seed)
    theta = np.radians(level.rotation_deg)
    D = np.eye(dim + 1)
    if dim == 2:
        a = rng.uniform(-np.pi, np.pi)
        t = level.translation * np.array([np.cos(a), np.sin(a)])
        yaw = theta * (1.0 if rng.uniform() < 0.5 else -1.0)
        c, s = np.cos(yaw), np.sin(yaw)
        D[:2, :2] = [[c, -s], [s, c]]
    elif dim == 3:
        u = rng.normal(size=3)
        t = level.translation * u / np.linalg.norm(u)
        w = rng.normal(size=3)
        D[:3, :3] = Rotation.from_rotvec(theta * w / np.linalg.norm(w)).as_matrix()
    else:
        raise ValueError(f"dimension must be 2 or 3, got {dim}")
    D[:dim, dim] = t
    return D
