"""The parameter type of the one schema (:mod:`params` assembles it): name, type, unit, range, meaning,
nodes. Imports nothing from the core, so that every module declaring parameters (the robot model, each
control law in :mod:`laws`) can import it, and :mod:`params` can import them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

#: The sections of a scenario file (a ROS 2 parameter file: one per node that reads the experiment), and
#: so the names of the graph's four nodes
ROBOT_SIM, OBSERVER, CONTROLLER, PATIENT = (
    "robot_sim", "force_observer", "aan_controller", "patient_emulator")
ALL_CORE = (ROBOT_SIM, OBSERVER, CONTROLLER, PATIENT)
#: the nodes that hold the robot model
MODEL = (ROBOT_SIM, OBSERVER, CONTROLLER)


@dataclass(frozen=True)
class Param:
    """One parameter. ``kind``: ``double``, ``int``, ``bool``, ``string``, ``double_array``,
    ``string_array``. ``lo``/``hi`` bound every element; ``lo_open``/``hi_open`` make a bound strict.
    ``length`` fixes an array's length; ``choices`` restricts a string. ``structural``: the value sets a
    batch's shape or code path, so the runs of one batch (:mod:`batch`) must share it. ``between_trials``: a
    therapist sets it during a session (:data:`params.BETWEEN_TRIALS`); it takes effect at the next trial."""

    name: str
    kind: str
    default: object
    unit: str
    description: str
    nodes: tuple
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    length: int | None = None
    choices: tuple | None = None
    read_only: bool = True
    scenario: bool = True     # part of the experiment (False: runtime/deployment setting)
    structural: bool = False  # equal across the runs of one batch
    between_trials: bool = False  # a therapist's setting: changes at run time, from the next trial's start

    def __post_init__(self):
        if self.between_trials and self.read_only:
            raise ValueError(f"parameter {self.name!r}: between_trials needs read_only=False (a therapist sets it)")

    def range_text(self) -> str:
        if self.choices:
            return "one of " + ", ".join(self.choices)
        parts = []
        if self.lo is not None or self.hi is not None:
            lo = "-inf" if self.lo is None else repr(self.lo)
            hi = "inf" if self.hi is None else repr(self.hi)
            parts.append(("(" if self.lo_open or self.lo is None else "[") + f"{lo}, {hi}"
                         + (")" if self.hi_open or self.hi is None else "]"))
        if self.length:
            parts.append(f"length {self.length}")
        return ", ".join(parts) if parts else "any"

    def describe(self) -> str:
        """Description for a ROS ParameterDescriptor: meaning, unit and allowed range."""
        unit = f" [{self.unit}]" if self.unit else ""
        return f"{self.description}{unit}; allowed: {self.range_text()}"

    def validate(self, value):
        """Return the value coerced to the parameter's type, or raise ValueError naming the key."""
        def bad(msg):
            raise ValueError(f"parameter '{self.name}': {msg} (allowed: {self.range_text()}"
                             f"{', unit ' + self.unit if self.unit else ''})")

        def r(x):           # a value as an error quotes it: one short line, whatever was given
            text = repr(x)
            return text if len(text) <= 80 else text[:77] + "..."

        def num(x):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                bad(f"expected a number, got {r(x)}")
            given, x = x, float(x)
            if not math.isfinite(x):
                bad(f"must be finite, got {r(given)}")
            if self.lo is not None and (x < self.lo or (self.lo_open and x == self.lo)):
                bad(f"{r(given)} is out of range")
            if self.hi is not None and (x > self.hi or (self.hi_open and x == self.hi)):
                bad(f"{r(given)} is out of range")
            return x

        if self.kind == "double":
            return num(value)
        if self.kind == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                bad(f"expected an integer, got {r(value)}")
            num(value)
            return int(value)
        if self.kind == "bool":
            if not isinstance(value, bool):
                bad(f"expected true or false, got {r(value)}")
            return value
        if self.kind == "string":
            if not isinstance(value, str):
                bad(f"expected a string, got {r(value)}")
            if self.choices and value not in self.choices:
                bad(f"{r(value)} is not allowed")
            return value
        if self.kind in ("double_array", "string_array"):
            if not isinstance(value, (list, tuple)):
                bad(f"expected a list, got {r(value)}")
            if self.length is not None and len(value) != self.length:
                bad(f"expected {self.length} values, got {len(value)}")
            if self.kind == "double_array":
                return tuple(num(v) for v in value)
            if not all(isinstance(v, str) and v for v in value):
                bad(f"expected non-empty strings, got {r(value)}")
            if len(set(value)) != len(value):
                bad(f"names must be unique, got {r(value)}")
            return tuple(value)
        raise AssertionError(self.kind)


def param(name, kind, default, unit, description, nodes, **kw):
    """A :class:`Param` (``nodes``: any iterable of node names)."""
    return Param(name, kind, default, unit, description, tuple(nodes), **kw)


class Schema:
    """An ordered, named set of :class:`Param` (each name once), and the names it no longer has.

    The core's is :data:`params.CORE`, the experiment's parameters; a caller that runs the experiment
    somewhere (the ROS graph: ``rehab_runtime.settings``) extends it with its own settings
    (:meth:`extended`) and passes that to the scenario loader, so that the core never names them.
    ``renamed``: ``{old name: new name}``, refused naming the new one (a setting must not be ignored
    silently, the node then running a default); ``listing``: where a user finds the names, said with an
    unknown one; ``ref``: ``(module, name)`` where it is defined, so that a pickled Scenario carries the
    reference, not the schema (a batch ships thousands to its workers)."""

    def __init__(self, params, renamed: dict | None = None, listing: str = "", ref: tuple | None = None):
        self.params = tuple(params)
        self.listing = listing
        self.ref = ref
        self.by_name = {p.name: p for p in self.params}
        self.renamed = dict(renamed or {})
        if len(self.by_name) != len(self.params):  # a law declaring a core name, or two laws one name
            twice = sorted({p.name for p in self.params if sum(q.name == p.name for q in self.params) > 1})
            raise ValueError(f"parameter(s) declared twice in the schema: {', '.join(twice)} (a law's parameters are "
                             f"its own: name them <law>.<parameter>)")

    def extended(self, params, renamed: dict | None = None, listing: str = "", ref: tuple | None = None) -> "Schema":
        """This schema and ``params`` after it (names must differ)."""
        return Schema(self.params + tuple(params), {**self.renamed, **(renamed or {})}, listing or self.listing, ref)

    def __reduce__(self):
        if self.ref is None:
            return Schema, (self.params, self.renamed, self.listing)
        return _schema_at, self.ref

    def defaults(self) -> dict:
        return {p.name: p.default for p in self.params}

    def for_node(self, node: str) -> tuple:
        """The parameters node ``node`` declares."""
        return tuple(p for p in self.params if node in p.nodes)

    def not_in_schema(self, name: str) -> str:
        """Why ``name`` is no parameter here, in words: renamed (naming the new name) or unknown."""
        new = self.renamed.get(name)
        if new:
            return f"parameter {name!r} is now {new!r}"
        return f"unknown parameter {name!r}" + (f" ({self.listing})" if self.listing else "")


def _schema_at(module: str, name: str) -> Schema:
    """The schema ``name`` of ``module`` (:attr:`Schema.ref`: how a pickled one comes back)."""
    import importlib
    return getattr(importlib.import_module(module), name)
