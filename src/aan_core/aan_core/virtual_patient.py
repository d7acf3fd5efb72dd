"""Virtual patients: closed-loop patient models, whose torque depends on the robot's state and on earlier trials.

Each model is a pure function of components (floats, or (B,) arrays through ``ops``, :mod:`ops`);
:class:`PatientModel` composes the active ones into the patient's joint torque (N·m), the sum of:

- voluntary intention: a minimum-jerk movement to the goal (:func:`minimum_jerk`, Flash & Hogan 1985),
  tracked by the patient's own PD controller scaled by the strength ``s`` in [0, 1], the plan stopped at
  a range-of-motion fraction (:func:`planned`);
- a feed-forward effort ``u`` learnt between trials (:func:`adapt_one_state`, Emken et al. 2007; or
  :func:`adapt_two_state`, Smith et al. 2006); the two voluntary terms together capped by what fatigue
  leaves, ``(1 − M_F)`` of the strongest torque (:func:`fatigue_step`, the three-compartment 3CC-r model);
- the stretch reflex of spasticity (:func:`stretch_reflex`: Feldman's λ model as Levin & Feldman 1994
  apply it to spasticity), answering the state ``patient.spasticity.delay`` s ago (:class:`StateDelay`);
- tremor, a seeded 4-8 Hz oscillation (:func:`tremor`);

their sum clipped to ``± patient.max_torque`` per joint, then the open-loop profile of
:func:`patient.joint_torque` added (the paper's constant or triangle torque, a replay). With no
closed-loop term active the model is that profile alone, to the bit.
"""
from __future__ import annotations

import math

import numpy as np

from .ops import SCALAR, broadcast
from .patient import PatientParams, any_positive, closed_loop, joint_torque


def minimum_jerk(q0, q1, D, t, ops=SCALAR, shape=None, order=2):
    """Flash & Hogan (1985): ``q(t) = q0 + (q1 − q0)(10τ³ − 15τ⁴ + 6τ⁵)``, ``τ = t / D`` held in [0, 1].

    One joint: ``q0``, ``q1`` (rad), duration ``D`` (s), time ``t`` (s). Returns ``(q, q̇, q̈)`` in rad,
    rad/s, rad/s² (``order=1``: ``(q, q̇)``); velocity and acceleration are zero at both ends and the peak
    velocity, at ``t = D/2``, is ``1.875 (q1 − q0) / D``. ``shape``: :func:`_shape` of ``t, D``, if the
    caller has it (the same for every joint of one movement).
    """
    tau, t2, shape = _shape(t, D, ops) if shape is None else shape
    d = q1 - q0
    q, dq = q0 + d * t2 * tau * shape, d * 30.0 * t2 * (1.0 - 2.0 * tau + t2) / D
    if order == 1:
        return q, dq
    return q, dq, d * 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2) / (D * D)


def _shape(t, D, ops):
    """``(τ, τ², 10 − 15τ + 6τ²)`` of :func:`minimum_jerk` (``τ = t / D`` held in [0, 1]): the covered
    fraction of the way is ``τ³ (10 − 15τ + 6τ²)``."""
    tau = ops.minimum(ops.maximum(t / D, 0.0), 1.0)
    t2 = tau * tau
    return tau, t2, 10.0 - 15.0 * tau + 6.0 * t2


def planned(q0, q1, D, rom, t, ops=SCALAR, full=None, shape=None):
    """The patient's plan for one joint: the minimum-jerk movement from ``q0`` to ``q1`` (rad) over ``D``
    (s) stopped once it has covered the fraction ``rom`` (0..1) of the way. Returns ``(q, q̇)``.
    ``full``: that movement's :func:`minimum_jerk` at ``t`` (its ``q, q̇``), ``shape`` :func:`_shape` of
    ``t, D``, if the caller has them already."""
    tau, t2, shape = _shape(t, D, ops) if shape is None else shape
    q, dq = full[:2] if full is not None else minimum_jerk(q0, q1, D, t, ops, (tau, t2, shape), 1)
    inside = t2 * tau * shape < rom                                         # the covered fraction
    return ops.where(inside, q, q0 + rom * (q1 - q0)), ops.where(inside, dq, 0.0 * dq)


