"""The real-time controller and plant nodes (their classes, in this process) driven by traces the test makes,
on an injected clock: the node's ROS clock set to each state's stamp (sim time, no /clock), its steady clock a
counter of the test's, no executor spinning. So what the real-time tests across processes can only
sample on a busy machine is here exact and deterministic: the node's commands equal the ROS-free clocked
controller's (``rehab_bench.delay.run``, the ``./rehab perf delay`` figures) to 1e-9 on time and with
stale commands at each trial start; a stall of its states latches the protective stop when
``watchdog.state_timeout`` has passed and not before, its command the closed form
G(q) + K_s (q_s − q) − D_s q̇; states too old, from the future or out of order are refused and counted.
The plant's command watchdog counts both its own steps and time: it latches at the first step past
``watchdog.command_timeout`` by both, not in a catch-up burst of steps, not on one long pause; a deadline
is missed when no command answering the last state is in by the next step, counted in trials only.

A command answering a state older than ``watchdog.command_timeout`` is stale too, and the red-team's
runaway (a fault hold on old states) is stopped by the plant every time, where without its two rules it
diverges. The observer on jittered stamps equals the core's observer stepped over the same stamps to
1e-12 and finds the patient's push; it restarts on a gap past ``watchdog.max_age`` and at a trial's t0.
The patient emulator gives Sect. 3.2's triangle (written out here) at each state's phase since t0,
before t0, between trials and after an abort.

The robot is the test's own: the core's RK4 step (``aan_core.robot.rk4_step``), the command held over
each step, paper-3.1a's constant patient torque added."""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.time import Time

from aan_core import offline
from aan_core import params as P
from aan_core.robot import gravity, link_constants, rk4_step
from aan_controller.realtime_controller import RealtimeController
from robot_sim_node.realtime_robot_sim import RealtimeRobotSim
from rehab_bench import delay
from rehab_bringup import inprocess
from rehab_runtime import msgs, settings, topics, typed

pytestmark = pytest.mark.ros

SC = {"dt": 0.002, "trial_period": 1.0, "trials": 3, "metrics.sample_period": 0.01}
BASE_NS = 1_000 * 10**9          # the injected clock's start (ns): any instant, far from zero


class Steady:
    """The node's steady clock, a counter the test advances (ns)."""

    def __init__(self):
        self.ns = 0

    def now(self):
        return Time(nanoseconds=self.ns)


def _managed(ros, cls, sc, name: str, steady: bool = True, **extra):
    """A real-time graph node of class ``cls`` (graph name ``name``) for ``sc`` (``extra``: its parameters
    beyond the scenario's), configured and active, its ROS clock the test's (sim time, at BASE_NS;
    ``node.set_clock(ns)`` sets it) and, with ``steady``, its steady clock a :class:`Steady` from before
    activation."""
    over = inprocess.parameter_overrides(sc, name, {"graph.mode": "realtime", "graph.autostart": False, **extra})
    node = cls(context=ros.context, parameter_overrides=over + [Parameter("use_sim_time", value=True)])
    ros.nodes.append(node)
    node.set_clock = lambda ns: node.get_clock().set_ros_time_override(Time(nanoseconds=ns))
    node.set_clock(BASE_NS)
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS, node.refusal
    if steady:
        node.steady = Steady()
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS, node.refusal
    return node


def _keep(publisher, into: list, what) -> None:
    """Every message ``publisher`` publishes, also kept in ``into`` as ``what(message)``."""
    publish = publisher.publish
    publisher.publish = lambda m: (into.append(what(m)), publish(m))


def _controller(ros, sc, **extra):
    """The real-time controller of ``sc``, configured and active, its trials started by the test, its
    clocks the test's; every command it sends is kept in ``node.sent`` as (stamp ns, τ)."""
    node = _managed(ros, RealtimeController, sc, P.CONTROLLER, **{"trial_manager.auto": False, **extra})
    node.sent = []
    _keep(node.pub_cmd, node.sent, lambda m: (msgs.ns_of(m.header.stamp), tuple(m.effort)))
    return node


def _state(node, ns: int, q, dq) -> None:
    """The robot's state stamped ``ns`` (node clock, which now reads ``ns``), handed to the node as its
    subscription would; the steady clock advanced alike."""
    node.set_clock(ns)
    node.steady.ns = ns - BASE_NS
    node.rt_state(msgs.joint_state(msgs.stamp_of(ns), node.names, position=q, velocity=dq))


