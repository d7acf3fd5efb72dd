"""Helpers shared by the tests of the ROS side (imported as ``helpers``; pytest puts this directory on
sys.path). They use the project's code only where a test says so: the bag readers are the two
independent ones (``mcap`` + ``mcap_ros2``, ``rosbags``), and the oracle of every graph run is the
offline core.

- ``assert_equal_to_offline``: a graph's or session's summary equals ``./rehab offline`` of the
  same scenario (every trial, w, the tracking error, means, cost) to ``tol``.
- ``cdr``: CDR bytes of an rclpy message without DDS. ``rclpy.serialization.serialize_message`` is
  not used: with rmw_fastrtps (wheel 7.1.6) it returns the estimated-size buffer, i.e. trailing
  uninitialised bytes after the CDR data, which ``rosbags`` rightly rejects ("CDR message size
  mismatch"). The encoder of ``mcap-ros2-support`` built from our Schema text gives the exact bytes
  DDS puts on the wire (checked in test_recorder).
- ``read_mcap`` / ``read_rosbags``: every message of a bag through the two independent readers,
  as plain Python values (:func:`plain`) that compare with the published rclpy messages.
- ``comparable``: a plain message with NaN as the string ``"NaN"`` (a typed message says "not
  measured" with NaN, and NaN != NaN).
- ``legacy_status`` / ``legacy_stiffness``: the graph's messages as it published them before the
  typed ones (``rehab_interfaces``), written out here: a bag "from before" for the legacy reader.
- ``gravity``: G(q) of the two-link finger, in closed form (a protective stop's hold is checked on it).
- ``wait_until``: a deadline-bounded wait that spins (or polls) until a condition holds.
- ``children_of``: the live child processes of a process, from /proc; ``shm_in_use``: the /dev/shm
  files live processes hold.
"""
from __future__ import annotations

import array
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.reader import make_reader
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory
from rehab_interfaces.msg import SafetyEvent
from rosbags.highlevel import AnyReader
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from aan_core import offline
from rehab_bag import mcap_bag
from rehab_runtime import msgs, typed

#: a short experiment (2 trials of 0.5 s) for graph and session tests
SHORT = {"trial_period": 0.5, "trials": 2}
#: the per-trial keys compared with the offline run
OFFLINE_KEYS = ("tracking_error", "mean_interaction_torque", "mean_stiffness", "cost")


def assert_equal_to_offline(summary: dict, sc, tol: float = 1e-9, changes: dict | None = None) -> None:
    """Every trial of ``summary`` (the JSON of a graph run or session) equals the offline run of
    ``sc`` (with ``changes`` at trial starts, ``offline.simulate``'s): the same indices, w_i, and
    ``OFFLINE_KEYS`` to ``tol`` (absolute)."""
    want = offline.simulate(sc, changes=changes).to_json()
    got_trials = sorted(summary["trials"], key=lambda t: t["index"])
    assert len(got_trials) == sc.trials == len(want["trials"]), (len(got_trials), sc.trials)
    for got, exp in zip(got_trials, want["trials"]):
        assert got["index"] == exp["index"]
        assert (got["w"] is None) == (exp["w"] is None)
        if exp["w"] is not None:
            assert got["w"] == pytest.approx(exp["w"], abs=tol)
        for k in OFFLINE_KEYS:
            np.testing.assert_allclose(np.asarray(got[k], float), np.asarray(exp[k], float), rtol=0, atol=tol,
                                       err_msg=f"trial {exp['index']} {k}")


def gravity(p, q) -> tuple:
    """G(q) of the two-link finger (N·m), written out here from the robot's parameters ``p``
    (``Scenario.robot``): the closed form a protective stop's hold is checked against."""
    g2 = p.m2 * p.lc2 * p.g * math.sin(q[0] + q[1])
    return ((p.m1 * p.lc1 + p.m2 * p.l1) * p.g * math.sin(q[0]) + g2, g2)