def adapt_one_state(u, e, f, g):
    """Emken et al. (J Neurophysiol 2007): ``u_{i+1} = f u_i + g e_i``, the feed-forward effort ``u``
    (N·m) after a trial of mean error ``e`` (rad), retention ``f``, gain ``g`` (N·m/rad).

    A constant error has the fixed point ``u* = g e / (1 − f)``; with the error removed (a robot that
    does the task) the effort decays as ``f^i``: slacking.

    Elementwise, so the same law learns per phase of the movement (``per_phase``): with ``u``, ``e`` of
    shape (N + 1,) or (N + 1, B), the values at the phase ticks ``t_j = j dt``, it is
    ``u_{k+1}(t_j) = f u_k(t_j) + g e_k(t_j)``, the form of the robot's error-based law
    ``F_{i+1}(t) = f_R F_i(t) + g_R e_i(t)`` (:class:`laws.error_based.ErrorBased`; Emken, Benitez &
    Reinkensmeyer, JNER 2007), ``e_k(t_j)`` the error to the full plan at that tick.
    """
    return f * u + g * e


def forget(u, f, n):
    """``n`` trial intervals of :func:`adapt_one_state` without error (``e = 0``): ``u f^n`` (N·m; ``f``
    the retention per interval, ``n >= 0`` a real number of intervals). The benchmark's rest of ``R`` s
    between blocks counts ``n = R / (T + t_r)`` intervals (``T`` the trial period, ``t_r``
    ``patient.fatigue.rest``, the rest between trials): the trial-based model's retention read as an
    exponential decay in time, ``u(t) = u f^{t / (T + t_r)}`` (our reading; the sources' models are
    per trial). The two-state model decays each process by its own ``A^n``."""
    return u * f ** n


def adapt_two_state(uf, us, e, fast, slow, g):
    """Smith, Ghazizadeh & Shadmehr (PLoS Biol 2006): ``u = u_f + u_s`` with ``u_{f,i+1} = A_f u_f + B_f g e``
    and ``u_{s,i+1} = A_s u_s + B_s g e`` (``fast = (A_f, B_f)``, ``slow = (A_s, B_s)``, ``g`` N·m/rad maps
    the error in rad to torque). Returns ``(u_f, u_s)``; fixed points ``B g e / (1 − A)`` each."""
    return fast[0] * uf + fast[1] * g * e, slow[0] * us + slow[1] * g * e


def stretch_reflex(q, dq, gain, threshold, velocity_gain, ops=SCALAR):
    """Spasticity for one joint, the stretch reflex of Feldman's λ model as Levin & Feldman (Brain Res
    1994) apply it to spasticity: ``τ_s = −k_r [q − (λ − μ q̇)]⁺`` (N·m), zero below the threshold angle
    ``λ`` (rad), which falls with the stretch velocity ``q̇`` (rad/s) by ``μ`` (s): the velocity dependence
    of Lance's (1980) definition of spasticity; ``k_r`` (N·m/rad). ``q``, ``dq``: the state the reflex
    answers, the present one or, with a reflex delay, an earlier one (:class:`StateDelay`)."""
    return -gain * ops.maximum(q - (threshold - velocity_gain * dq), 0.0)


