"""The trial manager of the real-time controller (:class:`TrialManager`, a part of
:class:`realtime_controller.RealtimeController`): trials started, aborted and the session ended by
the services ``~/start_trial``, ``~/abort_trial`` and ``~/end_session`` (``std_srvs/Trigger``) or
``trial_manager/command`` (``rehab_interfaces/TrialCommand``; the action ``run_trial`` is served by
:mod:`trial_action`, a process of its own, through it); with ``trial_manager.auto`` the scenario's trials back to back; feedback on
``trial_status`` and every boundary on ``trial_event``."""
from __future__ import annotations

from rehab_interfaces.msg import TrialCommand

from aan_core.trials import ENDED
from rehab_runtime import topics, typed

#: period of the trial manager's feedback on trial_status (s, steady clock)
STATUS_PERIOD_S = 0.1


class TrialManager:
    """The trial manager's part of :class:`realtime_controller.RealtimeController`: commands, the clock
    and the safety state translated into calls of the core's :class:`aan_core.trials.TrialProtocol`
    (``protocol``, made at configure with ``ctl``, ``stop``, ``ending_at``, ...), which decides."""

    @property
    def period(self) -> float:
        """T of the next trial (s): ``trial_manager.period``, or ``trial_period`` if that is 0."""
        T = self.get_parameter("trial_manager.period").value
        return T if T > 0.0 else self.scenario.trial_period

    def event(self, kind: str, **fields) -> None:
        """One ``TrialEvent`` of ``kind`` now (node clock); ``fields``: :func:`rehab_runtime.typed.event_msg`'s."""
        self.pub_event.publish(typed.event_msg(kind, self.get_clock().now().nanoseconds, **fields))

    def start_trial(self, period: float | None = None, command: str = "") -> str:
        """Start the next trial now (node clock), of ``period`` s (default :attr:`period`); returns what
        happened, raises ValueError why not (:meth:`aan_core.trials.TrialProtocol.refusal` decides, before
        anything changes). ``command``: the command that asked, in words, said back on its start."""
        if self.done:
            raise ValueError("the session has ended")
        T = self.period if period is None else period
        if why := self.protocol.refusal(T, fault=self.fault_text() if self.ctl.fault else None,
                                        stop=self.stop.reason if self.stop.engaged else None):
            raise ValueError(why)
        changed = self.apply_pending()
        self.ctl.start(T)
        self.last_error = self.last_K = None
        # the trial's phase 0 lies a little ahead, so the robot can be at its start pose exactly then
        t0 = self.protocol.start(self.get_clock().now().nanoseconds, T)
        index = self.protocol.index
        self.event("start", trial=index, period=T, t0_ns=t0, changed=changed, command=command)
        self.progressed()
        return f"trial {index} started (T = {T:g} s)"

    def abort_trial(self, command: str = "") -> str:
        index = self._dropped(self.protocol.abort(self.steady.now().nanoseconds), None, command)
        self.collect_if_due()          # served between two states: no command waits on the collector
        return f"trial {index} aborted; the next start runs it again"

    def end_trial_early(self, reason: str | None = None) -> int:
        """The one way a running trial ends before its period (``abort_trial``, a protective stop):
        counted, said on ``trial_event`` (with the stop's reason), its rest begun; the collector is due
        (:meth:`collect_if_due`: after the next command, not before it). Returns its index (1-based)."""
        return self._dropped(self.protocol.abort(self.steady.now().nanoseconds), reason)

    def _dropped(self, index: int, reason: str | None, command: str = "") -> int:
        self.ctl.abort()
        self.last_error = self.last_K = None
        self.event("abort", trial=index, reason=reason or "", command=command)
        self._collect_due = True
        return index

    def collect_if_due(self) -> None:
        """Real time's collector (``collect_garbage``) once a trial has ended early."""
        if self._collect_due:
            self._collect_due = False
            self.collect_garbage()

    def end_session(self, command: str = "") -> str:
        """End the session: ``session_end`` on trial_event, then go on holding the robot (answering its
        states) until it stops publishing or :data:`realtime_controller.ENDING_S` has passed, and only then finish: a
        robot that took a little longer to hear the end never meets a silent controller."""
        if self.done:
            raise ValueError("the session has ended already")
        dropped = self.protocol.end()
        said = ""
        if dropped is not None:
            self._dropped(dropped, "the session's end")
            self.collect_if_due()
            said = f"trial {dropped} aborted; "
        if self.last_state is not None:
            self.end_pose = self.stop.pose if self.stop.engaged else self.last_state[0]
            self._send_end_hold(self.last_stamp, *self.last_state)
        self.event("session_end", counters=self.counters(), command=command)
        self.ending_at = self.steady.now().nanoseconds
        self.publish_status("ended")
        return said + f"session ended after {len(self.summaries)} trial(s)"

    def fault_text(self) -> str:
        ns, v = self.fault_at or (None, float("nan"))
        return (f"velocity fault latched: |dq| = {v:.3g} rad/s > limits.velocity = {self.scenario.controller.velocity_limit:g} "
                f"rad/s (state stamped {ns} ns); the controller commands the protective stop and "
                f"starts no trial until it is restarted")

    def _do(self, action, *args) -> tuple[bool, str]:
        try:
            if not self.active:           # the services are served in every state: the lifecycle says no
                raise ValueError("the controller is not active (lifecycle): activate it first")
            ok, text = True, action(*args)
        except ValueError as e:
            ok, text = False, str(e)
        self.get_logger().info(f"trial manager: {text}")
        return ok, text

    def _service(self, action):
        def serve(request, response):
            response.success, response.message = self._do(action)
            return response
        return serve

    def on_command(self, msg: TrialCommand) -> None:
        """``trial_manager/command``: START (of ``period`` s, 0: :attr:`period`), ABORT or END; what
        cannot be done is refused on ``trial_event`` (REFUSED, the command in words and why) and counted."""
        said = typed.command_text(msg)
        if msg.command == TrialCommand.START:
            ok, text = self._do(self.start_trial, msg.period if msg.period != 0.0 else None, said)
        elif msg.command in (TrialCommand.ABORT, TrialCommand.END):
            ok, text = self._do(self.abort_trial if msg.command == TrialCommand.ABORT else self.end_session, said)
        else:
            ok, text = False, f"unknown trial manager command {msg.command} (START 0, ABORT 1, END 2)"
            self.get_logger().warning(text)
        if not ok:
            self.reject(topics.TRIAL_COMMAND, text)
            if not self.done:
                self.event("refused", command=said, reason=text)

    def _auto_step(self) -> None:
        """``trial_manager.auto``: the scenario's trials back to back (``trial_manager.rest`` apart),
        once the robot's states flow; then the end of the session (:meth:`TrialProtocol.next_auto`)."""
        if self.done or self.error or self.last_stamp is None:
            return
        # unattended: no one to reset a stop or a fault, the session fails naming it
        step = self.protocol.next_auto(self.steady.now().nanoseconds,
                                       fault=self.fault_text() if self.ctl.fault else None,
                                       stop=self.stop.reason if self.stop.engaged else None)
        if step is None:
            return
        if step.action == "fail":
            self.fail(step.reason)
        elif step.action == "end":
            self.end_session()
        else:
            self.start_trial()

    def publish_status(self, state: str | None = None) -> None:
        """The trial manager's feedback: state, trial, phase and elapsed time, the running error."""
        if self.done:
            return
        p = self.protocol
        running = p.running
        # during the lead before t0 the trial runs but has no phase yet: phase and elapsed unknown (NaN)
        phase = p.phase(self.last_stamp) if self.last_stamp is not None else None
        if p.state == ENDED:
            state = "ended"
        now = self.get_clock().now().nanoseconds
        self.pub_status.publish(typed.status_msg(
            state or ("running" if running else "idle"), now, trial=p.index,
            trials_done=p.done, phase=phase, period=p.period if running else self.period,
            elapsed=(now - p.t0_ns) / 1e9 if running and now >= p.t0_ns else None,
            error=self.last_error if running and self.last_error else None, commands=self.commands,
            stiffness=self.last_K if running else None))
