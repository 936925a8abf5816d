"""``ellipsoid demo`` end to end, as a user runs it: nodes as processes, summary, figures, clean exit."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from ellipsoid_ros.demo import clearances, min_separation

pytestmark = pytest.mark.system

REPO_ROOT = Path(__file__).resolve().parents[2]


def run_demo_process(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    """``python -m ellipsoid_ros.cli demo ...`` in the session's ROS domain; SIGTERM on a timeout."""
    process = subprocess.Popen(
        [sys.executable, "-m", "ellipsoid_ros.cli", "demo", *args],
        cwd=REPO_ROOT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        out, err = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.send_signal(signal.SIGTERM)  # the demo stops its nodes on SIGTERM
        out, err = process.communicate(timeout=30)
        pytest.fail(f"demo still running after {timeout} s:\n{out}\n{err}")
    return subprocess.CompletedProcess(process.args, process.returncode, out, err)


def number(pattern: str, text: str) -> float:
    match = re.search(pattern, text)
    assert match, f"/{pattern}/ not in:\n{text}"
    return float(match.group(1))


def test_the_demo_reaches_the_target_clear_of_the_obstacle_and_writes_the_figures(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    result = run_demo_process(
        "--scenario", "config/scenarios/paper_obstacle.yaml", "--record", str(run_dir), "--timeout", "90"
    )
    print(result.stdout, result.stderr)
    assert result.returncode == 0, result.stderr
    assert "manoeuvre ended:       yes" in result.stdout
    assert "reached the target:    yes" in result.stdout
    assert number(r"smallest clearance:\s+([-\d.e]+)", result.stdout) > 0.0
    assert number(r"members' separation:\s+([-\d.e]+)", result.stdout) > 0.0
    figures = sorted(p.name for p in (run_dir / "figures").glob("*.png"))
    assert {"tube.png", "terminal.png", "center.png", "configuration.png", "members.png"} <= set(figures)
    for log in ("planner", "formation_agent", "obstacle_publisher"):
        text = (run_dir / "logs" / f"{log}.log").read_text()
        assert "Traceback" not in text, text


def test_a_scenario_without_a_target_is_refused_before_any_node_starts(tmp_path: Path) -> None:
    scenario = tmp_path / "no_target.yaml"
    scenario.write_text(
        "dimension: 2\ntime: {t1: 1.0, steps: 10}\ninitial: {center: [0, 0], shape: [[0.5, 0], [0, 0.5]]}\n"
    )
    result = run_demo_process("--scenario", str(scenario), "--record", str(tmp_path / "run"), timeout=60)
    assert result.returncode == 2
    assert "target" in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "run").exists()


def test_the_summary_measures() -> None:
    import numpy as np

    q = [np.array([0.0, 0.0]), np.array([1.0, 0.0])]
    X = [np.eye(2) * 0.5, np.eye(2) * 0.5]
    obstacles = [{("o", 0): (np.array([2.0, 0.0]), np.eye(2) * 0.25)}] * 2
    np.testing.assert_allclose(clearances(q, X, obstacles), [1.0, 0.0], atol=1e-9)  # circles: |d| - r1 - r2
    assert clearances(q, X, [{}, {}]).tolist() == [float("inf")] * 2
    members = [np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 1.0]])]
    assert min_separation(members) == pytest.approx(1.0)
