"""The tick grid of a session: the one definition of stamp ↔ tick ↔ (trial, phase).

A trial of period ``T = N dt`` has ``N + 1`` ticks at phase times ``0, dt, ..., T`` (phase ``N`` is the
trial's end: the controller computes ``K(T)`` and the trial's metrics, the plant then resets or
integrates as usual). Global tick ``n`` (0-based over the whole session) is trial ``n // (N + 1)``,
phase ``n % (N + 1)``, and is stamped ``n dt`` on the graph, in integer nanoseconds: ``n * dt_ns``.
Stamps are integers so that every node maps a stamp to the same tick exactly (no float rounding).
"""
from __future__ import annotations

from dataclasses import dataclass, field


def stamp_ns(sec: int, nanosec: int) -> int:
    """Nanoseconds of a stamp given as whole seconds and nanoseconds (``builtin_interfaces/Time``)."""
    return sec * 1_000_000_000 + nanosec


def seconds_to_ns(t: float) -> int:
    """Seconds → the nearest integer nanosecond (the float error of ``t * 1e9`` rounds away)."""
    return round(t * 1e9)


class OffGrid(ValueError):
    """A stamp that is not a whole multiple of ``dt``."""


@dataclass(frozen=True)
class TickGrid:
    """Ticks of ``trials`` trials of ``N + 1`` ticks each, ``dt`` (s) apart; ``dt_ns`` = dt in ns (int).

    ``dt`` must be a whole number of nanoseconds (the scenario loader reports it naming the
    parameter); the float ``dt`` is kept for phase times ``j * dt`` (s).
    """

    dt: float
    N: int
    trials: int
    dt_ns: int = field(init=False)

    def __post_init__(self):
        dt_ns = seconds_to_ns(self.dt)
        # 1e-3 ns absorbs the float error of dt * 1e9 (6.5e-5 * 1e9 = 64999.99999999999)
        if dt_ns < 1 or abs(self.dt * 1e9 - dt_ns) > 1e-3:
            raise ValueError(f"dt = {self.dt!r} s is not a positive whole number of nanoseconds")
        if self.N < 1 or self.trials < 1:
            raise ValueError(f"a tick grid needs N >= 1 and trials >= 1, got N = {self.N}, trials = {self.trials}")
        object.__setattr__(self, "dt_ns", dt_ns)

    @property
    def ticks_per_trial(self) -> int:
        """``N + 1``: phases ``0 .. N`` of one trial."""
        return self.N + 1

    @property
    def total(self) -> int:
        """Ticks of the whole session, ``trials * (N + 1)``: ticks ``0 .. total - 1``."""
        return self.trials * (self.N + 1)

    def ns(self, n: int) -> int:
        """Stamp of tick ``n`` in integer nanoseconds: ``n * dt_ns``."""
        return n * self.dt_ns

    def tick(self, ns: int) -> int:
        """Tick stamped ``ns`` nanoseconds; :class:`OffGrid` if ``ns`` is not a multiple of ``dt_ns``.

        Any integer tick is returned (also before 0 or past :attr:`total`): the range is the caller's check.
        """
        n, rest = divmod(ns, self.dt_ns)
        if rest:
            raise OffGrid(f"stamp {ns} ns is not on the dt = {self.dt_ns} ns grid")
        return n

    def trial_phase(self, n: int) -> tuple[int, int]:
        """Global tick ``n`` → ``(trial, phase)``, both 0-based."""
        return divmod(n, self.N + 1)

    def tick_at(self, trial: int, phase: int) -> int:
        """``(trial, phase)`` → global tick: ``trial * (N + 1) + phase``."""
        return trial * (self.N + 1) + phase
