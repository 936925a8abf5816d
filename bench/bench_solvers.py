"""The solver benchmarks: the project's methods against IPOPT and a compiled Riccati sweep.

Three benches, each a function that returns a JSON-able dict (``bench/run_all.py``
writes them to ``bench/results/`` and renders ``bench/RESULTS.md``):

:func:`bench_paper`
    The paper method (``core.riccati.solve_paper``, ``zoh``) against (a) the numba
    sweep of :mod:`numba_riccati` and (b) IPOPT on the paper's discrete QP
    (:func:`ipopt_baseline.build_paper`). Before timing, the three answers are
    compared (trajectories, ``J_h``, ``V(t0)``) and the bench fails if the numba
    sweep does not agree with the project to rounding.
:func:`bench_constrained`
    The constrained method (``core.ilqr.solve_constrained``) against IPOPT on the
    exact-clearance NLP (:func:`ipopt_baseline.build_constrained`), cold (same
    initial guess) and warm (the project's previous solution after a perturbation,
    for both), on the paper scenario, the 3-D scenario and 1, 5, 20 generated
    obstacles. Both answers are judged by ``core.certificate.certify`` and costed by
    ``core.cost.sampled_cost``. IPOPT gets the project's constraint set (check points
    per step, margin, target set) and a refinement of the same kind as the project's
    (:func:`ipopt_baseline.solve_refined`: a check point added where the path breaks a
    constraint between check points, then solved again from the last solution; the
    solve times are summed), because the certificate bounds the violation along the
    whole continuous path.
:func:`bench_scaling`
    Time against the number of steps ``N`` (paper scenario) for both benches.
:func:`bench_newton`
    The constrained method with its Newton steps (the default) and without them
    (``newton_steps=0``, the augmented-Lagrangian multiplier updates alone) on the bench's
    problems and on generated ones with other seeds: time, iterations, cost, certificate.

Times are medians of repeated runs in one process; ratios are between solvers of
the same run, so a loaded machine slows both (the ratios are what the targets are
about). IPOPT is run with two barrier strategies (its default ``monotone`` and
``adaptive``) and compared against the faster of the two that succeeded, so the
baseline is never handicapped by one unlucky setting.
"""

from __future__ import annotations

import importlib
import math
import os
import statistics
import subprocess
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import ipopt_baseline as ipb
import numba_riccati as nbr
import scenarios as bsc

from ellipsoid_ros.core.dynamics import discretize
from ellipsoid_ros.core.results import CONSTRAINT_KEYS, Trajectory

#: IPOPT barrier strategies tried for every constrained solve (the first is IPOPT's default).
IPOPT_STRATEGIES = ("monotone", "adaptive")

#: Check-point refinement rounds for IPOPT (as the project refines its own; 0 switches it off).
REFINE_ROUNDS = 3

#: IPOPT solves slower than this (seconds) are not refined (bench budget; the table says so).
REFINE_MAX_S = 30.0

#: Solves slower than this (seconds) run once, not ``repeats`` times, to keep `make bench` short.
SLOW_SOLVE_S = 5.0

#: IPOPT's second barrier strategy is skipped only after a default solve slower than this (seconds):
#: on a slow machine the 5 s of ``SLOW_SOLVE_S`` left IPOPT without its faster strategy in half the
#: cases (3-D after the obstacle moved: monotone 10.3 s, where adaptive had been 43 % faster).
SECOND_STRATEGY_MAX_S = 60.0

#: The project's solves of one problem take at least this long in all (and run ``repeats`` times
#: at least, ``PROJECT_MAX_RUNS`` at most), in slices between IPOPT's solves (:class:`_ProjectSampler`):
#: a median of three 30 ms solves would sit inside one slow stretch of a shared machine.
PROJECT_MIN_TOTAL_S = 1.0
PROJECT_MAX_RUNS = 30


def _optional(module: str, name: str) -> Any:
    """``module.name`` if it can be imported (the project's solvers land while the bench is written)."""
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError):
        return None


def interleaved_times(
    functions: list[Callable[[], Any]], repeats: int, min_total: float = 0.0
) -> list[float]:
    """Median wall time of each function, called round robin for ``repeats`` rounds and ``min_total`` s."""
    times: list[list[float]] = [[] for _ in functions]
    started = time.perf_counter()
    rounds = 0
    while rounds < repeats or (time.perf_counter() - started < min_total and rounds < 10_000):
        for function, bucket in zip(functions, times, strict=True):
            t = time.perf_counter()
            function()
            bucket.append(time.perf_counter() - t)
        rounds += 1
    return [statistics.median(bucket) for bucket in times]


