"""Scenarios: one ROS 2 parameter file (``<node>: ros__parameters: ...``, shared values under ``/**``)
that configures both the node graph and the offline runner.

:func:`load` validates every key against :mod:`params` before anything runs and returns a frozen
:class:`Scenario`. A preset name (``paper-3.1a``) or a path is accepted.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from . import params as P
from . import safe_yaml
from .laws import LAWS, law_class
from .observer import ObserverParams, kalman_gain, matrix2
from .ops import ARRAY, SCALAR
from .patient import CLOSED_LOOP, PatientParams, peak_torque
from .robot import TwoLinkParams
from .schema import Schema
from .ticks import TickGrid
from .virtual_patient import minimum_jerk

PRESETS = ("paper-3.1a", "paper-3.1b", "paper-3.2", "paper-3.3", "paper-3.4-aan", "paper-3.4-minimal")
#: shipped scenarios that are no experiment of the paper: the AAN benchmark's task (:mod:`benchmark`)
TASKS = ("benchmark-reach",)


class ScenarioError(ValueError):
    """A scenario file or value that cannot run; the message names the key and the allowed range."""


def preset_path(name: str) -> Path:
    """Path of a shipped preset YAML."""
    path = resources.files("aan_core") / "scenarios" / f"{name}.yaml"
    if not path.is_file():
        raise ScenarioError(f"no preset named {name!r}; presets: {', '.join(PRESETS + TASKS)}")
    return Path(str(path))


def resolve(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.is_file():
            raise ScenarioError(f"scenario file {str(p)!r} does not exist")
        return p
    return preset_path(str(name_or_path))


#: the largest scenario text read (bytes): a scenario is a few KB; this refuses a runaway file at once,
#: before parsing (PyYAML parses a long list slowly)
MAX_TEXT_BYTES = 1 << 20


def load_yaml(text: str, source: str):
    """Parse YAML text of a scenario (a parameter file or one ``--set`` value), bounded
    (:func:`safe_yaml.load`: at most :data:`MAX_TEXT_BYTES`, no alias bomb, no duplicate keys);
    :class:`ScenarioError` naming ``source`` otherwise."""
    if len(text) > MAX_TEXT_BYTES:
        raise ScenarioError(f"{source}: {len(text)} bytes is more than a scenario holds "
                            f"(at most {MAX_TEXT_BYTES} bytes)")
    try:
        return safe_yaml.load(text, source, max_bytes=MAX_TEXT_BYTES)
    except safe_yaml.YamlError as e:
        raise ScenarioError(str(e)) from None


def _flat_items(tree: dict, prefix: str = ""):
    """``(ROS name, value)`` of a nested tree, every leaf (``robot: {m1: 1}`` and ``robot.m1: 1`` both
    give ``robot.m1``)."""
    for k, v in tree.items():
        if isinstance(v, dict):
            yield from _flat_items(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def section_pattern(section: str) -> re.Pattern:
    """The fully qualified node names a parameter file's section key reaches, as rcl matches them: a
    key without a leading '/' is under the root namespace; ``*`` is one name token, ``**`` any number
    of them (none included): ``/**`` reaches every node, ``/**/aan_controller`` an aan_controller in
    any namespace, ``aan_controller`` only ``/aan_controller``."""
    out = []
    for token in str(section).strip("/").split("/"):
        out.append("(?:/[^/]+)*" if token == "**" else "/[^/]+" if token == "*" else "/" + re.escape(token))
    return re.compile("^" + "".join(out) + "$")


def sections_reaching_no_node(sections, nodes) -> list[str]:
    """The section keys of ``sections`` that reach none of ``nodes`` (fully qualified names)."""
    return [s for s in sections if not any(section_pattern(s).match(n) for n in nodes)]


def sections_of(path: str | Path) -> list[str]:
    """The section keys (node names or patterns) of a parameter file."""
    doc = load_yaml(Path(path).read_text(), str(path))
    return [str(k) for k in doc] if isinstance(doc, dict) else []


def parse_param_file(text: str, source: str = "<scenario>", schema: Schema = P.CORE) -> dict:
    """Flat ``{name: value}`` from a ROS 2 parameter file; refuses keys ``schema`` does not know, misplaced
    ones and a parameter given twice in one section."""
    doc = load_yaml(text, source)
    if not isinstance(doc, dict):
        raise ScenarioError(f"{source}: expected '<node_name>: {{ros__parameters: ...}}' sections")
    values: dict = {}
    where: dict = {}
    # /** first so that node sections override shared values, as ROS does.
    for section in sorted(doc, key=lambda s: 0 if str(s).strip("/") == "**" else 1):
        body = doc[section]
        node = str(section).rstrip("/").split("/")[-1]
        if not isinstance(body, dict) or set(body) != {"ros__parameters"}:
            raise ScenarioError(f"{source}: section {section!r} must hold exactly 'ros__parameters'")
        flat = {}
        for key, value in _flat_items(body["ros__parameters"] or {}):
            if key in flat:
                raise ScenarioError(f"{source}: parameter {key!r} is given twice in section {section!r}")
            flat[key] = value
        for key, value in flat.items():
            spec = schema.by_name.get(key)
            if spec is None:
                raise ScenarioError(f"{source}: {schema.not_in_schema(key)} in section {section!r}")
            if node != "**" and node not in spec.nodes:
                raise ScenarioError(
                    f"{source}: parameter {key!r} is read by {', '.join(spec.nodes)}, not {node!r}; "
                    f"put it under one of those sections or '/**'")
            values[key] = value
            where[key] = section
    return values


@dataclass(frozen=True)
class ControllerParams:
    """Controller settings; see :mod:`params` (the defaults' source) for units and meaning of each field.
    ``law_params``: the law's own (:meth:`laws.Law.params_from`, e.g. γ of the paper's law)."""

    law: str = P.default("controller.law")
    w_source: str = P.default("interaction_factor.source")
    w_initial: float = P.default("interaction_factor.initial")
    torque_reference: float = P.default("interaction_factor.torque_reference")
    torque_signal: str = P.default("interaction_factor.torque_signal")
    motion_reference: float = P.default("interaction_factor.motion_reference")
    motion_signal: str = P.default("interaction_factor.motion_signal")
    w_joint: int = P.default("interaction_factor.joint")
    w_min: float = P.default("interaction_factor.min")
    w_max: float = P.default("interaction_factor.max")
    stiffness_limit: float = P.default("limits.stiffness")
    velocity_limit: float = P.default("limits.velocity")
    fault_damping: float = P.default("limits.fault_damping")
    command_limit: tuple = P.default("limits.command_torque")
    feedforward: str = P.default("controller.feedforward")
    law_params: object = field(default_factory=lambda: law_class(P.default("controller.law")).params_from(P.defaults()))


@dataclass(frozen=True)
class Reference:
    """Desired trajectory: ``q_d(t') = q + amplitude sin(2π f t')`` (``kind='sine'``), ``q``
    (``constant``), or the minimum-jerk movement from ``start`` to ``q`` over ``duration`` s, held at ``q``
    after (``minimum_jerk``, :func:`virtual_patient.minimum_jerk`); t' = phase time."""

    kind: str = P.default("reference.kind")
    q: tuple = P.default("reference.q")
    amplitude: tuple = P.default("reference.amplitude")
    frequency: float = P.default("reference.frequency")
    start: tuple = P.default("reference.start")
    duration: float = P.default("reference.duration")

    def at(self, t: float):
        """``(q_d, q̇_d, q̈_d)`` at phase time ``t`` (s); 2-tuples in rad, rad/s, rad/s²."""
        if self.kind == "constant":
            return self.q, (0.0, 0.0), (0.0, 0.0)
        if self.kind == "minimum_jerk":
            arrays = any(isinstance(x, np.ndarray) for x in (*self.start, *self.q, self.duration))
            ops = ARRAY if arrays else SCALAR
            j1 = minimum_jerk(self.start[0], self.q[0], self.duration, t, ops)
            j2 = minimum_jerk(self.start[1], self.q[1], self.duration, t, ops)
            return (j1[0], j2[0]), (j1[1], j2[1]), (j1[2], j2[2])
        w = 2.0 * math.pi * self.frequency
        s, c = math.sin(w * t), math.cos(w * t)
        a1, a2 = self.amplitude
        return ((self.q[0] + a1 * s, self.q[1] + a2 * s), (a1 * w * c, a2 * w * c),
                (-a1 * w * w * s, -a2 * w * w * s))


