"""Entry point of ``make bench``: run every benchmark, write ``bench/results/*.json``, render ``RESULTS.md``.

Usage::

    .venv/bin/python bench/run_all.py            # everything (what `make bench` runs)
    .venv/bin/python bench/run_all.py --quick    # fewer repeats and steps, for a smoke test
    .venv/bin/python bench/run_all.py --render   # only re-render RESULTS.md from bench/results/

Each bench runs in its own child process (``--child NAME``), so one crash does not
lose the others and the environment of a child can differ: the paper bench runs a
second time with ``OPENBLAS_NUM_THREADS=1`` because, on small matrices, the
thread start-up of the BLAS that SciPy ships can dominate a millisecond solve. The
environment (command, date, machine, load, BLAS, versions) goes to
``bench/results/environment.json`` and into the page.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
RESULTS_DIR = HERE / "results"
RESULTS_MD = HERE / "RESULTS.md"
RECORDER_BENCH = HERE / "bench_recorder.py"

#: Targets of the issue (ratios measured in the same run).
TARGET_CONSTRAINED_SPEEDUP = 20.0
TARGET_PAPER_VS_NUMBA = 3.0
TARGET_PAPER_VS_IPOPT = 100.0
#: "Equal cost": within this relative difference (both solvers stop at constraint violations ~1e-6).
COST_RTOL = 1e-5


# --------------------------------------------------------------------------- environment


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _blas_info() -> Any:
    try:
        from threadpoolctl import threadpool_info

        return {"source": "threadpoolctl", "pools": threadpool_info()}
    except ImportError:
        pass
    import numpy as np

    try:
        config = np.show_config(mode="dicts")
        deps = config.get("Build Dependencies", {}) if isinstance(config, dict) else {}
        return {"source": "numpy.show_config", "blas": deps.get("blas"), "lapack": deps.get("lapack")}
    except Exception as exc:  # numpy's config layout is not an API; record what happened
        return {"source": "numpy.show_config", "error": str(exc)}


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in ("numpy", "scipy", "casadi", "numba", "llvmlite"):
        try:
            module = __import__(name)
            out[name] = str(getattr(module, "__version__", "?"))
        except ImportError:
            out[name] = "not installed"
    return out


def _git() -> dict[str, Any]:
    def run(*args: str) -> str:
        try:
            return subprocess.run(
                ["git", *args], cwd=REPO, capture_output=True, text=True, check=False
            ).stdout.strip()
        except OSError:
            return ""

    return {"commit": run("rev-parse", "HEAD"), "dirty_files": len(run("status", "--porcelain").splitlines())}


def environment(command: str) -> dict[str, Any]:
    """What a reader needs to judge and rerun the numbers."""
    try:
        meminfo = Path("/proc/meminfo").read_text().splitlines()[0]
    except OSError:
        meminfo = "unknown"
    return {
        "command": command,
        "date_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
        "nproc": os.cpu_count(),
        "cpu_model": _cpu_model(),
        "memory": meminfo,
        "platform": platform.platform(),
        "load_average_start": list(os.getloadavg()),
        "env": {
            k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OPENBLAS_CORETYPE", "OMP_NUM_THREADS")
        },
        "versions": _versions(),
        "blas": _blas_info(),
        "git": _git(),
    }


# --------------------------------------------------------------------------- children


#: ``default``: a child leaves glibc's allocator as it is (the heap bench's comparison).
HEAP_ENV = "ELLIPSOID_BENCH_HEAP"
#: Rounds of the heap bench: its two children run alternately, so load changes hit both.
HEAP_ROUNDS = 3


def _heap() -> str:
    """Keep freed memory in this child, as the planner node does (unless ``HEAP_ENV`` says not)."""
    if os.environ.get(HEAP_ENV) == "default":
        return f"allocator defaults ({HEAP_ENV}=default)"
    try:
        from ellipsoid_ros.core.heap import keep_freed_memory
    except ImportError:
        return "allocator defaults (ellipsoid_ros.core.heap not available)"
    return str(keep_freed_memory())


def _child(name: str, out: Path, quick: bool) -> int:
    sys.path.insert(0, str(HERE))
    heap = _heap()
    started = time.perf_counter()
    if name.startswith("heap"):
        # (first: without CasADi's and numba's imports, as in the planner's solver process)
        import bench_heap

        result = bench_heap.bench_heap(repeats=10 if quick else 30)
        return _write_child(result, heap, started, out)
    import bench_solvers as bs

    if name.startswith("paper"):
        result = bs.bench_paper(repeats=10 if quick else 30)
    elif name == "constrained":
        result = bs.bench_constrained(repeats=1 if quick else 3, quick=quick)
    elif name == "newton":
        result = bs.bench_newton(counts=(1, 5) if quick else (1, 3, 5, 10), repeats=1 if quick else 3)
    elif name == "busy":
        result = bs.bench_busy(repeats=3 if quick else 9)
    elif name == "scaling":
        result = bs.bench_scaling(
            steps=(50, 100) if quick else (50, 100, 200, 400), repeats=1 if quick else 3
        )
    else:
        raise SystemExit(f"unknown bench {name!r}")
    return _write_child(result, heap, started, out)


def _write_child(result: dict[str, Any], heap: str, started: float, out: Path) -> int:
    result["elapsed_s"] = time.perf_counter() - started
    result["load_average_end"] = list(os.getloadavg())
    result["env"] = {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", HEAP_ENV)}
    result["heap"] = heap
    out.write_text(json.dumps(result, indent=1, default=str) + "\n")
    return 0


def _run_child(name: str, quick: bool, extra_env: dict[str, str] | None = None) -> dict[str, Any]:
    out = RESULTS_DIR / f"{name}.json"
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", name, "--out", str(out)]
    if quick:
        cmd.append("--quick")
    env = {**os.environ, **(extra_env or {})}
    started = time.perf_counter()
    print(f"[bench] {name} ...", flush=True)
    proc = subprocess.run(cmd, cwd=REPO, env=env, check=False)
    elapsed = time.perf_counter() - started
    print(f"[bench] {name}: exit {proc.returncode} after {elapsed:.0f} s", flush=True)
    return {"name": name, "returncode": proc.returncode, "elapsed_s": elapsed, "extra_env": extra_env or {}}


def _baseline_tests() -> dict[str, Any]:
    """``pytest tests/bench`` first: the baselines must be right before they are timed."""
    print("[bench] tests/bench (the baselines' correctness) ...", flush=True)
    started = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/bench"],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=False,
    )
    tail = proc.stdout.strip().splitlines()[-1:] or [""]
    print(f"[bench] tests/bench: {tail[0]}", flush=True)
    if proc.returncode != 0:
        print(proc.stdout[-4000:], file=sys.stderr)
    return {"returncode": proc.returncode, "summary": tail[0], "elapsed_s": time.perf_counter() - started}


def _run_recorder_bench() -> dict[str, Any]:
    """Run ``bench/bench_recorder.py`` (another helper's) if it exists; keep its output for the page."""
    if not RECORDER_BENCH.exists():
        return {"present": False}
    started = time.perf_counter()
    print("[bench] recorder ...", flush=True)
    proc = subprocess.run(
        [sys.executable, str(RECORDER_BENCH)], cwd=REPO, capture_output=True, text=True, check=False
    )
    info = {
        "present": True,
        "returncode": proc.returncode,
        "elapsed_s": time.perf_counter() - started,
        "stdout_tail": proc.stdout[-6000:],
        "stderr_tail": proc.stderr[-2000:],
    }
    (RESULTS_DIR / "recorder_run.json").write_text(json.dumps(info, indent=1) + "\n")
    print(f"[bench] recorder: exit {proc.returncode}", flush=True)
    return info


# --------------------------------------------------------------------------- rendering


def _load(name: str) -> Any:
    path = RESULTS_DIR / f"{name}.json"
    return json.loads(path.read_text()) if path.exists() else None


def _ms(seconds: Any) -> str:
    if seconds is None:
        return "—"
    seconds = float(seconds)
    if seconds < 1e-3:
        return f"{seconds * 1e3:.3f}"
    if seconds < 1.0:
        return f"{seconds * 1e3:.1f}"
    return f"{seconds * 1e3:.0f}"


def _x(value: Any, digits: int = 1) -> str:
    return "—" if value is None else f"{float(value):.{digits}f}×"


def _num(value: Any, fmt: str = ".6g") -> str:
    return "—" if value is None else format(float(value), fmt)


def _met(ok: bool | None) -> str:
    return "n/a" if ok is None else ("**met**" if ok else "**missed**")


def _violation(judged: dict[str, Any]) -> str:
    if judged.get("worst_violation") is None:
        return "—"
    cert = "certified" if judged.get("certified") else "not certified"
    return f"{judged['worst_violation']:.1e} ({cert})"


def _paper_section(data: Any, title: str) -> list[str]:
    if data is None:
        return [f"### {title}", "", "Not run.", ""]
    lines = [
        f"### {title}",
        "",
        f"Median of ≥ {data['repeats']} runs (≥ 0.5 s in total per solver); IPOPT: median of 3 solves, "
        "IPOPT's own `t_wall_total`. Project = `solve_paper(scenario, certify_result=False)` (sweep, "
        "closed loop, `J_h`, `V(t0)`, from the `Scenario`). Numba end-to-end = `prepare_inputs` (obstacle "
        "centres on the grid, weights) + the compiled sweep, rollout and `J_h`; numba kernel = the compiled "
        "part alone. The project memoises, for repeated `(A, B, h)`, `dynamics.discretize` and the "
        "constant matrices of its scan built from `(A_d, B_d, h)` alone (nothing that depends on the "
        "weights, the obstacles or the target), so numba end-to-end gets the same memoised "
        "`(A_d, B_d)`; `discretize ms` is what one uncached call (`scipy.linalg.expm` of the block "
        "matrix) costs, for reference — with SciPy's OpenBLAS on its default threads it can take "
        "milliseconds on a loaded machine (thread wake-ups). `uncached` = both with nothing memoised "
        "(the project's memos cleared before every call, numba's `prepare_inputs` discretising). All "
        "are timed round robin, so load changes hit them alike.",
        "",
        "| scenario | N | project ms | numba e2e ms | numba kernel ms | discretize ms | "
        "uncached: project / numba e2e ms | IPOPT QP ms | project / numba e2e "
        f"(target ≤ {TARGET_PAPER_VS_NUMBA:g}×) | project / numba kernel | IPOPT / project "
        f"(target ≥ {TARGET_PAPER_VS_IPOPT:g}×) | J_h project | J_h IPOPT | max traj. diff numba, IPOPT |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for case in data["cases"]:
        sc = case["scenario"]
        if "error" in case:
            lines.append(f"| {sc.get('name', '?')} | {sc.get('steps', '?')} | error: {case['error']} |")
            continue
        r1 = case["ratio_project_over_numba_e2e"]
        r2 = case["ratio_project_over_numba_kernel"]
        r3 = case["ratio_ipopt_over_project"]
        dn = max(v for k, v in case["agreement_numba"].items() if k.startswith("max_abs"))
        di = max(v for k, v in case["agreement_ipopt"].items() if k.startswith("max_abs"))
        lines.append(
            f"| {sc['name']} | {sc['steps']} | {_ms(case['project_s'])} | "
            f"{_ms(case['numba_end_to_end_s'])} | {_ms(case['numba_kernel_s'])} | "
            f"{_ms(case.get('discretize_s'))} | "
            f"{_ms(case.get('project_uncached_s'))} / {_ms(case.get('numba_end_to_end_uncached_s'))} | "
            f"{_ms(case['ipopt_s'])} | "
            f"{_x(r1)} {_met(r1 <= TARGET_PAPER_VS_NUMBA)} | {_x(r2)} | "
            f"{_x(r3, 2)} {_met(r3 >= TARGET_PAPER_VS_IPOPT)} | {_num(case['cost_project'], '.10g')} | "
            f"{_num(case['objective_ipopt'], '.10g')} | {dn:.1e}, {di:.1e} |"
        )
    lines.append("")
    return lines


def _constrained_row(name: str, kind: str, entry: dict[str, Any]) -> str:
    ipopt = entry["ipopt"]
    best = ipopt["strategies"][ipopt["best"]]
    project = entry.get("project", {})
    cmp_ = entry.get("compare", {})
    if "error" in project:
        p_time = p_cost = p_viol = p_iter = "—"
        note = project["error"]
    else:
        p_time = _ms(project.get("time_s"))
        p_cost = _num(project.get("cost"), ".6f")
        p_viol = _violation(project)
        p_iter = str(project.get("iterations", "—"))
        notes = [] if project.get("converged") else ["not converged"]
        if project.get("extra_check_points"):
            notes.append(f"project: +{project['extra_check_points']} check points")
        note = "; ".join(notes)
    ratio = cmp_.get("time_ratio_ipopt_over_project")
    cost_ratio = cmp_.get("cost_ratio_project_over_ipopt")
    speed_ok = None if ratio is None else ratio >= TARGET_CONSTRAINED_SPEEDUP
    cost_ok = None if cost_ratio is None else cost_ratio <= 1.0 + COST_RTOL
    viol_ok = None if project.get("certified") is None else bool(project.get("certified"))
    strategies = ", ".join(
        f"{k}: {_ms(v['ipopt_s'])} ms/{v['iterations']} it"
        + ("" if v["success"] else f" ({v['status']})")
        + (
            f", +{sum(v['points_added'])} points in {v['refinement_rounds']} refinements"
            if v.get("points_added")
            else ""
        )
        for k, v in ipopt["strategies"].items()
    )
    if ipopt.get("skipped"):
        strategies += f"; {ipopt['skipped']}"
    return (
        f"| {name} | {kind} | {p_time} | {p_iter} | {_ms(best['ipopt_s'])} ({ipopt['best']}) | "
        f"{_x(ratio)} {_met(speed_ok)} | {p_cost} | {_num(best.get('cost'), '.6f')} | "
        f"{_num(cost_ratio, '.7f')} {_met(cost_ok)} | {p_viol} {_met(viol_ok)} | {_violation(best)} | "
        f"{strategies} | {note} |"
    )


_CONSTRAINED_HEADER = [
    "| case | start | project ms | project it | IPOPT ms (strategy) | IPOPT / project time "
    f"(target ≥ {TARGET_CONSTRAINED_SPEEDUP:g}×) | J_h project | J_h IPOPT | cost ratio project / IPOPT "
    f"(target ≤ 1 + {COST_RTOL:g}) | project worst violation (target: none) | IPOPT worst violation | "
    "IPOPT runs | note |",
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
]


def _constrained_section(data: Any) -> list[str]:
    if data is None:
        return ["### Constrained method vs IPOPT", "", "Not run.", ""]
    lines = [
        "### Constrained method vs IPOPT (exact clearance), cold and warm",
        "",
        f"Median of {data['repeats']} runs each (a solve over 5 s runs once); the project's solves "
        "run in slices between IPOPT's solves, about 1 s in all (at least 3, at most 30 solves; `runs` "
        "in the results file), so that a slow stretch of this shared machine hits both sides. "
        "Project = `core.ilqr.solve_constrained` (wall time of the "
        "call); IPOPT = its own `t_wall_total`, the faster of its `monotone` (default) and `adaptive` "
        "barrier strategies among those that succeeded (both listed), with check-point refinement like the "
        "project's (a point added where the path breaks a constraint between check points, solved again "
        "from the last solution; the times of all its solves are summed, rebuilds are not). "
        "Costs are `core.cost.sampled_cost`, "
        "violations `core.certificate.certify` (largest of the five constraint violations, in length "
        "units, between samples too), for both solvers. Warm: both start from the project's cold "
        "solution of the unperturbed problem. The note says how many check points the project "
        "added (it searches for them only where the certificate of its converged point fails).",
        "",
        *_CONSTRAINED_HEADER,
    ]
    guesses = set()
    for case in data["cases"]:
        if "error" in case:
            lines.append(f"| {case['name']} | error: {case['error']} |")
            continue
        guesses.add(case.get("initial_guess", "?"))
        lines.append(_constrained_row(case["name"], "cold", case["cold"]))
        for entry in case.get("warm", []):
            lines.append(_constrained_row(case["name"], f"warm: {entry['perturbation']}", entry))
        if case.get("warm_skipped"):
            lines.append(f"| {case['name']} | warm: obstacle added | not run: {case['warm_skipped']} |")
        if not case.get("warm") and not case.get("warm_skipped"):
            lines.append(f"| {case['name']} | warm | not run: cold only (`make bench` time budget) |")
    diffs = [c.get("initial_guess_vs_project") for c in data["cases"] if "error" not in c]
    known = [d for d in diffs if d is not None]
    same = (
        f" It equals the project's own first iterate to {max(known):.1e} (largest control difference)."
        if known
        else ""
    )
    lines += ["", f"Cold initial guess (both solvers): {'; '.join(sorted(guesses))}.{same}", ""]
    lines += _warm_against_cold(data)
    return lines


def _warm_against_cold(data: Any) -> list[str]:
    """The project's warm starts against its own cold solve of the same perturbed problem."""
    rows = []
    for case in data["cases"]:
        for entry in case.get("warm", []) if "error" not in case else []:
            warm, cold = entry.get("project", {}), entry.get("project_cold", {})
            if not warm.get("time_s") or not cold.get("time_s"):
                continue
            cost = (
                f"{(warm['cost'] / cold['cost'] - 1.0) * 100:+.3f} %"
                if warm.get("cost") and cold.get("cost")
                else "—"
            )
            certified = " / ".join("yes" if r.get("certified") else "no" for r in (warm, cold))
            rows.append(
                f"| {case['name']} | {entry['perturbation']} | "
                f"{_ms(warm['time_s'])} / {warm.get('iterations')} | "
                f"{_ms(cold['time_s'])} / {cold.get('iterations')} | "
                f"{_x(cold['time_s'] / warm['time_s'])} | {cost} | {certified} | "
                f"{warm.get('warm_multipliers') or '— (not recorded)'} |"
            )
    if not rows:
        return []
    return [
        "### Warm starts against a cold solve of the same problem (project)",
        "",
        "The perturbed problem of each warm row above, solved by the project warm (from its previous "
        "solution) and cold (from the unconstrained optimum), both in slices between IPOPT's solves "
        "of the row, side by side (medians as above). A warm start keeps the multipliers "
        "while the constraints they hold are still the active ones (`kept`); keeps them and starts "
        "with the Newton steps when nothing is violated but some of them sit on constraints gone "
        "inactive (`kept, Newton first`: an obstacle moved away); keeps them for a new contact that "
        "is shallow (`kept, shallow contact`: an obstacle moved a little into the path); otherwise "
        "(a deep new contact, as an obstacle added onto the path) it starts from the previous "
        "controls alone (`dropped`; `core.ilqr.ConstrainedOptions.warm_multiplier_violation`). "
        "The last column is "
        'the warm solve\'s `details["warm_multipliers"]`.',
        "",
        "| case | perturbation | warm ms / it | cold ms / it | cold / warm time | warm cost vs cold | "
        "certified warm / cold | multipliers |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]


def _scaling_section(data: Any) -> list[str]:
    if data is None:
        return ["### Scaling", "", "Not run.", ""]
    lines = [
        "### Scaling with the number of steps N (paper scenario)",
        "",
        "| N | paper: project ms | paper: numba kernel ms | paper: IPOPT QP ms | constrained: project ms | "
        "constrained: IPOPT ms | IPOPT / project (constrained) | IPOPT variables |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for paper, cons in zip(data["paper"], data["constrained"], strict=False):
        N = paper.get("scenario", {}).get("steps", "?")
        if "error" in cons:
            c_p = c_i = c_r = c_v = "—"
        else:
            ip = cons["cold"]["ipopt"]
            best = ip["strategies"][ip["best"]]
            c_i = _ms(best["ipopt_s"])
            c_v = str(best["variables"])
            proj = cons["cold"].get("project", {})
            c_p = _ms(proj.get("time_s"))
            c_r = _x(cons["cold"].get("compare", {}).get("time_ratio_ipopt_over_project"))
        lines.append(
            f"| {N} | {_ms(paper.get('project_s'))} | {_ms(paper.get('numba_kernel_s'))} | "
            f"{_ms(paper.get('ipopt_s'))} | {c_p} | {c_i} | {c_r} | {c_v} |"
        )
    lines.append("")
    return lines


def _obstacle_scaling(data: Any) -> list[str]:
    if data is None:
        return []
    lines = [
        "### Scaling with the number of obstacles (cold, N = 100)",
        "",
        "| obstacles | project ms | IPOPT ms | IPOPT / project | IPOPT variables | IPOPT constraints |",
        "|---|---|---|---|---|---|",
    ]
    for case in data["cases"]:
        if "error" in case or not case["name"].endswith(("obstacle", "obstacles")):
            continue
        ip = case["cold"]["ipopt"]
        best = ip["strategies"][ip["best"]]
        proj = case["cold"].get("project", {})
        lines.append(
            f"| {case['scenario']['obstacles']} | {_ms(proj.get('time_s'))} | {_ms(best['ipopt_s'])} | "
            f"{_x(case['cold'].get('compare', {}).get('time_ratio_ipopt_over_project'))} | "
            f"{best['variables']} | {best['constraints']} |"
        )
    lines.append("")
    return lines


def _newton_section(data: Any) -> list[str]:
    """The constrained method with and without its Newton steps (``bench_solvers.bench_newton``)."""
    if data is None:
        return []
    rows, ratios, its, certified, worst = [], [], [], [0, 0], 0.0
    for row in data["rows"]:
        a, b = row["newton"], row["al_only"]
        ratios.append(b["time_s"] / a["time_s"])
        its.append(b["iterations"] / max(a["iterations"], 1))
        certified[0] += a["certified"]
        certified[1] += b["certified"]
        worst = max(worst, abs(a["objective"] / b["objective"] - 1.0))
        rows.append(
            f"| {row['name']} | {_ms(a['time_s'])} / {a['iterations']} | {_ms(b['time_s'])} / "
            f"{b['iterations']} | {_x(b['time_s'] / a['time_s'])} | "
            f"{(a['objective'] / b['objective'] - 1.0) * 100:+.5f} % | "
            f"{'yes' if a['certified'] else 'no'} / {'yes' if b['certified'] else 'no'} |"
        )
    count = len(rows)
    return [
        "### Newton steps on and off (project only)",
        "",
        f"`core.ilqr.solve_constrained` cold with its Newton steps (the default) and with `newton_steps=0` "
        f"(the augmented-Lagrangian multiplier updates alone, as ALTRO's outer loop), median of "
        f"{data.get('repeats')} runs, on the bench's paper and 3-D problems and on generated ones with "
        f"seeds other than the main table's. Over the {count} problems, time without / with the Newton "
        f"steps: {_x(min(ratios))} to {_x(max(ratios))} (median {_x(statistics.median(ratios))}); "
        f"iterations without / with: median {_x(statistics.median(its))}; certified with / without: "
        f"{certified[0]} / {certified[1]} of {count}; the objectives differ by at most {worst:.1e} "
        "(relative).",
        "",
        "| problem | Newton: ms / it | without: ms / it | time without / with | objective with vs without | "
        "certified with / without |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
    ]


def _busy_section(data: Any) -> list[str]:
    """Cold solves with one OpenBLAS thread and with its default, idle and busy (``bench_busy``)."""
    if data is None:
        return []
    one, default = "one thread", "OpenBLAS default"
    libraries = ", ".join(Path(p).name for p in data.get("openblas", [])) or "none found"
    rows = []
    for row in data["rows"]:
        a, b = row[one], row[default]
        rows.append(
            f"| {row['machine']} | {row['name']} | {_ms(a['median_s'])} / {_ms(a['max_s'])} | "
            f"{_ms(b['median_s'])} / {_ms(b['max_s'])} | {_x(b['median_s'] / a['median_s'])} | "
            f"{a['iterations']} / {b['iterations']} | {a['objective'] / b['objective'] - 1.0:+.1e} | "
            f"{'yes' if a['certified'] else 'no'} / {'yes' if b['certified'] else 'no'} |"
        )
    return [
        "### Busy machine: OpenBLAS threads (project only)",
        "",
        "`core.ilqr.solve_constrained` cold with `blas_threads=1` (the default: numpy's and SciPy's "
        "OpenBLAS on one thread for the length of the solve, `core.blas.limited_threads`) and with "
        "`blas_threads=None` (OpenBLAS's own count, one thread per core), alternating run by run, "
        f"{data.get('repeats')} runs each; idle, then with {data.get('spinners')} process(es) spinning "
        "a pure-Python loop, so that the solve has one core and OpenBLAS's other threads compete for "
        f"the rest. Libraries set: {libraries}.",
        "",
        "| machine | problem | one thread: median / max ms | default: median / max ms | "
        "default / one thread (median) | iterations | objective one vs default | certified |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]


def _span(values: list[float]) -> str:
    if not values:
        return "?"
    low, high = f"{min(values):.0f}", f"{max(values):.0f}"
    return low if low == high else f"{low}–{high}"


def _heap_section() -> list[str]:
    """The warm starts into the path with glibc's allocator defaults and with freed memory kept."""
    rows, perturbation, costs = [], "?", []
    peaks: dict[str, list[float]] = {"default": [], "kept": []}
    for i in range(HEAP_ROUNDS):
        for mode in ("default", "kept"):
            data = _load(f"heap_{mode}_{i}")
            if data is None or "cases" not in data:
                continue
            if data.get("fault_cost_s") is not None:
                costs.append(data["fault_cost_s"] * 1e6)
            if data.get("max_rss_mib") is not None:
                peaks[mode].append(data["max_rss_mib"])
            for case in data["cases"]:
                perturbation = case["perturbation"]
                rows.append(
                    f"| {i + 1} | {case['name']} | {data.get('heap', '?')} | "
                    f"{case['faults_per_solve']:.0f} | {_ms(case['time_s'])} | {_ms(case['min_time_s'])} | "
                    f"{case['iterations']} | "
                    f"{'yes' if case['certified'] else 'no'} |"
                )
    if not rows:
        return []
    return [
        "### Freed memory kept or handed back (project only)",
        "",
        f"`core.ilqr.solve_constrained`, warm start after the {perturbation} (the constrained "
        "table's rows of that name), in child processes that import what the planner's solver "
        "process imports (`bench/bench_heap.py`: the node's module and the solvers, not CasADi or "
        "numba), one with glibc's allocator defaults and one with `core.heap.keep_freed_memory` (as "
        "the solver process and every other child of this run); the two alternate, round by round. "
        "Minor page faults per solve (`getrusage`, median) and wall time (median and minimum) over "
        "the runs, after three to settle. A page's first write cost "
        + (f"{min(costs):.1f}–{max(costs):.1f} µs" if costs else "?")
        + " in these children (`bench_heap.fault_cost`: a fresh 4 MiB mapping written page by page, "
        "less the same loop on its mapped pages; median of 50). Peak resident memory of the children "
        f"(`ru_maxrss`): {_span(peaks['default'])} MiB with the defaults, {_span(peaks['kept'])} MiB "
        "with freed memory kept.",
        "",
        "| round | problem | allocator | page faults per solve | median ms | min ms | iterations | "
        "certified |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]


def _recorder_section() -> list[str]:
    lines = ["## Recorder benchmark (`bench/bench_recorder.py`)", ""]
    md = RESULTS_DIR / "recorder.md"
    info = _load("recorder_run")
    if md.exists():
        lines += [md.read_text().rstrip(), ""]
    elif info is None or not info.get("present"):
        lines += [
            "<!-- recorder section: written by bench/bench_recorder.py (another helper's file) -->",
            "",
            "Not present in this run.",
            "",
        ]
    else:
        lines += [
            f"Exit code {info['returncode']}, {info['elapsed_s']:.0f} s. Its output:",
            "",
            "```",
            info["stdout_tail"].rstrip(),
            "```",
            "",
        ]
    return lines


def render() -> str:
    """``RESULTS.md`` from the JSON files in ``bench/results/``."""
    env = _load("environment") or {}
    versions = env.get("versions", {})
    lines = [
        "# Benchmark results",
        "",
        "Generated by `bench/run_all.py` from `bench/results/*.json`; do not edit by hand.",
        "",
        f"- Command: `{env.get('command', 'make bench')}`",
        f"- Date: {env.get('date_utc', '?')}",
        f"- Machine: {env.get('nproc', '?')} CPUs, {env.get('cpu_model', '?')}; {env.get('memory', '')}; "
        f"{env.get('platform', '')}",
        f"- Load average (1, 5, 15 min) at start: {env.get('load_average_start')}"
        f"{'; at end: ' + str(env.get('load_average_end')) if env.get('load_average_end') else ''}. "
        "A load above the CPU count means the machine was shared while the numbers were taken; the "
        "ratios (same run, same load) are what the targets are about.",
        f"- Environment: {env.get('env')}",
        "- Versions: " + ", ".join(f"{k} {v}" for k, v in versions.items()),
        f"- Git: {env.get('git', {}).get('commit', '?')} ({env.get('git', {}).get('dirty_files', '?')} "
        "files modified or untracked in the working tree at the time)",
        f"- BLAS: {json.dumps(env.get('blas'), default=str)[:600]}",
        f"- Baselines' own tests (`pytest tests/bench`, run first): "
        f"{(env.get('baseline_tests') or {}).get('summary', 'not run')}",
        "",
    ]
    if env.get("note"):
        lines += [f"- **Note on this run:** {env['note']}"]
    lines += [
        "",
        "## Targets",
        "",
    ]
    lines += _targets_summary()
    lines += ["", "## Paper method", ""]
    lines += _paper_section(_load("paper"), "Paper method vs compiled sweep vs IPOPT (default BLAS threads)")
    lines += _paper_section(_load("paper_blas1"), "The same with `OPENBLAS_NUM_THREADS=1`")
    lines += ["## Constrained method", ""]
    lines += _constrained_section(_load("constrained"))
    lines += _obstacle_scaling(_load("constrained"))
    lines += _scaling_section(_load("scaling"))
    lines += _newton_section(_load("newton"))
    lines += _busy_section(_load("busy"))
    lines += _heap_section()
    lines += _recorder_section()
    return "\n".join(lines) + "\n"


def _targets_summary() -> list[str]:
    out = []
    cons = _load("constrained")
    if cons is not None:
        groups: dict[str, dict[str, list[Any]]] = {}
        for case in cons["cases"]:
            if "error" in case:
                out.append(f"- constrained {case['name']}: error ({case['error']})")
                continue
            for kind, entry in [("cold", case["cold"]), *(("warm", w) for w in case.get("warm", []))]:
                g = groups.setdefault(kind, {"ratios": [], "costs": [], "certs": []})
                cmp_ = entry.get("compare", {})
                if "time_ratio_ipopt_over_project" in cmp_:
                    g["ratios"].append(cmp_["time_ratio_ipopt_over_project"])
                if "cost_ratio_project_over_ipopt" in cmp_:
                    g["costs"].append(cmp_["cost_ratio_project_over_ipopt"])
                if entry.get("project", {}).get("certified") is not None:
                    g["certs"].append(entry["project"]["certified"])
        for kind, g in groups.items():
            ratios, costs, certs = g["ratios"], g["costs"], g["certs"]
            if not ratios:
                out.append(
                    f"- Constrained ({kind}): the project's constrained solver did not run (see below)."
                )
                continue
            out.append(
                f"- Constrained, {kind} starts, ≥ {TARGET_CONSTRAINED_SPEEDUP:g}× faster than IPOPT: "
                f"{_met(min(ratios) >= TARGET_CONSTRAINED_SPEEDUP)} — IPOPT / project from "
                f"{min(ratios):.2f}× to {max(ratios):.2f}× over {len(ratios)} problems."
            )
            within = sum(c <= 1 + COST_RTOL for c in costs)
            out.append(
                f"- Constrained, {kind}: equal (within {COST_RTOL:g} relative) or lower cost than IPOPT: "
                f"{_met(within == len(costs))} — {within} of {len(costs)}; cost ratio project / IPOPT from "
                f"{min(costs):.7f} to {max(costs):.7f}."
            )
            out.append(
                f"- Constrained, {kind}: no violations: {_met(all(certs))} — {sum(certs)} of {len(certs)} "
                "project solutions certified by `core.certificate.certify`."
            )
    for name in ("paper", "paper_blas1"):
        data = _load(name)
        if data is None:
            continue
        ok = [c for c in data["cases"] if "error" not in c]
        if not ok:
            continue
        label = "" if name == "paper" else " (OPENBLAS_NUM_THREADS=1)"
        r1 = [c["ratio_project_over_numba_e2e"] for c in ok]
        r3 = [c["ratio_ipopt_over_project"] for c in ok]
        out.append(
            f"- Paper method within {TARGET_PAPER_VS_NUMBA:g}× of the numba sweep{label}: "
            f"{_met(max(r1) <= TARGET_PAPER_VS_NUMBA)} — project / numba end-to-end "
            f"{min(r1):.1f}× to {max(r1):.1f}×."
        )
        out.append(
            f"- Paper method ≥ {TARGET_PAPER_VS_IPOPT:g}× faster than IPOPT{label}: "
            f"{_met(min(r3) >= TARGET_PAPER_VS_IPOPT)} — IPOPT / project {min(r3):.2f}× to {max(r3):.2f}×."
        )
    return out or ["- No results yet."]


# --------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats and steps (smoke test)")
    parser.add_argument("--render", action="store_true", help="only re-render RESULTS.md")
    parser.add_argument(
        "--only",
        nargs="*",
        default=None,
        help="benches to run (paper, paper_blas1, constrained, scaling, newton, busy, heap, recorder)",
    )
    parser.add_argument("--no-tests", action="store_true", help="skip the baselines' tests (tests/bench)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        return _child(args.child, Path(args.out), args.quick)
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    if not args.render:
        command = (
            "make bench"
            if not (args.quick or args.only)
            else "python bench/run_all.py "
            + " ".join((["--quick"] if args.quick else []) + (["--only", *args.only] if args.only else []))
        )
        env = environment(command)
        (RESULTS_DIR / "environment.json").write_text(json.dumps(env, indent=1, default=str) + "\n")
        if not args.no_tests:
            env["baseline_tests"] = _baseline_tests()
            (RESULTS_DIR / "environment.json").write_text(json.dumps(env, indent=1, default=str) + "\n")
            if env["baseline_tests"]["returncode"] != 0:
                print("[bench] the baselines' own tests failed: not timing wrong baselines", file=sys.stderr)
                return 1
        wanted = args.only or [
            "paper",
            "paper_blas1",
            "constrained",
            "scaling",
            "newton",
            "busy",
            "heap",
            "recorder",
        ]
        runs = []
        for name in wanted:
            if name == "recorder":
                _run_recorder_bench()
            elif name == "heap":
                for i in range(1 if args.quick else HEAP_ROUNDS):
                    runs.append(_run_child(f"heap_default_{i}", args.quick, {HEAP_ENV: "default"}))
                    runs.append(_run_child(f"heap_kept_{i}", args.quick))
            elif name == "paper_blas1":
                runs.append(_run_child("paper_blas1", args.quick, {"OPENBLAS_NUM_THREADS": "1"}))
            else:
                runs.append(_run_child(name, args.quick))
        env["load_average_end"] = list(os.getloadavg())
        env["runs"] = runs
        (RESULTS_DIR / "environment.json").write_text(json.dumps(env, indent=1, default=str) + "\n")
    RESULTS_MD.write_text(render())
    print(f"[bench] wrote {RESULTS_MD.relative_to(REPO)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
