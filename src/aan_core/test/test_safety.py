"""The protective stop (aan_core.safety) on the core's own robot (RK4), against its closed form:
with gravity compensated, a constant push τ_p settles the joints at q_s + K_s⁻¹ τ_p; from any
state in a range of speeds and pushes it comes to standstill within a second; it stays within its
torque limit; and its latch keeps the first reason until it is reset."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from aan_core import scenario
from aan_core.robot_sim import RobotSim
from aan_core.robot import gravity, mass_matrix
from aan_core.safety import (ProtectiveStop, StopGains, at_standstill, bumpless_pose, follow, reach, sampled_loop,
                             for_sampled_loop, stop_torque)

pytestmark = pytest.mark.unit

SC = scenario.load("paper-3.1a", {"dt": 0.002})
GAINS = StopGains.from_values(SC.values, SC.values["limits.torque"])


def _run(q0, dq0, push, seconds: float, gains=GAINS, dt=SC.dt):
    """Stop engaged at (q0, dq0) with the patient pushing ``push`` (N·m) throughout; returns the
    states and torques of every step."""
    plant = RobotSim(SC.robot, q0, dq0, dt, 1e9)
    stop = ProtectiveStop(plant.link, gains)
    stop.engage("test", plant.q, 0)
    qs, dqs, taus = [], [], []
    for n in range(round(seconds / dt)):
        tau = stop.torque(plant.q, plant.dq, n)
        plant.step(tau, push)
        qs.append(plant.q), dqs.append(plant.dq), taus.append(tau)
    return np.array(qs), np.array(dqs), np.array(taus), stop


@pytest.mark.parametrize("dq0, push", list(itertools.product(
    [(0.0, 0.0), (3.0, -2.0), (-5.0, 5.0)],                 # rad/s at the moment of the stop
    [(0.0, 0.0), (10.0, 0.0), (-20.0, 5.0)])))              # N·m: none, paper-3.1a's, a harder one
def test_standstill_within_a_second_and_the_pose_of_the_closed_form(dq0, push):
    q0 = (0.4, 0.9)
    q, dq, tau, stop = _run(q0, dq0, push, 3.0)
    one_s = round(1.0 / SC.dt)
    assert np.abs(dq[one_s:]).max() < GAINS.standstill_velocity, np.abs(dq[one_s:]).max()
    want = np.array(q0) + np.array(push) / np.array(GAINS.stiffness)
    np.testing.assert_allclose(q[-1], want, atol=1e-4)
    assert stop.standstill_at is not None and stop.standstill_at <= one_s


def test_at_rest_without_a_push_the_pose_is_held_exactly_against_gravity():
    q, dq, _, _ = _run((1.1, -0.7), (0.0, 0.0), (0.0, 0.0), 2.0)
    assert np.abs(q - np.array([1.1, -0.7])).max() < 1e-12 and np.abs(dq).max() < 1e-12


def test_the_command_stays_within_its_torque_limit():
    tight = StopGains(GAINS.stiffness, GAINS.damping, GAINS.standstill_velocity, (15.0, 4.0))
    _, _, tau, _ = _run((0.2, 0.3), (8.0, -8.0), (10.0, 0.0), 1.0, gains=tight)
    assert np.abs(tau[:, 0]).max() <= 15.0 and np.abs(tau[:, 1]).max() <= 4.0
    assert np.abs(tau[:, 0]).max() == 15.0          # the limit was reached: the test exercised it


def test_zero_torque_is_not_a_stop_on_this_robot():
    """What the plant did before: zero torque lets gravity and the push run the finger away."""
    plant = RobotSim(SC.robot, (0.4, 0.9), (0.0, 0.0), SC.dt, 1e9)
    for _ in range(round(1.0 / SC.dt)):
        plant.step((0.0, 0.0), (10.0, 0.0))
    assert not at_standstill(GAINS, plant.dq)


def test_the_latch_keeps_its_first_reason_and_pose_until_reset():
    stop = ProtectiveStop(RobotSim(SC.robot, (0, 0), (0, 0), SC.dt, 1e9).link, GAINS)
    assert not stop.engaged and stop.figures()["protective_stop"] is False
    assert stop.engage("stale command", (0.1, 0.2), 5)
    assert not stop.engage("e-stop", (0.5, 0.5), 6)
    assert stop.reason == "stale command" and stop.pose == (0.1, 0.2) and stop.count == 1
    assert stop.reset() == "stale command" and not stop.engaged
    assert stop.engage("e-stop", (0.5, 0.5), 7) and stop.count == 2
    # the torque of the latched pose is the closed form's: G(q) + K (q_s − q) − D dq
    link = RobotSim(SC.robot, (0, 0), (0, 0), SC.dt, 1e9).link
    q, dq = (0.3, 0.6), (0.1, -0.2)
    g = gravity(link, *q)
    want = [g[j] + GAINS.stiffness[j] * (0.5 - q[j]) - GAINS.damping[j] * dq[j] for j in range(2)]
    assert stop_torque(link, GAINS, stop.pose, q, dq) == pytest.approx(want, abs=1e-12)


def test_a_hold_taking_over_from_another_holds_the_same_pose():
    """Bumpless: engaged with the torque being applied, the hold applies exactly that torque at that
    state, so a second hold taking over from a first (the plant's after the controller's) keeps the
    pose the first held against the push; a fresh latch would move the finger by τ_p / K_s."""
    push = (10.0, 0.0)
    q, dq, tau, first = _run((0.4, 0.9), (0.0, 0.0), push, 2.0)
    state_q, state_dq, applied = tuple(q[-1]), tuple(dq[-1]), tuple(tau[-1])
    second = ProtectiveStop(first.link, GAINS)
    second.engage("takes over", state_q, 0, state_dq, applied)
    assert second.torque(state_q, state_dq) == pytest.approx(applied, abs=1e-9)
    assert second.pose == pytest.approx(first.pose, abs=1e-6)
    # and the offset is bounded: a wild last command does not send the hold far away
    far = bumpless_pose(first.link, GAINS, state_q, state_dq, (1e4, -1e4))
    assert far == pytest.approx((state_q[0] + GAINS.max_offset[0], state_q[1] - GAINS.max_offset[1]))


# --- the hold in the sampled loop: engaged at speed, with a saturating actuator ----------------------

def _kinetic(link, q, dq):
    """½ q̇ᵀ M(q) q̇ (J) of the core's robot, per row of (n, 2) arrays."""
    m11, m12, m22 = mass_matrix(link, q[:, 1], np)
    return 0.5 * (m11 * dq[:, 0] ** 2 + 2.0 * m12 * dq[:, 0] * dq[:, 1] + m22 * dq[:, 1] ** 2)


