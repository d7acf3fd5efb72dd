"""The controller node in real time (``graph.mode: realtime``): the deployment mode, for a robot that is
not ours as much as for our plant.

- Inputs as drivers send them: ``joint_states`` (volatile, ``inputs.reliability``, any joints in any
  order, stamps on the node clock: wall or sim time), the observer's estimate, and a measured
  interaction torque from the sensor the robot has (``interaction_factor.measured_source``). Each
  input only if the law and ``w_i`` use it. A state older than ``watchdog.max_age`` or ahead of the
  clock by more than ``watchdog.max_lead`` is rejected and counted, as is one not newer than the last.
- Time by the clock: a trial's phase is the state's stamp minus the trial's start ``t0`` (the node
  clock when it was started, plus ``trial_manager.lead``: ``trial_event`` start carries ``t0_ns``, so a
  robot can be at its start pose exactly then); states before ``t0`` get the hold. The core's
  :class:`aan_core.controller.ClockedAANController` does the rest.
- Trials by events, the trial manager (:class:`trial_manager.TrialManager`): the services
  ``~/start_trial``, ``~/abort_trial`` and ``~/end_session`` (``std_srvs/Trigger``, served by the node's
  executor, between two states of the control loop; a trial's duration is
  ``trial_manager.period``, settable between trials), feedback on ``trial_status`` (10 Hz) and every
  boundary on ``trial_event``. With
  ``trial_manager.auto`` the node runs the scenario's trials itself and then ends the session;
  otherwise it never stops by itself.
- Commands as robots take them (``command.shape``): JointState effort on ``torque_command``, stamped
  with the state's stamp, or ``std_msgs/Float64MultiArray`` on ``commands`` in ``joint_names`` order
  (a ros2_control JointGroupEffortController). Between trials it commands the hold (gravity
  compensation and damping); the robot's return to the start pose is the robot's.
- The protective stop (``aan_core.safety``: the pose held against gravity and the patient's push):
  commanded on its velocity fault, an e-stop, another node's protective stop (``safety_event``: the
  running trial is aborted), and as its last command when it is stopped (SIGINT, SIGTERM,
  ``runner.run``'s stop); latched until ``safety_reset``, trials refused meanwhile. Its last command at
  the session's end holds the pose it ended at (a ros2_control effort controller keeps it).
"""
from __future__ import annotations

from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rehab_interfaces.msg import SafetyEvent, TrialCommand, TrialEvent, TrialStatus
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from aan_core import params as P
from aan_core.controller import ClockedAANController
from aan_core.robot import endpoint_force_to_torque
from aan_core.safety import stop_torque
from aan_core.trials import TrialProtocol
from rehab_runtime import msgs, topics, trust
from rehab_runtime.base import RealtimeNode
from rehab_runtime.robot_safety import RobotSafety

from .common import ControllerNode, between_trial_values
from .trial_manager import STATUS_PERIOD_S, TrialManager

#: after end_session, the longest the controller goes on holding a robot that still publishes (s)
ENDING_S = 0.5


