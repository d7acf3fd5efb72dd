"""The live view (``./rehab session --view``, ``live_view``): a client of the Foxglove WebSocket protocol
written here (the ``websockets`` package; nothing of the project's) connects during a session,
subscribes, decodes the CDR with the schema the server advertises (mcap-ros2-support's decoder), and
finds what the bag holds; in process (ros tier), the graph's typed messages reach such a client with
their installed definitions as the advertised schemas, under either subprotocol name; with several
robots (system), one view serves every robot's namespace. Client publishing: test_live_view_publish."""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_share_directory
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from aan_core import scenario
from rehab_bag.live_view import SUBPROTOCOLS, LiveViewNode
from rehab_runtime import msgs, topics, typed

from helpers import assert_equal_to_offline, children_of, comparable, sample_summary, session_with_view, wait_until

PROTOCOL = "foxglove.sdk.v1"
WANT = ("/joint_states", "/stiffness")


def _session(tmp_path, *extra):
    """``./rehab session paper-3.1a --view 0`` (2 trials, recorded), its output read line by line."""
    out, bag = tmp_path / "view.json", tmp_path / "view.mcap"
    p, lines, url = session_with_view("paper-3.1a", "--view", "0", "--set", "trials=2", "--bag", str(bag),
                                      "--json", str(out), *extra)
    return p, lines, url, out, bag


class _Subscriber:
    """Subscribes to the channels of ``want`` (None: every one) as they are advertised (``topic``:
    subscription id → topic, ``schemas``: topic → its advertised channel). foxglove-sdk 0.30.3 sends an
    advertisement before it registers the channel for the client (and may be descheduled between the
    two), so a subscription sent at once is now and then refused with a status "Unknown channel ID: N"
    (under load, a few in a hundred of the channels advertised to a connected client): a correct
    client subscribes again, here on each message it reads after the refusal (the view's server time
    comes at 10 Hz), at most ``RETRIES`` times per channel; ``statuses`` keeps every status."""

    RETRIES = 50

    def __init__(self, ws, want=WANT):
        self.ws, self.want = ws, want
        self.topic: dict = {}
        self.schemas: dict = {}
        self.statuses: list = []
        self._sub_of: dict = {}     # channel id → subscription id
        self._tries: dict = {}      # channel id → subscriptions sent
        self._refused: set = set()  # channel ids to subscribe again

    def read(self, m) -> tuple | None:
        """Handle a message ``m`` from the server (None: ``recv`` timed out): ``(topic, log time ns,
        payload)`` for message data, else None. The channels refused before it are subscribed again."""
        for channel in [c for c in self._refused if self._tries[c] <= self.RETRIES]:
            self._refused.discard(channel)
            self._subscribe(channel)
        if isinstance(m, bytes) and m[0] == 0x01:       # message data: subscription id, log time, payload
            sid, log_ns = struct.unpack_from("<IQ", m, 1)
            return self.topic[sid], log_ns, bytes(m[13:])
        op = json.loads(m) if isinstance(m, str) else {}
        if op.get("op") == "advertise":
            for ch in op["channels"]:
                if (self.want is None or ch["topic"] in self.want) and ch["topic"] not in self.schemas:
                    self.schemas[ch["topic"]] = ch
                    self.topic[len(self.topic) + 1] = ch["topic"]
                    self._sub_of[ch["id"]] = len(self.topic)
                    self._subscribe(ch["id"])
        elif op.get("op") == "status":
            self.statuses.append(op.get("message"))
            # not again at once: the server may still be between advertising and registering it
            if (refused := re.fullmatch(r"Unknown channel ID: (\d+)", op.get("message", ""))) \
                    and int(refused[1]) in self._sub_of:
                self._refused.add(int(refused[1]))
        return None

    def _subscribe(self, channel: int) -> None:
        self._tries[channel] = self._tries.get(channel, 0) + 1
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": self._sub_of[channel],
                                                                       "channelId": channel}]}))


