"""The project's observer and controller, started through their executables, drive a robot written
here: a stand-in for a ros2_control robot that uses none of the project's code. It integrates the
two-link dynamics itself (textbook M, C, G from the physical parameters; scipy's odeint), publishes
``joint_states`` as joint_state_broadcaster does (volatile, reliable, three joints of which the
controller uses two, in its own order, node-clock stamps at 500 Hz with ±20 % period jitter and 1 %
of the samples dropped) and takes ``std_msgs/Float64MultiArray`` efforts on
``/effort_controller/commands``. The patient's push (paper-3.1a: 10 N·m on joint 1) is part of its
physics. Trials are started on the trial manager's topic, as a therapist's UI would. The driver
stalls once (SIGSTOP) in trial 1: the controller's protective stop names it, the test releases it on
``safety_reset`` as a therapist would, and the trial runs again from its start, as offline. A stall of
these shared cores (a driver's message late by ``watchdog.state_timeout``) is met the same way, twice at most.

The oracle is ``./rehab offline paper-3.1a --set dt=0.002``: the graph runs at SCHED_FIFO (the test
skips, saying why, where it cannot), and every trial must equal it. A trial whose start met late
commands would run away (this law does not survive them: ``./rehab perf delay``); that fails the test,
naming the trial. A stall of the shared cores between trials (a start refused while the stop holds)
is met as a stall in a trial is.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import yaml
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rehab_interfaces.msg import SafetyEvent, StiffnessStamped, TrialCommand, TrialEvent, TrialSummary
from scipy.integrate import odeint
from sensor_msgs.msg import JointState
from std_msgs.msg import Empty, Float64MultiArray
from std_srvs.srv import Trigger

from aan_core import offline, scenario
from rehab_bringup.processes import executable, fifo_priority_error
from rehab_bringup.rt_guard import RealtimeGuard

from helpers import wait_until

pytestmark = [pytest.mark.system, pytest.mark.alone]      # conftest: never beside another test

#: the robot's joints, in the order its driver publishes them; the controller uses MCP and PIP
ROBOT_JOINTS = ["dip", "mcp", "pip"]
CONTROLLED = ["mcp", "pip"]
PATIENT_TORQUE = np.array([10.0, 0.0])           # paper-3.1a's constant push, N·m
#: SCHED_FIFO priority of the observer and controller (the robot's driver runs above them)
GRAPH_PRIORITY = 40
#: the trial events' kinds by name, from the interface's own constants
EVENT_KINDS = {TrialEvent.START: "start", TrialEvent.END: "end", TrialEvent.ABORT: "abort",
               TrialEvent.SESSION_END: "session_end", TrialEvent.REFUSED: "refused", TrialEvent.FAULT: "fault"}


def _needs_realtime_priority():
    """This law, with K(0) of tens of N·m/rad on a 0.1 kg·m² link, does not survive a few ms of
    stale commands at a trial's start (docs/realtime.md: real-time priority); on 2 shared cores that takes
    SCHED_FIFO, as a ros2_control deployment would have."""
    why = fifo_priority_error(GRAPH_PRIORITY)
    if why:
        pytest.skip(f"needs real-time priority: {why}")


def _stopped(events: list, reasons: list) -> str | None:
    """The reason of a start refused because the protective stop holds, among these events."""
    return next((r for e, r in zip(events, reasons) if e == "refused" and r and "protective stop" in r), None)


def _reset(ros, reset, resets: list) -> None:
    """A therapist's release of the stop (safety_reset), once the graph says so on safety_event."""
    wait_until(lambda: reset.get_subscription_count() > 0, 5.0, ros.spin, "safety_reset's subscriber")
    reset.publish(Empty())
    wait_until(lambda: resets, 5.0, ros.spin, "the stop's release on safety_event")
    resets.clear()


