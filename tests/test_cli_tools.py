"""The tools that stand in for ros2cli (``./rehab topic``, ``./rehab run``): against nodes written here with
plain rclpy on the test's own domain, and against a running ``./rehab session`` they find by themselves."""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import pytest
import yaml
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool, String

from rehab_cli import target
from rehab_runtime import domains

from helpers import wait_until

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _tool(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.ros
def test_pub_reaches_a_latched_subscriber_and_echo_prints_a_latched_message_typed(ros):
    node = ros.node("tool_peer")
    got = []
    node.create_subscription(Bool, "/tool_in", got.append, LATCHED)
    node.create_publisher(String, "/tool_out", LATCHED).publish(String(data="hello: 'graph'"))
    pub = subprocess.Popen([sys.executable, "-m", "rehab_cli.topic", "--domain", str(ros.domain), "pub", "/tool_in",
                            "std_msgs/msg/Bool", "{data: true}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)
    wait_until(lambda: got or pub.poll() is not None, 30.0, ros.spin, "the published message")
    out, err = pub.communicate(timeout=30)
    assert pub.returncode == 0 and got and got[0].data is True, (out, err)
    echo = subprocess.Popen([sys.executable, "-m", "rehab_cli.topic", "--domain", str(ros.domain), "echo", "/tool_out",
                             "--count", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_until(lambda: echo.poll() is not None, 30.0, ros.spin, "echo's end")
    out, err = echo.communicate()
    assert echo.returncode == 0, err
    assert yaml.safe_load(out.split("---")[0]) == {"data": "hello: 'graph'"}


@pytest.mark.unit
def test_bad_input_is_one_line_and_exit_2():
    r = _tool("rehab_cli.topic", "--domain", "250", "list")
    assert r.returncode == 2 and r.stderr.strip().startswith("error: --domain 250 is outside"), r.stderr
    r = _tool("rehab_cli.run", "aan_controller", "nope")
    assert r.returncode == 2 and "has no executable 'nope' (it has: aan_controller, force_observer, trial_action)" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.unit
def test_the_running_session_is_found_from_the_domain_locks(tmp_path, monkeypatch):
    """A process that runs as rehab_bringup.session and holds a domain is the tools' target; none, or two,
    is an error that says what to do."""
    monkeypatch.setattr(domains, "lock_dir", lambda: tmp_path)
    with pytest.raises(target.NoSession, match="no ./rehab session is running"):
        target.choose_domain(None)
    code = ("import sys, runpy; sys.argv = ['x']; from rehab_runtime import domains; "
            f"domains.lock_dir = lambda: __import__('pathlib').Path({str(tmp_path)!r}); "
            "d = domains.allocate_domain({d}); print(d, flush=True); sys.stdin.read()")
    holders = []
    try:
        for d in (17, 23):
            # run as the module rehab_bringup.session would be (its __main__ spec names it)
            script = tmp_path / f"hold{d}.py"
            script.write_text(code.replace("{d}", str(d)))
            p = subprocess.Popen([sys.executable, "-c", f"import runpy; runpy.run_path({str(script)!r}, "
                                  f"run_name='__main__')"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            holders.append(p)
            assert p.stdout.readline().strip() == str(d)
        records = domains.holders()
        assert set(records) == {17, 23} and all(r["pid"] for r in records.values())
        # neither is a session (their program is not rehab_bringup.session): still none
        with pytest.raises(target.NoSession, match="no ./rehab session"):
            target.choose_domain(None)
        monkeypatch.setattr(domains, "running_sessions", lambda: {d: r for d, r in domains.holders().items()})
        with pytest.raises(target.NoSession, match="2 sessions are running, on domains 17 .*, 23 .*--domain N"):
            target.choose_domain(None)
        holders.pop().communicate("")
        assert target.choose_domain(None) == 17
    finally:
        for p in holders:
            p.communicate("")


@pytest.mark.system
def test_topic_and_run_against_a_running_session(tmp_path):
    """A lockstep session long enough to look at: `topic list` shows its topics and types, `topic echo` prints
    a trial summary, and `run` starts an executable on its domain (which refuses a bad parameter there)."""
    out = tmp_path / "session.json"
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)
    session = subprocess.Popen([sys.executable, "-m", "rehab_bringup.session", "paper-3.1a", "--no-bag", "--json",
                                str(out), "--set", "trials=6", "--set", "trial_period=5.0"], env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        mine = {}
        while not mine and time.monotonic() < deadline and session.poll() is None:
            mine = {d: r for d, r in domains.running_sessions().items() if r.get("pid") == str(session.pid)}
            time.sleep(0.05)
        assert mine, "the session's domain record never appeared"
        domain = next(iter(mine))
        # the graph up (its first trial said): on a busy machine its nodes come well after the domain's record
        lines: list = []
        threading.Thread(target=lambda: lines.extend(iter(session.stdout.readline, "")), daemon=True).start()
        wait_until(lambda: any(ln.startswith("trial 1/") for ln in lines) or session.poll() is not None, 120,
                   what="the session's first trial")
        listing = _tool("rehab_cli.topic", "--domain", str(domain), "list")
        assert listing.returncode == 0, listing.stderr
        types = {line.split()[0]: line.split()[-1] for line in listing.stdout.splitlines()[1:]}
        assert types.get("/joint_states") == "sensor_msgs/msg/JointState", listing.stdout
        echo = _tool("rehab_cli.topic", "--domain", str(domain), "echo", "/trial_summary", "--count", "1",
                     "--timeout", "60", timeout=90)
        assert echo.returncode == 0, echo.stderr
        first = yaml.safe_load(echo.stdout.split("---")[0])
        assert first["index"] == 1 and first["law"] and len(first["tracking_error"]) == 2, first    # typed fields
        run = _tool("rehab_cli.run", "--domain", str(domain), "aan_controller", "aan_controller", "--ros-args",
                    "-p", "controller.gama:=0.1")
        assert run.returncode == 2 and "unknown parameter 'controller.gama'" in run.stderr + run.stdout
    finally:
        session.terminate()
        session.wait(timeout=120)           # its output is read by the thread above


def _session_domain(session, deadline_s: float = 60.0) -> int:
    deadline = time.monotonic() + deadline_s
    mine = {}
    while not mine and time.monotonic() < deadline and session.poll() is None:
        mine = {d: r for d, r in domains.running_sessions().items() if r.get("pid") == str(session.pid)}
        time.sleep(0.05)
    assert mine, "the session's domain record never appeared"
    return next(iter(mine))


@pytest.mark.system
@pytest.mark.alone
def test_trials_on_demand_through_the_action_against_a_running_session(tmp_path):
    """A real-time session with trial_manager.auto false serves the trial action: `./rehab trial status`
    says idle, `trial start --period 0.4` runs one trial with a progress line and prints its summary, a
    therapist's ActionClient written here (plain rclpy, the interface package only) runs the second with
    feedback, `trial end` ends the session, which exits with both trials in its JSON, equal to what the
    action returned (exit 0, or 1 naming its real-time verdict: the verdict stays on)."""
    out = tmp_path / "session.json"
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)
    session = subprocess.Popen([sys.executable, "-m", "rehab_bringup.session", "paper-3.1a", "--no-bag", "--json",
                                str(out), "--mode", "realtime", "--set", "trial_manager.auto=false", "--set", "trials=2",
                                "--set", "trial_period=0.5", "--set", "dt=0.002", "--set", "metrics.sample_period=0.01",
                                "--set", "watchdog.state_timeout=1.0", "--set", "watchdog.command_timeout=1.0"],
                               env=env, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
    try:
        domain = str(_session_domain(session))
        status = _tool("rehab_cli.trial", "--domain", domain, "status", timeout=90)
        assert status.returncode == 0 and status.stdout.startswith("idle: trial 1"), status.stdout + status.stderr
        first = _tool("rehab_cli.trial", "--domain", domain, "start", "--period", "0.4", timeout=120)
        assert first.returncode == 0, first.stdout + first.stderr
        assert "[###" in first.stdout and "trial 1 (proposed, T = 0.4 s): w = " in first.stdout, first.stdout
        # the second by a therapist's client of its own
        got = subprocess.run([sys.executable, "-c", THERAPIST, domain], capture_output=True, text=True, timeout=120)
        assert got.returncode == 0, got.stdout + got.stderr
        second = yaml.safe_load(got.stdout)
        assert second["index"] == 2 and second["feedback"] > 0 and second["period"] == 0.5
        end = _tool("rehab_cli.trial", "--domain", domain, "end", timeout=60)
        assert end.returncode == 0, end.stderr
        text, _ = session.communicate(timeout=120)
        # its real-time verdict is the session's own: on a busy machine it may fail, and must then say so
        assert session.returncode == 0 or (session.returncode == 1 and "error: real-time verdict: " in text), \
            text[-3000:]
    finally:
        if session.poll() is None:
            session.terminate()
            session.communicate(timeout=120)
    import json
    res = json.loads(out.read_text())
    trials = res["trials"]
    assert [t["index"] for t in trials] == [1, 2]
    assert trials[1]["tracking_error"] == second["tracking_error"] and trials[1]["cost"] == second["cost"]
    # trial 1 ran 0.4 s, not T: the session's JSON says so, and its table (printed when its real-time
    # verdict passed) names it
    assert res["trial_periods_s"] == {"1": 0.4}, res["trial_periods_s"]
    assert session.returncode != 0 or "trials that ran other than T: trial 1: 0.4 s" in text, text[-3000:]


#: a therapist's client: plain rclpy and the interface package (the graph's Fast DDS profile from the env)
THERAPIST = """
import os, sys, time
import rclpy
from rclpy.action import ActionClient
from rehab_interfaces.action import RunTrial
os.environ["ROS_DOMAIN_ID"] = sys.argv[1]
rclpy.init()
node = rclpy.create_node("therapist")
client = ActionClient(node, RunTrial, "/run_trial")
assert client.wait_for_server(timeout_sec=30.0), "no server"
feedback = []
sent = client.send_goal_async(RunTrial.Goal(period=0.0), feedback_callback=lambda f: feedback.append(f))
rclpy.spin_until_future_complete(node, sent, timeout_sec=30.0)
handle = sent.result()
assert handle.accepted
res = handle.get_result_async()
rclpy.spin_until_future_complete(node, res, timeout_sec=60.0)
assert res.result().status == 4, res.result()          # GoalStatus.STATUS_SUCCEEDED
s = res.result().result.summary
print(f"index: {s.index}")
print(f"period: {s.period}")
print(f"feedback: {len(feedback)}")
print(f"cost: {s.cost!r}")
print(f"tracking_error: [{float(s.tracking_error[0])!r}, {float(s.tracking_error[1])!r}]")
"""
