"""The virtual patient's models against independent truth: closed forms, fixed points, an ODE solver,
spectra; the closed loop's effects in direction (slacking, Emken's restored participation)."""
from __future__ import annotations

import bisect
import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from aan_core import offline, scenario
from aan_core import virtual_patient as vp
from aan_core.controller import ClockedAANController
from aan_core.metrics import sparc
from aan_core.ops import ARRAY
from aan_core.patient import PatientParams, joint_torque

TASK = "benchmark-reach"


# --- minimum jerk ---------------------------------------------------------------------------------

def test_minimum_jerk_has_its_closed_form_boundaries_and_peak():
    q0, q1, D = 0.3, 1.1, 1.7
    q, dq, ddq = vp.minimum_jerk(q0, q1, D, 0.0)
    assert (q, dq, ddq) == (q0, 0.0, 0.0)
    q, dq, ddq = vp.minimum_jerk(q0, q1, D, D)
    assert q == pytest.approx(q1, abs=1e-15) and dq == pytest.approx(0.0, abs=1e-15)
    assert ddq == pytest.approx(0.0, abs=1e-12)
    assert vp.minimum_jerk(q0, q1, D, D / 2)[1] == pytest.approx(1.875 * (q1 - q0) / D, rel=1e-14)
    assert vp.minimum_jerk(q0, q1, D, D / 2)[0] == pytest.approx((q0 + q1) / 2, abs=1e-15)
    assert vp.minimum_jerk(q0, q1, D, 5 * D) == (pytest.approx(q1), 0.0, 0.0)       # held after D
    # q̇ and q̈ are the derivatives of q (central differences)
    t, h = np.linspace(0.05, D - 0.05, 40), 1e-6
    num = lambda i, tt: (vp.minimum_jerk(q0, q1, D, tt + h)[i] - vp.minimum_jerk(q0, q1, D, tt - h)[i]) / (2 * h)
    for tt in t:
        assert num(0, tt) == pytest.approx(vp.minimum_jerk(q0, q1, D, tt)[1], abs=1e-7)
        assert num(1, tt) == pytest.approx(vp.minimum_jerk(q0, q1, D, tt)[2], abs=1e-6)


def test_the_plan_stops_at_the_range_of_motion():
    q0, q1, D, rom = 0.0, 1.0, 2.0, 0.6
    ts = np.linspace(0, 2 * D, 400)
    qs = np.array([vp.planned(q0, q1, D, rom, t)[0] for t in ts])
    dqs = np.array([vp.planned(q0, q1, D, rom, t)[1] for t in ts])
    assert qs.max() == pytest.approx(rom * (q1 - q0), abs=1e-12)
    assert np.all(np.diff(qs) >= 0)
    stopped = qs >= rom - 1e-12
    assert stopped.any() and np.all(dqs[stopped] == 0.0)
    free = vp.planned(q0, q1, D, 1.0, D / 3)
    assert free == pytest.approx(vp.minimum_jerk(q0, q1, D, D / 3)[:2])


# --- adaptation -----------------------------------------------------------------------------------

def test_one_state_adaptation_reaches_its_fixed_point_and_decays_without_error():
    f, g, e = 0.9, 5.0, 0.02
    u = 0.0
    for _ in range(400):
        u = vp.adapt_one_state(u, e, f, g)
    assert u == pytest.approx(g * e / (1 - f), rel=1e-12)
    us = [3.0]
    for _ in range(10):
        us.append(vp.adapt_one_state(us[-1], 0.0, f, g))
    np.testing.assert_allclose(us, 3.0 * f ** np.arange(11), rtol=1e-14)