def wait_until(pred, timeout: float, spin=None, what: str = "condition"):
    """Call ``spin()`` (or sleep 10 ms) until ``pred()`` is true; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        if spin is not None:
            spin()
        else:
            time.sleep(0.01)


def _stat(pid: int) -> list | None:
    """The fields of ``/proc/<pid>/stat`` after the command (state first), None if the process is gone or a zombie."""
    try:
        stat = open(f"/proc/{pid}/stat").read()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()
    return None if fields[0] == "Z" else fields


def parent_of(pid: int) -> int | None:
    """The parent of a live (not zombie) process, from /proc; None if it is gone."""
    fields = _stat(pid)
    return None if fields is None else int(fields[1])


def children_of(pid: int) -> set[int]:
    return {int(d) for d in os.listdir("/proc") if d.isdigit() and parent_of(int(d)) == pid}


def started(pid: int) -> int | None:
    """When a live (not zombie) process started (clock ticks since boot, /proc), None if it is gone:
    with its pid, who it is (a pid is reused once its process has gone)."""
    fields = _stat(pid)
    return None if fields is None else int(fields[19])


def _survivor(pid: int, fd: int) -> str:
    """One process left running, in words: its command and state, and the tail of its log (its stdout's
    file) after SIGUSR1 (sent through ``fd``, its pidfd; the graph's executables print every thread's
    stack on it); what cannot be read is said so."""
    def read(path: str, default: str) -> str:
        try:
            return open(path, errors="replace").read()
        except OSError:
            return default
    cmd = read(f"/proc/{pid}/cmdline", "?").replace("\0", " ").strip()
    stat = read(f"/proc/{pid}/stat", ") ?")
    state = stat.rsplit(")", 1)[1].split()[0] if ")" in stat else "?"
    try:
        log = os.readlink(f"/proc/{pid}/fd/1")
    except OSError:
        log = None
    if log is None or not os.path.isfile(log):
        return f"pid {pid} (state {state}): {cmd}\n(stdout: {log or 'not readable'})"
    size = os.path.getsize(log)
    signal.pidfd_send_signal(fd, signal.SIGUSR1)
    end, grown = time.monotonic() + 5, False    # the stacks: until the log stops growing (at most 5 s)
    while time.monotonic() < end:
        time.sleep(0.1)
        now = os.path.getsize(log)
        if now != size:
            grown, size = True, now
        elif grown:
            break
    tail = "".join(read(log, "").splitlines(keepends=True)[-60:])
    return f"pid {pid} (state {state}): {cmd}\n{tail}"


def wait_gone(procs: dict, timeout: float, what: str) -> None:
    """Wait until every process of ``procs`` (``{pid: started(pid)}``, taken while they ran) has exited;
    after ``timeout`` s, fail naming each one left: its command, state and the tail of its log (its
    stdout's file) after ``kill -USR1`` (the graph's executables print every thread's stack on it), and
    then SIGKILL it (no process outlives the test)."""
    left = lambda: {p for p, t in procs.items() if t is not None and started(p) == t}  # noqa: E731
    deadline = time.monotonic() + timeout
    while left():
        if time.monotonic() > deadline:
            break
        time.sleep(0.05)
    else:
        return
    said = []
    for pid in sorted(left()):
        try:
            fd = os.pidfd_open(pid)         # signals through it reach this process, never a later one of its pid
        except OSError:
            continue                        # gone meanwhile
        try:
            if started(pid) != procs[pid]:
                continue
            said.append(_survivor(pid, fd))
            signal.pidfd_send_signal(fd, signal.SIGKILL)
        except ProcessLookupError:          # it exited while read: what was read stands
            pass
        finally:
            os.close(fd)
    if said:            # else each ended while the others were read: late, but gone
        pytest.fail(f"{what}: {len(said)} process(es) still running after {timeout} s\n" + "\n".join(said))


def shm_in_use() -> set[str]:
    """Names of the /dev/shm files some live process has open or mapped (from /proc)."""
    used = set()
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            for fd in os.listdir(f"/proc/{d}/fd"):
                target = os.readlink(f"/proc/{d}/fd/{fd}")
                if target.startswith("/dev/shm/"):
                    used.add(target[len("/dev/shm/"):])
            with open(f"/proc/{d}/maps") as f:
                used.update(line.split("/dev/shm/", 1)[1].split()[0] for line in f if "/dev/shm/" in line)
        except OSError:             # gone meanwhile, or not ours to read
            continue
    return used



def type_name(msg) -> str:
    """``pkg/msg/Type`` of an rclpy message instance or class."""
    cls = msg if isinstance(msg, type) else type(msg)
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


def plain(x):
    """A message (rclpy, mcap_ros2 or rosbags object) as nested dicts/lists of Python scalars."""
    if isinstance(x, (bool, str)) or x is None:
        return x
    if isinstance(x, np.bool_):                 # rosbags' bool arrays
        return bool(x)
    if isinstance(x, (bytes, bytearray)):       # rclpy 'byte' fields are 1-byte bytes
        return x[0] if len(x) == 1 else list(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x)
    if isinstance(x, (list, tuple, array.array, np.ndarray)):
        return [plain(v) for v in x]
    if hasattr(x, "get_fields_and_field_types"):  # rclpy
        return {k: plain(getattr(x, k)) for k in x.get_fields_and_field_types()}
    if dataclasses.is_dataclass(x):               # rosbags
        return {f.name: plain(getattr(x, f.name)) for f in dataclasses.fields(x)
                if not (f.name.startswith("__") or f.name.isupper())}   # type name, constants
    if hasattr(x, "__slots__"):                   # mcap_ros2 dynamic classes
        return {k: plain(getattr(x, k)) for k in x.__slots__}
    raise TypeError(f"cannot convert {type(x)}")


_ENCODERS: dict = {}


def cdr(msg) -> bytes:
    t = type_name(msg)
    if t not in _ENCODERS:
        enc, text = mcap_bag.message_definition(t)
        assert enc == "ros2msg", t
        _ENCODERS[t] = serialize_dynamic(t, text)[t]
    return bytes(_ENCODERS[t](plain(msg)))     # plain: rclpy 'byte' fields are bytes, not ints


def read_mcap(path) -> list:
    """``[(topic, schema name, log_time, publish_time, plain message)]`` in file order via the
    ``mcap`` reader and ``mcap_ros2``'s decoder."""
    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(c.topic, s.name, m.log_time, m.publish_time, plain(d))
                for s, c, m, d in r.iter_decoded_messages(log_time_order=False)]


