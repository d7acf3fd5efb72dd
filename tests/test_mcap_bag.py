"""rehab_bag.mcap_bag without DDS: the files BagWriter writes are rosbag2 (Jazzy) MCAP bags that two
independent readers decode to exactly what was written, and a writer's death is recoverable.

The bag readers and message helpers are in helpers.py.
"""
from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import pytest
import yaml
from builtin_interfaces.msg import Time
from ament_index_python.packages import get_package_share_directory
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import Reader

from rehab_bag import mcap_bag
from rehab_bag.mcap_bag import BagWriter
from rehab_runtime import msgs, settings, topics, typed

from helpers import cdr, plain, read_mcap, read_rosbags, sample_messages, type_name

pytestmark = pytest.mark.unit

SHARE = mcap_bag.share_dirs()


def write_bag(path, messages, **kw) -> dict:
    """Write ``messages`` with log times 1000 + k ns, publish times 500 + k; returns per-topic counts."""
    with BagWriter(path, **kw) as w:
        for k, (topic, m) in enumerate(messages):
            if not w.has_topic(topic):
                qos = topics.qos_of(topic)
                w.add_topic(topic, type_name(m), offered_qos_profiles=[qos])
            w.write(topic, cdr(m), 1000 + k, 500 + k)
        return dict(w.counts)


# ------------------------------------------------------------------------------------------------
# Schemas and type hashes
# ------------------------------------------------------------------------------------------------

