"""``./rehab trial start|abort|status|end``: the running real-time session's trials, on demand.

    ./rehab trial start [--period T] [--robot NS] [--domain N]   one trial through the action run_trial:
                                                                 a progress line from its feedback, its summary
    ./rehab trial abort [--robot NS] [--domain N]                 the running trial aborted (the robot holds)
    ./rehab trial status [--robot NS] [--domain N]                the trial manager's state (trial_status)
    ./rehab trial end [--robot NS] [--domain N]                   the session's end

The session is the one running on this machine unless ``--domain`` names another (:mod:`rehab_cli.target`);
it serves the action when it runs real time with ``trial_manager.auto`` false (``./rehab session
--mode realtime --set trial_manager.auto=false``). Exit 0 when it was done, 1 when the graph refused
or aborted it (the reason printed), 2 when there is no session or no server to ask.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

from action_msgs.msg import GoalStatus
from rclpy.action import ActionClient
from rclpy.node import Node
from rehab_interfaces.action import RunTrial
from rehab_interfaces.msg import TrialCommand, TrialEvent, TrialStatus
from rehab_interfaces.srv import EndSession

from rehab_runtime import topics, typed

from .topic import ToolError, _spin_for, run_tool

#: s the tool waits for the session's server (discovery)
FIND_S = 10.0


def _name(ns: str, rel: str) -> str:
    return f"/{ns.strip('/')}/{rel}" if ns.strip("/") else f"/{rel}"


def _bar(f: RunTrial.Feedback, period: float, width: int = 30) -> str:
    done = 0.0 if not period > 0 or not math.isfinite(f.elapsed) else min(1.0, max(0.0, f.elapsed / period))
    e = ", ".join(f"{x:+.4f}" for x in f.error)
    return f"\r[{'#' * round(done * width):<{width}}] {f.elapsed:5.2f}/{period:g} s  q_e [{e}] rad"


def cmd_start(node: Node, ex, a) -> int:
    client = ActionClient(node, RunTrial, _name(a.robot, "run_trial"))
    if not _spin_for(ex, FIND_S, client.server_is_ready):
        raise ToolError(f"no trial action {_name(a.robot, 'run_trial')} within {FIND_S:g} s: the session serves it in "
                        f"real time with trial_manager.auto false")
    period = [a.period]
    status = node.create_subscription(TrialStatus, _name(a.robot, topics.TRIAL_STATUS),
                                      lambda m: period.__setitem__(0, period[0] or m.period), 10)
    sent = client.send_goal_async(RunTrial.Goal(period=a.period),
                                  feedback_callback=lambda f: print(_bar(f.feedback, period[0]), end="", flush=True))
    if not _spin_for(ex, FIND_S, sent.done):
        raise ToolError(f"the trial action did not answer the goal within {FIND_S:g} s")
    handle = sent.result()
    if not handle.accepted:
        print("the trial action rejected the goal (a goal is running, the session has ended, or the period is "
              "no trial's: its log says which)", file=sys.stderr)
        return 1
    got = handle.get_result_async()
    try:
        _spin_for(ex, math.inf, got.done)
    except KeyboardInterrupt:              # Ctrl-C: the trial is aborted, as a cancel
        cancel = handle.cancel_goal_async()
        _spin_for(ex, FIND_S, lambda: got.done() or cancel.done())
        _spin_for(ex, FIND_S, got.done)
    node.destroy_subscription(status)
    print()
    res = got.result() if got.done() else None
    if res is None:
        raise ToolError("no result from the trial action")
    if res.status != GoalStatus.STATUS_SUCCEEDED:
        print(f"not done: {res.result.message}", file=sys.stderr)
        return 1
    s = typed.summary_dict(res.result.summary)
    e = s["tracking_error"]
    print(f"trial {s['index']} ({res.result.summary.law}, T = {res.result.summary.period:g} s): "
          f"w = {s['w']}, q_e(T) = [{e[0]:.4f}, {e[1]:.4f}] rad, cost V = {s['cost']:.4g}"
          + (", VELOCITY FAULT" if s["velocity_fault"] else ""))
    return 0


def cmd_abort(node: Node, ex, a) -> int:
    """The ABORT command; done when the trial manager's ABORT (or REFUSED) names this command."""
    topic = _name(a.robot, topics.TRIAL_COMMAND)
    pub = node.create_publisher(TrialCommand, topic, topics.COMMAND_QOS)
    heard = []
    node.create_subscription(TrialEvent, _name(a.robot, topics.TRIAL_EVENT), heard.append, topics.GRAPH_QOS)
    if not _spin_for(ex, FIND_S, lambda: pub.get_subscription_count() > 0):
        raise ToolError(f"nobody subscribes to {topic} within {FIND_S:g} s: no real-time controller")
    msg = TrialCommand(command=TrialCommand.ABORT, client=f"{node.get_fully_qualified_name()} {time.monotonic_ns()}")
    said = typed.command_text(msg)
    pub.publish(msg)
    answer = lambda: next((e for e in heard if e.command == said), None)      # noqa: E731
    if not _spin_for(ex, FIND_S, lambda: answer() is not None):
        raise ToolError(f"no answer from the trial manager within {FIND_S:g} s")
    e = answer()
    if e.kind == TrialEvent.ABORT:
        print(f"trial {e.trial} aborted (the robot holds; the next start runs it again)")
        return 0
    print(f"not aborted: {e.reason}", file=sys.stderr)
    return 1


