"""The trial action (``aan_controller trial_action``) in front of a real-time graph in-process, driven by a
therapist's client written here with plain rclpy (an ``ActionClient`` on ``rehab_interfaces/action/RunTrial``
and the ``EndSession`` service, nothing else of the project): two trials run with feedback and their
results are the controller's own summaries; a cancelled trial is aborted (the robot held, its index run
again by the next goal); a trial the trial manager refuses ends aborted, naming why; the session ends
by the service."""
from __future__ import annotations

import math

import pytest
from action_msgs.msg import GoalStatus
from rclpy.action import ActionClient

from aan_controller.trial_action import TrialActionServer
from aan_core import params as P
from aan_core import scenario
from rehab_bringup import inprocess
from rehab_interfaces.action import RunTrial
from rehab_interfaces.srv import EndSession
from rehab_runtime import runner

from helpers import wait_until

pytestmark = pytest.mark.ros

SC = {"dt": 0.002, "trial_period": 0.3, "trials": 2, "metrics.sample_period": 0.01}
EXTRA = {"graph.mode": "realtime", "trial_manager.auto": False, "graph.linger": 0.5,
         "watchdog.command_timeout": 1.0, "watchdog.state_timeout": 1.0}


def _goal(ros, client, period: float, feedback: list):
    sent = client.send_goal_async(RunTrial.Goal(period=period), feedback_callback=lambda f: feedback.append(f.feedback))
    wait_until(sent.done, 10.0, ros.spin, "the goal's acceptance")
    return sent.result()


def _result(ros, handle, timeout: float = 20.0):
    fut = handle.get_result_async()
    wait_until(fut.done, timeout, ros.spin, "the goal's result")
    return fut.result()


def test_a_therapist_runs_trials_through_the_action_and_cancel_aborts_one(ros):
    sc = scenario.load("paper-3.1a", SC)
    nodes = inprocess.build_graph(sc, context=ros.context, extra=EXTRA)
    ctl = nodes[P.CONTROLLER]
    for n in nodes.values():
        ros.add(n)
    server = ros.add(TrialActionServer(context=ros.context))
    ui = ros.node("therapist_ui")
    client = ActionClient(ui, RunTrial, "/run_trial")
    end = ui.create_client(EndSession, "/trial_action/end_session")
    wait_until(lambda: client.server_is_ready() and end.service_is_ready() and ctl.last_stamp is not None
               and server.pub.get_subscription_count() > 0, 20.0, ros.spin, "the action server and the robot's states")

    # a cancelled trial: aborted by the trial manager, the robot held, no summary
    feedback: list = []
    handle = _goal(ros, client, 0.3, feedback)
    assert handle.accepted
    wait_until(lambda: feedback, 10.0, ros.spin, "feedback of the first goal")
    cancel = handle.cancel_goal_async()
    wait_until(cancel.done, 10.0, ros.spin, "the cancel's answer")
    res = _result(ros, handle)
    assert res.status == GoalStatus.STATUS_CANCELED and res.result.aborted, res
    assert "trial 1 aborted" in res.result.message and ctl.summaries == [] and not ctl.ctl.running
    assert ctl.protocol.aborted == 1

    # two trials, each with feedback, each result the controller's own summary of it
    for i, period in enumerate((0.3, 0.25)):
        feedback = []
        handle = _goal(ros, client, period, feedback)
        assert handle.accepted
        res = _result(ros, handle)
        assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
        s, mine = res.result.summary, ctl.summaries[i]
        assert s.index == mine["index"] == i + 1 and s.period == period and s.law == sc.controller.law
        assert list(s.tracking_error) == mine["tracking_error"] and s.w == mine["w"] and s.cost == mine["cost"]
        running = [f for f in feedback if f.phase == 1]            # TrialStatus.RUNNING
        assert running and all(0.0 <= f.elapsed <= period + 0.1 for f in running), [f.elapsed for f in feedback]
        assert all(math.isfinite(x) for f in running for x in f.error)
        assert all(math.isfinite(x) for x in running[-1].stiffness)

    # a goal of a period no trial can have is rejected; one the trial manager refuses ends aborted, naming why
    assert not _goal(ros, client, -1.0, []).accepted
    handle = _goal(ros, client, 1e6, [])
    res = _result(ros, handle)
    assert res.status == GoalStatus.STATUS_ABORTED and "refused: a trial period must be" in res.result.message, res

    fut = end.call_async(EndSession.Request(reason="the session's end"))
    assert runner.spin_until_done(ros.executor, list(nodes.values()), ros.context, deadline_s=20.0) == 0
    wait_until(fut.done, 5.0, ros.spin, "end_session's reply")
    assert fut.result().accepted and [s["index"] for s in ctl.summaries] == [1, 2]
