"""The graph's nodes as managed (lifecycle) nodes, driven by a manager written here with rclpy and
lifecycle_msgs only: the transitions in order, a lockstep graph brought up by them equal to offline,
a refused configure that names the parameter, a deactivated controller whose last command is its
protective stop and that publishes nothing after it, an inactive plant that ignores commands."""
from __future__ import annotations

import math

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from lifecycle_msgs.msg import Transition, TransitionEvent
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rehab_interfaces.msg import SafetyEvent, TrialStatus
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from aan_core import params as P
from aan_core import scenario
from rehab_bringup import inprocess
from rehab_runtime import msgs, typed

from helpers import SHORT, assert_equal_to_offline, gravity, wait_until

pytestmark = pytest.mark.ros

CONFIGURE, ACTIVATE, DEACTIVATE = (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE,
                                   Transition.TRANSITION_DEACTIVATE)


class Manager:
    """A lifecycle manager of its own: ChangeState/GetState clients and every node's transition_event."""

    def __init__(self, ros, names):
        self.ros = ros
        self.node = ros.node("test_lifecycle_manager")
        self.change = {n: self.node.create_client(ChangeState, f"/{n}/change_state") for n in names}
        self.get = {n: self.node.create_client(GetState, f"/{n}/get_state") for n in names}
        self.events: dict = {n: [] for n in names}
        subs = [self.node.create_subscription(TransitionEvent, f"/{n}/transition_event",
                                              lambda m, n=n: self.events[n].append((m.start_state.label,
                                                                                    m.goal_state.label)), 10)
                for n in names]
        # volatile: the events are heard only once this subscription has matched each node's publisher
        wait_until(lambda: all(c.service_is_ready() for c in self.change.values())
                   and all(s.get_publisher_count() for s in subs), 10.0, ros.spin, "services and transition_event")

    def call(self, client, req):
        fut = client.call_async(req)
        wait_until(fut.done, 10.0, self.ros.spin, "a lifecycle service's answer")
        return fut.result()

    def transition(self, name, tid) -> bool:
        return self.call(self.change[name], ChangeState.Request(transition=Transition(id=tid))).success

    def state(self, name) -> str:
        return self.call(self.get[name], GetState.Request()).current_state.label


def _build(ros, sc, extra, nodes=inprocess.graph.NODES):
    built = inprocess.build_graph(sc, context=ros.context, nodes=nodes, extra={"graph.autostart": False} | extra)
    for n in built.values():
        ros.add(n)
    return built


def test_the_transitions_in_order_bring_up_a_lockstep_graph_equal_to_offline(ros):
    sc = scenario.load("paper-3.3", SHORT)          # the observer in the loop: every node matters
    nodes = _build(ros, sc, {})
    m = Manager(ros, nodes)
    assert {n: m.state(n) for n in nodes} == {n: "unconfigured" for n in nodes}
    for n in nodes:
        assert m.transition(n, CONFIGURE), n
    assert {n: m.state(n) for n in nodes} == {n: "inactive" for n in nodes}
    assert nodes[P.ROBOT_SIM].n == -1, "an inactive plant started"
    order = (P.OBSERVER, P.PATIENT, P.CONTROLLER, P.ROBOT_SIM)
    for n in order:
        assert m.transition(n, ACTIVATE), n
    assert {n: m.state(n) for n in nodes} == {n: "active" for n in nodes}
    wait_until(lambda: all(n.done for n in nodes.values()) or any(n.error for n in nodes.values()), 60.0,
               ros.spin, "the end of the session")
    assert not any(n.error for n in nodes.values()), {k: n.error for k, n in nodes.items()}
    assert_equal_to_offline(inprocess.summary(sc, nodes, "lockstep"), sc)
    want = [("unconfigured", "configuring"), ("configuring", "inactive"),
            ("inactive", "activating"), ("activating", "active")]
    wait_until(lambda: all(len(e) == 4 for e in m.events.values()), 5.0, ros.spin, "every transition_event")
    assert m.events == {n: want for n in nodes}
    assert all(n.ignored == {} for n in nodes.values())


