"""The four graph nodes in one process under one executor (each test owns its Context via ``ros``).

Truth: the offline core on the same scenario (the graph must equal it to 1e-9: same core, same step
order), the plant's own counters, and the parameter schema's ranges.
"""
from __future__ import annotations

import math

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from rclpy.exceptions import InvalidParameterValueException
from rclpy.parameter import Parameter
from rehab_interfaces.msg import SafetyEvent, TrialCommand, TrialEvent, TrialStatus
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Empty
from std_srvs.srv import Trigger

from aan_controller.lockstep_controller import LockstepController
from aan_core import offline, scenario
from aan_core import params as P
from aan_core.robot_sim import DivergenceError
from rehab_bench import callbacks as bench_callbacks
from rehab_bench import ring
from rehab_bringup import graph, inprocess
from rehab_runtime import msgs, runner, settings, topics, typed

from helpers import SHORT, assert_equal_to_offline, wait_until

pytestmark = pytest.mark.ros

def spin_graph(ros, nodes, deadline_s=60.0) -> int:
    for n in nodes.values():
        ros.add(n)
    return runner.spin_until_done(ros.executor, list(nodes.values()), ros.context, deadline_s=deadline_s)


@pytest.mark.parametrize("name, extra", [
    ("paper-3.1a", {}),                                   # fixed w, proposed law
    ("paper-3.2", {}),                                    # triangle torque, w from the trial mean
    ("paper-3.3", {}),                                    # observer in the loop, force-compensated law
    ("paper-3.4-aan", {}),                                # w from the motion error
    ("paper-3.4-minimal", {}),                            # eq. (31) baseline
    ("paper-3.1a", {"patient.handle_force": [2.0, -1.0]}),  # a push on the handle, mapped with J^T
])
def test_inprocess_graph_equals_offline(ros, name, extra):
    sc = scenario.load(name, SHORT | extra)
    nodes = inprocess.build_graph(sc, context=ros.context)
    assert spin_graph(ros, nodes) == 0
    assert_equal_to_offline(inprocess.summary(sc, nodes, "lockstep"), sc)
    assert all(not n.rejected for n in nodes.values())


def test_graph_through_an_in_memory_queue_equals_offline(ros):
    """``bench callbacks``' delivery (serialised messages, in publish order, no DDS) runs the same
    session: the nodes' logic does not depend on the middleware's timing, and every subscription of
    the graph gets its share of the measured time."""
    sc = scenario.load("paper-3.3", SHORT)
    nodes = inprocess.build_graph(sc, context=ros.context)
    for n in nodes.values():
        ros.add(n)
    spent = bench_callbacks.deliver(list(nodes.values()), nodes[P.ROBOT_SIM])
    assert all(n.done for n in nodes.values())
    assert_equal_to_offline(inprocess.summary(sc, nodes, "lockstep"), sc)
    assert len(spent) == 8 and all(v > 0 for v in spent.values()), spent


