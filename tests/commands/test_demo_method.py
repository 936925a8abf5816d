"""Which method the demo's planner plans with (``demo.planner_method``), as the planner resolves it."""

from __future__ import annotations

from pathlib import Path

import pytest

from ellipsoid_ros import demo
from ellipsoid_ros.core.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def scenario():
    return load_scenario(ROOT / "config" / "scenarios" / "paper_obstacle.yaml")


def test_the_shipped_planner_parameters_choose_the_constrained_method(scenario, monkeypatch) -> None:
    monkeypatch.chdir(ROOT)
    assert scenario.method == "paper"
    assert demo.planner_method(scenario, None) == "constrained"  # config/planner.yaml's
    assert demo.planner_method(scenario, "paper") == "paper"  # --method wins


def test_without_a_method_in_the_parameter_file_the_scenario_decides(scenario, tmp_path, monkeypatch) -> None:
    (tmp_path / "config").mkdir()
    (tmp_path / "config" / "planner.yaml").write_text(
        "ellipsoid_planner:\n  ros__parameters:\n    publish_rate: 50.0\n", encoding="utf-8"
    )
    monkeypatch.chdir(tmp_path)
    assert demo.planner_method(scenario, None) == "paper"
