"""Domain ids are handed out once while their lock is held, and again once it is released."""

from __future__ import annotations

from pathlib import Path

import pytest

from ellipsoid_ros.ros import domain


def test_each_id_goes_to_one_holder_at_a_time(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(domain, "LOCK_PATTERN", str(tmp_path / "d{}.lock"))
    first, first_lock = domain.lock_free_domain([7, 8])
    second, second_lock = domain.lock_free_domain([7, 8])
    assert (first, second) == (7, 8)
    with pytest.raises(RuntimeError, match=r"no free ROS_DOMAIN_ID among 7\.\.8"):
        domain.lock_free_domain([7, 8])
    first_lock.close()  # the holder ends: its id is free again
    again, again_lock = domain.lock_free_domain([7, 8])
    assert again == 7
    again_lock.close()
    second_lock.close()


def test_ids_stay_where_fast_dds_ports_are_safe() -> None:
    assert min(domain.DOMAIN_IDS) >= 1 and max(domain.DOMAIN_IDS) <= 101
