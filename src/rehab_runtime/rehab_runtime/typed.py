"""The graph's own messages (``rehab_interfaces``) ↔ the core's values.

- a trial's summary (:class:`aan_core.metrics.TrialSummary`'s ``to_json`` dict) ↔ ``TrialSummary``:
  None (not measured) is NaN in the message, ``w`` None is ``has_w`` false; 2x2 matrices row-major.
  :func:`summary_dict` of :func:`summary_msg` is the dict again, value for value (float64 both ways).
- trial boundaries ↔ ``TrialEvent`` (kinds by name: ``start``, ``end``, ``abort``, ``session_end``,
  ``refused``, ``fault``), protective stops ↔ ``SafetyEvent``, the trial manager's state ↔
  ``TrialStatus``, K(t) as ``StiffnessStamped``.
"""
from __future__ import annotations

import math

from rclpy.parameter import Parameter

from rehab_interfaces.msg import SafetyEvent, StiffnessStamped, TrialCommand, TrialEvent, TrialStatus, TrialSummary

from . import keyvalues
from .msgs import ns_of, stamp_of

NAN = math.nan
NAN2 = (NAN, NAN)

EVENT_KINDS = {"start": TrialEvent.START, "end": TrialEvent.END, "abort": TrialEvent.ABORT,
               "session_end": TrialEvent.SESSION_END, "refused": TrialEvent.REFUSED, "fault": TrialEvent.FAULT}
EVENT_NAMES = {v: k for k, v in EVENT_KINDS.items()}
SAFETY_KINDS = {"protective_stop": SafetyEvent.PROTECTIVE_STOP, "standstill": SafetyEvent.STANDSTILL,
                "reset": SafetyEvent.RESET}
SAFETY_NAMES = {v: k for k, v in SAFETY_KINDS.items()}
STATUS_STATES = {"idle": TrialStatus.IDLE, "running": TrialStatus.RUNNING, "ended": TrialStatus.ENDED}
STATUS_NAMES = {v: k for k, v in STATUS_STATES.items()}

#: summary fields that are 2-vectors (None → NaN, NaN)
_VECTORS = ("tracking_error", "final_position", "mean_interaction_torque", "mean_estimated_torque")
#: summary fields that are 2x2 matrices (row-major in the message)
_MATRICES = ("mean_stiffness", "final_stiffness")
#: scalar summary fields (None → NaN); the counts and flags are typed on their own
_SCALARS = ("cost", "cost_p", "cost_c", "max_abs_torque", "rms_error", "robot_work", "rms_robot_torque",
            "patient_effort", "participation", "work_share", "sparc", "observer_error")


def _f(x) -> float:
    return NAN if x is None else float(x)


def _opt(x: float):
    return None if math.isnan(x) else float(x)


def _vec(xs):
    return None if all(math.isnan(x) for x in xs) else [float(x) for x in xs]


def summary_msg(summary: dict, *, stamp, law: str, period: float, out: TrialSummary | None = None) -> TrialSummary:
    """The ``TrialSummary`` of a summary dict (``TrialSummary.to_json``); ``stamp``: its header's."""
    m = TrialSummary() if out is None else out
    m.header.stamp = stamp
    m.index, m.law, m.period = int(summary["index"]), str(law), float(period)
    m.has_w = summary["w"] is not None
    m.w = _f(summary["w"])
    for k in _VECTORS:
        v = summary[k]
        setattr(m, k, NAN2 if v is None else (float(v[0]), float(v[1])))
    for k in _MATRICES:
        (a, b), (c, d) = summary[k]
        setattr(m, k, (float(a), float(b), float(c), float(d)))
    for k in _SCALARS:
        setattr(m, k, _f(summary.get(k)))
    m.stiffness_limited_ticks = int(summary["stiffness_limited_ticks"])
    m.velocity_fault = bool(summary["velocity_fault"])
    return m


def unmeasured_summary() -> TrialSummary:
    """A ``TrialSummary`` of a trial that did not end (an aborted goal's result): index 0, every value
    NaN, never a 0 that reads as measured."""
    m = TrialSummary(index=0, has_w=False, w=NAN, stiffness_limited_ticks=0, velocity_fault=False)
    for k in _VECTORS:
        setattr(m, k, NAN2)
    for k in _MATRICES:
        setattr(m, k, (NAN,) * 4)
    for k in _SCALARS:
        setattr(m, k, NAN)
    return m


def summary_dict(m: TrialSummary) -> dict:
    """The summary dict of a ``TrialSummary`` (the inverse of :func:`summary_msg`, key order included)."""
    out = {"index": int(m.index), "w": float(m.w) if m.has_w else None}
    out |= {k: _vec(getattr(m, k)) for k in _VECTORS}
    out |= {k: [[float(x[0]), float(x[1])], [float(x[2]), float(x[3])]]
            for k in _MATRICES for x in (getattr(m, k),)}
    out |= {k: float(getattr(m, k)) for k in _SCALARS[:4]}
    out |= {"stiffness_limited_ticks": int(m.stiffness_limited_ticks), "velocity_fault": bool(m.velocity_fault)}
    return out | {k: _opt(getattr(m, k)) for k in _SCALARS[4:]}


