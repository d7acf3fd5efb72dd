"""The trial action (``aan_controller trial_action``, its executable, a process of its own as deployed) in
front of a real-time graph in-process, driven by a therapist's client written here with plain rclpy (an
``ActionClient`` on ``rehab_interfaces/action/RunTrial`` and the ``StartTrial``/``EndSession`` services,
nothing else of the project): a cancelled trial is aborted (the robot held, its index run again by the
next goal); two trials run with feedback and their results are the controller's own summaries; a trial
the trial manager refuses ends aborted, naming why; start_trial answers with the trial's index and t0,
or why not; the session ends by the service."""
from __future__ import annotations

import math
import os
import subprocess

import pytest
from action_msgs.msg import GoalStatus
from rclpy.action import ActionClient

from aan_core import params as P
from aan_core import scenario
from rehab_bringup import inprocess
from rehab_bringup.processes import executable
from rehab_interfaces.action import RunTrial
from rehab_interfaces.msg import TrialEvent, TrialStatus
from rehab_interfaces.srv import EndSession, StartTrial
from rehab_runtime import runner, settings, teardown, topics

from helpers import started, wait_gone, wait_until

#: how long a SIGTERM'd graph executable may take to exit, by its own bounds (s)
STOP_BOUND_S = (settings.BY_NAME["graph.linger"].default + teardown.TURN_LOCK_S + teardown.TURN_DEPART_S
                + teardown.TURN_DESTROY_S + runner.EXIT_S + 5.0 + 5.0)

pytestmark = [pytest.mark.system, pytest.mark.alone]      # conftest: never beside another test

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


def test_a_therapist_runs_trials_through_the_action_and_cancel_aborts_one(ros, tmp_path):
    sc = scenario.load("paper-3.1a", SC)
    nodes = inprocess.build_graph(sc, context=ros.context, extra=EXTRA)
    ctl = nodes[P.CONTROLLER]
    for n in nodes.values():
        ros.add(n)
    log = (tmp_path / "trial_action.log").open("w")
    server = subprocess.Popen([executable("aan_controller", "trial_action")], env=dict(os.environ),
                              stdout=log, stderr=subprocess.STDOUT)
    mine = {server.pid: started(server.pid)}
    try:
        _session(ros, sc, nodes, ctl)
    except BaseException:
        log.flush()
        print((tmp_path / "trial_action.log").read_text()[-3000:])
        raise
    finally:
        server.terminate()
        # the server's own bounds on a stop: its linger, the teardown turn (the domain's lock, departure,
        # destruction) and the exit watchdog (a hang there ends the process with its stack, exit 1); past
        # them it is named with its stack and killed
        wait_gone(mine, STOP_BOUND_S, "the trial action server after SIGTERM")
    log.flush()
    assert server.wait(timeout=1) == 0, (tmp_path / "trial_action.log").read_text()[-3000:]


