"""robot_sim_node: the plant. Integrates the two-link robot with the core's RK4, owns simulated
time (publishes /clock), resets the robot at trial starts and publishes its state.

Lockstep (``graph.mode: lockstep``): tick n's state is published, then the plant waits for tick n's
torque command and patient inputs, steps, and publishes tick n + 1: deterministic under any load.

Real time: the plant stands in for a robot with a driver. A steady-clock timer steps at 1/dt with the
latest inputs (zero-order hold) and publishes ``joint_states`` as joint_state_broadcaster does
(volatile, stamped with the node clock: wall, or sim time); commands come as ``command.shape`` says
(JointState on ``torque_command`` or a ros2_control Float64MultiArray on ``commands``). Until the
first command the robot holds its pose (the protective stop's law, as brakes would). No new command for
``graph.command_timeout`` (in the plant's own steps and in time), or no patient input for
``graph.patient_timeout`` in a trial once they flowed (the emulated patient lost), latches the protective stop (``aan_core.safety``: the pose held against
gravity and the patient's push), as does an e-stop (both modes); it holds until ``safety_reset``, and
every engagement, standstill and reset goes on ``safety_event``. The robot returns to its start pose
when the trial manager starts a trial (``trial_event`` start, ``reset_each_trial``; not while stopped)
and stops at its ``session_end``. Latency of the state → command loop and missed deadlines are measured.
"""
from __future__ import annotations

import dataclasses
import math
from collections import deque

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from aan_core import params as P
from aan_core.metrics import nearest_rank
from aan_core.offline import between_trials
from aan_core.plant import (
    DivergenceError,
    Plant,
    check_finite,
    implausible_handle_force,
    implausible_patient_torque,
    integrates_at,
)
from aan_core.safety import ProtectiveStop, StopGains, stop_torque
from rehab_runtime import msgs, runner, topics, trust
from rehab_runtime.base import GraphNode