@dataclass(frozen=True)
class Scenario:
    """A validated experiment. ``values`` holds every parameter of ``schema`` by its ROS name (the core's:
    the experiment's; a deployment's extended one: its settings too)."""

    name: str
    values: dict = field(repr=False)
    schema: Schema = field(default=P.CORE, repr=False, compare=False)

    def __getitem__(self, key):
        return self.values[key]

    @property
    def dt(self) -> float:
        return self.values["dt"]

    @property
    def trial_period(self) -> float:
        return self.values["trial_period"]

    @property
    def trials(self) -> int:
        return self.values["trials"]

    @property
    def steps_per_trial(self) -> int:
        """N: a trial has N + 1 ticks, at phase times 0, dt, ..., T (the last one is the trial's end)."""
        return int(round(self.trial_period / self.dt))

    @property
    def ticks(self) -> TickGrid:
        """The session's tick grid: stamp ↔ tick ↔ (trial, phase) (:mod:`ticks`)."""
        return TickGrid(self.dt, self.steps_per_trial, self.trials)

    @property
    def total_ticks(self) -> int:
        """Ticks of the whole experiment: ``trials * (N + 1)`` (stamps ``0 .. total_ticks - 1`` × dt)."""
        return self.ticks.total

    @property
    def sample_stride(self) -> int:
        return int(round(self.values["metrics.sample_period"] / self.dt))

    @property
    def robot(self) -> TwoLinkParams:
        v = self.values
        return TwoLinkParams(**{n: v[f"robot.{n}"] for n in ("m1", "m2", "l1", "l2", "lc1", "lc2", "J1", "J2", "g")})

    @property
    def reference(self) -> Reference:
        v = self.values
        return Reference(v["reference.kind"], v["reference.q"], v["reference.amplitude"], v["reference.frequency"],
                         v["reference.start"], v["reference.duration"])

    @property
    def controller(self) -> ControllerParams:
        v = self.values
        return ControllerParams(
            law=v["controller.law"], w_source=v["interaction_factor.source"], w_initial=v["interaction_factor.initial"],
            torque_reference=v["interaction_factor.torque_reference"],
            torque_signal=v["interaction_factor.torque_signal"],
            motion_reference=v["interaction_factor.motion_reference"],
            motion_signal=v["interaction_factor.motion_signal"], w_joint=v["interaction_factor.joint"],
            w_min=v["interaction_factor.min"], w_max=v["interaction_factor.max"],
            stiffness_limit=v["limits.stiffness"], velocity_limit=v["limits.velocity"],
            fault_damping=v["limits.fault_damping"], command_limit=v["limits.command_torque"],
            feedforward=v["controller.feedforward"], law_params=law_class(v["controller.law"]).params_from(v))

    @property
    def observer(self) -> ObserverParams:
        v = self.values
        return ObserverParams(A=matrix2(v["observer.A"]), Q_tau=matrix2(v["observer.Q_tau"]),
                              R_e=matrix2(v["observer.R_e"]))

    @property
    def patient(self) -> PatientParams:
        v = self.values
        return PatientParams(
            profile=v["patient.profile"], torque=v["patient.torque"], triangle_slope=v["patient.triangle.slope"],
            triangle_offset=v["patient.triangle.offset"], triangle_direction=v["patient.triangle.direction"],
            triangle_growth=v["patient.triangle.growth"], handle_force=v["patient.handle_force"],
            replay_file=v["patient.replay.file"], replay_topic=v["patient.replay.topic"],
            **{f: v[name] for f, name in CLOSED_LOOP.items()})

    @property
    def initial_state(self):
        return self.values["initial.q"], self.values["initial.dq"]

    def replace(self, **changes) -> "Scenario":
        """A copy with some parameters changed (ROS names, dots as ``__``: ``controller__gamma=0.1``)."""
        vals = dict(self.values)
        for k, v in changes.items():
            vals[k.replace("__", ".")] = v
        return build(self.name, vals, self.schema)

    def changed_from_preset(self) -> list[str] | None:
        """The experiment's parameters (not a deployment's settings) whose values differ from the
        preset of this name, or None if the name is no preset: the paper's numbers are the preset's."""
        if self.name not in PRESETS:
            return None
        preset = _preset(self.name)
        return [p.name for p in P.PARAMS if p.scenario and self.values[p.name] != preset.values[p.name]]

    def to_param_file(self) -> dict:
        """The scenario as a parameter-file tree (everything under ``/**``), for the nodes."""
        return {"/**": {"ros__parameters": {k: (list(v) if isinstance(v, tuple) else v)
                                            for k, v in self.values.items()}}}