def test_bad_inputs_are_rejected_counted_and_never_integrated(ros):
    """NaN/Inf, a missing joint and physically implausible patient inputs,
    injected mid-run on every input topic: each is rejected and counted by the node it reaches, and
    the run still equals offline."""
    sc = scenario.load("paper-3.1a", SHORT)
    # the rogue is in this process, inside the graph's partition: allowed, so that validation is what is tested
    nodes = inprocess.build_graph(sc, context=ros.context, extra={"graph.extra_publishers": 1})
    plant = nodes[P.ROBOT_SIM]
    rogue = ros.node("rogue")
    q = topics.GRAPH_QOS
    pub = {t: rogue.create_publisher(JointState, t, q) for t in (topics.COMMAND, topics.PATIENT_TORQUE,
                                                                  topics.JOINT_STATES)}
    pub_w = rogue.create_publisher(WrenchStamped, topics.PATIENT_WRENCH, q)
    names = ("joint1", "joint2")
    stamp = plant.stamp(1)
    sent = []

    def inject():
        if sent or plant.n < 50:
            return
        sent.append(plant.n)
        pub[topics.COMMAND].publish(msgs.joint_state(stamp, names, effort=(math.nan, 0.0)))
        three = msgs.joint_state(stamp, names, effort=(1.0, 2.0))
        three.name.append("joint3")
        three.effort.append(3.0)
        pub[topics.COMMAND].publish(three)
        pub[topics.COMMAND].publish(msgs.joint_state(stamp, ("joint1", "wrist"), effort=(1.0, 2.0)))
        pub[topics.PATIENT_TORQUE].publish(msgs.joint_state(stamp, names, effort=(math.inf, 0.0)))
        pub[topics.PATIENT_TORQUE].publish(msgs.joint_state(stamp, names, effort=(1e30, 0.0)))   # implausible
        pub_w.publish(msgs.wrench(stamp, "base", (math.nan, 0.0)))
        pub_w.publish(msgs.wrench(stamp, "base", (0.0, -1e9)))
        pub[topics.JOINT_STATES].publish(msgs.joint_state(stamp, names, (math.nan, 0.0), (0.0, 0.0), (0.0, 0.0)))
        # well-formed but for a tick not due (a stray publisher), and past the session's last tick
        ahead = plant.stamp(plant.n + 300)
        pub[topics.COMMAND].publish(msgs.joint_state(ahead, names, effort=(1.0, 2.0)))
        pub[topics.JOINT_STATES].publish(msgs.joint_state(ahead, names, (1.0, 0.0), (0.0, 0.0), (0.0, 0.0)))
        beyond = plant.stamp(plant.total_ticks + 5)
        pub[topics.JOINT_STATES].publish(msgs.joint_state(beyond, names, (1.0, 0.0), (0.0, 0.0), (0.0, 0.0)))

    rogue.create_timer(0.001, inject)
    assert spin_graph(ros, nodes) == 0
    assert sent, "the bad messages were never sent"
    assert plant.rejected == {topics.COMMAND: 4, topics.PATIENT_TORQUE: 2, topics.PATIENT_WRENCH: 2}
    with pytest.raises(msgs.Rejected, match=r"patient torque 1e\+30 N·m is beyond limits.patient_torque = 1000 N·m"):
        plant.patient_torque(msgs.joint_state(stamp, names, effort=(1e30, 0.0)))
    with pytest.raises(msgs.Rejected, match=r"handle force 1e\+09 N is beyond limits.handle_force = 2000 N"):
        plant.handle_force(msgs.wrench(stamp, "base", (0.0, -1e9)))
    for name in (P.OBSERVER, P.CONTROLLER, P.PATIENT):
        assert nodes[name].rejected == {topics.JOINT_STATES: 3}, name
    assert_equal_to_offline(inprocess.summary(sc, nodes, "lockstep"), sc)


@pytest.mark.parametrize("allowed", [0, 1])
def test_a_publisher_beyond_the_graphs_own_on_an_input_fails_the_node_naming_it(ros, allowed):
    """A second publisher of torque commands that reaches the plant (here in the test's own process,
    so inside the graph's partition) fails the plant's session naming the topic and the stranger,
    its robot held; the controller's commands cannot be told from its own. ``graph.extra_publishers``
    admits a known one: the run then goes on and equals offline (the stranger stays silent)."""
    sc = scenario.load("paper-3.1a", SHORT)
    nodes = inprocess.build_graph(sc, context=ros.context, extra={"graph.extra_publishers": allowed})
    stranger = ros.node("second_controller")
    stranger.create_publisher(JointState, topics.COMMAND, topics.GRAPH_QOS)
    code = spin_graph(ros, nodes)
    plant = nodes[P.ROBOT_SIM]
    if allowed:
        assert code == 0 and plant.error is None
        assert_equal_to_offline(inprocess.summary(sc, nodes, "lockstep"), sc)
        return
    assert code == 1
    assert plant.error.startswith("a publisher outside the graph reaches its inputs: /torque_command: 1 "
                                  "publisher(s) beyond the graph's own: /second_controller"), plant.error
    assert plant.counters()["intruders"] == {topics.COMMAND: 1}
    assert plant.stop.engaged           # its deactivation: the robot is held


def test_a_missing_node_ends_the_session_with_an_error_naming_it(ros):
    sc = scenario.load("paper-3.1a", SHORT)
    nodes = inprocess.build_graph(sc, context=ros.context, nodes=(P.ROBOT_SIM, P.OBSERVER, P.CONTROLLER),
                                  extra={"watchdog.input_timeout": 0.5})
    assert spin_graph(ros, nodes, deadline_s=20.0) == 1
    err = nodes[P.ROBOT_SIM].error
    assert "/patient/joint_torque" in err and "no publisher" in err, err


def test_a_node_that_stops_mid_run_is_named(ros):
    """The patient stops answering after tick 100: the plant reports which topic went silent."""
    sc = scenario.load("paper-3.1a", SHORT)
    nodes = inprocess.build_graph(sc, context=ros.context, extra={"watchdog.input_timeout": 0.5})
    patient = nodes[P.PATIENT]
    real = patient.state_callback

    def flaky(msg):
        if patient.ticks.tick(msgs.ns_of(msg.header.stamp)) <= 100:
            real(msg)
    patient.state_callback = flaky
    # the subscription holds the bound method: swap the callback it calls
    for sub in patient.subscriptions:
        if sub.topic_name.endswith(topics.JOINT_STATES):
            sub.callback = flaky
    assert spin_graph(ros, nodes, deadline_s=20.0) == 1
    err = nodes[P.ROBOT_SIM].error
    assert "/patient/joint_torque" in err and "patient_emulator" in err, err
    assert nodes[P.ROBOT_SIM].n == 101


