"""The controller as the controller node runs it: the impedance torque (eq. 3, or eq. 25 for a law
that compensates) around the stiffness ``K(t)`` of a control law (:mod:`laws`, ``controller.law``: the
paper's trial-wise update eq. 7, the minimal AAN baseline eq. 31, a fixed impedance, an error-based
assistance, or one of your own), with the full model feed-forward (the paper's) or gravity only
(``controller.feedforward``); the interaction factor w_i (Sect. 2.2); the stiffness limit and the
velocity fault's hold. Each trial also closes the benchmark's metrics (:class:`metrics.TrialEffort`) from
the controller's own inputs.

Per tick (phase ``j`` of trial ``i``, phase time ``t = j dt``) :meth:`AANController.command` gives
``τ_c`` and records the ``K(t)`` it ran with; after the trial's last tick (phase ``N``, ``t = T``)
:meth:`AANController.finish_trial` computes the trial's metrics (:func:`metrics.trial_metrics`) from
them, then the law decides what the next trial starts from and the controller ``w_{i+1}``.
"""
from __future__ import annotations

import math

import numpy as np

from . import control
from .laws import LawError, TickSchedule, TimeSchedule, TrialEnd, law_class
from .metrics import TrialEffort, TrialSummary, trial_metrics
from .ops import SCALAR, broadcast
from .robot import gravity, handle_jacobian, link_constants
from .scenario import Scenario


#: how far below zero rounding may take a PSD K's diagonal and determinant (relative to K's size)
PSD_TOL = 1e-9


def _short(values) -> str:
    """A vector as an error quotes it: a few digits, in brackets; a batch as its first run's."""
    return "[" + ", ".join(f"{float(np.ravel(x)[0]):.4g}" for x in values) + "]"


#: sampling of the handle speed for the trial's smoothness (SPARC needs well above its 10 Hz cut-off), s
SPEED_PERIOD = 0.01


def needs_observer(sc: Scenario) -> bool:
    """The controller uses τ̂_i: the compensated law, or w_i from the estimated torque."""
    c = sc.controller
    return law_class(c.law).compensates or (c.w_source == "torque" and c.torque_signal == "estimated")