def _multiple(a: float, b: float) -> bool:
    n = round(a / b)
    return n >= 1 and abs(n * b - a) <= 1e-9 * max(1.0, abs(a))


def build(name: str, given: dict, schema: Schema = P.CORE) -> Scenario:
    """Validate ``given`` (ROS name → value of a ``schema`` parameter, missing ones take defaults) into a
    Scenario."""
    values = schema.defaults()
    for key, value in given.items():
        spec = schema.by_name.get(key)
        if spec is None:
            raise ScenarioError(schema.not_in_schema(key))
        try:
            values[key] = spec.validate(value)
        except ValueError as e:
            raise ScenarioError(str(e)) from None
    for key, value in list(values.items()):
        values[key] = schema.by_name[key].validate(value)
    dt, T, sp = values["dt"], values["trial_period"], values["metrics.sample_period"]
    if not _multiple(T, dt):
        raise ScenarioError(f"parameter 'trial_period': {T!r} s is not a whole multiple of dt = {dt!r} s")
    if not _multiple(sp, dt) or not _multiple(T, sp):
        raise ScenarioError(f"parameter 'metrics.sample_period': {sp!r} s must be a multiple of dt = {dt!r} s "
                            f"and divide trial_period = {T!r} s")
    ticks = values["trials"] * (round(T / dt) + 1)
    if ticks > values["limits.max_ticks"]:
        raise ScenarioError(f"the run has {ticks:,} ticks ({values['trials']} trials x {round(T / dt) + 1:,} ticks "
                            f"each: trial_period / dt + 1), beyond limits.max_ticks = {values['limits.max_ticks']:,}: "
                            f"set limits.max_ticks to run one that long")
    # Stamps are n * dt in integer nanoseconds (the tick grid refuses a dt that is not a whole number of them).
    try:
        TickGrid(dt, int(round(T / dt)), values["trials"])
    except ValueError as e:
        raise ScenarioError(f"parameter 'dt': {e}") from None
    for law in LAWS.values():           # every law's parameters, whichever law runs (as every range is checked)
        try:
            law.check(values)
        except ValueError as e:
            raise ScenarioError(str(e)) from None
    lo, hi, w1 = values["interaction_factor.min"], values["interaction_factor.max"], values["interaction_factor.initial"]
    if not lo < hi:
        raise ScenarioError(f"parameters 'interaction_factor.min' ({lo}) must be < 'interaction_factor.max' ({hi})")
    if not lo <= w1 <= hi:
        raise ScenarioError(f"parameter 'interaction_factor.initial': {w1} must lie in [min, max] = [{lo}, {hi}]")
    try:
        sc = Scenario(name, values, schema)
        sc.robot, sc.patient, sc.observer  # noqa: B018 - validate the typed views
        _check_observer(sc)
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    _check_patient(sc)
    rate, drive = values["patient.fatigue.rate"], values["patient.fatigue.drive"]
    if rate > 0 and (rate + drive) * dt >= 1.0:
        raise ScenarioError(f"parameter 'patient.fatigue.drive': (rate + drive) x dt = {(rate + drive) * dt:g} "
                            f"must stay below 1 (the fatigue model's step is explicit); lower it or dt")
    return sc