class RealtimeController(TrialManager, RobotSafety, RealtimeNode, ControllerNode):
    """The controller on the clock: every state answered as it comes, trials by the trial manager."""

    def configure(self) -> None:
        super().configure()
        sc, v = self.scenario, self.values
        self.ctl = ClockedAANController(sc)
        c = sc.controller
        self.shape = v["command.shape"]
        self.auto = self.counts_trials = v["trial_manager.auto"]
        self.protocol = TrialProtocol(trials=sc.trials, lead_ns=int(v["trial_manager.lead"] * 1e9),
                                      rest_ns=int(v["trial_manager.rest"] * 1e9),
                                      max_period=P.BY_NAME["trial_period"].hi)
        wants_measured = c.w_source == "torque" and c.torque_signal == "measured"
        self.measured_source = v["interaction_factor.measured_source"] if wants_measured else None
        if self.shape == "joint_state":
            self.pub_cmd = self.create_publisher(JointState, topics.COMMAND, topics.GRAPH_QOS)
        else:
            self.pub_cmd = self.create_publisher(Float64MultiArray, topics.COMMANDS, topics.GRAPH_QOS)
        self._m_cmd = JointState() if self.shape == "joint_state" else Float64MultiArray(data=[0.0, 0.0])
        self.pub_event = self.create_publisher(TrialEvent, topics.TRIAL_EVENT, topics.GRAPH_QOS)
        self.pub_status = self.create_publisher(TrialStatus, topics.TRIAL_STATUS, topics.GRAPH_QOS)
        self.subscribe(JointState, topics.JOINT_STATES, self.rt_state)
        if self.use_estimate:
            self.subscribe(JointState, topics.ESTIMATE, self.rt_estimate)
        if self.measured_source == "joint_torque":
            self.subscribe(JointState, topics.INTERACTION, self.rt_interaction)
        elif self.measured_source == "handle_wrench":
            self.subscribe(WrenchStamped, topics.HANDLE_WRENCH, self.rt_wrench)
        for name, action in (("start_trial", self.start_trial), ("abort_trial", self.abort_trial),
                             ("end_session", self.end_session)):
            self.create_service(Trigger, f"~/{name}", self._service(action))
        self.subscribe(TrialCommand, topics.TRIAL_COMMAND, self.on_command, topics.COMMAND_QOS)
        self.make_stop(self.ctl.link, v["limits.command_torque"], sc.dt)
        self.ending_at = None          # steady ns of end_session: holding until the robot stops
        self.end_pose = None           # the pose held from then on
        # volatile: a stop that is history (released since) must not reach a controller that starts late
        self.subscribe(SafetyEvent, topics.SAFETY_EVENT, self.on_safety_event, topics.COMMAND_QOS)
        self.last_stamp = None         # ns of the last state used
        self.last_state = None         # (q, dq) of it
        self.last_error = None         # q_e of it (running trial)
        self.hat = (0.0, 0.0)          # the latest estimate τ̂_i (zero-order hold)
        self.last_tau = None           # the last command sent (N·m): a protective stop begins bumpless from it
        self._collect_due = False      # a trial ended early: the collector runs after the next command
        self.commands = 0
        self.states_lost = 0           # estimated from the stamps' gaps at dt (a robot's period)
        self.dt_ns = sc.dt * 1e9
        self.fault_at = None           # (stamp ns, |dq| rad/s) of the state that latched the velocity fault
        self.create_timer(STATUS_PERIOD_S, self.publish_status, clock=Clock(clock_type=ClockType.STEADY_TIME))
        # its inputs' watchdog: robot time scale, not watchdog.input_timeout's (steady ns of arrival by topic)
        self.stale_after_ns = int(v["watchdog.state_timeout"] * 1e9)
        self.arrived: dict = {}
        self.create_timer(min(0.01, v["watchdog.state_timeout"] / 2), self._watch_inputs, clock=self.steady)
        if self.auto:
            self.create_timer(0.01, self._auto_step, clock=self.steady)

    def _send_end_hold(self, stamp_ns: int, q, dq) -> None:
        """After the session's end: hold the pose it ended at (a driver keeps the last command)."""
        self.end_pose = self.end_pose or q
        self.send(msgs.stamp_of(stamp_ns), stop_torque(self.ctl.link, self.stop.gains, self.end_pose, q, dq))

    # -- the protective stop (RobotSafety) ----------------------------------------------------------
    def held_state(self) -> tuple:
        """The last state answered (none yet: the scenario's start), bumpless from the last command."""
        q, dq = self.last_state if self.last_state else self.scenario.initial_state
        return q, dq, self.last_tau, self.get_clock().now().nanoseconds

    def stop_engaged(self, reason: str, abort: bool) -> None:
        """A running trial is aborted (``abort``; not on the velocity fault, whose trial runs to its
        end and is summarised as faulted): the trial manager's one way to end a trial early."""
        if abort and self.protocol.running:
            self.end_trial_early(reason)

    def reset_refused(self) -> str | None:
        return self.fault_text() if self.ctl.fault else None      # latched until the controller is restarted

    def _watch_inputs(self) -> None:
        """An input that flowed and stopped for ``watchdog.state_timeout``: the protective stop, its command
        at the last state (the robot's own check takes over from there)."""
        if self.done or self.error:
            return
        now = self.steady.now().nanoseconds
        if self.ending_at is not None:     # the robot stopped publishing (it heard the end), or enough
            last = self.arrived.get(topics.JOINT_STATES, 0)
            if now - last > max(3 * self.dt_ns, 5e6) or now - self.ending_at > ENDING_S * 1e9:
                self.finish()
            return
        if self.stop.engaged:
            return
        for topic, at in self.arrived.items():
            if now - at > self.stale_after_ns:
                self.engage_stop(f"{self.resolve_topic_name(topic)} stale: none for {(now - at) / 1e6:.0f} ms "
                                 f"from {trust.publishers_of(self, topic)} "
                                 f"(watchdog.state_timeout = {self.stale_after_ns / 1e6:g} ms)")
                self._send_stop()
                self.collect_if_due()      # the hold is out; the states may not come again
                return

    def on_safety_event(self, msg: SafetyEvent) -> None:
        """Another node's protective stop: the trial cannot go on; command the stop too."""
        if msg.kind == SafetyEvent.PROTECTIVE_STOP and msg.node != self.get_fully_qualified_name():
            self.engage_stop(f"{msg.node or '?'}: {msg.reason or '?'}")

    def deactivate(self) -> None:
        """Deactivated (lifecycle, or stopped by SIGINT/SIGTERM): the protective stop is its last
        command; then it is silent."""
        if self.last_state is not None and not self.done:
            self.engage_stop(f"the controller was {self.stop_cause()}")
            self._send_stop()

    def _send_stop(self) -> None:
        """The protective stop's command at the last state (stamped as it), if there is one."""
        if self.last_state is not None:
            q, dq = self.last_state
            self.send(msgs.stamp_of(self.last_stamp), self.stop.torque(q, dq))

    def _stamp_ok(self, topic: str, msg) -> int | None:
        ns = msgs.ns_of(msg.header.stamp)
        return ns if self.fresh(topic, ns) else None

    def rt_state(self, msg: JointState) -> None:
        ns = self._stamp_ok(topics.JOINT_STATES, msg)
        if ns is None or self.done:
            return
        if self.last_stamp is not None and ns <= self.last_stamp:
            self.reject(topics.JOINT_STATES, f"stamp {ns} ns is not after the last state's ({self.last_stamp} ns)")
            return
        state = self.joint_vectors(topics.JOINT_STATES, msg, "position", "velocity")
        if state is None:
            return
        q, dq = state
        if self.last_stamp is not None:     # states that never reached this callback (a full queue, the network)
            self.states_lost += max(0, round((ns - self.last_stamp) / self.dt_ns) - 1)
        self.last_stamp, self.last_state = ns, (q, dq)
        self.arrived[topics.JOINT_STATES] = self.steady.now().nanoseconds
        if self.ending_at is not None:
            self._send_end_hold(ns, q, dq)
            self.collect_if_due()
            return
        ctl = self.ctl
        K = None
        if self.stop.engaged and not self.protocol.running:
            self.send(msg.header.stamp, self.stop.torque(q, dq, ns))
            self.collect_if_due()                        # the hold first, then the collector
            self.progressed()
            return
        t = self.protocol.phase(ns)
        if t is not None:
            tau, K, s, ended = ctl.command_at(t, q, dq, self.hat)
            qd = ctl.ref.at(min(t, ctl.period))[0]
            self.last_error = (q[0] - qd[0], q[1] - qd[1])
            if self.stop.engaged:      # its velocity fault: the trial runs to its end (its summary says so)
                tau = self.stop.torque(q, dq, ns)
            if ended:
                T = self.protocol.period
                index = self.protocol.reached(self.steady.now().nanoseconds)
                self.publish_summary(ctl.finish_trial().to_json(), T)
                self.event("end", trial=index)
                self.send(msg.header.stamp, tau)         # the hold first, then the collector
                self.collect_garbage()
                self.progressed()
                return
        else:
            tau = ctl.guarded(ctl.hold(q, dq), q, dq)
        if ctl.fault and self.fault_at is None:
            self.fault_at = (ns, max(abs(dq[0]), abs(dq[1])))
            self.get_logger().error(self.fault_text())
            self.event("fault", trial=self.protocol.index, reason=self.fault_text())
            self.engage_stop(self.fault_text(), abort=False)
            tau = self.stop.torque(q, dq, ns)
        elif self.stop.engaged:
            tau = self.stop.torque(q, dq, ns)
        self.send(msg.header.stamp, tau)
        if K is not None:
            self.publish_stiffness(K, msg.header.stamp)
        self.collect_if_due()
        self.progressed()

    def send(self, stamp, tau) -> None:
        """Publish ``tau`` (N·m) in the robot's shape (``command.shape``)."""
        self.last_tau = tau
        if self.shape == "joint_state":
            self.pub_cmd.publish(msgs.joint_state(stamp, self.names, effort=tau, out=self._m_cmd))
        else:
            d = self._m_cmd.data
            d[0], d[1] = float(tau[0]), float(tau[1])
            self.pub_cmd.publish(self._m_cmd)
        self.commands += 1

    def rt_estimate(self, msg: JointState) -> None:
        ns = self._stamp_ok(topics.ESTIMATE, msg)
        if ns is None:
            return
        hat = self.joint_vectors(topics.ESTIMATE, msg, "effort")
        if hat is None:
            return
        self.hat = hat[0]
        self.arrived[topics.ESTIMATE] = self.steady.now().nanoseconds
        t = self.protocol.phase(ns)
        if t is not None:
            self.ctl.observe_estimate_at(t, self.hat)

    def rt_interaction(self, msg: JointState) -> None:
        ns = self._stamp_ok(topics.INTERACTION, msg)
        if ns is None:
            return
        tau_i = self.joint_vectors(topics.INTERACTION, msg, "effort")
        if tau_i is None:
            return
        t = self.protocol.phase(ns)
        if t is not None:
            self.ctl.observe_interaction_at(t, tau_i[0])

    def rt_wrench(self, msg: WrenchStamped) -> None:
        """The handle F/T sensor: ``τ_i = Jᵀ(q) F`` with ``q`` the latest state (force in the base frame)."""
        ns = self._stamp_ok(topics.HANDLE_WRENCH, msg)
        if ns is None or self.last_state is None:
            return
        try:
            fx, fy = msgs.wrench_force(msg)
        except msgs.Rejected as e:
            self.reject(topics.HANDLE_WRENCH, str(e))
            return
        t = self.protocol.phase(ns)
        if t is not None:
            q = self.last_state[0]
            self.ctl.observe_interaction_at(t, endpoint_force_to_torque(self.scenario.robot, q[0], q[1], fx, fy))

    def periodic_values(self) -> dict:
        return {"commands": self.commands, "states_lost": self.states_lost,
                "trial": self.protocol.index - (0 if self.protocol.running else 1),
                "running": self.protocol.running, "trials_done": self.protocol.done, "aborted": self.protocol.aborted,
                "velocity_fault": bool(self.ctl.fault)}

    def waiting_for(self) -> list[str]:
        # a robot that stops publishing is noticed by the watchdog (watchdog.input_timeout)
        return [] if self.done else [topics.JOINT_STATES]

    def counters(self) -> dict:
        c = super().counters() | {"commands": self.commands, "aborted": self.protocol.aborted,
                                  "states_lost": self.states_lost}
        if self.stop.count:
            c |= self.stop.figures()
        return c

    # -- parameters between trials ------------------------------------------------------------------
    def check_set(self, params) -> SetParametersResult:
        """A therapist's parameter set while a trial runs is refused, saying why (lockstep queues it:
        the plant paces the trials, not the operator)."""
        mine = between_trial_values(params)
        if mine and self.protocol.running:
            return SetParametersResult(successful=False, reason=(
                f"trial {self.protocol.index} is running: {', '.join(mine)} can be set between trials "
                f"(it takes effect at the next trial's start)"))
        return super().check_set(params)

