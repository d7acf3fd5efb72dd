"""What the plant's two classes share (:class:`RobotSimNode`): the robot (the core's RK4 :class:`~aan_core.robot_sim.RobotSim`),
its outputs, the patient's inputs and their checks, the protective stop, and the start once every reader
is matched."""
from __future__ import annotations

import math

from geometry_msgs.msg import WrenchStamped
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from aan_core import params as P
from aan_core.robot_sim import RobotSim, implausible_handle_force, implausible_patient_torque
from rehab_runtime import msgs, topics
from rehab_runtime.base import GraphNode
from rehab_runtime.robot_safety import RobotSafety


class RobotSimNode(RobotSafety, GraphNode):
    """The plant, either mode's: :class:`lockstep_robot_sim.LockstepRobotSim` or
    :class:`realtime_robot_sim.RealtimeRobotSim` (``robot_sim.NODE`` picks by ``graph.mode``)."""

    timeout_factor = 1.0
    observed_topics = (topics.DIAGNOSTICS, topics.TRIAL_EVENT,)

    def __init__(self, **kwargs):
        super().__init__(P.ROBOT_SIM, **kwargs)

    def configure(self):
        sc = self.scenario
        q0, dq0 = sc.initial_state
        self.plant = RobotSim(sc.robot, q0, dq0, sc.dt, self.values["limits.torque"])
        self.make_stop(self.plant.link, self.values["limits.torque"], self.scenario.dt)
        self.stop_steps = 0              # steps under the protective stop (real time counts them)
        self.reset_each_trial = sc["reset_each_trial"]
        self.command_timeout = self.values["watchdog.command_timeout"]   # s (real time's watchdog; fixed once configured)
        self.patient_timeout = self.values["watchdog.patient_timeout"]
        q = topics.GRAPH_QOS
        self.pub_clock = self.create_publisher(ClockMsg, topics.CLOCK, topics.CLOCK_QOS)
        self.pub_state = self.create_publisher(JointState, topics.JOINT_STATES,
                                               topics.qos_of(topics.JOINT_STATES, self.driver_state_qos()))
        self.pub_interaction = self.create_publisher(JointState, topics.INTERACTION, q)
        self.pub_wrench = self.create_publisher(WrenchStamped, topics.HANDLE_WRENCH, q)
        self._m_state, self._m_inter, self._m_wrench = JointState(), JointState(), WrenchStamped()
        self._m_clock = ClockMsg()
        self._inputs_subs = (self.command_subscription(),
                             self.subscribe(JointState, topics.PATIENT_TORQUE, self.patient_callback),
                             self.subscribe(WrenchStamped, topics.PATIENT_WRENCH, self.wrench_callback))
        self.n = -1                      # tick whose state was last published (-1: not started)
        self.applied = (0.0, 0.0)        # actuator torque over the step that led to the current state
        self.saturated_steps = 0
        self._start = self.create_timer(0.02, self._try_start, clock=self.steady)
        self._start_after = None
        self._t_start = None             # steady ns when tick 0 was published

    def driver_state_qos(self) -> bool:
        """Whether its joint_states go out as a ros2_control driver's (volatile)."""
        return False

    def command_subscription(self):
        """The subscription to the torque commands (JointState on ``torque_command``)."""
        return self.subscribe(JointState, topics.COMMAND, self.command_callback)

    def publish_sensors(self, stamp, force, tau_i) -> None:
        """The step's sensor readings: the handle F/T sensor (N) and the joint interaction torque (N·m)."""
        self.pub_wrench.publish(msgs.wrench(stamp, "base", force, out=self._m_wrench))
        self.pub_interaction.publish(msgs.joint_state(stamp, self.names, effort=tau_i, out=self._m_inter))

    # -- the protective stop (RobotSafety) ----------------------------------------------------------
    def held_state(self) -> tuple:
        """The robot's state now, bumpless from the actuator torque of the last step (steady ns)."""
        return self.plant.q, self.plant.dq, self.applied, self.steady.now().nanoseconds

    def _stop_torque(self):
        was = self.stop.standstill_at
        tau = self.stop.torque(self.plant.q, self.plant.dq, self.steady.now().nanoseconds)
        if was is None and self.stop.standstill_at is not None:
            self.safety_event("standstill", after=self.stop.figures()["standstill_after_s"], q=self.plant.q)
        return tau

    def deactivate(self) -> None:
        """Deactivated (lifecycle, or stopped by SIGINT/SIGTERM): the protective stop, latched (the
        robot holds; commands are ignored until it is active again, and the stop until
        safety_reset); then its topics fall silent."""
        if all(map(math.isfinite, self.plant.q + self.plant.dq)):      # not on a state that diverged
            self.engage_stop(f"the plant was {self.stop_cause()}")

    # -- start ----------------------------------------------------------------------------------
    def _try_start(self):
        # matched subscriptions (DDS), not the graph cache: a counted reader may not be matched yet
        if (any(sub.get_publisher_count() == 0 for sub in self._inputs_subs)
                or self.pub_state.get_subscription_count() < max(1, self.values["graph.state_subscribers"])
                or self._observers_missing()
                or self.pub_clock.get_subscription_count() < self.values["graph.recorders"]):
            return
        now = self.steady.now().nanoseconds
        if self._start_after is None:
            self._start_after = now + int(self.values["graph.start_delay"] * 1e9)
        if now < self._start_after:
            return
        self.start()

    def _observers_missing(self) -> bool:
        """Whether a reader the start waits for beyond the state's and the clock's is missing."""
        return False

    def start(self):
        """Publish tick 0 now (once every reader is matched; ``bench callbacks`` calls it directly)."""
        self._start.cancel()
        self.progressed()
        self._t_start = self.steady.now().nanoseconds
        self.begin()

    def begin(self) -> None:
        """The mode's start: tick 0's state out, the loop running."""
        raise NotImplementedError

    def waiting_for(self) -> list[str]:
        if self.done:
            return []
        if self.n < 0:
            return [t for t in (topics.COMMAND, topics.PATIENT_TORQUE, topics.PATIENT_WRENCH)
                    if self.count_publishers(t) == 0] or [topics.JOINT_STATES + " / " + topics.TRIAL_EVENT
                                                          + " subscribers"]
        return self.inputs_missing()

    def inputs_missing(self) -> list[str]:
        """Once started: the inputs it waits for (none: it runs on)."""
        return []

    # -- inputs ---------------------------------------------------------------------------------
    def _use_input(self, topic, msg, value_fn, *args) -> None:
        """Take one input message (``value_fn(msg, *args)`` is its value, or raises ``msgs.Rejected``)."""
        raise NotImplementedError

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

    # -- figures and parameters -------------------------------------------------------------------
    def counters(self) -> dict:
        c = super().counters() | {"saturated_steps": self.saturated_steps, "steps": self.n + 1} | self.mode_counters()
        if self.stop.count:
            c |= self.stop.figures() | {"protective_stop_steps": self.stop_steps}
        return c

    def mode_counters(self) -> dict:
        """The mode's own counters (real time: deadlines, latency, resets)."""
        return {}

    def wall_stats(self) -> dict:
        return {} if self._t_start is None else {"run_wall_s": (self.steady.now().nanoseconds - self._t_start) / 1e9}
