"""The trial action's server (``ros2 run aan_controller trial_action``, real time): ``run_trial``
(``rehab_interfaces/action/RunTrial``: goal the trial's T, feedback its state, phase, elapsed time,
running error and K(t), result its ``TrialSummary``; cancel aborts it and the robot holds),
``~/start_trial`` (``rehab_interfaces/srv/StartTrial``: a trial started, its index and t0, or why not)
and ``~/end_session`` (``rehab_interfaces/srv/EndSession``), carried out by the controller's trial
manager over ``trial_manager/command`` (``TrialCommand``) and heard back on ``trial_event``,
``trial_status`` (10 Hz, the latest K with it: the server takes nothing at the control rate) and
``trial_summary``.

A process of its own, not the controller's: a service's or an action's first answer to a new client
holds its process while the RMW matches it (tens of ms here, docs/realtime.md), which must not be the
control loop's. Every command it sends names itself and a number of its own (``client``), which the
trial manager says back on the event it caused: an answer is never taken for another's. One goal at
a time, one service answer at a time (a second is told so at once); a command nobody listens to is
not sent; a goal whose start is not heard, or whose summary does not come, ends aborted and its trial
is aborted too (a late start runs no trial nobody owns).

The services and a running goal wait for their answer in their callback, on a condition the
subscriptions notify (a thread each of a multi-threaded executor, reentrant); the subscriptions are
one mutually exclusive group, so what the graph says is taken in the order it came. A goal is not a
coroutine: rclpy's executor resumes an awaiting coroutine on every turn, which kept a core busy and
delayed the feedback (docs/measurements.md).
"""
from __future__ import annotations

import faulthandler
import math
import signal
import threading

import rclpy
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rehab_interfaces.action import RunTrial
from rehab_interfaces.msg import TrialCommand, TrialEvent, TrialStatus, TrialSummary
from rehab_interfaces.srv import EndSession, StartTrial

from rehab_runtime import runner, topics, typed
from rehab_runtime.rclpy_compat import RCLError

#: s a goal waits beyond its trial's period for the summary before it ends aborted, naming the wait
RESULT_GRACE_S = 30.0
#: s a command waits for the trial manager's answer on trial_event
ANSWER_S = 5.0
#: s between a running goal's checks of its cancel and its deadline (each event wakes it too; its
#: feedback follows trial_status, at 10 Hz)
POLL_S = 0.05
#: the executor's threads: a running goal and a service answer each wait in one, the subscriptions need another
THREADS = 4


