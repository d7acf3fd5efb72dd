"""rehab_runtime.typed and rehab_runtime.keyvalues without DDS: the graph's typed messages carry the core's
values exactly (a summary of every preset's offline run round-trips through CDR to the same JSON bytes),
'not measured' stays None (NaN in the message, never 0), and plain key/values read back as they were."""
from __future__ import annotations

import json
import math

import pytest
from builtin_interfaces.msg import Time
from hypothesis import given, strategies as st
from rclpy.serialization import deserialize_message, serialize_message

from aan_core import offline, scenario
from rehab_interfaces.msg import SafetyEvent, StiffnessStamped, TrialEvent, TrialStatus, TrialSummary
from rehab_runtime import keyvalues, typed

pytestmark = pytest.mark.unit

SHORT = {"trials": 2, "trial_period": 0.5}


def _cdr(m, cls):
    return deserialize_message(serialize_message(m), cls)


@pytest.mark.parametrize("preset", ["paper-3.1a", "paper-3.2", "paper-3.4-minimal", "benchmark-reach"])
def test_a_trial_summary_crosses_cdr_to_the_same_json_bytes(preset):
    res = offline.simulate(scenario.load(preset, SHORT))
    for s in (t.to_json() for t in res.trials):
        m = _cdr(typed.summary_msg(s, stamp=Time(sec=7), law="x", period=0.5), TrialSummary)
        assert json.dumps(typed.summary_dict(m)) == json.dumps(s)
        assert m.has_w == (s["w"] is not None)
        for k in ("mean_estimated_torque", "observer_error", "mean_interaction_torque"):
            v = getattr(m, k)
            if s[k] is None:       # not measured: NaN in the message, None again on reading it
                assert all(math.isnan(x) for x in ([v] if isinstance(v, float) else v))


def test_a_summary_without_w_says_so():
    s = offline.simulate(scenario.load("paper-3.4-minimal", SHORT)).trials[0].to_json()
    assert s["w"] is None
    m = typed.summary_msg(s, stamp=Time(), law="minimal", period=0.5)
    assert not m.has_w and math.isnan(m.w) and typed.summary_dict(m)["w"] is None


def test_trial_events_by_kind():
    start = _cdr(typed.event_msg("start", 5_000_000_123, trial=2, t0_ns=5_100_000_000, period=2.0,
                                 changed={"controller.gamma": 0.5, "interaction_factor.w1": 0.3}), TrialEvent)
    assert start.kind == TrialEvent.START
    assert typed.event_dict(start) == {"kind": "start", "stamp_ns": 5_000_000_123, "trial": 2, "t0_ns": 5_100_000_000,
                                       "period": 2.0, "changed": {"controller.gamma": 0.5,
                                                                  "interaction_factor.w1": 0.3}}
    end = _cdr(typed.event_msg("session_end", 9, tick=4000, counters={"saturated_steps": 0, "rejected": {}}), TrialEvent)
    assert typed.event_dict(end) == {"kind": "session_end", "stamp_ns": 9, "trial": 0, "tick": 4000,
                                     "counters": {"saturated_steps": 0, "rejected": {}}}
    refused = typed.event_dict(typed.event_msg("refused", 1, command="start -1", reason="a trial period must be ..."))
    assert refused["command"] == "start -1" and refused["reason"].startswith("a trial period")
    with pytest.raises(KeyError):
        typed.event_msg("finished", 1)


def test_safety_and_status_and_stiffness():
    stop = _cdr(typed.safety_msg("protective_stop", "/robot_sim", 3, reason="e-stop", pose=(0.1, 0.2),
                                 q=(0.1, 0.2), dq=(0.0, -1.5)), SafetyEvent)
    assert typed.safety_dict(stop) == {"kind": "protective_stop", "node": "/robot_sim", "stamp_ns": 3,
                                       "reason": "e-stop", "pose": [0.1, 0.2], "q": [0.1, 0.2], "dq": [0.0, -1.5]}
    still = typed.safety_dict(typed.safety_msg("standstill", "/aan_controller", 4, q=(0.0, 0.0), after=0.25))
    assert still["after_s"] == 0.25 and "pose" not in still and "dq" not in still
    idle = _cdr(typed.status_msg("idle", 1, trial=1, trials_done=0, period=2.0), TrialStatus)
    assert typed.status_dict(idle) == {"state": "idle", "trial": 1, "trials_done": 0, "phase_s": None,
                                       "period_s": 2.0, "elapsed_s": None, "tracking_error": None, "commands": 0,
                                       "stiffness": None}
    running = _cdr(typed.status_msg("running", 2, trial=1, trials_done=0, period=2.0, stiffness=(6.5, 0.25, 1.0)),
                   TrialStatus)
    assert list(running.stiffness) == [6.5, 0.25, 0.25, 1.0]             # row-major, as StiffnessStamped
    K = _cdr(typed.stiffness_msg((6.5, 0.25, 1.0), Time(sec=3, nanosec=2)), StiffnessStamped)
    assert list(K.k) == [6.5, 0.25, 0.25, 1.0] and (K.header.stamp.sec, K.header.stamp.nanosec) == (3, 2)
    again = typed.stiffness_msg((1.0, 0.0, 2.0), Time(sec=4), out=K)       # the hot path: overwritten in place
    assert again is K and list(K.k) == [1.0, 0.0, 0.0, 2.0]


# -- plain key/values -------------------------------------------------------------------------------
_scalar = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12),
                    st.floats(allow_nan=False), st.text(st.characters(blacklist_characters=":"), min_size=1)
                    .filter(lambda s: keyvalues.value_of(s) == s))
_key = st.from_regex(r"[a-z_/][a-z0-9_/.]{0,12}", fullmatch=True).filter(lambda k: not k.isdigit())
_tree = st.recursive(_scalar, lambda kids: st.dictionaries(_key, kids, max_size=4), max_leaves=12)


@given(st.dictionaries(_key, _tree, max_size=5))
def test_plain_pairs_read_back_as_they_were(values):
    assert keyvalues.from_pairs(keyvalues.to_pairs(values)) == values


def test_plain_texts_are_what_a_person_reads():
    pairs = keyvalues.flat({"rejected": {"/joint_states": 2}, "ok": True, "after_s": None, "rate_hz": 1000.0,
                        "q": [0.5, -1e-9], "intruders": {}})
    assert pairs == [("rejected:/joint_states", "2"), ("ok", "true"), ("after_s", ""), ("rate_hz", "1000.0"),
                     ("q:0", "0.5"), ("q:1", "-1e-09"), ("intruders", "{}")]
    assert not any(v.startswith(("{\"", "[")) and len(v) > 2 for _, v in pairs)      # no JSON
    assert keyvalues.from_pairs(pairs)["q"] == [0.5, -1e-9]
