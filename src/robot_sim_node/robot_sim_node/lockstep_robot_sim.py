"""The plant in lockstep (``graph.mode: lockstep``): tick n's state is published, then the plant waits
for tick n's torque command and patient inputs, steps, and publishes tick n + 1: deterministic under
any load. It publishes /clock (simulated time) and the trial events; an e-stop latches the protective
stop (held trials are not the scenario's: the session fails)."""
from __future__ import annotations

from rehab_interfaces.msg import TrialEvent

from aan_core.robot_sim import DivergenceError, check_finite, integrates_at
from rehab_runtime import msgs, topics, typed
from rehab_runtime.base import LockstepNode

from .common import RobotSimNode


class LockstepRobotSim(LockstepNode, RobotSimNode):
    """The plant on the ticks: it owns simulated time and the trials' boundaries."""

    def configure(self):
        super().configure()
        self.pub_event = self.create_publisher(TrialEvent, topics.TRIAL_EVENT, topics.GRAPH_QOS)
        self.inputs: dict = {}           # tick n's inputs by topic

    def command_subscription(self):
        if self.values["command.shape"] != "joint_state":
            raise ValueError("parameter 'command.shape': 'float64_multi_array' needs graph.mode realtime "
                             "(lockstep takes 'joint_state')")
        return super().command_subscription()

    def _observers_missing(self) -> bool:
        return self.pub_event.get_subscription_count() < self.values["graph.observers"]

    def begin(self) -> None:
        self.publish_tick(0)

    def inputs_missing(self) -> list[str]:
        return [t for t in (topics.COMMAND, topics.PATIENT_TORQUE, topics.PATIENT_WRENCH) if t not in self.inputs]

    def publish_tick(self, n: int):
        """Publish tick ``n``'s state (then /clock): the message the whole loop waits on goes first."""
        self.n = n
        i, j = self.ticks.trial_phase(n)
        self._stamp = stamp = self.stamp(n)
        if j == 0:
            self.pub_event.publish(typed.event_msg("start", msgs.ns_of(stamp), trial=i + 1, tick=n))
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
                self.fail(str(e))
                return
        else:
            self.plant.reset()
            self.applied = (0.0, 0.0)
        if j == self.N:
            self.pub_event.publish(typed.event_msg("end", msgs.ns_of(stamp), trial=i + 1, tick=n))
        last = n + 1 >= self.total_ticks
        if not last:
            self.publish_tick(n + 1)
        self.publish_sensors(stamp, force, tau_i)
        if last:
            self.pub_event.publish(typed.event_msg("session_end", msgs.ns_of(stamp), tick=n, counters=self.counters()))
            if self.stop.count:      # lockstep: held trials are not the scenario's, whoever runs the graph
                self.fail(f"the robot was held during the session ({self.stop.count} protective stop(s), the "
                          f"last: {self.stop.reason or 'released since'}): its trials are not the scenario's")
            else:
                self.finish()

    def _use_input(self, topic, msg, value_fn, *args):
        """Take one input message: its tick and ``value_fn(msg, *args)``, or reject and count it;
        kept for the step of the current tick, which runs once all three are in."""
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