def read_decoded(path, topics) -> list:
    """``[(schema, channel, message record, decoded message)]`` of ``topics`` in file order (the
    ``mcap`` reader with ``mcap_ros2``'s decoder: not the project's bag code)."""
    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        return list(r.iter_decoded_messages(topics=list(topics), log_time_order=False))


def read_rosbags(path) -> list:
    """``[(topic, msgtype, log_time, plain message)]`` via ``rosbags`` parsing our schemas itself."""
    with AnyReader([Path(path)], default_typestore=None) as r:
        return [(c.topic, c.msgtype, t, plain(r.deserialize(raw, c.msgtype))) for c, t, raw in r.messages()]


def comparable(x):
    """:func:`plain` of ``x`` (a message, or plain values already) with every float NaN as the string
    ``"NaN"`` (so that equal messages compare equal)."""
    def nan_as_text(v):
        if isinstance(v, float) and math.isnan(v):
            return "NaN"
        if isinstance(v, list):
            return [nan_as_text(e) for e in v]
        if isinstance(v, dict):
            return {k: nan_as_text(e) for k, e in v.items()}
        return v
    return nan_as_text(x if isinstance(x, dict) else plain(x))


def legacy_status(name: str, message: str, values: dict) -> DiagnosticStatus:
    """A trial summary, trial event or safety event as the graph published it before ``rehab_interfaces``:
    a DiagnosticStatus, the kind in ``message``, each value as JSON text (a string as it is)."""
    return DiagnosticStatus(name=name, message=message, values=[
        KeyValue(key=k, value=v if isinstance(v, str) else json.dumps(v)) for k, v in values.items()])


def legacy_stiffness(K) -> Float64MultiArray:
    """K ``(k11, k12, k22)`` (N·m/rad) as the controller published it before ``StiffnessStamped``: a
    row-major 2x2 Float64MultiArray, no stamp."""
    m = Float64MultiArray(data=[float(K[0]), float(K[1]), float(K[1]), float(K[2])])
    m.layout.dim = [MultiArrayDimension(label="row", size=2, stride=4), MultiArrayDimension(label="col", size=2, stride=2)]
    return m


def sample_summary(i: int) -> dict:
    """Trial ``i + 1``'s summary dict (``TrialSummary.to_json``'s keys), every value finite and distinct."""
    v = lambda a: [0.1 * i + a, -0.2 * i - a]           # noqa: E731
    return {"index": i + 1, "w": 0.4 + 0.01 * i, "tracking_error": v(0.5), "final_position": v(1.5),
            "mean_interaction_torque": v(2.5), "mean_estimated_torque": v(3.5),
            "mean_stiffness": [[10.0 + i, -0.5], [-0.5, 3.0 + i]], "final_stiffness": [[11.0 + i, -0.25], [-0.25, 4.0]],
            "cost": 1.0 / (i + 1), "cost_p": 0.25, "cost_c": 0.75, "max_abs_torque": 2.5 + i,
            "stiffness_limited_ticks": i, "velocity_fault": i % 2 == 1, "rms_error": 0.125, "robot_work": -1.5 + i,
            "rms_robot_torque": 3.25, "patient_effort": 1.75, "participation": 0.375, "work_share": 0.625,
            "sparc": -1.125, "observer_error": 0.0625 * (i + 1)}