def _stop_at_speed(dt, dq0, limit, fixed_pose=False, seconds=3.0):
    """From (0.3, 0.2) rad at ``dq0`` (rad/s), the hold on an actuator clipped at ``limit`` (N·m),
    computed once per step of ``dt`` and held over it; ``fixed_pose``: the pose where it engaged,
    never following (the hold before the follow rule). Returns states and the stop."""
    gains = StopGains(GAINS.stiffness, GAINS.damping, GAINS.standstill_velocity, (limit, limit))
    plant = RobotSim(SC.robot, (0.3, 0.2), dq0, dt, 1e9)
    stop = ProtectiveStop(plant.link, gains)
    stop.engage("fault at speed", plant.q, 0)
    pose, qs, dqs = stop.pose, [], []
    for n in range(round(seconds / dt)):
        tau = (stop_torque(plant.link, gains, pose, plant.q, plant.dq) if fixed_pose
               else stop.torque(plant.q, plant.dq, n))
        plant.step(tau, (0.0, 0.0))
        qs.append(plant.q), dqs.append(plant.dq)
    return np.array(qs), np.array(dqs), stop


@pytest.mark.parametrize("dt", [0.001, 0.002, 0.004])
@pytest.mark.parametrize("dq0", [(70.0, 0.0), (0.0, 70.0), (70.0, -70.0), (150.0, -150.0)])
@pytest.mark.parametrize("limit", [100.0, 2000.0])
def test_engaged_at_high_speed_the_hold_only_takes_energy_out_and_comes_to_standstill(dt, dq0, limit):
    """Kinetic energy never above its value at engagement (the integrator's own drift at these speeds,
    free motion, is below 1e-3 at 4 ms); standstill within 2.5 s, held to the end."""
    q, dq, stop = _stop_at_speed(dt, dq0, limit)
    link = stop.link
    e = _kinetic(link, q, dq)
    e0 = _kinetic(link, np.array([[0.3, 0.2]]), np.array([dq0]))[0]
    assert e.max() <= e0 * (1 + 1e-3), e.max() / e0
    rest = np.flatnonzero(np.abs(dq).max(axis=1) < GAINS.standstill_velocity)
    assert rest.size and rest[0] * dt < 2.5, "no standstill" if not rest.size else rest[0] * dt
    assert np.abs(dq[rest[0]:]).max() < GAINS.standstill_velocity
    r = reach(stop.gains)
    assert all(abs(stop.pose[j] - q[-1, j]) <= r[j] + 1e-12 for j in range(2))


def test_the_hold_on_a_pose_left_far_behind_swings_without_end_with_a_saturating_actuator():
    """Why the pose follows: from 70 rad/s at 4 ms with the actuator clipped at 100 N·m, the hold on the
    pose where it engaged never reaches standstill (the spring's pull saturates the actuator and the
    damping is lost in the clip); the following hold is at rest within 1.5 s."""
    _, dq_fixed, _ = _stop_at_speed(0.004, (70.0, 0.0), 100.0, fixed_pose=True)
    _, dq, _ = _stop_at_speed(0.004, (70.0, 0.0), 100.0)
    assert np.abs(dq_fixed[-250:]).max() > 1.0          # the last second: still swinging
    assert np.abs(dq[round(1.5 / 0.004):]).max() < GAINS.standstill_velocity


