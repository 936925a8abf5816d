"""``colcon build`` in ros2_ws produces what ``ros2 run ellipsoid_ros <exe>`` needs, and it starts.

There is no ``ros2`` command here, so the test checks what ``ros2 run`` looks up
(the ament index marker and ``lib/ellipsoid_ros/<exe>``) and starts an installed
executable in the environment that ``install/setup.sh`` makes.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from ellipsoid_ros.cli import EXECUTABLES

ROOT = Path(__file__).resolve().parents[1]
COLCON = Path(sys.executable).parent / "colcon"


@pytest.fixture(scope="module")
def install_base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp("colcon")
    assert COLCON.exists(), f"colcon is not installed in the venv ({COLCON}); run make setup"
    result = subprocess.run(
        [
            str(COLCON),
            "--log-base",
            str(base / "log"),
            "build",
            "--base-paths",
            str(ROOT / "ros2_ws" / "src"),
            "--build-base",
            str(base / "build"),
            "--install-base",
            str(base / "install"),
        ],
        cwd=ROOT / "ros2_ws",
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, f"colcon build failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    return base / "install"


def _sourced(install: Path, command: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in {"PYTHONPATH", "AMENT_PREFIX_PATH"}}
    return subprocess.run(
        ["sh", "-c", f". '{install}/setup.sh' && {command}"],
        env=env,
        cwd=install.parent,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_install_tree_has_what_ros2_run_needs(install_base: Path) -> None:
    prefix = install_base / "ellipsoid_ros"
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "ellipsoid_ros").is_file()
    assert (prefix / "share" / "ellipsoid_ros" / "package.xml").is_file()
    for exe in EXECUTABLES:
        path = prefix / "lib" / "ellipsoid_ros" / exe
        assert path.is_file() and os.access(path, os.X_OK), f"{path} missing or not executable"
    assert (prefix / "share" / "ellipsoid_ros" / "launch" / "formation.launch.py").is_file()
    assert (prefix / "share" / "ellipsoid_ros" / "config" / "planner.yaml").is_file()
    assert (prefix / "share" / "ellipsoid_ros" / "config" / "scenarios" / "paper_obstacle.yaml").is_file()


def test_installed_tree_is_the_one_imported(install_base: Path) -> None:
    result = _sourced(
        install_base, f"'{sys.executable}' -c 'import ellipsoid_ros; print(ellipsoid_ros.__file__)'"
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().startswith(str(install_base)), result.stdout


def test_installed_executable_starts(install_base: Path) -> None:
    exe = install_base / "ellipsoid_ros" / "lib" / "ellipsoid_ros" / "ellipsoid"
    scenario = install_base / "ellipsoid_ros" / "share" / "ellipsoid_ros" / "config" / "scenarios"
    result = _sourced(install_base, f"'{exe}' solve '{scenario}/paper_no_obstacle.yaml' --json")
    assert result.returncode == 0, result.stderr
    assert '"method": "paper"' in result.stdout.splitlines()[-1]


def test_installed_node_starts_from_the_share_config(install_base: Path) -> None:
    # What `ros2 run ellipsoid_ros planner --ros-args --params-file <share>/config/planner.yaml` runs.
    prefix = install_base / "ellipsoid_ros"
    exe = prefix / "lib" / "ellipsoid_ros" / "planner"
    params = prefix / "share" / "ellipsoid_ros" / "config" / "planner.yaml"
    env = {k: v for k, v in os.environ.items() if k not in {"PYTHONPATH", "AMENT_PREFIX_PATH"}}
    process = subprocess.Popen(
        ["sh", "-c", f". '{install_base}/setup.sh' && exec '{exe}' --ros-args --params-file '{params}'"],
        env=env,
        cwd=install_base.parent,  # not the repository: the scenario must come from the share folder
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(process.stdout or ()), daemon=True)
    reader.start()
    deadline = time.monotonic() + 60.0
    try:
        while not any("phase: holding" in line for line in lines[:]):
            assert process.poll() is None, "the planner exited:\n" + "".join(lines)
            assert time.monotonic() < deadline, "no 'phase: holding' within 60 s:\n" + "".join(lines)
            time.sleep(0.05)  # polling the reader's output, not waiting for a state
    finally:
        process.send_signal(2)
        try:
            code = process.wait(20)
        except subprocess.TimeoutExpired:
            process.kill()
            code = process.wait()
    reader.join(5.0)
    text = "".join(lines)
    assert "planning with method 'constrained'" in text and "phase: holding" in text, text
    assert code == 0, text
