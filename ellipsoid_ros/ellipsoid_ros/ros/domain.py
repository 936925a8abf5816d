"""A ROS domain id of one's own: lock files shared by test sessions, demos and benchmarks.

Several runs on one machine (pytest sessions, ``ellipsoid demo``, benchmarks) must
not hear each other. Each takes an exclusive ``flock`` on
``/tmp/ellipsoid_ros_domain_<id>.lock`` for the first free id and keeps the file
open for as long as it runs; the lock dies with the process. Ids stay at or below
101, where Fast DDS's ports stay clear of Linux's ephemeral range. No rclpy here.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterable
from typing import IO

LOCK_PATTERN = "/tmp/ellipsoid_ros_domain_{}.lock"
DOMAIN_IDS = range(1, 102)


def lock_free_domain(candidates: Iterable[int] = DOMAIN_IDS) -> tuple[int, IO[str]]:
    """The first id in ``candidates`` that no other process holds, and its lock file (keep it open).

    Raises
    ------
    RuntimeError
        When every candidate is taken.
    """
    tried = list(candidates)
    for domain_id in tried:
        handle = open(LOCK_PATTERN.format(domain_id), "a+")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        handle.seek(0)
        handle.truncate()
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        return domain_id, handle
    raise RuntimeError(
        f"no free ROS_DOMAIN_ID among {tried[0]}..{tried[-1]}" if tried else "no domain ids given"
    )
