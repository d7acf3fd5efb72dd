"""The bag_recorder node over real DDS (private domain): in process, and as the executable a session
starts, stopped by SIGTERM (complete file) or SIGKILL (a prefix, recoverable)."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
from pathlib import Path

import pytest
import yaml
from ament_index_python.packages import get_package_share_directory
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from aan_core import scenario as S
from rehab_bag import mcap_bag
from rehab_bag.recorder import BagRecorderNode
from rehab_bringup.processes import executable
from rehab_interfaces.msg import StiffnessStamped, TrialSummary
from rehab_runtime import msgs, settings, topics, typed

from helpers import (
    cdr,
    comparable,
    plain,
    read_decoded,
    read_mcap,
    read_rosbags,
    sample_messages,
    sample_summary,
    type_name,
    wait_until,
)

# The fixtures ``ros`` (own Context + executor) and ``ros_domain`` (private ROS_DOMAIN_ID) are in conftest.py.

# ------------------------------------------------------------------------------------------------
# In process
# ------------------------------------------------------------------------------------------------

def _overrides(out, **extra):
    values = {"output": str(out), "discovery_period": 0.05, "max_chunk_interval": 0.1} | extra
    return [Parameter(k, value=v) for k, v in values.items()]


def _wait_matched(ros, pubs, what="the recorder's subscriptions", timeout=10.0):
    wait_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs), timeout, ros.spin, what)


@pytest.mark.ros
def test_in_process_records_every_message(ros, tmp_path):
    out = tmp_path / "rec.mcap"
    rec = ros.add(BagRecorderNode(context=ros.context, namespace="/robot1",
                                  parameter_overrides=_overrides(out, scenario_name="paper-3.1a", dt=0.01,
                                                                 trials=2, **{"graph.mode": "realtime"})))
    src = ros.node("publishers", namespace="/robot1")
    samples = sample_messages(40)
    # the graph topics as relative names in /robot1 (its clock too), plus one topic the recorder only
    # finds by discovery
    name = {t: t.lstrip("/") for t, _ in samples}
    first = dict(reversed(samples))         # each topic's first message (its type)
    pubs = {t: src.create_publisher(type(m), name[t], topics.qos_of(t)) for t, m in first.items()}
    pubs["/extra"] = src.create_publisher(String, "extra/chatter", 10)
    _wait_matched(ros, pubs.values())
    sent = list(samples) + [("/extra", String(data=f"s{i}")) for i in range(40)]
    for t, m in sent:
        pubs[t].publish(m)
    full = {"/robot1" + t: t for t in pubs if t != "/extra"}   # recorded name → key
    full["/robot1/extra/chatter"] = "/extra"
    want = {topic: sum(1 for t, _ in sent if t == short) for topic, short in full.items()}
    wait_until(lambda: all(rec.counts.get(t, 0) >= n for t, n in want.items()), 10.0, ros.spin,
                   "every message at the recorder")
    info = rec.close()
    assert {t: info["topics"].get(t) for t in want} == want     # (plus /rosout, /parameter_events)
    for got in (read_mcap(out), read_rosbags(out)):
        for topic, short in full.items():
            mine = [m[-1] for m in got if m[0] == topic]
            assert mine == [plain(m) for t, m in sent if t == short], topic
            assert {m[1] for m in got if m[0] == topic} == {type_name(next(m for t, m in sent if t == short))}
    # what DDS delivered is byte for byte the CDR the tests' encoder writes (conftest's claim)
    with open(out, "rb") as f:
        r = make_reader(f)
        raw = [(c.topic, m.data) for _, c, m in r.iter_messages(topics=["/robot1/joint_states"])]
        assert [d for _, d in raw] == [cdr(m) for t, m in sent if t == "/joint_states"]
        chans = {c.topic: c for c in r.get_summary().channels.values()}
        meta = {m.name: m.metadata for m in r.iter_metadata()}
    js = chans["/robot1/joint_states"]
    assert js.metadata["topic_type_hash"] == mcap_bag.type_hash("sensor_msgs/msg/JointState")
    offered = mcap_bag.parse_offered_qos_profiles(js.metadata["offered_qos_profiles"])
    assert len(offered) == 1 and offered[0]["durability"] == "transient_local" and offered[0]["reliability"] == "reliable"
    assert mcap_bag.parse_offered_qos_profiles(chans["/robot1/clock"].metadata["offered_qos_profiles"])[0][
        "durability"] == "volatile"
    md = yaml.safe_load(meta["rosbag2"]["serialized_metadata"])
    assert md["message_count"] == sum(info["topics"].values())
    sc = meta[mcap_bag.SCENARIO_RECORD]
    assert sc["scenario_name"] == "paper-3.1a" and "error" not in sc
    assert sc["namespace"] == "/robot1"     # whose scenario: the recorder's namespace
    values = yaml.safe_load(sc["parameters_yaml"])["/**"]["ros__parameters"]
    assert values["dt"] == 0.01 and values["trials"] == 2 and values["graph.mode"] == "realtime"
    assert values["trial_period"] == 10.0          # resolved: defaults filled in


def _typed_samples() -> list:
    """``[(relative topic, msg)]``: the graph's typed messages (rehab_runtime.typed), every kind of each,
    NaN where a value is not measured, parameters of every plain type, nested counters."""
    nan = float("nan")
    s1 = sample_summary(0)
    s2 = sample_summary(1) | {"w": None, "mean_estimated_torque": None, "observer_error": None, "sparc": None}
    out = [(topics.TRIAL_SUMMARY, typed.summary_msg(s, stamp=msgs.stamp_of(10 ** 9 * (k + 1)), law=law, period=0.5))
           for k, (s, law) in enumerate(((s1, "compensated"), (s2, "minimal")))]
    changed = {"controller.gamma": 0.25, "trials": 4, "graph.lockstep": True, "controller.law": "minimal",
               "initial.q": (0.5, -1.0), "some.ints": [1, -2], "some.names": ["a", "b"], "some.flags": [True, False]}
    counters = {"rejected": {}, "saturated_steps": 3, "published": {"/joint_states": 102, "/clock": 102},
                "late": [0, 2], "mean_s": 0.125, "none": None}
    out += [(topics.TRIAL_EVENT, m) for m in (
        typed.event_msg("start", 5, trial=1, t0_ns=7 * 10 ** 8, period=0.5, changed=changed),
        typed.event_msg("start", 6, trial=2, tick=51),
        typed.event_msg("end", 7, trial=1, tick=50),
        typed.event_msg("abort", 8, trial=2, reason="operator"),
        typed.event_msg("refused", 9, reason="no trial is running", command="abort"),
        typed.event_msg("fault", 10, trial=2, reason="|dq| 9.5 rad/s over 8 rad/s"),
        typed.event_msg("session_end", 11, tick=101, counters=counters))]
    out += [(topics.SAFETY_EVENT, m) for m in (
        typed.safety_msg("protective_stop", "/robot_sim", 12, reason="e-stop", pose=(0.5, -0.25), q=(0.5, -0.25),
                         dq=(0.125, -2.0)),
        typed.safety_msg("standstill", "/robot_sim", 13, q=(0.5, -0.2), after=0.02),
        typed.safety_msg("reset", "/aan_controller", 14, reason="e-stop"))]
    out += [(topics.TRIAL_STATUS, m) for m in (
        typed.status_msg("idle", 15, trial=1, trials_done=0, period=0.5),
        typed.status_msg("running", 16, trial=1, trials_done=0, period=0.5, phase=0.25, elapsed=0.26,
                         error=(1e-3, nan), commands=250),
        typed.status_msg("ended", 17, trial=2, trials_done=2, period=0.5, commands=500))]
    out += [(topics.STIFFNESS, typed.stiffness_msg((10.0 + n, -0.5 * n, 3.25), msgs.stamp_of(10 ** 7 * n)))
            for n in range(5)]
    return out


def _strings(x):
    if isinstance(x, str):
        yield x
    elif isinstance(x, dict):
        for v in x.values():
            yield from _strings(v)
    elif isinstance(x, list):
        for v in x:
            yield from _strings(v)


def _json_container(text: str) -> bool:
    """``text`` is JSON of an object or array with something in it (rehab_runtime.keyvalues writes an
    empty group as ``{}`` / ``[]``, so that it is still there: no value holds JSON beyond that)."""
    try:
        return bool(json.loads(text)) and isinstance(json.loads(text), (dict, list))
    except ValueError:
        return False


def _installed_hash(topic: str) -> str:
    """The RIHS01 hash rosidl wrote for the topic's type, from the package's installed ``.json``."""
    name = topics.GRAPH_TOPICS[topic]
    pkg, _, short = name.split("/")
    doc = json.loads((Path(get_package_share_directory(pkg)) / "msg" / f"{short}.json").read_text())
    return next(e["hash_string"] for e in doc["type_hashes"] if e["type_name"] == name)


@pytest.mark.ros
def test_the_graphs_typed_messages_read_back_with_the_bags_own_schemas(ros, tmp_path):
    """Each typed topic (TrialSummary, TrialEvent, SafetyEvent, TrialStatus, StiffnessStamped, every kind
    of each) published to the recorder over DDS: the bag read back by rosbags (its types made from the
    bag's own schema texts) and by mcap + mcap_ros2 holds every message, field for field as published
    (NaN where it was NaN), under the type's name and the type hash of its installed definition; a
    summary read back is the dict put in; and no string field of any holds JSON."""
    out = tmp_path / "typed.mcap"
    rec = ros.add(BagRecorderNode(context=ros.context, parameter_overrides=_overrides(out)))
    src = ros.node("typed_publishers")
    sent = _typed_samples()
    pubs = {t: src.create_publisher(type(m), t, topics.qos_of(t)) for t, m in reversed(sent)}
    _wait_matched(ros, pubs.values())
    for t, m in sent:
        pubs[t].publish(m)
    want = {f"/{t}": sum(1 for u, _ in sent if u == t) for t in pubs}
    wait_until(lambda: all(rec.counts.get(t, 0) >= n for t, n in want.items()), 10.0, ros.spin,
               "every typed message at the recorder")
    assert {t: rec.close()["topics"].get(t) for t in want} == want
    for reader in (read_mcap, read_rosbags):
        got = [m for m in reader(out) if m[0] in want]
        for t in pubs:
            mine = [m for m in got if m[0] == f"/{t}"]
            assert [comparable(m[-1]) for m in mine] == [comparable(m) for u, m in sent if u == t], (reader, t)
            assert {m[1] for m in mine} == {topics.GRAPH_TOPICS[t]}
        assert not [s for m in got for s in _strings(m[-1]) if _json_container(s)], reader
    assert _json_container(json.dumps(sample_summary(0)))       # what the old trial_summary held, it would see
    with open(out, "rb") as f:
        chans = {c.topic: c for c in make_reader(f).get_summary().channels.values()}
    assert {t: chans[t].metadata["topic_type_hash"] for t in want} == {f"/{t}": _installed_hash(t) for t in pubs}
    decoded = read_decoded(out, ["/" + topics.TRIAL_SUMMARY])
    summaries = [typed.summary_dict(m) for *_, m in decoded]
    assert summaries == [sample_summary(0), sample_summary(1) | {"w": None, "mean_estimated_torque": None,
                                                                 "observer_error": None, "sparc": None}]


@pytest.mark.unit
@pytest.mark.parametrize("key", ["finger 1", "/", "", "9lives"])
def test_a_robots_file_key_that_is_no_robots_namespace_is_refused_in_one_line(tmp_path, key):
    """Its keys become topic names' namespaces: rclpy would raise its own exception (a traceback at start-up),
    and the root would subscribe the recorder's own topics twice."""
    from rehab_bag.recorder import read_robots_file
    f = tmp_path / "robots.yaml"
    f.write_text(yaml.safe_dump({key: {"scenario_name": "x", "parameters": {}}}))
    with pytest.raises(ValueError, match=f"robots_file {f}: {key!r} is not a robot's namespace"):
        read_robots_file(str(f))


@pytest.mark.ros
def test_a_robots_file_subscribes_each_robots_graph_before_it_starts(ros, tmp_path):
    """Several robots, one recorder in the root (a session's ``--robot``): each robot's graph topics
    and its nodes' volatile ``transition_event`` are subscribed from the start, in the robot's
    namespace, not left to a discovery (here once a minute) that a busy machine may delay: a robot's
    way down then reaches the bag. Publishers of the test's own, plain rclpy."""
    from lifecycle_msgs.msg import State, TransitionEvent
    robots = tmp_path / "robots.yaml"
    robots.write_text(yaml.safe_dump({f"/{n}": {"scenario_name": "paper-3.1a", "parameters": {"trials": 2}}
                                      for n in ("finger1", "finger2")}))
    out = tmp_path / "robots.mcap"
    rec = ros.add(BagRecorderNode(context=ros.context, parameter_overrides=_overrides(
        out, discovery_period=60.0, robots_file=str(robots))))
    src = ros.node("lifecycle_of_finger1", namespace="/finger1")
    pubs = [src.create_publisher(TransitionEvent, f"{n}/transition_event", 10) for n in ("robot_sim", "aan_controller")]
    pubs.append(src.create_publisher(JointState, "joint_states", topics.qos_of(topics.JOINT_STATES)))
    _wait_matched(ros, pubs, "the recorder's subscriptions in /finger1, made without discovery")
    for pub in pubs[:2]:
        pub.publish(TransitionEvent(goal_state=State(id=State.TRANSITION_STATE_DEACTIVATING, label="deactivating")))
    want = {"/finger1/robot_sim/transition_event": 1, "/finger1/aan_controller/transition_event": 1}
    wait_until(lambda: all(rec.counts.get(t, 0) >= n for t, n in want.items()), 10.0, ros.spin, "the way down")
    rec.close()
    got = read_mcap(out)
    assert sorted(m[0] for m in got if m[0].endswith("transition_event")) == sorted(want)
    with open(out, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert {meta[mcap_bag.robot_record_name(f"/{n}")]["namespace"] for n in ("finger1", "finger2")} == {
        "/finger1", "/finger2"}


@pytest.mark.ros
def test_incompatible_publisher_is_resubscribed(ros, tmp_path):
    out = tmp_path / "be.mcap"
    rec = ros.add(BagRecorderNode(context=ros.context, parameter_overrides=_overrides(out)))
    src = ros.node("be_pub")
    # best effort is incompatible with the recorder's first, reliable stiffness subscription
    pub = src.create_publisher(StiffnessStamped, topics.STIFFNESS,
                               QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    _wait_matched(ros, [pub], "re-subscription")
    for i in range(20):
        pub.publish(typed.stiffness_msg((float(i), 0.0, 1.0), msgs.stamp_of(i)))
        ros.spin(0.001)      # best effort: pace it
    wait_until(lambda: rec.counts.get("/stiffness", 0) >= 15, 5.0, ros.spin, "stiffness messages")
    rec.close()
    got = [m[-1]["k"][0] for m in read_rosbags(out) if m[0] == "/stiffness"]
    assert got == sorted(got) and len(got) >= 15


@pytest.mark.ros
def test_source_timestamps(ros, tmp_path):
    """publish_time from rmw's message info (SingleThreadedExecutor only, see recorder docstring)."""
    out = tmp_path / "ts.mcap"
    rec = BagRecorderNode(context=ros.context, parameter_overrides=_overrides(out, source_timestamps=True))
    src = ros.node("ts_pub")
    ros.executor.remove_node(src)
    ex = SingleThreadedExecutor(context=ros.context)
    ex.add_node(rec)
    ex.add_node(src)
    spin = lambda: ex.spin_once(timeout_sec=0.01)  # noqa: E731
    try:
        pub = src.create_publisher(JointState, topics.JOINT_STATES, topics.GRAPH_QOS)
        wait_until(lambda: pub.get_subscription_count() >= 1, 10.0, spin, "match")
        for i in range(5):
            pub.publish(msgs.joint_state(msgs.stamp_of(i * 1_000_000), ("a", "b"), (i, 0.0)))
        wait_until(lambda: rec.counts.get("/joint_states", 0) == 5, 5.0, spin, "5 messages")
        rec.close()
    finally:
        ex.remove_node(rec)
        ex.remove_node(src)
        rec.destroy_node()
        ex.shutdown()
    times = [(m[2], m[3]) for m in read_mcap(out)]
    assert len(times) == 5 and all(0 < pt <= lt for lt, pt in times) and any(pt < lt for lt, pt in times)


@pytest.mark.ros
def test_bad_parameters(ros, tmp_path):
    with pytest.raises(ValueError, match="'output' is required"):
        BagRecorderNode(context=ros.context).destroy_node()
    existing = tmp_path / "there.mcap"
    existing.write_bytes(b"x")
    with pytest.raises(ValueError, match="exists already"):
        BagRecorderNode(context=ros.context, parameter_overrides=_overrides(existing))
    reserved = tmp_path / "reserved.mcap"          # an empty file: a name ./rehab session reserved
    reserved.touch()
    BagRecorderNode(context=ros.context, parameter_overrides=_overrides(reserved)).destroy_node()
    assert reserved.read_bytes().startswith(b"\x89MCAP0\r\n")
    with pytest.raises(InvalidParameterValueException, match="'compression': 'gz' is not allowed"):
        BagRecorderNode(context=ros.context, parameter_overrides=_overrides(tmp_path / "c.mcap", compression="gz"))


# ------------------------------------------------------------------------------------------------
# The executable, as a session starts it
# ------------------------------------------------------------------------------------------------

def _clean_shm():
    """A SIGKILLed process leaves its Fast DDS shared-memory segments; remove such zombies (segments of
    live processes are untouched)."""
    tool = shutil.which("fastdds")
    if tool:
        subprocess.run([tool, "shm", "clean"], capture_output=True, timeout=60)


def _start_recorder(tmp_path, *ros_args):
    log = open(tmp_path / "recorder.log", "w")
    p = subprocess.Popen([executable("rehab_bag", "bag_recorder"), "--ros-args", *ros_args],
                         stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=dict(os.environ))
    return p, log


def _scan_positions(path) -> list:
    """Joint-1 positions of the messages in complete chunks of a (possibly open) bag."""
    if not Path(path).exists():
        return []
    schemas, chans, out = {}, {}, []
    dec = DecoderFactory()
    for r in mcap_bag.scan_complete_records(path):
        if isinstance(r, mcap_bag.Schema):
            schemas[r.id] = r
        elif isinstance(r, mcap_bag.Channel):
            chans[r.id] = r
        elif isinstance(r, mcap_bag.Message) and chans[r.channel_id].topic == "/joint_states":
            out.append(dec.decoder_for("cdr", schemas[chans[r.channel_id].schema_id])(r.data).position[0])
    return out


def _publish(pub, start, n):
    for i in range(start, start + n):
        pub.publish(msgs.joint_state(msgs.stamp_of(i * 1_000_000), ("joint1", "joint2"), (float(i), 0.0), (0.0, 0.0), (0.0, 0.0)))


@pytest.mark.system
def test_sigkill_leaves_a_recoverable_prefix(ros, tmp_path):
    out = tmp_path / "killed.mcap"
    p, log = _start_recorder(tmp_path, "-p", f"output:={out}", "-p", "max_chunk_interval:=0.05")
    try:
        pub = ros.node("killer").create_publisher(JointState, topics.JOINT_STATES, topics.GRAPH_QOS)
        _wait_matched(ros, [pub], "the recorder process", timeout=20.0)
        sent = 0
        for _ in range(3):            # each batch reaches the disk within ~max_chunk_interval
            _publish(pub, sent, 25)
            sent += 25
            wait_until(lambda: len(_scan_positions(out)) >= sent, 10.0, ros.spin, f"{sent} messages on disk")
        confirmed = sent
        _publish(pub, sent, 200)
        sent += 200
        ros.spin(0.02)
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        log.close()
        _clean_shm()
    got = _scan_positions(out)
    assert got == [float(i) for i in range(len(got))]       # exactly a prefix of what was published
    assert confirmed <= len(got) <= sent
    rep = mcap_bag.recover(out)
    assert not rep.complete and rep.counts["/joint_states"] == len(got)
    for rows in (read_mcap(rep.output), read_rosbags(rep.output)):
        assert [m[-1]["position"][0] for m in rows if m[0] == "/joint_states"] == got


@pytest.mark.system
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_closes_the_file(ros, tmp_path, sig):
    out = tmp_path / "term.mcap"
    sc = S.load("paper-3.1a")
    tree = sc.to_param_file()
    tree["/**"]["ros__parameters"] |= {"graph.mode": "lockstep", "graph.state_subscribers": 4}
    tree["bag_recorder"] = {"ros__parameters": {"compression": "lz4", "unknown_key": 1}}
    params = tmp_path / "scenario.yaml"
    params.write_text(yaml.safe_dump(tree, sort_keys=True))
    p, log = _start_recorder(tmp_path, "--params-file", str(params), "-p", f"output:={out}",
                             "-p", "scenario_name:=paper-3.1a", "-p", "max_chunk_interval:=0.05")
    try:
        node = ros.node("term")
        pub = node.create_publisher(JointState, topics.JOINT_STATES, topics.GRAPH_QOS)
        spub = node.create_publisher(TrialSummary, topics.TRIAL_SUMMARY, topics.GRAPH_QOS)
        _wait_matched(ros, [pub, spub], "the recorder process", timeout=20.0)
        _publish(pub, 0, 300)
        spub.publish(typed.summary_msg(sample_summary(0), stamp=msgs.stamp_of(1), law="compensated", period=1.0))
        wait_until(lambda: len(_scan_positions(out)) >= 300, 10.0, ros.spin, "300 messages on disk")
        p.send_signal(sig)
        assert p.wait(timeout=10) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        log.close()
    text = (tmp_path / "recorder.log").read_text()
    assert "ignoring unknown parameters ['unknown_key']" in text
    closed = [json.loads(line) for line in text.splitlines() if line.startswith("{") and '"bag_closed"' in line]
    assert closed and closed[-1]["topics"]["/joint_states"] == 300 and closed[-1]["topics"]["/trial_summary"] == 1
    rep = mcap_bag.RecoverReport(source=out)
    list(mcap_bag.scan_complete_records(out, rep))
    assert rep.complete                                   # summary and footer were written
    for rows in (read_mcap(out), read_rosbags(out)):
        assert [m[-1]["position"][0] for m in rows if m[0] == "/joint_states"] == [float(i) for i in range(300)]
        assert sum(1 for m in rows if m[0] == "/trial_summary") == 1
    with open(out, "rb") as f:
        r = make_reader(f)
        assert {c.compression for c in r.get_summary().chunk_indexes} == {"lz4"}
        meta = {m.name: m.metadata for m in r.iter_metadata()}
    assert yaml.safe_load(meta["rosbag2"]["serialized_metadata"])["message_count"] == closed[-1]["messages"]
    rec = meta[mcap_bag.SCENARIO_RECORD]
    assert rec["scenario_name"] == "paper-3.1a" and "error" not in rec
    again = settings.build("paper-3.1a", S.parse_param_file(rec["parameters_yaml"], schema=settings.SCHEMA))
    given = S.parse_param_file(yaml.safe_dump({"/**": tree["/**"]}), schema=settings.SCHEMA)
    assert again.values == settings.build("paper-3.1a", given).values     # /** and the node's section, resolved
