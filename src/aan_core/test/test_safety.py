"""The protective stop (aan_core.safety) on the core's own robot (RK4), against its closed form:
with gravity compensated, a constant push τ_p settles the joints at q_s + K_s⁻¹ τ_p; from any
state in a range of speeds and pushes it comes to standstill within a second; it stays within its
torque limit; and its latch keeps the first reason until it is reset."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from aan_core import scenario
from aan_core.plant import Plant
from aan_core.robot import gravity
from aan_core.safety import ProtectiveStop, StopGains, at_standstill, bumpless_pose, stop_torque

pytestmark = pytest.mark.unit

SC = scenario.load("paper-3.1a", {"dt": 0.002})
GAINS = StopGains.from_values(SC.values, SC.values["limits.torque"])


def _run(q0, dq0, push, seconds: float, gains=GAINS, dt=SC.dt):
    """Stop engaged at (q0, dq0) with the patient pushing ``push`` (N·m) throughout; returns the
    states and torques of every step."""
    plant = Plant(SC.robot, q0, dq0, dt, 1e9)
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
    plant = Plant(SC.robot, (0.4, 0.9), (0.0, 0.0), SC.dt, 1e9)
    for _ in range(round(1.0 / SC.dt)):
        plant.step((0.0, 0.0), (10.0, 0.0))
    assert not at_standstill(GAINS, plant.dq)


def test_the_latch_keeps_its_first_reason_and_pose_until_reset():
    stop = ProtectiveStop(Plant(SC.robot, (0, 0), (0, 0), SC.dt, 1e9).link, GAINS)
    assert not stop.engaged and stop.figures()["protective_stop"] is False
    assert stop.engage("stale command", (0.1, 0.2), 5)
    assert not stop.engage("e-stop", (0.5, 0.5), 6)
    assert stop.reason == "stale command" and stop.pose == (0.1, 0.2) and stop.count == 1
    assert stop.reset() == "stale command" and not stop.engaged
    assert stop.engage("e-stop", (0.5, 0.5), 7) and stop.count == 2
    # the torque of the latched pose is the closed form's: G(q) + K (q_s − q) − D dq
    link = Plant(SC.robot, (0, 0), (0, 0), SC.dt, 1e9).link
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
