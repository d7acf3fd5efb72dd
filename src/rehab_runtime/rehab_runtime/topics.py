"""Topic names (all relative: a namespace per robot works, its clock included), types and QoS of the graph.

Every graph topic is reliable and keeps a deep history, so that no tick is lost in lockstep and the
recorder sees every message; ``TRANSIENT_LOCAL`` lets a node that joins late still get the first tick.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from aan_core import params as P

JOINT_STATES = "joint_states"                  # plant → observer, controller, patient (JointState)
PATIENT_TORQUE = "patient/joint_torque"        # patient → plant (JointState, effort)
PATIENT_WRENCH = "patient/handle_wrench"       # patient → plant (WrenchStamped): patient.handle_force
COMMAND = "torque_command"                     # controller → plant (JointState, effort)
COMMANDS = "commands"                          # controller → robot (Float64MultiArray): command.shape float64_multi_array
ESTIMATE = "interaction_torque_estimate"       # observer → controller (JointState, effort)
INTERACTION = "interaction_torque"             # plant → controller (JointState, effort): measured τ_i
HANDLE_WRENCH = "handle_wrench"                # plant (WrenchStamped): the handle F/T sensor
STIFFNESS = "stiffness"                        # controller (rehab_interfaces/StiffnessStamped), one per command
TRIAL_SUMMARY = "trial_summary"                # controller (rehab_interfaces/TrialSummary), per trial
TRIAL_EVENT = "trial_event"                    # lockstep: plant, real time: controller (rehab_interfaces/TrialEvent)
TRIAL_COMMAND = "trial_manager/command"         # operator, trial_action → controller, real time (rehab_interfaces/TrialCommand)
TRIAL_STATUS = "trial_status"                  # controller, real time (rehab_interfaces/TrialStatus, 10 Hz)
DIAGNOSTICS = "diagnostics"                    # every node (diagnostic_msgs/DiagnosticArray): counters
E_STOP = "e_stop"                              # anyone → every node (std_msgs/Bool): true latches the e-stop
SAFETY_RESET = "safety_reset"                  # operator → every node (std_msgs/Empty): releases e-stop and protective stop
SAFETY_EVENT = "safety_event"                  # every node (rehab_interfaces/SafetyEvent): protective stop/standstill/reset
CLOCK = "clock"                                # plant (rosgraph_msgs/Clock): simulated time, one per robot
#                                                 (/clock in the root namespace; a use_sim_time node of a
#                                                 namespaced robot remaps /clock to it: -r /clock:=/finger1/clock)
#: hidden topic (not recorded) where the recorder reports what it has written (diagnostic_msgs/
#: DiagnosticStatus, a key per topic: msgs.recorder_status / msgs.recorded_counts)
RECORDER_STATUS = "_bag_recorder/status"
#: s between the recorder's reports of its counts on RECORDER_STATUS
RECORDER_STATUS_PERIOD_S = 0.1

GRAPH_TOPICS = {
    JOINT_STATES: "sensor_msgs/msg/JointState",
    PATIENT_TORQUE: "sensor_msgs/msg/JointState",
    PATIENT_WRENCH: "geometry_msgs/msg/WrenchStamped",
    COMMAND: "sensor_msgs/msg/JointState",
    COMMANDS: "std_msgs/msg/Float64MultiArray",
    ESTIMATE: "sensor_msgs/msg/JointState",
    INTERACTION: "sensor_msgs/msg/JointState",
    HANDLE_WRENCH: "geometry_msgs/msg/WrenchStamped",
    STIFFNESS: "rehab_interfaces/msg/StiffnessStamped",
    TRIAL_SUMMARY: "rehab_interfaces/msg/TrialSummary",
    TRIAL_EVENT: "rehab_interfaces/msg/TrialEvent",
    TRIAL_STATUS: "rehab_interfaces/msg/TrialStatus",
    TRIAL_COMMAND: "rehab_interfaces/msg/TrialCommand",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    CLOCK: "rosgraph_msgs/msg/Clock",
    E_STOP: "std_msgs/msg/Bool",
    SAFETY_RESET: "std_msgs/msg/Empty",
    SAFETY_EVENT: "rehab_interfaces/msg/SafetyEvent",
}

#: each managed node's lifecycle transitions (rcl_lifecycle's ``~/transition_event``: reliable, volatile)
TRANSITION_EVENTS = {f"{n}/transition_event": "lifecycle_msgs/msg/TransitionEvent" for n in P.ALL_CORE}

#: the graph's own publishers of each graph topic (node names): anyone else is a stranger on the graph
PUBLISHERS = {
    JOINT_STATES: (P.ROBOT_SIM,), INTERACTION: (P.ROBOT_SIM,), HANDLE_WRENCH: (P.ROBOT_SIM,), TRIAL_EVENT: (P.ROBOT_SIM, P.CONTROLLER),
    CLOCK: (P.ROBOT_SIM,), PATIENT_TORQUE: (P.PATIENT,), PATIENT_WRENCH: (P.PATIENT,), ESTIMATE: (P.OBSERVER,),
    COMMAND: (P.CONTROLLER,), COMMANDS: (P.CONTROLLER,), TRIAL_STATUS: (P.CONTROLLER,), STIFFNESS: (P.CONTROLLER,), TRIAL_SUMMARY: (P.CONTROLLER,), DIAGNOSTICS: P.ALL_CORE,
    SAFETY_EVENT: P.ALL_CORE,
}
#: of those, the names only this project's graphs publish (joint_states, clock, diagnostics, commands,
#: stiffness and the plant's sensors are any robot driver's too): one under a namespace that is no robot of a
#: session is a forgery's or another graph's
GRAPH_NAMES = (TRIAL_SUMMARY, TRIAL_EVENT, TRIAL_STATUS, SAFETY_EVENT, COMMAND, ESTIMATE, PATIENT_TORQUE, PATIENT_WRENCH)
#: of those, the publisher that is the graph's own only in one graph.mode (the other's stays silent)
MODE_PUBLISHERS = {TRIAL_EVENT: {"lockstep": (P.ROBOT_SIM,), "realtime": (P.CONTROLLER,)}}


def own_publishers(topic: str, mode: str | None = None) -> tuple:
    """The graph's own publishers (node names) of ``topic`` in ``mode`` (None: in either mode)."""
    if mode is not None and topic in MODE_PUBLISHERS:
        return MODE_PUBLISHERS[topic][mode]
    return PUBLISHERS.get(topic, ())


