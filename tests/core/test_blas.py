"""The OpenBLAS thread count of a constrained solve (``core.blas``): set for its length, then restored."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from ellipsoid_ros.core import blas, ilqr
from ellipsoid_ros.core.errors import ScenarioError
from ellipsoid_ros.core.ilqr import solve_constrained
from ellipsoid_ros.core.scenario import Scenario, load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "config" / "scenarios"


def _numpy_uses_openblas() -> bool:
    config = np.show_config(mode="dicts")
    return "openblas" in str(config["Build Dependencies"]["blas"]["name"]).lower()


@pytest.fixture(scope="module")
def libraries() -> list[blas.OpenBLAS]:
    found = blas.openblas_libraries()
    if not found:
        # The pinned numpy and SciPy wheels bring OpenBLAS; another BLAS is not controlled.
        assert not _numpy_uses_openblas(), "numpy is built with OpenBLAS, but its library was not found"
        pytest.skip("numpy's BLAS is not OpenBLAS: limited_threads does nothing here")
    return found


def test_numpy_and_scipy_libraries_are_found_and_casadis_is_not(libraries: list[blas.OpenBLAS]) -> None:
    names = [Path(lib.path).name for lib in libraries]
    assert any("64" in name for name in names), names  # numpy's 64-bit-integer build
    assert len(set(names)) == len(names)
    assert not any("casadi" in name for name in names)


def test_the_count_is_set_inside_and_restored_after(libraries: list[blas.OpenBLAS]) -> None:
    before = [lib.threads() for lib in libraries]
    with blas.limited_threads(1):
        assert [lib.threads() for lib in libraries] == [1] * len(libraries)
        with blas.limited_threads(1):  # nested: the outer one restores
            pass
        assert [lib.threads() for lib in libraries] == [1] * len(libraries)
    assert [lib.threads() for lib in libraries] == before


def test_the_count_is_restored_when_the_body_raises(libraries: list[blas.OpenBLAS]) -> None:
    before = [lib.threads() for lib in libraries]
    with pytest.raises(RuntimeError, match="inside"), blas.limited_threads(1):
        raise RuntimeError("inside")
    assert [lib.threads() for lib in libraries] == before


def test_overlapping_uses_from_two_threads_restore_once_both_are_done(libraries: list[blas.OpenBLAS]) -> None:
    before = [lib.threads() for lib in libraries]
    entered, release = threading.Event(), threading.Event()
    seen: list[list[int]] = []

    def other() -> None:
        with blas.limited_threads(1):
            entered.set()
            release.wait(10.0)

    worker = threading.Thread(target=other)
    worker.start()
    assert entered.wait(10.0)
    with blas.limited_threads(1):
        pass
    seen.append([lib.threads() for lib in libraries])  # the other thread is still inside
    release.set()
    worker.join(10.0)
    assert seen == [[1] * len(libraries)]
    assert [lib.threads() for lib in libraries] == before


def test_none_leaves_the_count_alone_and_bad_counts_are_refused(libraries: list[blas.OpenBLAS]) -> None:
    before = [lib.threads() for lib in libraries]
    with blas.limited_threads(None):
        assert [lib.threads() for lib in libraries] == before
    with pytest.raises(ValueError, match="blas_threads"), blas.limited_threads(0):
        pass
    assert [lib.threads() for lib in libraries] == before


@pytest.fixture(scope="module")
def paper() -> Scenario:
    return load_scenario(SCENARIOS / "paper_obstacle.yaml")


def test_a_constrained_solve_runs_on_the_count_it_was_given(
    libraries: list[blas.OpenBLAS], paper: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    before = [lib.threads() for lib in libraries]
    inside: list[list[int]] = []
    real = ilqr._solve_with_fallbacks

    def spy(*args: object, **kwargs: object) -> object:
        inside.append([lib.threads() for lib in libraries])
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(ilqr, "_solve_with_fallbacks", spy)
    solve_constrained(paper, max_iterations=1, certify_result=False)
    solve_constrained(paper, max_iterations=1, certify_result=False, blas_threads=None)
    assert inside == [[1] * len(libraries), before]
    assert [lib.threads() for lib in libraries] == before


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "1"])
def test_solve_constrained_refuses_a_bad_thread_count(paper: Scenario, bad: object) -> None:
    with pytest.raises(ScenarioError, match="blas_threads"):
        solve_constrained(paper, blas_threads=bad)