@pytest.mark.parametrize("node, extra, named", [
    (P.CONTROLLER, {"command.shape": "float64_multi_array"}, "'command.shape'"),      # the node's own check
    (P.CONTROLLER, {"interaction_factor.initial": 0.9, "interaction_factor.max": 0.8}, "interaction_factor"),
    (P.ROBOT_SIM, {"dt": 0.003}, "trial_period"),                                          # the scenario's cross-checks
])
def test_a_refused_configure_names_the_parameter_and_leaves_the_node_unconfigured(ros, node, extra, named):
    sc = scenario.load("paper-3.1a", SHORT)
    built = _build(ros, sc, extra, nodes=(node,))
    said = []
    ros.node("diagnostics_reader").create_subscription(
        DiagnosticArray, "/diagnostics", lambda a: said.extend((s.level, s.message) for s in a.status),
        QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL))     # the graph's diagnostics keep history
    m = Manager(ros, built)
    assert not m.transition(node, CONFIGURE)
    assert m.state(node) == "unconfigured"
    wait_until(lambda: said, 5.0, ros.spin, "the refusal on /diagnostics")
    level, text = said[-1]
    assert level == DiagnosticStatus.ERROR and "refused to configure" in text and named in text, said
    assert built[node].refusal == text


def test_a_refused_configure_with_autostart_stops_the_node_with_the_reason(ros):
    sc = scenario.load("paper-3.1a", SHORT)
    with pytest.raises(ValueError, match="'command.shape'"):
        inprocess.build_graph(sc, context=ros.context, nodes=(P.CONTROLLER,),
                              extra={"command.shape": "float64_multi_array"})


RT = {"dt": 0.005, "trial_period": 2.0, "trials": 2, "metrics.sample_period": 0.005}
RT_RUN = {"graph.mode": "realtime", "watchdog.command_timeout": 0.2, "watchdog.state_timeout": 0.3, "graph.linger": 0.5,
          "graph.max_missed_fraction": 1.0}


@pytest.mark.alone
def test_a_deactivated_controller_sends_its_protective_stop_last_and_then_nothing(ros):
    sc = scenario.load("paper-3.1a", RT)
    nodes = _build(ros, sc, RT_RUN)
    ctl, plant = nodes[P.CONTROLLER], nodes[P.ROBOT_SIM]
    probe = ros.node("probe")
    states, commands, safety, status = {}, [], [], []
    probe.create_subscription(JointState, "/joint_states", lambda s: states.setdefault(      # reliable: every state
        msgs.ns_of(s.header.stamp), (tuple(s.position), tuple(s.velocity))), 1000)
    probe.create_subscription(JointState, "/torque_command",
                              lambda c: commands.append((msgs.ns_of(c.header.stamp), tuple(c.effort))), 100)
    probe.create_subscription(SafetyEvent, "/safety_event",
                              lambda e: safety.append((typed.SAFETY_NAMES[e.kind], typed.safety_dict(e))), 100)
    probe.create_subscription(TrialStatus, "/trial_status", lambda s: status.append(typed.status_dict(s)), 10)
    m = Manager(ros, nodes)
    for n in nodes:
        assert m.transition(n, CONFIGURE), n
    for n in (P.OBSERVER, P.PATIENT, P.CONTROLLER, P.ROBOT_SIM):
        assert m.transition(n, ACTIVATE), n
    wait_until(lambda: any(s["state"] == "running" and (s["phase_s"] or 0) > 0.3 for s in status), 30.0, ros.spin,
               "trial 1 running")
    assert m.transition(P.CONTROLLER, DEACTIVATE)
    assert m.state(P.CONTROLLER) == "inactive"
    sent = dict(ctl.published)
    # the robot's own check takes over: the plant latches its stop once commands are stale
    wait_until(lambda: any(k == "protective_stop" and v["node"] == "/robot_sim" for k, v in safety), 10.0,
               ros.spin, "the plant's protective stop")
    ignored = ctl.ignored.get("joint_states", 0)
    wait_until(lambda: ctl.ignored.get("joint_states", 0) > ignored + 20, 10.0, ros.spin,
               "states the inactive controller ignores")
    assert ctl.published == sent, "the deactivated controller published"
    assert len(commands) == sent["/torque_command"], "a command sent before the deactivation did not arrive"
    own = next(v for k, v in safety if k == "protective_stop" and v["node"] == "/aan_controller")
    assert "deactivated" in own["reason"]
    plant_stop = next(v for k, v in safety if k == "protective_stop" and v["node"] == "/robot_sim")
    assert "stale" in plant_stop["reason"], plant_stop
    # its last command: the hold G(q) + K_s (q_s − q) − D_s q̇ at the last state it answered
    stamp, tau = commands[-1]
    assert stamp in states, "the state the last command answers was not heard"
    q, dq = states[stamp]
    g = gravity(sc.robot, q)
    k, d = sc.values["protective_stop.stiffness"], sc.values["protective_stop.damping"]
    q_s = own["pose"]
    assert tau == pytest.approx([g[j] + k[j] * (q_s[j] - q[j]) - d[j] * dq[j] for j in range(2)], abs=1e-9)
    assert plant.stop.engaged