class ForeignFinger(Node):
    """A two-link finger robot with a driver, independent of the project. Angles from the downward
    vertical; link 1 of mass m1, length l1 (COM at lc1, inertia J1), link 2 likewise."""

    def __init__(self, robot: dict, q0, dq0, period_s: float, seed: int, **kwargs):
        super().__init__("finger_driver", **kwargs)
        self.p = robot
        self.q0, self.dq0 = np.array(q0, float), np.array(dq0, float)
        self.x = np.concatenate([self.q0, self.dq0])
        self.period = period_s
        self.rng = np.random.default_rng(seed)
        self.effort = np.zeros(2)                 # the command held (N·m)
        self.lock = threading.Lock()
        self.reset_at = None                      # ns: return to the start pose at the first step from then
        self.published = self.dropped = self.commands = self.longest_step = 0
        self.pub = self.create_publisher(JointState, "/joint_states", 10)      # rclcpp's default QoS
        self.create_subscription(Float64MultiArray, "/effort_controller/commands", self.on_command, 10)
        # the trial manager's event: a trial starts at t0_ns; a real robot would home (here: at once)
        self.create_subscription(TrialEvent, "/trial_event", self.on_event,
                                 QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.stop = threading.Event()

    def on_command(self, msg: Float64MultiArray):
        if len(msg.data) == 2 and all(math.isfinite(v) for v in msg.data):
            with self.lock:
                self.effort = np.array(msg.data, float)
                self.commands += 1

    def on_event(self, msg: TrialEvent):
        if msg.kind == TrialEvent.START:
            with self.lock:
                self.reset_at = msg.t0.sec * 10**9 + msg.t0.nanosec

    def dynamics(self, x, t, tau):
        p = self.p
        q1, q2, dq1, dq2 = x
        m11 = (p["m1"] * p["lc1"] ** 2 + p["J1"] + p["m2"] * (p["l1"] ** 2 + p["lc2"] ** 2
               + 2 * p["l1"] * p["lc2"] * math.cos(q2)) + p["J2"])
        m12 = p["m2"] * (p["lc2"] ** 2 + p["l1"] * p["lc2"] * math.cos(q2)) + p["J2"]
        m22 = p["m2"] * p["lc2"] ** 2 + p["J2"]
        h = p["m2"] * p["l1"] * p["lc2"] * math.sin(q2)
        coriolis = np.array([[-h * dq2, -h * (dq1 + dq2)], [h * dq1, 0.0]])
        gravity = np.array([(p["m1"] * p["lc1"] + p["m2"] * p["l1"]) * p["g"] * math.sin(q1)
                            + p["m2"] * p["lc2"] * p["g"] * math.sin(q1 + q2),
                            p["m2"] * p["lc2"] * p["g"] * math.sin(q1 + q2)])
        r = tau - coriolis @ np.array([dq1, dq2]) - gravity
        det = m11 * m22 - m12 * m12
        return [dq1, dq2, (m22 * r[0] - m12 * r[1]) / det, (m11 * r[1] - m12 * r[0]) / det]

    def loop(self):
        """The driver's loop, in its own thread with its own executor: take commands until the next
        (jittered) period is due, then read the hardware (integrate up to now) and publish."""
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self)
        clock = self.get_clock()
        last = clock.now().nanoseconds
        due = time.monotonic()
        while not self.stop.is_set():
            due = max(due + self.period * (1.0 + self.rng.uniform(-0.2, 0.2)), time.monotonic())
            executor.spin_once(timeout_sec=0.0)          # a command that came in meanwhile
            while (left := due - time.monotonic()) > 0:
                executor.spin_once(timeout_sec=left)
            now = clock.now().nanoseconds
            with self.lock:
                effort, reset_at = self.effort.copy(), self.reset_at
                if reset_at is not None and now >= reset_at:
                    self.reset_at = None
            if reset_at is not None and now >= reset_at:
                self.x = np.concatenate([self.q0, self.dq0])
                effort[:] = 0.0
            elif not self.commands:    # the brakes hold the pose until the first command
                self.x[2:] = 0.0
            else:
                self.x = odeint(self.dynamics, self.x, [0.0, (now - last) / 1e9], args=(effort + PATIENT_TORQUE,),
                                rtol=1e-8, atol=1e-8)[-1]
            self.longest_step = max(self.longest_step, now - last)
            last = now
            if self.rng.random() < 0.01:
                self.dropped += 1
                continue
            m = JointState()
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(now, 1_000_000_000)
            m.name = ROBOT_JOINTS
            q1, q2, dq1, dq2 = (float(v) for v in self.x)
            m.position, m.velocity = [0.1, q1, q2], [0.0, dq1, dq2]
            m.effort = [0.0, float(effort[0]), float(effort[1])]
            self.pub.publish(m)
            self.published += 1
        executor.remove_node(self)
        executor.shutdown()


def _names_the_driver(stall: str) -> bool:
    """A protective stop's reason names the driver as the publisher of the stale input, or says that
    the graph had not yet named that publisher (its node name comes by discovery, late on a busy machine)."""
    return "/finger_driver" in stall or "a publisher not (yet) named by a ROS node" in stall