def _trials(node, sc, stall: int = 0) -> list:
    """Every trial of ``sc`` through the node: each started by the test (its t0 the node's), the robot
    from the scenario's start, the command held over each step; ``stall``: at each trial start the
    commands of steps 1..stall are not received (the robot keeps the one before). Per trial
    ``(q_e1(T), q_e2(T), velocity fault)`` from the node's summary."""
    link, dt_ns = link_constants(sc.robot), round(sc.dt * 1e9)
    push = sc.patient.torque
    for i in range(sc.trials):
        node.set_clock(node.get_clock().now().nanoseconds + 10**8)
        node.start_trial()
        (q, dq), applied, k = sc.initial_state, (0.0, 0.0), 0
        while len(node.summaries) == i:
            _state(node, node.protocol.t0_ns + k * dt_ns, q, dq)
            assert node.ctl.running == node.protocol.running, k    # the law runs exactly while the protocol does
            if not (stall and 1 <= k < 1 + stall):
                applied = node.sent[-1][1]
            q1, q2, dq1, dq2 = rk4_step(link, q[0], q[1], dq[0], dq[1], applied[0] + push[0], applied[1] + push[1],
                                        sc.dt)
            q, dq, k = (q1, q2), (dq1, dq2), k + 1
            assert k <= sc.steps_per_trial + 1, "the trial did not end at T"
    return [(s["tracking_error"][0], s["tracking_error"][1], bool(s["velocity_fault"])) for s in node.summaries]


def test_the_law_runs_exactly_while_the_protocol_has_a_trial_running(ros):
    """Start, abort, start again, the session's end mid-trial: the clocked law's ``running`` and the trial
    protocol's agree after each (one owner decides, the law follows)."""
    sc = settings.load("paper-3.1a", SC)
    node = _controller(ros, sc)
    agree = lambda: node.ctl.running == node.protocol.running  # noqa: E731
    assert agree() and not node.protocol.running
    node.start_trial()
    assert agree() and node.protocol.running
    node.abort_trial()
    assert agree() and not node.protocol.running
    node.start_trial()
    _state(node, node.protocol.t0_ns, *sc.initial_state)
    assert agree() and node.protocol.running
    node.end_session()
    assert agree() and not node.protocol.running


@pytest.mark.parametrize("stall", [0, 1, 3])
def test_the_node_on_an_injected_clock_equals_the_clocked_core_to_1e_9(ros, stall):
    """On time, and with 1 or 3 commands lost at each trial start (``./rehab perf delay``'s patterns: the
    law does not forgive them), the node's trials are the ROS-free clocked controller's."""
    sc = settings.load("paper-3.1a", SC)
    got = _trials(_controller(ros, sc), sc, stall)
    want = delay.run(sc, stall=stall, stall_at="start")
    assert len(got) == len(want) == sc.trials
    for g, w in zip(got, want):
        assert g[:2] == pytest.approx(w[:2], abs=1e-9) and g[2] == w[2], (got, want)
    if stall == 0:          # and on time, the offline run's (lockstep on the same grid)
        off = [t.tracking_error for t in offline.simulate(sc).trials]
        for g, o in zip(got, off):
            assert g[:2] == pytest.approx(tuple(o), abs=1e-6)


