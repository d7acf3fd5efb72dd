"""Impedance control laws and the trial-wise stiffness updates of the paper.

- :func:`impedance_torque`: eq. (3) corrected (Slotine–Li reference ``q̇_r = q̇_d − q_e``), and with
  ``tau_hat`` the force-compensated eq. (25) corrected; the minimal AAN baseline of eq. (31) is the
  same law with the trial-constant ``K_k``. All three give the closed loop of eq. (8)/(26):
  ``M ṡ + C s + K s = τ_i − τ̂_i``.
- :func:`stiffness_update`: eq. (7), phase-indexed: ``K(t)`` from ``s(t) s(t)ᵀ`` and ``K(t − T)``.
- :func:`interaction_factor`: the sigmoid of Sect. 2.2.
- :func:`minimal_gain_factor`: ``1 + x_{k−1}`` of eq. (31).

Symmetric matrices are ``(k11, k12, k22)`` in N·m/rad; vectors ``(x1, x2)`` (see :mod:`robot`).
"""
from __future__ import annotations

from .ops import SCALAR
from .robot import coriolis, gravity, mass_matrix


def filtered_error(q, dq, qd, dqd):
    """Eq. (2): ``q_e = q − q_d`` (rad), ``q̇_e`` (rad/s), ``s = q̇_e + q_e`` (rad/s); 2-tuples."""
    qe1, qe2 = q[0] - qd[0], q[1] - qd[1]
    dqe1, dqe2 = dq[0] - dqd[0], dq[1] - dqd[1]
    return (qe1, qe2), (dqe1, dqe2), (dqe1 + qe1, dqe2 + qe2)


def impedance_torque(k, q, dq, qd, dqd, ddqd, K, tau_hat=(0.0, 0.0), ops=SCALAR, model=True, G=None, E=None):
    """Control torque ``τ_c`` in N·m of eq. (3) (``tau_hat = 0``) or eq. (25), both corrected.

    ``τ_c = −K s + M (q̈_d − q̇_e) + C (q̇_d − q_e) + G − τ̂_i``. ``k`` are the robot constants,
    ``K = (k11, k12, k22)``. ``model=False`` keeps of the feed-forward only gravity, ``τ_c = −K s + G −
    τ̂_i`` (``controller.feedforward: gravity``: the patient moves the limb). ``G``: ``G(q)`` if the caller
    has it (:func:`robot.gravity` of ``k`` and ``q``), ``E`` the errors of eq. (2) (:func:`filtered_error`
    of ``q, dq, qd, dqd``). Returns ``((τ1, τ2), s)``.
    """
    (qe1, qe2), (dqe1, dqe2), (s1, s2) = filtered_error(q, dq, qd, dqd) if E is None else E
    g1, g2 = gravity(k, q[0], q[1], ops) if G is None else G
    if not model:
        k11, k12, k22 = K
        return (-(k11 * s1 + k12 * s2) + g1 - tau_hat[0], -(k12 * s1 + k22 * s2) + g2 - tau_hat[1]), (s1, s2)
    m11, m12, m22 = mass_matrix(k, q[1], ops)
    c11, c12, c21, c22 = coriolis(k, q[1], dq[0], dq[1], ops)
    ar1, ar2 = ddqd[0] - dqe1, ddqd[1] - dqe2      # q̈_r
    vr1, vr2 = dqd[0] - qe1, dqd[1] - qe2          # q̇_r
    k11, k12, k22 = K
    t1 = -(k11 * s1 + k12 * s2) + m11 * ar1 + m12 * ar2 + c11 * vr1 + c12 * vr2 + g1 - tau_hat[0]
    t2 = -(k12 * s1 + k22 * s2) + m12 * ar1 + m22 * ar2 + c21 * vr1 + c22 * vr2 + g2 - tau_hat[1]
    return (t1, t2), (s1, s2)


def update_gain(w, w_prev, gamma):
    """Scalars ``(a, b)`` of eq. (7): ``vec K(t) = a vec(s sᵀ) + b vec K(t − T)``.

    ``a = (1 − w_i) / ((1 + γ − w_i) w_i)``, ``b = a w_{i−1}``; needs ``0 < w < 1``, ``γ > 0``
    (checked where the values enter: the scenario and the node parameters).
    """
    a = (1.0 - w) / ((1.0 + gamma - w) * w)
    return a, a * w_prev


def stiffness_update(a, b, s, K_prev):
    """Eq. (7) at one instant: ``K(t) = a s sᵀ + b K(t − T)``, as ``(k11, k12, k22)``.

    ``(a, b)`` from :func:`update_gain`. ``s sᵀ`` is PSD and ``a, b > 0``, so a symmetric PSD
    ``K(t − T)`` gives a symmetric PSD ``K(t)`` (Lemma 1).
    """
    s1, s2 = s
    return (a * s1 * s1 + b * K_prev[0], a * s1 * s2 + b * K_prev[1], a * s2 * s2 + b * K_prev[2])


def limit_stiffness(K, k_max, ops=SCALAR):
    """Scale a symmetric PSD ``K`` so that its largest eigenvalue is at most ``k_max`` (N·m/rad).

    Scaling keeps K symmetric PSD (the safety limit never breaks Lemma 1). Returns ``(K, limited)``.
    """
    k11, k12, k22 = K
    half_tr = 0.5 * (k11 + k22)
    d = 0.5 * (k11 - k22)
    lam = half_tr + ops.sqrt(d * d + k12 * k12)
    limited = lam > k_max
    if ops is not SCALAR and not limited.any() and (lam == lam).all():
        return K, limited                      # the scale would be 1 for every run (K unchanged to the bit)
    scale = k_max / ops.maximum(lam, k_max)
    return (k11 * scale, k12 * scale, k22 * scale), limited


def sigmoid(x, ops=SCALAR):
    """Overflow-safe logistic function ``1 / (1 + e^{−x})`` for floats or arrays."""
    e = ops.exp(-ops.fabs(x))
    return ops.where(x >= 0, 1.0 / (1.0 + e), e / (1.0 + e))


def interaction_factor(signal, reference, ops=SCALAR):
    """Sect. 2.2: ``w_i = 1 / (1 + e^{−(signal − reference)})``, e.g. ``signal = τ̄_i^{k−1}``, ``reference = τ*``."""
    return sigmoid(signal - reference, ops)


def minimal_gain_factor(r_prev, r_prev2, r_star, exponent="corrected", ops=SCALAR):
    """Factor ``1 + x_{k−1}`` of the minimal AAN law, eq. (31): ``K_k = (1 + x_{k−1}) K_{k−1}``.

    ``x_{k−1} = (r̄_{k−1} − r*) / r* · (|r̄_{k−1} − r*| / |r̄_{k−2} − r*|)^σ`` with
    ``σ = sign(r̄_{k−1} − r*)`` (``exponent="corrected"``, the readings in the README) or ``sign(r* − r̄_{k−1})``
    (``"printed"``). After the first trial (``r_prev2 is None``) the ratio term is taken as 1.
    """
    x = (r_prev - r_star) / r_star
    if r_prev2 is None:
        return 1.0 + x
    sigma = ops.sign(r_prev - r_star)
    if exponent == "printed":
        sigma = -sigma
    num = ops.fabs(r_prev - r_star)
    den = ops.maximum(ops.fabs(r_prev2 - r_star), 1e-12)
    # num = 0 makes x = 0: any finite ratio gives factor 1
    ratio = ops.where(num > 0.0, num, 1.0) / den
    return 1.0 + x * ratio ** sigma
