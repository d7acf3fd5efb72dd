"""Metrics of one trial: the one computation behind the controller's trial summaries and the bag report.

:func:`trial_metrics` closes a trial from what is known of it: the state at its end, the stiffness of
its ticks and its sampled torques. The controller (:meth:`controller.AANController.finish_trial`) gives
everything; the bag tool gives what was recorded (plain float tuples; ``None`` for what is missing) and
gets back the metrics it can compute. Components are floats or (B,) arrays (a batch), through ``ops``.

The paper's cost (eq. 4) is ``V(T) = V_p(T) + V_c(T)``:

- ``V_p = ½ sᵀ M(q) s`` at the trial's end, ``s = q̇_e + q_e`` the filtered error of eq. (2): in J
  (M in kg·m², s in rad/s);
- ``V_c = ½ w_i² ∫₀ᵀ ‖vec K(t)‖² dt`` with ``‖vec K‖² = k11² + 2 k12² + k22²`` (K symmetric), by
  the trapezoid over the trial's ``N + 1`` ticks (:func:`stiffness_cost_integral`): in
  (N·m/rad)²·s. The paper adds the two as numbers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .control import filtered_error
from .ops import SCALAR
from .robot import mass_matrix


@dataclass
class TrialSummary:
    """Metrics of one trial (index 1-based, as in the paper); the keys of :func:`trial_metrics` and
    the controller's own counters."""

    index: int
    w: float                       # w_i of the trial (None for the minimal law, which has none)
    tracking_error: tuple          # q_e(T), rad
    final_position: tuple          # q(T), rad
    mean_interaction_torque: tuple | None  # mean of τ_i over the trial's samples, N·m (None: not measured)
    mean_estimated_torque: tuple | None    # mean of τ̂_i, N·m (None: no estimate reached the controller)
    mean_stiffness: tuple          # ((k11, k12), (k21, k22)), N·m/rad
    final_stiffness: tuple
    cost: float                    # V(T) = V_p(T) + V_c(T), eq. (4)
    cost_p: float
    cost_c: float
    max_abs_torque: float          # largest |τ_c| commanded, N·m
    stiffness_limited_ticks: int
    velocity_fault: bool
    # the benchmark's metrics (:class:`TrialEffort`): None where not measured
    rms_error: float | None = None          # RMS of ‖q − q_d‖ over the trial's ticks, rad
    robot_work: float | None = None         # ∫ τ_c · q̇ dt, J
    rms_robot_torque: float | None = None   # RMS of ‖τ_c‖, N·m
    patient_effort: float | None = None     # RMS of ‖τ_i‖, N·m
    participation: float | None = None      # ∫‖τ_i‖ / (∫‖τ_i‖ + ∫‖τ_c − G(q)‖)
    work_share: float | None = None         # W_i⁺ / (W_i⁺ + W_a⁺): the patient's share of the positive work
    sparc: float | None = None              # smoothness of the end-point speed ‖J q̇‖ over the movement (:func:`sparc`, :func:`movement_window`)
    observer_error: float | None = None     # RMS of ‖τ̂_i − τ_i‖, N·m (when the controller sees τ̂_i)

    def to_json(self) -> dict:
        f = lambda x: None if x is None else [f(v) for v in x] if isinstance(x, (tuple, list, np.ndarray)) else float(x)
        opt = lambda x: None if x is None or not math.isfinite(float(x)) else float(x)
        return {"index": self.index, "w": None if self.w is None else float(self.w),
                "tracking_error": f(self.tracking_error), "final_position": f(self.final_position),
                "mean_interaction_torque": f(self.mean_interaction_torque),
                "mean_estimated_torque": f(self.mean_estimated_torque),
                "mean_stiffness": f(self.mean_stiffness), "final_stiffness": f(self.final_stiffness),
                "cost": float(self.cost), "cost_p": float(self.cost_p), "cost_c": float(self.cost_c),
                "max_abs_torque": float(self.max_abs_torque),
                "stiffness_limited_ticks": int(self.stiffness_limited_ticks),
                "velocity_fault": bool(self.velocity_fault)} | {k: opt(getattr(self, k)) for k in EFFORT_KEYS}


#: the benchmark's metrics of a trial (:class:`TrialEffort`), as TrialSummary fields
EFFORT_KEYS = ("rms_error", "robot_work", "rms_robot_torque", "patient_effort", "participation", "work_share",
               "sparc", "observer_error")


