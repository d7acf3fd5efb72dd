"""robot_sim_node: the plant. Integrates the two-link robot with the core's RK4, owns simulated
time (publishes /clock), resets the robot at trial starts and publishes its state.

Lockstep (``graph.mode: lockstep``): tick n's state is published, then the plant waits for tick n's
torque command and patient inputs, steps, and publishes tick n + 1: deterministic under any load.
Real time: from the first command on, a steady-clock timer steps at 1/dt with the latest inputs
(zero-order hold); a command older than ``graph.command_timeout`` is stale and zero torque is
applied. Latency of the state → command loop and missed deadlines are measured.
"""
from __future__ import annotations

from collections import deque

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from aan_core import params as P
from aan_core.plant import (
    DivergenceError,
    Plant,
    check_finite,
    implausible_handle_force,
    implausible_patient_torque,
    integrates_at,
)
from rehab_runtime import msgs, runner, topics
from rehab_runtime.base import GraphNode


class RobotSimNode(GraphNode):
    timeout_factor = 1.0
    observed_topics = (topics.DIAGNOSTICS, topics.TRIAL_EVENT,)

    def __init__(self, **kwargs):
        super().__init__(P.PLANT, **kwargs)
        sc = self.scenario
        q0, dq0 = sc.initial_state
        self.plant = Plant(sc.robot, q0, dq0, sc.dt, self.values["limits.torque"])
        self.reset_each_trial = sc["reset_each_trial"]
        self.command_timeout = self.values["graph.command_timeout"]
        q = topics.GRAPH_QOS
        self.pub_clock = self.create_publisher(ClockMsg, topics.CLOCK, topics.CLOCK_QOS)
        self.pub_state = self.create_publisher(JointState, topics.JOINT_STATES, q)
        self.pub_interaction = self.create_publisher(JointState, topics.INTERACTION, q)
        self.pub_wrench = self.create_publisher(WrenchStamped, topics.HANDLE_WRENCH, q)
        self.pub_event = self.create_publisher(DiagnosticStatus, topics.TRIAL_EVENT, q)
        self._m_state, self._m_inter, self._m_wrench = JointState(), JointState(), WrenchStamped()
        self._m_clock = ClockMsg()
        self._stamp = None               # stamp of tick self.n (one Time per tick, shared by its messages)
        self._inputs_subs = (self.create_subscription(JointState, topics.COMMAND, self.command_callback, q),
                             self.create_subscription(JointState, topics.PATIENT_TORQUE, self.patient_callback, q),
                             self.create_subscription(WrenchStamped, topics.PATIENT_WRENCH, self.wrench_callback, q))
        # post-set: runs only once the schema's check (an on-set callback) has accepted the value
        self.add_post_set_parameters_callback(self._on_limits)
        self.n = -1                      # tick whose state was last published (-1: not started)
        self.applied = (0.0, 0.0)        # actuator torque over the step that led to the current state
        self.inputs: dict = {}           # lockstep: tick n's inputs by topic
        self.latest = {topics.COMMAND: None, topics.PATIENT_TORQUE: None, topics.PATIENT_WRENCH: None}
        self.saturated_steps = 0
        self.stale_steps = 0
        self.missed = 0
        self.latency_ns: list[int] = []
        self._sent_at: deque = deque(maxlen=1000)   # (tick, steady ns) of published states
        self._start = self.create_timer(0.02, self._try_start, clock=self.steady)
        self._start_after = None
        self._t_start = None             # steady ns when tick 0 was published
        self._rt_timer = None

    # -- start ----------------------------------------------------------------------------------
    def _try_start(self):
        # matched subscriptions (DDS), not the graph cache: a counted reader may not be matched yet
        if (any(sub.get_publisher_count() == 0 for sub in self._inputs_subs)
                or self.pub_state.get_subscription_count() < max(1, self.values["graph.state_subscribers"])
                or self.pub_event.get_subscription_count() < self.values["graph.observers"]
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
        self.publish_tick(0)

    def waiting_for(self) -> list[str]:
        if self.done:
            return []
        if self.mode != "lockstep" and self.n >= 0:
            return [topics.COMMAND] if self._rt_timer is None else []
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
            self.pub_event.publish(msgs.status("trial_event", "start", {"trial": i + 1, "tick": n}))
        self.pub_state.publish(msgs.joint_state(stamp, self.names, self.plant.q, self.plant.dq, self.applied,
                                              out=self._m_state))
        if self.mode == "realtime":
            self._sent_at.append((n, self.steady.now().nanoseconds))
        self._m_clock.clock = stamp
        self.pub_clock.publish(self._m_clock)

    def _step(self, tau_c, tau_joint, force):
        """Apply tick ``self.n``'s inputs: saturate, integrate (or reset), publish the next state, then
        tick n's sensor readings (the handle F/T sensor, the joint interaction torque)."""
        n, stamp = self.n, self._stamp
        i, j = self.ticks.trial_phase(n)
        tau_i = self.plant.interaction(tau_joint, force)
        if integrates_at(j, self.N, self.reset_each_trial):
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
        self.pub_wrench.publish(msgs.wrench(stamp, "handle", force, out=self._m_wrench))
        self.pub_interaction.publish(msgs.joint_state(stamp, self.names, effort=tau_i, out=self._m_inter))
        if last:
            self.pub_event.publish(msgs.status("trial_event", "session_end", self.counters() | {"tick": n}))
            self.finish()
            if self._rt_timer:
                self._rt_timer.cancel()

    # -- inputs ---------------------------------------------------------------------------------
    def _use_input(self, topic, msg, value_fn, *args):
        """Take one input message: its tick and ``value_fn(msg, *args)``, or reject and count it.
        Lockstep keeps it for the step of the current tick; real time keeps the latest."""
        tick = self.input_tick(topic, msg)
        if tick is None:
            return
        try:
            value = value_fn(msg, *args)
        except msgs.Rejected as e:
            self.reject(topic, str(e))
            return
        if self.mode == "realtime":
            if topic == topics.COMMAND:
                for t, sent in self._sent_at:
                    if t == tick:
                        self.latency_ns.append(self.steady.now().nanoseconds - sent)
                        break
            self.latest[topic] = (tick, value)
            if self._rt_timer is None and topic == topics.COMMAND and self.n >= 0:
                self.progressed()
                self._rt_timer = self.create_timer(self.scenario.dt, self.realtime_step, clock=self.steady)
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
    def realtime_step(self):
        if self.done or self.error:
            return
        n = self.n
        cmd = self.latest[topics.COMMAND]
        if cmd is None or cmd[0] != n:
            self.missed += 1
        limit_ticks = self.command_timeout / self.scenario.dt
        if cmd is None or n - cmd[0] > limit_ticks:
            tau_c = (0.0, 0.0)
            self.stale_steps += 1
            if cmd is not None:
                self.get_logger().warning(f"stale torque command (tick {cmd[0]} at tick {n}): applying zero torque",
                                          throttle_duration_sec=1.0)
        else:
            tau_c = cmd[1]
        pt, pw = self.latest[topics.PATIENT_TORQUE], self.latest[topics.PATIENT_WRENCH]
        self._step(tau_c, pt[1] if pt else (0.0, 0.0), pw[1] if pw else (0.0, 0.0))

    def realtime_stats(self) -> dict:
        lat = sorted(self.latency_ns)
        pick = lambda q: lat[min(len(lat) - 1, int(q * len(lat)))] / 1e6 if lat else None
        steps = max(1, self.n + 1)
        return {"missed": self.missed, "missed_fraction": self.missed / steps,
                "stale_steps": self.stale_steps, "latency_ms_p50": pick(0.5), "latency_ms_p99": pick(0.99),
                "latency_samples": len(lat)}

    def counters(self) -> dict:
        c = super().counters() | {"saturated_steps": self.saturated_steps, "steps": self.n + 1}
        if self.mode == "realtime":
            c |= self.realtime_stats()
        return c

    def wall_stats(self) -> dict:
        return {} if self._t_start is None else {"run_wall_s": (self.steady.now().nanoseconds - self._t_start) / 1e9}

    def _on_limits(self, params):
        for p in params:
            if p.name == "graph.command_timeout":
                self.command_timeout = p.value


def main(args=None):
    return runner.run([RobotSimNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