def fatigue_step(MA, MR, MF, TL, h, F, R, L, ops=SCALAR):
    """One explicit Euler step of ``h`` s of the three-compartment model (Xia & Frey-Law, J Biomech 2008):
    fractions of motor units active ``M_A``, resting ``M_R`` and fatigued ``M_F`` (summing to one) under
    the target load ``TL`` (0..1 of the maximal contraction):

    ``Ṁ_A = C − F M_A``, ``Ṁ_R = −C + R M_F``, ``Ṁ_F = F M_A − R M_F``, with the drive ``C = L (TL − M_A)``
    if ``M_A < TL`` and ``M_R > TL − M_A``, ``C = L M_R`` if ``M_A < TL`` otherwise, and ``C = L (TL − M_A)``
    if ``M_A ≥ TL``. ``F``, ``R``, ``L`` in 1/s (3CC-r, Looft et al. 2018, passes ``R r`` at rest). The three
    flows cancel, so the sum stays one. The step is stable for ``h (L + F) < 1`` (the scenario refuses
    a ``dt`` beyond it).
    """
    gap = TL - MA
    C = ops.where(gap > 0.0, ops.where(MR > gap, L * gap, L * MR), L * gap)
    flow_f, flow_r = F * MA, R * MF
    return MA + h * (C - flow_f), MR + h * (flow_r - C), MF + h * (flow_f - flow_r)


def fatigue_rest(MA, MR, MF, t, F, R, L, ops=SCALAR):
    """``t`` s of rest (no load) of the model of :func:`fatigue_step`, solved exactly: with ``TL = 0`` the
    drive is ``C = −L M_A`` and the equations are linear, ``M_A(t) = M_A e^{−a t}`` (``a = L + F``) and
    ``M_F(t) = M_F e^{−R t} + F M_A (e^{−R t} − e^{−a t}) / (a − R)`` (``F M_A t e^{−a t}`` where ``a = R``);
    ``M_R`` takes what the other two give up. ``R``: the recovery at rest (3CC-r: ``r R``)."""
    a = L + F
    ea, eb = ops.exp(-a * t), ops.exp(-R * t)
    d = a - R
    close = ops.fabs(d) < 1e-12
    safe = ops.where(close, 1.0, d)
    moved = ops.where(close, t * ea, (eb - ea) / safe)
    MA1 = MA * ea
    MF1 = MF * eb + F * MA * moved
    return MA1, MR + (MA - MA1) + (MF - MF1), MF1


def tremor(amplitude, frequency, phase, t, ops=SCALAR):
    """Tremor torque of one joint: ``A sin(2π f t + φ)`` (N·m; ``f`` Hz, ``t`` s, ``φ`` rad)."""
    return amplitude * ops.sin(2.0 * math.pi * frequency * t + phase)


def tremor_phases(seed) -> tuple:
    """The tremor's phase per joint (rad, uniform in [0, 2π)) from its seed: ``(φ1, φ2)``; a (B,) seed
    array gives (B,) arrays."""
    seeds = np.atleast_1d(np.asarray(seed))
    ph = np.array([np.random.default_rng(int(s)).uniform(0.0, 2.0 * math.pi, 2) for s in seeds])
    if np.ndim(seed) == 0:
        return float(ph[0, 0]), float(ph[0, 1])
    return ph[:, 0].copy(), ph[:, 1].copy()


