"""The numerical core and the recordings layer never import rclpy (STYLE: a core that never imports rclpy).

Every module of ``ellipsoid_ros.core`` and ``ellipsoid_ros.io`` is discovered with pkgutil and imported,
one after the other, in a fresh interpreter, which reports after each import whether ``rclpy`` (or any
``rclpy.*``) got loaded, so a failure names the module that pulled it in.
"""

from __future__ import annotations

import json
import pkgutil
import subprocess
import sys

import ellipsoid_ros.core
import ellipsoid_ros.io

PACKAGES = [ellipsoid_ros.core, ellipsoid_ros.io]

PROBE = """
import importlib, json, sys
report = {}
for name in json.loads(sys.argv[1]):
    importlib.import_module(name)
    report[name] = sorted(m for m in sys.modules if m == "rclpy" or m.startswith("rclpy."))
print(json.dumps(report))
"""


def probe(names: list[str]) -> dict[str, list[str]]:
    completed = subprocess.run(
        [sys.executable, "-c", PROBE, json.dumps(names)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert completed.returncode == 0, completed.stderr
    report: dict[str, list[str]] = json.loads(completed.stdout.strip().splitlines()[-1])
    return report


def modules() -> list[str]:
    found = []
    for package in PACKAGES:
        found.append(package.__name__)
        found += [
            info.name for info in pkgutil.walk_packages(package.__path__, prefix=package.__name__ + ".")
        ]
    return sorted(found)


def test_discovery_finds_the_core_modules() -> None:
    names = modules()
    for expected in ("ellipsoid", "scenario", "certificate", "validation", "results", "dynamics"):
        assert f"ellipsoid_ros.core.{expected}" in names


def test_no_module_imports_rclpy() -> None:
    names = modules()
    report = probe(names)
    assert list(report) == names
    culprits = [name for name in names if report[name]]
    assert culprits == [], f"{culprits[0]} pulls in {report[culprits[0]]}" if culprits else ""


def test_probe_detects_rclpy_when_it_is_imported() -> None:
    # The check must be able to fail: importing rclpy itself is reported.
    assert "rclpy" in probe(["rclpy"])["rclpy"]
