"""The plant in real time (``graph.mode: realtime``): it stands in for a robot with a driver. A
steady-clock timer steps at 1/dt with the latest inputs (zero-order hold) and publishes
``joint_states`` as joint_state_broadcaster does (volatile, stamped with the node clock: wall, or sim
time); commands come as ``command.shape`` says (JointState on ``torque_command`` or a ros2_control
Float64MultiArray on ``commands``). Until the first command the robot holds its pose (the protective
stop's law, as brakes would). No new command for ``watchdog.command_timeout`` (in the plant's own steps
and in time), or no patient input for ``watchdog.patient_timeout`` in a trial once they flowed (the
emulated patient lost), latches the protective stop (``aan_core.safety``: the pose held against
gravity and the patient's push), as does an e-stop; it holds until ``safety_reset``, and every
engagement, standstill and reset goes on ``safety_event``. The robot returns to its start pose when
the trial manager starts a trial (``trial_event`` start, ``reset_each_trial``; not while stopped) and
stops at its ``session_end``. Latency of the state → command loop and missed deadlines are measured.
"""
from __future__ import annotations

import math
from collections import deque

from std_msgs.msg import Float64MultiArray
from rehab_interfaces.msg import TrialEvent

from aan_core.metrics import nearest_rank
from aan_core.robot_sim import DivergenceError, check_finite
from aan_core.safety import stop_torque
from rehab_runtime import msgs, topics, trust
from rehab_runtime.base import RealtimeNode

from .common import RobotSimNode


