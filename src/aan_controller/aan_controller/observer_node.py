"""force_observer: the momentum-based Kalman interaction-torque observer (eqs. 17-24, corrected).

On the plant's state of tick n (whose effort is the torque applied over the step n−1 → n) it
advances the estimate with tick n−1's state and that torque, exactly as the offline runner does,
and publishes τ̂_i of tick n. A robot reset at a trial start re-initialises the momentum estimate.
"""
from __future__ import annotations

from sensor_msgs.msg import JointState

from aan_core import params as P
from aan_core.observer import ForceObserver
from aan_core.robot import link_constants
from rehab_runtime import msgs, runner, topics
from rehab_runtime.base import GraphNode


class ForceObserverNode(GraphNode):
    def __init__(self, **kwargs):
        super().__init__(P.OBSERVER, **kwargs)
        sc = self.scenario
        self.obs = ForceObserver(link_constants(sc.robot), sc.observer, sc.dt)
        self.reset_each_trial = sc["reset_each_trial"]
        self.prev = None                  # (tick, q, dq) of the last state used
        self.gaps = 0                     # real time: states skipped (lost or overtaken)
        self.pub = self.create_publisher(JointState, topics.ESTIMATE, topics.GRAPH_QOS)
        self._m = JointState()
        self.create_subscription(JointState, topics.JOINT_STATES, self.state_callback, topics.GRAPH_QOS)

    def waiting_for(self):
        return [] if self.done else [topics.JOINT_STATES]

    def state_callback(self, msg: JointState):
        n = self.input_tick(topics.JOINT_STATES, msg)
        if n is None:
            return
        try:
            q = msgs.joint_vector(msg, self.names, "position")
            dq = msgs.joint_vector(msg, self.names, "velocity")
            applied = msgs.joint_vector(msg, self.names, "effort")
        except msgs.Rejected as e:
            self.reject(topics.JOINT_STATES, str(e))
            return
        expected = 0 if self.prev is None else self.prev[0] + 1
        if not self.is_due(n, expected) or self.done:
            self.reject(topics.JOINT_STATES, f"state for tick {n} where tick {expected} was due")
            return
        late = n > expected          # real time: a state was lost; count it, restart the momentum
        if late:
            self.gaps += 1
        i, j = self.ticks.trial_phase(n)
        if self.prev is None or late or (j == 0 and self.reset_each_trial):
            # first state, or the robot was reset: the momentum jumps, restart p̂ (keep τ̂)
            self.obs.reset(q, dq, (0.0, 0.0) if self.prev is None else None)
        else:
            self.obs.update(self.prev[1], self.prev[2], applied)
        self.prev = (n, q, dq)
        self.progressed()
        self.pub.publish(msgs.joint_state(msg.header.stamp, self.names, effort=self.obs.estimate, out=self._m))
        if n + 1 >= self.total_ticks:
            self.finish()

    def counters(self) -> dict:
        return super().counters() | ({"gaps": self.gaps} if self.mode != "lockstep" else {})


def main(args=None):
    return runner.run([ForceObserverNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
