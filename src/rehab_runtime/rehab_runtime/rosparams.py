"""Declare a node's parameters from the core's schema (aan_core.params) and rebuild its Scenario.

Every parameter gets a ``ParameterDescriptor`` (description with unit and allowed range, numeric
range, read-only where structural). Values are checked by the same ``Param.validate`` as scenario
files, at declaration (parameter-file overrides) and at every later set: an out-of-range value is
refused with the reason.
"""
from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from aan_core import params as P
from aan_core import scenario

_TYPES = {
    "double": ParameterType.PARAMETER_DOUBLE,
    "int": ParameterType.PARAMETER_INTEGER,
    "bool": ParameterType.PARAMETER_BOOL,
    "string": ParameterType.PARAMETER_STRING,
    "double_array": ParameterType.PARAMETER_DOUBLE_ARRAY,
    "string_array": ParameterType.PARAMETER_STRING_ARRAY,
}


def descriptor(p: P.Param) -> ParameterDescriptor:
    d = ParameterDescriptor(name=p.name, type=_TYPES[p.kind], description=p.describe(), read_only=p.read_only)
    if p.kind == "double" and p.lo is not None and p.hi is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(p.lo), to_value=float(p.hi), step=0.0)]
    elif p.kind == "int" and p.lo is not None and p.hi is not None:
        d.integer_range = [IntegerRange(from_value=int(p.lo), to_value=int(p.hi), step=0)]
    if p.choices:
        d.additional_constraints = "one of: " + ", ".join(p.choices)
    return d


def to_ros(value):
    """A schema value as rclpy takes it (tuples become lists)."""
    return list(value) if isinstance(value, tuple) else value


def node_specs(name: str) -> list[P.Param]:
    """The schema's parameters that graph node ``name`` reads."""
    return list(P.for_node(name))


def declare(node: Node, specs) -> dict:
    """Declare every parameter of ``specs`` (:class:`aan_core.params.Param`) on ``node`` with its
    descriptor, and check every later set of them with the same rule; returns ``{name: value}``.

    Raises ``rclpy.exceptions.InvalidParameterValueException`` or ``ValueError`` naming the key and
    the allowed range when a parameter file gives a bad value.
    """
    specs = list(specs)
    by_name = {spec.name: spec for spec in specs}

    def check(params: list[Parameter]) -> SetParametersResult:
        for prm in params:
            spec = by_name.get(prm.name)
            if spec is None:
                continue
            try:
                spec.validate(list(prm.value) if isinstance(prm.value, (list, tuple)) else prm.value)
            except ValueError as e:
                return SetParametersResult(successful=False, reason=str(e))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(check)
    for spec in specs:
        node.declare_parameter(spec.name, to_ros(spec.default), descriptor(spec))
    return {spec.name: node.get_parameter(spec.name).value for spec in specs}


def scenario_of(node: Node, values: dict) -> scenario.Scenario:
    """The Scenario this node runs: its declared values over the schema defaults (validated)."""
    given = {k: (tuple(v) if isinstance(v, (list, tuple)) else v) for k, v in values.items()
             if P.BY_NAME[k].scenario}
    return scenario.build(node.get_name(), given)
