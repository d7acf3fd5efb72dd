"""The trial protocol: plant, controller and metrics as the nodes run them, and the offline runner.

Ticks. A trial of period ``T = N dt`` has ``N + 1`` ticks at phase times ``0, dt, ..., T``; global tick
``n`` is trial ``n // (N + 1)``, phase ``n % (N + 1)``, stamped ``n dt`` on the graph. At the last tick
(phase N, the trial's end) the controller computes ``K(T)`` and the trial's metrics; the plant then
resets the robot (``reset_each_trial``) instead of integrating, or integrates as usual.

Each tick, in this order (the node graph does the same, message by message):
1. the plant's state ``(q, q̇)`` at the tick; 2. the patient's torque ``τ_i`` for the tick;
3. the observer's estimate ``τ̂_i`` (from data up to the previous tick); 4. the controller's ``τ_c``;
5. the plant saturates ``τ_c``, integrates one RK4 step with ``τ_c + τ_i`` held, and the observer
advances with the torque actually applied.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import control
from .observer import ForceObserver
from .ops import SCALAR
from .patient import joint_torque
from .robot import endpoint_force_to_torque, link_constants, mass_matrix, rk4_step, gravity
from .scenario import Scenario


class DivergenceError(RuntimeError):
    """The simulated state became non-finite (step too large, gains out of hand)."""


def check_finite(plant, name: str, i: int, j: int, dt: float, finite=math.isfinite) -> None:
    """Raise :class:`DivergenceError` if the plant's state after step j of trial i is not finite."""
    if not (finite(plant.q[0]) and finite(plant.q[1]) and finite(plant.dq[0]) and finite(plant.dq[1])):
        raise DivergenceError(f"{name}: state became non-finite in trial {i + 1} at t = {j * dt:.3f} s; "
                              f"reduce dt or the gains")


def tick_of(n: int, N: int) -> tuple[int, int]:
    """Global tick ``n`` → ``(trial, phase)``, both 0-based; a trial has ``N + 1`` ticks."""
    return divmod(n, N + 1)


class Plant:
    """The robot with its actuator: saturation at ``limits.torque``, RK4 with the torque held.

    ``q``, ``dq``: joint angles (rad) and velocities (rad/s), 2-tuples of floats or (B,) arrays.
    """

    def __init__(self, robot, q0, dq0, dt: float, torque_limit, ops=SCALAR):
        self.robot, self.k, self.ops = robot, link_constants(robot), ops
        self.q0, self.dq0, self.dt, self.limit = tuple(q0), tuple(dq0), dt, torque_limit
        self.reset()
        self.saturated_steps = 0

    def reset(self):
        self.q, self.dq = self.q0, self.dq0

    def interaction(self, tau_joint, handle_force):
        """Joint-space interaction torque ``τ_i = τ_joint + Jᵀ(q) F`` (N·m) the patient applies now."""
        fx, fy = handle_force
        if isinstance(fx, float) and fx == 0.0 and fy == 0.0:
            return tau_joint
        e1, e2 = endpoint_force_to_torque(self.robot, self.q[0], self.q[1], fx, fy, self.ops)
        return tau_joint[0] + e1, tau_joint[1] + e2

    def saturate(self, tau_c):
        """Actuator saturation per joint; returns ``(applied, saturated)``."""
        ops, L = self.ops, self.limit
        t1 = ops.maximum(ops.minimum(tau_c[0], L), -L)
        t2 = ops.maximum(ops.minimum(tau_c[1], L), -L)
        return (t1, t2), (t1 != tau_c[0]) | (t2 != tau_c[1])

    def step(self, tau_applied, tau_i, torque_fn=None):
        """Integrate one step with ``tau_applied + tau_i`` held (N·m). A state that blows up inside the
        step (``math.cos(inf)`` raises) becomes NaN, for :func:`check_finite` to report."""
        try:
            q1, q2, dq1, dq2 = rk4_step(self.k, self.q[0], self.q[1], self.dq[0], self.dq[1],
                                        tau_applied[0] + tau_i[0], tau_applied[1] + tau_i[1], self.dt,
                                        self.ops, torque_fn)
        except (ValueError, OverflowError):
            q1 = q2 = dq1 = dq2 = math.nan
        self.q, self.dq = (q1, q2), (dq1, dq2)


