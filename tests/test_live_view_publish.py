"""The live view's client publishing (``client_publish``, ``./rehab session --view --view-publish``): a
Foxglove client written here (the ``websockets`` package) advertises channels and publishes on them; the
truth is what subscriber nodes of the test receive and which publishers the graph shows, never the
view's own word alone. In process (ros tier): what reaches the operator topics, what never does, and
that by default nothing is taken; a real-time session (system): the client's e-stop is the graph's
protective stop."""
from __future__ import annotations

import json
import re
import shutil
import struct
import subprocess
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Empty
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from rehab_bag.live_view import SDK_SUBPROTOCOL, LiveViewNode
from rehab_bringup.processes import fifo_priority_error
from rehab_interfaces.msg import SafetyEvent, TrialCommand
from rehab_runtime import topics

from helpers import session_with_view, wait_until


def _view(ros, *params, ns=None):
    view = ros.add(LiveViewNode(context=ros.context, namespace=ns, parameter_overrides=[
        Parameter("port", value=0), Parameter("discovery_period", value=0.05), *params]))
    return view


def _advertise(ws, *channels) -> None:
    """``channels``: (id, topic, encoding, schema name)."""
    ws.send(json.dumps({"op": "advertise", "channels": [
        {"id": i, "topic": t, "encoding": e, "schemaName": n} for i, t, e, n in channels]}))


def _send(ws, channel: int, payload: bytes) -> None:
    ws.send(b"\x01" + struct.pack("<I", channel) + payload)        # client message data


def _statuses(ws) -> list:
    """The status texts the server has sent so far (what is buffered: the client reads in the background)."""
    out = []
    while True:
        try:
            m = ws.recv(timeout=0)
        except TimeoutError:
            return out
        if isinstance(m, str) and (op := json.loads(m)).get("op") == "status":
            out.append(op["message"])


def _view_publishers(node, topic: str) -> list:
    return [i for i in node.get_publishers_info_by_topic(topic) if i.node_name == "live_view"]