def _client(url: str, got: dict, viewer: dict, done: threading.Event, want=WANT) -> None:
    """Subscribe to ``want`` as their channels are advertised; keep every message (log time, payload) by
    topic in ``got``; ``viewer["sub"]``: its :class:`_Subscriber`. Its queue is unbounded (``max_queue``):
    it reads everything until ``done``, and its close then completes at once (a bounded one that is full
    stops reading, and the server's answer to its close waits behind the data)."""
    with connect(url, subprotocols=[PROTOCOL], open_timeout=10, max_size=None, max_queue=None) as ws:
        sub = viewer["sub"] = _Subscriber(ws, want)
        while not done.is_set():
            try:
                m = ws.recv(timeout=0.5)
            except TimeoutError:
                m = None
            except ConnectionClosed:
                return
            if data := sub.read(m):
                got.setdefault(data[0], []).append(data[1:])


def _typed_messages() -> dict:
    """One message of each of the graph's typed topics (rehab_runtime.typed), NaN where not measured."""
    return {"/trial_summary": typed.summary_msg(sample_summary(0) | {"w": None, "observer_error": None},
                                                stamp=msgs.stamp_of(10 ** 9), law="compensated", period=0.5),
            "/stiffness": typed.stiffness_msg((12.5, -0.75, 3.0), msgs.stamp_of(10 ** 7)),
            "/trial_event": typed.event_msg("session_end", 11, tick=101, counters={"rejected": {}, "saturated_steps": 2}),
            "/safety_event": typed.safety_msg("protective_stop", "/robot_sim", 12, reason="e-stop", pose=(0.5, -0.25),
                                              q=(0.5, -0.25), dq=(0.125, -2.0)),
            "/trial_status": typed.status_msg("running", 16, trial=1, trials_done=0, period=0.5, phase=0.25,
                                              elapsed=0.26, error=(1e-3, -2e-3), commands=250)}


@pytest.mark.ros
def test_a_typed_message_published_in_process_reaches_a_viewer_decodable_with_the_advertised_schema(ros):
    """The live view in process, the graph's typed messages published beside it: a Foxglove client
    written here is advertised each topic with its type's name and, as its ros2msg schema, the
    definition installed with rehab_interfaces (the .msg file verbatim, each dependency after it), and
    decodes what it is sent with that schema alone to the message published, field for field."""
    view = ros.add(LiveViewNode(context=ros.context, parameter_overrides=[
        Parameter("port", value=0), Parameter("max_rate", value=0.0), Parameter("discovery_period", value=0.05)]))
    sent = _typed_messages()
    peer = ros.node("typed_peer")
    pubs = {t: peer.create_publisher(type(m), t, topics.qos_of(t)) for t, m in sent.items()}
    wait_until(lambda: all(t in view._subs and p.get_subscription_count() > 0 for t, p in pubs.items()), 10.0,
               ros.spin, "the view's subscriptions")
    got, viewer, done = {}, {}, threading.Event()
    client = threading.Thread(target=_client, args=(view.url, got, viewer, done, tuple(sent)), daemon=True)
    client.start()

    def publish_and_spin():
        # the view is volatile and best effort: only what comes after the client subscribed reaches it
        for t in set(sent) - set(got):
            pubs[t].publish(sent[t])
        ros.spin(0.02)
    try:
        wait_until(lambda: set(got) >= set(sent), 30.0, publish_and_spin, "each typed topic at the viewer")
    finally:
        done.set()
        client.join(timeout=10)
    for t, m in sent.items():
        ch = viewer["sub"].schemas[t]
        name = topics.GRAPH_TOPICS[t.lstrip("/")]
        pkg, _, short = name.split("/")
        installed = (Path(get_package_share_directory(pkg)) / "msg" / f"{short}.msg").read_text()
        assert (ch["schemaName"], ch["encoding"], ch["schemaEncoding"]) == (name, "cdr", "ros2msg")
        assert ch["schema"].split("\n" + "=" * 80 + "\n")[0] == installed and "MSG: std_msgs/Header" in ch["schema"]
        decode = DecoderFactory().decoder_for("cdr", Schema(id=1, name=name, encoding="ros2msg",
                                                            data=ch["schema"].encode()))
        for _, data in got[t]:
            assert comparable(decode(data)) == comparable(m), t