@dataclass
class TrialSummary:
    """Metrics of one trial (index 1-based, as in the paper)."""

    index: int
    w: float
    tracking_error: tuple          # q_e(T), rad
    final_position: tuple          # q(T), rad
    mean_interaction_torque: tuple  # mean of τ_i over the trial's samples, N·m
    mean_estimated_torque: tuple    # mean of τ̂_i, N·m
    mean_stiffness: tuple          # ((k11, k12), (k21, k22)), N·m/rad
    final_stiffness: tuple
    cost: float                    # V(T) = V_p(T) + V_c(T), eq. (4)
    cost_p: float
    cost_c: float
    max_abs_torque: float          # largest |τ_c| commanded, N·m
    stiffness_limited_ticks: int
    velocity_fault: bool

    def to_json(self) -> dict:
        f = lambda x: [f(v) for v in x] if isinstance(x, (tuple, list, np.ndarray)) else float(x)
        return {"index": self.index, "w": None if self.w is None else float(self.w), "tracking_error": f(self.tracking_error),
                "final_position": f(self.final_position),
                "mean_interaction_torque": f(self.mean_interaction_torque),
                "mean_estimated_torque": f(self.mean_estimated_torque),
                "mean_stiffness": f(self.mean_stiffness), "final_stiffness": f(self.final_stiffness),
                "cost": float(self.cost), "cost_p": float(self.cost_p), "cost_c": float(self.cost_c),
                "max_abs_torque": float(self.max_abs_torque),
                "stiffness_limited_ticks": int(self.stiffness_limited_ticks),
                "velocity_fault": bool(self.velocity_fault)}


class AANController:
    """The impedance controller with the trial-wise stiffness update (eq. 7) and w_i (Sect. 2.2).

    Stateful as the controller node is: :meth:`command` at every tick, :meth:`observe_interaction`
    for every tick's measured interaction torque, :meth:`finish_trial` after a trial's last tick.
    """

    def __init__(self, sc: Scenario, ops=SCALAR, *, robot=None, cfg=None, reference=None):
        self.sc, self.ops = sc, ops
        self.k = link_constants(robot if robot is not None else sc.robot)
        self.cfg = cfg if cfg is not None else sc.controller
        self.ref = reference if reference is not None else sc.reference
        self.N, self.dt, self.stride = sc.steps_per_trial, sc.dt, sc.sample_stride
        c = self.cfg
        self.trial = 0
        self.w = c.w_initial
        self.w_prev = c.w_initial                       # w_0 := w_1 (NOTES.md)
        self.memory = [tuple(c.initial_memory)] * (self.N + 1)   # K(t − T) by phase, trial 1
        self.K_k = c.minimal_initial_stiffness            # eq. (31) trial gain, K_k = k I
        self.r_hist: list = []                            # r̄ of past trials (eq. 31)
        self.fault = False
        self._begin()

    # -- per trial ---------------------------------------------------------------------------
    def _begin(self):
        c = self.cfg
        if c.law == "minimal":
            self._a = self._b = None
        else:
            self._a, self._b = control.update_gain(self.w, self.w_prev, c.gamma)
        self._new_memory = [None] * (self.N + 1)
        self._samples_K, self._samples_hat, self._samples_tau = [], [], []
        self._vc_integral = 0.0
        self._last_k2 = None
        self._max_torque = 0.0
        self._limited = 0
        self._end = None
        self._tau_done = False

    def stiffness(self, j: int, s):
        """``K(t)`` at phase ``j`` for filtered error ``s`` (eq. 7, or ``K_k I`` for eq. 31), limited."""
        if self._a is None:
            K = (self.K_k, 0.0 * s[0], self.K_k)
        else:
            K = control.stiffness_update(self._a, self._b, s, self.memory[j])
        return control.limit_stiffness(K, self.cfg.stiffness_limit, self.ops)

    def command(self, j: int, q, dq, tau_hat=(0.0, 0.0)):
        """Control torque ``τ_c`` (N·m) at phase ``j`` for state ``q`` (rad), ``dq`` (rad/s).

        Returns ``(tau_c, K, s)``. Records ``K`` as this trial's memory at phase ``j``.
        """
        ops, c = self.ops, self.cfg
        qd, dqd, ddqd = self.ref.at(j * self.dt)
        _, _, s = control.filtered_error(q, dq, qd, dqd)
        K, limited = self.stiffness(j, s)
        comp = tau_hat if c.law == "compensated" else (0.0, 0.0)
        tau, s = control.impedance_torque(self.k, q, dq, qd, dqd, ddqd, K, comp, ops)
        self.fault = self.fault | (ops.maximum(ops.fabs(dq[0]), ops.fabs(dq[1])) > c.velocity_limit)
        if ops is not SCALAR or self.fault:
            # Safety state: hold against gravity and damp, whatever the impedance law asks.
            g1, g2 = gravity(self.k, q[0], q[1], ops)
            hold = (g1 - c.fault_damping * dq[0], g2 - c.fault_damping * dq[1])
            tau = (ops.where(self.fault, hold[0], tau[0]), ops.where(self.fault, hold[1], tau[1]))
        self._new_memory[j] = K
        self._limited = self._limited + limited
        self._max_torque = ops.maximum(self._max_torque, ops.maximum(ops.fabs(tau[0]), ops.fabs(tau[1])))
        # V_c integrand ‖vec K‖², trapezoid over the trial's ticks
        k2 = K[0] * K[0] + 2.0 * K[1] * K[1] + K[2] * K[2]
        if self._last_k2 is not None:
            self._vc_integral = self._vc_integral + 0.5 * self.dt * (k2 + self._last_k2)
        self._last_k2 = k2
        if j % self.stride == 0:
            self._samples_K.append(K)
            self._samples_hat.append(tuple(tau_hat))
        if j == self.N:
            self._end = (q, dq, s, K, qd)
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
        ops, c = self.ops, self.cfg
        q, dq, s, K, qd = self._end
        mean = lambda xs: tuple(np.mean(np.asarray(xs, dtype=float), axis=0))
        Km = mean(self._samples_K)
        tau_m = mean(self._samples_tau)
        hat_m = mean(self._samples_hat)
        m11, m12, m22 = mass_matrix(self.k, q[1], ops)
        vp = 0.5 * (s[0] * (m11 * s[0] + m12 * s[1]) + s[1] * (m12 * s[0] + m22 * s[1]))
        vc = 0.5 * self.w * self.w * self._vc_integral
        e = (q[0] - qd[0], q[1] - qd[1])
        summary = TrialSummary(
            index=self.trial + 1, w=None if c.law == "minimal" else self.w, tracking_error=e, final_position=q,
            mean_interaction_torque=tau_m, mean_estimated_torque=hat_m,
            mean_stiffness=((Km[0], Km[1]), (Km[1], Km[2])), final_stiffness=((K[0], K[1]), (K[1], K[2])),
            cost=vp + vc, cost_p=vp, cost_c=vc, max_abs_torque=self._max_torque,
            stiffness_limited_ticks=self._limited, velocity_fault=self.fault)
        # next trial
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


