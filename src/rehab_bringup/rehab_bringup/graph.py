"""``graph``: several graph nodes composed in one process on one executor, the way a deployment
groups them (e.g. robot side: ``--nodes robot_sim,patient_emulator``; control side:
``--nodes force_observer,aan_controller``). ROS arguments (``--ros-args --params-file ...``) apply to
every node, each reading its own section and ``/**``.
"""
from __future__ import annotations

from aan_controller import controller_node, observer_node
from aan_core import params as P
from patient_emulator import patient_node
from rehab_runtime import runner
from robot_sim_node import robot_sim

#: the node registry: graph node name → its factory (:class:`rehab_runtime.base.ByMode`: called with a
#: Node's keyword arguments, it builds the class of the node's graph.mode), in the order a graph is built
REGISTRY = {P.ROBOT_SIM: robot_sim.NODE, P.OBSERVER: observer_node.NODE, P.CONTROLLER: controller_node.NODE,
            P.PATIENT: patient_node.NODE}
NODES = tuple(REGISTRY)


def factory(name: str):
    """The factory of graph node ``name`` (``factory(name)(**node_kwargs)``); ValueError naming the known ones."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown node {name!r}; known: {', '.join(NODES)}") from None


def main(args=None) -> int:
    return runner.run_composed("graph", __doc__.split("\n\n")[0], factory, ",".join(NODES), args)


if __name__ == "__main__":
    raise SystemExit(main())
