"""robot_sim_node: the plant. Integrates the two-link robot with the core's RK4, resets the robot at
trial starts and publishes its state, one class per ``graph.mode``:
:class:`lockstep_robot_sim.LockstepRobotSim` (owns simulated time, publishes /clock and the trial
events, steps when a tick's inputs are in) and :class:`realtime_robot_sim.RealtimeRobotSim` (a robot
with a driver, stepping at 1/dt on the steady clock). ``main()`` builds the one its parameters name.
"""
from __future__ import annotations

from aan_core import params as P
from rehab_runtime import runner
from rehab_runtime.base import ByMode

from .lockstep_robot_sim import LockstepRobotSim
from .realtime_robot_sim import RealtimeRobotSim

#: the plant node's factory: the class of its graph.mode
NODE = ByMode(P.ROBOT_SIM, LockstepRobotSim, RealtimeRobotSim)


def main(args=None):
    return runner.run([NODE], args)


if __name__ == "__main__":
    raise SystemExit(main())
