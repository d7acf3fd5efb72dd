"""The real-time trial protocol, ROS-free: when a trial may start, when it ends or is dropped, and what
an automatic session does next. One owner of these decisions (:class:`TrialProtocol`); the real-time
controller's trial manager only translates commands, its clocks and its safety state into calls, and
the law (:class:`aan_core.controller.ClockedAANController`) follows. Lockstep needs none of it: there
the plant's ticks are the trials (:class:`aan_core.ticks.TickGrid`).

Times are integers of nanoseconds: ``now_ns`` on the node clock (a trial's t0 is on it, the robot's
states are stamped by it), ``steady_ns`` on a steady clock (rests between trials).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

IDLE, RUNNING, ENDED = "idle", "running", "ended"


class Refused(ValueError):
    """A command the protocol cannot carry out now; the text says why, for the one who asked."""


@dataclass
class Next:
    """What an automatic session does now: ``start`` the next trial, ``end`` the session, or ``fail``
    naming why (nobody is there to release a stop or a fault)."""

    action: str
    reason: str = ""


@dataclass
class TrialProtocol:
    """The trial protocol's state. ``trials``: how many an automatic session runs; ``lead_ns``: a
    trial's t0 lies this far after its start command (the robot is at its start pose at t0);
    ``rest_ns``: an automatic session's rest between trials; ``max_period``: the longest T (s)."""

    trials: int
    lead_ns: int
    rest_ns: int
    max_period: float
    state: str = IDLE
    index: int = 1                 # the running (or next) trial, 1-based: an aborted one runs again
    done: int = 0                  # trials that reached their period
    aborted: int = 0
    t0_ns: int | None = None       # the running trial's phase 0 (node clock)
    period: float | None = None    # the running trial's T, s
    rest_from: int | None = None   # steady ns of the last trial's end (None: none ended yet)

    @property
    def running(self) -> bool:
        return self.state == RUNNING

    def refusal(self, period: float, *, fault: str | None = None, stop: str | None = None) -> str | None:
        """Why trial :attr:`index` of ``period`` s cannot start now, or None. In this order: a period no
        trial can have, the session's end, a running trial, the velocity fault (``fault``: its text),
        the protective stop (``stop``: its reason)."""
        if not (math.isfinite(period) and 0.0 < period <= self.max_period):
            return f"a trial period must be a number of seconds in (0, {self.max_period:g}]"
        if self.state == ENDED:
            return "the session has ended"
        if self.state == RUNNING:
            return f"trial {self.index} is running"
        if fault:
            return fault
        if stop:
            return f"the protective stop is engaged ({stop}); safety_reset releases it"
        return None

    def start(self, now_ns: int, period: float, *, fault: str | None = None, stop: str | None = None) -> int:
        """Start trial :attr:`index` of ``period`` s now; returns its t0 (``now_ns`` + lead).
        :class:`Refused` with :meth:`refusal`'s reason."""
        if why := self.refusal(period, fault=fault, stop=stop):
            raise Refused(why)
        self.state, self.period, self.t0_ns = RUNNING, float(period), now_ns + self.lead_ns
        return self.t0_ns

    def reached(self, steady_ns: int) -> int:
        """The running trial reached its period; returns its index. Its rest begins."""
        if self.state != RUNNING:
            raise Refused("no trial is running")
        index = self.index
        self.done += 1
        self.index += 1
        self._idle(steady_ns)
        return index

    def abort(self, steady_ns: int) -> int:
        """The running trial dropped (an operator, a protective stop); returns its index, which the next
        start runs again. Its rest begins."""
        if self.state != RUNNING:
            raise Refused("no trial is running")
        self.aborted += 1
        self._idle(steady_ns)
        return self.index

    def end(self) -> int | None:
        """The session's end (no trial follows); a running trial is dropped first (counted, as
        :meth:`abort`): returns its index, or None."""
        if self.state == ENDED:
            raise Refused("the session has ended already")
        dropped = None
        if self.state == RUNNING:
            self.aborted += 1
            dropped = self.index
        self.state, self.t0_ns, self.period = ENDED, None, None
        return dropped

    def next_auto(self, steady_ns: int, *, fault: str | None = None, stop: str | None = None) -> Next | None:
        """An automatic session's next step now, or None (a trial runs, the session ended, or the rest
        is not over)."""
        if self.state != IDLE:
            return None
        if fault:
            return Next("fail", fault)
        if stop:
            return Next("fail", f"protective stop in an automatic session: {stop}")
        if self.done >= self.trials:
            return Next("end")
        if self.rest_from is None or steady_ns - self.rest_from >= self.rest_ns:
            return Next("start")
        return None

    def phase(self, stamp_ns: int) -> float | None:
        """s from the running trial's t0 to a state stamped ``stamp_ns`` (None before t0 or between trials)."""
        return (stamp_ns - self.t0_ns) / 1e9 if self.state == RUNNING and stamp_ns >= self.t0_ns else None

    def _idle(self, steady_ns: int) -> None:
        self.state, self.t0_ns, self.period, self.rest_from = IDLE, None, None, steady_ns
