"""The parts of a graph node (rehab_runtime: GraphNode in parts), each alone: the watchdog on an
injected clock, the input gate's counts and refusals, the trust monitor's intrusion count, the
diagnostics' state key, the counted publishers and the managed-node base on plain rclpy nodes, the
rclpy compatibility module's version check, a node asked to stop through its method, and the one safety
component of the nodes that command the robot (RobotSafety) on a host the test writes.

Truth: the parts' stated contracts (a timeout in ns, one count per message), not the parts' code."""
from __future__ import annotations

import types

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from rclpy.lifecycle import TransitionCallbackReturn
from std_msgs.msg import String

from aan_core import params as P
from aan_core import scenario
from aan_core.robot import link_constants
from rehab_runtime import msgs, rclpy_compat, topics
from rehab_runtime.diagnostics import REFUSED_KEY, STATE_KEY, Diagnostics, State
from rehab_runtime.input_gate import InputGate
from rehab_runtime.managed_node import ManagedNode
from rehab_runtime.publish_counter import PublishCounter
from rehab_runtime.robot_safety import RobotSafety
from rehab_runtime.trust_monitor import INTRUDER, TrustMonitor
from rehab_runtime.watchdog import Watchdog

from helpers import SHORT, wait_until


class FakeClock:
    def __init__(self):
        self.ns = 1_000_000_000

    def __call__(self) -> int:
        return self.ns


# --- the watchdog, on an injected clock ------------------------------------------------------------

@pytest.mark.unit
def test_the_watchdog_fires_only_past_its_timeout_without_progress():
    clock = FakeClock()
    dog = Watchdog(2.0, clock)
    assert dog.overdue(True) is None                 # the first check starts the wait
    clock.ns += 2_000_000_000                        # exactly the timeout: not yet
    assert dog.overdue(True) is None
    clock.ns += 1
    assert dog.overdue(True) == pytest.approx(2.000000001)
    dog.progressed()                                 # progress restarts the wait
    assert dog.overdue(True) is None
    clock.ns += 1_500_000_000
    assert dog.overdue(True) is None
    clock.ns += 10_000_000_000
    assert dog.overdue(False) is None                # not waiting: never overdue, and the wait restarts
    clock.ns += 1_999_999_999
    assert dog.overdue(True) is None
    assert dog.progress == 1


@pytest.mark.unit
@pytest.mark.parametrize("timeout, period", [(0.4, 0.1), (2.0, 0.5), (60.0, 0.5)])
def test_the_watchdog_is_checked_a_quarter_of_its_timeout_at_most_every_half_second(timeout, period):
    assert Watchdog(timeout, FakeClock()).period_s == pytest.approx(period)


# --- the input gate ----------------------------------------------------------------------------------

def _gate():
    said = []
    return InputGate(said.append), said


@pytest.mark.unit
def test_the_gate_passes_inputs_only_while_active_and_counts_the_rest():
    gate, _ = _gate()
    owner, got = types.SimpleNamespace(active=False), []
    take = gate.gated("joint_states", got.append, owner)
    take(1)
    take(2)
    owner.active = True
    take(3)
    assert got == [3] and gate.ignored == {"joint_states": 2} and gate.rejected == {}


@pytest.mark.unit
def test_the_gate_counts_and_says_each_rejection():
    gate, said = _gate()
    gate.reject("a", "why 1")
    gate.reject("a", "why 2")
    gate.reject("b", "why 3")
    assert gate.rejected == {"a": 2, "b": 1}
    assert said == ["rejected message #1 on a: why 1", "rejected message #2 on a: why 2",
                    "rejected message #1 on b: why 3"]


