"""Page faults and times of the constrained method's warm starts, as the planner's solver process runs them.

The planner node solves in a process of its own (``planner.solver_process``), which imports the
node's module and the solvers and nothing else; this bench's child processes import the same
(not CasADi or numba, whose imports leave glibc's allocator in another state). ``run_all`` runs
it in a child with glibc's defaults (``ELLIPSOID_BENCH_HEAP=default``) and in one with
``core.heap.keep_freed_memory``, alternately.
"""

from __future__ import annotations

import importlib
import mmap
import resource
import statistics
import time
from typing import Any

import scenarios as bsc

#: The warm starts: the two rows of the constrained table nearest 20×, moved as there.
CASES = ("paper", "1 obstacle")


def fault_cost(pages: int = 1024, repeats: int = 50) -> float:
    """Seconds per first write to a fresh page (median over ``repeats`` new anonymous mappings).

    One byte is written to each of ``pages`` pages, twice; the second pass, on mapped pages, is
    the loop's own cost, taken off the first's.
    """
    costs = []
    for _ in range(repeats):
        with mmap.mmap(-1, pages * mmap.PAGESIZE, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS) as area:
            before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            passes = []
            for _ in range(2):
                started = time.perf_counter()
                for offset in range(0, pages * mmap.PAGESIZE, mmap.PAGESIZE):
                    area[offset] = 1
                passes.append(time.perf_counter() - started)
            faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
        costs.append((passes[0] - passes[1]) / max(faults, 1))
    return statistics.median(costs)


def bench_heap(repeats: int = 30) -> dict[str, Any]:
    """Per solve: minor page faults (``getrusage``) and wall time, after three solves to settle."""
    try:
        importlib.import_module("ellipsoid_ros.ros.planner")  # what the solver process unpickles
    except ImportError:  # no rclpy: the solvers alone
        pass
    try:
        from ellipsoid_ros.core.ilqr import solve_constrained
    except ImportError:
        return {"error": "core.ilqr.solve_constrained not available"}
    scenarios = {"paper": bsc.paper("constrained"), "1 obstacle": bsc.generated_obstacles(1)}
    cases = []
    for name in CASES:
        scenario = scenarios[name]
        previous = solve_constrained(scenario)
        moved = bsc.moved_obstacle(scenario, shift=-bsc.INTO_PATH)
        for _ in range(3):
            solve_constrained(moved, warm_start=previous)
        times, faults = [], []
        for _ in range(repeats):
            before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            started = time.perf_counter()
            result = solve_constrained(moved, warm_start=previous)
            times.append(time.perf_counter() - started)
            faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
        cases.append(
            {
                "name": name,
                "perturbation": f"obstacle moved {bsc.INTO_PATH} into the path",
                "runs": repeats,
                "time_s": statistics.median(times),
                "min_time_s": min(times),
                "faults_per_solve": statistics.median(faults),
                "iterations": int(result.iterations),
                "certified": bool(result.certificate.certified),
            }
        )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    return {"cases": cases, "fault_cost_s": fault_cost(), "max_rss_mib": peak}
