"""Each node of the graph killed (SIGKILL) or stopped (SIGINT) mid-trial in a real-time session, one
process per node, paper-3.1a's patient still pushing: the session fails naming the process and the
bag holds the fault and the stops; while the plant lives, the robot is in a protective stop (its
joint velocities below 0.05 rad/s from a second after the fault on, read from the bag); stopped by SIGINT, the controller's
last command is its protective stop (the closed form G(q) + K_s (q_s − q) − D_s q̇, q_s the pose it
latched) and its log has no traceback and no FATAL line."""
from __future__ import annotations

import collections
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rehab_interfaces.msg import SafetyEvent, TrialStatus

from aan_core import params as P
from rehab_bringup import processes, session
from rehab_bringup.errors import GraphFault, SessionError, Starved
from rehab_runtime import msgs, settings, topics, typed

from helpers import gravity, wait_until

pytestmark = [pytest.mark.system, pytest.mark.alone]      # conftest: never beside another test

#: generous enough that a loaded machine's scheduling gap is not a stale command; the kill is. At 250 Hz
#: (offline, paper-3.1a runs both trials as at 500 Hz): five processes at 500 Hz, at real-time priority, took
#: 99 % of a busy CI machine's 2 cores, and left this test's own process (normal priority) too little to
#: see trial 1 start within a minute
OVER = {"dt": 0.004, "metrics.sample_period": 0.02, "trial_period": 3.0, "trials": 2, "watchdog.command_timeout": 0.1,
        "watchdog.state_timeout": 0.2, "graph.max_missed_fraction": 1.0}
#: the graph at real-time priority where the machine gives it, as a deployment runs: paper-3.1a's start
#: does not survive stale commands at default scheduling on a loaded machine (its velocity fault)
PRIORITY = None if processes.fifo_priority_error(40) else 40


def _child(exe: str) -> int:
    """The pid of this process's child running the installed executable ``exe``."""
    me = os.getpid()
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            stat = open(f"/proc/{pid}/stat").read()
            cmd = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == me and any(a.endswith(exe.encode()) for a in cmd):
            return int(pid)
    raise AssertionError(f"no child process runs {exe}")


def _graph_children() -> list:
    """This process's children that run an installed executable of the graph."""
    out = []
    for exe in EXES.items():
        try:
            out.append(_child(f"lib/{exe[1]}/{exe[0]}"))
        except AssertionError:
            pass
    return out


def _read(bag):
    with open(bag, "rb") as f:
        for _, channel, message, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            yield channel.topic, message.log_time, m


def _session_in_a_thread(ros, scenario_name: str, over: dict, alive: bool = True, **kw):
    """A real-time session of ``scenario_name`` run by ``session.run_session`` in a thread (its
    verdict is the subject: ``out["result"]`` or ``out["error"]``), and the test's wait until trial 1
    is half a second in, spinning a therapist UI's view of /trial_status. Returns (thread, out)."""
    out: dict = {}

    def run():
        try:
            out["result"] = session.run_session(scenario_name, mode="realtime", layout="nodes", overrides=over,
                                                domain_id=ros.domain, quiet=True, timeout=120, priority=PRIORITY,
                                                **kw)
        except Exception as e:          # the session's verdict is the subject
            out["error"] = e
    runner = threading.Thread(target=run)
    runner.start()
    status = []
    ui = ros.node("therapist_ui")
    ui.create_subscription(TrialStatus, "/trial_status", lambda m: status.append(typed.status_dict(m)), 10)
    try:
        wait_until(lambda: any(s["state"] == "running" and (s["phase_s"] or 0) > 0.5 for s in status)
                   or not runner.is_alive(), 60.0, ros.spin, "trial 1 half a second in")
        if alive:
            assert runner.is_alive(), out
    except KeyboardInterrupt:
        runner.join(timeout=150)
        raise
    except (Exception, pytest.fail.Exception) as e:
        runner.join(timeout=150)
        # what the session said once it ended, and the last statuses heard: the cause, not only the wait
        raise AssertionError(f"{e}; the last trial statuses heard: {status[-3:]}; the session: {out}") from e
    return runner, out


