"""The plant as the plant node runs it: the robot with its actuator (saturation, RK4 with the torque held).

Each tick the plant publishes its state ``(q, q̇)``, adds the patient's torque ``τ_i`` (and ``Jᵀ F``
of a handle force), saturates the controller's ``τ_c`` and integrates one step with ``τ_c + τ_i``
held; at a trial's last tick it resets the robot instead (``reset_each_trial``).
"""
from __future__ import annotations

import math

from .ops import SCALAR
from .robot import endpoint_force_to_torque, link_constants, rk4_step


class DivergenceError(RuntimeError):
    """The simulated state became non-finite (step too large, gains out of hand)."""


def check_finite(plant, name: str, i: int, j: int, dt: float, finite=math.isfinite) -> None:
    """Raise :class:`DivergenceError` if the plant's state after step j of trial i is not finite."""
    if not (finite(plant.q[0]) and finite(plant.q[1]) and finite(plant.dq[0]) and finite(plant.dq[1])):
        raise DivergenceError(f"{name}: state became non-finite in trial {i + 1} at t = {j * dt:.3f} s; "
                              f"reduce dt or the gains")


def implausible_patient_torque(tau, limit: float) -> str | None:
    """Why a patient joint torque ``tau`` (N·m, 2-tuple) is not physically plausible (beyond
    ``+/- limit`` on a joint, ``limits.patient_torque``), or None if it is."""
    worst = max(abs(tau[0]), abs(tau[1]))
    return None if worst <= limit else f"patient torque {worst:g} N·m is beyond limits.patient_torque = {limit:g} N·m"


def implausible_handle_force(force, limit: float) -> str | None:
    """Why a patient handle force ``force`` (N, 2-tuple, base frame) is not physically plausible (a
    magnitude beyond ``limit``, ``limits.handle_force``), or None if it is."""
    size = math.hypot(force[0], force[1])
    return None if size <= limit else f"handle force {size:g} N is beyond limits.handle_force = {limit:g} N"


def integrates_at(j: int, N: int, reset_each_trial: bool) -> bool:
    """Whether the plant integrates a step from phase ``j`` (of ``0 .. N``): always, but at a trial's
    last tick with ``reset_each_trial``, when the robot is reset to its initial state instead."""
    return j < N or not reset_each_trial


class RobotSim:
    """The robot with its actuator: saturation at ``limits.torque``, RK4 with the torque held.

    ``q``, ``dq``: joint angles (rad) and velocities (rad/s), 2-tuples of floats or (B,) arrays.
    ``link``: the robot's lumped constants (:func:`robot.link_constants`).
    """

    def __init__(self, robot, q0, dq0, dt: float, torque_limit, ops=SCALAR):
        self.robot, self.link, self.ops = robot, link_constants(robot), ops
        self.q0, self.dq0, self.dt, self.limit = tuple(q0), tuple(dq0), dt, torque_limit
        self.reset()

    def reset(self):
        self.q, self.dq = self.q0, self.dq0

    def interaction(self, tau_joint, handle_force):
        """Joint-space interaction torque ``τ_i = τ_joint + Jᵀ(q) F`` (N·m) the patient applies now."""
        fx, fy = handle_force
        if isinstance(fx, float) and fx == 0.0 and fy == 0.0:
            return tau_joint
        e1, e2 = endpoint_force_to_torque(self.robot, self.q[0], self.q[1], fx, fy, self.ops)
        return tau_joint[0] + e1, tau_joint[1] + e2

    def saturate(self, tau_c):
        """Actuator saturation per joint; returns ``(applied, saturated)``."""
        ops, L = self.ops, self.limit
        t1 = ops.maximum(ops.minimum(tau_c[0], L), -L)
        t2 = ops.maximum(ops.minimum(tau_c[1], L), -L)
        return (t1, t2), (t1 != tau_c[0]) | (t2 != tau_c[1])

    def step(self, tau_applied, tau_i, torque_fn=None):
        """Integrate one step with ``tau_applied + tau_i`` held (N·m). A state that blows up inside the
        step (``math.cos(inf)`` raises) becomes NaN, for :func:`check_finite` to report."""
        try:
            q1, q2, dq1, dq2 = rk4_step(self.link, self.q[0], self.q[1], self.dq[0], self.dq[1],
                                        tau_applied[0] + tau_i[0], tau_applied[1] + tau_i[1], self.dt,
                                        self.ops, torque_fn)
        except (ValueError, OverflowError):
            q1 = q2 = dq1 = dq2 = math.nan
        self.q, self.dq = (q1, q2), (dq1, dq2)