class TrialActionServer(Node):
    """``run_trial``, ``~/start_trial`` and ``~/end_session`` in front of the real-time trial manager."""

    def __init__(self, **kwargs):
        super().__init__("trial_action", **kwargs)
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.pub = self.create_publisher(TrialCommand, topics.TRIAL_COMMAND, topics.COMMAND_QOS)
        self._heard = threading.Condition()    # guards events and summaries; notified on each
        self.events: list = []                 # (TrialEvent, len(summaries) when it came), in order
        self.summaries: list = []              # TrialSummary, in order of arrival
        self._sent = 0                         # commands sent: each names its number
        self._asking = threading.Lock()        # one service answer at a time
        self.status: TrialStatus | None = None
        heard, waits = MutuallyExclusiveCallbackGroup(), ReentrantCallbackGroup()
        self.create_subscription(TrialEvent, topics.TRIAL_EVENT, self._on_event, topics.GRAPH_QOS, callback_group=heard)
        self.create_subscription(TrialSummary, topics.TRIAL_SUMMARY, self._on_summary, topics.GRAPH_QOS,
                                 callback_group=heard)
        self.create_subscription(TrialStatus, topics.TRIAL_STATUS, self._on_status, 10, callback_group=heard)
        self.active = None                     # the goal handle running, if any
        self._goal = threading.Lock()          # guards `reserved`: a goal accepted and not yet ended
        self.reserved = False
        self.closing = threading.Event()       # set once the process stops: a running goal ends at once
        self._server = ActionServer(self, RunTrial, "run_trial", execute_callback=self._execute,
                                    goal_callback=self._on_goal, cancel_callback=lambda _: CancelResponse.ACCEPT,
                                    callback_group=waits)
        self.create_service(EndSession, "~/end_session", self._on_end, callback_group=waits)
        self.create_service(StartTrial, "~/start_trial", self._on_start, callback_group=waits)

    # -- what the graph says ---------------------------------------------------------------------
    def _on_event(self, m: TrialEvent) -> None:
        with self._heard:
            self.events.append((m, len(self.summaries)))
            self._heard.notify_all()

    def _on_summary(self, m: TrialSummary) -> None:
        with self._heard:
            self.summaries.append(m)
            self._heard.notify_all()

    def _on_status(self, m: TrialStatus) -> None:
        self.status = m
        handle = self.active                   # once: the goal's own thread clears it when it ends
        if handle is not None and m.state == TrialStatus.RUNNING:
            handle.publish_feedback(RunTrial.Feedback(state=m.state, phase=m.phase, elapsed=m.elapsed,
                                                      error=m.error, stiffness=m.stiffness))

    def ended(self) -> bool:
        with self._heard:
            return any(e.kind == TrialEvent.SESSION_END for e, _ in self.events)

    def _send(self, command: int, period: float = 0.0) -> str:
        """Send a command, named by this node and its number; returns it in words (what the trial
        manager says back on the event it causes)."""
        self._sent += 1
        m = TrialCommand(command=command, period=float(period), client=f"{self.get_fully_qualified_name()} {self._sent}")
        m.header.stamp = self.get_clock().now().to_msg()
        self.pub.publish(m)
        return typed.command_text(m)

    def _answer(self, seen: int, said: str, kinds) -> TrialEvent | None:
        """The first event since ``seen`` that answers command ``said`` (its kind in ``kinds``)."""
        return next((e for e, _ in self.events[seen:] if e.command == said and e.kind in kinds), None)

    # -- the services ----------------------------------------------------------------------------
    def _ask(self, command: int, period: float, kinds) -> tuple[TrialEvent | None, str]:
        """Send ``command`` and wait (in this callback) for its answer; ``(event, "")`` or ``(None, why)``."""
        if not self._asking.acquire(blocking=False):
            return None, "another request is being answered; ask again"
        try:
            if self.pub.get_subscription_count() == 0:
                return None, f"no trial manager listens on {self.pub.topic_name}"
            with self._heard:
                seen = len(self.events)
            said = self._send(command, period)
            with self._heard:
                self._heard.wait_for(lambda: self._answer(seen, said, kinds) is not None, timeout=ANSWER_S)
                e = self._answer(seen, said, kinds)
            return (e, "") if e is not None else (None, f"no answer from the trial manager within {ANSWER_S:g} s")
        finally:
            self._asking.release()

    def _on_start(self, request: StartTrial.Request, response: StartTrial.Response) -> StartTrial.Response:
        """``~/start_trial``: answered once the trial manager said START (its index, t0) or REFUSED (why)."""
        if self.reserved:
            response.accepted, response.message = False, "a trial runs through run_trial"
            return response
        e, why = self._ask(TrialCommand.START, request.period, (TrialEvent.START, TrialEvent.REFUSED))
        if e is not None and e.kind == TrialEvent.START:
            response.accepted, response.trial, response.t0 = True, e.trial, e.t0
            response.message = f"trial {e.trial} started (T = {e.period:g} s)"
        else:
            response.accepted, response.message = False, e.reason if e is not None else why
        return response

    def _on_end(self, request: EndSession.Request, response: EndSession.Response) -> EndSession.Response:
        """``~/end_session``: answered once the trial manager said SESSION_END (or why not)."""
        e, why = self._ask(TrialCommand.END, 0.0, (TrialEvent.SESSION_END, TrialEvent.REFUSED))
        response.accepted = e is not None and e.kind == TrialEvent.SESSION_END
        response.message = ("the session ended" + (f" ({request.reason})" if request.reason else "")
                            if response.accepted else (e.reason if e is not None else why))
        return response

    # -- the action ------------------------------------------------------------------------------
    def _on_goal(self, goal: RunTrial.Goal) -> GoalResponse:
        """One goal at a time: accepted only if none is (its slot taken here, at once: the goal runs a turn
        later, and two goals accepted in between would both start a trial)."""
        with self._goal:
            why = ("a goal is running" if self.reserved else
                   f"a period of {goal.period} s is no trial's" if not (math.isfinite(goal.period) and goal.period >= 0.0)
                   else "the session has ended" if self.ended() else None)
            if why is None:
                self.reserved = True
        if why:
            self.get_logger().warning(f"run_trial: goal rejected: {why}")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _execute(self, handle) -> RunTrial.Result:
        self.active = handle
        try:
            return self._run(handle)
        finally:
            self.active = None
            with self._goal:
                self.reserved = False

    def close(self) -> None:
        """The process stops: a goal waiting in its thread ends now (the executor's threads are joined at exit)."""
        self.closing.set()
        with self._heard:
            self._heard.notify_all()

    def _run(self, handle) -> RunTrial.Result:
        if self.pub.get_subscription_count() == 0:
            return self._end(handle, aborted=True, message=f"no trial manager listens on {self.pub.topic_name}")
        with self._heard:
            seen = len(self.events)
        said = self._send(TrialCommand.START, handle.request.period)
        index = after = cancel = None
        heard = 0
        deadline = self.steady.now().nanoseconds + round(ANSWER_S * 1e9)      # until the start is heard
        while not self.closing.is_set():
            with self._heard:
                if len(self.events) == seen and len(self.summaries) == heard:
                    self._heard.wait(timeout=POLL_S)     # woken by what the graph says, else to check cancel and deadline
                heard = len(self.summaries)
                new, seen = self.events[seen:], len(self.events)
                found = next((s for s in self.summaries[after:] if s.index == index), None) if index else None
            for e, summaries_then in new:
                if index is None and e.command == said and e.kind == TrialEvent.REFUSED:
                    return self._end(handle, aborted=True, message=f"refused: {e.reason}")
                if index is None and e.command == said and e.kind == TrialEvent.START:
                    index, after = e.trial, summaries_then
                    deadline = self.steady.now().nanoseconds + round((e.period + RESULT_GRACE_S) * 1e9)
                elif index is not None and e.trial == index and e.kind == TrialEvent.ABORT:
                    return self._end(handle, aborted=True, cancelled=cancel is not None and e.command == cancel,
                                     message=f"trial {index} aborted" + (f": {e.reason}" if e.reason else ""))
                elif e.kind == TrialEvent.SESSION_END:
                    return self._end(handle, aborted=True, message="the session ended")
            if found is not None:
                result = self._end(handle, message=f"trial {index} done")
                result.summary = found
                return result
            if handle.is_cancel_requested and cancel is None:
                cancel = self._send(TrialCommand.ABORT)     # the trial manager aborts it; its event ends the goal
            if self.steady.now().nanoseconds > deadline:
                self._send(TrialCommand.ABORT)             # a late start, or a trial that never ends: not left running
                return self._end(handle, aborted=True, message=(
                    f"no answer from the trial manager within {ANSWER_S:g} s" if index is None else
                    f"no summary of trial {index} within {RESULT_GRACE_S:g} s of its period"))
        # the process stops: the handle's context is going, the goal ends aborted with nothing sent
        return self._result(True, "the server stopped")

    def _end(self, handle, aborted: bool = False, cancelled: bool = False, message: str = "") -> RunTrial.Result:
        (handle.canceled if cancelled else handle.abort if aborted else handle.succeed)()
        self.get_logger().info(f"run_trial: {message}")
        return self._result(aborted, message)

    @staticmethod
    def _result(aborted: bool, message: str) -> RunTrial.Result:
        """A goal's result before its summary is known: every field of the summary NaN, never 0."""
        return RunTrial.Result(summary=typed.unmeasured_summary(), aborted=aborted, message=message)


def main(args=None):
    faulthandler.register(signal.SIGUSR1, all_threads=True)     # a session asks a silent process where it is
    runner.die_with_parent()                                   # no process outlives its session
    rclpy.init(args=args)
    node = None
    try:
        node = TrialActionServer()
        rclpy.spin(node, executor=MultiThreadedExecutor(num_threads=THREADS))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError as e:
        if rclpy.ok() or "context is not valid" not in str(e):
            raise
        # SIGINT/SIGTERM shut the context down while the executor built its next wait set: a stop
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
