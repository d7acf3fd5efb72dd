"""The graph as separate processes: the installed executables (found as ``ros2 run`` finds them),
each layout of ``./rehab session``, two sessions at once, and real time.

Every session runs on a machine-unique ROS_DOMAIN_ID (rehab_runtime.domains.allocate_domain) with
LOCALHOST discovery; its results are checked against the offline core.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from ament_index_python.packages import get_package_prefix
from mcap.reader import make_reader

from aan_core import offline, scenario
from rehab_bench import graph_rates as bench_graph
from rehab_bench import teardown as bench_teardown
from rehab_bringup import processes, session, watch
from rehab_bringup.errors import GraphFault, VerdictError
from rehab_bringup.processes import executable
from rehab_runtime import settings, typed

from helpers import (
    SHORT,
    assert_equal_to_offline,
    children_of,
    read_decoded,
    shm_in_use,
    started,
    wait_gone,
    wait_until,
    way_down,
)

pytestmark = pytest.mark.system

EXECUTABLES = sorted({(pkg, exe) for procs in session.LAYOUTS.values() for pkg, exe, _ in procs}
                     | {("rehab_bag", "bag_recorder")})


# the recorder takes any parameter file: a name it does not know is only warned about (test_recorder)
BAD_STARTS = [(pkg, exe, bad) for pkg, exe in EXECUTABLES for bad in ("range", "type", "unknown", "file")
              if not (exe == "bag_recorder" and bad == "unknown")]


@pytest.mark.parametrize("pkg, exe, bad", BAD_STARTS)
def test_executable_is_where_ros2_run_looks_and_refuses_a_bad_parameter(pkg, exe, bad, ros_domain, tmp_path):
    """``<prefix>/lib/<pkg>/<exe>`` through the ament index (as ros2run does), started with a value
    out of range or of the wrong type, a misspelled parameter, or a parameter file that is not there:
    it exits 2 at start-up with one line naming the parameter or the file, no traceback."""
    path = os.path.join(get_package_prefix(pkg), "lib", pkg, exe)
    assert os.access(path, os.X_OK), path
    assert executable(pkg, exe) == path
    key, value = ("chunk_size", {"range": "-5", "type": "big"}) if exe == "bag_recorder" else \
        ("dt", {"range": "-0.001", "type": "fast"})
    args = ["-p", f"output:={tmp_path / 'x.mcap'}"] if exe == "bag_recorder" else []
    if bad == "unknown":
        key, given = "controller.gama", ["-p", "controller.gama:=0.1"]
    elif bad == "file":
        key, given = "missing.yaml", ["--params-file", str(tmp_path / "missing.yaml")]
    else:
        given = ["-p", f"{key}:={value[bad]}"]
    extra = ["--nodes", "robot_sim"] if exe == "graph" else []
    p = subprocess.run([path, *extra, "--ros-args", *args, *given], capture_output=True, text=True, timeout=60)
    out = p.stdout + p.stderr
    assert p.returncode == 2 and "Traceback" not in out, out[-2000:]
    errors = [line for line in out.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and key in errors[0], out[-2000:]
    # out of range: rclpy's descriptor check or the schema's, both name the bounds; a wrong type names it
    want = {"range": "out of range", "type": "type", "unknown": "unknown parameter", "file": "params file"}[bad]
    assert want in errors[0], errors[0]


#: the teardown turn's bounded wait for the previous process's departure ran out (it went ahead, and
#: said so): a machine stall, or a departure notice DDS lost (then the participant leaves only when
#: its lease expires)
LATE_DEPARTURE = re.compile(r"warning: the participant \w+ of pid \d+ was still in the graph after")


@pytest.mark.parametrize("layout", sorted(session.LAYOUTS))
def test_session_layout_equals_offline(layout, ros_domain, tmp_path, rerun):
    for attempt in range(3):        # a session whose only warning is a late departure runs again
        res = session.run_session("paper-3.1a", layout=layout, overrides=SHORT, domain_id=ros_domain,
                                  quiet=True, timeout=120, tmp_dir=str(tmp_path))
        if not res["warnings"] or not all(LATE_DEPARTURE.search(w) for w in res["warnings"]) or attempt == 2:
            break                   # (the third's late departures fail the test below, named)
        rerun(f"attempt {attempt + 1} had only late departures: {'; '.join(res['warnings'])[:200]}")
    assert res["mode"] == "lockstep" and res["layout"] == layout and res["domain_id"] == ros_domain
    assert_equal_to_offline(res, scenario.load("paper-3.1a", SHORT))
    assert res["foreign_publishers"] == {} and res["rejected_by_supervisor"] == {}      # no stranger, none seen
    for key in ("impostors", "ghosts", "other_namespaces", "service_clients", "unheard_subscribers",
                "changed_between_trials", "trial_periods_s"):
        assert res[key] == {}, (key, res[key])         # the graph's own nodes are none of these
    end = res["session_end"]
    assert end["rejected"] == {} and end["saturated_steps"] == 0
    assert res["warnings"] == []                             # e.g. a teardown turn past its bounds
    assert list(tmp_path.glob("rehab-session-*")) == []     # one that succeeded leaves no logs behind
    # the lifecycle: every node configured, then activated in the safe order (the plant last)
    order = ["/force_observer", "/patient_emulator", "/aan_controller", "/robot_sim"]
    assert [(t["transition"], t["node"]) for t in res["lifecycle"]] == \
        [("configure", n) for n in order] + [("activate", n) for n in order]
    assert all(t["ok"] for t in res["lifecycle"])


def test_a_failed_session_keeps_the_logs_its_error_names(ros_domain, tmp_path):
    with pytest.raises(session.SessionError, match="did not finish within") as e:
        session.run_session("paper-3.1a", overrides=SHORT, domain_id=ros_domain, quiet=True, timeout=0.5,
                            tmp_dir=str(tmp_path))
    logs = Path(re.search(r"logs in (/\S+?)\)", str(e.value)).group(1))
    assert logs.parent == tmp_path and logs.is_dir()
    assert {f.name for f in logs.glob("*.log")} == {f"{exe}{k}.log" for k, (_, exe, _) in
                                                    enumerate(session.LAYOUTS["nodes"])}


def test_a_process_that_outlives_the_session_is_named_with_its_stack(ros_domain, monkeypatch, tmp_path):
    """Every result in, a process still running past graph.linger + EXIT_GRACE_S fails the session
    at once (not at its overall timeout), and the error carries that process's Python stack."""
    monkeypatch.setattr(watch, "EXIT_GRACE_S", 0.0)
    # a node that never finishes, in its own namespace so that it touches none of the graph's topics
    stuck = ("rehab_bench", "ring_bench", ["--nodes", "sink", "--ros-args", "-r", "__ns:=/elsewhere"])
    monkeypatch.setitem(session.LAYOUTS, "stuck", session.LAYOUTS["single"] + [stuck])
    with pytest.raises(session.SessionError, match=r"ring_bench1 did not exit within 5 s of the end") as e:
        session.run_session("paper-3.1a", layout="stuck", overrides=SHORT, domain_id=ros_domain, quiet=True,
                            timeout=120, tmp_dir=str(tmp_path))
    msg = str(e.value)
    assert "graph0: exit 0" in msg and "ring_bench1: running" in msg
    assert "--- ring_bench1" in msg and "in spin_until_done" in msg, msg