class AANController:
    """The impedance controller around a control law's K(t) (:mod:`laws`) with w_i (Sect. 2.2).

    Stateful as the controller node is: :meth:`command` at every tick, :meth:`observe_interaction`
    for every tick's measured interaction torque, :meth:`finish_trial` after a trial's last tick.

    ``robot``, ``cfg``, ``reference`` replace the scenario's (a batch passes namespaces whose fields
    are (B,) arrays where its runs differ); ``batch=B`` (with ``ops = ARRAY``) makes the controller's
    own state (w_i, w_{i−1}, the law's) (B,) arrays from the start.

    State: ``trial`` (0-based, the trial being run), ``w`` (w_i) and ``w_prev`` (w_{i−1}), ``law`` (the
    law's object, :class:`laws.Law`: K(t) and what it keeps between trials), ``ran`` (the K(t) this trial
    has run with, by phase), ``fault`` (velocity limit latched), ``link`` (the robot's lumped constants,
    :func:`robot.link_constants`).
    """

    def __init__(self, sc: Scenario, ops=SCALAR, *, robot=None, cfg=None, reference=None, batch: int | None = None,
                 estimates: bool | None = None):
        self.sc, self.ops = sc, ops
        # the observer's estimates reach the controller (for its error metric): when the law or w_i uses them
        self.estimates = needs_observer(sc) if estimates is None else estimates
        self.robot = robot if robot is not None else sc.robot
        self.link = link_constants(self.robot)
        self.cfg = cfg if cfg is not None else sc.controller
        self.ref = reference if reference is not None else sc.reference
        self.N, self.dt, self.stride = sc.steps_per_trial, sc.dt, sc.sample_stride
        c = self.cfg
        if batch is not None and ops is SCALAR:
            raise ValueError("batch=B needs ops=ARRAY")
        self.trial = 0
        w = c.w_initial if batch is None else broadcast(c.w_initial, batch)
        self.w = w
        self.w_prev = w                                   # w_0 := w_1 (the readings, README)
        self.law = law_class(c.law)(c.law_params, ops, batch, self._schedule)
        self.speed_stride = max(1, int(round(SPEED_PERIOD / self.dt)))
        self.fault = False
        self._begin()

    def _schedule(self, fill=None):
        """A per-phase store for the law: by tick (lockstep)."""
        return TickSchedule(self.N, fill)

    # -- between trials ------------------------------------------------------------------------
    def at_trial_start(self) -> bool:
        """Nothing of the current trial has been commanded yet (a trial boundary)."""
        return self._end is None and all(K is None for K in self.ran.values)

    def reconfigure(self, cfg, w=None) -> None:
        """Between trials: the controller's parameters ``cfg`` (:class:`scenario.ControllerParams`)
        from the next trial on; ``w``: the interaction factor of the next trial, the update restarting
        from it (w_{i−1} = w_i, as at trial 1). ValueError during a trial."""
        if not self.at_trial_start():
            raise ValueError(f"trial {self.trial + 1} is running: parameters change between trials")
        if cfg.law != self.cfg.law:
            raise ValueError("controller.law is structural: it cannot change between trials")
        self.cfg = cfg
        self.law.reconfigure(cfg.law_params)
        if w is not None:
            self.w = self.w_prev = self.ops.minimum(self.ops.maximum(w, cfg.w_min), cfg.w_max)
        self._begin()

    # -- per trial ---------------------------------------------------------------------------
    def _begin(self):
        self.law.begin_trial(self.w, self.w_prev)
        self.ran = self._schedule()                       # this trial's K(t) by phase (after the limit)
        self._samples_hat, self._samples_tau = [], []
        self._max_torque = 0.0
        self._limited = 0
        self._end = None                                  # (q, dq) at the trial's last tick
        self._tau_done = False
        self._effort = TrialEffort(self.ops)
        self._held = {}                                   # phase → (τ̂_i or None, q̇, h) until its interaction

    def impedance(self, j: int, t: float, q, dq, tau_hat=(0.0, 0.0)):
        """The impedance law (eq. 3 or 25) around the law's ``K(t)`` at phase ``j`` and phase time ``t``
        (s) for state ``q`` (rad), ``dq`` (rad/s) and estimate ``tau_hat`` (N·m).

        ``K(t)`` is the law's (:meth:`laws.Law.stiffness`), scaled down to the stiffness limit; a law's
        assistance (:meth:`laws.Law.assist`) is added to the command. Records nothing and ignores the
        fault hold (:meth:`command` adds both). Returns ``(tau, K, s, limited)``: ``τ_c`` (N·m),
        ``K = (k11, k12, k22)`` (N·m/rad), ``s`` (rad/s, eq. 2), and whether the limit scaled K.
        """
        ops, c, law = self.ops, self.cfg, self.law
        qd, dqd, ddqd = self.ref.at(t)
        self._qd = qd
        E = self._E = control.filtered_error(q, dq, qd, dqd)
        s = E[2]
        K, limited = control.limit_stiffness(self._checked(law.stiffness(j, t, s), s, t), c.stiffness_limit, ops)
        comp = tau_hat if law.compensates else (0.0, 0.0)
        self._g = gravity(self.link, q[0], q[1], ops)     # G(q), for the accounting too
        tau, s = control.impedance_torque(self.link, q, dq, qd, dqd, ddqd, K, comp, ops, c.feedforward == "model",
                                          self._g, E)
        assist = law.assist(j, t)
        if assist is not None:
            tau = (tau[0] + assist[0], tau[1] + assist[1])
            if self.ops is SCALAR and not (math.isfinite(assist[0]) and math.isfinite(assist[1])):
                raise LawError(f"controller.law {law.name}: its assistance {_short(assist)} N·m at phase {t:g} s of "
                               f"trial {self.trial + 1} is not finite; nothing of it was commanded")
        return tau, K, s, limited

    def _checked(self, K, s, t):
        """``K`` if it is finite and symmetric PSD (Lemma 1's premise, every law's contract), else
        :class:`laws.LawError` naming the law, the trial, the phase (and in a batch the first run that
        broke it, with its K). A state that is itself not finite (``s``: a diverging plant) is the
        plant's to report, not the law's: K passes as it is."""
        k11, k12, k22 = K
        run = None
        if self.ops is SCALAR:
            if not (math.isfinite(s[0]) and math.isfinite(s[1])):
                return K
            ok = math.isfinite(k11) and math.isfinite(k12) and math.isfinite(k22)
            if ok:                  # on K / its largest entry: the test cannot overflow (a diverging plant's K)
                m = max(abs(k11), abs(k12), abs(k22), 1.0)
                a, b, c = k11 / m, k12 / m, k22 / m
                ok = a >= -PSD_TOL and c >= -PSD_TOL and a * c - b * b >= -PSD_TOL
        else:
            k11, k12, k22 = (np.asarray(x, dtype=float) for x in (k11, k12, k22))
            with np.errstate(all="ignore"):
                # every tick of a batch: first the exact test (K ≥ 0 without tolerance; det finite ⇒ every
                # entry finite), which passes only what the tolerant one below passes; that one when it fails
                det = k11 * k22 - k12 * k12
                if np.minimum(np.minimum(k11, k22), det).min() >= 0.0 and np.isfinite(det).all():
                    return K
            with np.errstate(all="ignore"):
                diverged = ~(np.isfinite(s[0]) & np.isfinite(s[1]))
                m = np.maximum(np.maximum(np.abs(k11), np.abs(k12)), np.maximum(np.abs(k22), 1.0))
                a, b, c = k11 / m, k12 / m, k22 / m
                bad = ~(diverged | ((a >= -PSD_TOL) & (c >= -PSD_TOL) & (a * c - b * b >= -PSD_TOL)))
            ok = not bool(np.any(bad))
            if not ok:              # the K named is the first run of the batch that broke it, not run 0's
                bad, *ks = np.broadcast_arrays(bad, k11, k12, k22)
                run = int(np.flatnonzero(bad)[0])
                K = tuple(float(x.flat[run]) for x in ks)
        if not ok:
            of = "" if run is None else f" (run {run} of the batch)"
            raise LawError(f"controller.law {self.law.name}: K = {_short(K)} N·m/rad{of} at phase {t:g} s of trial "
                           f"{self.trial + 1} is not finite and symmetric positive semi-definite (Lemma 1 needs it): "
                           f"the law broke its contract; nothing of it was commanded", run)
        return K

    def guarded(self, tau, q, dq):
        """``tau`` unless the velocity limit has tripped (latched): then the safety hold, gravity
        compensation plus damping (``limits.fault_damping``), whatever the impedance law asks; either
        clipped per joint to ``limits.command_torque``."""
        ops, c = self.ops, self.cfg
        self.fault = self.fault | (ops.maximum(ops.fabs(dq[0]), ops.fabs(dq[1])) > c.velocity_limit)
        if self.fault if ops is SCALAR else self.fault.any():     # a batch: any run; the others keep their tau
            hold = self.hold(q, dq)
            tau = (ops.where(self.fault, hold[0], tau[0]), ops.where(self.fault, hold[1], tau[1]))
        L1, L2 = c.command_limit                  # the controller's own saturation, per joint
        return ops.maximum(ops.minimum(tau[0], L1), -L1), ops.maximum(ops.minimum(tau[1], L2), -L2)

    def hold(self, q, dq):
        """Gravity compensation plus damping ``G(q) − d q̇`` (N·m; ``d`` = ``limits.fault_damping``):
        the safety hold, and (real time) the command between trials."""
        g1, g2 = gravity(self.link, q[0], q[1], self.ops)
        d = self.cfg.fault_damping
        return g1 - d * dq[0], g2 - d * dq[1]

    def command(self, j: int, q, dq, tau_hat=(0.0, 0.0)):
        """Control torque ``τ_c`` (N·m) at phase ``j`` for state ``q`` (rad), ``dq`` (rad/s).

        Returns ``(tau_c, K, s)``. Records ``K`` as the one phase ``j`` ran with.
        """
        ops = self.ops
        t = j * self.dt
        tau, K, s, limited = self.impedance(j, t, q, dq, tau_hat)
        tau = self.guarded(tau, q, dq)
        self.ran.put(j, t, K)
        self._limited = self._limited + limited
        self._max_torque = ops.maximum(self._max_torque, ops.maximum(ops.fabs(tau[0]), ops.fabs(tau[1])))
        if j % self.stride == 0:
            self._samples_hat.append(tuple(tau_hat))
        qd = self._qd
        self.law.record(j, t, q, qd, K)
        h = 0.0 if j == self.N else self.dt
        self._account(q, dq, qd, tau, h, self._g, self._E[0])
        if j % self.speed_stride == 0:
            self._effort.speeds.append(self.movement_speed(q, dq))
        self._held[j] = (tuple(tau_hat) if self.estimates else None, dq, h)
        if j == self.N:
            self._end = (q, dq)
        return tau, K, s

    def _account(self, q, dq, qd, tau, h, g=None, qe=None):
        """The benchmark's sums of one command (:class:`metrics.TrialEffort`), ``h`` the step it holds;
        ``g``: G(q), ``qe`` = q − q_d, if the command has them."""
        g = gravity(self.link, q[0], q[1], self.ops) if g is None else g
        qe = (q[0] - qd[0], q[1] - qd[1]) if qe is None else qe
        self._effort.command(qe, dq, tau, (tau[0] - g[0], tau[1] - g[1]), h)

    def movement_end(self, T):
        """The end (s) of a trial's planned movement, the earliest end of the window SPARC is taken over
        (:func:`metrics.movement_window`): the minimum-jerk reference's duration (at most the trial's ``T``
        s); the whole trial for the other references."""
        return self.ops.minimum(self.ref.duration, T) if self.ref.kind == "minimum_jerk" else T

    def movement_speed(self, q, dq):
        """The speed SPARC is taken on: the handle's (end-point) speed ``‖J(q) q̇‖`` (m/s)."""
        j11, j12, j21, j22 = handle_jacobian(self.robot, q[0], q[1], self.ops)
        vx, vy = j11 * dq[0] + j12 * dq[1], j21 * dq[0] + j22 * dq[1]
        return self.ops.sqrt(vx * vx + vy * vy)

    def observe_interaction(self, j: int, tau_i):
        """The measured joint interaction torque (N·m) of phase ``j`` (for trial means and w_i)."""
        if j % self.stride == 0:
            self._samples_tau.append(tuple(tau_i))
        hat, dq, h = self._held.pop(j, (None, None, 0.0))
        self._effort.interaction(tau_i, hat, dq, h)
        if j == self.N:
            self._tau_done = True

    @property
    def trial_complete(self) -> bool:
        """Both the last tick's command and its measured interaction have been seen."""
        return self._end is not None and self._tau_done

    def finish_trial(self) -> TrialSummary:
        """Close the trial: metrics, then the law's state and ``w`` of the next trial."""
        if not self.trial_complete:
            raise RuntimeError("finish_trial before the trial's last tick and interaction were seen")
        K_by_phase = self.ran.values
        missing = self.ran.missing()
        if missing is not None:
            raise RuntimeError(f"finish_trial: phase {missing} of trial {self.trial + 1} was never commanded")
        q, dq = self._end
        qd, dqd, _ = self.ref.at(self.N * self.dt)
        m = trial_metrics(self.link, q=q, dq=dq, qd=qd, dqd=dqd, K_end=K_by_phase[self.N],
                          K_samples=K_by_phase[::self.stride], tau_samples=self._samples_tau,
                          hat_samples=self._samples_hat if self.estimates else None, K_ticks=K_by_phase,
                          dt=self.dt, w=self.w, ops=self.ops)
        m.setdefault("mean_estimated_torque", None)       # no estimate reached the controller: not 0, unknown
        m.update(self._effort.metrics(1.0 / (self.speed_stride * self.dt), self.movement_end(self.N * self.dt)))
        return self._close(m, q)

    def _close(self, m: dict, q) -> TrialSummary:
        """The trial's summary from its metrics ``m``; then the law's next trial (from what this one ran
        with, :attr:`ran`) and ``w`` of the next trial from the metrics and ``q = q(T)``."""
        ops, c = self.ops, self.cfg
        summary = TrialSummary(index=self.trial + 1, w=self.w if self.law.has_w else None, **m,
                               max_abs_torque=self._max_torque, stiffness_limited_ticks=self._limited,
                               velocity_fault=self.fault)
        # next trial
        e, tau_m, hat_m = m["tracking_error"], m["mean_interaction_torque"], m["mean_estimated_torque"]
        self.law.end_trial(self.ran, TrialEnd(q=q, e=e, metrics=m))
        j = c.w_joint
        if c.w_source != "fixed":
            if c.w_source == "torque":
                means = tau_m if c.torque_signal == "measured" else hat_m
                w = control.interaction_factor(means[j], c.torque_reference, ops)
            else:
                sig = (q if c.motion_signal == "joint_angle" else e)[j]
                w = control.interaction_factor(sig, c.motion_reference, ops)
            self.w_prev, self.w = self.w, ops.minimum(ops.maximum(w, c.w_min), c.w_max)
        else:
            self.w_prev = self.w
        self.trial += 1
        self._begin()
        return summary


