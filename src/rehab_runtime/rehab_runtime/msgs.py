"""Message conversion and validation: JointState / WrenchStamped ↔ the core's 2-tuples, stamps ↔ ns.

A message that is not finite or lacks one of the graph's joints is rejected with the reason
(:class:`Rejected`) and counted by the node; it is never integrated or commanded. Other joints are ignored.
"""
from __future__ import annotations

import importlib
import math

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState

from aan_core.ticks import stamp_ns

from . import keyvalues


class Rejected(ValueError):
    """An input message that must not be used; the text says why."""


def message_class(type_name: str):
    """The rclpy class of ``pkg/msg/Type`` (None if it is not importable here)."""
    try:
        pkg, ns, name = type_name.split("/")
        return getattr(importlib.import_module(f"{pkg}.{ns}"), name)
    except (ValueError, ImportError, AttributeError):
        return None


def stamp_of(ns: int) -> Time:
    """A ``builtin_interfaces/Time`` of ``ns`` nanoseconds (ticks: :meth:`aan_core.ticks.TickGrid.ns`)."""
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def ns_of(stamp: Time) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time`` (its tick: :meth:`aan_core.ticks.TickGrid.tick`)."""
    return stamp_ns(stamp.sec, stamp.nanosec)


def _finite(values, what):
    for v in values:
        if not math.isfinite(v):
            raise Rejected(f"{what} holds a non-finite value {v!r}")


_isfinite = math.isfinite


def joint_vector(msg: JointState, names: tuple, field: str) -> tuple:
    """``(x1, x2)`` of ``msg.<field>`` ordered by ``names``; raises :class:`Rejected`."""
    # Fast path (every tick, several times): both joints in order, finite values.
    got, data = msg.name, getattr(msg, field)
    if len(got) == 2 == len(data) and got[0] == names[0] and got[1] == names[1]:
        a, b = data
        if _isfinite(a) and _isfinite(b):
            return (a, b)
    return _joint_vector_checked(msg, names, field)


def _joint_vector_checked(msg: JointState, names: tuple, field: str) -> tuple:
    # A driver publishes every joint it has, in its own order (joint_state_broadcaster): the two of
    # ``names`` are picked by name, the others ignored.
    data = getattr(msg, field)
    if len(data) != len(msg.name):
        raise Rejected(f"{field} has {len(data)} values for {len(msg.name)} joints {list(msg.name)}")
    if len(set(msg.name)) != len(msg.name):
        raise Rejected(f"joint names {list(msg.name)} are not unique")
    idx = {n: i for i, n in enumerate(msg.name)}
    missing = [n for n in names if n not in idx]
    if missing:
        raise Rejected(f"joint(s) {missing} missing; got {list(msg.name)} (joint_names = {list(names)})")
    out = (float(data[idx[names[0]]]), float(data[idx[names[1]]]))
    _finite(out, field)
    return out


def joint_state(stamp: Time, names: tuple, position=None, velocity=None, effort=None, out=None) -> JointState:
    """A JointState of two joints. ``out``: a message to fill instead of a new one (a publisher's own,
    always given the same names and fields; publishing copies it, and building messages is the hot
    path: its arrays are overwritten in place)."""
    if out is not None and out.name:
        out.header.stamp = stamp
        if position is not None:
            a = out.position
            a[0], a[1] = position
        if velocity is not None:
            a = out.velocity
            a[0], a[1] = velocity
        if effort is not None:
            a = out.effort
            a[0], a[1] = effort
        return out
    m = JointState() if out is None else out
    m.header.stamp = stamp
    m.name = list(names)
    if position is not None:
        m.position = [float(position[0]), float(position[1])]
    if velocity is not None:
        m.velocity = [float(velocity[0]), float(velocity[1])]
    if effort is not None:
        m.effort = [float(effort[0]), float(effort[1])]
    return m


def wrench(stamp: Time, frame: str, force_xy, out=None) -> WrenchStamped:
    """A planar force as WrenchStamped; ``out`` as for :func:`joint_state`."""
    m = WrenchStamped() if out is None else out
    m.header.stamp = stamp
    if m.header.frame_id != frame:
        m.header.frame_id = frame
    f = m.wrench.force
    f.x, f.y = float(force_xy[0]), float(force_xy[1])
    return m


def wrench_force(msg: WrenchStamped) -> tuple:
    f = msg.wrench.force
    out = (float(f.x), float(f.y))
    _finite(out + (float(f.z),), "wrench force")
    return out


def status(name: str, message: str, values: dict, level=DiagnosticStatus.OK, hardware_id: str = "") -> DiagnosticStatus:
    """A ``DiagnosticStatus`` whose values are plain key/values (:mod:`rehab_runtime.keyvalues`)."""
    s = DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id)
    s.values = keyvalues.to_pairs(values)
    return s


def recorder_status(counts: dict) -> DiagnosticStatus:
    """The recorder's progress on ``topics.RECORDER_STATUS``: a key per topic, the messages written."""
    return DiagnosticStatus(name="bag_recorder", message="recording",
                            values=[KeyValue(key=t, value=str(int(n))) for t, n in counts.items()])


def recorded_counts(msg: DiagnosticStatus) -> dict:
    """``{topic: messages written}`` of a :func:`recorder_status` message."""
    return {kv.key: int(kv.value) for kv in msg.values}


def status_values(s: DiagnosticStatus) -> dict:
    """The values of a :func:`status` (nested again, numbers as numbers)."""
    return keyvalues.from_pairs(s.values)