def test_two_state_adaptation_fixed_points_and_fast_forgetting():
    fast, slow, g, e = (0.92, 0.06), (0.995, 0.02), 5.0, 0.01
    uf = us = 0.0
    for _ in range(20000):
        uf, us = vp.adapt_two_state(uf, us, e, fast, slow, g)
    assert uf == pytest.approx(fast[1] * g * e / (1 - fast[0]), rel=1e-9)
    assert us == pytest.approx(slow[1] * g * e / (1 - slow[0]), rel=1e-9)
    # with the error removed the fast process forgets first (savings: the slow one remains)
    for _ in range(30):
        uf, us = vp.adapt_two_state(uf, us, 0.0, fast, slow, g)
    assert uf / (fast[1] * g * e / (1 - fast[0])) < 0.1 < us / (slow[1] * g * e / (1 - slow[0]))


# --- spasticity -----------------------------------------------------------------------------------

def test_the_stretch_reflex_is_zero_below_threshold_and_grows_with_velocity():
    k, lam, mu = 4.0, 0.5, 0.2
    assert vp.stretch_reflex(0.3, 0.0, k, lam, mu) == 0.0
    assert vp.stretch_reflex(0.49, 0.0, k, lam, mu) == 0.0
    assert vp.stretch_reflex(0.6, 0.0, k, lam, mu) == pytest.approx(-k * 0.1)
    # the threshold falls with the stretch velocity: the same angle, faster, triggers it, more strongly
    assert vp.stretch_reflex(0.45, 0.0, k, lam, mu) == 0.0
    taus = [vp.stretch_reflex(0.45, v, k, lam, mu) for v in (0.5, 1.0, 2.0, 4.0)]
    assert taus[0] == pytest.approx(-k * (0.45 - (lam - mu * 0.5)))
    assert all(b < a < 0 or (a == 0 and b < 0) for a, b in zip(taus, taus[1:]))


def test_a_delayed_reflex_answers_the_state_its_delay_ago_on_the_grid_and_in_a_batch():
    """A delay of m dt answers exactly the state m ticks back (whatever the rounding of k dt), the trial's
    first state before the delay has passed; a batch's patients each their own delay; a new trial starts
    the history afresh. The reflex torque of the model against the formula on the delayed state."""
    dt, m = 1e-3, 30
    d = vp.StateDelay(m * dt)
    for k in range(200):
        q, dq = (0.01 * k, -0.02 * k), (float(k), 2.0 * k)
        got = d(k * dt, q, dq)
        j = max(k - m, 0)
        assert got == ((0.01 * j, -0.02 * j), (float(j), 2.0 * j)), k
    delays = np.array([0.0, 5 * dt, 40 * dt])
    batch = vp.StateDelay(delays, batch=3)
    for k in range(60):
        z = np.full(3, float(k))
        (q1, _), (dq1, _) = batch(k * dt, (z, -z), (2 * z, 0 * z))
        want = np.maximum(k - np.array([0, 5, 40]), 0)
        assert np.array_equal(q1, want) and np.array_equal(dq1, 2 * want), k
    # in the patient: the reflex of the state 30 ticks back, not the present one
    p = PatientParams(profile="none", spasticity_gain=(4.0, 0.0), spasticity_threshold=(0.5, 1.0),
                      spasticity_velocity_gain=(0.1, 0.1), spasticity_delay=m * dt)
    model = vp.PatientModel(p, 4.0)
    for k in range(100):
        q, dq = (0.4 + 0.01 * k, 0.0), (0.5, 0.0)
        tau = model.at(0, k * dt, q, dq, dt)
        j = max(k - m, 0)
        assert tau[0] == pytest.approx(vp.stretch_reflex(0.4 + 0.01 * j, 0.5, 4.0, 0.5, 0.1), abs=1e-15), k
    model.end_trial()                                        # a new trial: its first state until 30 ms
    assert model.at(1, 0.0, (0.9, 0.0), (0.0, 0.0), dt)[0] == pytest.approx(-4.0 * 0.4)
    assert model.at(1, 0.02, (0.3, 0.0), (0.0, 0.0), dt)[0] == pytest.approx(-4.0 * 0.4)


