"""patient_emulator: publishes the patient's interaction — a joint torque (JointState effort) and a
force on the fingertip handle (WrenchStamped, base frame) — for every tick of the plant's state,
following the scenario's profile (constant, the Sect. 3.2 triangle, a replayed recording, or none)
plus the closed-loop terms of a virtual patient (:class:`aan_core.virtual_patient.PatientModel`: voluntary
movement, adaptation over trials, spasticity, fatigue, tremor), which read the state it answers.

Lockstep: the profile at the state's tick. Real time: at the phase since the trial manager's last
trial start (``trial_event``), on every state as it comes; between trials the next trial's profile
at phase 0; the session's end is the trial manager's ``session_end``.
"""
from __future__ import annotations

from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState
from rehab_interfaces.msg import TrialEvent

from aan_core import params as P
from aan_core.patient import joint_torque
from aan_core.virtual_patient import PatientModel
from rehab_runtime import msgs, runner, topics
from rehab_runtime.base import ByMode, GraphNode, LockstepNode, RealtimeNode


class PatientNode(GraphNode):
    """The patient emulator, either mode's (:data:`NODE` builds the class of its ``graph.mode``)."""

    def __init__(self, **kwargs):
        super().__init__(P.PATIENT, **kwargs)

    def configure(self):
        self.profile = self.scenario.patient
        self.model = PatientModel(self.profile, self.scenario.trial_period)
        self.pub_torque = self.create_publisher(JointState, topics.PATIENT_TORQUE, topics.GRAPH_QOS)
        self.pub_wrench = self.create_publisher(WrenchStamped, topics.PATIENT_WRENCH, topics.GRAPH_QOS)
        self._m_torque, self._m_wrench = JointState(), WrenchStamped()

    def waiting_for(self):
        return [] if self.done else [topics.JOINT_STATES]


class LockstepPatient(LockstepNode, PatientNode):
    """The patient on the ticks: the profile at the state's tick."""

    def configure(self):
        super().configure()
        self.next = 0                    # the tick whose state is due
        self.subscribe(JointState, topics.JOINT_STATES, self.state_callback)

    def state_callback(self, msg: JointState):
        n = self.input_tick(topics.JOINT_STATES, msg)
        if n is None:
            return
        # a closed-loop patient reads the state it answers (position and velocity)
        state = self.joint_vectors(topics.JOINT_STATES, msg, *(("position", "velocity") if self.model.active
                                                              else ("position",)))
        if state is None:
            return
        if n != self.next or self.done:
            self.reject(topics.JOINT_STATES, f"state for tick {n} where tick {self.next} was due")
            return
        self.next = n + 1
        i, j = self.ticks.trial_phase(n)
        last = j == self.ticks.N
        tau = self.model.at(i, j * self.scenario.dt, state[0], state[-1], 0.0 if last else self.scenario.dt,
                            self.ticks.ns(n))
        if last:
            self.model.end_trial()
        self.progressed()
        # wrench first: the plant steps once it holds all of a tick's inputs
        self.pub_wrench.publish(msgs.wrench(msg.header.stamp, "base", self.profile.handle_force, out=self._m_wrench))
        self.pub_torque.publish(msgs.joint_state(msg.header.stamp, self.names, effort=tau, out=self._m_torque))
        if n + 1 >= self.total_ticks:
            self.finish()


class RealtimePatient(RealtimeNode, PatientNode):
    """The patient on the clock: at the phase since the trial manager's last trial start."""

    def configure(self):
        super().configure()
        self.trial = 0                   # 0-based index of the running (or next) trial
        self.t0_ns = None                # its start (node clock ns); None: between trials
        self._last_ns = None             # the last state's stamp in this trial (fatigue's step)
        self.subscribe(JointState, topics.JOINT_STATES, self.rt_state)
        self.subscribe(TrialEvent, topics.TRIAL_EVENT, self.rt_event, topics.GRAPH_QOS)

    def rt_event(self, msg: TrialEvent):
        if msg.kind == TrialEvent.START and msg.period > 0.0 and msg.trial >= 1:
            self.trial, self.t0_ns = msg.trial - 1, msgs.ns_of(msg.t0)
        elif msg.kind in (TrialEvent.END, TrialEvent.ABORT):
            self.trial += msg.kind == TrialEvent.END
            self.t0_ns = None
            self._last_ns = None
            if msg.kind == TrialEvent.END:
                self.model.end_trial()
            else:
                self.model.abort()
            self.collect_garbage()
        elif msg.kind == TrialEvent.SESSION_END and not self.done:
            self.finish()

    def rt_state(self, msg: JointState):
        ns = msgs.ns_of(msg.header.stamp)
        if self.done or not self.fresh(topics.JOINT_STATES, ns):
            return
        t = 0.0 if self.t0_ns is None else max(0.0, (ns - self.t0_ns) / 1e9)
        if self.t0_ns is None or ns < self.t0_ns or not self.model.active:
            # between trials (and before a started trial's t0, when the robot resets to its start pose) the
            # closed-loop terms rest: the plan starts from the trial's first state, the start pose
            tau = joint_torque(self.profile, self.trial, t, self.scenario.trial_period, ns)
        else:
            state = self.joint_vectors(topics.JOINT_STATES, msg, "position", "velocity")
            if state is None:
                return
            h = 0.0 if self._last_ns is None else max(0.0, (ns - self._last_ns) / 1e9)
            self._last_ns = ns
            tau = self.model.at(self.trial, t, state[0], state[1], h, ns)
        self.progressed()
        self.pub_wrench.publish(msgs.wrench(msg.header.stamp, "base", self.profile.handle_force, out=self._m_wrench))
        self.pub_torque.publish(msgs.joint_state(msg.header.stamp, self.names, effort=tau, out=self._m_torque))


#: the patient emulator's factory: the class of its graph.mode
NODE = ByMode(P.PATIENT, LockstepPatient, RealtimePatient)


def main(args=None):
    return runner.run([NODE], args)


if __name__ == "__main__":
    raise SystemExit(main())