def run_robot(args: dict) -> None:
    """The robot's own process (a driver is not a thread of the test's: sharing the GIL with the
    test's callbacks would delay its loop by the interpreter's switch interval). It runs until its
    stdin closes, then prints its figures as one JSON line."""
    import rclpy
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(GRAPH_PRIORITY + 5))    # a driver's RT thread
    context = rclpy.Context()
    rclpy.init(context=context)
    node = ForeignFinger(args["robot"], args["q0"], args["dq0"], args["period"], args["seed"], context=context)
    threading.Thread(target=lambda: (sys.stdin.read(), node.stop.set()), daemon=True).start()
    node.loop()
    print(json.dumps({"published": node.published, "dropped": node.dropped, "commands": node.commands,
                      "longest_step_ms": node.longest_step / 1e6}), flush=True)
    node.destroy_node()
    context.try_shutdown()


def _start(pkg: str, exe: str, args: list, log, priority: int = GRAPH_PRIORITY) -> subprocess.Popen:
    env = dict(os.environ, REHAB_PARENT_PID=str(os.getpid()), OPENBLAS_NUM_THREADS="1")
    set_priority = lambda: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))  # noqa: E731
    return subprocess.Popen([executable(pkg, exe), "--ros-args", *args], env=env, stdout=log,
                            stderr=subprocess.STDOUT, text=True, preexec_fn=set_priority)


