"""Momentum-based Kalman–Bucy interaction-torque observer, eqs. (17)-(24) with eq. (18) corrected.

Generalised momentum ``p = M(q) q̇`` (eq. 17) obeys ``ṗ = u + τ_i`` with ``u = Cᵀ q̇ − G + τ_c``
(eq. 18 corrected: the readings, README). With the interaction model ``τ̇_i = A τ_i + w_τ`` (eq. 19) the
augmented state ``x = [p; τ_i]`` follows ``ẋ = A_e x + B_e u``, ``A_e = [[0, I], [0, A]]``,
``B_e = [I; 0]``, ``y = C_e x = p`` (eq. 20, sign fixed). The observer (eq. 21)
``x̂̇ = A_e x̂ + B_e u + L (y − C_e x̂)`` uses the Kalman gain ``L = P C_eᵀ R_e⁻¹`` (eq. 22) with P the
solution of the filter Riccati equation (eq. 23), solved by scipy.

The node and the offline runner step the observer as a sampled-data system: ``u`` and ``y`` held over
one step ``dt`` (the plant's zero-order hold), so its linear ODE is integrated exactly by the matrix
exponential of the augmented system.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import params as P
from .ops import SCALAR
from .robot import coriolis, gravity, mass_matrix


def matrix2(x) -> tuple:
    """A row-major 2x2 parameter ``(c11, c12, c21, c22)`` as nested tuples ``((c11, c12), (c21, c22))``."""
    return (x[0], x[1]), (x[2], x[3])


@dataclass(frozen=True)
class ObserverParams:
    """``A`` (1/s, 2x2), ``Q_tau`` ((N·m)²/s, 2x2 SPD) and ``R_e`` ((kg·m²/s)², 2x2 SPD) of eqs. (19)-(23)."""

    A: tuple = matrix2(P.default("observer.A"))
    Q_tau: tuple = matrix2(P.default("observer.Q_tau"))
    R_e: tuple = matrix2(P.default("observer.R_e"))

    def __post_init__(self):
        for name in ("A", "Q_tau", "R_e"):
            m = np.asarray(getattr(self, name), dtype=float)
            if m.shape != (2, 2) or not np.all(np.isfinite(m)):
                raise ValueError(f"observer.{name} must be a finite 2x2 matrix, got {getattr(self, name)!r}")
        for name in ("Q_tau", "R_e"):
            m = np.asarray(getattr(self, name), dtype=float)
            if not np.allclose(m, m.T) or np.linalg.eigvalsh(m).min() <= 0.0:
                raise ValueError(f"observer.{name} must be symmetric positive definite, got {m.tolist()}")


def augmented_model(params: ObserverParams):
    """``(A_e, B_e, C_e, Q_e)`` of eqs. (20) and (23), corrected signs; 4x4, 4x2, 2x4, 4x4."""
    A = np.asarray(params.A, dtype=float)
    Z, I = np.zeros((2, 2)), np.eye(2)
    Ae = np.block([[Z, I], [Z, A]])
    Be = np.vstack([I, Z])
    Ce = np.hstack([I, Z])
    Qe = np.block([[Z, Z], [Z, np.asarray(params.Q_tau, dtype=float)]])
    return Ae, Be, Ce, Qe


def kalman_gain(params: ObserverParams) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state ``(L, P)`` of eqs. (22)-(23): ``A_e P + P A_eᵀ − P C_eᵀ R_e⁻¹ C_e P + Q_e = 0``."""
    Ae, _, Ce, Qe = augmented_model(params)
    R = np.asarray(params.R_e, dtype=float)
    import scipy.linalg    # here, not at the top: the graph's processes that design no observer skip its import
    # The filter ARE is the control ARE of the dual system (A_eᵀ, C_eᵀ).
    P = scipy.linalg.solve_continuous_are(Ae.T, Ce.T, Qe, R)
    L = P @ Ce.T @ np.linalg.inv(R)
    return L, P


@dataclass(frozen=True)
class DiscreteObserver:
    """Exact ZOH discretisation of eq. (21): ``x̂⁺ = Φ x̂ + Γ [u; y]`` over one step ``dt`` (s)."""

    Phi: tuple      # 4x4 as nested tuples (fast scalar indexing)
    Gamma: tuple    # 4x4, columns (u1, u2, y1, y2)
    L: np.ndarray
    dt: float

    @classmethod
    def design(cls, params: ObserverParams, dt: float, L: np.ndarray | None = None) -> "DiscreteObserver":
        """The discretisation over ``dt`` (s); ``L``: the Kalman gain if already solved (eq. 22)."""
        Ae, Be, Ce, _ = augmented_model(params)
        if L is None:
            L, _ = kalman_gain(params)
        F = Ae - L @ Ce
        G = np.hstack([Be, L])
        aug = np.zeros((8, 8))
        aug[:4, :4], aug[:4, 4:] = F * dt, G * dt
        import scipy.linalg    # as in kalman_gain
        E = scipy.linalg.expm(aug)
        to_t = lambda m: tuple(tuple(float(v) for v in row) for row in m)
        return cls(Phi=to_t(E[:4, :4]), Gamma=to_t(E[:4, 4:]), L=L, dt=dt)

    def step(self, x, z):
        """One step; ``x = (p1, p2, τ̂1, τ̂2)``, ``z = (u1, u2, y1, y2)``; components float or (B,) arrays."""
        x0, x1, x2, x3 = x
        z0, z1, z2, z3 = z
        # unrolled rows (a generator over rows costs as much again as the arithmetic, per tick)
        (p0, p1, p2, p3), (g0, g1, g2, g3) = self.Phi[0], self.Gamma[0]
        r0 = p0 * x0 + p1 * x1 + p2 * x2 + p3 * x3 + g0 * z0 + g1 * z1 + g2 * z2 + g3 * z3
        (p0, p1, p2, p3), (g0, g1, g2, g3) = self.Phi[1], self.Gamma[1]
        r1 = p0 * x0 + p1 * x1 + p2 * x2 + p3 * x3 + g0 * z0 + g1 * z1 + g2 * z2 + g3 * z3
        (p0, p1, p2, p3), (g0, g1, g2, g3) = self.Phi[2], self.Gamma[2]
        r2 = p0 * x0 + p1 * x1 + p2 * x2 + p3 * x3 + g0 * z0 + g1 * z1 + g2 * z2 + g3 * z3
        (p0, p1, p2, p3), (g0, g1, g2, g3) = self.Phi[3], self.Gamma[3]
        r3 = p0 * x0 + p1 * x1 + p2 * x2 + p3 * x3 + g0 * z0 + g1 * z1 + g2 * z2 + g3 * z3
        return r0, r1, r2, r3


