"""The trial action's server (``ros2 run aan_controller trial_action``, real time): ``run_trial``
(``rehab_interfaces/action/RunTrial``: goal the trial's T, feedback its phase, elapsed time, running
error and K(t), result its ``TrialSummary``; cancel aborts it and the robot holds), ``~/start_trial``
(``rehab_interfaces/srv/StartTrial``: a trial started, its index and t0, or why not) and
``~/end_session`` (``rehab_interfaces/srv/EndSession``), carried out by the controller's trial manager
over ``trial_manager/command`` (``TrialCommand``) and heard back on ``trial_event``, ``trial_status``,
``trial_summary`` and ``stiffness``.

A process of its own, not the controller's: a service's or an action's first answer to a new client
holds its process while the RMW matches it (tens of ms here, docs/realtime.md), which must not be the
control loop's. One goal at a time; a goal the trial manager refuses ends aborted with its reason.
``~/start_trial`` waits for the trial manager's answer in its callback: the node runs on a
multi-threaded executor, its callbacks reentrant, so that the answer can arrive meanwhile.
"""
from __future__ import annotations

import math
import threading

import rclpy
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.task import Future
from rehab_interfaces.action import RunTrial
from rehab_interfaces.msg import StiffnessStamped, TrialCommand, TrialEvent, TrialStatus, TrialSummary
from rehab_interfaces.srv import EndSession, StartTrial

from rehab_runtime import topics

from .trial_manager import command_text

#: s a goal waits beyond its trial's period for the summary before it ends aborted, naming the wait
RESULT_GRACE_S = 30.0
#: s ~/start_trial waits for the trial manager's answer on trial_event
ANSWER_S = 5.0
#: s between the server's checks of a running goal (its feedback follows trial_status, at 10 Hz)
POLL_S = 0.05