def _first_messages(url: str, offer: list, topic: str) -> tuple:
    """Connect offering ``offer``; ``(subprotocol the server chose, its serverInfo, the advertisement of
    ``topic``)`` once that channel is advertised (10 s at most)."""
    with connect(url, subprotocols=offer, open_timeout=10, max_size=None) as ws:
        info = json.loads(ws.recv(timeout=10))
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            op = json.loads(m) if isinstance(m := ws.recv(timeout=10), str) else {}
            if op.get("op") == "advertise" and (ch := [c for c in op["channels"] if c["topic"] == topic]):
                return ws.subprotocol, info, ch[0]
        raise AssertionError(f"{topic} was not advertised within 10 s")


@pytest.mark.ros
def test_a_client_offering_either_subprotocol_is_served_and_one_offering_neither_is_refused(ros, capfd):
    """foxglove-sdk's server takes foxglove.sdk.v1 alone; the view's front takes foxglove.websocket.v1
    too (older Foxglove Studio and Lichtblick): a client offering either gets it back in the handshake,
    the server's serverInfo first, then the advertisement of a topic published beside the view (its
    type and ros2msg schema); one offering both gets foxglove.sdk.v1. A client offering neither gets
    HTTP 400, and the view's log says so in one line however often it comes back."""
    view = ros.add(LiveViewNode(context=ros.context, parameter_overrides=[
        Parameter("port", value=0), Parameter("discovery_period", value=0.05)]))
    pub = ros.node("state_peer").create_publisher(JointState, "/joint_states", topics.qos_of(topics.JOINT_STATES))
    wait_until(lambda: "/joint_states" in view._subs, 10.0, ros.spin, "the view's channel")
    assert SUBPROTOCOLS == ("foxglove.sdk.v1", "foxglove.websocket.v1")
    for offer, chosen in (([SUBPROTOCOLS[0]], SUBPROTOCOLS[0]), ([SUBPROTOCOLS[1]], SUBPROTOCOLS[1]),
                          ([SUBPROTOCOLS[1], SUBPROTOCOLS[0]], SUBPROTOCOLS[0])):
        got, info, ch = _first_messages(view.url, offer, "/joint_states")
        assert got == chosen, (offer, got)
        assert info["op"] == "serverInfo" and info["capabilities"] == ["time"], info
        assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == ("cdr", "sensor_msgs/msg/JointState", "ros2msg")
        assert ch["schema"].startswith("# This is a message that holds data to describe the state of a set of")
    assert pub.get_subscription_count() == 1
    for _ in range(2):
        with pytest.raises(InvalidStatus) as refused:
            connect(view.url, subprotocols=["foxglove.websocket.v2"], open_timeout=10)
        assert refused.value.response.status_code == 400
    assert view._front.refused == 2
    said = [ln for ln in capfd.readouterr().err.splitlines() if "refused a client offering" in ln]
    assert len(said) == 1 and "foxglove.websocket.v2" in said[0] and "foxglove.websocket.v1" in said[0], said