def test_a_stall_of_the_states_latches_the_stop_at_the_timeout_and_not_before(ros):
    sc = settings.load("paper-3.1a", SC)
    node = _controller(ros, sc)
    timeout_ns = round(sc.values["watchdog.state_timeout"] * 1e9)
    node.start_trial()
    q, dq = (0.9, 0.4), (0.5, -0.3)
    last = node.protocol.t0_ns + 50 * round(sc.dt * 1e9)
    _state(node, last, q, dq)
    arrived = node.steady.ns
    node.steady.ns = arrived + timeout_ns             # exactly the timeout: not stale yet
    node._watch_inputs()
    assert not node.stop.engaged and node.ctl.running
    node.steady.ns = arrived + timeout_ns + 1
    collected = []
    node.collect_garbage = lambda: collected.append(len(node.sent))
    tau0 = node.sent[-1][1]                            # the command it answered the last state with
    node._watch_inputs()
    assert node.stop.engaged and "joint_states stale" in node.stop.reason, node.stop.reason
    assert not node.ctl.running and node.protocol.aborted == 1             # the trial ended early, counted
    assert collected == [len(node.sent)]              # real time's collector ran once, after the hold went out
    # the pose it latched: bumpless from the command it was sending, q + K_s⁻¹ (τ₀ − G(q) + D_s q̇), each
    # offset within protective_stop.max_offset; its command at the last state holds that pose
    g = gravity(link_constants(sc.robot), q[0], q[1])
    k, d = sc.values["protective_stop.stiffness"], sc.values["protective_stop.damping"]
    m = sc.values["protective_stop.max_offset"]
    q_s = [q[j] + max(-m[j], min(m[j], (tau0[j] - g[j] + d[j] * dq[j]) / k[j])) for j in range(2)]
    assert list(node.stop.pose) == pytest.approx(q_s, abs=1e-12)
    stamp, tau = node.sent[-1]
    want = [g[j] + k[j] * (q_s[j] - q[j]) - d[j] * dq[j] for j in range(2)]
    assert stamp == last and list(tau) == pytest.approx(want, abs=1e-9)
    with pytest.raises(ValueError, match="protective stop is engaged"):
        node.start_trial()


def test_states_too_old_from_the_future_or_out_of_order_are_refused_and_counted(ros):
    sc = settings.load("paper-3.1a", SC)
    node = _controller(ros, sc)
    max_age, max_lead = (round(sc.values[k] * 1e9) for k in ("watchdog.max_age", "watchdog.max_lead"))
    now = BASE_NS + 10**9
    q, dq = sc.initial_state

    def offer(stamp):
        node.set_clock(now)
        before = len(node.sent)
        node.rt_state(msgs.joint_state(msgs.stamp_of(stamp), node.names, position=q, velocity=dq))
        return len(node.sent) - before
    assert offer(now - max_age - 1) == 0 and offer(now + max_lead + 1) == 0      # stale, then ahead
    assert offer(now - max_age) == 1                                            # at the bound: taken
    assert offer(now - max_age) == 0 and offer(now - max_age - 10) == 0         # not after the last
    assert node.rejected.get(topics.JOINT_STATES) == 4, node.rejected


# --- the plant ---------------------------------------------------------------------------------------

def _plant(ros, sc, **extra):
    """The real-time plant of ``sc`` (``extra``: its parameters beyond the scenario's), configured, active
    and started (tick 0 out), then on the test's clocks: :func:`_step` steps it; every state it publishes
    is kept in ``node.states`` (stamp ns)."""
    node = _managed(ros, RealtimeRobotSim, sc, P.ROBOT_SIM, steady=False, **extra)
    node.states = []
    _keep(node.pub_state, node.states, lambda m: msgs.ns_of(m.header.stamp))
    node.start()                        # tick 0, on the real steady clock: its timer is never spun here
    node.steady = Steady()
    node.steady.ns = 10**9
    return node


def _step(node, after_ns: int) -> None:
    """The plant's step ``after_ns`` after the last (steady and node clock alike)."""
    node.steady.ns += after_ns
    node.set_clock(node.get_clock().now().nanoseconds + after_ns)
    node.realtime_step()


def _answer(node) -> None:
    """The controller's command for the last state (stamped as it), arriving now."""
    node.command_callback(msgs.joint_state(msgs.stamp_of(node.states[-1]), node.names, effort=(0.5, 0.2)))