@pytest.mark.unit
def test_the_gate_refuses_stale_and_early_stamps_at_its_bounds():
    gate, said = _gate()
    gate.limit_age(0.05, 0.01)
    now = 10_000_000_000
    assert gate.fresh("t", now - 50_000_000, now)          # exactly max_age old: used
    assert not gate.fresh("t", now - 50_000_001, now)
    assert gate.fresh("t", now + 10_000_000, now)          # exactly max_lead ahead: used
    assert not gate.fresh("t", now + 10_000_001, now)
    assert gate.rejected == {"t": 2}
    assert "old (watchdog.max_age = 0.05 s" in said[0] and "in the future (watchdog.max_lead = 0.01 s" in said[1]


@pytest.mark.unit
def test_the_gate_takes_a_stamp_on_the_grid_within_the_session_only():
    sc = scenario.load("paper-3.1a", SHORT)
    ticks = sc.ticks
    gate, _ = _gate()

    def msg(ns):
        m = types.SimpleNamespace(header=types.SimpleNamespace(stamp=msgs.stamp_of(ns)))
        return m
    assert gate.tick(ticks, ticks.total, "t", msg(ticks.ns(3))) == 3
    assert gate.tick(ticks, ticks.total, "t", msg(ticks.ns(3) + 1)) is None          # off the grid
    assert gate.tick(ticks, ticks.total, "t", msg(ticks.ns(ticks.total))) is None    # past the session
    assert gate.rejected == {"t": 2}


# --- the trust monitor -------------------------------------------------------------------------------

class _Sub:
    def __init__(self, n):
        self.n = n

    def get_publisher_count(self):
        return self.n


def _trust_node(allowed=0):
    return types.SimpleNamespace(values={"graph.extra_publishers": allowed}, mode="lockstep",
                                 resolve_topic_name=lambda t: "/" + t, get_publishers_info_by_topic=lambda t: [],
                                 get_node_names_and_namespaces=lambda: [], get_namespace=lambda: "/")


@pytest.mark.unit
def test_trust_counts_publishers_beyond_the_graphs_own_and_the_peak_of_matches(monkeypatch):
    from rehab_runtime import trust
    monkeypatch.setattr(trust, "strangers", lambda node, topic, mode=None: ["/stranger"])
    matched = []
    mon = TrustMonitor(_trust_node(), lambda: matched.append(1))
    sub = _Sub(1)                                      # the plant alone publishes joint_states
    mon.watch(topics.JOINT_STATES, sub)
    mon.watch("not_a_graph_topic", _Sub(5))            # not the graph's to check
    assert mon.intrusion() is None and mon.intruded == {}
    sub.n = 3
    why = mon.intrusion()
    assert why.startswith(INTRUDER) and "/joint_states: 2 publisher(s) beyond the graph's own: /stranger" in why
    assert mon.intruded == {topics.JOINT_STATES: 2}
    sub.n = 1                                          # one that matched and left still counts: the peak
    mon.events(topics.JOINT_STATES, None).matched(types.SimpleNamespace(current_count=4))
    assert matched == [1] and "3 publisher(s)" in mon.intrusion() and mon.intruded == {topics.JOINT_STATES: 3}
    mon.reset()                                        # configure again: nothing watched, the count kept
    assert mon.intrusion() is None and mon.intruded == {topics.JOINT_STATES: 3}


@pytest.mark.unit
def test_trust_allows_the_stated_extra_publishers():
    mon = TrustMonitor(_trust_node(allowed=2), lambda: None)
    mon.watch(topics.COMMAND, _Sub(3))
    assert mon.intrusion() is None


# --- the diagnostics ---------------------------------------------------------------------------------

class _Pub:
    topic_name = "/diagnostics"

    def __init__(self, counts):
        self.sent, self.counts = [], counts

    def publish(self, m):
        self.sent.append(m)
        self.counts[self.topic_name] += 1


class _DiagNode:
    active = True

    def __init__(self):
        self.published = {"/diagnostics": 0, "/other": 7}
        self.pub = None
        self.now = FakeClock()
        self.steady = types.SimpleNamespace(now=lambda: types.SimpleNamespace(nanoseconds=self.now()))
        self.trust = types.SimpleNamespace(inputs={"joint_states": _Sub(1)})

    def create_publisher(self, *a):
        self.pub = _Pub(self.published)
        return self.pub

    def get_clock(self):
        return types.SimpleNamespace(now=lambda: types.SimpleNamespace(to_msg=lambda: msgs.stamp_of(5)))

    def get_fully_qualified_name(self):
        return "/n"

    def hardware_id(self):
        return "/a+b"


