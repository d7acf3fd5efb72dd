"""./rehab session's default bag names: the scenario's whole name, and one file per session even when
two start in the same second (the name is reserved atomically). No DDS."""
from __future__ import annotations

import pytest

from rehab_bringup import session

pytestmark = pytest.mark.unit


def test_two_sessions_in_the_same_second_get_two_bags_named_after_the_whole_scenario(tmp_path, monkeypatch):
    monkeypatch.setattr(session.time, "strftime", lambda fmt: "20261216-031516")       # the same second
    names = [session.reserve_bag(n, str(tmp_path)) for n in ("paper-3.1a", "paper-3.1b", "paper-3.1a")]
    assert [p.rsplit("/", 1)[1] for p in names] == ["paper-3.1a-20261216-031516.mcap",
                                                    "paper-3.1b-20261216-031516.mcap",
                                                    "paper-3.1a-20261216-031516-2.mcap"]
    assert all((tmp_path / p.rsplit("/", 1)[1]).stat().st_size == 0 for p in names)     # reserved, empty


def test_a_reserved_bag_is_released_only_if_nothing_was_written(tmp_path):
    empty, used = session.reserve_bag("a", str(tmp_path)), session.reserve_bag("b", str(tmp_path))
    with open(used, "wb") as f:
        f.write(b"\x89MCAP0\r\n")
    session.release_bag(empty)
    session.release_bag(used)
    assert sorted(p.name.split("-")[0] for p in tmp_path.iterdir()) == ["b"]
