"""``./rehab perf stop``: the protective stop engaged at speed, on the core's robot (RK4, the hold computed
once per step and held over it, as the plant applies it). For each step dt, speed at engagement and
actuator limit: the peak joint speed after engagement, the peak kinetic energy against the one at
engagement (above 1: the hold put energy in), and the time to standstill (|q̇| below
``protective_stop.standstill_velocity`` on both joints, for good); beside each, the same hold on the pose
where it engaged (the hold before the pose followed the robot: ``aan_core.safety.follow``).

    ./rehab perf stop [--seconds S] [--json OUT]
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from aan_core import scenario
from aan_core.robot_sim import RobotSim
from aan_core.robot import mass_matrix
from aan_core.safety import ProtectiveStop, StopGains, sampled_loop, stop_torque

START = (0.3, 0.2)                                   # rad: the pose the stop engages at
SPEEDS = ((70.0, 0.0), (0.0, 70.0), (150.0, -150.0))  # rad/s at engagement
STEPS = (0.001, 0.002, 0.004)                       # s
LIMITS = (100.0, 2000.0)                            # N·m: a saturating actuator, and the scenario's


def kinetic(link, q, dq) -> float:
    m11, m12, m22 = mass_matrix(link, q[1])
    return 0.5 * (m11 * dq[0] ** 2 + 2.0 * m12 * dq[0] * dq[1] + m22 * dq[1] ** 2)


def engaged_at_speed(robot, gains: StopGains, dt: float, dq0, seconds: float, follow: bool = True) -> dict:
    """The stop engaged at ``START`` with ``dq0`` (rad/s); the figures of the run."""
    plant = RobotSim(robot, START, dq0, dt, 1e9)
    stop = ProtectiveStop(plant.link, gains)
    stop.engage("perf stop", plant.q, 0)
    pose, e0 = stop.pose, kinetic(plant.link, plant.q, plant.dq)
    peak = e_peak = 0.0
    rest = None
    for n in range(round(seconds / dt)):
        tau = stop.torque(plant.q, plant.dq, n) if follow else stop_torque(plant.link, gains, pose, plant.q, plant.dq)
        plant.step(tau, (0.0, 0.0))
        speed = max(abs(plant.dq[0]), abs(plant.dq[1]))
        if not np.isfinite(speed):
            return {"peak_speed": None, "peak_energy_ratio": None, "standstill_s": None, "diverged": True}
        peak, e_peak = max(peak, speed), max(e_peak, kinetic(plant.link, plant.q, plant.dq))
        if speed < gains.standstill_velocity:
            rest = (n + 1) * dt if rest is None else rest
        else:
            rest = None
    return {"peak_speed": peak, "peak_energy_ratio": e_peak / e0, "standstill_s": rest, "diverged": False}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="./rehab perf stop", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=4.0, help="simulated seconds after engagement (default 4)")
    ap.add_argument("--json", metavar="OUT", help="also write the figures to this file")
    a = ap.parse_args(argv)
    sc = scenario.load("paper-3.1a")
    rows = []
    fmt = lambda x, f: "-" if x is None else format(x, f)  # noqa: E731
    print(f"{'dt ms':>5} {'L N·m':>6} {'dq0 rad/s':>14} | {'peak |dq|':>9} {'E/E0':>6} {'rest s':>6} "
          f"| pose left behind: {'peak':>6} {'E/E0':>6} {'rest s':>6}")
    for dt in STEPS:
        for limit in LIMITS:
            gains = StopGains.from_values(sc.values, limit)
            for dq0 in SPEEDS:
                new = engaged_at_speed(sc.robot, gains, dt, dq0, a.seconds)
                old = engaged_at_speed(sc.robot, gains, dt, dq0, a.seconds, follow=False)
                rows.append({"dt": dt, "torque_limit": limit, "dq0": dq0, "follow": new, "pose_left_behind": old})
                print(f"{dt * 1e3:5g} {limit:6g} {str(dq0):>14} | {fmt(new['peak_speed'], '9.1f')} "
                      f"{fmt(new['peak_energy_ratio'], '6.3f')} {fmt(new['standstill_s'], '6.3f')} "
                      f"| {'':18} {fmt(old['peak_speed'], '6.1f')} {fmt(old['peak_energy_ratio'], '6.3f')} "
                      f"{fmt(old['standstill_s'], '6.3f')}")
    bounds = {f"{dt * 1e3:g} ms": sampled_loop(RobotSim(sc.robot, START, (0, 0), dt, 1e9).link,
                                               StopGains.from_values(sc.values, 2000.0), dt) for dt in STEPS}
    print("sampled-loop figures of the shipped gains (dt·λmax(M⁻¹D), dt²·λmax(M⁻¹K); each at most 1): "
          + ", ".join(f"{k}: {d:.3f}, {s:.4f}" for k, (d, s) in bounds.items()))
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"runs": rows, "sampled_loop": bounds, "seconds": a.seconds}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
