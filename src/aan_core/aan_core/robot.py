"""The paper's two-link finger robot (Sect. 3, from ref. [36]) and its fixed-step RK4 integrator.

Angles are measured from the downward vertical (gravity term ``g sin q1``). Vectors are passed as
components ``(x1, x2)``; symmetric 2x2 matrices as ``(m11, m12, m22)``; a general 2x2 matrix as
``(c11, c12, c21, c22)``. Components are floats or numpy arrays of one shape (see :mod:`ops`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from .ops import SCALAR
from .schema import MODEL
from .schema import param as _p

#: the robot model's parameters (the plant, observer and controller each hold the model), in the schema
#: of :mod:`params`; the defaults are the paper's Sect. 3 values
ROBOT_PARAMS = (
    _p("robot.m1", "double", 1.0, "kg", "Mass of link 1", MODEL, lo=0.0, hi=1e4, lo_open=True),
    _p("robot.m2", "double", 0.5, "kg", "Mass of link 2", MODEL, lo=0.0, hi=1e4, lo_open=True),
    _p("robot.l1", "double", 1.0, "m", "Length of link 1", MODEL, lo=0.0, hi=100.0, lo_open=True),
    _p("robot.l2", "double", 0.6, "m", "Length of link 2 (to the handle)", MODEL, lo=0.0, hi=100.0, lo_open=True),
    _p("robot.lc1", "double", 0.5, "m", "Joint 1 to centre of mass of link 1", MODEL, lo=0.0, hi=100.0, lo_open=True),
    _p("robot.lc2", "double", 0.3, "m", "Joint 2 to centre of mass of link 2", MODEL, lo=0.0, hi=100.0, lo_open=True),
    _p("robot.J1", "double", 0.2083, "kg·m²", "Inertia of link 1 about its centre of mass", MODEL, lo=0.0, hi=1e4),
    _p("robot.J2", "double", 0.0540, "kg·m²", "Inertia of link 2 about its centre of mass", MODEL, lo=0.0, hi=1e4),
    _p("robot.g", "double", 9.8, "m/s²", "Gravitational acceleration (angles from the downward vertical)", MODEL,
       lo=0.0, hi=100.0),
)
_DEFAULT = {p.name: p.default for p in ROBOT_PARAMS}


@dataclass(frozen=True)
class TwoLinkParams:
    """Physical parameters of the two-link robot; defaults (:data:`ROBOT_PARAMS`) are the paper's Sect. 3 values.

    Masses in kg, lengths in m (``lc*`` from joint to centre of mass), inertias ``J*`` about the
    centre of mass in kg·m², gravity ``g`` in m/s².
    """

    m1: float = _DEFAULT["robot.m1"]
    m2: float = _DEFAULT["robot.m2"]
    l1: float = _DEFAULT["robot.l1"]
    l2: float = _DEFAULT["robot.l2"]
    lc1: float = _DEFAULT["robot.lc1"]
    lc2: float = _DEFAULT["robot.lc2"]
    J1: float = _DEFAULT["robot.J1"]
    J2: float = _DEFAULT["robot.J2"]
    g: float = _DEFAULT["robot.g"]

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v):
                raise ValueError(f"robot.{f.name} must be finite, got {v!r}")
        for name in ("m1", "m2", "l1", "l2", "lc1", "lc2"):
            if getattr(self, name) <= 0:
                raise ValueError(f"robot.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("J1", "J2", "g"):
            if getattr(self, name) < 0:
                raise ValueError(f"robot.{name} must be >= 0, got {getattr(self, name)!r}")

    @property
    def constants(self) -> tuple:
        """Lumped constants ``(a1, a2, a3, b1, b2)``; see :func:`link_constants`."""
        return link_constants(self)


def link_constants(p) -> tuple:
    """Lumped constants ``(a1, a2, a3, b1, b2)`` of M, C and G from an object with the
    :class:`TwoLinkParams` attributes (floats, or numpy arrays for a batch of robots).

    ``M11 = a1 + 2 a2 cos q2``, ``M12 = a3 + a2 cos q2``, ``M22 = a3``,
    ``h = a2 sin q2`` (Coriolis), ``g1 = b1 sin q1 + b2 sin(q1 + q2)``, ``g2 = b2 sin(q1 + q2)``.
    """
    a1 = p.m1 * p.lc1**2 + p.m2 * (p.l1**2 + p.lc2**2) + p.J1 + p.J2
    a2 = p.m2 * p.l1 * p.lc2
    a3 = p.m2 * p.lc2**2 + p.J2
    b1 = (p.m1 * p.lc1 + p.m2 * p.l1) * p.g
    b2 = p.m2 * p.lc2 * p.g
    return a1, a2, a3, b1, b2


def mass_matrix(k, q2, ops=SCALAR):
    """Inertia matrix M(q) as ``(M11, M12, M22)`` in kg·m²; ``k`` = ``TwoLinkParams.constants``."""
    a1, a2, a3 = k[0], k[1], k[2]
    c2 = ops.cos(q2)
    return a1 + 2.0 * a2 * c2, a3 + a2 * c2, a3 + 0.0 * c2


def coriolis(k, q2, dq1, dq2, ops=SCALAR):
    """Coriolis matrix C(q, q̇) as ``(C11, C12, C21, C22)`` in kg·m²/s (Property 1 holds)."""
    h = k[1] * ops.sin(q2)
    return -h * dq2, -h * (dq1 + dq2), h * dq1, 0.0 * h


def gravity(k, q1, q2, ops=SCALAR):
    """Gravity torque G(q) as ``(g1, g2)`` in N·m."""
    s12 = ops.sin(q1 + q2)
    return k[3] * ops.sin(q1) + k[4] * s12, k[4] * s12


def potential_energy(k, q1, q2, ops=SCALAR):
    """The limb's potential energy above its hanging pose (J): ``V(q) = k3 (1 − cos q1) + k4 (1 − cos(q1 + q2))``,
    zero at ``q = 0``, whose gradient is :func:`gravity` (``G = ∂V/∂q``): the work gravity compensation does
    between two poses is ``V(q_b) − V(q_a)``, whatever the path."""
    return k[3] * (1.0 - ops.cos(q1)) + k[4] * (1.0 - ops.cos(q1 + q2))


def mass_matrix_dot(k, q2, dq2, ops=SCALAR):
    """Time derivative Ṁ(q, q̇) as ``(dM11, dM12, dM22)`` in kg·m²/s."""
    d = -k[1] * ops.sin(q2) * dq2
    return 2.0 * d, d, 0.0 * d


def acceleration(k, q1, q2, dq1, dq2, t1, t2, ops=SCALAR):
    """Forward dynamics of eq. (1): q̈ = M⁻¹(τ − C q̇ − G) in rad/s², τ = τ_c + τ_i in N·m."""
    c2 = ops.cos(q2)
    s2 = ops.sin(q2)
    s12 = ops.sin(q1 + q2)
    a2c2 = k[1] * c2
    m11 = k[0] + 2.0 * a2c2
    m12 = k[2] + a2c2
    m22 = k[2]
    h = k[1] * s2
    g2 = k[4] * s12
    # τ − C q̇ − G, with C q̇ = (−h dq2 dq1 − h (dq1 + dq2) dq2, h dq1²)
    r1 = t1 + h * dq2 * (2.0 * dq1 + dq2) - k[3] * ops.sin(q1) - g2
    r2 = t2 - h * dq1 * dq1 - g2
    inv_det = 1.0 / (m11 * m22 - m12 * m12)
    return (m22 * r1 - m12 * r2) * inv_det, (m11 * r2 - m12 * r1) * inv_det


def rk4_step(k, q1, q2, dq1, dq2, t1, t2, dt, ops=SCALAR, torque_fn=None):
    """One classical RK4 step of eq. (1) over ``dt`` s; returns the new ``(q1, q2, dq1, dq2)``.

    By default the torque ``(t1, t2)`` (N·m) is held over the step (zero-order hold, the sampled-data
    loop of the node graph). With ``torque_fn(q1, q2, dq1, dq2, c)`` the torque is re-evaluated at every
    stage (``c`` = 0, 0.5, 0.5, 1: fraction of the step), as ode4 does on a continuous-time model.
    """
    h2 = 0.5 * dt
    a1, b1 = acceleration(k, q1, q2, dq1, dq2, t1, t2, ops)
    v1, v2 = dq1 + h2 * a1, dq2 + h2 * b1
    x1, x2 = q1 + h2 * dq1, q2 + h2 * dq2
    if torque_fn is not None:
        t1, t2 = torque_fn(x1, x2, v1, v2, 0.5)
    a2, b2 = acceleration(k, x1, x2, v1, v2, t1, t2, ops)
    w1, w2 = dq1 + h2 * a2, dq2 + h2 * b2
    x1, x2 = q1 + h2 * v1, q2 + h2 * v2
    if torque_fn is not None:
        t1, t2 = torque_fn(x1, x2, w1, w2, 0.5)
    a3, b3 = acceleration(k, x1, x2, w1, w2, t1, t2, ops)
    u1, u2 = dq1 + dt * a3, dq2 + dt * b3
    x1, x2 = q1 + dt * w1, q2 + dt * w2
    if torque_fn is not None:
        t1, t2 = torque_fn(x1, x2, u1, u2, 1.0)
    a4, b4 = acceleration(k, x1, x2, u1, u2, t1, t2, ops)
    d6 = dt / 6.0
    return (
        q1 + d6 * (dq1 + 2.0 * v1 + 2.0 * w1 + u1),
        q2 + d6 * (dq2 + 2.0 * v2 + 2.0 * w2 + u2),
        dq1 + d6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4),
        dq2 + d6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4),
    )


def handle_position(p: TwoLinkParams, q1, q2, ops=SCALAR):
    """Fingertip handle position ``(x, y)`` in m in the base frame (y up, angles from −y)."""
    return (p.l1 * ops.sin(q1) + p.l2 * ops.sin(q1 + q2),
            -p.l1 * ops.cos(q1) - p.l2 * ops.cos(q1 + q2))


def handle_jacobian(p: TwoLinkParams, q1, q2, ops=SCALAR):
    """Jacobian of :func:`handle_position` as ``(J11, J12, J21, J22)`` in m/rad."""
    c1, c12 = ops.cos(q1), ops.cos(q1 + q2)
    s1, s12 = ops.sin(q1), ops.sin(q1 + q2)
    return p.l1 * c1 + p.l2 * c12, p.l2 * c12, p.l1 * s1 + p.l2 * s12, p.l2 * s12


def endpoint_force_to_torque(p: TwoLinkParams, q1, q2, fx, fy, ops=SCALAR):
    """Joint torque ``Jᵀ F`` in N·m of a handle force ``(fx, fy)`` in N."""
    j11, j12, j21, j22 = handle_jacobian(p, q1, q2, ops)
    return j11 * fx + j21 * fy, j12 * fx + j22 * fy


def as_matrix(sym_or_full) -> np.ndarray:
    """A 2x2 ndarray from ``(m11, m12, m22)`` or ``(c11, c12, c21, c22)`` (for tests and reports)."""
    if len(sym_or_full) == 3:
        m11, m12, m22 = sym_or_full
        return np.array([[m11, m12], [m12, m22]], dtype=float)
    c11, c12, c21, c22 = sym_or_full
    return np.array([[c11, c12], [c21, c22]], dtype=float)