#: the executables of the graph, by package
EXES = {"robot_sim_node": "robot_sim_node", "force_observer": "aan_controller", "aan_controller": "aan_controller",
        "patient_emulator": "patient_emulator"}
CASES = [(exe, sig) for exe in ("aan_controller", "force_observer", "patient_emulator", "robot_sim_node")
         for sig in (signal.SIGKILL, signal.SIGINT)]


def _stopped_first(bag, before_ns: float):
    """The first protective stop in ``bag`` stamped before ``before_ns`` (the node clock), or None."""
    for topic, _, m in _read(bag):
        if topic == "/" + topics.SAFETY_EVENT and m.kind == SafetyEvent.PROTECTIVE_STOP:
            v = typed.safety_dict(m)
            if v["stamp_ns"] < before_ns:
                return v
    return None


@pytest.mark.parametrize("exe, sig", CASES, ids=[f"{e}-{s.name}" for e, s in CASES])
def test_a_node_lost_mid_trial_leaves_the_robot_in_its_protective_stop(ros, tmp_path, exe, sig, rerun):
    sc = settings.load("paper-3.1a", OVER)
    # This shared machine can stall a process for 100-200 ms on its own: the graph then stops, naming the
    # stale input, before the test has lost anything; or the real-time guard finds the graph starving the
    # runner and demotes it (the session fails, Starved). Such a run tests nothing of the fault, so it is
    # run again (named and counted), at most three times.
    for attempt in range(3):
        bag = tmp_path / f"fault-{attempt}.mcap"
        runner, out = _session_in_a_thread(ros, "paper-3.1a", OVER, bag=str(bag), alive=False)
        fault_ns = math.inf
        try:
            if runner.is_alive():
                victim = _child(f"lib/{EXES[exe]}/{exe}")
                # read before the kill (the node clock is the system clock here): the killed node's own
                # stop may be stamped before this thread runs again
                fault_ns = time.time_ns()
                os.kill(victim, sig)
        finally:
            runner.join(timeout=150)
        assert not runner.is_alive()
        # a rerun reuses the domain: the last graph's processes are gone first
        wait_until(lambda: not _graph_children(), 30.0, what="the graph's processes to exit")
        early = _stopped_first(bag, fault_ns) if bag.exists() else None
        if early is None and fault_ns < math.inf:
            break
        if fault_ns == math.inf and isinstance(out.get("error"), Starved):
            why = f"the real-time guard demoted the graph before the fault: {str(out['error']).split(';')[0]}"
        else:
            assert early is not None and "stale" in early["reason"], (out, early)
            why = f"the machine stalled before the fault: {early['node']}: {early['reason']}"
        if attempt == 2:
            pytest.fail(f"three runs ended before the fault; the last: {why}")
        rerun(f"attempt {attempt + 1}: {why}")
    err = out.get("error")
    assert isinstance(err, GraphFault), out
    text = str(err)
    assert f"process {exe}" in text and str(bag) in text, text
    if sig == signal.SIGINT:
        assert "exited before the session's end" in text and "stopped by SIGINT" in text, text
        assert "Traceback" not in text and "FATAL" not in text, text
    else:
        assert "exited with -9" in text, text

    states, commands, safety, e_stops = [], [], [], []
    counts, sent = collections.Counter(), {}
    for topic, log_ns, m in _read(bag):
        counts[topic] += 1
        if topic == "/" + topics.DIAGNOSTICS:          # a node's last counters: what it sent, all told
            sent |= {st.name: msgs.status_values(st)["published"] for st in m.status
                     if "published" in msgs.status_values(st)}
        if topic == "/joint_states":
            states.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, tuple(m.position), tuple(m.velocity)))
        elif topic == "/torque_command":
            commands.append((log_ns, m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, tuple(m.effort)))
        elif topic == "/" + topics.SAFETY_EVENT:
            safety.append((typed.SAFETY_NAMES[m.kind], typed.safety_dict(m)))
        elif topic == "/" + topics.E_STOP:
            e_stops.append(m.data)
    stops = {v["node"]: v for k, v in reversed(safety) if k == "protective_stop"}      # the first of each node
    assert e_stops, "the session's e-stop is not in the bag"
    # the bag holds every message the nodes that lived on (and one stopped by SIGINT) say they sent
    lost = {"robot_sim_node": "robot_sim"}.get(exe, exe)
    if sig == signal.SIGKILL:           # what a killed node said before is not all it sent
        sent.pop("/" + lost, None)
    told = {n.lstrip("/") for n in sent}
    assert told >= set(topics.PUBLISHERS[topics.JOINT_STATES] + (P.OBSERVER, P.CONTROLLER, P.PATIENT)) - {lost}, told
    for rel, own in topics.PUBLISHERS.items():
        topic = rel if rel.startswith("/") else "/" + rel
        says = sum(c.get(topic, 0) for c in sent.values())
        if set(own) <= told:
            assert counts[topic] == says, (topic, counts[topic], says)
        else:
            assert counts[topic] >= says, (topic, counts[topic], says)
    if exe == "robot_sim_node":
        # the robot itself is gone (its own stop first when it could: SIGINT); the controller holds what it can
        if sig == signal.SIGINT:
            assert "stopped" in stops["/robot_sim"]["reason"] and stops["/robot_sim"]["stamp_ns"] - fault_ns < 0.5e9
        assert stops["/aan_controller"]["stamp_ns"] - fault_ns < 1e9, safety
        assert states and states[-1][0] - fault_ns < 0.5e9, "states after the plant was lost"
        return
    after = [s for s in states if s[0] >= fault_ns + 10**9]
    assert len(after) > 0.5 / sc.dt, "the bag ends less than 1.5 s after the fault"
    assert max(abs(v) for s in after for v in s[2]) < 0.05, ("not at standstill 1 s after the fault", fault_ns, safety)
    first = stops["/robot_sim"]
    if exe == "force_observer":
        # paper-3.1a's law does not use the estimate: the session's e-stop stops the robot
        assert first["reason"] == "e-stop" and first["stamp_ns"] - fault_ns < 0.5e9, first
    elif exe == "patient_emulator":
        # the plant's own check on its patient inputs (watchdog.patient_timeout), or the session's e-stop
        assert "patient inputs stale" in first["reason"] or first["reason"] == "e-stop", first
        assert first["stamp_ns"] - fault_ns < 0.5e9, first
    elif sig == signal.SIGKILL:
        # the plant's own check (watchdog.command_timeout, 0.1 s here) or the session's e-stop, whichever is first
        assert "torque commands stale" in first["reason"] or first["reason"] == "e-stop", safety
        assert first["stamp_ns"] - fault_ns < 0.5e9
    else:
        assert stops["/aan_controller"]["stamp_ns"] - fault_ns < 0.5e9 and "/robot_sim" in stops, safety
    assert any(k == "standstill" and v["node"] == "/robot_sim" and v["after_s"] < 1.0 for k, v in safety), safety
    print("standstill after", [v["after_s"] for k, v in safety if k == "standstill"], "s")
    if exe == "aan_controller" and sig == signal.SIGINT:
        # its own stop on safety_event, with the pose it holds; its last command is that hold at the
        # last state it answered: G(q) + K_s (q_s − q) − D_s q̇
        own = stops["/aan_controller"]
        assert "SIGINT" in own["reason"], safety
        q_s, last_cmd = own["pose"], commands[-1]
        q, dq = next((s[1], s[2]) for s in reversed(states) if s[0] == last_cmd[1])
        g = gravity(sc.robot, q)
        k, d = sc.values["protective_stop.stiffness"], sc.values["protective_stop.damping"]
        want = [g[j] + k[j] * (q_s[j] - q[j]) - d[j] * dq[j] for j in range(2)]
        assert last_cmd[2] == pytest.approx(want, abs=1e-9)


