"""The package works installed from a wheel, outside the repository: presets, demo data, studies, the README example.

The wheel is built from a copy of this checkout's tracked files (so nothing is written into the
checkout) and installed, without its dependencies, into a fresh virtual environment in a temporary
folder; the dependencies are the development environment's, reached through one ``.pth`` line (so
the test needs no network). Everything then runs from a folder outside the repository, and the test
checks that ``registration`` was imported from the fresh environment, not from the source tree.
The checks are one test, so that the wheel is built once whatever the number of pytest workers.
The wheel build compiles the C++ core from scratch (scikit-build-core, in a temporary folder).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _run(args: list[str], cwd: Path, env: dict, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, Path, dict]:
    """(the fresh environment's bin folder, a working folder outside the repository, the environment)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    tracked = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True)
    if tracked.returncode == 0:
        for rel in filter(None, tracked.stdout.decode().split("\0")):
            if (ROOT / rel).is_file():
                (src / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(ROOT / rel, src / rel)
    else:  # not a git checkout: everything but the environments and build products
        shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".venv", ".git", "build", "*.egg-info", "__pycache__"))
    dist = tmp / "dist"
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(dist), str(src)],
        capture_output=True, text=True, timeout=300, cwd=tmp,
    )
    assert build.returncode == 0, build.stderr[-2000:]
    (wheel,) = dist.glob("registration-*.whl")
    env_dir = tmp / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    bin_dir = env_dir / "bin"
    site = Path(sysconfig.get_path("purelib", vars={"base": str(env_dir), "platbase": str(env_dir)}))
    # the dependencies: the development environment's site-packages (its .pth files are not run,
    # so its editable install of this package stays invisible)
    (site / "dev_dependencies.pth").write_text(sysconfig.get_path("purelib") + "\n")
    inst = subprocess.run([str(bin_dir / "python"), "-m", "pip", "install", "-q", "--no-deps", "--no-index",
                           str(wheel)], capture_output=True, text=True, timeout=300, cwd=tmp)
    assert inst.returncode == 0, inst.stderr[-2000:]
    work = tmp / "elsewhere"
    work.mkdir()
    dropped = ("PYTHONPATH", "VIRTUAL_ENV", "REGISTRATION_CORE_PATH", "REGISTRATION_PURE_PYTHON")
    env = {k: v for k, v in os.environ.items() if k not in dropped}
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    return bin_dir, work, env


def test_the_wheel_works_outside_the_repository(installed):
    bin_dir, work, env = installed
    _imported_from_the_wheel(bin_dir, work, env)
    _a_bundled_preset_from_the_command_line(bin_dir, work, env)
    _the_demo_runs_on_the_bundled_data(bin_dir, work, env)
    _a_bundled_study_by_name(bin_dir, work, env)
    _the_readme_python_example(bin_dir, work, env)


def _imported_from_the_wheel(bin_dir: Path, work: Path, env: dict) -> None:
    out = _run([str(bin_dir / "python"), "-c", "import registration, registration.io; print(registration.__file__)"],
               work, env)
    assert out.returncode == 0, out.stderr
    path = Path(out.stdout.strip())
    assert path.is_relative_to(bin_dir.parent) and not path.is_relative_to(ROOT), path
    # the wheel carries the compiled core, and our loop runs on it
    core = _run([str(bin_dir / "python"), "-c", "from registration import compiled; m = compiled.core(); "
                 "print(compiled.status()); print(m.__file__)"], work, env)
    assert core.returncode == 0, core.stderr
    status, where = core.stdout.split("\n")[:2]
    assert status == "compiled core", status
    assert Path(where).is_relative_to(bin_dir.parent), where


def _a_bundled_preset_from_the_command_line(bin_dir: Path, work: Path, env: dict) -> None:
    where = _run([str(bin_dir / "python"), "-c",
                  "from registration import resources; print(resources.data('lidar-pair'))"], work, env)
    data = Path(where.stdout.strip())
    assert not data.is_relative_to(ROOT)
    out = _run([str(bin_dir / "registration"), "align", str(data / "source.ply"), str(data / "target.ply"),
                "--config", "gicp"], work, env)
    assert out.returncode == 0, (out.stdout, out.stderr)
    assert "quality: PASS" in out.stdout


def _the_demo_runs_on_the_bundled_data(bin_dir: Path, work: Path, env: dict) -> None:
    out = _run([str(bin_dir / "registration"), "demo"], work, env)
    assert out.returncode == 0, out.stderr
    assert "ACES" in out.stdout and "odometry" in out.stdout


def _a_bundled_study_by_name(bin_dir: Path, work: Path, env: dict) -> None:
    out = _run([str(bin_dir / "registration"), "study", "aces_2d", "--limit", "1", "--workers", "1", "--quiet",
                "--output", str(work / "study")], work, env)
    assert out.returncode == 0, out.stderr
    assert (work / "study" / "summary.md").is_file()


def _the_readme_python_example(bin_dir: Path, work: Path, env: dict) -> None:
    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", readme, re.S)
    assert blocks, "the README has a python example"
    script = work / "readme_example.py"
    script.write_text(blocks[0])
    out = _run([str(bin_dir / "python"), str(script)], work, env)
    assert out.returncode == 0, out.stderr[-3000:]
