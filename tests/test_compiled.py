"""The compiled core is built and used, the numpy loop can be forced, and long registrations show progress.

The equivalence of the two implementations is tested part by part in ``test_core_*.py``; here:
``make install`` built the extension (CI builds it from scratch), ``REGISTRATION_PURE_PYTHON=1``
switches it off for the next registration, ``--version`` and the JSON say which loop ran, and the
progress hook is called once per iteration by both.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from registration import align, compiled, lie
from registration.viz.progress import ProgressLine

CLI = [sys.executable, "-m", "registration"]


def _cloud(seed: int = 0, n: int = 400) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.0, 2 * np.pi, n))
    return np.column_stack([3.0 * np.cos(t) + 0.4 * np.cos(5 * t), 2.0 * np.sin(t)]) + rng.normal(0, 1e-3, (n, 2))


def test_the_core_is_built_and_loaded():
    assert os.environ.get(compiled.PURE_ENV, "") in ("", "0"), "the suite runs with the compiled core"
    assert compiled.core() is not None, compiled.status()
    assert compiled.status() == "compiled core"


def test_pure_python_switches_the_core_off_at_once(monkeypatch):
    monkeypatch.setenv(compiled.PURE_ENV, "1")
    assert compiled.core() is None
    assert compiled.PURE_ENV in compiled.status()
    monkeypatch.setenv(compiled.PURE_ENV, "0")
    assert compiled.core() is not None


def test_version_and_json_name_the_loop(tmp_path):
    out = subprocess.run([*CLI, "--version"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "(compiled core)" in out.stdout, out.stdout
    tgt = _cloud()
    src = (tgt - [0.05, 0.02]) @ lie.exp_se2([0, 0, 0.02])[:2, :2]
    np.savetxt(tmp_path / "s.xyz", src)
    np.savetxt(tmp_path / "t.xyz", tgt)
    env = {**os.environ, compiled.PURE_ENV: "1"}
    res = subprocess.run([*CLI, "align", str(tmp_path / "s.xyz"), str(tmp_path / "t.xyz"), "--json", "-q"],
                         capture_output=True, text=True, timeout=60, env=env)
    assert res.returncode in (0, 4), res.stderr
    assert compiled.PURE_ENV in json.loads(res.stdout)["versions"]["loop"]
    assert "numpy loop" not in res.stderr  # forced on purpose: no note about a missing build


@pytest.mark.parametrize("pure", [False, True], ids=["core", "numpy"])
def test_progress_is_told_every_iteration(monkeypatch, pure):
    if pure:
        monkeypatch.setenv(compiled.PURE_ENV, "1")
    tgt = _cloud(1)
    src = (tgt - [0.1, -0.05]) @ lie.exp_se2([0, 0, 0.05])[:2, :2]
    calls: list[tuple[int, int, float, int]] = []
    res = align(src, tgt, variant="point_to_line", progress=lambda *a: calls.append(a), pyramid=[{"stride": 2}])
    assert len(calls) == res.iterations == len(res.history)
    for (level, _it, cost, n), rec in zip(calls, res.history, strict=True):
        assert level == rec.level and n == rec.n_inliers and cost == pytest.approx(rec.cost, rel=1e-12)
    assert {c[0] for c in calls} == {0, 1}  # both levels
    assert [c[1] for c in calls] == list(range(len(calls)))  # numbered across the levels


def test_progress_line_draws_after_its_delay_and_erases_itself():
    buf = io.StringIO()
    line = ProgressLine(buf, delay=0.0, rate=1e9, force=True)
    line(0, 0, 0.25, 120)
    line(1, 7, 1.5e-4, 118)
    text = buf.getvalue()
    assert "level 2, iteration 8, cost 0.00015, 118 pairs" in text
    line.close()
    assert buf.getvalue().endswith("\r") and line.calls == 2
    quiet = io.StringIO()  # not a terminal: nothing drawn
    off = ProgressLine(quiet)
    off(0, 0, 1.0, 10)
    off.close()
    assert quiet.getvalue() == ""
