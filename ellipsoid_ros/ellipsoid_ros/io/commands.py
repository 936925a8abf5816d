"""``ellipsoid info``, ``ellipsoid plot`` and ``ellipsoid reindex``: functions that return exit codes.

A bad input (not a recording, a truncated file, a missing topic) prints one line on
standard error and returns 2; nothing here raises to the caller.
"""

from __future__ import annotations

import math
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import TextIO

import numpy as np

from ..core.errors import EllipsoidError, RecordingError, ScenarioError
from ..core.scenario import load_scenario
from .bag import BagReader, resolve_mcap
from .figures import ObstacleTrack
from .reindex import reindex
from .summary import (
    DEFAULT_TOLERANCE_CENTER,
    DEFAULT_TOLERANCE_CONFIGURATION,
    RunData,
    RunSummary,
    extract_run,
    format_vector,
    summarize_run,
    topic_stats,
)

__all__ = ["format_summary", "run_info", "run_plot", "run_reindex"]

EXIT_OK = 0
EXIT_BAD_INPUT = 2


def _fail(command: str, exc: BaseException, err: TextIO | None = None) -> int:
    message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    print(f"ellipsoid {command}: {message}", file=err or sys.stderr)
    return EXIT_BAD_INPUT


def _size(path: Path) -> str:
    size = float(path.stat().st_size)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{size:.1f} GiB"


def format_summary(run: RunData, summary: RunSummary) -> list[str]:
    """The run-summary lines of ``ellipsoid info``."""
    lines = ["run summary (from the recorded messages):"]
    if not summary.setpoints or summary.final_center is None:
        lines.append("  container: no container/setpoint messages recorded")
    else:
        lines.append(
            f"  container: {summary.setpoints} setpoints over {run.t[-1] - run.t[0]:.3f} s, "
            f"final centre {format_vector(summary.final_center)}"
        )
    if summary.reached_target is None:
        why = "no target recorded" if run.target is None else "no setpoints"
        lines.append(f"  reached target: unknown ({why})")
    elif run.target is None:
        lines.append(
            f"  reached target: {'yes' if summary.reached_target else 'no'} (as the planner reported in "
            f"its diagnostics, no target topic recorded; centre error {summary.center_error:.4f}, "
            f"configuration error {summary.configuration_error:.4f})"
        )
    else:
        lines.append(
            f"  reached target: {'yes' if summary.reached_target else 'no'} "
            f"(final centre error {summary.center_error:.4f}, tolerance {DEFAULT_TOLERANCE_CENTER:g}; "
            f"configuration error {summary.configuration_error:.4f}, tolerance "
            f"{DEFAULT_TOLERANCE_CONFIGURATION:g}; target centre {format_vector(run.target[0])})"
        )
    if math.isfinite(summary.min_clearance):
        lines.append(
            f"  smallest clearance to the recorded obstacles: {summary.min_clearance:.4f} "
            f"({summary.min_clearance_obstacle} at t = {summary.min_clearance_time:.3f} s; "
            f"{summary.obstacles} obstacle(s))"
        )
    else:
        lines.append("  smallest clearance: unknown (no obstacles or no setpoints recorded)")
    if math.isfinite(summary.min_separation):
        lines.append(
            f"  members: {summary.members} (from {run.members_topic}), smallest separation "
            f"{summary.min_separation:.4f} at t = {summary.min_separation_time:.3f} s"
        )
    else:
        lines.append("  members: none recorded (no formation/poses or formation/goals)")
    return lines


