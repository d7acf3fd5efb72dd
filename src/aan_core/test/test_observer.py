"""The momentum Kalman–Bucy observer, eqs. (17)-(24) with eq. (18) corrected."""
from __future__ import annotations

import math

import numpy as np
import pytest

from aan_core import observer, robot
from aan_core.observer import ForceObserver, ObserverParams
from aan_core.robot import TwoLinkParams, as_matrix

K0 = TwoLinkParams().constants
DEFAULT = ObserverParams()


@pytest.mark.parametrize("params", [
    DEFAULT,
    ObserverParams(A=((-0.5, 0.1), (0.0, -2.0)), Q_tau=((50.0, 5.0), (5.0, 20.0)), R_e=((0.1, 0.01), (0.01, 0.3))),
], ids=["paper", "general"])
def test_riccati_residual_is_zero(params):
    L, P = observer.kalman_gain(params)
    Ae, Be, Ce, Qe = observer.augmented_model(params)
    R = np.asarray(params.R_e, float)
    res = Ae @ P + P @ Ae.T - P @ Ce.T @ np.linalg.inv(R) @ Ce @ P + Qe       # eq. (23)
    assert np.abs(res).max() < 1e-9 * max(1.0, np.abs(P).max())
    np.testing.assert_allclose(P, P.T, atol=1e-9 * np.abs(P).max())
    assert np.linalg.eigvalsh(0.5 * (P + P.T)).min() > 0                     # a covariance
    np.testing.assert_allclose(L, P @ Ce.T @ np.linalg.inv(R), rtol=1e-12)      # eq. (22)
    assert np.linalg.eigvals(Ae - L @ Ce).real.max() < 0                       # stabilising


def test_augmented_model_has_the_corrected_sign():
    Ae, Be, Ce, Qe = observer.augmented_model(DEFAULT)
    # ṗ = u + τ_i (eq. 20 with the sign of the τ_i block fixed)
    np.testing.assert_array_equal(Ae[:2, 2:], np.eye(2))
    np.testing.assert_array_equal(Be, np.vstack([np.eye(2), np.zeros((2, 2))]))
    np.testing.assert_array_equal(Ce, np.hstack([np.eye(2), np.zeros((2, 2))]))


def test_kalman_gain_matches_the_closed_form_for_the_paper_setting():
    """A = 0, Q = q I, R = r I: each joint is the double integrator ṗ = u + τ, τ̇ = w with the
    classical steady-state gain l2 = √(q/r), l1 = √(2 l2) (poles of s² + l1 s + l2 at ζ = 1/√2)."""
    q, r = 1.0e4, 1.0e-2
    L, _ = observer.kalman_gain(DEFAULT)
    l2 = math.sqrt(q / r)
    l1 = math.sqrt(2 * l2)
    np.testing.assert_allclose(L, np.vstack([l1 * np.eye(2), l2 * np.eye(2)]), rtol=1e-9, atol=1e-9)


def test_discrete_observer_is_the_exact_zoh_of_eq21():
    """Φ, Γ against a fine RK4 integration of x̂̇ = (A_e − L C_e) x̂ + B_e u + L y with u, y held."""
    dt = 1e-3
    d = observer.DiscreteObserver.design(DEFAULT, dt)
    Ae, Be, Ce, _ = observer.augmented_model(DEFAULT)
    F, G = Ae - d.L @ Ce, np.hstack([Be, d.L])
    x0, z = np.array([0.3, -0.2, 1.0, 2.0]), np.array([0.5, -1.0, 0.25, 0.1])
    x = x0.copy()
    n = 200
    h = dt / n
    f = lambda x: F @ x + G @ z
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(d.step(tuple(x0), tuple(z)), x, rtol=1e-10, atol=1e-12)