def _trajectory(scenario: Any, q: Any, X: Any, u: Any, U: Any) -> Trajectory:
    return Trajectory(t=scenario.times, q=q, X=X, u=u, U=U)


def _judge(scenario: Any, trajectory: Trajectory) -> dict[str, Any]:
    """The project's certificate and ``J_h`` for a trajectory, as a dict (``None`` where not available)."""
    sampled_cost = _optional("ellipsoid_ros.core.cost", "sampled_cost")
    certify = _optional("ellipsoid_ros.core.certificate", "certify")
    out: dict[str, Any] = {"cost": None, "certified": None, "max_violation": None, "min_clearance": None}
    if sampled_cost is not None:
        out["cost"] = float(sampled_cost(scenario, trajectory))
    if certify is not None:
        c = certify(scenario, trajectory)
        out["certified"] = bool(c.certified)
        out["reached_target"] = bool(c.reached_target)
        out["max_violation"] = {k: float(c.max_violation[k]) for k in CONSTRAINT_KEYS}
        out["worst_violation"] = float(max(c.max_violation[k] for k in CONSTRAINT_KEYS))
        out["min_clearance"] = float(c.min_clearance) if math.isfinite(c.min_clearance) else None
        out["failures"] = list(c.failures[:3])
    return out


# --------------------------------------------------------------------------- paper method


def _largest_differences(a: Any, b: Any) -> dict[str, float]:
    """Largest absolute differences of two solutions' ``q, X, u, U`` (anything with those arrays)."""
    return {f"max_abs_{name}": float(np.abs(getattr(a, name) - getattr(b, name)).max()) for name in "qXuU"}