def test_parameters_are_refused_at_declaration_with_the_reason(ros):
    sc = scenario.load("paper-3.1a", SHORT)
    bad = inprocess.parameter_overrides(sc, P.CONTROLLER) + [Parameter("controller.gamma", value=-1.0)]
    with pytest.raises(InvalidParameterValueException, match="controller.gamma"):
        LockstepController(context=ros.context, parameter_overrides=bad)


def test_parameters_are_refused_at_set_time_with_the_reason(ros):
    sc = scenario.load("paper-3.1a", SHORT)
    plant = inprocess.build_graph(sc, context=ros.context, nodes=(P.ROBOT_SIM,))[P.ROBOT_SIM]
    ros.add(plant)
    r = plant.set_parameters([Parameter("limits.torque", value=-0.5)])[0]
    assert not r.successful and "limits.torque" in r.reason
    assert plant.get_parameter("limits.torque").value == sc.values["limits.torque"]   # a refused value is not set
    # the watchdogs, safety limits and structure are fixed once configured: a client (a stranger on the
    # parameter service too) cannot lengthen the plant's command watchdog, nor drop its actuator limit
    # mid-session (the red-team's limits.torque = 0.001: the robot fell), while it runs
    for name, value in (("watchdog.command_timeout", 60.0), ("watchdog.patient_timeout", 60.0), ("robot.m1", 2.0),
                        ("limits.torque", 0.001), ("protective_stop.velocity", 1e4)):
        r = plant.set_parameters([Parameter(name, value=value)])[0]
        assert not r.successful and "read-only" in r.reason, (name, r.reason)
    assert plant.command_timeout == 0.02 and plant.patient_timeout == settings.BY_NAME["watchdog.patient_timeout"].default
    assert plant.get_parameter("limits.torque").value == sc.values["limits.torque"]
    d = plant.describe_parameter("limits.torque")
    assert "N" in d.description and d.floating_point_range


def _safety_events(node) -> list:
    got = []
    node.create_subscription(SafetyEvent, topics.SAFETY_EVENT,
                             lambda m: got.append((typed.SAFETY_NAMES[m.kind], typed.safety_dict(m))), topics.GRAPH_QOS)
    return got


@pytest.mark.alone
def test_realtime_plant_latches_its_protective_stop_on_stale_commands_and_holds_against_the_push(ros):
    """Real time, a controller that falls silent after 20 states while paper-3.1a's patient pushes
    10 N·m: past watchdog.command_timeout the plant latches its protective stop (not zero torque), is at
    standstill within a second, at the closed form's pose (the pose it stopped at plus the push over
    the hold's stiffness), and says so on safety_event; safety_reset releases it, and with the
    commands still stale it engages again. A session_end on trial_event stops the plant."""
    sc = scenario.load("paper-3.1a", {"trial_period": 0.2, "trials": 1, "dt": 2e-3, "metrics.sample_period": 0.01})
    nodes = inprocess.build_graph(sc, context=ros.context, nodes=(P.ROBOT_SIM, P.PATIENT),
                                  extra={"graph.mode": "realtime", "watchdog.command_timeout": 0.01,
                                         "graph.state_subscribers": 2, "graph.linger": 0.5})
    plant = nodes[P.ROBOT_SIM]
    fake = ros.node("fake_controller")
    pub = fake.create_publisher(JointState, topics.COMMAND, 10)
    events = fake.create_publisher(TrialEvent, topics.TRIAL_EVENT, topics.GRAPH_QOS)
    reset = fake.create_publisher(Empty, topics.SAFETY_RESET, topics.COMMAND_QOS)
    safety = _safety_events(fake)
    answered, seen = [], {}

    def on_state(m):
        if not answered:        # a trial from this state on (the plant counts the trials' steps only)
            events.publish(TrialEvent(kind=TrialEvent.START, trial=1, period=60.0, t0=m.header.stamp, tick=-1))
        if len(answered) < 20:
            answered.append(msgs.ns_of(m.header.stamp))
            pub.publish(msgs.joint_state(m.header.stamp, ("joint1", "joint2"), effort=(5.0, 5.0)))
        elif plant.stop.standstill_at is not None and "at_rest" not in seen:
            seen["at_rest"] = (tuple(m.position), tuple(m.velocity), plant.n)
        elif "at_rest" in seen and plant.n > seen["at_rest"][2] + 250 and "reset" not in seen:
            seen["reset"] = (tuple(m.position), tuple(m.velocity))
            reset.publish(Empty())
        elif "reset" in seen and plant.stop.count >= 2 and not plant.done:
            events.publish(TrialEvent(kind=TrialEvent.SESSION_END, tick=-1))
    fake.create_subscription(JointState, topics.JOINT_STATES, on_state, topics.input_qos("best_effort"))
    assert spin_graph(ros, nodes, deadline_s=30.0) == 0
    stats = plant.counters()
    assert len(answered) == 20 and plant.resets == 1
    kinds = [k for k, _ in safety]
    assert kinds[:3] == ["protective_stop", "standstill", "reset"] and kinds.count("protective_stop") == 2, kinds
    first = safety[0][1]
    assert "stale" in first["reason"] and "watchdog.command_timeout = 10 ms" in first["reason"]
    assert safety[1][1]["after_s"] < 1.0                          # standstill within a second
    q_rest, dq_rest = seen["reset"]                               # 0.5 s after standstill, still there
    assert max(abs(v) for v in dq_rest) < 0.05
    k = sc.values["protective_stop.stiffness"]
    push = sc.values["patient.torque"]
    want = [first["pose"][j] + push[j] / k[j] for j in range(2)]        # the pose held, bumpless from (5, 5) N·m
    assert q_rest == pytest.approx(want, abs=2e-3), (q_rest, want)
    assert stats["protective_stops"] == 2 and stats["protective_stop"] and "stale" in stats["protective_stop_reason"]
    assert stats["stale_steps"] > 0 and plant.applied != (0.0, 0.0)