def test_the_delays_store_stays_short_and_answers_what_every_state_kept_would_answer():
    """Over a long trace of jittered, repeated, out-of-order stamps and a 0.3 s stall, the store (which drops
    what no later answer can be) answers exactly as a list of every state searched from the start does,
    alone and in a batch of different delays; it holds the longest delay's states, not the trial's."""
    rng = np.random.default_rng(7)
    dt, n = 1e-3, 6000
    t = np.cumsum(rng.uniform(0.0, 2.0 * dt, n))
    t[2000:] += 0.3                                              # a stall
    t[rng.integers(1, n, 200)] -= 5.0 * dt                       # out of order (as at the newest time)
    delays = np.array([0.025, 0.050, 0.031])
    states = rng.standard_normal((n, 4, 3))

    def kept(delay, b=None):
        """The reference: every state kept, the newest at or before t − delay (1 ns), else the first."""
        times, out = [], []
        for k in range(n):
            times.append(t[k] if not times else max(t[k], times[-1]))
            j = max(bisect.bisect_right(times, times[-1] - delay + vp.StateDelay.TOLERANCE) - 1, 0)
            out.append(states[j, :, 0 if b is None else b])
        return np.array(out)

    alone = vp.StateDelay(0.040)
    got = np.array([np.ravel(alone(t[k], states[k, :2, 0], states[k, 2:, 0])) for k in range(n)])
    assert np.array_equal(got, kept(0.040)) and len(alone.t) <= 256
    batch = vp.StateDelay(delays, batch=3)
    got = []
    for k in range(n):
        (q1, q2), (v1, v2) = batch(t[k], states[k, :2], states[k, 2:])
        got.append(np.array([q1, q2, v1, v2]))
    got = np.array(got)
    for b, d in enumerate(delays):
        assert np.array_equal(got[:, :, b], kept(d, b)), d
    assert len(batch.t) <= 256


def test_a_delayed_reflex_in_the_closed_loop_differs_from_the_present_one_and_zero_is_the_old_model():
    over = {"patient.spasticity.gain": (6.0, 6.0), "patient.spasticity.threshold": (0.4, 0.3), "trials": 2}
    now = offline.simulate(scenario.load(TASK, over))
    zero = offline.simulate(scenario.load(TASK, over | {"patient.spasticity.delay": 0.0}))
    late = offline.simulate(scenario.load(TASK, over | {"patient.spasticity.delay": 0.04}))
    assert [t.to_json() for t in now.trials] == [t.to_json() for t in zero.trials]
    assert all(a.patient_effort != b.patient_effort for a, b in zip(now.trials, late.trials))
    assert all(math.isfinite(t.rms_error) and not t.velocity_fault for t in late.trials)


# --- fatigue --------------------------------------------------------------------------------------

def _three_cc(t, y, TL, F, R, L):
    MA, MR, MF = y
    gap = TL(t) - MA
    C = (L * gap if MR > gap else L * MR) if gap > 0 else L * gap
    return [C - F * MA, -C + R * MF, F * MA - R * MF]