def _last(node) -> tuple[DiagnosticStatus, dict]:
    st = node.pub.sent[-1].status[0]
    return st, msgs.status_values(st)


@pytest.mark.unit
@pytest.mark.parametrize("state, refused", [(State.RUNNING, None), (State.COMPLETE, None),
                                            (State.STOPPED_EARLY, None), (State.REFUSED, "activate")])
def test_a_report_says_the_nodes_state_and_counts_itself(state, refused):
    node = _DiagNode()
    d = Diagnostics(node)
    d.report(DiagnosticStatus.WARN, "said", {"rejected": {}}, state, refused)
    st, v = _last(node)
    assert st.level == DiagnosticStatus.WARN and st.message == "said" and st.name == "/n"
    assert v[STATE_KEY] == state and v.get(REFUSED_KEY) == refused
    assert v["published"] == {"/diagnostics": 1, "/other": 7}      # this one included
    assert node.published["/diagnostics"] == 1


@pytest.mark.unit
def test_the_periodic_report_rates_progress_and_names_its_level():
    node = _DiagNode()
    d = Diagnostics(node)
    d.periodic(10, {}, [], {"e_stop": False}, None)      # the first: over the nominal second
    st, v = _last(node)
    assert st.level == DiagnosticStatus.OK and st.message == "running" and v["rate_hz"] == 0.0
    assert v[STATE_KEY] == State.RUNNING and v["publishers/joint_states"] == 1 and st.hardware_id == "/a+b"
    node.now.ns += 2_000_000_000
    d.periodic(510, {"t": 2}, [], {"_warn": ""}, None)
    st, v = _last(node)
    assert v["rate_hz"] == 250.0 and st.level == DiagnosticStatus.WARN and st.message.startswith("2 input(s) rejected")
    node.now.ns += 1_000_000_000
    d.periodic(510, {"t": 2}, ["joint_states"], {}, None)
    assert _last(node)[0].level == DiagnosticStatus.STALE
    d.periodic(510, {"t": 2}, ["joint_states"], {}, "e-stop")
    assert _last(node)[0].level == DiagnosticStatus.ERROR and _last(node)[0].message == "robot held: e-stop"


# --- the rclpy compatibility module --------------------------------------------------------------------

@pytest.mark.unit
def test_rclpy_is_the_checked_version_and_a_missing_internal_is_named_in_one_line():
    """The rclpy imported is a checked one; another is said, naming what to check; an internal that is gone
    fails where it is used, in one line naming it (the version of a wheel, apt or source build alike)."""
    assert rclpy_compat.installed_version() in rclpy_compat.CHECKED
    assert rclpy_compat.unchecked(rclpy_compat.CHECKED[0]) is None
    why = rclpy_compat.unchecked("8.0.0")
    assert "\n" not in why and why.startswith("rclpy 8.0.0 is not the checked 7.1.5")
    assert "_service_change_state" in why and "_parameter_overrides" in why and "CHECKED" in why
    assert "(version unknown)" in rclpy_compat.unchecked(None)

    class Node:                 # an rclpy whose node has no _parameter_overrides
        pass
    with pytest.raises(rclpy_compat.Missing, match=r"has no Node\._parameter_overrides, which rehab_runtime.rclpy_compat"):
        rclpy_compat.parameter_overrides(Node())


# --- counted publishers and the managed-node base, on plain rclpy nodes -----------------------------

@pytest.mark.ros
def test_counted_publishers_count_what_they_send(ros):
    node = ros.node("parts_counter")
    counter = PublishCounter()
    pub = counter.create(node, String, "counted", 10)
    for _ in range(3):
        pub.publish(String(data="x"))
    assert counter.counts == {"/counted": 3}
    assert pub in node.publishers


