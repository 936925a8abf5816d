"""The repository has the layout ARCHITECTURE requires, and its pieces agree with each other."""

from __future__ import annotations

import configparser
import re
import xml.etree.ElementTree as ET
from pathlib import Path

from ellipsoid_ros.cli import EXECUTABLES

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "ellipsoid_ros"


def test_required_top_level_entries_exist() -> None:
    for name in ("ros2_ws", "ellipsoid_ros", "tests", "config", "docker", "README.md", "Makefile", ".ci/run"):
        assert (ROOT / name).exists(), f"missing top-level {name}"


def test_workspace_links_the_package() -> None:
    link = ROOT / "ros2_ws" / "src" / "ellipsoid_ros"
    assert link.is_symlink(), "ros2_ws/src/ellipsoid_ros must be a link to ../../ellipsoid_ros"
    assert link.resolve() == PACKAGE.resolve()


def test_package_xml_is_format_3_ament_python() -> None:
    root = ET.parse(PACKAGE / "package.xml").getroot()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == "ellipsoid_ros"
    assert root.findtext("export/build_type") == "ament_python"
    depends = {e.text for e in root.iter("exec_depend")}
    assert {"rclpy", "geometry_msgs", "visualization_msgs", "nav_msgs", "diagnostic_msgs"} <= depends


def test_setup_cfg_installs_executables_where_ros2_run_looks() -> None:
    cfg = configparser.ConfigParser()
    cfg.read(PACKAGE / "setup.cfg")
    assert cfg["install"]["install_scripts"] == "$base/lib/ellipsoid_ros"
    assert cfg["develop"]["script_dir"] == "$base/lib/ellipsoid_ros"
    assert (PACKAGE / "resource" / "ellipsoid_ros").is_file()


def test_console_scripts_match_the_cli_table() -> None:
    text = (PACKAGE / "setup.py").read_text(encoding="utf-8")
    scripts = dict(re.findall(r'"(\w+) = ([\w.]+:\w+)"', text))
    assert scripts.pop("ellipsoid") == "ellipsoid_ros.cli:main"
    assert scripts == EXECUTABLES


def test_every_dependency_is_pinned() -> None:
    pinned = {}
    for line in (ROOT / "requirements" / "constraints.txt").read_text(encoding="utf-8").splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            name, _, version = line.partition("==")
            assert version, f"constraints.txt: {line!r} is not pinned with =="
            pinned[name.lower().replace("_", "-")] = version
    for req in ("runtime.txt", "dev.txt", "bench.txt"):
        for line in (ROOT / "requirements" / req).read_text(encoding="utf-8").splitlines():
            name = line.split("#")[0].strip()
            if name:
                assert name.lower() in pinned, f"{req}: {name} has no pinned version in constraints.txt"


def test_ci_runs_the_readme_test_command() -> None:
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert re.search(r"^make test$", ci, re.MULTILINE)
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "make test" in readme and "make demo" in readme


def test_dockerfile_calls_the_tested_setup() -> None:
    dockerfile = (ROOT / "docker" / "Dockerfile").read_text(encoding="utf-8")
    assert "scripts/setup.sh" in dockerfile
    assert "make demo" in dockerfile
    assert "pip install" not in dockerfile, "the Dockerfile must not repeat the setup's steps"


def test_requirements_name_only_jazzy_ros_packages() -> None:
    # Unprefixed ros-* wheels are a newer distro; they come in only as pins of ros-jazzy-*.
    for req in ("runtime.txt", "dev.txt", "bench.txt"):
        for line in (ROOT / "requirements" / req).read_text(encoding="utf-8").splitlines():
            name = line.split("#")[0].strip().lower()
            assert not (name.startswith("ros-") and not name.startswith("ros-jazzy-")), f"{req}: {name}"
