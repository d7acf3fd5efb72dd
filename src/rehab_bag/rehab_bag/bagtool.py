"""``./rehab bag``: inspect, report on, export and repair the session bags (rosbag2 MCAP files).

    python -m rehab_bag.bagtool info BAG [--json]
    python -m rehab_bag.bagtool report BAG [--out DIR] [--json OUT] [--no-plots] [--namespace NS]
    python -m rehab_bag.bagtool export BAG --topic T --csv OUT
    python -m rehab_bag.bagtool recover IN [OUT] [--compression none|zstd|lz4]

Everything is read from the file alone: the messages (decoded with the schemas in the file) and the
``rehab_scenario`` metadata record the recorder writes (the resolved scenario parameters). A file
whose recorder was killed (no summary/footer) is read up to its last complete chunk, with a note.

``report`` writes ``DIR/summary.json`` (the keys of ``./rehab offline --json``, trials from the
``trial_summary`` messages, plus ``bag``, ``complete``, ``session_end``, ``safety_events`` and
``check``: the trial metrics recomputed from joint_states, stiffness, interaction_torque(_estimate) and
compared) and the figures of :func:`aan_core.report.figures`.

The graph's own messages are read by their channel's schema name: the ``rehab_interfaces`` types
(``TrialSummary``, ``TrialEvent``, ``SafetyEvent``, ``StiffnessStamped``; :mod:`rehab_runtime.typed`),
or, in a bag recorded before them, the legacy forms (:class:`Legacy`: ``DiagnosticStatus`` with JSON
values, K(t) as a ``Float64MultiArray`` without a stamp). Both give the same report. A typed channel
whose schema text declares other fields than the installed definition is left out, and said.

Exit codes: 0 ok, 1 error (message on stderr), 2 usage (an output path that cannot be made is one,
found before any work), 3 (report) the recorded summaries disagree with the raw topics.

A bag is a stranger's file. It is read within bounds (:func:`mcap_bag.scan_complete_records`: a chunk
past a bound is refused, ``Refused:`` names it, its offset and the bound, and what follows it is not
read); what of it cannot be used (a schema that does not parse, a summary of the wrong shape, a
trial a stopped session never ended) is said (``Problems:``, the report's ``check.missing``) and left
out; a name from the bag never becomes a path outside ``--out`` (:func:`robot_dirs`); a namespace no
scenario record names is marked as no session's (:func:`session_namespaces`). Nothing unforeseen ends
in a traceback: one ``error:`` line.
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import math
import os
import re
import sys
import time
import traceback
from functools import lru_cache
from pathlib import Path

import numpy as np
import yaml
from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap_ros2.decoder import DecoderFactory

from aan_core import control, metrics, report
from aan_core import params as P
from aan_core import scenario as S
from aan_core import safe_yaml
from aan_core.controller import needs_observer
from aan_core.replay import match_topic
from aan_core.robot import link_constants
from aan_core.ticks import OffGrid
from rehab_runtime import msgs, settings, topics, typed

from . import mcap_bag


class BagError(Exception):
    """A bag that cannot be used for the command; the text says why."""


# ------------------------------------------------------------------------------------------------
# Reading
# ------------------------------------------------------------------------------------------------

class TopicStats:
    def __init__(self, channel):
        self.channel = channel
        self.count = 0
        self.first_ns: int | None = None
        self.last_ns: int | None = None

    def add(self, t: int):
        self.count += 1
        self.first_ns = t if self.first_ns is None else min(self.first_ns, t)
        self.last_ns = t if self.last_ns is None else max(self.last_ns, t)


def _wanted(topic: str, names: tuple) -> bool:
    """``topic`` is one of ``names``: absolute names exactly, relative ones in any namespace."""
    return any(topic == n if n.startswith("/") else (topic == "/" + n or topic.endswith("/" + n)) for n in names)


class Bag:
    """One pass over a bag file: header, schemas, channels, metadata records, per-topic counts and
    times, and the decoded messages of the topics matching ``decode`` (names, relative ones match
    in any namespace; see :func:`find_topic`), in file order (= receive order)."""

    def __init__(self, path, decode: tuple = ()):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such file")
        if self.path.is_dir():
            raise BagError(f"{self.path} is a directory; give the .mcap file")
        with open(self.path, "rb") as f:
            if f.read(len(mcap_bag.MCAP_MAGIC)) != mcap_bag.MCAP_MAGIC:
                raise BagError(f"{self.path} is not an MCAP file")
        self.size = self.path.stat().st_size
        self.scan = mcap_bag.RecoverReport(source=self.path)
        self.header = None
        self.schemas: dict = {}
        self.channels: dict = {}
        self.metadata: dict = {}          # name → the last record's map (rosbag2: the last one wins)
        self.stats: dict = {}             # topic → TopicStats
        self.messages: dict = {}          # decoded topic → [(log_ns, publish_ns, decoded, schema name)]
        self.chunk_compressions: set = set()
        self.problems: list = []          # what of the bag could not be used, in words (info and report say it)
        undecoded: dict = {}              # topic → messages that did not decode
        factory, decoders, schema_names = DecoderFactory(), {}, {}
        for rec in mcap_bag.scan_complete_records(self.path, self.scan):
            if isinstance(rec, Header):
                self.header = rec
                if rec.profile != mcap_bag.PROFILE:
                    raise BagError(f"{self.path} is an MCAP file but not a rosbag2 bag "
                                   f"(profile {rec.profile!r}, expected 'ros2')")
            elif isinstance(rec, Schema):
                self.schemas.setdefault(rec.id, rec)
            elif isinstance(rec, Channel):
                if rec.id not in self.channels:
                    self.channels[rec.id] = rec
                    self.stats.setdefault(rec.topic, TopicStats(rec))
                    if _wanted(rec.topic, decode):
                        self.messages.setdefault(rec.topic, [])
            elif isinstance(rec, Metadata):
                self.metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Message):
                ch = self.channels.get(rec.channel_id)
                if ch is None:
                    continue
                self.stats[ch.topic].add(rec.log_time)
                if ch.topic in self.messages:
                    if ch.id not in decoders:
                        decoders[ch.id] = self._decoder(factory, ch)
                        schema_names[ch.id] = str(getattr(self.schemas.get(ch.schema_id), "name", ""))
                    dec = decoders[ch.id]
                    try:
                        m = dec(rec.data) if dec is not None else None
                    except Exception:       # bytes that are not the schema's CDR (a stranger's, a bad schema)
                        m = None
                    if m is None:
                        undecoded[ch.topic] = undecoded.get(ch.topic, 0) + 1
                        continue
                    self.messages[ch.topic].append((rec.log_time, rec.publish_time, m, schema_names[ch.id]))
        if self.header is None:
            raise BagError(f"{self.path}: no readable MCAP header ({self.scan.stopped_by or 'empty file'})")
        self.problems += [f"{t}: {n} message(s) that do not decode with its schema, left out" for t, n in
                          sorted(undecoded.items()) if not any(p.startswith(f"{t}: its schema") for p in self.problems)]
        # the chunks' compressions as read (the summary's chunk indexes would be a second, unbounded read)
        self.chunk_compressions = set(self.scan.compressions)

    def _decoder(self, factory, ch):
        """The CDR decoder of channel ``ch``, or None (the reason in :attr:`problems`) if its schema is
        missing, of another encoding or a text that does not parse."""
        schema = self.schemas.get(ch.schema_id)
        name = _clip(getattr(schema, "name", None))
        if schema is not None and (why := schema_mismatch(schema.name, schema.data)):
            self.problems.append(f"{ch.topic}: its schema {name} {why}: its messages are left out")
            return None
        try:
            with contextlib.redirect_stderr(io.StringIO()):     # its parser prints what it then raises
                dec = factory.decoder_for(ch.message_encoding, schema)
        except Exception as e:      # the schema's text does not parse (mcap_ros2 raises several types)
            self.problems.append(f"{ch.topic}: its schema {name} does not parse ({type(e).__name__}: "
                                 f"{_clip(str(e))}): its messages are left out")
            return None
        if dec is None:
            self.problems.append(f"{ch.topic}: cannot decode {_clip(ch.message_encoding)} messages of schema "
                                 f"{name}: its messages are left out")
        return dec

    @property
    def complete(self) -> bool:
        return self.scan.complete

    @property
    def message_count(self) -> int:
        return sum(s.count for s in self.stats.values())

    @property
    def start_ns(self):
        firsts = [s.first_ns for s in self.stats.values() if s.first_ns is not None]
        return min(firsts) if firsts else None

    @property
    def end_ns(self):
        lasts = [s.last_ns for s in self.stats.values() if s.last_ns is not None]
        return max(lasts) if lasts else None

    def type_of(self, topic: str) -> str:
        ch = self.stats[topic].channel
        sc = self.schemas.get(ch.schema_id)
        return sc.name if sc is not None else ""

    def rosbag2_metadata(self) -> dict | None:
        rec = self.metadata.get("rosbag2")
        if not rec:
            return None
        try:
            md = safe_yaml.load(rec.get("serialized_metadata", ""), "rosbag2 metadata")
        except (safe_yaml.YamlError, yaml.YAMLError, ValueError):
            return None
        return md if isinstance(md, dict) and md else None

    def scenario(self, namespace: str | None = None):
        """The resolved Scenario of the ``rehab_scenario`` record, or with ``namespace`` of that robot's
        own (``rehab_scenario/<namespace>``: several robots in one bag) where the bag has one (without
        a bag-wide record, the only robot's); None if the bag has none."""
        key = mcap_bag.SCENARIO_RECORD
        own = [k for k in self.metadata if k.startswith(mcap_bag.SCENARIO_RECORD + "/")]
        if namespace is not None and mcap_bag.robot_record_name(namespace) in self.metadata:
            key = mcap_bag.robot_record_name(namespace)
        elif key not in self.metadata and len(own) == 1:    # one robot of ./rehab session --robot
            key = own[0]
        rec = self.metadata.get(key)
        if not rec or "parameters_yaml" not in rec:
            return None
        name = rec.get("scenario_name") or self.path.stem
        try:
            return settings.build(name, S.parse_param_file(rec["parameters_yaml"], f"{self.path}:{key}", settings.SCHEMA))
        except (S.ScenarioError, yaml.YAMLError, ValueError, TypeError, KeyError, AttributeError) as e:
            raise BagError(f"{self.path}: the recorded scenario does not validate: {_clip(str(e), 300)}") from None


def find_topic(bag_topics, name: str, namespace: str | None = None) -> str | None:
    """The recorded topic for ``name`` (:func:`aan_core.replay.match_topic`); :class:`BagError` if
    it is ambiguous."""
    try:
        return match_topic(bag_topics, name, namespace)
    except ValueError as e:
        raise BagError(f"{e}; choose one with --namespace") from None


def _clip(x, n: int = 80) -> str:
    """``repr`` of a stranger's value in at most ``n`` characters."""
    r = repr(x)
    return r if len(r) <= n else r[: n - 3] + "..."


def _is_num(x) -> bool:
    """A finite number (a typed summary's NaN is a value not measured, an infinity a broken one)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _is_vec(x, n: int = 2) -> bool:
    return isinstance(x, list) and len(x) == n and all(_is_num(v) for v in x)


def _is_mat(x) -> bool:
    return isinstance(x, list) and len(x) == 2 and all(_is_vec(r) for r in x)


#: what the trial table needs of a summary, by field: a check and the shape in words
TABLE_FIELDS = {"tracking_error": (_is_vec, "a pair of finite numbers"),
                "mean_interaction_torque": (_is_vec, "a pair of finite numbers"),
                "mean_stiffness": (_is_mat, "a 2x2 matrix of finite numbers"), "cost": (_is_num, "a finite number"),
                "w": (lambda v: v is None or _is_num(v), "a finite number or null")}


def summary_problems(t: dict) -> list:
    """The fields of a trial summary the table cannot show: missing (null: the session stopped before
    the trial ended, or the bag lost it) or not of their shape (a stranger's summary)."""
    out = []
    for k, (ok, shape) in TABLE_FIELDS.items():
        v = t.get(k)
        if v is None and k != "w":
            out.append(f"{k} missing")
        elif not ok(v):
            out.append(f"{k} is {_clip(v, 40)}, not {shape}")
    return out


# ------------------------------------------------------------------------------------------------
# The graph's own messages: typed (rehab_interfaces), and the legacy forms of older bags
# ------------------------------------------------------------------------------------------------

SUMMARY_TYPE, EVENT_TYPE, SAFETY_TYPE, STIFFNESS_TYPE = (topics.GRAPH_TOPICS[t] for t in (
    topics.TRIAL_SUMMARY, topics.TRIAL_EVENT, topics.SAFETY_EVENT, topics.STIFFNESS))
#: the schema names read by their fields (each checked against the installed definition)
TYPED = frozenset(t for t in topics.GRAPH_TOPICS.values() if t.startswith("rehab_interfaces/"))


#: what a bag's legacy topics are, in words (bag info and report say it)
LEGACY_NOTE = "recorded before the typed messages: read by the legacy reader"


class NotTheGraphs(ValueError):
    """A message of a graph topic in neither the typed nor the legacy form (another type on the topic)."""


def declarations(text: str) -> list:
    """The declarations (fields and constants, as ``type name`` / ``type NAME = value``) of a ``.msg``
    schema text's own part (before its first dependency), comments and spacing aside."""
    own = text.split("\n" + mcap_bag.SEPARATOR + "\n", 1)[0]
    out = []
    for line in own.splitlines():
        line = line.split("#", 1)[0].strip()      # (our types have no string constant holding a '#')
        if line:
            out.append(" ".join(line.replace("=", " = ").split()))
    return out


@lru_cache(maxsize=None)
def _installed(name: str) -> tuple:
    enc, text = mcap_bag.message_definition(name)
    return tuple(declarations(text)) if enc == "ros2msg" else ()


def schema_mismatch(name: str, data) -> str | None:
    """Why a schema named as one of the graph's typed messages (:data:`TYPED`) cannot be read as it
    (its declarations are not the installed definition's: another version of the type, or a
    stranger's text under its name); None if it can (or is not one of them)."""
    if name not in TYPED or not (want := _installed(name)):
        return None
    text = data.decode("utf-8", "replace") if isinstance(data, (bytes, bytearray, memoryview)) else str(data)
    got = declarations(text)
    if tuple(got) == want:
        return None
    for k, (g, w) in enumerate(zip(got, want)):
        if g != w:
            return f"does not match the installed {name}: its declaration {k + 1} is {_clip(g, 60)}, not {w!r}"
    return f"does not match the installed {name}: {len(got)} declarations, not {len(want)}"


class Legacy:
    """The legacy reader: the graph's messages as bags recorded before ``rehab_interfaces`` hold them.
    Summaries, trial events and safety events were ``diagnostic_msgs/DiagnosticStatus`` (the kind in
    ``message``, every value JSON; a summary's whole dict in its ``json`` value), K(t) a
    ``std_msgs/Float64MultiArray`` (row-major 2x2, no stamp: matched to ticks by order). Each method
    gives what the typed reader gives for the same content."""

    STATUS = "diagnostic_msgs/msg/DiagnosticStatus"
    STIFFNESS = "std_msgs/msg/Float64MultiArray"

    @staticmethod
    def values(m) -> dict:
        """``{key: value}``, each value parsed as JSON where it is JSON (as the old nodes wrote it)."""
        out = {}
        for kv in m.values:
            try:
                out[kv.key] = json.loads(kv.value)
            except ValueError:
                out[kv.key] = kv.value
        return out

    @classmethod
    def summary(cls, m) -> dict:
        v = cls.values(m).get("json")
        return json.loads(v) if isinstance(v, str) else v       # (a text that is no JSON raises)

    @classmethod
    def session_end(cls, m) -> dict | None:
        return cls.values(m) if m.message == "session_end" else None

    @classmethod
    def safety(cls, m) -> dict:
        v = cls.values(m)
        out = {"kind": m.message, "node": v.get("node"), "stamp_ns": v.get("stamp_ns")}
        reason = v.get("reason", v.get("released"))        # a reset named what it had held for "released"
        if reason:
            out["reason"] = reason
        out |= {k: v[k] for k in ("pose", "q", "dq") if v.get(k) is not None}
        return out | ({"after_s": v["after_s"]} if v.get("after_s") is not None else {})

    @staticmethod
    def stiffness(m) -> tuple:
        d = [float(x) for x in m.data]
        if len(d) != 4:
            raise ValueError(f"{len(d)} values, not 4")
        return d[0], d[1], d[3]


def summary_of(m, schema: str) -> dict:
    """The summary dict (:meth:`aan_core.metrics.TrialSummary.to_json`'s keys and values) of one
    ``trial_summary`` message: a ``TrialSummary`` (:func:`rehab_runtime.typed.summary_dict`) or a legacy
    ``DiagnosticStatus``; :class:`NotTheGraphs` for another type."""
    if schema == SUMMARY_TYPE:
        return typed.summary_dict(m)
    if schema == Legacy.STATUS:
        return Legacy.summary(m)
    raise NotTheGraphs(f"a {_clip(schema, 60)}")




def session_end_of(m, schema: str) -> dict | None:
    """The session_end event's values, None for another kind: the deciding node's counters
    (``saturated_steps``, ...) and its ``tick`` (lockstep) or ``stamp_ns`` (real time), as the legacy
    event carried them."""
    if schema == EVENT_TYPE:
        ev = typed.event_dict(m)
        if ev["kind"] != "session_end":
            return None
        return ev.get("counters", {}) | ({"tick": ev["tick"]} if "tick" in ev else {"stamp_ns": ev["stamp_ns"]})
    if schema == Legacy.STATUS:
        return Legacy.session_end(m)
    raise NotTheGraphs(f"a {_clip(schema, 60)}")


def safety_of(m, schema: str) -> dict:
    """A safety event as :func:`rehab_runtime.typed.safety_dict` gives it (kind by name, node,
    ``stamp_ns``, and reason, pose/q/dq in rad and rad/s, ``after_s`` where it has them)."""
    if schema == SAFETY_TYPE:
        return typed.safety_dict(m)
    if schema == Legacy.STATUS:
        return Legacy.safety(m)
    raise NotTheGraphs(f"a {_clip(schema, 60)}")


def _many(what: str, bad: list) -> str:
    return f"{len(bad)} message(s) {what}: " + ", ".join(bad[:5]) + (", ..." if len(bad) > 5 else "")


def trial_summaries(bag: Bag, topic: str | None, notes: list | None = None) -> list:
    """The controller's per-trial summaries (the dicts of :func:`summary_of`) from ``trial_summary``;
    a message that holds none (another type, a legacy ``json`` value that is no JSON, no whole-number
    ``index`` of at least 1) is left out, and said in ``notes`` if given."""
    out, bad = {}, []
    for k, (_, _, m, schema) in enumerate(bag.messages.get(topic, []) if topic else []):
        try:
            v = summary_of(m, schema)
        except NotTheGraphs as e:
            bad.append(f"message {k + 1} ({e})")
            continue
        except Exception as e:      # a legacy json value that does not parse, a field of another shape
            bad.append(f"message {k + 1} ({type(e).__name__})")
            continue
        index = v.get("index") if isinstance(v, dict) else None
        if isinstance(index, float) and index.is_integer():
            index = int(index)
        if not isinstance(index, int) or isinstance(index, bool) or index < 1:
            bad.append(f"message {k + 1} (no trial index{'' if index is None else ': ' + _clip(index, 30)})")
            continue
        out[index] = v       # a re-sent summary replaces the earlier one
    if bad and notes is not None:
        notes.append(f"{topic}: " + _many("hold no trial summary, left out", bad))
    return [out[k] for k in sorted(out)]


def safety_events(bag: Bag, topic: str | None, notes: list | None = None) -> list:
    """Every safety event of ``safety_event`` (:func:`safety_of`) in file order; another type's
    messages are left out, and said in ``notes``."""
    out, bad = [], []
    for k, (_, _, m, schema) in enumerate(bag.messages.get(topic, []) if topic else []):
        try:
            out.append(safety_of(m, schema))
        except NotTheGraphs as e:
            bad.append(f"message {k + 1} ({e})")
        except Exception as e:      # a field of another shape
            bad.append(f"message {k + 1} ({type(e).__name__})")
    if bad and notes is not None:
        notes.append(f"{topic}: " + _many("are no safety event, left out", bad))
    return out


def legacy_topics(bag: Bag) -> list:
    """The graph's typed topics (any namespace) that this bag holds in their legacy form (:class:`Legacy`:
    recorded before the typed messages)."""
    rel = tuple(t for t, ty in topics.GRAPH_TOPICS.items() if ty in TYPED)
    return [t for t in sorted(bag.stats) if _wanted(t, rel) and bag.type_of(t) in (Legacy.STATUS, Legacy.STIFFNESS)]


# ------------------------------------------------------------------------------------------------
# info
# ------------------------------------------------------------------------------------------------

def _fmt_size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024


def _fmt_time(ns: int) -> str:
    sec, frac = divmod(ns, 10 ** 9)
    return time.strftime("%b %d %Y %H:%M:%S", time.localtime(sec)) + f".{frac:09d} ({sec}.{frac:09d})"


def qos_short(profiles: list) -> str:
    """``reliable/transient_local/keep_last 1000`` per distinct offered profile (``2x ...``); the
    history is left out when unknown (DDS does not tell a remote publisher's history and depth)."""
    out: dict = {}
    for p in profiles:
        hist = p["history"] + (f" {p['depth']}" if p["history"] == "keep_last" else "")
        key = f"{p['reliability']}/{p['durability']}" + ("" if p["history"] == "unknown" else f"/{hist}")
        out[key] = out.get(key, 0) + 1
    return "; ".join(f"{n}x {k}" if n > 1 else k for k, n in out.items()) or "-"


def info_dict(bag: Bag) -> dict:
    md = bag.rosbag2_metadata() or {}
    start, end = bag.start_ns, bag.end_ns
    duration = (end - start) if start is not None else 0
    tps = []
    for topic in sorted(bag.stats):
        st = bag.stats[topic]
        try:
            qos = mcap_bag.parse_offered_qos_profiles(st.channel.metadata.get("offered_qos_profiles", ""))
        except ValueError:
            qos = []
        span = (st.last_ns - st.first_ns) if st.count > 1 else 0
        tps.append({"topic": topic, "type": bag.type_of(topic), "count": st.count,
                    "rate_hz": (st.count - 1) / (span * 1e-9) if span > 0 else None,
                    "qos": qos_short(qos), "offered_qos_profiles": qos,
                    "type_hash": st.channel.metadata.get("topic_type_hash", ""),
                    "serialization_format": st.channel.message_encoding})
    d = {"file": str(bag.path), "size_bytes": bag.size, "storage_id": "mcap", "complete": bag.complete,
         "profile": bag.header.profile, "library": bag.header.library, "ros_distro": md.get("ros_distro"),
         "compression": sorted(bag.chunk_compressions), "chunks": bag.scan.chunks,
         "duration_ns": duration, "start_ns": start, "end_ns": end, "messages": bag.message_count,
         "topics": tps, "rosbag2_metadata": bool(md), "legacy_topics": legacy_topics(bag)}
    if bag.scan.refused:
        d["refused"] = bag.scan.refused
        d["truncated"] = (f"read up to a refused chunk: {bag.scan.valid_bytes} of {bag.size} bytes read, the rest "
                          f"is not")
    elif not bag.complete:
        d["truncated"] = (f"no summary/footer (writer killed?): {bag.scan.valid_bytes} of {bag.size} bytes "
                          f"readable; `recover` rewrites it")
    rec = bag.metadata.get(mcap_bag.SCENARIO_RECORD)
    if rec:
        d["scenario"] = {"name": rec.get("scenario_name", ""), "error": rec.get("error")}
    return d


def robots_of(bag: Bag) -> dict:
    """``{namespace: its trial_summary topic}`` of every robot whose summaries the bag holds ("" for
    the root namespace)."""
    suffix = "/" + topics.TRIAL_SUMMARY
    return {t[: -len(suffix)]: t for t in sorted(bag.stats) if t.endswith(suffix)}


#: the mark of a namespace whose trial summaries no session of the bag wrote
NOT_A_SESSIONS = "[not the session's: no rehab_scenario record names this namespace (another publisher?)]"


def session_namespaces(bag: Bag) -> set:
    """The namespaces whose records a session wrote, by the scenario records the recorder stores: each
    ``rehab_scenario/<ns>`` record's (its ``namespace`` field, else its name's), and the bag-wide
    ``rehab_scenario`` record's: its ``namespace`` field if it has one, else its recorder's namespace,
    which is the root if the bag holds graph topics there (a recorder in the root records every
    namespace, a stranger's too), else the one namespace holding graph topics (a recorder in a namespace
    records only its own). A bag without a scenario record claims none."""
    out = set()
    prefix = mcap_bag.SCENARIO_RECORD + "/"
    for name, rec in bag.metadata.items():
        if name.startswith(prefix):
            out.add(mcap_bag.namespace_key(str(rec.get("namespace") or name[len(prefix):])))
    wide = bag.metadata.get(mcap_bag.SCENARIO_RECORD)
    if wide is not None:
        if wide.get("namespace") is not None:
            out.add(mcap_bag.namespace_key(str(wide["namespace"])))
        else:
            graph = {t[: -len(rel) - 1] for t in bag.stats for rel in topics.GRAPH_TOPICS if t.endswith("/" + rel)}
            out |= {""} if "" in graph or len(graph) != 1 else graph
    return out


def cmd_info(a) -> int:
    bag = Bag(a.bag, decode=(topics.TRIAL_SUMMARY,))
    robots = robots_of(bag)
    d = info_dict(bag)
    notes = list(bag.problems)
    per_robot = {ns: trial_summaries(bag, t, notes) for ns, t in robots.items()}
    trials = next(iter(per_robot.values())) if len(per_robot) == 1 else []
    ours = session_namespaces(bag)
    strangers = [ns for ns in robots if ns not in ours and (ns or len(robots) > 1 or ours)]
    d["problems"] = notes
    d["namespaces_no_session_wrote"] = strangers
    if a.json:
        d["trials"] = trials
        if len(per_robot) > 1:          # several robots: one list of trials each
            d["robots"] = per_robot
        print(json.dumps(d, indent=2))
        return 0
    lines = [f"Files:             {bag.path.name}",
             f"Bag size:          {_fmt_size(d['size_bytes'])}",
             f"Storage id:        mcap (profile {d['profile']}, {d['library']}; chunks: {d['chunks']}"
             f"{', ' + '/'.join(d['compression']) if d['compression'] else ''})",
             f"ROS Distro:        {d['ros_distro'] or '-'}",
             f"Duration:          {d['duration_ns'] / 1e9:.9f}s"]
    if d["start_ns"] is not None:
        lines += [f"Start:             {_fmt_time(d['start_ns'])}", f"End:               {_fmt_time(d['end_ns'])}"]
    lines.append(f"Messages:          {d['messages']}")
    if d.get("truncated"):
        lines.append(f"Truncated:         {d['truncated']}")
    if d.get("refused"):
        lines.append(f"Refused:           {d['refused']}")
    w = max([len(t["topic"]) for t in d["topics"]] + [1])
    wt = max([len(t["type"]) for t in d["topics"]] + [1])
    wc = max([len(str(t["count"])) for t in d["topics"]] + [1])
    for k, t in enumerate(d["topics"]):
        rate = f"{t['rate_hz']:9.2f} Hz" if t["rate_hz"] else "        - Hz"
        lines.append(f"{'Topic information: ' if k == 0 else ' ' * 19}Topic: {t['topic']:<{w}} | "
                     f"Type: {t['type']:<{wt}} | Count: {t['count']:>{wc}} | Rate: {rate} | QoS: {t['qos']} | "
                     f"Serialization Format: {t['serialization_format']}")
    if not d["topics"]:
        lines.append("Topic information: (none)")
    if d["legacy_topics"]:
        lines.append(f"Legacy form:       {', '.join(d['legacy_topics'])} ({LEGACY_NOTE})")
    if "scenario" in d:
        s = d["scenario"]
        lines.append(f"Scenario:          {s['name'] or '(unnamed)'} (rehab_scenario record"
                     f"{'; does not validate: ' + s['error'] if s.get('error') else ''})")
    for k, n in enumerate(notes):
        lines.append(f"{'Problems: ' if k == 0 else ' ' * 10}         {n}")
    print("\n".join(lines))
    if trials:
        sc = _scenario_or_none(bag)
        print()
        ns = next(iter(per_robot))
        if ns in strangers:
            print(f"robot {ns or '/'}: {len(trials)} trial(s) {NOT_A_SESSIONS}")
        print(_trial_table(trials, sc))
    elif len(per_robot) > 1:    # with each robot's own scenario record where the bag has one (the bag's
        for ns, its in per_robot.items():       # own is its recorder's): plain tables otherwise
            own = mcap_bag.robot_record_name(ns) in bag.metadata
            print(f"\nrobot {ns or '/'}: {len(its)} trial(s)" + ("" if own else
                  f" (bag report --namespace {ns or '/'} for its report)")
                  + (f" {NOT_A_SESSIONS}" if ns in strangers else ""))
            if its:
                print(_trial_table(its, _scenario_or_none(bag, ns) if own else None))
    return 0


def _scenario_or_none(bag, namespace: str | None = None):
    try:
        return bag.scenario(namespace)
    except BagError:
        return None


def _trial_table(trials: list, sc, departed: dict | None = None) -> str:
    """The trial table of the trials whose summary it can show; a line for each of the others (a trial a
    stopped session never ended, a summary of the wrong shape) saying what is missing."""
    shown = [t for t in trials if not summary_problems(t)]
    left = [f"trial {t.get('index')}: not in the table: " + "; ".join(summary_problems(t))
            for t in trials if summary_problems(t)]
    if not shown:
        return "\n".join(left)
    return "\n".join([_table(shown, sc, departed)] + left)


def _table(trials: list, sc, departed: dict | None = None) -> str:
    """``departed``: the report's ``changed_between_trials`` and ``trial_periods_s`` (:func:`departures_of`)."""
    if sc is not None:
        keys = ("changed_between_trials", "trial_periods_s")
        return report.table({"scenario": sc.name, "mode": sc["graph.mode"], "dt": sc.dt,
                             "trial_period": sc.trial_period, "changed_from_preset": sc.changed_from_preset(),
                             "trials": trials} | {k: (departed or {}).get(k) for k in keys})
    rows = [f"{'trial':>5} {'w':>6} | {'q_e1(T)':>8} {'q_e2(T)':>8} | {'cost V':>8}"]
    for t in trials:
        w = "  -   " if t.get("w") is None else f"{t['w']:6.3f}"
        e = t["tracking_error"]
        rows.append(f"{t['index']:>5} {w} | {e[0]:8.4f} {e[1]:8.4f} | {t.get('cost', float('nan')):8.4f}")
    return "\n".join(rows)


# ------------------------------------------------------------------------------------------------
# report
# ------------------------------------------------------------------------------------------------

REPORT_TOPICS = (topics.JOINT_STATES, topics.STIFFNESS, topics.INTERACTION, topics.ESTIMATE,
                 topics.TRIAL_SUMMARY, topics.TRIAL_EVENT, topics.SAFETY_EVENT, topics.DIAGNOSTICS)
DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"


def departures_of(bag: Bag, names: dict, trial_period: float) -> dict:
    """What made the recorded session depart from its scenario while it ran (as the session's JSON says
    it): ``changed_between_trials`` ``{trial: {name: value}}`` from the trial starts' ``changed`` (real
    time) and the controller's ``parameter_changes`` counters (either mode), and ``trial_periods_s``
    ``{trial: s}`` of the summaries whose trial ran other than ``trial_period``. A message of another
    shape tells nothing (the rest of the report names it)."""
    between: dict = {}
    for _, _, m, schema in bag.messages.get(names[topics.TRIAL_EVENT], []):
        with contextlib.suppress(Exception):
            if schema == EVENT_TYPE and (ev := typed.event_dict(m))["kind"] == "start" and ev.get("changed"):
                between.setdefault(str(ev["trial"]), {}).update(ev["changed"])
    own = names[topics.TRIAL_SUMMARY] or names[topics.TRIAL_EVENT] or ""
    controller = own[:-len(topics.TRIAL_SUMMARY if own.endswith(topics.TRIAL_SUMMARY) else topics.TRIAL_EVENT)] \
        + P.CONTROLLER                       # the robot's own controller: /ns/aan_controller
    for _, _, m, schema in bag.messages.get(names[topics.DIAGNOSTICS], []):
        if schema != DIAGNOSTICS_TYPE:
            continue
        for st in m.status:
            with contextlib.suppress(Exception):
                if st.name == controller:
                    for trial, changed in (msgs.status_values(st).get("parameter_changes") or {}).items():
                        between.setdefault(str(trial), {}).update(changed)
    periods = {}
    for _, _, m, schema in bag.messages.get(names[topics.TRIAL_SUMMARY], []):
        with contextlib.suppress(Exception):
            if schema == SUMMARY_TYPE and m.period > 0 and abs(m.period - trial_period) > 1e-9:
                periods[str(int(m.index))] = float(m.period)
    return {"changed_between_trials": dict(sorted(between.items(), key=lambda kv: int(kv[0]))),
            "trial_periods_s": dict(sorted(periods.items(), key=lambda kv: int(kv[0])))}
CHECK_KEYS = ("tracking_error", "final_position", "mean_interaction_torque", "mean_estimated_torque",
              "mean_stiffness", "final_stiffness", "cost_p", "cost_c", "cost")


class Recorded:
    """The raw topics of one robot, indexed by global tick (the scenario's :class:`aan_core.ticks.TickGrid`)."""

    def __init__(self, bag: Bag, sc, names: dict):
        self.sc = sc
        self.names = names
        self.ticks = sc.ticks
        self.q, self.dq, self.tau_i, self.tau_hat, self.K = {}, {}, {}, {}, {}
        self.skipped = 0
        joints = tuple(sc["joint_names"])

        def by_tick(topic, fields, sinks):
            for _, _, m, _ in bag.messages.get(names.get(topic), []):
                try:
                    n = self.ticks.tick(msgs.ns_of(m.header.stamp))
                    for f, sink in zip(fields, sinks):
                        sink[n] = msgs.joint_vector(m, joints, f)
                except (msgs.Rejected, OffGrid, AttributeError, TypeError, ValueError, OverflowError):
                    self.skipped += 1       # not a stamped JointState of the robot's joints, or off the grid

        by_tick(topics.JOINT_STATES, ("position", "velocity"), (self.q, self.dq))
        by_tick(topics.INTERACTION, ("effort",), (self.tau_i,))
        by_tick(topics.ESTIMATE, ("effort",), (self.tau_hat,))
        stiff = bag.messages.get(names.get(topics.STIFFNESS), [])
        legacy = 0          # legacy K(t) has no stamp: message k of them is tick k (none lost: reliable QoS)
        for _, _, m, schema in stiff:
            try:
                if schema == STIFFNESS_TYPE:        # K(t) of the state it answers: by its stamp, as q(t)
                    k = [float(x) for x in m.k]
                    self.K[self.ticks.tick(msgs.ns_of(m.header.stamp))] = (k[0], k[1], k[3])
                elif schema == Legacy.STIFFNESS:
                    n, legacy = legacy, legacy + 1          # one that does not parse still took its tick
                    self.K[n] = Legacy.stiffness(m)
                else:
                    raise TypeError(schema)
            except (OffGrid, AttributeError, TypeError, ValueError, OverflowError, IndexError):
                self.skipped += 1       # another type, off the grid, or not 2x2
        self.notes = []
        if self.skipped:
            self.notes.append(f"{self.skipped} message(s) of the raw topics are not the graph's (wrong type, "
                              f"fields or stamp): left out")
        if legacy and legacy != len(self.q):
            self.notes.append(f"{legacy} stiffness messages for {len(self.q)} joint states: K is matched to "
                              f"ticks by order (a bag from before K was stamped), so it may be shifted")

    def trial(self, i: int, summary: dict | None) -> tuple[dict, list]:
        """Metrics of trial ``i`` (0-based) from the recorded topics, by the controller's own rule
        (:func:`aan_core.metrics.trial_metrics`), and the list of what is missing. ``summary``
        supplies w for the cost (it is not on any other topic)."""
        sc, N, stride = self.sc, self.sc.steps_per_trial, self.sc.sample_stride
        ticks = [self.ticks.tick_at(i, j) for j in range(N + 1)]
        sampled = ticks[::stride]
        end = ticks[-1]
        missing: list = []
        given: dict = {}
        if end in self.q:
            qd, dqd, _ = sc.reference.at(N * sc.dt)
            given |= {"q": self.q[end], "dq": self.dq[end], "qd": qd, "dqd": dqd}
        else:
            missing.append(f"joint_states of tick {end}")

        def samples(d, what):
            xs = [d[n] for n in sampled if n in d]
            if len(xs) < len(sampled):
                missing.append(f"{len(sampled) - len(xs)} {what} samples")
                return None
            return xs

        given["tau_samples"] = samples(self.tau_i, "interaction_torque")
        # a controller that does not use τ̂ has no mean of it (None: the observer may not even run)
        given["hat_samples"] = samples(self.tau_hat, "interaction_torque_estimate") if needs_observer(sc) else None
        given["K_samples"] = samples(self.K, "stiffness")
        given["K_end"] = self.K.get(end)
        if all(n in self.K for n in ticks):
            given["K_ticks"] = [self.K[n] for n in ticks]
        else:
            missing.append("stiffness of some ticks")
        w = summary.get("w") if summary else None
        w = w if _is_num(w) else None      # a stranger's summary may hold anything
        got = metrics.trial_metrics(link_constants(sc.robot), dt=sc.dt, w=w, **given)
        return {"index": i + 1} | _as_lists(got), missing

    def traces(self, stride: int) -> dict:
        """Arrays for :func:`aan_core.report.figures` at every ``stride``-th tick with a state."""
        sc = self.sc
        nan2 = (math.nan, math.nan)
        ticks = [n for n in sorted(self.q) if self.ticks.trial_phase(n)[1] % stride == 0]
        tr = {k: [] for k in ("t", "trial", "q", "s", "K", "tau_i")}
        if self.tau_hat:
            tr["tau_hat"] = []
        for n in ticks:
            i, j = self.ticks.trial_phase(n)
            q, dq = self.q[n], self.dq[n]
            qd, dqd, _ = sc.reference.at(j * sc.dt)
            tr["t"].append(n * sc.dt)
            tr["trial"].append(i)
            tr["q"].append(q)
            tr["s"].append(control.filtered_error(q, dq, qd, dqd)[2])
            tr["K"].append(self.K.get(n, (math.nan,) * 3))
            tr["tau_i"].append(self.tau_i.get(n, nan2))
            if "tau_hat" in tr:
                tr["tau_hat"].append(self.tau_hat.get(n, nan2))
        return {k: np.asarray(v, dtype=float) for k, v in tr.items()}


def _as_lists(x):
    """Tuples (the core's vectors and matrices) as lists, as the JSON summaries hold them."""
    if isinstance(x, dict):
        return {k: _as_lists(v) for k, v in x.items()}
    if isinstance(x, (tuple, list)):
        return [_as_lists(v) for v in x]
    return float(x) if isinstance(x, (int, float, np.floating)) and not isinstance(x, bool) else x


RTOL, ATOL = 1e-9, 1e-12      # a recomputed value agrees if |mine − recorded| ≤ ATOL + RTOL |recorded|


def _diff(a, b) -> tuple[float, bool]:
    """``(max |a − b|, within tolerance)`` over nested lists; ``(inf, False)`` if the shapes differ."""
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.shape != y.shape:
        return math.inf, False
    if not x.size:
        return 0.0, True
    d = np.abs(x - y)
    return float(d.max()), bool(np.all(d <= ATOL + RTOL * np.abs(y)))


def build_report(bag: Bag, namespace: str | None = None) -> tuple[dict, "Recorded"]:
    """The ``./rehab offline --json`` summary computed from the bag (trials from ``trial_summary``,
    cross-checked against the raw topics); returns ``(summary, recorded raw data)``."""
    sc = bag.scenario(namespace)
    if sc is None:
        raise BagError(f"{bag.path} has no {mcap_bag.SCENARIO_RECORD!r} metadata record (it was not recorded by "
                       f"rehab_bag's bag_recorder with a scenario): dt and T are unknown")
    names = {t: find_topic(bag.stats, t, namespace) for t in REPORT_TOPICS}
    if names[topics.TRIAL_SUMMARY] is None and names[topics.JOINT_STATES] is None:
        raise BagError(f"{bag.path} has neither {topics.TRIAL_SUMMARY} nor {topics.JOINT_STATES} messages")
    raw = Recorded(bag, sc, names)
    notes = list(bag.problems)
    summaries = trial_summaries(bag, names[topics.TRIAL_SUMMARY], notes)
    by_index = {t["index"]: t for t in summaries}
    # every trial that has a summary or at least one recorded state
    indices = sorted({i for i in by_index if 1 <= i <= sc.trials} |
                     {sc.ticks.trial_phase(n)[0] + 1 for n in raw.q if n < sc.total_ticks})
    check = {"trials": [], "max_abs_diff": {}, "ok": True, "missing": notes + list(raw.notes)}
    recomputed = []
    for index in indices:
        i = index - 1
        mine, missing = raw.trial(i, by_index.get(i + 1))
        recomputed.append(mine)
        if missing:
            check["missing"].append(f"trial {i + 1}: " + ", ".join(missing))
        ref = by_index.get(i + 1)
        if ref is None:
            continue
        row = {"index": i + 1}
        for k in CHECK_KEYS:
            if k in mine and k in ref and ref[k] is not None:
                try:
                    diff, ok = _diff(mine[k], ref[k])
                except (TypeError, ValueError):     # a recorded value that is no number (a stranger's)
                    check["missing"].append(f"trial {i + 1}: the recorded {k} is {_clip(ref[k], 40)}, not numbers")
                    diff, ok = math.inf, False
                row[k] = diff
                check["max_abs_diff"][k] = max(check["max_abs_diff"].get(k, 0.0), diff)
                check["ok"] = check["ok"] and ok
        check["trials"].append(row)
    if summaries:
        trials, check["source"] = summaries, "trial_summary (cross-checked against the raw topics)"
    else:
        trials = [{"index": t["index"], "w": None, "tracking_error": t.get("tracking_error"),
                   "mean_interaction_torque": t.get("mean_interaction_torque"),
                   "mean_stiffness": t.get("mean_stiffness"), "cost": t.get("cost")} for t in recomputed]
        check["source"] = "raw topics only (no trial_summary messages): w and cost are unknown"
        check["ok"] = None
    end = []
    for _, _, m, schema in bag.messages.get(names[topics.TRIAL_EVENT], []) if names[topics.TRIAL_EVENT] else []:
        try:
            if (values := session_end_of(m, schema)) is not None:
                end.append(values)
        except Exception:           # another type on the topic, or a field of another shape: no session_end
            pass
    if not end:
        check["missing"].append("the session_end event (the session was stopped, or the bag lost it): "
                                "saturated_steps unknown")
    out = {"scenario": sc.name, "mode": sc["graph.mode"], "dt": sc.dt, "trial_period": sc.trial_period,
           "changed_from_preset": sc.changed_from_preset(), **departures_of(bag, names, sc.trial_period),
           "saturated_steps": end[-1].get("saturated_steps") if end else None,
           "trials": trials, "bag": str(bag.path), "complete": bag.complete,
           "safety_events": safety_events(bag, names[topics.SAFETY_EVENT], check["missing"]), "check": check}
    if bag.scan.refused:
        check["missing"].append(f"everything after a refused chunk ({bag.scan.refused}; "
                                f"{bag.scan.valid_bytes}/{bag.size} bytes read)")
    elif not bag.complete:
        check["missing"].append(f"the bag is truncated ({bag.scan.valid_bytes}/{bag.size} bytes readable)")
    if end:
        out["session_end"] = end[-1]
    return out, raw


class PathError(BagError):
    """An output path given on the command line that cannot be used (exit 2, as a usage error)."""


def _writable_dir(d: Path, what: str) -> Path:
    """``d`` created (with its parents) and writable, or :class:`PathError` saying why not."""
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise PathError(f"{what} {d}: cannot create that directory ({e.strerror or e})") from None
    if not os.access(d, os.W_OK | os.X_OK):
        raise PathError(f"{what} {d}: that directory is not writable")
    return d


def _json_target(where: str | None) -> None:
    """``--json OUT``: usable before anything is computed (its directory made), or PathError."""
    if where and where != "-":
        p = Path(where)
        if p.is_dir():
            raise PathError(f"--json {p}: is a directory; give a file name")
        _writable_dir(p.parent, f"--json {p}: its directory")


_ROS_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def robot_dirs(out_dir: Path, namespaces) -> tuple[dict, list]:
    """``({namespace: its report directory}, notes)``. A namespace from a bag is a stranger's name: a
    ROS namespace (tokens of letters, digits and _) is its directory under ``out_dir`` as it is; any other
    (``/../../x``, dots, spaces) is mapped to ``out_dir/mapped-<its safe characters>`` and a note says so.
    Never a path outside ``out_dir``."""
    dirs, notes, used = {}, [], set()
    root = out_dir.resolve()
    for ns in namespaces:
        parts = [p for p in ns.split("/") if p]
        d = out_dir.joinpath(*parts)
        if ns != "/" + "/".join(parts) and ns != "" or not all(_ROS_TOKEN.match(p) for p in parts) or d in used:
            safe = "_".join(re.sub(r"[^A-Za-z0-9_]", "_", p) for p in parts if p not in (".", ".."))[:80] or "_"
            d, k = out_dir / f"mapped-{safe}", 1
            while d in used:
                k += 1
                d = out_dir / f"mapped-{safe}-{k}"
            notes.append(f"robot {_clip(ns)} is not a ROS namespace: its report goes to {d} (name mapped)")
        if d != out_dir and root not in d.resolve().parents:       # a symlink under out_dir, say
            raise PathError(f"robot {_clip(ns)}: its report directory {d} resolves outside {out_dir}: refused")
        used.add(d)
        dirs[ns] = d
    return dirs, notes


def safe_file_stem(name: str) -> str:
    """A scenario's name (a bag's record: a stranger's) as the stem of a file in one directory."""
    return re.sub(r"[^A-Za-z0-9_.+-]", "_", str(name)).lstrip(".")[:100] or "scenario"


def cmd_report(a) -> int:
    _json_target(a.json)
    bag = Bag(a.bag, decode=REPORT_TOPICS)
    out_dir = Path(a.out) if a.out else bag.path.with_name(bag.path.stem + "-report")
    _writable_dir(out_dir, "--out" if a.out else "the report directory")
    robots = robots_of(bag) if a.namespace is None else {}
    log = sys.stderr if a.json == "-" else sys.stdout
    if len(robots) > 1:             # several robots: a report each, in a directory each
        dirs, notes = robot_dirs(out_dir, robots)
        ours = session_namespaces(bag)
        for n in notes:
            print(f"note: {n}", file=log)
        summaries, worst = {}, 0
        for ns in robots:
            print(f"robot {ns}:" + ("" if ns in ours else f" {NOT_A_SESSIONS}"), file=log)
            try:
                summaries[ns], code = _report_one(bag, ns, dirs[ns], a.no_plots, log)
            except (BagError, OSError) as e:        # one robot's report fails: the others still come
                summaries[ns], code = {"error": str(e)}, 1
                print(f"error: robot {ns}: {e}", file=log if log is sys.stderr else sys.stderr)
            summaries[ns]["report_dir"] = str(dirs[ns])
            summaries[ns]["recorded_by_session"] = ns in ours
            worst = max(worst, code)
            print(file=log)
        _write_json(a.json, {"bag": str(bag.path), "robots": summaries, "notes": notes})
        return worst
    summary, code = _report_one(bag, a.namespace, out_dir, a.no_plots, log)
    _write_json(a.json, summary)
    return code


def _write_json(where: str | None, obj) -> None:
    """``--json``: to a file, or to stdout with '-'."""
    js = json.dumps(obj, indent=2) + "\n"
    if where == "-":
        sys.stdout.write(js)
    elif where:
        try:
            Path(where).write_text(js)
        except OSError as e:
            raise PathError(f"--json {where}: cannot write it ({e.strerror or e})") from None


def _report_one(bag, namespace: str | None, out_dir: Path, no_plots: bool, log) -> tuple[dict, int]:
    """One robot's report (``namespace``; None: the bag's only one) into ``out_dir``: its summary.json,
    its figures, its table on ``log``; returns ``(summary, exit code)`` (3: the cross-check disagrees)."""
    summary, raw = build_report(bag, namespace)
    out_dir.mkdir(parents=True, exist_ok=True)
    if old := [t for t in legacy_topics(bag) if t in raw.names.values()]:
        print(f"note: {', '.join(old)}: {LEGACY_NOTE}", file=log)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if summary["trials"]:
        print(_trial_table(summary["trials"], raw.sc, summary), file=log)
    c = summary["check"]
    verdict = {True: "agrees", False: "DISAGREES", None: "not possible"}[c["ok"]]
    print(f"cross-check against the raw topics: {verdict}; max |diff| "
          + (", ".join(f"{k} {v:.3g}" for k, v in c["max_abs_diff"].items()) or "(no recorded summary to compare)"),
          file=log)
    for m in c["missing"]:
        print(f"  incomplete: {m}", file=log)
    for ev in summary["safety_events"]:        # a stranger's texts: one line each, clipped
        said = [" ".join(str(ev.get(k)).split())[:80] for k in ("kind", "node", "reason")]
        print(f"safety event: {said[0]} said by {said[1]}" + (f" ({said[2]})" if ev.get("reason") else ""), file=log)
    paths = [out_dir / "summary.json"]
    if not no_plots and raw.q:
        stride = max(1, int(round(0.01 / raw.sc.dt)))        # as ./rehab offline --plot
        stem = safe_file_stem(summary["scenario"])
        if stem != summary["scenario"]:
            print(f"note: the scenario's name {_clip(summary['scenario'])} is not a file name: the figures are "
                  f"named {stem}_*.png", file=log)
        paths += report.figures(raw.traces(stride), stem, out_dir, raw.sc.trials)
    for p in paths:
        print(f"wrote {p}", file=log)
    return summary, 0 if c["ok"] is not False else 3


# ------------------------------------------------------------------------------------------------
# export
# ------------------------------------------------------------------------------------------------

def flatten(obj, prefix: str = "", out: dict | None = None) -> dict:
    """A decoded message as ``{"header.stamp.sec": 1, "position[0]": 0.5, ...}`` in field order."""
    out = {} if out is None else out
    if isinstance(obj, (bytes, bytearray)):
        obj = list(obj)
    if isinstance(obj, (list, tuple)) or (hasattr(obj, "__len__") and hasattr(obj, "__getitem__")
                                           and not isinstance(obj, str) and not hasattr(obj, "__slots__")):
        for k, v in enumerate(obj):
            flatten(v, f"{prefix}[{k}]", out)
    elif hasattr(obj, "__slots__"):
        for name in obj.__slots__:
            flatten(getattr(obj, name), f"{prefix}.{name}" if prefix else name, out)
    else:
        out[prefix] = obj
    return out


def cmd_export(a) -> int:
    bag = Bag(a.bag, decode=(a.topic,))
    topic = find_topic(bag.stats, a.topic)
    if topic is None:
        raise BagError(f"{a.bag} has no topic {a.topic!r}; topics: {', '.join(sorted(bag.stats)) or '(none)'}")
    left = [p for p in bag.problems if p.startswith(f"{topic}: ")]
    if left and not bag.messages[topic]:        # nothing to write: the reason, not an empty table
        raise BagError(f"{a.bag}: {left[0]}")
    for p in left:
        print(f"warning: {p}", file=sys.stderr)
    rows, columns = [], {}
    for log_ns, pub_ns, m, _ in bag.messages[topic]:
        row = {"log_time_ns": log_ns, "publish_time_ns": pub_ns}
        stamp = getattr(getattr(m, "header", None), "stamp", None)
        if stamp is not None:
            row["header_stamp_s"] = stamp.sec + stamp.nanosec * 1e-9
        flatten(m, "", row)
        for k in row:
            columns.setdefault(k, None)
        rows.append(row)
    cols = list(columns) or ["log_time_ns", "publish_time_ns"]
    f = sys.stdout if a.csv == "-" else open(a.csv, "w", newline="")
    try:
        w = csv.DictWriter(f, fieldnames=cols, restval="")
        w.writeheader()
        w.writerows(rows)
    finally:
        if f is not sys.stdout:
            f.close()
    if a.csv != "-":
        print(f"wrote {a.csv}: {len(rows)} rows x {len(cols)} columns of {topic}"
              + ("" if bag.complete else " (bag truncated: up to its last complete chunk)"))
    return 0


# ------------------------------------------------------------------------------------------------
# recover
# ------------------------------------------------------------------------------------------------

def cmd_recover(a) -> int:
    src = Path(a.input)
    if not src.exists():
        raise BagError(f"{src}: no such file")
    rep = mcap_bag.recover(src, a.output, compression=a.compression)
    print(rep.summary())
    return 0


def cmd_view(a) -> int:
    # the WebSocket server (and rclpy) only when it is asked for
    from .live_view import play_bag
    if not Path(a.bag).exists():
        raise BagError(f"{a.bag}: no such file")
    if not (math.isfinite(a.speed) and a.speed >= 0):
        raise BagError(f"--speed {a.speed:g}: 0 (as fast as it goes) or more")
    try:        # play_bag reads within bounds (mcap_bag.scan_complete_records): a bomb is refused unread
        done = play_bag(a.bag, a.host, a.port, a.speed, say=lambda line: print(line, flush=True))
    except ValueError as e:
        raise BagError(f"{e}: not served") from None
    except KeyboardInterrupt:
        print("stopped", file=sys.stderr)
        return 1
    print(f"played {done['messages']} messages")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="rehab bag", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("info", help="like `ros2 bag info`, plus the per-trial summary")
    p.add_argument("bag")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_info)
    p = sub.add_parser("report", help="the JSON summary of ./rehab offline --json, and figures, from a bag")
    p.add_argument("bag")
    p.add_argument("--out", metavar="DIR", help="output directory (default: <bag stem>-report beside the bag)")
    p.add_argument("--json", metavar="OUT", help="also write the summary here ('-': stdout)")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--namespace", help="the robot's namespace if the bag holds several")
    p.set_defaults(func=cmd_report)
    p = sub.add_parser("export", help="one topic as CSV: time columns, then every field flattened")
    p.add_argument("bag")
    p.add_argument("--topic", required=True)
    p.add_argument("--csv", required=True, metavar="OUT", help="output file ('-': stdout)")
    p.set_defaults(func=cmd_export)
    p = sub.add_parser("recover", help="rewrite a bag whose recorder died into a complete one")
    p.add_argument("input")
    p.add_argument("output", nargs="?", help="default: <input stem>.recovered.mcap")
    p.add_argument("--compression", choices=tuple(mcap_bag.COMPRESSIONS), help="default: the input's")
    p.set_defaults(func=cmd_recover)
    p = sub.add_parser("view", help="serve a bag to Foxglove as a session's live view serves it")
    p.add_argument("bag")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8765, help="0: any free one")
    p.add_argument("--speed", type=float, default=1.0, help="times real time (0: as fast as it goes)")
    p.set_defaults(func=cmd_view)
    a = ap.parse_args(argv)
    try:
        return a.func(a)
    except BrokenPipeError:            # `... --csv - | head`: the reader has what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())     # nothing more to flush at exit
        return 0
    except PathError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (BagError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except Exception as e:             # a bag this tool did not foresee: one line, never a traceback
        where = traceback.extract_tb(e.__traceback__)[-1]
        print(f"error: {getattr(a, 'bag', getattr(a, 'input', ''))}: cannot be read ({type(e).__name__}: "
              f"{_clip(str(e), 200)}; at {Path(where.filename).name}:{where.lineno})", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