@pytest.mark.alone
def test_an_e_stop_from_a_stranger_latches_in_every_node_and_only_a_reset_releases_it(ros):
    """Real time, the whole graph in-process, trials by hand: an e-stop (std_msgs/Bool true) from a
    node written here latches in all four nodes (their diagnostics say so); the plant and the
    controller engage their protective stop; the controller refuses a trial while it holds; false
    on e_stop releases nothing; safety_reset releases every node, and a trial starts again."""
    sc = scenario.load("paper-3.1a", {"trial_period": 0.5, "trials": 2, "dt": 2e-3, "metrics.sample_period": 0.01})
    nodes = inprocess.build_graph(sc, context=ros.context, extra={
        "graph.mode": "realtime", "trial_manager.auto": False, "graph.linger": 0.5, "watchdog.command_timeout": 1.0,
                                         "watchdog.state_timeout": 1.0})
    stranger = ros.node("e_stop_button")
    button = stranger.create_publisher(Bool, topics.E_STOP, 10)
    reset = stranger.create_publisher(Empty, topics.SAFETY_RESET, 10)
    trial = stranger.create_publisher(TrialCommand, topics.TRIAL_COMMAND, 10)
    safety = _safety_events(stranger)
    ctl, plant = nodes[P.CONTROLLER], nodes[P.ROBOT_SIM]
    for n in nodes.values():
        ros.add(n)
    spin = ros.spin
    wait_until(lambda: ctl.last_stamp is not None and button.get_subscription_count() >= 4, 20.0, spin, "states")
    button.publish(Bool(data=True))
    wait_until(lambda: all(n.e_stopped for n in nodes.values()), 5.0, spin, "the e-stop in every node")
    wait_until(lambda: plant.stop.engaged and ctl.stop.engaged, 5.0, spin, "both protective stops")
    assert all(n.counters()["e_stop"] is True for n in nodes.values())
    trial.publish(TrialCommand(command=TrialCommand.START))
    wait_until(lambda: ctl.rejected.get(topics.TRIAL_COMMAND), 5.0, spin, "the refused start")
    assert not ctl.ctl.running
    button.publish(Bool(data=False))                   # a button's idle state: not a reset
    wait_until(lambda: all(n.e_stop_messages == 2 for n in nodes.values()), 5.0, spin, "the false heard")
    assert plant.stop.engaged and all(n.e_stopped for n in nodes.values())
    reset.publish(Empty())
    wait_until(lambda: not any(n.e_stopped for n in nodes.values()) and not plant.stop.engaged
               and not ctl.stop.engaged, 5.0, spin, "the reset in every node")
    trial.publish(TrialCommand(command=TrialCommand.START))
    wait_until(lambda: ctl.ctl.running, 5.0, spin, "a trial after the reset")
    kinds = [(k, v["node"]) for k, v in safety]
    assert ("protective_stop", "/robot_sim") in kinds and ("protective_stop", "/aan_controller") in kinds
    assert ("reset", "/robot_sim") in kinds and ("reset", "/aan_controller") in kinds


