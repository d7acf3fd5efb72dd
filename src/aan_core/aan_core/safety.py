"""The protective stop: a category 2 stop in the sense of IEC 60204-1 (9.2.2) as IEC 80601-2-78
asks of a rehabilitation robot: brought to standstill under control, power kept, standstill held and
monitored. Zero torque is not a stop on a robot with gravity and a patient pushing it.

The command latches a pose ``q_s`` and holds it:

    τ = G(q) + K_s (q_s − q) − D_s q̇                (per joint, clipped to ± the torque limit)

``q_s`` is chosen bumpless: the hold begins with the torque τ₀ being applied when it engages,
``q_s = q + K_s⁻¹ (τ₀ − G(q) + D_s q̇)``, its offset from ``q`` bounded per joint by
``protective_stop.max_offset``; without τ₀ it is the pose itself. So a second hold taking over from a
first one (the plant's after the controller's) holds the same pose, where a fresh latch would drop
the first's compensation of the patient's push and move the finger by τ_p / K_s.

G(q) is the robot's gravity torque (``robot.gravity``), ``K_s`` and ``D_s`` the diagonal hold
stiffness and damping (``protective_stop.stiffness``, ``protective_stop.damping``). With gravity
compensated, a constant push τ_p of the patient settles the joints at ``q_s + K_s⁻¹ τ_p`` at rest,
a closed form the tests hold it to; standstill is |q̇_j| below ``protective_stop.standstill_velocity``
on both joints. Pure functions and one small latch, no ROS: the plant applies it by itself (stale
commands, an e-stop) and the controller commands it (its fault, its shutdown).

Two rules keep the hold a stop in the sampled loop it runs in, whatever the speed it engages at:

- **The pose follows a fast robot** (:func:`follow`): while a joint moving away from the pose faster
  than ``L_j / (2 D_j)`` is more than ``R_j = L_j / (2 K_j)`` from it (``L`` the torque limit), the pose
  is dragged along at that distance, so the spring asks at most half the actuator while the robot is
  fast and damping has the rest (less gravity). With the pose left where the stop engaged, a robot
  engaging at speed travels radians away, the spring's pull saturates the actuator, damping is lost in
  the clip, and the robot swings about the far pose in a cycle that never reaches standstill (from 70
  rad/s with L = 100 N·m at 4 ms: no standstill in 4 s; the tests show it). A slow motion, a patient's
  push, never drags the pose: a push the actuator can hold is held as before.
- **Gains the sampled loop can carry** (:func:`sampled_loop`): the hold is computed once per step and
  held over it, so its damping must satisfy ``dt · λmax(M(q)⁻¹ D_s) ≤ 1`` and its stiffness
  ``dt² · λmax(M(q)⁻¹ K_s) ≤ 1`` over every posture (the explicit step's bound is 2; 1 leaves the decay
  monotone); a node whose dt the gains exceed lowers them to the bound and says so
  (:func:`for_sampled_loop`): the shipped gains fit every dt up to 6.4 ms.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .robot import gravity, mass_matrix


@dataclass(frozen=True)
class StopGains:
    """Gains of the hold: ``stiffness`` (N·m/rad, per joint), ``damping`` (N·m·s/rad, per joint),
    ``standstill_velocity`` (rad/s), ``torque_limit`` (N·m, per joint: the command's clip),
    ``max_offset`` (rad, per joint: the bumpless pose's distance from the pose at engagement)."""

    stiffness: tuple
    damping: tuple
    standstill_velocity: float
    torque_limit: tuple
    max_offset: tuple = (0.1, 0.1)

    @classmethod
    def from_values(cls, values: dict, torque_limit) -> StopGains:
        """From a node's parameter values (``protective_stop.*``) and its torque limit (a number or a pair)."""
        lim = tuple(torque_limit) if isinstance(torque_limit, (tuple, list)) else (torque_limit, torque_limit)
        return cls(tuple(values["protective_stop.stiffness"]), tuple(values["protective_stop.damping"]),
                   values["protective_stop.standstill_velocity"], lim, tuple(values["protective_stop.max_offset"]))


def stop_torque(link, gains: StopGains, q_s, q, dq) -> tuple:
    """τ (N·m, 2) holding pose ``q_s`` (rad) from state ``q`` (rad), ``dq`` (rad/s)."""
    g = gravity(link, q[0], q[1])
    out = []
    for j in range(2):
        t = g[j] + gains.stiffness[j] * (q_s[j] - q[j]) - gains.damping[j] * dq[j]
        lim = gains.torque_limit[j]
        out.append(min(max(t, -lim), lim))
    return tuple(out)


def bumpless_pose(link, gains: StopGains, q, dq, tau0) -> tuple:
    """The pose whose hold applies ``tau0`` (N·m) at state ``q``, ``dq``: q + K_s⁻¹ (τ₀ − G(q) + D_s q̇),
    each joint's offset clipped to ± ``max_offset`` (rad)."""
    g = gravity(link, q[0], q[1])
    out = []
    for j in range(2):
        off = (tau0[j] - g[j] + gains.damping[j] * dq[j]) / gains.stiffness[j]
        m = gains.max_offset[j]
        out.append(float(q[j]) + min(max(off, -m), m))
    return tuple(out)


def reach(gains: StopGains) -> tuple:
    """``R_j = L_j / (2 K_j)`` (rad, per joint): the farthest the held pose stays from a moving robot."""
    return tuple(gains.torque_limit[j] / (2.0 * gains.stiffness[j]) for j in range(2))


def follow(gains: StopGains, q_s, q, dq) -> tuple:
    """The held pose ``q_s`` (rad) after a step at ``q`` (rad), ``dq`` (rad/s): a joint farther than
    :func:`reach` from it, moving away faster than ``L_j / (2 D_j)`` (where damping alone asks half the
    actuator), drags it along to that distance; otherwise it stays. So a robot braking from speed is held
    where it comes to rest, and a slow push (a patient's, up to the actuator's limit) meets the full spring."""
    out = []
    for j, r in enumerate(reach(gains)):
        off = float(q[j]) - float(q_s[j])
        fast = abs(dq[j]) > gains.torque_limit[j] / (2.0 * gains.damping[j])
        out.append(float(q[j]) - math.copysign(r, off) if abs(off) > r and fast and dq[j] * off > 0
                   else float(q_s[j]))
    return tuple(out)


def sampled_loop(link, gains: StopGains, dt: float, postures: int = 721) -> tuple:
    """``(dt · λmax(M⁻¹ D_s), dt² · λmax(M⁻¹ K_s))`` over the robot's postures (M depends on q2 alone,
    sampled over [0, π] at ``postures`` points): the hold's gains against the step ``dt`` (s) it is
    computed at. Each at most 1 for the hold to decay monotonically (see the module's docstring)."""
    q2 = np.linspace(0.0, np.pi, postures)
    m11, m12, m22 = mass_matrix(link, q2, np)
    M = np.stack([np.stack([m11, m12], -1), np.stack([m12, m22], -1)], -2)          # (postures, 2, 2)

    def lam(gain):
        return float(np.linalg.eigvals(np.linalg.solve(M, np.diag(gain))).real.max())
    return dt * lam(gains.damping), dt * dt * lam(gains.stiffness)


def for_sampled_loop(link, gains: StopGains, dt: float) -> tuple:
    """``(gains, note)``: the hold's gains lowered, where they must be, to what a loop stepping every ``dt``
    (s) can carry (each of :func:`sampled_loop`'s figures at most 1, the damping and the stiffness scaled
    by one factor each), and a one-line note saying what was lowered (None: nothing was)."""
    d, k = sampled_loop(link, gains, dt)
    if d <= 1.0 and k <= 1.0:
        return gains, None
    damping = tuple(x / max(d, 1.0) for x in gains.damping)
    stiffness = tuple(x / max(k, 1.0) for x in gains.stiffness)
    said = [f"{name} {_short(old)} to {_short(new)} ({what} was {x:.3g})" for name, old, new, what, x in (
        ("protective_stop.damping", gains.damping, damping, "dt·λmax(M⁻¹D)", d),
        ("protective_stop.stiffness", gains.stiffness, stiffness, "dt²·λmax(M⁻¹K)", k)) if x > 1.0]
    note = (f"the protective stop's hold is computed every {dt * 1e3:g} ms: lowered {'; '.join(said)}, "
            f"so that the sampled hold stays stable")
    return replace(gains, damping=damping, stiffness=stiffness), note


def _short(values) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in values) + ")"


def at_standstill(gains: StopGains, dq) -> bool:
    return abs(dq[0]) < gains.standstill_velocity and abs(dq[1]) < gains.standstill_velocity


class ProtectiveStop:
    """The latch of one node: :meth:`engage` with a reason (the first reason is kept, with the pose),
    :meth:`torque` while engaged, :meth:`reset` only when asked. ``link``: the robot's link
    constants (``robot.link_constants``)."""

    def __init__(self, link, gains: StopGains):
        self.link, self.gains = link, gains
        self.reason: str | None = None
        self.pose = None              # q_s (rad): the pose held
        self.engaged_at = None        # the caller's time of engagement (ns)
        self.standstill_at = None     # the caller's time standstill was first reached (ns)
        self.count = 0                # engagements since start

    @property
    def engaged(self) -> bool:
        return self.reason is not None

    def engage(self, reason: str, q, now_ns: int | None = None, dq=None, tau0=None) -> bool:
        """Latch the stop at state ``q`` (rad), ``dq`` (rad/s): bumpless from ``tau0`` (N·m, the torque
        applied now) if given, else holding ``q`` itself; returns whether it was not engaged before."""
        if self.engaged:
            return False
        pose = (float(q[0]), float(q[1])) if tau0 is None else bumpless_pose(self.link, self.gains, q, dq, tau0)
        self.reason, self.pose = reason, pose
        self.engaged_at, self.standstill_at = now_ns, None
        self.count += 1
        return True

    def torque(self, q, dq, now_ns: int | None = None) -> tuple:
        """The hold's τ (N·m) at this state, the pose first following the robot (:func:`follow`);
        notes when standstill is first reached."""
        if self.standstill_at is None and at_standstill(self.gains, dq):
            self.standstill_at = now_ns
        self.pose = follow(self.gains, self.pose, q, dq)
        return stop_torque(self.link, self.gains, self.pose, q, dq)

    def reset(self) -> str | None:
        """Release the latch; returns the reason it had (None: it was not engaged)."""
        reason, self.reason, self.pose = self.reason, None, None
        self.engaged_at = self.standstill_at = None
        return reason

    def figures(self) -> dict:
        """For diagnostics: engaged, reason, count, seconds to standstill (None until reached)."""
        to_rest = (None if self.standstill_at is None or self.engaged_at is None
                   else (self.standstill_at - self.engaged_at) / 1e9)
        return {"protective_stop": self.engaged, "protective_stop_reason": self.reason or "",
                "protective_stops": self.count, "standstill_after_s": to_rest}
