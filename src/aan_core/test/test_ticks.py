"""The tick grid: stamps in integer nanoseconds, tick ↔ (trial, phase), off-grid stamps refused."""
from __future__ import annotations

import pytest

from aan_core import scenario
from aan_core.ticks import OffGrid, TickGrid


def test_grid_of_a_scenario():
    sc = scenario.load("paper-3.1a")
    g = sc.ticks
    assert (g.dt, g.N, g.trials, g.dt_ns) == (0.001, 10000, 4, 1_000_000)
    assert g.ticks_per_trial == 10001
    assert g.total == sc.total_ticks == 40004


def test_stamps_ticks_trials_and_phases_round_trip():
    g = TickGrid(1e-3, 10, 3)
    assert g.total == 33
    for n in range(g.total):
        assert g.ns(n) == n * 1_000_000
        assert g.tick(g.ns(n)) == n
        i, j = g.trial_phase(n)
        assert (i, j) == divmod(n, 11) and 0 <= j <= 10
        assert g.tick_at(i, j) == n
    assert g.trial_phase(10) == (0, 10)        # phase N: the trial's end
    assert g.trial_phase(11) == (1, 0)


def test_off_grid_stamp_is_refused_naming_the_grid():
    g = TickGrid(1e-3, 10, 1)
    with pytest.raises(OffGrid, match=r"^stamp 1000001 ns is not on the dt = 1000000 ns grid$"):
        g.tick(1_000_001)
    assert issubclass(OffGrid, ValueError)
    assert g.tick(-2_000_000) == -2          # the range is the caller's check


def test_dt_must_be_a_whole_number_of_nanoseconds():
    assert TickGrid(6.5e-5, 10, 1).dt_ns == 65_000     # 6.5e-5 * 1e9 is not exactly 65000.0
    with pytest.raises(ValueError, match="nanoseconds"):
        TickGrid(1.0000005e-3, 10, 1)
    with pytest.raises(ValueError):
        TickGrid(1e-3, 0, 1)