@pytest.mark.alone
def test_real_time_nodes_publish_diagnostics_every_second_as_ros_tools_read_them(ros):
    """Real time, the whole graph in-process: each node publishes /diagnostics once a second with
    its hardware_id and flat key/value pairs (no JSON objects); a malformed state from a stranger
    makes the next one WARN naming the rejections; an e-stop makes it ERROR with e_stop true."""
    sc = scenario.load("paper-3.1a", {"trial_period": 0.5, "trials": 2, "dt": 2e-3, "metrics.sample_period": 0.01})
    nodes = inprocess.build_graph(sc, context=ros.context, extra={
        "graph.mode": "realtime", "trial_manager.auto": False, "graph.linger": 0.5, "watchdog.command_timeout": 1.0,
        "watchdog.state_timeout": 1.0, "graph.extra_publishers": 1})
    for n in nodes.values():
        ros.add(n)
    ui = ros.node("diagnostics_viewer")
    seen: list = []
    ui.create_subscription(DiagnosticArray, "/diagnostics", lambda a: seen.extend(a.status), topics.GRAPH_QOS)
    stranger = ros.node("stranger")
    bad_state = stranger.create_publisher(JointState, topics.JOINT_STATES, 10)
    button = stranger.create_publisher(Bool, topics.E_STOP, 10)
    names = {"/" + n for n in (P.ROBOT_SIM, P.OBSERVER, P.CONTROLLER, P.PATIENT)}
    as_int = lambda v: int.from_bytes(v, "little") if isinstance(v, bytes) else int(v)  # noqa: E731
    level = lambda st: as_int(st.level)  # noqa: E731
    WARN, ERROR = as_int(DiagnosticStatus.WARN), as_int(DiagnosticStatus.ERROR)

    def from_each(pred) -> bool:
        return all(any(st.name == n and pred(st) for st in seen) for n in names)
    wait_until(lambda: from_each(lambda st: "rate_hz" in {kv.key for kv in st.values}), 10.0, ros.spin,
               "periodic diagnostics from every node")
    for st in seen:
        assert st.hardware_id == "/joint1+joint2" and st.message
        assert not any(kv.value.startswith(("{", "[")) for kv in st.values), [(kv.key, kv.value) for kv in st.values]
    plant = next(st for st in seen if st.name == "/robot_sim")
    keys = {kv.key for kv in plant.values}
    assert {"rate_hz", "missed", "latency_ms_p99", "e_stop", "protective_stop", "rejected"} <= keys
    # who reaches its inputs, live: the controller's commands and the patient's torque, one each
    pubs = {kv.key: kv.value for kv in plant.values if kv.key.startswith("publishers/")}
    assert pubs["publishers/torque_command"] == "1" and pubs["publishers/patient/joint_torque"] == "1", pubs
    seen.clear()
    bad_state.publish(JointState(name=["elbow"], position=[0.0], velocity=[0.0], effort=[0.0]))    # not our joints
    wait_until(lambda: any(st.name == "/force_observer" and level(st) == WARN
                           and "rejected/joint_states" in {kv.key for kv in st.values} for st in seen),
               5.0, ros.spin, "a WARN naming the rejected state")
    seen.clear()
    button.publish(Bool(data=True))
    wait_until(lambda: from_each(lambda st: level(st) == ERROR
                                 and {kv.key: kv.value for kv in st.values}.get("e_stop") == "true"),
               5.0, ros.spin, "ERROR with e_stop true from every node")
    assert any("robot held" in st.message for st in seen if st.name == "/robot_sim")


#: an actuator limit that would saturate paper-3.1a's commands (N·m): refused, it changes nothing
LIMIT = 60.0