def sparc(speed, fs: float, fc: float = 10.0, threshold: float = 0.05, pad: int = 4):
    """Spectral arc length (SPARC, Balasubramanian et al., J NeuroEng Rehabil 2015) of a speed profile:
    ``speed`` sampled at ``fs`` Hz along its last axis ((n,) or (B, n)); more negative is less smooth.

    The magnitude spectrum (zero-padded to ``2^(⌈log2 n⌉ + pad)`` points) normalised to its peak, kept
    up to the adaptive cut-off: the highest frequency ``≤ fc`` Hz where it is still ``≥ threshold``; the
    arc length of that curve with the frequency axis normalised by the cut-off, negated. Dimensionless,
    independent of the profile's amplitude and duration. NaN for a profile with no motion.
    """
    v = np.asarray(speed, dtype=float)
    n = v.shape[-1]
    nfft = 1 << (int(math.ceil(math.log2(max(n, 2)))) + pad)
    f = np.fft.rfftfreq(nfft, 1.0 / fs)
    M = np.abs(np.fft.rfft(v, nfft, axis=-1))
    peak = M.max(axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        M = M / peak
    keep = f <= fc
    f, M = f[keep], M[..., keep]
    idx = np.arange(f.size)
    last = np.max(np.where(M >= threshold, idx, 0), axis=-1)              # the adaptive cut-off's index
    fcut = np.maximum(f[last], f[1])
    seg = np.sqrt((np.diff(f) / fcut[..., None]) ** 2 + np.diff(M, axis=-1) ** 2)
    arc = -np.sum(np.where(idx[:-1] < last[..., None], seg, 0.0), axis=-1)
    arc = np.where(peak[..., 0] > 0.0, arc, np.nan)
    return float(arc) if arc.ndim == 0 else arc


#: the speed, as a share of its peak, below which a movement has ended (:func:`movement_window`)
MOVEMENT_STOPPED = 0.05


def movement_window(speeds, rate: float, end, stopped: float = MOVEMENT_STOPPED) -> np.ndarray:
    """The speed profile SPARC is taken on: ``speeds`` ((n,) or (n, B), sampled at ``rate`` Hz from phase 0)
    zero from the first sample at or after ``end`` s (the planned movement's end; a float or (B,)) whose speed
    is below ``stopped`` × the profile's peak: the movement lasts its plan and then until the handle has
    stopped, so that a patient still moving at the plan's end is not cut short, and the hold's drift and
    tremor after it are not counted as the movement's."""
    x = np.asarray(speeds, dtype=float)
    k = np.arange(len(x)).reshape((-1,) + (1,) * (x.ndim - 1))
    slow = (k / rate >= np.asarray(end) - 1e-12) & (x < stopped * np.max(x, axis=0))
    first = np.where(slow.any(axis=0), np.argmax(slow, axis=0), len(x))
    return np.where(k < first, x, 0.0)


class TrialEffort:
    """Sums over a trial's ticks behind the benchmark's metrics (:data:`EFFORT_KEYS`); floats or (B,)
    arrays through ``ops``. The controller adds each tick's command (:meth:`command`), measured
    interaction (:meth:`interaction`) and, every ``speed_stride`` ticks, the handle's speed."""

    def __init__(self, ops=SCALAR):
        self.ops = ops
        self.n_cmd = self.n_int = self.n_hat = 0
        self.err2 = self.tc2 = self.assist = self.work = 0.0
        self.ti2 = self.patient = self.hat2 = 0.0
        self.pos_patient = self.pos_assist = 0.0         # ∫ max(0, τ · q̇) dt of the patient, of the assistance
        self.speeds: list = []

    def command(self, qe, dq, tau_c, tau_assist, h: float) -> None:
        """One tick: tracking error ``qe = q − q_d`` (rad), ``dq`` (rad/s), the command ``tau_c`` and its
        part beyond gravity ``tau_assist`` (N·m); ``h``: the step it is held for (s; 0 at a trial's end)."""
        sq = self.ops.sqrt
        self.n_cmd += 1
        self.err2 = self.err2 + qe[0] * qe[0] + qe[1] * qe[1]
        self.tc2 = self.tc2 + tau_c[0] * tau_c[0] + tau_c[1] * tau_c[1]
        self.assist = self.assist + sq(tau_assist[0] * tau_assist[0] + tau_assist[1] * tau_assist[1])
        if h:
            self.work = self.work + h * (tau_c[0] * dq[0] + tau_c[1] * dq[1])
            power = tau_assist[0] * dq[0] + tau_assist[1] * dq[1]
            self.pos_assist = self.pos_assist + h * self.ops.maximum(power, 0.0)

    def interaction(self, tau_i, tau_hat=None, dq=None, h: float = 0.0) -> None:
        """One tick's measured interaction torque ``tau_i`` (N·m) and, of the same tick (inputs may arrive
        in any order, so the caller pairs them): the observer's estimate ``tau_hat`` if the controller
        sees it, the velocity ``dq`` (rad/s) and the step ``h`` (s) for the patient's power."""
        self.n_int += 1
        a, b = tau_i[0] * tau_i[0], tau_i[1] * tau_i[1]
        self.ti2 = self.ti2 + a + b                     # (ti2 + a) + b: the order of the sum kept
        self.patient = self.patient + self.ops.sqrt(a + b)
        if h:
            self.pos_patient = self.pos_patient + h * self.ops.maximum(tau_i[0] * dq[0] + tau_i[1] * dq[1], 0.0)
        if tau_hat is not None:
            d1, d2 = tau_hat[0] - tau_i[0], tau_hat[1] - tau_i[1]
            self.n_hat += 1
            self.hat2 = self.hat2 + d1 * d1 + d2 * d2

    def metrics(self, speed_rate: float, movement_end=math.inf) -> dict:
        """The trial's :data:`EFFORT_KEYS` (``speed_rate``: Hz of the speed samples, the first at phase 0;
        SPARC over the movement's window, :func:`movement_window`, from ``movement_end`` s)."""
        ops = self.ops
        out = {}
        if self.n_cmd:
            out["rms_error"] = ops.sqrt(self.err2 / self.n_cmd)
            out["rms_robot_torque"] = ops.sqrt(self.tc2 / self.n_cmd)
            out["robot_work"] = self.work
        if self.n_int:
            out["patient_effort"] = ops.sqrt(self.ti2 / self.n_int)
            if self.n_cmd:
                p, a = self.patient / self.n_int, self.assist / self.n_cmd
                den = p + a
                out["participation"] = ops.where(den > 0.0, p / ops.maximum(den, 1e-300), 0.0)
                den = self.pos_patient + self.pos_assist
                out["work_share"] = ops.where(den > 0.0, self.pos_patient / ops.maximum(den, 1e-300), 0.0)
        if self.n_hat:
            out["observer_error"] = ops.sqrt(self.hat2 / self.n_hat)
        if len(self.speeds) >= 4:
            x = movement_window(self.speeds, speed_rate, movement_end)
            out["sparc"] = sparc(x.T if x.ndim == 2 else x, speed_rate)
        return out


def stiffness_cost_integral(K_ticks, dt: float | None, ops=SCALAR, times=None):
    """``∫₀ᵀ ‖vec K(t)‖² dt`` in (N·m/rad)²·s by the trapezoid over ``K_ticks``, the trial's
    ``K = (k11, k12, k22)`` (N·m/rad) at ticks ``j = 0 .. N``, ``dt`` (s) apart, summed in tick order;
    or (real time) at the increasing phase times ``times`` (s), one per K.

    ``‖vec K‖² = k11² + 2 k12² + k22²``. Plain arithmetic, so ``ops`` is only there for the common
    signature: floats and (B,) arrays alike. The trapezoids are summed one after the other, as a loop
    over the ticks would (a cumulative sum, not numpy's pairwise one).
    """
    if len(K_ticks) < 2:
        return 0.0
    cols = [_ticks([K[c] for K in K_ticks]) for c in range(3)]
    nd = max(x.ndim for x in cols)                                       # a float entry beside (B,) ones
    k11, k12, k22 = (x.reshape(x.shape + (1,) * (nd - x.ndim)) for x in cols)
    k2 = k11 * k11 + 2.0 * k12 * k12 + k22 * k22                       # (N + 1,) or (N + 1, B)
    h = dt if times is None else np.diff(np.asarray(times, dtype=float)).reshape((-1,) + (1,) * (k2.ndim - 1))
    total = np.cumsum(0.5 * h * (k2[1:] + k2[:-1]), axis=0)[-1]
    return float(total) if total.ndim == 0 else total                    # one run: a float, as it was


def _ticks(values: list) -> np.ndarray:
    """One entry of K over the ticks as an array, (N + 1,) or (N + 1, B) (a tick's float among (B,)
    arrays broadcast)."""
    try:
        return np.asarray(values, dtype=float)
    except ValueError:                     # ragged: a float beside (B,) arrays
        shape = np.broadcast_shapes(*(np.shape(v) for v in values))
        return np.array([np.broadcast_to(v, shape) for v in values], dtype=float)


def nearest_rank(sorted_values, q: float):
    """The ``q``-quantile (0..1) of ascending ``sorted_values`` by nearest rank (the value at index
    ⌊q n⌋, the last at most), or None if there are none: the latency figures' p50 and p99."""
    if not sorted_values:
        return None
    return sorted_values[min(len(sorted_values) - 1, int(q * len(sorted_values)))]


def _mean(samples, times=None):
    """Component-wise mean over the samples (each a tuple of floats or of (B,) arrays), as a tuple;
    with ``times`` (s, increasing, one per sample) the time-weighted mean (trapezoid over the span;
    samples that arrived irregularly, or not at all, weigh by the time they cover)."""
    x = np.asarray(samples, dtype=float)
    if times is None or len(samples) < 2 or times[-1] <= times[0]:
        return tuple(np.mean(x, axis=0))
    t = np.asarray(times, dtype=float)
    h = np.diff(t).reshape((-1,) + (1,) * (x.ndim - 1))
    return tuple(np.sum(0.5 * h * (x[1:] + x[:-1]), axis=0) / (t[-1] - t[0]))


def trial_metrics(link, *, q=None, dq=None, qd=None, dqd=None, K_end=None, K_samples=None, tau_samples=None,
                  hat_samples=None, K_ticks=None, dt=None, w=None, ops=SCALAR, K_times=None, tau_times=None,
                  hat_times=None) -> dict:
    """The metrics of one trial that can be computed from what is given (``None``: not known).

    Inputs: ``link``: the robot's lumped constants (:func:`robot.link_constants`); ``q`` (rad), ``dq``
    (rad/s): the state at the trial's end, ``t = T``; ``qd`` (rad), ``dqd`` (rad/s): the desired
    trajectory there; ``K_end``: ``K(T) = (k11, k12, k22)`` (N·m/rad; default ``K_ticks[-1]``);
    ``K_samples``, ``tau_samples`` (τ_i, N·m), ``hat_samples`` (τ̂_i, N·m): the trial's samples
    (every ``metrics.sample_period``, both ends); ``K_ticks``: K at every tick ``j = 0 .. N`` in order,
    ``dt`` (s) apart; ``w``: the trial's interaction factor w_i.

    Real time (samples where and when they arrived): ``K_times``, ``tau_times``, ``hat_times`` (s,
    phase times, increasing) give ``K_samples``/``K_ticks``, ``tau_samples`` and ``hat_samples``
    their times; the means are then time-weighted and the cost integral runs over those times.

    Returns a dict with the keys it can compute: ``tracking_error`` ``q_e(T) = q(T) − q_d(T)``;
    ``final_position`` ``q(T)``; ``cost_p`` ``V_p``; ``mean_interaction_torque``,
    ``mean_estimated_torque`` (2-tuples); ``mean_stiffness``, ``final_stiffness`` as
    ``((k11, k12), (k12, k22))``; ``cost_c`` ``V_c``; ``cost`` ``V = V_p + V_c`` (eq. 4; module docstring).
    """
    out = {}
    if q is not None:
        out["final_position"] = q
        if qd is not None:
            out["tracking_error"] = (q[0] - qd[0], q[1] - qd[1])
            if dq is not None and dqd is not None:
                _, _, s = filtered_error(q, dq, qd, dqd)
                m11, m12, m22 = mass_matrix(link, q[1], ops)
                out["cost_p"] = 0.5 * (s[0] * (m11 * s[0] + m12 * s[1]) + s[1] * (m12 * s[0] + m22 * s[1]))
    if tau_samples is not None and len(tau_samples):
        out["mean_interaction_torque"] = _mean(tau_samples, tau_times)
    if hat_samples is not None and len(hat_samples):
        out["mean_estimated_torque"] = _mean(hat_samples, hat_times)
    if K_samples is not None and len(K_samples):
        Km = _mean(K_samples, K_times)
        out["mean_stiffness"] = ((Km[0], Km[1]), (Km[1], Km[2]))
    if K_end is None and K_ticks is not None and len(K_ticks):
        K_end = K_ticks[-1]
    if K_end is not None:
        out["final_stiffness"] = ((K_end[0], K_end[1]), (K_end[1], K_end[2]))
    if K_ticks is not None and (dt is not None or K_times is not None) and w is not None:
        out["cost_c"] = 0.5 * w * w * stiffness_cost_integral(K_ticks, dt, ops, K_times)
        if "cost_p" in out:
            out["cost"] = out["cost_p"] + out["cost_c"]
    return out