class Part(ManagedNode):
    """A managed node whose configure makes a publisher and a timer (or fails, when told to)."""

    def __init__(self, context, fail=False):
        self.fail, self.refused = fail, []
        super().__init__("parts_managed", context=context)

    def _build(self):
        if self.fail:
            raise ValueError("parameter 'x' is bad")
        self.pub = self.create_publisher(String, "managed_out", 10)
        self.ticks = 0
        self.timer = self.create_timer(0.01, self._tick)

    def _tick(self):
        self.ticks += 1

    def report_refusal(self, transition):
        self.refused.append(transition)


@pytest.mark.ros
def test_the_managed_base_builds_gates_and_destroys_what_configure_made(ros):
    node = ros.add(Part(ros.context))
    before = set(node.publishers)
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS and node.configured
    node.pub.publish(String(data="dropped"))           # not active: a lifecycle publisher drops it, uncounted
    assert node.published["/managed_out"] == 0
    for _ in range(20):
        ros.spin()
    assert node.ticks == 0                               # its timer acts only while active
    node.trigger_activate()
    node.pub.publish(String(data="sent"))
    assert node.active and node.published["/managed_out"] == 1
    wait_until(lambda: node.ticks > 2, 5.0, ros.spin, "the timer while active")
    node.trigger_deactivate()
    node.trigger_cleanup()
    assert set(node.publishers) == before and node.timer not in node.timers and not node.configured


@pytest.mark.ros
def test_a_refused_configure_is_said_once_and_leaves_nothing(ros):
    node = ros.add(Part(ros.context, fail=True))
    before = set(node.publishers)
    assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
    assert node.refused == ["configure"] and node.refusal == "parts_managed: refused to configure: parameter 'x' is bad"
    assert set(node.publishers) == before and not node.configured


@pytest.mark.ros
def test_an_unavailable_transition_is_answered_false_and_the_node_lives_on(ros):
    node = ros.add(Part(ros.context))
    client = ros.node("parts_manager").create_client(ChangeState, "/parts_managed/change_state")
    wait_until(client.service_is_ready, 10.0, ros.spin, "change_state")

    def ask(tid):
        fut = client.call_async(ChangeState.Request(transition=Transition(id=tid)))
        wait_until(fut.done, 10.0, ros.spin, "change_state's answer")
        return fut.result().success
    assert not ask(Transition.TRANSITION_ACTIVATE)            # unconfigured: activate is not offered
    assert ask(Transition.TRANSITION_CONFIGURE) and node.configured


# --- a graph node asked to stop through its method --------------------------------------------------------

@pytest.mark.ros
def test_a_node_asked_to_stop_says_so_with_its_state(ros):
    from rehab_bringup import inprocess
    sc = scenario.load("paper-3.1a", SHORT)
    heard = []
    ros.node("parts_listener").create_subscription(DiagnosticArray, "/diagnostics", heard.append, topics.GRAPH_QOS)
    obs = inprocess.build_graph(sc, context=ros.context, nodes=(P.OBSERVER,))[P.OBSERVER]
    ros.add(obs)
    assert obs.active and obs.stop_cause() == "deactivated (lifecycle)"
    obs.request_stop("SIGTERM")
    assert obs.stop_requested_by == "SIGTERM" and not obs.active and obs.stop_cause() == "stopped by SIGTERM"
    wait_until(lambda: heard, 5.0, ros.spin, "its last diagnostics")
    said = [(st.message, msgs.status_values(st)[STATE_KEY]) for arr in heard for st in arr.status]
    assert said == [("stopped by SIGTERM before the end of its session", "STOPPED_EARLY")], said


def _said(heard) -> list:
    return [(st.message, msgs.status_values(st)) for arr in heard for st in arr.status]


