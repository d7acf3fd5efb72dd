"""The controller as the controller node runs it: the impedance law with the trial-wise stiffness
update (eq. 7) and the interaction factor w_i (Sect. 2.2); by parameter the force-compensated law
(eq. 25) or the minimal AAN baseline (eq. 31).

Per tick (phase ``j`` of trial ``i``, phase time ``t = j dt``) :meth:`AANController.command` gives
``τ_c`` and records ``K(t)`` as the next trial's memory ``K(t − T)``; after the trial's last tick
(phase ``N``, ``t = T``) :meth:`AANController.finish_trial` computes the trial's metrics
(:func:`metrics.trial_metrics`) and ``w_{i+1}`` (or ``K_{k+1}``).
"""
from __future__ import annotations

from . import control
from .metrics import TrialSummary, trial_metrics
from .ops import SCALAR, broadcast
from .robot import gravity, link_constants
from .scenario import Scenario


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

    def __init__(self, sc: Scenario, ops=SCALAR, *, robot=None, cfg=None, reference=None, batch: int | None = None):
        self.sc, self.ops = sc, ops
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
        self.K_k = K_k                                    # eq. (31) trial gain, K_k = k I
        self.r_hist: list = []                            # r̄ of past trials (eq. 31)
        self.fault = False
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

    def law(self, j: int, t: float, q, dq, tau_hat=(0.0, 0.0)):
        """The impedance law (eq. 3, 25 or 31) at phase ``j`` (whose memory ``K(t − T)`` it uses) and
        phase time ``t`` (s) for state ``q`` (rad), ``dq`` (rad/s) and estimate ``tau_hat`` (N·m).

        ``K(t)`` is eq. (7) from ``s(t)`` and the memory (or ``K_k I``, eq. 31), scaled down to the
        stiffness limit. Records nothing and ignores the fault hold (:meth:`command` adds both).
        Returns ``(tau, K, s, limited)``: ``τ_c`` (N·m), ``K = (k11, k12, k22)`` (N·m/rad), ``s``
        (rad/s, eq. 2), and whether the limit scaled K.
        """
        ops = self.ops
        qd, dqd, ddqd = self.ref.at(t)
        _, _, s = control.filtered_error(q, dq, qd, dqd)
        if self._gain_a is None:
            K = (self.K_k, 0.0 * s[0], self.K_k)
        else:
            K = control.stiffness_update(self._gain_a, self._gain_b, s, self.memory[j])
        K, limited = control.limit_stiffness(K, self.cfg.stiffness_limit, ops)
        comp = tau_hat if self._compensated else (0.0, 0.0)
        tau, s = control.impedance_torque(self.link, q, dq, qd, dqd, ddqd, K, comp, ops)
        return tau, K, s, limited

    def command(self, j: int, q, dq, tau_hat=(0.0, 0.0)):
        """Control torque ``τ_c`` (N·m) at phase ``j`` for state ``q`` (rad), ``dq`` (rad/s).

        Returns ``(tau_c, K, s)``. Records ``K`` as this trial's memory at phase ``j``.
        """
        ops, c = self.ops, self.cfg
        tau, K, s, limited = self.law(j, j * self.dt, q, dq, tau_hat)
        self.fault = self.fault | (ops.maximum(ops.fabs(dq[0]), ops.fabs(dq[1])) > c.velocity_limit)
        if ops is not SCALAR or self.fault:
            # Safety state: hold against gravity and damp, whatever the impedance law asks.
            g1, g2 = gravity(self.link, q[0], q[1], ops)
            hold = (g1 - c.fault_damping * dq[0], g2 - c.fault_damping * dq[1])
            tau = (ops.where(self.fault, hold[0], tau[0]), ops.where(self.fault, hold[1], tau[1]))
        self._new_memory[j] = K
        self._limited = self._limited + limited
        self._max_torque = ops.maximum(self._max_torque, ops.maximum(ops.fabs(tau[0]), ops.fabs(tau[1])))
        if j % self.stride == 0:
            self._samples_hat.append(tuple(tau_hat))
        if j == self.N:
            self._end = (q, dq)
        return tau, K, s

    def observe_interaction(self, j: int, tau_i):
        """The measured joint interaction torque (N·m) of phase ``j`` (for trial means and w_i)."""
        if j % self.stride == 0:
            self._samples_tau.append(tuple(tau_i))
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
        ops, c = self.ops, self.cfg
        q, dq = self._end
        qd, dqd, _ = self.ref.at(self.N * self.dt)
        # K's cost integral and samples from this trial's K by phase, kept anyway as the next memory:
        # no per-tick work for them in command().
        m = trial_metrics(self.link, q=q, dq=dq, qd=qd, dqd=dqd, K_end=K_by_phase[self.N],
                          K_samples=K_by_phase[::self.stride], tau_samples=self._samples_tau,
                          hat_samples=self._samples_hat, K_ticks=K_by_phase, dt=self.dt, w=self.w, ops=ops)
        summary = TrialSummary(index=self.trial + 1, w=None if c.law == "minimal" else self.w, **m,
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
                sig = (tau_m if c.torque_signal == "measured" else hat_m)[j]
                w = control.interaction_factor(sig, c.torque_reference, ops)
            else:
                sig = (q if c.motion_signal == "joint_angle" else e)[j]
                w = control.interaction_factor(sig, c.motion_reference, ops)
            self.w_prev, self.w = self.w, ops.minimum(ops.maximum(w, c.w_min), c.w_max)
        else:
            self.w_prev = self.w
        self.memory = self._new_memory
        self.trial += 1
        self._begin()
        return summary