def sample_messages(n: int) -> list:
    """``[(absolute topic, msg)]``: n messages of each of the graph's types (the typed ones of
    ``rehab_interfaces`` too), all fields non-trivial and finite."""
    out = []
    for i in range(n):
        st = Time(sec=i, nanosec=1000 * i + 7)
        ns = msgs.ns_of(st)
        js = msgs.joint_state(st, ("joint1", "joint2"), (0.1 * i, -2.5), (1e-3 * i, 3.0), (i + 0.5, -i))
        js.header.frame_id = "base"
        out.append(("/joint_states", js))
        w = msgs.wrench(st, "handle", (1.5 * i, -0.25))
        w.wrench.torque.z = 1e-9 * i
        out.append(("/handle_wrench", w))
        out.append(("/stiffness", typed.stiffness_msg((10.0 + i, -0.5 * i, 3.25), st)))
        out.append(("/trial_summary", typed.summary_msg(sample_summary(i), stamp=st, law="compensated", period=0.5)))
        out.append(("/trial_event", typed.event_msg("start", ns, trial=i + 1, t0_ns=ns + 5, period=0.5, tick=3 * i,
                                                    reason="r\u00e9", command="start 0.5",
                                                    changed={"controller.gamma": 0.5 + i, "initial.q": (0.25, 1.0)},
                                                    counters={"rejected": {"/joint_states": i}, "n": i})))
        out.append(("/safety_event", typed.safety_msg("protective_stop", "/robot_sim", ns, reason="e-stop",
                                                      pose=(0.5, -i), q=(0.25, i), dq=(1e-3, -2.0), after=0.125 * i)))
        out.append(("/trial_status", typed.status_msg("running", ns, trial=i + 1, trials_done=i, period=0.5,
                                                      phase=0.01 * i, elapsed=0.02 * i, error=(1e-3, -i),
                                                      commands=7 * i, stiffness=(6.5 + i, 0.25, 1.0))))
        a = DiagnosticArray()
        a.header.stamp = st
        a.status = [msgs.status("/robot_sim", "ok", {"rejected": {}}),
                    msgs.status("/aan_controller", "h\u00e9llo \u2713", {"n": i}, level=DiagnosticStatus.ERROR)]
        out.append(("/diagnostics", a))
        out.append(("/clock", Clock(clock=st)))
    return out


def way_down(bag) -> tuple[dict, dict]:
    """What a bag shows of a graph's way down (the ``mcap`` reader with ``mcap_ros2``'s decoder):
    ``({namespace: [node, ...] in the order they began deactivating}, {node: its first protective
    stop's reason})``, the namespace ``""`` for the root."""
    began, stops = {}, {}
    with open(bag, "rb") as f:
        for schema, channel, message, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if channel.topic.endswith("/transition_event") and m.goal_state.label == "deactivating":
                ns, node = channel.topic[: -len("/transition_event")].rsplit("/", 1)
                began.setdefault(ns, {})[node] = message.log_time
            elif channel.topic.endswith("/safety_event"):
                if schema.name == "rehab_interfaces/msg/SafetyEvent":
                    if m.kind == SafetyEvent.PROTECTIVE_STOP:
                        stops.setdefault(m.node, m.reason)
                elif m.message == "protective_stop":        # a bag from before the typed messages
                    values = {kv.key: json.loads(kv.value) for kv in m.values}
                    stops.setdefault(values["node"], values["reason"])
    return {ns: sorted(t, key=t.get) for ns, t in began.items()}, stops


def session_with_view(*argv) -> tuple:
    """``python -m rehab_bringup.session ARGV`` (with ``--view``), its output read line by line in a
    thread, once the live view's URL is out; fails with the output if the session ends first.
    Returns ``(process, lines, url)``."""
    p = subprocess.Popen([sys.executable, "-u", "-m", "rehab_bringup.session", *argv],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list = []
    threading.Thread(target=lambda: lines.extend(iter(p.stdout.readline, "")), daemon=True).start()
    wait_until(lambda: p.poll() is not None or any(ln.startswith("live view: ws://") for ln in lines), 120,
               what="the live view's URL")
    assert p.poll() is None, "".join(lines)[-3000:]
    return p, lines, next(ln for ln in lines if ln.startswith("live view: ")).split()[2]