def test_a_parameter_set_between_trials_changes_the_next_trial_as_offline_predicts(ros):
    """Lockstep, the whole graph: γ and w₁ set on the controller once trial 1 is summarised take
    effect at the start of the trial the controller reaches next (it says which), and every trial
    equals offline with the same change at that trial, to 1e-9; the result differs from the run
    without it. A structural parameter stays read-only."""
    sc = scenario.load("paper-3.1a", {"trial_period": 0.5, "trials": 4})
    nodes = inprocess.build_graph(sc, context=ros.context)
    ctl = nodes[P.CONTROLLER]
    for n in nodes.values():
        ros.add(n)
    wait_until(lambda: len(ctl.summaries) >= 1, 60.0, ros.spin, "trial 1's summary")
    r = ctl.set_parameters([Parameter("controller.gamma", value=0.25), Parameter("interaction_factor.initial",
                                                                                  value=0.8)])
    assert all(x.successful for x in r), [x.reason for x in r]
    assert not ctl.set_parameters([Parameter("controller.law", value="minimal")])[0].successful
    # within the parameter's own range (0, 1) but not the scenario's [min, max]: refused now, not later
    r = ctl.set_parameters([Parameter("interaction_factor.initial", value=0.995)])[0]
    assert not r.successful and "interaction_factor" in r.reason, r.reason
    wait_until(lambda: len(ctl.summaries) >= 2, 60.0, ros.spin, "trial 2's summary")
    assert ctl.set_parameters([Parameter("minimal.motion_reference", value=0.5),
                               Parameter("interaction_factor.torque_reference", value=2.0)])[0].successful
    # the safety limits are not a therapist's: fixed once configured, on the controller and the plant
    plant = nodes[P.ROBOT_SIM]
    for node, name, value in ((ctl, "limits.stiffness", 800.0), (ctl, "limits.velocity", 0.5),
                              (plant, "limits.torque", LIMIT)):
        r = node.set_parameters([Parameter(name, value=value)])[0]
        assert not r.successful and "read-only" in r.reason, (name, r.reason)
    wait_until(lambda: ctl.done and plant.done, 60.0, ros.spin, "the session's end")
    assert plant.parameter_changes == {}
    changes = dict(ctl.parameter_changes)
    first = min(changes)
    assert first in (2, 3) and changes[first]["controller.gamma"] == 0.25, changes
    got = inprocess.summary(sc, nodes, "lockstep")
    assert_equal_to_offline(got, sc, changes=changes)          # the later change too, where it landed
    assert got["trials"][first - 1]["w"] == 0.8
    assert got["trials"][first - 1] != offline.simulate(sc).to_json()["trials"][first - 1]


@pytest.mark.alone
def test_real_time_refuses_a_parameter_mid_trial_and_takes_it_at_the_next_start(ros):
    sc = scenario.load("paper-3.1a", {"dt": 0.002, "trial_period": 0.3, "trials": 2, "metrics.sample_period": 0.01})
    nodes = inprocess.build_graph(sc, context=ros.context, extra={
        "graph.mode": "realtime", "trial_manager.auto": False, "graph.linger": 0.5, "watchdog.command_timeout": 1.0,
        "watchdog.state_timeout": 1.0, "graph.extra_publishers": 1})
    ctl = nodes[P.CONTROLLER]
    for n in nodes.values():
        ros.add(n)
    op = ros.node("therapist")
    trial = op.create_publisher(TrialCommand, topics.TRIAL_COMMAND, 10)
    starts = []
    op.create_subscription(TrialEvent, topics.TRIAL_EVENT, lambda m: starts.append(typed.event_dict(m))
                           if m.kind == TrialEvent.START else None, topics.GRAPH_QOS)
    wait_until(lambda: ctl.last_stamp is not None and trial.get_subscription_count() > 0, 20.0, ros.spin, "states")
    trial.publish(TrialCommand(command=TrialCommand.START))
    wait_until(lambda: ctl.ctl.running, 5.0, ros.spin, "trial 1 running")
    r = ctl.set_parameters([Parameter("controller.gamma", value=0.3)])[0]
    assert not r.successful and "trial 1 is running" in r.reason and "between trials" in r.reason, r.reason
    assert ctl.ctl.cfg.law_params.gamma == sc.controller.law_params.gamma
    wait_until(lambda: len(ctl.summaries) == 1 and not ctl.ctl.running, 10.0, ros.spin, "trial 1's end")
    assert ctl.set_parameters([Parameter("controller.gamma", value=0.3)])[0].successful
    assert ctl.ctl.cfg.law_params.gamma == sc.controller.law_params.gamma         # queued: the running core is not touched
    trial.publish(TrialCommand(command=TrialCommand.START))
    wait_until(lambda: len(starts) == 2, 5.0, ros.spin, "trial 2's start")
    assert ctl.ctl.cfg.law_params.gamma == 0.3 and starts[1]["changed"] == {"controller.gamma": 0.3}
    assert ctl.parameter_changes == {2: {"controller.gamma": 0.3}}


def test_two_robots_in_namespaces_share_a_domain_without_mixing(ros):
    """Relative topic names: /finger1 and /finger2 graphs in one process and one domain, different w;
    each equals its own offline run."""
    scs = {"finger1": scenario.load("paper-3.1a", SHORT), "finger2": scenario.load("paper-3.1b", SHORT)}
    graphs = {ns: inprocess.build_graph(sc, context=ros.context, namespace=ns) for ns, sc in scs.items()}
    every = {f"{ns}/{k}": n for ns, g in graphs.items() for k, n in g.items()}
    assert spin_graph(ros, every) == 0
    for ns, sc in scs.items():
        assert graphs[ns][P.ROBOT_SIM].pub_state.topic_name == f"/{ns}/joint_states"
        assert_equal_to_offline(inprocess.summary(sc, graphs[ns], "lockstep"), sc)