class TrialActionServer(Node):
    """``run_trial`` and ``~/end_session`` in front of the real-time trial manager (see the module)."""

    def __init__(self, **kwargs):
        super().__init__("trial_action", **kwargs)
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.pub = self.create_publisher(TrialCommand, topics.TRIAL_COMMAND, topics.COMMAND_QOS)
        self.events: list = []                 # every TrialEvent heard, in order
        self.summaries: dict = {}              # trial index → TrialSummary
        self.status: TrialStatus | None = None
        self.K = (math.nan,) * 4
        group = ReentrantCallbackGroup()
        self._heard = threading.Condition()
        self.create_subscription(TrialEvent, topics.TRIAL_EVENT, self._on_event, topics.GRAPH_QOS, callback_group=group)
        self.create_subscription(TrialSummary, topics.TRIAL_SUMMARY,
                                 lambda m: (self.summaries.__setitem__(m.index, m), self._wake()), topics.GRAPH_QOS)
        self.create_subscription(TrialStatus, topics.TRIAL_STATUS, self._on_status, 10)
        self.create_subscription(StiffnessStamped, topics.STIFFNESS, lambda m: setattr(self, "K", tuple(m.k)), 10)
        self.active = None                     # the goal handle running, if any
        self._waiters: list[Future] = []
        self.create_timer(POLL_S, self._wake, clock=self.steady)
        self._server = ActionServer(self, RunTrial, "run_trial", execute_callback=self._execute,
                                    goal_callback=self._on_goal, cancel_callback=lambda _: CancelResponse.ACCEPT)
        self.create_service(EndSession, "~/end_session", self._on_end)
        self.create_service(StartTrial, "~/start_trial", self._on_start, callback_group=group)

    # -- what the graph says ---------------------------------------------------------------------
    def _on_event(self, m: TrialEvent) -> None:
        with self._heard:
            self.events.append(m)
            self._heard.notify_all()
        self._wake()

    def _on_status(self, m: TrialStatus) -> None:
        self.status = m
        if self.active is not None and m.state == TrialStatus.RUNNING:
            self.active.publish_feedback(RunTrial.Feedback(phase=m.state, elapsed=m.elapsed, error=m.error,
                                                           stiffness=self.K))

    def _wake(self) -> None:
        waiters, self._waiters = self._waiters, []
        for f in waiters:
            if not f.done():
                f.set_result(None)

    async def _next(self) -> None:
        f = Future()
        self._waiters.append(f)
        await f

    def _send(self, command: int, period: float = 0.0) -> TrialCommand:
        m = TrialCommand(command=command, period=float(period), client=self.get_fully_qualified_name())
        m.header.stamp = self.get_clock().now().to_msg()
        self.pub.publish(m)
        return m

    # -- the action ------------------------------------------------------------------------------
    def _on_goal(self, goal: RunTrial.Goal) -> GoalResponse:
        if self.active is not None:
            self.get_logger().warning("run_trial: a goal is running; this one is rejected")
            return GoalResponse.REJECT
        if not (math.isfinite(goal.period) and goal.period >= 0.0):
            self.get_logger().warning(f"run_trial: a period of {goal.period} s is no trial's")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    async def _execute(self, handle) -> RunTrial.Result:
        self.active = handle
        try:
            return await self._run(handle)
        finally:
            self.active = None

    async def _run(self, handle) -> RunTrial.Result:
        seen = len(self.events)
        said = command_text(self._send(TrialCommand.START, handle.request.period))
        index, cancelled = None, False
        deadline = self.steady.now().nanoseconds + round(ANSWER_S * 1e9)      # until the start is heard
        while True:
            for e in self.events[seen:]:
                if index is None and e.kind == TrialEvent.REFUSED and e.command == said:
                    return self._end(handle, aborted=True, message=f"refused: {e.reason}")
                if index is None and e.kind == TrialEvent.START:
                    index = e.trial
                    deadline = self.steady.now().nanoseconds + round((e.period + RESULT_GRACE_S) * 1e9)
                elif index is not None and e.trial == index and e.kind == TrialEvent.ABORT:
                    return self._end(handle, aborted=True, cancelled=cancelled,
                                     message=f"trial {index} aborted" + (f": {e.reason}" if e.reason else ""))
                elif e.kind == TrialEvent.SESSION_END:
                    return self._end(handle, aborted=True, message="the session ended")
            seen = len(self.events)
            if index is not None and index in self.summaries:
                result = self._end(handle, message=f"trial {index} done")
                result.summary = self.summaries[index]
                return result
            if handle.is_cancel_requested and not cancelled:
                cancelled = True
                self._send(TrialCommand.ABORT)       # the trial manager aborts it; its event ends the goal
            if self.steady.now().nanoseconds > deadline:
                return self._end(handle, aborted=True, message=(
                    f"no answer from the trial manager within {ANSWER_S:g} s" if index is None else
                    f"no summary of trial {index} within {RESULT_GRACE_S:g} s of its period"))
            await self._next()

    def _end(self, handle, aborted: bool = False, cancelled: bool = False, message: str = "") -> RunTrial.Result:
        (handle.canceled if cancelled else handle.abort if aborted else handle.succeed)()
        self.get_logger().info(f"run_trial: {message}")
        return RunTrial.Result(aborted=aborted, message=message)

    def _on_start(self, request: StartTrial.Request, response: StartTrial.Response) -> StartTrial.Response:
        """``~/start_trial``: the START command sent; answered once the trial manager said START (its
        index, t0) or REFUSED (why), or after :data:`ANSWER_S` without either."""
        if self.active is not None:
            response.accepted, response.message = False, "a trial runs through run_trial"
            return response
        with self._heard:
            seen = len(self.events)
        said = command_text(self._send(TrialCommand.START, request.period))
        answer = None

        def answered() -> bool:
            nonlocal answer, seen
            for e in self.events[seen:]:
                if e.kind == TrialEvent.START or (e.kind == TrialEvent.REFUSED and e.command == said):
                    answer = e
                    return True
            seen = len(self.events)
            return False

        with self._heard:
            self._heard.wait_for(answered, timeout=ANSWER_S)
        if answer is None:
            response.accepted, response.message = False, f"no answer from the trial manager within {ANSWER_S:g} s"
        elif answer.kind == TrialEvent.START:
            response.accepted, response.trial, response.t0 = True, answer.trial, answer.t0
            response.message = f"trial {answer.trial} started (T = {answer.period:g} s)"
        else:
            response.accepted, response.message = False, answer.reason
        return response

    def _on_end(self, request: EndSession.Request, response: EndSession.Response) -> EndSession.Response:
        """``~/end_session``: the END command sent (the trial manager's ``session_end`` says it took it)."""
        self._send(TrialCommand.END)
        response.accepted, response.message = True, "end of the session asked" + (
            f" ({request.reason})" if request.reason else "")
        return response


def main(args=None):
    rclpy.init(args=args)
    node = None
    try:
        node = TrialActionServer()
        rclpy.spin(node, executor=MultiThreadedExecutor(num_threads=2))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
