"""The graph's interface package (src/rehab_interfaces, ament_cmake + rosidl, built by ./rehab setup from
the wheels): its messages cross real DDS with their values (NaN, the documented 'not measured', kept),
their rosbag2 definitions decode what rclpy serialises with mcap_ros2's decoder, and its service and
action run between a server and a client written here with plain rclpy."""
from __future__ import annotations

import math

import pytest
from mcap_ros2.decoder import DecoderFactory
from mcap.records import Schema
from rclpy.action import ActionClient, ActionServer, CancelResponse
from rclpy.serialization import serialize_message

from rehab_bag import mcap_bag
from rehab_interfaces.action import RunTrial
from rehab_interfaces.msg import SafetyEvent, StiffnessStamped, TrialEvent, TrialStatus, TrialSummary
from rehab_interfaces.srv import StartTrial

from helpers import wait_until

pytestmark = pytest.mark.ros


def _summary() -> TrialSummary:
    m = TrialSummary(index=2, law="proposed", period=2.0, has_w=True, w=0.4, cost=37.9, velocity_fault=False,
                     observer_error=math.nan, stiffness_limited_ticks=3)
    m.tracking_error = [1.5, -0.25]
    m.mean_interaction_torque = [math.nan, math.nan]         # not measured
    m.mean_stiffness = [6.7, 0.08, 0.08, 1.03]
    m.header.stamp.sec = 12
    return m


@pytest.mark.parametrize("make", [_summary, lambda: TrialEvent(trial=3, kind=TrialEvent.ABORT, reason="e-stop"),
                                  lambda: StiffnessStamped(k=[1.0, 0.5, 0.5, 2.0]),
                                  lambda: SafetyEvent(node="/robot_sim", kind=SafetyEvent.STANDSTILL, after=0.2),
                                  lambda: TrialStatus(state=TrialStatus.RUNNING, trial=1, elapsed=0.5)],
                         ids=["TrialSummary", "TrialEvent", "StiffnessStamped", "SafetyEvent", "TrialStatus"])
def test_a_message_decodes_with_its_rosbag2_definition(make):
    msg = make()
    name = type(msg).__module__.split(".")[0] + "/msg/" + type(msg).__name__
    encoding, text = mcap_bag.message_definition(name)
    assert encoding == "ros2msg" and text, (name, encoding)
    decode = DecoderFactory().decoder_for("cdr", Schema(id=1, name=name, encoding=encoding, data=text.encode()))
    got = decode(serialize_message(msg))
    for field in msg.get_fields_and_field_types():
        want, have = getattr(msg, field), getattr(got, field)
        if hasattr(want, "get_fields_and_field_types"):
            continue                                        # the header: its stamp below
        want, have = (list(want), list(have)) if not isinstance(want, (str, int, float, bool)) else ([want], [have])
        assert all((math.isnan(a) and math.isnan(b)) if isinstance(a, float) and math.isnan(a) else a == b
                   for a, b in zip(want, have)) and len(want) == len(have), (field, want, have)
    assert got.header.stamp.sec == msg.header.stamp.sec


def test_a_summary_crosses_dds_with_its_not_measured_values(ros):
    node = ros.node("summary_peer")
    got = []
    node.create_subscription(TrialSummary, "trial_summary_typed", got.append, 10)
    pub = node.create_publisher(TrialSummary, "trial_summary_typed", 10)
    wait_until(lambda: pub.get_subscription_count() > 0, 10.0, ros.spin, "the subscription")
    pub.publish(_summary())
    wait_until(lambda: got, 10.0, ros.spin, "the summary")
    m = got[0]
    assert m.index == 2 and m.law == "proposed" and m.w == 0.4 and list(m.tracking_error) == [1.5, -0.25]
    assert all(math.isnan(x) for x in m.mean_interaction_torque) and math.isnan(m.observer_error)


def test_the_start_service_and_the_trial_action_between_plain_rclpy_nodes(ros):
    server, client = ros.node("trial_server"), ros.node("trial_client")

    def start(req, resp):
        resp.accepted, resp.trial = req.period > 0.0, 1
        resp.message = "" if resp.accepted else "a trial needs a period > 0 s"
        return resp

    server.create_service(StartTrial, "start_trial", start)

    def execute(handle):
        fb = RunTrial.Feedback(state=TrialStatus.RUNNING, phase=0.25, elapsed=0.25)
        handle.publish_feedback(fb)
        if handle.is_cancel_requested:
            handle.canceled()
            return RunTrial.Result(aborted=True, message="cancelled")
        handle.succeed()
        return RunTrial.Result(summary=_summary(), message="done")

    ActionServer(server, RunTrial, "run_trial", execute, cancel_callback=lambda _: CancelResponse.ACCEPT)
    srv = client.create_client(StartTrial, "start_trial")
    wait_until(srv.service_is_ready, 10.0, ros.spin, "the service")
    fut = srv.call_async(StartTrial.Request(period=0.0))
    wait_until(fut.done, 10.0, ros.spin, "the service's answer")
    assert not fut.result().accepted and "period > 0" in fut.result().message
    act = ActionClient(client, RunTrial, "run_trial")
    wait_until(act.server_is_ready, 10.0, ros.spin, "the action server")
    feedback = []
    goal = act.send_goal_async(RunTrial.Goal(period=2.0), feedback_callback=lambda f: feedback.append(f.feedback))
    wait_until(goal.done, 10.0, ros.spin, "the goal's acceptance")
    assert goal.result().accepted
    res = goal.result().get_result_async()
    wait_until(res.done, 10.0, ros.spin, "the result")
    result = res.result().result
    assert result.summary.index == 2 and result.message == "done" and not result.aborted
    assert feedback and (feedback[0].state, feedback[0].phase, feedback[0].elapsed) == (TrialStatus.RUNNING, 0.25, 0.25)
