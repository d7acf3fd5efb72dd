"""Declare a node's parameters from the graph's schema (:data:`settings.SCHEMA`: the experiment's and the
graph's own settings) and rebuild its Scenario.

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

from . import rclpy_compat, settings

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
    return list(settings.SCHEMA.for_node(name))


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
    return values(node, specs)


def values(node: Node, specs) -> dict:
    """``{name: value}`` of ``specs``' parameters on ``node`` now (those set since :func:`declare` too)."""
    return {spec.name: node.get_parameter(spec.name).value for spec in specs}


#: parameters rclpy itself reads from a node's overrides (``qos_overrides.*`` too)
ROS_OWN = ("use_sim_time", "start_type_description_service", "start_parameter_event_publisher")


def unknown_parameters(node: Node, also=()) -> list[str]:
    """The parameters given to ``node`` (``-p``, ``--params-file``, overrides) that neither the schema
    nor ``also`` (the node's own :class:`aan_core.params.Param`) knows. Known parameters of other
    nodes (a shared ``/**`` section) are not among them."""
    own = {p.name for p in also}
    return sorted(n for n in rclpy_compat.parameter_overrides(node)          # rclpy's merged overrides
                  if n not in settings.BY_NAME and n not in own and n not in ROS_OWN and not n.startswith("qos_overrides."))


def refuse_unknown(node: Node, also=()) -> None:
    """ValueError naming every :func:`unknown_parameters` of ``node``: a misspelled name would
    otherwise be ignored, and the node would run the default."""
    unknown = unknown_parameters(node, also)
    renamed, rest = [n for n in unknown if n in settings.RENAMED], [n for n in unknown if n not in settings.RENAMED]
    said = [settings.SCHEMA.not_in_schema(n) for n in renamed]
    if rest:
        said.append(f"unknown parameter{'s' if len(rest) > 1 else ''} {', '.join(map(repr, rest))}")
    if said:
        raise ValueError(f"{'; '.join(said)} for {node.get_name()} (" + ("a misspelling? " if rest else "")
                         + "`python -m rehab_runtime.settings` lists them all)")


def scenario_of(node: Node, values: dict) -> scenario.Scenario:
    """The Scenario this node runs: its declared values over the schema defaults (validated)."""
    given = {k: (tuple(v) if isinstance(v, (list, tuple)) else v) for k, v in values.items()
             if settings.BY_NAME[k].scenario}
    if "metrics.sample_period" not in given and "dt" in given:
        # a node that does not read it must not be refused on its default (0.05 s is no multiple of
        # dt = 0.004 s): dt itself passes the cross-checks whatever the scenario's
        given["metrics.sample_period"] = given["dt"]
    return scenario.build(node.get_name(), given)


def params_files(argv) -> list[str]:
    """The ``--params-file`` paths among the ROS arguments of ``argv`` (after ``--ros-args``)."""
    out, ros = [], False
    it = iter(argv or ())
    for a in it:
        if a == "--ros-args":
            ros = True
        elif a == "--":
            ros = False
        elif ros and a == "--params-file":
            out.append(next(it, ""))
    return out


def refuse_sections_for_no_node(argv, nodes) -> None:
    """ValueError naming a section of a ``--params-file`` meant for one of ``nodes`` (this process's:
    its last name is one of theirs) that reaches none of them, as rcl matches sections: e.g.
    ``aan_controller:`` for a node run as ``/finger2/aan_controller`` (under ``-r __ns:=``) reaches only
    ``/aan_controller``, and the node would run the defaults without a word. Sections for the nodes
    of other processes are theirs to check."""
    names = [n.get_fully_qualified_name() for n in nodes]
    base = {n.get_name() for n in nodes}
    for path in params_files(argv):
        try:
            sections = scenario.sections_of(path)
        except (OSError, scenario.ScenarioError):
            continue                    # rcl read it; a file of its own that is not ours to judge
        for sec in scenario.sections_reaching_no_node(sections, names):
            node = sec.rstrip("/").split("/")[-1]
            if node in base:
                raise ValueError(f"parameter file {path}: section {sec!r} reaches no node here ({', '.join(names)}): "
                                 f"its parameters would not be applied; name the node as it runs, or any "
                                 f"namespace with '/**/{node}'")