def _paper_case(scenario: Any, repeats: int) -> dict[str, Any]:
    solve_paper = _optional("ellipsoid_ros.core.riccati", "solve_paper")
    if solve_paper is None:
        return {"scenario": bsc.describe(scenario), "error": "core.riccati.solve_paper not available"}
    args = nbr.prepare_inputs(scenario)
    nbr.riccati_sweep(args)  # compile (excluded from timing)
    nbr.riccati_sweep(args)
    project = solve_paper(scenario, certify_result=False)
    compiled = nbr.riccati_sweep(args)
    traj = project.trajectory
    scale = 1.0 + max(float(np.abs(traj.q).max()), float(np.abs(traj.u).max()))
    agreement = {
        **_largest_differences(traj, compiled),
        "cost_rel": abs(project.cost - compiled.cost) / max(1.0, abs(project.cost)),
        "value_rel": abs(float(project.value_at_t0) - compiled.value) / max(1.0, abs(compiled.value)),
    }
    worst = max(
        agreement["max_abs_q"], agreement["max_abs_X"], agreement["max_abs_u"], agreement["max_abs_U"]
    )
    if compiled.failed_step >= 0 or worst > 1e-8 * scale or agreement["cost_rel"] > 1e-9:
        raise AssertionError(f"numba sweep disagrees with solve_paper on {scenario.name}: {agreement}")

    zoh = (args[0], args[1])  # memoised ZOH, as the project memoises dynamics.discretize
    riccati = importlib.import_module("ellipsoid_ros.core.riccati")
    # What the project memoises for repeated (A, B, h): the ZOH pair and matrices built from it alone.
    memos = [getattr(riccati, name) for name in ("_DISCRETIZATIONS", "_PLANTS") if hasattr(riccati, name)]

    def project_uncached() -> None:
        for memo in memos:
            memo.clear()
        solve_paper(scenario, certify_result=False)

    # Interleaved, so that load changes during the run hit every solver alike.
    t_project, t_kernel, t_e2e, t_discretize, t_project_cold, t_e2e_cold = interleaved_times(
        [
            lambda: solve_paper(scenario, certify_result=False),
            lambda: nbr.riccati_sweep(args),
            lambda: nbr.riccati_sweep(nbr.prepare_inputs(scenario, zoh=zoh)),
            lambda: discretize(scenario.A, scenario.B, scenario.h),
            project_uncached,
            lambda: nbr.riccati_sweep(nbr.prepare_inputs(scenario)),
        ],
        repeats,
        min_total=1.0,
    )

    problem = ipb.build_paper(scenario)
    # Cold start for the QP: the initial state held, zero controls (a QP does not care much).
    N = scenario.steps
    q0 = np.repeat(scenario.q0[None], N + 1, axis=0)
    X0 = np.repeat(scenario.X0[None], N + 1, axis=0)
    x0 = ipb.initial_guess_vector(
        problem, q0, X0, np.zeros((N, scenario.m)), np.zeros((N, scenario.m, scenario.n))
    )
    runs = [ipb.solve(problem, x0) for _ in range(max(3, repeats // 10))]
    ipopt = runs[-1]
    ipopt_agreement = {
        **_largest_differences(ipopt, traj),
        "objective_rel": abs(ipopt.objective - project.cost) / max(1.0, abs(project.cost)),
    }
    t_ipopt = statistics.median(r.ipopt_time_s for r in runs)
    t_ipopt_wall = statistics.median(r.wall_time_s for r in runs)
    return {
        "scenario": bsc.describe(scenario),
        "project_s": t_project,
        "numba_kernel_s": t_kernel,
        "numba_end_to_end_s": t_e2e,
        "discretize_s": t_discretize,
        "project_uncached_s": t_project_cold,
        "numba_end_to_end_uncached_s": t_e2e_cold,
        "ratio_uncached_project_over_numba_e2e": t_project_cold / t_e2e_cold,
        "ipopt_s": t_ipopt,
        "ipopt_wall_s": t_ipopt_wall,
        "ipopt_status": ipopt.status,
        "ipopt_iterations": ipopt.iterations,
        "ipopt_build_s": problem.build_time_s,
        "ratio_project_over_numba_e2e": t_project / t_e2e,
        "ratio_project_over_numba_kernel": t_project / t_kernel,
        "ratio_ipopt_over_project": t_ipopt / t_project,
        "cost_project": float(project.cost),
        "value_project": float(project.value_at_t0),
        "cost_numba": compiled.cost,
        "objective_ipopt": ipopt.objective,
        "agreement_numba": agreement,
        "agreement_ipopt": ipopt_agreement,
    }


def bench_paper(repeats: int = 30) -> dict[str, Any]:
    """Paper method vs compiled sweep vs IPOPT QP, on the paper and 3-D scenarios."""
    cases = []
    for scenario in (bsc.paper("paper"), bsc.three_d("paper")):
        try:
            cases.append(_paper_case(scenario, repeats))
        except Exception as exc:  # a failing case is reported, not hidden
            cases.append({"scenario": bsc.describe(scenario), "error": f"{type(exc).__name__}: {exc}"})
            traceback.print_exc()
    return {"bench": "paper", "repeats": repeats, "cases": cases}


# --------------------------------------------------------------------------- constrained method


def cold_start(scenario: Any) -> tuple[Trajectory, str]:
    """The initial guess of the project's constrained solver, and how it was obtained.

    Asks ``core.ilqr`` for it (``initial_guess`` / ``cold_start``) if it exposes one;
    else the paper method's closed loop for the same scenario with ``γ_b = 0`` (the
    LQR path that ignores the obstacles), which is what an iLQR is naturally started
    from.
    """
    for name in ("initial_guess", "cold_start", "initial_trajectory"):
        function = _optional("ellipsoid_ros.core.ilqr", name)
        if function is not None:
            guess = function(scenario)
            trajectory = getattr(guess, "trajectory", guess)
            return trajectory, f"core.ilqr.{name}(scenario)"
    solve_paper = _optional("ellipsoid_ros.core.riccati", "solve_paper")
    paper = solve_paper(scenario.replace(method="paper"), certify_result=False)
    return paper.trajectory, "paper-method (LQR, γ_b = 0) closed loop"


def _same_cold_start(scenario: Any, guess: Trajectory) -> float | None:
    """Largest difference between ``guess``'s controls and the project's own first iterate, if reachable.

    ``core.ilqr`` starts from the unconstrained optimum (one exact DP step from zero
    controls), which is the paper method with ``γ_b = 0``; this checks it (private API,
    so ``None`` if it moved).
    """
    try:
        from ellipsoid_ros.core import ilqr
        from ellipsoid_ros.core.constraints import from_vector

        w = ilqr._unconstrained_controls(ilqr._problem(scenario, ilqr.ConstrainedOptions()))
        u, U = from_vector(w, scenario.m, scenario.n)
        return float(max(np.abs(u - guess.u).max(), np.abs(U - guess.U).max()))
    except Exception:
        return None


def _ipopt_runs(
    scenario: Any,
    guess: Trajectory,
    repeats: int,
    problems: dict[str, Any] | None = None,
    refine: bool = True,
    between: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """IPOPT from ``guess`` with each barrier strategy; the best successful one is ``best``.

    ``between`` runs after every IPOPT solve (the project's solves, interleaved with IPOPT's).
    """
    out: dict[str, Any] = {"strategies": {}}
    problems = problems if problems is not None else {}
    for strategy in IPOPT_STRATEGIES:
        if strategy != IPOPT_STRATEGIES[0]:
            first = out["strategies"][IPOPT_STRATEGIES[0]]
            if first["success"] and first["ipopt_s"] > SECOND_STRATEGY_MAX_S:
                # A slow but successful default solve is not retried (bench budget); noted in the table.
                out["skipped"] = f"{strategy}: not run (default succeeded in {first['ipopt_s']:.0f} s)"
                continue
        options = {"ipopt.mu_strategy": strategy}
        problem = problems.get(strategy)
        if problem is None:
            problem = ipb.build_constrained(scenario, options=options)
            problems[strategy] = problem
        else:
            problem = ipb.with_obstacles_moved(problem, scenario)

        def build(extra: tuple[tuple[int, float], ...], options: dict[str, Any] = options) -> Any:
            return ipb.build_constrained(scenario, extra_points=extra, options=options)

        start = (guess.q, guess.X, guess.u, guess.U)
        runs = []
        for _ in range(repeats):
            runs.append(
                ipb.solve_refined(
                    build,
                    problem,
                    start,
                    rounds=REFINE_ROUNDS if refine else 0,
                    max_first_solve_s=REFINE_MAX_S,
                )
            )
            if between is not None:
                between()
            if runs[0][0].ipopt_time_s >= SLOW_SOLVE_S:
                break
        r, info = runs[-1]
        judged = _judge(scenario, _trajectory(scenario, r.q, r.X, r.u, r.U))
        out["strategies"][strategy] = {
            "status": r.status,
            "success": r.success,
            "iterations": r.iterations,
            "ipopt_s": statistics.median(x[0].ipopt_time_s for x in runs),
            "wall_s": statistics.median(x[0].wall_time_s for x in runs),
            "runs": len(runs),
            "build_s": problem.build_time_s,
            "objective": r.objective,
            "variables": problem.n_variables,
            "constraints": problem.n_constraints,
            **info,
            **judged,
        }
    ok = {k: v for k, v in out["strategies"].items() if v["success"]}
    pool = ok or out["strategies"]
    out["best"] = min(pool, key=lambda k: pool[k]["ipopt_s"])
    return out


class _ProjectSampler:
    """The project's solve of one problem, timed in slices between IPOPT's solves.

    IPOPT's solves of one problem take 0.4–60 s, the project's 15–500 ms: timed one after the
    other, a slow stretch of this shared machine would hit one side only. Each call solves for
    about ``slice_s`` (at least once); :func:`_project_run` takes the samples and tops them up.
    """

    def __init__(self, solve_constrained: Any, scenario: Any, warm_start: Any, slice_s: float) -> None:
        self.solve_constrained = solve_constrained
        self.scenario = scenario
        self.warm_start = warm_start
        self.slice_s = slice_s
        self.times: list[float] = []
        self.result: Any = None

    def solve_once(self) -> None:
        started = time.perf_counter()
        self.result = self.solve_constrained(self.scenario, warm_start=self.warm_start)
        self.times.append(time.perf_counter() - started)

    def __call__(self) -> None:
        began = time.perf_counter()
        while len(self.times) < PROJECT_MAX_RUNS:
            self.solve_once()
            if self.times[-1] > SLOW_SOLVE_S or time.perf_counter() - began >= self.slice_s:
                break


def _both(first: _ProjectSampler | None, second: _ProjectSampler | None) -> Callable[[], None] | None:
    """One ``between`` for :func:`_ipopt_runs` that runs a slice of each sampler (``None``: none)."""
    if first is None or second is None:
        return None

    def run() -> None:
        first()
        second()

    return run


def _sampler(solve_constrained: Any, scenario: Any, repeats: int, warm_start: Any = None) -> _ProjectSampler:
    """A :class:`_ProjectSampler` whose slices add up to ``PROJECT_MIN_TOTAL_S`` over IPOPT's solves."""
    solves = len(IPOPT_STRATEGIES) * max(1, repeats)
    return _ProjectSampler(solve_constrained, scenario, warm_start, PROJECT_MIN_TOTAL_S / solves)


def _project_run(
    solve_constrained: Any,
    scenario: Any,
    repeats: int,
    warm_start: Any = None,
    sampled: _ProjectSampler | None = None,
) -> tuple[dict[str, Any], Any]:
    sampler = sampled or _ProjectSampler(solve_constrained, scenario, warm_start, slice_s=0.0)
    times = sampler.times
    while len(times) < repeats or (sum(times) < PROJECT_MIN_TOTAL_S and len(times) < PROJECT_MAX_RUNS):
        if times and times[-1] > SLOW_SOLVE_S:
            break
        sampler.solve_once()
    result = sampler.result
    assert result is not None
    judged = _judge(scenario, result.trajectory)
    return {
        "time_s": statistics.median(times),
        "runs": len(times),
        "reported_solve_time_s": float(result.solve_time_s),
        "converged": bool(result.converged),
        "iterations": int(result.iterations),
        "message": result.message,
        "own_cost": float(result.cost),
        "warm_multipliers": result.details.get("warm_multipliers"),
        # Check points beyond the regular ones: added where the certificate failed (or taken over
        # from the warm start).
        "extra_check_points": int(result.details.get("extra_check_points", 0)),
        **judged,
    }, result


def _compare(project: dict[str, Any], ipopt: dict[str, Any]) -> dict[str, Any]:
    best = ipopt["strategies"][ipopt["best"]]
    out: dict[str, Any] = {"ipopt_strategy": ipopt["best"]}
    if project.get("time_s"):
        out["time_ratio_ipopt_over_project"] = best["ipopt_s"] / project["time_s"]
        out["wall_ratio_ipopt_over_project"] = best["wall_s"] / project["time_s"]
    if project.get("cost") is not None and best.get("cost") is not None:
        out["cost_ratio_project_over_ipopt"] = project["cost"] / best["cost"]
    return out


def _constrained_case(name: str, scenario: Any, repeats: int, perturb: bool = True) -> dict[str, Any]:
    solve_constrained = _optional("ellipsoid_ros.core.ilqr", "solve_constrained")
    guess, guess_source = cold_start(scenario)
    case: dict[str, Any] = {"name": name, "scenario": bsc.describe(scenario), "initial_guess": guess_source}
    case["initial_guess_vs_project"] = _same_cold_start(scenario, guess)
    problems: dict[str, Any] = {}
    cold = None if solve_constrained is None else _sampler(solve_constrained, scenario, repeats)
    case["cold"] = {"ipopt": _ipopt_runs(scenario, guess, repeats, problems, between=cold)}
    previous = None
    if solve_constrained is None:
        case["cold"]["project"] = {"error": "core.ilqr.solve_constrained not available"}
    else:
        project, previous = _project_run(solve_constrained, scenario, repeats, sampled=cold)
        case["cold"]["project"] = project
        case["cold"]["compare"] = _compare(project, case["cold"]["ipopt"])
    if not perturb:
        return case
    # Warm starts: the project's previous solution (else IPOPT's best) after a perturbation.
    if previous is not None:
        warm_guess = previous.trajectory
        warm_source = "project's cold solution"
    else:
        warm_guess = guess
        warm_source = "cold initial guess (project solver not available)"
    perturbations = [
        ("obstacle moved 0.15 across the path", bsc.moved_obstacle(scenario), problems, warm_guess),
        # What a replan of a moving obstacle sees: the obstacle a little further into the path.
        (
            f"obstacle moved {INTO_PATH} into the path",
            bsc.moved_obstacle(scenario, shift=-INTO_PATH),
            problems,
            warm_guess,
        ),
    ]
    case["warm"] = []
    if scenario.n == 2:
        try:
            added = bsc.added_obstacle(scenario)
            perturbations.append(("obstacle added near the path", added, None, warm_guess))
        except RuntimeError as exc:  # no free place (dense obstacle sets): say so in the table
            case["warm_skipped"] = str(exc)
    if previous is not None:
        # What the planner does between replans: the same problem from a later state on the plan.
        shifted, tail = bsc.shifted(scenario, previous.trajectory, SHIFT_STEPS)
        perturbations.append((f"replan {SHIFT_STEPS} steps in (time shift)", shifted, None, tail))
    for label, perturbed, reuse, start in perturbations:
        entry: dict[str, Any] = {"perturbation": label, "initial_guess": warm_source}
        warm = cold = None
        if solve_constrained is not None:
            warm = _sampler(solve_constrained, perturbed, repeats, previous)
            # The same perturbed problem solved cold, for the warm start's own gain; its slices
            # run beside the warm start's, so that both see the same stretches of the machine.
            cold = _sampler(solve_constrained, perturbed, repeats)
        problems_warm = dict(reuse) if reuse else None
        entry["ipopt"] = _ipopt_runs(perturbed, start, repeats, problems_warm, between=_both(warm, cold))
        if solve_constrained is not None:
            project, _ = _project_run(
                solve_constrained, perturbed, repeats, warm_start=previous, sampled=warm
            )
            entry["project"] = project
            entry["compare"] = _compare(project, entry["ipopt"])
            entry["project_cold"], _ = _project_run(solve_constrained, perturbed, repeats, sampled=cold)
        case["warm"].append(entry)
    return case


INTO_PATH = bsc.INTO_PATH

#: Steps into the plan at which the time-shift warm start replans (a fifth of N = 100).
SHIFT_STEPS = 20


#: Cases of the constrained bench run from a cold start only (see :func:`bench_constrained`).
COLD_ONLY = ("20 obstacles",)


def constrained_cases(quick: bool = False) -> list[tuple[str, Any]]:
    """The scenarios of the constrained bench, in table order (``quick``: the first three)."""
    cases = [
        ("paper", bsc.paper("constrained")),
        ("3-D", bsc.three_d("constrained")),
        ("1 obstacle", bsc.generated_obstacles(1)),
        ("5 obstacles", bsc.generated_obstacles(5)),
        ("20 obstacles", bsc.generated_obstacles(20)),
    ]
    only = os.environ.get("BENCH_CASES")  # e.g. "paper,3-D": a subset, for reruns
    if only:
        cases = [c for c in cases if c[0] in only.split(",")]
    return cases[:3] if quick else cases


def bench_constrained(repeats: int = 3, quick: bool = False) -> dict[str, Any]:
    """Constrained method vs IPOPT, cold and warm, on every case of :func:`constrained_cases`."""
    cases = []
    for name, scenario in constrained_cases(quick):
        # 20 obstacles: cold only. Its warm starts (IPOPT past 30 min with refinement) would
        # take the bench far over its budget; the table says the case is cold only.
        perturb = name not in COLD_ONLY
        try:
            cases.append(_constrained_case(name, scenario, repeats, perturb=perturb))
        except Exception as exc:
            cases.append({"name": name, "error": f"{type(exc).__name__}: {exc}"})
            traceback.print_exc()
        print(f"constrained: {name} done", file=sys.stderr, flush=True)
    return {"bench": "constrained", "repeats": repeats, "cases": cases}


# --------------------------------------------------------------------------- scaling


def bench_scaling(steps: tuple[int, ...] = (50, 100, 200, 400), repeats: int = 3) -> dict[str, Any]:
    """Time against ``N`` on the paper scenario: paper method / numba / IPOPT QP, and constrained / IPOPT."""
    paper_rows = []
    constrained_rows = []
    for N in steps:
        try:
            paper_rows.append(_paper_case(bsc.paper("paper", steps=N), max(10, repeats * 5)))
        except Exception as exc:
            paper_rows.append({"scenario": {"steps": N}, "error": f"{type(exc).__name__}: {exc}"})
        try:
            constrained_rows.append(
                _constrained_case(f"paper N={N}", bsc.paper("constrained", steps=N), repeats, perturb=False)
            )
        except Exception as exc:
            constrained_rows.append({"name": f"paper N={N}", "error": f"{type(exc).__name__}: {exc}"})
        print(f"scaling: N={N} done", file=sys.stderr, flush=True)
    return {"bench": "scaling", "repeats": repeats, "paper": paper_rows, "constrained": constrained_rows}


# --------------------------------------------------------------------------- Newton steps on and off


#: Seeds of the extra generated scenarios of :func:`bench_newton` (others than the main bench's).
NEWTON_SEEDS = tuple(range(1000, 1006))


def bench_newton(
    counts: tuple[int, ...] = (1, 3, 5, 10), seeds: tuple[int, ...] = NEWTON_SEEDS, repeats: int = 3
) -> dict[str, Any]:
    """``solve_constrained`` with and without its Newton steps, cold, on the same problems."""
    from ellipsoid_ros.core.ilqr import solve_constrained

    problems = [("paper", bsc.paper("constrained")), ("3-D", bsc.three_d("constrained"))]
    problems += [
        (f"{count} obstacle{'' if count == 1 else 's'}, seed {seed}", bsc.generated_obstacles(count, seed))
        for count in counts
        for seed in seeds
    ]
    rows = []
    for name, scenario in problems:
        row: dict[str, Any] = {"name": name}
        for label, options in (("newton", {}), ("al_only", {"newton_steps": 0})):
            times = []
            for _ in range(repeats):
                started = time.perf_counter()
                result = solve_constrained(scenario, **options)
                times.append(time.perf_counter() - started)
            row[label] = {
                "time_s": statistics.median(times),
                "iterations": int(result.iterations),
                "certified": bool(result.certificate.certified),
                "objective": float(result.details["objective"]),
            }
        rows.append(row)
        print(f"newton: {name} done", file=sys.stderr, flush=True)
    return {"bench": "newton", "repeats": repeats, "rows": rows}


#: ``blas_threads`` settings of the busy-machine bench: the solver's default and OpenBLAS's own.
BUSY_SETTINGS: tuple[tuple[str, int | None], ...] = (("one thread", 1), ("OpenBLAS default", None))


def _spinners(count: int) -> list[subprocess.Popen[bytes]]:
    """``count`` processes that each keep a core busy (pure Python, no BLAS) until killed."""
    return [
        subprocess.Popen([sys.executable, "-c", "while True:\n    pass"], stdin=subprocess.DEVNULL)
        for _ in range(count)
    ]


def bench_busy(repeats: int = 9) -> dict[str, Any]:
    """Cold constrained solves with ``blas_threads=1`` and ``None``, on an idle and on a busy machine.

    Busy: ``cpu_count − 1`` processes spin (at least one), so that the solve has one core
    and OpenBLAS's other threads compete for the rest. The two settings alternate run by
    run, so that both see the same stretches of the machine.
    """
    from ellipsoid_ros.core.blas import openblas_libraries
    from ellipsoid_ros.core.ilqr import solve_constrained

    problems = [("paper", bsc.paper("constrained")), ("3-D", bsc.three_d("constrained"))]
    spin = max(1, (os.cpu_count() or 2) - 1)
    rows = []
    for machine in ("idle", "busy"):
        procs = _spinners(spin) if machine == "busy" else []
        try:
            time.sleep(0.5 if procs else 0.0)
            for name, scenario in problems:
                times: dict[str, list[float]] = {label: [] for label, _ in BUSY_SETTINGS}
                results: dict[str, Any] = {}
                for _label, threads in BUSY_SETTINGS:
                    solve_constrained(scenario, blas_threads=threads)  # warm-up (first-call costs)
                for _ in range(repeats):
                    for label, threads in BUSY_SETTINGS:
                        started = time.perf_counter()
                        results[label] = solve_constrained(scenario, blas_threads=threads)
                        times[label].append(time.perf_counter() - started)
                rows.append(
                    {
                        "machine": machine,
                        "name": name,
                        **{
                            label: {
                                "median_s": statistics.median(times[label]),
                                "max_s": max(times[label]),
                                "iterations": int(results[label].iterations),
                                "certified": bool(results[label].certificate.certified),
                                "objective": float(results[label].details["objective"]),
                            }
                            for label, _ in BUSY_SETTINGS
                        },
                    }
                )
                print(f"busy: {machine} {name} done", file=sys.stderr, flush=True)
        finally:
            for proc in procs:
                proc.kill()
                proc.wait()
    return {
        "bench": "busy",
        "repeats": repeats,
        "spinners": spin,
        "openblas": [lib.path for lib in openblas_libraries()],
        "rows": rows,
    }
