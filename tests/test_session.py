"""The graph as separate processes: the installed executables (found as ``ros2 run`` finds them),
each layout of ``./rehab session``, two sessions at once, and real time.

Every session runs on a machine-unique ROS_DOMAIN_ID (rehab_ros.session.allocate_domain) with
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
import time
from pathlib import Path

import numpy as np
import pytest
from ament_index_python.packages import get_package_prefix

from aan_core import protocol, scenario
from rehab_ros import runner, session

SHORT = {"trial_period": 0.5, "trials": 2}
EXECUTABLES = sorted({(pkg, exe) for procs in session.LAYOUTS.values() for pkg, exe, _ in procs}
                     | {("rehab_ros", "bag_recorder")})


def assert_equal_to_offline(summary: dict, sc, tol=1e-9):
    want = protocol.simulate(sc).to_json()["trials"]
    got = summary["trials"]
    assert [t["index"] for t in got] == [t["index"] for t in want]
    for g, w in zip(got, want):
        for k in ("tracking_error", "mean_interaction_torque", "mean_stiffness", "cost"):
            np.testing.assert_allclose(np.asarray(g[k], float), np.asarray(w[k], float), rtol=0, atol=tol)


@pytest.mark.parametrize("pkg, exe", EXECUTABLES)
def test_executable_is_where_ros2_run_looks_and_refuses_a_bad_parameter(pkg, exe, ros_domain, tmp_path):
    """``<prefix>/lib/<pkg>/<exe>`` through the ament index (as ros2run does), started with a bad
    parameter: it exits non-zero at declaration time and names the parameter and its range."""
    path = os.path.join(get_package_prefix(pkg), "lib", pkg, exe)
    assert os.access(path, os.X_OK), path
    assert session.executable(pkg, exe) == path
    if exe == "bag_recorder":
        args = ["-p", f"output:={tmp_path / 'x.mcap'}", "-p", "chunk_size:=-5"]
        key = "chunk_size"
    else:
        args, key = ["-p", "dt:=-0.001"], "dt"
    extra = ["--nodes", "robot_sim"] if exe == "graph" else []
    p = subprocess.run([path, *extra, "--ros-args", *args], capture_output=True, text=True, timeout=60)
    assert p.returncode != 0
    out = p.stdout + p.stderr
    assert key in out and ("range" in out or "must" in out or ">" in out), out[-2000:]


@pytest.mark.parametrize("layout", sorted(session.LAYOUTS))
def test_session_layout_equals_offline(layout, ros_domain, tmp_path):
    res = session.run_session("paper-3.1a", layout=layout, overrides=SHORT, domain_id=ros_domain,
                              quiet=True, timeout=120, tmp_dir=str(tmp_path))
    assert res["mode"] == "lockstep" and res["layout"] == layout and res["domain_id"] == ros_domain
    assert_equal_to_offline(res, scenario.load("paper-3.1a", SHORT))
    end = res["session_end"]
    assert end["rejected"] == {} and end["saturated_steps"] == 0
    assert res["warnings"] == []                             # e.g. a teardown turn past its bounds
    assert list(tmp_path.glob("rehab-session-*")) == []     # one that succeeded leaves no logs behind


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
    monkeypatch.setattr(session, "EXIT_GRACE_S", 0.0)
    # a node that never finishes, in its own namespace so that it touches none of the graph's topics
    stuck = ("rehab_ros", "ring_bench", ["--nodes", "sink", "--ros-args", "-r", "__ns:=/elsewhere"])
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
    import threading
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
    procs = {name: subprocess.Popen([sys.executable, "-m", "rehab_ros.session", name, "--no-bag", "--json",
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


def test_sigterm_to_a_session_stops_its_processes(tmp_path):
    """``kill <session>`` (not only Ctrl-C) stops the graph it started: no process is left running."""
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)
    p = subprocess.Popen([sys.executable, "-m", "rehab_ros.session", "paper-3.1a", "--no-bag"], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        end = time.monotonic() + 60
        kids: set = set()
        while len(kids) < len(session.LAYOUTS["nodes"]):
            assert time.monotonic() < end and p.poll() is None, "the session never started its processes"
            kids = children_of(p.pid)
            time.sleep(0.05)
        p.send_signal(signal.SIGTERM)
        out, _ = p.communicate(timeout=60)
        assert p.returncode == 1 and "stopped by SIGTERM" in out, out[-2000:]
        alive = {k for k in kids if os.path.exists(f"/proc/{k}") and _parent(k) is not None}
        assert not alive, f"processes left running: {alive}"
        logs = Path(re.search(r"logs in (/\S+?)\)", out).group(1))   # kept, as after any failure
        assert logs.is_dir()
        shutil.rmtree(logs)
    finally:
        if p.poll() is None:
            p.kill()


def _parent(pid: int) -> int | None:
    """The parent of a live (not zombie) process, from /proc; None if it is gone."""
    try:
        stat = open(f"/proc/{pid}/stat").read()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()
    return None if fields[0] == "Z" else int(fields[1])


def children_of(pid: int) -> set[int]:
    return {int(d) for d in os.listdir("/proc") if d.isdigit() and _parent(int(d)) == pid}


def test_realtime_session_reports_latency_and_deadlines(ros_domain):
    over = {"trial_period": 0.5, "trials": 2, "dt": 2e-3, "metrics.sample_period": 0.01}
    res = session.run_session("paper-3.1a", mode="realtime", layout="sides", overrides=over,
                              domain_id=ros_domain, quiet=True, timeout=120)
    assert res["mode"] == "realtime" and len(res["trials"]) == 2
    end = res["session_end"]
    total = 2 * (250 + 1)
    assert end["steps"] == total
    assert 0 <= end["missed"] <= total and end["missed_fraction"] == pytest.approx(end["missed"] / total)
    assert end["latency_samples"] > 0 and 0 < end["latency_ms_p50"] <= end["latency_ms_p99"]
    for t in res["trials"]:
        assert np.all(np.isfinite(t["tracking_error"]))


def test_session_refuses_a_bad_scenario_before_starting_anything(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    interaction_factor.initial: 1.5\n")
    p = subprocess.run([sys.executable, "-m", "rehab_ros.session", str(bad), "--no-bag"], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 1
    assert "'interaction_factor.initial': 1.5 is out of range (allowed: (0.0, 1.0))" in p.stderr, p.stderr
    assert "trial" not in p.stdout          # nothing ran


def test_bare_ring_of_the_benchmark_runs_its_steps(ros_domain):
    """The middleware ceiling of ./rehab bench graph: two processes, a given number of steps."""
    from rehab_ros import bench
    assert bench.run_ring("sides", steps=300, timeout=60) > 0


def test_a_ring_node_left_alone_gives_up_at_its_timeout(ros):
    """A ring plant whose partners never come (a benchmark killed mid-run) exits with an error
    instead of waiting forever on a domain the next run may reuse."""
    from rclpy.parameter import Parameter
    from rehab_ros import ring
    plant = ros.add(ring.RingPlant(context=ros.context, parameter_overrides=[Parameter("timeout", value=1.0)]))
    assert runner.spin_until_done(ros.executor, [plant], ros.context, deadline_s=20.0) == 1
    assert not plant.done and "timeout" in plant.error
    assert plant.settled()                  # failed, nothing unsent: no linger


def test_a_child_holding_the_domain_lock_keeps_the_domain_taken():
    """Sessions and benchmarks pass their domain lock to the processes they start: after the parent
    lets go (or dies), the domain stays taken until the last of them exits."""
    d = session.allocate_domain()
    child = subprocess.Popen([sys.executable, "-c", "input()"], stdin=subprocess.PIPE, text=True,
                             pass_fds=(session.domain_lock_fd(d),))
    try:
        session.release_domain(d)
        with pytest.raises(session.SessionError, match="held by another"):
            session.allocate_domain(d)
    finally:
        child.communicate("\n", timeout=10)
    assert session.allocate_domain(d) == d
    session.release_domain(d)


def test_an_explicit_domain_held_by_another_session_is_refused():
    holder = subprocess.Popen([sys.executable, "-c", "from rehab_ros import session; "
                               "print(session.allocate_domain(), flush=True); input()"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        d = int(holder.stdout.readline())
        with pytest.raises(session.SessionError, match=f"ROS_DOMAIN_ID {d} is held"):
            session.allocate_domain(d)
    finally:
        holder.stdin.close()
        holder.wait(timeout=30)
    assert session.allocate_domain(d) == d          # free again once its holder is gone
    session.release_domain(d)


def test_allocation_never_hands_out_a_domain_this_process_holds(ros_domain):
    got = set()
    for _ in range(150):
        d = session.allocate_domain()
        got.add(d)
        session.release_domain(d)
    assert ros_domain not in got
    assert session.allocate_domain(ros_domain) == ros_domain     # explicit: re-entrant for its holder
