"""Initial perturbations after Pomerleau et al. (2013), "Comparing ICP variants on real-world data sets".

For each pair a study draws ``samples`` initial guesses at each of a few fixed *levels* (for example
easy / medium / hard). A level fixes the translation magnitude (m) and the rotation angle (deg) of
the perturbation; only the directions are random: the translation direction is uniform on the unit
circle (2D) or sphere (3D), the rotation is a random sign (2D) or a uniformly random axis (3D).

A perturbation ``D`` is applied on the right of the pair's nominal pose (the ground truth, or
odometry): ``init = T_nominal @ D``. With ``T_nominal`` the ground truth the initial error, measured
like every error of a study as ``T_ref^-1 @ T_init``, is exactly ``D``: its translation norm is the
level's translation and its rotation angle the level's rotation.

A level may instead draw its magnitudes (``spread: uniform``): the translation uniform over the
disc / ball of the level's radius and the rotation angle uniform up to the level's (180 deg in 3D:
uniform over SO(3)), about a random axis or the vertical (``axis: vertical``: yaw only, and the
translation horizontal). The global-alignment studies use it ("a random offset up to 2 m, any
heading"). With ``apply_to: source`` the perturbation moves the source cloud instead of the guess
(``x' = D^-1 x``, truth ``T D``, guess the nominal pose): a global method, which ignores the
guess, then sees a differently posed source in every sample.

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

from .. import lie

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
    spread : str
        ``fixed`` (the magnitudes above, Pomerleau et al.) or ``uniform`` (drawn up to them).
    axis : str
        ``any`` (a random rotation axis) or ``vertical`` (yaw about z, horizontal translation; 3D).
    apply_to : str
        ``guess`` (``init = T_nominal @ D``) or ``source`` (the source cloud is moved by ``D^-1``).
    samples : int or None
        Samples at this level (None: the study's); 1 for a level without perturbation.
    """

    name: str
    translation: float
    rotation_deg: float
    spread: str = "fixed"
    axis: str = "any"
    apply_to: str = "guess"
    samples: int | None = None

    def as_dict(self) -> dict:
        """The level as a run spec records it (the optional keys only when they differ from the
        defaults, so that older studies keep their run hashes)."""
        out: dict = {"name": self.name, "translation": self.translation, "rotation_deg": self.rotation_deg}
        for key, default in (("spread", "fixed"), ("axis", "any"), ("apply_to", "guess"), ("samples", None)):
            if getattr(self, key) != default:
                out[key] = getattr(self, key)
        return out


def parse_levels(spec: dict) -> list[Level]:
    """Levels from a study's ``levels`` mapping, ordered by increasing magnitude.

    Parameters
    ----------
    spec : dict
        ``{name: {translation: m, rotation_deg: deg[, spread, axis, apply_to]}, ...}``.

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
            lv = Level(str(name), float(v["translation"]), float(v["rotation_deg"]), str(v.get("spread", "fixed")),
                       str(v.get("axis", "any")), str(v.get("apply_to", "guess")),
                       None if v.get("samples") is None else int(v["samples"]))
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"level {name!r}: needs translation (m) and rotation_deg (deg)") from None
        if lv.translation < 0 or lv.rotation_deg < 0:
            raise ValueError(f"level {name!r}: magnitudes must be >= 0")
        if lv.spread not in ("fixed", "uniform") or lv.axis not in ("any", "vertical") or \
                lv.apply_to not in ("guess", "source"):
            raise ValueError(f"level {name!r}: spread fixed|uniform, axis any|vertical, apply_to guess|source")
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
    if level.spread == "uniform":
        return _uniform(dim, level, rng)
    theta = np.radians(level.rotation_deg)
    D = np.eye(dim + 1)
    if dim == 2:
        a = rng.uniform(-np.pi, np.pi)
        t = level.translation * np.array([np.cos(a), np.sin(a)])
        yaw = theta * (1.0 if rng.uniform() < 0.5 else -1.0)
        D[:2, :2] = lie.from_xytheta(0.0, 0.0, yaw)[:2, :2]
    elif dim == 3:
        u = rng.normal(size=3)
        if level.axis == "vertical":
            u[2] = 0.0
        t = level.translation * u / np.linalg.norm(u)
        w = np.array([0.0, 0.0, 1.0]) if level.axis == "vertical" else rng.normal(size=3)
        sign = 1.0 if level.axis == "any" or rng.uniform() < 0.5 else -1.0
        D[:3, :3] = Rotation.from_rotvec(sign * theta * w / np.linalg.norm(w)).as_matrix()
    else:
        raise ValueError(f"dimension must be 2 or 3, got {dim}")
    D[:dim, dim] = t
    return D


def _uniform(dim: int, level: Level, rng: np.random.Generator) -> np.ndarray:
    """Magnitudes drawn up to the level's: translation uniform over the disc / ball (horizontal disc
    for ``axis: vertical``), rotation angle uniform (uniform over SO(3) at 180 deg about any axis)."""
    if dim not in (2, 3):
        raise ValueError(f"dimension must be 2 or 3, got {dim}")
    D = np.eye(dim + 1)
    planar = dim == 2 or level.axis == "vertical"
    u = rng.normal(size=dim)
    if planar:
        u[2:] = 0.0
    radius = level.translation * rng.uniform() ** (1.0 / (2 if planar else 3))
    D[:dim, dim] = radius * u / np.linalg.norm(u)
    theta = np.radians(level.rotation_deg)
    if planar:
        yaw = rng.uniform(-theta, theta)
        D[:2, :2] = lie.from_xytheta(0.0, 0.0, yaw)[:2, :2]
    elif level.rotation_deg >= 180.0:
        D[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    else:
        w = rng.normal(size=3)
        # an angle density proportional to (1 - cos) is what SO(3)'s Haar measure gives up to theta;
        # a plain uniform angle is what "up to theta" reads as, and is used here
        D[:3, :3] = Rotation.from_rotvec(rng.uniform(0.0, theta) * w / np.linalg.norm(w)).as_matrix()
    return D