def test_fatigue_compartments_sum_to_one_and_follow_the_ode():
    F, R, L, h = 0.02, 0.002, 10.0, 1e-3
    TL = lambda t: 0.6 if (t % 20.0) < 12.0 else 0.1
    y = (0.0, 1.0, 0.0)
    T = 60.0
    for n in range(int(T / h)):
        y = vp.fatigue_step(*y, TL(n * h), h, F, R, L)
        assert abs(sum(y) - 1.0) < 1e-10                 # rounding only, over 60,000 steps
    ref = solve_ivp(_three_cc, (0, T), [0.0, 1.0, 0.0], args=(TL, F, R, L), max_step=1e-3, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(y, ref.y[:, -1], atol=2e-3)
    assert 0.0 < y[2] < 1.0 and min(y) >= 0.0


def test_fatigue_rest_is_the_odes_exact_solution_per_patient():
    F, R, L = 0.05, 0.03, 10.0
    y0 = (0.2, 0.5, 0.3)
    for t in (0.5, 5.0, 40.0):
        ref = solve_ivp(_three_cc, (0, t), list(y0), args=(lambda _: 0.0, F, R, L), method="LSODA",
                        rtol=1e-11, atol=1e-13)
        np.testing.assert_allclose(vp.fatigue_rest(*y0, t, F, R, L), ref.y[:, -1], atol=1e-8)
    # a = L + F equal to R: the limit form
    np.testing.assert_allclose(vp.fatigue_rest(*y0, 2.0, 0.5, 1.0, 0.5), vp.fatigue_rest(*y0, 2.0, 0.5, 1.0 + 1e-7, 0.5),
                               atol=1e-6)
    assert abs(sum(vp.fatigue_rest(*y0, 7.0, F, R, L)) - 1.0) < 1e-15
    # each patient of a batch rests its own time, whatever the others' (patients 5 s and 10 s)
    both = vp.fatigue_rest(*(np.array([x, x]) for x in y0), np.array([5.0, 10.0]), F, R, L, ARRAY)
    for b, t in enumerate((5.0, 10.0)):
        assert tuple(x[b] for x in both) == vp.fatigue_rest(*y0, t, F, R, L)


def test_fatigue_caps_the_voluntary_torque_and_the_cap_falls_over_trials():
    over = {"patient.adaptation.model": "none", "patient.voluntary.strength": 1.0, "patient.max_torque": 3.0,
            "patient.fatigue.rest": 0.0, "trials": 4, "controller.law": "fixed"}
    rested = offline.simulate(scenario.load(TASK, over))
    tired = offline.simulate(scenario.load(TASK, over | {"patient.fatigue.rate": 0.05}))
    fresh = [t.patient_effort for t in rested.trials]
    assert max(fresh) - min(fresh) < 1e-12                   # without fatigue every trial is the same
    effort = [t.patient_effort for t in tired.trials]
    assert np.all(np.diff(effort) < 0) and effort[-1] < 0.95 * fresh[-1]
    # below its cap a tired patient still gives what it asks: the cap, not a scale
    p = scenario.load(TASK, {"patient.fatigue.rate": 0.05, "patient.adaptation.model": "none",
                             "patient.voluntary.strength": 1.0, "patient.voluntary.stiffness": (1.0, 1.0)}).patient
    m = vp.PatientModel(p, 4.0)
    m.fatigue = (0.1, 0.6, 0.3)
    tau = m.at(0, 1.0, (0.0, 0.0), (0.0, 0.0), 0.0)
    want = [1.0 * (vp.planned(0.0, p.voluntary_goal[c], 2.0, p.rom, 1.0)[0]) + p.voluntary_damping[c] *
            vp.planned(0.0, p.voluntary_goal[c], 2.0, p.rom, 1.0)[1] for c in (0, 1)]
    assert tau == pytest.approx(want, rel=1e-12)


def test_the_capped_share_counts_the_states_whose_asked_torque_the_fatigue_cap_bound():
    """The patient asks k (goal − q) of joint 1 (strength 1, no damping, a plan at its goal): states asking
    more than (1 − M_F) max_torque are capped, counted over the trial's states; no fatigue: none."""
    p = PatientParams(profile="none", strength=1.0, voluntary_goal=(1.0, 0.0), voluntary_duration=0.01,
                      voluntary_stiffness=(10.0, 0.0), voluntary_damping=(0.0, 0.0), max_torque=8.0,
                      fatigue_rate=0.01)
    m = vp.PatientModel(p, 4.0)
    m.at(0, 0.0, (0.0, 0.0), (0.0, 0.0), 0.0)            # the trial's start pose, the plan's: asks 0
    m.fatigue = (0.0, 0.5, 0.5)                               # capacity 0.5: a cap of 4 N·m
    asks = []
    for k, q in enumerate((0.9, 0.5, 0.7, 0.59, 0.61, 0.0)):
        tau = m.at(0, 0.02 + 0.001 * k, (q, 0.0), (0.0, 0.0), 0.0)
        asks.append(10.0 * (1.0 - q))
        assert tau[0] == pytest.approx(min(asks[-1], 4.0), rel=1e-12)
    assert m.capped == pytest.approx(sum(a > 4.0 for a in asks) / 7) and sum(a > 4.0 for a in asks) == 3
    fresh = vp.PatientModel(dataclasses.replace(p, fatigue_rate=0.0), 4.0)
    fresh.at(0, 0.0, (0.0, 0.0), (0.0, 0.0), 0.0)
    assert fresh.capped == 0.0


def test_a_two_state_patient_learns_fast_then_keeps_its_slow_part():
    over = {"patient.adaptation.model": "two_state", "patient.voluntary.strength": 0.3,
            "patient.adaptation.gain": 50.0, "controller.law": "fixed", "fixed.stiffness": (0.0, 0.0, 0.0, 0.0),
            "trials": 6}
    run = offline.simulate(scenario.load(TASK, over))
    one = offline.simulate(scenario.load(TASK, over | {"patient.adaptation.model": "none"}))
    # with the robot not assisting the error stays, so the patient learns: less error than without learning
    assert run.trials[-1].rms_error < one.trials[-1].rms_error
    assert [t.rms_error for t in one.trials] == [one.trials[0].rms_error] * 6


# --- tremor ---------------------------------------------------------------------------------------

def test_tremor_has_its_frequency_and_a_seeded_phase():
    phases = vp.tremor_phases(7)
    assert phases == vp.tremor_phases(7) != vp.tremor_phases(8)
    assert all(0 <= x < 2 * math.pi for x in phases)
    t = np.arange(0, 4.0, 1e-3)
    x = vp.tremor(0.3, 6.0, phases[0], t, ARRAY)
    spec = np.abs(np.fft.rfft(x))
    assert np.fft.rfftfreq(t.size, 1e-3)[spec.argmax()] == pytest.approx(6.0, abs=0.25)
    assert np.abs(x).max() == pytest.approx(0.3, rel=1e-3)
    b = vp.tremor_phases(np.array([7.0, 8.0]))
    assert (b[0][0], b[1][0]) == phases and (b[0][1], b[1][1]) == vp.tremor_phases(8)


# --- the model ------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", scenario.PRESETS)
def test_with_no_closed_loop_term_the_model_is_the_profile_to_the_bit(name):
    sc = scenario.load(name)
    m = vp.PatientModel(sc.patient, sc.trial_period)
    assert not m.active
    for i, t in ((0, 0.0), (1, 3.3), (3, 9.99)):
        assert m.at(i, t, (0.1, 0.2), (0.3, 0.4), 0.001) == joint_torque(sc.patient, i, t, sc.trial_period)


def test_the_closed_loop_terms_add_and_are_clipped_at_the_patients_strength():
    p = PatientParams(profile="constant", torque=(1.0, 0.0), strength=1.0, voluntary_goal=(1.0, 0.0),
                      voluntary_stiffness=(1000.0, 0.0), voluntary_damping=(0.0, 0.0), max_torque=5.0)
    m = vp.PatientModel(p, 4.0)
    tau = m.at(0, 1.0, (0.0, 0.0), (0.0, 0.0), 0.001)
    assert tau == (1.0 + 5.0, 0.0)                      # the profile plus the clipped voluntary torque
    assert scenario.build("x", {"patient.voluntary.strength": 0.5}).values                      # peak checked
    with pytest.raises(scenario.ScenarioError, match="limits.patient_torque"):
        scenario.build("x", {"patient.voluntary.strength": 0.5, "patient.max_torque": 995.0})


def test_slacking_a_patients_own_effort_falls_under_a_controller_that_keeps_the_error_at_zero():
    """Emken et al. 2007: with f < 1 the effort the robot makes unneeded is forgotten, trial after trial."""
    sc = scenario.load(TASK, {"patient.voluntary.rom": 1.0, "patient.voluntary.strength": 0.3,
                              "patient.adaptation.initial": (4.0, 1.0), "controller.law": "fixed",
                              "fixed.stiffness": (50.0, 0.0, 0.0, 50.0)})
    run = offline.simulate(sc)
    effort = np.array([t.patient_effort for t in run.trials])
    assert all(t.rms_error < 0.07 for t in run.trials)                       # the robot does the task
    assert np.all(np.diff(effort) < 0) and effort[-1] < 0.4 * effort[0]
    # the same patient without that robot keeps its effort
    alone = offline.simulate(sc.replace(fixed__stiffness=(0.0, 0.0, 0.0, 0.0)))
    assert alone.trials[-1].patient_effort > 1.5 * effort[-1]


def test_error_based_assistance_with_forgetting_restores_participation():
    """Emken, Benitez & Reinkensmeyer (JNER 2007), in direction: a robot whose assistance relaxes faster
    than the patient learns leaves the patient more of the work than a stiff one does."""
    base = scenario.load(TASK, {"patient.voluntary.strength": 0.3, "trials": 8})
    stiff = offline.simulate(base.replace(controller__law="fixed", fixed__stiffness=(50.0, 0.0, 0.0, 50.0)))
    eb = offline.simulate(base.replace(controller__law="error_based", fixed__stiffness=(5.0, 0.0, 0.0, 5.0),
                                       error_based__gain=5.0, error_based__forgetting=0.8))
    for a, b in zip(stiff.trials, eb.trials):
        assert b.work_share > a.work_share + 0.1
    # and it still assists: the error falls over trials as its assistance is learnt
    assert eb.trials[-1].rms_error < 0.6 * eb.trials[0].rms_error


def test_error_based_is_refused_in_real_time_with_its_reason():
    with pytest.raises(ValueError, match="error_based runs in lockstep only"):
        ClockedAANController(scenario.load(TASK, {"controller.law": "error_based"}))


def test_continuous_integration_refuses_a_closed_loop_patient():
    with pytest.raises(ValueError, match="open-loop patient"):
        offline.simulate(scenario.load(TASK, {"trials": 1}), continuous=True)


# --- smoothness -----------------------------------------------------------------------------------

def _bell(n_sub, fs=100.0, D=1.0):
    """Speed of ``n_sub`` minimum-jerk submovements of D s each, overlapping by half."""
    t = np.arange(0, D * (1 + 0.5 * (n_sub - 1)) + 0.5, 1 / fs)
    v = sum(vp.minimum_jerk(0.0, 1.0, D, t - 0.5 * D * k, ARRAY)[1] for k in range(n_sub))
    return v, fs


def test_sparc_is_independent_of_amplitude_and_duration_and_falls_with_submovements():
    v, fs = _bell(1)
    s1 = sparc(v, fs)
    assert sparc(3.7 * v, fs) == pytest.approx(s1, abs=1e-12)
    t = np.arange(0, 2.5, 1 / fs)                       # the same shape twice as long
    assert sparc(vp.minimum_jerk(0.0, 1.0, 2.0, t, ARRAY)[1], fs) == pytest.approx(s1, abs=0.02)
    values = [sparc(*_bell(k)) for k in (1, 2, 3)]
    assert values[0] > values[1] > values[2]
    jitter = v + 0.3 * np.sin(2 * np.pi * 6.0 * np.arange(v.size) / fs)
    assert sparc(jitter, fs) < s1 - 0.1
    assert math.isnan(sparc(np.zeros(50), fs))
    both = sparc(np.stack([v, 2 * v]), fs)
    np.testing.assert_allclose(both, [s1, s1], atol=1e-12)