@pytest.mark.ros
def test_a_node_says_refused_naming_the_transition_then_complete_at_its_end(ros):
    from aan_controller.observer_node import LockstepObserver
    from rehab_bringup import inprocess
    sc = scenario.load("paper-3.1a", SHORT)
    heard = []
    ros.node("parts_listener").create_subscription(DiagnosticArray, "/diagnostics", heard.append, topics.GRAPH_QOS)
    wrong = ros.add(LockstepObserver(context=ros.context, parameter_overrides=inprocess.parameter_overrides(
        sc, P.OBSERVER, {"graph.autostart": False, "graph.mode": "realtime"})))
    assert wrong.trigger_configure() == TransitionCallbackReturn.FAILURE       # the class of another mode
    wait_until(lambda: _said(heard), 5.0, ros.spin, "the refusal on /diagnostics")
    [(refusal, r)] = _said(heard)
    assert refusal == wrong.refusal and refusal.startswith(f"{P.OBSERVER}: refused to configure: ")
    assert r["state"] == "REFUSED" and r["refused"] == "configure"
    ros.nodes.remove(wrong)
    ros.executor.remove_node(wrong)
    wrong.destroy_node()
    heard.clear()
    obs = ros.add(inprocess.build_graph(sc, context=ros.context, nodes=(P.OBSERVER,))[P.OBSERVER])
    obs.finish()
    wait_until(lambda: _said(heard), 5.0, ros.spin, "the end on /diagnostics")
    [(end, e)] = _said(heard)
    assert end == "session complete" and e["state"] == "COMPLETE" and "refused" not in e


# --- the one safety component of the nodes that command the robot -----------------------------------

class _Holder(RobotSafety):
    """A host of RobotSafety the test writes: its state, its log and its safety events recorded."""

    def __init__(self, refuse=None):
        sc = scenario.load("paper-3.1a")
        self.values = sc.values
        self.state = ((0.5, 0.3), (0.1, -0.2), None, 7)
        self.errors, self.events, self.ended, self.refuse = [], [], [], refuse
        self.make_stop(link_constants(sc.robot), 5.0, sc.dt)

    def get_logger(self):
        return types.SimpleNamespace(error=self.errors.append)

    def safety_event(self, kind, **fields):
        self.events.append((kind, fields))

    def held_state(self):
        return self.state

    def stop_engaged(self, reason, abort):
        self.ended.append((reason, abort))

    def reset_refused(self):
        return self.refuse


@pytest.mark.unit
def test_the_stop_latches_once_says_so_once_and_keeps_its_first_reason():
    h = _Holder()
    assert h.engage_stop("torque commands stale") is True
    h.state = ((9.0, 9.0), (0.0, 0.0), None, 8)
    assert h.engage_stop("e-stop", abort=False) is False          # latched: the first reason, the first pose
    assert h.stop.reason == "torque commands stale" and h.stop.pose == (0.5, 0.3)   # tau None: q itself held
    assert h.errors == ["protective stop: torque commands stale"]
    assert h.events == [("protective_stop", {"reason": "torque commands stale", "pose": (0.5, 0.3), "q": (0.5, 0.3),
                                             "dq": (0.1, -0.2)})]
    assert h.ended == [("torque commands stale", True)]           # what else it ends: asked once, with abort


@pytest.mark.unit
def test_the_e_stop_engages_it_and_a_reset_releases_it_naming_what_it_held_for():
    h = _Holder()
    h.on_e_stop()
    assert h.stop.reason == "e-stop"
    assert h.on_safety_reset() is True and not h.stop.engaged
    assert h.events[-1] == ("reset", {"reason": "e-stop"})
    assert h.on_safety_reset() is False and len(h.events) == 2       # nothing held: nothing said


@pytest.mark.unit
def test_a_reset_the_node_refuses_leaves_the_stop_latched_and_says_why():
    h = _Holder(refuse="velocity fault latched")
    h.engage_stop("velocity fault latched", abort=False)
    assert h.on_safety_reset() is False and h.stop.engaged
    assert h.errors[-1] == "safety_reset refused: velocity fault latched"
    assert [k for k, _ in h.events] == ["protective_stop"]
