"""Strangers on a session's domain (issue: trust on the graph).

A stranger here is a separate process written in this file with plain rclpy and the message
packages, none of the project's code: it publishes plausible and garbage messages on the graph's
topics as fast as a Python publisher can. Outside the graph's partition (started without the graph's
Fast DDS profile, as any ROS 2 process on the domain is) it must change nothing: the session equals
the offline run to 1e-9 and every stranger is named. Inside it (started with the profile) it cannot
be told apart from the graph by any message, so the session must fail, naming the topic and the
stranger, and end in its safe state.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from aan_core import scenario
from rehab_bringup import session
from rehab_bringup.processes import executable

from helpers import SHORT, assert_equal_to_offline

pytestmark = pytest.mark.system

PROFILE_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"

STRANGER = textwrap.dedent('''
    import json, math, signal, sys
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import WrenchStamped
    from rclpy.signals import SignalHandlerOptions
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rehab_interfaces.msg import TrialEvent, TrialSummary
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    what, dt = set(sys.argv[1].split(",")), float(sys.argv[2])
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(a))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("stranger")
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

    def joint_state(field, values, k):
        m = JointState(name=["joint1", "joint2"])
        setattr(m, field, values)
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(round(k * dt * 1e9), 1_000_000_000)
        return m

    makers = []             # (publisher, message for tick k)
    def add(msg_type, topic, make):
        makers.append((node.create_publisher(msg_type, topic, qos), make))
    if "torque" in what:    # plausible torque commands at every tick of the first trials
        add(JointState, "torque_command", lambda k: joint_state("effort", [5.0, -5.0], k))
    if "state" in what:     # a robot that is not there, stamped on the grid
        add(JointState, "joint_states", lambda k: (lambda m: (setattr(m, "velocity", [0.0, 0.0]),
                                                              setattr(m, "effort", [0.0, 0.0]), m)[-1])(
            joint_state("position", [0.3, 0.2], k)))
    if "patient" in what:
        add(JointState, "patient/joint_torque", lambda k: joint_state("effort", [3.0, 3.0], k))
        add(WrenchStamped, "patient/handle_wrench", lambda k: WrenchStamped())
    if "nan" in what:       # a flood of garbage on the observer's output
        add(JointState, "interaction_torque_estimate", lambda k: joint_state("effort", [math.nan, math.nan], k))
    if "summary" in what:   # a plausible claim on trial 1
        claim = TrialSummary(index=1, has_w=True, w=0.9, tracking_error=[0.0, 0.0], law="proposed")
        add(TrialSummary, "trial_summary", lambda k: claim)
    if "event" in what:     # a session end, over and over
        add(TrialEvent, "trial_event", lambda k: TrialEvent(kind=TrialEvent.SESSION_END, tick=k))
    if "diagnostics" in what:   # the plant's end, with perfect figures
        fake = DiagnosticArray(status=[DiagnosticStatus(name="/robot_sim", message="session complete", values=[
            KeyValue(key="missed_fraction", value="0.0")])])
        add(DiagnosticArray, "diagnostics", lambda k: fake)
    if "estop" in what:     # an e-stop button: outside the partition, the graph cannot hear it
        from std_msgs.msg import Bool
        add(Bool, "e_stop", lambda k: Bool(data=True))
    if "impostor" in what:  # a node that takes the plant's name and publishes nothing
        impostor = rclpy.create_node("robot_sim")
    if "namespaced" in what:    # a robot's summaries under a namespace that is no robot of the session
        add(TrialSummary, "/ghost/trial_summary", lambda k: TrialSummary(index=1, tracking_error=[0.0, 0.0]))
    if "paramclient" in what:   # a client of the plant's parameter service, which could set its limits
        from rcl_interfaces.srv import SetParameters
        client = node.create_client(SetParameters, "/robot_sim/set_parameters")
    if "listener" in what:  # a subscriber of the robot's states: outside the partition it hears nothing
        listener = node.create_subscription(JointState, "joint_states", lambda m: None, 10)
    if "type" in what:      # the wrong type on a graph topic
        add(String, "joint_states", lambda k: String(data="hello"))
    print("ready", flush=True)
    sent = 0
    while not stop:
        for pub, make in makers:
            pub.publish(make(sent % 1000))
        sent += 1
        rclpy.spin_once(node, timeout_sec=0)
    print(json.dumps({"rounds": sent, "topics": len(makers)}), flush=True)
''')


class Strangers:
    """Stranger processes on the test's domain: ``inside`` starts them with the graph's Fast DDS
    profile (its partition), otherwise without it. ``kinds``: what each publishes (see STRANGER), one
    process per ``;``-separated part (a participant takes one type per topic);
    ``controller``: also a second copy of the graph's ``aan_controller`` executable (w1 = 0.9)."""

    def __init__(self, tmp_path, kinds: str, inside: bool = False, controller: bool = False):
        env = dict(os.environ)
        if not inside:          # a ROS 2 process as any other on the domain
            env.pop(PROFILE_ENV, None)
        script = tmp_path / "stranger.py"
        script.write_text(STRANGER)
        dt = scenario.load("paper-3.1a", SHORT).dt
        self.strangers = [subprocess.Popen([sys.executable, str(script), part, str(dt)], env=env, text=True,
                                           stdout=subprocess.PIPE, stderr=subprocess.PIPE) for part in kinds.split(";")]
        self.procs = list(self.strangers)
        if controller:
            self.procs.append(subprocess.Popen(
                [executable("aan_controller", "aan_controller"), "--ros-args", "-p",
                 "interaction_factor.initial:=0.9", "-p", "watchdog.input_timeout:=120.0"], env=env,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        self.report = self.reports = None

    def __enter__(self):
        for p in self.strangers:
            first = p.stdout.readline()       # blocks until its publishers exist (or it died)
            assert first.strip() == "ready", (first, p.stderr.read())
        return self

    def __exit__(self, *exc):
        for p in self.procs:
            p.terminate()
        self.reports = []
        for p in self.strangers:
            out, err = p.communicate(timeout=30)
            assert "Traceback" not in err, err[-2000:]
            self.reports.append(json.loads(out.strip().splitlines()[-1]))
        for p in self.procs:
            p.wait(timeout=30)
        self.report = self.reports[0]


#: long enough (about 3 s) that an unheard publisher outlasts the supervisor's 2 s grace
LONGER = SHORT | {"trials": 5}


def run(tmp_path, ros_domain, mode="lockstep", overrides=SHORT, **kw):
    return session.run_session("paper-3.1a", layout="sides", overrides=overrides, domain_id=ros_domain, quiet=True,
                               timeout=120, tmp_dir=str(tmp_path), mode=mode, **kw)


def test_strangers_outside_the_partition_change_nothing_and_are_named(ros_domain, tmp_path):
    """Plausible torque commands, robot states and patient torques, a NaN flood, forged summaries and
    events, a wrong type on a graph topic: the session equals the offline run to 1e-9, no node heard any
    of it, and each stranger is named on its topics."""
    with Strangers(tmp_path, "torque,state,patient,nan,summary,event,diagnostics,estop;type") as s:
        res = run(tmp_path, ros_domain, overrides=LONGER)
    assert_equal_to_offline(res, scenario.load("paper-3.1a", LONGER))
    assert s.report["rounds"] > 100, s.report            # it did publish, all along the session
    assert res["rejected_by_supervisor"] == {}           # no forged summary reached the supervisor
    for node, diag in res["nodes"].items():              # nor any message a node
        assert diag.get("rejected") == {} and "intruders" not in diag, (node, diag)
    foreign = res["foreign_publishers"]
    for topic in ("/torque_command", "/joint_states", "/patient/joint_torque", "/patient/handle_wrench",
                  "/interaction_torque_estimate", "/trial_summary", "/trial_event"):
        assert "/stranger" in foreign.get(topic, []), (topic, foreign)
    assert res["impostors"] == {} and res["ghosts"] == {} and res["service_clients"] == {}, res
    # an e-stop the graph cannot hear is said to be so (its button needs the graph's profile)
    assert res["unheard_publishers"] == {"/e_stop": ["/stranger"]}, res.get("unheard_publishers")


@pytest.mark.parametrize("inside", [False, True], ids=["outside", "inside"])
def test_a_subscriber_the_partition_keeps_from_hearing_anything_is_named_with_the_fix(ros_domain, tmp_path, inside):
    """A stranger subscribing to /joint_states without the graph's profile hears nothing: the session
    names it (a user attaching a node of their own is told why it receives nothing); with the profile it
    hears the states and is not named."""
    with Strangers(tmp_path, "listener", inside=inside):
        res = run(tmp_path, ros_domain, overrides=LONGER)
    assert_equal_to_offline(res, scenario.load("paper-3.1a", LONGER))
    assert res["unheard_subscribers"] == ({} if inside else {"/joint_states": ["/stranger"]}), res["unheard_subscribers"]


def test_under_strict_a_stranger_outside_the_partition_ends_the_session(ros_domain, tmp_path):
    with Strangers(tmp_path, "summary"), pytest.raises(session.SessionError) as e:
        run(tmp_path, ros_domain, strict=True)
    assert "a publisher outside the graph (--strict)" in str(e.value) and "/stranger" in str(e.value), str(e.value)


@pytest.mark.parametrize("kinds, key, named, strict", [
    # a robot's summaries under /ghost, which a bag would list as a robot
    ("namespaced", "other_namespaces", {"/ghost/trial_summary": ["/stranger"]},
     "graph topics under a namespace that is no robot of this session (--strict): /ghost/trial_summary from "),
    # a client of the plant's parameter service, which could set its limits (were they not fixed)
    ("paramclient", "service_clients", {"/robot_sim/set_parameters": ["/stranger"]},
     "a client of a graph node's parameter or lifecycle service outside the session (--strict): "
     "/robot_sim/set_parameters from /stranger"),
], ids=["graph-topics-under-another-namespace", "a-parameter-service-client"])
def test_what_is_no_message_is_named_and_ends_a_strict_session(ros_domain, tmp_path, kinds, key, named, strict):
    """Outside the partition, so nothing of it reaches the graph: the session equals offline and names
    it, with its node; under --strict the session ends on it."""
    with Strangers(tmp_path, kinds):          # LONGER: discovery has it well before the end on a busy machine
        res = run(tmp_path, ros_domain, overrides=LONGER)
        with pytest.raises(session.SessionError) as e:    # longer still: a stranger's client is listed late
            run(tmp_path, ros_domain, strict=True, overrides=SHORT | {"trials": 12})
    assert_equal_to_offline(res, scenario.load("paper-3.1a", LONGER))
    assert res[key] == named, res[key]
    assert strict in str(e.value), str(e.value)


@pytest.mark.parametrize("kinds, controller, named", [
    # silent: no endpoint of its own but its node's
    ("impostor", False, "/robot_sim (1 other)"),
    # a copy of the graph's controller: its publishers end a strict session first, naming it a second one
    ("none", True, "/aan_controller (1 other)"),
], ids=["silent-robot_sim", "a-second-aan_controller"])
def test_a_node_that_takes_a_graph_nodes_name_is_named_and_ends_a_strict_session(ros_domain, tmp_path, kinds,
                                                                                 controller, named):
    """Outside the partition, so no message of it counts: a parameter set or a service call to that name
    may still reach it (one answered "failed" while the graph's own applied it): named, and under --strict
    the session ends on it."""
    with Strangers(tmp_path, kinds, controller=controller):     # long enough to outlast IMPOSTOR_S (a CI run
        res = run(tmp_path, ros_domain, overrides=SHORT | {"trials": 12})  # ended a 5-trial one before it)
    if controller:      # a copy publishing: named as one on what it publishes (its node's name may come late)
        assert "a second /aan_controller" in res["foreign_publishers"].get("/torque_command", []), res
    else:
        assert res["impostors"] == {named.split()[0]: 1}, res["impostors"]
    # a stranger of its own for the strict session: one session after another on the domain, the second
    # did not list the first one's stranger node in its 12 trials (seen in 2 of 2 runs)
    with Strangers(tmp_path, kinds, controller=controller), pytest.raises(session.SessionError) as e:
        run(tmp_path, ros_domain, overrides=SHORT | {"trials": 12}, strict=True)     # it outlasts IMPOSTOR_S
    said = str(e.value)
    assert (f"another node carries a graph node's name (--strict): {named}" in said
            or controller and "a publisher outside the graph (--strict): " in said
            and "a second /aan_controller" in said), said


NODE_SAYS = "a publisher outside the graph reaches its inputs: "
SUPERVISOR_SAYS = "a publisher outside the graph reaches the session's own subscriptions, inside the graph's partition: "


@pytest.mark.parametrize("kinds, mode, want", [
    # a node counts it at activation or at its first match, maybe before discovery has its name: the
    # session's error then names it from the supervisor's view
    ("torque", "lockstep", NODE_SAYS + "/torque_command: 1 publisher(s) beyond the graph's own: "),
    ("summary", "lockstep", SUPERVISOR_SAYS + "/trial_summary"),
    # the supervisor hears trial_event too: whichever of it and the nodes counts first ends the session
    ("event", "lockstep", (NODE_SAYS + "/trial_event: 1 publisher(s) beyond", SUPERVISOR_SAYS + "/trial_event")),
    pytest.param("event", "realtime", (NODE_SAYS + "/trial_event: 1 publisher(s) beyond", SUPERVISOR_SAYS + "/trial_event"),
                 marks=pytest.mark.alone),
    ("diagnostics", "lockstep", SUPERVISOR_SAYS + "/diagnostics"),
], ids=["torque-command", "trial-summary", "trial-event", "trial-event-realtime", "diagnostics"])
def test_a_stranger_inside_the_partition_fails_the_session_naming_it(ros_domain, tmp_path, kinds, mode, want):
    """A stranger started with the graph's profile: its messages would mix with the graph's, so the
    node it reaches (or the session's supervisor) refuses to start or ends the session, naming the
    topic and the stranger; a node's failure is its deactivation (the plant's protective stop). On
    trial_event the graph's own publisher is one node per mode (the plant in lockstep, the controller
    in real time): one stranger is one too many in either."""
    with Strangers(tmp_path, kinds, inside=True), pytest.raises(session.SessionError) as e:
        run(tmp_path, ros_domain, mode=mode)
    text = str(e.value)
    assert any(w in text for w in ((want,) if isinstance(want, str) else want)) and "/stranger" in text, text[:3000]