def test_a_diverging_plant_ends_the_session_with_the_offline_message(ros):
    """dt = 25 ms is far too coarse (paper-3.1a diverges from about 4 ms): the plant reports what the
    core raises offline, at once, rather than publishing a non-finite state."""
    sc = scenario.load("paper-3.1a", {"dt": 0.025, "trial_period": 1.0, "trials": 2, "metrics.sample_period": 0.025})
    with pytest.raises(DivergenceError) as diverged:
        offline.simulate(sc)
    nodes = inprocess.build_graph(sc, context=ros.context)
    assert spin_graph(ros, nodes, deadline_s=20.0) == 1
    # the same text, but for the scenario's name (a node names its scenario after itself)
    assert nodes[P.ROBOT_SIM].error.split(": ", 1)[1] == str(diverged.value).split(": ", 1)[1]


@pytest.mark.alone
def test_a_diverging_plant_in_real_time_fails_once_and_stops_stepping(ros):
    # the controller's velocity fault would otherwise end the run first, holding the robot
    sc = scenario.load("paper-3.1a", {"dt": 0.025, "trial_period": 1.0, "trials": 2, "metrics.sample_period": 0.025,
                                      "limits.velocity": 1e4})
    nodes = inprocess.build_graph(sc, context=ros.context, extra={"graph.mode": "realtime", "graph.linger": 0.5,
                                                                  "watchdog.command_timeout": 1.0,
                                         "watchdog.state_timeout": 1.0})
    assert spin_graph(ros, nodes, deadline_s=20.0) == 1
    plant = nodes[P.ROBOT_SIM]
    assert "non-finite" in plant.error
    assert plant.published["/diagnostics"] == 1


def test_a_ring_node_left_alone_gives_up_at_its_timeout(ros):
    """A ring plant whose partners never come (a benchmark killed mid-run) exits with an error
    instead of waiting forever on a domain the next run may reuse."""
    plant = ros.add(ring.RingPlant(context=ros.context, parameter_overrides=[Parameter("timeout", value=1.0)]))
    assert runner.spin_until_done(ros.executor, [plant], ros.context, deadline_s=20.0) == 1
    assert not plant.done and "timeout" in plant.error
    assert plant.settled()                  # failed, nothing unsent: no linger


def test_a_misspelled_parameter_is_refused_by_the_node_naming_it(ros):
    """Given straight to a node (the ROS-native path), a name the schema does not know is an error,
    not a silently ignored value; a known parameter of another node (a shared file) is fine."""
    sc = scenario.load("paper-3.1a", SHORT)
    over = inprocess.parameter_overrides(sc, P.CONTROLLER)
    with pytest.raises(ValueError, match=r"unknown parameter 'controller.gama' for aan_controller"):
        LockstepController(context=ros.context, parameter_overrides=over + [Parameter("controller.gama", value=0.1)])
    node = LockstepController(context=ros.context, parameter_overrides=over + [Parameter("initial.q", value=[1.0, 0.5])])
    node.destroy_node()
    # a watchdog's old name (the group is watchdog.* now): refused naming the new one
    with pytest.raises(ValueError, match=r"parameter 'graph.input_timeout' is now 'watchdog.input_timeout'"):
        LockstepController(context=ros.context, parameter_overrides=over + [Parameter("graph.input_timeout", value=5.0)])


def test_a_node_runs_only_its_class_mode_and_the_factory_builds_the_mode_given(ros):
    """One class per mode: a node built with another graph.mode than its class's refuses at configure
    in one line; the registry's factory builds the class of the mode in its overrides, or else of the
    mode its command line gives."""
    sc = scenario.load("paper-3.1a", SHORT)
    over = inprocess.parameter_overrides(sc, P.CONTROLLER, {"graph.mode": "realtime"})
    with pytest.raises(ValueError, match=r"^aan_controller: refused to configure: parameter 'graph.mode' is "
                                         r"'realtime', but LockstepController runs 'lockstep': [^\n]*$"):
        LockstepController(context=ros.context, parameter_overrides=over)
    node = graph.factory(P.CONTROLLER)(context=ros.context, parameter_overrides=over)
    assert type(node).__name__ == "RealtimeController" and node.mode == "realtime"
    node.destroy_node()
    given = [p for p in inprocess.parameter_overrides(sc, P.OBSERVER) if p.name != "graph.mode"]
    for mode, cls in (("realtime", "RealtimeObserver"), ("lockstep", "LockstepObserver")):
        node = graph.factory(P.OBSERVER)(context=ros.context, parameter_overrides=given,
                                         cli_args=["--ros-args", "-p", f"graph.mode:={mode}"])
        assert type(node).__name__ == cls and node.get_parameter("graph.mode").value == mode
        node.destroy_node()


