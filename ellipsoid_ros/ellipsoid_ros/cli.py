"""The ``ellipsoid`` command. ``main()`` only parses; each subcommand is a function returning an exit code.

Exit codes: 0 done, 2 bad input (one line on stderr, no traceback), 3 no solution.
The subcommands live with what they use (``commands.solve``, ``io.commands``,
``ros.replay``, ``demo``) and are imported lazily, so ``ellipsoid solve`` never
loads rclpy.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_NO_SOLUTION = 3

#: ``ellipsoid run <exe>`` and ``ros2 run ellipsoid_ros <exe>`` start the same functions.
EXECUTABLES = {
    "planner": "ellipsoid_ros.ros.planner:main",
    "formation_agent": "ellipsoid_ros.ros.formation_agent:main",
    "obstacle_publisher": "ellipsoid_ros.ros.obstacle_publisher:main",
    "recorder": "ellipsoid_ros.ros.recorder:main",
    "replay": "ellipsoid_ros.ros.replay:main",
}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ellipsoid", description="Virtual-ellipsoid formation control: solve, run, record, inspect."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("solve", help="solve Problem 1 for a scenario file")
    p.add_argument("scenario", help="scenario YAML (config/scenarios/*.yaml)")
    p.add_argument("--method", choices=["paper", "constrained"], default=None)
    p.add_argument("--integrator", choices=["euler", "zoh", "rk4"], default=None)
    p.add_argument("--out", default=None, help="folder for trajectory.csv, q/Q/u/U tables and figures")
    p.add_argument("--json", action="store_true", help="print one JSON summary as the last line")
    p.add_argument(
        "--time-limit",
        type=float,
        default=None,
        metavar="SECONDS",
        help="constrained method: stop after this long and return the point reached, certified or not",
    )

    p = sub.add_parser("demo", help="run planner, formation agent and obstacle publisher to the end")
    p.add_argument("--scenario", default="config/scenarios/paper_obstacle.yaml")
    p.add_argument("--record", default=None, help="recording folder (default runs/<timestamp>)")
    p.add_argument("--method", choices=["paper", "constrained"], default=None)
    p.add_argument("--timeout", type=float, default=120.0, help="seconds before giving up")

    p = sub.add_parser("info", help="topics, counts, rates and a run summary of a recording")
    p.add_argument("recording", help="rosbag2 folder or .mcap file")

    p = sub.add_parser("plot", help="figures from a recording or an `ellipsoid solve --out` folder")
    p.add_argument("recording", help="rosbag2 folder, .mcap file or solve output folder")
    p.add_argument("--out", default=None, help="folder for the figures (default: beside the input)")

    p = sub.add_parser("reindex", help="rebuild metadata.yaml of a recording from its .mcap file")
    p.add_argument("recording", help="rosbag2 folder")

    p = sub.add_parser("replay", help="republish a recording with its timing and QoS")
    p.add_argument("recording", help="rosbag2 folder or .mcap file")
    p.add_argument("--rate", type=float, default=1.0)
    p.add_argument("--topics", nargs="+", default=None)
    p.add_argument("--loop", action="store_true")
    p.add_argument("--start", type=float, default=0.0, help="seconds into the recording to start at")

    p = sub.add_parser("run", help="start a node, as `ros2 run ellipsoid_ros <exe>` does")
    p.add_argument("executable", choices=sorted(EXECUTABLES))
    p.add_argument("node_args", nargs=argparse.REMAINDER, help="e.g. --ros-args --params-file FILE")
    return parser


def run_executable(name: str, node_args: Sequence[str]) -> int:
    """Start the entry point of executable ``name`` with ``node_args`` as its argv tail."""
    import importlib

    module_name, func_name = EXECUTABLES[name].split(":")
    entry = getattr(importlib.import_module(module_name), func_name)
    sys.argv = [name, *node_args]
    result = entry(args=[name, *node_args])
    return int(result or 0)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "solve":
        from .commands.solve import run_solve

        return run_solve(
            args.scenario,
            method=args.method,
            integrator=args.integrator,
            out=args.out,
            as_json=args.json,
            time_limit=args.time_limit,
        )
    if args.command == "demo":
        from .demo import run_demo

        return run_demo(args.scenario, record=args.record, method=args.method, timeout=args.timeout)
    if args.command == "info":
        from .io.commands import run_info

        return run_info(args.recording)
    if args.command == "plot":
        from .io.commands import run_plot

        return run_plot(args.recording, out=args.out)
    if args.command == "reindex":
        from .io.commands import run_reindex

        return run_reindex(args.recording)
    if args.command == "replay":
        from .ros.replay import run_replay

        return run_replay(
            args.recording, rate=args.rate, topics=args.topics, loop=args.loop, start=args.start
        )
    return run_executable(args.executable, args.node_args)


if __name__ == "__main__":
    sys.exit(main())
