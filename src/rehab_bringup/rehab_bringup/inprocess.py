"""The graph's nodes in one process, on one executor and a caller's Context.

For integration tests, the benchmark and notebooks: the same node classes the executables run (those
of the scenario's ``graph.mode``), configured from a :class:`aan_core.scenario.Scenario` through
``parameter_overrides`` (what a parameter file would give them), spun until the session ends.
"""
from __future__ import annotations

import rclpy
from rclpy.parameter import Parameter

from aan_core import params as P
from aan_core.scenario import Scenario
from rehab_runtime import rosparams, runner
from rehab_runtime.teardown import teardown

from . import graph


def parameter_overrides(sc: Scenario, node: str, extra: dict | None = None) -> list[Parameter]:
    """The scenario's values (plus runtime ``extra`` ones, e.g. ``{"graph.mode": "realtime"}``) that
    node ``node`` declares, as ``Parameter`` overrides."""
    values = dict(sc.values) | dict(extra or {})
    declared = {p.name for p in rosparams.node_specs(node)}
    return [Parameter(k, value=list(v) if isinstance(v, tuple) else v)
            for k, v in values.items() if k in declared]


def build_graph(sc: Scenario, *, context, extra: dict | None = None, nodes=graph.NODES,
                namespace: str = "") -> dict:
    """Create the named graph nodes (default: all four) on ``context``, each of the class of the
    scenario's ``graph.mode`` (``extra``'s if given: :data:`graph.REGISTRY`'s factories); returns ``{name: node}``."""
    extra = {"graph.state_subscribers": sum(1 for n in nodes if n != P.ROBOT_SIM)} | dict(extra or {})
    out = {}
    try:
        for name in nodes:
            out[name] = graph.factory(name)(context=context, namespace=namespace,
                                            parameter_overrides=parameter_overrides(sc, name, extra))
    except Exception:
        for n in out.values():
            n.destroy_node()
        raise
    return out


def summary(sc: Scenario, nodes: dict, mode: str) -> dict:
    """The ``./rehab offline --json`` summary from the controller node's per-trial summaries."""
    ctl, plant = nodes[P.CONTROLLER], nodes[P.ROBOT_SIM]
    return {"scenario": sc.name, "mode": mode, "dt": sc.dt, "trial_period": sc.trial_period,
            "changed_from_preset": sc.changed_from_preset(),
            "saturated_steps": plant.saturated_steps, "trials": list(ctl.summaries)}


def run_graph(sc: Scenario, *, context=None, extra: dict | None = None, timeout: float = 120.0) -> dict:
    """Run all four nodes in this process until the session ends; returns the JSON summary.

    Owns a Context unless one is given. Raises ``RuntimeError`` naming the failing node's reason,
    ``TimeoutError`` past ``timeout`` seconds (steady clock).
    """
    own = context is None
    if own:
        context = rclpy.Context()
        rclpy.init(context=context)
    nodes: dict = {}
    ex = None
    try:
        nodes = build_graph(sc, context=context, extra=extra)
        ex = runner.make_executor(context)
        for n in nodes.values():
            ex.add_node(n)
        code = runner.spin_until_done(ex, list(nodes.values()), context, deadline_s=timeout)
        if code != 0:
            errors = "; ".join(f"{k}: {n.error}" for k, n in nodes.items() if n.error)
            raise RuntimeError(f"graph failed: {errors}")
        return summary(sc, nodes, nodes[P.ROBOT_SIM].mode)
    finally:
        teardown(ex, list(nodes.values()))
        if own:
            context.try_shutdown()
