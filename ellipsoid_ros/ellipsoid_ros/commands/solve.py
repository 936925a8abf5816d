"""``ellipsoid solve``: solve one scenario, print the summary, write the tables and figures.

The tables follow ARCHITECTURE: whitespace-separated, one ``#`` header line, one row
per sample; ``q.txt`` and ``Q.txt`` at the ``N + 1`` states, ``u.txt`` and ``U.txt``
at the ``N`` controls (the seed's supplementary tables S1–S4).
"""

from __future__ import annotations

import json
import shutil
import sys
import warnings
from pathlib import Path

import numpy as np

from ..core.errors import EllipsoidError, NoSolutionError, ScenarioError
from ..core.results import CONSTRAINT_KEYS, SolveResult
from ..core.scenario import Scenario, load_scenario
from ..core.solve import solve

EXIT_OK, EXIT_BAD_INPUT, EXIT_NO_SOLUTION = 0, 2, 3


def run_solve(
    scenario_path: str,
    *,
    method: str | None = None,
    integrator: str | None = None,
    out: str | None = None,
    as_json: bool = False,
    time_limit: float | None = None,
) -> int:
    """Solve ``scenario_path``; return 0 (solved, certified or not), 2 (bad input) or 3 (no solution).

    ``time_limit`` (seconds) is the constrained method's option of that name.
    """
    try:
        scenario = load_scenario(scenario_path)
        options: dict[str, float] = {}
        if time_limit is not None:
            if (method or scenario.method) != "constrained":
                raise ScenarioError("--time-limit: only the constrained method takes a time limit")
            options["time_limit"] = time_limit
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = solve(scenario, method=method, integrator=integrator, **options)
    except (ScenarioError, EllipsoidError) as exc:
        print(f"ellipsoid solve: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except NoSolutionError as exc:
        print(f"ellipsoid solve: no solution: {exc}", file=sys.stderr)
        return EXIT_NO_SOLUTION
    for warning in caught:
        print(f"ellipsoid solve: warning: {warning.message}", file=sys.stderr)

    summary = result.summary()
    _print_human(scenario, result)
    if out is not None:
        folder = Path(out)
        written = write_outputs(folder, scenario, result)
        # The scenario beside its tables, so `ellipsoid plot` draws the obstacles and the target too.
        shutil.copyfile(scenario_path, folder / "scenario.yaml")
        (folder / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
        print(f"wrote {len(written) + 2} files to {folder}")
    if as_json:
        print(json.dumps(summary))
    return EXIT_OK


def _print_human(scenario: Scenario, result: SolveResult) -> None:
    c = result.certificate
    print(
        f"{scenario.name}: method {result.method} ({result.integrator}), {result.trajectory.steps} steps, "
        f"{result.iterations} iterations, {result.solve_time_s * 1e3:.1f} ms"
    )
    print(
        f"  target reached: {'yes' if c.reached_target else 'no'} "
        f"(centre error {c.terminal_center_error:.3g}, "
        f"configuration error {c.terminal_configuration_error:.3g})"
    )
    clearance = "no obstacles" if not np.isfinite(c.min_clearance) else f"{c.min_clearance:.4g}"
    print(f"  smallest clearance: {clearance}; cost J_h = {result.cost:.6g}")
    violated = [f"{k} {c.max_violation[k]:.3g}" for k in CONSTRAINT_KEYS if c.max_violation[k] > c.tolerance]
    print(
        f"  certified: {'yes' if c.certified else 'no'}"
        + (f" (violated: {', '.join(violated)})" if violated else "")
    )
    for line in c.failures:
        print(f"    {line}")
    if result.message:
        print(f"  {result.message}")


def write_outputs(folder: Path, scenario: Scenario, result: SolveResult) -> list[Path]:
    """Write ``trajectory.csv``, ``q.txt``, ``Q.txt``, ``u.txt``, ``U.txt`` and the figures."""
    from ..io.figures import ObstacleTrack, write_figures

    folder.mkdir(parents=True, exist_ok=True)
    tr = result.trajectory
    n, m = scenario.n, scenario.m
    N = tr.steps
    Q = tr.Q
    written: list[Path] = []

    def table(name: str, header: list[str], rows: np.ndarray) -> None:
        path = folder / name
        np.savetxt(path, rows, fmt="%.10g", header=" ".join(header), comments="# ")
        written.append(path)

    idx = [(i + 1, j + 1) for i in range(n) for j in range(n)]
    table("q.txt", ["t"] + [f"q_{i + 1}" for i in range(n)], np.column_stack([tr.t, tr.q]))
    table("Q.txt", ["t"] + [f"Q_{i}{j}" for i, j in idx], np.column_stack([tr.t, Q.reshape(N + 1, n * n)]))
    table("u.txt", ["t"] + [f"u_{i + 1}" for i in range(m)], np.column_stack([tr.t[:-1], tr.u]))
    table(
        "U.txt",
        ["t"] + [f"U_{i + 1}{j + 1}" for i in range(m) for j in range(n)],
        np.column_stack([tr.t[:-1], tr.U.reshape(N, m * n)]),
    )

    columns = (
        ["t"]
        + [f"q_{i + 1}" for i in range(n)]
        + [f"Q_{i}{j}" for i, j in idx]
        + [f"X_{i}{j}" for i, j in idx]
        + [f"u_{i + 1}" for i in range(m)]
        + [f"U_{i + 1}{j + 1}" for i in range(m) for j in range(n)]
    )
    controls = np.full((N + 1, m + m * n), np.nan)
    controls[:N, :m] = tr.u
    controls[:N, m:] = tr.U.reshape(N, m * n)
    data = np.column_stack([tr.t, tr.q, Q.reshape(N + 1, -1), tr.X.reshape(N + 1, -1), controls])
    path = folder / "trajectory.csv"
    with path.open("w", encoding="utf-8") as f:
        f.write(",".join(columns) + "\n")
        for row in data:
            f.write(",".join("" if np.isnan(v) else f"{v:.10g}" for v in row) + "\n")
    written.append(path)

    tracks = [
        ObstacleTrack(o.name, tr.t, o.center_at(tr.t, scenario.t0), o.configuration)
        for o in scenario.obstacles
    ]
    target = None if scenario.target is None else (scenario.target.center, scenario.target.configuration)
    written += write_figures(
        folder, tr.t, tr.q, Q, target=target, obstacles=tracks, title=f"{scenario.name} ({result.method})"
    )
    return written