def columns(disc) -> np.ndarray:
    """The eight columns of ``[Φ Γ]`` of a discretisation (:class:`DiscreteObserver`, or a batch's with
    (B,) entries where its runs differ), shape (8, 4, 1) or (8, 4, B), for :func:`step_columns`."""
    rows = [[*disc.Phi[r], *disc.Gamma[r]] for r in range(4)]
    B = max((np.size(v) for row in rows for v in row), default=1)
    return np.array([[np.broadcast_to(np.asarray(rows[r][c], dtype=float), (B,)) for r in range(4)]
                     for c in range(8)])


def step_columns(cols: np.ndarray, x, z):
    """:meth:`DiscreteObserver.step` of a batch ((B,) components), as eight columns times ``[x; z]`` in
    one product, summed column after column in the order the unrolled rows sum them (so to the bit),
    at half the cost of the unrolled rows' 60 operations on (B,) arrays. ``cols``: :func:`columns`."""
    v = (*x, *z)
    try:
        X = np.stack(v)
    except ValueError:                     # a float beside (B,) arrays: the state before the first step
        X = np.stack(np.broadcast_arrays(*v))
    P = cols * X[:, None, :]               # (8, 4, B): column c times component c
    r = P[0] + P[1]
    for c in range(2, 8):
        r += P[c]
    return r[0], r[1], r[2], r[3]


def momentum(k, q, dq, ops=SCALAR):
    """Eq. (17): ``p = M(q) q̇`` in kg·m²/s."""
    m11, m12, m22 = mass_matrix(k, q[1], ops)
    return m11 * dq[0] + m12 * dq[1], m12 * dq[0] + m22 * dq[1]


def momentum_input(k, q, dq, tau_c, ops=SCALAR):
    """Eq. (18) corrected: ``u = Cᵀ(q, q̇) q̇ − G(q) + τ_c`` in N·m."""
    c11, c12, c21, c22 = coriolis(k, q[1], dq[0], dq[1], ops)
    g1, g2 = gravity(k, q[0], q[1], ops)
    return (c11 * dq[0] + c21 * dq[1] - g1 + tau_c[0],
            c12 * dq[0] + c22 * dq[1] - g2 + tau_c[1])


class ForceObserver:
    """Stateful observer as the node runs it: one :meth:`update` per plant step.

    ``update(q, dq, tau_applied)`` takes the state at the start of the step just integrated and the
    actuator torque that was applied over it, and advances ``x̂`` to the end of that step.
    """

    def __init__(self, link, params: ObserverParams, dt: float, ops=SCALAR, disc=None):
        self.link, self.ops, self.params = link, ops, params
        self.disc = disc if disc is not None else DiscreteObserver.design(params, dt)
        self._cols = None if ops is SCALAR else columns(self.disc)     # a batch steps by columns
        self._by_step = {round(dt * 1e6): self.disc}    # µs → discretisation (real time)
        self.x = (0.0, 0.0, 0.0, 0.0)

    def reset(self, q, dq, tau_hat=None):
        """Re-initialise ``p̂ = M(q) q̇`` (a robot reset jumps the momentum); keep ``τ̂`` unless given."""
        p = momentum(self.link, q, dq, self.ops)
        t = tau_hat if tau_hat is not None else (self.x[2], self.x[3])
        self.x = (p[0], p[1], t[0], t[1])

    def update(self, q, dq, tau_applied, dt: float | None = None):
        """Advance over one step from state ``q``, ``dq`` with ``tau_applied`` (N·m) held; ``dt`` (s):
        that step's length when it is not the design's (real time: samples jitter, some are lost).
        The gain L stays the steady-state one; only the exact ZOH discretisation follows ``dt``
        (computed once per microsecond of step length)."""
        disc = self.disc
        if dt is not None:
            key = round(dt * 1e6)
            disc = self._by_step.get(key)
            if disc is None:
                if len(self._by_step) >= 4096:       # bounded: a long run of odd step lengths
                    self._by_step = {}
                disc = self._by_step[key] = DiscreteObserver.design(self.params, key * 1e-6, self.disc.L)
        u = momentum_input(self.link, q, dq, tau_applied, self.ops)
        y = momentum(self.link, q, dq, self.ops)
        z = (u[0], u[1], y[0], y[1])
        self.x = step_columns(self._cols, self.x, z) if disc is self.disc and self._cols is not None \
            else disc.step(self.x, z)

    @property
    def estimate(self):
        """``τ̂_i`` of eq. (24), N·m."""
        return self.x[2], self.x[3]
