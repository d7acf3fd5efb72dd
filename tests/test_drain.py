"""The recorder's drain at a session's end (``rehab_bringup.watch.drain``): it waits for a recorder
that a busy machine stalls, stops waiting for one that reports and has nothing more to write, and
returns what the bag lacks, for the session to name. Time is the test's own clock, advanced per spin."""
from __future__ import annotations

import types

import pytest

from rehab_bringup import watch

pytestmark = pytest.mark.unit


class _Recorder:
    def __init__(self):
        self.counts, self.reports = {}, 0

    def poll(self):
        return None


class _Procs:
    def __init__(self, rec):
        self.rec = rec

    def get(self, tag):
        return self.rec

    def raise_if_starved(self):
        pass


def _run(monkeypatch, want, script):
    """Drain ``want``; ``script(t, rec)`` is called at each spin (every 10 ms of the fake clock) and
    plays the recorder: what it counts and whether it reports."""
    clock = [0.0]
    monkeypatch.setattr(watch, "time", types.SimpleNamespace(monotonic=lambda: clock[0]))
    rec = _Recorder()

    def spin():
        clock[0] += 0.01
        script(clock[0], rec)
    took, missing = watch.drain(want, lambda: rec.counts, spin, _Procs(rec), "rec", lambda: rec.reports)
    return took, missing


def test_a_recorder_that_reports_and_has_nothing_more_is_left_naming_the_loss(monkeypatch):
    def alive(t, rec):
        rec.counts = {"/a": 5}
        rec.reports += 1                  # it reports at every spin, its counts stand still
    took, missing = _run(monkeypatch, {"/a": 5, "/b": 2}, alive)
    assert missing == {"/b": [0, 2]}
    assert watch.DRAIN_STILL_S <= took < watch.DRAIN_STILL_S + 0.1
    assert watch.lacks(missing) == "the bag lacks messages the graph sent: /b (0 of 2)"


def test_a_stalled_recorder_is_waited_for_beyond_the_still_time(monkeypatch):
    def stalled_then_catches_up(t, rec):
        if t > 3 * watch.DRAIN_STILL_S:   # silent (no report) for three still times, then all in
            rec.counts, rec.reports = {"/a": 5, "/b": 2}, rec.reports + 1
    took, missing = _run(monkeypatch, {"/a": 5, "/b": 2}, stalled_then_catches_up)
    assert missing == {} and took > 3 * watch.DRAIN_STILL_S


def test_a_recorder_that_never_reports_is_given_up_at_the_bound(monkeypatch):
    took, missing = _run(monkeypatch, {"/a": 1}, lambda t, rec: None)
    assert missing == {"/a": [0, 1]} and watch.DRAIN_MAX_S < took < watch.DRAIN_MAX_S + 0.1


def test_a_recorder_busy_with_other_topics_is_left_once_the_wanted_ones_stand_still(monkeypatch):
    """A recorder shared with other robots' graphs: its other topics keep counting, which is no sign
    that this robot's way down is still coming; the drain ends a still time after the wanted topics'
    last change, naming the loss, not at the 120 s bound."""
    def others_busy(t, rec):
        rec.counts = {"/finger1/robot_sim/transition_event": 4, "/finger2/joint_states": int(t * 1000)}
        rec.reports += 1
    took, missing = _run(monkeypatch, {"/finger1/robot_sim/transition_event": 6}, others_busy)
    assert missing == {"/finger1/robot_sim/transition_event": [4, 6]}
    assert watch.DRAIN_STILL_S <= took < watch.DRAIN_STILL_S + 0.1


def test_the_way_down_is_wanted_on_top_of_what_the_recorder_had_heard_before_it():
    """Two transition events per deactivation, added to the recorder's counts as the way down began
    (the bring-up's configure and activate: 4 already in the bag), so that the bring-up's own events
    are never taken for the way down."""
    log = [{"node": "/a/robot_sim", "transition": "deactivate", "ok": True},
           {"node": "/a/aan_controller", "transition": "deactivate", "ok": True},
           {"node": "/a/force_observer", "transition": "deactivate", "ok": False},       # refused: nothing sent
           {"node": "/a/robot_sim", "transition": "configure", "ok": True}]
    before = {"/a/robot_sim/transition_event": 4, "/a/aan_controller/transition_event": 3}
    assert watch.way_down_counts(log, before) == {"/a/robot_sim/transition_event": 6,
                                                  "/a/aan_controller/transition_event": 5}
    assert watch.way_down_counts(log) == {"/a/robot_sim/transition_event": 2, "/a/aan_controller/transition_event": 2}