def test_follow_drags_the_pose_only_behind_a_fast_robot_moving_away():
    gains = StopGains(GAINS.stiffness, GAINS.damping, GAINS.standstill_velocity, (100.0, 40.0))
    assert reach(gains) == pytest.approx((100.0 / 1000.0, 40.0 / 200.0))
    fast = (100.0 / (2 * 50.0) + 0.1, -(40.0 / (2 * 6.0) + 0.1))     # just above L / (2 D), away from the pose
    assert follow(gains, (0.0, 0.0), (0.05, -0.1), fast) == (0.0, 0.0)                  # within reach
    assert follow(gains, (0.0, 0.0), (3.0, -3.0), fast) == pytest.approx((2.9, -2.8))   # far, fast, away
    assert follow(gains, (0.0, 0.0), (3.0, -3.0), (0.5, -4.0)) == pytest.approx((0.0, -2.8))   # joint 1 slow
    assert follow(gains, (0.0, 0.0), (3.0, -3.0), (-5.0, 5.0)) == (0.0, 0.0)            # coming back


@pytest.mark.parametrize("limit, push", [(20.0, (15.0, 4.0)), (100.0, (60.0, 30.0))])
def test_a_push_beyond_half_the_actuator_is_held_at_the_closed_forms_pose(limit, push):
    """A patient's slow push never drags the pose: one the actuator can hold (here beyond L/2) settles at
    q_s + K_s⁻¹ τ_p, at standstill, as the hold did before the pose followed fast robots."""
    gains = StopGains(GAINS.stiffness, GAINS.damping, GAINS.standstill_velocity, (limit, limit))
    q, dq, _, stop = _run((0.3, 0.2), (0.0, 0.0), push, 5.0, gains=gains)
    assert stop.pose == (0.3, 0.2)
    np.testing.assert_allclose(q[-1], np.array((0.3, 0.2)) + np.array(push) / np.array(GAINS.stiffness), atol=1e-4)
    assert np.abs(dq[-1]).max() < GAINS.standstill_velocity


def test_the_sampled_loop_bound_against_its_closed_form():
    """For D = d I, λmax(M⁻¹D) = d / λmin(M), λmin of the 2×2 M(q2) in closed form, smallest at q2 = 0
    (cos q2 = 1) for this robot; K likewise."""
    link = RobotSim(SC.robot, (0, 0), (0, 0), SC.dt, 1e9).link
    m11, m12, m22 = mass_matrix(link, 0.0)
    lmin = 0.5 * (m11 + m22 - math.sqrt((m11 - m22) ** 2 + 4 * m12 ** 2))
    gains = StopGains((300.0, 300.0), (7.0, 7.0), 0.05, (100.0, 100.0))
    d, k = sampled_loop(link, gains, 0.004)
    assert d == pytest.approx(0.004 * 7.0 / lmin, rel=1e-9) and k == pytest.approx(0.004 ** 2 * 300.0 / lmin, rel=1e-9)


def test_gains_the_sampled_loop_cannot_carry_are_lowered_to_its_bound_and_said():
    link = RobotSim(SC.robot, (0, 0), (0, 0), SC.dt, 1e9).link
    for dt in (0.001, 0.002, 0.004, 0.0064):          # the shipped gains, at every step this project runs
        assert for_sampled_loop(link, GAINS, dt) == (GAINS, None)
    gains, note = for_sampled_loop(link, GAINS, 0.01)
    d, k = sampled_loop(link, gains, 0.01)
    assert d == pytest.approx(1.0) and k < 1.0 and gains.stiffness == GAINS.stiffness
    assert note.startswith("the protective stop's hold is computed every 10 ms: lowered protective_stop.damping (50, 6)")
    assert "stiffness" not in note and "\n" not in note
    stiff, note = for_sampled_loop(link, StopGains((1e6, 1e6), (1.0, 1.0), 0.05, (100.0, 100.0)), 0.004)
    assert sampled_loop(link, stiff, 0.004)[1] == pytest.approx(1.0) and "protective_stop.stiffness" in note


def test_at_a_coarse_step_the_lowered_hold_still_stops_a_fast_robot():
    """At dt = 10 ms (the shipped damping 1.54 times what that step carries), lowered: energy only out, and
    standstill."""
    link = RobotSim(SC.robot, (0, 0), (0, 0), SC.dt, 1e9).link
    gains, _ = for_sampled_loop(link, StopGains(GAINS.stiffness, GAINS.damping, GAINS.standstill_velocity,
                                                (2000.0, 2000.0)), 0.01)
    plant = RobotSim(SC.robot, (0.3, 0.2), (0.0, 40.0), 0.01, 1e9)
    stop = ProtectiveStop(plant.link, gains)
    stop.engage("coarse", plant.q, 0)
    e0, e = _kinetic(link, np.array([plant.q]), np.array([plant.dq]))[0], []
    for n in range(300):
        plant.step(stop.torque(plant.q, plant.dq, n), (0.0, 0.0))
        e.append(_kinetic(link, np.array([plant.q]), np.array([plant.dq]))[0])
    assert max(e) <= e0 and max(map(abs, plant.dq)) < GAINS.standstill_velocity
