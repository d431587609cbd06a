"""Object-scale range scans: a random object on a turntable, scanned from several views.

Like the Stanford bunny scans (Turk & Levoy, "Zippered polygon meshes from range images",
SIGGRAPH 1994): a laser range scanner looks at an object standing on a turntable; each scan is
returned in a frame that turns with the table. Here the object is a union of 4-10 analytic
primitives (``object_scene``: a body, a head, ears, legs, handles, a tail, a fin), 0.10-0.30 m
across, centred near the origin of its frame (the *object frame*: z up, the turntable's axis), with
no table or ground. ``scan_object`` ray-casts a perspective scanner (``raycast.cast``);
``object_pair`` returns two views with their exact relative pose and overlap.

Frames
------
object
    The scene's frame (m): origin near the object's centre, z the turntable's (vertical) axis.
scan
    The object frame rotated by the turntable angle (the view's azimuth) about z: the frame turns
    with the table, its origin stays at the object's centre (not at the scanner). In it the scanner
    always stands at azimuth 0: at ``distance * (cos e, 0, sin e)``. ``T_object_scan = Rz(azimuth)``
    maps scan-frame points into the object frame, so the truth of a pair is
    ``T_target_source = inv(T_object_target) @ T_object_source``.
"""

from __future__ import annotations

import numpy as np

from .. import lie
from .raycast import Scene, box, cast, cylinder, ellipsoid, overlap_ratio, rotation, sphere

__all__ = ["DEFAULT_VIEWS", "object_pair", "object_scene", "object_views", "scan_object", "scan_overlap", "view_angle",
           "view_label", "view_pairs", "view_seed"]

_SIZE = (0.10, 0.30)  # largest extent of an object (m)


def _on_ellipsoid(centre: np.ndarray, radii: np.ndarray, R: np.ndarray, direction) -> np.ndarray:
    """The point of an ellipsoid's surface in the direction ``direction`` of its own frame."""
    u = np.asarray(direction, float)
    u = u / np.linalg.norm(u)
    return centre + R @ (radii * u)


def _body(rng: np.random.Generator) -> tuple[Scene, np.ndarray, np.ndarray, np.ndarray]:
    """The body (an ellipsoid, a box or an upright cylinder) and its ellipsoid approximation."""
    radii = np.array([rng.uniform(0.35, 0.5), rng.uniform(0.22, 0.35), rng.uniform(0.2, 0.32)])
    R = rotation(rng.uniform(-np.pi, np.pi), rng.uniform(-0.3, 0.3), rng.uniform(-0.15, 0.15))
    centre = np.zeros(3)
    kind = rng.choice(["ellipsoid", "box", "cylinder"], p=[0.5, 0.2, 0.3])
    if kind == "ellipsoid":
        shape = ellipsoid(centre, radii, R)
    elif kind == "box":
        shape = box(centre, 1.6 * radii, R)
    else:  # upright along the body's own z, radius the mean of the other two semi-axes
        shape = cylinder(centre - R[:, 2] * radii[2], centre + R[:, 2] * radii[2], radii[:2].mean())
    return shape, centre, radii, R


