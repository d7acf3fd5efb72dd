"""Recorded sessions: every message published is in the bag (two independent readers agree), the
report from the bag alone equals the session's summary, lockstep recordings are deterministic, and
a recorded patient can drive a new session (replay).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from aan_core import offline, scenario
from rehab_bag import bagtool
from rehab_bringup import session
from rehab_runtime import topics

from helpers import SHORT, assert_equal_to_offline, read_mcap, read_rosbags

pytestmark = pytest.mark.system

# not part of the experiment: wall-clock content (node diagnostics, the rcl log) and rclpy's own
# start-up /parameter_events (volatile: in the bag only if the recorder discovered them in time)
WALL_TOPICS = {"/diagnostics", "/rosout", "/parameter_events"}


def per_topic(records, skip=WALL_TOPICS) -> dict:
    out: dict = {}
    for rec in records:
        if rec[0] not in skip:
            out.setdefault(rec[0], []).append(rec[-1])
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """paper-3.3 (observer in the loop), two processes, recorded; then a second identical run."""
    d = tmp_path_factory.mktemp("bags")
    runs = []
    for k in range(2):
        bag = d / f"run{k}.mcap"
        res = session.run_session("paper-3.3", layout="sides", overrides=SHORT, bag=str(bag), quiet=True,
                                  timeout=120)
        runs.append((bag, res))
    return runs


def test_every_message_published_is_in_the_bag_and_both_readers_agree(recorded):
    bag, res = recorded[0]
    chk = res["bag_check"]
    assert chk["ok"] and not chk["differences"]
    ticks = 2 * (500 + 1)
    for t in ("/joint_states", "/torque_command", "/interaction_torque_estimate", "/patient/joint_torque",
              "/patient/handle_wrench", "/interaction_torque", "/handle_wrench", "/stiffness", "/clock"):
        assert chk["topics"][t] == ticks, t
    assert chk["topics"]["/trial_summary"] == 2 and chk["topics"]["/trial_event"] == 5
    a, b = read_mcap(bag), read_rosbags(bag)
    assert len(a) == len(b) == sum(chk["topics"].values()) + sum(chk["extra_topics"].values())
    assert per_topic(a, skip=set()) == per_topic(b, skip=set())
    types = {rec[0]: rec[1] for rec in a}
    assert types["/joint_states"] == "sensor_msgs/msg/JointState"
    assert types["/handle_wrench"] == "geometry_msgs/msg/WrenchStamped"
    # the recorded states are the offline run's (traces every tick)
    off = offline.simulate(scenario.load("paper-3.3", SHORT), traces=True, trace_stride=1)
    q = np.array([m["position"] for m in per_topic(a)["/joint_states"]])
    np.testing.assert_array_equal(q, np.array(off.traces["q"], dtype=float))


def test_report_from_the_bag_alone_equals_the_session_summary(recorded, tmp_path):
    bag, res = recorded[0]
    assert bagtool.main(["report", str(bag), "--out", str(tmp_path), "--no-plots"]) == 0
    rep = json.loads((tmp_path / "summary.json").read_text())
    assert rep["scenario"] == "paper-3.3" and rep["dt"] == res["dt"] and rep["trial_period"] == res["trial_period"]
    keys = ("index", "w", "tracking_error", "mean_interaction_torque", "mean_stiffness", "cost")
    assert [{k: t[k] for k in keys} for t in rep["trials"]] == [{k: t[k] for k in keys} for t in res["trials"]]
    # every metric recomputed from the raw topics (states, K, torques), not copied from the summaries
    check = rep["check"]
    assert check["ok"] is True and check["missing"] == [], check
    assert set(check["max_abs_diff"]) == set(bagtool.CHECK_KEYS) and len(check["trials"]) == len(res["trials"])


def test_two_lockstep_recordings_hold_the_same_messages_in_the_same_order(recorded):
    """The graph's topics, message for message; the lifecycle's transition_event topics carry the
    wall clock (``timestamp``), so of those only the order of the transitions is the same."""
    (bag0, _), (bag1, _) = recorded
    a, b = per_topic(read_mcap(bag0)), per_topic(read_mcap(bag1))
    lifecycle = {"/" + t for t in topics.TRANSITION_EVENTS}
    assert sorted(set(a) - lifecycle) == sorted(set(b) - lifecycle)
    for topic in set(a) - lifecycle:
        assert a[topic] == b[topic], topic
    want = [("unconfigured", "configuring"), ("configuring", "inactive"), ("inactive", "activating"),
            ("activating", "active")]
    for run in (a, b):
        # volatile (rcl_lifecycle's QoS), and published within milliseconds of the nodes' discovery: a
        # recorder may miss the first ones (seen: all four of a node, once in a full run); what it has
        # is in order (the session's JSON "lifecycle" has every transition)
        for topic in lifecycle:
            seen = [(m["start_state"]["label"], m["goal_state"]["label"]) for m in run.get(topic, [])]
            assert seen == want[len(want) - len(seen):], (topic, seen)


def test_a_recorded_patient_drives_a_new_session(recorded, tmp_path):
    """Replay the interaction torque recorded in run 0 into a session with another controller (w = 0.6):
    the graph equals the offline core on the same replay, and the replayed torque is the recorded one."""
    bag, _ = recorded[0]
    over = SHORT | {"patient.profile": "replay", "patient.replay.file": str(bag),
                    "controller.law": "proposed", "interaction_factor.initial": 0.6}
    out = tmp_path / "replayed.mcap"
    res = session.run_session("paper-3.1a", layout="single", overrides=over, bag=str(out), quiet=True, timeout=120)
    assert_equal_to_offline(res, scenario.load("paper-3.1a", over))
    src = [m["effort"] for m in per_topic(read_mcap(bag))["/patient/joint_torque"]]
    new = [m["effort"] for m in per_topic(read_mcap(out))["/patient/joint_torque"]]
    assert new == src
