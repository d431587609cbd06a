"""Real data: the ACES relations (Kümmerle et al. 2009), scans from the bundled CARMEN log."""

from __future__ import annotations

import pytest

from registration.evaluation import evaluate_relations


@pytest.fixture(scope="module")
def aces(data_dir):
    return data_dir / "carmen-2d" / "aces.clf.bz2", data_dir / "carmen-2d" / "aces.relations"


@pytest.mark.slow
def test_recommended_2d_config_meets_the_aces_targets(aces):
    """All 695 relations with t2 - t1 <= 5 s, initialised from odometry, recommended config."""
    log, rel = aces
    res = evaluate_relations(log, rel, config="scan2d_robust", max_dt=5.0)
    s = res.summary()
    assert s["relations"] == 695
    assert s["trans_mean_m"] <= 0.035, s
    assert s["trans_median_m"] <= 0.028, s
    assert s["rot_mean_deg"] <= 0.37, s
    # the matcher must beat odometry on rotation, where odometry is weak
    assert s["rot_mean_deg"] < s["odom_rot_mean_deg"]
    assert s["converged"] >= 0.95 * s["relations"]


@pytest.mark.slow
def test_variant_defaults_are_the_recommended_config(aces):
    """Naming only the variant gives the same result as the recommended preset."""
    log, rel = aces
    a = evaluate_relations(log, rel, variant="point_to_line", limit=40).summary()
    b = evaluate_relations(log, rel, config="scan2d_robust", limit=40).summary()
    assert a["trans_mean_m"] == pytest.approx(b["trans_mean_m"], rel=1e-9)


@pytest.mark.slow
def test_plain_point_to_line_is_worse_than_robust(aces):
    log, rel = aces
    plain = evaluate_relations(log, rel, variant="point_to_line", kernel="none", limit=300).summary()
    robust = evaluate_relations(log, rel, variant="point_to_line", limit=300).summary()
    assert robust["trans_mean_m"] < plain["trans_mean_m"]
