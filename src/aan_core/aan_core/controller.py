"""The controller as the controller node runs it: the impedance law with the trial-wise stiffness
update (eq. 7) and the interaction factor w_i (Sect. 2.2); by parameter the force-compensated law
(eq. 25) or the minimal AAN baseline (eq. 31), and for the benchmark (:mod:`benchmark`) a fixed
impedance and an error-based assistance with forgetting (Emken et al. 2007), with the full model
feed-forward (the paper's) or gravity only (``controller.feedforward``). Each trial also closes the
benchmark's metrics (:class:`metrics.TrialEffort`) from the controller's own inputs.

Per tick (phase ``j`` of trial ``i``, phase time ``t = j dt``) :meth:`AANController.command` gives
``τ_c`` and records ``K(t)`` as the next trial's memory ``K(t − T)``; after the trial's last tick
(phase ``N``, ``t = T``) :meth:`AANController.finish_trial` computes the trial's metrics
(:func:`metrics.trial_metrics`) and ``w_{i+1}`` (or ``K_{k+1}``).
"""
from __future__ import annotations

import math

import numpy as np

from . import control
from .metrics import TrialEffort, TrialSummary, trial_metrics
from .ops import SCALAR, broadcast
from .robot import gravity, link_constants
from .scenario import Scenario

#: the laws with an interaction factor w_i (the others report none)
HAS_W = ("proposed", "compensated")

#: sampling of the joint speed for the trial's smoothness (SPARC needs well above its 10 Hz cut-off), s
SPEED_PERIOD = 0.01


def needs_observer(sc: Scenario) -> bool:
    """The controller uses τ̂_i: the compensated law, or w_i from the estimated torque."""
    c = sc.controller
    return c.law == "compensated" or (c.w_source == "torque" and c.torque_signal == "estimated")


