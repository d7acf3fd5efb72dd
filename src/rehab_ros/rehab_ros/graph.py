"""``graph``: several graph nodes composed in one process on one executor, the way a deployment
groups them (e.g. robot side: ``--nodes robot_sim,patient_emulator``; control side:
``--nodes force_observer,aan_controller``). ROS arguments (``--ros-args --params-file ...``) apply to
every node, each reading its own section and ``/**``.
"""
from __future__ import annotations

from . import runner

NODES = ("robot_sim", "force_observer", "aan_controller", "patient_emulator")


def factory(name: str):
    if name == "robot_sim":
        from robot_sim_node.plant_node import RobotSimNode
        return RobotSimNode
    if name == "force_observer":
        from aan_controller.observer_node import ForceObserverNode
        return ForceObserverNode
    if name == "aan_controller":
        from aan_controller.controller_node import AANControllerNode
        return AANControllerNode
    if name == "patient_emulator":
        from patient_emulator.patient_node import PatientEmulatorNode
        return PatientEmulatorNode
    raise ValueError(f"unknown node {name!r}; known: {', '.join(NODES)}")


def main(args=None) -> int:
    return runner.run_composed("graph", __doc__.split("\n\n")[0], factory, ",".join(NODES), args)


if __name__ == "__main__":
    raise SystemExit(main())