def test_the_plants_command_watchdog_latches_on_steps_and_time_both_and_not_before(ros):
    sc = settings.load("paper-3.1a", SC)
    dt_ns, timeout = round(sc.dt * 1e9), sc.values["watchdog.command_timeout"]
    first = int(timeout / sc.dt + 1e-9) + 1           # the first step count past the timeout: 11 at 2 ms / 20 ms
    node = _plant(ros, sc)
    for _ in range(5):                                 # each state answered before the next step
        _step(node, dt_ns)
        _answer(node)
    for k in range(1, first):                          # commands stop: k steps and k dt since the last
        _step(node, dt_ns)
        assert not node.stop.engaged, k
    _step(node, dt_ns)
    assert node.stop.engaged and "torque commands stale" in node.stop.reason, node.stop.reason
    assert f"none for {first} steps" in node.stop.reason

    # a catch-up burst: many steps, little time (the timer firing late ones at once): not stale
    burst = _plant(ros, sc)
    _answer(burst)
    for _ in range(3 * first):
        _step(burst, dt_ns // 20)
    assert not burst.stop.engaged
    _step(burst, round(timeout * 1e9))                 # then time has passed too
    assert burst.stop.engaged

    # one long pause of the plant's own process (a command may wait in its queue): one step, not stale
    pause = _plant(ros, sc)
    _answer(pause)
    _step(pause, 5 * round(timeout * 1e9))
    assert not pause.stop.engaged


def test_a_deadline_is_missed_when_no_answer_is_in_by_the_next_step_counted_in_trials_only(ros):
    sc = settings.load("paper-3.1a", SC)
    dt_ns = round(sc.dt * 1e9)
    node = _plant(ros, sc)
    for _ in range(3):                                 # before any trial: not counted, answered or not
        _step(node, dt_ns)
    assert node.missed == 0 and node.trial_steps == 0
    t0 = node.get_clock().now().nanoseconds + dt_ns
    node.event_callback(typed.event_msg("start", t0 - dt_ns, trial=1, t0_ns=t0, period=1.0))
    late = {4, 7, 8}
    for k in range(12):
        if k not in late:
            _answer(node)
        _step(node, dt_ns)
    # the robot reset at t0 (its first step from there), then every step's state in the trial counts
    assert node.resets == 1 and node.trial_steps == 11, (node.resets, node.trial_steps)
    assert node.missed == len(late), node.missed


def test_commands_that_arrive_on_time_but_answer_old_states_latch_the_stop(ros):
    """A controller working through a backlog (after a stall of its process) sends a command every step,
    each answering a state long past: stale by the age of the state it answers, by both the plant's steps
    and time, not by its arrival; an answer one state old is not."""
    sc = settings.load("paper-3.1a", SC)
    dt_ns, timeout = round(sc.dt * 1e9), sc.values["watchdog.command_timeout"]
    behind = int(timeout / sc.dt + 1e-9)              # states behind: 10 at 2 ms / 20 ms, at the bound
    node = _plant(ros, sc)
    for k in range(3 * behind):
        _step(node, dt_ns)
        answered = node.states[max(0, len(node.states) - behind)]      # at the next step: behind states old
        node.command_callback(msgs.joint_state(msgs.stamp_of(answered), node.names, effort=(0.5, 0.2)))
    assert not node.stop.engaged, node.stop.reason    # exactly at the bound: not stale
    node.command_callback(msgs.joint_state(msgs.stamp_of(node.states[-1 - behind]), node.names, effort=(0.5, 0.2)))
    _step(node, dt_ns)                                  # that answer is one state older than the bound
    assert node.stop.engaged and f"answers a state {behind + 1} steps" in node.stop.reason, node.stop.reason

    # a catch-up burst: many states, little time, each answer many states behind: by time it is young
    burst = _plant(ros, sc)
    for _ in range(3 * behind):
        _step(burst, dt_ns // 20)
        old = burst.states[max(0, len(burst.states) - 1 - 2 * behind)]
        burst.command_callback(msgs.joint_state(msgs.stamp_of(old), burst.names, effort=(0.5, 0.2)))
    assert not burst.stop.engaged, burst.stop.reason

    # a stamp older than every state the plant keeps (a backlog that long), or one it never sent, by its age
    for stamp_ns, stale in ((BASE_NS - 10**10, True), (None, False)):
        other = _plant(ros, sc)
        _step(other, dt_ns)
        stamp_ns = other.get_clock().now().nanoseconds - 10**6 if stamp_ns is None else stamp_ns     # 1 ms old
        other.command_callback(msgs.joint_state(msgs.stamp_of(stamp_ns), other.names, effort=(0.5, 0.2)))
        _step(other, dt_ns)
        assert other.stop.engaged is stale, other.stop.reason
        if stale:
            assert "that is no state of the last" in other.stop.reason, other.stop.reason


def _runaway(ros, dt: float, rng, over=None, behind_s: float | None = None):
    """The red-team's case on the real plant class: a controller that drives joint 1 (or 2, or both) to
    60-95 rad/s (below the plant's own guard), then (its velocity fault) commands its hold G(q) − d q̇ (``limits.fault_damping``) on
    states 10-40 ms old, one command per step, as a stalled controller's backlog does. Returns the
    largest joint speed after the controller's fault and the seconds from it to standstill (None: none
    within 3 s), and the node."""
    sc = settings.load("paper-3.1a", {**SC, "dt": dt, "metrics.sample_period": 0.02})
    node = _plant(ros, sc, **(over or {}))
    trace = []
    _keep(node.pub_state, trace, lambda m: (m.header.stamp, tuple(m.position), tuple(m.velocity)))
    link, d, dt_ns = link_constants(sc.robot), sc.values["limits.fault_damping"], round(dt * 1e9)
    drive = [(300.0, 0.0), (0.0, 30.0), (300.0, -30.0)][int(rng.integers(3))]
    fault_at = float(rng.uniform(60.0, 95.0))
    behind = max(1, round((rng.uniform(0.010, 0.040) if behind_s is None else behind_s) / dt))
    faulted, peak, rest = None, 0.0, None
    for k in range(round(4.0 / dt)):
        _step(node, dt_ns)
        speed = max(map(abs, node.plant.dq))
        if faulted is None and speed > fault_at:
            faulted = k
        if faulted is None:
            tau = drive
            stamp = trace[-1][0]
        else:
            stamp, q, dq = trace[max(0, len(trace) - 1 - behind)]
            g = gravity(link, *q)
            tau = (g[0] - d * dq[0], g[1] - d * dq[1])
            peak = max(peak, speed)
            if rest is None and speed < node.stop.gains.standstill_velocity:
                rest = (k - faulted) * dt
        node.command_callback(msgs.joint_state(stamp, node.names, effort=tau))
    assert faulted is not None, "the test's controller never reached its fault speed"
    return peak, rest, node


@pytest.mark.parametrize("dt", [0.001, 0.002, 0.004])
def test_a_runaway_held_on_stale_states_is_stopped_by_the_plant_every_time(ros, dt):
    """20 runs (7 at 1 and 2 ms, 6 at 4 ms; speeds, joints and backlogs drawn): a backlog older than
    watchdog.command_timeout latches the plant's stop, a hold that pumps energy in on younger states meets
    its speed guard; either way no joint passes the guard by more than a step's gain, and the robot is at
    standstill within 2.5 s. So the red-team's divergence (70 → 479 rad/s) cannot recur."""
    rng = np.random.default_rng(int(dt * 1e6))
    latched = 0
    for run in range(6 if dt == 0.004 else 7):
        peak, rest, node = _runaway(ros, dt, rng)
        latched += node.stop.engaged
        assert peak < 105.0, (run, peak, node.stop.reason)
        assert rest is not None and rest < 2.5, (run, rest, node.stop.reason)
        ros.nodes.remove(node)
        node.destroy_node()
    assert latched >= 3, latched             # the draws exercised the plant's rules, not only the controller's hold


@pytest.mark.parametrize("over, stopped_by", [
    ({"protective_stop.velocity": 1e4}, "answers a state"),             # the age rule alone
    ({"watchdog.command_timeout": 60.0}, "protective_stop.velocity"),    # the speed guard alone
    ({"protective_stop.velocity": 1e4, "watchdog.command_timeout": 60.0}, None),   # neither: the control
], ids=["age-rule-alone", "speed-guard-alone", "neither"])
def test_each_of_the_plants_rules_alone_stops_the_runaway_and_without_both_it_diverges(ros, over, stopped_by):
    """The same runaway (the fault hold on 30 ms old states, at 1 ms): either rule alone stops the robot
    before 105 rad/s and brings it to standstill; with neither (the age not checked: a command timeout of
    60 s, and the speed guard out of reach) the hold on old states pumps energy in past 200 rad/s."""
    peak, rest, node = _runaway(ros, 0.001, np.random.default_rng(3), over, behind_s=0.030)
    if stopped_by is None:
        assert not node.stop.engaged, node.stop.reason
        assert peak > 200.0, peak
    else:
        assert node.stop.engaged and stopped_by in node.stop.reason, node.stop.reason
        assert peak < 105.0 and rest is not None and rest < 2.5, (peak, rest)


# --- the observer ------------------------------------------------------------------------------------

def _observer(ros, sc):
    """The real-time observer of ``sc``, configured and active, on the test's clocks; every estimate it
    publishes is kept in ``node.estimates`` as (stamp ns, τ̂)."""
    from aan_controller.observer_node import RealtimeObserver
    node = _managed(ros, RealtimeObserver, sc, P.OBSERVER)
    node.estimates = []
    _keep(node.pub, node.estimates, lambda m: (msgs.ns_of(m.header.stamp), tuple(m.effort)))
    return node


def _driven_robot(sc, steps: int, rng, push=(3.0, -1.0), lost=()):
    """A robot (the core's RK4) under a hold torque plus a sinusoid and the patient's constant ``push``
    (N·m), stepped over jittered periods (dt ± 30 %); ``lost``: the step numbers whose state never reaches
    the observer. Returns the states as a driver sends them: (stamp ns, q, dq, the torque applied over the
    step that led there), the first at BASE_NS."""
    link, (q, dq) = link_constants(sc.robot), sc.initial_state
    out, ns, applied = [(BASE_NS, q, dq, (0.0, 0.0))], BASE_NS, (0.0, 0.0)
    for k in range(1, steps + 1):
        h = sc.dt * float(rng.uniform(0.7, 1.3))
        g = gravity(link, *q)
        applied = (g[0] - 20.0 * (q[0] - 0.3) - 2.0 * dq[0] + 2.0 * np.sin(3.0 * ns / 1e9),
                   g[1] - 10.0 * (q[1] - 0.2) - 1.0 * dq[1])
        q1, q2, d1, d2 = rk4_step(link, q[0], q[1], dq[0], dq[1], applied[0] + push[0], applied[1] + push[1], h)
        q, dq, ns = (q1, q2), (d1, d2), ns + round(h * 1e9)
        if k not in lost:
            out.append((ns, q, dq, applied))
    return out


def _feed(node, states) -> None:
    for ns, q, dq, applied in states:
        node.set_clock(ns + 200_000)                    # arriving 0.2 ms after its stamp
        node.rt_state(msgs.joint_state(msgs.stamp_of(ns), node.names, position=q, velocity=dq, effort=applied))


def _core_estimates(sc, states, restarts=()) -> np.ndarray:
    """The core's ForceObserver over ``states``, stepped over their stamps, its momentum restarted (τ̂
    kept) at the indices ``restarts``."""
    from aan_core.observer import ForceObserver
    core = ForceObserver(link_constants(sc.robot), sc.observer, sc.dt)
    core.reset(states[0][1], states[0][2], (0.0, 0.0))
    want = [core.estimate]
    for k, (prev, now) in enumerate(zip(states, states[1:]), start=1):
        if k in restarts:
            core.reset(now[1], now[2], None)
        else:
            core.update(prev[1], prev[2], now[3], dt=(now[0] - prev[0]) / 1e9)
        want.append(core.estimate)
    return np.array(want)


def test_the_observer_on_jittered_stamps_equals_the_core_observer_and_finds_the_push(ros):
    """States stamped at dt ± 30 % (a driver's jitter), one lost: every estimate equals the core's
    ForceObserver stepped over the same stamps to 1e-12, and after a second it is the patient's constant
    push (independent truth: the torque the test applied), within 2 %."""
    sc = settings.load("paper-3.1a", SC)
    states = _driven_robot(sc, 1000, np.random.default_rng(5), lost={400})
    node = _observer(ros, sc)
    _feed(node, states)
    assert [ns for ns, _ in node.estimates] == [s[0] for s in states]
    got = np.array([e for _, e in node.estimates])
    np.testing.assert_allclose(got, _core_estimates(sc, states), rtol=0, atol=1e-12)
    late = np.array([e for ns, e in node.estimates if ns - BASE_NS > 1e9])
    np.testing.assert_allclose(late.mean(axis=0), (3.0, -1.0), rtol=0.02)
    assert node.gaps == 0 and node.rejected == {}


def test_the_observer_restarts_on_a_gap_past_max_age_and_at_a_trial_start_and_refuses_old_stamps(ros):
    """A gap in the states longer than watchdog.max_age restarts the momentum (counted as a gap), as the
    first state at or after a trial start's t0 does (not counted); each estimate equals the core's with
    those restarts, to 1e-12; a state stamped before the last one is refused and counted."""
    sc = settings.load("paper-3.1a", SC)
    states = _driven_robot(sc, 300, np.random.default_rng(6))
    node = _observer(ros, sc)
    gap = round(sc.values["watchdog.max_age"] / sc.dt) + 5        # states lost for longer than max_age
    fed = states[:100] + states[100 + gap:200]
    _feed(node, fed)
    assert node.gaps == 1, node.gaps
    t0 = states[220][0]
    node.rt_event(typed.event_msg("start", t0 - 10**6, trial=1, t0_ns=t0, period=1.0))
    _feed(node, states[200:230])
    fed += states[200:230]
    assert node.restart_at is None and node.gaps == 1              # the restart at t0 is no gap
    restarts = {100, fed.index(states[220])}
    np.testing.assert_allclose(np.array([e for _, e in node.estimates]), _core_estimates(sc, fed, restarts),
                               rtol=0, atol=1e-12)
    node.set_clock(states[230][0])                      # one from before the last, within max_age
    node.rt_state(msgs.joint_state(msgs.stamp_of(states[228][0]), node.names, position=states[228][1],
                                   velocity=states[228][2], effort=states[228][3]))
    assert node.rejected.get(topics.JOINT_STATES) == 1 and len(node.estimates) == len(fed), node.rejected


# --- the patient emulator ----------------------------------------------------------------------------

def _patient(ros, sc):
    """The real-time patient emulator of ``sc``, configured and active, on the test's clocks; every torque
    it publishes is kept in ``node.torques`` as (stamp ns, τ)."""
    from patient_emulator.patient_node import RealtimePatient
    node = _managed(ros, RealtimePatient, sc, P.PATIENT)
    node.torques = []
    _keep(node.pub_torque, node.torques, lambda m: (msgs.ns_of(m.header.stamp), tuple(m.effort)))
    return node


def _triangle(sc, trial: int, t: float) -> float:
    """Sect. 3.2's patient torque on joint 1 (N·m), written out from the paper: rising at slope·c from the
    offset to T/2, falling back by T, c = trial + 2 (trials counted from 0: 2, 3, 4, ...)."""
    v, T = sc.values, sc.trial_period
    c, s, o = trial + 2, v["patient.triangle.slope"], v["patient.triangle.offset"]
    return s * c * t + o if t < T / 2 else s * c * (T - t) + o


def test_the_patient_on_jittered_stamps_gives_the_papers_triangle_at_each_states_phase(ros):
    """Sect. 3.2's triangle patient: at each state stamped in a trial, the torque of the phase since that
    trial's t0 (the closed form, to 1e-12), at dt ± 30 % stamps; before t0, between trials and after an
    abort, the profile of the trial to come at phase 0 (an abort does not advance it)."""
    sc = settings.load("paper-3.2", SC)
    node = _patient(ros, sc)
    rng, dt_ns, T = np.random.default_rng(8), round(sc.dt * 1e9), sc.trial_period
    ns = BASE_NS

    def states(until_ns):
        nonlocal ns
        out = []
        while ns < until_ns:
            ns += round(dt_ns * rng.uniform(0.7, 1.3))
            node.set_clock(ns + 100_000)
            node.rt_state(msgs.joint_state(msgs.stamp_of(ns), node.names, position=(0.1, 0.2), velocity=(0.0, 0.0)))
            out.append(ns)
        return out

    def check(stamps, trial, t0):
        got = dict(node.torques)
        for s in stamps:
            t = 0.0 if t0 is None else max(0.0, (s - t0) / 1e9)
            assert got[s][0] == pytest.approx(_triangle(sc, trial, t), abs=1e-12), (trial, t)
            assert got[s][1] == 0.0                        # direction (1, 0)

    check(states(ns + 10**8), 0, None)                     # before any trial: trial 1's profile at phase 0
    for trial, ending in ((0, "end"), (1, "abort"), (1, "end")):
        t0 = ns + 20 * dt_ns                               # announced ahead: states before t0 are at phase 0
        node.rt_event(typed.event_msg("start", ns, trial=trial + 1, t0_ns=t0, period=T))
        check(states(t0) + states(t0 + round(T * 1e9 * (0.5 if ending == "abort" else 1.0)) - dt_ns), trial, t0)
        node.rt_event(typed.event_msg(ending, ns, trial=trial + 1))
        check(states(ns + 10**8), trial + (ending == "end"), None)
    assert node.rejected == {}