def test_momentum_input_is_corrected_eq18():
    """ṗ = d/dt(M q̇) along the plant equals u + τ_i with u = Cᵀ q̇ − G + τ_c (finite differences)."""
    rng = np.random.default_rng(30)
    dt = 1e-4
    for _ in range(10):
        x = tuple(rng.uniform(-2, 2, 4))
        tau_c, tau_i = tuple(rng.uniform(-10, 10, 2)), tuple(rng.uniform(-10, 10, 2))
        tot = (tau_c[0] + tau_i[0], tau_c[1] + tau_i[1])
        fwd = robot.rk4_step(K0, *x, *tot, dt)
        bwd = robot.rk4_step(K0, *x, *tot, -dt)
        p = lambda s: np.array(observer.momentum(K0, s[:2], s[2:]))
        pdot = (p(fwd) - p(bwd)) / (2 * dt)
        u = np.array(observer.momentum_input(K0, x[:2], x[2:], tau_c))
        np.testing.assert_allclose(pdot, u + np.array(tau_i), rtol=1e-6, atol=1e-6)
    # p = M q̇
    q, dq = (0.3, 1.1), (0.7, -0.4)
    np.testing.assert_allclose(observer.momentum(K0, q, dq), as_matrix(robot.mass_matrix(K0, q[1])) @ dq,
                               rtol=1e-15)


def _drive(tau_fn, T, dt=1e-3, params=DEFAULT):
    """Plant under a gravity-compensated PD law (so it moves and then settles) plus the patient's
    torque τ_i(t); the observer is fed exactly as the node graph feeds it. Rows: t, τ̂ − τ_i."""
    ob = ForceObserver(K0, params, dt)
    q, dq, qd = (3.0, 2.0), (1.0, 0.0), (1.0, 0.0)
    ob.reset(q, dq, (0.0, 0.0))
    rows = []
    for n in range(int(round(T / dt))):
        t = n * dt
        ti = tau_fn(t)
        g = robot.gravity(K0, *q)
        tc = (g[0] - 100 * (q[0] - qd[0]) - 20 * dq[0], g[1] - 100 * (q[1] - qd[1]) - 20 * dq[1])
        x = robot.rk4_step(K0, q[0], q[1], dq[0], dq[1], tc[0] + ti[0], tc[1] + ti[1], dt)
        ob.update(q, dq, tc)
        q, dq = x[:2], x[2:]
        th = ob.estimate
        tt = tau_fn(t + dt)
        rows.append((t + dt, th[0] - tt[0], th[1] - tt[1]))
    return np.array(rows)


def test_observer_converges_under_a_constant_torque():
    tau = (10.0, -3.0)
    rows = _drive(lambda t: tau, T=2.0)
    late = rows[rows[:, 0] >= 1.0]
    assert np.abs(late[:, 1:]).max() < 1e-3
    assert np.abs(rows[0, 1:]).max() > 1.0            # it started far off (τ̂(0) = 0)


def test_observer_error_under_a_sine_is_within_the_bandwidth_bound():
    """τ̃ = τ − τ̂ obeys ė = (A_e − L C_e) e + [0; I] τ̇ (A = 0), so at ω its steady amplitude is
    |H(jω)| A with H(s) = s [0 I](sI − A_e + L C_e)⁻¹[0; I]; ≈ √2 ω/ω_n for ω ≪ ω_n ≈ 31.6 rad/s."""
    f, amp = 0.5, 5.0
    om = 2 * math.pi * f
    L, _ = observer.kalman_gain(DEFAULT)
    Ae, _, Ce, _ = observer.augmented_model(DEFAULT)
    E = np.vstack([np.zeros((2, 2)), np.eye(2)])
    H = 1j * om * E.T @ np.linalg.solve(1j * om * np.eye(4) - (Ae - L @ Ce), E)
    gain = np.linalg.norm(H, 2)
    wn = math.sqrt(1e4 / 1e-2) ** 0.5
    assert gain == pytest.approx(math.sqrt(2) * om / wn, rel=0.02)   # first-order low-frequency error
    rows = _drive(lambda t: (amp * math.sin(om * t), 0.5 * amp * math.cos(om * t)), T=6.0)
    late = rows[rows[:, 0] >= 2.0]                    # past the transient (time constant ~ 45 ms)
    err = np.abs(late[:, 1]).max()
    dt = 1e-3
    assert err <= gain * amp * 1.05 + 2 * om * amp * dt   # one-sample lag of the sampled loop
    assert err < 0.2 * amp
    assert err > 0.5 * gain * amp                     # the bound is tight, not vacuous


