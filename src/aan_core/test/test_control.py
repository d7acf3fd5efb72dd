"""Control laws: the closed loop of eq. (8)/(26), Lemma 1 for eq. (7), the safety limit, the sigmoid
and the minimal AAN factor of eq. (31).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from aan_core import control, robot
from aan_core.ops import ARRAY
from aan_core.robot import TwoLinkParams, as_matrix
from aan_core.scenario import Reference

K0 = TwoLinkParams().constants


def random_spd(rng, scale=20.0):
    A = rng.normal(size=(2, 2))
    return scale * (A @ A.T) / 2 + 1e-3 * np.eye(2)


def _closed_loop_residual(rng, k, ref: Reference, compensated: bool):
    q = rng.uniform(-math.pi, math.pi, 2)
    dq = rng.uniform(-5, 5, 2)
    t = rng.uniform(0, 10)
    qd, dqd, ddqd = (np.asarray(v, float) for v in ref.at(t))
    Km = random_spd(rng)
    K = (Km[0, 0], Km[0, 1], Km[1, 1])
    tau_i = rng.uniform(-15, 15, 2)
    tau_hat = rng.uniform(-15, 15, 2) if compensated else np.zeros(2)
    (t1, t2), s = control.impedance_torque(k, tuple(q), tuple(dq), tuple(qd), tuple(dqd), tuple(ddqd), K,
                                            tuple(tau_hat))
    ddq = np.array(robot.acceleration(k, q[0], q[1], dq[0], dq[1], t1 + tau_i[0], t2 + tau_i[1]))
    qe, dqe = q - qd, dq - dqd
    s_expect = dqe + qe                                   # eq. (2)
    np.testing.assert_allclose(s, s_expect, rtol=0, atol=1e-14)
    sdot = ddq - ddqd + dqe                               # ṡ = q̈_e + q̇_e
    M = as_matrix(robot.mass_matrix(k, q[1]))
    C = as_matrix(robot.coriolis(k, q[1], dq[0], dq[1]))
    lhs = M @ sdot + C @ s_expect + Km @ s_expect
    rhs = tau_i - tau_hat                                 # eq. (8) / eq. (26)
    scale = 1.0 + np.abs(Km @ s_expect).max() + np.abs(M @ ddq).max() + np.abs(tau_i).max()
    return np.abs(lhs - rhs).max() / scale


REFS = {
    "constant": Reference("constant", (1.0, 0.0)),
    "sine": Reference("sine", (1.0, -0.3), (0.4, 0.7), 0.35),
}


@pytest.mark.parametrize("compensated", [False, True], ids=["eq3", "eq25"])
@pytest.mark.parametrize("ref", list(REFS), ids=list(REFS))
def test_closed_loop_is_eq8(ref, compensated):
    rng = np.random.default_rng(10 + 2 * compensated + (ref == "sine"))
    worst = 0.0
    for n in range(200):
        k = K0 if n % 2 else TwoLinkParams(m1=rng.uniform(0.5, 2), m2=rng.uniform(0.2, 1), J1=0.1).constants
        worst = max(worst, _closed_loop_residual(rng, k, REFS[ref], compensated))
    assert worst < 1e-12


def test_printed_eq3_would_not_give_eq8():
    """Sanity of the identity test: the misprinted C(q̇_d − q̇_e) of eq. (3) leaves an O(1) residual."""
    rng = np.random.default_rng(5)
    q, dq = np.array([0.4, 1.3]), np.array([2.0, -1.5])
    qd, dqd, ddqd = np.array([1.0, 0.0]), np.zeros(2), np.zeros(2)
    Km = random_spd(rng)
    (t1, t2), s = control.impedance_torque(K0, tuple(q), tuple(dq), tuple(qd), tuple(dqd), tuple(ddqd),
                                            (Km[0, 0], Km[0, 1], Km[1, 1]))
    C = as_matrix(robot.coriolis(K0, q[1], dq[0], dq[1]))
    qe, dqe = q - qd, dq - dqd
    # printed law = implemented law + C((q̇_d − q̇_e) − (q̇_d − q_e)) = + C (q_e − q̇_e)
    printed = np.array([t1, t2]) + C @ (qe - dqe)
    ddq = np.array(robot.acceleration(K0, q[0], q[1], dq[0], dq[1], *printed))
    M = as_matrix(robot.mass_matrix(K0, q[1]))
    res = M @ (ddq - ddqd + dqe) + C @ np.asarray(s) + Km @ np.asarray(s)
    assert np.abs(res).max() > 0.1


def test_filtered_error():
    qe, dqe, s = control.filtered_error((1.5, -0.2), (0.3, 0.4), (1.0, 0.1), (0.5, -0.1))
    np.testing.assert_allclose(qe, (0.5, -0.3), atol=1e-15)
    np.testing.assert_allclose(dqe, (-0.2, 0.5), atol=1e-15)
    np.testing.assert_allclose(s, (0.3, 0.2), atol=1e-15)


# --- eq. (7) and Lemma 1 --------------------------------------------------------------------------

def test_update_gain_is_eq7():
    for w, w_prev, g in [(0.4, 0.4, 0.01), (0.6, 0.3, 0.5), (0.99, 0.01, 2.0)]:
        a, b = control.update_gain(w, w_prev, g)
        assert a == pytest.approx((1 - w) / ((1 + g - w) * w), rel=1e-15)
        assert b == pytest.approx(a * w_prev, rel=1e-15)
    # Sect. 3.1, w = 0.4, γ = 0.01: a = 0.6 / (0.61 · 0.4)
    assert control.update_gain(0.4, 0.4, 0.01)[0] == pytest.approx(2.459016393442623, rel=1e-12)


def _psd(K, tol=1e-10):
    M = as_matrix(K)
    return np.allclose(M, M.T) and np.linalg.eigvalsh(M).min() >= -tol * max(1.0, np.abs(M).max())


def test_lemma1_stiffness_update_keeps_psd_for_random_inputs():
    rng = np.random.default_rng(20)
    for _ in range(2000):
        w, w_prev = rng.uniform(0.01, 0.99, 2)
        a, b = control.update_gain(w, w_prev, rng.uniform(1e-3, 5))
        assert a > 0 and b > 0
        s = rng.normal(scale=rng.choice([1e-3, 1.0, 10.0]), size=2)
        A = rng.normal(size=(2, 2))
        Kp = A @ A.T if rng.random() < 0.7 else np.outer(A[0], A[0])   # PSD, sometimes singular
        K = control.stiffness_update(a, b, tuple(s), (Kp[0, 0], Kp[0, 1], Kp[1, 1]))
        np.testing.assert_allclose(as_matrix(K), a * np.outer(s, s) + b * Kp, rtol=1e-13, atol=1e-13)
        assert _psd(K)


def test_limit_stiffness_caps_the_largest_eigenvalue_and_keeps_psd():
    rng = np.random.default_rng(21)
    for _ in range(1000):
        A = rng.normal(size=(2, 2)) * rng.uniform(0.1, 50)
        Km = A @ A.T
        k_max = rng.uniform(1, 500)
        K, limited = control.limit_stiffness((Km[0, 0], Km[0, 1], Km[1, 1]), k_max)
        lam = np.linalg.eigvalsh(Km).max()
        out = as_matrix(K)
        assert _psd(K)
        assert np.linalg.eigvalsh(out).max() <= k_max * (1 + 1e-12)
        assert bool(limited) == (lam > k_max)
        if lam > k_max:
            assert np.linalg.eigvalsh(out).max() == pytest.approx(k_max, rel=1e-12)
            np.testing.assert_allclose(out, Km * (k_max / lam), rtol=1e-12, atol=1e-12)  # direction kept
        else:
            np.testing.assert_array_equal(out, Km)


def test_limit_stiffness_of_a_batch_is_each_runs_to_the_bit():
    """A batch (none limited: K returned as it is; some limited; a NaN entry) gives each run what the
    function gives it alone."""
    rng = np.random.default_rng(5)
    for over, nan in ((0, False), (0, True), (3, False), (7, True)):
        Ks = [random_spd(rng, 5.0) for _ in range(7)]
        Ks = [K * (50.0 if i < over else 1.0) for i, K in enumerate(Ks)]
        k_max = 60.0 if over else 1e6
        batch = tuple(np.array([K[a, b] for K in Ks]) for a, b in ((0, 0), (0, 1), (1, 1)))
        if nan:                            # with none over the limit too: the early return must not take it
            batch[1][2] = math.nan
        got, limited = control.limit_stiffness(batch, k_max, ARRAY)
        for i in range(7):
            one, lim = control.limit_stiffness(tuple(float(x[i]) for x in batch), k_max)
            assert np.array_equal([g[i] for g in got], one, equal_nan=True) and bool(limited[i]) == bool(lim)


def test_limit_stiffness_of_zero_is_zero():
    K, limited = control.limit_stiffness((0.0, 0.0, 0.0), 10.0)
    assert K == (0.0, 0.0, 0.0) and not limited


# --- interaction factor, eq. (31) -----------------------------------------------------------------

def test_sigmoid_is_logistic_and_overflow_safe():
    for x in (-30.0, -2.0, -0.1, 0.0, 0.5, 3.0, 30.0):
        assert control.sigmoid(x) == pytest.approx(1 / (1 + math.exp(-x)), rel=1e-14)
    assert control.sigmoid(-1000.0) == 0.0 and control.sigmoid(1000.0) == 1.0
    xs = np.linspace(-800, 800, 41)
    with np.errstate(over="raise"):
        ys = control.sigmoid(xs, ARRAY)
    assert np.all(np.diff(ys) >= 0) and np.all((ys >= 0) & (ys <= 1))
    # Sect. 3.4, trial 2: w = sigmoid(q1(T) − r*) with q1(T) = 1 + 1.5127
    assert control.interaction_factor(2.5127, 0.8) == pytest.approx(1 / (1 + math.exp(-1.7127)), rel=1e-14)


def test_minimal_gain_factor_eq31():
    r_star = 0.8
    # first trial: ratio term taken as 1 -> 1 + (r − r*)/r* = r / r*
    assert control.minimal_gain_factor(2.0, None, r_star) == pytest.approx(2.0 / 0.8, rel=1e-15)
    # r̄ = r* -> K unchanged
    assert control.minimal_gain_factor(0.8, 1.5, r_star) == 1.0
    # corrected exponent sign(r̄ − r*): above r* the ratio enters with power +1, below with −1
    r, r2 = 1.2, 2.0
    x = (r - r_star) / r_star * (abs(r - r_star) / abs(r2 - r_star)) ** 1
    assert control.minimal_gain_factor(r, r2, r_star) == pytest.approx(1 + x, rel=1e-14)
    r, r2 = 0.6, 0.5
    x = (r - r_star) / r_star * (abs(r - r_star) / abs(r2 - r_star)) ** -1
    assert control.minimal_gain_factor(r, r2, r_star) == pytest.approx(1 + x, rel=1e-14)
    # printed exponent sign(r* − r̄)
    r, r2 = 1.2, 2.0
    x = (r - r_star) / r_star * (abs(r - r_star) / abs(r2 - r_star)) ** -1
    assert control.minimal_gain_factor(r, r2, r_star, "printed") == pytest.approx(1 + x, rel=1e-14)
