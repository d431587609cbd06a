"""Global alignment: init="global" and search windows, the hypotheses, ambiguity, bad input, the CLI.

The estimators themselves have their unit tests (``test_clique.py``, ``test_correlative.py``); here
the pipeline: hypotheses -> our refinement -> verification -> the verified best, and its report.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import room_scan
from scipy.spatial.transform import Rotation

import registration as reg
from registration import lie
from registration.globalreg.base import GLOBAL_METHODS, SearchWindow
from registration.io import load_cloud
from registration.studies.datasets import bunny_conf_poses
from registration.types import RegistrationError

DATA = Path(reg.__file__).resolve().parent / "resources" / "data"
INTEL = Path(__file__).resolve().parent / "data" / "intel" / "intel_4970_5000.clf"

# object scale: the refinement's lengths scaled with the scene (as in the studies)
BUNNY = dict(voxel_size=[0.01, 0.005, 0.002], max_correspondence_distance=0.01, kernel="huber",
             kernel_scale_min=0.0002, max_iterations=100, verify={"sensor_origin": "none"})


@pytest.fixture(scope="module")
def bunny():
    d = DATA / "bunny-scans"
    poses = bunny_conf_poses(d / "bun.conf")
    clouds = {n: load_cloud(d / f"{n}.ply.xz").points for n in ("bun000", "bun045", "bun090")}
    return clouds, poses


def _rotated(points: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The points turned by a random rotation R (about the origin) and R's 4x4 matrix."""
    R = np.eye(4)
    R[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    return points @ R[:3, :3].T, R


# ----------------------------------------------------------------------------- 3D, real data
@pytest.mark.slow
@pytest.mark.parametrize("method", ["tls", "ransac"])
@pytest.mark.parametrize("pair", [("bun045", "bun000"), ("bun090", "bun045"), ("bun000", "bun045"),
                                  ("bun045", "bun090")])
def test_bunny_neighbours_from_any_rotation(bunny, method, pair):
    """Every bundled bunny neighbour pair, source turned by a random rotation: within 2 mm / 1 deg, verified."""
    clouds, poses = bunny
    s, t = pair
    T_truth = lie.inverse(poses[t]) @ poses[s]
    src, R = _rotated(clouds[s], seed=hash(pair) % 1000 + 1)
    res = reg.align(src, clouds[t], init="global", global_alignment={"method": method}, **BUNNY)
    dt, dr = lie.pose_error(res.T_target_source, T_truth @ lie.inverse(R))
    assert dt < 0.002 and dr < 1.0, (dt, dr)
    assert res.ok, res.quality.reasons
    g = res.global_alignment
    assert g is not None and g.method == method and g.chosen >= 0 and g.time_s > 0
    assert not g.ambiguous
    assert np.allclose(g.T_initial, g.candidates[g.chosen].T_hypothesis)


def test_bunny_beyond_the_basin_and_the_report(bunny):
    """bun045 -> bun000 with the source turned a further 90 deg about the vertical (135 deg apart):
    ICP alone fails, the global step does not."""
    clouds, poses = bunny
    R = lie.exp(np.array([0, 0, 0, 0, np.pi / 2, 0]))
    src = lie.transform_points(R, clouds["bun045"])
    T_truth = lie.inverse(poses["bun000"]) @ poses["bun045"] @ lie.inverse(R)
    local = reg.align(src, clouds["bun000"], **BUNNY)
    assert lie.pose_error(local.T_target_source, T_truth)[1] > 5.0
    res = reg.align(src, clouds["bun000"], init="global", **BUNNY)
    dt, dr = lie.pose_error(res.T_target_source, T_truth)
    assert dt < 0.002 and dr < 1.0 and res.ok
    d = res.to_dict()["global_alignment"]
    json.dumps(d)  # JSON-ready
    assert d["method"] == "tls" and d["window"] == "the whole space" and len(d["candidates"]) >= 1
    assert {"feature_voxel", "matches", "noise_bound"} <= set(d["details"])


def test_global_align_returns_ranked_hypotheses(bunny):
    clouds, poses = bunny
    g = reg.global_align(clouds["bun045"], clouds["bun000"], method="tls")
    assert g.method == "tls" and len(g.hypotheses) >= 1
    scores = [h.score for h in g.hypotheses]
    assert scores == sorted(scores, reverse=True)
    T_truth = lie.inverse(poses["bun000"]) @ poses["bun045"]
    dt, dr = lie.pose_error(g.best.T, T_truth)
    assert dt < 0.01 and dr < 5.0  # before refinement: within ICP's basin


def test_3d_window_drops_hypotheses_outside_it(bunny):
    """A window that excludes the true pose: the hypotheses near the truth are dropped, and with
    none left the result fails and says so."""
    clouds, poses = bunny
    T_truth = lie.inverse(poses["bun000"]) @ poses["bun045"]
    # a guess 90 deg away from the truth, and a window of ±10 deg about it
    guess = T_truth @ lie.exp(np.array([0, 0, 0, 0, np.pi / 2, 0]))
    g = reg.global_align(clouds["bun045"], clouds["bun000"], init=guess, search=(0.05, 10.0))
    assert all(SearchWindow.make(3, guess, (0.05, 10.0)).contains(h.T) for h in g.hypotheses)
    assert all(lie.pose_error(h.T, T_truth)[1] > 60 for h in g.hypotheses)
    res = reg.align(clouds["bun045"], clouds["bun000"], init=guess, search=(0.05, 10.0), **BUNNY)
    assert not res.ok
    if not g.hypotheses:
        assert any("found no hypothesis" in r for r in res.quality.reasons)


@pytest.mark.slow
def test_lidar_pair_from_any_yaw_and_4m():
    """The LiDAR pair, source turned about the vertical and moved 4 m: within 0.1 m / 1 deg."""
    d = DATA / "lidar-pair"
    src, tgt = load_cloud(d / "source.ply").points, load_cloud(d / "target.ply").points
    T_truth = np.loadtxt(d / "T_target_source.txt")
    for yaw, seed in ((np.radians(100.0), 0), (np.radians(-160.0), 1)):
        D = lie.exp(np.array([4.0 * np.cos(seed), 4.0 * np.sin(seed), 0.0, 0.0, 0.0, yaw]))
        moved = lie.transform_points(lie.inverse(D), src[np.any(src != 0, axis=1)])
        res = reg.align(moved, tgt, init="global", config="point_to_plane", verify={"sensor_origin": "none"})
        dt, dr = lie.pose_error(res.T_target_source, T_truth @ D)
        assert dt < 0.1 and dr < 1.0, (yaw, dt, dr)
        assert res.ok, res.quality.reasons


@pytest.mark.skipif(GLOBAL_METHODS.get("kiss_matcher").missing() is not None, reason="kiss-matcher not installed")
def test_kiss_matcher_agrees_with_ours(bunny):
    """Cross-check: KISS-Matcher's pose, refined by our ICP, is ours to within the refinement's accuracy."""
    clouds, _ = bunny
    ours = reg.align(clouds["bun045"], clouds["bun000"], init="global", **BUNNY)
    theirs = reg.align(clouds["bun045"], clouds["bun000"], init="global",
                       global_alignment={"method": "kiss_matcher"}, **BUNNY)
    dt, dr = lie.pose_error(ours.T_target_source, theirs.T_target_source)
    assert dt < 0.001 and dr < 0.2


# ----------------------------------------------------------------------------- 2D
def test_2d_room_from_any_heading_within_the_window():
    """An asymmetric room, the guess 1.5 m and 150 deg off: the window search finds it, verified."""
    T_s = lie.exp_se2([0.6, -0.4, np.radians(35.0)])
    tgt = room_scan(np.eye(3), seed=1)
    src = room_scan(T_s, seed=2)
    guess = T_s @ lie.exp_se2([1.5, 0.0, np.radians(150.0)])
    local = reg.align(src, tgt, init=guess)
    assert lie.pose_error(local.T_target_source, T_s)[1] > 5.0  # ICP alone stays in the wrong basin
    res = reg.align(src, tgt, init=guess, search=(3.0, 180.0))
    dt, dr = lie.pose_error(res.T_target_source, T_s)
    assert dt < 0.02 and dr < 0.5, (dt, dr)
    assert res.ok, res.quality.reasons
    assert res.global_alignment.method == "correlative"
    assert "±3 m / ±180 deg" in res.global_alignment.window


def test_square_symmetric_room_is_ambiguous():
    """A bare rectangular room has two equally good answers 180 deg apart: the result says so."""
    T_s = lie.exp_se2([0.3, 0.2, np.radians(10.0)])
    tgt = room_scan(np.eye(3), pillar=False, seed=1)
    src = room_scan(T_s, pillar=False, seed=2)
    res = reg.align(src, tgt, init="global")
    g = res.global_alignment
    assert g.ambiguous and g.margin >= 0.9
    assert not res.quality.passed
    assert any(r.startswith("ambiguous") for r in res.quality.reasons)
    # the two answers: the truth and its 180-deg twin (both among the verified refinements)
    refined = [c.T_refined for c in g.candidates if c.verified]
    errs = sorted(lie.pose_error(T, T_s)[1] for T in refined)
    assert errs[0] < 1.0 and any(abs(e - 180.0) < 2.0 for e in errs)


def test_intel_turn_in_place_with_a_search_window():
    """Issue 12's example: the 95 deg turn in place (ICP from the identity is wrong, exit 4) is found
    by a ±1 m / 180 deg search about the identity, verified (exit 0), about 95 deg."""
    p = _cli("align", f"{INTEL}#1", f"{INTEL}#0", "--init", "0,0,0", "--search", "1,180", "--json")
    assert p.returncode == 0, (p.stdout[-2000:], p.stderr)
    out = json.loads(p.stdout)
    T = np.array(out["T_target_source"])
    yaw = np.degrees(np.arctan2(T[1, 0], T[0, 0]))
    assert 85.0 < abs(yaw) < 105.0, yaw
    assert out["global_alignment"]["method"] == "correlative"


def test_cli_init_global_prints_the_global_line(tmp_path):
    T_s = lie.exp_se2([0.6, -0.4, np.radians(35.0)])
    np.savetxt(tmp_path / "t.xyz", room_scan(np.eye(3), seed=1))
    np.savetxt(tmp_path / "s.xyz", room_scan(T_s, seed=2))
    p = _cli("align", tmp_path / "s.xyz", tmp_path / "t.xyz", "--init", "global")
    assert p.returncode == 0, (p.stdout, p.stderr)
    assert "global alignment: correlative over the whole space" in p.stdout


# ----------------------------------------------------------------------------- bad input
def _cli(*args):
    return subprocess.run([sys.executable, "-m", "registration", *map(str, args)], capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("search", [(0.0, 180.0), (-1.0, 10.0), (1.0, -5.0), (float("nan"), 1.0), ("a", 1)])
def test_bad_search_window(search):
    pts = room_scan(np.eye(3))
    with pytest.raises(RegistrationError, match="search"):
        reg.align(pts, pts, init=np.eye(3), search=search)


def test_global_with_a_window_or_a_bad_string():
    pts = room_scan(np.eye(3))
    with pytest.raises(RegistrationError, match="needs a guess"):
        reg.align(pts, pts, init="global", search=(1.0, 10.0))
    with pytest.raises(RegistrationError, match="'global'"):
        reg.align(pts, pts, init="globl")


def test_method_for_the_wrong_dimension():
    pts = room_scan(np.eye(3))
    with pytest.raises(RegistrationError, match="for 3D data"):
        reg.align(pts, pts, init="global", global_alignment={"method": "tls"})
    with pytest.raises(RegistrationError, match="unknown|Input should be"):
        reg.align(pts, pts, init="global", global_alignment={"method": "nope"})


def test_too_few_points_for_features():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(12, 3))
    with pytest.raises(RegistrationError, match="feature voxel"):
        reg.align(pts, pts, init="global")


def test_cli_bad_search_is_one_line_exit_2(tmp_path):
    np.savetxt(tmp_path / "a.xyz", room_scan(np.eye(3)))
    for args in (["--init", "global", "--search", "1,10"], ["--init", "0,0,0", "--search", "0,10"],
                 ["--init", "0,0,0", "--search", "abc"]):
        p = _cli("align", tmp_path / "a.xyz", tmp_path / "a.xyz", *args)
        assert p.returncode == 2, (args, p.stderr)
        assert p.stderr.count("\n") == 1 and "Traceback" not in p.stderr and p.stdout == ""


def test_corridor_is_not_a_confident_pose():
    """Two walls and no end walls: a search cannot fix the position along the corridor (nor tell the
    two headings apart); the result must not pass."""
    from registration.simulate import degenerate_scene

    src, tgt, T = degenerate_scene("corridor", seed=3)
    res = reg.align(src, tgt, init=T, search=(2.0, 180.0))
    assert not res.quality.passed
    assert any("degenerate" in r or r.startswith("ambiguous") for r in res.quality.reasons), res.quality.reasons


def test_no_hypothesis_is_an_honest_failed_result(monkeypatch):
    """A method that proposes nothing (no feature matches, nothing in the window): the result is ICP
    from the window's centre, and its verdict fails saying why."""
    from registration.globalreg import pipeline
    from registration.globalreg.base import GlobalAlignment

    def nothing(pair, window, cfg):
        return GlobalAlignment("correlative", (), window, 0.001, {"why": "no mutual feature matches"})

    monkeypatch.setattr(pipeline, "propose", nothing)
    T_s = lie.exp_se2([0.05, 0.02, 0.01])
    res = reg.align(room_scan(T_s, seed=2), room_scan(np.eye(3), seed=1), init="global")
    assert not res.quality.passed and res.global_alignment.chosen == -1
    assert any("found no hypothesis: no mutual feature matches" in r for r in res.quality.reasons)
    assert res.global_alignment.candidates == ()
