"""``ellipsoid solve`` as a user runs it: JSON fields, tables, figures, exit codes, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from ellipsoid_ros.commands.solve import run_solve
from ellipsoid_ros.core.scenario import load_scenario
from ellipsoid_ros.core.solve import solve

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "config" / "scenarios"
ELLIPSOID = Path(sys.executable).parent / "ellipsoid"

JSON_FIELDS = {
    "method",
    "certified",
    "reached_target",
    "terminal_center_error",
    "terminal_configuration_error",
    "min_clearance",
    "max_violation",
    "cost",
    "value_at_t0",
    "iterations",
    "steps",
    "solve_time_s",
}


def _write(tmp_path: Path, data: dict, name: str = "s.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def _paper_dict() -> dict:
    return yaml.safe_load((SCENARIOS / "paper_obstacle.yaml").read_text(encoding="utf-8"))


def test_json_is_the_last_line_with_every_field(capsys: pytest.CaptureFixture[str]) -> None:
    assert run_solve(str(SCENARIOS / "paper_obstacle.yaml"), as_json=True) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    summary = json.loads(last)
    assert set(summary) == JSON_FIELDS
    assert set(summary["max_violation"]) == {"control_u", "control_U", "size_max", "size_min", "obstacle"}
    assert all(v >= 0 for v in summary["max_violation"].values())
    assert summary["method"] == "paper" and summary["steps"] == 100
    # For the exact discrete scheme the closed-loop cost equals the value at t0 (MATH §5b).
    assert summary["cost"] == pytest.approx(summary["value_at_t0"], rel=1e-9)


def test_out_folder_tables_match_the_solution(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert run_solve(str(SCENARIOS / "paper_obstacle.yaml"), out=str(out)) == 0
    result = solve(load_scenario(SCENARIOS / "paper_obstacle.yaml"))
    tr = result.trajectory
    q = np.loadtxt(out / "q.txt")
    Q = np.loadtxt(out / "Q.txt")
    u = np.loadtxt(out / "u.txt")
    U = np.loadtxt(out / "U.txt")
    assert q.shape == (101, 3) and Q.shape == (101, 5) and u.shape == (100, 3) and U.shape == (100, 5)
    for path in ("q.txt", "Q.txt", "u.txt", "U.txt"):
        first = (out / path).read_text(encoding="utf-8").splitlines()[0]
        assert first.startswith("# t "), f"{path} header: {first!r}"
    np.testing.assert_allclose(q[:, 0], tr.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(q[:, 1:], tr.q, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(Q[:, 1:].reshape(-1, 2, 2), tr.Q, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(u[:, 1:], tr.u, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(U[:, 1:].reshape(-1, 2, 2), tr.U, rtol=1e-8, atol=1e-9)
    csv = (out / "trajectory.csv").read_text(encoding="utf-8").splitlines()
    assert csv[0].split(",")[:3] == ["t", "q_1", "q_2"] and len(csv) == 102
    for figure in ("tube.png", "terminal.png", "center.png", "configuration.png"):
        data = (out / figure).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, figure
    assert json.loads((out / "summary.json").read_text(encoding="utf-8"))["steps"] == 100


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (
            lambda d: d["obstacles"][0].update(configuration=[[1, 2], [2, 1]]),
            "obstacles[0] ('rock').configuration",
        ),
        (lambda d: d["initial"].update(center=[0, 0, 0]), "initial.center"),
        (lambda d: d["weights"].update(alpha=-1), "weights.alpha"),
        (lambda d: d.pop("time"), "time"),
        (lambda d: d["target"].update(center=[float("nan"), 0]), "target.center"),
    ],
)
def test_bad_input_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], change, field
) -> None:
    data = _paper_dict()
    change(data)
    assert run_solve(str(_write(tmp_path, data))) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0], err


def test_bad_yaml_and_missing_file_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("dimension: 2\ntime: {t0: 0, t1: [\n", encoding="utf-8")
    assert run_solve(str(bad)) == 2
    assert run_solve(str(tmp_path / "missing.yaml")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "bad YAML" in err[0] and "missing.yaml" in err[1]


def test_riccati_escape_exits_3_naming_the_weight(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # A = 0, B = I, alpha = 1: P escapes after pi / sqrt(gamma) < 1 s of backward time for gamma = 12.
    data = _paper_dict()
    data["weights"]["gamma_obstacle"] = 12.0
    assert run_solve(str(_write(tmp_path, data)), as_json=True) == 3
    captured = capsys.readouterr()
    assert captured.out.strip() == "" or "{" not in captured.out.splitlines()[-1]
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "gamma" in err[0], err


def test_coarse_euler_warns_and_names_the_fix(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # MATH §5a: lambda = 100, alpha = 1, h = 0.01, Euler's first reverse step sends P to 0.
    data = yaml.safe_load((SCENARIOS / "paper_no_obstacle.yaml").read_text(encoding="utf-8"))
    data["weights"].update(lambda_center=100.0, lambda_shape=100.0)
    assert run_solve(str(_write(tmp_path, data)), integrator="euler", as_json=True) == 0
    err = capsys.readouterr().err
    assert "warning" in err and ("zoh" in err or "rk4" in err), err


def test_diverging_euler_is_no_solution_and_names_the_fix(capsys: pytest.CaptureFixture[str]) -> None:
    # With lambda = 1000 the explicit Euler sweep oscillates and blows up: reported, never returned.
    assert run_solve(str(SCENARIOS / "paper_no_obstacle.yaml"), integrator="euler", as_json=True) == 3
    captured = capsys.readouterr()
    assert "{" not in captured.out
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "zoh" in err[0] and "rk4" in err[0], err


def test_command_line_has_no_traceback_on_bad_input(tmp_path: Path) -> None:
    data = _paper_dict()
    data["dynamics"]["B"] = [[1, 0, 0]]
    result = subprocess.run(
        [str(ELLIPSOID), "solve", str(_write(tmp_path, data)), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert "dynamics.B" in result.stderr


def test_plot_of_a_solve_folder_draws_its_obstacles_and_target(tmp_path: Path) -> None:
    from ellipsoid_ros.io.commands import _solve_output, run_plot

    out = tmp_path / "out"
    assert run_solve(str(SCENARIOS / "paper_obstacle.yaml"), out=str(out)) == 0
    assert (out / "scenario.yaml").read_text(encoding="utf-8") == (
        SCENARIOS / "paper_obstacle.yaml"
    ).read_text(encoding="utf-8")
    run = _solve_output(out)
    assert run is not None and run.target is not None
    np.testing.assert_allclose(run.target[0], [4.0, 4.0])
    assert [o.name for o in run.obstacles] == ["rock"]
    np.testing.assert_allclose(run.obstacles[0].centers, np.tile([2.0, 2.6], (101, 1)))
    assert run_plot(str(out), out=str(tmp_path / "figures")) == 0
    assert (tmp_path / "figures" / "terminal.png").stat().st_size > 10_000


def test_time_limit_returns_the_point_reached_and_says_so(capsys: pytest.CaptureFixture[str]) -> None:
    path = str(SCENARIOS / "example_3d.yaml")
    assert run_solve(path, method="constrained", time_limit=1e-9, as_json=True) == 0
    out = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(out[-1])
    assert summary["method"] == "constrained" and summary["iterations"] == 0
    assert summary["certified"] is False  # the initial guess runs through the boulder
    assert any(line.endswith("time limit of 1e-09 s reached") for line in out), out


@pytest.mark.parametrize(
    ("method", "limit", "says"),
    [("paper", 1.0, "only the constrained method"), ("constrained", -1.0, "time_limit must be")],
)
def test_a_time_limit_the_method_cannot_take_is_one_line_exit_2(
    capsys: pytest.CaptureFixture[str], method: str, limit: float, says: str
) -> None:
    assert run_solve(str(SCENARIOS / "example_3d.yaml"), method=method, time_limit=limit) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
