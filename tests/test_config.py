"""Configuration: schema validation, precedence, and every preset in configs/ run once."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import room_2d

import registration as reg
from registration import lie
from registration.config import ICPConfig, resolve_config
from registration.solvers import VARIANTS

CONFIGS = sorted((Path(__file__).parents[1] / "registration" / "resources" / "presets").glob("*.yaml"))


def test_unknown_key_is_rejected_with_its_path(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("variant: point_to_line\nkernal: huber\n")
    with pytest.raises(reg.RegistrationError, match="kernal: unknown key"):
        resolve_config(config=p)


def test_out_of_range_and_bad_choice_are_rejected(tmp_path):
    with pytest.raises(reg.RegistrationError, match="trim_ratio"):
        resolve_config(trim_ratio=1.5)
    with pytest.raises(reg.RegistrationError, match="kernel.*huber"):
        resolve_config(kernel="hubber")
    p = tmp_path / "nested.yaml"
    p.write_text("quality:\n  min_fitness: 2\n")
    with pytest.raises(reg.RegistrationError, match="quality.min_fitness"):
        resolve_config(config=p)


def test_precedence_defaults_yaml_overrides(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("variant: point_to_line\nmax_iterations: 33\nkernel: huber\n")
    base = resolve_config(variant="point_to_line")
    assert base.kernel == VARIANTS.get("point_to_line").defaults["kernel"]
    assert base.max_iterations == ICPConfig().max_iterations
    from_yaml = resolve_config(config=p)
    assert from_yaml.max_iterations == 33 and from_yaml.kernel == "huber"
    over = resolve_config(config=p, max_iterations=7)
    assert over.max_iterations == 7 and over.kernel == "huber"


def test_preset_by_name_and_missing_file():
    assert resolve_config(config="lesson_2d").kernel_scale == 0.05
    with pytest.raises(reg.RegistrationError, match="not found"):
        resolve_config(config="no_such_preset")


def test_invalid_yaml(tmp_path):
    p = tmp_path / "x.yaml"
    p.write_text("variant: [unclosed\n")
    with pytest.raises(reg.RegistrationError, match="not valid YAML"):
        resolve_config(config=p)


@pytest.fixture(scope="module")
def sim3d():
    from registration.simulate import lidar_pair

    return lidar_pair(seed=4, beams=32, cols=900)


def _is_3d(cfg) -> bool:
    return cfg.variant != "point_to_line"  # every 2D preset is point-to-line; lengths now come from the scene


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_every_preset_runs(path, sim3d, data_dir):
    """Every preset once, on data of its kind: 2D presets on the room, object-scale 3D presets on the
    bunny, the others on a simulated LiDAR pair (exact ground truth)."""
    cfg = resolve_config(config=path)
    if not _is_3d(cfg):
        ref = room_2d()
        T = lie.from_xytheta(0.1, -0.08, 0.04)
        r = reg.align(lie.transform_points(lie.inverse(T), ref), ref, config=path)
        tol_t, tol_r = 1e-3, 1e-3
    elif "partial_overlap_3d" in path.stem:
        from registration.io import load_cloud

        src = load_cloud(data_dir / "bunny-pcl" / "bun0.pcd")
        tgt = load_cloud(data_dir / "bunny-pcl" / "bun4.pcd")
        T = np.eye(4)
        T[:3, :3] = [[0.825336, 0, -0.564642], [0, 1, 0], [0.564642, 0, 0.825336]]
        T[:3, 3] = [0.037267, 0, 0.038325]
        r = reg.align(src, tgt, config=path)
        tol_t, tol_r = 3e-3, np.radians(2.0)
    else:
        src, tgt, T = sim3d
        r = reg.align(src, tgt, config=path)
        tol_t, tol_r = 0.02, np.radians(0.1)
    E = lie.inverse(T) @ r.T_target_source
    d = E.shape[0] - 1
    assert np.linalg.norm(E[:d, d]) < tol_t and lie.rotation_angle(E) < tol_r, (path.name, E)
    assert r.converged or r.iterations < 0, path.name  # backends that report no iterations