def test_a_real_time_session_that_cannot_keep_its_deadlines_fails_with_the_verdict(tmp_path):
    """A forced overload: 5 kHz, one process per node, default scheduling, far past what this
    machine's rclpy does (docs/measurements.md: real time). The session runs to its end (no stale step:
    watchdog.command_timeout 1 s; a gentle start: no runaway), then fails on one line naming the missed
    deadlines, and its JSON holds the verdict with its figures."""
    out = tmp_path / "verdict.json"
    sets = ["dt=0.0002", "trial_period=0.3", "trials=1", "metrics.sample_period=0.01", "initial.q=[1.3, 0.2]",
            "initial.dq=[0.0, 0.0]", "watchdog.command_timeout=1.0"]
    p = subprocess.run([sys.executable, "-m", "rehab_bringup.session", "paper-3.1a", "--mode", "realtime", "--no-bag",
                        "--json", str(out), "--timeout", "120", *[a for s in sets for a in ("--set", s)]],
                       capture_output=True, text=True, timeout=180, env={k: v for k, v in os.environ.items()
                                                                         if k != "ROS_DOMAIN_ID"})
    assert p.returncode == 1, p.stdout[-2000:] + p.stderr[-2000:]
    errors = [line for line in p.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith("error: real-time verdict: ") and "deadlines missed" in errors[0], \
        p.stderr[-2000:]
    assert "Traceback" not in p.stderr
    verdict = json.loads(out.read_text())["verdict"]
    assert verdict["ok"] is False and verdict["missed_fraction"] > verdict["max_missed_fraction"] == 0.01
    assert verdict["stale_steps"] == 0 and verdict["protective_stops"] == []
    # and it says what to do: the graph ran at default scheduling
    assert "; remedy: run it at real-time priority, --priority 80 (SCHED_FIFO" in errors[0], errors[0]
    assert verdict["remedy"].startswith("run it at real-time priority")


PAUSES = [("force_observer", "paper-3.3"), ("force_observer", "paper-3.1a"), ("patient_emulator", "paper-3.1a")]


@pytest.mark.parametrize("exe, scenario_name", PAUSES, ids=["observer-in-the-loop", "observer-aside", "patient"])
def test_a_node_paused_3_s_fails_the_session_naming_it(ros, exe, scenario_name):
    """A node stopped (SIGSTOP) for 3 s mid-trial, then continued (SIGCONT), in real time. The force
    observer with its estimate in the loop (paper-3.3): the controller's protective stop names the
    stale topic and its publisher, and the session fails naming it; beside the loop (paper-3.1a): the
    session runs to its end but its verdict fails, naming the silent node alone. The patient
    emulator: the plant's protective stop names the patient's stale inputs and their publisher. Either
    way the graph ends: no hang, the result says why."""
    # 500 Hz: at 250 Hz paper-3.1a's third 2-s trial runs away offline too
    runner, out = _session_in_a_thread(ros, scenario_name, OVER | {"dt": 0.002, "trials": 3, "trial_period": 2.0})
    try:
        pid = _child(f"lib/{EXES[exe]}/{exe}")
        os.kill(pid, signal.SIGSTOP)
        try:        # the pause is the fault itself (3 s of a stopped process), not a wait for anything
            resume = time.monotonic() + 3.0
            wait_until(lambda: time.monotonic() >= resume, 10.0, ros.spin, "3 s of the pause")
        finally:
            os.kill(pid, signal.SIGCONT)
    finally:
        runner.join(timeout=150)
    assert not runner.is_alive()
    err = out.get("error")
    text = str(err)
    if exe == "patient_emulator":
        assert isinstance(err, SessionError), out
        assert "patient inputs stale" in text and "from /patient_emulator" in text, text[:2000]
    elif scenario_name == "paper-3.3":
        assert isinstance(err, GraphFault), out
        assert "/interaction_torque_estimate stale" in text and "from /force_observer" in text, text[:2000]
    else:
        assert isinstance(err, session.VerdictError), out
        assert "/force_observer was silent for" in text, text[:2000]
        silent = err.result["silent_nodes"]
        assert set(silent) == {"/force_observer"} and silent["/force_observer"] >= 2.5, silent
