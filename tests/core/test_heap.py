"""``core.heap.keep_freed_memory``: freed memory stays in the process and is reused without faults.

The allocator setting is the whole process's, so the checks that apply it run in a child
process; the pytest process keeps glibc's defaults.
"""

from __future__ import annotations

import platform
import subprocess
import sys
import textwrap
from typing import Any

import pytest

from ellipsoid_ros.core import heap

#: Allocates arrays of 1 to 3 MiB and frees each (as a Newton step does with its stage matrices),
#: twice; prints the setting and the minor page faults of the second round.
_CHILD = textwrap.dedent(
    """
    import resource, sys
    import numpy as np
    from ellipsoid_ros.core.heap import keep_freed_memory

    setting = keep_freed_memory() if sys.argv[1] == "kept" else None

    def allocate_and_free():
        for mib in (1.0, 1.5, 2.0, 2.5, 3.0):
            a = np.ones(int(mib * (1 << 17)))
            del a

    allocate_and_free()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    allocate_and_free()
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
    again = keep_freed_memory() if setting is not None else None
    print(faults, setting is not None and setting.applied, again is setting, setting)
    """
)


def _child(mode: str) -> list[str]:
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, mode], capture_output=True, text=True, check=True, timeout=60
    ).stdout
    return out.split(maxsplit=3)


glibc = pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="needs glibc's malloc"
)


@glibc
def test_freed_memory_is_reused_without_page_faults() -> None:
    faults, applied, same, detail = _child("kept")
    assert applied == "True" and same == "True"  # a second call reports the first one's setting
    assert "freed memory kept" in detail and "trim threshold 1024 MiB" in detail
    assert int(faults) < 20  # the second round runs in the pages of the first


@glibc
def test_without_it_the_same_allocations_fault_again() -> None:
    """The premise: with glibc's defaults the freed pages go back and fault on the next round."""
    faults, *_ = _child("default")
    assert int(faults) > 200  # 10 MiB allocated: 2560 pages; 756 faulted here on glibc 2.36


class _RefusingLibc:
    """A C library whose ``mallopt`` refuses every setting (returns 0)."""

    def __init__(self) -> None:
        self.calls: list[tuple[int, int]] = []
        self.mallopt = self._mallopt
        self.gnu_get_libc_version = lambda: b"2.99"

    def _mallopt(self, param: int, value: int) -> int:
        self.calls.append((param, value))
        return 0


def test_it_says_so_when_mallopt_refuses(monkeypatch: Any) -> None:
    libc = _RefusingLibc()
    monkeypatch.setattr(heap, "_applied", None)
    monkeypatch.setattr(heap, "_libc", lambda: libc)
    setting = heap.keep_freed_memory()
    assert not setting.applied and "refused mallopt (0, 0)" in str(setting)
    assert libc.calls == [(-1, heap.TRIM_THRESHOLD), (-3, heap.MMAP_THRESHOLD)]


def test_elsewhere_than_glibc_it_does_nothing(monkeypatch: Any) -> None:
    monkeypatch.setattr(heap, "_applied", None)
    monkeypatch.setattr(heap, "_libc", lambda: None)
    setting = heap.keep_freed_memory()
    assert not setting.applied and str(setting) == "heap: allocator defaults kept (not glibc)"