@pytest.mark.alone
def test_an_inactive_plant_ignores_commands_and_holds_the_robot(ros):
    sc = scenario.load("paper-3.1a", RT | {"initial.q": [0.6, 0.4], "initial.dq": [0.0, 0.0]})
    nodes = _build(ros, sc, RT_RUN | {"graph.state_subscribers": 1}, nodes=(P.ROBOT_SIM,))
    plant = nodes[P.ROBOT_SIM]
    robot = ros.node("foreign_driver_side")
    cmd = robot.create_publisher(JointState, "/torque_command", 10)
    pt = robot.create_publisher(JointState, "/patient/joint_torque", 10)
    robot.create_publisher(WrenchStamped, "/patient/handle_wrench", 10)   # the plant starts once every input has one
    states = []
    robot.create_subscription(JointState, "/joint_states", lambda s: states.append(
        (tuple(s.position), tuple(s.velocity))), QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
    push = JointState(name=["joint1", "joint2"], effort=[5.0, 5.0])

    def send_for(ticks, stepping=False):
        """``ticks`` commands of 5 N·m, each one heard (and ignored) by the plant before the next (and,
        ``stepping``, each over a step of the plant's own)."""
        for _ in range(ticks):
            heard, n = plant.ignored.get("torque_command", 0), plant.n
            push.header.stamp = robot.get_clock().now().to_msg()
            cmd.publish(push)
            pt.publish(JointState(header=push.header, name=["joint1", "joint2"], effort=[0.0, 0.0]))
            wait_until(lambda: plant.ignored.get("torque_command", 0) > heard and (not stepping or plant.n > n),
                       5.0, ros.spin, "the command heard")

    m = Manager(ros, nodes)
    assert m.transition(P.ROBOT_SIM, CONFIGURE)              # its subscriptions exist from here on
    wait_until(lambda: cmd.get_subscription_count() and pt.get_subscription_count(), 10.0, ros.spin, "a match")
    send_for(20)                                           # configured, not active: no state, commands ignored
    assert states == [] and plant.ignored["torque_command"] == 20, plant.ignored
    assert m.transition(P.ROBOT_SIM, ACTIVATE)
    wait_until(lambda: len(states) > 20, 10.0, ros.spin, "states from the active plant")
    assert m.transition(P.ROBOT_SIM, DEACTIVATE)               # its protective stop: the pose it is at, held
    assert plant.stop.engaged and "deactivated" in plant.stop.reason
    pose = plant.stop.pose
    before = plant.ignored.get("torque_command", 0)
    send_for(60, stepping=True)                            # 0.3 s of 5 N·m: far from the pose if applied
    assert plant.ignored["torque_command"] == before + 60
    assert m.transition(P.ROBOT_SIM, ACTIVATE)
    n = len(states)
    wait_until(lambda: len(states) > n + 5, 10.0, ros.spin, "states again")
    q, dq = states[-1]
    assert max(abs(q[j] - pose[j]) for j in range(2)) < 1e-3 and max(map(abs, dq)) < 0.01, (q, pose, dq)
    assert math.isfinite(q[0]) and plant.stop.engaged, "the stop is latched until safety_reset"


@pytest.mark.alone
def test_a_transition_not_offered_is_answered_false_and_cleanup_keeps_what_it_did_not_make(ros):
    """A repeated activate is refused, not fatal (rclpy 7.1.6 raises out of ~/change_state on it);
    cleanup destroys what configure made and nothing else (a runner's timer made after it stays), and
    a protective stop latched before the cleanup holds again after the next configure; the trial
    manager's services refuse while the controller is not active."""
    sc = scenario.load("paper-3.1a", RT)
    nodes = _build(ros, sc, RT_RUN | {"graph.autostart": True}, nodes=(P.ROBOT_SIM, P.CONTROLLER))
    plant = nodes[P.ROBOT_SIM]
    ticks = []
    outside = plant.create_timer(0.01, lambda: ticks.append(1))      # made after configure, as runner.run does
    m = Manager(ros, nodes)
    assert m.state(P.ROBOT_SIM) == "active"
    assert not m.transition(P.ROBOT_SIM, ACTIVATE) and m.state(P.ROBOT_SIM) == "active"
    assert m.transition(P.ROBOT_SIM, DEACTIVATE) and plant.stop.engaged
    made = {id(e) for e in (*plant.publishers, *plant.subscriptions, *plant.timers)}
    assert m.transition(P.ROBOT_SIM, Transition.TRANSITION_CLEANUP) and m.state(P.ROBOT_SIM) == "unconfigured"
    assert outside in list(plant.timers) and not any(t.topic_name.endswith("/joint_states") for t in plant.publishers)
    n = len(ticks)
    wait_until(lambda: len(ticks) > n, 5.0, ros.spin, "the outside timer after the cleanup")
    assert m.transition(P.ROBOT_SIM, CONFIGURE)
    assert plant.stop.engaged and "latched before a cleanup" in plant.stop.reason
    assert {id(e) for e in (*plant.publishers, *plant.subscriptions, *plant.timers)} != made
    assert m.transition(P.CONTROLLER, DEACTIVATE)
    start = ros.node("therapist").create_client(Trigger, "/aan_controller/start_trial")
    wait_until(start.service_is_ready, 10.0, ros.spin, "the start_trial service")
    fut = start.call_async(Trigger.Request())
    wait_until(fut.done, 10.0, ros.spin, "start_trial's answer")
    assert not fut.result().success and "not active" in fut.result().message


def test_a_node_is_not_refused_on_a_default_it_does_not_read(ros):
    """dt = 4 ms: metrics.sample_period's default (50 ms) is no multiple of it, and only the controller
    reads it (the session gives it 12 ms); the other nodes configure all the same (they were refused)."""
    sc = scenario.load("paper-3.1a", {"dt": 0.004, "trial_period": 0.6, "trials": 1, "metrics.sample_period": 0.012})
    nodes = _build(ros, sc, {}, nodes=(P.ROBOT_SIM, P.OBSERVER, P.PATIENT))
    m = Manager(ros, nodes)
    assert all(m.transition(n, CONFIGURE) for n in nodes), {n: node.refusal for n, node in nodes.items()}


def test_a_lockstep_node_deactivated_mid_session_is_not_activated_again(ros):
    """Its tick's inputs were ignored while it was inactive: activated again, the graph would wait
    for them forever (a new user's trial); the activate is refused, saying how to start again."""
    sc = scenario.load("paper-3.1a", {"trial_period": 2.0, "trials": 2})
    nodes = _build(ros, sc, {})
    m = Manager(ros, nodes)
    for n in nodes:
        assert m.transition(n, CONFIGURE), n
    for n in (P.OBSERVER, P.PATIENT, P.CONTROLLER, P.ROBOT_SIM):
        assert m.transition(n, ACTIVATE), n
    wait_until(lambda: nodes[P.ROBOT_SIM].n > 100, 30.0, ros.spin, "the session under way")
    assert m.transition(P.ROBOT_SIM, DEACTIVATE)
    assert not nodes[P.ROBOT_SIM].done
    assert not m.transition(P.ROBOT_SIM, ACTIVATE) and m.state(P.ROBOT_SIM) == "inactive"
    assert "cannot resume" in nodes[P.ROBOT_SIM].refusal