def run_info(path: str, out: TextIO | None = None) -> int:
    """``ellipsoid info DIR_OR_MCAP``: topics, types, counts, rates, duration and the run summary."""
    stream = out or sys.stdout
    try:
        with BagReader(path) as reader:
            stats = topic_stats(reader)
            run = extract_run(reader)
            summary = summarize_run(run)
            start = datetime.fromtimestamp(reader.start_ns * 1e-9, tz=UTC) if reader.message_count else None
            if reader.folder is None:
                metadata = "none (a bare .mcap file)"
            elif (reader.folder / "metadata.yaml").is_file():
                metadata = "present"
            else:
                metadata = "missing (`ellipsoid reindex` rebuilds it)"
            lines = [
                f"recording: {reader.mcap_path} ({_size(reader.mcap_path)})",
                f"metadata.yaml: {metadata}",
                f"duration: {reader.duration_ns * 1e-9:.3f} s",
                f"start: {start.isoformat(timespec='milliseconds') if start else '-'}",
                f"messages: {reader.message_count}",
                "",
            ]
    except (RecordingError, EllipsoidError, OSError) as exc:
        return _fail("info", exc)
    name_w = max([len("topic")] + [len(s.name) for s in stats])
    type_w = max([len("type")] + [len(s.type) for s in stats])
    lines.append(f"{'topic':<{name_w}}  {'type':<{type_w}}  {'count':>7}  {'rate (Hz)':>9}  QoS")
    for s in stats:
        lines.append(f"{s.name:<{name_w}}  {s.type:<{type_w}}  {s.count:>7}  {s.rate:>9.2f}  {s.qos}")
    lines.append("")
    lines.extend(format_summary(run, summary))
    print("\n".join(lines), file=stream)
    return EXIT_OK


def _solve_output(folder: Path) -> RunData | None:
    """An ``ellipsoid solve --out`` folder (``q.txt``, ``Q.txt``) as run data, else None."""
    if not ((folder / "q.txt").is_file() and (folder / "Q.txt").is_file()):
        return None
    try:
        qt = np.atleast_2d(np.loadtxt(folder / "q.txt", comments="#"))
        Qt = np.atleast_2d(np.loadtxt(folder / "Q.txt", comments="#"))
    except ValueError as exc:
        raise RecordingError(f"{folder}: unreadable q.txt/Q.txt ({exc})") from None
    n = qt.shape[1] - 1
    if n < 1 or Qt.shape != (qt.shape[0], 1 + n * n):
        raise RecordingError(f"{folder}: q.txt and Q.txt do not fit together")
    t = qt[:, 0]
    target, tracks = None, []
    if (folder / "scenario.yaml").is_file():  # written by `ellipsoid solve --out`
        try:
            scenario = load_scenario(folder / "scenario.yaml")
        except ScenarioError as exc:
            raise RecordingError(f"{folder}: {exc}") from None
        if scenario.dimension != n:
            raise RecordingError(f"{folder}: scenario.yaml is {scenario.dimension}-D, the tables {n}-D")
        if scenario.target is not None:
            target = (scenario.target.center, scenario.target.configuration)
        tracks = [
            ObstacleTrack(o.name, t, o.center_at(t, scenario.t0), o.configuration) for o in scenario.obstacles
        ]
    return RunData(n, t, qt[:, 1:], Qt[:, 1:].reshape(-1, n, n), target, tracks, [], None, None)


def run_plot(path: str, out: str | None = None, err: TextIO | None = None) -> int:
    """``ellipsoid plot DIR_OR_MCAP [--out DIR]``: the offline figures of a recording (or solve output).

    The figures go to ``--out``, by default ``figures/`` beside the recording.
    """
    from .figures import write_figures

    source = Path(path)
    try:
        run = _solve_output(source) if source.is_dir() else None
        if run is not None:
            out_dir = Path(out) if out else source
            title = source.name
        else:
            mcap_path, folder = resolve_mcap(source)
            with BagReader(source) as reader:
                run = extract_run(reader)
            out_dir = Path(out) if out else (folder or mcap_path.parent) / "figures"
            title = (folder or mcap_path).name
        if run.t.shape[0] < 2:
            raise RecordingError(f"{path}: fewer than two container setpoints, nothing to plot")
        written = write_figures(
            out_dir,
            run.t,
            run.q,
            run.Q,
            target=run.target,
            obstacles=run.obstacles,
            members=run.members,
            title=title,
        )
    except (RecordingError, EllipsoidError, OSError) as exc:
        return _fail("plot", exc, err)
    for figure in written:
        print(figure)
    return EXIT_OK


def run_reindex(path: str) -> int:
    """``ellipsoid reindex DIR``: rebuild ``metadata.yaml`` (recovering a file cut short first)."""
    try:
        result = reindex(path)
    except (RecordingError, OSError) as exc:
        return _fail("reindex", exc)
    what = "recovered the file up to its last whole chunk and " if result.recovered else ""
    print(
        f"{result.folder}: {what}wrote metadata.yaml ({result.message_count} messages, "
        f"{len(result.topics)} topics)"
    )
    return EXIT_OK