def check_whole(sc: Scenario) -> Scenario:
    """The checks that need parameters of several nodes at once, for a whole scenario (a file, a cohort's
    patient; a node sees only its own and the defaults): a minimum-jerk reference starts where every
    trial starts."""
    v = sc.values
    if v["reference.kind"] == "minimum_jerk" and v["reset_each_trial"] and v["reference.start"] != v["initial.q"]:
        raise ScenarioError(f"parameter 'reference.start': {list(v['reference.start'])} is not initial.q = "
                            f"{list(v['initial.q'])}, where every trial starts (the reference would jump at t = 0)")
    return sc


def _check_patient(sc: Scenario) -> None:
    """The scenario's own patient must pass the plant's plausibility bounds (else every message of
    it would be rejected, and the session would wait for a torque that never comes)."""
    v = sc.values
    peak = peak_torque(sc.patient, sc.trials, sc.trial_period)
    if peak > v["limits.patient_torque"]:
        raise ScenarioError(f"parameter 'limits.patient_torque': {v['limits.patient_torque']!r} N·m is below the "
                            f"patient's own peak torque, {peak:g} N·m (patient.profile {v['patient.profile']})")
    force = math.hypot(*v["patient.handle_force"])
    if force > v["limits.handle_force"]:
        raise ScenarioError(f"parameter 'limits.handle_force': {v['limits.handle_force']!r} N is below the "
                            f"patient's handle force, {force:g} N")


def _check_observer(sc: Scenario) -> None:
    """The observer's Riccati equation must have a stabilising solution for these A, Q_tau, R_e."""
    try:
        L, _ = kalman_gain(sc.observer)
    except (np.linalg.LinAlgError, ValueError) as e:
        raise ValueError(f"observer parameters give no stabilising Kalman gain: {e}") from None
    if not np.all(np.isfinite(L)):
        raise ValueError("observer parameters give a non-finite Kalman gain")


@lru_cache(maxsize=len(PRESETS))
def _preset(name: str) -> Scenario:
    return load(name)


def load(name_or_path: str | Path, overrides: dict | None = None, schema: Schema = P.CORE) -> Scenario:
    """Load a preset or a parameter file, validate it, apply ``overrides`` (ROS name → value); the
    parameters are ``schema``'s (default: the experiment's)."""
    path = resolve(name_or_path)
    values = parse_param_file(path.read_text(), str(name_or_path), schema)
    values.update(overrides or {})
    name = path.stem
    return check_whole(build(name, values, schema))