@pytest.mark.system
def test_a_viewer_during_a_session_sees_what_the_bag_holds(tmp_path):
    p, lines, url, out, bag = _session(tmp_path, "--set", "trial_period=3.0")     # 600 states at the view's 100 Hz
    got, viewer, done = {}, {}, threading.Event()
    client = threading.Thread(target=_client, args=(url, got, viewer, done), daemon=True)
    client.start()
    try:
        p.wait(timeout=600)
    finally:
        done.set()
        client.join(timeout=10)
    assert p.returncode == 0, "".join(lines)[-3000:]
    res = json.loads(out.read_text())
    assert res["view"] == url
    schemas, statuses = viewer["sub"].schemas, viewer["sub"].statuses
    assert_equal_to_offline(res, scenario.load("paper-3.1a", {"trials": 2, "trial_period": 3.0}))
    with open(bag, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        bag_schemas = {c.topic: r.get_summary().schemas[c.schema_id] for c in r.get_summary().channels.values()}
        recorded = {t: [] for t in WANT}
        for _, channel, _, m in r.iter_decoded_messages(topics=list(WANT)):
            recorded[channel.topic].append(m)
    for topic in WANT:
        ch = schemas[topic]     # the same full definition as the bag's, so a viewer needs no ROS install
        assert (ch["encoding"], ch["schemaEncoding"]) == ("cdr", "ros2msg")
        assert (ch["schemaName"], ch["schema"]) == (bag_schemas[topic].name, bag_schemas[topic].data.decode())
        assert len(got.get(topic, [])) > 50, ({t: len(v) for t, v in got.items()}, statuses)
    decode = {t: DecoderFactory().decoder_for("cdr", Schema(id=1, name=schemas[t]["schemaName"], encoding="ros2msg",
                                                            data=schemas[t]["schema"].encode())) for t in WANT}
    by_stamp = {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in recorded["/joint_states"]}
    for log_ns, data in got["/joint_states"]:
        m = decode["/joint_states"](data)
        twin = by_stamp[(m.header.stamp.sec, m.header.stamp.nanosec)]
        # the view's time is the session's (lockstep: the plant's simulated clock), not the wall's
        assert abs(log_ns - (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)) < 0.5e9, log_ns
        assert (list(m.name), list(m.position), list(m.velocity)) == (list(twin.name), list(twin.position),
                                                                     list(twin.velocity))
    # max_rate (100 Hz): thinned for the viewer, never for the bag
    assert len(got["/joint_states"]) < 0.5 * len(recorded["/joint_states"])
    # K(t) is stamped with the state it answers: what the viewer got is the bag's K of that stamp
    k_of = {(m.header.stamp.sec, m.header.stamp.nanosec): list(m.k) for m in recorded["/stiffness"]}
    for _, data in got["/stiffness"]:
        m = decode["/stiffness"](data)
        assert list(m.k) == k_of[(m.header.stamp.sec, m.header.stamp.nanosec)]


@pytest.mark.system
def test_a_viewer_that_never_reads_does_not_hold_the_graph_nor_does_the_view_lost(tmp_path):
    """A client that subscribes to every topic of the graph, reads until WANT's messages arrive, then
    never reads: trial 1 still runs (the server dropped for it instead of waiting); then the view's
    process is killed (SIGKILL): the session still ends, equal to offline, with a complete bag and the
    view's exit in its JSON, and the port refuses a connection."""
    p, lines, url, out, bag = _session(tmp_path)
    with connect(url, subprotocols=[PROTOCOL], open_timeout=10, max_size=None) as ws:
        sub, delivered = _Subscriber(ws, want=None), set()
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not set(WANT) <= delivered:     # its subscriptions hold
            if data := sub.read(ws.recv(timeout=30)):
                delivered.add(data[0])
        assert set(WANT) <= delivered, (delivered, sub.statuses)
        # from here on it never reads
        wait_until(lambda: p.poll() is not None or any(": trial 1/" in ln or ln.startswith("trial 1/") for ln in lines),
                   300, what="trial 1's end")
        view = [k for k in children_of(p.pid) if "live_view" in open(f"/proc/{k}/cmdline").read()]
        assert p.poll() is None and len(view) == 1, "".join(lines)[-2000:]
        os.kill(view[0], signal.SIGKILL)
        p.wait(timeout=600)
    assert p.returncode == 0, "".join(lines)[-3000:]
    res = json.loads(out.read_text())
    assert_equal_to_offline(res, scenario.load("paper-3.1a", {"trials": 2}))
    assert res["bag_check"]["ok"] and res["view_exit"] == -signal.SIGKILL
    with pytest.raises(OSError):
        connect(url, subprotocols=[PROTOCOL], open_timeout=5)


@pytest.mark.system
def test_bag_view_serves_a_recorded_bag_as_the_live_view_serves_a_session(tmp_path):
    """``./rehab bag view BAG``: a client written here subscribes to /joint_states and gets the bag's
    own messages, byte for byte, in the bag's order, with the bag's schema; the server ends after the
    last one."""
    bag = tmp_path / "short.mcap"
    rec = subprocess.run([sys.executable, "-m", "rehab_bringup.session", "paper-3.1a", "--set", "trials=1",
                          "--set", "trial_period=1.0", "--bag", str(bag)], capture_output=True, text=True, timeout=300)
    assert rec.returncode == 0, rec.stdout[-2000:] + rec.stderr[-2000:]
    with open(bag, "rb") as f:
        r = make_reader(f)
        recorded = [m.data for _, c, m in r.iter_messages(topics=["/joint_states"], log_time_order=True)]
        schema = next(r.get_summary().schemas[c.schema_id] for c in r.get_summary().channels.values()
                      if c.topic == "/joint_states")
    p = subprocess.Popen([sys.executable, "-u", "-m", "rehab_bag.bagtool", "view", str(bag), "--port", "0",
                          "--speed", "2"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    first = p.stdout.readline()
    assert first.startswith("bag view on ws://"), first + p.stdout.read()
    got, viewer, done = {}, {}, threading.Event()
    client = threading.Thread(target=_client, args=(first.split()[3].rstrip(":"), got, viewer, done), daemon=True)
    client.start()
    try:
        rest = p.communicate(timeout=120)[0]
    finally:
        done.set()
        client.join(timeout=10)
    assert p.returncode == 0 and "played" in rest, rest
    assert viewer["sub"].schemas["/joint_states"]["schema"] == schema.data.decode()
    payloads = [data for _, data in got["/joint_states"]]
    assert payloads == recorded, (len(payloads), len(recorded))      # every one, in the bag's order


@pytest.mark.system
def test_one_view_serves_every_robot_of_a_session_under_its_namespace(tmp_path):
    """``./rehab session --robot a=... --robot b=... --view 0 --view-publish`` (lockstep, 2 trials of
    1 s): the URL is said once; a client sees the channels of both namespaces (/a/joint_states,
    /b/joint_states), then publishes robot a's e-stop: robot a's session fails naming it, robot b's
    (its e-stop never touched) ends with its trials; the view's log names its URL once."""
    out = tmp_path / "robots.json"
    p, lines, url = session_with_view("--robot", "a=paper-3.1a", "--robot", "b=paper-3.1a", "--view", "0",
                                      "--view-publish", "--set", "trials=2", "--set", "trial_period=1.0", "--no-bag",
                                      "--json", str(out))
    want = {"/a/joint_states", "/b/joint_states", "/a/stiffness", "/b/stiffness"}
    seen: set = set()
    with connect(url, subprotocols=[PROTOCOL], open_timeout=10, max_size=None) as ws:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not want <= seen:
            op = json.loads(m) if isinstance(m := ws.recv(timeout=120), str) else {}
            seen |= {c["topic"] for c in op.get("channels", [])} if op.get("op") == "advertise" else set()
        assert want <= seen, (sorted(seen), "".join(lines)[-2000:])
        ws.send(json.dumps({"op": "advertise", "channels": [
            {"id": 1, "topic": "/a/e_stop", "encoding": "json", "schemaName": "std_msgs/msg/Bool"}]}))
        ws.send(b"\x01" + struct.pack("<I", 1) + b'{"data": true}')
        p.wait(timeout=600)
    text = "".join(lines)
    assert sum(ln.startswith("live view: ws://") for ln in lines) == 1, text
    res = json.loads(out.read_text())
    assert p.returncode == 1 and set(res["errors"]) == {"a"} and "e-stop" in res["errors"]["a"], text[-3000:]
    assert len(res["robots"]["b"]["trials"]) == 2
    assert not any(d.get("e_stops") for d in res["robots"]["b"]["nodes"].values())
    assert "/a/robot_sim: the robot was held" in res["errors"]["a"] and "the last: e-stop" in res["errors"]["a"], \
        res["errors"]
    view_log = (Path(res["logs"]) / "live_view.log").read_text()       # kept: a robot failed
    try:
        assert len(re.findall(r"live view on ws://", view_log)) == 1, view_log
        assert "from clients: published {'/a/e_stop': 1} (unheard 0)" in view_log, view_log
    finally:
        shutil.rmtree(res["logs"], ignore_errors=True)
