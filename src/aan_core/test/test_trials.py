"""The real-time trial protocol (aan_core.trials) alone: what it refuses and in which order, an aborted
trial's index run again, the rest between an automatic session's trials, and its end, against the
rules written out here."""
from __future__ import annotations

import math

import pytest

from aan_core.trials import ENDED, IDLE, RUNNING, Next, Refused, TrialProtocol

MS = 1_000_000


def _p(**kw) -> TrialProtocol:
    return TrialProtocol(**({"trials": 2, "lead_ns": 20 * MS, "rest_ns": 500 * MS, "max_period": 600.0} | kw))


def test_a_start_is_refused_naming_why_in_order():
    p = _p()
    for bad in (0.0, -1.0, math.nan, math.inf, 600.5):
        with pytest.raises(Refused, match=r"a trial period must be a number of seconds in \(0, 600\]"):
            p.start(0, bad)
    with pytest.raises(Refused, match="velocity fault"):
        p.start(0, 2.0, fault="velocity fault latched", stop="e-stop")          # the fault before the stop
    with pytest.raises(Refused, match=r"the protective stop is engaged \(e-stop\); safety_reset releases it"):
        p.start(0, 2.0, stop="e-stop")
    assert p.state == IDLE and p.t0_ns is None
    assert p.start(1000, 2.0) == 1000 + 20 * MS and p.state == RUNNING and p.period == 2.0
    with pytest.raises(Refused, match="trial 1 is running"):
        p.start(2000, 2.0)
    p.end()
    with pytest.raises(Refused, match="the session has ended$"):
        p.start(3000, 2.0)


def test_an_aborted_trial_runs_again_and_a_reached_one_does_not():
    p = _p()
    with pytest.raises(Refused, match="no trial is running"):
        p.abort(0)
    p.start(0, 1.0)
    assert p.phase(20 * MS - 1) is None and p.phase(20 * MS) == 0.0 and p.phase(520 * MS) == 0.5
    assert p.abort(7) == 1 and p.index == 1 and p.aborted == 1 and p.rest_from == 7 and p.phase(520 * MS) is None
    p.start(10, 1.0)
    assert p.reached(11) == 1 and (p.index, p.done, p.state) == (2, 1, IDLE)
    with pytest.raises(Refused, match="no trial is running"):
        p.reached(12)


def test_an_automatic_session_rests_between_trials_then_ends():
    p = _p()
    assert p.next_auto(0) == Next("start")                     # none ended yet: no rest before the first
    p.start(0, 1.0)
    assert p.next_auto(1) is None                             # a trial runs
    p.reached(100 * MS)
    assert p.next_auto(599 * MS) is None and p.next_auto(600 * MS) == Next("start")
    assert p.next_auto(600 * MS, stop="e-stop") == Next("fail", "protective stop in an automatic session: e-stop")
    assert p.next_auto(600 * MS, fault="velocity fault", stop="e-stop") == Next("fail", "velocity fault")
    p.start(0, 1.0)
    p.reached(700 * MS)
    assert p.done == 2 and p.next_auto(10**12) == Next("end")
    assert p.end() is None and p.state == ENDED and p.next_auto(10**12) is None
    with pytest.raises(Refused, match="the session has ended already"):
        p.end()


def test_the_end_drops_a_running_trial_and_counts_it():
    p = _p()
    p.start(0, 1.0)
    assert p.end() == 1 and p.aborted == 1 and p.state == ENDED and p.t0_ns is None