def cmd_status(node: Node, ex, a) -> int:
    got = []
    node.create_subscription(TrialStatus, _name(a.robot, topics.TRIAL_STATUS), got.append, 10)
    if not _spin_for(ex, FIND_S, lambda: got):
        raise ToolError(f"no trial_status within {FIND_S:g} s: no real-time controller")
    v = typed.status_dict(got[-1])
    e = v["tracking_error"]
    print(f"{v['state']}: trial {v['trial']} (T = {v['period_s']:g} s), {v['trials_done']} done"
          + (f", {v['elapsed_s']:.2f} s in, q_e [{e[0]:+.4f}, {e[1]:+.4f}] rad" if v["elapsed_s"] is not None and e else ""))
    return 0


def cmd_end(node: Node, ex, a) -> int:
    name = _name(a.robot, "trial_action/end_session")
    cli = node.create_client(EndSession, name)
    if not _spin_for(ex, FIND_S, cli.service_is_ready):
        raise ToolError(f"no service {name} within {FIND_S:g} s: the session serves it in real time with "
                        f"trial_manager.auto false")
    fut = cli.call_async(EndSession.Request(reason="./rehab trial end"))
    _spin_for(ex, FIND_S, fut.done)
    if not fut.done():
        raise ToolError(f"{name} did not answer within {FIND_S:g} s")
    print(fut.result().message)
    return 0 if fut.result().accepted else 1


def _period(text: str) -> float:
    v = float(text)
    if not (math.isfinite(v) and v >= 0.0):
        raise argparse.ArgumentTypeError(f"a trial's period is a number of seconds >= 0, got {text}")
    return v


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="rehab trial", description="the running real-time session's trials")
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: the running session's)")
    ap.add_argument("--robot", default="", help="the robot's namespace, with several robots")
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("start", help="run one trial (the action run_trial), its progress, its summary")
    s.add_argument("--period", type=_period, default=0.0, help="the trial's T, s (0: the session's)")
    sub.add_parser("abort", help="abort the running trial")
    sub.add_parser("status", help="the trial manager's state")
    sub.add_parser("end", help="end the session")
    return run_tool(ap.parse_args(argv), "rehab_trial",
                    {"start": cmd_start, "abort": cmd_abort, "status": cmd_status, "end": cmd_end}, interrupted=130)


if __name__ == "__main__":
    sys.exit(main())
