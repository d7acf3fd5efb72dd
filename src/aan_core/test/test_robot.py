"""The two-link robot model of Sect. 3 and its RK4 integrator, against independent derivations.

Truth used here: Property 1 of the paper; the Euler-Lagrange equations derived numerically from
the links' kinetic and potential energy (centre-of-mass positions only, nothing from robot.py);
finite differences; conservation of energy; the order of classical RK4.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from aan_core import robot
from aan_core.robot import TwoLinkParams, as_matrix

P0 = TwoLinkParams()
K0 = P0.constants


def random_params(rng) -> TwoLinkParams:
    return TwoLinkParams(m1=rng.uniform(0.2, 3), m2=rng.uniform(0.2, 3), l1=rng.uniform(0.3, 2),
                         l2=rng.uniform(0.3, 2), lc1=rng.uniform(0.1, 1), lc2=rng.uniform(0.1, 1),
                         J1=rng.uniform(0, 0.5), J2=rng.uniform(0, 0.5), g=9.81)


# --- an independent Lagrangian model (CoM positions -> M, G, C q̇ by finite differences) ---------

def com_positions(p, q):
    """Centres of mass of link 1 and 2, angles from the downward vertical (y up)."""
    q1, q2 = q
    c1 = np.array([p.lc1 * math.sin(q1), -p.lc1 * math.cos(q1)])
    c2 = np.array([p.l1 * math.sin(q1) + p.lc2 * math.sin(q1 + q2),
                   -p.l1 * math.cos(q1) - p.lc2 * math.cos(q1 + q2)])
    return c1, c2


def fd_jac(f, q, h=1e-6):
    q = np.asarray(q, float)
    cols = []
    for i in range(len(q)):
        e = np.zeros_like(q)
        e[i] = h
        cols.append((np.asarray(f(q + e)) - np.asarray(f(q - e))) / (2 * h))
    return np.stack(cols, axis=-1)


def com_jacobians(p, q):
    """∂(centre of mass)/∂q of both links, differentiated by hand from :func:`com_positions`."""
    q1, q2 = q
    c1, c12, s1, s12 = math.cos(q1), math.cos(q1 + q2), math.sin(q1), math.sin(q1 + q2)
    J1 = np.array([[p.lc1 * c1, 0.0], [p.lc1 * s1, 0.0]])
    J2 = np.array([[p.l1 * c1 + p.lc2 * c12, p.lc2 * c12], [p.l1 * s1 + p.lc2 * s12, p.lc2 * s12]])
    return J1, J2


def lagrange_M(p, q):
    """M = Σ m Jvᵀ Jv + J Jωᵀ Jω (kinetic energy ½ q̇ᵀ M q̇)."""
    J1, J2 = com_jacobians(p, q)
    w1, w2 = np.array([[1.0, 0.0]]), np.array([[1.0, 1.0]])   # link angular velocities / q̇
    return p.m1 * J1.T @ J1 + p.m2 * J2.T @ J2 + p.J1 * w1.T @ w1 + p.J2 * w2.T @ w2


def lagrange_G(p, q):
    def potential(x):
        c1, c2 = com_positions(p, x)
        return np.array(p.g * (p.m1 * c1[1] + p.m2 * c2[1]))
    return fd_jac(potential, q)


def lagrange_coriolis_vector(p, q, dq, h=1e-5):
    """c_k = Σ_ij Γ_kij q̇_i q̇_j, Christoffel symbols of the first kind from ∂M/∂q by finite differences."""
    dM = []
    for i in range(2):
        e = np.zeros(2)
        e[i] = h
        dM.append((lagrange_M(p, np.asarray(q) + e) - lagrange_M(p, np.asarray(q) - e)) / (2 * h))
    c = np.zeros(2)
    for k in range(2):
        for i in range(2):
            for j in range(2):
                gam = 0.5 * (dM[i][k, j] + dM[j][k, i] - dM[k][i, j])
                c[k] += gam * dq[i] * dq[j]
    return c


def random_state(rng):
    return rng.uniform(-math.pi, math.pi, 2), rng.uniform(-5, 5, 2)


def test_com_jacobians_are_the_derivatives_of_the_com_positions():
    q = np.array([0.7, -1.9])
    for link in range(2):
        np.testing.assert_allclose(com_jacobians(P0, q)[link], fd_jac(lambda x: com_positions(P0, x)[link], q),
                                   atol=1e-9)


def test_model_matches_independent_lagrangian_derivation():
    rng = np.random.default_rng(1)
    for _ in range(20):
        p = random_params(rng)
        k = p.constants
        q, dq = random_state(rng)
        M = as_matrix(robot.mass_matrix(k, q[1]))
        np.testing.assert_allclose(M, lagrange_M(p, q), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(robot.gravity(k, q[0], q[1]), lagrange_G(p, q), rtol=1e-7, atol=1e-7)
        C = as_matrix(robot.coriolis(k, q[1], dq[0], dq[1]))
        np.testing.assert_allclose(C @ dq, lagrange_coriolis_vector(p, q, dq), rtol=1e-7, atol=1e-7)
        tau = rng.uniform(-20, 20, 2)
        expect = np.linalg.solve(lagrange_M(p, q), tau - lagrange_coriolis_vector(p, q, dq) - lagrange_G(p, q))
        np.testing.assert_allclose(robot.acceleration(k, q[0], q[1], dq[0], dq[1], tau[0], tau[1]), expect,
                                   rtol=1e-6, atol=1e-6)


def test_paper_parameters_give_the_lumped_constants():
    # Sect. 3: m1 = 1, m2 = 0.5, l1 = 1, l2 = 0.6, lc1 = 0.5, lc2 = 0.3, J1 = 0.2083, J2 = 0.054, g = 9.8
    a1 = 1.0 * 0.25 + 0.5 * (1.0 + 0.09) + 0.2083 + 0.054
    a2 = 0.5 * 1.0 * 0.3
    a3 = 0.5 * 0.09 + 0.054
    b1 = (1.0 * 0.5 + 0.5 * 1.0) * 9.8
    b2 = 0.5 * 0.3 * 9.8
    np.testing.assert_allclose(K0, (a1, a2, a3, b1, b2), rtol=1e-15)


def test_property1_mdot_minus_2c_is_skew_symmetric():
    rng = np.random.default_rng(2)
    for _ in range(200):
        p = random_params(rng) if rng.random() < 0.5 else P0
        k = p.constants
        q, dq = random_state(rng)
        Md = as_matrix(robot.mass_matrix_dot(k, q[1], dq[1]))
        C = as_matrix(robot.coriolis(k, q[1], dq[0], dq[1]))
        S = Md - 2.0 * C
        scale = 1.0 + np.abs(Md).max() + np.abs(C).max()
        np.testing.assert_allclose(S + S.T, 0.0, atol=1e-13 * scale)
        x = rng.normal(size=2)
        assert abs(x @ S @ x) <= 1e-12 * scale * (x @ x)


def test_mass_matrix_dot_equals_finite_difference_along_a_trajectory():
    """Integrate a free motion finely; (M(t+h) − M(t−h)) / 2h must equal Ṁ(q(t), q̇(t))."""
    dt = 1e-4
    x = (3.0, 2.0, 1.0, -2.0)
    traj = [x]
    for _ in range(12000):
        x = robot.rk4_step(K0, *x, 0.3, -0.2, dt)
        traj.append(x)
    traj = np.array(traj)
    worst = scale = 0.0
    for n in range(50, len(traj) - 50, 997):
        Mp = as_matrix(robot.mass_matrix(K0, traj[n + 1, 1]))
        Mm = as_matrix(robot.mass_matrix(K0, traj[n - 1, 1]))
        fd = (Mp - Mm) / (2 * dt)
        Md = as_matrix(robot.mass_matrix_dot(K0, traj[n, 1], traj[n, 3]))
        assert np.abs(Md).max() > 1e-3          # non-trivial sample
        worst = max(worst, np.abs(fd - Md).max())
        scale = max(scale, np.abs(Md).max())
    # central difference: error O(h²) ~ 1e-8 relative; a wrong Ṁ would be off by O(1)
    assert worst < 1e-6 * scale


def energy(p, x):
    q1, q2, dq1, dq2 = x
    M = as_matrix(robot.mass_matrix(p.constants, q2))
    c1, c2 = com_positions(p, (q1, q2))
    dq = np.array([dq1, dq2])
    return 0.5 * dq @ M @ dq + p.g * (p.m1 * c1[1] + p.m2 * c2[1])


def test_free_motion_conserves_energy():
    x = (3.0, 2.0, 1.0, 0.0)
    E0 = energy(P0, x)
    for _ in range(3000):
        x = robot.rk4_step(K0, *x, 0.0, 0.0, 1e-3)
    assert abs(energy(P0, x) - E0) < 1e-7 * max(1.0, abs(E0))
    assert abs(x[2]) + abs(x[3]) > 0.1          # it did move


def _free_run(dt, T=1.0, x0=(3.0, 2.0, 1.0, 0.0)):
    x = x0
    for _ in range(int(round(T / dt))):
        x = robot.rk4_step(K0, *x, 0.0, 0.0, dt)
    return np.array(x)


def test_rk4_is_fourth_order():
    ref = _free_run(1e-4)
    errs = [np.abs(_free_run(dt) - ref).max() for dt in (0.02, 0.01, 0.005)]
    for coarse, fine in zip(errs, errs[1:]):
        assert 16 / 1.25 < coarse / fine < 16 * 1.25, errs


def test_rk4_torque_fn_with_the_held_torque_equals_the_held_step():
    x = (0.3, -0.4, 0.5, 0.7)
    held = robot.rk4_step(K0, *x, 1.5, -2.0, 1e-3)
    staged = robot.rk4_step(K0, *x, 1.5, -2.0, 1e-3, torque_fn=lambda *a: (1.5, -2.0))
    np.testing.assert_array_equal(held, staged)


def test_handle_jacobian_and_force_mapping():
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, 2)
        J = as_matrix(robot.handle_jacobian(P0, q[0], q[1]))
        Jfd = fd_jac(lambda x: np.array(robot.handle_position(P0, x[0], x[1])), q)
        np.testing.assert_allclose(J, Jfd, atol=1e-8)
        F = rng.normal(size=2)
        # virtual work: τ·δq = F·δx
        np.testing.assert_allclose(robot.endpoint_force_to_torque(P0, q[0], q[1], F[0], F[1]), Jfd.T @ F,
                                   atol=1e-8)


def test_handle_position_at_the_hanging_pose():
    # both links hang straight down: handle at (0, -(l1 + l2))
    np.testing.assert_allclose(robot.handle_position(P0, 0.0, 0.0), (0.0, -1.6), atol=1e-15)


@pytest.mark.parametrize("field,value", [("m1", 0.0), ("l2", -1.0), ("J1", -0.1), ("g", float("nan"))])
def test_bad_robot_parameters_are_refused(field, value):
    with pytest.raises(ValueError, match=f"robot.{field}"):
        TwoLinkParams(**{field: value})
