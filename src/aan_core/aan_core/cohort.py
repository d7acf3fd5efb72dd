"""Cohorts of virtual patients: named impairment classes as distributions over scenario parameters.

A cohort file (YAML)::

    cohort:
      scenario: benchmark-reach          # the task: a preset or a parameter file
      parameters: {patient.adaptation.model: one_state}     # the same for every patient (any parameter)
      classes:
        mild:
          share: 0.4                     # the class's probability (shares are normalised)
          parameters:
            patient.voluntary.strength: {uniform: [0.6, 0.9]}
            patient.spasticity.gain: {normal: [2.0, 0.5]}   # an array parameter: each element drawn
            patient.voluntary.rom: 0.95                      # a fixed value

Distributions: ``{uniform: [lo, hi]}``, ``{normal: [mean, sd]}`` (clipped to the parameter's range),
``{lognormal: [mu, sigma]}``, or a value. ``fraction: p`` beside a distribution (``{uniform: [0.02, 0.1],
fraction: 0.1}``) gives it to that share of the class only (a sign that only some patients have, such as
tremor); the others keep the cohort's or the task's value. A class may vary only non-structural parameters (a batch's
runs share the structural ones, :data:`batch.STRUCTURAL`).

Patient ``index`` of cohort ``c`` with seed ``seed`` is drawn from ``numpy.random.default_rng([seed,
index])`` alone: its class first, then its parameters in name order, then its tremor seed. So every
patient is reproducible from (cohort, seed, index), whatever else is drawn, in whatever order or chunk.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from . import params as P
from .scenario import Scenario, ScenarioError, check_whole, load, load_yaml

COHORTS = ("stroke",)
#: patients of each class drawn and checked when a cohort is loaded
CHECKED = 32
DISTRIBUTIONS = ("uniform", "normal", "lognormal")


def cohort_path(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.is_file():
            raise ScenarioError(f"cohort file {str(p)!r} does not exist")
        return p
    path = resources.files("aan_core") / "cohorts" / f"{name_or_path}.yaml"
    if not path.is_file():
        raise ScenarioError(f"no cohort named {name_or_path!r}; cohorts: {', '.join(COHORTS)} (or a path)")
    return Path(str(path))


@dataclass(frozen=True)
class Cohort:
    """A validated cohort: ``classes`` maps a class name to ``(share, {parameter: spec})`` (shares sum to
    one); ``common`` holds every patient's fixed values; ``base`` is the task's scenario."""

    name: str
    base: Scenario = field(repr=False)
    common: dict
    classes: dict

    @property
    def class_names(self) -> tuple:
        return tuple(self.classes)

    def draw(self, seed: int, index: int) -> tuple[str, dict]:
        """Patient ``index``'s class and parameter values (ROS name → value), from (seed, index) alone."""
        rng = np.random.default_rng([int(seed), int(index)])
        names = list(self.classes)
        shares = np.array([self.classes[n][0] for n in names])
        cls = names[int(rng.choice(len(names), p=shares))]
        values = _drawn(self.common, self.classes[cls][1], rng)
        seed_of_tremor = int(rng.integers(0, 2**31 - 1))       # drawn always: the stream stays the same
        if "patient.tremor.seed" not in values:
            values["patient.tremor.seed"] = seed_of_tremor
        return cls, values

    def patient(self, seed: int, index: int, overrides: dict | None = None) -> tuple[str, Scenario]:
        """Patient ``index`` as a scenario (the task with its values and ``overrides``), and its class."""
        cls, values = self.draw(seed, index)
        values.update(overrides or {})
        return cls, Scenario(f"{self.name}[{index}]", _task_with(self.base, values).values, self.base.schema)


def _task_with(base: Scenario, values: dict) -> Scenario:
    """The task ``base`` with ``values`` (ROS name → value), through every check of a whole scenario."""
    return check_whole(base.replace(**{k.replace(".", "__"): v for k, v in values.items()}))


def _drawn(common: dict, specs: dict, rng) -> dict:
    """The cohort's fixed values and one draw of a class's ``specs``, in name order (the stream's order);
    a parameter its ``fraction`` did not give to this patient is left out (it keeps the task's value)."""
    out = dict(common)
    for key in sorted(specs):
        x = _sample(key, specs[key], rng)
        if x is not ABSENT:
            out[key] = x
    return out


#: what :func:`_sample` returns for a patient a distribution's ``fraction`` leaves out
ABSENT = object()


def _sample(key: str, spec, rng):
    p = P.BY_NAME[key]
    n = p.length if p.kind == "double_array" else None
    if isinstance(spec, dict):
        spec = dict(spec)
        fraction = spec.pop("fraction", None)
        # drawn whatever the fraction: a patient's later values come from the same stream either way
        present = fraction is None or rng.random() < fraction
        (kind, args), = spec.items()
        if kind == "uniform":
            x = rng.uniform(args[0], args[1], n)
        elif kind == "normal":
            x = rng.normal(args[0], args[1], n)
        else:
            x = rng.lognormal(args[0], args[1], n)
        # into the parameter's range, inside an open end
        lo = -math.inf if p.lo is None else (np.nextafter(p.lo, math.inf) if p.lo_open else p.lo)
        hi = math.inf if p.hi is None else (np.nextafter(p.hi, -math.inf) if p.hi_open else p.hi)
        x = np.clip(x, lo, hi)
        if not present:
            return ABSENT
        return tuple(float(v) for v in x) if n else (int(round(float(x))) if p.kind == "int" else float(x))
    return spec