@pytest.mark.ros
def test_a_client_publishes_to_the_operator_topics_of_the_views_namespace_and_to_nothing_else(ros, capfd):
    """A view in /finger1 with client_publish: a client advertises its e_stop (a relative name, JSON),
    its safety_reset (CDR, the short type name) and its trial_manager/command (JSON, a nested header),
    and three channels it must not have: /finger1/joint_states (not an operator topic), /e_stop (the
    root namespace's, not the view's) and e_stop typed String. Subscribers of the test get exactly
    the three messages, with the graph's QoS; the refused ones' messages (sent first, so handled
    before the others arrive) are counted and nothing else: the view has no publisher on those
    topics. Each refusal is one log line naming the topic and a warning status to the client; a
    message that does not decode to the type is not published."""
    peer = ros.node("operator_peer")        # its readers first: the view waits for them before it listens
    got: dict = {t: [] for t in ("/finger1/e_stop", "/finger1/safety_reset", "/finger1/trial_manager/command",
                                 "/e_stop", "/finger1/joint_states")}
    for t, cls in (("/finger1/e_stop", Bool), ("/finger1/safety_reset", Empty),
                   ("/finger1/trial_manager/command", TrialCommand), ("/e_stop", Bool)):
        peer.create_subscription(cls, t, got[t].append, topics.COMMAND_QOS)
    peer.create_subscription(JointState, "/finger1/joint_states", got["/finger1/joint_states"].append,
                             topics.GRAPH_QOS)
    ops = ("/finger1/e_stop", "/finger1/safety_reset", "/finger1/trial_manager/command")
    view = _view(ros, Parameter("client_publish", value=True), ns="/finger1")
    # a volatile writer's sample reaches only readers it has matched: the view has waited for that (the
    # second reader is the view's own: it serves every topic with a publisher, these too)
    assert [view._operator[t][2].get_subscription_count() for t in ops] == [2, 2, 2]
    command = {"header": {"stamp": {"sec": 3, "nanosec": 5}, "frame_id": "ui"}, "command": TrialCommand.START,
               "period": 2, "client": "foxglove"}
    with connect(view.url, subprotocols=[SDK_SUBPROTOCOL], open_timeout=10) as ws:
        info = json.loads(ws.recv(timeout=10))
        assert info["op"] == "serverInfo" and "clientPublish" in info["capabilities"], info
        assert info["supportedEncodings"] == ["json", "cdr"]
        _advertise(ws, (1, "e_stop", "json", "std_msgs/msg/Bool"), (2, "/finger1/safety_reset", "cdr", "std_msgs/Empty"),
                   (3, "trial_manager/command", "json", "rehab_interfaces/msg/TrialCommand"),
                   (4, "/finger1/joint_states", "json", "sensor_msgs/msg/JointState"),
                   (5, "/e_stop", "json", "std_msgs/msg/Bool"), (6, "e_stop", "json", "std_msgs/msg/String"))
        wait_until(lambda: sum(view.refused_channels.values()) == 3, 10.0, ros.spin, "the refusals")
        _send(ws, 4, json.dumps({"name": ["joint1"], "position": [1.0]}).encode())
        _send(ws, 5, b'{"data": true}')
        _send(ws, 6, b'{"data": "stop"}')
        _send(ws, 1, b'{"data": "yes"}')                   # not a Bool: not published
        _send(ws, 1, b'{"data": true}')
        _send(ws, 2, serialize_message(Empty()))
        _send(ws, 3, json.dumps(command).encode())
        wait_until(lambda: all(got[t] for t in ops), 10.0, ros.spin, "the operator topics' messages")
        # the refusals' statuses, as they come (the server sends them from its own thread)
        statuses: list = []
        said = ("/finger1/joint_states refused: clients may publish only to", "/e_stop refused: clients may publish only to",
                "/finger1/e_stop refused: its type is std_msgs/msg/Bool, not std_msgs/msg/String")
        wait_until(lambda: statuses.extend(_statuses(ws)) or all(any(w in s for s in statuses) for w in said), 10.0,
                   ros.spin, "the refusals' statuses")
    assert got["/finger1/e_stop"] == [Bool(data=True)] and len(got["/finger1/safety_reset"]) == 1
    cmd, = got["/finger1/trial_manager/command"]
    assert (cmd.command, cmd.period, cmd.client, cmd.header.frame_id, cmd.header.stamp.sec, cmd.header.stamp.nanosec) \
        == (TrialCommand.START, 2.0, "foxglove", "ui", 3, 5)
    assert got["/e_stop"] == [] and got["/finger1/joint_states"] == []
    assert _view_publishers(peer, "/e_stop") == [] and _view_publishers(peer, "/finger1/joint_states") == []
    assert all(len(_view_publishers(peer, t)) == 1 for t in ops)
    assert {i.qos_profile.durability for t in ops for i in _view_publishers(peer, t)} == {topics.COMMAND_QOS.durability}
    assert view.refused_channels == {"/finger1/joint_states": 1, "/e_stop": 1, "/finger1/e_stop": 1}
    assert view.refused_messages == {"/finger1/joint_states": 1, "/e_stop": 1, "/finger1/e_stop": 1}
    assert view.published == {t: 1 for t in ops} and view.undecodable == {"/finger1/e_stop": 1}
    assert view.unheard == {}
    for topic in ("/finger1/joint_states", "/e_stop"):
        assert sum(f"live view: {topic} refused: clients may publish only to" in s for s in statuses) == 1, statuses
    assert sum("live view: /finger1/e_stop refused: its type is std_msgs/msg/Bool, not std_msgs/msg/String" in s
               for s in statuses) == 1, statuses
    log = capfd.readouterr().err
    for topic in ("/finger1/joint_states", "/e_stop", "/finger1/e_stop"):
        assert sum(f"channel {topic} (" in ln and "nothing of it is published" in ln for ln in log.splitlines()) == 1, log


@pytest.mark.ros
def test_by_default_no_client_may_publish_the_e_stop(ros):
    """client_publish off (the default): the server does not advertise ClientPublish, refuses a
    client's /e_stop channel and drops its message (the SDK's own statuses say both), and the view
    has no publisher on /e_stop: nothing a client sends can reach it."""
    view = _view(ros)
    peer = ros.node("operator_peer")
    got: list = []
    peer.create_subscription(Bool, "/e_stop", got.append, topics.COMMAND_QOS)
    with connect(view.url, subprotocols=[SDK_SUBPROTOCOL], open_timeout=10) as ws:
        info = json.loads(ws.recv(timeout=10))
        assert info["op"] == "serverInfo" and info["capabilities"] == ["time"], info
        _advertise(ws, (1, "/e_stop", "json", "std_msgs/msg/Bool"))
        _send(ws, 1, b'{"data": true}')
        statuses: list = []
        wait_until(lambda: statuses.extend(_statuses(ws)) or len(statuses) >= 2, 10.0, ros.spin,
                   "the server's answers")
    assert statuses[:2] == ["Server does not support clientPublish capability", "Unknown channel ID: 1"], statuses
    assert _view_publishers(peer, "/e_stop") == [] and got == []
    assert view.published == {} and view.refused_channels == {}


#: the graph at real-time priority where the machine gives it, as a deployment runs (without it a busy
#: machine's stall can end the session before the client's press: then the case runs again, named)
PRIORITY = None if fifo_priority_error(40) else 40


