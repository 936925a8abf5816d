"""The thread count of the OpenBLAS libraries behind numpy and SciPy, for the length of a solve.

The constrained method's linear algebra is small: 6 × 6 to 24 × 24 stage matrices and one
dense matrix of a few hundred rows per Newton step. OpenBLAS splits the larger of those
calls (a Cholesky factorisation of 234 rows, say) over all cores, and when another process
keeps a core busy, as on a robot's computer, its threads wait for the busy one: with one
of two cores busy, the 3-D cold solve of ``make bench`` took 1.6×, 2.2×, 1.9×, 2.4×, 2.5×,
2.5× and 1.2× as long (medians of the runs of 2026-12-18 and of 2026-12-21 13:02, 14:48, 15:28,
17:02, 18:31 and 20:07; the table "Busy machine" of ``bench/RESULTS.md``) as with one thread, which costs
what it costs on an idle machine.

:func:`limited_threads` sets the count of every OpenBLAS library loaded into the process
under the names numpy's and SciPy's wheels and Linux distributions give it
(``libscipy_openblas*``, ``libopenblas*``; CasADi's own copy is left alone) and restores the
previous counts afterwards. It works with ``/proc/self/maps`` (Linux); elsewhere, or with
another BLAS, it does nothing, and :func:`openblas_libraries` says what it found. The count
is the process's, not the thread's: while a limited solve runs, numpy calls in other threads
run with the same count. Nested and concurrent uses share one setting: the first sets it,
the last restores it.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy  # noqa: F401  (loads numpy's OpenBLAS before the first scan)
import scipy.linalg  # noqa: F401  (and SciPy's)

__all__ = ["OpenBLAS", "limited_threads", "openblas_libraries"]

#: Base names of the shared objects taken for numpy's and SciPy's OpenBLAS.
_PREFIXES = ("libscipy_openblas", "libopenblas")
#: Entry points, by the symbol prefixes of those builds (64-bit integer builds add ``64_``).
_SYMBOLS = (
    ("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
    ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
    ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
    ("openblas_get_num_threads", "openblas_set_num_threads"),
)


@dataclass(frozen=True)
class OpenBLAS:
    """One loaded OpenBLAS library and its thread-count entry points."""

    path: str
    _get: Callable[[], Any]
    _set: Callable[[int], Any]

    def threads(self) -> int:
        """The library's current thread count."""
        return int(self._get())

    def set_threads(self, count: int) -> None:
        """Set the library's thread count."""
        self._set(int(count))


_LOCK = threading.Lock()
_FOUND: dict[str, OpenBLAS | None] = {}
_scanned = False
_depth = 0
_saved: list[tuple[OpenBLAS, int]] = []


def _mapped_paths() -> list[str]:
    """Paths of the shared objects mapped into this process whose names look like OpenBLAS."""
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as maps:
            lines = maps.readlines()
    except OSError:
        return []
    paths: list[str] = []
    for line in lines:
        fields = line.split(maxsplit=5)
        if len(fields) < 6:
            continue
        path = fields[5].strip()
        if os.path.basename(path).startswith(_PREFIXES) and ".so" in path and path not in paths:
            paths.append(path)
    return paths


def _open(path: str) -> OpenBLAS | None:
    """The entry points of the library at ``path`` (already loaded, so this opens no new copy)."""
    try:
        library = ctypes.CDLL(path)
    except OSError:
        return None
    for get_name, set_name in _SYMBOLS:
        get = getattr(library, get_name, None)
        set_ = getattr(library, set_name, None)
        if get is not None and set_ is not None:
            get.restype = ctypes.c_int
            get.argtypes = []
            set_.restype = None
            set_.argtypes = [ctypes.c_int]
            return OpenBLAS(path, get, set_)
    return None


def openblas_libraries(rescan: bool = False) -> list[OpenBLAS]:
    """The OpenBLAS libraries that :func:`limited_threads` controls.

    The process's mappings are read once (that takes milliseconds) and remembered; ``rescan``
    reads them again, for libraries loaded since. This module imports numpy and SciPy's linear
    algebra, so their libraries are loaded before the first scan.
    """
    with _LOCK:
        return _libraries(rescan)


def _libraries(rescan: bool = False) -> list[OpenBLAS]:
    global _scanned
    if rescan or not _scanned:
        for path in _mapped_paths():
            if path not in _FOUND:
                _FOUND[path] = _open(path)
        _scanned = True
    return [lib for lib in _FOUND.values() if lib is not None]


@contextlib.contextmanager
def limited_threads(count: int | None) -> Iterator[None]:
    """Run the body with numpy's and SciPy's OpenBLAS on ``count`` threads (``None``: unchanged)."""
    global _depth, _saved
    if count is None:
        yield
        return
    if count < 1:
        raise ValueError(f"blas_threads must be >= 1 or None, got {count}")
    with _LOCK:
        if _depth == 0:
            _saved = [(lib, lib.threads()) for lib in _libraries()]
            for lib, _ in _saved:
                lib.set_threads(count)
        _depth += 1
    try:
        yield
    finally:
        with _LOCK:
            _depth -= 1
            if _depth == 0:
                for lib, previous in _saved:
                    lib.set_threads(previous)
                _saved = []