def _protrusion(rng: np.random.Generator, kind: str, body: tuple, head: tuple) -> Scene:
    """One ear, leg, handle, tail, fin or nose, attached to the body or the head."""
    bc, br, bR = body
    hc, hr, hR = head
    if kind == "ear":  # an elongated ellipsoid standing on the head, tilted outwards
        side = rng.choice([-1.0, 1.0])
        base = _on_ellipsoid(hc, hr, hR, [rng.uniform(-0.3, 0.3), side * rng.uniform(0.3, 0.7), 1.0])
        length = rng.uniform(0.12, 0.22)
        R = hR @ rotation(rng.uniform(-0.5, 0.5), 0.0, side * rng.uniform(0.1, 0.5))
        return ellipsoid(base + R[:, 2] * 0.7 * length, [rng.uniform(0.03, 0.05), rng.uniform(0.05, 0.08), length], R)
    if kind == "leg":  # a cylinder down from the body's underside
        top = _on_ellipsoid(bc, 0.6 * br, bR, [rng.choice([-1, 1]) * rng.uniform(0.4, 0.9),
                                               rng.choice([-1, 1]) * rng.uniform(0.3, 0.9), -1.0])
        foot = top + np.array([rng.uniform(-0.06, 0.06), rng.uniform(-0.06, 0.06), -rng.uniform(0.25, 0.4)])
        return cylinder(top, foot, rng.uniform(0.035, 0.06))
    if kind == "handle":  # a cylinder sticking out of the body's side, roughly horizontal
        a = rng.uniform(-np.pi, np.pi)
        start = _on_ellipsoid(bc, 0.5 * br, bR, [np.cos(a), np.sin(a), rng.uniform(-0.4, 0.4)])
        direction = np.array([np.cos(a), np.sin(a), rng.uniform(-0.3, 0.6)])
        end = start + direction / np.linalg.norm(direction) * (rng.uniform(0.25, 0.45) + br.max() * 0.5)
        return cylinder(start, end, rng.uniform(0.03, 0.06))
    if kind == "tail":  # a ball at the back of the body
        return sphere(_on_ellipsoid(bc, br, bR, [-1.0, rng.uniform(-0.4, 0.4), rng.uniform(-0.2, 0.6)]),
                      rng.uniform(0.06, 0.11))
    if kind == "fin":  # a thin box on the body's top, yawed
        top = _on_ellipsoid(bc, br, bR, [rng.uniform(-0.5, 0.3), rng.uniform(-0.3, 0.3), 1.0])
        R = bR @ rotation(rng.uniform(-0.6, 0.6), rng.uniform(-0.3, 0.3), 0.0)
        return box(top, [rng.uniform(0.2, 0.35), rng.uniform(0.025, 0.04), rng.uniform(0.12, 0.22)], R)
    # nose: a small ball at the front of the head
    return sphere(_on_ellipsoid(hc, hr, hR, [1.0, rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.2)]),
                  rng.uniform(0.04, 0.07))


def object_scene(seed: int = 0) -> Scene:
    """A random, clearly asymmetric object: a union of 4-10 primitives, 0.10-0.30 m across.

    A body (ellipsoid, box or upright cylinder, yawed and slightly tilted), a head (a sphere or an
    ellipsoid on the body's front top, off its middle), then 2-8 protrusions drawn from ears (on
    the head), legs, handles, a tail, a fin and a nose, at random places and angles; no table or
    ground plane. The object is built at unit scale, then scaled so that its largest axis-aligned
    extent is log-uniform in 0.10-0.30 m and moved so that its bounding box is centred on the origin.

    Parameters
    ----------
    seed : int
        Random seed: the object is a function of it alone.

    Returns
    -------
    Scene
        In the object frame (m; z up, the turntable's axis through the origin).
    """
    rng = np.random.default_rng(seed)
    body, bc, br, bR = _body(rng)
    hr = np.full(3, rng.uniform(0.13, 0.22)) * (1.0 if rng.random() < 0.5 else np.array([1.2, 0.9, 1.0]))
    hc = _on_ellipsoid(bc, br, bR, [rng.uniform(0.6, 1.0), rng.uniform(-0.45, 0.45), rng.uniform(0.5, 1.0)])
    hR = bR @ rotation(rng.uniform(-0.8, 0.8), rng.uniform(-0.3, 0.3), 0.0)
    parts = [body, ellipsoid(hc, hr, hR)]
    kinds = rng.choice(["ear", "leg", "handle", "tail", "fin", "nose"], size=int(rng.integers(2, 9)),
                       p=[0.25, 0.3, 0.15, 0.1, 0.1, 0.1])
    parts += [_protrusion(rng, str(k), (bc, br, bR), (hc, hr, hR)) for k in kinds]
    scene = Scene.union(parts)
    lo, hi = scene.solid_bounds()
    lo, hi = lo.min(axis=0), hi.max(axis=0)
    scale = np.exp(rng.uniform(*np.log(_SIZE))) / float((hi - lo).max())
    T = np.eye(4)
    T[:3, 3] = -scale * (lo + hi) / 2.0
    return scene.transformed(T, scale)


def _rot_z(deg: float) -> np.ndarray:
    return rotation(np.radians(deg))