def _realtime_session(tmp_path, attempt: int = 0):
    """``./rehab session paper-3.1a --mode realtime --view 0 --view-publish`` (3 trials of 2 s at 250 Hz,
    a gentle start, recorded; the plant's command watchdog at 1 s: the controller's commands paused for
    101 ms at its e-stop once in CI, and the plant, which had not heard the view's first press, stopped on
    them), its output read line by line."""
    out, bag = tmp_path / f"rt-{attempt}.json", tmp_path / f"rt-{attempt}.mcap"
    p, lines, url = session_with_view("paper-3.1a", "--mode", "realtime",
                                      "--layout", "sides", "--view", "0", "--view-publish", "--set", "trials=3",
                                      "--set", "trial_period=2.0", "--set", "dt=0.004", "--set", "metrics.sample_period=0.02",
                                      "--set", "initial.q=[1.3, 0.2]", "--set", "initial.dq=[0.0, 0.0]",
                                      "--set", "watchdog.command_timeout=1.0",
                                      *(["--priority", str(PRIORITY)] if PRIORITY else []),
                                      "--bag", str(bag), "--json", str(out), "--timeout", "180")
    return p, lines, url, out, bag


def _press_until_the_end(p, url) -> int:
    """A client advertises /e_stop and presses it as soon as the view listens, and again every 0.5 s (a
    button held) until the session ends. Returns the system clock's time (ns) just before the first press."""
    with connect(url, subprotocols=[SDK_SUBPROTOCOL], open_timeout=10) as ws:
        assert "clientPublish" in json.loads(ws.recv(timeout=10))["capabilities"]
        _advertise(ws, (1, "/e_stop", "json", "std_msgs/msg/Bool"))
        pressed_ns = time.time_ns()
        _send(ws, 1, b'{"data": true}')
        deadline = time.monotonic() + 300
        while p.poll() is None and time.monotonic() < deadline:
            try:
                p.wait(timeout=0.5)
            except subprocess.TimeoutExpired:
                try:
                    _send(ws, 1, b'{"data": true}')
                except ConnectionClosed:           # the view stopped with its session
                    break
        p.wait(timeout=300)
    return pressed_ns


def _stops(bag) -> tuple:
    """``(e_stops, stops)`` of the bag: ``[(log ns, data)]`` of /e_stop, and each node's first protective
    stop, ``{node: (log ns, reason)}``."""
    with open(bag, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        stops, e_stops = {}, []
        for _, channel, message, m in r.iter_decoded_messages(topics=["/e_stop", "/safety_event"]):
            if channel.topic == "/e_stop":
                e_stops.append((message.log_time, m.data))
            elif m.kind == SafetyEvent.PROTECTIVE_STOP:
                stops.setdefault(m.node, (message.log_time, m.reason))      # each node's first
    return e_stops, stops


@pytest.mark.system
@pytest.mark.alone
def test_a_clients_e_stop_in_a_realtime_session_is_the_graphs_protective_stop(tmp_path, rerun):
    """Real time, --view --view-publish: a client presses /e_stop as soon as the view listens, and again
    every 0.5 s (a button held). The bag holds the client's e-stops, and every node's first protective
    stop (safety_event PROTECTIVE_STOP) names the e-stop, the robot's among them; the session
    fails naming the e-stop (an automatic session's controller ends on a protective stop: the session
    then sends its own e-stop, after). The view's log: one message from clients published, heard.
    A run whose graph stopped on something else before the client's first press (a stall of the machine:
    stamped before both the press and the first e-stop the bag holds) tests nothing of the client: it runs
    again, named and counted, at most three times; a stop after the press that does not name it fails."""
    for attempt in range(3):
        p, lines, url, out, bag = _realtime_session(tmp_path, attempt)
        pressed_ns = _press_until_the_end(p, url)
        text = "".join(lines)
        e_stops, stops = _stops(bag)
        assert e_stops and e_stops[0][1] is True, e_stops
        first = min(pressed_ns, e_stops[0][0])
        early = {n: why for n, (t, why) in stops.items() if "e-stop" not in why and t < first}
        if not early:
            break
        if attempt == 2:
            pytest.fail(f"three runs stopped before the client's first press; the last: {early}")
        rerun(f"attempt {attempt + 1}: the graph stopped before the client's first press: {early}")
        if kept := re.search(r"(/\S*rehab-session-[^/\s]+)", text):
            shutil.rmtree(kept[1], ignore_errors=True)
    assert p.returncode == 1 and "e-stop" in text.split("error: ", 1)[-1], text[-3000:]
    # every node's first stop is the e-stop (the recorder may have matched the view's publisher after the
    # nodes did, and missed the first press: the bag's order is not the nodes')
    assert "/robot_sim" in stops and all("e-stop" in why for _, why in stops.values()), (e_stops, stops)
    work = Path(re.search(r"(/\S*rehab-session-[^/\s]+)", text)[1])       # kept: the session failed
    try:
        said = (work / "live_view.log").read_text()
        got = re.search(r"from clients: published \{'/e_stop': (\d+)\} \(unheard (\d+)\)", said)
        assert got and int(got[1]) >= 1 and int(got[2]) == 0, said
    finally:
        shutil.rmtree(work, ignore_errors=True)