def test_message_definition_is_rosbag2_concatenation():
    enc, text = mcap_bag.message_definition("sensor_msgs/msg/JointState")
    assert enc == "ros2msg"
    sep = "\n" + "=" * 80 + "\n"
    parts = text.split(sep)
    share = SHARE[-1]
    # the root .msg verbatim, then each dependency depth-first as "MSG: pkg/Type" + its text
    assert parts[0] == (share / "sensor_msgs/msg/JointState.msg").read_text()
    assert parts[1] == "MSG: std_msgs/Header\n" + (share / "std_msgs/msg/Header.msg").read_text()
    assert parts[2] == "MSG: builtin_interfaces/Time\n" + (share / "builtin_interfaces/msg/Time.msg").read_text()
    assert len(parts) == 3
    _, diag = mcap_bag.message_definition("diagnostic_msgs/msg/DiagnosticArray")
    heads = [p.split("\n", 1)[0] for p in diag.split(sep)[1:]]
    assert heads == ["MSG: diagnostic_msgs/DiagnosticStatus", "MSG: diagnostic_msgs/KeyValue",
                     "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]


@pytest.mark.parametrize("t", sorted(t for t in set(topics.GRAPH_TOPICS.values()) if t.startswith("rehab_interfaces/")))
def test_the_graphs_own_types_are_found_in_the_workspace_install(t):
    """The project's interface package installs its ``.msg`` files under ``ros2_ws/install/rehab_interfaces/
    share`` (on AMENT_PREFIX_PATH, not in the venv): the definition is found there, its first part the
    installed file verbatim, each dependency after the separator and ``MSG: pkg/Type``, a text
    mcap-ros2-support parses."""
    enc, text = mcap_bag.message_definition(t)
    pkg, _, name = t.split("/")
    sep = "\n" + "=" * 80 + "\n"
    parts = text.split(sep)
    assert enc == "ros2msg" and parts[0] == (_share(pkg) / "msg" / f"{name}.msg").read_text()
    for part in parts[1:]:
        head, body = part.split("\n", 1)
        dep_pkg, dep = head.removeprefix("MSG: ").split("/")
        assert body == (_share(dep_pkg) / "msg" / f"{dep}.msg").read_text(), head
    assert "MSG: std_msgs/Header" in text
    DecoderFactory().decoder_for("cdr", Schema(id=1, name=t, encoding=enc, data=text.encode()))


def test_missing_definition_and_hash():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert mcap_bag.message_definition("nope_msgs/msg/Nothing") == ("", "")
        assert mcap_bag.message_definition("not a type") == ("unknown", "")
    assert len(caught) == 2
    assert mcap_bag.type_hash("nope_msgs/msg/Nothing") == ""


def _share(pkg: str) -> Path:
    """``share/<pkg>`` as the ament index names it (the wheels' venv, or the workspace's install for
    the project's own rehab_interfaces): not mcap_bag's search."""
    return Path(get_package_share_directory(pkg))


@pytest.mark.parametrize("t", sorted(set(topics.GRAPH_TOPICS.values())))
def test_type_hash_from_json(t):
    pkg, _, name = t.split("/")
    doc = json.loads((_share(pkg) / "msg" / f"{name}.json").read_text())
    want = next(e["hash_string"] for e in doc["type_hashes"] if e["type_name"] == t)
    assert want.startswith("RIHS01_") and mcap_bag.type_hash(t) == want


# ------------------------------------------------------------------------------------------------
# Round trips through both readers
# ------------------------------------------------------------------------------------------------

RECORDER_COMPRESSIONS = next(p for p in settings.RECORDER_PARAMS if p.name == "compression").choices


def test_the_recorders_default_chunk_size_is_rosbag2s():
    """The recorder's schema default and BagWriter's are rosbag2's chunk size, 768 KiB."""
    spec = next(p for p in settings.RECORDER_PARAMS if p.name == "chunk_size")
    assert spec.default == mcap_bag.DEFAULT_CHUNK_SIZE == 768 * 1024


@pytest.mark.parametrize("compression", RECORDER_COMPRESSIONS)
def test_roundtrip_two_readers(tmp_path, compression):
    """Every compression the recorder offers (its schema's choices) writes a bag both readers decode."""
    sent = sample_messages(30)
    path = tmp_path / f"rt_{compression}.mcap"
    counts = write_bag(path, sent, compression=compression, chunk_size=4096)   # several chunks
    assert counts == {t: 30 for t in {t for t, _ in sent}}
    want = [(t, type_name(m), plain(m)) for t, m in sent]

    got = read_mcap(path)
    assert [(t, s, d) for t, s, _, _, d in got] == want
    assert [(lt, pt) for _, _, lt, pt, _ in got] == [(1000 + k, 500 + k) for k in range(len(sent))]
    got2 = read_rosbags(path)
    assert [(t, s, d) for t, s, _, d in got2] == want
    assert [lt for _, _, lt, _ in got2] == [1000 + k for k in range(len(sent))]

    with open(path, "rb") as f:
        r = make_reader(f)
        assert r.get_header().profile == "ros2"
        summ = r.get_summary()
        assert summ.statistics.message_count == len(sent) and summ.statistics.chunk_count > 1
        assert {c.compression for c in summ.chunk_indexes} == {"" if compression == "none" else compression}
        assert all(c.message_encoding == "cdr" for c in summ.channels.values())
        assert all(s.encoding == "ros2msg" for s in summ.schemas.values())


def test_bag_metadata_v9_and_channel_metadata(tmp_path):
    sent = sample_messages(7)
    path = tmp_path / "meta.mcap"
    write_bag(path, sent, ros_distro="jazzy")
    with open(path, "rb") as f:
        r = make_reader(f)
        records = [m for m in r.iter_metadata() if m.name == "rosbag2"]
        channels = {c.topic: c for c in r.get_summary().channels.values()}
    assert len(records) == 2                         # at open (empty) and at close: the last one wins
    first = yaml.safe_load(records[0].metadata["serialized_metadata"])
    assert first["message_count"] == 0 and first["starting_time"]["nanoseconds_since_epoch"] == mcap_bag.INT64_MAX
    md = yaml.safe_load(records[-1].metadata["serialized_metadata"])
    assert list(md) == ["version", "storage_identifier", "duration", "starting_time", "message_count",
                        "topics_with_message_count", "compression_format", "compression_mode",
                        "relative_file_paths", "files", "custom_data", "ros_distro"]
    assert md["version"] == 9 and md["storage_identifier"] == "mcap" and md["ros_distro"] == "jazzy"
    n = len(sent)
    assert md["message_count"] == n and md["duration"]["nanoseconds"] == n - 1
    assert md["starting_time"]["nanoseconds_since_epoch"] == 1000
    assert md["relative_file_paths"] == ["meta.mcap"] and md["files"][0]["message_count"] == n
    by_topic = {e["topic_metadata"]["name"]: e for e in md["topics_with_message_count"]}
    assert {t: e["message_count"] for t, e in by_topic.items()} == {t: 7 for t, _ in sent}
    for topic, m in sent[:6]:
        tm = by_topic[topic]["topic_metadata"]
        assert tm["type"] == type_name(m) and tm["serialization_format"] == "cdr"
        assert tm["type_description_hash"] == mcap_bag.type_hash(type_name(m))
        qos = tm["offered_qos_profiles"][0]
        want_qos = topics.qos_of(topic)
        assert qos["reliability"] == "reliable" and qos["depth"] == want_qos.depth
        assert qos["durability"] == ("volatile" if topic == "/clock" else "transient_local")
        ch = channels[topic]
        assert set(ch.metadata) == {"offered_qos_profiles", "topic_type_hash"}
        assert ch.metadata["topic_type_hash"] == tm["type_description_hash"]
        assert mcap_bag.parse_offered_qos_profiles(ch.metadata["offered_qos_profiles"]) == tm["offered_qos_profiles"]

    # rosbags' rosbag2 directory reader parses the same YAML as metadata.yaml (its version-9 parser)
    d = tmp_path / "as_dir"
    d.mkdir()
    shutil.copy(path, d / "meta.mcap")
    (d / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": md}))
    with Reader(d) as rd:
        assert rd.message_count == n
        conns = {c.topic: c for c in rd.connections}
        assert {t: c.msgcount for t, c in conns.items()} == {t: 7 for t, _ in sent}
        q = conns["/joint_states"].ext.offered_qos_profiles[0]
        assert (q.reliability.name, q.durability.name, q.history.name, q.depth) == \
               ("RELIABLE", "TRANSIENT_LOCAL", "KEEP_LAST", 1000)
        assert conns["/joint_states"].digest == mcap_bag.type_hash("sensor_msgs/msg/JointState")
        assert sum(1 for _ in rd.messages()) == n


def test_qos_yaml_round_trip():
    q = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=3, reliability=ReliabilityPolicy.BEST_EFFORT,
                   durability=DurabilityPolicy.VOLATILE, liveliness=LivelinessPolicy.MANUAL_BY_TOPIC,
                   deadline=Duration(seconds=1, nanoseconds=5), lifespan=Duration(nanoseconds=mcap_bag.INT64_MAX))
    d = mcap_bag.qos_profile_dict(q)
    assert d == {"history": "keep_all", "depth": 3, "reliability": "best_effort", "durability": "volatile",
                 "deadline": {"sec": 1, "nsec": 5}, "lifespan": {"sec": 9223372036, "nsec": 854775807},
                 "liveliness": "manual_by_topic", "liveliness_lease_duration": {"sec": 0, "nsec": 0},
                 "avoid_ros_namespace_conventions": False}
    text = mcap_bag.offered_qos_profiles_yaml([q, topics.GRAPH_QOS])
    assert text.startswith("- history: keep_all\n  depth: 3\n")     # yaml-cpp's block layout
    assert mcap_bag.parse_offered_qos_profiles(text) == [d, mcap_bag.qos_profile_dict(topics.GRAPH_QOS)]
    assert mcap_bag.parse_offered_qos_profiles("") == []
    with pytest.raises(ValueError, match="reliability"):
        mcap_bag.qos_profile_dict(d | {"reliability": "sometimes"})


def test_writer_errors(tmp_path):
    with pytest.raises(ValueError, match="compression"):
        BagWriter(tmp_path / "x.mcap", compression="gzip")
    with BagWriter(tmp_path / "x.mcap") as w:
        w.add_topic("/a", "std_msgs/msg/Float64MultiArray")
        assert w.add_topic("/a", "std_msgs/msg/Float64MultiArray") == w.topics["/a"].channel_id
        with pytest.raises(ValueError, match="already recorded"):
            w.add_topic("/a", "sensor_msgs/msg/JointState")
        with pytest.raises(KeyError, match="not registered"):
            w.write("/b", b"", 0)
        with pytest.raises(ValueError):
            w.add_metadata("rosbag2", {})
    with pytest.raises(RuntimeError, match="closed"):
        w.write("/a", b"", 0)
    w.close()     # idempotent


# ------------------------------------------------------------------------------------------------
# Bounded chunk age, truncated files, recovery
# ------------------------------------------------------------------------------------------------

def test_max_chunk_interval_closes_chunks(tmp_path):
    now = [0]
    path = tmp_path / "interval.mcap"
    m = cdr(typed.stiffness_msg((1.0, 0.0, 1.0), msgs.stamp_of(0)))
    w = BagWriter(path, max_chunk_interval=1.0, clock_ns=lambda: now[0]).open()
    w.add_topic("/stiffness", "rehab_interfaces/msg/StiffnessStamped")
    w.write("/stiffness", m, 1)
    size0 = path.stat().st_size
    now[0] = int(0.5e9)
    w.write("/stiffness", m, 2)
    assert not w.poll() and path.stat().st_size == size0       # chunk still open, nothing on disk
    assert sum(isinstance(r, mcap_bag.Message) for r in mcap_bag.scan_complete_records(path)) == 0
    now[0] = int(1.2e9)
    assert w.poll() and w.chunks_closed_by_interval == 1       # an idle writer is flushed by poll()
    assert path.stat().st_size > size0
    assert sum(isinstance(r, mcap_bag.Message) for r in mcap_bag.scan_complete_records(path)) == 2
    assert not w.poll()                                         # no open chunk: nothing to do
    w.close()


def _write_chunked(path, batches: int, per: int):
    """A bag whose chunk k holds messages [k*per, (k+1)*per); returns the file size after each chunk."""
    ends = []
    w = BagWriter(path, compression="zstd").open()
    w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    w.add_metadata("rehab_scenario", {"scenario_name": "t", "parameters_yaml": "x: 1"})
    for b in range(batches):
        for i in range(per):
            n = b * per + i
            w.write("/joint_states", cdr(msgs.joint_state(Time(sec=n), ("a", "b"), (n, 0.0))), 10 + n)
        w.flush()
        ends.append(w.path.stat().st_size)
    return w, ends


def _positions(records):
    schemas, chans, out = {}, {}, []
    for r in records:
        if isinstance(r, mcap_bag.Schema):
            schemas[r.id] = r
        elif isinstance(r, mcap_bag.Channel):
            chans[r.id] = r
        elif isinstance(r, mcap_bag.Message):
            dec = DecoderFactory().decoder_for("cdr", schemas[chans[r.channel_id].schema_id])
            out.append(dec(r.data).position[0])
    return out


def test_scan_truncated_file_gives_prefix(tmp_path):
    src = tmp_path / "full.mcap"
    w, _ = _write_chunked(src, batches=4, per=5)
    w.close()
    data = src.read_bytes()
    with open(src, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) == 4
    for k, c in enumerate(chunks):
        end = c.chunk_start_offset + c.chunk_length
        # cut inside chunk k (its opcode, length, middle, last byte): only the chunks before it;
        # cut right after it: chunk k too
        for cut, n in ((c.chunk_start_offset + 1, 5 * k), (c.chunk_start_offset + 9, 5 * k),
                       ((c.chunk_start_offset + end) // 2, 5 * k), (end - 1, 5 * k), (end, 5 * (k + 1))):
            part = tmp_path / "part.mcap"
            part.write_bytes(data[:cut])
            rep = mcap_bag.RecoverReport(source=part)
            got = _positions(mcap_bag.scan_complete_records(part, rep))
            assert got == [float(i) for i in range(n)], (k, cut)      # a prefix, never a torn chunk's
            assert not rep.complete and rep.valid_bytes <= cut
    part.write_bytes(data[:-1])                                           # only the footer's end is lost
    assert len(_positions(mcap_bag.scan_complete_records(part))) == 20
    rep = mcap_bag.RecoverReport(source=src)
    assert len(_positions(mcap_bag.scan_complete_records(src, rep))) == 20 and rep.complete


def test_scan_stops_at_corrupt_chunk(tmp_path):
    src = tmp_path / "c.mcap"
    w, ends = _write_chunked(src, batches=3, per=4)
    w.close()
    data = bytearray(src.read_bytes())
    data[ends[1] + 60] ^= 0xFF          # inside the third chunk's compressed data: CRC/zstd fails
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    rep = mcap_bag.RecoverReport(source=bad)
    assert _positions(mcap_bag.scan_complete_records(bad, rep)) == [float(n) for n in range(8)]
    assert "chunk" in rep.stopped_by


def test_recover_killed_writer(tmp_path):
    src = tmp_path / "killed.mcap"
    w, _ = _write_chunked(src, batches=3, per=6)
    # the writer "dies" here (every chunk was flushed): no summary, no footer, no final rosbag2 record
    killed = tmp_path / "k.mcap"
    shutil.copy(src, killed)
    w.close()
    with pytest.raises(Exception):
        read_rosbags(killed)     # a reader that trusts the summary cannot open it
    rep = mcap_bag.recover(killed)
    out = tmp_path / "k.recovered.mcap"
    assert rep.output == out and out.exists() and not rep.complete
    assert rep.messages == 18 and rep.counts == {"/joint_states": 18} and rep.chunks == 3
    for got in (read_mcap(out), read_rosbags(out)):
        assert [m[-1]["position"][0] for m in got] == [float(n) for n in range(18)]
        assert [m[2] for m in got] == [10 + n for n in range(18)]
    with open(out, "rb") as f:
        r = make_reader(f)
        meta = {m.name: m.metadata for m in r.iter_metadata()}
        assert meta["rehab_scenario"] == {"scenario_name": "t", "parameters_yaml": "x: 1"}
        md = yaml.safe_load(meta["rosbag2"]["serialized_metadata"])
        assert md["message_count"] == 18
        assert r.get_summary().chunk_indexes[0].compression == "zstd"    # the source's compression kept
    with pytest.raises(ValueError, match="differ"):
        mcap_bag.recover(out, out)
    notmcap = tmp_path / "x.mcap"
    notmcap.write_bytes(b"not an mcap file at all")
    with pytest.raises(ValueError, match="not an MCAP"):
        mcap_bag.recover(notmcap, tmp_path / "y.mcap")
