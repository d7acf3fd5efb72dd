"""The offline runner: the node graph's trial protocol in one loop, without ROS.

Ticks (:mod:`ticks`): a trial of period ``T = N dt`` has ``N + 1`` ticks at phase times
``0, dt, ..., T``; global tick ``n`` is stamped ``n dt``. At the last tick (phase N, the trial's end)
the controller computes ``K(T)`` and the trial's metrics; the plant then resets the robot
(``reset_each_trial``) instead of integrating, or integrates as usual.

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

from . import params as P
from .controller import AANController, needs_observer
from .observer import ForceObserver
from .ops import SCALAR
from .patient import joint_torque
from .robot_sim import RobotSim, check_finite, integrates_at
from .robot import endpoint_force_to_torque
from .scenario import Scenario
from .ticks import seconds_to_ns
from .virtual_patient import PatientModel


@dataclass
class Result:
    """Outcome of a run: per-trial summaries (:class:`metrics.TrialSummary`) and (optionally) sampled traces."""

    scenario: Scenario
    trials: list
    traces: dict = field(default_factory=dict)
    saturated_steps: int = 0

    def to_json(self, mode: str = "offline") -> dict:
        return {"scenario": self.scenario.name, "mode": mode, "dt": self.scenario.dt,
                "trial_period": self.scenario.trial_period,
                "changed_from_preset": self.scenario.changed_from_preset(),
                "saturated_steps": int(self.saturated_steps),
                "trials": [t.to_json() for t in self.trials]}


#: Trace arrays of :func:`simulate` (``traces=True``): time (s), trial (0-based), q (rad), dq (rad/s),
#: s (rad/s), K (k11, k12, k22; N·m/rad), τ_c, τ_i, τ̂_i (N·m).
TRACE_KEYS = ("t", "trial", "q", "dq", "s", "K", "tau_c", "tau_i", "tau_hat")


def simulate(sc: Scenario, *, traces: bool = False, trace_stride: int | None = None,
             continuous: bool = False, observer: bool | None = None, changes: dict | None = None) -> Result:
    """Run a scenario offline, tick by tick in the order of the node graph (module docstring).

    ``continuous``: evaluate the controller and patient at every RK4 stage (ode4 on a continuous
    model) instead of holding them over the step. ``observer``: run the force observer (default:
    when the law or w_i needs it, or when traces are asked for). ``changes``: ``{trial (1-based):
    {parameter: value}}``, the run-time parameters (:data:`params.BETWEEN_TRIALS`) set at that trial's
    start, as a therapist sets them on the controller node. Raises :class:`robot_sim.DivergenceError`.
    """
    need = needs_observer(sc)
    if observer is None:
        observer = need or traces
    if need and not observer:
        raise ValueError(f"{sc.name}: this scenario's controller needs the observer")
    q0, dq0 = sc.initial_state
    plant = RobotSim(sc.robot, q0, dq0, sc.dt, sc["limits.torque"])
    ctl = AANController(sc, estimates=observer)     # an observer that runs is measured, used or not
    obs = ForceObserver(plant.link, sc.observer, sc.dt) if observer else None
    stride = trace_stride or max(1, int(round(0.01 / sc.dt)))
    tr = {k: [] for k in TRACE_KEYS} if traces else None
    summaries, saturated = run_trials(sc, plant, ctl, obs, sc.patient, SCALAR, tr, stride, continuous,
                                      changes=changes)
    res = Result(sc, summaries, saturated_steps=saturated)
    if tr is not None:
        res.traces = {k: np.asarray(v, dtype=float) for k, v in tr.items()}
    return res


def between_trials(sc: Scenario, ctl: AANController | None, changes: dict) -> Scenario:
    """Apply run-time parameter ``changes`` (``{name: value}``, :data:`params.BETWEEN_TRIALS`) at a
    trial boundary: checked by the schema, then the controller reconfigured (``interaction_factor.initial``
    sets the next trial's w_i); returns the scenario with them. ValueError naming what cannot change."""
    bad = sorted(set(changes) - set(P.BETWEEN_TRIALS))
    if bad:
        raise ValueError(f"{', '.join(bad)}: not settable between trials (those are: {', '.join(P.BETWEEN_TRIALS)})")
    new = sc.replace(**changes)
    if ctl is not None:
        w = new["interaction_factor.initial"] if "interaction_factor.initial" in changes else None
        ctl.reconfigure(new.controller, w=w)
    return new


def run_trials(sc, plant, ctl, obs, pat, ops, tr=None, stride=10, continuous=False, progress=None, changes=None):
    """The tick loop shared by :func:`simulate` (floats) and :mod:`batch` ((B,) arrays).

    Returns ``(summaries, saturated_steps)``.
    """
    if obs:
        obs.reset(plant.q, plant.dq, (0.0 * plant.q[0], 0.0 * plant.q[0]))
    patient = patient_model(sc, pat, plant, ops)
    if continuous and patient.active:
        raise ValueError("continuous=True takes an open-loop patient (the closed-loop terms of patient.* are "
                         "evaluated per tick)")
    summaries, saturated = [], 0
    running = sc                                        # with the changes made so far
    trials = sc.ticks.trials
    for i in range(trials):
        if changes and i + 1 in changes:
            running = between_trials(running, ctl, changes[i + 1])
        summary, sat = run_trial(sc, i, plant, ctl, obs, patient, pat, ops, tr, stride, continuous)
        saturated = saturated + sat
        summaries.append(summary)
        patient.end_trial()
        if progress:
            progress(i + 1, trials)
    return summaries, saturated


def patient_model(sc, pat, plant, ops) -> PatientModel:
    """The virtual patient of a run (:class:`virtual_patient.PatientModel`) on the scenario's phase grid."""
    return PatientModel(pat, sc.trial_period, ops, batch=None if ops is SCALAR else len(plant.q[0]), dt=sc.dt)


def run_trial(sc, i, plant, ctl, obs, patient, pat, ops, tr=None, stride=10, continuous=False):
    """Trial ``i`` (0-based) of the tick loop: its ``N + 1`` ticks (module docstring) under the controller
    ``ctl``, then its summary. The patient's ``end_trial`` is the caller's. Returns ``(summary,
    saturated_steps)``."""
    grid = sc.ticks
    N, dt, T = grid.N, grid.dt, sc.trial_period
    reset = sc["reset_each_trial"]
    finite = math.isfinite if ops is SCALAR else (lambda x: bool(np.isfinite(x).all()))
    hat = (0.0, 0.0)
    handle = tuple(pat.handle_force)
    saturated = 0
    n0 = grid.tick_at(i, 0)
    for j in range(N + 1):
        n = n0 + j                                  # global tick, stamped grid.ns(n)
        q, dq = plant.q, plant.dq
        tau_i = plant.interaction(patient.at(i, j * dt, q, dq, dt if j < N else 0.0, grid.ns(n)), handle)
        if obs:
            hat = obs.estimate
        tau_c, K, s = ctl.command(j, q, dq, hat)
        if tr is not None and j % stride == 0:
            for key, v in zip(TRACE_KEYS, (n * dt, i, q, dq, s, K, tau_c, tau_i, hat)):
                tr[key].append(v)
        ctl.observe_interaction(j, tau_i)
        if integrates_at(j, N, reset):
            applied, sat = plant.saturate(tau_c)
            saturated = saturated + sat
            fn = _stage_torque(ctl, plant, pat, i, j, dt, T, handle, hat, grid.ns(n)) if continuous else None
            plant.step(applied, tau_i, fn)
            check_finite(plant, sc.name, i, j, dt, finite)
            if obs:
                obs.update(q, dq, applied)
        else:
            plant.reset()
            if obs:
                obs.reset(plant.q, plant.dq)
    return ctl.finish_trial(), saturated


def _stage_torque(ctl: AANController, plant: RobotSim, pat, i, j, dt, T, handle, hat, t0_ns):
    """Stage-torque function for ``continuous=True``: the controller's law (:meth:`AANController.law`,
    phase ``j``'s memory, the tick's estimate ``hat``, no recording) and the patient re-evaluated at
    each RK4 stage, at phase time ``(j + c) dt`` and stamp ``t0_ns + c dt`` (``c``: fraction of the step)."""
    if ctl.ops is not SCALAR:
        raise ValueError("continuous=True is for single runs")

    def fn(q1, q2, dq1, dq2, c):
        t = (j + c) * dt
        tau, _, _, _ = ctl.impedance(j, t, (q1, q2), (dq1, dq2), hat)
        applied, _ = plant.saturate(tau)
        ti = joint_torque(pat, i, t, T, t0_ns + seconds_to_ns(c * dt))
        if handle != (0.0, 0.0):
            e1, e2 = endpoint_force_to_torque(plant.robot, q1, q2, handle[0], handle[1])
            ti = (ti[0] + e1, ti[1] + e2)
        return applied[0] + ti[0], applied[1] + ti[1]

    return fn
