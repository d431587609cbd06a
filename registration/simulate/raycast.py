"""Closed-form ray casting against a union of analytic primitives, all rays at once.

A ``Scene`` holds arrays per primitive kind, all in one frame (the scene's, "world"; metres):

* solid boxes, axis-aligned or rotated (slab method: Kay & Kajiya, "Ray tracing complex scenes",
  SIGGRAPH 1986);
* solid ellipsoids (spheres: equal radii), a quadratic in the ellipsoid's unit-sphere coordinates;
* solid finite capped cylinders with an arbitrary axis (the interval inside the infinite cylinder,
  a quadratic, intersected with the slab between the two caps);
* "shells": a box seen from inside (a room: floor, ceiling and walls); a ray leaves it.

Every solid primitive meets a ray in an interval ``[t_in, t_out]``; a ray hits it at ``t_in`` when
``0 < t_in <= t_out``. A ray that starts inside a solid does not see that solid (the sensors are
placed outside them). A shell is a surface: the ray hits it at ``t_in`` from outside and at
``t_out`` from inside. The first hit on the union is the smallest such distance over all primitives.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field, fields

import numpy as np

from .. import lie

__all__ = ["Scene", "box", "cast", "cylinder", "ellipsoid", "overlap_ratio", "rotation", "shell", "sphere"]

_BLOCK = 1 << 20  # rays x primitives per block: bounds the (rays, primitives) temporaries (8 MB each)


def _rows(k: int) -> np.ndarray:
    return np.zeros((0, k))


def _rots() -> np.ndarray:
    return np.zeros((0, 3, 3))


@dataclass(frozen=True, eq=False)
class Scene:
    """A union of analytic primitives, in the scene's frame (metres).

    Attributes
    ----------
    box_centre, box_half : (B, 3) arrays
        Centres and half-edges of solid boxes (along the box's own axes).
    box_rot : (B, 3, 3) array
        Rotations box -> scene: the columns are the box's axes in the scene frame.
    ell_centre, ell_radii : (E, 3) arrays
        Centres and semi-axes of solid ellipsoids.
    ell_rot : (E, 3, 3) array
        Rotations ellipsoid -> scene (the columns are the semi-axes' directions).
    cyl_start, cyl_end : (C, 3) arrays
        Centres of the two caps of solid capped cylinders.
    cyl_radius : (C,) array
        Their radii.
    shell_centre, shell_half : (S, 3) arrays; shell_rot : (S, 3, 3) array
        Boxes seen as surfaces (a room's inside: floor, ceiling, walls).
    """

    box_centre: np.ndarray = field(default_factory=lambda: _rows(3))
    box_half: np.ndarray = field(default_factory=lambda: _rows(3))
    box_rot: np.ndarray = field(default_factory=_rots)
    ell_centre: np.ndarray = field(default_factory=lambda: _rows(3))
    ell_radii: np.ndarray = field(default_factory=lambda: _rows(3))
    ell_rot: np.ndarray = field(default_factory=_rots)
    cyl_start: np.ndarray = field(default_factory=lambda: _rows(3))
    cyl_end: np.ndarray = field(default_factory=lambda: _rows(3))
    cyl_radius: np.ndarray = field(default_factory=lambda: np.zeros(0))
    shell_centre: np.ndarray = field(default_factory=lambda: _rows(3))
    shell_half: np.ndarray = field(default_factory=lambda: _rows(3))
    shell_rot: np.ndarray = field(default_factory=_rots)

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, np.asarray(getattr(self, f.name), dtype=float))

    @staticmethod
    def union(scenes: Iterable[Scene]) -> Scene:
        """The union of several scenes (their primitives, in the same frame)."""
        scenes = list(scenes)
        return Scene(**{f.name: np.concatenate([getattr(s, f.name) for s in scenes], axis=0) if scenes
                        else getattr(Scene(), f.name) for f in fields(Scene)})

    def __add__(self, other: Scene) -> Scene:
        return Scene.union([self, other])

    @property
    def n_primitives(self) -> int:
        """Number of primitives of every kind, shells included."""
        return len(self.box_centre) + len(self.ell_centre) + len(self.cyl_start) + len(self.shell_centre)

    def transformed(self, T: np.ndarray, scale: float = 1.0) -> Scene:
        """The scene scaled by ``scale`` about its origin, then moved by the rigid ``T`` ((4, 4))."""
        R, t, s = np.asarray(T, float)[:3, :3], np.asarray(T, float)[:3, 3], float(scale)
        return Scene(
            box_centre=s * self.box_centre @ R.T + t, box_half=s * self.box_half, box_rot=R @ self.box_rot,
            ell_centre=s * self.ell_centre @ R.T + t, ell_radii=s * self.ell_radii, ell_rot=R @ self.ell_rot,
            cyl_start=s * self.cyl_start @ R.T + t, cyl_end=s * self.cyl_end @ R.T + t,
            cyl_radius=s * self.cyl_radius,
            shell_centre=s * self.shell_centre @ R.T + t, shell_half=s * self.shell_half,
            shell_rot=R @ self.shell_rot,
        )

    def parts(self) -> list[Scene]:
        """One single-primitive scene per primitive: boxes, ellipsoids, cylinders, shells, in that order."""
        groups = (("box_centre", "box_half", "box_rot"), ("ell_centre", "ell_radii", "ell_rot"),
                  ("cyl_start", "cyl_end", "cyl_radius"), ("shell_centre", "shell_half", "shell_rot"))
        return [Scene(**{name: getattr(self, name)[k:k + 1] for name in names})
                for names in groups for k in range(len(getattr(self, names[0])))]

    def solid_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds ``(lo, hi)``, each ``(P, 3)``, of the solid primitives (boxes,
        ellipsoids, cylinders, in that order; shells left out), in the scene frame (m)."""
        box_ext = np.einsum("bij,bj->bi", np.abs(self.box_rot), self.box_half)
        ell_ext = np.sqrt(np.einsum("bij,bj->bi", self.ell_rot**2, self.ell_radii**2))
        axis = self.cyl_end - self.cyl_start
        u = axis / np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-300)
        cyl_ext = self.cyl_radius[:, None] * np.sqrt(np.clip(1.0 - u**2, 0.0, 1.0))
        cyl_lo = np.minimum(self.cyl_start, self.cyl_end) - cyl_ext
        cyl_hi = np.maximum(self.cyl_start, self.cyl_end) + cyl_ext
        lo = np.concatenate([self.box_centre - box_ext, self.ell_centre - ell_ext, cyl_lo])
        hi = np.concatenate([self.box_centre + box_ext, self.ell_centre + ell_ext, cyl_hi])
        return lo, hi


# ----------------------------------------------------------------------------- building a scene
def rotation(yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` ((3, 3); radians)."""
    Rz = lie.exp(np.r_[0.0, 0.0, 0.0, 0.0, 0.0, yaw])[:3, :3]
    Ry = lie.exp(np.r_[0.0, 0.0, 0.0, 0.0, pitch, 0.0])[:3, :3]
    Rx = lie.exp(np.r_[0.0, 0.0, 0.0, roll, 0.0, 0.0])[:3, :3]
    return Rz @ Ry @ Rx


def _rot(R: np.ndarray | None) -> np.ndarray:
    return np.eye(3)[None] if R is None else np.asarray(R, float).reshape(1, 3, 3)


def box(centre, size, R: np.ndarray | None = None) -> Scene:
    """One solid box: ``centre`` (3,), full edge lengths ``size`` (3,) (m), rotation box -> scene ``R``."""
    return Scene(box_centre=np.reshape(centre, (1, 3)), box_half=np.reshape(size, (1, 3)) / 2.0, box_rot=_rot(R))


def ellipsoid(centre, radii, R: np.ndarray | None = None) -> Scene:
    """One solid ellipsoid: ``centre`` (3,), semi-axes ``radii`` (3,) (m), rotation ellipsoid -> scene ``R``."""
    return Scene(ell_centre=np.reshape(centre, (1, 3)), ell_radii=np.reshape(radii, (1, 3)), ell_rot=_rot(R))


def sphere(centre, radius: float) -> Scene:
    """One solid sphere (an ellipsoid with equal radii; m)."""
    return ellipsoid(centre, np.full(3, float(radius)))


def cylinder(start, end, radius: float) -> Scene:
    """One solid capped cylinder between the cap centres ``start`` and ``end`` (3,), of ``radius`` (m)."""
    return Scene(cyl_start=np.reshape(start, (1, 3)), cyl_end=np.reshape(end, (1, 3)),
                 cyl_radius=np.array([float(radius)]))


def shell(centre, size, R: np.ndarray | None = None) -> Scene:
    """A box seen from inside (a room's floor, ceiling and walls): ``centre``, full ``size`` (m), ``R``."""
    return Scene(shell_centre=np.reshape(centre, (1, 3)), shell_half=np.reshape(size, (1, 3)) / 2.0,
                 shell_rot=_rot(R))


# ----------------------------------------------------------------------------- intervals
# Each takes M (ray, primitive) pairs: ray origins and directions (M, 3) and the primitives'
# parameters gathered per pair, and returns the interval (t_in, t_out), each (M,), of the ray inside it.
def _slabs(o: np.ndarray, d: np.ndarray, centre: np.ndarray, half: np.ndarray, rot: np.ndarray):
    """Oriented boxes, by the slab method."""
    ob = np.einsum("mji,mj->mi", rot, o - centre)  # the ray in the box's frame: R^T (o - c), R^T d
    db = np.einsum("mji,mj->mi", rot, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / db
        t1 = (-half - ob) * inv
        t2 = (half - ob) * inv
    # a ray parallel to a slab gives +-inf (inside / outside the slab) or NaN (on its plane): fmax and
    # fmin skip NaN, so a ray in the plane of a face counts as inside that slab
    return np.fmax.reduce(np.fmin(t1, t2), axis=1), np.fmin.reduce(np.fmax(t1, t2), axis=1)


def _ellipsoids(o: np.ndarray, d: np.ndarray, centre: np.ndarray, radii: np.ndarray, rot: np.ndarray):
    """Ellipsoids: the roots of ``|o_u + t d_u|^2 = 1`` in the unit-sphere coordinates ``R^T (x - c) / r``."""
    ou = np.einsum("mji,mj->mi", rot, o - centre) / radii
    du = np.einsum("mji,mj->mi", rot, d) / radii
    a = np.einsum("mi,mi->m", du, du)
    b = np.einsum("mi,mi->m", ou, du)
    c = np.einsum("mi,mi->m", ou, ou) - 1.0
    disc = b * b - a * c
    s = np.sqrt(np.maximum(disc, 0.0))
    miss = disc < 0
    return np.where(miss, np.inf, (-b - s) / a), np.where(miss, -np.inf, (-b + s) / a)


def _cylinders(o: np.ndarray, d: np.ndarray, start: np.ndarray, end: np.ndarray, radius: np.ndarray):
    """Capped cylinders: inside the infinite cylinder (a quadratic) and between the caps' planes."""
    axis = end - start
    length = np.linalg.norm(axis, axis=1)
    u = axis / np.maximum(length, 1e-300)[:, None]
    w = o - start
    wa = np.einsum("mi,mi->m", w, u)  # along the axis
    da = np.einsum("mi,mi->m", d, u)
    wp = w - wa[:, None] * u  # across it
    dp = d - da[:, None] * u
    a = np.einsum("mi,mi->m", dp, dp)
    b = np.einsum("mi,mi->m", wp, dp)
    c = np.einsum("mi,mi->m", wp, wp) - radius**2
    disc = b * b - a * c
    s = np.sqrt(np.maximum(disc, 0.0))
    along = a > 0  # else the ray is parallel to the axis: inside the infinite cylinder for ever, or never
    with np.errstate(divide="ignore", invalid="ignore"):
        side_in = np.where(along, (-b - s) / a, np.where(c <= 0, -np.inf, np.inf))
        side_out = np.where(along, (-b + s) / a, np.where(c <= 0, np.inf, -np.inf))
        t0, t1 = -wa / da, (length - wa) / da
    side_in[disc < 0], side_out[disc < 0] = np.inf, -np.inf
    across = da == 0  # parallel to the caps: between them for ever, or never
    between = (wa >= 0) & (wa <= length)
    cap_in = np.where(across, np.where(between, -np.inf, np.inf), np.fmin(t0, t1))
    cap_out = np.where(across, np.where(between, np.inf, -np.inf), np.fmax(t0, t1))
    return np.maximum(side_in, cap_in), np.minimum(side_out, cap_out)


def _solids(scene: Scene):
    """Per solid kind: its interval function, parameters (each (P, ...)) and bounding spheres."""
    box_r = np.linalg.norm(scene.box_half, axis=1)
    ell_r = scene.ell_radii.max(axis=1, initial=0.0)
    cyl_c = (scene.cyl_start + scene.cyl_end) / 2.0
    cyl_r = np.hypot(np.linalg.norm(scene.cyl_end - scene.cyl_start, axis=1) / 2.0, scene.cyl_radius)
    return (
        (_slabs, (scene.box_centre, scene.box_half, scene.box_rot), scene.box_centre, box_r),
        (_ellipsoids, (scene.ell_centre, scene.ell_radii, scene.ell_rot), scene.ell_centre, ell_r),
        (_cylinders, (scene.cyl_start, scene.cyl_end, scene.cyl_radius), cyl_c, cyl_r),
    )


def _candidates(o: np.ndarray, d: np.ndarray, centre: np.ndarray, radius: np.ndarray, one_origin: bool):
    """(ray, primitive) index pairs whose ray meets the primitive's bounding sphere ahead of its origin."""
    if one_origin:  # (N, P) from one matrix product
        w = centre - o[0]
        proj = d @ w.T
        dist2 = np.einsum("pi,pi->p", w, w)[None] - proj**2
    else:
        w = centre[None] - o[:, None]
        proj = np.einsum("npi,ni->np", w, d)
        dist2 = np.einsum("npi,npi->np", w, w) - proj**2
    return np.nonzero((dist2 <= radius[None] ** 2) & (proj >= -radius[None]))


def _cast_block(o: np.ndarray, d: np.ndarray, scene: Scene, one_origin: bool) -> np.ndarray:
    t = np.full(len(d), np.inf)
    for interval, params, centre, radius in _solids(scene):
        if len(centre) == 0:
            continue
        ray, prim = _candidates(o, d, centre, radius, one_origin)
        t_in, t_out = interval(o[ray], d[ray], *(p[prim] for p in params))
        hit = (t_in > 0) & (t_in <= t_out)
        np.minimum.at(t, ray[hit], t_in[hit])
    for k in range(len(scene.shell_centre)):  # a surface: entered from outside, left from inside
        sel = np.full(len(d), k)
        t_in, t_out = _slabs(o, d, scene.shell_centre[sel], scene.shell_half[sel], scene.shell_rot[sel])
        meets = t_in <= t_out
        t = np.minimum(t, np.where(meets & (t_in > 0), t_in, np.where(meets & (t_out > 0), t_out, np.inf)))
    return t


def cast(origins: np.ndarray, directions: np.ndarray, scene: Scene, max_range: float = np.inf) -> np.ndarray:
    """Distance along each ray to its first hit on the scene, in closed form for all rays at once.

    Each ray is tested against the primitives whose bounding sphere it meets, the rest skipped.

    Parameters
    ----------
    origins : (3,) or (N, 3) array
        Ray origins in the scene frame (m): one for all rays, or one per ray.
    directions : (N, 3) array
        Ray directions in the scene frame (normalised here: any non-zero length).
    scene : Scene
        The primitives.
    max_range : float
        Hits farther than this (m) are no hit.

    Returns
    -------
    (N,) array
        Distance (m) from the origin to the first hit along the unit direction; ``inf`` for none.
    """
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    origins = np.asarray(origins, dtype=float)
    one_origin = origins.ndim == 1
    o = np.broadcast_to(origins, d.shape)
    t = np.empty(len(d))
    step = max(256, _BLOCK // max(scene.n_primitives, 1))
    for k in range(0, len(d), step):
        t[k:k + step] = _cast_block(o[k:k + step], d[k:k + step], scene, one_origin)
    t[t > max_range] = np.inf
    return t


def overlap_ratio(source_in_target: np.ndarray, target: np.ndarray, radius: float) -> float:
    """Share of source points with a target point within ``radius`` (m), both in the target frame.

    Parameters
    ----------
    source_in_target : (N, 3) array
        Source points mapped into the target frame by the true ``T_target_source``.
    target : (M, 3) array
        Target points.
    radius : float
        Distance (m) within which a source point counts as seen by the target.

    Returns
    -------
    float
        In [0, 1]; 0 for an empty source or target.
    """
    from scipy.spatial import cKDTree

    if len(source_in_target) == 0 or len(target) == 0:
        return 0.0
    dist, _ = cKDTree(target).query(source_in_target, k=1, distance_upper_bound=float(radius))
    return float(np.mean(np.isfinite(dist)))
