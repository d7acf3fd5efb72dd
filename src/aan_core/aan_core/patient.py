"""Patient interaction profiles: the joint torque ``τ_i`` (N·m) and handle force (N) of a trial.

A profile is a pure function of the trial index (0-based), the phase time within the trial (s) and
the robot state, so the patient emulator node and the offline runner produce the same numbers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

GROWTH = ("trial_plus_one", "floor")


@dataclass(frozen=True)
class PatientParams:
    """``profile``: ``none``, ``constant`` (Sects. 3.1, 3.3, 3.4) or ``triangle`` (Sect. 3.2).

    - ``torque`` (N·m): the constant joint torque.
    - ``triangle_slope`` (N·m/s), ``triangle_offset`` (N·m), ``triangle_direction`` (unit joint
      vector): ``τ_i = f(t') d`` with ``f = slope c t' + offset`` rising for the first half of the trial
      and falling symmetrically after (Sect. 3.2 with T = 10 s). ``c`` grows with the trial:
      ``trial_plus_one`` gives 2, 3, 4, 5 (NOTES.md: reproduces the reported means),
      ``floor`` the printed ``⌊t/T⌋ + 1`` = 1, 2, 3, 4.
    - ``handle_force`` (N, base frame): a constant force the patient applies at the fingertip handle;
      the plant maps it to joint torque with ``Jᵀ``.
    """

    profile: str = "constant"
    torque: tuple = (10.0, 0.0)
    triangle_slope: float = 0.5
    triangle_offset: float = 0.5
    triangle_direction: tuple = (1.0, 0.0)
    triangle_growth: str = "trial_plus_one"
    handle_force: tuple = (0.0, 0.0)

    def __post_init__(self):
        if self.profile not in ("none", "constant", "triangle"):
            raise ValueError(f"patient.profile must be one of none, constant, triangle; got {self.profile!r}")
        if self.triangle_growth not in GROWTH:
            raise ValueError(f"patient.triangle_growth must be one of {', '.join(GROWTH)}; got {self.triangle_growth!r}")
        for name in ("torque", "triangle_direction", "handle_force"):
            v = getattr(self, name)
            if len(v) != 2 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"patient.{name} must be two finite numbers, got {v!r}")


def joint_torque(p: PatientParams, trial: int, t_phase: float, T: float):
    """Joint interaction torque ``(τ1, τ2)`` in N·m at phase time ``t_phase`` of trial ``trial``."""
    if p.profile == "constant":
        return float(p.torque[0]), float(p.torque[1])
    if p.profile == "triangle":
        c = trial + (2 if p.triangle_growth == "trial_plus_one" else 1)
        half = 0.5 * T
        if t_phase < half:
            f = p.triangle_slope * c * t_phase + p.triangle_offset
        else:
            f = -p.triangle_slope * c * (t_phase - half) + p.triangle_slope * c * half + p.triangle_offset
        return f * p.triangle_direction[0], f * p.triangle_direction[1]
    return 0.0, 0.0