class RealtimeRobotSim(RealtimeNode, RobotSimNode):
    """The plant on the clock: a robot and its driver, trials by the controller's trial manager."""

    def configure(self):
        super().configure()
        # the trial manager (the controller) owns the trial events in real time
        self.subscribe(TrialEvent, topics.TRIAL_EVENT, self.event_callback, topics.GRAPH_QOS)
        self.latest = {topics.COMMAND: None, topics.PATIENT_TORQUE: None, topics.PATIENT_WRENCH: None}
        self.stale_steps = 0
        self.missed = 0
        self.latency_ns: list[int] = []
        self._sent_at: deque = deque(maxlen=1000)   # (stamp ns, steady ns, tick n) of published states
        self.resets = 0
        self._reset_at = None            # node-clock ns from which the next step resets the robot
        self._window = None              # (t0, t0 + T) of the last trial started, node-clock ns
        self.trial_steps = 0             # steps whose state lies in a trial (what the figures count)
        self.overruns = 0                # periods in trials in which the plant did not step (it ran late)
        self._last_step = None
        self._command = None             # (stamp ns it answers or None, tau, steady ns of arrival)
        self._answers = None             # (steady ns, tick n) of the state the command answers; its stamp
        #                                  (ns) if the plant keeps no state of it; None: a command without one
        self._last_sent = None           # (stamp ns, steady ns) of the last state published
        self._rt_timer = None
        self._brake_pose = None          # the pose held until the first command
        self._steps_without_command = 0  # steps since the last command arrived
        self._patient_heard = None       # (steps since, steady ns) of the patient's last input
        self._period_latency = self._period_missed = self._period_steps = 0   # marks of the periodic diagnostics

    def driver_state_qos(self) -> bool:
        return self.values["command.shape"] == "float64_multi_array"

    def command_subscription(self):
        if self.values["command.shape"] == "joint_state":
            return super().command_subscription()
        return self.subscribe(Float64MultiArray, topics.COMMANDS, self.array_command_callback)

    def begin(self) -> None:
        """The clock starts with the first command (for tick 0), so the loop is closed from the first
        step instead of running open-loop while the controller warms up."""
        self.n = 0
        self.publish_state()
        # not gated by the lifecycle: an inactive plant's robot goes on existing, held by its stop
        self._rt_timer = self.create_timer(self.scenario.dt, self.realtime_step, clock=self.steady)
        self._made.append(self._rt_timer)        # cleanup destroys it with what configure made

    def _use_input(self, topic, msg, value_fn, *args):
        """Take one input message, ``value_fn(msg, *args)`` (or reject and count it): the latest is
        used (zero-order hold); a command's stamp tells the latency of the state it answers."""
        try:
            value = value_fn(msg, *args)
        except msgs.Rejected as e:
            self.reject(topic, str(e))
            return
        now = self.steady.now().nanoseconds
        if topic == topics.COMMAND:
            answers = msgs.ns_of(msg.header.stamp)
            self._answers = answers              # a stamp the plant no longer keeps (or never sent): aged by the clock
            for stamp, sent, n in reversed(self._sent_at):
                if stamp == answers:
                    if self.in_trial(stamp):
                        self.latency_ns.append(now - sent)
                    self._answers = (sent, n)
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
        self._command, self._answers = (None, tau, now), None
        self._steps_without_command = 0

    def in_trial(self, stamp_ns: int) -> bool:
        """Whether a state stamped ``stamp_ns`` lies in the last trial started (real time)."""
        w = self._window
        return w is not None and w[0] <= stamp_ns < w[1]

    def event_callback(self, msg: TrialEvent):
        """The trial manager's events: a trial start returns the robot to its start pose (the
        homing a real robot does); the session's end stops the plant."""
        if msg.kind == TrialEvent.START and msg.period > 0.0:     # a real-time start (t0 and T)
            t0 = msgs.ns_of(msg.t0)
            self._window = (t0, t0 + round(msg.period * 1e9))
            if self.reset_each_trial:
                self._reset_at = t0
        elif msg.kind in (TrialEvent.END, TrialEvent.ABORT):
            if msg.kind == TrialEvent.ABORT:
                self._window = None
            self.collect_garbage()
        elif msg.kind == TrialEvent.SESSION_END and not self.done:
            if self._rt_timer:
                self._rt_timer.cancel()
            self.finish()

    def publish_state(self, stamp=None):
        """Real time: the state, stamped ``stamp`` (default now, node clock), as a driver publishes it."""
        stamp = self.get_clock().now().to_msg() if stamp is None else stamp
        self.pub_state.publish(msgs.joint_state(stamp, self.names, self.plant.q, self.plant.dq, self.applied,
                                                out=self._m_state))
        sent = (msgs.ns_of(stamp), self.steady.now().nanoseconds)
        self._sent_at.append(sent + (self.n,))
        self._last_sent = sent
        return stamp

    def _past(self, steps: int, since_ns: int, now: int, timeout: float) -> bool:
        """Whether ``steps`` of the robot's own steps and ``now - since_ns`` (steady ns) are both past
        ``timeout`` s: the wall age alone counts a pause of this process, an input still in its queue; the
        steps alone the burst its timer fires to catch up after one (seen: 11 steps in 18.8 ms)."""
        return steps * self.scenario.dt > timeout + 1e-12 and now - since_ns > timeout * 1e9

    def _stale(self, steps: int, heard_ns: int, now: int, name: str, timeout: float) -> str | None:
        """Whether an input last heard ``steps`` steps and ``heard_ns`` (steady ns) ago is stale
        (:meth:`_past`, ``timeout`` s: parameter ``name``), in words; None if not."""
        if self._past(steps, heard_ns, now, timeout):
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
        self._check_stale(now, cmd, counted)
        if self.stop.engaged:
            tau_c = self._stop_torque()
            self.stop_steps += 1
        elif cmd is None:                 # no controller yet: hold the pose, as brakes would
            q = self.plant.q
            tau_c = stop_torque(self.plant.link, self.stop.gains, self._brake_pose or q, q, self.plant.dq)
            self._brake_pose = self._brake_pose or q
        else:
            tau_c = cmd[1]
        self._advance(tau_c)

    def _answers_old(self, now: int) -> str | None:
        """Whether the command answers a state older than ``watchdog.command_timeout``, by both the states
        published since and time (a controller working through a backlog sends commands on time that
        answer states long past: damping on a state that old pumps energy in), in words; None if not."""
        timeout = self.command_timeout
        if isinstance(self._answers, int):       # older than every state kept, or a stamp never sent: by its age
            age = self.get_clock().now().nanoseconds - self._answers
            return (f"the last answers a stamp {age / 1e6:.1f} ms old that is no state of the last "
                    f"{len(self._sent_at)} it sent (watchdog.command_timeout = {timeout * 1e3:g} ms)"
                    if age > timeout * 1e9 else None)
        if self._answers is None:
            return None
        sent, n = self._answers
        steps = self.n + 1 - n                   # the step about to run is the (n+1)-th after it
        if self._past(steps, sent, now, timeout):
            return (f"the last answers a state {steps} steps ({(now - sent) / 1e6:.1f} ms) old "
                    f"(watchdog.command_timeout = {timeout * 1e3:g} ms)")
        return None

    def _check_stale(self, now: int, cmd, counted: bool) -> None:
        """The commands stale (or, in a trial, the patient's inputs): the protective stop latches."""
        self._steps_without_command += 1
        stale = cmd is not None and (self._stale(self._steps_without_command, cmd[2], now, "watchdog.command_timeout",
                                                 self.command_timeout) or self._answers_old(now))
        if stale:
            self.stale_steps += counted
            if not self.stop.engaged:       # named once (a graph query), as the stop latches
                topic = self._inputs_subs[0].topic_name
                self.engage_stop(f"torque commands stale: {stale} on {topic} from {trust.publishers_of(self, topic)}")
        heard = self._patient_heard      # the patient emulator lost in a trial: its result would not be the experiment's
        if heard is not None and counted:
            self._patient_heard = heard = (heard[0] + 1, heard[1])
            stale = self._stale(*heard, now, "watchdog.patient_timeout", self.patient_timeout)
            if stale and not self.stop.engaged:
                self.engage_stop(f"patient inputs stale: {stale} from "
                                 f"{trust.publishers_of(self, topics.PATIENT_TORQUE)}")

    def _advance(self, tau_c) -> None:
        """One step under ``tau_c`` (N·m; a reset at a trial's t0), then the state and the sensors out."""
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
            self._check_speed()
        self.n += 1
        self.publish_state(stamp)
        self.publish_sensors(stamp, force, tau_i)
        self.progressed()

    def _check_speed(self) -> None:
        """A joint faster than ``protective_stop.velocity``: the plant's own protective stop, its hold on
        the state it measures now (the controller's fault hold arrives over the network, on older states)."""
        limit = self.values["protective_stop.velocity"]
        speed = max(abs(self.plant.dq[0]), abs(self.plant.dq[1]))
        if speed > limit and not self.stop.engaged:
            self.engage_stop(f"joint speed {speed:.1f} rad/s passed protective_stop.velocity = {limit:g} rad/s")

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

    def mode_counters(self) -> dict:
        return self.realtime_stats() | {"resets": self.resets}