def test_session_processes_share_our_session_but_not_our_process_group(ros_domain):
    """A terminal's Ctrl-C (SIGINT to the foreground process group) reaches the runner only, which
    stops the graph in order; yet the processes stay in the runner's session, so the kernel's
    scheduler autogroup is shared (one session each made CFS split the cores between them)."""
    seen = {}
    done = threading.Event()

    def watch():
        while not done.is_set():
            try:
                seen.update({k: (os.getsid(k), os.getpgid(k)) for k in children_of(os.getpid())})
            except ProcessLookupError:      # exited between the scan and the lookup
                pass
            done.wait(0.05)

    t = threading.Thread(target=watch)
    t.start()
    try:
        session.run_session("paper-3.1a", layout="sides", overrides={"trial_period": 2.0, "trials": 1},
                            domain_id=ros_domain, quiet=True, timeout=120)
    finally:
        done.set()
        t.join()
    assert len(seen) >= 2, seen
    for pid, (sid, pgid) in seen.items():
        assert sid == os.getsid(0), (pid, sid)
        assert pgid == pid != os.getpgid(0), (pid, pgid)


def test_two_sessions_at_once_do_not_see_each_other(tmp_path):
    """Two ./rehab session processes, different w, started together: each equals its own offline run
    (cross-talk would mix ticks and fail lockstep, or change the numbers)."""
    runs = {"paper-3.1a": tmp_path / "a.json", "paper-3.1b": tmp_path / "b.json"}
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)          # each session allocates its own
    sets = [a for k, v in SHORT.items() for a in ("--set", f"{k}={v}")]
    procs = {name: subprocess.Popen([sys.executable, "-m", "rehab_bringup.session", name, "--no-bag", "--json",
                                     str(out), *sets], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    text=True)
             for name, out in runs.items()}
    try:
        for name, p in procs.items():
            out, _ = p.communicate(timeout=180)
            assert p.returncode == 0, out[-3000:]
    finally:
        for p in procs.values():
            if p.poll() is None:        # SIGTERM first: a session stops its own processes then
                p.terminate()
                try:
                    p.wait(30)
                except subprocess.TimeoutExpired:
                    p.kill()
    results = {name: json.loads(out.read_text()) for name, out in runs.items()}
    assert results["paper-3.1a"]["domain_id"] != results["paper-3.1b"]["domain_id"]
    for name, res in results.items():
        assert_equal_to_offline(res, scenario.load(name, SHORT))
        assert {t["w"] for t in res["trials"]} == {0.4 if name.endswith("a") else 0.6}


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_stopped_session_deactivates_its_graph_in_reverse_and_stops_its_processes(tmp_path, sig):
    """``kill <session>`` or Ctrl-C mid-trial: one line naming the signal, no traceback; the graph is
    deactivated in reverse order (the plant first, holding the robot; the controller next), as its
    recording shows, and no process of it is left running."""
    bag = tmp_path / "stopped.mcap"
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    p = subprocess.Popen([sys.executable, "-u", "-m", "rehab_bringup.session", "paper-3.1a", "--bag", str(bag),
                          "--set", "trial_period=1.0"], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True)
    lines: list = []
    reader = threading.Thread(target=lambda: lines.extend(iter(p.stdout.readline, "")), daemon=True)
    reader.start()
    try:
        wait_until(lambda: p.poll() is not None or any(x.startswith("trial 1/") for x in lines), 90,
                   what="trial 1's end")
        assert p.poll() is None, "the session ended before its first trial"
        kids = {k: started(k) for k in children_of(p.pid)}
        p.send_signal(sig)
        p.wait(timeout=60)
        reader.join(timeout=10)
        out = "".join(lines)
        assert p.returncode == 1 and f"stopped by {sig.name}" in out and "Traceback" not in out, out[-2000:]
        # its first line says how to attach to its domain
        dom = re.fullmatch(r"domain (\d+): to attach, export ROS_DOMAIN_ID=(\d+) ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST "
                           r"FASTRTPS_DEFAULT_PROFILES_FILE=(\S+)\n", lines[0])
        assert dom and dom.group(1) == dom.group(2), lines[0]
        assert dom.group(3) == os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"]     # the graph's partition with it
        wait_gone(kids, 20, "the graph to stop")
        logs = Path(re.search(r"logs in (/\S+?)\)", out).group(1))   # kept, as after any failure
        assert logs.is_dir()
        shutil.rmtree(logs)
    finally:
        if p.poll() is None:
            p.kill()
    deactivated, stops = way_down(bag)
    assert deactivated == {"": ["robot_sim", "aan_controller", "patient_emulator", "force_observer"]}, deactivated
    assert stops["/robot_sim"] == "the plant was deactivated (lifecycle)", stops