class StateDelay:
    """The state a delayed response answers: within a trial, the newest state stamped at or before
    ``t − delay`` (phase time ``t``, s; ``delay`` s, a float or (B,)), the trial's first state before
    ``delay`` has passed. A state counts as at ``t − delay`` within 1 ns, so a delay of ``m dt`` on the
    phase grid ``t_k = k dt`` answers exactly the state ``m`` ticks back, whatever the rounding of ``k dt``.

    ``__call__(t, q, dq)`` records the present state (``q`` rad, ``dq`` rad/s per joint; floats or (B,))
    and returns the delayed ``(q, dq)``; a state whose phase time falls behind the newest one's counts as at
    the newest's (the times stay sorted; a new trial: a new object)."""

    TOLERANCE = 1e-9                                            # s

    def __init__(self, delay, batch: int | None = None):
        self.delay, self.batch = delay, batch
        self.t = np.empty(256)
        self.x = np.empty((256, 4) if batch is None else (256, 4, batch))
        self.n = 0
        # a batch's answer is one gather from the flat (N, 4, B) store: x[k_b, c, b] at k_b 4B + c B + b
        self._offsets = None if batch is None else np.arange(4)[:, None] * batch + np.arange(batch)

    def __call__(self, t: float, q, dq):
        if self.n == len(self.t):
            self._make_room()
        n = self.n
        t = t if n == 0 else max(t, self.t[n - 1])              # a state out of order: as at the newest time
        self.t[n] = t
        x = self.x[n]
        x[0], x[1], x[2], x[3] = q[0], q[1], dq[0], dq[1]
        self.n = n + 1
        k = self._answered(t, self.delay, n + 1)
        if self.batch is None:
            y = self.x[max(int(k), 0)]
            return (float(y[0]), float(y[1])), (float(y[2]), float(y[3]))
        k = np.maximum(np.broadcast_to(k, (self.batch,)), 0)
        y = self.x.reshape(-1).take(k * (4 * self.batch) + self._offsets)              # (4, B)
        return (y[0], y[1]), (y[2], y[3])

    def _answered(self, t: float, delay, n: int):
        """The index of the state a response of ``delay`` (s; float or (B,)) answers at phase time ``t``
        among the first ``n`` (sorted) states: the newest stamped at or before ``t − delay`` within
        ``TOLERANCE``; −1 (or −1 entries) where none is yet."""
        return self.t[:n].searchsorted(t - delay + self.TOLERANCE, side="right") - 1

    def _make_room(self):
        """Drop the states no later answer can be (older than the one the longest delay answered last:
        the times are sorted and only grow) when that frees half the store, else double it (amortised
        O(1) a state; the store stays of the longest delay's length)."""
        n = self.n
        old = int(self._answered(self.t[n - 1], np.max(self.delay), n))
        if old >= n // 2:
            self.t[:n - old] = self.t[old:n]
            self.x[:n - old] = self.x[old:n]
            self.n = n - old
        else:
            self.t = np.concatenate([self.t, np.empty_like(self.t)])
            self.x = np.concatenate([self.x, np.empty_like(self.x)])