class AANController:
    """The impedance controller with the trial-wise stiffness update (eq. 7) and w_i (Sect. 2.2).

    Stateful as the controller node is: :meth:`command` at every tick, :meth:`observe_interaction`
    for every tick's measured interaction torque, :meth:`finish_trial` after a trial's last tick.

    ``robot``, ``cfg``, ``reference`` replace the scenario's (a batch passes namespaces whose fields
    are (B,) arrays where its runs differ); ``batch=B`` (with ``ops = ARRAY``) makes the controller's
    own state (w_i, w_{i−1}, K_k, the memory K(t − T)) (B,) arrays from the start.

    State: ``trial`` (0-based, the trial being run), ``w`` (w_i) and ``w_prev`` (w_{i−1}), ``memory``
    (``K(t − T)`` by phase, ``N + 1`` entries), ``K_k`` (N·m/rad, eq. 31's trial gain), ``fault``
    (velocity limit latched), ``link`` (the robot's lumped constants, :func:`robot.link_constants`).
    """

    def __init__(self, sc: Scenario, ops=SCALAR, *, robot=None, cfg=None, reference=None, batch: int | None = None,
                 estimates: bool | None = None):
        self.sc, self.ops = sc, ops
        # the observer's estimates reach the controller (for its error metric): when the law or w_i uses them
        self.estimates = needs_observer(sc) if estimates is None else estimates
        self.link = link_constants(robot if robot is not None else sc.robot)
        self.cfg = cfg if cfg is not None else sc.controller
        self.ref = reference if reference is not None else sc.reference
        self.N, self.dt, self.stride = sc.steps_per_trial, sc.dt, sc.sample_stride
        c = self.cfg
        self._compensated = c.law == "compensated"        # eq. (25): subtract τ̂_i
        self.trial = 0
        w, K_k, memory = c.w_initial, c.minimal_initial_stiffness, tuple(c.initial_memory)
        if batch is not None:
            if ops is SCALAR:
                raise ValueError("batch=B needs ops=ARRAY")
            w, K_k = broadcast(w, batch), broadcast(K_k, batch)
            memory = tuple(broadcast(x, batch) for x in memory)
        self.w = w
        self.w_prev = w                                   # w_0 := w_1 (the readings, README)
        self.memory = [memory] * (self.N + 1)             # K(t − T) by phase, trial 1
        zero = 0.0 if batch is None else broadcast(0.0, batch)
        self.assist = [(zero, zero)] * (self.N + 1)       # error_based: F_i(t) by phase (N·m), trial 1: 0
        self.speed_stride = max(1, int(round(SPEED_PERIOD / self.dt)))
        self.K_k = K_k                                    # eq. (31) trial gain, K_k = k I
        self.r_hist: list = []                            # r̄ of past trials (eq. 31)
        self.fault = False
        self._begin()

    # -- between trials ------------------------------------------------------------------------
    def at_trial_start(self) -> bool:
        """Nothing of the current trial has been commanded yet (a trial boundary)."""
        return self._end is None and all(K is None for K in self._new_memory)

    def reconfigure(self, cfg, w=None) -> None:
        """Between trials: the controller's parameters ``cfg`` (:class:`scenario.ControllerParams`)
        from the next trial on; ``w``: the interaction factor of the next trial, the update restarting
        from it (w_{i−1} = w_i, as at trial 1). ValueError during a trial."""
        if not self.at_trial_start():
            raise ValueError(f"trial {self.trial + 1} is running: parameters change between trials")
        if cfg.law != self.cfg.law:
            raise ValueError("controller.law is structural: it cannot change between trials")
        self.cfg = cfg
        if w is not None:
            self.w = self.w_prev = self.ops.minimum(self.ops.maximum(w, cfg.w_min), cfg.w_max)
        self._begin()

    # -- per trial ---------------------------------------------------------------------------
    def _begin(self):
        c = self.cfg
        if c.law == "minimal":
            self._gain_a = self._gain_b = None
        else:
            self._gain_a, self._gain_b = control.update_gain(self.w, self.w_prev, c.gamma)
        self._new_memory = [None] * (self.N + 1)          # this trial's K by phase: the next trial's memory
        self._samples_hat, self._samples_tau = [], []
        self._max_torque = 0.0
        self._limited = 0
        self._end = None                                  # (q, dq) at the trial's last tick
        self._tau_done = False
        self._effort = TrialEffort(self.ops)
        self._new_assist = [None] * (self.N + 1)          # error_based: F_{i+1}(t) by phase
        self._held = {}                                   # phase → (τ̂_i or None, q̇, h) until its interaction

    def law(self, j: int, t: float, q, dq, tau_hat=(0.0, 0.0)):
        """The impedance law (eq. 3, 25 or 31) at phase ``j`` (whose memory ``K(t − T)`` it uses) and
        phase time ``t`` (s) for state ``q`` (rad), ``dq`` (rad/s) and estimate ``tau_hat`` (N·m).

        ``K(t)`` is eq. (7) from ``s(t)`` and the memory (or ``K_k I``, eq. 31), scaled down to the
        stiffness limit. Records nothing and ignores the fault hold (:meth:`command` adds both).
        Returns ``(tau, K, s, limited)``: ``τ_c`` (N·m), ``K = (k11, k12, k22)`` (N·m/rad), ``s``
        (rad/s, eq. 2), and whether the limit scaled K.
        """
        return self.law_with_memory(t, q, dq, tau_hat, self.memory[j], self.assist[j])

    def law_with_memory(self, t: float, q, dq, tau_hat, K_prev, assist=None):
        """:meth:`law` with the memory ``K(t − T) = K_prev`` (``(k11, k12, k22)``, N·m/rad) given, and
        (``error_based``) the assistance ``F_i(t) = assist`` (N·m per joint) added to the command."""
        ops, c = self.ops, self.cfg
        qd, dqd, ddqd = self.ref.at(t)
        self._qd = qd
        _, _, s = control.filtered_error(q, dq, qd, dqd)
        if c.law in ("fixed", "error_based"):
            K = tuple(k + 0.0 * s[0] for k in c.fixed_stiffness)
        elif self._gain_a is None:
            K = (self.K_k, 0.0 * s[0], self.K_k)
        else:
            K = control.stiffness_update(self._gain_a, self._gain_b, s, K_prev)
        K, limited = control.limit_stiffness(K, c.stiffness_limit, ops)
        comp = tau_hat if self._compensated else (0.0, 0.0)
        tau, s = control.impedance_torque(self.link, q, dq, qd, dqd, ddqd, K, comp, ops, c.feedforward == "model")
        if c.law == "error_based":
            tau = (tau[0] + assist[0], tau[1] + assist[1])
        return tau, K, s, limited

    def guarded(self, tau, q, dq):
        """``tau`` unless the velocity limit has tripped (latched): then the safety hold, gravity
        compensation plus damping (``limits.fault_damping``), whatever the impedance law asks; either
        clipped per joint to ``limits.command_torque``."""
        ops, c = self.ops, self.cfg
        self.fault = self.fault | (ops.maximum(ops.fabs(dq[0]), ops.fabs(dq[1])) > c.velocity_limit)
        if ops is not SCALAR or self.fault:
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

        Returns ``(tau_c, K, s)``. Records ``K`` as this trial's memory at phase ``j``.
        """
        ops, c = self.ops, self.cfg
        tau, K, s, limited = self.law(j, j * self.dt, q, dq, tau_hat)
        tau = self.guarded(tau, q, dq)
        self._new_memory[j] = K
        self._limited = self._limited + limited
        self._max_torque = ops.maximum(self._max_torque, ops.maximum(ops.fabs(tau[0]), ops.fabs(tau[1])))
        if j % self.stride == 0:
            self._samples_hat.append(tuple(tau_hat))
        qd = self._qd
        if c.law == "error_based":                       # F_{i+1}(t) = f_R F_i(t) + g_R e_i(t), e = q_d − q
            F = self.assist[j]
            self._new_assist[j] = (c.forgetting * F[0] + c.assist_gain * (qd[0] - q[0]),
                                   c.forgetting * F[1] + c.assist_gain * (qd[1] - q[1]))
        h = 0.0 if j == self.N else self.dt
        self._account(q, dq, qd, tau, h, j % self.speed_stride == 0)
        self._held[j] = (tuple(tau_hat) if self.estimates else None, dq, h)
        if j == self.N:
            self._end = (q, dq)
        return tau, K, s

    def _account(self, q, dq, qd, tau, h, speed: bool):
        """The benchmark's sums of one command (:class:`metrics.TrialEffort`), ``h`` the step it holds."""
        g = gravity(self.link, q[0], q[1], self.ops)
        self._effort.command((q[0] - qd[0], q[1] - qd[1]), dq, tau, (tau[0] - g[0], tau[1] - g[1]), h)
        if speed:
            self._effort.speeds.append(self.ops.sqrt(dq[0] * dq[0] + dq[1] * dq[1]))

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
        """Close the trial: metrics, memory ``K(t − T)``, and ``w`` (or ``K_k``) of the next trial."""
        if not self.trial_complete:
            raise RuntimeError("finish_trial before the trial's last tick and interaction were seen")
        K_by_phase = self._new_memory
        if None in K_by_phase:
            raise RuntimeError(f"finish_trial: phase {K_by_phase.index(None)} of trial {self.trial + 1} was "
                               f"never commanded")
        ops = self.ops
        q, dq = self._end
        qd, dqd, _ = self.ref.at(self.N * self.dt)
        # K's cost integral and samples from this trial's K by phase, kept anyway as the next memory:
        # no per-tick work for them in command().
        m = trial_metrics(self.link, q=q, dq=dq, qd=qd, dqd=dqd, K_end=K_by_phase[self.N],
                          K_samples=K_by_phase[::self.stride], tau_samples=self._samples_tau,
                          hat_samples=self._samples_hat, K_ticks=K_by_phase, dt=self.dt, w=self.w, ops=ops)
        m.update(self._effort.metrics(1.0 / (self.speed_stride * self.dt)))
        if self.cfg.law == "error_based":
            self.assist = self._new_assist
        return self._close(m, q, self._new_memory)

    def _close(self, m: dict, q, memory) -> TrialSummary:
        """The trial's summary from its metrics ``m``; then ``w`` (or ``K_k``) of the next trial from
        them and ``q = q(T)``, and ``memory`` (this trial's K) as the next trial's ``K(t − T)``."""
        ops, c = self.ops, self.cfg
        summary = TrialSummary(index=self.trial + 1, w=self.w if c.law in HAS_W else None, **m,
                               max_abs_torque=self._max_torque, stiffness_limited_ticks=self._limited,
                               velocity_fault=self.fault)
        # next trial
        e, tau_m, hat_m = m["tracking_error"], m["mean_interaction_torque"], m["mean_estimated_torque"]
        j = c.w_joint
        if c.law == "minimal":
            r = ops.sqrt(e[0] * e[0] + e[1] * e[1])        # r̄ = ‖q_e(T)‖ (reproduces K_4 = 12.501)
            prev = self.r_hist[-1] if self.r_hist else None
            self.K_k = self.K_k * control.minimal_gain_factor(r, prev, c.minimal_motion_reference,
                                                                 c.minimal_exponent, ops)
            self.r_hist.append(r)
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
        self.memory = memory
        self.trial += 1
        self._begin()
        return summary