def _camera(eye: np.ndarray) -> np.ndarray:
    """Rows: the image's right and up axes and the optical axis (towards the origin) of a scanner at ``eye``."""
    f = -eye / np.linalg.norm(eye)
    right = np.cross(f, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-9:  # looking straight down or up: the image's right along the object's -y
        right = np.array([0.0, -1.0, 0.0]) * np.sign(f[2])
    right /= np.linalg.norm(right)
    return np.array([right, np.cross(right, f), f])


def _image_box(lo: np.ndarray, hi: np.ndarray, eye: np.ndarray, axes: np.ndarray, pitch: float):
    """Grid indices ``(iu0, iu1, iv0, iv1)`` (inclusive) covering the image of the box ``[lo, hi]``."""
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    q = (corners - eye) @ axes.T
    if np.any(q[:, 2] <= 0.0):
        raise ValueError("the scanner is inside the object's bounding box: increase the distance")
    u, v = q[:, 0] / q[:, 2] / pitch, q[:, 1] / q[:, 2] / pitch
    return int(np.floor(u.min())), int(np.ceil(u.max())), int(np.floor(v.min())), int(np.ceil(v.max()))


def _grid_cast(scene: Scene, eye: np.ndarray, pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions and hit distances of a perspective grid of angular step ``pitch`` (rad) over
    the object's image (the rays that miss are left out). Each primitive is cast only with the
    rays of the image of its bounding box: exact, and cheaper than every ray against every primitive."""
    axes = _camera(eye)
    lo, hi = scene.solid_bounds()
    u0, u1, v0, v1 = _image_box(lo.min(axis=0), hi.max(axis=0), eye, axes, pitch)
    U, V = np.meshgrid(np.arange(u0, u1 + 1) * pitch, np.arange(v0, v1 + 1) * pitch, indexing="ij")
    d = axes[2] + U[..., None] * axes[0] + V[..., None] * axes[1]
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    t = np.full(U.shape, np.inf)
    for part, plo, phi in zip(scene.parts(), lo, hi, strict=True):
        a0, a1, b0, b1 = _image_box(plo, phi, eye, axes, pitch)
        win = (slice(a0 - u0, a1 - u0 + 1), slice(b0 - v0, b1 - v0 + 1))
        t[win] = np.minimum(t[win], cast(eye, d[win].reshape(-1, 3), part).reshape(t[win].shape))
    hit = np.isfinite(t)
    return d[hit], t[hit]


def _scan(scene: Scene, azimuth_deg: float, elevation_deg: float, distance: float, spacing: float,
          noise: float, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One scan: noisy and noise-free points in the scan frame, and ``T_object_scan``."""
    if not (distance > 0 and spacing > 0 and noise >= 0):
        raise ValueError(f"distance and spacing must be > 0, noise >= 0 (got {distance}, {spacing}, {noise})")
    Rz = _rot_z(azimuth_deg)
    e = np.radians(elevation_deg)
    eye = Rz @ (distance * np.array([np.cos(e), 0.0, np.sin(e)]))
    d, t = _grid_cast(scene, eye, spacing / distance)
    r = t + np.random.default_rng(seed).normal(0.0, noise, len(t))
    # object -> scan: x_scan = Rz^T x_obj, i.e. rows @ Rz
    clean = (eye + t[:, None] * d) @ Rz
    noisy = (eye + r[:, None] * d) @ Rz
    T = np.eye(4)
    T[:3, :3] = Rz
    return noisy, clean, T


def scan_object(scene: Scene, azimuth_deg: float, elevation_deg: float = 0.0, distance: float = 0.6,
                spacing: float = 0.0005, noise: float = 0.0001, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """One range scan of an object from a view on a circle around its vertical axis.

    The scanner stands at ``distance`` from the object frame's origin, at azimuth ``azimuth_deg``
    about z and elevation ``elevation_deg`` above the xy plane, looking at the origin. It is a
    perspective scanner: its rays form a square grid on its image plane with an angular step of
    ``spacing / distance`` rad, so that the points are about ``spacing`` apart on the object
    (closer on its near side, farther on its far side and on oblique faces), over the image of the
    object's bounding box. The noise is Gaussian along each ray.

    Parameters
    ----------
    scene : Scene
        The object, in the object frame (``object_scene``).
    azimuth_deg, elevation_deg : float
        The view (degrees): the turntable angle and the scanner's elevation.
    distance : float
        Scanner to object centre (m).
    spacing : float
        Point spacing on the object at ``distance`` (m).
    noise : float
        Standard deviation of the range noise along each ray (m).
    seed : int
        Seed of the noise.

    Returns
    -------
    points : (N, 3) array
        The returns, in the scan frame (m): the object frame turned by the azimuth about z, origin
        at the object's centre (module docstring, "Frames").
    T_object_scan : (4, 4) array
        Maps scan-frame points into the object frame (``Rz(azimuth)``).
    """
    noisy, _, T = _scan(scene, azimuth_deg, elevation_deg, distance, spacing, noise, seed)
    return noisy, T


def view_seed(seed: int, view) -> int:
    """The noise seed of one view ``(azimuth_deg, elevation_deg)`` of object ``seed``: every pair that
    uses a view sees the same scan of it."""
    az, el = (float(v) for v in view)
    codes = [int(seed) & 0xFFFFFFFF, int(round(az * 1000.0)) % 360000, int(round((el + 90.0) * 1000.0)) % 360000]
    return int(np.random.SeedSequence(codes).generate_state(1)[0])


def object_views(seed: int, views, distance: float = 0.6, spacing: float = 0.0005,
                 noise: float = 0.0001) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Scans of ``object_scene(seed)`` from each view, each seeded by ``view_seed(seed, view)``.

    Parameters
    ----------
    seed : int
        The object's seed.
    views : sequence of (float, float)
        ``(azimuth_deg, elevation_deg)`` of each scan.
    distance, spacing, noise : float
        As in ``scan_object`` (m).

    Returns
    -------
    list of (points, clean, T_object_scan)
        Per view: the noisy points and the same points without noise, both in the scan frame (m),
        and the scan's pose in the object frame.
    """
    scene = object_scene(seed)
    return [_scan(scene, float(v[0]), float(v[1]), distance, spacing, noise, view_seed(seed, v)) for v in views]


def scan_overlap(source_clean: np.ndarray, target_clean: np.ndarray, T_target_source: np.ndarray,
                 spacing: float) -> float:
    """Share of the source's noise-free points that, mapped by ``T_target_source``, have a noise-free
    target point within 3 x ``spacing`` (m)."""
    T = np.asarray(T_target_source, float)
    return overlap_ratio(source_clean @ T[:3, :3].T + T[:3, 3], target_clean, 3.0 * spacing)


def object_pair(seed: int, view_source, view_target,
                **scan_kw) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Two scans of ``object_scene(seed)`` from two views, their exact relative pose and overlap.

    Parameters
    ----------
    seed : int
        The object's seed; the noise of each view is seeded by ``view_seed(seed, view)`` (so the
        same view twice gives the same scan twice).
    view_source, view_target : (float, float)
        ``(azimuth_deg, elevation_deg)`` of the two scans.
    **scan_kw
        ``distance``, ``spacing``, ``noise`` of ``scan_object``.

    Returns
    -------
    source, target : (N, 3), (M, 3) arrays
        The scans, each in its own scan frame (m).
    T_target_source : (4, 4) array
        Exact: ``inv(T_object_target) @ T_object_source`` (a rotation about z by the azimuths' difference).
    overlap : float
        ``scan_overlap``: the share of the source's noise-free points that, mapped by the truth,
        have a noise-free target point within 3 x ``spacing``.
    """
    if "seed" in scan_kw:
        raise TypeError("object_pair seeds each view's noise itself (view_seed): no seed keyword")
    (src, src_clean, T_os), (tgt, tgt_clean, T_ot) = object_views(seed, [view_source, view_target], **scan_kw)
    T = lie.inverse(T_ot) @ T_os
    return src, tgt, T, scan_overlap(src_clean, tgt_clean, T, scan_kw.get("spacing", 0.0005))


# ----------------------------------------------------------------------------- views of a study
DEFAULT_VIEWS = tuple((float(a), 0.0) for a in range(0, 360, 45)) + ((0.0, 40.0), (180.0, 40.0))
"""Eight views 45 deg apart at elevation 0 and two at +40 deg (azimuths 0 and 180)."""


def view_label(view) -> str:
    """``a045e00``: the azimuth in [0, 360) on three digits and the elevation (degrees; one decimal
    when they are not whole)."""
    az, el = float(view[0]) % 360.0, float(view[1])
    a = f"{int(az):03d}" if az.is_integer() else f"{az:05.1f}"
    e = f"{int(el):02d}" if el.is_integer() else f"{el:04.1f}"
    return f"a{a}e{e}"


def view_angle(a, b) -> float:
    """Angle (degrees) between the directions of two views ``(azimuth_deg, elevation_deg)`` from the centre."""
    def unit(v):
        az, el = np.radians(float(v[0])), np.radians(float(v[1]))
        return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])

    return float(np.degrees(np.arccos(np.clip(unit(a) @ unit(b), -1.0, 1.0))))


def view_pairs(views, pairs: str = "neighbours", max_view_angle: float = 60.0) -> list[tuple[int, int]]:
    """Ordered ``(source, target)`` index pairs of ``views``: ``"all"`` of them, or ``"neighbours"``:
    each view with every other within ``max_view_angle`` degrees (``view_angle``), both directions."""
    if pairs not in ("neighbours", "all"):
        raise ValueError(f"pairs must be 'neighbours' or 'all', not {pairs!r}")
    n = len(views)
    return [(i, j) for i in range(n) for j in range(n)
            if i != j and (pairs == "all" or view_angle(views[i], views[j]) <= max_view_angle + 1e-9)]
