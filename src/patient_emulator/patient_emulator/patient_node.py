"""patient_emulator: publishes the patient's interaction — a joint torque (JointState effort) and a
force on the fingertip handle (WrenchStamped, base frame) — for every tick of the plant's state,
following the scenario's profile (constant, the Sect. 3.2 triangle, a replayed recording, or none).
"""
from __future__ import annotations

from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState

from aan_core import params as P
from aan_core.patient import joint_torque
from rehab_runtime import msgs, runner, topics
from rehab_runtime.base import GraphNode


class PatientEmulatorNode(GraphNode):
    def __init__(self, **kwargs):
        super().__init__(P.PATIENT, **kwargs)
        self.profile = self.scenario.patient
        self.next = 0                    # the tick whose state is due
        q = topics.GRAPH_QOS
        self.pub_torque = self.create_publisher(JointState, topics.PATIENT_TORQUE, q)
        self.pub_wrench = self.create_publisher(WrenchStamped, topics.PATIENT_WRENCH, q)
        self._m_torque, self._m_wrench = JointState(), WrenchStamped()
        self.create_subscription(JointState, topics.JOINT_STATES, self.state_callback, q)

    def waiting_for(self):
        return [] if self.done else [topics.JOINT_STATES]

    def state_callback(self, msg: JointState):
        n = self.input_tick(topics.JOINT_STATES, msg)
        if n is None:
            return
        try:
            msgs.joint_vector(msg, self.names, "position")
        except msgs.Rejected as e:
            self.reject(topics.JOINT_STATES, str(e))
            return
        if not self.is_due(n, self.next) or self.done:
            self.reject(topics.JOINT_STATES, f"state for tick {n} where tick {self.next} was due")
            return
        self.next = n + 1
        i, j = self.ticks.trial_phase(n)
        tau = joint_torque(self.profile, i, j * self.scenario.dt, self.scenario.trial_period,
                           self.ticks.ns(n))
        self.progressed()
        # wrench first: the plant steps once it holds all of a tick's inputs
        self.pub_wrench.publish(msgs.wrench(msg.header.stamp, "base", self.profile.handle_force, out=self._m_wrench))
        self.pub_torque.publish(msgs.joint_state(msg.header.stamp, self.names, effort=tau, out=self._m_torque))
        if n + 1 >= self.total_ticks:
            self.finish()


def main(args=None):
    return runner.run([PatientEmulatorNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
