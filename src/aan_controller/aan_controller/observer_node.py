"""force_observer: the momentum-based Kalman interaction-torque observer (eqs. 17-24, corrected).

Lockstep: on the plant's state of tick n (whose effort is the torque applied over the step n−1 → n)
it advances the estimate with tick n−1's state and that torque, exactly as the offline runner does,
and publishes τ̂_i of tick n. A robot reset at a trial start re-initialises the momentum estimate.

Real time: the same on every state as a driver sends it (any joints, stamps on the node clock), over
the step between the two states' stamps (their spacing jitters; a gap longer than ``watchdog.max_age``
restarts the momentum, as does the first state of a trial, from ``trial_event`` start's ``t0_ns``); the session's end is the
trial manager's ``session_end`` event.
"""
from __future__ import annotations

from sensor_msgs.msg import JointState
from rehab_interfaces.msg import TrialEvent

from aan_core import params as P
from aan_core.observer import ForceObserver
from aan_core.robot import link_constants
from rehab_runtime import msgs, runner, topics
from rehab_runtime.base import ByMode, GraphNode, LockstepNode, RealtimeNode


class ObserverNode(GraphNode):
    """The observer node, either mode's (:data:`NODE` builds the class of its ``graph.mode``)."""

    def __init__(self, **kwargs):
        super().__init__(P.OBSERVER, **kwargs)

    def configure(self):
        sc = self.scenario
        self.obs = ForceObserver(link_constants(sc.robot), sc.observer, sc.dt)
        self.reset_each_trial = sc["reset_each_trial"]
        self.prev = None                  # (tick or stamp ns, q, dq) of the last state used
        self.pub = self.create_publisher(JointState, topics.ESTIMATE, topics.GRAPH_QOS)
        self._m = JointState()

    def waiting_for(self):
        return [] if self.done else [topics.JOINT_STATES]


class LockstepObserver(LockstepNode, ObserverNode):
    """The observer on the ticks: tick n's estimate from tick n − 1's state and torque."""

    def configure(self):
        super().configure()
        self.subscribe(JointState, topics.JOINT_STATES, self.state_callback)

    def state_callback(self, msg: JointState):
        n = self.input_tick(topics.JOINT_STATES, msg)
        if n is None:
            return
        state = self.joint_vectors(topics.JOINT_STATES, msg, "position", "velocity", "effort")
        if state is None:
            return
        q, dq, applied = state
        expected = 0 if self.prev is None else self.prev[0] + 1
        if n != expected or self.done:
            self.reject(topics.JOINT_STATES, f"state for tick {n} where tick {expected} was due")
            return
        i, j = self.ticks.trial_phase(n)
        if self.prev is None or (j == 0 and self.reset_each_trial):
            # first state, or the robot was reset: the momentum jumps, restart p̂ (keep τ̂)
            self.obs.reset(q, dq, (0.0, 0.0) if self.prev is None else None)
        else:
            self.obs.update(self.prev[1], self.prev[2], applied)
        self.prev = (n, q, dq)
        self.progressed()
        self.pub.publish(msgs.joint_state(msg.header.stamp, self.names, effort=self.obs.estimate, out=self._m))
        if n + 1 >= self.total_ticks:
            self.finish()


class RealtimeObserver(RealtimeNode, ObserverNode):
    """The observer on the clock: on every state as it comes, over the step between the stamps."""

    def configure(self):
        super().configure()
        self.gaps = 0                     # states skipped (lost or overtaken)
        self.restart_at = None            # ns: the first state from then on restarts the momentum (a reset)
        self.subscribe(JointState, topics.JOINT_STATES, self.rt_state)
        self.subscribe(TrialEvent, topics.TRIAL_EVENT, self.rt_event, topics.GRAPH_QOS)

    def rt_state(self, msg: JointState):
        ns = msgs.ns_of(msg.header.stamp)
        if self.done or not self.fresh(topics.JOINT_STATES, ns):
            return
        state = self.joint_vectors(topics.JOINT_STATES, msg, "position", "velocity", "effort")
        if state is None:
            return
        q, dq, applied = state
        if self.prev is not None and ns <= self.prev[0]:
            self.reject(topics.JOINT_STATES, f"stamp {ns} ns is not after the last state's ({self.prev[0]} ns)")
            return
        restart = self.restart_at is not None and ns >= self.restart_at
        if self.prev is None or restart or ns - self.prev[0] > self._max_age_ns:
            if self.prev is not None and not restart:
                self.gaps += 1
            self.obs.reset(q, dq, (0.0, 0.0) if self.prev is None else None)
            self.restart_at = None
        else:
            # the effort of a state is the torque applied up to it: held over the step that led there
            self.obs.update(self.prev[1], self.prev[2], applied, dt=(ns - self.prev[0]) / 1e9)
        self.prev = (ns, q, dq)
        self.progressed()
        self.pub.publish(msgs.joint_state(msg.header.stamp, self.names, effort=self.obs.estimate, out=self._m))

    def rt_event(self, msg: TrialEvent):
        if msg.kind == TrialEvent.START and msg.period > 0.0 and self.reset_each_trial:
            self.restart_at = msgs.ns_of(msg.t0)
        elif msg.kind in (TrialEvent.END, TrialEvent.ABORT):
            self.collect_garbage()
        elif msg.kind == TrialEvent.SESSION_END and not self.done:
            self.finish()

    def counters(self) -> dict:
        return super().counters() | {"gaps": self.gaps}


#: the observer node's factory: the class of its graph.mode
NODE = ByMode(P.OBSERVER, LockstepObserver, RealtimeObserver)


def main(args=None):
    return runner.run([NODE], args)


if __name__ == "__main__":
    raise SystemExit(main())