def _session(ros, sc, nodes, ctl):
    ui = ros.node("therapist_ui")
    client = ActionClient(ui, RunTrial, "/run_trial")
    end = ui.create_client(EndSession, "/trial_action/end_session")
    command = "/" + topics.TRIAL_COMMAND
    # the server's command publisher matched to the controller's subscription (a command is volatile)
    wait_until(lambda: client.server_is_ready() and end.service_is_ready() and ctl.last_stamp is not None
               and any(sub.topic_name == command and sub.get_publisher_count() > 0 for sub in ctl.subscriptions),
               30.0, ros.spin, "the action server and the robot's states")

    # a cancelled trial: aborted by the trial manager, the robot held, no summary
    feedback: list = []
    handle = _goal(ros, client, 5.0, feedback)           # long: the cancel lands within it
    assert handle.accepted
    wait_until(lambda: feedback, 10.0, ros.spin, "feedback of the first goal")
    cancel = handle.cancel_goal_async()
    wait_until(cancel.done, 10.0, ros.spin, "the cancel's answer")
    res = _result(ros, handle)
    assert res.status == GoalStatus.STATUS_CANCELED and res.result.aborted, res
    assert "trial 1 aborted" in res.result.message and ctl.summaries == [] and not ctl.ctl.running
    assert ctl.protocol.aborted == 1

    # two trials, each with feedback, each result the controller's own summary of it
    for i, period in enumerate((0.6, 0.5)):          # several 10 Hz feedbacks each, on a busy machine too
        feedback = []
        handle = _goal(ros, client, period, feedback)
        assert handle.accepted
        res = _result(ros, handle)
        assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
        s, mine = res.result.summary, ctl.summaries[i]
        assert s.index == mine["index"] == i + 1 and s.period == period and s.law == sc.controller.law
        assert list(s.tracking_error) == mine["tracking_error"] and s.w == mine["w"] and s.cost == mine["cost"]
        running = [f for f in feedback if f.state == TrialStatus.RUNNING]
        # during the lead before t0 no phase, no elapsed time, no error yet (NaN): never the last trial's
        lead = [f for f in running if math.isnan(f.elapsed)]
        assert all(math.isnan(f.phase) and all(math.isnan(x) for x in f.error) for f in lead), lead
        timed = [f for f in running if not math.isnan(f.elapsed)]
        assert timed and all(0.0 <= f.elapsed <= period + 0.1 for f in timed), [f.elapsed for f in feedback]
        # in the order the trial manager said it (the server takes its status in order, never two at once)
        assert [f.elapsed for f in timed] == sorted(f.elapsed for f in timed), [f.elapsed for f in timed]
        assert all(0.0 <= f.phase <= period + 0.1 for f in timed if not math.isnan(f.phase))
        assert all(math.isfinite(x) for x in timed[-1].error) and all(math.isfinite(x) for x in timed[-1].stiffness)

    # a goal of a period no trial can have is rejected; one the trial manager refuses ends aborted, naming why
    assert not _goal(ros, client, -1.0, []).accepted
    handle = _goal(ros, client, 1e6, [])
    res = _result(ros, handle)
    assert res.status == GoalStatus.STATUS_ABORTED and "refused: a trial period must be" in res.result.message, res
    nothing = res.result.summary                     # not measured: NaN, never a 0 that reads as a result
    assert nothing.index == 0 and math.isnan(nothing.cost) and all(math.isnan(x) for x in nothing.tracking_error)

    # the service, asked by two clients at once: one trial starts, its index and t0 those of the START the
    # graph said; the other is told why not (busy, or the trial running), never "no answer"
    starts = []
    ui.create_subscription(TrialEvent, "/" + topics.TRIAL_EVENT,
                           lambda m: starts.append(m) if m.kind == TrialEvent.START else None, topics.GRAPH_QOS)
    other = ros.node("second_ui")
    clients = [ui.create_client(StartTrial, "/trial_action/start_trial"),
               other.create_client(StartTrial, "/trial_action/start_trial")]
    wait_until(lambda: all(c.service_is_ready() for c in clients), 10.0, ros.spin, "start_trial")
    futs = [c.call_async(StartTrial.Request(period=1.0)) for c in clients]
    wait_until(lambda: all(f.done() for f in futs), 15.0, ros.spin, "start_trial's answers")
    answers = [f.result() for f in futs]
    won = [r for r in answers if r.accepted]
    lost = [r for r in answers if not r.accepted]
    assert len(won) == 1 and len(lost) == 1, answers
    assert won[0].trial == 3 and won[0].message == "trial 3 started (T = 1 s)", won
    wait_until(lambda: any(m.trial == 3 for m in starts), 5.0, ros.spin, "trial 3's START")
    heard = next(m for m in starts if m.trial == 3)
    assert (won[0].t0.sec, won[0].t0.nanosec) == (heard.t0.sec, heard.t0.nanosec)
    assert lost[0].message in ("another request is being answered; ask again", "trial 3 is running"), lost
    wait_until(lambda: len(ctl.summaries) == 3, 10.0, ros.spin, "trial 3's end")

    fut = end.call_async(EndSession.Request(reason="the session's end"))
    assert runner.spin_until_done(ros.executor, list(nodes.values()), ros.context, deadline_s=20.0) == 0
    wait_until(fut.done, 5.0, ros.spin, "end_session's reply")
    assert fut.result().accepted and [s["index"] for s in ctl.summaries] == [1, 2, 3]