def event_msg(kind: str, stamp_ns: int, *, trial: int = 0, t0_ns: int | None = None, period: float = 0.0,
              tick: int = -1, reason: str = "", command: str = "", changed: dict | None = None,
              counters: dict | None = None) -> TrialEvent:
    """A ``TrialEvent`` of ``kind`` (a name of :data:`EVENT_KINDS`), decided at ``stamp_ns`` (node clock)."""
    m = TrialEvent(kind=EVENT_KINDS[kind], trial=int(trial), period=float(period), tick=int(tick),
                   reason=reason, command=command)
    m.header.stamp = stamp_of(stamp_ns)
    if t0_ns is not None:
        m.t0 = stamp_of(t0_ns)
    m.changed = [Parameter(k, value=list(v) if isinstance(v, tuple) else v).to_parameter_msg()
                 for k, v in (changed or {}).items()]
    m.counters = keyvalues.to_pairs(counters or {})
    return m


def event_dict(m: TrialEvent) -> dict:
    """A ``TrialEvent`` as a dict: ``kind`` by name, ``stamp_ns``, ``trial``; ``t0_ns`` and ``period``
    for a start in real time, ``tick`` in lockstep, and each text, parameter and counter it carries."""
    out = {"kind": EVENT_NAMES.get(m.kind, f"kind {m.kind}"), "stamp_ns": ns_of(m.header.stamp), "trial": int(m.trial)}
    if m.t0.sec or m.t0.nanosec:
        out |= {"t0_ns": ns_of(m.t0), "period": float(m.period)}
    if m.tick >= 0:
        out["tick"] = int(m.tick)
    out |= {k: getattr(m, k) for k in ("reason", "command") if getattr(m, k)}
    if m.changed:
        out["changed"] = {p.name: _param_value(p) for p in m.changed}
    if m.counters:
        out["counters"] = keyvalues.from_pairs(m.counters)
    return out


def _param_value(p):
    v = Parameter.from_parameter_msg(p).value
    return list(v) if isinstance(v, (list, tuple)) or hasattr(v, "tolist") else v


def safety_msg(kind: str, node: str, stamp_ns: int, *, reason: str = "", pose=NAN2, q=NAN2, dq=NAN2,
               after: float | None = None) -> SafetyEvent:
    """A ``SafetyEvent`` of ``kind`` (a name of :data:`SAFETY_KINDS`) said by ``node``."""
    m = SafetyEvent(node=node, kind=SAFETY_KINDS[kind], reason=reason, after=_f(after))
    m.header.stamp = stamp_of(stamp_ns)
    m.pose, m.q, m.dq = [tuple(float(x) for x in v) for v in (pose, q, dq)]
    return m


def safety_dict(m: SafetyEvent) -> dict:
    """A ``SafetyEvent`` as a dict (``kind`` by name; NaN fields left out)."""
    out = {"kind": SAFETY_NAMES.get(m.kind, f"kind {m.kind}"), "node": m.node, "stamp_ns": ns_of(m.header.stamp)}
    if m.reason:
        out["reason"] = m.reason
    out |= {k: _vec(getattr(m, k)) for k in ("pose", "q", "dq") if _vec(getattr(m, k)) is not None}
    if not math.isnan(m.after):
        out["after_s"] = float(m.after)
    return out


def status_msg(state: str, stamp_ns: int, *, trial: int, trials_done: int, period: float, phase=None,
               elapsed=None, error=None, commands: int = 0, stiffness=None) -> TrialStatus:
    """A ``TrialStatus`` (``state`` a name of :data:`STATUS_STATES`; None → NaN); ``stiffness``: K of
    the latest command ``(k11, k12, k22)``, N·m/rad."""
    m = TrialStatus(state=STATUS_STATES[state], trial=int(trial), trials_done=int(trials_done),
                    period=float(period), phase=_f(phase), elapsed=_f(elapsed), commands=int(commands))
    m.header.stamp = stamp_of(stamp_ns)
    m.error = NAN2 if error is None else (float(error[0]), float(error[1]))
    m.stiffness = (math.nan,) * 4 if stiffness is None else (float(stiffness[0]), float(stiffness[1]),
                                                             float(stiffness[1]), float(stiffness[2]))
    return m


def status_dict(m: TrialStatus) -> dict:
    """A ``TrialStatus`` as a dict (``state`` by name; NaN → None)."""
    return {"state": STATUS_NAMES.get(m.state, f"state {m.state}"), "trial": int(m.trial),
            "trials_done": int(m.trials_done), "phase_s": _opt(m.phase), "period_s": float(m.period),
            "elapsed_s": _opt(m.elapsed), "tracking_error": _vec(m.error), "commands": int(m.commands),
            "stiffness": _vec(m.stiffness)}


def command_text(msg: TrialCommand) -> str:
    """A ``TrialCommand`` in words, as the trial manager says it back on the event it causes (its
    ``command`` field): ``start 0.5 (from /trial_action 3)``."""
    verb = {TrialCommand.START: "start", TrialCommand.ABORT: "abort", TrialCommand.END: "end"}.get(
        msg.command, f"command {msg.command}")
    period = f" {msg.period:g}" if msg.command == TrialCommand.START and msg.period != 0.0 else ""
    return verb + period + (f" (from {msg.client})" if msg.client else "")


def stiffness_msg(K, stamp, out: StiffnessStamped | None = None) -> StiffnessStamped:
    """K ``(k11, k12, k22)`` (N·m/rad) as a ``StiffnessStamped`` of ``stamp`` (the state's);
    ``out``: a message to overwrite (the hot path: one per command)."""
    m = StiffnessStamped() if out is None else out
    m.header.stamp = stamp
    k = m.k
    k[0], k[1], k[2], k[3] = K[0], K[1], K[1], K[2]
    return m