@dataclass
class Result:
    """Outcome of a run: per-trial summaries and (optionally) sampled traces."""

    scenario: Scenario
    trials: list
    traces: dict = field(default_factory=dict)
    saturated_steps: int = 0

    def to_json(self, mode: str = "offline") -> dict:
        return {"scenario": self.scenario.name, "mode": mode, "dt": self.scenario.dt,
                "trial_period": self.scenario.trial_period,
                "saturated_steps": int(self.saturated_steps),
                "trials": [t.to_json() for t in self.trials]}


TRACE_KEYS = ("t", "trial", "q", "dq", "s", "K", "tau_c", "tau_i", "tau_hat")


def simulate(sc: Scenario, *, traces: bool = False, trace_stride: int | None = None,
             continuous: bool = False, observer: bool | None = None) -> Result:
    """Run a scenario offline, tick by tick in the order of the node graph (module docstring).

    ``continuous``: evaluate the controller and patient at every RK4 stage (ode4 on a continuous
    model) instead of holding them over the step. ``observer``: run the force observer (default:
    when the law or w_i needs it, or when traces are asked for). Raises :class:`DivergenceError`.
    """
    need = needs_observer(sc)
    if observer is None:
        observer = need or traces
    if need and not observer:
        raise ValueError(f"{sc.name}: this scenario's controller needs the observer")
    q0, dq0 = sc.initial_state
    plant = Plant(sc.robot, q0, dq0, sc.dt, sc["limits.torque"])
    ctl = AANController(sc)
    obs = ForceObserver(plant.k, sc.observer, sc.dt) if observer else None
    stride = trace_stride or max(1, int(round(0.01 / sc.dt)))
    tr = {k: [] for k in TRACE_KEYS} if traces else None
    summaries, saturated = run_trials(sc, plant, ctl, obs, sc.patient, SCALAR, tr, stride, continuous)
    res = Result(sc, summaries, saturated_steps=saturated)
    if tr is not None:
        res.traces = {k: np.asarray(v, dtype=float) for k, v in tr.items()}
    return res


