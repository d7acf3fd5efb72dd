"""Property-based fuzzing (hypothesis) of what a node does with an input message, without DDS.

Every generated JointState / WrenchStamped / stamp is either used, with exactly the values an
independent reading of the message gives (the joints picked by name, finite, within the plant's
plausibility bounds), or rejected with :class:`msgs.Rejected` / :class:`OffGrid`; nothing else may
happen (no other exception, no non-finite value used).
"""
from __future__ import annotations

import math

import pytest
from geometry_msgs.msg import WrenchStamped
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import JointState

from aan_core.robot_sim import implausible_handle_force, implausible_patient_torque
from aan_core.ticks import OffGrid, TickGrid
from rehab_runtime import msgs

pytestmark = pytest.mark.unit

NAMES = ("joint1", "joint2")
# derandomized: the same 400 examples on every run (CI reproducible); the database is not kept
SETTINGS = settings(max_examples=400, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])

values = st.floats(allow_nan=True, allow_infinity=True, width=64)
joint_names = st.lists(st.sampled_from(["joint1", "joint2", "joint3", "wrist", "", "Joint1"]), max_size=5)


@st.composite
def joint_states(draw):
    names = draw(joint_names)
    m = JointState(name=names)
    for field in ("position", "velocity", "effort"):
        # mostly one value per joint, sometimes a count that does not match
        n = draw(st.one_of(st.just(len(names)), st.integers(0, 6)))
        setattr(m, field, draw(st.lists(values, min_size=n, max_size=n)))
    return m


def expected(m: JointState, field: str):
    """What the message says for NAMES, read independently of msgs: None if it must be rejected."""
    data = list(getattr(m, field))
    if len(data) != len(m.name) or len(set(m.name)) != len(m.name) or not set(NAMES) <= set(m.name):
        return None
    out = tuple(float(data[list(m.name).index(n)]) for n in NAMES)
    return out if all(math.isfinite(v) for v in out) else None


@SETTINGS
@given(joint_states(), st.sampled_from(["position", "velocity", "effort"]))
def test_a_joint_state_is_used_as_it_reads_or_rejected(m, field):
    want = expected(m, field)
    if want is None:
        with pytest.raises(msgs.Rejected):
            msgs.joint_vector(m, NAMES, field)
    else:
        assert msgs.joint_vector(m, NAMES, field) == want


@SETTINGS
@given(joint_states(), st.floats(1e-3, 1e4))
def test_a_patient_torque_beyond_its_bound_is_refused(m, limit):
    """The plant's patient torque: a finite pair within ``limits.patient_torque`` on each joint, or a reason."""
    try:
        tau = msgs.joint_vector(m, NAMES, "effort")
    except msgs.Rejected:
        return
    why = implausible_patient_torque(tau, limit)
    assert (why is None) == (abs(tau[0]) <= limit and abs(tau[1]) <= limit)
    if why:
        assert "limits.patient_torque" in why


@SETTINGS
@given(values, values, values, st.floats(1e-3, 1e5))
def test_a_wrench_is_used_as_it_reads_or_rejected(fx, fy, fz, limit):
    m = WrenchStamped()
    m.wrench.force.x, m.wrench.force.y, m.wrench.force.z = fx, fy, fz
    if not all(math.isfinite(v) for v in (fx, fy, fz)):
        with pytest.raises(msgs.Rejected):
            msgs.wrench_force(m)
        return
    force = msgs.wrench_force(m)
    assert force == (fx, fy)
    why = implausible_handle_force(force, limit)
    assert (why is None) == (math.hypot(fx, fy) <= limit)


@SETTINGS
@given(st.integers(0, 2**31 - 1), st.integers(0, 999_999_999), st.sampled_from([1e-3, 2e-3, 6.5e-5, 0.01]))
def test_a_stamp_is_its_tick_or_off_the_grid(sec, nanosec, dt):
    grid = TickGrid(dt=dt, N=100, trials=3)
    ns = sec * 1_000_000_000 + nanosec
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
    assert msgs.ns_of(m.header.stamp) == ns
    if ns % grid.dt_ns:
        with pytest.raises(OffGrid):
            grid.tick(ns)
    else:
        n = grid.tick(ns)
        assert grid.ns(n) == ns
