"""Session set-up for the whole suite: a ROS domain of its own, and the process/probe fixtures.

``pytest_configure`` takes an exclusive lock on ``/tmp/ellipsoid_ros_domain_<id>.lock``
for the first free ``id`` in 1..100 and keeps it for the session, so two pytest
sessions on one machine (other checkouts, CI jobs) never share a ROS domain. The
id goes into ``os.environ`` before any node starts, with discovery limited to this
host, so every subprocess and every in-test probe inherits it.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import IO

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))  # so tests import `tests.support`

from ellipsoid_ros.ros.domain import lock_free_domain  # noqa: E402
from tests.support.nodes import probe, start_node  # noqa: E402  (fixtures for every test module)

__all__ = ["probe", "start_node"]

_domain_lock: IO[str] | None = None


def _allocate_domain() -> int:
    global _domain_lock
    try:
        domain_id, _domain_lock = lock_free_domain()
    except RuntimeError as exc:
        raise pytest.UsageError(str(exc)) from None
    return domain_id


def pytest_configure(config: pytest.Config) -> None:
    if _domain_lock is None:
        domain_id = _allocate_domain()
        os.environ["ROS_DOMAIN_ID"] = str(domain_id)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


def pytest_report_header(config: pytest.Config) -> str:
    return f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} (locked for this session)"


def pytest_unconfigure(config: pytest.Config) -> None:
    global _domain_lock
    if _domain_lock is not None:
        _domain_lock.close()  # closing releases the flock
        _domain_lock = None
