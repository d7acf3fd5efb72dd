"""What every control law is: the :class:`Law` interface, and the per-phase :class:`TickSchedule` /
:class:`TimeSchedule` a law keeps from one trial for the next (the paper's ``K(t − T)``).

A law decides two things, and only those: the stiffness ``K(t)`` (and, if it has one, a feed-forward
assistance ``F(t)``) at phase ``t`` of trial ``i``, and what it carries into trial ``i + 1`` once the
trial has ended. Everything else is the controller's (:class:`aan_core.controller.AANController`): the
impedance torque around K (eq. 3 or 25), the stiffness limit, the velocity fault and its hold, the
interaction factor ``w_i``, the metrics.

A phase is named twice, ``(j, t)``: ``j`` its tick (lockstep; None by the clock) and ``t`` its time since
the trial started (s). A law keeps per-phase values in the schedule the controller gives it
(:meth:`Law.schedule`), which looks them up by ``j`` in lockstep and interpolates by ``t`` by the clock, so
one law runs in both modes unchanged.

Symmetric 2x2 matrices are ``(k11, k12, k22)`` in N·m/rad, vectors ``(x1, x2)``; each component a float, or
a (B,) array in a batch (:mod:`aan_core.ops`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..ops import SCALAR, broadcast


class LawError(ValueError):
    """A law broke its contract (a K that is not finite and symmetric PSD, a non-finite assistance): the
    text names the law, the trial and the phase; nothing of it was commanded. ``run``: in a batch, the
    index of the run that broke it (None: a single run); ``group``: of controllers run side by side
    (:class:`batch.SideBySide`), the one whose run it is; both kept through pickling (a Dask worker's error)."""

    def __init__(self, text: str, run: int | None = None, group: int | None = None):
        super().__init__(text)
        self.run = run
        self.group = group

    def __reduce__(self):
        return type(self), (self.args[0], self.run, self.group)


class TickSchedule:
    """Values by phase tick ``j = 0 .. N`` (lockstep: one tick per phase, the same ticks every trial)."""

    def __init__(self, N: int, fill=None):
        self.values = [fill] * (N + 1)

    def at(self, j: int, t: float):
        return self.values[j]

    def put(self, j: int, t: float, value) -> None:
        self.values[j] = value

    def missing(self) -> int | None:
        """The first tick never put, or None."""
        return self.values.index(None) if None in self.values else None

    def combine(self, other: "TickSchedule", fn) -> "TickSchedule":
        """A schedule of ``fn(a, b)`` at every tick, ``a`` this one's value and ``b`` ``other``'s."""
        out = TickSchedule(len(self.values) - 1)
        out.values = [fn(a, b) for a, b in zip(self.values, other.values)]
        return out


class TimeSchedule:
    """Values at the phase times they were put (by the clock: states come when they come), linearly
    interpolated between them and held beyond both ends; ``fill`` alone: that value at every phase.
    A value is a number or a tuple of numbers (interpolated component by component).

    A convex combination of symmetric PSD matrices is symmetric PSD, so an interpolated ``K(t − T)``
    keeps Lemma 1.
    """

    def __init__(self, fill=None):
        self.fill = fill
        self.times: list = []
        self.values: list = []
        self._cursor = 0                      # lookups move forward within a trial: search from here

    @classmethod
    def of(cls, times, values) -> "TimeSchedule":
        out = cls()
        out.times, out.values = list(times), list(values)
        return out

    def put(self, j, t: float, value) -> None:
        self.times.append(t)
        self.values.append(value)

    def missing(self) -> int | None:
        return None

    def combine(self, other: "TimeSchedule", fn) -> "TimeSchedule":
        """A schedule of ``fn(a, b)`` at this one's times, ``b`` ``other``'s value there (both put at the same
        phases, as :attr:`aan_core.controller.AANController.ran` and a law's :meth:`Law.record`)."""
        if not other.times and other.fill is None:
            raise ValueError("combine with an empty schedule (nothing was put in it)")
        return TimeSchedule.of(self.times, [fn(a, other.at(None, t)) for t, a in zip(self.times, self.values)])

    def at(self, j, t: float):
        times, vals = self.times, self.values
        if not times:
            return self.fill
        i = self._cursor
        if i >= len(times) or times[i] > t:   # phases went back (a new trial): search from the start
            i = 0
        while i + 1 < len(times) and times[i + 1] <= t:
            i += 1
        self._cursor = i
        if t <= times[0]:
            return vals[0]
        if i + 1 >= len(times):
            return vals[-1]
        a = (t - times[i]) / (times[i + 1] - times[i])
        v0, v1 = vals[i], vals[i + 1]
        if not isinstance(v0, tuple):          # a number per phase
            return v0 + a * (v1 - v0)
        return tuple(x0 + a * (x1 - x0) for x0, x1 in zip(v0, v1))


@dataclass(frozen=True)
class TrialEnd:
    """What a law may learn from at a trial's end: ``q`` = q(T) (rad), ``e`` = q_e(T) (rad), ``metrics``
    (:func:`aan_core.metrics.trial_metrics`' dict, e.g. ``tracking_error``, ``mean_interaction_torque``)."""

    q: tuple
    e: tuple
    metrics: dict


class Law:
    """One assist-as-needed control law. Subclass it in a module of :mod:`aan_core.laws` and it is found
    by name (``controller.law``): the schema's choices, the scenario checks, both controllers and the
    benchmark read the registry (:data:`aan_core.laws.LAWS`).

    Class attributes: ``name`` (the value of ``controller.law``), ``summary`` (one line for the
    parameter's description), ``PARAMS`` (its own parameters, :func:`aan_core.schema.param`; their values
    reach it as :meth:`params_from`'s object), ``has_w`` (its trials report the interaction factor w_i),
    ``compensates`` (eq. 25: the controller subtracts the observer's estimate τ̂_i), ``lockstep_only``
    (why it cannot run by the clock; empty: it can), ``rank`` (its place in the choices' order).

    An instance lives as long as its controller: ``p`` its parameters, ``ops`` the arithmetic (floats or
    arrays), ``batch`` B or None; :meth:`schedule` makes a per-phase store of the controller's mode.
    """

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    PARAMS: ClassVar[tuple] = ()
    has_w: ClassVar[bool] = False
    compensates: ClassVar[bool] = False
    lockstep_only: ClassVar[str] = ""
    rank: ClassVar[int] = 100

    def __init__(self, p: Any, ops=SCALAR, batch: int | None = None, schedule=None):
        self.p, self.ops, self.batch = p, ops, batch
        self._schedule = schedule
        self.start()

    # -- what a law declares ----------------------------------------------------------------------
    @classmethod
    def params_from(cls, values) -> Any:
        """Its parameters from a scenario's values (ROS name → value): an object whose fields it reads as
        ``self.p``; None when it has none. A batch stacks these objects field by field."""
        return None

    @classmethod
    def check(cls, values) -> None:
        """Refuse (ValueError naming the parameter) values its parameters' ranges cannot express. Run for
        every law on every scenario, as each parameter is validated whichever law is chosen."""

    # -- helpers for laws --------------------------------------------------------------------------
    def schedule(self, fill=None):
        """An empty per-phase store (every phase ``fill``) of the controller's mode."""
        return self._schedule(fill)

    def full(self, x):
        """``x`` as the controller's state: a float, or a (B,) array in a batch."""
        return x if self.batch is None else broadcast(x, self.batch)

    # -- what a law does ----------------------------------------------------------------------------
    def start(self) -> None:
        """Its state before trial 1 (called once, from the constructor)."""

    def reconfigure(self, p) -> None:
        """Between trials: new parameter values from the next trial on."""
        self.p = p

    def begin_trial(self, w, w_prev) -> None:
        """A trial starts, with interaction factors ``w_i`` and ``w_{i−1}``."""

    def stiffness(self, j, t: float, s):
        """``K(t)`` (N·m/rad, ``(k11, k12, k22)``, symmetric PSD) at phase ``(j, t)`` for the filtered
        error ``s`` (rad/s, eq. 2), before the controller's stiffness limit."""
        raise NotImplementedError

    def assist(self, j, t: float):
        """A feed-forward torque ``F(t)`` (N·m per joint) added to the command, or None."""
        return None

    def record(self, j, t: float, q, qd, K) -> None:
        """A commanded phase: ``q`` (rad), ``q_d`` (rad), the ``K`` it ran with (after the limit)."""

    def end_trial(self, ran, end: TrialEnd) -> None:
        """The trial is over: ``ran`` is the schedule of the K(t) it ran with (after the limit), ``end``
        its final state and metrics. Decide what the next trial starts from."""

    def abort(self) -> None:
        """The running trial is dropped (real time): forget what :meth:`record` collected."""


def check_psd(values, key: str) -> None:
    """ValueError unless parameter ``key`` (row-major 2x2) is symmetric positive semi-definite."""
    m = np.array(values[key]).reshape(2, 2)
    if m[0, 1] != m[1, 0] or np.linalg.eigvalsh(m).min() < -1e-12:
        raise ValueError(f"parameter {key!r}: {m.tolist()} must be symmetric positive semi-definite "
                         f"(Lemma 1 needs it)")


def symmetric3(m):
    """A row-major symmetric 2x2 parameter ``(k11, k12, k21, k22)`` as ``(k11, k12, k22)``."""
    return m[0], m[1], m[3]