class ClockedAANController(AANController):
    """The same controller by the clock (``graph.mode: realtime``, a robot that is not ours).

    Time is the phase ``t`` (s) since the trial started, as the caller measures it (the states'
    stamps): samples come when they come, with jitter, some lost. What changes against the tick
    version, and only that:

    - a law's per-phase values (eq. 7's memory ``K(t − T)``: the previous trial's K) are kept by phase
      time and linearly interpolated between the times they were computed at, held beyond their ends
      (:class:`laws.TimeSchedule`). A convex combination of symmetric PSD matrices is symmetric PSD, so
      Lemma 1 still holds;
    - the trial ends at the first state with ``t >= T``: the state at ``T`` is interpolated between
      it and the last one before ``T`` (for ``q_e(T)`` and ``V_p``), and ``K(T)`` computed there;
    - the trial means are time-weighted and the cost integral runs over the phases that arrived
      (:func:`metrics.trial_metrics` with times).

    Calls: :meth:`start` (with the trial's period T, s), then :meth:`command_at` per state and
    :meth:`observe_interaction_at` / :meth:`observe_estimate_at` per sensor reading, until
    :meth:`command_at` returns ``ended=True``; then :meth:`finish_trial`. :meth:`abort` drops a trial.
    """

    def __init__(self, sc: Scenario):
        why = law_class(sc.controller.law).lockstep_only
        if why:
            raise ValueError(f"parameter 'controller.law': {sc.controller.law} runs in lockstep only ({why})")
        self.period = None                    # T of the running trial (None: no trial running)
        super().__init__(sc)

    def _schedule(self, fill=None):
        """A per-phase store for the law: by phase time (real time)."""
        return TimeSchedule(fill)

    def _begin(self):
        super()._begin()
        self._tau_t, self._tau = [], []       # measured interaction torque samples
        self._hat_t, self._hat = [], []       # estimated
        self._last = None                     # (t, q, dq) of the last state commanded
        self._speed = []                      # ‖J q̇‖ of the states commanded (at the times in ran.times)
        self.period = None

    @property
    def running(self) -> bool:
        return self.period is not None

    def start(self, period: float) -> None:
        """Begin trial ``self.trial + 1`` of duration ``period`` (s)."""
        if not period > 0.0:
            raise ValueError(f"a trial needs a period > 0 s, got {period!r}")
        if self.period is not None:
            raise ValueError(f"trial {self.trial + 1} is running: abort it or finish it first")
        self.law.abort()                      # nothing recorded outside a trial reaches the law's next one
        self._begin()
        self.period = float(period)

    def at_trial_start(self) -> bool:
        return self.period is None

    def abort(self) -> None:
        """Drop the running trial: its samples are discarded, w_i and the law's state stay; the next
        :meth:`start` runs the same trial index again."""
        self.law.abort()
        self._begin()

    def command_at(self, t: float, q, dq, tau_hat=(0.0, 0.0)):
        """Control torque for the state ``q`` (rad), ``dq`` (rad/s) at phase ``t`` (s) of the running
        trial. Returns ``(tau_c, K, s, ended)``; ``ended``: ``t >= T``, the trial is over (call
        :meth:`finish_trial`), and ``tau_c`` is the hold of :meth:`hold` (not recorded)."""
        if self.period is None:
            raise RuntimeError("command_at without a running trial (start it first)")
        if self._last is not None and t <= self._last[0]:
            raise ValueError(f"phase {t!r} s is not after the last one, {self._last[0]!r} s")
        T = self.period
        if t >= T:
            if self._last is None:
                raise ValueError(f"the trial's first state is at phase {t!r} s, past its end T = {T!r} s")
            t0, q0, dq0 = self._last
            a = (T - t0) / (t - t0)
            lerp = lambda x0, x1: (x0[0] + a * (x1[0] - x0[0]), x0[1] + a * (x1[1] - x0[1]))
            qT, dqT = lerp(q0, q), lerp(dq0, dq)
            _, K, s, _ = self.impedance(None, T, qT, dqT, tau_hat)
            self.ran.put(None, T, K)
            self.law.record(None, T, qT, self._qd, K)
            self._end = (qT, dqT)
            self._tau_done = True
            return self.guarded(self.hold(q, dq), q, dq), K, s, True
        tau, K, s, limited = self.impedance(None, t, q, dq, tau_hat)
        tau = self.guarded(tau, q, dq)
        self._account(q, dq, self._qd, tau, 0.0 if self._last is None else t - self._last[0])
        self._speed.append(self.movement_speed(q, dq))
        self.ran.put(None, t, K)
        self.law.record(None, t, q, self._qd, K)
        self._last = (t, q, dq)
        self._limited += limited
        self._max_torque = max(self._max_torque, abs(tau[0]), abs(tau[1]))
        return tau, K, s, False

    def observe_interaction_at(self, t: float, tau_i) -> None:
        """A measured joint interaction torque (N·m) at phase ``t`` (s) of the running trial."""
        if self.period is not None and 0.0 <= t <= self.period and (not self._tau_t or t > self._tau_t[-1]):
            self._tau_t.append(t)
            self._tau.append(tuple(tau_i))
            # the patient's power with the latest state's velocity, over the time since the last sample
            h = t - self._tau_t[-2] if len(self._tau_t) > 1 else 0.0
            self._effort.interaction(tau_i, None, None if self._last is None else self._last[2], h if self._last else 0.0)

    def observe_estimate_at(self, t: float, tau_hat) -> None:
        """The observer's estimate τ̂_i (N·m) at phase ``t`` (s), for the trial's mean of it."""
        if self.period is not None and 0.0 <= t <= self.period and (not self._hat_t or t > self._hat_t[-1]):
            self._hat_t.append(t)
            self._hat.append(tuple(tau_hat))

    def finish_trial(self) -> TrialSummary:
        if self._end is None:
            raise RuntimeError("finish_trial before the trial reached its end T")
        q, dq = self._end
        qd, dqd, _ = self.ref.at(self.period)
        times, Ks = self.ran.times, self.ran.values
        m = trial_metrics(self.link, q=q, dq=dq, qd=qd, dqd=dqd, K_samples=Ks, K_ticks=Ks,
                          K_times=times, tau_samples=self._tau, tau_times=self._tau_t,
                          hat_samples=self._hat, hat_times=self._hat_t, w=self.w)
        # a signal nothing used is not required: its mean is unknown (None, never 0); one w_i needs is
        needed = self.cfg.torque_signal if self.cfg.w_source == "torque" else None
        for key, signal in (("mean_interaction_torque", "measured"), ("mean_estimated_torque", "estimated")):
            if key in m:
                continue
            if signal == needed:
                raise RuntimeError(f"trial {self.trial + 1}: no {signal} interaction torque was seen, so "
                                   f"w_{self.trial + 2} is unknown")
            m[key] = None
        # the speed resampled on a uniform grid for SPARC (states come when they come)
        grid = np.arange(0.0, self.period, SPEED_PERIOD)
        if len(self._speed) >= 2:
            self._effort.speeds = list(np.interp(grid, times[:len(self._speed)], self._speed))
        m.update(self._effort.metrics(1.0 / SPEED_PERIOD, self.movement_end(self.period)))
        return self._close(m, q)