@pytest.mark.alone          # /dev/shm before and after: another test's files would count
def test_sigkill_of_a_session_takes_its_graph_with_it_and_no_stale_shared_memory_stays(tmp_path):
    """``kill -9 <session>``: its processes (the four nodes and the recorder) stop on their own (they
    get SIGTERM when their parent dies), the recorder closes its bag, and once the next session's
    clean-up has run, every shared-memory segment that appeared is one a live process still holds."""
    processes.clean_stale_shm()
    before = set(os.listdir("/dev/shm"))
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)
    bag = tmp_path / "killed.mcap"
    p = subprocess.Popen([sys.executable, "-m", "rehab_bringup.session", "paper-3.1a", "--bag", str(bag)], env=env,
                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wanted = len(session.LAYOUTS["nodes"]) + 1
        # killed mid-run: once the recorder writes (a chunk closes every 1 s once messages flow)
        wait_until(lambda: p.poll() is not None or (len(children_of(p.pid)) >= wanted and bag.exists()
                                                     and bag.stat().st_size > 100_000), 90, what="the graph to run")
        kids = {k: started(k) for k in children_of(p.pid)}
        assert p.poll() is None and len(kids) == wanted
    finally:
        p.kill()
        p.wait(timeout=30)
    wait_gone(kids, 60, "the graph to stop with its session")
    info = subprocess.run([sys.executable, "-m", "rehab_bag.bagtool", "info", str(bag)], capture_output=True,
                          text=True, timeout=60)
    assert info.returncode == 0 and "Truncated" not in info.stdout, info.stdout[-1000:] + info.stderr[-1000:]
    processes.clean_stale_shm()
    # a participant's segment (~0.5 MB each) goes with it; Fast DDS keeps its small per-port channel
    # files (fastrtps_port*) after any exit, clean or not, and reuses them: they are not counted
    new = {f for f in set(os.listdir("/dev/shm")) - before if "fastrtps_port" not in f}
    stale = new - shm_in_use()
    assert not stale, f"left in /dev/shm: {sorted(stale)}"


@pytest.mark.alone
def test_realtime_session_counts_the_missed_deadlines_the_bag_shows(ros_domain, tmp_path):
    """Real time at 500 Hz, recorded, trials run by the trial manager. Truth from the bag alone (read
    with the mcap library): a command carries the stamp of the state it answers, and the effort of a
    state is the torque the plant applied over the step that led to it, so that step met its deadline
    iff the effort equals the command answering the state before, saturated at limits.torque. The
    plant's own count of missed deadlines must agree, up to its reset steps (one per trial), which
    apply no command; the trials, paced by the clock, take at least their period each. The plant counts
    the trials' steps only (the windows [t0, t0 + T) of trial_event start), as the bag is read here."""
    # a gentle start (near the goal, at rest): paper-3.1a's own start does not survive stale commands
    # on a loaded machine without real-time priority (the velocity fault ends the session), and the
    # figures here are about counting, not the paper's numbers
    # figures, not the paper's numbers: also no protective stop on a late command. The verdict stays on: a
    # busy machine may fail it, and then the session says so (VerdictError, its result whole) naming the
    # missed deadlines it counted, which the bag is checked against all the same. A busier one may delay
    # states until the law's damping acts on old speeds and the velocity fault latches: the session then
    # ends on the fault (GraphFault), which must be named and true in the bag; the counting is not judged
    over = {"trial_period": 0.5, "trials": 2, "dt": 2e-3, "metrics.sample_period": 0.01,
            "initial.q": [1.3, 0.2], "initial.dq": [0.0, 0.0], "watchdog.command_timeout": 5.0}
    sc = settings.load("paper-3.1a", over)
    bag = tmp_path / "realtime.mcap"
    try:
        res = session.run_session("paper-3.1a", mode="realtime", layout="sides", overrides=over, bag=str(bag),
                                  domain_id=ros_domain, quiet=True, timeout=120)
        assert res["verdict"]["ok"], res["verdict"]
    except VerdictError as e:
        res = e.result
        frac, limit = res["verdict"]["missed_fraction"], res["verdict"]["max_missed_fraction"]
        assert not res["verdict"]["ok"] and frac > limit and "deadlines missed" in str(e), (str(e), res["verdict"])
    except GraphFault as e:
        assert "velocity fault latched" in str(e) and str(bag) in str(e), str(e)
        fastest = max(max(map(abs, m.velocity)) for _, _, _, m in read_decoded(bag, ["/joint_states"]))
        assert fastest > sc["limits.velocity"], (fastest, str(e))         # the fault was the robot's, not made up
        pytest.skip(f"the counting not judged: this machine delayed the states until the velocity fault latched "
                    f"(|dq| up to {fastest:.3g} rad/s in the bag, named by the session)")
    assert res["mode"] == "realtime" and len(res["trials"]) == sc.trials
    assert res["bag_check"]["ok"], res["bag_check"]["differences"]
    plant = res["nodes"]["/robot_sim"]
    ns = lambda m: m.header.stamp.sec * 10**9 + m.header.stamp.nanosec      # noqa: E731
    commands, applied, events, windows = {}, {}, [], []
    for _, channel, _, m in read_decoded(bag, ["/torque_command", "/joint_states", "/trial_event"]):
        if channel.topic == "/trial_event":
            v = typed.event_dict(m)
            events.append(v["kind"])
            if v["kind"] == "start":
                windows.append((v["t0_ns"], v["t0_ns"] + round(v["period"] * 1e9)))
            elif v["kind"] == "session_end":
                end_ns = v["stamp_ns"]
        else:
            (commands if channel.topic == "/torque_command" else applied)[ns(m)] = tuple(m.effort)
    assert len(applied) == plant["steps"] and plant["resets"] == sc.trials
    assert events == ["start", "end"] * sc.trials + ["session_end"]
    # a command for every state of a trial, but those the controller rejected (too old: overload) or
    # never got (overwritten in its depth-10 queue while it stalled: counted from the stamps' gaps)
    ctl = res["nodes"]["/aan_controller"]
    rejected = ctl["rejected"].get("joint_states", 0) + ctl["states_lost"]
    in_trial = lambda s: any(a <= s < b for a, b in windows)      # noqa: E731  (the plant counts trials only)
    unanswered = [t for t in applied if in_trial(t) and t < end_ns and t not in commands]
    assert set(commands) <= set(applied) and len(unanswered) <= rejected, (len(unanswered), rejected)
    limit = sc["limits.torque"]                     # the actuator saturates what it is commanded
    clip = lambda tau: tuple(min(max(x, -limit), limit) for x in tau)      # noqa: E731
    stamps = sorted(applied)
    assert sum(map(in_trial, stamps[:-1])) == plant["trial_steps"] > 0
    missed_in_bag = sum(in_trial(s) and (s not in commands or applied[t] != clip(commands[s]))
                        for s, t in zip(stamps, stamps[1:]))
    assert missed_in_bag - plant["resets"] <= plant["missed"] <= missed_in_bag, (missed_in_bag, plant)
    assert plant["latency_samples"] > 0 and 0 < plant["latency_ms_p50"] <= plant["latency_ms_p99"]
    ends = [(v["kind"], v) for v in (typed.event_dict(m) for _, _, _, m in read_decoded(bag, ["/trial_event"]))
            if v["kind"] in ("start", "end")]
    for (_, start), (_, end) in zip(ends[::2], ends[1::2]):      # paced by the clock: at least T each
        assert end["stamp_ns"] - start["t0_ns"] >= sc.trial_period * 1e9
    for t in res["trials"]:
        assert np.all(np.isfinite(t["tracking_error"]))


#: a push on the handle (base frame, N): joint torques of about 6 N·m, w_i from their trial mean
HANDLE_PUSH = {"dt": 0.002, "trial_period": 3.0, "trials": 3, "patient.profile": "none",
               "patient.handle_force": [0.0, 8.0], "interaction_factor.source": "torque"}


@pytest.mark.alone
def test_our_plant_in_ros2_control_shape_with_w_from_the_handle_sensor_follows_offline(ros_domain, tmp_path):
    """Real time, the plant standing in for a ros2_control robot (volatile joint_states, commands as
    Float64MultiArray on /commands) and w_i from the handle F/T sensor (WrenchStamped mapped with
    Jᵀ(q) by the controller): each trial's q_e(T) within 3 % of offline (the norm), w_i within 0.02
    (time-weighted against sampled means). The bag, read with the mcap library, shows the shapes."""
    why = processes.fifo_priority_error(40)
    if why:
        pytest.skip(f"needs real-time priority: {why}")
    over = HANDLE_PUSH | {"command.shape": "float64_multi_array", "interaction_factor.measured_source": "handle_wrench",
                          "graph.max_missed_fraction": 0.2}     # the law's result is the subject here
    sc = settings.load("paper-3.1a", over)
    want = scenario_offline(sc)
    bag = tmp_path / "shaped.mcap"
    res = session.run_session("paper-3.1a", mode="realtime", layout="sides", overrides=over, bag=str(bag),
                              domain_id=ros_domain, quiet=True, timeout=120, priority=40)
    assert res["bag_check"]["ok"], res["bag_check"]["differences"]
    for got, exp in zip(sorted(res["trials"], key=lambda t: t["index"]), want):
        e, e_off = np.array(got["tracking_error"]), np.array(exp["tracking_error"])
        assert np.linalg.norm(e - e_off) <= 0.03 * np.linalg.norm(e_off), (got["index"], e, e_off)
        assert got["w"] == pytest.approx(exp["w"], abs=0.02)
    assert want[1]["w"] > 0.8                  # the sensor's torque did move w_i (the preset's is fixed 0.4)
    with open(bag, "rb") as f:
        summary = make_reader(f).get_summary()
    by_topic = {c.topic: (summary.schemas[c.schema_id].name, c.metadata) for c in summary.channels.values()}
    assert by_topic["/commands"][0] == "std_msgs/msg/Float64MultiArray" and "/torque_command" not in by_topic
    assert "durability: volatile" in by_topic["/joint_states"][1]["offered_qos_profiles"]
    counts = summary.statistics.channel_message_counts
    channel = {c.topic: c.id for c in summary.channels.values()}
    # a command per state, but for those the controller never got (its queue overwritten while it
    # stalled: counted from the stamps' gaps) or rejected
    ctl = res["nodes"]["/aan_controller"]
    missed = ctl["states_lost"] + ctl["rejected"].get("joint_states", 0)
    assert counts[channel["/commands"]] + missed >= 0.99 * counts[channel["/joint_states"]], (counts, missed)


def scenario_offline(sc) -> list:
    return offline.simulate(sc).to_json()["trials"]


def test_session_refuses_a_bad_scenario_before_starting_anything(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    interaction_factor.initial: 1.5\n")
    p = subprocess.run([sys.executable, "-m", "rehab_bringup.session", str(bad), "--no-bag"], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 1
    assert "'interaction_factor.initial': 1.5 is out of range (allowed: (0.0, 1.0))" in p.stderr, p.stderr
    assert "trial" not in p.stdout          # nothing ran


def test_bare_ring_of_the_benchmark_runs_its_steps(ros_domain):
    """The middleware ceiling of ./rehab perf graph, two processes: the plant ran exactly the steps
    asked for, every process exited 0, and the rate is those steps over the time they took."""
    res = bench_graph.run_ring("sides", steps=300, timeout=60)
    assert res["ring_steps"] == 300 and res["exit_codes"] == [0, 0]
    assert res["seconds"] > 0 and res["steps_per_s"] == pytest.approx(300 / res["seconds"])


def test_bench_teardown_runs_rounds_and_counts_them(tmp_path):
    """One round of ``./rehab perf teardown`` in turn mode: every process exits, the turn warns
    nothing (a round whose processes were late to discover each other is reported, not counted)."""
    out = tmp_path / "t.json"
    assert bench_teardown.main(["--rounds", "1", "--processes", "3", "--modes", "turn", "--json", str(out)]) == 0
    r = json.loads(out.read_text())["modes"]["turn"]
    assert r["rounds"] == 1 and r["hung"] == 0 and r["failed"] == 0 and r["warned"] == 0
    assert r["ok"] + r["late"] == 1 and (r["median_exit_s"] is not None) == (r["ok"] == 1)
