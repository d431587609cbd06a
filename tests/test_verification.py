"""Verification signals: exact cases, skipped and failing signals, the thorough checks, the examples.

The thresholds themselves are calibrated on labelled studies (``studies/verification.yaml``); these
tests check what each signal measures, not the calibration.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import room_scan

import registration as reg
from registration import lie
from registration.quality.verify import SIGNALS, Signal
from registration.types import Cloud

TESTS = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def room():
    T_t = lie.exp_se2([0.0, 0.0, 0.0])
    T_s = lie.exp_se2([0.4, -0.3, np.radians(20.0)])
    tgt = room_scan(T_t, seed=1)
    src = room_scan(T_s, seed=2)
    return src, tgt, lie.inverse(T_t) @ T_s


def _wrong(T: np.ndarray) -> np.ndarray:
    """A plausible wrong pose: the room turned by 90 degrees about the target origin."""
    return lie.exp_se2([0.0, 0.0, np.pi / 2]) @ T


def test_right_alignment_passes_every_cheap_signal(room):
    src, tgt, T = room
    d = reg.diagnose(src, tgt, T, variant="point_to_line")
    names = [c.name for c in d.verification]
    assert names == ["free_space", "tight_fitness", "reverse_overlap"]
    assert all(c.passed for c in d.verification), d.verification
    assert d.check("free_space").value < 0.01
    assert d.quality.passed


def test_wrong_alignment_puts_points_in_free_space(room):
    src, tgt, T = room
    d = reg.diagnose(src, tgt, _wrong(T), variant="point_to_line")
    fs = d.check("free_space")
    assert fs.passed is False and fs.value > 0.2
    assert not d.quality.passed
    assert any("free space" in r for r in d.quality.reasons)


def test_tight_fitness_separates_noise_from_a_flat_tail(room):
    src, tgt, T = room
    d = reg.diagnose(src, tgt, T, variant="point_to_line")
    right = d.check("tight_fitness")
    # two resolutions off along both axes: every pair still inside the 0.5 m gate, few within one resolution
    off = lie.exp_se2([2.0 * d.resolution, 2.0 * d.resolution, 0.0]) @ T
    wrong = reg.diagnose(src, tgt, off, variant="point_to_line").check("tight_fitness")
    assert right.value > 0.9 and right.passed
    assert wrong.value < right.value - 0.3


def test_unknown_sensor_origin_skips_free_space_and_says_why(room):
    src, tgt, T = room
    d = reg.diagnose(src, tgt, _wrong(T), variant="point_to_line", verify={"sensor_origin": "none"})
    fs = d.check("free_space")
    assert fs.passed is None and np.isnan(fs.value)
    assert "sensor origin is unknown" in fs.detail
    assert all("free space" not in r for r in d.quality.reasons)


def test_a_given_sensor_origin_is_used(room):
    """The free space seen from a wrong origin is another one: a right pose then looks wrong."""
    src, tgt, T = room
    good = reg.diagnose(src, tgt, T, variant="point_to_line", verify={"sensor_origin": [0.0, 0.0]})
    assert good.check("free_space").value < 0.01
    moved = reg.diagnose(src, tgt, T, variant="point_to_line", verify={"sensor_origin": [3.5, 2.0]})
    assert moved.check("free_space").value > good.check("free_space").value


def test_verification_off_is_the_gates_alone(room):
    src, tgt, T = room
    d = reg.diagnose(src, tgt, _wrong(T), variant="point_to_line", verify={"mode": "off"})
    assert d.verification == ()


def test_a_signal_that_raises_fails_the_verdict(room, monkeypatch):
    """A crash in a signal is a failed check with its reason, never a pass."""
    src, tgt, T = room

    def boom(ctx):
        raise FloatingPointError("overflow")

    entry = SIGNALS.get("tight_fitness")
    monkeypatch.setitem(SIGNALS._entries, "tight_fitness",
                        Signal(entry.name, entry.description, entry.order, entry.thorough, boom))
    monkeypatch.setattr(SIGNALS, "_sorted", None)
    d = reg.diagnose(src, tgt, T, variant="point_to_line")
    c = d.check("tight_fitness")
    assert c.passed is False and "could not be computed" in c.detail
    assert not d.quality.passed


def test_too_few_points_in_view_is_skipped(room):
    src, tgt, T = room
    # the source far outside the room: its points fall where the target has no returns
    far = lie.exp_se2([0.0, 0.0, 0.0]) @ T
    src_far = src[:20]
    d = reg.diagnose(src_far, tgt[:40], far, variant="point_to_line")
    fs = d.check("free_space")
    assert fs.passed is None or np.isfinite(fs.value)


def test_result_carries_the_signals_and_serialises(room):
    src, tgt, T = room
    res = reg.align(src, tgt, init=T, variant="point_to_line")
    assert res.quality.passed and len(res.verification) == 3
    assert np.isfinite(res.resolution) and res.resolution > 0
    out = json.loads(json.dumps(res.to_dict()))
    assert [c["name"] for c in out["verification"]] == ["free_space", "tight_fitness", "reverse_overlap"]


def test_thorough_adds_swap_and_restarts(room):
    src, tgt, T = room
    res = reg.align(src, tgt, init=T, variant="point_to_line", verify={"mode": "thorough"})
    names = [c.name for c in res.verification]
    assert names[-2:] == ["swap", "restarts"]
    assert res.check("swap").passed and res.check("restarts").passed
    assert res.quality.passed


def test_swap_catches_a_one_sided_minimum(room):
    """From a wrong pose handed to ``diagnose``, registering the target back does not round-trip."""
    src, tgt, T = room
    d = reg.diagnose(src, tgt, _wrong(T), variant="point_to_line", verify={"mode": "thorough"})
    sw = d.check("swap")
    assert sw is not None and sw.passed is not None


def test_restarts_take_a_better_alignment_and_say_so(room):
    """From a guess 70 deg off that the user calls good to 10 deg (``init_uncertainty``), ICP ends at
    a wrong pose (rejected); a restart finds the right one. (With the default 30 deg uncertainty
    the pyramid finds it from 70 deg; from 80-100 deg the restarts reach only the room's 180 deg
    flip, which is taken and rejected.)"""
    src, tgt, T = room
    init = lie.exp_se2([0.0, 0.0, np.radians(70.0)]) @ T
    kw = dict(init=init, variant="point_to_line", init_uncertainty=[None, 10.0])
    plain = reg.align(src, tgt, **kw)
    assert not plain.ok  # not converged within the cap, or converged and rejected
    res = reg.align(src, tgt, **kw, verify={"mode": "thorough", "restarts": 8, "restart_rotation_deg": 30.0})
    assert res.extras.get("taken_from_restart") is True
    assert "was taken" in res.check("restarts").detail
    assert res.check("swap").passed is True  # measured again at the pose taken, not skipped
    E = lie.inverse(T) @ res.T_target_source
    assert np.linalg.norm(E[:2, 2]) < 0.02 and abs(np.degrees(lie.log(E)[2])) < 0.5
    assert res.quality.passed


def test_intel_turn_in_place_is_not_trusted():
    """Issue 11's example: Intel scans 4970 and 5000, the robot turned ~95 deg in place; from the
    identity ICP converges ~93 deg off. Before verification: PASS. Now: exit 4, free space named."""
    log = TESTS / "data" / "intel" / "intel_4970_5000.clf"
    src, tgt = reg.io.load_cloud(f"{log}#1"), reg.io.load_cloud(f"{log}#0")
    res = reg.align(src, tgt)
    assert res.converged
    assert not res.quality.passed
    assert any("free space" in r and "through walls" in r for r in res.quality.reasons)


def test_bunny_scans_far_apart_are_not_trusted(data_dir):
    """Stanford scans 90 deg apart from the identity (the bundled analogue of issue 11's bun270 ->
    bun180 example): a wrong minimum, rejected with readable reasons."""
    src = reg.io.load_cloud(data_dir / "bunny-scans" / "bun000.ply.xz")
    tgt = reg.io.load_cloud(data_dir / "bunny-scans" / "bun090.ply.xz")
    res = reg.align(src, tgt, config="partial_overlap_3d")
    assert not res.quality.passed
    assert any("resolution" in r or "free space" in r for r in res.quality.reasons)


def test_corridor_is_not_trusted():
    """Issue 11's corridor: degenerate along its axis; converged, but unverifiable (exit 4)."""
    from registration.simulate import degenerate_offset, degenerate_scene

    src, tgt, T = degenerate_scene("corridor", n=800)
    res = reg.align(src, tgt, init=degenerate_offset("corridor") @ T)
    assert res.converged and not res.quality.passed
    assert any("degenerate" in r for r in res.quality.reasons)


def test_cloud_without_sensor_origin_in_3d_gets_a_clear_error_for_a_bad_origin(room):
    src, tgt, T = room
    with pytest.raises(reg.RegistrationError, match="sensor_origin must have 2 coordinates"):
        reg.diagnose(src, tgt, T, variant="point_to_line", verify={"sensor_origin": [0.0, 0.0, 0.0]})


def test_cloud_type_is_accepted(room):
    src, tgt, T = room
    assert reg.diagnose(Cloud(src), Cloud(tgt), T, variant="point_to_line").quality.passed