def _stop(procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def test_observer_and_controller_drive_a_foreign_ros2_control_robot(ros, tmp_path, rerun):
    _needs_realtime_priority()
    over = {"dt": 0.002, "trial_period": 3.0}
    sc = scenario.load("paper-3.1a", over)
    want = offline.simulate(sc).to_json()["trials"]
    tree = sc.to_param_file()
    tree["/**"]["ros__parameters"] |= {"graph.mode": "realtime", "joint_names": CONTROLLED,
                                     "command.shape": "float64_multi_array", "trial_manager.auto": False}
    params = tmp_path / "finger.yaml"
    params.write_text(yaml.safe_dump(tree))
    args = ["--params-file", str(params), "-r", "commands:=/effort_controller/commands"]
    log = (tmp_path / "graph.log").open("w")
    procs = [_start("aan_controller", "force_observer", args, log),
             _start("aan_controller", "aan_controller", args, log)]
    v = sc.values
    robot_args = {"robot": {k: v[f"robot.{k}"] for k in ("m1", "m2", "l1", "l2", "lc1", "lc2", "J1", "J2", "g")},
                  "q0": list(v["initial.q"]), "dq0": list(v["initial.dq"]), "period": sc.dt, "seed": 7}
    robot = subprocess.Popen([sys.executable, __file__, json.dumps(robot_args)], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True, env=dict(os.environ, REHAB_PARENT_PID=str(os.getpid())))
    guard = RealtimeGuard(tmp_path, deadline_s=600)   # a graph at SCHED_FIFO that hangs is demoted, not waited on
    for p in [*procs, robot]:
        guard.watch(p.pid)
    ui = ros.node("therapist_ui")
    summaries, estimates, stiffness, commands = [], [], [], []
    ui.create_subscription(Float64MultiArray, "/effort_controller/commands", lambda m: commands.append(1), 10)
    ui.create_subscription(TrialSummary, "/trial_summary",
                           lambda m: summaries.append({"index": m.index, "velocity_fault": m.velocity_fault,
                                                       "tracking_error": list(m.tracking_error),
                                                       "w": m.w if m.has_w else None}),
                           QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                      durability=DurabilityPolicy.TRANSIENT_LOCAL))
    ui.create_subscription(JointState, "/interaction_torque_estimate",
                           lambda m: estimates.append(dict(zip(m.name, m.effort))), 1000)
    ui.create_subscription(StiffnessStamped, "/stiffness", lambda m: stiffness.append(tuple(m.k)), 1000)
    events, reasons, resets = [], [], []
    ui.create_subscription(TrialEvent, "/trial_event",
                           lambda m: (events.append(EVENT_KINDS[m.kind]), reasons.append(m.reason or None)),
                           QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                      durability=DurabilityPolicy.TRANSIENT_LOCAL))
    ui.create_subscription(SafetyEvent, "/safety_event",
                           lambda m: resets.append(1) if m.kind == SafetyEvent.RESET else None, 10)
    reset = ui.create_publisher(Empty, "/safety_reset", 10)
    # trials are driven on the trial manager's topic (a service's first answer to a new client
    # stalls the controller's process while Fast DDS matches it: docs/realtime.md); the session ends by service
    command = ui.create_publisher(TrialCommand, "/trial_manager/command", 10)
    end = ui.create_client(Trigger, "/aan_controller/end_session")

    def call(client) -> Trigger.Response:
        fut = client.call_async(Trigger.Request())
        wait_until(fut.done, 10.0, ros.spin, "a trial manager reply")
        return fut.result()

    stalls, outcomes, injected = [], [], False
    try:
        # a second of commands first: a trial started while the controller is still warming up meets
        # stalls of tens of ms, which this stiff law does not survive (nor would a real robot)
        wait_until(lambda: command.get_subscription_count() > 0 and end.service_is_ready()
                   and len(commands) > 1.0 / sc.dt, 30.0, ros.spin, "the trial manager and a second of commands")
        for i in range(sc.trials):
            while True:
                seen = len(events)
                command.publish(TrialCommand(command=TrialCommand.START))
                command.publish(TrialCommand(command=TrialCommand.START))     # a second start while the trial runs is refused
                # a stall of these shared cores between trials (the controller's stop on a late state) refuses
                # the start, naming the stop: met as one in a trial is, a therapist's reset, then again
                wait_until(lambda: "start" in events[seen:] or _stopped(events[seen:], reasons[seen:]), 10.0,
                           ros.spin, f"trial {i + 1}'s start (or its refusal)")
                if "start" not in events[seen:]:
                    stall = _stopped(events[seen:], reasons[seen:])
                    assert "/joint_states stale" in stall and _names_the_driver(stall), stall
                    stalls.append(stall)
                    assert len(stalls) <= 3, f"the protective stop {len(stalls)} times: {stalls}"
                    rerun(f"trial {i + 1}'s start refused by a stop on the machine's stall, started again: {stall[:200]}")
                    _reset(ros, reset, resets)
                    continue
                if not outcomes:
                    # the driver stalls (SIGSTOP) a second into trial 1, until the controller stops
                    wait_until(lambda: "start" in events, 10.0, ros.spin, "trial 1's start")
                    at = len(commands)
                    wait_until(lambda: len(commands) > at + 1.0 / sc.dt, 10.0, ros.spin, "a second of trial 1")
                    before = len(events)
                    injected = True         # the abort that follows is the test's own stall, no rerun
                    robot.send_signal(signal.SIGSTOP)
                    try:
                        wait_until(lambda: "abort" in events[before:], 5.0, ros.spin, "the stop on the driver's stall")
                    finally:
                        robot.send_signal(signal.SIGCONT)
                wait_until(lambda: len(summaries) > i or "abort" in events[seen:], sc.trial_period + 20.0,
                           ros.spin, f"trial {i + 1}'s summary")
                if len(summaries) > i:
                    outcomes.append("end")
                    break
                outcomes.append("abort")
                # the stall (that one, or one of the machine's: a driver's message ~100 ms late on these
                # shared cores) is the controller's protective stop, naming the input and its publisher;
                # as a therapist would: release it, and the trial runs again from its start
                stall = reasons[seen + events[seen:].index("abort")]
                assert "/joint_states stale" in stall and _names_the_driver(stall), stall
                stalls.append(stall)
                assert len(stalls) <= 3, f"the protective stop {len(stalls)} times: {stalls}"
                if not injected:
                    rerun(f"trial {i + 1} aborted by a stop on the machine's stall, run again: {stall[:200]}")
                injected = False
                _reset(ros, reset, resets)
            if summaries[-1]["velocity_fault"]:
                break                                 # the controller holds and starts no more trials
        reply = call(end)
        assert reply.success and f"{len(summaries)} trial" in reply.message, reply.message
        wait_until(lambda: "session_end" in events, 5.0, ros.spin, "session_end on trial_event")
        wait_until(lambda: all(p.poll() is not None for p in procs), 20.0, ros.spin, "the nodes to exit")
    except BaseException:
        log.flush()     # a timeout says what it waited for; the graph's own log says why
        graph_log = tmp_path / "graph.log"
        print(f"events: {events}\nthe graph's log, its end:\n{graph_log.read_text()[-4000:] if graph_log.exists() else '-'}")
        raise
    finally:
        try:
            out, _ = robot.communicate(input="", timeout=15)     # stdin closed: the driver stops
        except subprocess.TimeoutExpired:
            robot.kill()
            out, _ = robot.communicate()
        stats = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
        _stop(procs)
        log.close()
        verdict = guard.close()["verdict"]
    assert verdict is None, verdict
    assert [p.returncode for p in procs] == [0, 0], (tmp_path / "graph.log").read_text()[-3000:]
    assert stats["dropped"] > 0 and stats["published"] > len(summaries) * sc.trial_period / sc.dt * 0.9, stats
    # Under SCHED_FIFO every trial equals offline within 3 %: a runaway (a trial whose start met late
    # commands, which this law does not survive: docs/realtime.md, perf delay) fails the test, naming it.
    faulted = [s["index"] for s in summaries if s["velocity_fault"]]
    assert not faulted, f"trial(s) {faulted} ran away (velocity fault) under SCHED_FIFO; events {events}"
    assert [s["index"] for s in summaries] == list(range(1, sc.trials + 1)), summaries
    for got, exp in zip(summaries, want):
        e, e_off = np.array(got["tracking_error"]), np.array(exp["tracking_error"])
        assert np.linalg.norm(e - e_off) <= 0.03 * np.linalg.norm(e_off), (got["index"], e, e_off)
        assert got["w"] == exp["w"]
    # every start is followed by the refusal of the second start sent with it
    assert all(events[k + 1] == "refused" for k, e in enumerate(events) if e == "start"), events
    # every start, the trial's end or its abort (a stall); the stops between trials
    assert [e for e in events if e in ("start", "end", "abort", "session_end")] == \
        [e for outcome in outcomes for e in ("start", outcome)] + ["session_end"], events
    assert outcomes[0] == "abort"          # the injected stall
    # K(t) symmetric positive semi-definite at every command (Lemma 1, and the stiffness limit keeps it)
    K = np.array(stiffness).reshape(-1, 2, 2)
    assert len(K) > 0.9 * len(summaries) * sc.trial_period / sc.dt
    assert np.array_equal(K, K.transpose(0, 2, 1))
    assert np.linalg.eigvalsh(K).min() >= -1e-12
    # the observer sees the patient's push through the robot's own driver data
    tau_hat = np.array([[e["mcp"], e["pip"]] for e in estimates[len(estimates) // 2:]])
    np.testing.assert_allclose(tau_hat.mean(axis=0), PATIENT_TORQUE, atol=0.5)


@pytest.mark.parametrize("mode, reliability, offered, policy", [
    # lockstep keeps every message: a volatile driver's writer cannot serve its transient-local reader
    ("lockstep", "best_effort", QoSProfile(depth=10), "DURABILITY"),
    # real time with inputs.reliability reliable: a sensor-data (best-effort) driver is refused
    ("realtime", "reliable", QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT), "RELIABILITY"),
])
def test_a_qos_mismatch_is_named_at_once(ros, tmp_path, mode, reliability, offered, policy):
    """The controller, as an executable, and a driver whose joint_states QoS it cannot match: its
    output names the topic and the policy within 2 s of the driver's appearance."""
    sc = scenario.load("paper-3.1a", {"dt": 0.002})
    tree = sc.to_param_file()
    tree["/**"]["ros__parameters"] |= {"graph.mode": mode, "inputs.reliability": reliability}
    params = tmp_path / "qos.yaml"
    params.write_text(yaml.safe_dump(tree))
    env = dict(os.environ, REHAB_PARENT_PID=str(os.getpid()), PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([executable("aan_controller", "aan_controller"), "--ros-args", "--params-file", str(params)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    reader = threading.Thread(target=lambda: lines.extend((time.monotonic(), ln) for ln in proc.stdout), daemon=True)
    reader.start()
    driver = ros.node("driver")
    try:
        wait_until(lambda: driver.count_subscribers("/joint_states") > 0, 30.0, ros.spin, "the controller's subscription")
        appeared = time.monotonic()
        driver.create_publisher(JointState, "/joint_states", offered)
        said = lambda: [t for t, ln in list(lines) if "incompatible QoS on /joint_states" in ln and policy in ln]  # noqa: E731
        wait_until(said, 10.0, ros.spin, f"the controller naming {policy}")
        assert said()[0] - appeared < 2.0
    finally:
        _stop([proc])
        reader.join(timeout=5)


if __name__ == "__main__":          # the robot's process (run_robot)
    run_robot(json.loads(sys.argv[1]))
