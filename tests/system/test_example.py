"""The README's example (``examples/publish_obstacle.py``) feeds an obstacle the planner takes."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from visualization_msgs.msg import MarkerArray

from ellipsoid_ros.ros import conversions as conv
from tests.support.nodes import REPO_ROOT, planner_status

pytestmark = pytest.mark.system


def test_example_obstacle_reaches_the_planner(tmp_path: Path, start_node: Any, probe: Any) -> None:
    scenario = yaml.safe_load(
        (REPO_ROOT / "config/scenarios/paper_obstacle.yaml").read_text(encoding="utf-8")
    )
    scenario.pop("obstacles")  # the obstacles come from the topic only
    path = tmp_path / "no_obstacles.yaml"
    path.write_text(yaml.safe_dump(scenario), encoding="utf-8")
    probe.subscribe("diagnostics", DiagnosticArray)
    markers = probe.subscribe("container/markers", MarkerArray)
    log = (tmp_path / "example.log").open("w")
    example = subprocess.Popen(
        [sys.executable, str(REPO_ROOT / "examples" / "publish_obstacle.py"), "2.0", "2.6", "0.3", "0.5"],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        start_node("planner", "config/planner.yaml", {"scenario": str(path), "start_wait": 10.0})
        probe.wait_for(lambda: planner_status(probe).get("obstacles") == "1", 30.0, "the example's obstacle")

        def drawn() -> list[Any]:
            return [m for r in markers[-1:] for m in r.msg.markers if m.ns == "obstacles"]

        probe.wait_for(lambda: len(drawn()) == 1, 10.0, "the obstacle among the planner's markers")
        center, Q = conv.ellipsoid_from_marker(drawn()[0], 2)
        np.testing.assert_allclose(center, [2.0, 2.6], atol=1e-9)
        np.testing.assert_allclose(Q, np.diag([0.09, 0.25]), atol=1e-9)
    finally:
        example.send_signal(signal.SIGINT)
        try:
            code = example.wait(10.0)
        except subprocess.TimeoutExpired:
            example.kill()
            code = example.wait()
        log.close()
    assert code == 0, (tmp_path / "example.log").read_text(encoding="utf-8")
