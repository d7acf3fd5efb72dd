"""The controller node in lockstep (``graph.mode: lockstep``): the impedance controller with trial-wise
stiffness updates (eq. 7) and the interaction factor w_i; by parameter the force-compensated law
(eq. 25) or the minimal AAN baseline (eq. 31). All equations are the core's
(:class:`aan_core.controller.AANController`).

Per tick n it needs the plant's state (and the observer's estimate when the law or w_i uses it);
a trial's first tick also waits until the previous trial is closed (its last measured interaction
torque has arrived), so that w_i is known. It publishes the torque command, K(t), and a summary at
the end of every trial.
"""
from __future__ import annotations

from sensor_msgs.msg import JointState

from aan_core.controller import AANController
from rehab_runtime import msgs, topics
from rehab_runtime.base import LockstepNode

from .common import ControllerNode


class LockstepController(LockstepNode, ControllerNode):
    """The controller on the ticks: a tick's command once its inputs are in, trials paced by the plant."""

    def configure(self):
        super().configure()
        for name, lockstep in (("command.shape", "joint_state"), ("interaction_factor.measured_source", "joint_torque")):
            if self.values[name] != lockstep:
                raise ValueError(f"parameter '{name}': {self.values[name]!r} needs graph.mode realtime "
                                 f"(lockstep takes {lockstep!r})")
        self.ctl = AANController(self.scenario)
        self.next = 0                      # next tick to command
        self.states: dict = {}             # tick → (q, dq)
        self.estimates: dict = {}          # tick → τ̂
        self.interactions: dict = {}       # tick → τ_i (measured)
        self.next_interaction = 0          # next tick whose interaction the core has seen
        self.pub_cmd = self.create_publisher(JointState, topics.COMMAND, topics.GRAPH_QOS)
        self._m_cmd = JointState()
        self.subscribe(JointState, topics.JOINT_STATES, self.state_callback)
        self.subscribe(JointState, topics.ESTIMATE, self.estimate_callback)
        self.subscribe(JointState, topics.INTERACTION, self.interaction_callback)

    # -- inputs ---------------------------------------------------------------------------------
    def _due_input(self, topic, msg, fields, store):
        """Tick and values of an input, or ``(None, None)`` (rejected, counted): a state or estimate
        only for the tick due, a measured interaction only for a commanded tick whose interaction is
        still missing. Never twice."""
        n = self.input_tick(topic, msg)
        if n is None:
            return None, None
        vals = self.joint_vectors(topic, msg, *fields)
        if vals is None:
            return None, None
        if len(fields) == 1:
            vals = vals[0]
        if topic == topics.INTERACTION:
            first, last = self.next_interaction, self.next - 1
        else:
            first = last = self.next
        if n < first or n > last or n in store or self.done:
            self.reject(topic, f"tick {n} outside the ticks due ({first}..{last})"
                        if n not in store else f"a second message for tick {n}")
            return None, None
        return n, vals

    def state_callback(self, msg: JointState):
        n, v = self._due_input(topics.JOINT_STATES, msg, ("position", "velocity"), self.states)
        if n is not None:
            self.states[n] = v + (msg.header.stamp,)
            self._advance()

    def estimate_callback(self, msg: JointState):
        if not self.use_estimate:
            return
        n, v = self._due_input(topics.ESTIMATE, msg, ("effort",), self.estimates)
        if n is not None:
            self.estimates[n] = v
            self._advance()

    def interaction_callback(self, msg: JointState):
        n, v = self._due_input(topics.INTERACTION, msg, ("effort",), self.interactions)
        if n is not None:
            self.interactions[n] = v
            self._advance()

    def waiting_for(self):
        if self.done:
            return []
        if self.next not in self.states:
            return [topics.INTERACTION] if self._interaction_behind() else [topics.JOINT_STATES]
        if self.use_estimate and self.next not in self.estimates:
            return [topics.ESTIMATE]
        return [topics.INTERACTION]

    def _interaction_behind(self):
        return self.next_interaction < self.next

    # -- the tick loop --------------------------------------------------------------------------
    def _advance(self):
        """Feed the measured interaction torques in tick order (they follow the commands; the last
        one of a trial closes it), then command the next tick once its inputs are in; repeat."""
        ctl, states, estimates, interactions = self.ctl, self.states, self.estimates, self.interactions
        trial_phase = self.ticks.trial_phase
        while not self.done:
            pending = self.next_interaction
            if pending < self.next and pending in interactions:
                ctl.observe_interaction(trial_phase(pending)[1], interactions.pop(pending))
                self.next_interaction = pending + 1
                if ctl.trial_complete:
                    self._close_trial()
                continue
            n = self.next
            if n not in states or (self.use_estimate and n not in estimates):
                return
            i, j = trial_phase(n)
            if j == 0 and i > 0 and ctl.trial != i:
                return              # previous trial not closed yet: w_i unknown
            if j == 0:
                self.apply_pending()
            q, dq, stamp = states.pop(n)
            hat = estimates.pop(n) if self.use_estimate else (0.0, 0.0)
            tau, K, s = ctl.command(j, q, dq, hat)
            self.pub_cmd.publish(msgs.joint_state(stamp, self.names, effort=tau, out=self._m_cmd))
            self.publish_stiffness(K, stamp)
            self.next = n + 1
            self.progressed()

    def _close_trial(self):
        # stamped with the trial's last tick (its measured interaction closed it): simulated time
        self.publish_summary(self.ctl.finish_trial().to_json(), self.scenario.trial_period,
                             self.stamp(self.next_interaction - 1))
        if len(self.summaries) == self.scenario.trials:
            self.finish()