@pytest.mark.alone
def test_the_trial_manager_runs_trials_on_command(ros):
    """Real time, trial_manager.auto false: nothing starts by itself; the operator's commands on
    trial_manager/command start trials (with a duration, or trial_manager.period set at run time),
    refuse what cannot be done (named on trial_event, counted), and end_session (a service) ends the
    session; trial_status reports the running trial."""
    sc = scenario.load("paper-3.1a", {"dt": 0.002, "trial_period": 0.3, "trials": 2, "metrics.sample_period": 0.01})
    nodes = inprocess.build_graph(sc, context=ros.context, extra={"graph.mode": "realtime", "trial_manager.auto": False,
                                                                  "graph.linger": 0.5, "watchdog.command_timeout": 1.0,
                                         "watchdog.state_timeout": 1.0})
    ctl = nodes[P.CONTROLLER]
    for n in nodes.values():
        ros.add(n)
    op = ros.node("operator")
    events, status = [], []
    op.create_subscription(TrialEvent, topics.TRIAL_EVENT,
                           lambda m: events.append((typed.EVENT_NAMES[m.kind], typed.event_dict(m))), topics.GRAPH_QOS)
    op.create_subscription(TrialStatus, topics.TRIAL_STATUS, lambda m: status.append(typed.status_dict(m)), 100)
    cmd = op.create_publisher(TrialCommand, topics.TRIAL_COMMAND, 10)
    end = op.create_client(Trigger, "/aan_controller/end_session")
    wait_until(lambda: cmd.get_subscription_count() > 0 and ctl.last_stamp is not None and end.service_is_ready(),
               20.0, ros.spin, "the trial manager and the robot's states")
    cmd.publish(TrialCommand(command=TrialCommand.ABORT))
    cmd.publish(TrialCommand(command=TrialCommand.START, period=0.2))
    cmd.publish(TrialCommand(command=TrialCommand.START))                     # refused: trial 1 runs
    wait_until(lambda: len(ctl.summaries) == 1, 10.0, ros.spin, "trial 1")
    assert ctl.set_parameters([Parameter("trial_manager.period", value=0.4)])[0].successful
    cmd.publish(TrialCommand(command=TrialCommand.START))
    wait_until(lambda: any(s["state"] == "running" and s["trial"] == 2 for s in status), 10.0, ros.spin, "trial 2 running")
    cmd.publish(TrialCommand(command=7))
    wait_until(lambda: len(ctl.summaries) == 2, 10.0, ros.spin, "trial 2")
    fut = end.call_async(Trigger.Request())
    assert runner.spin_until_done(ros.executor, list(nodes.values()), ros.context, deadline_s=20.0) == 0
    wait_until(fut.done, 5.0, ros.spin, "end_session's reply")
    assert fut.result().success and "2 trial(s)" in fut.result().message
    kinds = [k for k, _ in events]
    assert kinds == ["refused", "start", "refused", "end", "start", "refused", "end", "session_end"], kinds
    starts = [v for k, v in events if k == "start"]
    assert [v["period"] for v in starts] == [0.2, 0.4] and [v["trial"] for v in starts] == [1, 2]
    reasons = [v["reason"] for k, v in events if k == "refused"]
    assert "no trial is running" in reasons[0] and "trial 1 is running" in reasons[1] and "unknown" in reasons[2]
    assert ctl.rejected[topics.TRIAL_COMMAND] == 3
    running = [s for s in status if s["state"] == "running" and s["trial"] == 2 and s["phase_s"] is not None]
    assert running and all(0.0 <= s["phase_s"] <= 0.4 + 0.05 and s["period_s"] == 0.4 for s in running)
    assert [s["index"] for s in ctl.summaries] == [1, 2] and status[-1]["state"] == "ended"


def test_a_lockstep_graph_held_mid_session_ends_in_an_error_not_a_result(ros):
    """An e-stop from a stranger mid-session: the plant holds the robot to the end (lockstep still
    steps), and then fails naming the stop instead of ending its session "complete": whoever runs
    the graph (a session, or nodes by hand) is told its trials are not the scenario's."""
    sc = scenario.load("paper-3.1a", {"trial_period": 1.0, "trials": 2})
    nodes = inprocess.build_graph(sc, context=ros.context)
    stranger = ros.node("stranger")
    button = stranger.create_publisher(Bool, "/e_stop", 10)
    for n in nodes.values():
        ros.add(n)
    wait_until(lambda: button.get_subscription_count() >= len(nodes) and nodes[P.ROBOT_SIM].n > 200, 30.0, ros.spin,
               "every node matched, the session under way")
    button.publish(Bool(data=True))
    code = runner.spin_until_done(ros.executor, list(nodes.values()), ros.context, deadline_s=60.0)
    plant = nodes[P.ROBOT_SIM]
    assert code == 1 and plant.error and "held during the session" in plant.error, plant.error
    assert "e-stop" in plant.error and not plant.done