class PatientModel:
    """The patient as the patient emulator node runs it: the profile plus the closed-loop terms.

    Per state: :meth:`at` (trial ``i``, phase time ``t``, the state), then after a trial's last state
    :meth:`end_trial`. State: ``u`` (feed-forward effort, N·m per joint; two_state: ``u_fast``, ``u_slow``),
    ``fatigue`` (``M_A, M_R, M_F``), the trial's start pose (its first state), its error sums and, with a
    reflex delay, its states so far (:class:`StateDelay`).
    ``batch=B`` (with ``ops = ARRAY``) makes the state (B,) arrays.

    ``adaptation_model == "per_phase"`` learns the one-state law per phase tick (:func:`adapt_one_state`):
    ``u_phase`` holds ``u_k(t_j)`` per joint, shape (N + 1,) or (N + 1, B), ``N = T / dt``; it needs ``dt``
    (s), the phase grid (lockstep: the phase of a state is ``round(t / dt)``).
    """

    def __init__(self, p: PatientParams, T: float, ops=SCALAR, batch: int | None = None, dt: float | None = None):
        self.p, self.T, self.ops = p, T, ops
        self.active = closed_loop(p)
        self.tires = any_positive(p.fatigue_rate)             # the fatigue model is on
        self.delayed = any_positive(p.spasticity_delay)       # the reflex answers an earlier state
        self.batch = batch
        z = 0.0 if batch is None else broadcast(0.0, batch)
        u0 = (p.adaptation_initial[0] + z, p.adaptation_initial[1] + z) if p.adaptation_model != "none" else (z, z)
        # one_state keeps its u in u_fast; two_state starts its habit u0 in the slow process
        self.u_fast, self.u_slow = ((z, z), u0) if p.adaptation_model == "two_state" else (u0, (z, z))
        self.per_phase = p.adaptation_model == "per_phase"
        if self.per_phase:
            if dt is None:
                raise ValueError("patient.adaptation.model per_phase learns on the phase grid: it needs dt (lockstep)")
            self.dt, self.N = dt, int(round(T / dt))
            grid = np.zeros((self.N + 1,) if batch is None else (self.N + 1, batch))
            self.u_phase = (grid + np.asarray(u0[0], dtype=float), grid + np.asarray(u0[1], dtype=float))
            self.u_fast = (z, z)
        self.fatigue = (z, 1.0 + z, z)                        # all motor units resting
        self.phase = tremor_phases(p.tremor_seed)
        self.trial = 0
        self._begin(z)

    def _begin(self, z=0.0):
        self._start = None
        self._reflex_state = StateDelay(self.p.spasticity_delay, self.batch) if self.delayed else None
        self._err, self._n = (z, z), 0
        self._capped = z                                        # states whose voluntary torque met the cap
        if self.per_phase:                                      # e_k(t_j) of the running trial
            self._e_phase = (np.zeros_like(self.u_phase[0]), np.zeros_like(self.u_phase[0]))

    @property
    def u(self):
        """The feed-forward effort ``u`` (N·m per joint) of the running trial."""
        f, s = self.u_fast, self.u_slow
        return f[0] + s[0], f[1] + s[1]

    @property
    def effort(self):
        """The learned feed-forward effort's size (N·m; a float, or (B,)): ``‖u‖`` over the two joints,
        ``per_phase`` its RMS over the phase ticks, ``sqrt(mean_j ‖u(t_j)‖²)``; what the running trial
        starts with. Known exactly in simulation (a measurement could only estimate it)."""
        if self.per_phase:              # each run's ticks summed contiguously: the same floats in any batch
            sq = self.u_phase[0] ** 2 + self.u_phase[1] ** 2
            return np.sqrt(np.ascontiguousarray(sq.T).mean(axis=-1))
        u = self.u
        return self.ops.sqrt(u[0] * u[0] + u[1] * u[1])

    @property
    def capacity(self):
        """The strength fatigue leaves: ``1 − M_F`` (the fraction of motor units not fatigued)."""
        return 1.0 - self.fatigue[2]

    @property
    def capped(self):
        """The running trial's share of states (so far) whose voluntary torque its capacity capped: what the
        patient asked of a joint exceeded ``(1 − M_F) patient.max_torque`` (at full capacity the maximum
        itself; 0 for a patient without fatigue)."""
        return self._capped / max(self._n, 1)

    def at(self, i: int, t: float, q, dq, h: float, t_ns: int | None = None):
        """The joint torque (N·m) at phase time ``t`` (s) of trial ``i`` for the state ``q`` (rad), ``dq``
        (rad/s); then fatigue advances ``h`` s (the time to the next state: ``dt``, 0 at a trial's end).
        ``t_ns``: the stamp (the replay profile needs it)."""
        base = joint_torque(self.p, i, t, self.T, t_ns)
        if not self.active:
            return base
        ops, p = self.ops, self.p
        if self._start is None:
            self._start = (q[0], q[1])
        q0, goal, D = self._start, p.voluntary_goal, p.voluntary_duration
        shape = _shape(t, D, ops)                          # one movement's time course for both joints
        full = [minimum_jerk(q0[c], goal[c], D, t, ops, shape, 1) for c in (0, 1)]
        plan = [planned(q0[c], goal[c], D, p.rom, t, ops, full[c], shape) for c in (0, 1)]
        self._err = (self._err[0] + (full[0][0] - q[0]), self._err[1] + (full[1][0] - q[1]))
        self._n += 1
        if self.per_phase:
            j = min(max(int(round(t / self.dt)), 0), self.N)
            for c in (0, 1):
                self._e_phase[c][j] = full[c][0] - q[c]
            u = (self.u_phase[0][j], self.u_phase[1][j])
            if ops is SCALAR:
                u = (float(u[0]), float(u[1]))
        else:
            u = self.u
        vol = [p.strength * (p.voluntary_stiffness[c] * (plan[c][0] - q[c])
                             + p.voluntary_damping[c] * (plan[c][1] - dq[c])) + u[c] for c in (0, 1)]
        # fatigue caps what the patient can produce, (1 − M_F) of its strongest (the residual capacity)
        cap = self.capacity * p.max_torque
        if self.tires:
            asked = ops.maximum(ops.fabs(vol[0]), ops.fabs(vol[1]))
            # counted where this patient tires (a batch tires if any of its patients does)
            self._capped = self._capped + 1.0 * (asked > cap) * (p.fatigue_rate > 0.0)
        if h > 0.0 and self.tires:
            load = ops.minimum(asked / p.max_torque, 1.0)
            self.fatigue = fatigue_step(*self.fatigue, load, h, p.fatigue_rate, p.fatigue_recovery,
                                        p.fatigue_drive, ops)
        lim = p.max_torque
        qr, dqr = self._reflex_state(t, q, dq) if self.delayed else (q, dq)
        out = []
        for c in (0, 1):
            x = (ops.maximum(ops.minimum(vol[c], cap), -cap)
                 + stretch_reflex(qr[c], dqr[c], p.spasticity_gain[c], p.spasticity_threshold[c],
                                  p.spasticity_velocity_gain[c], ops)
                 + tremor(p.tremor_amplitude[c], p.tremor_frequency, self.phase[c], t, ops))
            out.append(base[c] + ops.maximum(ops.minimum(x, lim), -lim))
        return out[0], out[1]

    def end_trial(self) -> None:
        """After a trial's last state: the effort of the next trial from this trial's mean error to the
        full plan (``adaptation.model``), then the rest between trials (recovery at ``r R``)."""
        p = self.p
        if self.active and self._n:
            e = (self._err[0] / self._n, self._err[1] / self._n)
            if p.adaptation_model == "one_state":
                self.u_fast = tuple(adapt_one_state(self.u_fast[c], e[c], p.retention, p.adaptation_gain)
                                    for c in (0, 1))
            elif p.adaptation_model == "two_state":
                both = [adapt_two_state(self.u_fast[c], self.u_slow[c], e[c], p.adaptation_fast,
                                        p.adaptation_slow, p.adaptation_gain) for c in (0, 1)]
                self.u_fast, self.u_slow = (both[0][0], both[1][0]), (both[0][1], both[1][1])
            elif self.per_phase:
                self.u_phase = tuple(adapt_one_state(self.u_phase[c], self._e_phase[c], p.retention,
                                                     p.adaptation_gain) for c in (0, 1))
            if self.tires and any_positive(p.fatigue_rest):
                self.rest(p.fatigue_rest)
        self.trial += 1
        self._begin(0.0 * self._err[0])

    def abort(self) -> None:
        """Drop the running trial's error sums (real time: an aborted trial is run again)."""
        self._begin(0.0 * self._err[0])

    def pause(self, seconds) -> None:
        """``seconds`` (s; a float or (B,)) of rest away from the task, as between a study's blocks: the
        learned effort decays by its retention over ``n = seconds / (T + t_r)`` trial intervals
        (:func:`forget`; ``t_r`` = ``patient.fatigue.rest``), and fatigue recovers at rest (:meth:`rest`)."""
        p = self.p
        n = seconds / (self.T + p.fatigue_rest)
        if p.adaptation_model == "one_state":
            self.u_fast = tuple(forget(x, p.retention, n) for x in self.u_fast)
        elif p.adaptation_model == "two_state":
            self.u_fast = tuple(forget(x, p.adaptation_fast[0], n) for x in self.u_fast)
            self.u_slow = tuple(forget(x, p.adaptation_slow[0], n) for x in self.u_slow)
        elif self.per_phase:
            self.u_phase = tuple(forget(x, p.retention, n) for x in self.u_phase)
        if self.tires and any_positive(seconds):
            self.rest(seconds)

    def rest(self, seconds: float) -> None:
        """``seconds`` of rest: the fatigue model with no load and recovery ``r R`` (3CC-r)."""
        p = self.p
        self.fatigue = fatigue_rest(*self.fatigue, seconds, p.fatigue_rate, p.fatigue_recovery * p.fatigue_rest_factor,
                                    p.fatigue_drive, self.ops)
