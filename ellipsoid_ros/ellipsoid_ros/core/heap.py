"""Keep the memory a solve frees in the process, so that the next solve does not fault it in again.

A Newton step of the constrained method fills a few megabytes of stage matrices and responses
and frees them again (the backward pass with its extra columns, :func:`.ilqr._backward`). glibc's
``malloc`` hands the free top of its heap back to the system as soon as more than its trim
threshold is free there, and that threshold is low: twice the largest block it has served with
``mmap`` and freed since the process started, 128 KiB until then. The next step's arrays then
come from new pages, and every page faults on its first write. The table "Freed memory kept or
handed back" of ``bench/RESULTS.md`` (``make bench``) counts the faults of the warm starts after
an obstacle moved into the path, in processes that import what the planner's solver process
imports, with glibc's defaults and with this setting, and what a fault costs there.

:func:`keep_freed_memory` raises the trim threshold to :data:`TRIM_THRESHOLD` and fixes the
``mmap`` threshold at :data:`MMAP_THRESHOLD`, with ``mallopt``, so that freed blocks stay in the
heap and are reused: the process keeps the peak of its heap instead (the same table gives the
peak resident memory either way). This is what real-time ROS 2 nodes do at start to keep page faults
out of their loops (``mallopt(M_TRIM_THRESHOLD, -1)``, with ``mlockall``, which this does not do).
It is a setting of the whole process, so only programs call it, never the library: the planner's
solver process at start (the node's own process when it solves in a thread), and each child
process of ``make bench`` (the project's solver and IPOPT in it alike). Elsewhere than with
glibc it does nothing and says so.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import threading
from dataclasses import dataclass
from typing import Any

__all__ = ["MMAP_THRESHOLD", "TRIM_THRESHOLD", "HeapSetting", "keep_freed_memory"]

#: ``mallopt`` parameter numbers of glibc's ``<malloc.h>``.
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: Free memory at the top of the heap that glibc keeps before it hands any back (1 GiB).
TRIM_THRESHOLD = 1 << 30
#: Blocks at least this large come from ``mmap`` and go back at once (32 MiB, glibc's largest).
MMAP_THRESHOLD = 32 << 20

_LOCK = threading.Lock()
_applied: HeapSetting | None = None


@dataclass(frozen=True)
class HeapSetting:
    """What :func:`keep_freed_memory` did: whether it applied, and what it told the allocator."""

    applied: bool
    detail: str

    def __str__(self) -> str:
        return self.detail


def _libc() -> Any:
    """The C library, if it is glibc (the one with ``mallopt`` and ``gnu_get_libc_version``)."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
    except OSError:
        return None
    if not (hasattr(libc, "mallopt") and hasattr(libc, "gnu_get_libc_version")):
        return None
    libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    libc.mallopt.restype = ctypes.c_int
    libc.gnu_get_libc_version.restype = ctypes.c_char_p
    return libc


def keep_freed_memory() -> HeapSetting:
    """Keep freed memory in the heap (glibc ``mallopt``); the first call sets it, later ones report it."""
    global _applied
    with _LOCK:
        if _applied is not None:
            return _applied
        libc = _libc()
        if libc is None:
            _applied = HeapSetting(False, "heap: allocator defaults kept (not glibc)")
            return _applied
        version = libc.gnu_get_libc_version().decode()
        trimmed = libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD)
        mapped = libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)
        if trimmed != 1 or mapped != 1:  # mallopt returns 1 on success
            _applied = HeapSetting(False, f"heap: glibc {version} refused mallopt ({trimmed}, {mapped})")
        else:
            _applied = HeapSetting(
                True,
                f"heap: freed memory kept (glibc {version}: trim threshold {TRIM_THRESHOLD >> 20} MiB, "
                f"mmap threshold {MMAP_THRESHOLD >> 20} MiB)",
            )
        return _applied