def needs_observer(sc: Scenario) -> bool:
    """The controller uses τ̂_i: the compensated law, or w_i from the estimated torque."""
    c = sc.controller
    return c.law == "compensated" or (c.w_source == "torque" and c.torque_signal == "estimated")


def run_trials(sc, plant, ctl, obs, pat, ops, tr=None, stride=10, continuous=False, progress=None):
    """The tick loop shared by :func:`simulate` (floats) and :mod:`batch` ((B,) arrays).

    Returns ``(summaries, saturated_steps)``.
    """
    N, dt, T = sc.steps_per_trial, sc.dt, sc.trial_period
    dt_ns = round(dt * 1e9)                  # tick n is stamped n * dt_ns (as on the graph)
    reset = sc["reset_each_trial"]
    finite = math.isfinite if ops is SCALAR else (lambda x: bool(np.all(np.isfinite(x))))
    if obs:
        obs.reset(plant.q, plant.dq, (0.0 * plant.q[0], 0.0 * plant.q[0]))
    hat = (0.0, 0.0)
    handle = tuple(pat.handle_force)
    summaries, saturated = [], 0
    for i in range(sc.trials):
        for j in range(N + 1):
            q, dq = plant.q, plant.dq
            tau_i = plant.interaction(joint_torque(pat, i, j * dt, T, (i * (N + 1) + j) * dt_ns), handle)
            if obs:
                hat = obs.estimate
            tau_c, K, s = ctl.command(j, q, dq, hat)
            if tr is not None and j % stride == 0:
                for key, v in zip(TRACE_KEYS, ((i * (N + 1) + j) * dt, i, q, dq, s, K, tau_c, tau_i, hat)):
                    tr[key].append(v)
            ctl.observe_interaction(j, tau_i)
            if j < N or not reset:
                applied, sat = plant.saturate(tau_c)
                saturated = saturated + sat
                fn = (_stage_torque(ctl, plant, pat, i, j, dt, T, handle, hat, (i * (N + 1) + j) * dt_ns)
                      if continuous else None)
                plant.step(applied, tau_i, fn)
                check_finite(plant, sc.name, i, j, dt, finite)
                if obs:
                    obs.update(q, dq, applied)
            else:
                plant.reset()
                if obs:
                    obs.reset(plant.q, plant.dq)
        summaries.append(ctl.finish_trial())
        if progress:
            progress(i + 1, sc.trials)
    return summaries, saturated


def _stage_torque(ctl, plant, pat, i, j, dt, T, handle, hat, t0_ns):
    """Stage-torque function for ``continuous=True``: controller and patient re-evaluated per stage."""
    mem = ctl.memory[j]
    cfg, k = ctl.cfg, ctl.k

    if ctl.ops is not SCALAR:
        raise ValueError("continuous=True is for single runs")

    def fn(q1, q2, dq1, dq2, c):
        t = (j + c) * dt
        qd, dqd, ddqd = ctl.ref.at(t)
        _, _, s = control.filtered_error((q1, q2), (dq1, dq2), qd, dqd)
        if ctl._a is None:
            K = (ctl.K_k, 0.0, ctl.K_k)
        else:
            K = control.stiffness_update(ctl._a, ctl._b, s, mem)
        K, _ = control.limit_stiffness(K, cfg.stiffness_limit)
        comp = hat if cfg.law == "compensated" else (0.0, 0.0)
        tau, _ = control.impedance_torque(k, (q1, q2), (dq1, dq2), qd, dqd, ddqd, K, comp)
        applied, _ = plant.saturate(tau)
        ti = joint_torque(pat, i, t, T, t0_ns + round(c * dt * 1e9))
        if handle != (0.0, 0.0):
            e1, e2 = endpoint_force_to_torque(plant.robot, q1, q2, handle[0], handle[1])
            ti = (ti[0] + e1, ti[1] + e2)
        return applied[0] + ti[0], applied[1] + ti[1]

    return fn