class ClockedAANController(AANController):
    """The same controller by the clock (``graph.mode: realtime``, a robot that is not ours).

    Time is the phase ``t`` (s) since the trial started, as the caller measures it (the states'
    stamps): samples come when they come, with jitter, some lost. What changes against the tick
    version, and only that:

    - the eq. (7) memory ``K(t − T)`` is the previous trial's K at phase ``t``, linearly interpolated
      between the phases it was computed at (held beyond its ends; trial 1: ``initial_memory``). A
      convex combination of symmetric PSD matrices is symmetric PSD, so Lemma 1 still holds;
    - the trial ends at the first state with ``t >= T``: the state at ``T`` is interpolated between
      it and the last one before ``T`` (for ``q_e(T)`` and ``V_p``), and ``K(T)`` computed there;
    - the trial means are time-weighted and the cost integral runs over the phases that arrived
      (:func:`metrics.trial_metrics` with times).

    Calls: :meth:`start` (with the trial's period T, s), then :meth:`command_at` per state and
    :meth:`observe_interaction_at` / :meth:`observe_estimate_at` per sensor reading, until
    :meth:`command_at` returns ``ended=True``; then :meth:`finish_trial`. :meth:`abort` drops a trial.
    """

    def __init__(self, sc: Scenario):
        if sc.controller.law == "error_based":
            raise ValueError("parameter 'controller.law': error_based runs in lockstep only (its assistance is "
                             "learnt per tick of the phase)")
        self.period = None                    # T of the running trial (None: no trial running)
        super().__init__(sc)

    def _begin(self):
        super()._begin()
        self._t, self._K = [], []             # phase times (s) and K(t) of this trial's commands
        self._tau_t, self._tau = [], []       # measured interaction torque samples
        self._hat_t, self._hat = [], []       # estimated
        self._last = None                     # (t, q, dq) of the last state commanded
        self._cursor = 0                      # memory lookup position (phases increase)
        self._speed = []                      # ‖q̇‖ of the states commanded (at the times in _t)
        self.period = None

    @property
    def running(self) -> bool:
        return self.period is not None

    def start(self, period: float) -> None:
        """Begin trial ``self.trial + 1`` of duration ``period`` (s)."""
        if not period > 0.0:
            raise ValueError(f"a trial needs a period > 0 s, got {period!r}")
        self._begin()
        self.period = float(period)

    def at_trial_start(self) -> bool:
        return self.period is None

    def abort(self) -> None:
        """Drop the running trial: its samples are discarded, w_i and the memory stay; the next
        :meth:`start` runs the same trial index again."""
        self._begin()

    def memory_at(self, t: float):
        """``K(t − T)`` (N·m/rad, ``(k11, k12, k22)``) at phase ``t`` (s): the previous trial's K
        interpolated at ``t`` (:class:`ClockedAANController`)."""
        mem = self.memory
        if not isinstance(mem, tuple):        # trial 1: the initial memory (constant over phases)
            return mem[0]
        times, Ks = mem
        i = self._cursor
        if i >= len(times) or times[i] > t:   # phases went back (a new trial): search from the start
            i = 0
        while i + 1 < len(times) and times[i + 1] <= t:
            i += 1
        self._cursor = i
        if t <= times[0]:
            return Ks[0]
        if i + 1 >= len(times):
            return Ks[-1]
        a = (t - times[i]) / (times[i + 1] - times[i])
        K0, K1 = Ks[i], Ks[i + 1]
        return (K0[0] + a * (K1[0] - K0[0]), K0[1] + a * (K1[1] - K0[1]), K0[2] + a * (K1[2] - K0[2]))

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
            _, K, s, _ = self.law_with_memory(T, qT, dqT, tau_hat, self.memory_at(T))
            self._t.append(T)
            self._K.append(K)
            self._end = (qT, dqT)
            self._tau_done = True
            return self.guarded(self.hold(q, dq), q, dq), K, s, True
        tau, K, s, limited = self.law_with_memory(t, q, dq, tau_hat, self.memory_at(t))
        tau = self.guarded(tau, q, dq)
        self._account(q, dq, self._qd, tau, 0.0 if self._last is None else t - self._last[0], False)
        self._speed.append(math.hypot(dq[0], dq[1]))
        self._t.append(t)
        self._K.append(K)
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
        m = trial_metrics(self.link, q=q, dq=dq, qd=qd, dqd=dqd, K_samples=self._K, K_ticks=self._K,
                          K_times=self._t, tau_samples=self._tau, tau_times=self._tau_t,
                          hat_samples=self._hat, hat_times=self._hat_t, w=self.w)
        # a signal nothing used is not required (as in lockstep, its mean is then zero); a signal w_i
        # needs raises in _close
        needed = self.cfg.torque_signal if self.cfg.w_source == "torque" else None
        for key, signal in (("mean_interaction_torque", "measured"), ("mean_estimated_torque", "estimated")):
            if key in m:
                continue
            if signal == needed:
                raise RuntimeError(f"trial {self.trial + 1}: no {signal} interaction torque was seen, so "
                                   f"w_{self.trial + 2} is unknown")
            m[key] = (0.0, 0.0)
        # the speed resampled on a uniform grid for SPARC (states come when they come)
        grid = np.arange(0.0, self.period, SPEED_PERIOD)
        if len(self._speed) >= 2:
            self._effort.speeds = list(np.interp(grid, self._t[:len(self._speed)], self._speed))
        m.update(self._effort.metrics(1.0 / SPEED_PERIOD))
        return self._close(m, q, (tuple(self._t), tuple(self._K)))
