"""The live view's time: on sim time a message that comes before the first /clock is not given to viewers
(it would be logged at time 0: the race CI met), it is counted; the next ones are logged at the clock's time."""
from __future__ import annotations

import pytest
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from rehab_bag.live_view import LiveViewNode
from rehab_interfaces.msg import StiffnessStamped
from rehab_runtime import msgs, topics, typed

from helpers import wait_until

pytestmark = pytest.mark.ros

def test_with_sim_time_nothing_is_given_before_the_clock_has_a_time(ros):
    """The race CI met (a message logged at time 0): a view on sim time gives no message before the first
    /clock, counts it instead, and logs the next ones at the clock's time."""
    view = ros.add(LiveViewNode(context=ros.context, parameter_overrides=[
        Parameter("use_sim_time", value=True), Parameter("port", value=0), Parameter("max_rate", value=0.0)]))
    peer = ros.node("sim_peer")
    pub = peer.create_publisher(StiffnessStamped, "/stiffness", topics.qos_of(topics.STIFFNESS))
    clock = peer.create_publisher(Clock, "/clock", 10)
    wait_until(lambda: "/stiffness" in view._subs and pub.get_subscription_count() > 0, 10.0, ros.spin,
               "the view's subscription")
    pub.publish(typed.stiffness_msg((1.0, 0.0, 1.0), msgs.stamp_of(1)))
    wait_until(lambda: view.before_clock.get("/stiffness") == 1, 10.0, ros.spin, "the message before the clock")
    assert view.sent.get("/stiffness", 0) == 0
    stamp = Clock()
    stamp.clock.sec = 7
    clock.publish(stamp)
    wait_until(lambda: view.get_clock().now().nanoseconds == 7 * 10**9, 10.0, ros.spin, "the view's clock")
    pub.publish(typed.stiffness_msg((2.0, 0.0, 2.0), msgs.stamp_of(2)))
    wait_until(lambda: view.sent.get("/stiffness", 0) == 1, 10.0, ros.spin, "the message after the clock")
    assert view.before_clock["/stiffness"] == 1
