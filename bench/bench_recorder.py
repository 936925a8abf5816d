"""Recorder throughput: does ``ellipsoid_recorder`` keep up with setpoints at >= 2,000 messages/s?

Run from the repository root (not part of the test suite; it takes about a minute):

    .venv/bin/python bench/bench_recorder.py [--rate 2000] [--duration 30]

1. Baselines, in the same run: (a) a publisher process publishes
   ``PoseWithCovarianceStamped`` on ``container/setpoint`` as fast as it can for a
   few seconds with nobody listening (what Python publishes on this host; the
   target rate is reported as a fraction of it); (b) headroom: the recorder at
   twice the target rate for those few seconds.
2. Run: the recorder (its own process, default parameters) records while the
   publisher publishes at ``--rate`` for ``--duration`` seconds with the topic's
   QoS (reliable, keep last 10). Every message carries its sequence number.
   The recorder's RSS and CPU time are sampled from ``/proc`` once a second.
3. The recording is read back: received vs published, missing sequence numbers
   (drops), order, and the recording's own receive-time rate.

Prints a markdown table and writes ``bench/results/recorder.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import IO, Any

from ellipsoid_ros.ros.domain import DOMAIN_IDS, lock_free_domain

REPO = Path(__file__).resolve().parents[1]
PYTHON = REPO / ".venv" / "bin" / "python"
TOPIC = "/container/setpoint"


# ----------------------------------------------------------------------------- publisher process


def publisher_main(rate: float, duration: float, wait: float, keep_all: bool) -> int:
    """Publish numbered setpoints at ``rate`` (0: as fast as possible); print one JSON line.

    ``wait`` seconds at most for a subscriber (0: none expected); ``keep_all``: reliable
    keep-all instead of the topic's keep-last 10.
    """
    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from ellipsoid_ros.ros.node_support import qos_for

    rclpy.init()
    try:
        node = rclpy.create_node("bench_publisher")
        qos = (
            QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
            if keep_all
            else qos_for(TOPIC)
        )
        publisher = node.create_publisher(PoseWithCovarianceStamped, TOPIC, qos)
        deadline = time.monotonic() + wait
        while wait > 0 and publisher.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        matched = publisher.get_subscription_count()
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = "map"
        cov = [0.0] * 36
        cov[0] = cov[7] = 0.25
        msg.pose.covariance = cov
        msg.pose.pose.orientation.w = 1.0
        count = 0
        start = time.perf_counter()
        end = start + duration
        period = 1.0 / rate if rate > 0 else 0.0
        while True:
            now = time.perf_counter()
            if now >= end:
                break
            if period:
                due = start + count * period
                if now < due:
                    time.sleep(min(due - now, 0.0005))
                    continue
            msg.header.stamp.sec = count // 1_000_000
            msg.header.stamp.nanosec = count % 1_000_000
            msg.pose.pose.position.x = float(count)
            publisher.publish(msg)
            count += 1
        elapsed = time.perf_counter() - start
        # let the reliable reader take the tail before the writer goes
        from rclpy.duration import Duration

        if matched:
            publisher.wait_for_all_acked(Duration(seconds=10.0))
        print(json.dumps({"published": count, "elapsed_s": elapsed, "matched": matched}), flush=True)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return 0


# ----------------------------------------------------------------------------- harness


def free_domain() -> tuple[int, IO[str]]:
    try:
        return lock_free_domain(reversed(DOMAIN_IDS))
    except RuntimeError as exc:
        raise SystemExit(str(exc)) from None


def proc_sample(pid: int) -> tuple[float, float]:
    """(RSS in MiB, user+system CPU seconds) of a process, from /proc."""
    rss_kib = 0
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                rss_kib = int(line.split()[1])
    with open(f"/proc/{pid}/stat") as stat:
        fields = stat.read().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    cpu = (int(fields[11]) + int(fields[12])) / ticks
    return rss_kib / 1024.0, cpu


def publisher_command(rate: float, duration: float, wait: float = 30.0, keep_all: bool = False) -> list[str]:
    command = [str(PYTHON), __file__, "--publisher", "--rate", str(rate), "--duration", str(duration)]
    return command + ["--wait", str(wait)] + (["--keep-all"] if keep_all else [])


def run_publisher(
    env: dict[str, str], rate: float, duration: float, wait: float = 30.0, keep_all: bool = False
) -> dict[str, Any]:
    out = subprocess.run(
        publisher_command(rate, duration, wait, keep_all),
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=duration + 120,
        check=True,
    )
    result: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def start_recorder(env: dict[str, str], folder: Path, log: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [
            str(PYTHON),
            "-m",
            "ellipsoid_ros.cli",
            "run",
            "recorder",
            "--ros-args",
            "--params-file",
            "config/recorder.yaml",
            "-p",
            f"output:={folder}",
            "-p",
            f"topics:=['{TOPIC}']",
        ],
        env=env,
        cwd=REPO,
        stdout=log.open("wb"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def stop(process: subprocess.Popen[bytes]) -> int:
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=10)
    return int(process.returncode)


def wait_for_log(log: Path, text: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in log.read_text(errors="replace"):
            return
        time.sleep(0.1)
    raise SystemExit(f"recorder did not log {text!r} within {timeout} s:\n{log.read_text(errors='replace')}")


def read_back(folder: Path) -> dict[str, Any]:
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.serialization import deserialize_message  # no rclpy.init needed

    from ellipsoid_ros.io.bag import BagReader

    sequence: list[int] = []
    times: list[int] = []
    with BagReader(folder) as bag:
        for message in bag.messages([TOPIC]):
            msg = deserialize_message(message.data, PoseWithCovarianceStamped)
            sequence.append(int(msg.pose.pose.position.x))
            times.append(message.log_time)
        size = bag.mcap_path.stat().st_size
    span = (times[-1] - times[0]) * 1e-9 if len(times) > 1 else 0.0
    return {
        "received": len(sequence),
        "unique": len(set(sequence)),
        "in_order": sequence == sorted(sequence),
        "sequence": sequence,
        "receive_rate": (len(times) - 1) / span if span else 0.0,
        "file_mib": size / 2**20,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=float, default=2000.0, help="messages per second in the run")
    parser.add_argument("--duration", type=float, default=30.0, help="seconds of the run")
    parser.add_argument("--baseline-duration", type=float, default=5.0)
    parser.add_argument("--publisher", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--wait", type=float, default=30.0, help=argparse.SUPPRESS)
    parser.add_argument("--keep-all", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.publisher:
        return publisher_main(args.rate, args.duration, args.wait, args.keep_all)

    domain, lock = free_domain()
    env = {
        **os.environ,
        "ROS_DOMAIN_ID": str(domain),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "PYTHONUNBUFFERED": "1",
        "RCUTILS_COLORIZED_OUTPUT": "0",
    }
    work = Path(tempfile.mkdtemp(prefix="bench_recorder_"))
    results: dict[str, Any] = {
        "host": {"cpus": os.cpu_count(), "load_before": os.getloadavg(), "python": platform.python_version()},
        "target_rate": args.rate,
        "duration_s": args.duration,
    }
    try:
        # 1a. baseline: how fast this publisher publishes here, nobody listening
        alone = run_publisher(env, 0.0, args.baseline_duration, wait=0.0)
        # 1b. headroom: the recorder at twice the target rate for a few seconds (paced, topic QoS)
        stress_rate = 2.0 * args.rate
        folder = work / "stress"
        recorder = start_recorder(env, folder, work / "stress.log")
        try:
            wait_for_log(work / "stress.log", "recording to", 60)
            stress = run_publisher(env, stress_rate, args.baseline_duration)
        finally:
            stop(recorder)
        stress_read = read_back(folder)
        results["baseline"] = {
            "publish_rate_alone": alone["published"] / alone["elapsed_s"],
            "stress_target_rate": stress_rate,
            "stress_published": stress["published"],
            "stress_rate": stress["published"] / stress["elapsed_s"],
            "stress_received": stress_read["received"],
            "stress_dropped": stress["published"] - stress_read["unique"],
        }

        # 2. the run at the target rate, sampling the recorder from /proc
        folder = work / "run"
        log = work / "run.log"
        recorder = start_recorder(env, folder, log)
        samples: list[dict[str, float]] = []
        try:
            wait_for_log(log, "recording to", 60)
            publisher = subprocess.Popen(
                [
                    str(PYTHON),
                    __file__,
                    "--publisher",
                    "--rate",
                    str(args.rate),
                    "--duration",
                    str(args.duration),
                ],
                env=env,
                cwd=REPO,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
            t0 = time.monotonic()
            while publisher.poll() is None:
                rss, cpu = proc_sample(recorder.pid)
                samples.append({"t": time.monotonic() - t0, "rss_mib": rss, "cpu_s": cpu})
                time.sleep(1.0)
            output = publisher.stdout.read() if publisher.stdout else ""
            run = json.loads(output.strip().splitlines()[-1])
            rss, cpu = proc_sample(recorder.pid)
            samples.append({"t": time.monotonic() - t0, "rss_mib": rss, "cpu_s": cpu})
        finally:
            code = stop(recorder)
        got = read_back(folder)
        published = int(run["published"])
        missing = sorted(set(range(published)) - set(got["sequence"]))
        cpu_span = samples[-1]["cpu_s"] - samples[0]["cpu_s"]
        time_span = samples[-1]["t"] - samples[0]["t"]
        steady = [s["rss_mib"] for s in samples if s["t"] >= 5.0] or [s["rss_mib"] for s in samples]
        results["run"] = {
            "published": published,
            "publish_rate": published / run["elapsed_s"],
            "received": got["received"],
            "dropped": len(missing),
            "first_missing": missing[:10],
            "in_order": got["in_order"],
            "duplicates": got["received"] - got["unique"],
            "recorded_receive_rate": got["receive_rate"],
            "recorder_exit_code": code,
            "file_mib": got["file_mib"],
            "rss_mib_start": samples[0]["rss_mib"],
            "rss_mib_max": max(s["rss_mib"] for s in samples),
            "rss_mib_growth_after_5s": max(steady) - min(steady),
            "recorder_cpu_percent": 100.0 * cpu_span / time_span if time_span else 0.0,
            "samples": samples,
        }
        results["ratios"] = {
            "received_over_published": got["received"] / published if published else 0.0,
            "target_over_publish_rate_alone": args.rate / results["baseline"]["publish_rate_alone"],
            "stress_received_over_published": stress_read["received"] / max(1, stress["published"]),
        }
        results["host"]["load_after"] = os.getloadavg()
    finally:
        lock.close()

    out = REPO / "bench" / "results" / "recorder.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    r, b = results["run"], results["baseline"]
    rows = [
        ("target rate (msg/s)", f"{args.rate:.0f} for {args.duration:.0f} s"),
        ("published / achieved rate", f"{r['published']} / {r['publish_rate']:.0f} msg/s"),
        ("received (recorded)", f"{r['received']}"),
        ("dropped", f"{r['dropped']}  (duplicates {r['duplicates']}, in order: {r['in_order']})"),
        ("received / published", f"{results['ratios']['received_over_published']:.4f}"),
        ("baseline: publish rate, nobody listening", f"{b['publish_rate_alone']:.0f} msg/s"),
        ("target / publish rate alone", f"{results['ratios']['target_over_publish_rate_alone']:.3f}"),
        (
            f"headroom: {b['stress_target_rate']:.0f} msg/s for {args.baseline_duration:.0f} s",
            f"{b['stress_received']} of {b['stress_published']} recorded "
            f"({b['stress_rate']:.0f} msg/s achieved, {b['stress_dropped']} dropped)",
        ),
        ("recorder RSS start / max (MiB)", f"{r['rss_mib_start']:.1f} / {r['rss_mib_max']:.1f}"),
        ("recorder RSS growth after 5 s (MiB)", f"{r['rss_mib_growth_after_5s']:.1f}"),
        ("recorder CPU (% of one core)", f"{r['recorder_cpu_percent']:.0f}"),
        ("recording size (MiB)", f"{r['file_mib']:.1f}"),
        ("host", f"{os.cpu_count()} CPUs, load {results['host']['load_before'][0]:.1f} before"),
    ]
    print("| recorder benchmark | value |\n|---|---|")
    for name, value in rows:
        print(f"| {name} | {value} |")
    print(f"\nwritten {out.relative_to(REPO)} (work folder {work})")
    return 0 if r["dropped"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