def _check_spec(source: str, key: str, spec):
    p = P.BY_NAME.get(key)
    if p is None:
        raise ScenarioError(f"{source}: {P.not_in_schema(key)}")
    if isinstance(spec, dict):
        if p.kind not in ("double", "double_array", "int"):
            raise ScenarioError(f"{source}: {key!r} is a {p.kind}: give it a value, not a distribution")
        spec = dict(spec)
        if "fraction" in spec:
            f = spec.pop("fraction")
            if isinstance(f, bool) or not isinstance(f, (int, float)) or not 0.0 <= f <= 1.0:
                raise ScenarioError(f"{source}: {key!r}: fraction is the share of the class given the "
                                    f"distribution, a number in [0, 1]; got {f!r}")
        if len(spec) != 1 or next(iter(spec)) not in DISTRIBUTIONS:
            raise ScenarioError(f"{source}: {key!r}: a distribution is one of "
                                f"{', '.join('{' + d + ': [a, b]}' for d in DISTRIBUTIONS)} "
                                f"(and fraction: p); got {spec!r}")
        (kind, args), = spec.items()
        if not (isinstance(args, list) and len(args) == 2
                and all(isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in args)):
            raise ScenarioError(f"{source}: {key!r}: {kind} takes two finite numbers, got {args!r}")
        if kind == "uniform" and not args[0] <= args[1]:
            raise ScenarioError(f"{source}: {key!r}: uniform needs lo <= hi, got {args!r}")
        if kind != "uniform" and args[1] < 0:
            raise ScenarioError(f"{source}: {key!r}: {kind}'s spread must be >= 0, got {args[1]!r}")
        # the range's ends must be valid values (the draw is clipped into the parameter's range)
        for v in args if kind == "uniform" else []:
            try:
                p.validate([v] * p.length if p.kind == "double_array" else (int(v) if p.kind == "int" else v))
            except ValueError as e:
                raise ScenarioError(f"{source}: {e}") from None
    else:
        try:
            p.validate(spec)
        except ValueError as e:
            raise ScenarioError(f"{source}: {e}") from None


def load_cohort(name_or_path: str) -> Cohort:
    """Load and validate a cohort (a shipped name or a path); :class:`ScenarioError` naming what is wrong.
    Every class is checked by drawing :data:`CHECKED` patients of it through the scenario's own checks."""
    path = cohort_path(name_or_path)
    source = str(name_or_path)
    doc = load_yaml(path.read_text(), source)
    if not isinstance(doc, dict) or set(doc) != {"cohort"} or not isinstance(doc["cohort"], dict):
        raise ScenarioError(f"{source}: expected one top-level key 'cohort' holding scenario, parameters, classes")
    c = doc["cohort"]
    unknown = set(c) - {"scenario", "parameters", "classes"}
    if unknown:
        raise ScenarioError(f"{source}: unknown cohort key(s) {', '.join(sorted(unknown))} "
                            f"(expected scenario, parameters, classes)")
    base = load(c.get("scenario", "benchmark-reach"))
    common = dict(c.get("parameters") or {})
    for key, v in common.items():
        _check_spec(source, key, v)
        if isinstance(v, dict):
            raise ScenarioError(f"{source}: cohort parameters are fixed values; draw {key!r} in a class")
    classes = c.get("classes")
    if not isinstance(classes, dict) or not classes:
        raise ScenarioError(f"{source}: a cohort needs at least one class under 'classes'")
    out = {}
    for name, body in classes.items():
        if not isinstance(body, dict) or set(body) - {"share", "parameters"}:
            raise ScenarioError(f"{source}: class {name!r} holds share and parameters only")
        share = body.get("share", 1.0)
        if isinstance(share, bool) or not isinstance(share, (int, float)) or not share > 0 or not math.isfinite(share):
            raise ScenarioError(f"{source}: class {name!r}: share must be a number > 0, got {share!r}")
        specs = dict(body.get("parameters") or {})
        for key, spec in specs.items():
            _check_spec(f"{source}: class {name!r}", key, spec)
            if P.BY_NAME[key].structural:
                raise ScenarioError(f"{source}: class {name!r}: {key!r} is structural (a batch's patients share "
                                    f"it): set it under the cohort's parameters")
        out[str(name)] = (float(share), specs)
    total = sum(s for s, _ in out.values())
    cohort = Cohort(path.stem, base, common, {n: (s / total, spec) for n, (s, spec) in out.items()})
    # CHECKED patients of every class, whatever its share, through every check of the scenario (a
    # cross-check such as the plant's plausibility bound can depend on the values drawn)
    for name, (_, specs) in cohort.classes.items():
        for k in range(CHECKED):
            rng = np.random.default_rng([0, 2**31, k])
            try:
                _task_with(base, _drawn(common, specs, rng))
            except ScenarioError as e:
                raise ScenarioError(f"{source}: class {name!r}: a patient it can draw is refused: {e}") from None
    return cohort