def test_reset_keeps_the_estimate_and_reinitialises_the_momentum():
    ob = ForceObserver(K0, DEFAULT, 1e-3)
    ob.x = (1.0, 2.0, 3.0, 4.0)
    ob.reset((0.2, 0.5), (1.0, -1.0))
    np.testing.assert_allclose(ob.x[:2], observer.momentum(K0, (0.2, 0.5), (1.0, -1.0)), rtol=1e-15)
    assert ob.estimate == (3.0, 4.0)
    ob.reset((0.2, 0.5), (1.0, -1.0), (0.0, 0.0))
    assert ob.estimate == (0.0, 0.0)


def test_paper33_estimate_converges_to_the_constant_torque(run):
    res = run("paper-3.3")
    for tr in res.trials[1:]:                         # after trial 1 (τ̂ starts at 0 in trial 1)
        assert tr.mean_estimated_torque[0] == pytest.approx(10.0, abs=0.01)
        assert abs(tr.mean_estimated_torque[1]) < 0.01
    assert res.trials[0].mean_estimated_torque[0] < res.trials[1].mean_estimated_torque[0]


@pytest.mark.parametrize("bad", [dict(Q_tau=((1.0, 2.0), (0.0, 1.0))), dict(R_e=((-1.0, 0.0), (0.0, 1.0))),
                                 dict(A=((1.0, 0.0), (0.0, float("nan"))))])
def test_bad_observer_parameters_are_refused(bad):
    with pytest.raises(ValueError, match="observer."):
        ObserverParams(**bad)


def test_a_batch_steps_by_columns_to_the_bit_of_the_unrolled_rows():
    """The batch's column form (one product, summed column after column) gives every run what the
    unrolled rows give it alone, bit for bit: shared and per-run discretisations, a float state before
    the first step; and a ForceObserver of a batch equals one per run over a few hundred steps."""
    from types import SimpleNamespace

    from aan_core.batch import _stack
    from aan_core.ops import ARRAY

    rng = np.random.default_rng(2)
    discs = [observer.DiscreteObserver.design(ObserverParams(A=((-a, 0.0), (0.0, -a))), 1e-3) for a in (1.0, 3.0, 8.0)]
    shared = observer.columns(discs[0])
    per_run = SimpleNamespace(Phi=_stack([d.Phi for d in discs], "Phi"), Gamma=_stack([d.Gamma for d in discs], "Gamma"))
    for x in ((0.0, 0.0, 0.0, 0.0), tuple(rng.standard_normal(3) for _ in range(4))):
        z = tuple(rng.standard_normal(3) for _ in range(4))
        got = observer.step_columns(shared, x, z)
        for b in range(3):
            one = discs[0].step(tuple(np.ravel(v)[b] if np.ndim(v) else v for v in x), tuple(v[b] for v in z))
            assert [g[b] for g in got] == list(one)
        got = observer.step_columns(observer.columns(per_run), x, z)
        for b in range(3):
            one = discs[b].step(tuple(np.ravel(v)[b] if np.ndim(v) else v for v in x), tuple(v[b] for v in z))
            assert [g[b] for g in got] == list(one)
    k = TwoLinkParams().constants
    many = ForceObserver(k, ObserverParams(), 1e-3, ARRAY)
    alone = [ForceObserver(k, ObserverParams(), 1e-3) for _ in range(3)]
    for _ in range(300):
        q, dq, tau = (tuple(rng.uniform(-1.0, 1.0, 3) for _ in range(2)) for _ in range(3))
        many.update(q, dq, tau)
        for b, o in enumerate(alone):
            o.update((q[0][b], q[1][b]), (dq[0][b], dq[1][b]), (tau[0][b], tau[1][b]))
    assert all([float(v[b]) for v in many.x] == list(o.x) for b, o in enumerate(alone))