#: operators' topics: anyone may publish (an e-stop button, a therapist's UI); the graph only listens
OPERATOR_TOPICS = (TRIAL_COMMAND, E_STOP, SAFETY_RESET)

# Deep enough that a burst never overwrites an unread sample (a session sends ~10 per tick).
GRAPH_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# /clock: rclpy's own time source subscribes with its default QoS (volatile); keep it compatible. As
# deep as the rest: a reliable KEEP_LAST writer drops samples its slowest reader has not acknowledged.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


#: Real time, the plant in ros2_control shape: joint_states as joint_state_broadcaster offers it
#: (reliable, volatile). Deeper than rclcpp's default 10: a reliable KEEP_LAST writer drops what a slow
#: reader (the recorder) has not acknowledged yet. Every other graph publisher offers GRAPH_QOS in both
#: modes: transient local serves a reader of any durability (a volatile one gets no history).
DRIVER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


#: trial manager commands, e-stop and reset: reliable, volatile (an old command must not replay to a
#: restarted node; a volatile reader matches publishers of either durability)
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def input_qos(reliability: str) -> QoSProfile:
    """Real time: the QoS of a subscription to a robot's topic: volatile, depth 10, ``reliability``
    (``inputs.reliability``: best_effort matches reliable and best-effort publishers alike)."""
    rel = ReliabilityPolicy.BEST_EFFORT if reliability == "best_effort" else ReliabilityPolicy.RELIABLE
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=rel,
                      durability=DurabilityPolicy.VOLATILE)


def qos_of(topic: str, driver_shaped: bool = False) -> QoSProfile:
    """The QoS the graph's publisher of ``topic`` (a name of :data:`GRAPH_TOPICS`) offers;
    ``driver_shaped``: the plant stands in for a ros2_control robot (real time, ``command.shape``
    float64_multi_array). A leading '/' (the name in the root namespace) is the same topic."""
    topic = topic.lstrip("/")
    if topic == CLOCK:
        return CLOCK_QOS
    if topic in OPERATOR_TOPICS:
        return COMMAND_QOS
    return DRIVER_QOS if driver_shaped and topic == JOINT_STATES else GRAPH_QOS
