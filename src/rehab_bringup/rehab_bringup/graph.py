"""``graph``: several graph nodes composed in one process on one executor, the way a deployment
groups them (e.g. robot side: ``--nodes robot_sim,patient_emulator``; control side:
``--nodes force_observer,aan_controller``). ROS arguments (``--ros-args --params-file ...``) apply to
every node, each reading its own section and ``/**``.
"""
from __future__ import annotations

from aan_controller.controller_node import AANControllerNode
from aan_controller.observer_node import ForceObserverNode
from aan_core import params as P
from patient_emulator.patient_node import PatientEmulatorNode
from rehab_runtime import runner
from robot_sim_node.plant_node import RobotSimNode

#: the node registry: graph node name → its class, in the order a graph is built
REGISTRY = {P.PLANT: RobotSimNode, P.OBSERVER: ForceObserverNode, P.CONTROLLER: AANControllerNode,
            P.PATIENT: PatientEmulatorNode}
NODES = tuple(REGISTRY)


def factory(name: str):
    """The class of graph node ``name``; ValueError naming the known ones."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown node {name!r}; known: {', '.join(NODES)}") from None


def main(args=None) -> int:
    return runner.run_composed("graph", __doc__.split("\n\n")[0], factory, ",".join(NODES), args)


if __name__ == "__main__":
    raise SystemExit(main())