class RobotSimNode(GraphNode):
    timeout_factor = 1.0
    observed_topics = (topics.DIAGNOSTICS, topics.TRIAL_EVENT,)

    def __init__(self, **kwargs):
        super().__init__(P.PLANT, **kwargs)

    def configure(self):
        sc = self.scenario
        q0, dq0 = sc.initial_state
        self.plant = Plant(sc.robot, q0, dq0, sc.dt, self.values["limits.torque"])
        self.stop = ProtectiveStop(self.plant.link, StopGains.from_values(self.values, self.values["limits.torque"]))
        self.stop_steps = 0              # real time: steps under the protective stop
        self.reset_each_trial = sc["reset_each_trial"]
        self.command_timeout = self.values["graph.command_timeout"]
        self.patient_timeout = self.values["graph.patient_timeout"]
        q = topics.GRAPH_QOS
        driver = self.mode == "realtime" and self.values["command.shape"] == "float64_multi_array"
        self.pub_clock = self.create_publisher(ClockMsg, topics.CLOCK, topics.CLOCK_QOS)
        self.pub_state = self.create_publisher(JointState, topics.JOINT_STATES, topics.qos_of(topics.JOINT_STATES, driver))
        self.pub_interaction = self.create_publisher(JointState, topics.INTERACTION, q)
        self.pub_wrench = self.create_publisher(WrenchStamped, topics.HANDLE_WRENCH, q)
        self._m_state, self._m_inter, self._m_wrench = JointState(), JointState(), WrenchStamped()
        self._m_clock = ClockMsg()
        self._stamp = None               # stamp of tick self.n (one Time per tick, shared by its messages)
        if self.values["command.shape"] == "joint_state":
            cmd_sub = self.subscribe(JointState, topics.COMMAND, self.command_callback)
        elif self.mode == "realtime":
            cmd_sub = self.subscribe(Float64MultiArray, topics.COMMANDS, self.array_command_callback)
        else:
            raise ValueError("parameter 'command.shape': 'float64_multi_array' needs graph.mode realtime "
                             "(lockstep takes 'joint_state')")
        self._inputs_subs = (cmd_sub, self.subscribe(JointState, topics.PATIENT_TORQUE, self.patient_callback),
                             self.subscribe(WrenchStamped, topics.PATIENT_WRENCH, self.wrench_callback))
        if self.mode == "realtime":
            # the trial manager (the controller) owns the trial events in real time
            self.subscribe(DiagnosticStatus, topics.TRIAL_EVENT, self.event_callback, topics.GRAPH_QOS)
        else:
            self.pub_event = self.create_publisher(DiagnosticStatus, topics.TRIAL_EVENT, topics.GRAPH_QOS)
        self.n = -1                      # tick whose state was last published (-1: not started)
        self.applied = (0.0, 0.0)        # actuator torque over the step that led to the current state
        self.inputs: dict = {}           # lockstep: tick n's inputs by topic
        self.latest = {topics.COMMAND: None, topics.PATIENT_TORQUE: None, topics.PATIENT_WRENCH: None}
        self.saturated_steps = 0
        self.stale_steps = 0
        self.missed = 0
        self.latency_ns: list[int] = []
        self._sent_at: deque = deque(maxlen=1000)   # (tick or stamp ns, steady ns) of published states
        self.resets = 0
        self._reset_at = None            # real time: node-clock ns from which the next step resets the robot
        self._window = None              # real time: (t0, t0 + T) of the last trial started, node-clock ns
        self.trial_steps = 0             # real time: steps whose state lies in a trial (what the figures count)
        self.overruns = 0                # real time: periods in trials in which the plant did not step (it ran late)
        self._last_step = None
        self._command = None             # real time: (stamp ns it answers or None, tau, steady ns of arrival)
        self._last_sent = None           # real time: (stamp ns, steady ns) of the last state published
        self._start = self.create_timer(0.02, self._try_start, clock=self.steady)
        self._start_after = None
        self._t_start = None             # steady ns when tick 0 was published
        self._rt_timer = None
        self._brake_pose = None          # real time: the pose held until the first command
        self._steps_without_command = 0  # real time: steps since the last command arrived
        self._patient_heard = None       # real time: (steps since, steady ns) of the patient's last input
        self._period_latency = self._period_missed = self._period_steps = 0   # marks of the periodic diagnostics

    # -- the protective stop ------------------------------------------------------------------------
    def engage_stop(self, reason: str) -> None:
        """Latch the protective stop at the current pose (until safety_reset), and say so."""
        if self.stop.engage(reason, self.plant.q, self.steady.now().nanoseconds, self.plant.dq, self.applied):
            self.get_logger().error(f"protective stop: {reason}")
            self.safety_event("protective_stop", {"reason": reason, "pose": list(self.stop.pose), "q": list(self.plant.q),
                                                  "dq": list(self.plant.dq)})

    def _stop_torque(self):
        was = self.stop.standstill_at
        tau = self.stop.torque(self.plant.q, self.plant.dq, self.steady.now().nanoseconds)
        if was is None and self.stop.standstill_at is not None:
            self.safety_event("standstill", {"after_s": self.stop.figures()["standstill_after_s"],
                                             "q": list(self.plant.q)})
        return tau

    def on_e_stop(self) -> None:
        self.engage_stop("e-stop")

    def deactivate(self) -> None:
        """Deactivated (lifecycle, or stopped by SIGINT/SIGTERM): the protective stop, latched (the
        robot holds; commands are ignored until it is active again, and the stop until
        safety_reset); then its topics fall silent."""
        if all(map(math.isfinite, self.plant.q + self.plant.dq)):      # not on a state that diverged
            self.engage_stop(f"the plant was {self.stop_cause()}")

    def on_safety_reset(self) -> bool:
        reason = self.stop.reset()
        if reason is not None:
            self.safety_event("reset", {"released": reason})
        return reason is not None

    # -- start ----------------------------------------------------------------------------------
    def _try_start(self):
        # matched subscriptions (DDS), not the graph cache: a counted reader may not be matched yet
        if (any(sub.get_publisher_count() == 0 for sub in self._inputs_subs)
                or self.pub_state.get_subscription_count() < max(1, self.values["graph.state_subscribers"])
                or (self.mode == "lockstep"
                    and self.pub_event.get_subscription_count() < self.values["graph.observers"])
                or self.pub_clock.get_subscription_count() < self.values["graph.recorders"]):
            return
        now = self.steady.now().nanoseconds
        if self._start_after is None:
            self._start_after = now + int(self.values["graph.start_delay"] * 1e9)
        if now < self._start_after:
            return
        self.start()

    def start(self):
        """Publish tick 0 now (once every reader is matched; ``bench callbacks`` calls it directly).
        Real time: the clock starts with the first command (for tick 0), so the loop is closed from
        the first step instead of running open-loop while the controller warms up."""
        self._start.cancel()
        self.progressed()
        self._t_start = self.steady.now().nanoseconds
        if self.mode == "realtime":
            self.n = 0
            self.publish_state()
            # not gated by the lifecycle: an inactive plant's robot goes on existing, held by its stop
            self._rt_timer = self.create_timer(self.scenario.dt, self.realtime_step, clock=self.steady)
            self._made.append(self._rt_timer)        # cleanup destroys it with what configure made
            return
        self.publish_tick(0)

    def waiting_for(self) -> list[str]:
        if self.done:
            return []
        if self.mode != "lockstep" and self.n >= 0:
            return []
        if self.n < 0:
            return [t for t in (topics.COMMAND, topics.PATIENT_TORQUE, topics.PATIENT_WRENCH)
                    if self.count_publishers(t) == 0] or [topics.JOINT_STATES + " / " + topics.TRIAL_EVENT
                                                          + " subscribers"]
        return [t for t in (topics.COMMAND, topics.PATIENT_TORQUE, topics.PATIENT_WRENCH) if t not in self.inputs]

    # -- outputs --------------------------------------------------------------------------------
    def publish_tick(self, n: int):
        """Publish tick ``n``'s state (then /clock): the message the whole loop waits on goes first."""
        self.n = n
        i, j = self.ticks.trial_phase(n)
        self._stamp = stamp = self.stamp(n)
        if j == 0:
            self.apply_pending(i + 1)
            self.pub_event.publish(msgs.status("trial_event", "start", {"trial": i + 1, "tick": n}))
        self.pub_state.publish(msgs.joint_state(stamp, self.names, self.plant.q, self.plant.dq, self.applied,
                                              out=self._m_state))
        self._m_clock.clock = stamp
        self.pub_clock.publish(self._m_clock)

    def _step(self, tau_c, tau_joint, force):
        """Apply tick ``self.n``'s inputs: saturate, integrate (or reset), publish the next state, then
        tick n's sensor readings (the handle F/T sensor, the joint interaction torque)."""
        n, stamp = self.n, self._stamp
        i, j = self.ticks.trial_phase(n)
        tau_i = self.plant.interaction(tau_joint, force)
        if integrates_at(j, self.N, self.reset_each_trial) or self.stop.engaged:
            if self.stop.engaged:
                tau_c = self._stop_torque()
            applied, sat = self.plant.saturate(tau_c)
            self.saturated_steps += sat
            self.plant.step(applied, tau_i)
            self.applied = applied
            try:
                check_finite(self.plant, self.scenario.name, i, j, self.scenario.dt)
            except DivergenceError as e:
                if self._rt_timer:
                    self._rt_timer.cancel()
                self.fail(str(e))
                return
        else:
            self.plant.reset()
            self.applied = (0.0, 0.0)
        if j == self.N:
            self.pub_event.publish(msgs.status("trial_event", "end", {"trial": i + 1, "tick": n}))
        last = n + 1 >= self.total_ticks
        if not last:
            self.publish_tick(n + 1)
        self.pub_wrench.publish(msgs.wrench(stamp, "base", force, out=self._m_wrench))
        self.pub_interaction.publish(msgs.joint_state(stamp, self.names, effort=tau_i, out=self._m_inter))
        if last:
            self.pub_event.publish(msgs.status("trial_event", "session_end", self.counters() | {"tick": n}))
            if self.stop.count:      # lockstep: held trials are not the scenario's, whoever runs the graph
                self.fail(f"the robot was held during the session ({self.stop.count} protective stop(s), the "
                          f"last: {self.stop.reason or 'released since'}): its trials are not the scenario's")
            else:
                self.finish()
            if self._rt_timer:
                self._rt_timer.cancel()

    # -- inputs ---------------------------------------------------------------------------------
    def _use_input(self, topic, msg, value_fn, *args):
        """Take one input message: its tick and ``value_fn(msg, *args)``, or reject and count it.
        Lockstep keeps it for the step of the current tick; real time keeps the latest."""
        if self.mode == "realtime":
            self._use_latest(topic, msg, value_fn, *args)
            return
        tick = self.input_tick(topic, msg)
        if tick is None:
            return
        try:
            value = value_fn(msg, *args)
        except msgs.Rejected as e:
            self.reject(topic, str(e))
            return
        if tick != self.n or self.done or topic in self.inputs:
            self.reject(topic, f"a second message for tick {tick}" if topic in self.inputs and tick == self.n
                        else f"message for tick {tick} while the plant is at tick {self.n}")
            return
        self.inputs[topic] = value
        if len(self.inputs) == 3:
            inp, self.inputs = self.inputs, {}
            self.progressed()
            self._step(inp[topics.COMMAND], inp[topics.PATIENT_TORQUE], inp[topics.PATIENT_WRENCH])

    def command_callback(self, msg: JointState):
        self._use_input(topics.COMMAND, msg, msgs.joint_vector, self.names, "effort")

    def patient_callback(self, msg: JointState):
        self._use_input(topics.PATIENT_TORQUE, msg, self.patient_torque)

    def wrench_callback(self, msg: WrenchStamped):
        self._use_input(topics.PATIENT_WRENCH, msg, self.handle_force)

    def patient_torque(self, msg: JointState) -> tuple:
        """The patient's joint torque (N·m) of ``msg``; :class:`msgs.Rejected` if malformed or implausible."""
        tau = msgs.joint_vector(msg, self.names, "effort")
        why = implausible_patient_torque(tau, self.values["limits.patient_torque"])
        if why:
            raise msgs.Rejected(why)
        return tau

    def handle_force(self, msg: WrenchStamped) -> tuple:
        """The patient's handle force (N) of ``msg``; :class:`msgs.Rejected` if malformed or implausible."""
        force = msgs.wrench_force(msg)
        why = implausible_handle_force(force, self.values["limits.handle_force"])
        if why:
            raise msgs.Rejected(why)
        return force

    # -- real time ------------------------------------------------------------------------------
    def _use_latest(self, topic, msg, value_fn, *args):
        try:
            value = value_fn(msg, *args)
        except msgs.Rejected as e:
            self.reject(topic, str(e))
            return
        now = self.steady.now().nanoseconds
        if topic == topics.COMMAND:
            answers = msgs.ns_of(msg.header.stamp)
            for stamp, sent in reversed(self._sent_at):
                if stamp == answers:
                    if self.in_trial(stamp):
                        self.latency_ns.append(now - sent)
                    break
            self._command = (answers, value, now)
            self._steps_without_command = 0
        else:
            self.latest[topic] = (None, value)
            self._patient_heard = (0, now)

    def array_command_callback(self, msg: Float64MultiArray):
        """A ros2_control-shaped command: one effort per joint, in ``joint_names`` order, no stamp."""
        data = msg.data
        if len(data) != len(self.names):
            self.reject(topics.COMMANDS, f"{len(data)} values for {len(self.names)} joints {list(self.names)}")
            return
        tau = (float(data[0]), float(data[1]))
        if not all(map(math.isfinite, tau)):
            self.reject(topics.COMMANDS, f"a non-finite value in {list(tau)}")
            return
        now = self.steady.now().nanoseconds
        if self._last_sent is not None and self.in_trial(self._last_sent[0]):
            self.latency_ns.append(now - self._last_sent[1])
        self._command = (None, tau, now)
        self._steps_without_command = 0

    def in_trial(self, stamp_ns: int) -> bool:
        """Whether a state stamped ``stamp_ns`` lies in the last trial started (real time)."""
        w = self._window
        return w is not None and w[0] <= stamp_ns < w[1]

    def event_callback(self, msg: DiagnosticStatus):
        """The trial manager's events: a trial start returns the robot to its start pose (the
        homing a real robot does); the session's end stops the plant."""
        v = msgs.status_values(msg)
        t0, period = v.get("t0_ns"), v.get("period")
        if msg.message == "start" and isinstance(t0, int) and isinstance(period, (int, float)):
            self.apply_pending(v.get("trial", self.resets + 1))
            self._window = (t0, t0 + round(period * 1e9))
            if self.reset_each_trial:
                self._reset_at = t0
        elif msg.message in ("end", "abort"):
            if msg.message == "abort":
                self._window = None
            self.between_trials()
        elif msg.message == "session_end" and not self.done:
            if self._rt_timer:
                self._rt_timer.cancel()
            self.finish()

    def publish_state(self, stamp=None):
        """Real time: the state, stamped ``stamp`` (default now, node clock), as a driver publishes it."""
        stamp = self.get_clock().now().to_msg() if stamp is None else stamp
        self.pub_state.publish(msgs.joint_state(stamp, self.names, self.plant.q, self.plant.dq, self.applied,
                                                out=self._m_state))
        sent = (msgs.ns_of(stamp), self.steady.now().nanoseconds)
        self._sent_at.append(sent)
        self._last_sent = sent
        return stamp

    def _stale(self, steps: int, heard_ns: int, now: int, name: str, timeout: float) -> str | None:
        """Whether an input last heard ``steps`` steps and ``heard_ns`` (steady ns) ago is stale, in
        words: both ``timeout`` s (parameter ``name``) worth of the robot's own steps and of time (the
        wall age alone counts a pause of this process, an input still in its queue; the steps alone
        the burst its timer fires to catch up after one: seen, 11 steps in 18.8 ms); None if not."""
        if steps * self.scenario.dt > timeout + 1e-12 and now - heard_ns > timeout * 1e9:
            return f"none for {steps} steps ({(now - heard_ns) / 1e6:.1f} ms; {name} = {timeout * 1e3:g} ms)"
        return None

    def realtime_step(self):
        if self.done or self.error:
            return
        now = self.steady.now().nanoseconds
        cmd, last = self._command, self._last_sent
        counted = self.in_trial(last[0])           # the figures are the trials' (not start-up, not rests)
        self.trial_steps += counted
        if counted and self._last_step is not None:   # the plant's own lateness: periods with no step
            self.overruns += max(0, round((now - self._last_step) / (self.scenario.dt * 1e9)) - 1)
        self._last_step = now
        # a deadline is met when a command answering the last state is in by the next step
        if counted and (cmd is None or (cmd[0] != last[0] if cmd[0] is not None else cmd[2] < last[1])):
            self.missed += 1
        self._steps_without_command += 1
        stale = cmd is not None and self._stale(self._steps_without_command, cmd[2], now, "graph.command_timeout",
                                                self.command_timeout)
        if stale:
            self.stale_steps += counted
            if not self.stop.engaged:       # named once (a graph query), as the stop latches
                topic = self._inputs_subs[0].topic_name
                self.engage_stop(f"torque commands stale: {stale} on {topic} from {trust.publishers_of(self, topic)}")
        heard = self._patient_heard      # the patient emulator lost in a trial: its result would not be the experiment's
        if heard is not None and counted:
            self._patient_heard = heard = (heard[0] + 1, heard[1])
            stale = self._stale(*heard, now, "graph.patient_timeout", self.patient_timeout)
            if stale and not self.stop.engaged:
                self.engage_stop(f"patient inputs stale: {stale} from "
                                 f"{trust.publishers_of(self, topics.PATIENT_TORQUE)}")
        if self.stop.engaged:
            tau_c = self._stop_torque()
            self.stop_steps += 1
        elif cmd is None:                 # no controller yet: hold the pose, as brakes would
            q = self.plant.q
            tau_c = stop_torque(self.plant.link, self.stop.gains, self._brake_pose or q, q, self.plant.dq)
            self._brake_pose = self._brake_pose or q
        else:
            tau_c = cmd[1]
        pt, pw = self.latest[topics.PATIENT_TORQUE], self.latest[topics.PATIENT_WRENCH]
        tau_joint, force = (pt[1] if pt else (0.0, 0.0)), (pw[1] if pw else (0.0, 0.0))
        tau_i = self.plant.interaction(tau_joint, force)
        stamp = self.get_clock().now().to_msg()
        late = None if self._reset_at is None else msgs.ns_of(stamp) - self._reset_at
        if late is not None and late >= 0 and self.stop.engaged:
            self.get_logger().warning("a trial start while the protective stop is engaged: the robot holds")
            self._reset_at = None
        elif late is not None and late >= 0:
            if late > 2 * self.scenario.dt * 1e9:
                self.get_logger().warning(f"trial start arrived {late / 1e6:.1f} ms after its t0: the robot reset "
                                          f"late (trial_manager.lead too short?)")
            self._reset_at = None
            self.plant.reset()
            self.applied = (0.0, 0.0)
            self.resets += 1
        else:
            applied, sat = self.plant.saturate(tau_c)
            self.saturated_steps += sat
            self.plant.step(applied, tau_i)
            self.applied = applied
            try:
                check_finite(self.plant, self.scenario.name, self.resets, self.n, self.scenario.dt)
            except DivergenceError as e:
                self._rt_timer.cancel()
                self.fail(str(e))
                return
        self.n += 1
        self.publish_state(stamp)
        self.pub_wrench.publish(msgs.wrench(stamp, "base", force, out=self._m_wrench))
        self.pub_interaction.publish(msgs.joint_state(stamp, self.names, effort=tau_i, out=self._m_inter))
        self.progressed()

    def realtime_stats(self) -> dict:
        lat = sorted(self.latency_ns)
        pick = lambda q: None if not lat else nearest_rank(lat, q) / 1e6  # noqa: E731
        steps = max(1, self.trial_steps)
        return {"trial_steps": self.trial_steps, "overruns": self.overruns,
                "missed": self.missed, "missed_fraction": self.missed / steps,
                "stale_steps": self.stale_steps, "latency_ms_p50": pick(0.5), "latency_ms_p99": pick(0.99),
                "latency_samples": len(lat)}

    def periodic_values(self) -> dict:
        """Over the last period: missed deadlines and the state → command latency; totals too."""
        lat = sorted(self.latency_ns[self._period_latency:])
        self._period_latency = len(self.latency_ns)
        missed, self._period_missed = self.missed - self._period_missed, self.missed
        steps, self._period_steps = self.trial_steps - self._period_steps, self.trial_steps
        pick = lambda q: "" if not lat else round(nearest_rank(lat, q) / 1e6, 3)  # noqa: E731
        limit = self.values["graph.max_missed_fraction"]
        out = {"steps": self.n + 1, "trial_steps": self.trial_steps, "missed": self.missed,
               "missed_last_period": missed, "missed_fraction_last_period": round(missed / steps, 4) if steps else 0.0,
               "stale_steps": self.stale_steps, "latency_ms_p50": pick(0.5), "latency_ms_p99": pick(0.99),
               "saturated_steps": self.saturated_steps}
        if steps and missed / steps > limit:
            out["_warn"] = (f"{missed / steps:.1%} of the deadlines missed over the last period "
                            f"(graph.max_missed_fraction = {limit:.1%})")
        return out

    def counters(self) -> dict:
        c = super().counters() | {"saturated_steps": self.saturated_steps, "steps": self.n + 1}
        if self.mode == "realtime":
            c |= self.realtime_stats() | {"resets": self.resets}
        if self.stop.count:
            c |= self.stop.figures() | {"protective_stop_steps": self.stop_steps}
        return c

    def wall_stats(self) -> dict:
        return {} if self._t_start is None else {"run_wall_s": (self.steady.now().nanoseconds - self._t_start) / 1e9}

    def after_set(self, params):
        for p in params:
            if p.name == "graph.command_timeout":
                self.command_timeout = p.value
            elif p.name == "graph.patient_timeout":
                self.patient_timeout = p.value

    def check_set(self, params):
        """Real time: the actuator limit is not changed while a trial runs (lockstep queues it)."""
        if self.mode == "realtime" and any(p.name in P.BETWEEN_TRIALS for p in params) and self._window \
                and self._window[0] <= self.get_clock().now().nanoseconds < self._window[1]:
            return SetParametersResult(successful=False, reason="a trial is running: limits.torque can be set "
                                                                "between trials (it takes effect at the next start)")
        return SetParametersResult(successful=True)

    def apply_pending(self, trial: int) -> None:
        """At trial ``trial``'s start (1-based): the queued limits into the plant (``offline.between_trials``)."""
        changed = self.take_pending(trial)
        if changed:
            self.scenario = between_trials(self.scenario, None, changed, self.plant)
            lim = self.scenario["limits.torque"]
            self.stop.gains = dataclasses.replace(self.stop.gains, torque_limit=(lim, lim))


def main(args=None):
    return runner.run([RobotSimNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
