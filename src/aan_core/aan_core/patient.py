"""Patient interaction profiles: the joint torque ``τ_i`` (N·m) and handle force (N) of a trial.

A profile is a pure function of the trial index (0-based), the phase time within the trial (s) and
the robot state, so the patient emulator node and the offline runner produce the same numbers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import params as P
from . import replay

#: the closed-loop fields of :class:`PatientParams` and their parameters (the scenario builds them from it)
CLOSED_LOOP = {
    "max_torque": "patient.max_torque", "strength": "patient.voluntary.strength",
    "voluntary_goal": "patient.voluntary.goal", "voluntary_duration": "patient.voluntary.duration",
    "voluntary_stiffness": "patient.voluntary.stiffness", "voluntary_damping": "patient.voluntary.damping",
    "rom": "patient.voluntary.rom", "adaptation_model": "patient.adaptation.model",
    "adaptation_initial": "patient.adaptation.initial", "retention": "patient.adaptation.retention", "adaptation_gain": "patient.adaptation.gain",
    "adaptation_fast": "patient.adaptation.fast", "adaptation_slow": "patient.adaptation.slow",
    "spasticity_gain": "patient.spasticity.gain", "spasticity_threshold": "patient.spasticity.threshold",
    "spasticity_velocity_gain": "patient.spasticity.velocity_gain",
    "spasticity_delay": "patient.spasticity.delay", "fatigue_rate": "patient.fatigue.rate",
    "fatigue_recovery": "patient.fatigue.recovery", "fatigue_rest_factor": "patient.fatigue.rest_factor",
    "fatigue_drive": "patient.fatigue.drive", "fatigue_rest": "patient.fatigue.rest",
    "tremor_amplitude": "patient.tremor.amplitude", "tremor_frequency": "patient.tremor.frequency",
    "tremor_seed": "patient.tremor.seed",
}

GROWTH = P.BY_NAME["patient.triangle.growth"].choices        # ("trial_plus_one", "floor")
PROFILES = P.BY_NAME["patient.profile"].choices              # ("none", "constant", "triangle", "replay")


@dataclass(frozen=True)
class PatientParams:
    """``profile``: ``none``, ``constant`` (Sects. 3.1, 3.3, 3.4) or ``triangle`` (Sect. 3.2).

    - ``torque`` (N·m): the constant joint torque.
    - ``triangle_slope`` (N·m/s), ``triangle_offset`` (N·m), ``triangle_direction`` (unit joint
      vector): ``τ_i = f(t') d`` with ``f = slope c t' + offset`` rising for the first half of the trial
      and falling symmetrically after (Sect. 3.2 with T = 10 s). ``c`` grows with the trial:
      ``trial_plus_one`` gives 2, 3, 4, 5 (the readings, README: reproduces the reported means),
      ``floor`` the printed ``⌊t/T⌋ + 1`` = 1, 2, 3, 4.
    - ``handle_force`` (N, base frame): a constant force the patient applies at the fingertip handle;
      the plant maps it to joint torque with ``Jᵀ``.
    - ``replay_file``, ``replay_topic``: ``replay`` plays the joint torque recorded in a bag (that
      topic) or a CSV file at its recorded stamps (:mod:`aan_core.replay`).
    """

    profile: str = P.default("patient.profile")
    torque: tuple = P.default("patient.torque")
    triangle_slope: float = P.default("patient.triangle.slope")
    triangle_offset: float = P.default("patient.triangle.offset")
    triangle_direction: tuple = P.default("patient.triangle.direction")
    triangle_growth: str = P.default("patient.triangle.growth")
    handle_force: tuple = P.default("patient.handle_force")
    replay_file: str = P.default("patient.replay.file")
    replay_topic: str = P.default("patient.replay.topic")
    # the closed-loop terms of :mod:`virtual_patient` (off by default; parameter names in CLOSED_LOOP)
    max_torque: float = P.default("patient.max_torque")
    strength: float = P.default("patient.voluntary.strength")
    voluntary_goal: tuple = P.default("patient.voluntary.goal")
    voluntary_duration: float = P.default("patient.voluntary.duration")
    voluntary_stiffness: tuple = P.default("patient.voluntary.stiffness")
    voluntary_damping: tuple = P.default("patient.voluntary.damping")
    rom: float = P.default("patient.voluntary.rom")
    adaptation_model: str = P.default("patient.adaptation.model")
    adaptation_initial: tuple = P.default("patient.adaptation.initial")
    retention: float = P.default("patient.adaptation.retention")
    adaptation_gain: float = P.default("patient.adaptation.gain")
    adaptation_fast: tuple = P.default("patient.adaptation.fast")
    adaptation_slow: tuple = P.default("patient.adaptation.slow")
    spasticity_gain: tuple = P.default("patient.spasticity.gain")
    spasticity_threshold: tuple = P.default("patient.spasticity.threshold")
    spasticity_velocity_gain: tuple = P.default("patient.spasticity.velocity_gain")
    spasticity_delay: float = P.default("patient.spasticity.delay")
    fatigue_rate: float = P.default("patient.fatigue.rate")
    fatigue_recovery: float = P.default("patient.fatigue.recovery")
    fatigue_rest_factor: float = P.default("patient.fatigue.rest_factor")
    fatigue_drive: float = P.default("patient.fatigue.drive")
    fatigue_rest: float = P.default("patient.fatigue.rest")
    tremor_amplitude: tuple = P.default("patient.tremor.amplitude")
    tremor_frequency: float = P.default("patient.tremor.frequency")
    tremor_seed: int = P.default("patient.tremor.seed")
    recording: replay.Recording | None = field(default=None, compare=False, repr=False)

    def __post_init__(self):
        if self.profile not in PROFILES:
            raise ValueError(f"patient.profile must be one of {', '.join(PROFILES)}; got {self.profile!r}")
        if self.profile == "replay":
            if not self.replay_file:
                raise ValueError("parameter 'patient.replay.file': patient.profile replay needs a bag or CSV file")
            try:
                rec = replay.load(self.replay_file, self.replay_topic)
            except ValueError as e:
                raise ValueError(f"parameter 'patient.replay.file': {e}") from None
            object.__setattr__(self, "recording", rec)
        if self.triangle_growth not in GROWTH:
            raise ValueError(f"patient.triangle_growth must be one of {', '.join(GROWTH)}; got {self.triangle_growth!r}")
        for name in ("torque", "triangle_direction", "handle_force"):
            v = getattr(self, name)
            if len(v) != 2 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"patient.{name} must be two finite numbers, got {v!r}")


def joint_torque(p: PatientParams, trial: int, t_phase: float, T: float, t_ns: int | None = None):
    """Joint interaction torque ``(τ1, τ2)`` in N·m at phase time ``t_phase`` of trial ``trial``
    (``t_ns``: the session time of that instant, the stamp, which ``replay`` needs)."""
    if p.profile == "replay":
        return p.recording.at(t_ns)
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


def peak_torque(p: PatientParams, trials: int, T: float) -> float:
    """The largest joint torque magnitude (N·m, on either joint) the patient gives over ``trials``
    trials of ``T`` s: what the plant's plausibility bound (``limits.patient_torque``) must allow. The
    closed-loop terms (:mod:`virtual_patient`) add at most ``patient.max_torque``, their clip."""
    return _profile_peak(p, trials, T) + (p.max_torque if closed_loop(p) else 0.0)


def _profile_peak(p: PatientParams, trials: int, T: float) -> float:
    if p.profile == "constant":
        return max(abs(p.torque[0]), abs(p.torque[1]))
    if p.profile == "triangle":
        first = 2 if p.triangle_growth == "trial_plus_one" else 1
        # f is linear in t' between the ends (offset) and the middle (slope c T/2 + offset), and in c
        ends = [abs(p.triangle_offset)] + [abs(p.triangle_slope * c * 0.5 * T + p.triangle_offset)
                                           for c in (first, first + trials - 1)]
        return max(ends) * max(abs(p.triangle_direction[0]), abs(p.triangle_direction[1]))
    if p.profile == "replay":
        return float(abs(p.recording.tau).max())
    return 0.0


def any_positive(x) -> bool:
    """Whether any element of ``x`` (a float, a tuple, or a batch's (B,) array) is > 0: a term is on."""
    return bool(np.any(np.asarray(x, dtype=float) > 0.0))


def closed_loop(p) -> bool:
    """Whether any closed-loop term of ``p`` (a :class:`patient.PatientParams`, or a batch's namespace of
    (B,) arrays) is active."""
    on = any_positive
    return (on(p.strength) or p.adaptation_model != "none" or on(p.spasticity_gain) or on(p.fatigue_rate)
            or on(p.tremor_amplitude))
